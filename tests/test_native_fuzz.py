"""A seeded fuzz of each native FMU under AddressSanitizer and UndefinedBehaviorSanitizer.

The C host tests/native_host/fuzz_host.c is compiled together with the FMU's shipped sources
(-fsanitize=address,undefined,float-cast-overflow, -fno-sanitize-recover=all, C99, warnings as
errors) and run in a child process: random FMI 2.0 calls in random order on several instances
and FMU states, valid and invalid (out of the state chart, unknown value references, NULL
arrays, NaN, inf, denormal and huge values, strings that are not UTF-8 or too long, bad times
and step sizes, freed handles), then mutations of serialized states (bits flipped, cut short,
grown, random bytes, and hostile items under a recomputed length and CRC-32 so that they reach
the payload's reader), each deserialized and, if accepted, set, stepped and serialized again.
See the top of fuzz_host.c for what the host checks. The reference: exit status 0, no
sanitizer report (leaks included), and counts that show the fuzz reached the code.

Each FMU has a fixed seed and bounded counts (the file takes a few seconds beyond the session's
FMU build). For a longer run, set SBW_FUZZ_SEED (added to each FMU's seed), SBW_FUZZ_CALLS and
SBW_FUZZ_MUTATIONS, e.g. ``SBW_FUZZ_CALLS=1000000 SBW_FUZZ_MUTATIONS=100000 pytest
tests/test_native_fuzz.py``.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

import pytest
from native_c import run_sanitized, sanitized_host

HOST = Path(__file__).resolve().parent / "native_host" / "fuzz_host.c"
#: each native FMU's seed
SEEDS = {"SbwTorqueEstimatorNative": 25001, "VehiclePlantNative": 25002, "SbwRackActuatorNative": 25003,
         "DriverNative": 25004}
CALLS = int(os.environ.get("SBW_FUZZ_CALLS", "40000"))
MUTATIONS = int(os.environ.get("SBW_FUZZ_MUTATIONS", "5000"))
SEED_OFFSET = int(os.environ.get("SBW_FUZZ_SEED", "0"))
FLAGS = ("-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-fsanitize=float-cast-overflow")

pytestmark = [
    pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed"),
    pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the sanitizer host is built on Linux"),
]


@pytest.mark.parametrize("name", SEEDS)
def test_random_calls_and_mutated_states_end_without_a_sanitizer_report(plant_fmus, name, tmp_path) -> None:
    exe = sanitized_host(plant_fmus[name], HOST, tmp_path, FLAGS)
    seed = SEEDS[name] + SEED_OFFSET
    done = run_sanitized(exe, [str(seed), str(CALLS), str(MUTATIONS)], timeout=60 + (CALLS + 10 * MUTATIONS) / 500,
                         env={"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0"})
    assert "Sanitizer" not in done.stderr and "runtime error" not in done.stderr, done.stderr[-4000:]
    assert done.returncode == 0, f"seed {seed}: {done.stderr[-4000:]}"
    counts = json.loads(done.stdout.splitlines()[-1])
    print(counts)
    assert counts["model"] == name and counts["iterations"] == CALLS and counts["mutations"] == MUTATIONS
    statuses = sum(counts[k] for k in ("ok", "warning", "discard", "error", "fatal"))
    assert 0 < statuses <= counts["calls"] and counts["refused"] == statuses - counts["ok"]
    # the fuzz reached the code: calls accepted and refused, refusals the state chart demands,
    # instances made and refused, steps done, states accepted, set, stepped and refused
    assert counts["fatal"] == 0
    for key, share in (("ok", 0.2), ("error", 0.2), ("expected_refusals", 0.05), ("null_or_freed", 0.01)):
        assert counts[key] > share * counts["calls"], (key, counts)
    assert counts["instantiated"] > CALLS / 100 and counts["instantiate_refused"] > 0
    assert counts["steps_ok"] > CALLS / 50 and counts["states_got"] > 0 and counts["serialized"] > 0
    assert counts["states_accepted"] > MUTATIONS / 10 and counts["states_refused"] > MUTATIONS / 2
    assert counts["accepted_set"] > 0 and counts["accepted_stepped"] > 0

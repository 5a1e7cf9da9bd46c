"""A serialized state of a Python FMU is data, checked as a whole when it is restored (issue 25,
findings 1 and 2, and the acceptance's fuzz target).

Every case runs the FMU in a child process (tests/state_fuzz.py), so that a crash is a failed
test. The expectations are the issue's: a crafted state through a valid header and CRC must
give fmi2Error and leave the instance as it was (its own state serializes to the same bytes
after, and it steps on), whatever it names: the fast path's mirror, a method, a derived constant,
an unknown attribute, a name that is not a string, a parameter out of its range.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

FUZZ = Path(__file__).parent / "state_fuzz.py"
FMI2_ERROR = 3
COMMON = {
    # finding 1: the mirror replaced, then freed under the shim (a segfault at the next fmi2SetReal)
    "mirror": "it holds '_sbw_mirror', which is not part of a {fmu} state",
    # finding 1: a method shadowed (two errors, then a segfault)
    "method": "it holds 'do_step', which is not part of a {fmu} state",
    # finding 1: a first attribute name that is not a string (a segfault at the third try)
    "key": "malformed payload: an attribute name 1 is not a string",
    # finding 1: unknown attributes were accepted silently
    "unknown": "it holds 'extra_attribute', which is not part of a {fmu} state",
}
CASES = {
    "VehiclePlant": {
        **COMMON,
        # finding 2: a nested solver step of 1e-14 made the next doStep run for hours
        "nested_solver_step": "plant.settings is not part of the state",
        "solver_step": "parameter 'solver_step' = 1e-14 is invalid: allowed [1e-05, 0.01] s",
        "road_seed": "road_seed = 1099511627776 is invalid: allowed [-2147483648, 2147483647]",
        "tire_file": "tire_file is a float, not a str",
    },
    "SbwTorqueEstimator": {
        **COMMON,
        # finding 2: a derived constant taken as stored (the estimator then output -87,069 N.m)
        "force_per_amp": "estimator.do.force_per_amp is not part of the state",
        "motor_to_rack_ratio": "parameter 'motor_to_rack_ratio' = -1000000.0 is invalid",
    },
    "SbwRackActuator": COMMON,
    "Driver": COMMON,
}


def _child(*args: str, timeout: float) -> dict:
    done = subprocess.run([sys.executable, str(FUZZ), *args], capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"the host died (exit {done.returncode}): {done.stderr[-3000:]}"
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("name", list(CASES))
def test_a_crafted_state_is_refused_naming_what_is_wrong_and_changes_nothing(plant_fmus, name) -> None:
    cases = CASES[name]
    report = _child("craft", str(plant_fmus[name]), ",".join(cases), timeout=120)
    for case, words in cases.items():
        for attempt, outcome in enumerate(report[case]):
            where = f"{case}, attempt {attempt + 1}: {outcome['log']}"
            assert outcome["status"] == FMI2_ERROR, where
            assert "fmi2SetFMUstate: " in outcome["log"] and words.format(fmu=name) in outcome["log"], where
            assert outcome["unchanged"], where  # its own state serializes to the same bytes
            assert outcome["seconds"] < 5.0, where
    assert report["steps_after"] == 3  # fmi2SetReal and fmi2DoStep on the fast path, after all of them


@pytest.mark.parametrize(("name", "seed"), [("VehiclePlant", 11), ("SbwRackActuator", 12), ("Driver", 13),
                                            ("SbwTorqueEstimator", 14)])
def test_mutated_states_are_refused_or_restored_never_a_crash_or_a_hang(plant_fmus, name, seed) -> None:
    """The fuzz target: 128 seeded mutations per FMU, eight kinds (tests/state_fuzz.py). Each is
    refused with fmi2Error and leaves the instance as it was, or restores a state that
    serializes and restores again and steps within a second; the true state then continues the
    run bit for bit."""
    report = _child(str(plant_fmus[name]), str(seed), "128", timeout=120)
    assert report["violations"] == []
    assert report["slowest_step"] < 1.0
    assert report["continues_bit_for_bit"]
    outcomes = report["outcomes"]
    # the CRC catches a flipped byte, and the header a cut: fmi2DeSerializeFMUstate refuses them
    assert outcomes["flip"] == {"refused by fmi2DeSerializeFMUstate": 16}
    assert outcomes["truncate"] == {"refused by fmi2DeSerializeFMUstate": 16}
    for kind in ("flip_crc", "insert_crc", "rename", "retype", "add", "remove"):  # these reach the reader
        assert sum(outcomes[kind].values()) == 16 and outcomes[kind].get("refused by fmi2SetFMUstate", 0) > 0, kind
    print(name, json.dumps(outcomes))

"""One load per FMU, not per extraction: ``fmpy.simulate_fmu`` extracts the FMU anew on every call.

The fast path's attachment used to open the extracted shim with ``ctypes.CDLL``, a handle that
is never closed: every extraction stayed mapped after its folder was removed, about 330 kB and
11 mappings of deleted files per call (330 MB per 1000 calls). The slave now finds the shim
already loaded (``dlopen`` with ``RTLD_NOLOAD``, closed at once), so the host's ``dlclose``
unloads it. The yardstick is the trivial FMU (a plain pythonfmu FMU, one input, one output,
built by pythonfmu's own builder, no shim) in the same test; ``benchmarks/bench_extractions.py``
measures 1000 calls.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))
from bench_extractions import measure_in_child  # noqa: E402

CALLS = 100
#: the resident size moves in steps of the allocator's arenas (1 MiB): 2 MiB over 100 calls is
#: 20 kB a call, a sixteenth of what each pinned extraction added
MARGIN = 2 << 20


@pytest.fixture(scope="module")
def plain_fmu(tmp_path_factory) -> Path:
    """The trivial FMU, built in a process of its own (pythonfmu's builder imports the script)."""
    dest = tmp_path_factory.mktemp("plain")
    code = (f"import sys; sys.path[:0] = [{str(BENCHMARKS)!r}, {str(BENCHMARKS.parent)!r}]\n"
            "from pathlib import Path\nfrom bench_estimator_fmu import build_plain_fmu\n"
            f"print(build_plain_fmu(Path({str(dest)!r})))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return Path(done.stdout.strip().splitlines()[-1])


def test_a_new_extraction_per_run_leaves_no_copy_loaded(plant_fmus, plain_fmu) -> None:
    plain = measure_in_child(plain_fmu, CALLS, timeout=600)
    ours = measure_in_child(plant_fmus["SbwTorqueEstimator"], CALLS, timeout=600)
    assert ours["deleted_added"] <= plain["deleted_added"] == 0, (ours, plain)
    assert ours["growth_bytes"] <= plain["growth_bytes"] + MARGIN, (
        f"{CALLS} simulate_fmu calls: SbwTorqueEstimator grew {ours['growth_bytes'] / 1024:.0f} kB, "
        f"the trivial FMU {plain['growth_bytes'] / 1024:.0f} kB")


def test_one_process_runs_each_fmu_from_a_fresh_extraction_after_the_last_was_deleted(plant_fmus) -> None:
    """All pythonfmu FMUs of a process share one copy of each module, imported from the first
    extraction that needed it; fmpy.simulate_fmu deletes each extraction after its run. A second
    FMU that imports a submodule or reads package data from there used to fail to instantiate
    (the Driver, then the rack: its data file was gone). Each run here must equal the same FMU's
    run alone in a fresh process."""
    names = ("Driver", "SbwRackActuator", "VehiclePlant", "SbwTorqueEstimator", "Driver", "VehiclePlant")
    code = ("import json, sys, fmpy\nout = []\nfor f in sys.argv[1:]:\n"
            "    r = fmpy.simulate_fmu(f, stop_time=0.05, step_size=1e-3)\n"
            "    out.append({n: r[n].tolist() for n in r.dtype.names})\nprint(json.dumps(out))\n")

    def run(*fmus):
        done = subprocess.run([sys.executable, "-c", code, *map(str, fmus)], capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, done.stderr[-3000:]
        return json.loads(done.stdout.strip().splitlines()[-1])

    together = run(*(plant_fmus[n] for n in names))
    for name, got in zip(names, together, strict=True):
        assert got == run(plant_fmus[name])[0], name

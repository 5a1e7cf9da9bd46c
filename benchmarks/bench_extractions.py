"""What each new extraction of an FMU leaves in the host: ``N`` calls of ``fmpy.simulate_fmu``
(each extracts the FMU into a new temporary folder, loads it, runs it and removes the folder),
the resident size and the mappings of deleted files before and after, for the project's Python
FMUs and for the trivial FMU (a plain pythonfmu FMU, one input, one output) in the same run.

    .venv/bin/python benchmarks/bench_extractions.py [--calls 1000] [--repeats 1]
        [--fmus SbwTorqueEstimator ...] [--json FILE]

The FMUs are built afresh from this tree into a temporary folder (``PlainPassThrough.fmu`` by
pythonfmu's own builder from ``benchmarks/fmus/plain_passthrough.py``, no shim). Each FMU runs in
a process of its own (:func:`measure`): a warm-up of 20 calls (imports, caches, the allocator's
arenas), then ``--calls`` calls of ``simulate_fmu(fmu, stop_time=0.01)`` (10 steps of 1 ms), the
resident size (after ``gc.collect`` and ``malloc_trim``) and the count of mappings of deleted
files (``/proc/self/maps``) read at 11 marks. Printed per FMU: the growth over the calls (total,
and per 1000 calls from the least-squares slope over the marks), the deleted-file mappings
added, and ms per call; with ``--repeats`` the median of the repeats.

The goal: a project FMU grows at most as much as the trivial FMU plus 512 kB per
1000 calls, and keeps no copy of an extraction loaded (0 deleted-file mappings added). Before the
fix the fast path's ``ctypes.CDLL`` of each extracted shim pinned every copy: about 330 kB and 11
mappings of deleted files per call.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for folder in (str(HERE), str(ROOT)):
    if folder not in sys.path:
        sys.path.insert(0, folder)

PYTHON_FMUS = ("SbwTorqueEstimator", "VehiclePlant", "SbwRackActuator", "Driver")
GOAL_BYTES = 512 * 1024  # per 1000 calls, above the trivial FMU's growth
WARMUP = 20
MARKS = 10


def resident() -> int:
    """The resident size of this process, bytes, after a garbage collection and malloc_trim."""
    import ctypes
    import gc
    import os

    gc.collect()
    ctypes.CDLL("libc.so.6").malloc_trim(0)
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def deleted_mappings() -> int:
    """Mappings of files that no longer exist (a removed extraction still loaded)."""
    with open("/proc/self/maps") as maps:
        return sum(1 for line in maps if line.rstrip().endswith("(deleted)"))


def measure(fmu: str, calls: int, warmup: int = WARMUP, marks: int = MARKS) -> dict[str, object]:
    """In this process: ``warmup`` calls of ``simulate_fmu(fmu)``, then ``calls`` calls with the
    resident size and the deleted-file mappings read at ``marks + 1`` points."""
    import time

    import fmpy

    def simulate() -> None:
        fmpy.simulate_fmu(fmu, stop_time=0.01)

    for _ in range(warmup):
        simulate()
    points = [(0, resident(), deleted_mappings())]
    start = time.perf_counter()
    for k in range(1, calls + 1):
        simulate()
        if k % max(calls // marks, 1) == 0 or k == calls:
            points.append((k, resident(), deleted_mappings()))
    elapsed = time.perf_counter() - start
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    slope = statistics.linear_regression(xs, ys).slope if len(set(xs)) > 1 else 0.0
    return {"fmu": Path(fmu).stem, "calls": calls, "growth_bytes": points[-1][1] - points[0][1],
            "slope_bytes_per_1000": slope * 1000, "deleted_added": points[-1][2] - points[0][2],
            "ms_per_call": elapsed / calls * 1000, "points": points}


def measure_in_child(fmu: Path, calls: int, timeout: float = 3600) -> dict[str, object]:
    """:func:`measure` in a fresh process (it hosts pythonfmu FMUs, so it leaves through
    ``os._exit``); the figures as a dict."""
    code = (f"import json, os, sys; sys.path[:0] = [{str(HERE)!r}, {str(ROOT)!r}]\n"
            "from bench_extractions import measure\n"
            f"print(json.dumps(measure({str(fmu)!r}, {calls})), flush=True)\n"
            "os._exit(0)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0:
        raise RuntimeError(f"measuring {fmu.name} failed (exit status {done.returncode}):\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def build(dest: Path, names: list[str]) -> dict[str, Path]:
    """The trivial FMU and the project FMUs ``names``, built from this tree into ``dest``."""
    from bench_estimator_fmu import build_plain_fmu

    from fmu_src.builder.python_fmus import build_all

    fmus = {"PlainPassThrough": build_plain_fmu(dest / "plain")}
    built = {p.stem: p for p in build_all(dest / "project")}
    fmus.update({name: built[name] for name in names})
    return fmus


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--calls", type=int, default=1000, help="simulate_fmu calls per FMU (default 1000)")
    parser.add_argument("--repeats", type=int, default=1, help="processes per FMU; figures are medians")
    parser.add_argument("--fmus", nargs="+", default=["SbwTorqueEstimator"], choices=PYTHON_FMUS,
                        help="the project FMUs to measure (default: SbwTorqueEstimator)")
    parser.add_argument("--json", type=Path, help="write the figures here as JSON")
    args = parser.parse_args()
    if args.calls < 1 or args.repeats < 1:
        parser.error("--calls and --repeats must be at least 1")
    with tempfile.TemporaryDirectory(prefix="sbw_bench_extractions_") as tmp:
        fmus = build(Path(tmp), args.fmus)
        runs: dict[str, list[dict[str, object]]] = {name: [] for name in fmus}
        for _ in range(args.repeats):  # the FMUs alternate, so a slow spell hits them alike
            for name, path in fmus.items():
                runs[name].append(measure_in_child(path, args.calls))
    figures = {name: {key: statistics.median(r[key] for r in results)
                      for key in ("growth_bytes", "slope_bytes_per_1000", "deleted_added", "ms_per_call")}
               for name, results in runs.items()}
    plain = figures["PlainPassThrough"]
    print(f"{args.calls} fmpy.simulate_fmu calls per FMU (each a new extraction), medians of "
          f"{args.repeats} process(es) per FMU")
    print(f"{'FMU':<22}{'growth MB':>11}{'kB/1000 (slope)':>17}{'deleted maps':>14}{'ms/call':>9}"
          f"{'vs trivial, kB/1000':>21}")
    ok = True
    for name, f in figures.items():
        per_1000 = f["growth_bytes"] * 1000 / args.calls
        above = per_1000 - plain["growth_bytes"] * 1000 / args.calls
        verdict = "" if name == "PlainPassThrough" else (
            "  ok" if above <= GOAL_BYTES and f["deleted_added"] <= plain["deleted_added"] else "  OVER")
        ok &= verdict != "  OVER"
        print(f"{name:<22}{f['growth_bytes'] / 2**20:>11.2f}{f['slope_bytes_per_1000'] / 1024:>17.0f}"
              f"{f['deleted_added']:>14.0f}{f['ms_per_call']:>9.0f}"
              f"{'' if name == 'PlainPassThrough' else f'{above / 1024:+.0f}':>21}{verdict}")
    print(f"goal: at most the trivial FMU's growth + {GOAL_BYTES // 1024} kB per 1000 calls, and no "
          "deleted-file mapping added")
    if args.json:
        args.json.write_text(json.dumps({"calls": args.calls, "repeats": args.repeats,
                                         "figures": figures, "runs": runs}, indent=2), encoding="utf-8")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

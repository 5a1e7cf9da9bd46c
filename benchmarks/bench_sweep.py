"""Sweep throughput on 1 and 2 Dask workers (embedded LocalCluster), side by side in one run.

    .venv/bin/python benchmarks/bench_sweep.py [--runs 16] [--repeats 3]

The sweep is the 2 Hz sine scenario (5.5 s simulated, the four FMUs of systems/sbw_hil.ssd) over
``--runs`` sensor seeds; each repeat runs it once per worker count, alternating, into a fresh
folder. Reported: median runs per second over the repeats, from the first submission to the last
result (``compute``), in the steady state (``steady``: the runs after each worker's first, whose
time includes the worker's imports, FMU extraction and instantiation, over the time from the
k-th result to the last, k the number of workers) and end to end including the cluster's start
(``total``), and the ratio of 2 to 1 worker (the goal: at least 1.8). The FMUs must
be built (``make fmus``).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def sweep_file(folder: Path, runs: int) -> Path:
    path = folder / "bench.toml"
    scenario = ROOT / "scenarios" / "evaluation" / "sine_2hz.toml"
    path.write_text(f'name = "bench"\nscenario = "{scenario}"\nseed = 1\n[random]\ndraws = {runs}\n'
                    '"vehicle.sensor_seed" = { integers = [0, 1000000] }\n', encoding="utf-8")
    return path


def main() -> None:
    from sim_harness.cosim.process import run_then_exit
    from sim_harness.studies.sweep import run_sweep

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=24)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None, help="also write the figures (runs per second)")
    args = parser.parse_args()

    def bench() -> int:
        rates: dict[int, list[tuple[float, float, float]]] = {1: [], 2: []}
        with tempfile.TemporaryDirectory() as tmp:
            spec = sweep_file(Path(tmp), args.runs)
            for repeat in range(args.repeats):
                for workers in (1, 2):
                    out = Path(tmp) / f"out-{workers}-{repeat}"
                    result = run_sweep(spec, out, workers=workers, log=lambda *_: None, progress=lambda *_: None)
                    assert not result.failed, result.failed
                    n = len(result.runs)
                    t = result.finished_at
                    steady = (n - workers) / (t[-1] - t[workers - 1])
                    rates[workers].append((n / result.compute_time_s, steady, n / result.wall_time_s))
                    print(f"repeat {repeat}, {workers} worker(s): {n} runs, compute {result.compute_time_s:.2f} s, "
                          f"total {result.wall_time_s:.2f} s", flush=True)
        med = {w: tuple(statistics.median(r[i] for r in v) for i in range(3)) for w, v in rates.items()}
        print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
              f"Python {platform.python_version()}; {args.runs} runs of 5.5 s simulated, medians of {args.repeats}")
        print("| workers | runs/s (compute) | runs/s (steady) | runs/s (total, with cluster start) |")
        print("|---|---|---|---|")
        for w in (1, 2):
            print(f"| {w} | {med[w][0]:.3f} | {med[w][1]:.3f} | {med[w][2]:.3f} |")
        print("| ratio 2/1 | " + " | ".join(f"{med[2][i] / med[1][i]:.2f}x" for i in range(3)) + " |")
        if args.json:
            import json

            keys = ("compute", "steady", "total")
            args.json.write_text(json.dumps({"runs": args.runs, "repeats": args.repeats,
                                             "runs_per_s": {w: dict(zip(keys, med[w], strict=True)) for w in (1, 2)},
                                             "ratio_2_over_1": {k: med[2][i] / med[1][i] for i, k in enumerate(keys)}},
                                            indent=1), encoding="utf-8")
        return 0

    run_then_exit(bench)


if __name__ == "__main__":
    main()

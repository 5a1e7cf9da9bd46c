"""Cost per sample of the oracle (``sim_harness.studies.oracle``): the Python reference
(:class:`OracleEstimator`, filterpy's UKF) against the compiled filter (:class:`CompiledOracle`,
``csrc/sbw_oracle.c``), on the same recorded inputs, in the same run.

    .venv/bin/python benchmarks/bench_oracle.py [--samples 2000] [--repeats 5] [--profile] [--json OUT]

The inputs are two recordings of the plant-only bench (``build/fmus``, ``make fmus``), the
double lane change at 80 km/h on mu 0.8 of ``tests/studies/test_oracle.py``: on a flat road and
on an ISO 8608 class C road (where the road part of the plant is advanced every sample too).
Each timing runs one oracle from the recording's start over its first ``--samples`` samples
(wall time / samples); the Python and the C alternate, ``--repeats`` times, and each figure is
the median. Also printed: the largest difference of the two estimates (relative, floor 1; the
test holds it to 1e-9), the model evaluations per sample, and with ``--profile`` where the
Python's time goes (cProfile, top 14 by own time, on 500 samples of the flat recording).

The process hosted pythonfmu FMUs, so it leaves through :func:`sim_harness.cosim.process.exit_now`.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim_harness.cosim.process import exit_now  # noqa: E402
from sim_harness.studies.bench import run_plant  # noqa: E402
from sim_harness.studies.oracle import SIGNALS, CompiledOracle, OracleEstimator, compiled_available  # noqa: E402

#: recording -> its ISO 8608 road class (0: flat): the DLC at 22.22 m/s on mu 0.8, the plant's default seeds
CASES = {"dlc_80kmh_flat": 0, "dlc_80kmh_class_c": 3}
MU, SPEED = 0.8, 22.22


def record(fmu_dir: Path, road_class: int, seconds: float) -> tuple[list[float], list[list[float]]]:
    """run_oracle's inputs (dts and the SIGNALS) of a plant run."""
    res = run_plant(fmu_dir, seconds, driver={"maneuver": "dlc", "target_speed": SPEED, "course_start": 10.0},
                    vehicle={"speed_init": SPEED, "mu": MU, "road_class": road_class}, record=SIGNALS)
    if not res.complete:
        raise RuntimeError(f"the plant run stopped: {res.error}")
    t = np.asarray(res.columns["time"], dtype=float)
    steps = np.diff(t)
    return [float(steps[0]), *steps.tolist()], [np.asarray(res.columns[s], dtype=float).tolist() for s in SIGNALS]


def time_python(road_class: int, dts, signals) -> tuple[float, np.ndarray]:
    """(seconds per sample, estimates) of OracleEstimator."""
    oracle = OracleEstimator(MU, road_class=road_class)
    step = oracle.step
    t0 = time.perf_counter()
    out = [step(dt, *row) for dt, *row in zip(dts, *signals, strict=True)]
    per_sample = (time.perf_counter() - t0) / len(dts)
    return per_sample, np.asarray(out)


def time_c(road_class: int, dts, signals) -> tuple[float, np.ndarray, int]:
    """(seconds per sample, estimates, model evaluations) of CompiledOracle."""
    oracle = CompiledOracle(MU, road_class=road_class)
    t0 = time.perf_counter()
    out = oracle.run(dts, *signals)
    per_sample = (time.perf_counter() - t0) / len(dts)
    return per_sample, out, int(oracle.state()["evaluations"])


def profile_python(dts, signals, n: int = 500) -> str:
    oracle = OracleEstimator(MU)
    profiler = cProfile.Profile()
    profiler.enable()
    for dt, *row in zip(dts[:n], *(s[:n] for s in signals), strict=True):
        oracle.step(dt, *row)
    profiler.disable()
    buf = io.StringIO()
    pstats.Stats(profiler, stream=buf).sort_stats("tottime").print_stats(14)
    return buf.getvalue()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=2000, help="samples per timing (from the recording's start)")
    ap.add_argument("--repeats", type=int, default=5, help="timings of each contender per recording")
    ap.add_argument("--profile", action="store_true", help="print a cProfile summary of the Python oracle")
    ap.add_argument("--fmus", type=Path, default=ROOT / "build" / "fmus", help="the plant FMUs (make fmus)")
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args()
    if args.samples < 10 or args.repeats < 1:
        print(f"--samples = {args.samples} (allowed >= 10), --repeats = {args.repeats} (allowed >= 1)", file=sys.stderr)
        return 2
    if not compiled_available():
        print("the compiled oracle is not built (pip install -e . builds sim_harness/studies/_oracle)", file=sys.stderr)
        return 2
    seconds = args.samples * 1e-3
    inputs = {name: record(args.fmus, rc, seconds) for name, rc in CASES.items()}
    figures: dict[str, dict] = {}
    print(f"oracle, per sample: {args.samples} samples, median of {args.repeats}; load {os.getloadavg()[0]:.2f}")
    print(f"{'recording':<20} {'Python (us)':>12} {'C (us)':>10} {'speed-up':>9} {'max rel diff':>13} {'evals':>6}")
    for name, rc in CASES.items():
        dts, signals = inputs[name]
        dts, signals = dts[: args.samples], [s[: args.samples] for s in signals]
        py, c = [], []
        for _ in range(args.repeats):
            t_py, ref = time_python(rc, dts, signals)
            t_c, fast, evaluations = time_c(rc, dts, signals)
            py.append(t_py)
            c.append(t_c)
        diff = float(np.max(np.abs(fast - ref) / np.maximum(1.0, np.abs(ref))))
        m_py, m_c = statistics.median(py), statistics.median(c)
        figures[name] = {"python_us": 1e6 * m_py, "c_us": 1e6 * m_c, "speed_up": m_py / m_c,
                         "max_relative_difference": diff, "evaluations_per_sample": evaluations / len(dts)}
        print(f"{name:<20} {1e6 * m_py:>12.1f} {1e6 * m_c:>10.1f} {m_py / m_c:>8.1f}x {diff:>13.1e} "
              f"{evaluations / len(dts):>6.1f}")
    if args.profile:
        print("\nthe Python oracle, cProfile (500 samples, flat road):")
        print(profile_python(*inputs["dlc_80kmh_flat"]))
    if args.json:
        args.json.write_text(json.dumps({"samples": args.samples, "repeats": args.repeats, "recordings": figures},
                                        indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    exit_now(main())

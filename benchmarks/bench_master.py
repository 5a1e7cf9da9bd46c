"""Cost per FMU step of our master against fmpy (one FMU) and libcosim (the SSP system).

    .venv/bin/python benchmarks/bench_master.py [--repeats 5] [--steps 2000]

(a) VehiclePlant.fmu alone, ``--steps`` steps of 1 ms, recording all its Real outputs every
    step: ``sim_harness.cosim.master.simulate`` against ``fmpy.simulate_fmu`` (co-simulation,
    ``output_interval`` = the step, ``validate=False``).
(b) systems/sbw_plant.ssd (three FMUs), ``--steps`` macro steps of 1 ms, recording the bench's
    17 default signals every step: ``sim_harness.cosim.master.simulate_system`` (Jacobi, libcosim's
    algorithm, and Gauss-Seidel) against ``sim_harness.cosim.libcosim.run_libcosim`` on the same
    ``.ssd`` file, unchanged (libcosim's default worker-thread pool), and, for reference, on a
    copy annotated to step the FMUs in the calling thread (``worker_threads=0``).

Every run is timed whole (extracting and instantiating the FMUs, initialisation, stepping,
recording, freeing), once with ``--steps`` and once with a tenth of them; the runs of all
contenders are interleaved and repeated, and medians are taken. Two figures per contender:

- *per FMU step, whole run*: median wall time / (steps x FMUs);
- *per FMU step, marginal*: (median long run - median short run) / (difference in steps x
  FMUs), the cost of one more step without the fixed set-up cost.

The goals (within 1.2x of fmpy per FMU step; faster than libcosim on the unchanged .ssd) are
judged on the marginal figure and the whole-run figure is shown next to it. The process hosts pythonfmu FMUs, so it
leaves through :func:`sim_harness.cosim.process.exit_now`.
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import fmpy  # noqa: E402
import numpy as np  # noqa: E402

# fmu_src and vehicle_models: the FMUs' Python packages live in one sys.modules per process; the
# first FMU run would import them from its temporary extraction folder, which the master
# deletes after the run, and a later FMU then fails to find their data files and submodules.
# So import the project's copies (the FMUs' sources) first, as the test suite does.
import fmu_src.slave_base  # noqa: E402, F401
import vehicle_models  # noqa: E402, F401
from sim_harness.cosim.libcosim import run_libcosim  # noqa: E402
from sim_harness.cosim.master import Component, simulate, simulate_system  # noqa: E402
from sim_harness.cosim.process import run_then_exit  # noqa: E402
from sim_harness.cosim.ssp import load_system  # noqa: E402
from sim_harness.studies.bench import DEFAULT_RECORD  # noqa: E402

H = 1e-3
LIBCOSIM = "libcosim, .ssd unchanged (Jacobi)"
LIBCOSIM_0 = "libcosim, in the calling thread"
GOAL_FMPY = 1.2  # ours / fmpy per FMU step, at most


def timed(fn) -> float:
    gc.collect()
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def measure(contenders: dict, steps: tuple[int, int], repeats: int) -> dict[str, dict[int, list[float]]]:
    """Wall times of every contender at both step counts, interleaved, ``repeats`` times."""
    times = {name: {n: [] for n in steps} for name in contenders}
    for _ in range(repeats):
        for n in steps:
            for name, run in contenders.items():
                times[name][n].append(timed(lambda run=run, n=n: run(n)))
    return times


def per_fmu_step(times: dict[int, list[float]], n_fmus: int) -> tuple[float, float, float]:
    """(median long run s, whole-run s per FMU step, marginal s per FMU step)."""
    short, long = sorted(times)
    m_short, m_long = statistics.median(times[short]), statistics.median(times[long])
    return m_long, m_long / (long * n_fmus), (m_long - m_short) / ((long - short) * n_fmus)


def report(title: str, times: dict, n_fmus: int, steps: tuple[int, int], repeats: int) -> dict[str, tuple]:
    print(f"\n{title}")
    print(f"  {steps[1]} steps of {H * 1e3:g} ms x {n_fmus} FMU(s); medians of {repeats} runs "
          f"(short runs: {steps[0]} steps)")
    print(f"  {'contender':38s} {'run (s)':>9s} {'per FMU step, whole':>21s} {'marginal':>10s}")
    figures = {}
    for name, t in times.items():
        figures[name] = per_fmu_step(t, n_fmus)
        run, whole, marginal = figures[name]
        print(f"  {name:38s} {run:9.3f} {whole * 1e6:18.1f} us {marginal * 1e6:7.1f} us")
    return figures


def ratio_line(label: str, ours: tuple, theirs: tuple, goal: str | None, met: bool = False) -> None:
    verdict = f"goal {goal}: {'met' if met else 'NOT met'}" if goal else "(reference, no goal)"
    print(f"  {label:44s} whole {ours[1] / theirs[1]:5.2f}x   marginal {ours[2] / theirs[2]:5.2f}x   {verdict}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmus", type=Path, default=ROOT / "build" / "fmus", help="folder of the built FMUs")
    parser.add_argument("--ssd", type=Path, default=ROOT / "systems" / "sbw_plant.ssd", help="the SSP system")
    parser.add_argument("--steps", type=int, default=2000, help="steps of the long runs (default 2000)")
    parser.add_argument("--repeats", type=int, default=7, help="runs per contender and length (default 7)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures (marginal us per FMU step)")
    args = parser.parse_args(argv)
    vehicle_fmu = args.fmus / "VehiclePlant.fmu"
    for path in (vehicle_fmu, args.ssd):
        if not path.is_file():
            print(f"{path}: missing (run `make fmus` first)", file=sys.stderr)
            return 2
    steps = (max(1, args.steps // 10), args.steps)

    # (a) one FMU: our master against fmpy.simulate_fmu
    md = fmpy.read_model_description(str(vehicle_fmu))
    outputs = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    comps = [Component("vehicle", vehicle_fmu)]
    record = [f"vehicle.{name}" for name in outputs]

    def ours_single(n: int):
        result = simulate(comps, [], n * H, H, record)
        assert result.complete, result.error
        return result.columns

    def fmpy_single(n: int):
        return fmpy.simulate_fmu(str(vehicle_fmu), validate=False, stop_time=n * H, step_size=H,
                                 output_interval=H, fmi_type="CoSimulation", output=outputs)

    a, b = ours_single(steps[0]), fmpy_single(steps[0])
    worst = max(float(np.max(np.abs(a[f"vehicle.{o}"] - b[o]) / np.maximum(np.abs(b[o]), 1e-12))) for o in outputs)
    print(f"sbw-fusion master vs fmpy {fmpy.__version__} and libcosim (libcosimpy); {os.cpu_count()} CPU(s)")
    print(f"check: ours and fmpy.simulate_fmu record the same {len(outputs)} outputs; "
          f"largest relative difference {worst:.1e} (fmpy steps t(n+1) - t(n), not h)")
    single = measure({"ours (sim_harness.cosim.master.simulate)": ours_single,
                      "fmpy.simulate_fmu": fmpy_single}, steps, args.repeats)
    fig_a = report("(a) VehiclePlant.fmu alone", single, 1, steps, args.repeats)

    # (b) the SSP system: our master against libcosim
    system = load_system(args.ssd)
    n_fmus = len(system.components)
    rec = list(DEFAULT_RECORD)

    def ours_system(algorithm: str):
        def run(n: int):
            result = simulate_system(system, n * H, H, record=rec, algorithm=algorithm)
            assert result.complete, result.error
            return result.columns
        return run

    def libcosim_system(n: int):
        return run_libcosim(args.ssd, n * H, H, rec)

    def libcosim_in_thread(n: int):
        return run_libcosim(args.ssd, n * H, H, rec, worker_threads=0)

    a, b = ours_system("jacobi")(steps[0]), libcosim_system(steps[0])
    worst = max(float(np.max(np.abs(a[r] - b[r]))) / max(float(np.max(np.abs(a[r]))), 1e-300)
                for r in rec)
    print(f"\ncheck: ours (Jacobi) and libcosim on {args.ssd.name} agree to {worst:.1e} of each signal's peak")
    system_times = measure({"ours, Jacobi (simulate_system)": ours_system("jacobi"),
                            "ours, Gauss-Seidel (simulate_system)": ours_system("gauss-seidel"),
                            LIBCOSIM: libcosim_system,
                            LIBCOSIM_0: libcosim_in_thread}, steps, args.repeats)
    fig_b = report(f"(b) {args.ssd.name}: {', '.join(system.names)}", system_times, n_fmus, steps, args.repeats)
    print(f"  libcosim with the .ssd unchanged steps the FMUs on its default pool of "
          f"{max(0, (os.cpu_count() or 1) - 1)} worker thread(s) (hardware_concurrency - 1);\n"
          "  'in the calling thread' runs a copy annotated with numWorkerThreads=0 (run_libcosim(worker_threads=0))")

    print("\nratios (ours / theirs, per FMU step)")
    ours_a, fmpy_a = fig_a["ours (sim_harness.cosim.master.simulate)"], fig_a["fmpy.simulate_fmu"]
    ratio_line("(a) ours / fmpy", ours_a, fmpy_a, f"<= {GOAL_FMPY}x", ours_a[2] <= GOAL_FMPY * fmpy_a[2])
    for theirs, short, goal in ((LIBCOSIM, "libcosim", "< 1x"), (LIBCOSIM_0, "libcosim in-thread", None)):
        for name in ("ours, Jacobi (simulate_system)", "ours, Gauss-Seidel (simulate_system)"):
            label = "(b) " + name.split(" (")[0] + " / " + short
            ratio_line(label, fig_b[name], fig_b[theirs], goal, fig_b[name][2] < fig_b[theirs][2])
    if args.json:
        import json

        marginal = {k: v[2] * 1e6 for k, v in {**fig_a, **fig_b}.items()}
        args.json.write_text(json.dumps({"ssd": args.ssd.name, "fmus_in_ssd": n_fmus, "us_per_fmu_step": marginal},
                                        indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    run_then_exit(main)

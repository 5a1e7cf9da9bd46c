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

(c) systems of native FMUs only (tests/native_systems.py: a ramp through four C gains, and two
    native estimators fed by C ramps with a feedback loop; and, when build/fmus has the native
    plant FMUs, the bench's closed loop with every FMU native), ``--native-steps`` steps of 1 ms (a
    tenth for the Python loop), everything recorded every step, Gauss-Seidel and Jacobi: the
    compiled loop and the Python one, of this checkout's master and, with ``--before DIR``, of
    another checkout's (DIR/sim_harness/cosim with its compiled loop built in place, loaded
    under another package name: the same FMUs, in the same process, interleaved), with a fixed
    control that no master code touches: every FMU of the system, instantiated with fmpy and
    initialised, stepped alone by ``benchmarks/do_step_loop.c`` (fmi2DoStep only, inputs held),
    the sum over the FMUs per step. *ours - control* is then about what the master's loop adds
    per step (its gets, sets, copies and recording).

Every run is timed whole (extracting and instantiating the FMUs, initialisation, stepping,
recording, freeing), once with ``--steps`` and once with a tenth of them; the runs of all
contenders are interleaved and repeated, and medians are taken. Two figures per contender:

- *per FMU step, whole run*: median wall time / (steps x FMUs);
- *per FMU step, marginal*: (median long run - median short run) / (difference in steps x
  FMUs), the cost of one more step without the fixed set-up cost.

The goals (within 1.2x of fmpy per FMU step; faster than libcosim on the unchanged .ssd) are
judged on the marginal figure and the whole-run figure is shown next to it. (c) is reported per
system step (marginal) and is not judged. The process hosts pythonfmu FMUs, so it leaves
through :func:`sim_harness.cosim.process.exit_now`.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
sys.path.insert(1, str(ROOT / "tests"))  # cfmu_builder and native_systems, for (c)

import fmpy  # noqa: E402
import numpy as np  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

# fmu_src and vehicle_models: the FMUs' Python packages live in one sys.modules per process; the
# first FMU run would import them from its temporary extraction folder, which the master
# deletes after the run, and a later FMU then fails to find their data files and submodules.
# So import the project's copies (the FMUs' sources) first, as the test suite does.
import fmu_src.runtime.slave_base  # noqa: E402, F401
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


NATIVE_SYSTEMS = {"chain": "a ramp through four C gains", "estimators": "two native estimators, C ramps, feedback"}
LOOPS = ("compiled", "python")


def compile_control(dest_dir: Path) -> ctypes.CDLL | None:
    """``do_step_loop.c``'s ``sbw_loop_do_step`` compiled into ``dest_dir`` and loaded; None
    without gcc."""
    import shutil
    import subprocess

    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        return None
    lib = dest_dir / "do_step_loop.so"
    subprocess.run([cc, "-O2", "-std=c99", "-shared", "-fPIC", "-o", str(lib),
                    str(ROOT / "benchmarks" / "do_step_loop.c")], check=True, capture_output=True)
    loop = ctypes.CDLL(str(lib))
    loop.sbw_loop_do_step.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double, ctypes.c_double,
                                      ctypes.c_long, ctypes.POINTER(ctypes.c_int64), ctypes.POINTER(ctypes.c_long)]
    loop.sbw_loop_do_step.restype = ctypes.c_int
    return loop


def held_inputs(components, links) -> dict[str, dict[str, float]]:
    """The value of every connected input after 0.1 s of the system (Gauss-Seidel), by FMU: what
    the control holds its inputs at, so that each FMU steps on values of the run and not on its
    start values (the estimator does little at zero speed)."""
    record = [f"{c.target}.{c.target_variable}" for c in links]
    result = simulate(components, links, 0.1, H, record)
    assert result.complete, result.error
    held: dict[str, dict[str, float]] = {}
    for c in links:
        held.setdefault(c.target, {})[c.target_variable] = float(result.columns[f"{c.target}.{c.target_variable}"][-1])
    return held


def control_seconds(loop: ctypes.CDLL, components, held, n: int, folder: Path) -> float:
    """The fixed control: each FMU of ``components`` instantiated by fmpy, its parameters and its
    inputs (``held``) set, initialised, then ``n`` fmi2DoSteps of 1 ms timed in C with its
    inputs held; the sum of the FMUs' times, in seconds."""
    total = 0
    for comp in components:
        md = fmpy.read_model_description(str(comp.fmu))
        unzipped = folder / comp.fmu.stem
        if not unzipped.is_dir():
            fmpy.extract(str(comp.fmu), str(unzipped))
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(unzipped), modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName=comp.name)
        fmu.instantiate(loggingOn=False)
        try:
            fmu.setupExperiment(startTime=0.0)
            variables = {v.name: v for v in md.modelVariables}
            for name, value in {**comp.parameters, **held.get(comp.name, {})}.items():
                v = variables[name]
                setter = {"Real": fmu.setReal, "Integer": fmu.setInteger, "Boolean": fmu.setBoolean,
                          "String": fmu.setString}[v.type]
                setter([v.valueReference], [value])
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            elapsed, done = ctypes.c_int64(), ctypes.c_long()
            do_step = ctypes.cast(fmu._functions["fmi2DoStep"], ctypes.c_void_p)  # the C function, not the wrapper
            status = loop.sbw_loop_do_step(do_step, fmu.component, 0.0, H, n,
                                           ctypes.byref(elapsed), ctypes.byref(done))
            if status > 1 or done.value != n:
                raise RuntimeError(f"control: {comp.name} failed at step {done.value} (status {status})")
            total += elapsed.value
            fmu.terminate()
        finally:
            fmu.freeInstance()
    return total * 1e-9


def load_master(checkout: Path):
    """``checkout``'s ``sim_harness/cosim`` (its compiled loop built in place) imported as the
    package ``sbw_before_cosim``, beside this checkout's: its ``master`` module. The engine
    imports nothing outside its package, so the two do not mix."""
    import importlib.util

    folder = Path(checkout).resolve() / "sim_harness" / "cosim"
    spec = importlib.util.spec_from_file_location("sbw_before_cosim", folder / "__init__.py",
                                                  submodule_search_locations=[str(folder)])
    if spec is None or not (folder / "master.py").is_file():
        raise SystemExit(f"{checkout}: no sim_harness/cosim/master.py there")
    package = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = package
    spec.loader.exec_module(package)
    return importlib.import_module("sbw_before_cosim.master")


def native_section(n_steps: int, repeats: int, before: Path | None = None) -> dict:
    """(c): marginal seconds per system step of the compiled loop (runs of ``n_steps`` and a
    tenth of them) and of the Python one (a tenth and a hundredth: it is some 30 times slower),
    of this master and of ``before``'s, and the control's seconds per step (``n_steps``, timed in
    C), per native system and algorithm; all contenders interleaved, medians of ``repeats``."""
    import native_systems

    from sim_harness.cosim import master as after_master

    masters = {"after": after_master}
    if before is not None:
        masters["before"] = load_master(before)
    steps = {"compiled": (max(1, n_steps // 10), n_steps), "python": (max(1, n_steps // 100), max(2, n_steps // 10))}
    figures: dict = {}
    with tempfile.TemporaryDirectory(prefix="sbw_bench_native_") as tmp:
        tmp = Path(tmp)
        estimator = ROOT / "build" / "fmus" / native_systems.ESTIMATOR
        fmus = native_systems.build(tmp / "fmus", estimator if estimator.is_file() else None)
        control_lib = compile_control(tmp)
        systems = {"chain": native_systems.chain(fmus), "estimators": native_systems.estimators(fmus)}
        loop = native_systems.closed_loop(ROOT / "build" / "fmus", tmp / "closed_loop")
        if loop is not None:  # the bench with every FMU native (make fmus builds them)
            systems["all-native loop"] = loop
        print(f"\n(c) native FMUs only, steps of {H * 1e3:g} ms, everything recorded every step: marginal cost "
              f"per system step in us, medians of {repeats} runs (compiled {steps['compiled'][1]} - "
              f"{steps['compiled'][0]} steps, python {steps['python'][1]} - {steps['python'][0]})")
        for who, m in masters.items():
            print(f"  {who}: {Path(m.__file__).parents[2]}")
        columns = [(who, loop) for who in masters for loop in LOOPS]
        print(f"  {'system':26s} {'algorithm':13s} " + " ".join(f"{who + ' ' + loop:>16s}" for who, loop in columns)
              + f" {'control':>8s} " + " ".join(f"{who + ' compiled-ctl':>20s}" for who in masters))
        for name, (components, links) in systems.items():
            label = f"{name} ({len(components)} FMUs)"
            figures[label] = {}
            held = held_inputs(components, links) if control_lib is not None else {}
            for algorithm in ("gauss-seidel", "jacobi"):
                def ours(m, loop: str, n: int, algorithm=algorithm, components=components, links=links):
                    comps = [m.Component(c.name, c.fmu, dict(c.parameters)) for c in components]
                    conns = [m.Connection(c.source, c.source_variable, c.target, c.target_variable) for c in links]
                    os.environ["SBW_MASTER_LOOP"] = loop
                    try:
                        result = m.simulate(comps, conns, n * H, H, None, algorithm=algorithm)
                    finally:
                        os.environ.pop("SBW_MASTER_LOOP", None)
                    assert result.complete, result.error

                times = {key: {n: [] for n in steps[key[1]]} for key in columns}
                control: list[float] = []
                for _ in range(repeats):
                    for who, loop in columns:
                        for n in steps[loop]:
                            m = masters[who]
                            times[(who, loop)][n].append(timed(lambda m=m, loop=loop, n=n: ours(m, loop, n)))
                    if control_lib is not None:
                        control.append(control_seconds(control_lib, components, held, n_steps, tmp / "control")
                                       / n_steps)
                row = {f"{who} {loop}": per_fmu_step(times[(who, loop)], 1)[2] for who, loop in columns}
                row["control"] = statistics.median(control) if control else float("nan")
                figures[label][algorithm] = row
                print(f"  {label:26s} {algorithm:13s} "
                      + " ".join(f"{row[f'{w} {lp}'] * 1e6:16.2f}" for w, lp in columns)
                      + f" {row['control'] * 1e6:8.2f} "
                      + " ".join(f"{(row[f'{w} compiled'] - row['control']) * 1e6:20.2f}" for w in masters))
    print("  control: the same FMUs stepped alone by benchmarks/do_step_loop.c (fmi2DoStep only, inputs held at "
          "their values after 0.1 s); compiled-ctl is about what the master's loop adds per step")
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmus", type=Path, default=ROOT / "build" / "fmus", help="folder of the built FMUs")
    parser.add_argument("--ssd", type=Path, default=ROOT / "systems" / "sbw_plant.ssd", help="the SSP system")
    parser.add_argument("--steps", type=int, default=2000, help="steps of the long runs (default 2000)")
    parser.add_argument("--repeats", type=int, default=7, help="runs per contender and length (default 7)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures (marginal us per FMU step)")
    parser.add_argument("--native-steps", type=int, default=100000,
                        help="steps of (c)'s long compiled runs (default 100000; the Python loop's: a tenth)")
    parser.add_argument("--only", choices=("all", "native"), default="all", help="native: only (c)")
    parser.add_argument("--before", type=Path, default=None,
                        help="(c) also with the master of this checkout (its compiled loop built in place)")
    args = parser.parse_args(argv)
    if args.only == "native":
        native = native_section(args.native_steps, args.repeats, args.before)
        if args.json:
            args.json.write_text(json.dumps({"native": native}, indent=1), encoding="utf-8")
        return 0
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
    native = native_section(args.native_steps, args.repeats, args.before)
    if args.json:
        marginal = {k: v[2] * 1e6 for k, v in {**fig_a, **fig_b}.items()}
        args.json.write_text(json.dumps({"ssd": args.ssd.name, "fmus_in_ssd": n_fmus, "us_per_fmu_step": marginal,
                                         "native": native}, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    run_then_exit(main)

"""The closed loop of the bench (four FMUs, 1 ms, Gauss-Seidel) on its three systems side by side:
every FMU the pythonfmu build (systems/sbw_hil_python.ssd, the reference), the native plant with
the pythonfmu estimator (systems/sbw_hil.ssd, the shipped bench) and every FMU native
(systems/sbw_hil_native.ssd): real-time factor and where each step's time goes, through the harness.

    .venv/bin/python benchmarks/bench_closed_loop.py [--seconds 8.3] [--repeats 5] [--ssd FILE ...] [--json FILE]

Runs the double lane change of ``scenarios/evaluation/dlc_mu08.toml`` (its record list and
parameters; 8.3 s, the whole manoeuvre, by default) for ``--seconds`` simulated, ``--repeats``
times, in one process on the built FMUs (``make fmus``), on each system of ``--ssd`` (default: the
three above). The systems' runs are interleaved, each first on every other repeat (same seconds,
same repeats, medians); a system that is missing, or whose FMUs are not built, or that fails
to run, is skipped with its reason. For each system:

- real-time factor = simulated / wall time of the whole run (instantiating, initialising,
  stepping, recording, freeing the FMUs), median over the repeats (goals: >= 200 with every FMU
  native, >= 40 with the native plant and the pythonfmu estimator, see GOALS), and
  of the stepping alone: (simulated - a tenth of it) / (the difference of the two runs' medians);
  the same for the master's Python loop (``SBW_MASTER_LOOP=python``), interleaved, for comparison;
- per FMU, the median cost per step of ``fmi2DoStep`` and of the harness's batched
  ``fmi2Get*``/``fmi2Set*`` calls on it (timed by wrapping the functions the master's Python
  stepper calls, so with that stepper: the wrapping itself adds a little to every call), and the
  rest (the Python loop, recording).

The floors: the trivial FMU (the plain pythonfmu FMU, one input, one output:
``benchmarks/fmus/plain_passthrough.py``) and the SbwSlave pass-through (the estimator's
interface, outputs copied from inputs: ``bench_estimator_fmu.PASS_THROUGH``), each stepped
alone by the same harness.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

#: the real-time factor each system's whole run should reach (the native bench's acceptance)
GOALS = {"sbw_hil_native": 200.0, "sbw_hil": 40.0}
SYSTEMS = tuple(ROOT / "systems" / f"{name}.ssd" for name in ("sbw_hil_python", "sbw_hil", "sbw_hil_native"))


def shown(path: Path) -> str:
    """``path`` relative to the repository if it is inside it."""
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def main(argv: list[str] | None = None) -> int:
    from bench_estimator_fmu import build_pass_through_fmu, build_plain_fmu

    from sim_harness.cosim import stepping
    from sim_harness.cosim.master import Component, simulate, simulate_system
    from sim_harness.cosim.ssp import load_system
    from sim_harness.cosim.stepping import LOOP_ENV, Op
    from sim_harness.studies.scenario import load_scenario

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=8.3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--ssd", type=Path, action="append", default=None,
                        help="a system to run (repeat the option; default: systems/sbw_hil_python.ssd, "
                             "systems/sbw_hil.ssd and systems/sbw_hil_native.ssd)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    args = parser.parse_args(argv)
    if args.seconds <= 0 or args.repeats < 1:
        parser.error("--seconds must be > 0 and --repeats >= 1")
    ssds = [p.resolve() for p in (args.ssd or SYSTEMS)]

    # built before any FMU is loaded in this process (pythonfmu's build does not like loaded FMUs)
    floor_dir = tempfile.TemporaryDirectory()
    floors = {"plain": (build_plain_fmu(Path(floor_dir.name) / "plain"), "y",
                        "trivial FMU (plain pythonfmu, 1 in, 1 out)"),
              "sbwslave": (build_pass_through_fmu(Path(floor_dir.name) / "pass_through"), "torque_fusion",
                           "SbwSlave pass-through (6 in, 8 out)")}

    costs: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    python_function = stepping.PythonStepper.function

    def timed(function, name: str, what: str):
        """``function`` (an FMI function the master calls), adding its time to ``costs``."""
        totals = costs[name]

        def call(*args):
            t0 = time.perf_counter()
            status = function(*args)
            totals[what] += time.perf_counter() - t0
            return status

        return call

    def timed_function(self, i, fn):
        """The function of the step program's operation ``i``, timed per FMU and kind of call."""
        program = self.program
        what = {Op.DO_STEP: "doStep", Op.GET: "get", Op.SET: "set"}[program.ops[i].kind]
        return timed(python_function(self, i, fn), program.instances[i].name, what)

    scenario = load_scenario(ROOT / "scenarios" / "evaluation" / "dlc_mu08.toml")
    n_steps = round(args.seconds / scenario.step_size)
    short = args.seconds / 10.0
    labels: list[str] = []
    for ssd in ssds:
        label = ssd.name if ssd.name not in labels else f"{ssd.name} #{len(labels) + 1}"
        labels.append(label)
    skipped: dict[str, str] = {}
    walls: dict[str, dict[tuple[str, float], list[float]]] = {label: defaultdict(list) for label in labels}
    breakdown: dict[str, list[dict]] = {label: [] for label in labels}
    names: dict[str, list[str]] = {}
    fmus: dict[str, dict[str, str]] = {}

    def run(system, seconds: float = args.seconds) -> float:
        t0 = time.perf_counter()
        result = simulate_system(system, seconds, scenario.step_size, record=list(scenario.record),
                                 parameters=scenario.overrides)
        if not result.complete:
            raise RuntimeError(f"the run did not complete: {result.error}")
        return time.perf_counter() - t0

    with contextlib.ExitStack() as stack:
        systems = {}
        for label, ssd in zip(labels, ssds, strict=True):
            try:
                system = stack.enter_context(load_system(ssd))
                run(system)  # warm: extraction, imports; and a check that it runs at all
            except Exception as exc:  # noqa: BLE001 - a system that cannot run is skipped, with why
                skipped[label] = f"{type(exc).__name__}: {exc}"
                print(f"{label}: skipped: {skipped[label]}", flush=True)
                continue
            systems[label] = system
            names[label] = [c.name for c in system.components]
            fmus[label] = {c.name: Path(c.fmu).name for c in system.components}
        def alternating(repeat: int):
            """The systems, in reversed order on every other repeat."""
            items = list(systems.items())
            return items if repeat % 2 == 0 else items[::-1]

        for repeat in range(args.repeats):
            for label, system in alternating(repeat):
                for loop in ("compiled", "python"):
                    os.environ[LOOP_ENV] = loop
                    for seconds in (args.seconds, short):
                        walls[label][loop, seconds].append(run(system, seconds))
        os.environ.pop(LOOP_ENV, None)
        # the Python stepper takes the functions it calls from the step program: wrap them there
        stepping.PythonStepper.function = timed_function
        os.environ[LOOP_ENV] = "python"
        try:
            for repeat in range(args.repeats):
                for label, system in alternating(repeat):
                    costs.clear()
                    total = run(system)
                    per = {n: {k: v / n_steps for k, v in c.items()} for n, c in costs.items()}
                    per["(master loop, recording)"] = {
                        "rest": total / n_steps - sum(sum(c.values()) for c in per.values())}
                    breakdown[label].append(per)
        finally:
            stepping.PythonStepper.function = python_function
            os.environ.pop(LOOP_ENV, None)

    floor_us: dict[str, float] = {}
    for key, (fmu, output, _) in floors.items():
        comps, record = [Component(key, fmu)], [f"{key}.{output}"]
        simulate(comps, [], 0.2, 1e-3, record)
        floor_walls = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            simulate(comps, [], args.seconds, 1e-3, record)
            floor_walls.append(time.perf_counter() - t0)
        floor_us[key] = statistics.median(floor_walls) / n_steps * 1e6

    figures: dict = {"simulated_s": args.seconds, "repeats": args.repeats, "scenario": scenario.name,
                     "systems": {}, "skipped": skipped,
                     "floor_us_per_step": floor_us, "floor_labels": {k: v[2] for k, v in floors.items()}}
    print(f"closed loop, {args.seconds:g} s of {scenario.name} at 1 ms, medians of {args.repeats} "
          f"(the systems interleaved)")
    for label in labels:
        if label in skipped:
            print(f"\n{label}: skipped: {skipped[label]}")
            continue
        med_wall = {key: statistics.median(v) for key, v in walls[label].items()}
        wall = med_wall["compiled", args.seconds]
        rtf = args.seconds / wall
        stepping = {loop: (args.seconds - short) / (med_wall[loop, args.seconds] - med_wall[loop, short])
                    for loop in ("compiled", "python")}
        rtf_python = args.seconds / med_wall["python", args.seconds]
        med = {n: {k: statistics.median(b[n].get(k, 0.0) for b in breakdown[label]) for k in ("doStep", "get", "set")}
               for n in names[label]}
        rest = statistics.median(b["(master loop, recording)"]["rest"] for b in breakdown[label])
        print(f"\n{label} ({', '.join(f'{n}: {f}' for n, f in fmus[label].items())})")
        goal = GOALS.get(Path(ssds[labels.index(label)]).stem)
        verdict = "" if goal is None else f" (goal >= {goal:g}: {'met' if rtf >= goal else 'NOT met'})"
        print(f"  wall {wall:.3f} s: real-time factor {rtf:.2f}{verdict}, "
              f"{wall / n_steps * 1e6:.1f} us per step of the four FMUs, the whole run")
        print(f"  stepping alone: real-time factor {stepping['compiled']:.2f} "
              f"({1e3 / stepping['compiled']:.1f} us per step)")
        print(f"  the master's Python loop: real-time factor {rtf_python:.2f} whole run, "
              f"{stepping['python']:.2f} stepping")
        print(f"  {'FMU':26s} {'doStep':>9s} {'get':>8s} {'set':>8s}   (us per step, timed)")
        for n in names[label]:
            c = med[n]
            print(f"  {n:26s} {c['doStep'] * 1e6:9.1f} {c['get'] * 1e6:8.1f} {c['set'] * 1e6:8.1f}")
        print(f"  {'master loop, recording':26s} {rest * 1e6:9.1f}")
        figures["systems"][label] = {
            "ssd": shown(ssds[labels.index(label)]),
            "fmus": fmus[label], "real_time_factor": rtf, "wall_s": wall,
            "real_time_factor_stepping": stepping["compiled"], "python_loop_real_time_factor": rtf_python,
            "python_loop_real_time_factor_stepping": stepping["python"], "us_per_step": wall / n_steps * 1e6,
            "per_fmu_us": {n: {k: v * 1e6 for k, v in med[n].items()} for n in names[label]},
            "master_rest_us": rest * 1e6}
    ran = [label for label in labels if label not in skipped]
    if len(ran) >= 2:
        first = figures["systems"][ran[0]]
        print()
        for label in ran[1:]:
            other = figures["systems"][label]
            print(f"{label} against {ran[0]}: real-time factor {other['real_time_factor']:.2f} vs "
                  f"{first['real_time_factor']:.2f} = {other['real_time_factor'] / first['real_time_factor']:.2f}x "
                  f"(stepping {other['real_time_factor_stepping'] / first['real_time_factor_stepping']:.2f}x)")
    print()
    for key, us in floor_us.items():
        print(f"floor: the {floors[key][2]} alone in the harness, {us:.1f} us per step (all in)")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1), encoding="utf-8")
    return 0 if ran else 1


if __name__ == "__main__":
    from sim_harness.cosim.process import run_then_exit

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    run_then_exit(main)

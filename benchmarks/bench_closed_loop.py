"""The closed loop of systems/sbw_hil.ssd (four FMUs, 1 ms, Gauss-Seidel): real-time factor and
where each step's time goes, through the harness.

    .venv/bin/python benchmarks/bench_closed_loop.py [--seconds 5] [--repeats 5] [--json FILE]

Runs the double lane change of ``scenarios/evaluation/dlc_mu08.toml`` (its record list) for
``--seconds`` simulated, ``--repeats`` times, in one process on the built FMUs (``make fmus``):

- real-time factor = simulated / wall time of the whole run (instantiating, initialising,
  stepping, recording, freeing the FMUs), median over the repeats (goal of issue 7: >= 20), and
  of the stepping alone: (simulated - a tenth of it) / (the difference of the two runs' medians);
  the same for the master's Python loop (``SBW_MASTER_LOOP=python``), interleaved, for comparison;
- per FMU, the median cost per step of ``fmi2DoStep`` and of the harness's batched
  ``fmi2Get*``/``fmi2Set*`` calls on it (timed by wrapping the FMI functions the master binds:
  the wrapping itself adds about 0.3 us per call, and the wrapped functions make the master use
  its Python loop), and the rest (the Python loop, recording);
- the floor: a trivial pythonfmu FMU (the estimator's interface, outputs copied from inputs:
  ``bench_estimator_fmu.PASS_THROUGH``) stepped alone by the same harness.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import textwrap
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> int:
    from bench_estimator_fmu import PASS_THROUGH

    from fmu_src.build import build_fmu
    from sim_harness.cosim import instances
    from sim_harness.cosim.master import Component, simulate, simulate_system
    from sim_harness.cosim.ssp import load_system
    from sim_harness.cosim.stepping import LOOP_ENV
    from sim_harness.studies.scenario import load_scenario

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    args = parser.parse_args(argv)

    # built before any FMU is loaded in this process (pythonfmu's build does not like loaded FMUs)
    floor_dir = tempfile.TemporaryDirectory()
    script = Path(floor_dir.name) / "pass_through.py"
    script.write_text(textwrap.dedent(PASS_THROUGH), encoding="utf-8")
    trivial = build_fmu(script, Path(floor_dir.name) / "fmus")

    costs: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    instance_init, buffer_init = instances.Instance.__init__, instances.Buffer.__init__

    def timed(function, name: str, what: str):
        """``function`` (an FMI function the master calls), adding its time to ``costs``."""
        totals = costs[name]

        def call(*args):
            t0 = time.perf_counter()
            status = function(*args)
            totals[what] += time.perf_counter() - t0
            return status

        return call

    def timed_instance_init(self, *args, **kwargs):
        instance_init(self, *args, **kwargs)
        self.do_step = timed(self.do_step, self.name, "doStep")

    def timed_buffer_init(self, inst, typ, refs):
        buffer_init(self, inst, typ, refs)
        self.get_fn = timed(self.get_fn, inst.name, "get")
        self.set_fn = timed(self.set_fn, inst.name, "set")

    scenario = load_scenario(ROOT / "scenarios" / "evaluation" / "dlc_mu08.toml")
    n_steps = round(args.seconds / scenario.step_size)
    short = args.seconds / 10.0
    walls: dict[tuple[str, float], list[float]] = defaultdict(list)
    breakdown = []
    with load_system(scenario.system) as system:
        def run(seconds: float = args.seconds) -> float:
            t0 = time.perf_counter()
            result = simulate_system(system, seconds, scenario.step_size, record=list(scenario.record),
                                     parameters=scenario.overrides)
            assert result.complete, result.error
            return time.perf_counter() - t0

        run()  # warm: extraction, imports
        for _ in range(args.repeats):
            for loop in ("compiled", "python"):
                os.environ[LOOP_ENV] = loop
                for seconds in (args.seconds, short):
                    walls[loop, seconds].append(run(seconds))
        os.environ.pop(LOOP_ENV, None)
        # the master binds the FMI functions when it builds its instances and buffers: wrap them there
        instances.Instance.__init__, instances.Buffer.__init__ = timed_instance_init, timed_buffer_init
        try:
            for _ in range(args.repeats):
                costs.clear()
                total = run()
                per = {n: {k: v / n_steps for k, v in c.items()} for n, c in costs.items()}
                per["(master loop, recording)"] = {"rest": total / n_steps - sum(sum(c.values()) for c in per.values())}
                breakdown.append(per)
        finally:
            instances.Instance.__init__, instances.Buffer.__init__ = instance_init, buffer_init
        names = [c.name for c in system.components]

    record = ["trivial.torque_fusion"]
    simulate([Component("trivial", trivial)], [], 0.2, 1e-3, record)
    trivial_walls = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        simulate([Component("trivial", trivial)], [], args.seconds, 1e-3, record)
        trivial_walls.append(time.perf_counter() - t0)

    med_wall = {key: statistics.median(v) for key, v in walls.items()}
    wall = med_wall["compiled", args.seconds]
    rtf = args.seconds / wall
    stepping = {loop: (args.seconds - short) / (med_wall[loop, args.seconds] - med_wall[loop, short])
                for loop in ("compiled", "python")}
    rtf_python = args.seconds / med_wall["python", args.seconds]
    med = {n: {k: statistics.median(b[n].get(k, 0.0) for b in breakdown) for k in ("doStep", "get", "set")}
           for n in names}
    rest = statistics.median(b["(master loop, recording)"]["rest"] for b in breakdown)
    trivial_step = statistics.median(trivial_walls) / n_steps
    print(f"closed loop, systems/sbw_hil.ssd, {args.seconds:g} s of dlc_mu08 at 1 ms, medians of {args.repeats}")
    print(f"  wall {wall:.3f} s: real-time factor {rtf:.2f} (goal >= 20: {'met' if rtf >= 20 else 'NOT met'}), "
          f"{wall / n_steps * 1e6:.1f} us per step of the four FMUs, the whole run")
    print(f"  stepping alone: real-time factor {stepping['compiled']:.2f} "
          f"({1e3 / stepping['compiled']:.1f} us per step)")
    print(f"  the master's Python loop: real-time factor {rtf_python:.2f} whole run, {stepping['python']:.2f} stepping")
    print(f"  {'FMU':26s} {'doStep':>9s} {'get':>8s} {'set':>8s}   (us per step, timed)")
    for n in names:
        c = med[n]
        print(f"  {n:26s} {c['doStep'] * 1e6:9.1f} {c['get'] * 1e6:8.1f} {c['set'] * 1e6:8.1f}")
    print(f"  {'master loop, recording':26s} {rest * 1e6:9.1f}")
    print(f"  floor: a trivial pythonfmu FMU alone in the harness, {trivial_step * 1e6:.1f} us per step (all in)")
    if args.json:
        args.json.write_text(json.dumps({"real_time_factor": rtf, "wall_s": wall, "simulated_s": args.seconds,
                                         "real_time_factor_stepping": stepping["compiled"],
                                         "python_loop_real_time_factor": rtf_python,
                                         "python_loop_real_time_factor_stepping": stepping["python"],
                                         "us_per_step": wall / n_steps * 1e6,
                                         "per_fmu_us": {n: {k: v * 1e6 for k, v in med[n].items()} for n in names},
                                         "master_rest_us": rest * 1e6, "trivial_fmu_us_per_step": trivial_step * 1e6},
                                        indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    from sim_harness.cosim.process import run_then_exit

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    run_then_exit(main)

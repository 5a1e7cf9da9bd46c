"""Cost of one doStep of SbwTorqueEstimator.fmu against a trivial FMU, and where the time goes.

    .venv/bin/python benchmarks/bench_estimator_fmu.py [--steps 1000] [--repeats 15]

Both FMUs are built afresh (``fmu_src.build.build_fmu``) into a temporary folder:

- ``SbwTorqueEstimator.fmu`` from ``fmu_src/sbw_torque_estimator.py``;
- ``PassThrough.fmu``, the baseline: an :class:`~fmu_src.slave_base.SbwSlave` with the estimator's
  six inputs and eight outputs whose step only copies inputs to outputs, so the two differ by
  the estimator's model and nothing else of the FMI path (fmpy's ctypes call, the C shim,
  pythonfmu's C++ wrapper, the base class's checks).

Each is instantiated in this process (fmpy), initialised with its defaults and stepped with 1 ms
steps on the same plausible, varying measurements (20 m/s, a 1 Hz steer sine, so the DR, the DO
and the Kalman fusion all run). The inputs are set before every step (outside the timing) and
each ``fmi2DoStep`` call is timed alone. A block is ``--steps`` steps of one FMU; the blocks of
the two FMUs alternate, ``--repeats`` times, and the figure is the median over the blocks of
each block's median step. The goal: the estimator's step costs at most 4x the trivial one's.

Then the package alone: ``sbw_estimator.estimator.FusionEstimator.step`` on the same samples
(median per step, same blocks), and a cProfile summary of it (top 10 by cumulative time) for
the package's author. The process hosted pythonfmu FMUs, so it leaves through
:func:`sim_harness.cosim.process.exit_now`.
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import io
import math
import pstats
import statistics
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import fmpy  # noqa: E402
from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference  # noqa: E402

from fmu_src.build import FMU_SRC, build_fmu  # noqa: E402
from sbw_estimator.estimator import FusionEstimator  # noqa: E402
from sim_harness.cosim.master import make_callbacks  # noqa: E402
from sim_harness.cosim.process import run_then_exit  # noqa: E402

H = 1e-3
GOAL = 4.0  # estimator doStep / trivial doStep, at most
INPUTS = ("steer_angle", "vehicle_speed", "yaw_rate", "lateral_accel", "motor_current", "rack_position")

PASS_THROUGH = '''
"""Benchmark baseline: the estimator's interface, the outputs copied from the inputs."""

from pythonfmu.default_experiment import DefaultExperiment

from fmu_src.slave_base import SbwSlave


class PassThrough(SbwSlave):
    """Six inputs, eight outputs, no model."""

    description = "pass-through with the interface of SbwTorqueEstimator (benchmark baseline)"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=1e-3)

    def define_variables(self) -> None:
        for name, unit in (("steer_angle", "rad"), ("vehicle_speed", "m/s"), ("yaw_rate", "rad/s"),
                           ("lateral_accel", "m/s2"), ("motor_current", "A"), ("rack_position", "m")):
            self.add_input(name, 0.0, unit, name)
        for name, unit in (("torque_dr", "N.m"), ("torque_do", "N.m"), ("torque_fusion", "N.m"),
                           ("keq", "N/rad"), ("delta_e", "rad")):
            self.add_output(name, 0.0, unit, name)
        for name in ("saturation_active", "input_fault", "model_active"):
            self.add_output(name, False, "-", name)

    def initialize_model(self) -> None:
        pass

    def step_model(self, current_time: float, step_size: float) -> None:
        self.torque_dr = self.motor_current
        self.torque_do = self.rack_position
        self.torque_fusion = self.steer_angle
        self.keq = self.lateral_accel
        self.delta_e = self.steer_angle
        self.saturation_active = self.yaw_rate > 0.0
        self.input_fault = False
        self.model_active = self.vehicle_speed > 2.0
'''


def samples(n: int) -> list[tuple[float, ...]]:
    """Plausible measurements of step n (the order of INPUTS): 20 m/s, 1 Hz steer sine."""
    t = n * H
    s, c = math.sin(2.0 * math.pi * t), math.cos(2.0 * math.pi * t)
    delta = 0.03 * s
    return (delta, 20.0 + 0.1 * c, 0.15 * math.sin(2.0 * math.pi * t - 0.2), 3.0 * math.sin(2.0 * math.pi * t - 0.3),
            12.0 * s + 0.3 * math.sin(377.0 * t), 0.135 * delta)


class SteppedFmu:
    """One instance in this process, stepped through the raw ctypes functions (as the master)."""

    def __init__(self, path: Path, name: str) -> None:
        md = fmpy.read_model_description(str(path))
        self.name = name
        self.logs: list[str] = []
        self.callbacks = make_callbacks(lambda *args: self.logs.append(args[-1].decode(errors="replace")))
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(path)),
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=False)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        refs = {v.name: v.valueReference for v in md.modelVariables}
        self.vr = (fmi2ValueReference * len(INPUTS))(*(refs[n] for n in INPUTS))
        self.values = (fmi2Real * len(INPUTS))()
        self.out_vr = (fmi2ValueReference * 1)(refs["torque_fusion"])
        self.out = (fmi2Real * 1)()
        self.set_real = self.fmu._functions["fmi2SetReal"]
        self.get_real = self.fmu._functions["fmi2GetReal"]
        self.do_step = self.fmu._functions["fmi2DoStep"]
        self.n = 0

    def block(self, inputs: list[tuple[float, ...]]) -> float:
        """Step once per sample; return the median wall time of one fmi2DoStep, s."""
        component, clock = self.fmu.component, time.perf_counter
        times = []
        for sample in inputs:
            self.values[:] = sample
            if self.set_real(component, self.vr, len(INPUTS), self.values) > 1:
                raise RuntimeError(f"{self.name}: fmi2SetReal failed: {self.logs[-3:]}")
            t0 = clock()
            status = self.do_step(component, self.n * H, H, 1)
            times.append(clock() - t0)
            if status > 1:
                raise RuntimeError(f"{self.name}: fmi2DoStep failed: {self.logs[-3:]}")
            self.n += 1
        self.get_real(component, self.out_vr, 1, self.out)
        if not math.isfinite(self.out[0]):
            raise RuntimeError(f"{self.name}: torque_fusion = {self.out[0]}")
        return statistics.median(times)

    def free(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def pure_block(estimator: FusionEstimator, inputs: list[tuple[float, ...]]) -> float:
    """The median wall time of one FusionEstimator.step, s."""
    clock, times = time.perf_counter, []
    for sample in inputs:
        t0 = clock()
        estimator.step(H, *sample)
        times.append(clock() - t0)
    return statistics.median(times)


def profile_summary(steps: int) -> str:
    """cProfile of ``steps`` FusionEstimator.step calls: the top 10 by cumulative time."""
    estimator, inputs = FusionEstimator(), [samples(n) for n in range(steps)]
    profiler = cProfile.Profile()
    profiler.enable()
    for sample in inputs:
        estimator.step(H, *sample)
    profiler.disable()
    text = io.StringIO()
    pstats.Stats(profiler, stream=text).strip_dirs().sort_stats("cumulative").print_stats(10)
    lines = text.getvalue().strip().splitlines()
    start = next(i for i, line in enumerate(lines) if "function calls" in line)
    return "\n".join("  " + line for line in lines[start:] if line.strip())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=1000, help="steps per block (default 1000)")
    parser.add_argument("--repeats", type=int, default=15, help="blocks per contender (default 15)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures (us per doStep)")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be >= 1")

    with tempfile.TemporaryDirectory(prefix="sbw_bench_fmu_") as tmp:
        tmp = Path(tmp)
        script = tmp / "pass_through.py"
        script.write_text(textwrap.dedent(PASS_THROUGH), encoding="utf-8")
        built = time.perf_counter()
        estimator_fmu = build_fmu(FMU_SRC / "sbw_torque_estimator.py", tmp / "fmus")
        trivial_fmu = build_fmu(script, tmp / "fmus")
        built = time.perf_counter() - built
        fmus = {"SbwTorqueEstimator.fmu": SteppedFmu(estimator_fmu, "estimator"),
                "PassThrough.fmu (trivial)": SteppedFmu(trivial_fmu, "trivial")}
        pure = FusionEstimator()
        medians: dict[str, list[float]] = {name: [] for name in (*fmus, "FusionEstimator.step (in-process)")}
        wall = time.perf_counter()
        for repeat in range(args.repeats):
            first = repeat * args.steps
            inputs = [samples(n) for n in range(first, first + args.steps)]
            order = list(fmus.items()) if repeat % 2 == 0 else list(reversed(fmus.items()))
            for name, fmu in order:
                gc.collect()
                medians[name].append(fmu.block(inputs))
            gc.collect()
            medians["FusionEstimator.step (in-process)"].append(pure_block(pure, inputs))
        wall = time.perf_counter() - wall
        for fmu in fmus.values():
            fmu.free()

    figures = {name: statistics.median(values) for name, values in medians.items()}
    spread = {name: (min(values), max(values)) for name, values in medians.items()}
    print(f"SbwTorqueEstimator.fmu doStep cost; Python {sys.version.split()[0]}, fmpy {fmpy.__version__}; "
          f"FMUs built in {built:.1f} s")
    print(f"{args.repeats} interleaved blocks of {args.steps} steps of {H * 1e3:g} ms per contender "
          f"({wall:.1f} s); median over blocks of each block's median step\n")
    print(f"  {'contender':36s} {'median':>10s} {'blocks: min .. max':>24s}")
    for name, value in figures.items():
        low, high = spread[name]
        print(f"  {name:36s} {value * 1e6:7.1f} us {low * 1e6:11.1f} .. {high * 1e6:7.1f} us")
    est, trivial = figures["SbwTorqueEstimator.fmu"], figures["PassThrough.fmu (trivial)"]
    step = figures["FusionEstimator.step (in-process)"]
    ratio = est / trivial
    print(f"\n  estimator / trivial doStep: {ratio:.2f}x   goal <= {GOAL:g}x: {'met' if ratio <= GOAL else 'NOT met'}")
    print(f"  of the estimator's doStep: {step * 1e6:.1f} us in FusionEstimator.step, "
          f"{(est - step) * 1e6:.1f} us FMI path (the trivial FMU's whole step: {trivial * 1e6:.1f} us)")
    if args.json:
        import json

        args.json.write_text(json.dumps({"us_per_do_step": {k: v * 1e6 for k, v in figures.items()},
                                         "estimator_over_trivial": ratio}, indent=1), encoding="utf-8")
    profiled = 5000
    print(f"\ncProfile of {profiled} FusionEstimator.step calls (top 10 by cumulative time; the profiler "
          "inflates small calls):")
    print(profile_summary(profiled))
    return 0


if __name__ == "__main__":
    run_then_exit(main)

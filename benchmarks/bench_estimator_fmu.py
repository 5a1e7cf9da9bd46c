"""Cost of one doStep of the estimator FMUs (the native C port and the pythonfmu product) against
trivial FMUs, all through one timing harness, and where the Python estimator's time goes.

    .venv/bin/python benchmarks/bench_estimator_fmu.py [--steps 20000] [--repeats 15] [--native FMU]

The contenders, each instantiated in this process (fmpy), initialised with its defaults and
stepped with 1 ms steps:

- ``SbwTorqueEstimatorNative.fmu``, the estimator's C99 port, from ``build/fmus/`` (or
  ``--native``); its rows are skipped, with a message, while it is not built;
- ``SbwTorqueEstimator.fmu``, the product (pythonfmu), built afresh from
  ``fmu_src/models/sbw_torque_estimator.py`` (``fmu_src.builder.python_fmus.build_fmu``);
- ``PlainPassThrough.fmu``, the trivial FMU: a plain ``pythonfmu.Fmi2Slave`` with one Real input
  and one Real output (``y = u``), no project base class, built by pythonfmu's own ``FmuBuilder``
  (no project shim) from ``benchmarks/fmus/plain_passthrough.py``: the floor of a pythonfmu doStep;
- ``PassThrough.fmu``, the SbwSlave pass-through: an :class:`~fmu_src.runtime.slave_base.SbwSlave` with
  the estimator's six inputs and eight outputs whose step only copies inputs to outputs (built as
  the product is, shim included), so that it and the product differ by the model and nothing else.

The inputs are plausible, varying measurements (20 m/s, a 1 Hz steer sine, so the DR, the DO and
the Kalman fusion all run), one row per step; the plain FMU's one input gets the steer angle.
Each timing is a block of ``--steps`` steps of one FMU:

- ``C loop``: ``benchmarks/do_step_loop.c``, compiled here and loaded with ctypes, gets the FMU's
  ``fmi2DoStep`` and ``fmi2SetReal`` pointers and the component and makes the calls itself
  between two ``clock_gettime(CLOCK_MONOTONIC)`` reads: no ctypes call per step, so that a
  sub-microsecond doStep is not hidden under ctypes' overhead (larger per call than such a
  doStep). ctypes releases the GIL for the loop, as fmpy and the harness's compiled loop do, and
  the pythonfmu FMUs run in this interpreter, as fmpy hosts them. The figures:

  - set inputs + doStep: ``fmi2SetReal`` of all the FMU's inputs, then ``fmi2DoStep``, per step
    (a master's step without the get), block time / steps;
  - doStep alone, by difference: that, less a block of the same ``fmi2SetReal`` calls alone
    (measured right after it);
  - doStep alone, each call timed: the inputs set before every step outside the timing, each
    doStep timed between two clock reads; the median per call, less the median cost of the two
    clock reads (measured apart); it leaves out the rare long calls (a preemption, an interrupt)
    that the block figures include;
  - doStep alone, inputs held: ``--steps`` doSteps on the inputs of the block's first step, block
    time / steps (no master does this; shown because a model's cost may change when its
    inputs stop moving);

- ``ctypes``: the calls made from a Python loop through ctypes prototypes of plain pointers (as
  the harness binds them): set + doStep (block time / steps), and doStep alone, each call timed
  by ``time.perf_counter`` with the inputs set before it (median per call: the figure the 4x
  goal was set on).

The blocks of the contenders alternate (the order rotates with the repeat), ``--repeats``
times; each figure is the median over the blocks. The goals: the native doStep at most 1 us and
at most 0.25x the plain pythonfmu FMU's (judged on the C loop's doStep alone, each call timed,
and shown for every C-loop figure); the product's doStep at most 4x the SbwSlave pass-through's
(judged as it was set: ctypes, each call timed).

Then the package alone: ``sbw_estimator.estimator.FusionEstimator.step`` on the same samples
(median per step), and a cProfile summary of it (top 10 by cumulative time) for the package's
author. The process hosted pythonfmu FMUs, so it leaves through
:func:`sim_harness.cosim.process.exit_now`.
"""

from __future__ import annotations

import argparse
import cProfile
import ctypes
import gc
import io
import json
import math
import pstats
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import fmpy  # noqa: E402
import numpy as np  # noqa: E402
from fmpy.fmi2 import FMU2Slave, fmi2Real, fmi2ValueReference  # noqa: E402

from fmu_src.builder.python_fmus import FMU_SRC, build_fmu  # noqa: E402
from sbw_estimator.estimator import FusionEstimator  # noqa: E402
from sim_harness.cosim.master import make_callbacks  # noqa: E402
from sim_harness.cosim.process import run_then_exit  # noqa: E402

H = 1e-3
GOAL = 4.0  # pythonfmu estimator doStep / SbwSlave pass-through doStep, at most
NATIVE_GOAL_NS = 1000.0  # native doStep, at most
NATIVE_GOAL_RATIO = 0.25  # native doStep / plain pythonfmu doStep, at most
INPUTS = ("steer_angle", "vehicle_speed", "yaw_rate", "lateral_accel", "motor_current", "rack_position")
NATIVE_FMU = ROOT / "build" / "fmus" / "SbwTorqueEstimatorNative.fmu"
PLAIN_SCRIPT = HERE / "fmus" / "plain_passthrough.py"
LOOP_SOURCE = HERE / "do_step_loop.c"

#: contender key -> label (the order of the tables)
CONTENDERS = {
    "native": "SbwTorqueEstimatorNative.fmu (C)",
    "estimator": "SbwTorqueEstimator.fmu (pythonfmu)",
    "plain": "PlainPassThrough.fmu (trivial: plain pythonfmu, 1 in, 1 out)",
    "sbwslave": "PassThrough.fmu (SbwSlave pass-through, 6 in, 8 out)",
}
#: figure key -> label (the order of the tables)
MODES = {
    "c_set_do_step": "C loop: set inputs + doStep, block time / steps",
    "c_do_step_diff": "C loop: doStep alone, (set + doStep) - set alone, blocks",
    "c_do_step_each": "C loop: doStep alone, each call timed, median",
    "c_do_step_held": "C loop: doStep alone, inputs held, block time / steps",
    "py_set_do_step": "ctypes: set inputs + doStep, block time / steps",
    "py_do_step_each": "ctypes: doStep alone, each call timed, median",
}
#: the timings run, in this order (c_set_do_step also gives c_set and c_do_step_diff)
TIMINGS = ("c_set_do_step", "c_do_step_each", "c_do_step_held", "py_set_do_step", "py_do_step_each")
C_MODES = ("c_set_do_step", "c_do_step_diff", "c_do_step_each", "c_do_step_held")
#: the figure the native goals are judged on
GOAL_MODE = "c_do_step_each"
PYTHON_STEP = "FusionEstimator.step (in-process, each call timed, median)"

PASS_THROUGH = '''
"""Benchmark baseline: the estimator's interface, the outputs copied from the inputs."""

from pythonfmu.default_experiment import DefaultExperiment

from fmu_src.runtime.slave_base import SbwSlave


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

# The FMI functions declared with plain pointers, as the harness binds them (sim_harness.cosim.instances).
_GET_SET = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p)
_DO_STEP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)


def samples(n: int) -> tuple[float, ...]:
    """Plausible measurements of step n (the order of INPUTS): 20 m/s, 1 Hz steer sine."""
    t = n * H
    s, c = math.sin(2.0 * math.pi * t), math.cos(2.0 * math.pi * t)
    delta = 0.03 * s
    return (delta, 20.0 + 0.1 * c, 0.15 * math.sin(2.0 * math.pi * t - 0.2), 3.0 * math.sin(2.0 * math.pi * t - 0.3),
            12.0 * s + 0.3 * math.sin(377.0 * t), 0.135 * delta)


def build_plain_fmu(dest_dir: Path) -> Path:
    """``PlainPassThrough.fmu`` from ``benchmarks/fmus/plain_passthrough.py``, by pythonfmu's own
    builder (no project base class, no shim), into ``dest_dir``. Build it before any pythonfmu
    FMU is loaded in the process."""
    from pythonfmu import FmuBuilder

    dest_dir.mkdir(parents=True, exist_ok=True)
    path = list(sys.path)
    try:
        return Path(FmuBuilder.build_FMU(PLAIN_SCRIPT, dest=dest_dir))
    finally:
        sys.path[:] = path  # pythonfmu leaves the script's folder on sys.path
        sys.modules.pop(PLAIN_SCRIPT.stem, None)


def build_pass_through_fmu(dest_dir: Path) -> Path:
    """``PassThrough.fmu`` (:data:`PASS_THROUGH`, an SbwSlave) into ``dest_dir``, as the product is built."""
    script = dest_dir / "pass_through.py"
    dest_dir.mkdir(parents=True, exist_ok=True)
    script.write_text(textwrap.dedent(PASS_THROUGH), encoding="utf-8")
    return build_fmu(script, dest_dir / "fmus")


def compile_loop(dest_dir: Path) -> tuple[ctypes.CDLL | None, str]:
    """``do_step_loop.c`` compiled into ``dest_dir`` and loaded (CDLL: the GIL is released during
    a call); ``(None, why)`` without a C compiler."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        return None, "no C compiler (gcc or cc) on PATH: the C-loop rows are skipped"
    lib = dest_dir / "do_step_loop.so"
    done = subprocess.run([cc, "-O2", "-std=c99", "-shared", "-fPIC", "-o", str(lib), str(LOOP_SOURCE)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        return None, f"compiling {LOOP_SOURCE.name} failed: {done.stderr.strip()[-500:]}"
    loop = ctypes.CDLL(str(lib))
    i64p, longp = ctypes.POINTER(ctypes.c_int64), ctypes.POINTER(ctypes.c_long)
    loop.sbw_loop_do_step.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double, ctypes.c_double,
                                      ctypes.c_long, i64p, longp]
    loop.sbw_loop_set_do_step.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                                          ctypes.c_size_t, ctypes.c_void_p, ctypes.c_double, ctypes.c_double,
                                          ctypes.c_long, i64p, longp]
    loop.sbw_loop_set.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t,
                                  ctypes.c_void_p, ctypes.c_long, i64p, longp]
    loop.sbw_loop_set_do_step_each.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                                               ctypes.c_size_t, ctypes.c_void_p, ctypes.c_double, ctypes.c_double,
                                               ctypes.c_long, ctypes.c_void_p, longp]
    loop.sbw_clock_pair_ns.argtypes = [ctypes.c_long, ctypes.c_void_p]
    loop.sbw_clock_pair_ns.restype = None
    for name in ("sbw_loop_do_step", "sbw_loop_set_do_step", "sbw_loop_set", "sbw_loop_set_do_step_each"):
        getattr(loop, name).restype = ctypes.c_int
    return loop, ""


def clock_pair_ns(loop: ctypes.CDLL, n: int = 20000) -> float:
    """The median cost of two back-to-back clock_gettime reads in the C loop, ns."""
    out = np.zeros(n, dtype=np.int64)
    loop.sbw_clock_pair_ns(n, out.ctypes.data)
    return float(np.median(out))


class SteppedFmu:
    """One instance in this process, stepped through its raw FMI functions (as a master would)."""

    def __init__(self, path: Path, name: str, inputs: tuple[str, ...], output: str) -> None:
        md = fmpy.read_model_description(str(path))
        self.name = name
        self.md = md
        self.logs: list[str] = []
        self.callbacks = make_callbacks(lambda *args: self.logs.append(args[-1].decode(errors="replace")))
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(path)),
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=False)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.refs = {v.name: v.valueReference for v in md.modelVariables}
        self.n_in = len(inputs)
        self.vr = (fmi2ValueReference * self.n_in)(*(self.refs[n] for n in inputs))
        self.values = (fmi2Real * self.n_in)()
        self.out_vr = (fmi2ValueReference * 1)(self.refs[output])
        self.out = (fmi2Real * 1)()
        self.output = output
        functions = self.fmu._functions
        self.do_step_ptr = ctypes.cast(functions["fmi2DoStep"], ctypes.c_void_p).value
        self.set_real_ptr = ctypes.cast(functions["fmi2SetReal"], ctypes.c_void_p).value
        self.get_real = functions["fmi2GetReal"]
        self.do_step = _DO_STEP(self.do_step_ptr)
        self.set_real = _GET_SET(self.set_real_ptr)
        self.component = self.fmu.component
        self.n = 0  # steps made: the next step starts at n H

    def _check(self, status: int, done: int, steps: int, what: str) -> None:
        if status > 1 or done != steps:
            raise RuntimeError(f"{self.name}: {what} failed (status {status} after {done} of {steps} steps): "
                               f"{self.logs[-3:]}")

    def _check_output(self) -> None:
        self.get_real(self.component, self.out_vr, 1, self.out)
        if not math.isfinite(self.out[0]):
            raise RuntimeError(f"{self.name}: {self.output} = {self.out[0]}")

    def block(self, timing: str, inputs: np.ndarray, loop: ctypes.CDLL | None, clock_ns: float) -> dict[str, float]:
        """``len(inputs)`` steps timed as ``timing`` (one of TIMINGS); returns seconds per call
        by figure (a key of MODES).

        ``inputs``: C-contiguous float64, one row per step, one column per input of this FMU."""
        steps = len(inputs)
        t0 = self.n * H
        elapsed, done = ctypes.c_int64(0), ctypes.c_long(0)
        vr, n_in, rows = ctypes.addressof(self.vr), self.n_in, inputs.ctypes.data
        self.values[:] = inputs[0].tolist()
        self.set_real(self.component, vr, n_in, ctypes.addressof(self.values))
        if timing == "c_set_do_step":
            status = loop.sbw_loop_set_do_step(self.do_step_ptr, self.set_real_ptr, self.component, vr, n_in, rows,
                                               t0, H, steps, elapsed, done)
            self._check(status, done.value, steps, "fmi2SetReal + fmi2DoStep (C loop)")
            both = elapsed.value * 1e-9 / steps
            status = loop.sbw_loop_set(self.set_real_ptr, self.component, vr, n_in, rows, steps, elapsed, done)
            self._check(status, done.value, steps, "fmi2SetReal alone (C loop)")
            alone = elapsed.value * 1e-9 / steps
            per = {"c_set_do_step": both, "c_set": alone, "c_do_step_diff": both - alone}
        elif timing == "c_do_step_each":
            each = np.zeros(steps, dtype=np.int64)
            status = loop.sbw_loop_set_do_step_each(self.do_step_ptr, self.set_real_ptr, self.component, vr, n_in,
                                                    rows, t0, H, steps, each.ctypes.data, done)
            self._check(status, done.value, steps, "fmi2DoStep (C loop, each timed)")
            per = {timing: max(float(np.median(each)) - clock_ns, 0.0) * 1e-9}
        elif timing == "c_do_step_held":
            status = loop.sbw_loop_do_step(self.do_step_ptr, self.component, t0, H, steps, elapsed, done)
            self._check(status, done.value, steps, "fmi2DoStep (C loop, inputs held)")
            per = {timing: elapsed.value * 1e-9 / steps}
        elif timing == "py_set_do_step":
            do_step, set_real, component = self.do_step, self.set_real, self.component
            addresses = [rows + k * inputs.strides[0] for k in range(steps)]
            worst = 0
            start = time.perf_counter()
            for k in range(steps):
                status = set_real(component, vr, n_in, addresses[k])
                if status > worst:
                    worst = status
                status = do_step(component, t0 + k * H, H, 1)
                if status > worst:
                    worst = status
            per = {timing: (time.perf_counter() - start) / steps}
            self._check(worst, steps, steps, "fmi2SetReal + fmi2DoStep (ctypes)")
        elif timing == "py_do_step_each":
            do_step, set_real, component, clock = self.do_step, self.set_real, self.component, time.perf_counter
            addresses = [rows + k * inputs.strides[0] for k in range(steps)]
            times = []
            worst = 0
            for k in range(steps):
                status = set_real(component, vr, n_in, addresses[k])
                if status > worst:
                    worst = status
                start = clock()
                status = do_step(component, t0 + k * H, H, 1)
                times.append(clock() - start)
                if status > worst:
                    worst = status
            per = {timing: statistics.median(times)}
            self._check(worst, steps, steps, "fmi2DoStep (ctypes)")
        else:
            raise ValueError(timing)
        self.n += steps
        self._check_output()
        return per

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


def native_problem(path: Path, reference: Path) -> str | None:
    """Why the native FMU at ``path`` cannot be a contender (None: it can): missing, unreadable, or
    its inputs and outputs not those of the pythonfmu FMU ``reference`` (names and value references)."""
    shown = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
    if not path.is_file():
        return f"{shown} not found (the native FMU is not built yet)"
    try:
        md = fmpy.read_model_description(str(path))
    except Exception as exc:  # noqa: BLE001 - any unreadable FMU is reported, not fatal
        return f"{shown}: unreadable modelDescription ({exc})"
    if md.coSimulation is None:
        return f"{shown}: not a co-simulation FMU"
    ref = fmpy.read_model_description(str(reference))
    ports = {(v.name, v.valueReference) for v in ref.modelVariables if v.causality in ("input", "output")}
    mine = {(v.name, v.valueReference) for v in md.modelVariables if v.causality in ("input", "output")}
    if ports - mine:
        return f"{shown}: inputs/outputs differ from SbwTorqueEstimator.fmu's: missing {sorted(ports - mine)}"
    return None


def verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=20000, help="steps per block (default 20000)")
    parser.add_argument("--repeats", type=int, default=15, help="blocks per contender and timing (default 15)")
    parser.add_argument("--native", type=Path, default=NATIVE_FMU,
                        help=f"the native estimator FMU (default {NATIVE_FMU.relative_to(ROOT)})")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be >= 1")

    skipped: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="sbw_bench_fmu_") as tmp:
        tmp = Path(tmp)
        built = time.perf_counter()
        # every pythonfmu build before any FMU is loaded in this process
        paths = {"estimator": build_fmu(FMU_SRC / "models" / "sbw_torque_estimator.py", tmp / "fmus"),
                 "plain": build_plain_fmu(tmp / "plain"),
                 "sbwslave": build_pass_through_fmu(tmp / "pass_through")}
        built = time.perf_counter() - built
        problem = native_problem(args.native, paths["estimator"])
        if problem:
            skipped["native"] = problem
        else:
            paths = {"native": args.native, **paths}
        loop, why = compile_loop(tmp)
        modes = [m for m in MODES if loop is not None or m not in C_MODES]
        timings = [t for t in TIMINGS if loop is not None or t not in C_MODES]
        clock_ns = clock_pair_ns(loop) if loop is not None else 0.0
        fmus = {key: SteppedFmu(paths[key], key, ("u",) if key == "plain" else INPUTS,
                                "y" if key == "plain" else "torque_fusion")
                for key in CONTENDERS if key in paths}
        pure = FusionEstimator()
        medians: dict[str, dict[str, list[float]]] = {m: {k: [] for k in fmus} for m in (*modes, "c_set")}
        pure_medians: list[float] = []
        wall = time.perf_counter()
        keys = list(fmus)
        for repeat in range(args.repeats):
            first = repeat * args.steps
            raw = [samples(n) for n in range(first, first + args.steps)]
            table = np.ascontiguousarray(raw, dtype=np.float64)
            column = np.ascontiguousarray(table[:, :1])
            shift = repeat % len(keys)
            order = keys[shift:] + keys[:shift]
            for timing in timings:
                for key in order:
                    gc.collect()
                    per = fmus[key].block(timing, column if key == "plain" else table, loop, clock_ns)
                    for mode, value in per.items():
                        medians[mode][key].append(value)
            gc.collect()
            pure_medians.append(pure_block(pure, raw))
        wall = time.perf_counter() - wall
        for fmu in fmus.values():
            fmu.free()

    medians = {m: by for m, by in medians.items() if all(by.values())}
    ns = {m: {k: statistics.median(v) * 1e9 for k, v in by.items()} for m, by in medians.items()}
    spread = {m: {k: (min(v) * 1e9, max(v) * 1e9) for k, v in by.items()} for m, by in medians.items()}
    pure_ns = statistics.median(pure_medians) * 1e9
    print(f"doStep cost per call, one harness for every FMU; Python {sys.version.split()[0]}, "
          f"fmpy {fmpy.__version__}; the pythonfmu FMUs built in {built:.1f} s")
    print(f"{args.repeats} interleaved blocks of {args.steps} steps of {H * 1e3:g} ms per contender and timing "
          f"({wall:.1f} s); the median over the blocks")
    if loop is None:
        print(f"  C loop: skipped: {why}")
    else:
        print(f"  (C loop, each call timed: less {clock_ns:.0f} ns, the median of two clock reads)")
        print("  (C loop, set alone: " + ", ".join(f"{CONTENDERS[k].split(' ')[0]} {v:.0f} ns"
                                                  for k, v in ns["c_set"].items()) + ")")
    for key, reason in skipped.items():
        print(f"  {CONTENDERS[key]}: skipped: {reason}")
    for mode in modes:
        print(f"\n  {MODES[mode]}")
        for key in fmus:
            low, high = spread[mode][key]
            print(f"    {CONTENDERS[key]:62s} {ns[mode][key]:9.0f} ns  (blocks {low:.0f} .. {high:.0f})")
    print(f"\n  {PYTHON_STEP}: {pure_ns:.0f} ns")

    figures: dict = {"steps": args.steps, "repeats": args.repeats, "modes": {m: MODES[m] for m in modes},
                     "contenders": {k: CONTENDERS[k] for k in fmus}, "skipped": {CONTENDERS[k]: r for k, r in
                                                                                  skipped.items()},
                     "ns_per_call": ns, "spread_ns": spread, "python_step_ns": pure_ns,
                     "clock_pair_ns": clock_ns if loop is not None else None}
    if loop is None:
        figures["skipped"]["C loop"] = why

    # the product against the SbwSlave pass-through: the goal as it was set (ctypes, each call timed)
    each = ns["py_do_step_each"]
    ratio = each["estimator"] / each["sbwslave"]
    figures["estimator_over_pass_through"] = ratio
    figures["estimator_over_plain"] = each["estimator"] / each["plain"]
    print(f"\n  SbwTorqueEstimator.fmu / SbwSlave pass-through doStep (ctypes, each call timed): {ratio:.2f}x   "
          f"goal <= {GOAL:g}x: {verdict(ratio <= GOAL)}")
    print(f"  SbwTorqueEstimator.fmu / plain pythonfmu doStep (same timing): {figures['estimator_over_plain']:.2f}x")
    print(f"  of the product's doStep: {pure_ns:.0f} ns in FusionEstimator.step, "
          f"{each['estimator'] - pure_ns:.0f} ns FMI path (the SbwSlave pass-through's whole step: "
          f"{each['sbwslave']:.0f} ns, the plain pythonfmu FMU's: {each['plain']:.0f} ns)")

    if "native" in fmus:
        native: dict = {"over_plain": {}, "ns": {}}
        print("\n  SbwTorqueEstimatorNative.fmu (C) against the plain pythonfmu FMU and the product:")
        for mode in modes:
            n, p, e = ns[mode]["native"], ns[mode]["plain"], ns[mode]["estimator"]
            native["ns"][mode], native["over_plain"][mode] = n, n / p
            if mode in C_MODES:
                met = "both goals met" if n <= NATIVE_GOAL_NS and n / p <= NATIVE_GOAL_RATIO else "goals NOT met"
            else:
                met = "with ctypes' overhead: the goals are for the C loop"
            print(f"    {MODES[mode]:56s} {n:7.0f} ns = {n / p:.3f}x plain ({p:.0f} ns), "
                  f"{e / n:.1f}x faster than the product; {met}")
        if "c_do_step_held" in modes and "c_do_step_each" in modes:
            held = ns["c_do_step_held"]["native"] / ns["c_do_step_each"]["native"]
            native["held_over_each"] = held
            print(f"  the native doStep with its inputs held costs {held:.2f}x its doStep on moving inputs "
                  "(each call timed)")
        goal_mode = GOAL_MODE if GOAL_MODE in modes else "py_do_step_each"
        n, r = native["ns"][goal_mode], native["over_plain"][goal_mode]
        native.update(goal_mode=goal_mode, do_step_ns=n, ratio=r, goal_ns_met=n <= NATIVE_GOAL_NS,
                      goal_ratio_met=r <= NATIVE_GOAL_RATIO)
        print(f"  goals ({MODES[goal_mode]}): doStep {n:.0f} ns <= {NATIVE_GOAL_NS:.0f} ns: "
              f"{verdict(n <= NATIVE_GOAL_NS)}; {r:.3f}x plain <= {NATIVE_GOAL_RATIO:g}x: "
              f"{verdict(r <= NATIVE_GOAL_RATIO)}")
        figures["native"] = native
    else:
        figures["native"] = {"skipped": skipped["native"]}
        print(f"\n  native goals: not measured ({skipped['native']})")

    if args.json:
        args.json.write_text(json.dumps(figures, indent=1), encoding="utf-8")
    profiled = 5000
    print(f"\ncProfile of {profiled} FusionEstimator.step calls (top 10 by cumulative time; the profiler "
          "inflates small calls):")
    print(profile_summary(profiled))
    return 0


if __name__ == "__main__":
    run_then_exit(main)

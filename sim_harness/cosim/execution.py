"""A run on instantiated FMUs (libcosim calls this the execution): the plan built once, the
initialisation, the algorithm's step program stepped in chunks (between two, interrupts and the
wall-time limit are acted on), and how the run ends, observed by the recorder.

How a run ends: at the stop time; at a call that returns more than fmi2Warning, which stops the
stepper at its operation, whose FMU and function give the error (the rows so far are kept); at
the wall-time limit; or when an fmi2DoStep returns fmi2Discard from an FMU whose
fmi2GetBooleanStatus(fmi2Terminated) is true, which ends the run cleanly: the rest of that step
up to the sample is made in Python, whichever stepper stopped, and the last sample is taken at
the stopped FMUs' fmi2LastSuccessfulTime (:meth:`Execution.finish_stopped_step`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated

from . import interrupts
from .algorithms import BY_NAME, Algorithm
from .instances import Instance, InstanceCallError
from .plan import ExecutionPlan, Grid, build_plan
from .recorder import Recorder
from .results import RunResult
from .stepping import Op, PythonStepper, StepProgram, stepper_for
from .system import Plan


def execute(components: Sequence[Any], instances: dict[str, Instance], system: Plan, grid: Grid, algorithm: str,
            log: list[str], deadline: float | None = None) -> RunResult:
    """Run ``components`` (in their stepping order) on their ``instances`` with ``algorithm``
    (a name of :data:`.algorithms.BY_NAME`) over ``grid``, until the stop time, a failure, an FMU
    that ends the simulation, or the wall-time ``deadline`` (``time.perf_counter``)."""
    algo = BY_NAME[algorithm]()
    plan = build_plan(components, instances, system, grid, algo.records_with_outputs(grid))
    return Execution(plan, algo, Recorder(plan), log, deadline).run()


def initialise(plan: ExecutionPlan, recorder: Recorder) -> None:
    """Initialisation, up to the first sample at the start time: per FMU in order
    fmi2SetupExperiment, its parameters, fmi2EnterInitializationMode; the connections propagated
    in Initialization Mode (where outputs may depend on inputs: in the listed order, once per FMU,
    so that a chain of any length, in any order, starts consistent); fmi2ExitInitializationMode;
    every output got and every connection transferred once more."""
    units = plan.units
    for unit in units:
        unit.inst.call("setupExperiment", startTime=plan.grid.t0)
        for v, value in unit.parameters:
            unit.inst.set(v, value)
        unit.inst.call("enterInitializationMode")
    for _ in units:
        for unit in units:
            if unit.copies:
                for src in unit.sources:
                    for b in units[src].outputs:
                        b.get()
                _transfer(unit)
    for unit in units:
        unit.inst.call("exitInitializationMode")
    for unit in units:
        for b in unit.outputs:
            b.get()
    for unit in units:
        _transfer(unit)
    recorder.simulation_initialized(plan.grid.t0)


def _transfer(unit) -> None:
    for c in unit.copies:
        c.make()
    for b in unit.inputs:
        b.set()


class _TimeoutError(Exception):
    pass


class Execution:
    """One run of ``plan`` by ``algorithm``, recorded by ``recorder``; :meth:`run` once."""

    #: steps per call of the stepper: between two, interrupts and the wall-time limit are acted on
    CHUNK, CHUNK_WITH_DEADLINE = 4096, 256

    def __init__(self, plan: ExecutionPlan, algorithm: Algorithm, recorder: Recorder, log: list[str],
                 deadline: float | None) -> None:
        self.plan, self.algorithm, self.recorder, self.log, self.deadline = plan, algorithm, recorder, log, deadline
        self.t = plan.grid.t0  # the start of the step under way (for the messages)
        self.stopped: dict | None = None  # how an FMU ended the run, else None

    def run(self) -> RunResult:
        """Initialise and step; the record, complete or with the error that stopped it."""
        phase, error = "initialisation", None
        try:
            initialise(self.plan, self.recorder)
            phase = "stepping"
            self.step_all(self.algorithm.program(self.plan, self.recorder))
        except _TimeoutError:
            error = f"timeout: the run took longer than its wall-time limit; stopped at t = {self.t:.9g} s"
        except FMICallException as exc:
            last = [m for m in self.log if m.startswith(("[ERROR]", "[FATAL]", "[DISCARD]"))]
            at = f"in the step from t = {self.t:.9g} s" if phase == "stepping" else "during initialisation"
            who = f"{exc.instance.name}: " if isinstance(exc, InstanceCallError) else ""
            error = f"{at}: {who}{exc}" + "".join(f" -- {m}" for m in last[-3:])
        return self.recorder.result(self.log, error, self.stopped)

    def step_all(self, program: StepProgram) -> None:
        """Every step of the grid by the stepper, in chunks (a Ctrl-C or SIGTERM that came during
        a chunk is acted on between two, never inside an FMU's code: :func:`.interrupts.check`)."""
        grid, stepper = self.plan.grid, stepper_for(program)
        interrupts.check()
        k = 0
        while k < grid.n_steps:
            end = min(grid.n_steps, k + (self.CHUNK if self.deadline is None else self.CHUNK_WITH_DEADLINE))
            k, i, status = stepper.run(k, end)
            self.t = grid.time(k)
            if status < 0:
                raise AssertionError(f"the record has {grid.rows} rows: too few for step {k}")
            if status > 1:
                if program.ops[i].kind == Op.DO_STEP and status == 2 and _asks_to_stop(program.instances[i]):
                    self.finish_stopped_step(program, k, i)
                    return
                raise program.failure(i, status)
            interrupts.check()
            if self.deadline is not None and time.perf_counter() > self.deadline:
                raise _TimeoutError

    def finish_stopped_step(self, program: StepProgram, k: int, i: int) -> None:
        """Step ``k`` after the fmi2DoStep of operation ``i`` stopped its FMU, the same for both
        steppers: the rest of the step up to the sample (:meth:`.PythonStepper.finish_step`), so
        the other FMUs complete the step as usual (in Gauss-Seidel those after it take their
        inputs, step and give their outputs; in Jacobi those after it step, then every FMU gives
        its outputs); a later fmi2DoStep that stops its FMU too joins the stopped ones; nothing
        after the sample (in Jacobi no connection transfers, so no input is set on a stopped FMU).
        Then the last sample, at the stopped FMUs' earliest fmi2LastSuccessfulTime (the end of
        the step if an FMU gives none within it)."""
        grid, names = self.plan.grid, [u.name for u in self.plan.units]
        ops = [i, *PythonStepper(program).finish_step(
            k, i, lambda j, status: status == 2 and _asks_to_stop(program.instances[j]))]
        stops = [program.units[j] for j in ops]
        t_k, t_next = grid.time(k), grid.time(k + 1)
        t_stop, first = min((_last_successful_time(self.plan.units[j].inst, t_k, t_next), j) for j in stops)
        if not self.recorder.step_complete(t_stop):
            raise AssertionError(f"the record has {grid.rows} rows: too few for the stop in step {k}")
        self.stopped = {"component": names[first], "time": t_stop,
                        "components": [names[j] for j in sorted(stops)],
                        "message": f"stopped by the FMU at t = {t_stop:.9g} s: {names[first]} asked to end the "
                                   f"simulation in the step from t = {t_k:.9g} s (fmi2DoStep returned fmi2Discard, "
                                   f"fmi2GetBooleanStatus(fmi2Terminated) true)"}


def _asks_to_stop(inst) -> bool:
    """After fmi2DoStep returned fmi2Discard: does the FMU ask to end the simulation
    (fmi2GetBooleanStatus(fmi2Terminated) true)? False if it cannot say."""
    try:
        return bool(inst.fmu.getBooleanStatus(fmi2Terminated))
    except Exception:  # noqa: BLE001 - an FMU that cannot answer did not ask
        return False


def _last_successful_time(inst, t: float, t_next: float) -> float:
    """Where a stopped FMU stopped in the step ``[t, t_next]``: its fmi2LastSuccessfulTime if it
    gives one in that step (up to 1e-9 of the step), else ``t_next``."""
    try:
        value = float(inst.fmu.getRealStatus(fmi2LastSuccessfulTime))
    except Exception:  # noqa: BLE001 - no answer: the end of the step
        return t_next
    slack = 1e-9 * (t_next - t)
    return value if math.isfinite(value) and t - slack <= value <= t_next + slack else t_next

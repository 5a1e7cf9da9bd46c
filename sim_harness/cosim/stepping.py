"""The step program and its two steppers.

The step program (:class:`StepProgram`) is one communication step's operations, in the order an
algorithm (:mod:`.algorithms`) gives them, as an array of C structures: copy one connected value
from an output batch into an input batch, one fmi2Set* or fmi2Get* of a batch of value
references, one fmi2DoStep, the sample. Each operation holds the addresses of the FMU's function,
instance and arrays of the plan (:mod:`.plan`); the sample writes the recorder's arrays
(:mod:`.recorder`). An operation marked ``sampled`` (the recording's own gets, the sample) is made
only in a step that ends with a sample: every ``every`` steps and after the last step.

Two steppers execute that one array, operation by operation: the compiled one (``_stepper.c``,
calling the functions through their addresses with no Python per step; :class:`CompiledStepper`)
and :class:`PythonStepper` (the same calls from the same array, with ``SBW_MASTER_LOOP=python`` or
when the compiled one is not built), so both record the same bits. Each stops at the first call
that returns more than fmi2Warning and says which operation and status; what that means (a
failure, or an FMU that ends the simulation) is decided by the execution (:mod:`.execution`).
"""

from __future__ import annotations

import ctypes
import enum
import os
from collections.abc import Callable
from typing import Any

from .instances import DO_STEP, GET_SET, Buffer, InstanceCallError
from .plan import ExecutionPlan
from .recorder import Recorder
from .system import FUNC

LOOP_ENV = "SBW_MASTER_LOOP"
"""Environment variable: ``python`` steps with the Python stepper instead of the compiled one
(``sim_harness/cosim/_stepper.c``: the same calls in the same order; for comparisons)."""

#: the version of _stepper.run's arguments, structures and results this module passes (_stepper.INTERFACE)
_STEPPER_INTERFACE = 3


class Op(enum.IntEnum):
    """The kinds of operation of a step program (``OP_*`` of _stepper.c)."""

    COPY = 0  # one connected value, from an output batch into an input batch
    SET = 1  # one fmi2Set* of a batch
    DO_STEP = 2  # one fmi2DoStep
    GET = 3  # one fmi2Get* of a batch
    SAMPLE = 4  # the recorded batches into their history rows, and the time


class COp(ctypes.Structure):
    """One operation (``Op`` of _stepper.c): SET and GET ``get_set(component, a, n, b)`` with
    ``a`` the value references and ``b`` the values; DO_STEP ``do_step(component, t, h, 1)``;
    COPY ``n`` bytes from ``b`` to ``a``."""

    _fields_ = [("kind", ctypes.c_int32), ("sampled", ctypes.c_int32), ("get_set", ctypes.c_void_p),
                ("do_step", ctypes.c_void_p), ("component", ctypes.c_void_p), ("a", ctypes.c_void_p),
                ("b", ctypes.c_void_p), ("n", ctypes.c_size_t)]


class _CRecord(ctypes.Structure):
    _fields_ = [("history", ctypes.c_void_p), ("row_bytes", ctypes.c_size_t), ("src", ctypes.c_void_p)]


class _CProgram(ctypes.Structure):
    _fields_ = [("ops", ctypes.c_void_p), ("n_ops", ctypes.c_size_t), ("records", ctypes.c_void_p),
                ("n_records", ctypes.c_size_t), ("times", ctypes.c_void_p), ("rows", ctypes.c_int64)]


#: the unsigned integer of each size a copy moves (8: Real; 4: Integer, Boolean)
_WORDS = {8: ctypes.c_uint64, 4: ctypes.c_uint32}


def _address(fn) -> int:
    address = ctypes.cast(fn, ctypes.c_void_p).value
    assert address, "an FMI function without its address"
    return address


class StepProgram:
    """One communication step's operations (:attr:`ops`, an array of :class:`COp`), with, per
    operation, the index of its FMU in the stepping order (-1 for the sample), the FMI function it
    calls (for the messages) and its instance. Built by an algorithm through :meth:`take_inputs`,
    :meth:`step`, :meth:`give_outputs` and :meth:`sample`, in its order, then :meth:`seal`."""

    def __init__(self, plan: ExecutionPlan, recorder: Recorder) -> None:
        self.plan, self.recorder = plan, recorder
        self._rows: list[COp] = []
        self.units: list[int] = []
        self.functions: list[str] = []
        self.instances: list[Any] = []
        self.ops: ctypes.Array = (COp * 1)()  # the array, once sealed
        self.n = 0  # its operations

    def _add(self, op: COp, unit: int, function: str) -> None:
        self._rows.append(op)
        self.units.append(unit)
        self.functions.append(function)
        self.instances.append(self.plan.units[unit].inst if unit >= 0 else None)

    def _call(self, kind: Op, j: int, b: Buffer, sampled: bool = False) -> None:
        fn = b.set_fn if kind == Op.SET else b.get_fn
        self._add(COp(kind, sampled, _address(fn), None, b.inst.component_arg.value, ctypes.addressof(b.vr),
                      ctypes.addressof(b.values), b.n), j, f"fmi2{'Set' if kind == Op.SET else 'Get'}{FUNC[b.typ]}")

    def take_inputs(self, j: int) -> None:
        """FMU ``j`` takes its inputs: its connections' copies, then one fmi2Set* per type."""
        for c in self.plan.units[j].copies:
            dst, src, size = c.addresses()
            self._add(COp(Op.COPY, False, None, None, None, dst, src, size), j, "copy")
        for b in self.plan.units[j].inputs:
            self._call(Op.SET, j, b)

    def step(self, j: int) -> None:
        """FMU ``j`` steps: fmi2DoStep."""
        inst = self.plan.units[j].inst
        self._add(COp(Op.DO_STEP, False, None, _address(inst.do_step), inst.component_arg.value, None, None, 0),
                  j, "fmi2DoStep")

    def give_outputs(self, j: int) -> None:
        """FMU ``j`` gives its outputs: one fmi2Get* per type."""
        for b in self.plan.units[j].outputs:
            self._call(Op.GET, j, b)

    def sample(self) -> None:
        """The sample: the recording's own gets (none when merged with the outputs'), then the
        recorded batches into their rows; both only in a step that ends with a sample."""
        for j, b in self.plan.record_gets():
            self._call(Op.GET, j, b, sampled=True)
        self._add(COp(Op.SAMPLE, True, None, None, None, None, None, 0), -1, "sample")

    def seal(self) -> StepProgram:
        """The operations into their array."""
        self.ops = (COp * max(len(self._rows), 1))(*self._rows)
        self.n = len(self._rows)
        return self

    def failure(self, i: int, status: int) -> InstanceCallError:
        """The error of operation ``i``'s call that returned ``status``."""
        return InstanceCallError(self.instances[i], self.functions[i], status)

    def listing(self) -> list[tuple[str, int, str, bool]]:
        """``(kind, unit, function, sampled)`` of every operation, in order."""
        return [(Op(self.ops[i].kind).name, self.units[i], self.functions[i], bool(self.ops[i].sampled))
                for i in range(self.n)]


class PythonStepper:
    """Executes a :class:`StepProgram` in Python, from its array: the same calls as the compiled
    stepper, through the same addresses, on the same arrays."""

    def __init__(self, program: StepProgram) -> None:
        self.program = program
        self.code = [self._decoded(i) for i in range(program.n)]

    def _decoded(self, i: int) -> tuple:
        """``(kind, sampled, function, *arguments)`` of operation ``i``, ready to call."""
        op = self.program.ops[i]
        if op.kind == Op.COPY:  # the value's bytes as an unsigned integer of their size: copied exactly
            word = _WORDS[op.n]
            return op.kind, op.sampled, None, word.from_address(op.a), word.from_address(op.b), None, None
        if op.kind == Op.DO_STEP:
            return op.kind, op.sampled, self.function(i, DO_STEP(op.do_step)), ctypes.c_void_p(op.component), \
                None, None, None
        if op.kind in (Op.SET, Op.GET):
            return op.kind, op.sampled, self.function(i, GET_SET(op.get_set)), ctypes.c_void_p(op.component), \
                ctypes.c_void_p(op.a), ctypes.c_size_t(op.n), ctypes.c_void_p(op.b)
        return op.kind, op.sampled, None, None, None, None, None

    def function(self, i: int, fn: Callable) -> Callable:
        """The function operation ``i`` calls (a hook: benchmarks/bench_closed_loop.py times it)."""
        return fn

    def run(self, k: int, end: int) -> tuple[int, int, int]:
        """Steps ``[k, end)``: ``(end, -1, 0)``, or at the first call that returns more than
        fmi2Warning ``(its step, its operation, its status)``; status -1: a sample found no row."""
        grid = self.program.plan.grid
        t0, h, k_last, every = grid.t0, grid.h, grid.n_steps, grid.every
        sample = self.program.recorder.step_complete
        copy, do_step, sample_op = int(Op.COPY), int(Op.DO_STEP), int(Op.SAMPLE)
        for k in range(k, end):  # noqa: B020, PLR1704 - k is the step reached, returned
            t = t0 + k * h
            due = (k + 1) % every == 0 or k + 1 == k_last
            for i, (kind, sampled, fn, a, b, c, d) in enumerate(self.code):
                if sampled and not due:
                    continue
                if kind == copy:
                    a.value = b.value
                    continue
                if kind == sample_op:
                    if not sample(t0 + (k + 1) * h):
                        return k, i, -1
                    continue
                status = fn(a, t, h, 1) if kind == do_step else fn(a, b, c, d)
                if status > 1:
                    return k, i, status
        return end, -1, 0

    def finish_step(self, k: int, i: int, stops: Callable[[int, int], bool]) -> list[int]:
        """The rest of step ``k`` after operation ``i``, up to its sample (not made), every
        operation made (the sample is due). A call that returns more than fmi2Warning raises the
        execution's error, except an fmi2DoStep for which ``stops(op, status)`` is true: the
        operations whose FMU stopped, in order, are returned."""
        t = self.program.plan.grid.time(k)
        h = self.program.plan.grid.h
        stopped = []
        for j in range(i + 1, len(self.code)):
            kind, _, fn, a, b, c, d = self.code[j]
            if kind == Op.SAMPLE:
                break
            if kind == Op.COPY:
                a.value = b.value
                continue
            status = fn(a, t, h, 1) if kind == Op.DO_STEP else fn(a, b, c, d)
            if status > 1:
                if kind != Op.DO_STEP or not stops(j, status):
                    raise self.program.failure(j, status)
                stopped.append(j)
        return stopped


class CompiledStepper:
    """Executes a :class:`StepProgram` by ``_stepper.run``, handed the program's arrays: the
    operations, the recorder's histories and times."""

    def __init__(self, program: StepProgram, module) -> None:
        self.program, self._run = program, module.run
        histories = program.recorder.histories()
        self._records = (_CRecord * max(len(histories), 1))(
            *(_CRecord(history.ctypes.data, history.strides[0], ctypes.addressof(values))
              for history, values in histories))
        times = program.recorder.times
        self._c_program = _CProgram(ctypes.addressof(program.ops), program.n, ctypes.addressof(self._records),
                                    len(histories), times.ctypes.data, len(times))
        self._keep = (histories, times)  # alive while the stepper is

    def run(self, k: int, end: int) -> tuple[int, int, int]:
        """As :meth:`PythonStepper.run`."""
        grid, recorder = self.program.plan.grid, self.program.recorder
        k, recorder.row, i, status = self._run(ctypes.addressof(self._c_program), grid.t0, grid.h, k, end,
                                               grid.n_steps, grid.every, recorder.row)
        return k, i, status


def stepper_for(program: StepProgram) -> CompiledStepper | PythonStepper:
    """The compiled stepper, unless it is not built (or built from another interface) or not
    wanted (:data:`LOOP_ENV`): then the Python one."""
    if os.environ.get(LOOP_ENV, "").strip().lower() != "python":
        try:
            from . import _stepper
        except ImportError:
            _stepper = None
        if getattr(_stepper, "INTERFACE", None) == _STEPPER_INTERFACE:  # not a stale build
            return CompiledStepper(program, _stepper)
    return PythonStepper(program)

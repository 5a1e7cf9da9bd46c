"""Stepping a checked, instantiated system: initialisation, the fixed-step loop (compiled in
``_stepper.c``, or in Python with ``SBW_MASTER_LOOP=python``: the same calls in the same order)
and the recording of sampled values.

The loop runs a step program (:func:`step_program`): the list of operations of one
communication step in the order they are made (connection copies, batched fmi2Set*, fmi2DoStep,
batched fmi2Get*, the sample), built once per run from the plan. It decides what Gauss-Seidel
and Jacobi mean; two interpreters run it, the compiled one (``_stepper.c``, calling the FMUs'
functions through their C addresses, no Python per step) and :func:`python_runner`, which make
the same calls in the same order and so record the same bits.

Samples (the semantics are documented in :mod:`sim_harness.cosim.master`): at ``t0``, after
every ``every`` steps and after the last step (the stop time, also when ``every`` does not
divide the run); in Gauss-Seidel at the end of the step, in Jacobi after all FMUs stepped and
gave their outputs, before the connections transfer. A call that returns more than fmi2Warning
stops either interpreter at its operation, whose FMU and function give the error. An
fmi2DoStep that returns fmi2Discard from an FMU whose fmi2GetBooleanStatus(fmi2Terminated) is
true ends the run cleanly: the rest of that step's program, and the last sample at the FMU's
fmi2LastSuccessfulTime, is made in Python by ``finish_stopped_step``, whichever loop stopped.
"""

from __future__ import annotations

import ctypes
import enum
import math
import os
import time
from typing import Any, NamedTuple

import numpy as np
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated

from . import interrupts
from .instances import InstanceCallError, buffers
from .results import RunResult
from .system import FUNC, Plan

LOOP_ENV = "SBW_MASTER_LOOP"
"""Environment variable: ``python`` steps with the Python loop instead of the compiled one
(``sim_harness/cosim/_stepper.c``: the same calls in the same order; for comparisons)."""


class Op(enum.IntEnum):
    """The kinds of operation of a step program (``OP_*`` of _stepper.c)."""

    COPY = 0  # one connected value, from an output buffer into an input buffer
    SET = 1  # one fmi2Set* of a batch
    DO_STEP = 2  # one fmi2DoStep
    GET = 3  # one fmi2Get* of a batch
    SAMPLE = 4  # the recorded batches into their history rows, and the time


class Operation(NamedTuple):
    """One operation of the step program: its kind, whether it is made only in a step that ends
    with a sample (the recording's own gets, the sample), the index of its FMU in the stepping
    order (that of the recorded FMU for the recording's gets, -1 for the sample), the FMI
    function it calls (for the messages), its instance, and its arguments: COPY ``(input
    values, index, output values, index)``; SET and GET ``(function, component, value
    references, count, values)`` as ctypes objects; DO_STEP ``(function, component)``; SAMPLE
    ``()``."""

    kind: Op
    sampled: bool
    unit: int
    function: str
    inst: Any
    args: tuple


def step_program(units, jacobi: bool, record_gets) -> list[Operation]:
    """The operations of one communication step, in the order they are made; both loops run
    this list (:func:`python_runner`, :func:`compiled_runner`), so the order is decided here only.

    ``units``: per FMU in the stepping order, ``(instance, copies, sets, gets)`` with ``copies``
    the ``(input values, index, output values, index)`` of its connections and ``sets`` and
    ``gets`` its input and output :class:`~sim_harness.cosim.instances.Buffer` s (no sets for an
    FMU without connected inputs); ``record_gets``: the buffers the sample gets itself (none when
    the recorded values are among the outputs' gets).

    Gauss-Seidel: each FMU in turn takes its inputs (copies, then one fmi2Set* per type), steps
    and gives its outputs (one fmi2Get* per type); then the sample. Jacobi: every FMU steps on the
    last step's inputs, all give their outputs, the sample (what the connections carry), then all
    connections transfer.
    """
    ops: list[Operation] = []

    def call(kind: Op, j: int, b, sampled: bool = False) -> Operation:
        name = f"fmi2{'Set' if kind == Op.SET else 'Get'}{FUNC[b.typ]}"
        return Operation(kind, sampled, j, name, b.inst, (b.set_fn if kind == Op.SET else b.get_fn, *b.args))

    def take_inputs(j: int) -> None:
        inst, copies, sets, _ = units[j]
        ops.extend(Operation(Op.COPY, False, j, "copy", inst, c) for c in copies)
        ops.extend(call(Op.SET, j, b) for b in sets)

    def step(j: int) -> None:
        inst = units[j][0]
        ops.append(Operation(Op.DO_STEP, False, j, "fmi2DoStep", inst, (inst.do_step, inst.component_arg)))

    def give_outputs(j: int) -> None:
        ops.extend(call(Op.GET, j, b) for b in units[j][3])

    def sample() -> None:
        insts = [u[0] for u in units]
        ops.extend(call(Op.GET, next(j for j, inst in enumerate(insts) if inst is b.inst), b, sampled=True)
                   for b in record_gets)
        ops.append(Operation(Op.SAMPLE, True, -1, "sample", None, ()))

    everyone = range(len(units))
    if jacobi:
        for j in everyone:
            step(j)
        for j in everyone:
            give_outputs(j)
        sample()
        for j in everyone:
            take_inputs(j)
    else:
        for j in everyone:
            take_inputs(j)
            step(j)
            give_outputs(j)
        sample()
    return ops


def python_runner(program: list[Operation], history, times):
    """``run(t0, h, k, end, k_last, every, row) -> (k, row, op, status)``: steps ``[k, end)``
    of ``program`` in Python, the operations in their order (those marked sampled only in a step
    that ends with a sample: every ``every`` steps and after step ``k_last - 1``, the run's last).
    It stops at the first call that returns more than fmi2Warning: ``k`` is then that step,
    ``op`` the operation's index and ``status`` its status; else ``k`` is ``end``, ``op`` -1 and
    ``status`` 0. Status -1: a sample found no row left. The same as _stepper.c's run."""
    code = [(int(op.kind), op.sampled, *op.args, *(None,) * (5 - len(op.args))) for op in program]
    rows = len(times)
    copy, do_step, sample = int(Op.COPY), int(Op.DO_STEP), int(Op.SAMPLE)

    def run(t0, h, k, end, k_last, every, row):
        for k in range(k, end):  # noqa: B020, PLR1704 - k is the step reached, returned
            t = t0 + k * h
            due = (k + 1) % every == 0 or k + 1 == k_last
            for i, (kind, sampled, a, b, c, d, e) in enumerate(code):
                if sampled and not due:
                    continue
                if kind == copy:
                    a[b] = c[d]
                    continue
                if kind == do_step:
                    status = a(b, t, h, 1)
                elif kind == sample:
                    if row >= rows:
                        return k, row, i, -1
                    for rows_of_batch, values, _, _ in history:
                        rows_of_batch[row] = values
                    times[row] = t0 + (k + 1) * h
                    row += 1
                    continue
                else:
                    status = a(b, c, d, e)
                if status > 1:
                    return k, row, i, status
        return end, row, -1, 0

    return run


#: the version of _stepper.run's arguments, structures and results this module passes (_stepper.INTERFACE)
_STEPPER_INTERFACE = 3


class _COp(ctypes.Structure):
    _fields_ = [("kind", ctypes.c_int32), ("sampled", ctypes.c_int32), ("get_set", ctypes.c_void_p),
                ("do_step", ctypes.c_void_p), ("component", ctypes.c_void_p), ("a", ctypes.c_void_p),
                ("b", ctypes.c_void_p), ("n", ctypes.c_size_t)]


class _CRecord(ctypes.Structure):
    _fields_ = [("history", ctypes.c_void_p), ("row_bytes", ctypes.c_size_t), ("src", ctypes.c_void_p)]


class _CProgram(ctypes.Structure):
    _fields_ = [("ops", ctypes.c_void_p), ("n_ops", ctypes.c_size_t), ("records", ctypes.c_void_p),
                ("n_records", ctypes.c_size_t), ("times", ctypes.c_void_p), ("rows", ctypes.c_int64)]


def compiled_runner(program: list[Operation], history, times):
    """The same ``run`` as :func:`python_runner`, by the compiled loop (``_stepper.run`` on
    ``program`` as C structures: function pointers, value-reference and value arrays, copies as
    addresses and sizes); None when the compiled loop is not built (or built from another
    interface), not wanted (:data:`LOOP_ENV`), or cannot run this program (an FMI function that
    is not a C function, a connection between types of different sizes)."""
    if os.environ.get(LOOP_ENV, "").strip().lower() == "python":
        return None
    try:
        from . import _stepper
    except ImportError:
        return None
    if getattr(_stepper, "INTERFACE", 1) != _STEPPER_INTERFACE:  # a stale build: not this signature
        return None

    def address(fn) -> int | None:
        return ctypes.cast(fn, ctypes.c_void_p).value if isinstance(fn, ctypes._CFuncPtr) else None

    ops = (_COp * max(len(program), 1))()
    for i, op in enumerate(program):
        if op.kind == Op.COPY:
            iv, ii, ov, oi = op.args
            size = ctypes.sizeof(iv._type_)
            if ctypes.sizeof(ov._type_) != size:
                return None
            ops[i] = _COp(op.kind, op.sampled, None, None, None, ctypes.addressof(iv) + ii * size,
                          ctypes.addressof(ov) + oi * size, size)
        elif op.kind == Op.DO_STEP:
            fn, c = op.args
            if address(fn) is None:
                return None
            ops[i] = _COp(op.kind, op.sampled, None, address(fn), c.value, None, None, 0)
        elif op.kind in (Op.SET, Op.GET):
            fn, c, vr, n, values = op.args
            if address(fn) is None:
                return None
            ops[i] = _COp(op.kind, op.sampled, address(fn), None, c.value, vr.value, values.value, n.value)
        else:
            ops[i] = _COp(op.kind, op.sampled, None, None, None, None, None, 0)
    records = (_CRecord * max(len(history), 1))()
    for i, (rows_of_batch, values, _, _) in enumerate(history):
        records[i] = _CRecord(rows_of_batch.ctypes.data, rows_of_batch.strides[0], values.ctypes.data)
    c_program = _CProgram(ctypes.addressof(ops), len(program), ctypes.addressof(records), len(history),
                          times.ctypes.data, len(times))
    keep = (ops, records, history, times)  # alive while the program is

    def run(t0, h, k, end, k_last, every, row):
        keep  # noqa: B018 - the structures must outlive every call
        return _stepper.run(ctypes.addressof(c_program), t0, h, k, end, k_last, every, row)

    return run


class _TimeoutError(Exception):
    pass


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


def run_plan(components, instances, plan: Plan, t0, h, n_steps, every, algorithm, log,
         deadline: float | None = None) -> RunResult:
    names = [c.name for c in components]
    order = [instances[n] for n in names]
    # outputs each instance provides to links, inputs each one takes
    out_vars: dict[str, list] = {n: [] for n in names}
    in_vars: dict[str, list] = {n: [] for n in names}
    for src, sv, dst, tv in plan.links:
        if sv not in out_vars[src]:
            out_vars[src].append(sv)
        in_vars[dst].append(tv)
    records_of: dict[str, list] = {n: [] for n in names}
    for j, (_, comp, v) in enumerate(plan.records):
        records_of[comp].append((j, v))
    # Gauss-Seidel recording every step: each FMU's recorded variables join the batch of outputs
    # fetched right after its step (nothing changes them before the sample at the end of the step),
    # instead of a second fmi2Get per FMU and type for the recording.
    merged = algorithm != "jacobi" and every == 1
    if merged:
        for n in names:
            out_vars[n] += [v for _, v in records_of[n] if all(v is not w for w in out_vars[n])]
    out_bufs = {n: buffers(instances[n], out_vars[n]) for n in names}
    in_bufs = {n: buffers(instances[n], in_vars[n]) for n in names}

    def position(bufs, v):
        for b in bufs:
            if b.typ == v.type:
                refs = list(b.vr)
                if v.valueReference in refs:
                    return b, refs.index(v.valueReference)
        raise AssertionError(v.name)

    # copies[n]: (input buffer, index, output buffer, index) feeding instance n
    copies: dict[str, list] = {n: [] for n in names}
    for src, sv, dst, tv in plan.links:
        ib, ii = position(in_bufs[dst], tv)
        ob, oi = position(out_bufs[src], sv)
        copies[dst].append((ib.values, ii, ob.values, oi))

    def transfer(n: str) -> None:
        for iv, ii, ov, oi in copies[n]:
            iv[ii] = ov[oi]
        for b in in_bufs[n]:
            b.set()

    def takes_from(bufs_of) -> list:
        """(buffer values as an array, indices into it, row indices into data) of every record."""
        out = []
        for comp, items in records_of.items():
            for b in bufs_of[comp]:
                refs = list(b.vr)
                mine = [(j, refs.index(v.valueReference)) for j, v in items if v.type == b.typ]
                if mine:
                    rows, idx = zip(*mine, strict=True)
                    out.append((b.array, np.array(idx, dtype=np.intp), np.array(rows, dtype=np.intp)))
        return out

    # buffers of the recorded variables alone: every sample when not merged, and the first one
    # (after the transfers of Initialization Mode, which change recorded inputs) when merged
    record_bufs = {n: buffers(instances[n], [v for _, v in items]) for n, items in records_of.items()}
    rec_bufs = [b for bufs in record_bufs.values() for b in bufs]
    separate_takes = takes_from(record_bufs)
    takes = takes_from(out_bufs) if merged else separate_takes

    n_rows = -(-n_steps // every) + 1  # t0, every `every` steps, and the stop time
    times = np.full(n_rows, np.nan)
    data = np.full((len(plan.records), n_rows), np.nan)
    row = 0
    error = None
    stopped = None  # how an FMU ended the run (finish_stopped_step), else None
    # every sample after the first copies each recorded batch whole into its history (one row
    # per sample); the recorded columns are picked out at the end
    history = [(np.empty((n_rows, values.size), values.dtype), values, idx, rows) for values, idx, rows in takes]

    def sample(t: float, first: bool = False) -> None:
        """The sample at ``t``: the first one gets the recorded values itself and picks them
        out; any other copies each recorded batch whole into its history (the batches were got
        by the step program's operations before it)."""
        nonlocal row
        if first:
            for b in rec_bufs:
                b.get()
            for values, idx, rows in separate_takes:
                data[rows, row] = values[idx]
        else:
            for rows_of_batch, values, _, _ in history:
                rows_of_batch[row] = values
        times[row] = t
        row += 1

    # sources feeding each component, for the transfers in Initialization Mode
    sources = {n: sorted({src for src, _, dst, _ in plan.links if dst == n}, key=names.index) for n in names}

    phase, t = "initialisation", t0
    try:
        for comp in components:
            inst = instances[comp.name]
            inst.call("setupExperiment", startTime=t0)
            for _, (v, value) in plan.parameters[comp.name].items():
                inst.set(v, value)
            inst.call("enterInitializationMode")
        # In Initialization Mode, outputs may depend on inputs (InitialUnknowns): propagate the
        # connections in the listed order, once per component, so that a chain of any length
        # (in any order) starts consistent.
        for _ in names:
            for n in names:
                if copies[n]:
                    for src in sources[n]:
                        for b in out_bufs[src]:
                            b.get()
                    transfer(n)
        for inst in order:
            inst.call("exitInitializationMode")
        for n in names:
            for b in out_bufs[n]:
                b.get()
        for n in names:
            transfer(n)
        sample(t0, first=True)
        phase = "stepping"
        # The step program: every function, handle and buffer bound once (per FMU its input
        # copies, one fmi2Set* per type, fmi2DoStep, one fmi2Get* per type, in the algorithm's
        # order), run by the compiled loop or by the Python one; recording copies whole batches
        # into their histories.
        units = [(instances[n], tuple(copies[n]), in_bufs[n] if copies[n] else [], out_bufs[n]) for n in names]
        program = step_program(units, algorithm == "jacobi", [] if merged else rec_bufs)
        run_steps = compiled_runner(program, history, times) or python_runner(program, history, times)

        def finish_stopped_step(k: int, i: int) -> None:
            """Step ``k`` after the fmi2DoStep of operation ``i`` stopped its FMU
            (:func:`_asks_to_stop`), the same for both loops: the rest of the step's program up to
            the sample, with every operation made (the sample is due), so the other FMUs complete
            the step as usual (in Gauss-Seidel those after it take their inputs, step and give
            their outputs; in Jacobi those after it step, then every FMU gives its outputs); a later
            fmi2DoStep that stops its FMU too joins the stopped ones; nothing after the sample (in
            Jacobi no connection transfers, so no input is set on a stopped FMU). Then the last
            sample, at the stopped FMUs' earliest fmi2LastSuccessfulTime (the end of the step if
            an FMU gives none within it)."""
            nonlocal stopped
            t_k = t0 + k * h
            stops = [program[i].unit]
            for op in program[i + 1:]:
                if op.kind == Op.SAMPLE:
                    break
                if op.kind == Op.COPY:
                    iv, ii, ov, oi = op.args
                    iv[ii] = ov[oi]
                    continue
                if op.kind == Op.DO_STEP:
                    fn, c = op.args
                    if (status := fn(c, t_k, h, 1)) > 1:
                        if status != 2 or not _asks_to_stop(op.inst):
                            raise InstanceCallError(op.inst, op.function, status)
                        stops.append(op.unit)
                elif (status := op.args[0](*op.args[1:])) > 1:
                    raise InstanceCallError(op.inst, op.function, status)
            t_next = t0 + (k + 1) * h
            t_stop, first = min((_last_successful_time(order[j], t_k, t_next), j) for j in stops)
            sample(t_stop)
            stopped = {"component": names[first], "time": t_stop,
                       "components": [names[j] for j in sorted(stops)],
                       "message": f"stopped by the FMU at t = {t_stop:.9g} s: {names[first]} asked to end the "
                                  f"simulation in the step from t = {t_k:.9g} s (fmi2DoStep returned fmi2Discard, "
                                  f"fmi2GetBooleanStatus(fmi2Terminated) true)"}

        # in chunks of steps: between two, a Ctrl-C or SIGTERM that came during the chunk is acted
        # on (interrupts.check: never inside an FMU's code) and the deadline checked
        interrupts.check()
        k = 0
        while k < n_steps:
            end = min(n_steps, k + (4096 if deadline is None else 256))
            k, row, i, status = run_steps(t0, h, k, end, n_steps, every, row)
            t = t0 + k * h
            if status < 0:
                raise AssertionError(f"the record has {len(times)} rows: too few for step {k}")
            if status > 1:
                op = program[i]
                if op.kind == Op.DO_STEP and status == 2 and _asks_to_stop(op.inst):
                    finish_stopped_step(k, i)
                    break
                raise InstanceCallError(op.inst, op.function, status)
            interrupts.check()
            if deadline is not None and time.perf_counter() > deadline:
                raise _TimeoutError
    except _TimeoutError:
        error = f"timeout: the run took longer than its wall-time limit; stopped at t = {t:.9g} s"
    except FMICallException as exc:
        last = [m for m in log if m.startswith(("[ERROR]", "[FATAL]", "[DISCARD]"))]
        at = f"in the step from t = {t:.9g} s" if phase == "stepping" else "during initialisation"
        who = f"{exc.instance.name}: " if isinstance(exc, InstanceCallError) else ""
        error = f"{at}: {who}{exc}" + "".join(f" -- {m}" for m in last[-3:])
    for rows_of_batch, _, idx, rows in history:
        if row > 1:
            data[rows, 1:row] = rows_of_batch[1:row, idx].T
    columns = {"time": times[:row].copy()}
    for j, (r, _, _) in enumerate(plan.records):
        columns[r] = data[j, :row].copy()
    return RunResult(columns=columns, complete=error is None, log=log, error=error,
                     metadata={"stopped": stopped})

"""Stepping a checked, instantiated system: initialisation, the fixed-step loop (compiled in
``_stepper.c``, or in Python with ``SBW_MASTER_LOOP=python``: the same calls in the same order)
and the recording of sampled values.

Samples (the semantics are documented in :mod:`sim_harness.cosim.master`): at ``t0``, after
every ``every`` steps and after the last step (the stop time, also when ``every`` does not
divide the run); in Gauss-Seidel at the end of the step, in Jacobi after all FMUs stepped and
gave their outputs, before the connections transfer. An fmi2DoStep that returns fmi2Discard
from an FMU whose fmi2GetBooleanStatus(fmi2Terminated) is true ends the run cleanly: the
compiled loop returns at that call (its status tells fmi2Discard from fmi2Error) and the rest of
that step, and the last sample at the FMU's fmi2LastSuccessfulTime, is made in Python by
``finish_stopped_step``, the same function the Python loop calls.
"""

from __future__ import annotations

import ctypes
import enum
import math
import os
import time

import numpy as np
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated

from .instances import FmuCallError, buffers
from .results import RunResult
from .system import FUNC, Plan

LOOP_ENV = "SBW_MASTER_LOOP"
"""Environment variable: ``python`` steps with the Python loop instead of the compiled one
(``sim_harness/cosim/_stepper.c``: the same calls in the same order; for comparisons)."""


class Failed(enum.IntEnum):
    """Which call of a unit failed, as the compiled loop reports it (``FAILED_*`` of _stepper.c)."""

    SET = 0
    DO_STEP = 1
    GET = 2
    RECORD_GET = 3


#: the version of _stepper.run's arguments and results this module passes (_stepper.INTERFACE)
_STEPPER_INTERFACE = 2


class _CCall(ctypes.Structure):
    _fields_ = [("fn", ctypes.c_void_p), ("component", ctypes.c_void_p), ("vr", ctypes.c_void_p),
                ("n", ctypes.c_size_t), ("values", ctypes.c_void_p)]


class _CCopy(ctypes.Structure):
    _fields_ = [("dst", ctypes.c_void_p), ("src", ctypes.c_void_p), ("size", ctypes.c_size_t)]


class _CUnit(ctypes.Structure):
    _fields_ = [("do_step", ctypes.c_void_p), ("component", ctypes.c_void_p),
                ("copies", ctypes.c_void_p), ("n_copies", ctypes.c_size_t),
                ("sets", ctypes.c_void_p), ("n_sets", ctypes.c_size_t),
                ("gets", ctypes.c_void_p), ("n_gets", ctypes.c_size_t)]


class _CRecord(ctypes.Structure):
    _fields_ = [("history", ctypes.c_void_p), ("row_bytes", ctypes.c_size_t), ("src", ctypes.c_void_p)]


def _compiled_plan(plan_steps, in_bufs, out_bufs, names, record_gets, history, times):
    """The stepping plan as the compiled loop's structures, with a function that runs steps
    ``[k, end)`` of it: ``run(jacobi, t0, h, k, end, k_last, every, row) -> (k, row, unit, what,
    index, status)`` (a sample every ``every`` steps and after step ``k_last - 1``, the run's
    last); None when the compiled loop is not built (or built from another interface), not
    wanted (:data:`LOOP_ENV`), or cannot run this plan (an FMI function that is not a C function,
    a connection between types of different sizes)."""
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

    def calls(bufs) -> ctypes.Array | None:
        out = (_CCall * max(len(bufs), 1))()
        for i, (fn, c, vr, nv, values, _) in enumerate(bufs):
            if address(fn) is None:
                return None
            out[i] = _CCall(address(fn), c.value, vr.value, nv.value, values.value)
        return out

    keep = []  # every structure array, alive while the plan is
    units = (_CUnit * len(plan_steps))()
    for j, (_inst, do_step, c, cps, sets, gets) in enumerate(plan_steps):
        copies = (_CCopy * max(len(cps), 1))()
        for i, (iv, ii, ov, oi) in enumerate(cps):
            size = ctypes.sizeof(iv._type_)
            if ctypes.sizeof(ov._type_) != size:
                return None
            copies[i] = _CCopy(ctypes.addressof(iv) + ii * size, ctypes.addressof(ov) + oi * size, size)
        set_calls, get_calls = calls(sets), calls(gets)
        if address(do_step) is None or set_calls is None or get_calls is None:
            return None
        units[j] = _CUnit(address(do_step), c.value, ctypes.addressof(copies), len(cps),
                          ctypes.addressof(set_calls), len(sets), ctypes.addressof(get_calls), len(gets))
        keep += [copies, set_calls, get_calls]
    record_calls = calls([(b.get_fn, *b.args, b) for b in record_gets])
    if record_calls is None:
        return None
    records = (_CRecord * max(len(history), 1))()
    for i, (rows_of_batch, values, _, _) in enumerate(history):
        records[i] = _CRecord(rows_of_batch.ctypes.data, rows_of_batch.strides[0], values.ctypes.data)
    keep += [units, record_calls, records]

    def run(jacobi, t0, h, k, end, k_last, every, row):
        keep  # noqa: B018 - the structures must outlive every call
        return _stepper.run(ctypes.addressof(units), len(plan_steps), jacobi, t0, h, k, end, k_last, every,
                            ctypes.addressof(record_calls), len(record_gets), ctypes.addressof(records),
                            len(history), times.ctypes.data, row)

    return run, record_gets


class _TimeoutError(Exception):
    pass


class _StoppedByFmu(Exception):  # noqa: N818 - not an error: a clean end
    """The Python loop: FMU ``unit`` ended the simulation in its fmi2DoStep."""

    def __init__(self, unit: int) -> None:
        super().__init__(unit)
        self.unit = unit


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
        nonlocal row
        if first or not merged:
            for b in rec_bufs:
                b.get()
        if first:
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
        # Every function, handle and buffer bound once: per FMU its input copies, one fmi2Set* per
        # type, fmi2DoStep, one fmi2Get* per type (Buffer.set and Buffer.get inlined: method
        # layers cost more than the small FMUs' calls). Recording copies whole batches (history).
        plan_steps = []
        for n in names:
            inst = instances[n]
            sets = tuple((b.set_fn, *b.args, b) for b in in_bufs[n]) if copies[n] else ()
            gets = tuple((b.get_fn, *b.args, b) for b in out_bufs[n])
            plan_steps.append((inst, inst.do_step, inst.component_arg, tuple(copies[n]), sets, gets))
        jacobi = algorithm == "jacobi"

        def take_inputs(inst, cps, sets) -> None:
            for iv, ii, ov, oi in cps:
                iv[ii] = ov[oi]
            for fn, c_, vr, nv, values, b in sets:
                if (status := fn(c_, vr, nv, values)) > 1:
                    raise FmuCallError(inst, f"fmi2Set{FUNC[b.typ]}", status)

        def give_outputs(inst, gets) -> None:
            for fn, c_, vr, nv, values, b in gets:
                if (status := fn(c_, vr, nv, values)) > 1:
                    raise FmuCallError(inst, f"fmi2Get{FUNC[b.typ]}", status)

        def finish_stopped_step(k: int, unit: int) -> None:
            """Step ``k`` after FMU ``unit`` stopped in it (:func:`_asks_to_stop`), the same for
            both loops: the other FMUs complete the step as usual (in Gauss-Seidel those after it
            take their inputs, step and give their outputs; in Jacobi those after it step, then
            every FMU gives its outputs), no input is set on a stopped FMU and no connection
            transfers after the step; then the last sample, at the stopped FMUs' earliest
            fmi2LastSuccessfulTime (the end of the step if an FMU gives none within it)."""
            nonlocal stopped
            t_k = t0 + k * h
            stops = [unit]

            def step_unit(i: int) -> None:
                inst, do_step, c, _, _, _ = plan_steps[i]
                if (status := do_step(c, t_k, h, 1)) > 1:
                    if status != 2 or not _asks_to_stop(inst):
                        raise FmuCallError(inst, "fmi2DoStep", status)
                    stops.append(i)

            if jacobi:
                for i in range(unit + 1, len(plan_steps)):
                    step_unit(i)
                for inst, _, _, _, _, gets in plan_steps:
                    give_outputs(inst, gets)
            else:
                give_outputs(plan_steps[unit][0], plan_steps[unit][5])
                for i in range(unit + 1, len(plan_steps)):
                    inst, _, _, cps, sets, gets = plan_steps[i]
                    take_inputs(inst, cps, sets)
                    step_unit(i)
                    give_outputs(inst, gets)
            t_next = t0 + (k + 1) * h
            t_stop, first = min((_last_successful_time(plan_steps[i][0], t_k, t_next), i) for i in stops)
            sample(t_stop)
            stopped = {"component": names[first], "time": t_stop,
                       "components": [names[i] for i in sorted(stops)],
                       "message": f"stopped by the FMU at t = {t_stop:.9g} s: {names[first]} asked to end the "
                                  f"simulation in the step from t = {t_k:.9g} s (fmi2DoStep returned fmi2Discard, "
                                  f"fmi2GetBooleanStatus(fmi2Terminated) true)"}

        stepper = _compiled_plan(plan_steps, in_bufs, out_bufs, names, [] if merged else rec_bufs, history, times)
        if stepper is not None:
            # the same loop compiled (sim_harness/cosim/_stepper.c), in chunks: between two, Python runs
            # its signal handlers (Ctrl-C) and checks the deadline (every 256 steps, as below)
            run_steps, record_gets = stepper
            k = 0
            while k < n_steps:
                end = min(n_steps, k + (4096 if deadline is None else 256))
                k, row, unit, what, index, status = run_steps(jacobi, t0, h, k, end, n_steps, every, row)
                t = t0 + k * h
                if status > 1:
                    if what == Failed.RECORD_GET:
                        b = record_gets[index]
                        raise FmuCallError(b.inst, f"fmi2Get{FUNC[b.typ]}", status)
                    inst, n = instances[names[unit]], names[unit]
                    if what == Failed.DO_STEP:
                        if status == 2 and _asks_to_stop(inst):
                            finish_stopped_step(k, unit)
                            break
                        raise FmuCallError(inst, "fmi2DoStep", status)
                    b = (in_bufs[n] if what == Failed.SET else out_bufs[n])[index]
                    raise FmuCallError(inst, f"fmi2{'Set' if what == Failed.SET else 'Get'}{FUNC[b.typ]}", status)
                if deadline is not None and time.perf_counter() > deadline:
                    raise _TimeoutError
        else:  # the Python loop: the same calls as _stepper.c's run_loop
            try:
                for k in range(n_steps):
                    t = t0 + k * h
                    due = (k + 1) % every == 0 or k + 1 == n_steps
                    if jacobi:  # every FMU steps on the last step's inputs, all give their outputs, the
                        # sample, then all connections transfer
                        for j, (inst, do_step, c, _, _, _) in enumerate(plan_steps):
                            if (status := do_step(c, t, h, 1)) > 1:
                                if status == 2 and _asks_to_stop(inst):
                                    raise _StoppedByFmu(j)
                                raise FmuCallError(inst, "fmi2DoStep", status)
                        for inst, _, _, _, _, gets in plan_steps:
                            give_outputs(inst, gets)
                        if due:
                            sample(t0 + (k + 1) * h)
                        for inst, _, _, cps, sets, _ in plan_steps:
                            take_inputs(inst, cps, sets)
                    else:  # Gauss-Seidel: each FMU takes its inputs, steps, and gives its outputs in turn
                        for j, (inst, do_step, c, cps, sets, gets) in enumerate(plan_steps):
                            take_inputs(inst, cps, sets)
                            if (status := do_step(c, t, h, 1)) > 1:
                                if status == 2 and _asks_to_stop(inst):
                                    raise _StoppedByFmu(j)
                                raise FmuCallError(inst, "fmi2DoStep", status)
                            give_outputs(inst, gets)
                        if due:
                            sample(t0 + (k + 1) * h)
                    if deadline is not None and not k & 255 and time.perf_counter() > deadline:
                        raise _TimeoutError
            except _StoppedByFmu as stop:
                finish_stopped_step(k, stop.unit)
    except _TimeoutError:
        error = f"timeout: the run took longer than its wall-time limit; stopped at t = {t:.9g} s"
    except FMICallException as exc:
        last = [m for m in log if m.startswith(("[ERROR]", "[FATAL]", "[DISCARD]"))]
        at = f"in the step from t = {t:.9g} s" if phase == "stepping" else "during initialisation"
        who = f"{exc.instance.name}: " if isinstance(exc, FmuCallError) else ""
        error = f"{at}: {who}{exc}" + "".join(f" -- {m}" for m in last[-3:])
    for rows_of_batch, _, idx, rows in history:
        if row > 1:
            data[rows, 1:row] = rows_of_batch[1:row, idx].T
    columns = {"time": times[:row].copy()}
    for j, (r, _, _) in enumerate(plan.records):
        columns[r] = data[j, :row].copy()
    return RunResult(columns=columns, complete=error is None, log=log, error=error,
                     metadata={"stopped": stopped})

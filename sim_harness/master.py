"""A fixed-step co-simulation master for FMI 2.0 co-simulation FMUs, on fmpy.

fmpy simulates one FMU; this couples several, any FMI 2.0 co-simulation FMUs (not only this
project's). Before any FMU is instantiated, everything is checked: each FMU archive (no entry
may escape its folder), its modelDescription, every connection (known components and variables,
output to input, same type, same unit, no input driven twice), every parameter and every
recorded signal; all problems are reported together in one :class:`SystemDefinitionError`.

Then each FMU is extracted and instantiated once. Every communication point is
``t_n = t0 + n h`` from a step counter (no drift). The FMUs step in

- **Gauss-Seidel** order (default): components step in the listed order, and each one's inputs
  are set, just before its ``doStep``, from the outputs its sources have at that moment: a
  source listed earlier has already stepped to ``t_{n+1}``, a source listed later has not
  (still ``t_n``). Listed in signal-flow order, a chain has no delay; a feedback loop has one
  step of delay on the connection that goes against the order;
- **Jacobi** order: all inputs are set from the outputs at ``t_n``, then all FMUs step, so
  every connection adds one step of delay (this is what libcosim's fixed-step algorithm does).

After ``fmi2ExitInitializationMode`` every connection is transferred once, so the first step
starts from consistent initial values. Values are exchanged with one batched ``fmi2Get*`` /
``fmi2Set*`` call per FMU and type, into buffers allocated once. Signals are recorded every
``output_interval``. The stepping loop runs compiled (``sim_harness/_stepper.c``, built at
install: the same calls in the same order, no Python between them) when it is built and every
FMI function is a C function; otherwise, or with ``SBW_MASTER_LOOP=python``, in Python; both
record the same values (``tests/test_master_stepper.py``).

A run in which an FMU call returns fmi2Error, fmi2Fatal or fmi2Discard stops; the result keeps
the rows up to that point, ``complete = False``, and the FMU's log messages are in
:attr:`RunResult.log` and the metadata.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import math
import os
import shutil
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from fmpy import calloc, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2Boolean,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Integer,
    fmi2Real,
    fmi2ValueReference,
)

from .archive import UnsafeArchiveError, check_archive, safe_extract

ALGORITHMS = ("gauss-seidel", "jacobi")
#: FMI 2.0 types the master exchanges through connections and records
_CTYPES = {"Real": fmi2Real, "Integer": fmi2Integer, "Enumeration": fmi2Integer, "Boolean": fmi2Boolean}
_FUNC = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean"}
_STATUS = ("OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING")


class SystemDefinitionError(ValueError):
    """A system (components, connections, parameters, records) is invalid; ``problems`` lists
    every problem found, each naming the element (and the file it came from, if any)."""

    def __init__(self, problems: Sequence[str]) -> None:
        self.problems = list(problems)
        super().__init__("invalid system:\n  " + "\n  ".join(self.problems))


@dataclass(frozen=True)
class Component:
    """One FMU instance of a system: its name, FMU file and start values of parameters."""

    name: str
    fmu: Path
    parameters: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    """``source.variable -> target.variable``, both by instance and variable name."""

    source: str
    source_variable: str
    target: str
    target_variable: str

    def __str__(self) -> str:
        return f"{self.source}.{self.source_variable} -> {self.target}.{self.target_variable}"


@dataclass
class RunResult:
    """Recorded signals of a run: ``time`` and one column per ``component.variable``.

    ``metadata`` describes the run (FMU hashes, parameters, seeds, package versions, grid,
    algorithm, completeness, log); see :func:`simulate`.
    """

    columns: dict[str, np.ndarray]
    complete: bool
    log: list[str]
    error: str | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def to_csv(self, path: str | Path) -> None:
        """Write the columns to a CSV file and the metadata beside it (see :mod:`.results`)."""
        from .results import write_result

        write_result(self, Path(path))


def make_callbacks(logger) -> fmi2CallbackFunctions:
    """FMI 2.0 callbacks with ``logger(component, instance_name, status, category, message)``
    (bytes arguments) and the C allocator. Keep the returned object alive as long as the
    instance: the FMU holds pointers into it."""
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    return callbacks


def variable_unit(v) -> str | None:
    """The unit of an fmpy ModelVariable, from its own attribute or its declared type."""
    if getattr(v, "unit", None):
        return v.unit
    dt = getattr(v, "declaredType", None)
    return getattr(dt, "unit", None) if dt is not None else None


_FILE_CACHE: dict[tuple, Any] = {}  # (what, path, inode, size, mtime) -> result, for this process


def _cached(what: str, path: Path, compute):
    """``compute()`` for the file ``path`` as it is now (reused while its inode, size and
    modification time stay the same: a sweep or the paper reads the same FMUs for every run)."""
    try:
        st = path.stat()
    except OSError:
        return compute()
    key = (what, str(path.resolve()), st.st_ino, st.st_size, st.st_mtime_ns)
    if key not in _FILE_CACHE:
        if len(_FILE_CACHE) > 256:
            _FILE_CACHE.clear()
        _FILE_CACHE[key] = compute()
    return _FILE_CACHE[key]


def file_sha256(path: str | Path) -> str:
    def compute() -> str:
        digest = hashlib.sha256()
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                digest.update(chunk)
        return digest.hexdigest()

    return _cached("sha256", Path(path), compute)


# --- checking, before anything is instantiated --------------------------------------------

def read_fmu_description(fmu: str | Path) -> tuple[Any, str | None]:
    """``(modelDescription, None)`` of an FMI 2.0 co-simulation FMU, or ``(None, problem)`` if
    the file is missing, unsafe to extract, unreadable or of another kind."""
    fmu = Path(fmu)
    if not fmu.is_file():
        return None, f"FMU file {fmu} does not exist"

    def compute() -> tuple[Any, str | None]:
        try:
            check_archive(fmu)
            md = read_model_description(str(fmu))
        except UnsafeArchiveError as exc:
            return None, str(exc)
        except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exception for bad FMUs
            return None, f"cannot read the modelDescription of {fmu}: {exc}"
        if md.fmiVersion != "2.0" or md.coSimulation is None:
            return None, f"{fmu} is not an FMI 2.0 co-simulation FMU (fmiVersion {md.fmiVersion})"
        return md, None

    return _cached("modelDescription", fmu, compute)  # the description is only read, never changed


@dataclass
class _Plan:
    """What :func:`simulate` checked: model descriptions and resolved variables."""

    mds: dict[str, Any]
    links: list[tuple[str, Any, str, Any]]  # (source name, source var, target name, target var)
    records: list[tuple[str, str, Any]]  # (column, component name, var)
    parameters: dict[str, dict[str, tuple[Any, Any]]]  # comp -> name -> (var, value)


def _coerce(v, value: Any) -> Any:
    """``value`` as the Python type of variable ``v``; ValueError naming the allowed values."""
    t = v.type
    if t == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{value!r} is not a number")
        value = float(value)
        if math.isnan(value):
            raise ValueError("NaN is not a value")
        return value
    if t in ("Integer", "Enumeration"):
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise ValueError(f"{value!r} is not an integer")
        value = int(value)
        if not -(2**31) <= value < 2**31:
            raise ValueError(f"{value} is outside the 32-bit range of an FMI Integer")
        return value
    if t == "Boolean":
        if not isinstance(value, (bool, int)) or value not in (0, 1):
            raise ValueError(f"{value!r} is not a Boolean (true/false)")
        return bool(value)
    if t == "String":
        if not isinstance(value, str):
            raise ValueError(f"{value!r} is not a string")
        return value
    raise ValueError(f"type {t} cannot be set")


def check_system(components: Sequence[Component], connections: Sequence[Connection],
                 record: Sequence[str] | None, where: str = "") -> _Plan:
    """Check components, connections, parameters and records without instantiating anything.

    ``record=None`` means every output of every component. ``where`` prefixes messages (a file
    name). Raises :class:`SystemDefinitionError` listing every problem.
    """
    head = f"{where}: " if where else ""
    problems: list[str] = []
    mds: dict[str, Any] = {}
    variables: dict[str, dict[str, Any]] = {}
    seen_names: set[str] = set()
    for comp in components:
        if comp.name in seen_names:
            problems.append(f"{head}component name '{comp.name}' is used twice")
            continue
        seen_names.add(comp.name)
        if "." in comp.name or not comp.name:
            problems.append(f"{head}component name '{comp.name}' must be non-empty without dots")
        md, problem = read_fmu_description(comp.fmu)
        if problem:
            problems.append(f"{head}component '{comp.name}': {problem}")
            continue
        mds[comp.name] = md
        variables[comp.name] = {v.name: v for v in md.modelVariables}

    def lookup(comp: str, var: str, what: str):
        if comp not in variables:
            if comp not in [c.name for c in components]:
                problems.append(f"{head}{what}: unknown component '{comp}' (have "
                                f"{', '.join(c.name for c in components) or 'none'})")
            return None
        v = variables[comp].get(var)
        if v is None:
            problems.append(f"{head}{what}: component '{comp}' ({mds[comp].modelName}) has no variable '{var}'")
        return v

    links = []
    driven: dict[tuple[str, str], Connection] = {}
    for c in connections:
        what = f"connection {c}"
        sv = lookup(c.source, c.source_variable, what)
        tv = lookup(c.target, c.target_variable, what)
        key = (c.target, c.target_variable)
        if key in driven:
            problems.append(f"{head}{what}: input {c.target}.{c.target_variable} is already driven by "
                            f"{driven[key]}")
        driven[key] = c
        if sv is None or tv is None:
            continue
        if sv.causality not in ("output", "calculatedParameter"):
            problems.append(f"{head}{what}: source has causality '{sv.causality}', not output")
        if tv.causality != "input":
            problems.append(f"{head}{what}: target has causality '{tv.causality}', not input")
        if sv.type != tv.type:
            problems.append(f"{head}{what}: types differ ({sv.type} -> {tv.type})")
        elif sv.type not in _CTYPES:
            problems.append(f"{head}{what}: type {sv.type} cannot be connected (Real, Integer, Boolean)")
        elif variable_unit(sv) != variable_unit(tv):
            problems.append(f"{head}{what}: units differ ('{variable_unit(sv)}' -> '{variable_unit(tv)}'); "
                            "no unit conversion is done")
        links.append((c.source, sv, c.target, tv))

    parameters: dict[str, dict[str, tuple[Any, Any]]] = {}
    for comp in components:
        parameters[comp.name] = {}
        for name, value in dict(comp.parameters).items():
            v = lookup(comp.name, name, f"parameter {comp.name}.{name}")
            if v is None:
                continue
            if v.causality not in ("parameter", "input") or v.variability == "constant":
                problems.append(f"{head}parameter {comp.name}.{name}: causality '{v.causality}', "
                                f"variability '{v.variability}': cannot be set")
                continue
            try:
                parameters[comp.name][name] = (v, _coerce(v, value))
            except ValueError as exc:
                problems.append(f"{head}parameter {comp.name}.{name} ({v.type}): {exc}")

    records = []
    if record is None:
        record = [f"{comp.name}.{v.name}" for comp in components if comp.name in mds
                  for v in mds[comp.name].modelVariables if v.causality == "output"]
    seen = set()
    for r in record:
        comp_name, dot, var = r.partition(".")
        if not dot or r in seen:
            problems.append(f"{head}record '{r}': " + ("listed twice" if dot else "not of the form component.variable"))
            continue
        seen.add(r)
        v = lookup(comp_name, var, f"record '{r}'")
        if v is None:
            continue
        if v.type not in _CTYPES:
            problems.append(f"{head}record '{r}': type {v.type} cannot be recorded (Real, Integer, Boolean)")
            continue
        records.append((r, comp_name, v))
    if problems:
        raise SystemDefinitionError(problems)
    return _Plan(mds, links, records, parameters)


# --- instances ----------------------------------------------------------------------------

class _FmuCallError(FMICallException):
    """An FMU call of instance ``instance`` returned ``status`` > fmi2Warning."""

    def __init__(self, instance: _Instance, function: str, status: int) -> None:
        super().__init__(function, status)
        self.instance = instance
        instance.failed = True


# The FMI functions the master calls every step, declared with plain pointers: ctypes converts a
# c_void_p argument much faster than an array passed for a POINTER(c_double) (0.4 vs 0.8 us per
# call measured here), and the arguments are built once per batch.
_GET_SET = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p)
_DO_STEP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)


def _raw(fmu, name: str, prototype):
    """fmpy's function ``name`` of ``fmu`` called through ``prototype``."""
    return prototype(ctypes.cast(fmu._functions[name], ctypes.c_void_p).value)


class _Buffer:
    """A batch of variables of one type of one FMU: value references and values, allocated once.

    ``get_fn(*args)`` and ``set_fn(*args)`` are its fmi2Get*/fmi2Set* call."""

    def __init__(self, inst: _Instance, typ: str, refs: Sequence[int]) -> None:
        ctype = _CTYPES[typ]
        self.n = len(refs)
        self.vr = (fmi2ValueReference * self.n)(*refs)
        self.values = (ctype * self.n)()
        self.array = np.ctypeslib.as_array(self.values)
        self.args = (inst.component_arg, ctypes.c_void_p(ctypes.addressof(self.vr)), ctypes.c_size_t(self.n),
                     ctypes.c_void_p(ctypes.addressof(self.values)))
        self.get_fn = _raw(inst.fmu, "fmi2Get" + _FUNC[typ], _GET_SET)
        self.set_fn = _raw(inst.fmu, "fmi2Set" + _FUNC[typ], _GET_SET)
        self.typ = typ
        self.inst = inst

    def get(self) -> None:
        status = self.get_fn(*self.args)
        if status > 1:
            raise _FmuCallError(self.inst, f"fmi2Get{_FUNC[self.typ]}", status)

    def set(self) -> None:
        status = self.set_fn(*self.args)
        if status > 1:
            raise _FmuCallError(self.inst, f"fmi2Set{_FUNC[self.typ]}", status)


_EXTRACTED: dict[str, Path] = {}  # SHA-256 of an FMU file -> its folder, for this process
_EXTRACT_ROOT: list[Path] = []


def extracted(fmu: str | Path, sha256: str) -> Path:
    """The folder ``fmu`` is extracted to, once per process and FMU content.

    Kept until the process ends (removed by an ``atexit`` handler), not per run: FMUs whose
    code runs in this process's Python (pythonfmu) import their modules from it, and Python
    keeps those modules for the life of the process, so a later FMU (or run) must still find
    the files they came from.
    """
    folder = _EXTRACTED.get(sha256)
    if folder is not None and folder.is_dir():
        return folder
    if not _EXTRACT_ROOT:
        import atexit

        _EXTRACT_ROOT.append(Path(tempfile.mkdtemp(prefix="sbw_fmus_")))
        atexit.register(shutil.rmtree, _EXTRACT_ROOT[0], True)
    folder = safe_extract(fmu, _EXTRACT_ROOT[0] / sha256[:20])
    _EXTRACTED[sha256] = folder
    return folder


_KEPT: dict[tuple[str, str], _Instance] | None = None  # (FMU SHA-256, component) -> instance


def keep_instances() -> None:
    """From now on, this process keeps each FMU instance after a run and ``fmi2Reset``s it for the
    next run of the same FMU file and component name, instead of instantiating anew (fmpy's
    pattern for loops over many runs; sweep workers use it). The FMI standard's reset returns an
    instance to its state after instantiation, parameters included, so runs stay independent
    (``tests/test_sweep.py`` compares kept and fresh instances). The instances are freed at exit.
    """
    global _KEPT
    if _KEPT is None:
        import atexit

        _KEPT = {}
        atexit.register(release_instances)


def release_instances() -> None:
    """Free the instances :func:`keep_instances` kept (and stop keeping them)."""
    global _KEPT
    kept, _KEPT = _KEPT, None
    for inst in (kept or {}).values():
        inst.free()


def _take(comp: Component, md, folder: Path, sha256: str, log: list[str]) -> _Instance:
    """A fresh or reset instance for ``comp``."""
    if _KEPT is not None:
        inst = _KEPT.pop((sha256, comp.name), None)
        if inst is not None:
            inst.sink = log
            try:
                inst.fmu.reset()
                inst.failed = False
                return inst
            except Exception:  # noqa: BLE001 - an instance that cannot reset is replaced
                inst.failed = True
                inst.free()
    return _Instance(comp, md, folder, log)


def _give_back(inst: _Instance, sha256: str) -> None:
    """Keep ``inst`` for the next run (terminated unless it failed), or free it."""
    if _KEPT is None or not inst.instantiated or (sha256, inst.name) in _KEPT:
        inst.free()
        return
    if not inst.failed:
        try:
            inst.fmu.terminate()
        except Exception:  # noqa: BLE001 - it will be reset (allowed after an error) or replaced
            inst.failed = True
    _KEPT[(sha256, inst.name)] = inst


class _Instance:
    """An instantiated FMU (from its extracted folder)."""

    def __init__(self, comp: Component, md, unzipdir: Path, log: list[str]) -> None:
        self.name = comp.name
        self.md = md
        self.unzipdir = unzipdir
        self.vars = {v.name: v for v in md.modelVariables}

        self.sink = log  # the run's log list (rebound when a kept instance serves another run)

        def logger(_component, instance_name, status, category, message):
            label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
            name = instance_name.decode(errors="replace") if instance_name else comp.name
            text = message.decode(errors="replace") if message else ""
            self.sink.append(f"[{label}] {name}: {text}")

        self.callbacks = make_callbacks(logger)
        self.fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=str(self.unzipdir),
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=comp.name,
        )
        self.instantiated = self.failed = False
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=True)
        self.instantiated = True
        self.component_arg = ctypes.c_void_p(self.fmu.component)
        self.do_step = _raw(self.fmu, "fmi2DoStep", _DO_STEP)

    def call(self, method: str, *args, **kwargs) -> None:
        """An fmpy call (``setupExperiment``, ...); a failure is tagged with this instance."""
        try:
            getattr(self.fmu, method)(*args, **kwargs)
        except FMICallException as exc:
            raise _FmuCallError(self, exc.function, exc.status) from None

    def set(self, v, value: Any) -> None:
        vr = [v.valueReference]
        if v.type == "String":
            self.call("setString", vr, [value])
        elif v.type == "Real":
            self.call("setReal", vr, [value])
        elif v.type == "Boolean":
            self.call("setBoolean", vr, [value])
        else:
            self.call("setInteger", vr, [value])

    def free(self) -> None:
        """Terminate (unless the FMU failed: FMI 2.0 then allows only reset or free) and free."""
        if self.instantiated:
            if not self.failed:
                try:
                    self.fmu.terminate()
                except Exception:  # noqa: BLE001 - a failing terminate must not stop the freeing
                    pass
            self.fmu.freeInstance()  # fmpy unloads the library here too
            self.instantiated = False
        else:
            self.fmu.freeLibrary()


def _buffers(inst: _Instance, variables: Sequence[Any]) -> list[_Buffer]:
    by_type: dict[str, list[int]] = {}
    for v in variables:
        by_type.setdefault(v.type, []).append(v.valueReference)
    return [_Buffer(inst, t, refs) for t, refs in by_type.items()]


# --- the run ------------------------------------------------------------------------------

def _grid(start_time: float, stop_time: float, step_size: float, output_interval: float | None) -> tuple[int, int]:
    for name, value in (("start_time", start_time), ("stop_time", stop_time), ("step_size", step_size)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{name} = {value!r}: allowed a finite number of seconds")
    if not step_size > 0.0:
        raise ValueError(f"step_size = {step_size!r} s: allowed (0, inf) s")
    n_steps = int(round((stop_time - start_time) / step_size))
    if n_steps < 1 or abs(start_time + n_steps * step_size - stop_time) > 1e-9 * max(1.0, abs(stop_time)):
        raise ValueError(
            f"stop_time - start_time = {stop_time - start_time!r} s is not a positive multiple of "
            f"step_size = {step_size!r} s"
        )
    if output_interval is None:
        return n_steps, 1
    every = int(round(output_interval / step_size)) if output_interval > 0 else 0
    if every < 1 or abs(every * step_size - output_interval) > 1e-9 * output_interval:
        raise ValueError(f"output_interval = {output_interval!r} s: allowed a positive multiple of "
                         f"step_size = {step_size!r} s")
    return n_steps, every


def simulate(
    components: Sequence[Component],
    connections: Sequence[Connection],
    stop_time: float,
    step_size: float,
    record: Sequence[str] | None = None,
    *,
    start_time: float = 0.0,
    output_interval: float | None = None,
    algorithm: str = "gauss-seidel",
    where: str = "",
    metadata: Mapping[str, Any] | None = None,
    timeout: float | None = None,
) -> RunResult:
    """Co-simulate ``components`` coupled by ``connections``.

    Parameters
    ----------
    components
        The FMU instances, in Gauss-Seidel stepping order.
    connections
        Output-to-input couplings (Real, Integer or Boolean variables).
    stop_time, step_size, start_time
        Time grid, s: ``t_n = start_time + n step_size`` up to ``stop_time``.
    record
        Signals to record, as ``"component.variable"``; None: every output of every FMU.
    output_interval
        Recording interval, s (a multiple of ``step_size``; default: every step).
    algorithm
        ``"gauss-seidel"`` (default) or ``"jacobi"``.
    where
        Where the system came from (a file name), for error messages and the metadata.
    metadata
        Extra entries for :attr:`RunResult.metadata` (e.g. the scenario).
    timeout
        Wall-time limit, s, checked every 256 steps: a run over it stops like one whose FMU
        failed (rows kept, ``complete`` false, the error says so). None: no limit. It cannot
        interrupt a single FMU call that never returns.

    Returns
    -------
    RunResult
        With metadata: ``algorithm``, ``start_time``, ``stop_time``, ``step_size``,
        ``output_interval``, ``components`` (FMU file, SHA-256, GUID, parameters set),
        ``connections``, ``units`` (of every column, "1" when the FMU declares none),
        ``seeds`` (every parameter whose name ends in ``seed``), ``versions`` (Python and packages),
        ``complete``, ``error``, ``log``, ``rows``, ``wall_time_s``.

    Raises
    ------
    SystemDefinitionError
        Any problem with the FMUs, connections, parameters or records, before instantiation.
    ValueError
        An invalid time grid or algorithm.
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm = {algorithm!r}: allowed {', '.join(ALGORITHMS)}")
    n_steps, every = _grid(start_time, stop_time, step_size, output_interval)
    plan = check_system(components, connections, record, where)
    meta: dict[str, Any] = {
        "system": where or None,
        "algorithm": algorithm,
        "start_time": start_time,
        "stop_time": stop_time,
        "step_size": step_size,
        "output_interval": step_size * every,
        "components": {
            c.name: {
                "fmu": str(Path(c.fmu).resolve()),
                "sha256": file_sha256(c.fmu),
                "guid": plan.mds[c.name].guid,
                "model_name": plan.mds[c.name].modelName,
                "generation_tool": plan.mds[c.name].generationTool,
                "parameters": {k: val for k, (_, val) in plan.parameters[c.name].items()},
            }
            for c in components
        },
        "connections": [str(c) for c in connections],
        "units": {"time": "s"} | {r: variable_unit(v) or "1" for r, _, v in plan.records},
        "seeds": {f"{c}.{k}": val for c, ps in plan.parameters.items() for k, (_, val) in ps.items()
                  if k.endswith("seed")},
        "versions": package_versions(),
    }
    meta.update(metadata or {})
    log: list[str] = []
    instances: dict[str, _Instance] = {}
    wall = time.perf_counter()
    try:
        error = None
        try:
            for comp in components:
                sha = meta["components"][comp.name]["sha256"]
                instances[comp.name] = _take(comp, plan.mds[comp.name], extracted(comp.fmu, sha), sha, log)
        except Exception as exc:  # noqa: BLE001 - instantiation failures are FMU errors
            error = f"instantiating: {exc}"
        if error is None:
            deadline = None if timeout is None else wall + float(timeout)
            result = _run(components, instances, plan, start_time, step_size, n_steps, every, algorithm, log,
                          deadline)
        else:
            result = RunResult(columns={"time": np.empty(0)} | {r: np.empty(0) for r, _, _ in plan.records},
                               complete=False, log=log, error=error)
    finally:
        for name, inst in instances.items():
            _give_back(inst, meta["components"][name]["sha256"])
    meta.update(complete=result.complete, error=result.error, log=list(log),
                rows=len(result.columns["time"]), wall_time_s=time.perf_counter() - wall)
    result.metadata = meta
    return result


def simulate_system(
    system,
    stop_time: float | None = None,
    step_size: float | None = None,
    *,
    record: Sequence[str] | None = None,
    algorithm: str = "gauss-seidel",
    output_interval: float | None = None,
    parameters: Mapping[str, Any] | None = None,
    metadata: Mapping[str, Any] | None = None,
    timeout: float | None = None,
) -> RunResult:
    """Co-simulate a :class:`sim_harness.ssp.System` (see :func:`sim_harness.ssp.load_system`).

    ``stop_time`` defaults to the system's DefaultExperiment, ``step_size`` to the smallest
    default step of its FMUs. ``parameters`` maps ``"component.variable"`` to a value and
    overrides the system's parameter bindings. Everything else is as :func:`simulate`.
    """
    names = system.names
    overrides: dict[str, dict[str, Any]] = {n: {} for n in names}
    problems = []
    for key, value in dict(parameters or {}).items():
        comp, dot, var = key.partition(".")
        if not dot or comp not in overrides:
            problems.append(f"{system.path}: parameter override '{key}': unknown component '{comp}' "
                            f"(have {', '.join(names)}; write component.variable)")
            continue
        overrides[comp][var] = value
    if problems:
        raise SystemDefinitionError(problems)
    components = [
        Component(c.name, c.fmu, {**{k: pv.value for k, pv in c.parameters.items()}, **overrides[c.name]})
        for c in system.components
    ]
    start = system.start_time or 0.0
    if stop_time is None:
        stop_time = system.stop_time
        if stop_time is None:
            raise ValueError(f"{system.path}: no stop time given and no DefaultExperiment stopTime in the system")
    if step_size is None:
        steps = []
        for c in components:
            md, _ = read_fmu_description(c.fmu)
            if md is not None and md.defaultExperiment is not None and md.defaultExperiment.stepSize:
                steps.append(float(md.defaultExperiment.stepSize))
        if not steps:
            raise ValueError(f"{system.path}: no step size given and no FMU declares a default step")
        step_size = min(steps)
    return simulate(components, system.connections, stop_time, step_size, record, start_time=start,
                    output_interval=output_interval, algorithm=algorithm, where=str(system.path),
                    metadata=metadata, timeout=timeout)


LOOP_ENV = "SBW_MASTER_LOOP"
"""Environment variable: ``python`` steps with the Python loop instead of the compiled one
(``sim_harness/_stepper.c``: the same calls in the same order; for comparisons)."""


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
    ``[k, end)`` of it: ``run(jacobi, t0, h, k, end, every, row) -> (k, row, unit, what, index,
    status)``; None when the compiled loop is not built, not wanted (:data:`LOOP_ENV`), or cannot
    run this plan (an FMI function that is not a C function, a connection between types of
    different sizes)."""
    if os.environ.get(LOOP_ENV, "").strip().lower() == "python":
        return None
    try:
        from . import _stepper
    except ImportError:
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

    def run(jacobi, t0, h, k, end, every, row):
        keep  # noqa: B018 - the structures must outlive every call
        return _stepper.run(ctypes.addressof(units), len(plan_steps), jacobi, t0, h, k, end, every,
                            ctypes.addressof(record_calls), len(record_gets), ctypes.addressof(records),
                            len(history), times.ctypes.data, row)

    return run, record_gets


class _TimeoutError(Exception):
    pass


def _run(components, instances, plan: _Plan, t0, h, n_steps, every, algorithm, log,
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
    out_bufs = {n: _buffers(instances[n], out_vars[n]) for n in names}
    in_bufs = {n: _buffers(instances[n], in_vars[n]) for n in names}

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
    record_bufs = {n: _buffers(instances[n], [v for _, v in items]) for n, items in records_of.items()}
    rec_bufs = [b for bufs in record_bufs.values() for b in bufs]
    separate_takes = takes_from(record_bufs)
    takes = takes_from(out_bufs) if merged else separate_takes

    n_rows = n_steps // every + 1
    times = np.full(n_rows, np.nan)
    data = np.full((len(plan.records), n_rows), np.nan)
    row = 0
    error = None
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
        # type, fmi2DoStep, one fmi2Get* per type (_Buffer.set and _Buffer.get inlined: method
        # layers cost more than the small FMUs' calls). Recording copies whole batches (history).
        plan_steps = []
        for n in names:
            inst = instances[n]
            sets = tuple((b.set_fn, *b.args, b) for b in in_bufs[n]) if copies[n] else ()
            gets = tuple((b.get_fn, *b.args, b) for b in out_bufs[n])
            plan_steps.append((inst, inst.do_step, inst.component_arg, tuple(copies[n]), sets, gets))
        jacobi = algorithm == "jacobi"
        stepper = _compiled_plan(plan_steps, in_bufs, out_bufs, names, [] if merged else rec_bufs, history, times)
        if stepper is not None:
            # the same loop compiled (sim_harness/_stepper.c), in chunks: between two, Python runs
            # its signal handlers (Ctrl-C) and checks the deadline (every 256 steps, as below)
            run_steps, record_gets = stepper
            k = 0
            while k < n_steps:
                end = min(n_steps, k + (4096 if deadline is None else 256))
                k, row, unit, what, index, status = run_steps(jacobi, t0, h, k, end, every, row)
                t = t0 + k * h
                if status > 1:
                    if what == 3:
                        b = record_gets[index]
                        raise _FmuCallError(b.inst, f"fmi2Get{_FUNC[b.typ]}", status)
                    inst, n = instances[names[unit]], names[unit]
                    if what == 1:
                        raise _FmuCallError(inst, "fmi2DoStep", status)
                    b = (in_bufs[n] if what == 0 else out_bufs[n])[index]
                    raise _FmuCallError(inst, f"fmi2{'Set' if what == 0 else 'Get'}{_FUNC[b.typ]}", status)
                if deadline is not None and time.perf_counter() > deadline:
                    raise _TimeoutError
        else:  # the Python loop: the same calls as _stepper.c's run_loop
            def take_inputs(inst, cps, sets) -> None:
                for iv, ii, ov, oi in cps:
                    iv[ii] = ov[oi]
                for fn, c_, vr, nv, values, b in sets:
                    if (status := fn(c_, vr, nv, values)) > 1:
                        raise _FmuCallError(inst, f"fmi2Set{_FUNC[b.typ]}", status)

            def give_outputs(inst, gets) -> None:
                for fn, c_, vr, nv, values, b in gets:
                    if (status := fn(c_, vr, nv, values)) > 1:
                        raise _FmuCallError(inst, f"fmi2Get{_FUNC[b.typ]}", status)

            for k in range(n_steps):
                t = t0 + k * h
                if jacobi:  # every FMU steps on the last step's inputs, then all connections transfer
                    for inst, do_step, c, _, _, _ in plan_steps:
                        if (status := do_step(c, t, h, 1)) > 1:
                            raise _FmuCallError(inst, "fmi2DoStep", status)
                    for inst, _, _, _, _, gets in plan_steps:
                        give_outputs(inst, gets)
                    for inst, _, _, cps, sets, _ in plan_steps:
                        take_inputs(inst, cps, sets)
                else:  # Gauss-Seidel: each FMU takes its inputs, steps, and gives its outputs in turn
                    for inst, do_step, c, cps, sets, gets in plan_steps:
                        take_inputs(inst, cps, sets)
                        if (status := do_step(c, t, h, 1)) > 1:
                            raise _FmuCallError(inst, "fmi2DoStep", status)
                        give_outputs(inst, gets)
                if (k + 1) % every == 0:
                    sample(t0 + (k + 1) * h)
                if deadline is not None and not k & 255 and time.perf_counter() > deadline:
                    raise _TimeoutError
    except _TimeoutError:
        error = f"timeout: the run took longer than its wall-time limit; stopped at t = {t:.9g} s"
    except FMICallException as exc:
        last = [m for m in log if m.startswith(("[ERROR]", "[FATAL]", "[DISCARD]"))]
        at = f"in the step from t = {t:.9g} s" if phase == "stepping" else "during initialisation"
        who = f"{exc.instance.name}: " if isinstance(exc, _FmuCallError) else ""
        error = f"{at}: {who}{exc}" + "".join(f" -- {m}" for m in last[-3:])
    for rows_of_batch, _, idx, rows in history:
        if row > 1:
            data[rows, 1:row] = rows_of_batch[1:row, idx].T
    columns = {"time": times[:row].copy()}
    for j, (r, _, _) in enumerate(plan.records):
        columns[r] = data[j, :row].copy()
    return RunResult(columns=columns, complete=error is None, log=log, error=error)


def package_versions() -> dict[str, str]:
    """Versions of Python and of the packages a run depends on (absent ones are skipped)."""
    return dict(_package_versions())


@functools.lru_cache(maxsize=1)
def _package_versions() -> dict[str, str]:  # read once per process (importlib.metadata is slow)
    import platform
    from importlib import metadata as im

    out = {"python": platform.python_version()}
    for pkg in ("sbw-fusion", "fmpy", "pythonfmu", "numpy", "scipy", "filterpy", "pyarrow", "libcosimpy"):
        try:
            out[pkg] = im.version(pkg)
        except im.PackageNotFoundError:
            continue
    return out


__all__ = [
    "ALGORITHMS", "Component", "Connection", "RunResult", "SystemDefinitionError", "check_system",
    "file_sha256", "make_callbacks", "package_versions", "read_fmu_description", "simulate", "simulate_system",
    "variable_unit",
]

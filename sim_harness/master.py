"""A fixed-step co-simulation master for FMI 2.0 co-simulation FMUs, on fmpy.

fmpy simulates one FMU; this couples several. Each FMU is extracted and instantiated
once; every communication point is ``t = t0 + n h`` from a step counter (no drift); the
FMUs step in Gauss-Seidel order (each sees the outputs its predecessors produced in the
same macro step) or Jacobi order (all see the outputs of the previous macro step, so each
connection adds one step of delay). Signals are recorded every ``output_interval``.

A run that hits an FMU error stops, keeps the rows up to that point and reports the
FMU's log messages in :attr:`RunResult.log` with ``complete = False``.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

ALGORITHMS = ("gauss-seidel", "jacobi")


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


@dataclass
class RunResult:
    """Recorded signals of a run: ``time`` and one column per ``component.variable``."""

    columns: dict[str, np.ndarray]
    complete: bool
    log: list[str]
    error: str | None = None

    def to_csv(self, path: str | Path) -> None:
        """Write the columns to a CSV file (written to a temporary name, then renamed)."""
        path = Path(path)
        names = list(self.columns)
        data = np.column_stack([self.columns[n] for n in names])
        tmp = path.with_suffix(path.suffix + ".part")
        np.savetxt(tmp, data, delimiter=",", header=",".join(names), comments="", fmt="%.17g")
        tmp.replace(path)


def make_callbacks(logger) -> fmi2CallbackFunctions:
    """FMI 2.0 callbacks with ``logger(component, instance_name, status, category, message)``
    (bytes arguments) and the C allocator. Keep the returned object alive as long as the
    instance: the FMU holds pointers into it."""
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    return callbacks


class _Instance:
    """An extracted, instantiated FMU with a name -> (type, value reference) table."""

    def __init__(self, comp: Component, workdir: Path, log: list[str]) -> None:
        self.name = comp.name
        self.md = read_model_description(str(comp.fmu))
        if self.md.coSimulation is None:
            raise ValueError(f"{comp.fmu}: not a co-simulation FMU")
        self.unzipdir = extract(str(comp.fmu), unzipdir=str(workdir / comp.name))
        self.vars = {v.name: v for v in self.md.modelVariables}

        def logger(_component, instance_name, status, category, message):
            label = ("OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING")[status]
            log.append(f"[{label}] {instance_name.decode()}: {message.decode(errors='replace')}")

        self.callbacks = make_callbacks(logger)
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=self.unzipdir,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=comp.name,
        )
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=True)
        self.instantiated = True

    def variable(self, name: str):
        try:
            return self.vars[name]
        except KeyError:
            raise KeyError(f"{self.name}: no variable '{name}' in {self.md.modelName}") from None

    def set(self, name: str, value: Any) -> None:
        v = self.variable(name)
        if v.type == "String":
            self.fmu.setString([v.valueReference], [str(value)])
        elif v.type in ("Real", "Integer", "Enumeration", "Boolean"):
            _put(self, v, value)
        else:
            raise TypeError(f"{self.name}.{name}: unsupported type {v.type}")

    def free(self) -> None:
        if self.instantiated:
            try:
                self.fmu.terminate()
            except Exception:  # noqa: BLE001 - a failed FMU may refuse terminate
                pass
            self.fmu.freeInstance()  # fmpy unloads the library here too
            self.instantiated = False
        else:
            self.fmu.freeLibrary()


def simulate(
    components: Sequence[Component],
    connections: Sequence[Connection],
    stop_time: float,
    step_size: float,
    record: Sequence[str],
    *,
    start_time: float = 0.0,
    output_interval: float | None = None,
    algorithm: str = "gauss-seidel",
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
        Signals to record, as ``"component.variable"``.
    output_interval
        Recording interval, s (a multiple of ``step_size``; default: every step).
    algorithm
        ``"gauss-seidel"`` (default) or ``"jacobi"``.
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm {algorithm!r}: allowed {', '.join(ALGORITHMS)}")
    if not (step_size > 0.0) or not np.isfinite(step_size):
        raise ValueError(f"step_size {step_size!r}: allowed (0, inf) s")
    n_steps = int(round((stop_time - start_time) / step_size))
    if n_steps < 1 or abs(start_time + n_steps * step_size - stop_time) > 1e-9 * max(1.0, abs(stop_time)):
        raise ValueError(
            f"stop_time - start_time = {stop_time - start_time!r} s is not a positive multiple of "
            f"step_size {step_size!r} s"
        )
    every = 1 if output_interval is None else int(round(output_interval / step_size))
    if every < 1 or abs(every * step_size - (output_interval or step_size)) > 1e-9:
        raise ValueError(f"output_interval {output_interval!r} s is not a multiple of step_size")

    log: list[str] = []
    workdir = Path(tempfile.mkdtemp(prefix="sbw_cosim_"))
    instances: dict[str, _Instance] = {}
    try:
        for comp in components:
            if comp.name in instances:
                raise ValueError(f"component name '{comp.name}' used twice")
            instances[comp.name] = _Instance(comp, workdir, log)
        links = []
        for c in connections:
            src, dst = instances[c.source], instances[c.target]
            sv, tv = src.variable(c.source_variable), dst.variable(c.target_variable)
            if sv.type != tv.type:
                raise TypeError(f"{c.source}.{c.source_variable} ({sv.type}) -> "
                                f"{c.target}.{c.target_variable} ({tv.type}): types differ")
            links.append((src, sv, dst, tv))
        rec = []
        for r in record:
            comp_name, _, var = r.partition(".")
            inst = instances[comp_name]
            rec.append((r, inst, inst.variable(var)))
        return _run(components, instances, links, rec, start_time, step_size, n_steps, every,
                    algorithm, log)
    finally:
        for inst in instances.values():
            inst.free()
        shutil.rmtree(workdir, ignore_errors=True)


def _get(inst: _Instance, v) -> float:
    vr = [v.valueReference]
    if v.type == "Real":
        return inst.fmu.getReal(vr)[0]
    if v.type == "Boolean":
        return float(inst.fmu.getBoolean(vr)[0])
    return float(inst.fmu.getInteger(vr)[0])


def _put(inst: _Instance, v, value: float) -> None:
    vr = [v.valueReference]
    if v.type == "Real":
        inst.fmu.setReal(vr, [float(value)])
    elif v.type == "Boolean":
        inst.fmu.setBoolean(vr, [bool(value)])
    else:
        inst.fmu.setInteger(vr, [int(value)])


def _run(components, instances, links, rec, t0, h, n_steps, every, algorithm, log) -> RunResult:
    n_rows = n_steps // every + 1
    times = np.full(n_rows, np.nan)
    data = np.full((len(rec), n_rows), np.nan)
    row = 0
    error = None
    inbound: dict[str, list] = {name: [] for name in instances}
    for link in links:
        inbound[link[2].name].append(link)

    def sample(t: float) -> None:
        nonlocal row
        times[row] = t
        for j, (_, inst, v) in enumerate(rec):
            data[j, row] = _get(inst, v)
        row += 1

    try:
        for comp in components:
            inst = instances[comp.name]
            inst.fmu.setupExperiment(startTime=t0)
            for name, value in comp.parameters.items():
                inst.set(name, value)
            inst.fmu.enterInitializationMode()
        for comp in components:
            instances[comp.name].fmu.exitInitializationMode()
        for src, sv, dst, tv in links:
            _put(dst, tv, _get(src, sv))
        sample(t0)
        for n in range(n_steps):
            t = t0 + n * h
            if algorithm == "jacobi":
                values = [(dst, tv, _get(src, sv)) for src, sv, dst, tv in links]
                for dst, tv, value in values:
                    _put(dst, tv, value)
                for comp in components:
                    instances[comp.name].fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            else:
                for comp in components:
                    inst = instances[comp.name]
                    for src, sv, dst, tv in inbound[comp.name]:
                        _put(dst, tv, _get(src, sv))
                    inst.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            if (n + 1) % every == 0:
                sample(t0 + (n + 1) * h)
    except FMICallException as exc:
        error = f"{exc}"
    columns = {"time": times[:row]}
    for j, (r, _, _) in enumerate(rec):
        columns[r] = data[j, :row]
    return RunResult(columns=columns, complete=error is None, log=log, error=error)

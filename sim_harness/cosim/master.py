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
``fmi2Set*`` call per FMU and type, into buffers allocated once (the run's plan, :mod:`.plan`).
The calls of one step, in the algorithm's order (:mod:`.algorithms`), are a step program built
once per run (:mod:`.stepping`); the compiled stepper (``sim_harness/cosim/_stepper.c``, built at
install: the FMUs' functions called through their C addresses, no Python between them) executes
it when it is built; otherwise, or with ``SBW_MASTER_LOOP=python``, the Python stepper executes
the same program; both record the same values (``tests/cosim/test_steppers.py``,
``tests/cosim/test_master_edge.py``). :mod:`.execution` runs it all, :mod:`.recorder` records.

Samples. The record holds the start ``t0`` (after the transfers above), every
``output_interval`` after it (``t0 + k output_interval``) and always the stop time itself as
its last sample: an interval that does not divide the run (0.3 s over 1 s) gives 0, 0.3, 0.6,
0.9 and 1 s, the last one a shorter interval after the one before. A sample at ``t_{n+1}``
holds every FMU's values after its step to ``t_{n+1}``, before any input is set for the next
step: in Gauss-Seidel at the end of the step (an FMU's inputs are only set right before its own
``doStep``); in Jacobi after every FMU has stepped and given its outputs and *before* the
connections transfer, so the record shows the values the connections carry. For an FMU with
direct feedthrough (an output that follows an input at once, ModelStructure/Outputs) that
matters: in Jacobi its sample at ``t_{n+1}`` is computed from the inputs it stepped on (the
sources at ``t_n``: one step of delay per connection, as for every other FMU), which is what
libcosim's observers record (agreement within 1e-9, ``tests/cosim/test_master_edge.py``); in
Gauss-Seidel in signal-flow order it follows its source without delay. A recorded input shows
the value the FMU stepped on in both.

What is recorded by default (``record=None``): every output of every FMU of type Real,
Integer, Enumeration or Boolean (as float64 columns). String outputs cannot be recorded: they
are skipped, named in the log (``[NOTE] master: ...``) and in the metadata's ``not_recorded``;
naming one in ``record`` is an error.

How a run ends. A run in which an FMU call returns fmi2Error, fmi2Fatal or fmi2Discard stops;
the result keeps the rows up to that point, ``complete = False``, and the FMU's log messages are
in :attr:`RunResult.log` and the metadata. Except an FMU that ends the simulation (as
Reference-FMUs' Stair does): its ``fmi2DoStep`` returns fmi2Discard and
``fmi2GetBooleanStatus(fmi2Terminated)`` says true. Then the run ends cleanly after that step
(``complete = True``, no error): the other FMUs complete the step as usual (in Gauss-Seidel the
ones listed after it take their inputs, its outputs as it left them included, and step), no
input is set on it any more, every output is got, and the last sample is taken at its
``fmi2LastSuccessfulTime`` ``t_s`` (the end of the step if it gives none within the step). For
one FMU that is the record fmpy and fmusim make; when ``t_s`` falls inside the step, the other
FMUs' values in that last row are theirs at the end of the step. The metadata's ``stopped`` says
so: ``{"component", "time": t_s, "components", "message": "stopped by the FMU at t = ..."}``
(None for a run that reached its stop time); the command line prints the message. A Discard
without fmi2Terminated stays a failure.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import interrupts
from .archive import UnsafeArchiveError
from .errors import InputError
from .execution import execute
from .fmus import extracted, file_sha256, make_callbacks, max_step_size, read_fmu_description, variable_unit
from .instances import POOL, Instance
from .limits import check_run
from .plan import Grid
from .results import RunResult
from .system import ALGORITHMS, Component, Connection, SystemDefinitionError, check_system


def _grid(start_time: float, stop_time: float, step_size: float, output_interval: float | None) -> tuple[int, int]:
    for name, value in (("start_time", start_time), ("stop_time", stop_time), ("step_size", step_size)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(f"{name} = {value!r}: allowed a finite number of seconds")
    if not step_size > 0.0:
        raise InputError(f"step_size = {step_size!r} s: allowed (0, inf) s")
    n_steps = int(round((stop_time - start_time) / step_size))
    if n_steps < 1 or abs(start_time + n_steps * step_size - stop_time) > 1e-9 * max(1.0, abs(stop_time)):
        raise InputError(
            f"stop_time - start_time = {stop_time - start_time!r} s is not a positive multiple of "
            f"step_size = {step_size!r} s"
        )
    if output_interval is None:
        return n_steps, 1
    every = int(round(output_interval / step_size)) if output_interval > 0 else 0
    if every < 1 or abs(every * step_size - output_interval) > 1e-9 * output_interval:
        raise InputError(f"output_interval = {output_interval!r} s: allowed a positive multiple of "
                         f"step_size = {step_size!r} s")
    return n_steps, every


def check_max_steps(components: Sequence[Component], step_size: float, where: str = "") -> None:
    """Refuse (:class:`SystemDefinitionError`, before any FMU is instantiated) a communication
    step longer than the longest one a component's FMU declares (:func:`.fmus.max_step_size`:
    its fmi2DoStep would refuse the first step)."""
    problems = []
    for c in components:
        largest = max_step_size(c.fmu)
        if largest is not None and not step_size <= largest:
            problems.append(f"{where + ': ' if where else ''}step_size = {step_size!r} s is longer than component "
                            f"'{c.name}' accepts ({Path(c.fmu).name} declares its longest communication step in "
                            f"its modelDescription): allowed (0, {largest!r}] s")
    if problems:
        raise SystemDefinitionError(problems)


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
        Signals to record, as ``"component.variable"``; None: every output of every FMU that can
        be recorded (Real, Integer, Enumeration, Boolean; String outputs are skipped with a note).
    output_interval
        Recording interval, s (a multiple of ``step_size``; default: every step). The stop time
        is always the last sample, also when the interval does not divide the run.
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
        ``not_recorded`` (outputs the default recording skipped: column -> type), ``complete``,
        ``error``, ``stopped`` (how an FMU ended the run, or None), ``log``, ``rows``,
        ``wall_time_s``.

    Raises
    ------
    SystemDefinitionError
        Any problem with the FMUs, connections, parameters or records, or a step longer than an
        FMU declares it accepts (:func:`check_max_steps`), before instantiation.
    UnsafeArchiveError
        An FMU archive whose extraction finds what its central directory hid (an entry larger or
        other than it declares): bad input, not a failed run, so no result is returned.
    InputError
        An invalid time grid or algorithm (a ValueError too).
    """
    if algorithm not in ALGORITHMS:
        raise InputError(f"algorithm = {algorithm!r}: allowed {', '.join(ALGORITHMS)}")
    check_run(components, record, start_time, stop_time, step_size, output_interval, where)  # size
    n_steps, every = _grid(start_time, stop_time, step_size, output_interval)
    plan = check_system(components, connections, record, where)
    check_max_steps(components, step_size, where)
    meta = _metadata(components, connections, plan, where, algorithm, (start_time, stop_time, step_size, every))
    meta.update(metadata or {})
    log: list[str] = [f"[NOTE] master: {r} ({typ}) is not recorded: the default recording takes Real, Integer, "
                      f"Enumeration and Boolean outputs" for r, typ in plan.not_recorded.items()]
    wall = time.perf_counter()
    sha256s = {name: entry["sha256"] for name, entry in meta["components"].items()}
    result = _instantiate_and_run(components, plan, sha256s, Grid(start_time, step_size, n_steps, every), algorithm,
                                  log, wall, timeout)
    meta.update(complete=result.complete, error=result.error, stopped=result.metadata.get("stopped"),
                log=list(log), rows=len(result.columns["time"]), wall_time_s=time.perf_counter() - wall)
    result.metadata = meta
    return result


def _metadata(components: Sequence[Component], connections: Sequence[Connection], plan, where: str, algorithm: str,
              grid: tuple[float, float, float, int]) -> dict[str, Any]:
    """The run's metadata known before it starts (see :func:`simulate`)."""
    start_time, stop_time, step_size, every = grid
    return {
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
        "not_recorded": dict(plan.not_recorded),
    }


def _instantiate_and_run(components: Sequence[Component], plan, sha256s: dict[str, str], grid: Grid, algorithm: str,
                         log: list[str], wall: float, timeout: float | None) -> RunResult:
    """Each FMU instantiated (or taken from the pool), the run, and the instances given back;
    a failure to instantiate is a failed run with no rows."""
    instances: dict[str, Instance] = {}
    # Ctrl-C and SIGTERM wait for the FMU call under way (interrupts: raised inside a pythonfmu
    # FMU's code they crash the host); acted on between two calls, after the instances are freed
    with interrupts.deferred():
        try:
            error = None
            try:
                for comp in components:
                    interrupts.check()
                    sha = sha256s[comp.name]
                    instances[comp.name] = POOL.take(comp, plan.mds[comp.name], extracted(comp.fmu, sha), sha, log)
            except UnsafeArchiveError:  # bad input found only while extracting (a lying central directory)
                raise
            except Exception as exc:  # noqa: BLE001 - instantiation failures are FMU errors
                error = f"instantiating: {exc}"
            interrupts.check()
            if error is None:
                deadline = None if timeout is None else wall + float(timeout)
                return execute(components, instances, plan, grid, algorithm, log, deadline)
            return RunResult(columns={"time": np.empty(0)} | {r: np.empty(0) for r, _, _ in plan.records},
                             complete=False, log=log, error=error)
        finally:
            for name, inst in instances.items():
                POOL.give_back(inst, sha256s[name])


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
    """Co-simulate a :class:`sim_harness.cosim.ssp.System` (see :func:`sim_harness.cosim.ssp.load_system`).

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
            raise InputError(f"{system.path}: no stop time given and no DefaultExperiment stopTime in the system")
    if step_size is None:
        steps = []
        for c in components:
            md, _ = read_fmu_description(c.fmu)
            if md is not None and md.defaultExperiment is not None and md.defaultExperiment.stepSize:
                steps.append(float(md.defaultExperiment.stepSize))
        if not steps:
            raise InputError(f"{system.path}: no step size given and no FMU declares a default step")
        step_size = min(steps)
    return simulate(components, system.connections, stop_time, step_size, record, start_time=start,
                    output_interval=output_interval, algorithm=algorithm, where=str(system.path),
                    metadata=metadata, timeout=timeout)


def fmu_system(path: str | Path):
    """A bare FMU as a one-component system, for :func:`simulate_system` (``sbw-fusion simulate
    X.fmu``): the component is named after the file (its stem, dots as underscores), with no
    connections and no parameter bindings; its start and stop time are those of the FMU's
    DefaultExperiment (its step too, as :func:`simulate_system` takes the FMUs' default step).

    Raises
    ------
    SystemDefinitionError
        The file is missing, unsafe to extract, unreadable, or not an FMI 2.0 co-simulation FMU.
    """
    from .ssp import ComponentSpec, System

    fmu = Path(path)
    md, problem = read_fmu_description(fmu)
    if problem:
        raise SystemDefinitionError([problem])
    name = fmu.stem.replace(".", "_") or "fmu"
    experiment = md.defaultExperiment

    def seconds(value) -> float | None:
        return None if value in (None, "") else float(value)

    start = seconds(experiment.startTime) if experiment is not None else None
    stop = seconds(experiment.stopTime) if experiment is not None else None
    return System(name=name, path=fmu, components=[ComponentSpec(name=name, fmu=fmu, connectors={}, parameters={})],
                  connections=[], start_time=start, stop_time=stop)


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
    "file_sha256", "fmu_system", "make_callbacks", "package_versions", "read_fmu_description", "simulate",
    "simulate_system", "variable_unit",
]

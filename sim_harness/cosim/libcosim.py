"""Run an SSP system in libcosim (through libcosimpy), as a reference for our own master.

:func:`run_libcosim` hands the ``.ssd`` file (or ``.ssp`` archive), unchanged, to
``libcosimpy.CosimExecution.CosimExecution.from_ssp_file`` (libcosimc
``cosim_ssp_fixed_step_execution_create``) and records signals with a time-series observer.
libcosimpy 0.0.6 wraps libcosim/libcosimc 0.11.2 (``cosim_libcosim_version``). What that
version does, from its source (open-simulation-platform/libcosim ``src/cosim/algorithm/
fixed_step_algorithm.cpp``, ``slave_simulator.cpp``, ``execution.cpp``, ``ssp/ssp_loader.cpp``,
``ssp/ssp_parser.cpp``, ``uri.cpp``, ``observer/time_series_observer.cpp``, libcosimc
``src/cosim.cpp``) and confirmed by tracing the FMI calls of our FMUs:

Algorithm
    ``fixed_step_algorithm``, Jacobi-like: every macro step first steps *all* FMUs (each one:
    set the inputs received at the last transfer, ``fmi2DoStep``, get its outputs), waits for
    them, and only then transfers every connection (``calculate_and_transfer``). So each FMU
    sees its inputs as they were at the start of the step, whatever the element order of the
    ``.ssd`` (which libcosim does not keep: the parser stores elements in an unordered map; our
    system comes out as rack=2, vehicle=1, driver=0).

Initialisation (``fixed_step_algorithm::initialize``)
    1. start values and SSP parameter bindings are set in the instantiated state;
    2. ``fmi2SetupExperiment`` + ``fmi2EnterInitializationMode``, outputs read;
    3. N = number of FMUs (+ functions) *initial value iterations* in initialisation mode: set
       the inputs, read the outputs, transfer. The first iteration sends the parameters again;
    4. set the inputs, ``fmi2ExitInitializationMode``, read the outputs, transfer once more.
    Step 0 of the time series is sampled after that (our master, too, propagates the
    connections N times in Initialization Mode, in the listed order). With our FMUs the
    iterations change nothing: their outputs are computed at ``fmi2ExitInitializationMode`` from parameters, so
    in initialisation mode they are still the start values, which equal the inputs' starts.

Time
    Integer nanoseconds. ``fmi2DoStep`` gets ``t_n = n h_ns / 1e9`` and the step size
    ``to_double_duration(h, t_n) = double(t_{n+1}) - double(t_n)`` (``time.hpp``), which is
    off ``h`` by an ulp of ``t`` at most steps (for 1 ms from the step at 8 ms on:
    0.0009999999999999992 s, 0.0010000000000000009 s, ...): ``t_n + h_n == t_{n+1}`` exactly,
    at the price of a step size that jitters in its last bits. Our master passes ``h`` itself.

Threads
    ``cosim_ssp_fixed_step_execution_create`` builds ``fixed_step_algorithm(stepSize)`` with no
    worker-thread count, so its pool has ``std::thread::hardware_concurrency() - 1`` threads
    (none on a one-core machine; then tasks run in the calling thread). Setup, the iterations
    and every ``fmi2DoStep``/get/set run on those pool threads, not on the Python thread (only
    instantiation runs on the caller's thread); on a two-core machine all calls come from the
    one worker. The libcosimc C API has no worker-thread parameter; only an
    ``osp:FixedStepAlgorithm numWorkerThreads`` annotation in the ``.ssd``'s
    ``DefaultExperiment`` (read by ``cosim_ssp_execution_create``) sets it, and there ``1``
    still means one pool thread (``0`` means the calling thread). We leave the ``.ssd`` as it
    is and the count at its default: pythonfmu FMUs are safe on foreign threads, because its
    wrapper takes the GIL with ``PyGILState_Ensure`` and ctypes releases the GIL while
    ``cosim_execution_step`` runs; the FMU instances share no state, so with several workers
    the concurrent ``fmi2DoStep`` calls (serialised by the GIL) give the same results.
    The hop costs time, though: each call is handed to a pool thread, which takes the GIL with
    a fresh Python thread state. ``run_libcosim(..., worker_threads=0)`` runs an annotated copy
    of the ``.ssd`` instead (see there), which steps the FMUs in the calling thread; on
    sbw_plant.ssd that cuts libcosim's time per step markedly (benchmarks/bench_master.py).
    And a hazard: ``initialize`` runs setup and ``fmi2ExitInitializationMode`` as pool tasks
    without a ``try`` (only the ``fmi2DoStep`` tasks catch), so an FMU that fails to initialise
    on a pool thread throws out of the thread: ``std::terminate`` aborts the whole process. In
    the calling thread (``worker_threads=0``) the same failure is a :class:`RuntimeError`.

Observation
    The last-value observer exposes *every* variable of every FMU for getting (each step
    reads all 134 variables of VehiclePlant.fmu), and libcosimpy 0.0.6's sample reader drops
    the last sample when step 0 is among the samples (it trims by counting zero step numbers).
    So we use the time-series observer on just the recorded variables and read its samples
    with ``cosim_observer_slave_get_real_samples`` directly (the count it returns).

Sources
    The ``.ssd`` path is made absolute; each component ``source`` is a URI reference resolved
    against the ``.ssd``'s file URI by RFC 3986 (``merge`` + ``remove_dot_segments``), so
    ``../build/fmus/Driver.fmu`` works. A source is a URI, so spaces and ``%`` in it must be
    percent-encoded. An ``.ssp`` archive (``sbw-fusion pack``) libcosim unpacks itself into a
    temporary folder and reads its ``SystemStructure.ssd`` there, sources relative to it.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Mapping, Sequence
from ctypes import POINTER, c_double, c_int, c_int64, c_size_t, c_uint32
from pathlib import Path
from typing import Any
from urllib.parse import urljoin

import numpy as np

NANOSECONDS = 1_000_000_000
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"


def _nanoseconds(seconds: float, what: str) -> int:
    ns = int(round(seconds * NANOSECONDS))
    if ns <= 0 or abs(ns - seconds * NANOSECONDS) > 1e-3:
        raise ValueError(f"{what} {seconds!r} s is not a positive whole number of nanoseconds")
    return ns


def _last_error() -> str:
    from libcosimpy._internal import get_last_error_message

    return get_last_error_message()


def _real_samples(observer, slave: int, vr: int, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(step numbers, time points in ns, values) of steps ``0 .. count-1`` of a time series."""
    from libcosimpy._internal import libcosimc, wrap_function
    from libcosimpy.CosimObserver import CosimObserver

    values = (c_double * count)()
    steps = (c_int64 * count)()
    times = (c_int64 * count)()
    get = wrap_function(
        lib=libcosimc(),
        funcname="cosim_observer_slave_get_real_samples",
        argtypes=[POINTER(CosimObserver), c_int, c_uint32, c_int64, c_size_t,
                  c_double * count, c_int64 * count, c_int64 * count],
        restype=c_int64,
    )
    n = get(observer.ptr(), slave, vr, 0, count, values, steps, times)
    if n < 0:
        raise RuntimeError(f"libcosim: cannot read samples: {_last_error()}")
    return (np.frombuffer(steps, dtype=np.int64, count=n).copy(),
            np.frombuffer(times, dtype=np.int64, count=n).copy(),
            np.frombuffer(values, dtype=np.float64, count=n).copy())


def _annotate(tree, step_size: float, worker_threads: int) -> None:
    """Add an ``osp:FixedStepAlgorithm`` annotation (``baseStepSize``, ``numWorkerThreads``) to
    the DefaultExperiment of the SSD ``tree``."""
    from lxml import etree

    root = tree.getroot()
    experiment = root.find(f"{{{SSD_NS}}}DefaultExperiment")
    if experiment is None:
        experiment = etree.SubElement(root, f"{{{SSD_NS}}}DefaultExperiment")
    annotations = experiment.find(f"{{{SSD_NS}}}Annotations")
    if annotations is None:
        annotations = etree.SubElement(experiment, f"{{{SSD_NS}}}Annotations")
    annotation = etree.SubElement(annotations, f"{{{SSC_NS}}}Annotation", type="com.opensimulationplatform")
    algorithm = etree.SubElement(annotation, f"{{{OSP_NS}}}Algorithm")
    etree.SubElement(algorithm, f"{{{OSP_NS}}}FixedStepAlgorithm", baseStepSize=repr(step_size),
                     numWorkerThreads=str(worker_threads))
    # declare osp: on the root: libcosim's parser takes every child of osp:Algorithm, an
    # xmlns attribute included, for an algorithm
    etree.cleanup_namespaces(tree, top_nsmap={"osp": OSP_NS})


def annotated_copy(ssd_path: Path, step_size: float, worker_threads: int, folder: Path) -> Path:
    """A copy of ``ssd_path`` in ``folder`` with an ``osp:FixedStepAlgorithm`` annotation
    (:func:`_annotate`) and every component ``source`` made an absolute URI (resolved against
    the original, as libcosim would). An ``.ssp``: a copy of the archive whose
    ``SystemStructure.ssd`` is annotated, every other entry as it was (its sources point into it)."""
    import zipfile

    from lxml import etree

    if ssd_path.suffix.lower() == ".ssp":
        copy = folder / ssd_path.name
        with zipfile.ZipFile(ssd_path) as src, zipfile.ZipFile(copy, "w") as dst:
            for info in src.infolist():
                data = src.read(info)
                if info.filename == "SystemStructure.ssd":
                    tree = etree.ElementTree(etree.fromstring(data))
                    _annotate(tree, step_size, worker_threads)
                    data = etree.tostring(tree, xml_declaration=True, encoding="UTF-8")
                dst.writestr(info, data)
        return copy
    tree = etree.parse(str(ssd_path))
    base = ssd_path.resolve().as_uri()
    for comp in tree.getroot().iter(f"{{{SSD_NS}}}Component"):
        comp.set("source", urljoin(base, comp.get("source")))
    _annotate(tree, step_size, worker_threads)
    copy = folder / ssd_path.name
    tree.write(str(copy), xml_declaration=True, encoding="UTF-8")
    return copy


def run_libcosim(
    ssd_path: str | Path,
    stop_time: float,
    step_size: float,
    record: Sequence[str],
    output_interval: float | None = None,
    parameters: Mapping[str, Any] | None = None,
    *,
    worker_threads: int | None = None,
) -> dict[str, np.ndarray]:
    """Simulate the SSP system ``ssd_path`` in libcosim's fixed-step algorithm.

    Parameters
    ----------
    ssd_path
        The ``.ssd`` file (component sources are resolved relative to it) or an ``.ssp``
        archive, which libcosim reads as it is.
    stop_time, step_size
        s; the run starts at the ``.ssd``'s ``DefaultExperiment`` start time (0 if none) and
        takes ``round((stop_time - start) / step_size)`` macro steps. Both must be whole
        numbers of nanoseconds (libcosim's time unit).
    record
        Real variables to record, as ``"component.variable"``.
    output_interval
        Recording interval, s (a multiple of ``step_size``; default: every step).
    parameters
        Start values ``{"component.variable": value}`` set before initialisation, on top of
        the ``.ssd``'s parameter bindings.
    worker_threads
        None (default): the ``.ssd`` runs unchanged, with libcosim's default pool of
        ``hardware_concurrency() - 1`` threads. A number: libcosim runs
        :func:`annotated_copy` of it with ``numWorkerThreads`` set (0: in the calling thread),
        since the C API has no other way to set it.

    Returns
    -------
    dict
        ``"time"`` (s) and one column per ``record`` entry, from step 0 (after initialisation)
        to the last step, every ``output_interval``.

    The caller's process hosts the FMUs: if they are pythonfmu FMUs it must end through
    :func:`sim_harness.cosim.process.exit_now`.
    """
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    ssd_path = Path(ssd_path).resolve()
    if not ssd_path.is_file():
        raise FileNotFoundError(f"{ssd_path}: no such .ssd or .ssp file")
    h_ns = _nanoseconds(step_size, "step_size")
    every = 1 if output_interval is None else int(round(output_interval / step_size))
    if every < 1 or abs(every * step_size - (output_interval or step_size)) > 1e-9:
        raise ValueError(f"output_interval {output_interval!r} s is not a multiple of step_size")

    if worker_threads is not None:
        if worker_threads < 0:
            raise ValueError(f"worker_threads {worker_threads!r}: allowed 0, 1, 2, ...")
        if int(step_size * NANOSECONDS) != h_ns:  # libcosim truncates baseStepSize * 1e9
            raise ValueError(f"step_size {step_size!r} s: libcosim would read it as "
                             f"{int(step_size * NANOSECONDS)} ns, not {h_ns} ns")

    log_output_level(CosimLogLevel.WARNING)  # libcosim logs every FMI call at debug level
    try:
        if worker_threads is None:
            execution = CosimExecution.from_ssp_file(str(ssd_path), step_size=h_ns)
        else:
            with tempfile.TemporaryDirectory(prefix="sbw_libcosim_") as folder:
                execution = CosimExecution.from_ssp_file(
                    str(annotated_copy(ssd_path, step_size, worker_threads, Path(folder))))
    except AssertionError:  # libcosimpy asserts a non-NULL execution
        raise RuntimeError(f"libcosim cannot load {ssd_path}: {_last_error()}") from None
    try:
        return _run(execution, ssd_path, stop_time, step_size, h_ns, every, record, parameters)
    finally:
        # Free the FMU instances (and libcosim's unpacked copies of the FMUs) now, not at exit.
        del execution


def _run(execution, ssd_path: Path, stop_time: float, step_size: float, h_ns: int, every: int,
         record: Sequence[str], parameters: Mapping[str, Any] | None) -> dict[str, np.ndarray]:
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimObserver import CosimObserver

    slaves = {info.name.decode(): info.index for info in execution.slave_infos()}
    variables: dict[str, dict[str, Any]] = {}

    def lookup(name: str):
        component, _, variable = name.partition(".")
        if component not in slaves:
            raise KeyError(f"{name}: no component '{component}' in {ssd_path.name} "
                           f"(components: {', '.join(sorted(slaves))})")
        index = slaves[component]
        if component not in variables:
            variables[component] = {v.name.decode(): v for v in execution.slave_variables(index)}
        try:
            return index, variables[component][variable]
        except KeyError:
            raise KeyError(f"{name}: component '{component}' has no variable '{variable}'") from None

    for name, value in (parameters or {}).items():
        index, v = lookup(name)
        kind = CosimVariableType(v.type)
        if kind is CosimVariableType.REAL:
            ok = execution.real_initial_value(index, v.reference, float(value))
        elif kind is CosimVariableType.INTEGER:
            ok = execution.integer_initial_value(index, v.reference, int(value))
        elif kind is CosimVariableType.BOOLEAN:
            ok = execution.boolean_initial_value(index, v.reference, bool(value))
        else:
            ok = execution.string_initial_value(index, v.reference, str(value))
        if not ok:
            raise RuntimeError(f"libcosim: cannot set {name} = {value!r}: {_last_error()}")

    observer = CosimObserver.create_time_series()
    if not execution.add_observer(observer):
        raise RuntimeError(f"libcosim: cannot add the observer: {_last_error()}")
    observed = []
    for name in record:
        index, v = lookup(name)
        if CosimVariableType(v.type) is not CosimVariableType.REAL:
            raise TypeError(f"{name}: only Real variables can be recorded")
        if not observer.start_time_series(index, v.reference, CosimVariableType.REAL):
            raise RuntimeError(f"libcosim: cannot observe {name}: {_last_error()}")
        observed.append((name, index, v.reference))

    start_ns = execution.status().current_time
    n_steps = int(round((stop_time - start_ns / NANOSECONDS) / step_size))
    if n_steps < 1 or not math.isclose(start_ns + n_steps * h_ns, stop_time * NANOSECONDS, abs_tol=1.0):
        raise ValueError(f"stop_time {stop_time!r} s is not a whole number of steps of {step_size!r} s "
                         f"after the start time {start_ns / NANOSECONDS!r} s")
    if not execution.step(n_steps):
        raise RuntimeError(f"libcosim: the run failed at t = "
                           f"{execution.status().current_time / NANOSECONDS} s: {_last_error()}")

    columns: dict[str, np.ndarray] = {}
    for name, index, vr in observed:
        steps, times, values = _real_samples(observer, index, vr, n_steps + 1)
        if steps.size != n_steps + 1 or np.any(steps != np.arange(n_steps + 1)):
            raise RuntimeError(f"libcosim: {name}: expected samples of steps 0..{n_steps}, "
                               f"got {steps.size}")
        if "time" not in columns:
            columns["time"] = times[::every] / NANOSECONDS
        columns[name] = values[::every]
    if "time" not in columns:
        columns["time"] = (start_ns + h_ns * np.arange(0, n_steps + 1, every)) / NANOSECONDS
    return columns

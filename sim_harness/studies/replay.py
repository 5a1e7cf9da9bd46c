"""``sbw-fusion replay``: an estimator FMU run open loop over a measured vehicle log.

The map file (TOML) names, for each of the estimator's six inputs, the log's channel and its
unit; optionally a reference torque channel and estimator parameters::

    step = 0.001                                  # s, the FMU's step (default 0.001)
    [inputs]
    steer_angle = { channel = "RoadWhlAng", unit = "deg" }
    vehicle_speed = { channel = "VehSpd", unit = "km/h" }
    yaw_rate = { channel = "YawRate", unit = "deg/s" }
    lateral_accel = { channel = "LatAcc", unit = "g" }
    motor_current = { channel = "MotCurr", unit = "A" }
    rack_position = { channel = "RackPos", unit = "mm" }
    [reference]                                   # optional: the measured torque
    channel = "ColTrq"
    unit = "N.m"
    [parameters]                                  # optional: the FMU's parameters, SI
    observer_bandwidth = 40.0

Logs: CSV (a ``time`` column in s, one column per channel), Parquet (the same), MDF4 (read with
asammdf; each channel on its own raster). Every channel is brought to the FMU's step grid, from
the latest first sample of the channels to the earliest last one, by linear interpolation in
time (a channel sampled at the grid's instants passes unchanged); NaNs in the log reach the FMU as
they are (its ``input_fault`` handles them) and are counted. The FMU is stepped as it runs in the
bench: row 0 holds its outputs after initialisation, row k those of the step from ``t_(k-1)`` to
``t_k`` with row k's inputs. It runs in a fresh worker process (a pythonfmu FMU cannot be
unloaded from the process that hosted it).

Output (``--out DIR``): ``estimates.parquet`` (the grid's time, the SI inputs and every Real
and Boolean output of the FMU), ``report.md`` with the counts, the metrics against the reference
when there is one, and a figure. A log shorter than one step, a missing channel, an unknown unit
or a time base that does not increase is refused with a message that names it, before anything
is written.
"""

from __future__ import annotations

import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..cosim.errors import InputError

#: the estimator's inputs, in the order of sbw_estimator.estimator.FusionEstimator.step, and
#: the units a log may give each in (factor to SI, offset 0)
INPUTS = ("steer_angle", "vehicle_speed", "yaw_rate", "lateral_accel", "motor_current", "rack_position")
_ANGLE = {"rad": 1.0, "deg": math.pi / 180.0}
_RATE = {"rad/s": 1.0, "deg/s": math.pi / 180.0}
UNITS = {
    "steer_angle": _ANGLE,
    "vehicle_speed": {"m/s": 1.0, "km/h": 1.0 / 3.6},
    "yaw_rate": _RATE,
    "lateral_accel": {"m/s2": 1.0, "g": 9.80665},
    "motor_current": {"A": 1.0, "mA": 1e-3},
    "rack_position": {"m": 1.0, "mm": 1e-3},
    "reference": {"N.m": 1.0, "N.cm": 1e-2},
}
LOG_SUFFIXES = (".csv", ".parquet", ".mf4", ".mdf")


class ReplayError(InputError):
    """A log or a map the replay cannot take (the message names the file, the channel, what is allowed)."""


@dataclass(frozen=True)
class ChannelMap:
    channel: str
    unit: str
    factor: float


@dataclass(frozen=True)
class ReplayMap:
    inputs: dict[str, ChannelMap]
    reference: ChannelMap | None = None
    parameters: dict[str, Any] = field(default_factory=dict)
    step: float = 1e-3


def load_map(path: str | Path) -> ReplayMap:
    from .scenario import read_toml

    path = Path(path)
    _, raw = read_toml(path, ReplayError, f"map file {path} does not exist")
    unknown = set(raw) - {"inputs", "reference", "parameters", "step"}
    if unknown:
        raise ReplayError(f"{path}: unknown key(s) {', '.join(sorted(unknown))}; allowed: inputs, reference, "
                          "parameters, step")

    def channel(where: str, table: Any, units: dict[str, float]) -> ChannelMap:
        if not isinstance(table, dict) or set(table) != {"channel", "unit"} or not isinstance(table["channel"], str):
            raise ReplayError(f"{path}: {where} must be {{ channel = \"...\", unit = \"...\" }}, got {table!r}")
        if table["unit"] not in units:
            raise ReplayError(f"{path}: {where}: unknown unit {table['unit']!r} for channel {table['channel']!r}; "
                              f"allowed: {', '.join(units)}")
        return ChannelMap(table["channel"], table["unit"], units[table["unit"]])

    inputs = raw.get("inputs")
    if not isinstance(inputs, dict):
        raise ReplayError(f"{path}: [inputs] is missing: a table naming the log's channel for each of "
                          f"{', '.join(INPUTS)}")
    missing, extra = [n for n in INPUTS if n not in inputs], sorted(set(inputs) - set(INPUTS))
    if missing or extra:
        raise ReplayError(f"{path}: [inputs] must name exactly {', '.join(INPUTS)}"
                          + (f"; missing {', '.join(missing)}" if missing else "")
                          + (f"; unknown {', '.join(extra)}" if extra else ""))
    mapped = {n: channel(f"inputs.{n}", inputs[n], UNITS[n]) for n in INPUTS}
    reference = channel("[reference]", raw["reference"], UNITS["reference"]) if "reference" in raw else None
    parameters = raw.get("parameters", {})
    if not isinstance(parameters, dict) or not all(isinstance(v, (int, float, str)) and not isinstance(v, bool)
                                                   for v in parameters.values()):
        raise ReplayError(f"{path}: [parameters] must be a table of name = number or string")
    step = raw.get("step", 1e-3)
    if isinstance(step, bool) or not isinstance(step, (int, float)) or not 0.0 < step <= 1.0:
        raise ReplayError(f"{path}: step must be a number of seconds in (0, 1], got {step!r}")
    return ReplayMap(mapped, reference, dict(parameters), float(step))


def read_log(path: str | Path, channels: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each of ``channels`` of the log as (time s, values), in the log's own units."""
    path = Path(path)
    if not path.is_file():
        raise ReplayError(f"log {path} does not exist")
    suffix = path.suffix.lower()
    if suffix not in LOG_SUFFIXES:
        raise ReplayError(f"log {path}: unknown format {suffix!r}; allowed: {', '.join(LOG_SUFFIXES)}")
    try:
        return _read_log(path, suffix, channels)
    except ReplayError:
        raise
    except ValueError as exc:  # the readers' own (not UTF-8, ragged rows, not Parquet): the log, not the code
        raise ReplayError(str(exc)) from exc


def _read_log(path: Path, suffix: str, channels: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if suffix in (".mf4", ".mdf"):
        from asammdf import MDF

        with MDF(str(path)) as mdf:
            present = set(mdf.channels_db)
            for name in channels:
                if name not in present:
                    raise ReplayError(f"log {path}: no channel {name!r} (the map names it)")
                signal = mdf.get(name)
                out[name] = (np.asarray(signal.timestamps, dtype=float), np.asarray(signal.samples, dtype=float))
    else:
        if suffix == ".csv":
            import csv

            with open(path, newline="", encoding="utf-8") as fh:
                rows = list(csv.reader(fh))
            if not rows:
                raise ReplayError(f"log {path}: empty")
            header = [h.strip() for h in rows[0]]
            try:
                data = np.array([[float(x) if x.strip() else math.nan for x in r] for r in rows[1:]], dtype=float)
            except ValueError as exc:
                raise ReplayError(f"log {path}: a value that is not a number ({exc})") from None
            data = data.reshape(len(rows) - 1, len(header))
            columns = {h: data[:, j] for j, h in enumerate(header)}
        else:
            import pyarrow.parquet as pq

            table = pq.read_table(path)
            columns = {n: np.asarray(table.column(n).to_numpy(zero_copy_only=False), dtype=float)
                       for n in table.column_names}
        if "time" not in columns:
            raise ReplayError(f"log {path}: no 'time' column (s)")
        for name in channels:
            if name not in columns:
                raise ReplayError(f"log {path}: no channel {name!r} (the map names it)")
            out[name] = (columns["time"], columns[name])
    for name, (t, _) in out.items():
        if t.size < 2 or not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0.0):
            raise ReplayError(f"log {path}: the time base of channel {name!r} does not increase strictly "
                              "(or has fewer than 2 samples, or a non-finite time)")
    return out


def resample(log: dict[str, tuple[np.ndarray, np.ndarray]], step: float, path: Path) -> tuple[np.ndarray, dict]:
    """The grid ``t0 + k step`` over the time all channels cover, and each channel on it."""
    t0 = max(t[0] for t, _ in log.values())
    t1 = min(t[-1] for t, _ in log.values())
    n = int(math.floor((t1 - t0) / step * (1.0 + 1e-12))) + 1
    if t1 - t0 < step:
        raise ReplayError(f"log {path}: the channels cover {max(t1 - t0, 0.0):.6g} s together, less than one "
                          f"step of {step:g} s")
    grid = t0 + step * np.arange(n)
    out = {}
    for name, (t, v) in log.items():
        at = np.searchsorted(t, grid)
        exact = (at < t.size) & (t[np.minimum(at, t.size - 1)] == grid)
        # between two samples np.interp is NaN if either is; at a sample it would be NaN beside a NaN
        # neighbour too (0 * NaN), so the samples the grid meets are taken as they are
        values = np.interp(grid, t, v)
        values[exact] = v[at[exact]]
        out[name] = values
    return grid, out


def run_fmu(fmu: str, time: np.ndarray, inputs: dict[str, np.ndarray], parameters: dict[str, Any],
            step: float) -> dict[str, np.ndarray]:
    """Worker: ``fmu`` stepped over the inputs (SI), every Real and Boolean output per row."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(fmu)
    unzipped = extract(fmu)
    variables = {v.name: v for v in md.modelVariables}
    for name in (*inputs, *parameters):
        if name not in variables:
            raise ReplayError(f"{fmu}: no variable {name!r}")
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="replay")
    outputs = [v for v in md.modelVariables if v.causality == "output" and v.type in ("Real", "Boolean")]
    real_in = [variables[n].valueReference for n in INPUTS]
    rows = np.empty((time.size, len(outputs)))
    real_out = [v.valueReference for v in outputs if v.type == "Real"]
    bool_out = [v.valueReference for v in outputs if v.type == "Boolean"]
    order = [v for v in outputs if v.type == "Real"] + [v for v in outputs if v.type == "Boolean"]
    slave.instantiate()
    try:
        slave.setupExperiment(startTime=float(time[0]))
        slave.enterInitializationMode()
        for name, value in parameters.items():
            vr = [variables[name].valueReference]
            (slave.setString(vr, [value]) if isinstance(value, str) else slave.setReal(vr, [float(value)]))
        slave.exitInitializationMode()
        data = np.column_stack([inputs[n] for n in INPUTS])

        def read() -> list[float]:
            return [*slave.getReal(real_out), *map(float, slave.getBoolean(bool_out))] if bool_out else \
                list(slave.getReal(real_out))

        rows[0] = read()
        for k in range(1, time.size):
            slave.setReal(real_in, list(data[k]))
            slave.doStep(currentCommunicationPoint=float(time[0] + (k - 1) * step), communicationStepSize=step)
            rows[k] = read()
        slave.terminate()
    finally:
        slave.freeInstance()
    return {v.name: rows[:, j].copy() for j, v in enumerate(order)}


@dataclass
class ReplayResult:
    time: np.ndarray
    inputs: dict[str, np.ndarray]
    outputs: dict[str, np.ndarray]
    reference: np.ndarray | None
    nan_counts: dict[str, int]
    metrics: list[dict[str, Any]] | None


def replay(log_path: str | Path, map_path: str | Path, fmu: str | Path) -> ReplayResult:
    """Read, resample and run (see the module docstring); writes nothing."""
    m = load_map(map_path)
    fmu = Path(fmu)
    if not fmu.is_file():
        raise ReplayError(f"FMU {fmu} does not exist (make fmus builds build/fmus/SbwTorqueEstimator*.fmu)")
    names = [c.channel for c in m.inputs.values()] + ([m.reference.channel] if m.reference else [])
    log = read_log(log_path, names)
    grid, sampled = resample(log, m.step, Path(log_path))
    si = {n: sampled[c.channel] * c.factor if c.factor != 1.0 else sampled[c.channel] for n, c in m.inputs.items()}
    reference = None if m.reference is None else sampled[m.reference.channel] * m.reference.factor
    nan_counts = {n: int(np.isnan(v).sum()) for n, v in si.items()}
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=context) as pool:
        try:
            outputs = pool.submit(run_fmu, str(fmu), grid, si, m.parameters, m.step).result()
        except ReplayError:
            raise
        except Exception as exc:  # noqa: BLE001 - not an FMU we can run (or it failed): say which, exit 2
            raise ReplayError(f"FMU {fmu}: {type(exc).__name__}: {exc} (allowed: an FMI 2.0 co-simulation FMU "
                              "with the estimator's inputs, e.g. build/fmus/SbwTorqueEstimator.fmu)") from None
    metrics = None
    if reference is not None:
        from .metrics import evaluate

        ok = np.isfinite(reference)
        estimates = {k[len("torque_"):]: v[ok] for k, v in outputs.items() if k.startswith("torque_")}
        metrics = evaluate(grid[ok], reference[ok], estimates, settle=0.0)
    return ReplayResult(grid, si, outputs, reference, nan_counts, metrics)


def replay_folder(log_path: str | Path, out: str | Path, *, force: bool = False):
    """The replay's result folder: refused if it holds anything but a replay of the same log
    (unless ``force``); written beside and swapped in whole."""
    from ..cosim.outdir import ResultFolder

    return ResultFolder(out, identity=f"a replay of {Path(log_path).resolve()}", force=force)


def write_replay(result: ReplayResult, folder: Path, log_path: Path, fmu: Path) -> None:
    """``estimates.parquet``, ``report.md`` and ``estimates.png`` into ``folder``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = {"time": result.time, **result.inputs, **result.outputs}
    if result.reference is not None:
        columns["reference_torque"] = result.reference
    pq.write_table(pa.table({k: pa.array(np.asarray(v, dtype=float)) for k, v in columns.items()}),
                   folder / "estimates.parquet")
    lines = [f"# Replay of {log_path.name}", "", f"`sbw-fusion replay` of `{log_path}` through `{fmu.name}`: "
             f"{result.time.size} samples from {result.time[0]:.6g} s to {result.time[-1]:.6g} s.", "",
             "NaN samples per input (they reach the FMU, whose `input_fault` flags them): "
             + ", ".join(f"{k} {v}" for k, v in result.nan_counts.items()) + "; samples the FMU flagged: "
             f"{int(np.sum(result.outputs.get('input_fault', np.zeros(1)) > 0.5))}.", ""]
    if result.metrics:
        lines += ["| estimate | RMSE (N.m) | max error (N.m) | lag (ms) |", "|---|---|---|---|"]
        lines += [f"| {r['method']} | {r['rmse']:.4f} | {r['max_error']:.4f} | "
                  f"{'-' if r['lag_ms'] is None else format(r['lag_ms'], '.1f')} |" for r in result.metrics]
    else:
        lines.append("No reference channel in the map: no metrics.")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.5))
    if result.reference is not None:
        ax.plot(result.time, result.reference, "k", lw=1.2, label="reference")
    for name in ("torque_fusion", "torque_do", "torque_dr"):
        if name in result.outputs:
            ax.plot(result.time, result.outputs[name], lw=0.8, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("torque (N.m)")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / "estimates.png", dpi=110)
    plt.close(fig)
    lines += ["", "![estimates](estimates.png)", ""]
    (folder / "report.md").write_text("\n".join(lines), encoding="utf-8")

"""Regression of a run against a stored reference result, inside a tolerance tube.

As the csv-compare tool of Modelica's regression tests does it: around the reference signal
``y_r(t)`` the tube is, at each reference instant ``t``,

    [ min_{|s - t| <= time_tol} (y_r(s) - tol(s)),  max_{|s - t| <= time_tol} (y_r(s) + tol(s)) ],
    tol(s) = abs_tol + rel_tol |y_r(s)|,

so that an edge that comes a little early or late (within ``time_tol``) stays inside, and the run's
signal, taken at the reference's instants (linear interpolation where the time bases differ), must
lie in it. :func:`compare` reports per signal the first time it leaves its tube and how far out it
is there, and the largest excursion.

A scenario names its reference in ``[regression]``::

    [regression]
    file = "reference/sine_1hz.parquet"    # relative to the scenario file; .parquet or .csv
    signals = ["estimator.torque_fusion"]   # default: every signal of the reference file
    abs_tol = 1e-6                          # in each signal's unit
    rel_tol = 1e-4                          # 1
    time_tol = 0.002                        # s

``sbw-fusion check --update-reference`` writes the reference files from the runs (atomically).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class RegressionSpec:
    file: Path
    signals: tuple[str, ...] | None = None
    abs_tol: float = 1e-6
    rel_tol: float = 1e-4
    time_tol: float = 0.0


@dataclass(frozen=True)
class TubeResult:
    """A signal against its tube: ``first_time`` (s) where it first leaves it and ``excess`` how far
    outside it is there; ``worst`` the largest excursion over the run (all 0 / None if inside)."""

    signal: str
    passed: bool
    first_time: float | None = None
    excess: float = 0.0
    worst: float = 0.0
    missing: str | None = None


def tube(t: np.ndarray, y: np.ndarray, abs_tol: float, rel_tol: float,
         time_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """The tube's lower and upper edges at the reference instants ``t`` (see the module docstring)."""
    tol = abs_tol + rel_tol * np.abs(y)
    low, high = y - tol, y + tol
    if time_tol <= 0.0 or t.size < 2:
        return low, high
    lo_edge = np.searchsorted(t, t - time_tol * (1 + 1e-12), side="left")
    hi_edge = np.searchsorted(t, t + time_tol * (1 + 1e-12), side="right")
    out_low, out_high = np.empty_like(low), np.empty_like(high)
    for i in range(t.size):  # (windows of a few samples: plain is fast enough and obviously right)
        out_low[i] = low[lo_edge[i]:hi_edge[i]].min()
        out_high[i] = high[lo_edge[i]:hi_edge[i]].max()
    return out_low, out_high


def compare(run: dict[str, np.ndarray], reference: dict[str, np.ndarray], spec: RegressionSpec) -> list[TubeResult]:
    """Each signal of ``spec`` (or of the reference) of ``run`` against the reference's tube."""
    t_ref = np.asarray(reference["time"], dtype=float)
    t_run = np.asarray(run["time"], dtype=float)
    names = spec.signals or tuple(k for k in reference if k != "time")
    results = []
    for name in names:
        if name not in reference or name not in run:
            where = "the reference" if name not in reference else "the run"
            results.append(TubeResult(name, False, missing=f"{name} is not in {where}"))
            continue
        y_ref = np.asarray(reference[name], dtype=float)
        y = np.interp(t_ref, t_run, np.asarray(run[name], dtype=float))
        inside = (t_ref >= t_run[0]) & (t_ref <= t_run[-1])
        low, high = tube(t_ref, y_ref, spec.abs_tol, spec.rel_tol, spec.time_tol)
        out = np.where(y < low, low - y, np.where(y > high, y - high, 0.0))
        out[~inside] = math.inf  # the run ended before the reference does (or starts after it)
        out[np.isnan(y) != np.isnan(y_ref)] = math.inf
        bad = np.flatnonzero(out > 0.0)
        if bad.size == 0:
            results.append(TubeResult(name, True))
        else:
            i = int(bad[0])
            results.append(TubeResult(name, False, float(t_ref[i]), float(out[i]), float(out[bad].max())))
    return results


def write_reference(run: dict[str, np.ndarray], spec: RegressionSpec) -> Path:
    """The run's signals (those of ``spec``, or every one) as the reference file, atomically."""
    from ..cosim.results import atomic_write

    names = ("time", *(spec.signals or [k for k in run if k != "time"]))
    missing = [n for n in names if n not in run]
    if missing:
        raise ValueError(f"{spec.file}: the run did not record {', '.join(missing)} (add them to record)")
    spec.file.parent.mkdir(parents=True, exist_ok=True)
    if spec.file.suffix.lower() == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table({n: pa.array(np.asarray(run[n], dtype=float)) for n in names})
        atomic_write(spec.file, lambda tmp: pq.write_table(table, tmp))
    else:
        data = np.column_stack([np.asarray(run[n], dtype=float) for n in names])
        atomic_write(spec.file, lambda tmp: np.savetxt(tmp, data, delimiter=",", header=",".join(names),
                                                       comments="", fmt="%.17g"))
    return spec.file


def read_reference(spec: RegressionSpec) -> dict[str, np.ndarray]:
    """The reference file's columns (``time`` first): a file :func:`write_reference` wrote, or any
    result file (:func:`sim_harness.cosim.results.read_result`: ``sbw-fusion run``'s result.parquet)."""
    from ..cosim.results import read_result

    if not spec.file.is_file():
        raise FileNotFoundError(f"reference {spec.file} does not exist (write it: sbw-fusion check --update-reference)")
    columns, _ = read_result(spec.file)
    return {n: np.asarray(v, dtype=float) for n, v in columns.items()}

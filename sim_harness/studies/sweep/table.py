"""``metrics.parquet``: one row per run and method (one per failed run, method null, ``error``
set) with every swept parameter as a column, in the order of the runs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from ...cosim.results import atomic_write
from .schema import Sweep

if TYPE_CHECKING:
    from .runner import SweepResult

METRICS = ("rmse", "max_error", "lag_ms", "lag_percent", "amplitude_error")
UNITS = {"rmse": "N.m", "max_error": "N.m", "lag_ms": "ms", "lag_percent": "%", "amplitude_error": "N.m",
         "wall_time_s": "s"}


def metrics_table(sweep: Sweep, result: SweepResult):
    """metrics.parquet's table: run_id, status, error, the swept parameters, method and metrics."""
    import pyarrow as pa

    columns: dict[str, list] = {k: [] for k in ("run_id", "index", "status", "error", *sweep.swept, "method",
                                                 *METRICS, "wall_time_s")}
    for run in result.runs:
        rec = result.records[run.run_id]
        rows = rec.get("rows") if rec.get("status") == "ok" else [None]
        for row in rows:
            columns["run_id"].append(run.run_id)
            columns["index"].append(run.index)
            columns["status"].append(rec.get("status"))
            columns["error"].append(rec.get("error"))
            for k in sweep.swept:
                columns[k].append(run.params.get(k))
            columns["method"].append(None if row is None else row["method"])
            for m in METRICS:
                columns[m].append(None if row is None else row.get(m))
            columns["wall_time_s"].append(rec.get("wall_time_s"))
    table = pa.table(columns)
    return table.replace_schema_metadata({"units": json.dumps(UNITS), "sweep": sweep.name})


def write_metrics(sweep: Sweep, result: SweepResult) -> Path:
    """Write ``metrics.parquet`` into the sweep's folder (atomically); its path."""
    import pyarrow.parquet as pq

    table = metrics_table(sweep, result)
    path = result.out / "metrics.parquet"
    atomic_write(path, lambda tmp: pq.write_table(table, tmp))
    return path

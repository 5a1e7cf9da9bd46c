"""One run of a sweep, on a Dask worker: co-simulate it, score its estimates, write its time
series and then its record (:func:`run_one`). A failing run is recorded, never raised.
"""

from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from ...cosim.limits import Limits, allowing, current
from ...cosim.results import atomic_write
from .expansion import Run, signals
from .schema import SCENARIO_KEYS, Sweep
from .variables import load_sweep


def run_one(sweep_file: str, run: Run, out_dir: str, limits: Limits | None = None) -> dict[str, Any]:
    """Worker task: co-simulate and score one run (under the client's ``limits``); write its time
    series and record. Never raises for a failing run: the record carries ``status = "error"``
    and the message."""
    from ...cosim.instances import POOL

    POOL.keep()  # each worker process: extract once, instantiate once, reset per run
    start = time.perf_counter()
    record: dict[str, Any] = {"run_id": run.run_id, "index": run.index, "params": run.params,
                              "worker": f"{socket.gethostname()}:{os.getpid()}"}
    out = Path(out_dir)
    try:
        with allowing(limits or current()):
            record.update(_simulate_and_score(load_sweep(sweep_file), run, out))
    except Exception as exc:  # noqa: BLE001 - the sweep records it and goes on
        record.update(status="error", error=f"{type(exc).__name__}: {exc}")
    record["wall_time_s"] = time.perf_counter() - start
    write_record(out, record)
    return record


def write_record(out: Path, record: dict[str, Any]) -> None:
    """``out/runs/<run_id>.json``, atomically: its presence marks the run finished."""
    text = json.dumps(record, indent=1, default=float)
    atomic_write(out / "runs" / f"{record['run_id']}.json", lambda tmp: tmp.write_text(text, encoding="utf-8"))


def _simulate_and_score(sweep: Sweep, run: Run, out: Path) -> dict[str, Any]:
    import numpy as np

    from ...cosim.results import write_result
    from ..metrics import evaluate
    from ..scenario import simulate_scenario

    scenario = sweep.scenario
    top = {k: v for k, v in run.params.items() if k in SCENARIO_KEYS}
    params = {k: v for k, v in run.params.items() if k not in SCENARIO_KEYS}
    scenario = replace(scenario, **{k: float(v) for k, v in top.items()},
                       parameters={**scenario.parameters, **params})
    spec = scenario.metrics
    record = signals(sweep)
    meta = {"sweep": {"name": sweep.name, "file": str(sweep.path), "run_id": run.run_id, "params": run.params}}
    result = simulate_scenario(scenario, record, metadata=meta, timeout=sweep.timeout)
    if not result.complete:
        raise RuntimeError(result.error)
    c = result.columns
    estimates = {m: c[s] for m, s in spec.estimates.items()}
    for m, values in estimates.items():
        if not np.all(np.isfinite(values)):
            raise FloatingPointError(f"estimate {m} ({spec.estimates[m]}) has non-finite samples")
    if sweep.oracle:
        from ..oracle import run_oracle
        from ..paper import plant_overrides

        mu, plant = plant_overrides(scenario)
        estimates["oracle"] = run_oracle(c, mu, **plant)
        c = {**c, "oracle.torque": estimates["oracle"]}
        result.columns = c
        result.metadata["units"]["oracle.torque"] = "N.m"
    rows = evaluate(c["time"], c[spec.truth], estimates, settle=spec.settle_time, frequency=spec.frequency)
    folder = out / "timeseries" / f"run_id={run.run_id}"
    folder.mkdir(parents=True, exist_ok=True)
    write_result(result, folder / "data.parquet")
    return {"status": "ok", "rows": rows, "simulated_s": float(c["time"][-1]),
            "cosim_wall_time_s": float(result.metadata["wall_time_s"])}

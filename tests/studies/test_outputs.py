"""Whose result a folder holds when it has no mark yet (written before marks existed): a sweep,
an interrupted sweep, a paper evaluation, a run (sim_harness.studies.outputs)."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from sim_harness.cosim.outdir import MARK_NAME, OutputPathError
from sim_harness.cosim.results import META_KEY
from sim_harness.studies.outputs import paper_folder, run_folder, sweep_folder


def names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())



def test_results_without_a_mark_are_recognised_from_their_files(tmp_path):
    sweep = tmp_path / "sweep"
    (sweep / "runs").mkdir(parents=True)
    table = pa.table({"run_id": ["a"]}).replace_schema_metadata({"sweep": "mu_speed"})
    pq.write_table(table, sweep / "metrics.parquet")
    with sweep_folder("mu_speed", sweep):
        pass
    with pytest.raises(OutputPathError, match="not a previous result of the sweep 'other' \\(it holds the sweep "
                                              "'mu_speed'\\)"):
        with sweep_folder("other", sweep):
            pass
    interrupted = tmp_path / "interrupted"  # no metrics.parquet yet: the name in a run's time series
    (interrupted / "timeseries" / "run_id=a").mkdir(parents=True)
    meta = {"columns": ["time"], "sweep": {"name": "mu_speed"}}
    pq.write_table(pa.table({"time": [0.0]}).replace_schema_metadata({META_KEY: json.dumps(meta).encode()}),
                   interrupted / "timeseries" / "run_id=a" / "data.parquet")
    with sweep_folder("mu_speed", interrupted):
        pass

    paper = tmp_path / "paper"
    paper.mkdir()
    (paper / "runs.json").write_text(json.dumps({"runs": {}}))
    (paper / "metrics.csv").write_text("scenario,method\n")
    with paper_folder(paper) as folder:
        (folder.work / "report.md").write_text("new")
    assert names(paper) == [MARK_NAME, "report.md"]

    run = tmp_path / "run"
    run.mkdir()
    meta = {"columns": ["time"], "scenario": {"name": "dlc_mu08"}}
    pq.write_table(pa.table({"time": [0.0]}).replace_schema_metadata({META_KEY: json.dumps(meta).encode()}),
                   run / "result.parquet")
    with run_folder("dlc_mu08", run):
        pass
    with pytest.raises(OutputPathError, match="it holds the run of scenario 'dlc_mu08'"):
        with run_folder("dlc_mu05", run):
            pass

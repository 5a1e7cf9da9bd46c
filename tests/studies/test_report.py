"""The run report: metrics.csv from known signals, figures, and an incomplete run flagged."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from sim_harness.cosim.master import RunResult
from sim_harness.cosim.results import write_result
from sim_harness.studies.report import ReportError, write_report

SPEC = {"truth": "vehicle.feedback_torque_true", "settle_time": 1.0, "frequency": 1.0,
        "estimates": {"late": "est.late", "offset": "est.offset"}}


def run_folder(tmp_path, complete=True):
    t = np.arange(6001) * 1e-3
    truth = 3.0 * np.sin(2 * np.pi * t)
    cols = {"time": t, "vehicle.feedback_torque_true": truth,
            "est.late": 3.0 * np.sin(2 * np.pi * (t - 0.020)),  # 20 ms behind
            "est.offset": truth + 0.1}
    meta = {"scenario": {"name": "synthetic", "metrics": SPEC}, "algorithm": "gauss-seidel",
            "units": {"time": "s", "vehicle.feedback_torque_true": "N.m", "est.late": "N.m", "est.offset": "N.m"},
            "seeds": {"vehicle.sensor_seed": 5}, "log": ["[ERROR] est: it broke"]}
    n = len(t) if complete else 3000
    result = RunResult({k: v[:n] for k, v in cols.items()}, complete, [], None if complete else "stopped",
                       metadata=meta)
    write_result(result, tmp_path / "result.parquet")
    return tmp_path


def rows(path):
    with open(path) as fh:
        return {r["method"]: r for r in csv.DictReader(fh)}


def test_metrics_of_known_signals(tmp_path):
    report = write_report(run_folder(tmp_path))
    m = rows(tmp_path / "metrics.csv")
    assert float(m["late"]["lag_ms"]) == pytest.approx(20.0, abs=0.05)
    assert float(m["late"]["lag_percent"]) == pytest.approx(2.0, abs=0.005)
    assert float(m["late"]["amplitude_error"]) == pytest.approx(0.0, abs=1e-3)
    # |3 sin(a) - 3 sin(a - 2 pi 0.02)| has amplitude 6 sin(pi 0.02); RMS over whole periods
    assert float(m["late"]["rmse"]) == pytest.approx(6 * np.sin(np.pi * 0.02) / np.sqrt(2), rel=1e-3)
    assert float(m["offset"]["rmse"]) == pytest.approx(0.1, rel=1e-9)
    assert float(m["offset"]["max_error"]) == pytest.approx(0.1, rel=1e-9)
    assert float(m["offset"]["lag_ms"]) == pytest.approx(0.0, abs=0.05)
    text = report.read_text()
    assert "| method | rmse (N.m) | max_error (N.m) | lag_ms (ms) | lag_percent (%) | amplitude_error (N.m) |" in text
    assert "vehicle.sensor_seed = 5" in text and "INCOMPLETE" not in text
    for png in ("signals.png", "estimates.png", "errors.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({png})" in text


def test_incomplete_run_is_flagged(tmp_path):
    text = write_report(run_folder(tmp_path, complete=False)).read_text()
    assert "**INCOMPLETE RUN**: stopped. 3000 rows" in text
    assert "[ERROR] est: it broke" in text


def test_missing_estimate_column(tmp_path):
    folder = run_folder(tmp_path)
    spec = dict(SPEC, estimates={"gone": "est.gone"})
    import sim_harness.studies.report as rep

    cols = {"time": np.arange(3) * 1.0, "vehicle.feedback_torque_true": np.zeros(3)}
    with pytest.raises(ReportError, match="the result has no column est.gone"):
        rep.compute_metrics(cols, spec)
    assert folder.is_dir()


def test_no_results(tmp_path):
    with pytest.raises(ReportError, match="no result.parquet or result.csv"):
        write_report(tmp_path)

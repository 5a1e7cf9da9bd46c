"""Result files: exact round trip, metadata, and no half-written file when writing fails."""

from __future__ import annotations

import numpy as np
import pytest

from sim_harness.cosim.master import RunResult
from sim_harness.cosim.results import meta_path, read_result, write_result


def result() -> RunResult:
    t = np.arange(5) * 0.1
    cols = {"time": t, "a.x": np.sin(t) / 3.0, "b.flag": np.array([0.0, 1.0, 1.0, 0.0, 1.0])}
    return RunResult(columns=cols, complete=False, log=["[ERROR] a: boom"], error="stepping: boom",
                     metadata={"seeds": {"a.seed": np.int64(4)}, "stop_time": np.float64(0.4)})


@pytest.mark.parametrize("ext", [".csv", ".parquet"])
def test_round_trip_is_exact(tmp_path, ext):
    r = result()
    path = write_result(r, tmp_path / f"out{ext}")
    cols, meta = read_result(path)
    assert list(cols) == list(r.columns)
    for k in cols:
        np.testing.assert_array_equal(cols[k], r.columns[k])
    assert meta["complete"] is False and meta["error"] == "stepping: boom"
    assert meta["seeds"] == {"a.seed": 4} and meta["columns"] == ["time", "a.x", "b.flag"]


def test_csv_metadata_sits_beside_it(tmp_path):
    write_result(result(), tmp_path / "run.csv")
    assert meta_path(tmp_path / "run.csv") == tmp_path / "run.meta.json"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.csv", "run.meta.json"]


def test_bad_extension(tmp_path):
    with pytest.raises(ValueError, match=r"extension '\.xlsx' is not supported; allowed \.csv, \.parquet"):
        write_result(result(), tmp_path / "out.xlsx")


def test_failed_write_leaves_nothing_and_keeps_an_older_file(tmp_path, monkeypatch):
    import pyarrow.parquet as pq

    path = tmp_path / "out.parquet"
    write_result(result(), path)
    before = path.read_bytes()

    def broken(table, where, **kw):
        with open(where, "wb") as fh:
            fh.write(b"PAR1 half")
        raise OSError("disk full")

    monkeypatch.setattr(pq, "write_table", broken)
    with pytest.raises(OSError, match="disk full"):
        write_result(result(), path)
    assert path.read_bytes() == before  # the old file is untouched
    assert [p.name for p in tmp_path.iterdir()] == ["out.parquet"]  # no temporary file left

"""Output folders and files (sim_harness.cosim.outdir): the checks before any work, the lock,
and the swap that replaces a result whole."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from sim_harness.cosim.outdir import (
    LOCK_NAME,
    MARK_NAME,
    Lock,
    OutputBusyError,
    OutputPathError,
    ResultFolder,
    output_problem,
    read_lock,
)


def names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# ------------------------------------------------------------------ checks

def test_output_problems(tmp_path):
    (tmp_path / "file").write_text("x")
    (tmp_path / "dir").mkdir()
    assert output_problem(tmp_path / "new" / "deeper", folder=True) is None
    assert output_problem(tmp_path / "dir", folder=True) is None
    assert output_problem(tmp_path / "dir" / "r.csv", folder=False) is None
    assert output_problem(tmp_path / "file" / "x", folder=True) == \
        f"{tmp_path / 'file'} is a file, in the way of the folder {tmp_path / 'file' / 'x'}"
    assert output_problem(tmp_path / "file" / "x" / "r.csv", folder=False) == \
        f"{tmp_path / 'file'} is a file, in the way of the folder {tmp_path / 'file' / 'x'}"
    assert output_problem(tmp_path / "file", folder=True).startswith("exists and is not a folder")
    assert output_problem(tmp_path / "dir", folder=False).startswith("is an existing folder, where the result file")
    assert output_problem(Path("/proc/sbw-fusion-out"), folder=True).startswith("cannot write in the folder /proc (")
    assert names(tmp_path) == ["dir", "file"]  # the write probe leaves nothing


# ------------------------------------------------------------------ the lock

def test_the_lock_names_its_holder_and_refuses_a_second(tmp_path):
    path = tmp_path / LOCK_NAME
    with Lock(path, what="--out X", command="sbw-fusion run a.toml --out X"):
        holder = read_lock(path)
        assert holder["pid"] == os.getpid() and holder["command"] == "sbw-fusion run a.toml --out X"
        assert holder["started"] and holder["host"] == os.uname().nodename
        with pytest.raises(OutputBusyError) as info:  # flock: also a second open file in the same process
            Lock(path, what="--out X").acquire()
        assert str(info.value).startswith(f"--out X is in use by another sbw-fusion process (pid {os.getpid()}: "
                                          f"sbw-fusion run a.toml --out X, started {holder['started']}")
    assert not path.exists()  # released and removed
    path.write_text(json.dumps({"pid": 999999999, "command": "killed"}))  # left by a killed process: no lock
    with Lock(path, what="--out X", command="next"):
        assert read_lock(path)["command"] == "next"


# ------------------------------------------------------------------ result folders

def test_a_result_replaces_the_previous_one_whole(tmp_path):
    out = tmp_path / "out"
    with ResultFolder(out, identity="run A") as folder:
        assert folder.work.parent == tmp_path and folder.work.name.startswith(".out.partial-")
        assert names(out) == [LOCK_NAME]  # held while the result is written beside
        (folder.work / "a.txt").write_text("1")
        (folder.work / "old.png").write_text("stale next time")
    assert names(out) == [MARK_NAME, "a.txt", "old.png"]
    with ResultFolder(out, identity="run A") as folder:  # its own previous result: replaced whole
        (folder.work / "a.txt").write_text("2")
    assert names(out) == [MARK_NAME, "a.txt"] and (out / "a.txt").read_text() == "2"
    assert names(tmp_path) == ["out"]  # no partial or old folder


def test_a_run_that_raises_leaves_the_previous_result(tmp_path):
    out = tmp_path / "out"
    with ResultFolder(out, identity="run A") as folder:
        (folder.work / "a.txt").write_text("good")
    with pytest.raises(KeyboardInterrupt), ResultFolder(out, identity="run A") as folder:
        (folder.work / "a.txt").write_text("half")
        raise KeyboardInterrupt
    assert names(out) == [MARK_NAME, "a.txt"] and (out / "a.txt").read_text() == "good"
    assert names(tmp_path) == ["out"]
    with pytest.raises(RuntimeError), ResultFolder(tmp_path / "new", identity="run A"):
        raise RuntimeError("failed before writing anything")
    assert names(tmp_path) == ["out"]  # the folder it made is gone again


def test_a_folder_holding_something_else_needs_force(tmp_path):
    out = tmp_path / "out"
    with ResultFolder(out, identity="run A") as folder:
        (folder.work / "a.txt").write_text("A")
    with pytest.raises(OutputPathError) as info, ResultFolder(out, identity="run B"):
        pass
    assert str(info.value) == (f"--out {out}: the folder is not empty and is not a previous result of run B (it holds "
                               "run A); refusing to replace it: pass --force to replace it whole, or choose another "
                               "folder; nothing was run or written")
    assert names(out) == [MARK_NAME, "a.txt"]  # not even locked: untouched
    with ResultFolder(out, identity="run B", force=True) as folder:
        assert folder.replaced == "run A"
        (folder.work / "b.txt").write_text("B")
    assert names(out) == [MARK_NAME, "b.txt"]
    (tmp_path / "empty").mkdir()
    with ResultFolder(tmp_path / "empty", identity="run B") as folder:  # an empty folder is fine
        (folder.work / "b.txt").write_text("B")


def test_a_busy_folder_is_refused_at_once(tmp_path):
    out = tmp_path / "out"
    with ResultFolder(out, identity="run A"):
        with pytest.raises(OutputBusyError, match=rf"--out {out} is in use by another sbw-fusion process \(pid "
                                                  rf"{os.getpid()}: "):
            with ResultFolder(out, identity="run A"):
                pass
        assert names(out) == [LOCK_NAME]  # the refused one removed nothing of the first's


def test_in_place_keeps_what_an_interrupted_run_wrote(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt), ResultFolder(out, identity="sweep s", in_place=True) as folder:
        assert folder.work == out and read_lock(out / MARK_NAME)["identity"] == "sweep s"  # marked at once
        (out / "runs").mkdir()
        (out / "runs" / "1.json").write_text("{}")
        raise KeyboardInterrupt
    assert names(out) == [MARK_NAME, "runs"]  # resumable: the same sweep is its previous result
    with ResultFolder(out, identity="sweep s", in_place=True):
        assert (out / "runs" / "1.json").is_file()
    with pytest.raises(ValueError), ResultFolder(tmp_path / "new", identity="sweep s", in_place=True):
        (tmp_path / "new" / "runs").mkdir()
        raise ValueError("bad input found by the sweep")
    assert names(tmp_path) == ["out"]  # it added only empty folders: nothing stays
    with ResultFolder(out, identity="sweep t", in_place=True, force=True):  # forced: emptied first
        assert names(out) == [MARK_NAME, LOCK_NAME]


def test_an_in_place_folder_with_a_file_where_a_folder_goes(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "runs").write_text("x")
    with pytest.raises(OutputPathError, match=rf"--out {out}: {out / 'runs'} is a file, where the result folder "
                                              "runs goes"):
        with ResultFolder(out, identity="sweep s", in_place=True, folders=("runs",)):
            pass


def test_a_relative_out_is_swapped_beside_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for text in ("first", "second"):
        with ResultFolder("res", identity="run A") as folder:
            assert folder.work.parent == tmp_path
            (folder.work / "a.txt").write_text(text)
    assert (tmp_path / "res" / "a.txt").read_text() == "second" and names(tmp_path) == ["res"]
    with pytest.raises(OutputPathError, match=r"^--out res: the folder is not empty"):
        with ResultFolder("res", identity="run B"):
            pass

"""The files the engine writes are its own, and what a run cannot do is refused before it starts.

- A lock file is opened with ``O_NOFOLLOW``: a symbolic link planted at its name (``.<output>.lock``
  beside a ``simulate`` result, ``.sbw-fusion.lock`` in a sweep folder) used to be followed and
  its target overwritten with the lock's JSON; it is refused now (exit 2), the target untouched.
  A hard link at its name is never written into. A lock left by a process that ended is reused.
- Temporary files get random names created with ``O_EXCL`` (they were ``.<name>.<pid>.part``:
  a link planted at that name was written through and then renamed into place).
- A sweep folder that holds a previous result of the same sweep and anything else is refused.
- An output name over the file system's limit (with the lock and temporary names made from it)
  is exit 2 with the limit, not a traceback (exit 3); a ``--step`` longer than an FMU's declared
  longest step is exit 2 before any FMU runs, not an fmi2DoStep error after the first row.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import pytest
from test_cli import cli
from test_cli_outputs import listing, refused, scenario, sweep

from sim_harness.cosim.outdir import LOCK_NAME, MARK_NAME, Lock, OutputPathError, read_lock, write_mark
from sim_harness.cosim.results import RunResult, write_result
from sim_harness.studies.outputs import sweep_folder

SECRET = b"precious: not the engine's\n"


def victim(folder: Path, name: str = "victim.txt") -> Path:
    path = folder / name
    path.write_bytes(SECRET)
    return path


# ------------------------------------------------------------------ lock files

def test_a_symlink_at_the_lock_of_simulate_is_refused_not_followed(plant_ssd, tmp_path):
    target = victim(tmp_path)
    (tmp_path / ".r.csv.lock").symlink_to(target)
    before = listing(tmp_path)
    done = cli("simulate", plant_ssd, "--stop-time", "0.01", "--output", tmp_path / "r.csv")
    refused(done, f"--output {tmp_path / 'r.csv'}: its lock file {tmp_path / '.r.csv.lock'} is a symbolic link, not a "
                  "plain file sbw-fusion created; refusing to open or write through it: remove it",
            "nothing was run or written")
    assert target.read_bytes() == SECRET
    assert listing(tmp_path) == before
    (tmp_path / ".r.csv.lock").unlink()
    assert cli("simulate", plant_ssd, "--stop-time", "0.01", "--output", tmp_path / "r.csv").returncode == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv", "r.meta.json", "victim.txt"]


def test_a_symlink_at_a_sweep_folders_lock_is_refused_not_followed(tmp_path):
    out = tmp_path / "sweep"
    out.mkdir()
    target = victim(tmp_path)
    (out / LOCK_NAME).symlink_to(target)
    with pytest.raises(OutputPathError, match=f"its lock file {out / LOCK_NAME} is a symbolic link"):
        with sweep_folder("tiny", out):
            pass
    assert target.read_bytes() == SECRET and sorted(p.name for p in out.iterdir()) == [LOCK_NAME]
    (out / LOCK_NAME).unlink()
    (out / LOCK_NAME).symlink_to(tmp_path / "nothing-there")  # a dangling one: not created through either
    with pytest.raises(OutputPathError, match="is a symbolic link"):
        with sweep_folder("tiny", out):
            pass
    assert not (tmp_path / "nothing-there").exists()


def test_a_hard_link_at_the_lock_is_never_written_into(tmp_path):
    target = victim(tmp_path)
    lock = tmp_path / "out" / LOCK_NAME
    lock.parent.mkdir()
    os.link(target, lock)
    with Lock(lock, what="--out out", command="mine"):
        assert read_lock(lock)["command"] == "mine"
        assert os.stat(lock).st_ino != os.stat(target).st_ino
    assert target.read_bytes() == SECRET and not lock.exists()


def test_a_fifo_at_the_lock_is_refused_at_once(tmp_path):
    lock = tmp_path / LOCK_NAME
    os.mkfifo(lock)
    with pytest.raises(OutputPathError, match="is not a plain file"):
        Lock(lock, what="--out x").acquire()


def test_a_lock_left_by_a_process_that_ended_is_still_reused(tmp_path):
    lock = tmp_path / LOCK_NAME
    lock.write_text(json.dumps({"pid": 999999999, "command": "killed"}))
    with Lock(lock, what="--out x", command="next"):
        assert read_lock(lock)["command"] == "next"
    assert not lock.exists()


# ------------------------------------------------------------------ temporary files

def _result() -> RunResult:
    return RunResult(columns={"time": [0.0, 0.1], "a.x": [1.0, 2.0]}, complete=True, log=[], metadata={"m": 1})


@pytest.mark.parametrize("ext", [".csv", ".parquet"])
def test_temporary_files_never_write_through_a_planted_link(tmp_path, ext):
    """Links at the names the temporary files used to have (``.<name>.<pid>.part``), and at a
    few guesses: the result is written beside them, under names no one can plant in advance."""
    path = tmp_path / f"r{ext}"
    targets = []
    for name in (path.name, "r.meta.json", MARK_NAME):
        for guess in (f".{name}.{os.getpid()}.part", f".{name}.part"):
            targets.append(victim(tmp_path, f"victim{len(targets)}"))
            (tmp_path / guess).symlink_to(targets[-1])
    write_result(_result(), path)
    write_mark(tmp_path, "the run of scenario 'x'")
    assert all(t.read_bytes() == SECRET for t in targets)
    assert not path.is_symlink() and path.stat().st_size > 0
    assert json.loads((tmp_path / MARK_NAME).read_text())["identity"] == "the run of scenario 'x'"
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part") and not p.is_symlink()]  # none left


def test_temporary_names_are_random_and_new(tmp_path, monkeypatch):
    from sim_harness.cosim import outdir

    seen = []
    real = outdir.private_temp

    def spy(path, suffix=".part"):
        tmp = real(path, suffix)
        seen.append((tmp.name, oct(tmp.stat().st_mode & 0o777)))
        return tmp

    monkeypatch.setattr(outdir, "private_temp", spy)
    for _ in range(3):
        write_result(_result(), tmp_path / "r.parquet")
    names = [n for n, _ in seen]
    assert len(set(names)) == 3 and all(n.startswith(".r.parquet.") and n.endswith(".part") for n in names)
    assert all(len(n) == len(".r.parquet.") + 8 + len(".part") for n in names)  # 8 random characters
    umask = os.umask(0)
    os.umask(umask)
    assert {mode for _, mode in seen} == {oct(0o666 & ~umask)}  # a result is as readable as any new file
    assert oct((tmp_path / "r.parquet").stat().st_mode & 0o777) == oct(0o666 & ~umask)


# ------------------------------------------------------------------ a sweep folder holds only a sweep

def _previous_sweep(out: Path) -> None:
    with sweep_folder("tiny", out):
        (out / "runs").mkdir()
        (out / "timeseries").mkdir()
        (out / "runs" / "a1.json").write_text("{}")
        (out / "timeseries" / "run_id=a1").mkdir()
        (out / "timeseries" / "run_id=a1" / "data.parquet").write_bytes(b"PAR1")
        (out / "metrics.parquet").write_bytes(b"PAR1")
        (out / "report.md").write_text("# tiny\n")
        (out / "rmse_vs_vehicle_mu.png").write_bytes(b"png")


@pytest.mark.parametrize("foreign", ["notes.txt", "runs/notes.txt", "timeseries/other", "timeseries/run_id=a1/x.csv",
                                     "link"])
def test_a_sweep_folder_with_foreign_content_is_refused(tmp_path, foreign):
    out = tmp_path / "sweep"
    _previous_sweep(out)
    with sweep_folder("tiny", out):  # its own files only: resumed
        pass
    if foreign == "link":
        (out / "link").symlink_to(tmp_path)
    elif foreign == "timeseries/other":
        (out / foreign).mkdir()
    else:
        (out / foreign).write_text("mine\n")
    before = listing(out)
    with pytest.raises(OutputPathError) as info:
        with sweep_folder("tiny", out):
            pass
    assert str(info.value) == (
        f"--out {out}: the folder holds a previous result of the sweep 'tiny' and 1 entry it does not write "
        f"({foreign}); refusing to write into it: move them out, pass --force to empty it first, or choose another "
        "folder; nothing was run or written")
    assert listing(out) == before
    with sweep_folder("tiny", out, force=True):  # forced: emptied, then run in place
        pass
    assert sorted(p.name for p in out.iterdir()) == [MARK_NAME]


# ------------------------------------------------------------------ checked before any run

LONG = "a" * 300


def test_an_output_name_over_the_limit_is_refused_before_any_work(plant_ssd, tmp_path):
    limit = "allowed at most 231 bytes (the file system's limit of 255 less 24 for the lock and temporary files " \
            "written beside it); nothing was run or written"
    assert os.pathconf(tmp_path, "PC_NAME_MAX") == 255
    done = cli("simulate", plant_ssd, "--stop-time", "0.01", "--output", tmp_path / f"{LONG}.csv")
    refused(done, f"--output {tmp_path / (LONG + '.csv')}: its name is 304 bytes long: {limit}")
    done = cli("run", scenario(tmp_path, plant_ssd), "--out", tmp_path / LONG)
    refused(done, f"--out {tmp_path / LONG}: its name is 300 bytes long: {limit}")
    done = cli("sweep", sweep(tmp_path, plant_ssd), "--out", tmp_path / ("b" * 232), "--workers", "1")
    refused(done, f"--out {tmp_path / ('b' * 232)}: its name is 232 bytes long: {limit}")
    done = cli("run", tmp_path / "short.toml", "--out", tmp_path / LONG / "run")
    refused(done, f"the name of its folder {'a' * 40}... is 300 bytes long: allowed at most 255 bytes")
    deep = tmp_path.joinpath(*["d" * 200] * 20)  # 4000 bytes and more
    done = cli("run", tmp_path / "short.toml", "--out", deep / "run")
    refused(done, "the path is", "allowed at most 3840 bytes (the file system's limit of 4096 less 256 for the files "
                  "written in it and beside it)")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["short.toml", "sweep_scenario.toml", "tiny.toml"]
    done = cli("simulate", plant_ssd, "--stop-time", "0.01", "--output", tmp_path / f"{'c' * 222}.csv")
    refused(done, f"{'c' * 222}.meta.json: its name is 232 bytes long: allowed at most 231 bytes")  # written beside
    done = cli("simulate", plant_ssd, "--stop-time", "0.01", "--output", tmp_path / f"{'c' * 221}.csv")  # at the limit
    assert done.returncode == 0, done.stderr


def test_a_step_longer_than_the_fmus_accept_is_refused_before_any_work(plant_ssd, plant_fmus, tmp_path):
    """The bench's FMUs accept steps of at most 1 s (docs/fmu-reference.md: a bound of 1 s on one
    communication step); they declare it in their modelDescription."""
    from fmu_src.builder import python_fmus as build
    from sim_harness.cosim import fmus

    assert (build.MAX_STEP_TOOL, build.MAX_STEP_ELEMENT) == (fmus.MAX_STEP_TOOL, fmus.MAX_STEP_ELEMENT)  # one format
    for fmu in plant_fmus.values():
        with zipfile.ZipFile(fmu) as zf:
            assert b'<Tool name="sbw-fusion">' in zf.read("modelDescription.xml"), fmu.name
    done = cli("simulate", plant_ssd, "--stop-time", "4", "--step", "2", "--output", tmp_path / "r.csv")
    refused(done, "step_size = 2.0 s is longer than component 'vehicle' accepts (VehiclePlant.fmu declares its longest "
                  "communication step in its modelDescription): allowed (0, 1.0] s", "component 'driver' accepts")
    assert "rows" not in done.stdout and not list(tmp_path.iterdir())
    done = cli("simulate", plant_ssd, "--stop-time", "2", "--step", "1", "--output", tmp_path / "r.csv")
    assert done.returncode == 0 and "3 rows" in done.stdout, done.stderr  # the longest step itself: run


def test_declaring_the_longest_step_keeps_every_guid(plant_fmus):
    """The annotation is added after the GUID is made: the native twin's GUID, a hash of its
    Python twin's interface, leaves it out (the calibration's inputs key names the GUIDs)."""
    from fmu_src.builder.native_fmus import native_guid
    from fmu_src.native.specs import NATIVE_FMUS

    for spec in NATIVE_FMUS.values():
        with zipfile.ZipFile(plant_fmus[spec.twin]) as zf:
            md = zf.read("modelDescription.xml")
        with zipfile.ZipFile(plant_fmus[spec.identifier]) as zf:
            native = zf.read("modelDescription.xml")
        bare = md[:md.index(b"<VendorAnnotations")] + md[md.index(b"<ModelVariables"):]  # as pythonfmu wrote it
        assert native_guid(spec, md) == native_guid(spec, bare)
        assert f'guid="{native_guid(spec, bare)}"'.encode() in native

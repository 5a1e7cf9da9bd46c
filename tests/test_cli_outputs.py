"""Output paths of ``run``, ``simulate``, ``paper`` and ``sweep``: checked before anything runs
(exit 2, the path and the problem, nothing written), locked while a run writes them (a second run
into the same folder is refused at once, naming the first), never overwritten silently (a
folder holding something else needs ``--force``), and replaced whole (no stale file; a run that
fails leaves the previous result as it was)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_cli import ENTRY, cli

LOCK_NAME, MARK_NAME = ".sbw-fusion.lock", ".sbw-fusion.json"  # the holder of a folder, whose result it is

SCENARIO = """name = "{name}"
system = "{system}"
stop_time = {stop_time}
output_interval = {interval}
record = ["vehicle.yaw_rate", "vehicle.feedback_torque_true"]
[metrics]
truth = "vehicle.feedback_torque_true"
[metrics.estimates]
same = "vehicle.feedback_torque_true"
"""


def scenario(folder: Path, plant_ssd: Path, name: str = "short", stop_time: float = 1.2,
             interval: float = 0.01) -> Path:
    path = folder / f"{name}.toml"
    path.write_text(SCENARIO.format(name=name, system=plant_ssd, stop_time=stop_time, interval=interval),
                    encoding="utf-8")
    return path


def read_lock(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def listing(folder: Path) -> dict[str, bytes | None]:
    """Every path under ``folder`` with its content (None for a folder)."""
    return {str(p.relative_to(folder)): None if p.is_dir() else p.read_bytes() for p in sorted(folder.rglob("*"))}


def refused(done: subprocess.CompletedProcess, *texts: str) -> None:
    assert done.returncode == 2, done.stdout + done.stderr
    assert "Traceback" not in done.stderr, done.stderr
    for text in texts:
        assert text in done.stderr, done.stderr


@pytest.fixture
def read_only(tmp_path):
    """A folder no file can be created in (mode 0555; as root, which ignores modes, immutable)."""
    folder = tmp_path / "ro"
    folder.mkdir()
    if os.geteuid() != 0:
        folder.chmod(0o555)
        yield folder
        folder.chmod(0o755)
        return
    if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(folder)]).returncode != 0:
        pytest.skip("root, and no immutable attribute on this file system: no unwritable folder to test with")
    try:
        yield folder
    finally:
        subprocess.run(["chattr", "-i", str(folder)], check=True)


# ------------------------------------------------------------------ checked before any run

def test_run_refuses_bad_out_paths_before_running(plant_ssd, tmp_path, read_only):
    sc = scenario(tmp_path, plant_ssd)
    (tmp_path / "blocker").write_text("mine\n")
    before = listing(tmp_path)
    cases = [
        (tmp_path / "blocker" / "run", f"--out {tmp_path / 'blocker' / 'run'}: {tmp_path / 'blocker'} is a file, in "
                                       f"the way of the folder {tmp_path / 'blocker' / 'run'}"),
        (tmp_path / "blocker", f"--out {tmp_path / 'blocker'}: exists and is not a folder (allowed: a folder, or a "
                               "path that does not exist yet)"),
        (read_only / "run", f"--out {read_only / 'run'}: cannot write in the folder {read_only} ("),
    ]
    for out, message in cases:
        done = cli("run", sc, "--out", out)
        refused(done, message, "nothing was run or written")
        assert "rows" not in done.stdout  # refused before the simulation
    assert listing(tmp_path) == before


def test_simulate_refuses_bad_output_paths_before_running(plant_ssd, tmp_path, read_only):
    (tmp_path / "r.csv").mkdir()
    (tmp_path / "m.meta.json").mkdir()
    before = listing(tmp_path)
    cases = [
        (tmp_path / "r.csv", f"--output {tmp_path / 'r.csv'}: is an existing folder, where the result file goes"),
        (tmp_path / "m.csv", f"--output {tmp_path / 'm.csv'}: {tmp_path / 'm.meta.json'} is an existing folder"),
        (read_only / "r.parquet", f"--output {read_only / 'r.parquet'}: cannot write in the folder {read_only} ("),
        (tmp_path / "r.csv" / "x" / "r.parquet", None),  # inside a folder: fine, made
    ]
    for out, message in cases:
        done = cli("simulate", plant_ssd, "--stop-time", "0.01", "--output", out)
        if message is None:
            assert done.returncode == 0, done.stderr
            continue
        refused(done, message, "nothing was run or written")
        assert "rows" not in done.stdout
    assert set(listing(tmp_path)) == set(before) | {"r.csv/x", "r.csv/x/r.parquet"}


def sweep(folder: Path, plant_ssd: Path, name: str = "tiny") -> Path:
    scenario(folder, plant_ssd, name="sweep_scenario")
    path = folder / f"{name}.toml"
    path.write_text(f'name = "{name}"\nscenario = "sweep_scenario.toml"\n[grid]\n"vehicle.mu" = [0.5, 0.8]\n',
                    encoding="utf-8")
    return path


def test_sweep_refuses_bad_out_paths_before_starting(plant_ssd, tmp_path):
    sw = sweep(tmp_path, plant_ssd)
    out = tmp_path / "out"
    out.mkdir()
    (out / "runs").write_text("not a folder\n")
    before = listing(tmp_path)
    done = cli("sweep", sw, "--out", out, "--workers", "1")
    refused(done, f"--out {out}: {out / 'runs'} is a file, where the result folder runs goes")
    (out / "runs").unlink()
    (out / "metrics.parquet").mkdir()
    done = cli("sweep", sw, "--out", out, "--workers", "1")
    refused(done, f"--out {out}: {out / 'metrics.parquet'} is a folder, where the result file metrics.parquet goes")
    (out / "metrics.parquet").rmdir()
    (out / "runs").write_text("not a folder\n")
    assert listing(tmp_path) == before


# ------------------------------------------------------------------ one writer at a time

def test_a_second_run_into_the_same_folder_is_refused_while_the_first_runs(plant_ssd, tmp_path):
    out = tmp_path / "run"
    long = scenario(tmp_path, plant_ssd, name="long", stop_time=3600.0, interval=1.0)  # minutes of work
    first = subprocess.Popen([str(ENTRY), "run", str(long), "--out", str(out), "--no-report"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (read_lock(out / LOCK_NAME) or {}).get("pid"):  # the first holds the folder
            assert first.poll() is None, first.communicate()
            assert time.monotonic() < deadline, "the first run never took the folder"
            time.sleep(0.05)
        holder = read_lock(out / LOCK_NAME)
        assert holder["pid"] == first.pid and holder["command"].startswith("sbw-fusion run ")
        done = cli("run", scenario(tmp_path, plant_ssd), "--out", out, "--no-report")
        refused(done, f"--out {out} is in use by another sbw-fusion process (pid {first.pid}: sbw-fusion run {long} "
                      f"--out {out} --no-report, started ", "wait for that process to finish")
        assert first.poll() is None  # refused at once, the first still running
    finally:
        first.kill()  # SIGKILL: no clean-up at all, its lock file stays behind
        first.communicate(timeout=60)
    assert first.returncode == -signal.SIGKILL
    assert (out / LOCK_NAME).exists() and not (out / "result.parquet").exists()
    done = cli("run", scenario(tmp_path, plant_ssd), "--out", out, "--no-report")  # a dead holder holds nothing
    assert done.returncode == 0, done.stderr
    assert {p.name for p in out.iterdir()} == {"result.parquet", "result.csv", "result.meta.json", "scenario.toml",
                                               MARK_NAME}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["long.toml", "run", "short.toml"]  # no partial folder


# ------------------------------------------------------------------ no silent overwrite, replaced whole

def test_a_rerun_replaces_the_previous_result_whole(plant_ssd, tmp_path):
    sc = scenario(tmp_path, plant_ssd)
    out = tmp_path / "run"
    assert cli("run", sc, "--out", out).returncode == 0
    assert (out / "signals.png").is_file()
    (out / "stale.png").write_bytes(b"from an older report")
    done = cli("run", sc, "--out", out, "--no-report")  # the same scenario: its previous result, replaced
    assert done.returncode == 0, done.stderr
    assert {p.name for p in out.iterdir()} == {"result.parquet", "result.csv", "result.meta.json", "scenario.toml",
                                               MARK_NAME}  # no report, no stale figure of the first run
    assert json.loads((out / MARK_NAME).read_text())["identity"] == "the run of scenario 'short'"


def test_a_folder_holding_something_else_is_refused_unless_forced(plant_ssd, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("my notes\n")
    sc = scenario(tmp_path, plant_ssd)
    done = cli("run", sc, "--out", out, "--no-report")
    refused(done, f"--out {out}: the folder is not empty and is not a previous result of the run of scenario 'short' "
                  "(it holds 1 entry of something else: notes.txt); refusing to replace it: pass --force")
    assert listing(out) == {"notes.txt": b"my notes\n"}
    done = cli("run", sc, "--out", out, "--no-report", "--force")
    assert done.returncode == 0, done.stderr
    assert not (out / "notes.txt").exists() and (out / "result.parquet").is_file()

    other = scenario(tmp_path, plant_ssd, name="other")  # another scenario's result: refused too
    done = cli("run", other, "--out", out, "--no-report")
    refused(done, "is not a previous result of the run of scenario 'other' (it holds the run of scenario 'short')")


def test_a_result_written_before_marks_is_still_the_same_run(plant_ssd, tmp_path):
    sc = scenario(tmp_path, plant_ssd)
    out = tmp_path / "run"
    assert cli("run", sc, "--out", out, "--no-report").returncode == 0
    (out / MARK_NAME).unlink()  # as an older version left it: recognised from result.parquet's metadata
    assert cli("run", sc, "--out", out, "--no-report").returncode == 0


def test_a_run_that_fails_leaves_the_previous_result_as_it_was(plant_ssd, tmp_path, monkeypatch):
    from sim_harness import cli as cli_module
    from sim_harness.studies import report

    sc = scenario(tmp_path, plant_ssd)
    out = tmp_path / "run"
    assert cli("run", sc, "--out", out).returncode == 0
    before = listing(out)

    def broken(run_dir):
        (Path(run_dir) / "signals.png").write_bytes(b"half a figure")
        raise RuntimeError("the report broke")

    monkeypatch.setattr(report, "write_report", broken)
    with pytest.raises(RuntimeError, match="the report broke"):
        cli_module.main(["run", str(sc), "--out", str(out)])  # the result was written, then the report failed
    assert listing(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "short.toml"]  # no partial folder left


def test_simulate_overwrites_only_its_own_result(plant_ssd, tmp_path):
    out = tmp_path / "r.csv"
    out.write_text("a,b\n1,2\n")  # the user's data, not a result
    done = cli("simulate", plant_ssd, "--stop-time", "0.01", "--output", out)
    refused(done, f"--output {out}: {out} exists and is not a previous result of a simulation of {plant_ssd} (it is "
                  "not a result of sbw-fusion); refusing to overwrite it: pass --force")
    assert out.read_text() == "a,b\n1,2\n" and not (tmp_path / "r.meta.json").exists()
    assert cli("simulate", plant_ssd, "--stop-time", "0.01", "--output", out, "--force").returncode == 0
    assert cli("simulate", plant_ssd, "--stop-time", "0.02", "--output", out).returncode == 0  # its own: replaced
    assert len(out.read_text().splitlines()) == 22
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv", "r.meta.json"]  # no lock or temporary file


def test_sweep_refuses_a_folder_holding_something_else(plant_ssd, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("my notes\n")
    done = cli("sweep", sweep(tmp_path, plant_ssd), "--out", out, "--workers", "1")
    refused(done, f"--out {out}: the folder is not empty and is not a previous result of the sweep 'tiny' (it holds "
                  "1 entry of something else: notes.txt)")
    assert listing(out) == {"notes.txt": b"my notes\n"}


def test_paper_refuses_a_folder_holding_something_else(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("my notes\n")
    done = cli("paper", "--out", out)  # refused before the FMUs, the calibration or any scenario
    refused(done, f"--out {out}: the folder is not empty and is not a previous result of the paper's evaluation")
    assert listing(out) == {"notes.txt": b"my notes\n"}


if sys.platform != "linux":  # fcntl.flock and the immutable attribute
    pytestmark = pytest.mark.skip("Linux only")

"""Ctrl-C (SIGINT) and SIGTERM during ``sbw-fusion run`` and ``simulate``, in a child process:
exit 130 and 143 at any moment, no crash, no lock file left, and no result presented as whole.

A signal used to land inside the FMUs' Python code (pythonfmu runs it in the host's interpreter):
the run then failed with "Failed to instantiate model" or "KeyboardInterrupt()" from fmi2DoStep
(exit 1, an empty or partial result written), or the host segfaulted in a later garbage
collection (pythonfmu's exception path drops references it does not own). The first test makes
the FMU itself send the signal from inside its constructor or its fmi2DoStep, so the moment is
exact; the second sends it from outside at seeded moments from the start of the command to the
middle of the run, through the FMUs' start-up.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from test_cli import ENTRY

from fmu_src.builder.python_fmus import build_fmu
from sim_harness.cosim.results import result_metadata

MODEL = Path(__file__).parent / "fmu_models" / "self_signal.py"
STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143}  # the shell's 128 + the signal: documented in the CLI
MESSAGE = {signal.SIGINT: "interrupted (Ctrl-C)", signal.SIGTERM: "terminated (SIGTERM)"}


@pytest.fixture(scope="module")
def self_signal_fmu(tmp_path_factory) -> Path:
    return build_fmu(MODEL, tmp_path_factory.mktemp("self_signal"))


def leftovers(folder: Path) -> list[str]:
    """Lock files and temporary files or folders anywhere under ``folder``."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if p.name.endswith((".lock", ".part")) or ".partial-" in p.name or ".old-" in p.name)


def results_presented_as_whole(folder: Path) -> list[str]:
    """Result files under ``folder`` whose metadata does not say they are incomplete."""
    found = []
    for p in folder.rglob("*"):
        if p.suffix in (".csv", ".parquet") and not p.name.startswith("."):
            meta = result_metadata(p)
            if meta is None or meta.get("complete") is not False:
                found.append(str(p.relative_to(folder)))
    return sorted(found)


def check_stopped(done: subprocess.CompletedProcess, signum: int, folder: Path, what: str) -> None:
    __tracebackhide__ = True
    assert done.returncode == STATUS[signum], f"{what}: exit {done.returncode}\n{done.stdout}\n{done.stderr}"
    assert MESSAGE[signum] in done.stderr, f"{what}: {done.stderr}"
    for text in ("Traceback", "Fatal Python error", "Failed to instantiate", "KeyboardInterrupt()"):
        assert text not in done.stderr, f"{what}: {done.stderr}"
    assert not leftovers(folder), f"{what}: left {leftovers(folder)}"
    assert not results_presented_as_whole(folder), f"{what}: wrote {results_presented_as_whole(folder)}"


def simulate_self_signal(fmu: Path, folder: Path, plan: str | None) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop("SBW_TEST_SELF_SIGNAL", None)
    if plan is not None:
        env["SBW_TEST_SELF_SIGNAL"] = plan
    return subprocess.run([str(ENTRY), "simulate", str(fmu), "--stop-time", "2", "--output", str(folder / "r.csv")],
                          capture_output=True, text=True, timeout=120, env=env, cwd=folder)


@pytest.mark.parametrize("where", ["init", "step 150"])
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_from_inside_the_fmu_stops_the_run_cleanly(self_signal_fmu, tmp_path, where, signum):
    """The FMU sends the signal from its constructor (during fmi2Instantiate) or from its 150th
    fmi2DoStep (inside the compiled loop's chunk of steps)."""
    done = simulate_self_signal(self_signal_fmu, tmp_path, f"{where} {int(signum)}")
    check_stopped(done, signum, tmp_path, f"{signum.name} at {where}")
    assert not list(tmp_path.iterdir())


def test_the_self_signal_model_runs_without_a_signal(self_signal_fmu, tmp_path):
    done = simulate_self_signal(self_signal_fmu, tmp_path, None)
    assert done.returncode == 0, done.stderr
    assert result_metadata(tmp_path / "r.csv")["complete"] is True and "201 rows" in done.stdout


def _scenario(folder: Path, system: Path) -> Path:
    path = folder / "long.toml"
    path.write_text(f'name = "long"\nsystem = "{system}"\nstop_time = 600.0\noutput_interval = 0.01\n'
                    'record = ["vehicle.yaw_rate"]\n', encoding="utf-8")
    return path


def _moments(seed: int) -> list[float]:
    """Eight moments from 0.01 s to 2.5 s after the command's handlers are in place, seeded: one
    in each of eight log-spaced intervals (dense over the start-up, where the FMUs are
    instantiated: about 0.1 to 0.6 s in)."""
    edges = np.geomspace(0.01, 2.5, 9)
    rng = np.random.default_rng(seed)
    return [float(rng.uniform(lo, hi)) for lo, hi in zip(edges[:-1], edges[1:], strict=True)]


def wait_for_handlers(job: subprocess.Popen) -> None:
    """Until the process catches SIGTERM (its SigCgt in /proc): the command line's handlers are
    in place. Before that, while Python itself starts (some 40 ms), a signal takes its default
    action or fails the interpreter's start-up (documented in sim_harness.cosim.interrupts)."""
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        assert job.poll() is None, job.communicate()
        for line in Path(f"/proc/{job.pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:") and int(line.split()[1], 16) >> (signal.SIGTERM - 1) & 1:
                return
        time.sleep(0.002)
    raise AssertionError("the command never installed its signal handlers")


@pytest.mark.parametrize("command", ["run", "simulate"])
def test_a_signal_at_any_moment_exits_130_or_143_and_leaves_nothing(plant_ssd, tmp_path, command):
    """SIGINT or SIGTERM (alternating) at eight seeded moments through start-up and stepping, on
    the plant's pythonfmu FMUs; the run would take minutes, so every signal lands in it."""
    moments = _moments(25 if command == "run" else 26)
    started = time.monotonic()
    for i, moment in enumerate(moments):
        signum = (signal.SIGINT, signal.SIGTERM)[i % 2]
        folder = tmp_path / f"{i}"
        folder.mkdir()
        if command == "run":
            args = ["run", str(_scenario(folder, plant_ssd)), "--out", str(folder / "out"), "--no-report"]
        else:
            args = ["simulate", str(plant_ssd), "--stop-time", "600", "--output-interval", "0.01", "--record",
                    "vehicle.yaw_rate", "--output", str(folder / "r.csv")]
        job = subprocess.Popen([str(ENTRY), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               cwd=folder)
        wait_for_handlers(job)
        time.sleep(moment)
        assert job.poll() is None, job.communicate()
        job.send_signal(signum)
        stdout, stderr = job.communicate(timeout=60)
        done = subprocess.CompletedProcess(job.args, job.returncode, stdout, stderr)
        check_stopped(done, signum, folder, f"{command}, {signum.name} at {moment:.3f} s")
        assert not (folder / "out").exists() and not (folder / "r.csv").exists()
    assert time.monotonic() - started < 30


_SWALLOWED = """
import gc, os, signal, sys, weakref
from sim_harness.cosim import interrupts

class Thing:
    pass

with interrupts.handling():
    thing = Thing()
    # the handler runs inside a weakref callback, where the interpreter swallows what it raises
    # ("Exception ignored in ..."), as importlib's module-lock callback did during an import
    keep = weakref.ref(thing, lambda ref: os.kill(os.getpid(), signal.SIGTERM))
    del thing
    gc.collect()
    print("ran on", flush=True)
    try:
        interrupts.check()
    except interrupts.Interrupted as exc:
        print("raised again", exc.exit_status, flush=True)
        try:
            raise RuntimeError("a clean-up under way")
        except RuntimeError:
            interrupts.check()  # an exception being handled: remembered, not raised
            print("clean-up not cut short", flush=True)
"""


def test_a_signal_the_interpreter_swallowed_is_raised_at_the_next_check() -> None:
    """The run that exited 0 after a SIGTERM 20 ms into start-up: the handler had raised inside a
    weakref callback during an import, the interpreter printed and dropped the exception, and the
    signal counted as acted on. It is not counted until it propagates: the next check (between FMU
    calls, in normal flow) raises it again, and a check inside an exception's handling does not."""
    done = subprocess.run([str(ENTRY.parent / "python"), "-c", _SWALLOWED], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == ["ran on", "raised again 143", "clean-up not cut short"]
    assert "Exception ignored in" in done.stderr and "Interrupted: interrupted (SIGTERM)" in done.stderr

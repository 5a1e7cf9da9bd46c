"""Which errors ``sbw-fusion`` calls bad input (exit 2) and which it calls a bug (exit 1).

Only the project's own reports are bad input: the harness's errors (``InputError`` and the other
``HarnessError`` subclasses, each with its message), the models' ``ParameterError``, a failed FMU
build and a missing file. Any other exception, a ``KeyError`` or ``ValueError`` included, is a bug:
the command prints its traceback and a line saying it is an internal error, and exits 1 (it used
to print a ``KeyError`` or ``ValueError`` as bad input with exit 2, hiding the bug). In-process,
``cli.main`` raises it; ``cli.run_command_line`` (the installed command) reports it.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sbw_common.params import ParameterError
from sim_harness import cli
from sim_harness.cosim.errors import InputError

REPO = Path(__file__).resolve().parents[1]
PLANT = REPO / "systems" / "sbw_plant.ssd"  # the native plant in build/fmus: no FMU is run below


@pytest.mark.parametrize("args, message", [
    (["simulate", str(PLANT), "--output", "r.csv", "--stop-time", "0.0105"],
     "stop_time - start_time = 0.0105 s is not a positive multiple of step_size = 0.001 s"),
    (["simulate", str(PLANT), "--output", "r.csv", "--step", "0"], "step_size = 0.0 s: allowed (0, inf) s"),
    (["simulate", str(PLANT), "--output", "r.csv", "--set", "vehicle.mu"],
     "--set 'vehicle.mu': write component.variable=VALUE"),
    (["paper", "--out", "p", "--workers", "0"], "--workers 0: allowed an integer >= 1"),
    (["build", "--native", "NoSuchNative"], "--native NoSuchNative: no such native FMU; allowed "),
])  # fmt: skip
def test_a_deliberate_bad_input_is_exit_2_with_its_message(tmp_path, monkeypatch, capsys, args, message):
    monkeypatch.chdir(tmp_path)
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert f"sbw-fusion {args[0]}: error: {message}" in err and "internal error" not in err
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_a_parameter_error_of_the_models_is_bad_input(tmp_path, monkeypatch, capsys):
    from sim_harness.studies import report

    def refuse(run_dir):
        raise ParameterError("mu", 9.0, "(0, 1.5]")

    monkeypatch.setattr(report, "write_report", refuse)
    assert cli.main(["report", str(tmp_path)]) == 2
    assert f"sbw-fusion report: error: {ParameterError('mu', 9.0, '(0, 1.5]')}" in capsys.readouterr().err


@pytest.mark.parametrize("bug", [KeyError("columns"), ValueError("operands could not be broadcast together"),
                                 TypeError("'NoneType' object is not subscriptable")])
def test_an_unexpected_error_inside_a_command_is_an_internal_error_exit_1(tmp_path, monkeypatch, capsys, bug):
    """A KeyError or ValueError deep inside the engine (here the time grid's check) is a bug,
    not bad input: exit 1, the traceback and a line that says so; nothing is written."""
    from sim_harness.cosim import master

    def broken(*args, **kwargs):
        raise bug

    monkeypatch.setattr(master, "_grid", broken)
    monkeypatch.chdir(tmp_path)
    args = ["simulate", str(PLANT), "--output", "r.csv", "--stop-time", "0.01"]
    with pytest.raises(type(bug)):  # in-process callers of main see the bug itself
        cli.main(args)
    capsys.readouterr()
    assert cli.run_command_line(args) == 1  # the command line (console_main) says it is one
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and "in broken" in err
    last = err.rstrip().splitlines()[-1]
    assert last.startswith("sbw-fusion simulate: internal error (a bug in sbw-fusion, not bad input")
    assert last.endswith(f"{type(bug).__name__}: {bug}")
    assert "error: " + str(bug) not in err.replace("internal error", "")  # not worded as bad input
    assert list(tmp_path.iterdir()) == []


def test_the_installed_command_exits_1_on_an_internal_error(tmp_path) -> None:
    code = ("import sys\nimport sim_harness.studies.report as report\n"
            "def broken(run_dir):\n    raise ValueError('a bug')\n"
            "report.write_report = broken\nfrom sim_harness.cli import console_main\n"
            f"sys.argv = ['sbw-fusion', 'report', {str(tmp_path)!r}]\nconsole_main()\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 1, done.stderr
    assert done.stderr.rstrip().splitlines()[-1].endswith("internal error (a bug in sbw-fusion, not bad input; please "
                                                           "report it with the traceback above): ValueError: a bug")


def test_the_projects_own_checks_raise_input_errors(tmp_path) -> None:
    """The checks that report bad input raise InputError subclasses (still ValueErrors, for
    callers that catch those), with their messages unchanged."""
    from sim_harness.cosim.master import _grid
    from sim_harness.cosim.results import read_result
    from sim_harness.cosim.system import coerce
    from sim_harness.studies.metrics import SamplesError, rmse
    from sim_harness.studies.paper_report import ResultsBlockError, headline
    from sim_harness.studies.paper_report.model import PaperReport, RunSummary
    from sim_harness.studies.replay import ReplayError, read_log

    with pytest.raises(InputError, match=r"^step_size = 0\.0 s: allowed \(0, inf\) s$"):
        _grid(0.0, 1.0, 0.0, None)

    class Real:
        type = "Real"

    with pytest.raises(InputError, match="^NaN is not a value$"):
        coerce(Real(), math.nan)
    with pytest.raises(SamplesError, match=r"^est\[1\] = nan: allowed finite values \(1 non-finite samples\)$"):
        rmse([0.0, 1.0, 2.0], [0.0, math.nan, 0.0], np.zeros(3))
    assert issubclass(SamplesError, InputError) and issubclass(ResultsBlockError, InputError)
    with pytest.raises(ResultsBlockError, match="no Table 2 analogue"):
        headline(PaperReport(RunSummary("x", 1.0)))  # a paper run without tables
    damaged = tmp_path / "result.parquet"
    damaged.write_text("not parquet", encoding="utf-8")
    with pytest.raises(InputError, match="Parquet magic bytes not found"):  # pyarrow's own message
        read_result(damaged)
    log = tmp_path / "log.csv"
    log.write_bytes(b"time,a\n0,1\n1,\xff\n")
    with pytest.raises(ReplayError, match="can't decode byte 0xff"):
        read_log(log, ["a"])


def test_a_damaged_result_file_is_bad_input(tmp_path, capsys) -> None:
    (tmp_path / "result.parquet").write_text("not parquet", encoding="utf-8")
    assert cli.main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "sbw-fusion report: error: " in err and "Parquet magic bytes not found" in err and "Traceback" not in err

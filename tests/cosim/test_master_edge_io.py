"""The master's default recording of String outputs and the command line on a bare ``.fmu``,
with the C test FMUs of tests/cfmu/blocks.c (feedthrough, bouncing_ball, terminate, counter;
see tests/cosim/test_edge_blocks.py).
"""

from __future__ import annotations

import pytest
from cfmu_builder import BUILDABLE

from sim_harness import cli
from sim_harness.cosim.master import Component, Connection, SystemDefinitionError, simulate
from sim_harness.cosim.results import read_result

pytestmark = BUILDABLE


# --- 2. String outputs and the default recording --------------------------------------------

FT_SYSTEM = ([("ramp", "ramp", {"slope": 2.0, "offset": 0.5}), ("ft", "feedthrough", {"k": -3.0}),
              ("lag", "first_order", {"tau": 0.2})],
             [Connection("ramp", "y", "ft", "u"), Connection("ft", "y", "lag", "u")])


def ft_components(fmus):
    return [Component(name, fmus[kind], params) for name, kind, params in FT_SYSTEM[0]]


def test_default_recording_skips_string_outputs_with_a_note(fmus, loop):
    result = simulate(ft_components(fmus), FT_SYSTEM[1], 1.0, 0.1, None)
    assert result.complete, result.error
    assert list(result.columns) == ["time", "ramp.y", "ft.y", "ft.int_y", "ft.bool_y", "lag.y"]
    note = "ft.str_y (String) is not recorded"
    assert any(note in line for line in result.log), result.log
    assert result.metadata["not_recorded"] == {"ft.str_y": "String"}
    assert result.columns["ft.int_y"].tolist() == [0] * 11 and result.columns["ft.bool_y"].tolist() == [0] * 11


def test_an_explicit_string_record_is_refused(fmus):
    with pytest.raises(SystemDefinitionError, match=r"record 'ft.str_y': type String cannot be recorded"):
        simulate(ft_components(fmus), FT_SYSTEM[1], 1.0, 0.1, ["ft.y", "ft.str_y"])


# --- 3. a bare .fmu on the command line -----------------------------------------------------

def test_the_cli_simulates_a_bare_fmu_with_its_default_experiment(fmus, tmp_path, capsys):
    out = tmp_path / "ball.csv"
    assert cli.main(["simulate", str(fmus["bouncing_ball"]), "--output", str(out)]) == 0
    assert "301 rows, 3 s simulated" in capsys.readouterr().out
    cols, meta = read_result(out)
    assert list(cols) == ["time", "bouncing_ball.h", "bouncing_ball.v", "bouncing_ball.bounces"]
    assert meta["complete"] is True and meta["system"] == str(fmus["bouncing_ball"])
    direct = simulate([Component("bouncing_ball", fmus["bouncing_ball"])], [], 3.0, 0.01, None)
    for name, values in direct.columns.items():  # the same run as the API's on its DefaultExperiment
        assert cols[name].tolist() == values.tolist(), name
    assert cols["bouncing_ball.bounces"][-1] == 11


def test_the_cli_simulates_a_bare_fmu_with_given_grid_and_parameters(fmus, tmp_path, capsys):
    out = tmp_path / "ball.parquet"
    assert cli.main(["simulate", str(fmus["bouncing_ball"]), "--output", str(out), "--stop-time", "1",
                     "--step", "0.05", "--set", "bouncing_ball.h_start=2.0"]) == 0
    assert "21 rows, 1 s simulated" in capsys.readouterr().out
    cols, _ = read_result(out)
    direct = simulate([Component("bouncing_ball", fmus["bouncing_ball"], {"h_start": 2.0})], [], 1.0, 0.05, None)
    for name, values in direct.columns.items():
        assert cols[name].tolist() == values.tolist(), name
    assert cols["bouncing_ball.h"][0] == 2.0


def test_the_cli_says_when_the_fmu_stopped_the_run(fmus, tmp_path, capsys):
    out = tmp_path / "stair.csv"
    assert cli.main(["simulate", str(fmus["terminate"]), "--output", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "stopped by the FMU at t = 9 s: terminate" in printed and "46 rows, 9 s simulated" in printed
    _, meta = read_result(out)
    assert meta["complete"] is True and meta["stopped"]["time"] == 9.0


def test_a_bare_fmu_that_cannot_be_read_is_bad_input(tmp_path, capsys):
    broken = tmp_path / "broken.fmu"
    broken.write_bytes(b"not a zip")
    assert cli.main(["simulate", str(broken), "--output", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err
    assert "broken.fmu: " in err and "XML" not in err  # the FMU's problem, not read as an .ssd


def test_the_cli_counts_the_last_sample(fmus, tmp_path, capsys):
    assert cli.main(["simulate", str(fmus["counter"]), "--output", str(tmp_path / "c.csv"),
                     "--stop-time", "1", "--step", "0.1", "--output-interval", "0.3"]) == 0
    assert "5 rows, 1 s simulated" in capsys.readouterr().out



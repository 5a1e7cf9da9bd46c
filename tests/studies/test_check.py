"""Acceptance criteria in scenario files (sim_harness.studies.acceptance) and ``sbw-fusion check``.

The loader's refusals are checked against the file's own lines; the judgement against metrics
computed here from closed forms; the command end to end on this session's FMUs: a pass (exit 0,
JUnit XML read back with junitparser and lxml), an estimator parameter made worse (exit 1, the
scenario, criterion, value and bound named) and bad input (exit 2, nothing written).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from session_systems import system_on

from sim_harness.studies.acceptance import Criterion, judge
from sim_harness.studies.metrics import evaluate
from sim_harness.studies.scenario import ScenarioError, load_scenario

REPO = Path(__file__).resolve().parents[2]

HEAD = """name = "check_me"
system = "sys.ssd"
stop_time = 2.0

[metrics]
truth = "vehicle.feedback_torque_true"
settle_time = 0.5
{extra}
[metrics.estimates]
dr = "estimator.torque_dr"
do = "estimator.torque_do"
fusion = "estimator.torque_fusion"

[acceptance]
"""


def scenario_file(tmp_path: Path, acceptance: str, extra: str = "") -> Path:
    path = tmp_path / "check_me.toml"
    path.write_text(HEAD.format(extra=extra) + acceptance, encoding="utf-8")
    return path


def test_the_criteria_load_with_their_lines(tmp_path) -> None:
    path = scenario_file(tmp_path, '"fusion.rmse" = 0.8\n"fusion.lag_ms" = { min = -20, max = 40.5 }\n'
                                   'lowest = { estimate = "fusion", among = ["dr", "do"], '
                                   'metrics = ["rmse", "max_error"] }\n"grip.max_error" = 0.25\n',
                         extra='grip_estimate = "estimator.front_grip_utilization"\n'
                               'grip_truth = "vehicle.front_grip_utilization_true"\n')
    lines = path.read_text(encoding="utf-8").splitlines()
    got = load_scenario(path).acceptance
    assert [(c.kind, c.estimate, c.metric, c.low, c.high, c.among) for c in got] == [
        ("bound", "fusion", "rmse", -math.inf, 0.8, ()), ("bound", "fusion", "lag_ms", -20.0, 40.5, ()),
        ("lowest", "fusion", "rmse", -math.inf, math.inf, ("dr", "do")),
        ("lowest", "fusion", "max_error", -math.inf, math.inf, ("dr", "do")),
        ("bound", "grip", "max_error", -math.inf, 0.25, ())]
    for c in got:  # each criterion knows its line in the file
        key = "lowest" if c.kind == "lowest" else f'"{c.estimate}.{c.metric}"'
        assert lines[c.line - 1].startswith(key)


@pytest.mark.parametrize(("text", "words"), [
    ('"fusoin.rmse" = 0.8\n', "'fusoin.rmse': the estimate must be one of dr, do, fusion"),
    ('"fusion.rmsee" = 0.8\n', "the metric must be one of rmse, max_error, amplitude_error, lag_ms, lag_percent"),
    ('"fusion.rmse" = "0.8"\n', "the bound must be a finite number (an upper bound, N.m)"),
    ('"fusion.rmse" = true\n', "the bound must be a finite number"),
    ('"fusion.rmse" = { min = 1.0, max = 0.5 }\n', "min = 1 is above max = 0.5"),
    ('"fusion.rmse" = { upper = 0.5 }\n', "or a table { min = ..., max = ... }"),
    ('"fusion.lag_percent" = 5.0\n', "lag_percent needs [metrics] frequency"),
    ('"grip.rmse" = 0.1\n', "the estimate must be one of dr, do, fusion (as"),
    ('lowest = { estimate = "fusion", among = ["dr", "od"], metrics = ["rmse"] }\n',
     "'od' is not an estimate of [metrics.estimates] (allowed: dr, do, fusion)"),
    ('lowest = { estimate = "fusion", among = ["fusion"], metrics = ["rmse"] }\n', "among must be a list of other"),
    ('lowest = { estimate = "fusion", among = ["dr"], metrics = ["lag_ms"] }\n',
     "metrics must be a list of rmse, max_error, amplitude_error"),
    ('lowest = { estimate = "fusion", among = ["dr"] }\n', "with exactly the keys among, estimate, metrics"),
])
def test_a_mistake_is_refused_at_load_naming_the_line(tmp_path, text: str, words: str) -> None:
    path = scenario_file(tmp_path, '"fusion.max_error" = 3.0\n' + text)
    line = len(path.read_text(encoding="utf-8").splitlines())  # the criterion under test is the last line
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert f"{path}:{line}: [acceptance]" in str(info.value) and words in str(info.value), str(info.value)


def test_an_empty_acceptance_table_and_a_lone_grip_key_are_refused(tmp_path) -> None:
    with pytest.raises(ScenarioError, match=r"\[acceptance\] must be a table of criteria"):
        load_scenario(scenario_file(tmp_path, ""))
    with pytest.raises(ScenarioError, match="grip_estimate and grip_truth go together"):
        load_scenario(scenario_file(tmp_path, '"fusion.rmse" = 1.0\n',
                                    extra='grip_estimate = "estimator.front_grip_utilization"\n'))


def test_the_judgement_on_metrics_of_closed_forms() -> None:
    """An estimate off by a constant 0.1 has RMSE, maximum and amplitude error 0.1 exactly; one off
    by 0.3 sin has RMSE 0.3 / sqrt(2) over whole periods and maximum 0.3. Bounds are inclusive,
    'lowest' is strict, an undefined value fails."""
    t = np.arange(0.0, 4.0, 1e-3)
    truth = np.sin(2 * math.pi * t)
    rows = {r["method"]: r for r in evaluate(t, truth, {"a": truth + 0.1, "b": truth + 0.3 * np.sin(2 * math.pi * t),
                                                        "c": truth + 0.1}, settle=0.0)}
    assert rows["a"]["rmse"] == pytest.approx(0.1, rel=1e-12)
    assert rows["b"]["rmse"] == pytest.approx(0.3 / math.sqrt(2), rel=1e-6)
    criteria = [Criterion("bound", "a", "rmse", 1, high=0.1 + 1e-12), Criterion("bound", "a", "rmse", 2, high=0.099),
                Criterion("bound", "b", "max_error", 3, low=0.29, high=0.31),
                Criterion("lowest", "a", "rmse", 4, among=("b",)), Criterion("lowest", "a", "rmse", 5, among=("c",)),
                Criterion("bound", "a", "lag_percent", 6, high=10.0)]
    verdicts = judge(criteria, rows)
    assert [v.passed for v in verdicts] == [True, False, True, True, False, False]
    assert verdicts[0].measured == pytest.approx(0.1, rel=1e-12) and verdicts[5].measured is None
    assert verdicts[3].bound == f"below b {rows['b']['rmse']:.4g}"


# ------------------------------------------------------------- the command, on this session's FMUs

def bench_scenario(tmp_path: Path, plant_fmus, name: str, *, parameters: str = "", acceptance: str) -> Path:
    """sine_1hz, 3 s, on this session's system, with the criteria given."""
    ssd = system_on("sbw_hil.ssd", plant_fmus, tmp_path / "systems")
    text = (REPO / "scenarios" / "evaluation" / "sine_1hz.toml").read_text(encoding="utf-8")
    text = text.split("\n[acceptance]", 1)[0]  # its own criteria replaced by the test's
    lines = []
    for line in text.splitlines():
        if line.startswith("name = "):
            line = f'name = "{name}"'
        elif line.startswith("system = "):
            line = f'system = "{ssd}"'
        elif line.startswith("stop_time = "):
            line = "stop_time = 3.0"
        lines.append(line)
        if line == "[parameters]" and parameters:
            lines.append(parameters)
        if line == 'truth = "vehicle.feedback_torque_true"':
            lines += ['grip_estimate = "estimator.front_grip_utilization"',
                      'grip_truth = "vehicle.front_grip_utilization_true"']
    path = tmp_path / "scenarios" / f"{name}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n\n[acceptance]\n" + acceptance, encoding="utf-8")
    return path


CRITERIA = ('"fusion.rmse" = 0.8\n"grip.max_error" = 0.5\n'
            'lowest = { estimate = "fusion", among = ["dr", "do"], metrics = ["rmse", "max_error"] }\n')


def test_check_passes_fails_and_writes_junit(plant_fmus, tmp_path, capsys) -> None:
    from junitparser import Failure, JUnitXml
    from lxml import etree

    from sim_harness.cli import main

    good = bench_scenario(tmp_path, plant_fmus, "good", acceptance=CRITERIA)
    # the force model's trail at half its calibrated value: the fusion reads half the torque
    bench_scenario(tmp_path, plant_fmus, "worse", parameters='"estimator.model_trail" = 0.02',
                   acceptance=CRITERIA)
    out, junit = tmp_path / "out", tmp_path / "check.xml"
    assert main(["check", str(good), "--out", str(out), "--junit", str(junit), "--allow-outside-fmus"]) == 0
    printed = capsys.readouterr().out
    assert "4 of 4 criteria hold on 1 scenarios; 0 failing" in printed
    assert (out / "runs" / "good" / "result.parquet").is_file() and (out / "check.md").is_file()
    xml = JUnitXml.fromfile(str(junit))
    cases = [c for suite in xml for c in suite]
    assert len(cases) == 4 and all(c.is_passed for c in cases) and {c.classname for c in cases} == {"good"}
    root = etree.parse(str(junit)).getroot()
    assert root.tag == "testsuites"
    for suite in root.iter("testsuite"):  # what the Jenkins JUnit schema requires of a suite, and of a case
        assert {"name", "tests", "failures", "errors", "time", "timestamp", "hostname"} <= set(suite.attrib)
        assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d", suite.get("timestamp"))
        assert int(suite.get("tests")) == len(suite.findall("testcase"))
        assert all({"name", "classname"} <= set(c.attrib) for c in suite.iter("testcase"))

    assert main(["check", str(tmp_path / "scenarios"), "--out", str(out), "--junit", str(junit),
                 "--allow-outside-fmus", "--workers", "2"]) == 1
    captured = capsys.readouterr()
    assert "good: reused (inputs unchanged)" in captured.out and "worse: ran" in captured.out
    assert "1 runs reused (inputs unchanged)" in captured.out
    assert "FAILED worse: fusion.rmse <= 0.8 N.m: measured" in captured.err
    assert f"bound value <= 0.8 N.m ({out / 'runs' / 'worse'})" in captured.err
    failed = {(c.classname, c.name): c for suite in JUnitXml.fromfile(str(junit)) for c in suite if not c.is_passed}
    assert ("worse", "fusion.rmse <= 0.8 N.m") in failed and not any(k[0] == "good" for k in failed)
    message = next(r for r in failed["worse", "fusion.rmse <= 0.8 N.m"].result if isinstance(r, Failure)).message
    assert message.startswith("worse: fusion.rmse <= 0.8 N.m: measured ") and "run folder" in message


def test_check_refuses_bad_input_before_running(plant_fmus, tmp_path, capsys) -> None:
    from sim_harness.cli import main

    good = bench_scenario(tmp_path, plant_fmus, "good", acceptance=CRITERIA)
    bad = bench_scenario(tmp_path, plant_fmus, "bad", acceptance='"fusion.rmse" = "low"\n')
    none = tmp_path / "plain.toml"
    none.write_text('name = "plain"\nsystem = "x.ssd"\nstop_time = 1.0\n', encoding="utf-8")
    out = tmp_path / "out"
    for argv, words in ([[str(good), str(bad)], "the bound must be a finite number"],
                        [[str(none)], "no [acceptance] or [regression] table: nothing to check"],
                        [[str(good), str(good)], "scenarios named twice: good"],
                        [[str(tmp_path / "systems")], "a folder without scenario files"],
                        [[str(good), "--workers", "0"], "--workers 0: allowed an integer >= 1"]):
        assert main(["check", *argv, "--out", str(out), "--allow-outside-fmus"]) == 2
        assert words in capsys.readouterr().err
        assert not out.exists()  # nothing ran, nothing written


# ------------------------------------------------------------- the pytest plugin (entry point pytest11)

def _pytest(*args: str, cwd: Path) -> tuple[int, str]:
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)
    return done.returncode, done.stdout + done.stderr


def test_pytest_collects_the_evaluation_scenarios_criteria_as_check_judges_them(tmp_path) -> None:
    """`pytest scenarios/evaluation --collect-only`: one item per criterion the loader gives (the
    ones `sbw-fusion check` judges), marked with the scenario's kind."""
    code, text = _pytest("--collect-only", str(REPO / "scenarios" / "evaluation"), cwd=tmp_path)
    assert code == 0, text
    collected = {line.strip() for line in text.splitlines() if ".toml::" in line}
    expected = {f"{p}::{c.text}" for p in sorted((REPO / "scenarios" / "evaluation").glob("*.toml"))
                for c in load_scenario(p).acceptance}
    assert {line.split(".toml::")[1] for line in collected} == {e.split(".toml::")[1] for e in expected}
    assert len(collected) == len(expected) >= 4 * 32 - 10
    code, text = _pytest("--collect-only", "-m", "calibration", str(REPO / "scenarios" / "evaluation"), cwd=tmp_path)
    assert code == 5 and "deselected" in text  # the kind markers select


def test_pytest_judges_a_scenario_as_check_does(plant_fmus, tmp_path) -> None:
    bench_scenario(tmp_path, plant_fmus, "good", acceptance=CRITERIA)
    bench_scenario(tmp_path, plant_fmus, "worse", parameters='"estimator.model_trail" = 0.02', acceptance=CRITERIA)
    code, text = _pytest(str(tmp_path / "scenarios"), cwd=tmp_path)
    assert code == 1, text
    assert "2 failed, 6 passed" in text
    assert "FAILED scenarios/worse.toml::fusion.rmse <= 0.8 N.m" in text
    assert "worse: fusion lowest rmse of fusion, dr, do: measured" in text


# ------------------------------------------------------------- regression against a stored reference

def test_the_tube_holds_an_edge_within_its_time_tolerance_and_not_beyond() -> None:
    """A unit step at 1.000 s as the reference; the run's step 4 ms late stays inside a tube of
    time_tol 5 ms and leaves one of 3 ms first at 1.003 s, by 1 - abs_tol (the step's height)."""
    from sim_harness.studies.regression import RegressionSpec, compare, tube

    t = np.round(np.arange(0.0, 2.0, 1e-3), 9)
    ref = {"time": t, "x": (t >= 1.0).astype(float)}
    run = {"time": t, "x": (t >= 1.004).astype(float)}
    wide = compare(run, ref, RegressionSpec(Path("r.parquet"), abs_tol=1e-3, rel_tol=0.0, time_tol=0.005))
    assert wide[0].passed
    (narrow,) = compare(run, ref, RegressionSpec(Path("r.parquet"), abs_tol=1e-3, rel_tol=0.0, time_tol=0.003))
    assert not narrow.passed and narrow.first_time == pytest.approx(1.003) and narrow.excess == pytest.approx(1 - 1e-3)
    low, high = tube(t, ref["x"], 0.1, 0.0, 0.0)  # no time tolerance: the value plus or minus the tolerance
    assert np.allclose(high - low, 0.2, rtol=0.0, atol=1e-15)


def test_the_tube_has_its_absolute_and_relative_tolerance() -> None:
    from sim_harness.studies.regression import RegressionSpec, compare

    t = np.arange(0.0, 1.0, 1e-3)
    y = 10.0 * np.sin(2 * math.pi * t)
    spec = RegressionSpec(Path("r.csv"), abs_tol=1e-3, rel_tol=1e-2)
    inside = compare({"time": t, "y": y * 1.005 + 5e-4}, {"time": t, "y": y}, spec)[0]
    assert inside.passed
    out = compare({"time": t, "y": y * 1.02}, {"time": t, "y": y}, spec)[0]
    i = int(np.argmax(np.abs(y) * 0.02 > 1e-3 + 1e-2 * np.abs(y)))  # where 2 % first exceeds the tube
    assert not out.passed and out.first_time == pytest.approx(t[i])
    assert out.worst == pytest.approx(10.0 * (0.02 - 0.01) - 1e-3, rel=1e-3)
    missing = compare({"time": t}, {"time": t, "y": y}, spec)[0]
    assert not missing.passed and missing.missing == "y is not in the run"


def test_check_regresses_a_run_against_its_reference_and_updates_it(plant_fmus, tmp_path, capsys) -> None:
    from sim_harness.cli import main

    regression = ('\n[regression]\nfile = "ref/good.parquet"\nsignals = ["estimator.torque_fusion", '
                  '"estimator.torque_do"]\nabs_tol = 1e-9\nrel_tol = 1e-9\ntime_tol = 0.0\n')
    path = bench_scenario(tmp_path, plant_fmus, "good", acceptance='"fusion.rmse" = 0.8\n' + regression)
    out = tmp_path / "out"
    assert main(["check", str(path), "--out", str(out), "--allow-outside-fmus"]) == 1  # no reference yet
    assert "reference " in capsys.readouterr().err
    assert main(["check", str(path), "--out", str(out), "--allow-outside-fmus", "--update-reference"]) == 0
    ref = path.parent / "ref" / "good.parquet"
    assert ref.is_file() and not [p for p in ref.parent.iterdir() if p.name.startswith(".")]
    capsys.readouterr()
    assert main(["check", str(path), "--out", str(out), "--allow-outside-fmus"]) == 0  # the same run: inside
    assert "estimator.torque_fusion within the reference's tube" in capsys.readouterr().out
    worse = path.read_text(encoding="utf-8").replace("[parameters]\n", '[parameters]\n"estimator.model_trail" = 0.03\n')
    path.write_text(worse, encoding="utf-8")
    assert main(["check", str(path), "--out", str(out), "--allow-outside-fmus"]) == 1
    err = capsys.readouterr().err
    assert "FAILED good: estimator.torque_fusion within the reference's tube" in err and "first out at t = " in err

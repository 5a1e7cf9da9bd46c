"""``sbw-fusion paper``: the paper's claims on the bench, read back from a real run's metrics.csv.

One session-scoped run of every evaluation scenario (``scenarios/evaluation/``) on
``systems/sbw_hil.ssd`` with this session's freshly built FMUs (a copy of the tree in a temporary
folder; the repository is not written). The orderings are recomputed here from ``metrics.csv``
with the csv module, not with the report's code, and compared with the paper's claims and with
the verdicts the report prints. Where the bench contradicts the paper, :data:`KNOWN_FAILURES`
says so, and the test insists the claim still fails (a strict expected failure): a scenario that
starts to agree with the paper must be taken off the list, and with it the report's explanation.
"""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
import tomllib
from pathlib import Path

import pytest
from session_systems import system_on

from sim_harness.paper import COLUMNS, METHODS, evaluation_scenarios, run_paper
from sim_harness.scenario import ScenarioError

REPO = Path(__file__).resolve().parents[1]
EVALUATION = REPO / "scenarios" / "evaluation"
SCENARIOS = sorted(p.stem for p in EVALUATION.glob("*.toml"))
DLCS = [s for s in SCENARIOS if s.startswith("dlc")]
SINES = ["sine_1hz", "sine_1p5hz", "sine_2hz"]

#: (claim kind, scenario) where this bench contradicts the paper; the report explains each one
KNOWN_FAILURES = {
    ("lowest_rmse", "dlc_uneven"): "road torque outside the fusion's bicycle model",
    ("lowest_max", "dlc_uneven"): "road torque outside the fusion's bicycle model",
    ("lowest_rmse", "dr_logic_low_mu"): "no mu in the estimator: dry-road k_eq table on ice",
    ("logic_lowers_max", "dlc_low_mu"): "DR's error on ice is there before the logic acts",
}


# ------------------------------------------------------------- one tuned set for every scenario


def test_no_evaluation_scenario_sets_an_estimator_parameter() -> None:
    """Read as plain TOML (not through the scenario loader) and in the .ssd's XML."""
    import xml.etree.ElementTree as ET

    assert len(SCENARIOS) == 8
    for path in EVALUATION.glob("*.toml"):
        data = tomllib.loads(path.read_text(encoding="utf-8"))
        assert data["kind"] == "evaluation"
        assert data["system"] == "../../systems/sbw_hil.ssd"
        for table in ("parameters", "seeds"):
            flat = []
            for key, value in data.get(table, {}).items():
                flat += [f"{key}.{k}" for k in value] if isinstance(value, dict) else [key]
            assert not [k for k in flat if k.split(".")[0] == "estimator"], (path.name, table)
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription"}
    root = ET.parse(REPO / "systems" / "sbw_hil.ssd").getroot()
    (estimator,) = [c for c in root.iter(f"{{{ns['ssd']}}}Component") if c.get("name") == "estimator"]
    assert estimator.find("ssd:ParameterBindings", ns) is None
    assert estimator.get("source") == "../build/fmus/SbwTorqueEstimator.fmu"


def test_the_runner_refuses_a_scenario_that_tunes_the_estimator(tmp_path) -> None:
    folder = tmp_path / "scenarios" / "evaluation"
    folder.mkdir(parents=True)
    (tmp_path / "systems").mkdir()
    shutil.copy(REPO / "systems" / "sbw_hil.ssd", tmp_path / "systems")
    text = (EVALUATION / "dlc_mu08.toml").read_text(encoding="utf-8")
    tuned = text.replace("[parameters]\n", '[parameters]\n"estimator.measurement_noise" = 1.0\n')
    (folder / "dlc_mu08.toml").write_text(tuned, encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"dlc_mu08.toml: an evaluation scenario must not set an estimator "
                                            r"parameter .* estimator.measurement_noise"):
        evaluation_scenarios(folder)
    (folder / "dlc_mu08.toml").write_text(text.replace('kind = "evaluation"', 'kind = "calibration"'), encoding="utf-8")
    with pytest.raises(ScenarioError, match="kind must be 'evaluation'"):
        evaluation_scenarios(folder)


def test_the_installed_calibration_is_that_of_the_current_inputs(plant_fmus) -> None:
    """The shipped calibration.toml records the hash of what it was computed from (calibration
    scenarios, plant system, plant FMU GUIDs, estimator sources); the FMUs built in this session
    from the current sources must give the same hash, or the calibration is stale
    (``sbw-fusion calibrate --install``; ``sbw-fusion paper`` does it by itself)."""
    from sim_harness.calibrate import inputs_key, installed_key

    plant = [plant_fmus[n] for n in ("Driver", "SbwRackActuator", "VehiclePlant")]
    assert installed_key() == inputs_key(plant)


# ------------------------------------------------------------- the run


@pytest.fixture(scope="session")
def paper_run(plant_fmus, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("paper")
    system_on("sbw_hil.ssd", plant_fmus, root / "systems")
    shutil.copytree(EVALUATION, root / "scenarios" / "evaluation")
    out = root / "out"
    result = run_paper(out, workers=2, scenario_dir=root / "scenarios" / "evaluation", calibrate=False,
                       log=lambda *_: None)
    assert not result.failed, {n: result.runs[n]["error"] for n in result.failed}
    return out


@pytest.fixture(scope="session")
def metrics(paper_run) -> dict[tuple[str, str], dict[str, float]]:
    with open(paper_run / "metrics.csv", newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames) == COLUMNS
        rows = list(reader)
    out = {}
    for r in rows:
        key = (r["scenario"], r["method"])
        assert key not in out, key
        out[key] = {c: (float(r[c]) if r[c] != "" else None) for c in COLUMNS[2:]}
    return out


def test_metrics_csv_has_every_scenario_and_method(metrics) -> None:
    assert set(metrics) == {(s, m) for s in SCENARIOS for m in METHODS}
    for (scenario, method), row in metrics.items():
        for column in ("rmse", "max_error", "amplitude_error"):
            assert math.isfinite(row[column]), (scenario, method, column)
        # a lag is undefined only where an estimate does not follow the truth's shape (DR on ice)
        assert math.isfinite(row["lag_ms"]) if row["lag_ms"] is not None else method in ("dr", "dr_nologic")
        assert 0.0 < row["rmse"] <= row["max_error"]
        assert (row["lag_percent"] is not None) == (scenario.startswith("sine") and row["lag_ms"] is not None)


def test_the_fmu_is_the_package_and_never_faulted(paper_run) -> None:
    """Replaying sbw_estimator on the recorded sensor signals with the shipped parameters gives
    the FMU's own outputs (so the bench-side logic-off DR is the FMU's DR with one switch)."""
    runs = json.loads((paper_run / "runs.json").read_text(encoding="utf-8"))["runs"]
    assert sorted(runs) == SCENARIOS
    for name, run in runs.items():
        assert run["replay_difference"] <= 1e-9, name
        assert run["input_faults"] == 0, name


def test_the_oracle_is_the_bound(metrics) -> None:
    """The oracle knows the plant: it beats every estimator on RMSE by a wide margin everywhere."""
    for s in SCENARIOS:
        best = min(metrics[s, m]["rmse"] for m in ("dr", "dr_nologic", "do", "fusion"))
        assert metrics[s, "oracle"]["rmse"] < 0.2 * best, s


def test_the_low_mu_lane_change_saturates_the_front_tires(paper_run) -> None:
    """scenarios.md: the low-mu DLC must saturate the front tires: |a_y| reaches mu g (0.2 g)."""
    runs = json.loads((paper_run / "runs.json").read_text(encoding="utf-8"))["runs"]
    assert runs["dlc_low_mu"]["peak_lateral_accel"] > 0.2 * 9.81 * 0.95
    assert runs["dr_logic_low_mu"]["saturation_fraction"] > 0.05


def _holds(metrics, kind: str, scenario: str) -> bool:
    m = metrics
    if kind == "lowest_rmse":
        return m[scenario, "fusion"]["rmse"] < min(m[scenario, "dr"]["rmse"], m[scenario, "do"]["rmse"])
    if kind == "lowest_max":
        return m[scenario, "fusion"]["max_error"] < min(m[scenario, "dr"]["max_error"], m[scenario, "do"]["max_error"])
    if kind == "do_lag_grows":
        lags = [m[s, "do"]["lag_percent"] for s in SINES]
        return lags[0] < lags[1] < lags[2]
    if kind == "logic_lowers_max":
        off, on = m[scenario, "dr_nologic"]["max_error"], m[scenario, "dr"]["max_error"]
        return 100.0 * (off - on) / off >= 5.0
    raise AssertionError(kind)


CLAIMS = ([("lowest_rmse", s) for s in SCENARIOS] + [("lowest_max", s) for s in DLCS]
          + [("do_lag_grows", ", ".join(SINES)), ("logic_lowers_max", "dr_logic_low_mu"),
             ("logic_lowers_max", "dlc_low_mu")])


@pytest.mark.parametrize(("kind", "scenario"), CLAIMS, ids=[f"{k}-{s}" for k, s in CLAIMS])
def test_the_papers_claim(metrics, kind: str, scenario: str) -> None:
    holds = _holds(metrics, kind, scenario)
    if (kind, scenario) in KNOWN_FAILURES:
        assert not holds, f"{kind} on {scenario} now agrees with the paper: take it off KNOWN_FAILURES and WHY"
    else:
        assert holds, f"{kind} on {scenario}: the bench no longer agrees with the paper"


def test_the_report_prints_the_verdicts_the_metrics_give(paper_run, metrics) -> None:
    text = (paper_run / "report.md").read_text(encoding="utf-8")
    kinds = {"fusion has the lowest RMSE": "lowest_rmse", "fusion has the lowest maximum error": "lowest_max",
             "the DO's lag": "do_lag_grows", "the saturation logic lowers": "logic_lowers_max"}
    seen = set()
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) != 4 or cells[2] not in ("holds", "**fails**"):
            continue
        kind = next(k for prefix, k in kinds.items() if cells[1].startswith(prefix))
        assert (cells[2] == "holds") == _holds(metrics, kind, cells[0]), cells
        seen.add((kind, cells[0]))
    assert seen == set(CLAIMS)
    # every failing claim has its explanation, none is left unexplained
    assert "No explanation recorded" not in text
    assert text.count("**fails**") == len(KNOWN_FAILURES)


def test_the_uneven_road_explanation_holds_on_this_run(paper_run, metrics) -> None:
    """The report explains the fusion's loss on the uneven road by the road torque outside its
    model, not by a mistuned R: its replay with R / 4, 16, 64 stays above the DO's RMSE."""
    text = (paper_run / "report.md").read_text(encoding="utf-8")
    line = next(x for x in text.splitlines() if x.startswith("Sensitivity on `dlc_uneven`"))
    values = [float(v) for v in re.findall(r"R/\d+: ([0-9.]+)", line)]
    assert len(values) == 4
    assert values[0] == pytest.approx(metrics["dlc_uneven", "fusion"]["rmse"], abs=5e-4)
    assert min(values) > metrics["dlc_uneven", "do"]["rmse"]


def test_the_report_has_the_papers_tables_and_figures(paper_run) -> None:
    text = (paper_run / "report.md").read_text(encoding="utf-8")
    for heading in ("## Table 2 analogue", "## Table 1 analogue", "## The saturation logic on and off",
                    "### Headline reductions beside the paper's"):
        assert heading in text
    assert "| 36.58 |" in text and "| 39.11 |" in text  # the paper's headline figures, beside ours
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", text)
    assert sorted(figures) == ["fig12_low_mu_dlc.png", "fig13_uneven_dlc.png", "fig14_uneven_errors.png",
                               "fig5_saturation_logic.png"]
    for name in figures:
        assert (paper_run / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_paper_refuses_bad_workers(tmp_path, capsys) -> None:
    from sim_harness.cli import main

    assert main(["paper", "--out", str(tmp_path / "p"), "--workers", "0"]) == 2
    assert "--workers 0: allowed an integer >= 1" in capsys.readouterr().err
    assert not (tmp_path / "p").exists()


# ------------------------------------------------------------- failures lose nothing


def _bench_tree(root: Path, plant_fmus) -> Path:
    """``root/systems/sbw_hil.ssd`` on this session's FMUs, and an empty ``root/scenarios/evaluation``."""
    system_on("sbw_hil.ssd", plant_fmus, root / "systems")
    folder = root / "scenarios" / "evaluation"
    folder.mkdir(parents=True)
    return folder


def test_a_failing_scenario_is_reported_and_the_others_complete(plant_fmus, tmp_path) -> None:
    folder = _bench_tree(tmp_path, plant_fmus)
    text = (EVALUATION / "sine_2hz.toml").read_text(encoding="utf-8").replace("stop_time = 5.5", "stop_time = 1.5")
    (folder / "sine_2hz.toml").write_text(text, encoding="utf-8")
    bad = text.replace('name = "sine_2hz"', 'name = "bad_mu"').replace('"vehicle.mu" = 0.8', '"vehicle.mu" = -1.0')
    (folder / "bad_mu.toml").write_text(bad, encoding="utf-8")
    out = tmp_path / "out"
    result = run_paper(out, workers=2, oracle=False, scenario_dir=folder, calibrate=False, log=lambda *_: None)
    assert result.failed == ["bad_mu"]
    assert "mu" in result.runs["bad_mu"]["error"]
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "**INCOMPLETE**" in report and "`bad_mu`" in report
    with open(out / "metrics.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["scenario"] for r in rows} == {"sine_2hz"}
    assert {r["method"] for r in rows} == {"dr", "dr_nologic", "do", "fusion"}  # no oracle asked for
    assert "error" in json.loads((out / "runs.json").read_text(encoding="utf-8"))["runs"]["bad_mu"]


def test_an_interrupted_run_leaves_the_previous_results_as_they_were(plant_fmus, tmp_path, monkeypatch) -> None:
    import sim_harness.paper as paper

    folder = _bench_tree(tmp_path, plant_fmus)
    shutil.copy(EVALUATION / "sine_2hz.toml", folder)
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.md").write_text("the previous complete run\n", encoding="utf-8")

    def interrupted(work, *args, **kwargs):
        (work / "metrics.csv").write_text("scenario,method\nhalf", encoding="utf-8")
        raise KeyboardInterrupt

    monkeypatch.setattr(paper, "_run_into", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_paper(out, scenario_dir=folder, calibrate=False, log=lambda *_: None)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "scenarios", "systems"]  # no partial folder
    assert [p.name for p in out.iterdir()] == ["report.md"]
    assert (out / "report.md").read_text(encoding="utf-8") == "the previous complete run\n"


# ------------------------------------------------------------- stored reference runs


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_run_equals_its_stored_reference(paper_run, scenario: str) -> None:
    """tests/reference/<scenario>.csv (tests/reference/make_reference.py, every 10 ms) holds the
    truth, the estimator's outputs and their sensor inputs of a run made before any speed work:
    a change that is not meant to change results (plumbing, the master, a faster model) must
    reproduce them within 1e-9 (relative to max(1, |value|))."""
    import numpy as np

    from sim_harness.results import read_result

    path = REPO / "tests" / "reference" / f"{scenario}.csv"
    with open(path, encoding="utf-8") as fh:
        names = [h.rsplit(" [", 1)[0] for h in fh.readline().strip().split(",")]
    ref = np.loadtxt(path, delimiter=",", skiprows=1)
    columns, _ = read_result(paper_run / "runs" / scenario / "result.parquet")
    rows = np.arange(0, len(columns["time"]), 10)
    assert len(rows) == ref.shape[0]
    for j, name in enumerate(names):
        got = np.asarray(columns[name], dtype=float)[rows]
        tolerance = 1e-9 * np.maximum(1.0, np.abs(ref[:, j]))
        worst = int(np.argmax(np.abs(got - ref[:, j]) - tolerance))
        assert np.all(np.abs(got - ref[:, j]) <= tolerance), (name, ref[worst, 0], got[worst], ref[worst, j])


def test_the_runner_rebuilds_missing_or_stale_fmus_of_the_build_folder(tmp_path, monkeypatch) -> None:
    """As ``make fmus``: an FMU of build/fmus older than any source (fmu_src, vehicle_models,
    sbw_estimator, sbw_common) or missing is rebuilt; up to date ones are left alone."""
    import os

    import sim_harness.paper as paper

    for folder in paper.FMU_SOURCES:
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "model.py").write_text("x = 1\n", encoding="utf-8")
    fmus = tmp_path / "build" / "fmus"
    fmus.mkdir(parents=True)
    names = ("Driver", "SbwRackActuator", "VehiclePlant", "SbwTorqueEstimator")
    for name in names:
        (fmus / f"{name}.fmu").write_bytes(b"PK")
    (tmp_path / "systems").mkdir()
    shutil.copy(REPO / "systems" / "sbw_hil.ssd", tmp_path / "systems")
    (tmp_path / "scenarios" / "evaluation").mkdir(parents=True)
    shutil.copy(EVALUATION / "sine_2hz.toml", tmp_path / "scenarios" / "evaluation")
    from sim_harness.scenario import load_scenario

    scenario = load_scenario(tmp_path / "scenarios" / "evaluation" / "sine_2hz.toml")
    builds = []
    monkeypatch.setattr(paper, "REPO", tmp_path)
    monkeypatch.setattr(paper, "build_fmus", lambda dest, log: builds.append(dest))
    sources_time = (tmp_path / "fmu_src" / "model.py").stat().st_mtime
    for name in names:
        os.utime(fmus / f"{name}.fmu", (sources_time + 10, sources_time + 10))
    paper._ensure_fmus([scenario], log=lambda *_: None)
    assert builds == []
    os.utime(tmp_path / "vehicle_models" / "model.py", (sources_time + 20, sources_time + 20))
    paper._ensure_fmus([scenario], log=lambda *_: None)
    assert builds == [fmus]
    (fmus / "Driver.fmu").unlink()
    for name in names[1:]:
        os.utime(fmus / f"{name}.fmu", (sources_time + 30, sources_time + 30))
    paper._ensure_fmus([scenario], log=lambda *_: None)
    assert builds == [fmus, fmus]

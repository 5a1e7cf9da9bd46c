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

import numpy as np
import pytest
from session_systems import system_on

from sim_harness.studies.paper import COLUMNS, METHODS, evaluation_scenarios, run_paper
from sim_harness.studies.scenario import ScenarioError

REPO = Path(__file__).resolve().parents[2]
EVALUATION = REPO / "scenarios" / "evaluation"
SCENARIOS = sorted(p.stem for p in EVALUATION.glob("*.toml"))
#: the paper's tests (they have stored reference runs); every other file is the robustness block
PAPER_SCENARIOS = sorted(p.stem for p in (REPO / "tests" / "reference").glob("*.csv"))
ROBUSTNESS = [s for s in SCENARIOS if s not in PAPER_SCENARIOS]
DLCS = [s for s in PAPER_SCENARIOS if s.startswith("dlc")]
SINES = ["sine_1hz", "sine_1p5hz", "sine_2hz"]
#: the fusion the paper's claims are judged on here (the paper's Kalman filter)
PAPER_FUSION = "fusion_paper"
#: scenarios with a sine frequency in [metrics] (lag also in % of the period)
SINE_TESTS = {p.stem for p in EVALUATION.glob("*.toml")
              if "frequency" in tomllib.loads(p.read_text(encoding="utf-8")).get("metrics", {})}

#: (claim kind, scenario) where this bench contradicts the paper; the report explains each one.
#: The claims are the paper's, so they are judged here on its filter (fusion_paper: the reproduction);
#: the product's fusion is judged beside it in the report, and its acceptance is asserted elsewhere.
KNOWN_FAILURES = {
    ("lowest_rmse", "dlc_uneven"): "road torque outside the fusion's bicycle model",
    ("lowest_max", "dlc_uneven"): "road torque outside the fusion's bicycle model",
    ("lowest_rmse", "dr_logic_low_mu"): "no mu in the estimator: dry-road k_eq table on ice",
    ("lowest_rmse", "dlc_low_mu"): "the filter follows its ice-blind model where DR is far off",
    ("logic_lowers_max", "dlc_low_mu"): "DR's error on ice is there before the logic acts",
}


# ------------------------------------------------------------- one tuned set for every scenario


def test_no_evaluation_scenario_sets_an_estimator_parameter() -> None:
    """Read as plain TOML (not through the scenario loader) and in the .ssd's XML."""
    import xml.etree.ElementTree as ET

    from sim_harness.studies.paper import PAPER_SCENARIOS as RUNNER_PAPER

    assert len(PAPER_SCENARIOS) == 8 and set(PAPER_SCENARIOS) <= set(SCENARIOS)
    assert sorted(RUNNER_PAPER) == PAPER_SCENARIOS
    assert len(ROBUSTNESS) >= 10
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
    from sim_harness.studies.calibrate import inputs_key, installed_key

    plant = [plant_fmus[n] for n in ("DriverNative", "SbwRackActuatorNative", "VehiclePlantNative")]
    assert installed_key() == inputs_key(plant)


@pytest.mark.parametrize("logic", [True, False])
def test_the_dr_replay_is_the_estimators_torque_dr_bit_for_bit(logic) -> None:
    """run_dr (DR alone, what the reproduction's 'DR, logic off' needs) against the whole
    estimator's replay: a sine into the limit, a stretch below min_speed, NaN and out-of-range
    samples (held, then the logic restarts) and one step of another length."""
    import dataclasses

    from sbw_estimator.calibration import run_estimator
    from sbw_estimator.params import EstimatorParameters
    from sim_harness.studies.paper import run_dr

    rng = np.random.default_rng(11)
    n = 6000
    t = np.arange(n) * 1e-3
    t[4000:] += 2e-4  # one step 1.2 ms
    steer = 0.08 * np.sin(2 * math.pi * 0.4 * t)
    speed = np.where((t > 2.0) & (t < 2.6), 0.5, 22.0)  # below min_speed for 0.6 s
    ay = np.clip(200.0 * steer, -4.0, 4.0) + 0.06 * rng.standard_normal(n)  # a_y stops following
    cols = {"time": t, "rack.steer_angle": steer, "vehicle.vehicle_speed": speed,
            "vehicle.yaw_rate": ay / 22.0 + 0.004 * rng.standard_normal(n), "vehicle.lateral_accel": ay,
            "rack.motor_current": 30.0 * steer + 0.6 * rng.standard_normal(n),
            "rack.rack_position": np.round(0.135 * steer / 1e-5) * 1e-5}
    cols["vehicle.lateral_accel"][[1500, 1501, 3300]] = np.nan
    cols["rack.steer_angle"][4500] = 10.0  # beyond max_steer_angle
    p = dataclasses.replace(EstimatorParameters(), saturation_logic=logic)
    whole = run_estimator(cols, p)["torque_dr"]
    alone = run_dr(cols, p)
    assert np.array_equal(alone, whole)
    assert np.array_equal(run_dr(cols, p, step=1e-3), run_estimator(cols, p, step=1e-3)["torque_dr"])
    assert np.any(whole[2100:2500] == 0.0) and np.ptp(whole) > 1.0
    assert np.any(run_estimator(cols, p)["saturation_active"] > 0.5) == logic  # channel 2 is reached


def test_a_recalibration_on_bit_identical_runs_reuses_the_tuning(tmp_path, monkeypatch) -> None:
    """A new inputs key (a rebuilt FMU) records the runs again; when they are bit for bit those
    of a cached calibration its tuning is reused under the new key, and one changed bit of one
    recorded value tunes again. The recording and the tuning are stand-ins here; the key of the
    runs is computed from their values."""
    import numpy as np

    from sim_harness.studies import calibrate as cal

    recorded = {"steady_circle": {"time": np.arange(3.0), "x": np.array([0.1, 0.2, 0.3])}}
    tuned: list[str] = []

    def tune(runs, key, out, log):
        tuned.append(key)
        return f"# inputs key (sha256): {key}\nvalue = {len(tuned)}\n"

    monkeypatch.setattr(cal, "_record_runs", lambda out, log: {n: dict(c) for n, c in recorded.items()})
    monkeypatch.setattr(cal, "_tune", tune)
    keys = iter(["a" * 64, "b" * 64, "c" * 64])
    monkeypatch.setattr(cal, "current_key", lambda: next(keys))
    logged: list[str] = []
    first = cal.calibrate(tmp_path, log=logged.append).read_text(encoding="utf-8")
    second = cal.calibrate(tmp_path, log=logged.append).read_text(encoding="utf-8")
    assert tuned == ["a" * 64]
    assert second == first.replace("a" * 64, "b" * 64) and "value = 1" in second
    assert "bit for bit those of a cached calibration" in logged[-1]
    recorded["steady_circle"]["x"] = np.array([0.1, np.nextafter(0.2, 1.0), 0.3])
    assert "value = 2" in cal.calibrate(tmp_path, log=logged.append).read_text(encoding="utf-8")
    assert tuned == ["a" * 64, "c" * 64]


# ------------------------------------------------------------- the run


@pytest.fixture(scope="session")
def paper_run(plant_fmus, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("paper")
    system_on("sbw_hil.ssd", plant_fmus, root / "systems")
    system_on("sbw_hil_native.ssd", plant_fmus, root / "systems")  # the twin every scenario also runs on
    shutil.copytree(EVALUATION, root / "scenarios" / "evaluation")
    out = root / "out"
    result = run_paper(out, workers=2, scenario_dir=root / "scenarios" / "evaluation", calibrate=False,
                       log=lambda *_: None)
    assert not result.failed, {n: result.runs[n]["error"] for n in result.failed}
    return out


def _paper_on(system: str, plant_fmus, root: Path) -> Path:
    """``sbw-fusion paper --system systems/<system>`` (oracle skipped) into ``root/out``."""
    ssd = system_on(system, plant_fmus, root / "systems")
    shutil.copytree(EVALUATION, root / "scenarios" / "evaluation")
    result = run_paper(root / "out", workers=2, oracle=False, scenario_dir=root / "scenarios" / "evaluation",
                       calibrate=False, system=ssd, log=lambda *_: None)
    assert not result.failed, {n: result.runs[n]["error"] for n in result.failed}
    return root / "out"


@pytest.fixture(scope="session")
def python_paper_run(plant_fmus, tmp_path_factory) -> Path:
    """The evaluation on ``sbw_hil_python.ssd``: all four FMUs the pythonfmu build (the reference)."""
    return _paper_on("sbw_hil_python.ssd", plant_fmus, tmp_path_factory.mktemp("paper_python"))


def _largest_difference(ours: Path, reference: Path) -> tuple[float, str]:
    """The largest |a - b| / max(1, |b|) over every recorded signal and sample of two runs."""
    from sim_harness.cosim.results import read_result

    a, _ = read_result(ours)
    b, _ = read_result(reference)
    assert set(a) == set(b) and len(a["time"]) == len(b["time"]) > 1000
    worst = (0.0, "")
    for name, ref in b.items():
        ref = np.asarray(ref, dtype=float)
        d = float(np.max(np.abs(np.asarray(a[name], dtype=float) - ref) / np.maximum(1.0, np.abs(ref))))
        assert not math.isnan(d), name
        worst = max(worst, (d, name))
    return worst


@pytest.mark.parametrize("bench", ["shipped", "native"])
def test_the_native_bench_records_the_python_benchs_signals(bench, paper_run, python_paper_run) -> None:
    """Every evaluation scenario, with its seeds (the random road, the sensor noise, the current
    noise): every signal the run records, at every sample, on the shipped bench (native plant,
    pythonfmu estimator) and on the all-native bench (the run ``sbw-fusion paper`` makes of each
    scenario on ``sbw_hil_native.ssd``) equals the all-pythonfmu bench's to 1e-9 (relative,
    floor 1). The plant's random streams are numpy's in C draw for draw; the road's tables come
    from the C inverse FFT, within rounding of numpy's (the largest difference seen is about
    1e-12, on the rough roads' rack force)."""
    where = "result.parquet" if bench == "shipped" else "native/result.parquet"
    worst = {name: _largest_difference(paper_run / "runs" / name / where,
                                       python_paper_run / "runs" / name / "result.parquet")
             for name in SCENARIOS}
    assert len(worst) == len(SCENARIOS) >= 22
    bad = {name: w for name, w in worst.items() if w[0] > 1e-9}
    assert not bad, bad


def test_the_paper_compares_both_estimator_fmus(paper_run) -> None:
    """``sbw-fusion paper`` runs every scenario on the all-native twin too (SbwTorqueEstimatorNative
    on the same plant) and reports the largest difference of any recorded signal; the two FMUs
    agree to 1e-9 (relative, floor 1) on every scenario, and the report says so. Recomputed here
    from the two runs' files, not taken from the report."""
    runs = json.loads((paper_run / "runs.json").read_text(encoding="utf-8"))["runs"]
    assert set(runs) == set(SCENARIOS)
    for name, run in runs.items():
        assert run["native_system"] == "sbw_hil_native.ssd", name
        ours = _largest_difference(paper_run / "runs" / name / "native" / "result.parquet",
                                   paper_run / "runs" / name / "result.parquet")[0]
        assert ours == pytest.approx(run["native_difference"], rel=1e-12, abs=1e-300), name
        assert ours <= 1e-9, name
        # and in each run the FMU's outputs were the package's replay of its recorded inputs
        assert run["replay_difference"] <= 1e-9, name
    report = (paper_run / "report.md").read_text(encoding="utf-8")
    assert f"the largest over {len(SCENARIOS)} scenarios is" in report and "the two estimator FMUs agree" in report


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
    """Every method on the paper's scenarios; all but the oracle on the robustness block."""
    assert set(metrics) == ({(s, m) for s in PAPER_SCENARIOS for m in METHODS}
                            | {(s, m) for s in ROBUSTNESS for m in METHODS if m != "oracle"})
    for (scenario, method), row in metrics.items():
        for column in ("rmse", "max_error", "amplitude_error"):
            assert math.isfinite(row[column]), (scenario, method, column)
        # a lag is undefined only where an estimate does not follow the truth's shape (DR on ice) or
        # where the truth has no shape to lag behind (the quasi-static circle ramp)
        if row["lag_ms"] is None:
            assert method in ("dr", "dr_nologic") or scenario == "circle_ramp_mu10", (scenario, method)
        else:
            assert math.isfinite(row["lag_ms"])
        assert 0.0 < row["rmse"] <= row["max_error"]
        assert (row["lag_percent"] is not None) == (scenario in SINE_TESTS and row["lag_ms"] is not None)


def test_the_fmu_is_the_package_and_never_faulted(paper_run) -> None:
    """Replaying sbw_estimator on the recorded sensor signals with the shipped parameters gives
    the FMU's own outputs (so the bench-side logic-off DR is the FMU's DR with one switch)."""
    runs = json.loads((paper_run / "runs.json").read_text(encoding="utf-8"))["runs"]
    assert sorted(runs) == SCENARIOS
    for name, run in runs.items():
        assert run["replay_difference"] <= 1e-9, name
        assert run["input_faults"] == 0, name


def test_the_oracle_is_the_bound(metrics) -> None:
    """The oracle knows the plant: it beats every estimator on RMSE by a wide margin on the paper's
    scenarios (on the robustness block it is only recorded)."""
    for s in PAPER_SCENARIOS:
        best = min(metrics[s, m]["rmse"] for m in ("dr", "dr_nologic", "do", "fusion_paper", "fusion"))
        assert metrics[s, "oracle"]["rmse"] < 0.2 * best, s


def test_the_low_mu_lane_change_saturates_the_front_tires(paper_run) -> None:
    """docs/scenarios.md: the low-mu DLC must saturate the front tires: |a_y| reaches mu g (0.2 g)."""
    runs = json.loads((paper_run / "runs.json").read_text(encoding="utf-8"))["runs"]
    assert runs["dlc_low_mu"]["peak_lateral_accel"] > 0.2 * 9.81 * 0.95
    assert runs["dr_logic_low_mu"]["saturation_fraction"] > 0.05


def _holds(metrics, kind: str, scenario: str, fusion: str = PAPER_FUSION) -> bool:
    m = metrics
    if kind == "lowest_rmse":
        return m[scenario, fusion]["rmse"] < min(m[scenario, "dr"]["rmse"], m[scenario, "do"]["rmse"])
    if kind == "lowest_max":
        return m[scenario, fusion]["max_error"] < min(m[scenario, "dr"]["max_error"], m[scenario, "do"]["max_error"])
    if kind == "do_lag_grows":
        lags = [m[s, "do"]["lag_percent"] for s in SINES]
        return lags[0] < lags[1] < lags[2]
    if kind == "logic_lowers_max":
        off, on = m[scenario, "dr_nologic"]["max_error"], m[scenario, "dr"]["max_error"]
        return 100.0 * (off - on) / off >= 5.0
    raise AssertionError(kind)


CLAIMS = ([("lowest_rmse", s) for s in PAPER_SCENARIOS] + [("lowest_max", s) for s in DLCS]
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
    """The claims table: scenario, claim, paper, fusion_paper verdict and measured, fusion verdict
    and measured; both verdicts recomputed here."""
    text = (paper_run / "report.md").read_text(encoding="utf-8")
    kinds = {"the fusion has the lowest RMSE": "lowest_rmse", "the fusion has the lowest maximum error": "lowest_max",
             "the DO's lag": "do_lag_grows", "the saturation logic lowers": "logic_lowers_max"}
    seen, failing = set(), 0
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) != 7 or cells[3] not in ("holds", "**fails**"):
            continue
        kind = next(k for prefix, k in kinds.items() if cells[1].startswith(prefix))
        assert (cells[3] == "holds") == _holds(metrics, kind, cells[0], PAPER_FUSION), cells
        assert (cells[5] == "holds") == _holds(metrics, kind, cells[0], "fusion"), cells
        seen.add((kind, cells[0]))
        failing += cells[3] == "**fails**"
    assert seen == set(CLAIMS)
    # every failing claim of the paper's filter has its explanation, none is left unexplained
    assert "No explanation recorded" not in text
    assert failing == len(KNOWN_FAILURES)


def test_the_uneven_road_explanation_holds_on_this_run(paper_run, metrics) -> None:
    """The report explains the fusion's loss on the uneven road by the road torque outside its
    model, not by a mistuned R: its replay with R / 4, 16, 64 stays above the DO's RMSE."""
    text = (paper_run / "report.md").read_text(encoding="utf-8")
    line = next(x for x in text.splitlines() if x.startswith("Sensitivity on `dlc_uneven`"))
    values = [float(v) for v in re.findall(r"R/\d+: ([0-9.]+)", line)]
    assert len(values) == 4
    assert values[0] == pytest.approx(metrics["dlc_uneven", PAPER_FUSION]["rmse"], abs=5e-4)
    assert min(values) > metrics["dlc_uneven", "do"]["rmse"]


#: (scenario, metric) where the product's fusion is behind the better of DR and the DO: the
#: acceptance (lowest RMSE and maximum error everywhere) is not met there. None since DR's share
#: follows the utilisation: the last one, the maximum error at the onset of step_4ms2_120kmh (a tie
#: with DR, the model lagging the truth's rise), went with it. A new one needs its cause checked on
#: the signals, in a test beside this one.
KNOWN_PRODUCT_LOSSES: dict[tuple[str, str], str] = {}


def test_the_product_fusion_has_the_lowest_rmse_and_maximum_error_everywhere(metrics) -> None:
    """The acceptance of the product's fusion: on every evaluation scenario (the paper's eight and the
    robustness block) the lowest RMSE and the lowest maximum error of DR, DO and fusion, but for the
    known losses, which must stay losses (or come off the list)."""
    assert len(SCENARIOS) >= 32  # the paper's eight, the robustness block and the linear-range block
    losses = set()
    for s in SCENARIOS:
        for col in ("rmse", "max_error"):
            best_other = min(metrics[s, "dr"][col], metrics[s, "do"][col])
            if not metrics[s, "fusion"][col] < best_other:
                losses.add((s, "rmse" if col == "rmse" else "max"))
    assert losses == set(KNOWN_PRODUCT_LOSSES)


def test_the_shipped_acceptance_criteria_hold_on_this_run(metrics) -> None:
    """Every evaluation scenario states its claims in [acceptance] (tools/write_acceptance.py): bounds
    on the fusion's RMSE and maximum error and, but for KNOWN_PRODUCT_LOSSES, the fusion lowest of DR,
    DO and fusion in both; judged here (sim_harness.studies.acceptance.judge, as `sbw-fusion check`
    does) on this session's run. Each bound is above the run's value and within the tool's margins
    (x 1.2 and x 1.25, rounded up to 3 significant digits): none is so loose that it could not fail."""
    from sim_harness.studies.acceptance import judge
    from sim_harness.studies.scenario import load_scenario

    for name in SCENARIOS:
        criteria = load_scenario(EVALUATION / f"{name}.toml").acceptance
        rows = {m: metrics[name, m] for m in ("dr", "do", "fusion")}
        verdicts = judge(criteria, rows)
        assert all(v.passed for v in verdicts), (name, [v for v in verdicts if not v.passed])
        bounds = {c.metric: c.high for c in criteria if c.kind == "bound" and c.estimate == "fusion"}
        for metric, margin in (("rmse", 1.2), ("max_error", 1.25)):
            assert metrics[name, "fusion"][metric] < bounds[metric] <= 1.01 * margin * metrics[name, "fusion"][metric]
        ranked = {c.metric for c in criteria if c.kind == "lowest"}
        assert ranked == {m for m in ("rmse", "max_error")
                          if (name, "rmse" if m == "rmse" else "max") not in KNOWN_PRODUCT_LOSSES}, name


def test_the_explanations_hold_on_this_run(paper_run, metrics) -> None:
    """Each failing claim's explanation rests on relations between the signals; they are recomputed
    here from the run (paper_report.evidence) and must hold, or the explanation is wrong."""
    import numpy as np

    from sim_harness.cosim.results import read_result
    from sim_harness.studies.paper_report import evidence

    def ev(name: str) -> dict:
        columns, _ = read_result(paper_run / "runs" / name / "result.parquet")
        return evidence(columns, 0.5, {k: metrics[name, k]["lag_ms"] for k in ("dr", "do", "fusion_paper")})

    uneven = ev("dlc_uneven")
    # below 3 Hz the paper's filter is the best of the three, above 3 Hz (the road's torque) it is not
    assert uneven["below"]["fusion_paper"] < min(uneven["below"]["dr"], uneven["below"]["do"])
    assert uneven["above"]["fusion_paper"] > uneven["above"]["do"]
    # at its largest error the truth peaks and every estimate falls short by over 3 N.m, the DO least
    short = {k: uneven["truth"] - v for k, v in uneven["at_max"].items()}
    assert min(short.values()) > 3.0 and short["do"] == min(short.values())
    ice = ev("dlc_low_mu")
    # on ice the filter's error below 3 Hz is above the DO's: where DR is off by more than 2 N.m its
    # error follows DR's and exceeds the DO's, elsewhere it is below the DO's
    assert ice["below"]["fusion_paper"] > ice["below"]["do"]
    columns, _ = read_result(paper_run / "runs" / "dlc_low_mu" / "result.parquet")
    keep = np.asarray(columns["time"]) > 0.5
    truth = np.asarray(columns["vehicle.feedback_torque_true"])[keep]
    e = {k: np.asarray(columns[f"estimator.torque_{k}"])[keep] - truth for k in ("dr", "do", "fusion_paper")}
    far = np.abs(e["dr"]) > 2.0
    rms = {(k, side): float(np.sqrt(np.mean(e[k][mask] ** 2)))
           for k in ("do", "fusion_paper") for side, mask in (("far", far), ("near", ~far))}
    assert 0.2 < far.mean() < 0.8
    assert rms["fusion_paper", "far"] > rms["do", "far"] and rms["fusion_paper", "near"] < rms["do", "near"]
    assert np.corrcoef(e["fusion_paper"][far], e["dr"][far])[0, 1] > 0.3


def test_the_report_has_the_papers_tables_and_figures(paper_run) -> None:
    text = (paper_run / "report.md").read_text(encoding="utf-8")
    for heading in ("## Table 2 analogue", "## Table 1 analogue", "## The saturation logic on and off",
                    "### Headline reductions beside the paper's", "## Robustness: DR, DO, fusion_paper and fusion",
                    "## Front-axle grip utilisation"):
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
    assert {r["method"] for r in rows} == {"dr", "dr_nologic", "do", "fusion_paper", "fusion"}  # no oracle asked for
    assert "error" in json.loads((out / "runs.json").read_text(encoding="utf-8"))["runs"]["bad_mu"]


def test_an_interrupted_run_leaves_the_previous_results_as_they_were(plant_fmus, tmp_path, monkeypatch) -> None:
    import sim_harness.studies.paper as paper

    folder = _bench_tree(tmp_path, plant_fmus)
    shutil.copy(EVALUATION / "sine_2hz.toml", folder)
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.md").write_text("the previous complete run\n", encoding="utf-8")

    def interrupted(work, *args, **kwargs):
        (work / "metrics.csv").write_text("scenario,method\nhalf", encoding="utf-8")
        raise KeyboardInterrupt

    monkeypatch.setattr(paper, "_run_into", interrupted)
    with pytest.raises(KeyboardInterrupt):  # forced: report.md here is no paper result; still kept
        run_paper(out, scenario_dir=folder, calibrate=False, force=True, log=lambda *_: None)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "scenarios", "systems"]  # no partial folder
    assert [p.name for p in out.iterdir()] == ["report.md"]
    assert (out / "report.md").read_text(encoding="utf-8") == "the previous complete run\n"


# ------------------------------------------------------------- stored reference runs


@pytest.mark.parametrize("scenario", PAPER_SCENARIOS)
def test_the_run_equals_its_stored_reference(paper_run, scenario: str) -> None:
    """tests/reference/<scenario>.csv (tests/reference/make_reference.py, every 10 ms) holds the
    truth, the estimator's torques and their sensor inputs (regenerated once when the plant gained
    body roll, road bank and the IMU on the sprung mass and the estimator its force-based fusion, and
    again when the DO's friction compensation and the product's fusion changed):
    a change that is not meant to change results (plumbing, the master, a faster model) must
    reproduce them within 1e-9 (relative to max(1, |value|))."""
    import numpy as np

    from sim_harness.cosim.results import read_result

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

    import sim_harness.studies.paper as paper

    for folder in paper.FMU_SOURCES:
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "model.py").write_text("x = 1\n", encoding="utf-8")
    fmus = tmp_path / "build" / "fmus"
    fmus.mkdir(parents=True)
    names = ("DriverNative", "SbwRackActuatorNative", "VehiclePlantNative", "SbwTorqueEstimator",
             "SbwTorqueEstimatorNative")  # sbw_hil.ssd's and its native twin's
    for name in names:
        (fmus / f"{name}.fmu").write_bytes(b"PK")
    (tmp_path / "systems").mkdir()
    shutil.copy(REPO / "systems" / "sbw_hil.ssd", tmp_path / "systems")
    shutil.copy(REPO / "systems" / "sbw_hil_native.ssd", tmp_path / "systems")
    (tmp_path / "scenarios" / "evaluation").mkdir(parents=True)
    shutil.copy(EVALUATION / "sine_2hz.toml", tmp_path / "scenarios" / "evaluation")
    from sim_harness.studies.scenario import load_scenario

    scenario = load_scenario(tmp_path / "scenarios" / "evaluation" / "sine_2hz.toml")
    builds = []
    monkeypatch.setattr(paper, "REPO", tmp_path)
    monkeypatch.setenv("SBW_FMU_DIRS", str(fmus))  # this stand-in checkout's build/fmus is its own
    monkeypatch.setattr(paper, "build_fmus", lambda dest, log: builds.append(dest))
    sources_time = (tmp_path / "fmu_src" / "model.py").stat().st_mtime
    for name in names:
        os.utime(fmus / f"{name}.fmu", (sources_time + 10, sources_time + 10))
    paper._ensure_fmus([scenario], log=lambda *_: None)
    assert builds == []
    os.utime(tmp_path / "vehicle_models" / "model.py", (sources_time + 20, sources_time + 20))
    paper._ensure_fmus([scenario], log=lambda *_: None)
    assert builds == [fmus]
    (fmus / "SbwTorqueEstimatorNative.fmu").unlink()  # the twin's only: missing is rebuilt too
    for name in names[:-1]:
        os.utime(fmus / f"{name}.fmu", (sources_time + 30, sources_time + 30))
    paper._ensure_fmus([scenario], log=lambda *_: None)
    assert builds == [fmus, fmus]


# ------------------------------------------------------------- the robustness block


def test_the_robustness_scenarios_load_and_change_only_the_plant() -> None:
    """Each robustness file loads, records what the report scores (both fusions and the grip
    signals), seeds every noise source, says in its first comment line what it tests, and sets
    no estimator parameter (the runner checks that too: evaluation_scenarios)."""
    from sim_harness.studies.paper import FMU_METHODS, GRIP_ESTIMATE, GRIP_TRUTH
    from sim_harness.studies.scenario import load_scenario

    loaded = {s.name: s for s in evaluation_scenarios(EVALUATION)}
    assert sorted(loaded) == SCENARIOS
    for name in ROBUSTNESS:
        s = load_scenario(EVALUATION / f"{name}.toml")
        text = (EVALUATION / f"{name}.toml").read_text(encoding="utf-8")
        assert re.match(r"# [A-Z][a-z ]+ \(not in the paper\): ", text), name  # its block, and what it tests
        assert s.kind == "evaluation" and s.metrics.estimates == FMU_METHODS, name
        assert {GRIP_ESTIMATE, GRIP_TRUTH, *FMU_METHODS.values()} <= set(s.record), name
        assert set(s.seeds) == {"vehicle.sensor_seed", "vehicle.road_seed", "rack.noise_seed"}, name
        assert {k.split(".")[0] for k in s.overrides} <= {"driver", "vehicle", "rack"}, name
    seeds = [tuple(loaded[n].seeds.values()) for n in SCENARIOS]
    assert len(set(seeds)) == len(seeds)  # no two scenarios share their noise


def test_the_robustness_scenarios_set_what_they_say() -> None:
    """The mismatches against the plant's shipped data (vehicle_cr2.toml, the tire file): +15 %
    mass and yaw inertia, -15 % cornering stiffness (checked on the tire's own force curve), +35 %
    rack friction and twice the current offset, the SMI700's offset limits (3 deg/s, 50 mg)."""
    import dataclasses
    import math

    from sim_harness.studies.scenario import load_scenario
    from vehicle_models.rack import CurrentSensorParameters, RackParameters
    from vehicle_models.tire import default_tire, lateral_force_and_aligning_moment
    from vehicle_models.vehicle import VehicleParameters

    def params(name: str) -> dict:
        return load_scenario(EVALUATION / f"{name}.toml").parameters

    v, r, c = VehicleParameters(), RackParameters(), CurrentSensorParameters()
    p = params("loaded_80kmh")
    assert p["vehicle.mass"] == pytest.approx(1.15 * v.mass, rel=1e-7)
    assert p["vehicle.yaw_inertia"] == pytest.approx(1.15 * v.yaw_inertia, rel=1e-7)
    p = params("worn_rack_80kmh")
    assert p["rack.coulomb_friction"] == pytest.approx(1.35 * r.coulomb_friction)
    assert p["rack.static_friction"] == pytest.approx(1.35 * r.static_friction)
    assert p["rack.current_offset"] == pytest.approx(2.0 * c.current_offset)
    lky = params("worn_tires_80kmh")["vehicle.tire_lky"]
    tire = default_tire()
    worn = dataclasses.replace(tire, lky=lky)
    for fz in (2500.0, 4000.0, 5500.0):
        def slope(t, fz=fz):
            h = 1e-5
            return (lateral_force_and_aligning_moment(t, h, fz, 1.0)[0]
                    - lateral_force_and_aligning_moment(t, -h, fz, 1.0)[0]) / (2 * h)
        assert slope(worn) / slope(tire) == pytest.approx(0.85, abs=1e-3), fz
    for name, sign in (("sensor_bias_pos_80kmh", 1.0), ("sensor_bias_neg_sine_1hz", -1.0)):
        p = params(name)
        assert p["vehicle.yaw_rate_bias"] == pytest.approx(sign * math.radians(3.0), rel=1e-4)
        assert p["vehicle.lateral_accel_bias"] == pytest.approx(sign * 0.050 * 9.80665, rel=1e-3)
    assert 0.05 <= params("bank_008_80kmh")["vehicle.road_bank_angle"] <= 0.1
    mus = {params(n)["vehicle.mu"] for n in SCENARIOS}
    assert min(mus) == 0.2 and max(mus) == 1.0 and len(mus) >= 6
    rough = {(params(n)["vehicle.road_class"], params(n)["driver.target_speed"]) for n in ROBUSTNESS
             if params(n)["vehicle.road_class"] > 0}
    assert {cls for cls, _ in rough} == {2, 3, 4}  # ISO 8608 B, C, D
    assert min(u for _, u in rough) <= 50 / 3.6 + 0.01 and max(u for _, u in rough) >= 100 / 3.6 - 0.01


def _table_rows(text: str, heading: str) -> list[list[str]]:
    """The cells of the first markdown table after ``heading`` (header and rule left out)."""
    body = text.split(heading, 1)[1].split("\n## ", 1)[0]
    lines = [x for x in body.splitlines() if x.startswith("|")]
    return [[c.strip() for c in x.strip().strip("|").split("|")] for x in lines[2:]]


def test_the_robustness_table_is_the_metrics(paper_run, metrics) -> None:
    """Winners and fusion's verdicts, recomputed from metrics.csv (read with the csv module above),
    on every evaluation scenario; and the summary sentence agrees with them."""
    text = (paper_run / "report.md").read_text(encoding="utf-8")
    rows = _table_rows(text, "## Robustness: DR, DO, fusion_paper and fusion")
    ranked = ("dr", "do", "fusion_paper", "fusion")
    label = {"dr": "DR", "do": "DO", "fusion_paper": "fusion_paper", "fusion": "fusion"}
    assert sorted(r[0] for r in rows) == SCENARIOS
    lose = {"rmse": [], "max_error": []}
    for cells in rows:
        s = cells[0]
        assert cells[1] == ("paper" if s in PAPER_SCENARIOS else "robustness")
        for col, first in (("rmse", 2), ("max_error", 7)):
            values = {k: metrics[s, k][col] for k in ranked}
            assert [float(x) for x in cells[first:first + 4]] == pytest.approx([values[k] for k in ranked], abs=5e-4)
            assert cells[first + 4] == label[min(values, key=values.get)], (s, col)
            wins = values["fusion"] < min(values["dr"], values["do"])
            assert cells[12 if col == "rmse" else 13] == ("yes" if wins else "**no**"), (s, col)
            if not wins:
                lose[col].append(s)
    if not lose["rmse"] and not lose["max_error"]:
        assert "**fusion has the lowest RMSE and the lowest maximum error of DR, DO and fusion on every one" in text
    else:
        n = len(SCENARIOS)
        assert (f"lowest RMSE on {n - len(lose['rmse'])} of {n}, lowest maximum error on "
                f"{n - len(lose['max_error'])} of {n}.") in text


def test_the_grip_error_is_reported_from_the_signals(paper_run) -> None:
    """grip.csv (read with the csv module) has every scenario, errors in 0..1 (unit 1), and the
    report's grip table shows the same numbers."""
    import numpy as np

    from sim_harness.cosim.results import read_result

    with open(paper_run / "grip.csv", newline="", encoding="utf-8") as fh:
        grip = {r["scenario"]: r for r in csv.DictReader(fh)}
    assert sorted(grip) == SCENARIOS
    table = {r[0]: r for r in _table_rows((paper_run / "report.md").read_text(encoding="utf-8"),
                                          "## Front-axle grip utilisation")}
    for s, r in grip.items():
        e, x = float(r["rmse"]), float(r["max_error"])
        assert 0.0 <= e <= x <= 1.0 + 1e-9, s
        assert [float(v) for v in table[s][2:4]] == pytest.approx([e, x], abs=5e-4)
    c, _ = read_result(paper_run / "runs" / "dlc_mu08" / "result.parquet")
    keep = np.asarray(c["time"]) - c["time"][0] >= 0.5
    est, truth = (np.asarray(c[k])[keep] for k in ("estimator.front_grip_utilization",
                                                     "vehicle.front_grip_utilization_true"))
    err = est - truth
    assert float(grip["dlc_mu08"]["max_error"]) == pytest.approx(float(np.max(np.abs(err))), rel=1e-12)


def test_the_drivability_check_follows_the_drivers_course() -> None:
    """sim_harness.studies.drivability keeps its own copy of the ISO 3888-1 centre line (it must not import
    vehicle_models before the FMUs do): it is the driver's."""
    from sim_harness.studies.drivability import dlc_path
    from vehicle_models.driver import dlc_path as driver_path

    for x in [i * 0.7 for i in range(-10, 250)]:
        assert dlc_path(x, 30.0) == pytest.approx(driver_path(x, 30.0), abs=1e-12)

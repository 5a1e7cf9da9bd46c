"""Scenario files: typed parsing, and every wrong key or type refused with file, key and allowed values."""

from __future__ import annotations

from pathlib import Path

import pytest

import sim_harness.cosim.instances as instances
from sim_harness.cosim.master import SystemDefinitionError
from sim_harness.studies.scenario import MetricsSpec, ScenarioError, load_scenario, run_scenario

REPO = Path(__file__).resolve().parents[2]

GOOD = """
name = "s1"
description = "a test"
kind = "calibration"
system = "sys.ssd"
stop_time = 2.5
step_size = 0.002
output_interval = 0.01
algorithm = "jacobi"
record = ["vehicle.yaw_rate"]

[parameters]
"driver.maneuver" = "sine"
vehicle.mu = 0.5

[parameters.driver]
sine_frequency = 1.5

[seeds]
"vehicle.sensor_seed" = 7

[metrics]
truth = "vehicle.feedback_torque_true"
settle_time = 0.5
frequency = 1.5
[metrics.estimates]
dr = "estimator.torque_dr"
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_good_scenario_is_typed(tmp_path):
    s = load_scenario(write(tmp_path, GOOD))
    assert s.name == "s1" and s.kind == "calibration" and s.algorithm == "jacobi"
    assert s.system == (tmp_path / "sys.ssd").resolve()  # relative to the scenario file
    assert (s.stop_time, s.step_size, s.output_interval) == (2.5, 0.002, 0.01)
    assert isinstance(s.stop_time, float)
    assert s.record == ("vehicle.yaw_rate",)
    assert s.parameters == {"driver.maneuver": "sine", "vehicle.mu": 0.5, "driver.sine_frequency": 1.5}
    assert s.seeds == {"vehicle.sensor_seed": 7}
    assert s.overrides == {**s.parameters, **s.seeds}
    assert s.metrics == MetricsSpec("vehicle.feedback_torque_true", {"dr": "estimator.torque_dr"}, 0.5, 1.5)


def test_file_parameters_are_relative_to_the_scenario_file(tmp_path):
    """A *_path / *_file string parameter names a file next to the scenario, whatever the working
    directory; an absolute one, an empty one and other strings stay as written."""
    text = GOOD.replace('vehicle.mu = 0.5', 'vehicle.mu = 0.5\n"driver.csv_path" = "traces/a.csv"\n'
                        '"vehicle.tire_file" = "/abs/t.tir"\n"rack.other_file" = ""')
    sub = tmp_path / "sub"
    sub.mkdir()
    s = load_scenario(write(sub, text))
    assert s.parameters["driver.csv_path"] == str((sub / "traces" / "a.csv").resolve())
    assert s.parameters["vehicle.tire_file"] == "/abs/t.tir"
    assert s.parameters["rack.other_file"] == "" and s.parameters["driver.maneuver"] == "sine"


def test_defaults(tmp_path):
    s = load_scenario(write(tmp_path, 'name = "a"\nsystem = "x.ssp"\nstop_time = 1\n'))
    assert (s.step_size, s.output_interval, s.algorithm, s.kind, s.record, s.metrics) == \
        (1e-3, None, "gauss-seidel", "example", None, None)


@pytest.mark.parametrize("edit, message", [
    (("stop_time = 2.5", "stop_tme = 2.5"), "unknown key 'stop_tme'; allowed keys: name, description"),
    (("stop_time = 2.5", 'stop_time = "ten"'), "key 'stop_time' must be a number of seconds > 0, got str 'ten'"),
    (("stop_time = 2.5", "stop_time = -1"), "key 'stop_time' must be a number of seconds > 0, got int -1"),
    (("step_size = 0.002", "step_size = true"), "key 'step_size' must be a number of seconds > 0, got bool True"),
    (('algorithm = "jacobi"', 'algorithm = "euler"'), "key 'algorithm' must be one of gauss-seidel, jacobi"),
    (('kind = "calibration"', 'kind = "tuning"'), "key 'kind' must be one of evaluation, calibration, example"),
    (('record = ["vehicle.yaw_rate"]', 'record = "vehicle.yaw_rate"'), "key 'record' must be a list of"),
    (('"vehicle.sensor_seed" = 7', '"vehicle.sensor_seed" = -7'), "key 'seeds.vehicle.sensor_seed' must be an integer"),
    (('"vehicle.sensor_seed" = 7', '"vehicle.sensor_seed" = 7.5'), "key 'seeds.vehicle.sensor_seed' must be an"),
    (("vehicle.mu = 0.5", "vehicle.mu = [0.5]"), "key 'parameters.vehicle.mu' must be a finite number"),
    (("vehicle.mu = 0.5", "vehicle.mu = nan"), "key 'parameters.vehicle.mu' must be a finite number"),
    (('"driver.maneuver" = "sine"', 'maneuver = "sine"'), "key 'parameters.maneuver' must be named component.variable"),
    (("settle_time = 0.5", "settle_after = 0.5"), "unknown key 'metrics.settle_after'; allowed keys: truth"),
    (("settle_time = 0.5", "settle_time = 3.0"), "key 'metrics.settle_time' must be below stop_time = 2.5 s"),
    (('truth = "vehicle.feedback_torque_true"', ""), "required key 'metrics.truth' is missing"),
    (('name = "s1"', 'name = "s 1"'), "key 'name' must be a name of letters"),
    (('system = "sys.ssd"', 'system = "sys.fmu"'), "key 'system' must be a path to an .ssd or .ssp file"),
    (('system = "sys.ssd"', ""), "required key 'system' is missing"),
])  # fmt: skip
def test_bad_scenarios_are_refused_with_file_and_key(tmp_path, edit, message):
    old, new = edit
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: "), info.value
    assert message in str(info.value), info.value


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match=r"s\.toml: not valid TOML"):
        load_scenario(write(tmp_path, "name = \n"))
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "absent.toml")


def test_same_key_in_parameters_and_seeds(tmp_path):
    text = GOOD.replace('"vehicle.sensor_seed" = 7', '"vehicle.mu" = 7')
    with pytest.raises(ScenarioError, match=r"vehicle\.mu set both in \[parameters\] and \[seeds\]"):
        load_scenario(write(tmp_path, text))


def test_repository_scenarios_parse():
    files = sorted((REPO / "scenarios").glob("*.toml"))
    assert files
    for f in files:
        s = load_scenario(f)
        assert s.system.is_file(), f


def test_unknown_variable_in_a_scenario_is_caught_before_instantiation(plant_ssd, tmp_path, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("an FMU was instantiated")

    monkeypatch.setattr(instances.Instance, "__init__", refuse)
    text = f'name = "x"\nsystem = "{plant_ssd}"\nstop_time = 0.1\n[parameters]\n"vehicle.muu" = 0.3\n' \
           '"tyre.mu" = 1\n'
    s = load_scenario(write(tmp_path, text))
    with pytest.raises(SystemDefinitionError) as info:
        run_scenario(s, tmp_path / "out")
    assert "parameter override 'tyre.mu': unknown component 'tyre'" in str(info.value)
    text = text.replace('"tyre.mu" = 1\n', "")
    with pytest.raises(SystemDefinitionError, match=r"parameter vehicle\.muu: component 'vehicle' \(VehiclePlant\) "
                                                    r"has no variable 'muu'"):
        run_scenario(load_scenario(write(tmp_path, text)), tmp_path / "out")
    assert not (tmp_path / "out" / "result.parquet").exists()

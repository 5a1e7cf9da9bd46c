"""The three plant FMUs against the contract of docs/fmu-reference.md."""

from __future__ import annotations

import math

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from fmu_host import Host

# name -> (causality, unit) of the published interface (docs/fmu-reference.md): a public API
INTERFACE = {
    "VehiclePlant": {
        "steer_angle": ("input", "rad"), "accel_cmd": ("input", "m/s2"),
        "rack_force": ("output", "N"), "feedback_torque_true": ("output", "N.m"),
        "vehicle_speed": ("output", "m/s"), "yaw_rate": ("output", "rad/s"),
        "lateral_accel": ("output", "m/s2"), "x": ("output", "m"), "y": ("output", "m"),
        "yaw": ("output", "rad"),
    },
    "SbwRackActuator": {
        "handwheel_angle": ("input", "rad"), "rack_force": ("input", "N"),
        "steer_angle": ("output", "rad"), "rack_position": ("output", "m"),
        "motor_current": ("output", "A"),
    },
    "Driver": {
        "x": ("input", "m"), "y": ("input", "m"), "yaw": ("input", "rad"),
        "vehicle_speed": ("input", "m/s"), "handwheel_angle": ("output", "rad"),
        "accel_cmd": ("output", "m/s2"),
    },
}  # fmt: skip
REQUIRED_PARAMETERS = {
    "VehiclePlant": ("mu", "road_class", "road_seed", "speed_init", "sensor_seed", "speed_noise",
                     "yaw_rate_noise", "lateral_accel_noise", "mass", "steering_ratio"),
    "SbwRackActuator": ("rack_mass", "motor_torque_constant", "motor_to_rack_ratio",
                        "coulomb_friction", "position_kp", "current_noise", "noise_seed"),
    "Driver": ("maneuver", "target_speed", "sine_frequency", "sine_amplitude", "csv_path"),
}
# inputs that make each FMU do something while stepping alone
EXCITATION = {
    "VehiclePlant": {"steer_angle": 0.02, "accel_cmd": 0.3},
    "SbwRackActuator": {"handwheel_angle": 0.5, "rack_force": 1500.0},
    "Driver": {"x": 10.0, "y": -0.5, "yaw": 0.01, "vehicle_speed": 18.0},
}
PLANT_PARAMETERS = {"VehiclePlant": {"road_class": 3}, "SbwRackActuator": {}, "Driver": {}}
NAMES = tuple(INTERFACE)


@pytest.fixture(scope="session")
def unzipped(plant_fmus) -> dict[str, str]:
    return {name: fmpy.extract(str(path)) for name, path in plant_fmus.items()}


def outputs_of(md) -> list[str]:
    return [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]


@pytest.mark.parametrize("name", NAMES)
def test_validates_with_units_and_interface(plant_fmus, name) -> None:
    path = plant_fmus[name]
    assert validate_fmu(str(path)) == []
    md = fmpy.read_model_description(str(path))
    assert md.coSimulation.modelIdentifier == name
    assert md.coSimulation.canGetAndSetFMUstate
    variables = {v.name: v for v in md.modelVariables}
    for var, (causality, unit) in INTERFACE[name].items():
        assert variables[var].causality == causality, var
        assert variables[var].unit == unit, var
    for var in REQUIRED_PARAMETERS[name]:
        assert variables[var].causality == "parameter", var
    assert all(v.unit for v in md.modelVariables if v.type == "Real")
    assert {u.name for u in md.unitDefinitions} >= {v.unit for v in md.modelVariables if v.unit}


@pytest.mark.parametrize("name", NAMES)
def test_runs_alone_under_fmpy_simulate(plant_fmus, name) -> None:
    md = fmpy.read_model_description(str(plant_fmus[name]))
    result = fmpy.simulate_fmu(str(plant_fmus[name]), output=outputs_of(md))
    assert result["time"][-1] == pytest.approx(float(md.defaultExperiment.stopTime))
    for out in outputs_of(md):
        assert np.all(np.isfinite(result[out])), out


@pytest.mark.parametrize("name", NAMES)
def test_hundred_instantiate_free_cycles(plant_fmus, unzipped, name) -> None:
    first = None
    for _ in range(100):
        host = Host(plant_fmus[name], unzipped[name])
        host.init(**PLANT_PARAMETERS[name])
        host.set(**EXCITATION[name])
        row = host.step(3, outputs_of(host.md))[-1]
        host.free()
        first = first or row
        assert row == first  # every cycle starts afresh and is reproducible


@pytest.mark.parametrize("name", NAMES)
def test_two_instances_live_at_once(plant_fmus, unzipped, name) -> None:
    a, b = Host(plant_fmus[name], unzipped[name], "a"), Host(plant_fmus[name], unzipped[name], "b")
    try:
        a.init(**PLANT_PARAMETERS[name])
        b.init(**PLANT_PARAMETERS[name])
        a.set(**EXCITATION[name])
        b.set(**{k: 0.5 * v for k, v in EXCITATION[name].items()})
        outs = outputs_of(a.md)
        ra, rb = a.step(50, outs), b.step(50, outs)
        assert ra != rb
        c = Host(plant_fmus[name], unzipped[name], "c")
        c.init(**PLANT_PARAMETERS[name])
        c.set(**EXCITATION[name])
        assert c.step(50, outs) == ra  # b did not disturb a
        c.free()
    finally:
        a.free()
        b.free()


@pytest.mark.parametrize("name", NAMES)
def test_restored_state_reproduces_the_run_bit_for_bit(plant_fmus, unzipped, name) -> None:
    host = Host(plant_fmus[name], unzipped[name])
    try:
        host.init(**PLANT_PARAMETERS[name])
        host.set(**EXCITATION[name])
        outs = outputs_of(host.md)
        host.step(200, outs)
        state = host.fmu.getFMUstate()
        n0 = host.n
        first = host.step(300, outs)
        host.fmu.setFMUstate(state)
        host.n = n0
        second = host.step(300, outs)
        assert second == first  # includes noise generators, filters, integrators
        host.fmu.setFMUstate(state)  # a state can be restored twice
        host.n = n0
        assert host.step(300, outs) == first
        host.fmu.freeFMUstate(state)
    finally:
        host.free()


BAD_PARAMETERS = [
    ("VehiclePlant", "mass", -1.0, "[1.0, 100000.0]"),
    ("VehiclePlant", "steering_ratio", 0.0, "[1.0, 100.0]"),
    ("VehiclePlant", "mu", 0.0, "mu"),
    ("VehiclePlant", "mu", -0.3, "mu"),
    ("VehiclePlant", "yaw_inertia", math.nan, "finite"),
    ("SbwRackActuator", "steering_ratio", 0.0, "[1.0, 100.0]"),
    ("SbwRackActuator", "rack_mass", -1.0, "(0.0, 1000.0]"),
    ("SbwRackActuator", "motor_torque_constant", math.nan, "finite"),
    ("Driver", "driver_steering_ratio", 0.0, "[1.0, 100.0]"),
    ("Driver", "preview_time", math.nan, "finite"),
    ("Driver", "maneuver", "slalom", "one of 'dlc'"),
]


@pytest.mark.parametrize(("name", "parameter", "value", "allowed"), BAD_PARAMETERS)
def test_bad_parameter_fails_initialisation_with_a_message(
    plant_fmus, unzipped, name, parameter, value, allowed
) -> None:
    host = Host(plant_fmus[name], unzipped[name])
    try:
        host.fmu.setupExperiment(startTime=0.0)
        host.set(**{parameter: value})
        host.fmu.enterInitializationMode()
        with pytest.raises(FMICallException) as info:
            host.fmu.exitInitializationMode()
        assert info.value.status == 3  # fmi2Error (the shim maps pythonfmu's fmi2Fatal of a live instance)
        text = host.log_text()
        assert f"'{parameter}'" in text
        assert allowed in text
        assert "allowed" in text
    finally:
        host.fmu.freeInstance()


def test_missing_csv_file_is_a_readable_error(plant_fmus, unzipped, tmp_path) -> None:
    host = Host(plant_fmus["Driver"], unzipped["Driver"])
    try:
        host.fmu.setupExperiment(startTime=0.0)
        host.set(maneuver="csv", csv_path=str(tmp_path / "nope.csv"))
        host.fmu.enterInitializationMode()
        with pytest.raises(FMICallException):
            host.fmu.exitInitializationMode()
        assert "nope.csv" in host.log_text()
    finally:
        host.fmu.freeInstance()

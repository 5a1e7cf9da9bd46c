"""SbwTorqueEstimator.fmu, the product, against the contract of docs/fmu-reference.md:
its interface table and every "Behaviour every FMU owes its host", and co-simulated with the
plant FMUs, its outputs equal the package's FusionEstimator on the same recorded inputs.

Where a check is the plants' (tests/test_plant_fmus.py), its test body is called with the
estimator's name rather than written again.
"""

from __future__ import annotations

import ast
import copy
import json
import math
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
import test_plant_fmus as plant
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from fmu_host import Host

from sbw_common.params import parameter_fields
from sbw_estimator.estimator import FusionEstimator
from sbw_estimator.params import EstimatorParameters
from sim_harness.cosim.master import Component, Connection, simulate
from sim_harness.studies.bench import PLANT_CONNECTIONS, plant_components

NAME = "SbwTorqueEstimator"
REPO_ROOT = Path(__file__).resolve().parents[1]
H = 1e-3

# name -> (causality, type, unit): the estimator's table in docs/fmu-reference.md, a public API
INTERFACE = {
    "steer_angle": ("input", "Real", "rad"),
    "vehicle_speed": ("input", "Real", "m/s"),
    "yaw_rate": ("input", "Real", "rad/s"),
    "lateral_accel": ("input", "Real", "m/s2"),
    "motor_current": ("input", "Real", "A"),
    "rack_position": ("input", "Real", "m"),
    "torque_dr": ("output", "Real", "N.m"),
    "torque_do": ("output", "Real", "N.m"),
    "torque_fusion": ("output", "Real", "N.m"),
    "torque_fusion_paper": ("output", "Real", "N.m"),
    "front_grip_utilization": ("output", "Real", "1"),
    "saturation_active": ("output", "Boolean", None),  # "-": FMI 2.0 Booleans have no unit
    "input_fault": ("output", "Boolean", None),
}
INPUTS = tuple(name for name, (causality, _, _) in INTERFACE.items() if causality == "input")
REALS = ("torque_dr", "torque_do", "torque_fusion", "torque_fusion_paper", "front_grip_utilization", "trail_ratio",
         "torque_model", "keq", "delta_e")  # the last four: diagnostics
BOOLEANS = ("saturation_active", "input_fault", "model_active")  # model_active: a diagnostic
#: constant, mutually plausible measurements: 20 m/s in a gentle left curve (a_y = u r)
EXCITATION = {"steer_angle": 0.02, "vehicle_speed": 20.0, "yaw_rate": 0.1, "lateral_accel": 2.0,
              "motor_current": 5.0, "rack_position": 0.0027}


@pytest.fixture(scope="module")
def unzipdirs(plant_fmus) -> dict[str, str]:
    """{NAME: extracted folder}, in the form test_plant_fmus' test bodies take."""
    return {NAME: fmpy.extract(str(plant_fmus[NAME]))}


@pytest.fixture
def as_plant(monkeypatch) -> None:
    """Give the estimator an entry in test_plant_fmus' tables, so that its test bodies run on it."""
    monkeypatch.setitem(plant.EXCITATION, NAME, EXCITATION)
    monkeypatch.setitem(plant.PLANT_PARAMETERS, NAME, {})


# --- the interface ------------------------------------------------------------------------

def test_interface_is_the_table_of_fmu_interfaces(plant_fmus) -> None:
    path = plant_fmus[NAME]
    assert validate_fmu(str(path)) == []
    md = fmpy.read_model_description(str(path))
    assert md.coSimulation.modelIdentifier == NAME
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    variables = {v.name: v for v in md.modelVariables}
    for name, (causality, kind, unit) in INTERFACE.items():
        v = variables[name]
        assert (v.causality, v.type, v.unit) == (causality, kind, unit), name
        assert v.variability == ("continuous" if kind == "Real" else "discrete"), name
    assert sorted(v.name for v in md.modelVariables if v.causality == "input") == sorted(INPUTS)
    assert all(v.unit for v in md.modelVariables if v.type == "Real")
    assert {u.name for u in md.unitDefinitions} >= {v.unit for v in md.modelVariables if v.unit}


#: the FMU's own parameters, the tables' array form (tests/test_table_arrays.py): Integer, then Real
TABLE_POINTS = ("keq_table_points", "grip_table_points")
TABLE_ARRAYS = tuple(f"{base}_{i}" for base in ("keq_table_lateral_accel", "keq_table_keq", "grip_table_utilization",
                                                "grip_table_trail_ratio") for i in range(1, 33))


def test_parameters_are_the_packages_fields(plant_fmus) -> None:
    """One FMU parameter per EstimatorParameters field: same name, type and unit; then the
    tables' array form; then the fields added since (ADDED_PARAMETERS), so that every value
    reference before them stays."""
    from fmu_src.models.sbw_torque_estimator import ADDED_PARAMETERS

    md = fmpy.read_model_description(str(plant_fmus[NAME]))
    parameters = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    kinds = {float: "Real", int: "Integer", bool: "Boolean", str: "String"}
    fields = parameter_fields(EstimatorParameters)
    first = [f.name for f in fields if f.name not in ADDED_PARAMETERS]
    assert list(parameters) == first + list(TABLE_POINTS + TABLE_ARRAYS) + list(ADDED_PARAMETERS)
    assert all(parameters[n].type == "Integer" and parameters[n].start == "0" for n in TABLE_POINTS)
    assert all(parameters[n].type == "Real" and parameters[n].start == "0.0" for n in TABLE_ARRAYS)
    for f in fields:
        v = parameters[f.name]
        assert v.type == kinds[type(f.default)], f.name
        if v.type == "Real":
            assert v.unit == f.metadata["unit"], f.name
        else:
            assert v.start.lower() == str(f.default).lower(), f.name


def test_declared_parameter_starts_are_the_defaults_exactly(plant_fmus) -> None:
    md = fmpy.read_model_description(str(plant_fmus[NAME]))
    declared = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter" and v.type == "Real"}
    defaults = {f.name: f.default for f in parameter_fields(EstimatorParameters) if isinstance(f.default, float)}
    assert declared == {**defaults, **dict.fromkeys(TABLE_ARRAYS, 0.0)}


# --- behaviour every FMU owes its host ------------------------------------------------------

def test_runs_alone_under_fmpy_simulate(plant_fmus) -> None:
    """The default experiment, inputs at their start values (at rest: the DO alone)."""
    plant.test_runs_alone_under_fmpy_simulate(plant_fmus, NAME)


def test_runs_under_fmpy_simulate_with_inputs(plant_fmus) -> None:
    """The default experiment with the inputs driven: the model-based parts run, no NaN."""
    md = fmpy.read_model_description(str(plant_fmus[NAME]))
    stop = float(md.defaultExperiment.stopTime)
    signals = np.array([(0.0, *EXCITATION.values()), (stop, *EXCITATION.values())],
                       dtype=[("time", np.float64)] + [(n, np.float64) for n in EXCITATION])
    result = fmpy.simulate_fmu(str(plant_fmus[NAME]), input=signals, output=list(REALS + BOOLEANS))
    assert result["time"][-1] == pytest.approx(stop)
    for name in REALS:
        assert np.all(np.isfinite(result[name])), name
    assert result["model_active"][-1] and not result["input_fault"].any()
    assert abs(result["torque_fusion"][-1]) > 0.1


def test_hundred_instantiate_free_cycles(plant_fmus, unzipdirs, as_plant) -> None:
    plant.test_hundred_instantiate_free_cycles(plant_fmus, unzipdirs, NAME)


def rows(host: Host, count: int, inputs=lambda n: EXCITATION) -> list[list]:
    """``count`` steps of ``host`` with ``inputs(n)`` set before step n; outputs after each."""
    booleans = [host.vars[name].valueReference for name in BOOLEANS]
    out = []
    for _ in range(count):
        host.set(**inputs(host.n))
        out.append(host.step(1, REALS)[0] + list(host.fmu.getBoolean(booleans)))
    return out


def test_two_live_instances_are_independent(plant_fmus, unzipdirs) -> None:
    """Two instances stepped alternately, on different inputs, each equal to a run alone."""
    def half(n):
        return {k: 0.5 * v for k, v in EXCITATION.items()}

    alone = {}
    for key, inputs in (("a", lambda n: EXCITATION), ("b", half)):
        host = Host(plant_fmus[NAME], unzipdirs[NAME], key)
        host.init()
        alone[key] = rows(host, 100, inputs)
        host.free()
    assert alone["a"] != alone["b"]
    a, b = Host(plant_fmus[NAME], unzipdirs[NAME], "a"), Host(plant_fmus[NAME], unzipdirs[NAME], "b")
    try:
        a.init()
        b.init()
        together = {"a": [], "b": []}
        for _ in range(100):
            together["a"] += rows(a, 1)
            together["b"] += rows(b, 1, half)
        assert together == alone
    finally:
        a.free()
        b.free()


def test_reset_starts_afresh(plant_fmus, unzipdirs) -> None:
    host = Host(plant_fmus[NAME], unzipdirs[NAME])
    try:
        runs = []
        for _ in range(3):
            host.init()
            runs.append(rows(host, 500, saturating_then_sine))
            host.fmu.reset()
        assert runs[1] == runs[0] and runs[2] == runs[0]
    finally:
        host.free(terminate=False)  # (reset: instantiated)


def test_unknown_value_reference_is_an_error(plant_fmus, unzipdirs) -> None:
    host = Host(plant_fmus[NAME], unzipdirs[NAME])
    try:
        bad = max(v.valueReference for v in host.md.modelVariables) + 1
        for call in (lambda: host.fmu.getReal([bad]), lambda: host.fmu.setReal([bad], [1.0]),
                     lambda: host.fmu.getBoolean([bad]), lambda: host.fmu.getString([bad])):
            host.init()
            with pytest.raises(FMICallException) as info:
                call()
            assert info.value.status == 3
            host.fmu.reset()  # FMI 2.0: after fmi2Error only reset, restore or free
        assert f"unknown value reference {bad}" in host.log_text()
        host.init()
        assert len(rows(host, 10)) == 10
    finally:
        host.free()


def saturating_then_sine(n: int) -> dict[str, float]:
    """Inputs of step n: for 0.7 s the steering winds on while a_y stays (the saturation logic
    goes to channel 2 after its 0.3 s dwell and holds delta_emax), then everything swings at
    1.5 Hz (channel 1 again)."""
    t = n * H
    if n < 700:
        return {"steer_angle": 0.02 + 0.05 * t, "vehicle_speed": 20.0, "yaw_rate": 0.1, "lateral_accel": 2.0,
                "motor_current": 5.0 + 2.0 * t, "rack_position": 0.002 + 0.005 * t}
    s = math.sin(3.0 * math.pi * t)
    return {"steer_angle": 0.03 * s, "vehicle_speed": 20.0 + t, "yaw_rate": 0.15 * s,
            "lateral_accel": 3.0 * math.sin(3.0 * math.pi * t - 0.3), "motor_current": 10.0 * s,
            "rack_position": 0.004 * s}


def offline(estimator: FusionEstimator, start: int, count: int) -> list[list]:
    """What :func:`rows` records, from the package's estimator."""
    out = []
    for n in range(start, start + count):
        o = estimator.step(H, *saturating_then_sine(n).values())
        out.append([getattr(o, name) for name in REALS] + [getattr(o, name) for name in BOOLEANS])
    return out


def test_restored_state_reproduces_the_run_bit_for_bit(plant_fmus, unzipdirs) -> None:
    """Saved in channel 2 of the saturation logic with a non-zero Kalman covariance P: after
    restoring (twice, and once deserialised into another instance) the next 500 steps are the
    same to the bit, and equal the package's estimator continued from the same samples. A
    state without P, or without the logic's mode, would not be: both are checked to matter."""
    host = Host(plant_fmus[NAME], unzipdirs[NAME])
    other = Host(plant_fmus[NAME], unzipdirs[NAME], "other")
    try:
        host.init()
        reference = FusionEstimator()
        before = rows(host, 500, saturating_then_sine)
        assert before == offline(reference, 0, 500)
        assert reference.dr.logic.saturated and host.fmu.getBoolean([host.vars["saturation_active"].valueReference])[0]
        assert np.all(reference.fusion.covariance != 0.0)
        saved = copy.deepcopy(reference)
        state = host.fmu.getFMUstate()
        n0 = host.n
        first = rows(host, 500, saturating_then_sine)
        assert first == offline(copy.deepcopy(saved), n0, 500)
        assert any(r[len(REALS)] for r in first) and not all(r[len(REALS)] for r in first)  # the mode changes
        for _ in range(2):
            host.fmu.setFMUstate(state)
            host.n = n0
            assert rows(host, 500, saturating_then_sine) == first
        serialized = host.fmu.serializeFMUstate(state)
        host.fmu.freeFMUstate(state)
        other.init()
        rows(other, 50)  # a history of its own, which the state replaces
        state = other.fmu.deSerializeFMUstate(serialized)
        other.fmu.setFMUstate(state)
        other.n = n0
        assert rows(other, 500, saturating_then_sine) == first
        other.fmu.freeFMUstate(state)

        # the comparison sees a lost covariance, a lost logic mode and a lost fusion state
        without_trail = copy.deepcopy(saved)  # the complementary filter's state q, and the model's gain
        without_trail.force.q, without_trail.force.gain = 0.0, 1.5 * without_trail.force.gain
        without_p = copy.deepcopy(saved)
        without_p.fusion.set_state(without_p.fusion.x, np.zeros((2, 2)))
        without_mode = copy.deepcopy(saved)
        logic = without_mode.dr.logic
        logic.saturated, logic.delta_emax, logic.dwell, logic.candidate = False, 0.0, 0.0, 0.0
        # (the fusion's measurement takes the measured delta, so the logic's mode shows in the DR)
        for changed, output in ((without_p, "torque_fusion_paper"), (without_mode, "torque_dr"),
                                (without_trail, "torque_fusion")):
            column = REALS.index(output)
            continued = offline(changed, n0, 500)
            assert max(abs(x[column] - y[column]) for x, y in zip(continued, first, strict=True)) > 1e-3, output
    finally:
        host.free()
        other.free()


BAD_PARAMETERS = [
    ("mass", -1.0, "[1.0, 100000.0] kg"),  # the FMU's own lower bound (fmu_src.runtime.variables)
    ("rack_equivalent_mass", 0.0, "(0.0, 100000.0] kg"),
    ("steering_ratio", 0.0, "[1.0, 100.0]"),
    ("observer_bandwidth", math.nan, "a finite number in [0.1, 10000.0] rad/s"),
    ("yaw_inertia", math.nan, "a finite number in [0.01, 1000000.0] kg.m2"),
    ("measurement_noise", 0.0, "(0.0, 1000000.0]"),
    ("min_speed", 0.0, "[0.1, 50.0] m/s"),
    ("keq_table", "0:60000; 10:60000", "'ay:k, ay:k, ...' with ay >= 0 m/s2 strictly increasing"),
    ("keq_table", "10:60000, 0:50000", "strictly increasing"),
    ("keq_table", "0:-60000", "k > 0 N/rad"),
    ("keq_table", "0:60000, 10:nan", "k > 0 N/rad"),
    ("keq_table", "", "at least one pair"),
]


@pytest.mark.parametrize(("parameter", "value", "allowed"), BAD_PARAMETERS)
def test_bad_parameter_fails_initialisation_with_a_message(plant_fmus, unzipdirs, parameter, value,
                                                           allowed) -> None:
    """fmi2Error from fmi2ExitInitializationMode, and a log naming the parameter and its range."""
    plant.test_bad_parameter_fails_initialisation_with_a_message(plant_fmus, unzipdirs, NAME, parameter, value,
                                                                 allowed)


# --- the estimator without the plant ------------------------------------------------------

def test_archive_bundles_the_estimator_and_no_plant(plant_fmus) -> None:
    with zipfile.ZipFile(plant_fmus[NAME]) as fmu:
        names = fmu.namelist()
        sources = {n: fmu.read(n).decode() for n in names if n.startswith("resources/") and n.endswith(".py")}
    assert not [n for n in names if "vehicle_models" in n]
    for package in ("sbw_estimator", "sbw_common"):
        assert f"resources/{package}/__init__.py" in names
    assert "resources/sbw_estimator/data/calibration.toml" in names
    assert "resources/sbw_estimator/data/vehicle.toml" in names
    for name, text in sources.items():
        for node in ast.walk(ast.parse(text, filename=name)):
            imported = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not [m for m in imported if m.split(".")[0] == "vehicle_models"], name


IN_A_FRESH_PROCESS = '''
import json, sys
sys.modules["vehicle_models"] = None  # importing it now raises ImportError
import fmpy
import numpy as np
from sim_harness.cosim.process import exit_now

fmu, inputs = sys.argv[1], json.loads(sys.argv[2])
signals = np.array([(0.0, *inputs.values()), (0.5, *inputs.values())],
                   dtype=[("time", float)] + [(n, float) for n in inputs])
result = fmpy.simulate_fmu(fmu, stop_time=0.5, input=signals, output=["torque_fusion", "model_active"])
import sbw_common, sbw_estimator
print(json.dumps({"sbw_estimator": sbw_estimator.__file__, "sbw_common": sbw_common.__file__,
                  "torque_fusion": float(result["torque_fusion"][-1]),
                  "model_active": bool(result["model_active"][-1]),
                  "plant": sorted(m for m in sys.modules if m.startswith("vehicle_models") and sys.modules[m])}))
exit_now(0)
'''


def test_runs_on_its_bundled_packages_without_the_plant(plant_fmus, tmp_path) -> None:
    """In a fresh process where importing vehicle_models fails, the FMU runs, on the packages
    from its own resources (not the repository's)."""
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(IN_A_FRESH_PROCESS), str(plant_fmus[NAME]),
                           json.dumps(EXCITATION)], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    for package in ("sbw_estimator", "sbw_common"):
        module = Path(report[package])
        assert module.parent.parent.name == "resources" and not module.is_relative_to(REPO_ROOT), report
    assert report["plant"] == []
    assert report["model_active"] and math.isfinite(report["torque_fusion"])


# --- co-simulated with the plant ----------------------------------------------------------

#: estimator input <- (plant component, output), as in docs/fmu-reference.md
ESTIMATOR_SOURCES = {"steer_angle": ("rack", "steer_angle"), "vehicle_speed": ("vehicle", "vehicle_speed"),
                     "yaw_rate": ("vehicle", "yaw_rate"), "lateral_accel": ("vehicle", "lateral_accel"),
                     "motor_current": ("rack", "motor_current"), "rack_position": ("rack", "rack_position")}


@pytest.fixture(scope="module")
def bench_run(plant_fmus):
    """A double lane change at 20 m/s, 5 s of 1 ms: Driver, SbwRackActuator, VehiclePlant and,
    last in the Gauss-Seidel order, the estimator; its inputs are recorded too."""
    folder = plant_fmus[NAME].parent
    components = plant_components(folder, driver={"maneuver": "dlc"}) + [Component("est", plant_fmus[NAME])]
    connections = list(PLANT_CONNECTIONS) + [Connection(source, output, "est", name)
                                             for name, (source, output) in ESTIMATOR_SOURCES.items()]
    record = [f"est.{name}" for name in INPUTS + REALS + BOOLEANS] + [f"{s}.{o}" for s, o in ESTIMATOR_SOURCES.values()]
    result = simulate(components, connections, 5.0, H, record)
    assert result.complete, result.error
    return result.columns


def replay(columns, shift: int = 0) -> dict[str, np.ndarray]:
    """The package's FusionEstimator on the recorded inputs: row k's outputs from row k - shift's
    inputs (row 0: the outputs after initialisation, no step)."""
    estimator = FusionEstimator()
    out = {name: [getattr(estimator.out, name)] for name in REALS + BOOLEANS}
    for k in range(1, len(columns["time"])):
        o = estimator.step(H, *(float(columns[f"est.{name}"][max(k - shift, 0)]) for name in INPUTS))
        for name in out:
            out[name].append(getattr(o, name))
    return {name: np.array(values, dtype=float) for name, values in out.items()}


def test_cosimulated_outputs_are_the_packages_on_the_recorded_inputs(bench_run) -> None:
    """After doStep(t, h) the outputs are the estimate from the inputs set before that step; with
    the estimator last those are the plant's outputs after its own step, so each recorded row
    pairs the inputs with the outputs computed from them."""
    c = bench_run
    for name, (source, output) in ESTIMATOR_SOURCES.items():
        assert np.array_equal(c[f"est.{name}"], c[f"{source}.{output}"]), name
    offline_out = replay(c)
    for name in REALS + BOOLEANS:
        assert np.max(np.abs(c[f"est.{name}"] - offline_out[name])) <= 1e-12, name
    # a run that exercises the estimator: moving, saturating at times, never a fault
    assert c["est.model_active"][1:].all() and not c["est.input_fault"].any()
    assert 0 < c["est.saturation_active"].mean() < 1
    assert np.ptp(c["est.torque_fusion"]) > 5.0
    # and the comparison sees a one-step misalignment of inputs and outputs
    shifted = replay(c, shift=1)
    assert np.max(np.abs(c["est.torque_fusion"] - shifted["torque_fusion"])) > 1e-6

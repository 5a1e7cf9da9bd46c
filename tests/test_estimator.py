"""The whole estimator (sbw_estimator.estimator.FusionEstimator) and its parameters.

Input signals are made here, exactly consistent with each other: the periodic response of docs/method.md's linear
bicycle model (C_f = C_r = k, the k of the estimator's table) to a sine steer, in closed form
(x(t) = Im((jω I - A)⁻¹ B δ̂ e^(jωt))), a_y = v̇ + u r, the rack at X = l_arm δ and the motor current from
the rack's inverse dynamics with the estimator's own M, G K and friction model, loaded by the true
feedback torque (t / i_s) k α_f converted to rack force by virtual work.

Checks: low speed (no division by zero, DR off, fusion = DO, restart from x = 0, P = 0); faulty inputs
(rejected samples change no state and hold the outputs, recovery within 0.2 s); a seeded fuzz; the
default parameters against the default plant's data file; bad parameters.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from sbw_common.params import ParameterError
from sbw_estimator.do import DisturbanceObserver
from sbw_estimator.estimator import FusionEstimator
from sbw_estimator.fusion import KalmanFusion
from sbw_estimator.params import EstimatorParameters
from vehicle_models.rack import RackParameters, equivalent_mass
from vehicle_models.steering import SteeringLinkage

ROOT = Path(__file__).resolve().parents[1]
DT = 1e-3
K = 60000.0
BASE = dict(keq_table=f"0:{K!r}", total_trail=0.05, observer_bandwidth=40.0, process_noise_v=0.05,
            process_noise_r=0.005, measurement_noise=0.25, min_speed=2.0)
INPUTS = ("steer_angle", "vehicle_speed", "yaw_rate", "lateral_accel", "motor_current", "rack_position")
TORQUES = ("torque_dr", "torque_do", "torque_fusion", "torque_fusion_paper")


def params(**changes) -> EstimatorParameters:
    return EstimatorParameters(**{**BASE, **changes})


def sine_steer_signals(p: EstimatorParameters, n: int, speed: float = 20.0, amplitude: float = 0.03,
                       freq: float = 0.5) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The six inputs sampled every DT, and the true feedback torque (see the module docstring)."""
    m, iz, a, b = p.mass, p.yaw_inertia, p.cg_to_front_axle, p.cg_to_rear_axle
    u, k = speed, K
    A = np.array([[-2 * k / (m * u), -(a - b) * k / (m * u) - u],
                  [-(a - b) * k / (iz * u), -(a * a + b * b) * k / (iz * u)]])
    B = np.array([k / m, a * k / iz])
    w = 2 * math.pi * freq
    t = np.arange(n) * DT
    phasor = np.linalg.solve(1j * w * np.eye(2) - A, B * amplitude)
    rot = np.exp(1j * w * t)
    v, r = np.imag(np.outer(phasor, rot))
    vdot = np.imag(1j * w * phasor[0] * rot)
    delta = amplitude * np.sin(w * t)
    alpha_f = delta - (v + a * r) / u
    torque = p.total_trail / p.steering_ratio * k * alpha_f
    rack_force = torque * p.steering_ratio / p.steering_arm
    x = p.steering_arm * delta
    xd = p.steering_arm * amplitude * w * np.cos(w * t)
    xdd = -p.steering_arm * amplitude * w * w * np.sin(w * t)
    friction = p.coulomb_friction * np.tanh(xd / p.friction_velocity) + p.viscous_friction * xd
    current = (p.rack_equivalent_mass * xdd + friction + rack_force) / (p.motor_to_rack_ratio * p.motor_torque_constant)
    signals = dict(steer_angle=delta, vehicle_speed=np.full(n, u), yaw_rate=r, lateral_accel=vdot + u * r,
                   motor_current=current, rack_position=x)
    return signals, torque


def sample(signals: dict[str, np.ndarray], i: int) -> list[float]:
    return [float(signals[name][i]) for name in INPUTS]


def record(out) -> dict:
    return dataclasses.asdict(out)  # step returns the same Outputs object every time: copy it


def state(obj, skip=("_gap", "p")):
    """Every attribute of the estimator, recursively (floats, arrays, flags, sub-objects): its whole state.

    ``_gap`` (the flag that marks a gap of rejected samples) and the frozen parameters are left out."""
    if isinstance(obj, np.ndarray):
        return ("array", obj.shape, obj.tolist())
    if isinstance(obj, (list, tuple)):
        return [state(v, skip) for v in obj]
    if isinstance(obj, dict):
        return {k: state(v, skip) for k, v in obj.items()}
    if hasattr(obj, "__dict__") and not isinstance(obj, type):
        return {k: state(v, skip) for k, v in vars(obj).items() if k not in skip}
    return obj


def assert_same_state(a: dict, b: dict, skip_out: tuple[str, ...] = ()) -> None:
    a, b = copy.deepcopy(a), copy.deepcopy(b)
    for name in skip_out:
        a["out"].pop(name), b["out"].pop(name)
    assert a == b


N_REF = 2400
FAULT_AT = 1250  # t = 1.25 s: δ rising towards its peak, T ~ 4 N.m


@pytest.fixture(scope="module")
def reference():
    """A clean run: inputs, true torque, the outputs of every sample and the estimator just before FAULT_AT."""
    p = params()
    signals, truth = sine_steer_signals(p, N_REF)
    e = FusionEstimator(p)
    outs, snapshot = [], None
    for i in range(N_REF):
        if i == FAULT_AT:
            snapshot = copy.deepcopy(e)
        outs.append(record(e.step(DT, *sample(signals, i))))
    return p, signals, truth, outs, snapshot


def test_clean_run_is_finite_and_dr_is_exact_without_the_saturation_logic(reference) -> None:
    """On these signals the DR equations are exact (the lateral equation is the model's), so without the
    saturation logic T_dr is the true torque to rounding, through the transient too."""
    p, signals, truth, outs, _ = reference
    assert all(math.isfinite(o[name]) for o in outs for name in TORQUES)
    assert all(o["model_active"] and not o["input_fault"] for o in outs)
    e = FusionEstimator(params(saturation_logic=False))
    dr = np.array([e.step(DT, *sample(signals, i)).torque_dr for i in range(N_REF)])
    np.testing.assert_allclose(dr, truth, rtol=0.0, atol=1e-9)


# ---------------------------------------------------------------- low speed


@pytest.mark.parametrize("speed", [1.999, 1.0, 0.0, -0.5, -1.0])
def test_below_min_speed(speed: float) -> None:
    p = params()
    e = FusionEstimator(p)
    do = DisturbanceObserver(p)
    rng = np.random.default_rng(11)
    with warnings.catch_warnings(), np.errstate(all="raise"):
        warnings.simplefilter("error")
        for _ in range(200):
            inputs = [rng.uniform(-0.3, 0.3), speed, rng.uniform(-1, 1), rng.uniform(-5, 5), rng.uniform(-50, 50),
                      rng.uniform(-0.05, 0.05)]
            out = e.step(DT, *inputs)
            assert not out.input_fault
            assert out.torque_dr == 0.0
            assert out.torque_fusion == out.torque_fusion_paper == out.torque_do == do.update(inputs[4], inputs[5], DT)
            assert not out.model_active and not out.saturation_active
            assert out.keq == 0.0 and out.delta_e == inputs[0]
            assert not e.fusion.x.any() and not e.fusion.covariance.any()


def test_crossing_min_speed_restarts_the_fusion_from_zero(reference) -> None:
    p, signals, _, _, _ = reference
    e = FusionEstimator(p)
    for i in range(500):
        out = e.step(DT, *sample(signals, i))
    assert out.model_active and np.abs(e.fusion.x).max() > 1e-3 and np.abs(e.fusion.covariance).max() > 0
    # down below min_speed: the Kalman state and covariance are reset at once
    for i in range(500, 530):
        inputs = sample(signals, i)
        inputs[1] = 0.5
        out = e.step(DT, *inputs)
        assert not out.model_active and not e.fusion.x.any() and not e.fusion.covariance.any()
    # back up: the first active sample is a fresh filter's first step (x = 0, P = 0, δ_prev = the present δ)
    inputs = sample(signals, 530)
    inputs[1] = 10.0
    out = e.step(DT, *inputs)
    assert out.model_active
    fresh = KalmanFusion(p)
    expected = fresh.step(inputs[0], 10.0, out.keq, out.delta_e, out.torque_do, DT)
    assert out.torque_fusion_paper == expected
    # the product's fusion starts at its steady state: the model's torque at the first active sample
    assert out.torque_fusion == pytest.approx(out.torque_model, rel=1e-12, abs=1e-12)
    np.testing.assert_array_equal(e.fusion.x, fresh.x)
    np.testing.assert_array_equal(e.fusion.covariance, fresh.covariance)
    # and exactly at min_speed the model is active
    inputs = sample(signals, 531)
    inputs[1] = p.min_speed
    assert e.step(DT, *inputs).model_active


# ---------------------------------------------------------------- faulty inputs

FAULTY = {
    "steer_angle": [1.01, -1.5],  # max_steer_angle = 1 rad
    "vehicle_speed": [100.5, -1.01],  # plausible: [-1, max_speed = 100] m/s
    "yaw_rate": [5.01, -7.0],  # max_yaw_rate = 5 rad/s
    "lateral_accel": [30.5, -45.0],  # max_lateral_accel = 30 m/s2
    "motor_current": [1000.5, -2000.0],  # max_motor_current = 1000 A
    "rack_position": [0.301, -0.5],  # max_rack_position = 0.3 m
}
CASES = [(name, value) for name in INPUTS for value in [math.nan, math.inf, -math.inf, *FAULTY[name]]]


def test_plausible_ranges_are_the_documented_ones() -> None:
    p = params()
    assert (p.max_steer_angle, p.max_speed, p.max_yaw_rate, p.max_lateral_accel, p.max_motor_current,
            p.max_rack_position) == (1.0, 100.0, 5.0, 30.0, 1000.0, 0.3)


def check_recovery(reference, e: FusionEstimator, start: int) -> None:
    """Valid samples from `start` on: from start + 0.2 s on, within 2 % of the signal's peak or 0.05 N.m of the
    clean run; torque_fusion from start + 0.2 s + 1 / (zeta w_n) + 3 dr_consistency_time on: the decay time of
    the body-roll model its accelerometer compensation runs (0.35 s: its roll state missed the gap's samples),
    then three memories of DR's consistency regression, which the restarted smoothing of a_y and r
    perturbs (after a 100-sample gap DR's share swung from 0.87 to 0 and back within 0.5 s, and the
    output was back within tolerance 0.6 s after the gap)."""
    p, signals, _, outs, _ = reference
    tolerance = {name: max(0.02 * max(abs(o[name]) for o in outs), 0.05) for name in TORQUES}
    back = start + round(0.2 / DT)
    roll_decay = 1.0 / (p.roll_damping_ratio * 2.0 * math.pi * p.roll_frequency)
    back_fusion = back + round((roll_decay + 3.0 * p.dr_consistency_time) / DT)
    assert back_fusion + 200 <= len(outs)
    for i in range(start, min(back_fusion + 300, len(outs))):
        out = e.step(DT, *sample(signals, i))
        assert not out.input_fault
        for name in TORQUES:
            if i >= (back_fusion if name == "torque_fusion" else back):
                assert abs(getattr(out, name) - outs[i][name]) <= tolerance[name], (name, i)


@pytest.mark.parametrize(("name", "value"), CASES, ids=[f"{n}={v!r}" for n, v in CASES])
def test_a_faulty_sample_is_rejected(reference, name: str, value: float) -> None:
    p, signals, _, outs, snapshot = reference
    e = copy.deepcopy(snapshot)
    before = state(e)
    inputs = sample(signals, FAULT_AT)
    inputs[INPUTS.index(name)] = value
    out = e.step(DT, *inputs)
    assert out.input_fault
    assert e.fault(*inputs) is not None
    assert_same_state(state(e), before, skip_out=("input_fault",))
    assert {k: v for k, v in record(out).items() if k != "input_fault"} == \
        {k: v for k, v in outs[FAULT_AT - 1].items() if k != "input_fault"}
    check_recovery(reference, e, FAULT_AT + 1)


@pytest.mark.parametrize("gap", [10, 100])
@pytest.mark.parametrize("name", INPUTS)
def test_a_gap_of_faulty_samples_holds_and_recovers(reference, name: str, gap: int) -> None:
    p, signals, _, outs, snapshot = reference
    e = copy.deepcopy(snapshot)
    before = state(e)
    garbage = [math.nan, math.inf, -math.inf, *FAULTY[name]]
    for j in range(gap):
        inputs = sample(signals, FAULT_AT + j)
        inputs[INPUTS.index(name)] = garbage[j % len(garbage)]
        assert e.step(DT, *inputs).input_fault
    assert_same_state(state(e), before, skip_out=("input_fault",))
    check_recovery(reference, e, FAULT_AT + gap)


GARBAGE = [math.nan, math.inf, -math.inf, 1e308, -1e308, 5e3, -5e3, 1e-320, -0.0, 101.0]
RANGES = [(-1.0, 1.0), (-1.0, 100.0), (-5.0, 5.0), (-30.0, 30.0), (-1000.0, 1000.0), (-0.3, 0.3)]


def plausible(value: float, low: float, high: float) -> bool:
    return math.isfinite(value) and low <= value <= high


def test_fuzz_never_gives_nan() -> None:
    p = params()
    e = FusionEstimator(p)
    rng = np.random.default_rng(1234)
    walk = np.array([0.0, 15.0, 0.0, 0.0, 0.0, 0.0])
    scale = np.array([0.003, 0.3, 0.01, 0.1, 3.0, 0.0005])
    faults = 0
    with warnings.catch_warnings(), np.errstate(all="raise"):
        warnings.simplefilter("error")
        for n in range(15000):
            mode = rng.random()
            if mode < 0.6:  # a random walk, clipped to the plausible ranges
                walk = np.clip(walk + rng.normal(0.0, 1.0, 6) * scale, [lo for lo, _ in RANGES],
                               [hi for _, hi in RANGES])
                inputs = [float(v) for v in walk]
            elif mode < 0.8:  # anything plausible, jumping
                inputs = [float(rng.uniform(lo, hi)) for lo, hi in RANGES]
                if rng.random() < 0.3:
                    inputs[1] = float(rng.choice([-1.0, -0.5, 0.0, 1.999, 2.0, 2.001, 100.0]))
            else:  # garbage in one or more inputs
                inputs = [float(v) for v in walk]
                for j in rng.choice(6, size=rng.integers(1, 4), replace=False):
                    inputs[j] = GARBAGE[rng.integers(len(GARBAGE))]
            expected_fault = not all(plausible(v, lo, hi) for v, (lo, hi) in zip(inputs, RANGES, strict=True))
            faults += expected_fault
            out = e.step(DT, *inputs)
            assert out.input_fault == expected_fault, (n, inputs)
            values = [out.torque_dr, out.torque_do, out.torque_fusion, out.keq, out.delta_e]
            assert all(isinstance(v, float) and math.isfinite(v) for v in values), (n, inputs, out)
            assert np.isfinite(e.fusion.x).all() and np.isfinite(e.fusion.covariance).all()
    assert 2000 < faults < 5000


@pytest.mark.parametrize("garbage", [None, "0.1", 1j, [0.1]], ids=repr)
def test_non_numeric_inputs_are_rejected(reference, garbage) -> None:
    p, signals, _, outs, snapshot = reference
    for j in range(6):
        e = copy.deepcopy(snapshot)
        before = state(e)
        inputs = sample(signals, FAULT_AT)
        inputs[j] = garbage
        assert e.step(DT, *inputs).input_fault
        assert_same_state(state(e), before, skip_out=("input_fault",))


def test_a_nan_time_step_does_not_poison_the_outputs(reference) -> None:
    p, signals, _, _, snapshot = reference
    e = copy.deepcopy(snapshot)
    e.step(math.nan, *sample(signals, FAULT_AT))
    for i in range(FAULT_AT + 1, FAULT_AT + 300):
        out = e.step(DT, *sample(signals, i))
    assert all(math.isfinite(getattr(out, name)) for name in TORQUES)


# ---------------------------------------------------------------- parameters


def plant_data() -> dict:
    with open(ROOT / "vehicle_models" / "data" / "vehicle_cr2.toml", "rb") as fh:
        return tomllib.load(fh)


def test_defaults_are_the_default_plants_nominal_values() -> None:
    d = plant_data()
    p = EstimatorParameters()
    pairs = {
        "mass": d["vehicle"]["mass"],
        "yaw_inertia": d["vehicle"]["yaw_inertia"],
        "cg_to_front_axle": d["vehicle"]["cg_to_front_axle"],
        "cg_to_rear_axle": d["vehicle"]["cg_to_rear_axle"],
        "steering_ratio": d["steering"]["steering_ratio"],
        "steering_arm": d["steering"]["steering_arm"],
        "motor_to_rack_ratio": d["rack"]["motor_to_rack_ratio"],
        "motor_torque_constant": d["rack"]["motor_torque_constant"],
        "coulomb_friction": d["rack"]["coulomb_friction"],
        "viscous_friction": d["rack"]["viscous_friction"],
        "static_friction": d["rack"]["static_friction"],
        "stribeck_velocity": d["rack"]["stribeck_velocity"],
        "current_offset": d["current_sensor"]["current_offset"],
    }
    assert {name: getattr(p, name) for name in pairs} == pairs
    rack = d["rack"]
    by_hand = (rack["rack_mass"] + rack["motor_inertia"] * rack["motor_to_rack_ratio"] ** 2
               + 2 * rack["wheel_steer_inertia"] / d["steering"]["steering_arm"] ** 2)
    assert p.rack_equivalent_mass == pytest.approx(by_hand, rel=1e-3)
    assert p.rack_equivalent_mass == pytest.approx(equivalent_mass(RackParameters(), SteeringLinkage()), rel=1e-3)


def test_roll_and_imu_data_are_the_default_plants() -> None:
    """The roll data sheet from the plant's suspension by the closed forms of a one-DOF roll model
    (computed here from the plant's data file, not from the plant's code), and the IMU's place."""
    d = plant_data()
    v = d["vehicle"]
    m_s = v["mass"] - 2.0 * (v["unsprung_mass_front"] + v["unsprung_mass_rear"])
    axis = v["roll_centre_height_front"] + (v["roll_centre_height_rear"] - v["roll_centre_height_front"]) \
        * v["cg_to_front_axle"] / (v["cg_to_front_axle"] + v["cg_to_rear_axle"])
    p = EstimatorParameters()
    assert abs(axis) < 1e-12  # CommonRoad's roll axis on the ground: the heights below are above ground
    g = v["gravity"]
    h = p.imu_height_above_roll_axis - v["imu_position_z"]  # the sprung CG's height above the axis
    stiffness = v["roll_stiffness"] - m_s * g * h
    inertia = v["roll_inertia"] + m_s * h * h
    assert p.roll_gradient == pytest.approx(m_s * h / stiffness, rel=1e-6)
    assert p.roll_frequency == pytest.approx(math.sqrt(stiffness / inertia) / (2 * math.pi), rel=1e-6)
    assert p.roll_damping_ratio == pytest.approx(v["roll_damping"] / (2 * math.sqrt(stiffness * inertia)), rel=1e-6)
    assert p.imu_position_x == v["imu_position_x"]


BAD = [
    ("mass", -1.0, "(0.0, 100000.0] kg"),
    ("mass", 0.0, "(0.0, 100000.0] kg"),
    ("mass", math.nan, "(0.0, 100000.0] kg"),
    ("steering_ratio", 0.0, "[1.0, 100.0]"),
    ("yaw_inertia", math.inf, "(0.0, 1000000.0] kg.m2"),
    ("observer_bandwidth", -40.0, "(0.0, 10000.0] rad/s"),
    ("measurement_noise", 0.0, "(0.0, 1000000.0]"),
    ("min_speed", 0.0, "[0.1, 50.0] m/s"),
    ("total_trail", math.nan, "[0.0, 1.0] m"),
]


@pytest.mark.parametrize(("name", "value", "allowed"), BAD, ids=[f"{n}={v!r}" for n, v, _ in BAD])
def test_bad_values_name_the_parameter_and_range(name: str, value: float, allowed: str) -> None:
    with pytest.raises(ParameterError) as info:
        EstimatorParameters(**{name: value})
    assert info.value.name == name
    assert allowed in info.value.allowed
    assert f"'{name}'" in str(info.value) and allowed in str(info.value)


MALFORMED = ["", "abc", "60000", "0:60000:1", "0:60000,", "1:100000, 0:90000", "0:100000, 0:90000", "0:-5",
             "0:0", "-1:60000", "nan:60000", "0:inf", "0:nan", "0;60000", "0:60000 10:50000"]


@pytest.mark.parametrize("table", MALFORMED)
def test_malformed_keq_table(table: str) -> None:
    with pytest.raises(ParameterError) as info:
        EstimatorParameters(keq_table=table)
    assert info.value.name == "keq_table"
    assert "strictly increasing" in info.value.allowed and "k > 0" in info.value.allowed
    assert "'keq_table'" in str(info.value)


def test_good_keq_tables() -> None:
    for table in ("0:60000", "0:135820, 1.2:135820, 7.1:11486.2", " 2 : 50000 , 8:30000 "):
        assert EstimatorParameters(keq_table=table).keq_table == table

"""The vehicle plant against the linear bicycle model and CommonRoad's single-track model."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from vehicle_models.road import RoadParameters, RoadProfile
from vehicle_models.steering import KingpinGeometry, SteeringLinkage, resisting_kingpin_moment
from vehicle_models.tire import MagicFormulaTire, default_tire, lateral_force_and_aligning_moment
from vehicle_models.vehicle import VehicleModel, VehicleOutputs, VehicleParameters, rk4_step

H = 1e-3


def make_model(params=None, tire=None, road=None, mu=1.0) -> VehicleModel:
    params = params or VehicleParameters()
    return VehicleModel(
        params, SteeringLinkage(), KingpinGeometry(), tire or default_tire(),
        RoadProfile(road or RoadParameters(), track_width=params.track_front), mu,
    )  # fmt: skip


def hold_speed_accel(p: VehicleParameters, u: float, target: float) -> float:
    """Acceleration demand that cancels drag and rolling resistance and holds ``target``."""
    resist = 0.5 * p.air_density * p.drag_area * u * u + p.rolling_resistance * p.mass * p.gravity
    return 5.0 * (target - u) + resist / p.mass


def steady_turn(model: VehicleModel, delta: float, speed: float, duration: float = 5.0):
    x = model.initial_state(speed)
    for _ in range(round(duration / H)):
        x = rk4_step(model.derivatives, x, H, delta, hold_speed_accel(model.p, x[0], speed))
    out = VehicleOutputs()
    model.derivatives(x, delta, hold_speed_accel(model.p, x[0], speed), out)
    return x, out


def axle_stiffnesses(tire: MagicFormulaTire, fz_axle: float, mu: float = 1.0) -> tuple[float, float]:
    """Cornering and aligning stiffness of an axle (two tires), by central differences."""
    e = 1e-6
    fy1, mz1 = lateral_force_and_aligning_moment(tire, e, 0.5 * fz_axle, mu)
    fy0, mz0 = lateral_force_and_aligning_moment(tire, -e, 0.5 * fz_axle, mu)
    return (fy1 - fy0) / e, (mz1 - mz0) / e


def linear_bicycle_yaw_gain(p: VehicleParameters, tire: MagicFormulaTire, u: float, with_mz: bool) -> float:
    """Steady-state r / delta of the linear single-track model (Pacejka 2006, sect. 1.3).

    ``with_mz`` adds the tires' aligning moments ``M_z = C_M alpha`` to the yaw balance,
    which the plant (like any multibody vehicle model) has: the pneumatic trail moves each
    axle's lateral force behind the axle.
    """
    fzf, fzr = p.static_axle_loads()
    cf, cmf = axle_stiffnesses(tire, fzf)
    cr, cmr = axle_stiffnesses(tire, fzr)
    if not with_mz:
        cmf = cmr = 0.0
    a, b, m = p.cg_to_front_axle, p.cg_to_rear_axle, p.mass
    # states (v, r); alpha_f = delta - (v + a r)/u, alpha_r = -(v - b r)/u
    A = np.array([
        [-(cf + cr) / (m * u), -(a * cf - b * cr) / (m * u) - u],
        [-(a * cf + cmf - b * cr + cmr) / u, -(a * a * cf + a * cmf + b * b * cr - b * cmr) / u],
    ])  # rows: m (v' + u r) = sum F_y;  I_z r' = a F_yf - b F_yr + M_zf + M_zr  (times 1/I_z omitted: steady state)
    B = np.array([cf / m, a * cf + cmf])
    return float(np.linalg.solve(A, -B)[1])


@pytest.fixture(scope="module")
def small_steer_turns():
    model = make_model()
    delta, speed = 0.004, 20.0
    return model, delta, steady_turn(model, delta, speed), steady_turn(model, -delta, speed)


def test_linear_region_gains_match_bicycle_model(small_steer_turns) -> None:
    model, delta, (xp, op), (xm, om) = small_steer_turns
    u = 0.5 * (xp[0] + xm[0])
    r_gain = (xp[2] - xm[2]) / (2 * delta)  # the +/- difference cancels any offset
    ay_gain = (op.accel_y - om.accel_y) / (2 * delta)
    expected = linear_bicycle_yaw_gain(model.p, model.tire, u, with_mz=True)
    assert r_gain == pytest.approx(expected, rel=0.03)
    assert ay_gain == pytest.approx(u * expected, rel=0.03)


def test_aligning_moments_add_understeer_beyond_the_classic_formula(small_steer_turns) -> None:
    """Pinned: the classic bicycle formula (forces at the axles) overestimates the plant's
    yaw gain by the pneumatic-trail effect, a few per cent at 20 m/s."""
    model, delta, (xp, _), (xm, _) = small_steer_turns
    u = 0.5 * (xp[0] + xm[0])
    r_gain = (xp[2] - xm[2]) / (2 * delta)
    classic = linear_bicycle_yaw_gain(model.p, model.tire, u, with_mz=False)
    p = model.p
    fzf, fzr = p.static_axle_loads()
    cf, _ = axle_stiffnesses(model.tire, fzf)
    cr, _ = axle_stiffnesses(model.tire, fzr)
    k_us = p.mass * (p.cg_to_rear_axle / cf - p.cg_to_front_axle / cr) / p.wheelbase
    assert classic == pytest.approx(u / (p.wheelbase + k_us * u * u), rel=1e-9)
    assert 0.02 < 1.0 - r_gain / classic < 0.08


def test_steady_left_turn_gives_positive_feedback_torque(small_steer_turns) -> None:
    _, _, (xp, op), (xm, om) = small_steer_turns
    assert xp[2] > 0 and op.accel_y > 0 and op.feedback_torque > 0
    assert om.feedback_torque == pytest.approx(-op.feedback_torque, rel=1e-6)


def test_straight_on_flat_road_has_no_yaw() -> None:
    x, out = steady_turn(make_model(), 0.0, 20.0, duration=2.0)
    assert abs(x[2]) < 1e-12 and abs(out.feedback_torque) < 1e-9


def test_uneven_road_loads_front_wheels_and_kicks_back() -> None:
    flat = steady_turn(make_model(), 0.0, 20.0, duration=1.0)
    model = make_model(road=RoadParameters(road_class=3, road_seed=3))
    x = model.initial_state(20.0)
    out = VehicleOutputs()
    fz, torque = [], []
    for _ in range(3000):
        x = rk4_step(model.derivatives, x, H, 0.0, hold_speed_accel(model.p, x[0], 20.0))
        model.derivatives(x, 0.0, 0.0, out)
        fz.append(out.fz[0])
        torque.append(out.feedback_torque)
    static = 0.5 * model.p.static_axle_loads()[0]
    assert np.std(fz) > 0.05 * static  # class C at 72 km/h: dynamic loads of several per cent
    assert np.std(torque) > 0.01  # N.m of kickback at zero steer
    assert flat[1].feedback_torque == 0.0


def test_kingpin_moment_terms() -> None:
    """Each term of the kingpin moment against its hand-derived value."""
    g = KingpinGeometry(caster_trail=0.02, scrub_radius=0.01, kingpin_inclination=0.2, caster_angle=0.1)
    zero = dict(fy_left=0.0, fy_right=0.0, mz_left=0.0, mz_right=0.0, fx_left=0.0, fx_right=0.0,
                fz_left=0.0, fz_right=0.0)
    m = lambda delta=0.0, **kw: resisting_kingpin_moment(g, delta, **{**zero, **kw})  # noqa: E731
    assert m(fy_left=1000.0, fy_right=500.0) == pytest.approx(0.02 * 1500.0)
    assert m(mz_left=-20.0, mz_right=-10.0) == pytest.approx(30.0)
    assert m(fx_left=-100.0, fx_right=0.0) == pytest.approx(-0.01 * 100.0)  # drag on the left pulls left
    assert m(fz_left=3000.0, fz_right=3000.0) == pytest.approx(0.0)  # symmetric loads cancel
    assert m(fz_left=3100.0, fz_right=2900.0) == pytest.approx(0.01 * math.sin(0.1) * 200.0)
    centring = m(delta=0.1, fz_left=3000.0, fz_right=3000.0)
    assert centring == pytest.approx(0.01 * math.sin(0.2) * math.sin(0.1) * 6000.0)


# ------------------------------------------------------------------ CommonRoad std model
def commonroad_matched_tire(p_cr) -> MagicFormulaTire:
    """An MF tire whose cornering stiffness (PKY1 Fz, linear in load) and peak friction
    (PDY1) equal CommonRoad's tire at any load near the static ones, without offsets.

    MF's K = PKY1' Fz0 sin(2 atan(Fz / (PKY2 Fz0))) tends to 2 PKY1' Fz / PKY2 for
    PKY2 Fz0 >> Fz: with Fz0 = 10 kN, PKY2 = 20 and PKY1' = 10 PKY1 it is PKY1 Fz within
    0.05 % at 3 kN (the relative error is (Fz / (PKY2 Fz0))^2).
    """
    return MagicFormulaTire(
        fnomin=10000.0, pcy1=p_cr.p_cy1, pdy1=p_cr.p_dy1, pdy2=0.0, pdy3=0.0,
        pey1=p_cr.p_ey1, pey2=0.0, pey3=0.0, pey4=0.0,
        pky1=10.0 * p_cr.p_ky1, pky2=20.0, pky3=0.0,
        phy1=0.0, phy2=0.0, phy3=0.0, pvy1=0.0, pvy2=0.0, pvy3=0.0, pvy4=0.0,
    )  # fmt: skip


def test_sine_steer_agrees_with_commonroad_single_track_drift_model() -> None:
    vm = pytest.importorskip("vehiclemodels")
    from vehiclemodels.init_std import init_std
    from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
    from vehiclemodels.vehicle_dynamics_std import vehicle_dynamics_std

    assert vm is not None
    p_cr = parameters_vehicle2()
    for name in ("p_hy1", "p_hy3", "p_vy1", "p_vy3"):  # offsets vanish at zero camber anyway
        setattr(p_cr.tire, name, 0.0)
    params = dataclasses.replace(
        VehicleParameters(), mass=p_cr.m, yaw_inertia=p_cr.I_z, cg_to_front_axle=p_cr.a,
        cg_to_rear_axle=p_cr.b, drag_area=0.0, rolling_resistance=0.0,
    )  # fmt: skip
    tire = commonroad_matched_tire(p_cr.tire)
    fzf, fzr = params.static_axle_loads()
    for fz in (0.5 * fzf, 0.5 * fzr):  # the claim of the matched tire, checked
        k = (lateral_force_and_aligning_moment(tire, 1e-6, fz, 1.0)[0]
             - lateral_force_and_aligning_moment(tire, -1e-6, fz, 1.0)[0]) / 2e-6
        assert k == pytest.approx(-p_cr.tire.p_ky1 * fz, rel=1e-3)
    model = make_model(params=params, tire=tire, mu=1.0)

    speed, amp, freq, duration = 20.0, 0.02, 0.5, 6.0
    n = round(duration / H)
    t = np.arange(n + 1) * H
    x = model.initial_state(speed)
    xc = init_std([0.0, 0.0, 0.0, speed, 0.0, 0.0, 0.0], p_cr)
    r_ours, r_cr = [0.0], [0.0]
    for k in range(n):
        # ours: road-wheel angle held at the step's midpoint value (second-order accurate)
        d_mid = amp * math.sin(2 * np.pi * freq * (t[k] + 0.5 * H))
        x = rk4_step(model.derivatives, x, H, d_mid, 0.0)
        # CommonRoad: steering rate input, steer angle as a state
        rate = amp * 2 * np.pi * freq * math.cos(2 * np.pi * freq * (t[k] + 0.5 * H))
        xc = rk4_step(lambda s, rate: vehicle_dynamics_std(list(s), [rate, 0.0], p_cr), xc, H, rate)
        r_ours.append(x[2])
        r_cr.append(xc[5])
    r_ours, r_cr = np.array(r_ours), np.array(r_cr)
    rms = float(np.sqrt(np.mean(r_cr**2)))
    rms_diff = float(np.sqrt(np.mean((r_ours - r_cr) ** 2)))
    assert rms > 0.05  # a real manoeuvre: ~0.1 rad/s, a_y ~ 2 m/s2
    assert rms_diff < 0.10 * rms

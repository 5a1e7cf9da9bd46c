"""The force-based fusion (sbw_estimator/force_fusion.py) against closed forms.

- the model branch: in a steady turn the front-axle force is ``m b a_y / l`` (the yaw moment
  balance with r' = 0), and a yaw acceleration adds ``I_z r' / l``;
- the complementary filter: its steady sinusoidal response to the DO and to the model equals the
  transfer functions ``F(s) = (w_c / L) (s + L) / (s + w_c)`` and ``(1 - G_c(s)) G_m(s)^2 t / i_s ...``
  evaluated in complex arithmetic, and a DO that is exactly the first-order lag of a torque the
  model also sees exactly gives back that torque (the lag undone);
- the online trail: a DO that sees rho times the model's torque (through its lag) drives the trail
  estimate to rho t_0, and straight running returns it to t_0;
- the grip table: parsing, refusal of bad tables, interpolation;
- start-up, stand-down and gaps inside FusionEstimator.
"""

from __future__ import annotations

import cmath
import dataclasses
import math

import numpy as np
import pytest
from scipy.signal import lfilter

from sbw_common.params import ParameterError
from sbw_estimator.estimator import FusionEstimator
from sbw_estimator.force_fusion import ForceFusion, GripTable
from sbw_estimator.params import EstimatorParameters, parse_grip_table

DT = 1e-3
P = dataclasses.replace(EstimatorParameters(), roll_gradient=0.0, imu_position_x=0.0)
"""The filter's core: an accelerometer at the CG of a car that does not roll (the roll
compensation has a test of its own)."""


def fixed_trail(p: EstimatorParameters = P, **changes) -> EstimatorParameters:
    """Parameters whose trail estimates cannot move from t_0 (an overwhelming prior)."""
    return dataclasses.replace(p, trail_prior_force=1e5, trail_memory=0.001, grip_memory=0.001, **changes)


def steady_amplitude_phase(signal: np.ndarray, omega: float, t: np.ndarray) -> complex:
    """The complex amplitude of the component at ``omega`` (least squares over whole periods)."""
    basis = np.column_stack([np.cos(omega * t), np.sin(omega * t)])
    (c, s), *_ = np.linalg.lstsq(basis, signal, rcond=None)
    return complex(c, -s)  # signal = Re(A e^{j w t})


def run(fusion: ForceFusion, yaw_rate, lateral_accel, torque_do, dt=DT) -> np.ndarray:
    return np.array([fusion.step(r, a, d, dt) for r, a, d in zip(yaw_rate, lateral_accel, torque_do, strict=True)])


# --- the model branch -----------------------------------------------------------------------

def test_front_axle_force_of_a_steady_turn_and_of_a_yaw_acceleration() -> None:
    f = ForceFusion(fixed_trail())
    wb = P.cg_to_front_axle + P.cg_to_rear_axle
    n = 2000
    run(f, [0.2] * n, [4.0] * n, [0.0] * n)
    assert f.force_torque == pytest.approx(P.mass * P.cg_to_rear_axle * 4.0 / wb / P.steering_ratio, rel=1e-9)
    # a yaw-rate ramp of 0.5 rad/s2: the smoothed derivative settles to 0.5 exactly
    f = ForceFusion(fixed_trail())
    t = np.arange(n) * DT
    run(f, 0.5 * t, [0.0] * n, [0.0] * n)
    assert f.force_torque == pytest.approx(P.yaw_inertia * 0.5 / wb / P.steering_ratio, rel=1e-6)


# --- the complementary filter -----------------------------------------------------------------

@pytest.mark.parametrize("frequency", [0.3, 1.0, 3.0])
def test_response_to_the_do_is_the_lag_undone_below_the_crossover(frequency: float) -> None:
    p = fixed_trail(fusion_crossover=6.0)
    f = ForceFusion(p)
    w = 2 * math.pi * frequency
    t = np.arange(int(20 / frequency / DT)) * DT
    out = run(f, np.zeros(t.size), np.zeros(t.size), np.sin(w * t))
    keep = t >= t[-1] - 10 / frequency
    got = steady_amplitude_phase(out[keep], w, t[keep])
    wc, L = p.fusion_crossover, p.observer_bandwidth
    expected = (wc / L) * (1j * w + L) / (1j * w + wc) * (-1j)  # sin = Re(-j e^{jwt})
    # the discrete filter's delay of about half a sample: a relative error of ~ w dt / 2
    assert abs(got - expected) < w * DT * abs(expected) + 1e-4


@pytest.mark.parametrize("frequency", [0.5, 2.0, 8.0])
def test_response_to_the_model_is_its_high_pass(frequency: float) -> None:
    p = fixed_trail(fusion_crossover=6.0)
    f = ForceFusion(p)
    w = 2 * math.pi * frequency
    t = np.arange(int(max(20 / frequency, 10.0) / DT)) * DT
    a_y = np.sin(w * t)
    out = run(f, np.zeros(t.size), a_y, np.zeros(t.size))
    keep = t >= t[-1] - 5.0
    got = steady_amplitude_phase(out[keep], w, t[keep])
    wb = p.cg_to_front_axle + p.cg_to_rear_axle
    gain = p.model_trail * p.mass * p.cg_to_rear_axle / wb / p.steering_ratio
    wc, tau = p.fusion_crossover, p.accel_time_constant
    s = 1j * w
    # two first-order smoothing stages, discretised exactly: their zero-order-hold equivalent is
    # within (w dt)^2 of the continuous one at these frequencies
    smoothing = 1.0 / (1.0 + s * tau) ** 2
    expected = gain * smoothing * (1.0 - wc / (s + wc)) * (-1j)
    assert abs(got - expected) < 1.5 * w * DT * abs(expected) + 1e-4


def test_a_do_that_is_the_lag_of_what_the_model_sees_is_undone() -> None:
    """T_do = G_L T exactly (the same discretisation as the filter's) and T_m = T: T_f = T."""
    p = fixed_trail(fusion_crossover=5.0, model_time_constant=1e-6, accel_time_constant=1e-6)
    f = ForceFusion(p)
    t = np.arange(6000) * DT
    wb = p.cg_to_front_axle + p.cg_to_rear_axle
    gain = p.model_trail * p.mass * p.cg_to_rear_axle / wb / p.steering_ratio
    torque = 3.0 * np.sin(2 * math.pi * 0.7 * t) + 1.5 * np.sin(2 * math.pi * 2.3 * t + 0.4)
    a_y = torque / gain
    beta = math.exp(-p.observer_bandwidth * DT)
    torque_do = lfilter([1.0 - beta], [1.0, -beta], torque, zi=[beta * torque[0]])[0]
    out = run(f, np.zeros(t.size), a_y, torque_do)
    # discrete vs continuous lags: a few tenths of a percent of the torque
    assert np.max(np.abs(out[1000:] - torque[1000:])) < 0.02 * np.max(np.abs(torque))
    # the DO alone lags by 1/L: much worse
    assert np.max(np.abs(torque_do[1000:] - torque[1000:])) > 10 * np.max(np.abs(out[1000:] - torque[1000:]))


def test_at_dc_the_fusion_is_the_do() -> None:
    # (short trail memories, so that the model torque settles within the run and q with it)
    f = ForceFusion(dataclasses.replace(P, trail_memory=0.5, grip_memory=0.5))
    n = 20000
    out = run(f, [0.1] * n, [2.0] * n, [4.2] * n)
    assert out[-1] == pytest.approx(4.2, rel=1e-6)


# --- the online trail -------------------------------------------------------------------------

@pytest.mark.parametrize("rho", [0.6, 1.0, 1.3])
def test_trail_follows_the_ratio_the_do_sees(rho: float) -> None:
    p = dataclasses.replace(P, model_time_constant=1e-6, accel_time_constant=1e-6, trail_memory=1.0, grip_memory=1.0)
    f = ForceFusion(p)
    t = np.arange(8000) * DT
    a_y = 4.0 * np.sin(2 * math.pi * 0.5 * t)
    wb = p.cg_to_front_axle + p.cg_to_rear_axle
    force = p.mass * p.cg_to_rear_axle * a_y / wb / p.steering_ratio
    beta = math.exp(-p.observer_bandwidth * DT)
    torque_do = lfilter([1.0 - beta], [1.0, -beta], rho * p.model_trail * force)
    run(f, np.zeros(t.size), a_y, torque_do)
    # regularised least squares: rho_hat = (rho S + W) / (S + W), S the weighted sum of the lagged
    # force squared, W the prior's weight (a force of trail_prior_force over the whole memory)
    lam = math.exp(-DT / p.trail_memory)
    phi = lfilter([1.0 - beta], [1.0, -beta], force)
    weights = lam ** np.arange(t.size - 1, -1, -1)
    big_s = float(np.sum(weights[1:] * phi[1:] ** 2))
    big_w = (p.trail_prior_force / p.steering_ratio) ** 2 / (1.0 - lam)
    expected = (rho * big_s + big_w) / (big_s + big_w)
    assert abs(expected - rho) >= 0.005 * abs(rho - 1.0)  # the prior is felt (where rho != 1)
    assert f.trail_ratio == pytest.approx(expected, abs=0.003 * abs(rho - 1.0) + 1e-6)
    assert f.trail / p.model_trail == f.trail_ratio  # the same memory: the same estimate
    # straight running: the prior brings it back to t_0 within a few memories
    run(f, np.zeros(10000), np.zeros(10000), np.zeros(10000))
    assert f.trail_ratio == pytest.approx(1.0, abs=1e-3)


# --- the grip table ---------------------------------------------------------------------------

def test_grip_table_interpolates_on_the_trail_ratio_and_clamps() -> None:
    g = GripTable("0.2:1.0, 0.6:0.9, 1:0.5")
    assert g(1.2) == 0.2 and g(0.3) == 1.0
    assert g(0.9) == pytest.approx(0.6)
    assert g(0.7) == pytest.approx(0.8)
    assert g(0.95) == pytest.approx(0.4)


@pytest.mark.parametrize("text", ["", "0.5:1", "0:1, 0.5:1.0", "0.5:1, 0.2:0.8", "0:1, 1.2:0.5", "0:1, a:b",
                                  "0:2.5, 1:0.5", "0:1 1:0.5"])
def test_bad_grip_tables_are_refused_with_the_allowed_form(text: str) -> None:
    with pytest.raises(ParameterError, match="grip_table.*strictly increasing"):
        parse_grip_table(text)
    with pytest.raises(ParameterError, match="grip_table"):
        EstimatorParameters(grip_table=text)


def test_shipped_grip_table_falls_towards_the_limit() -> None:
    util, ratio = parse_grip_table(P.grip_table)
    assert util[-1] == 1.0 and ratio[-1] < 0.9 * ratio[0]


def _steady_turn_with_trail(rho: float, a_y: float = 5.0, seconds: float = 4.0) -> tuple[ForceFusion, float]:
    """A steady turn whose DO sees rho times the model's torque; returns the filter and the last
    utilisation."""
    # a table of the circle test's shape: flat to about half the limit, falling to 0.55 at it
    p = dataclasses.replace(P, grip_memory=0.5, trail_memory=0.5,
                            grip_table="0.15:1.0, 0.6:0.99, 0.8:0.92, 0.95:0.7, 1:0.55")
    f = ForceFusion(p)
    wb = p.cg_to_front_axle + p.cg_to_rear_axle
    torque = rho * p.model_trail * p.mass * p.cg_to_rear_axle * a_y / wb / p.steering_ratio
    util = 0.0
    for _ in range(int(seconds / DT)):
        f.step(0.0, a_y, torque, DT)
        util = f.utilization()
    return f, util


def test_utilisation_is_the_force_over_the_limit_where_the_trail_says_nothing() -> None:
    f, util = _steady_turn_with_trail(1.0)
    assert f.grip(f.trail_ratio) < 0.7
    assert f.force_max == pytest.approx(P.front_force_limit, rel=1e-6)
    assert util == pytest.approx(abs(f.force_torque) * P.steering_ratio / P.front_force_limit, rel=1e-9)


def test_utilisation_is_the_table_where_the_trail_has_fallen() -> None:
    """A trail at 0.6 of its linear value: near the limit by the table, and the limit estimate
    follows the force: the utilisation is the table's (the regressor is steady, phi = F)."""
    f, util = _steady_turn_with_trail(0.6)
    from_table = f.grip(f.trail_ratio)
    assert from_table > 0.9
    assert util == pytest.approx(from_table, rel=1e-3)


# --- inside the estimator ---------------------------------------------------------------------

def test_roll_compensation_recovers_the_specific_force() -> None:
    """The accelerometer's reading of a rolling body, made by scipy from the roll model's transfer
    functions (phi / f_y = G w^2 / (s^2 + 2 z w s + w^2); reading f_y + g phi - h phi'' + x r'),
    is turned back into f_y."""
    from scipy.signal import lsim

    p = EstimatorParameters()
    assert p.roll_gradient > 0.0 and p.imu_position_x != 0.0
    t = np.arange(12000) * DT
    specific = 3.0 * np.sin(2 * math.pi * 0.8 * t) + 1.5 * np.sin(2 * math.pi * 1.9 * t + 1.0)
    specific *= np.minimum(t / 1.0, 1.0)  # from rest
    yaw_rate = 0.2 * np.sin(2 * math.pi * 0.8 * t)
    w = 2 * math.pi * p.roll_frequency
    z, G, h, g = p.roll_damping_ratio, p.roll_gradient, p.imu_height_above_roll_axis, 9.81
    den = [1.0, 2 * z * w, w * w]
    _, phi, _ = lsim((G * w * w, den), specific, t)
    _, phi_dd, _ = lsim(([G * w * w, 0.0, 0.0], den), specific, t)
    yaw_accel = 0.2 * 2 * math.pi * 0.8 * np.cos(2 * math.pi * 0.8 * t)
    reading = specific + g * phi - h * phi_dd + p.imu_position_x * yaw_accel
    f = ForceFusion(dataclasses.replace(p, model_time_constant=1e-6, accel_time_constant=1e-6))
    got = []
    for r, a in zip(yaw_rate, reading, strict=True):
        f.step(r, a, 0.0, DT)
        got.append(f.specific_force)
    got = np.array(got)
    # without the compensation the reading is off by the roll terms: tens of percent
    assert np.max(np.abs(reading[2000:] - specific[2000:])) > 0.3 * np.max(np.abs(specific))
    assert np.max(np.abs(got[2000:] - specific[2000:])) < 0.01 * np.max(np.abs(specific))


def test_first_active_sample_is_the_do_and_standstill_stands_down() -> None:
    e = FusionEstimator()
    out = e.step(DT, 0.02, 20.0, 0.1, 2.0, 5.0, 0.0027)
    assert out.torque_fusion == pytest.approx(out.torque_do, rel=1e-12, abs=1e-12)
    for _ in range(300):
        out = e.step(DT, 0.02, 20.0, 0.1, 2.0, 5.0, 0.0027)
    assert out.trail_ratio != 1.0
    out = e.step(DT, 0.02, 0.5, 0.1, 2.0, 5.0, 0.0027)
    assert out.torque_fusion == out.torque_do and out.trail_ratio == 1.0 and out.front_grip_utilization == 0.0
    assert not e.force.started


def test_a_gap_restarts_the_smoothing_not_the_trail() -> None:
    e = FusionEstimator()
    for _ in range(500):
        e.step(DT, 0.02, 20.0, 0.1, 2.0, 5.0, 0.0027)
    trail = e.force.trail
    out = e.step(DT, math.nan, 20.0, 0.1, 2.0, 5.0, 0.0027)
    held = out.torque_fusion
    assert out.input_fault
    # a yaw-rate jump across the gap is not differentiated: the steady turn's force (the body's
    # steady roll G f_y read by the accelerometer too)
    out = e.step(DT, 0.02, 20.0, 0.3, 2.0, 5.0, 0.0027)
    q = e.p
    specific = 2.0 / (1.0 + 9.81 * q.roll_gradient)
    assert not out.input_fault and e.force.force_torque == pytest.approx(
        q.mass * q.cg_to_rear_axle * specific / (q.cg_to_front_axle + q.cg_to_rear_axle) / q.steering_ratio)
    assert abs(e.force.trail - trail) < 0.01 * trail and cmath.isfinite(held)

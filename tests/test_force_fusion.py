"""The product's fusion (sbw_estimator/force_fusion.py) against closed forms.

- the force model: in a steady turn the front-axle force is ``m b a_y / l`` (the yaw moment
  balance with r' = 0), and a yaw acceleration adds ``I_z r' / l``;
- the complementary filter, with every correction held neutral: its steady sinusoidal response to
  the DO and to the model equals the transfer functions ``F(s) = (w_c / L) (s + L) / (s + w_c)`` and
  ``(1 - G_c(s)) G_m(s)^2 t / i_s ...`` evaluated in complex arithmetic, and a DO that is exactly the
  first-order lag of a torque the model also sees exactly gives back that torque (the lag undone);
- DR's relaxation (a first-order lag of sigma / u), the blend's share from the regression of DR on
  the force model, the roughness measure, the DO's reliability and the crossover's schedule, each
  against its formula;
- the model gain and offset: a DO that sees rho times the model's torque (through its lag) drives the
  gain to rho, applied beyond its significance band; an offset beyond the current sensor's is learned
  less that offset, one within it not at all;
- the grip table and estimate; start-up, stand-down and gaps inside FusionEstimator.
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
from sbw_estimator.force_fusion import (
    CONSISTENCY_FORCE,
    DO_NOISE_VARIANCE,
    INNOVATION_FLOOR,
    INNOVATION_SCALE,
    ROUGHNESS_TIME,
    ForceFusion,
    GripTable,
)
from sbw_estimator.params import EstimatorParameters, parse_grip_table

DT = 1e-3
SPEED = 20.0
P = dataclasses.replace(EstimatorParameters(), roll_gradient=0.0, imu_position_x=0.0)
"""The filter's core: an accelerometer at the CG of a car that does not roll (the roll
compensation has a test of its own)."""
MOVING = 1.0
"""m/s: a rack speed at which the DO is fully believed (far above stiction_velocity)."""


def neutral(p: EstimatorParameters = P, **changes) -> EstimatorParameters:
    """Parameters with every correction held still: no DR in the model, the crossover fixed at
    fusion_crossover whatever the doubt, the gain never applied, no offset, the grip trail at t_0."""
    fixed = dict(dr_weight=0.0, doubt_crossover=changes.get("fusion_crossover", p.fusion_crossover),
                 gain_significance=100.0, current_offset=100.0, stiction_factor=0.0,
                 trail_prior_force=1e5, grip_memory=0.001)
    fixed.update(changes)
    return dataclasses.replace(p, **fixed)


def force_gain(p: EstimatorParameters) -> float:
    """The force model's torque per m/s2 of steady a_y: t_0 m b / (l i_s)."""
    return p.model_trail * p.mass * p.cg_to_rear_axle / (p.cg_to_front_axle + p.cg_to_rear_axle) / p.steering_ratio


def steady_amplitude_phase(signal: np.ndarray, omega: float, t: np.ndarray) -> complex:
    """The complex amplitude of the component at ``omega`` (least squares over whole periods)."""
    basis = np.column_stack([np.cos(omega * t), np.sin(omega * t)])
    (c, s), *_ = np.linalg.lstsq(basis, signal, rcond=None)
    return complex(c, -s)  # signal = Re(A e^{j w t})


def run(fusion: ForceFusion, yaw_rate, lateral_accel, torque_do, torque_dr=None, rack_speed=MOVING, dt=DT,
        speed=SPEED) -> np.ndarray:
    n = len(yaw_rate)
    torque_dr = np.zeros(n) if torque_dr is None else torque_dr
    rack = np.full(n, rack_speed) if np.isscalar(rack_speed) else rack_speed
    return np.array([fusion.step(r, a, d, dt, speed, m, v)
                     for r, a, d, m, v in zip(yaw_rate, lateral_accel, torque_do, torque_dr, rack, strict=True)])


def lag(signal: np.ndarray, p: EstimatorParameters) -> np.ndarray:
    """The DO's first-order lag L / (s + L), discretised as the filter discretises it."""
    beta = math.exp(-p.observer_bandwidth * DT)
    return lfilter([1.0 - beta], [1.0, -beta], signal, zi=[beta * signal[0]])[0]


# --- the model branch -----------------------------------------------------------------------

def test_front_axle_force_of_a_steady_turn_and_of_a_yaw_acceleration() -> None:
    f = ForceFusion(neutral())
    wb = P.cg_to_front_axle + P.cg_to_rear_axle
    n = 2000
    run(f, [0.2] * n, [4.0] * n, [0.0] * n)
    assert f.force_torque == pytest.approx(P.mass * P.cg_to_rear_axle * 4.0 / wb / P.steering_ratio, rel=1e-9)
    # a yaw-rate ramp of 0.5 rad/s2: the smoothed derivative settles to 0.5 exactly
    f = ForceFusion(neutral())
    t = np.arange(n) * DT
    run(f, 0.5 * t, [0.0] * n, [0.0] * n)
    assert f.force_torque == pytest.approx(P.yaw_inertia * 0.5 / wb / P.steering_ratio, rel=1e-6)


# --- the complementary filter -----------------------------------------------------------------

@pytest.mark.parametrize("frequency", [0.3, 1.0, 3.0])
def test_response_to_the_do_is_the_lag_undone_below_the_crossover(frequency: float) -> None:
    p = neutral(fusion_crossover=6.0)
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
    p = neutral(fusion_crossover=6.0)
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
    p = neutral(fusion_crossover=5.0, model_time_constant=1e-6, accel_time_constant=1e-6)
    f = ForceFusion(p)
    t = np.arange(6000) * DT
    gain = force_gain(p)
    torque = 3.0 * np.sin(2 * math.pi * 0.7 * t) + 1.5 * np.sin(2 * math.pi * 2.3 * t + 0.4)
    a_y = torque / gain
    torque_do = lag(torque, p)
    out = run(f, np.zeros(t.size), a_y, torque_do)
    # discrete vs continuous lags: a few tenths of a percent of the torque
    assert np.max(np.abs(out[1000:] - torque[1000:])) < 0.02 * np.max(np.abs(torque))
    # the DO alone lags by 1/L: much worse
    assert np.max(np.abs(torque_do[1000:] - torque[1000:])) > 10 * np.max(np.abs(out[1000:] - torque[1000:]))


def test_at_dc_the_fusion_is_the_do() -> None:
    """Whatever the model torque is, a steady DO is the steady output (the complementary filter's
    DC gain): here a model that blends in a DR that disagrees with the force model."""
    f = ForceFusion(neutral(fusion_crossover=1.0, dr_weight=1.0, dr_consistency_ratio=3.0))
    n = 30000
    out = run(f, [0.1] * n, [2.0] * n, [4.2] * n, torque_dr=np.full(n, 3.0))
    assert 0.0 < f.dr_share < 1.0 and abs(f.model_torque - 4.2) > 0.5
    assert out[0] == pytest.approx(f.model_torque, rel=0.05)  # it starts at the model's torque
    assert out[-1] == pytest.approx(4.2, rel=1e-9)


# --- the model branch: DR's relaxation, the blend, the roughness ------------------------------------

def test_dr_is_relaxed_by_sigma_over_u() -> None:
    """A step of DR's torque reaches 1 - exp(-t u / sigma): the tire's relaxation length at speed u."""
    p = neutral(dr_relaxation_length=0.4)
    f = ForceFusion(p)
    n = 200
    run(f, [0.0], [0.0], [0.0], torque_dr=np.zeros(1))
    run(f, np.zeros(n), np.zeros(n), np.zeros(n), torque_dr=np.full(n, 2.0))
    assert f.relaxed == pytest.approx(2.0 * (1.0 - math.exp(-n * DT * SPEED / 0.4)), rel=1e-12)


@pytest.mark.parametrize("utilization", [0.2, 0.8])
@pytest.mark.parametrize("ratio", [1.0, 1.2, 0.8, 1.8])
def test_drs_share_falls_with_its_ratio_to_the_force_model(ratio: float, utilization: float) -> None:
    """With DR at ``ratio`` times the force model (a steady turn, past the regression's window and
    the relaxation), DR's share is dr_weight (1 - |ln g| / ln g_tol), g the regularised regression,
    and the model torque the blend. The tolerance is dr_consistency_ratio from a utilisation of 0.5;
    below, its logarithm is interpolated to that of dr_linear_consistency_ratio at 0 (the
    utilisation set here through front_force_limit: the grip trail held at t_0 reads no limit)."""
    a_y, n = 3.0, 3000
    p = neutral(dr_weight=0.8, dr_consistency_ratio=1.5, dr_linear_consistency_ratio=2.5, dr_consistency_time=0.05)
    front_force = force_gain(p) * a_y * p.steering_ratio / p.model_trail
    p = dataclasses.replace(p, front_force_limit=front_force / utilization)
    f = ForceFusion(p)
    mf = force_gain(p) * a_y
    run(f, [0.0] * n, [a_y] * n, [0.0] * n, torque_dr=np.full(n, ratio * mf))
    assert f.utilization() == pytest.approx(utilization, rel=1e-9)
    floor = (CONSISTENCY_FORCE * p.model_trail / p.steering_ratio) ** 2
    g = (ratio * mf * mf + floor) / (mf * mf + floor)
    tolerance = math.log(1.5) + (math.log(2.5) - math.log(1.5)) * max(0.0, 1.0 - utilization / 0.5)
    share = 0.8 * max(0.0, 1.0 - abs(math.log(g)) / tolerance)
    assert f.dr_share == pytest.approx(share, rel=1e-6, abs=1e-9)
    assert f.model == pytest.approx(mf + share * (ratio * mf - mf), rel=1e-6)
    assert (f.dr_share == 0.0) == (ratio == 1.8 and utilization == 0.8)


def test_a_rough_road_is_the_force_models_high_frequencies_that_dr_has_not() -> None:
    """a_y with a 60 Hz component DR does not see (the wheels' loads on a rough road): the RMS of the
    residual above about 20 Hz is that component's, and DR's share falls to 0 past the threshold;
    without it the road reads smooth."""
    p = neutral(dr_weight=1.0, roughness_threshold=0.1, roughness_width=0.05, accel_time_constant=1e-6)
    t = np.arange(int(6 * ROUGHNESS_TIME / DT)) * DT
    base = 2.0 * np.sin(2 * math.pi * 0.5 * t)
    gain = force_gain(p)
    for amplitude, smooth in ((0.0, 1.0), (0.3, 0.0)):
        f = ForceFusion(p)
        a_y = base + amplitude / gain * math.sqrt(2.0) * np.sin(2 * math.pi * 60.0 * t)
        run(f, np.zeros(t.size), a_y, np.zeros(t.size), torque_dr=gain * base)
        rms = math.sqrt(f.roughness_power)
        assert rms == pytest.approx(amplitude, rel=0.15, abs=0.02)
        assert f.smooth == smooth


# --- the DO's reliability and the crossover's schedule ---------------------------------------------

@pytest.mark.parametrize("rack_speed", [0.0, 0.004, 0.05])
def test_the_crossover_is_the_doubt_s_times_the_dos_reliability(rack_speed: float) -> None:
    p = dataclasses.replace(P, fusion_crossover=0.1, doubt_crossover=2.0, stiction_factor=3.0, stiction_velocity=0.005,
                            dr_consistency_ratio=1.5)
    f = ForceFusion(p)
    n = 3000
    a_y = 3.0
    mf = force_gain(p) * a_y
    run(f, [0.0] * n, [a_y] * n, lag(np.full(n, mf), p), torque_dr=np.full(n, 1.2 * mf), rack_speed=rack_speed)
    rho = 1.0 / (1.0 + 3.0 * math.exp(-(rack_speed / 0.005) ** 2))
    assert f.reliability == pytest.approx(rho, rel=1e-12)
    x = min(1.0, max(0.0, (abs(f.innovation) - INNOVATION_FLOOR) / (INNOVATION_SCALE - INNOVATION_FLOOR)))
    doubt = max(x * x, min(1.0, f.consistency), 1.0 - f.smooth)
    assert f.consistency > 0.3 and f.doubt == doubt
    assert f.crossover == pytest.approx((0.1 + (2.0 - 0.1) * doubt) * rho, rel=1e-12)


# --- the model gain and the offset -----------------------------------------------------------------

@pytest.mark.parametrize("rho", [0.6, 1.0, 1.3])
def test_the_gain_follows_the_ratio_the_do_sees_beyond_its_significance(rho: float) -> None:
    p = neutral(gain_significance=2.0, gain_process_noise=1e-3, trail_memory=1e4, model_time_constant=1e-6,
                accel_time_constant=1e-6)
    f = ForceFusion(p)
    t = np.arange(20000) * DT
    a_y = 4.0 * np.sin(2 * math.pi * 0.5 * t)
    model = force_gain(p) * a_y
    run(f, np.zeros(t.size), a_y, lag(rho * model, p))
    assert f.gain == pytest.approx(rho, abs=0.02 * abs(rho - 1.0) + 1e-6)
    band = 2.0 * math.sqrt(f.gain_variance)
    excess = f.gain - 1.0
    expected = 1.0 + (excess - band if excess > band else (excess + band if excess < -band else 0.0))
    assert f.applied_gain == expected
    assert (f.applied_gain == 1.0) == (rho == 1.0)


@pytest.mark.parametrize("utilization", [0.01, 0.3, 0.9])
def test_the_gains_random_walk_grows_with_the_utilisation_to_the_fourth_power(utilization: float) -> None:
    """In a steady turn the gain's variance reaches the steady state of a scalar Kalman filter with
    a constant regressor phi, process noise q = (gain_process_noise + gain_limit_process_noise u^4) dt,
    measurement variance R and the return to 1 a = exp(-dt / trail_memory): the prior variance M
    solves phi^2 M^2 + (R (1 - a^2) - q phi^2) M - q R = 0 and the posterior is (M - q) / a^2 (the
    utilisation u set through front_force_limit)."""
    a_y = 3.0
    p = neutral(gain_process_noise=0.01, gain_limit_process_noise=1.0, trail_memory=1e5, model_time_constant=1e-6,
                accel_time_constant=1e-6)
    front_force = force_gain(p) * a_y * p.steering_ratio / p.model_trail
    p = dataclasses.replace(p, front_force_limit=front_force / utilization)
    f = ForceFusion(p)
    n = 20000
    model = force_gain(p) * a_y
    run(f, np.zeros(n), np.full(n, a_y), np.full(n, model))
    u = f.utilization()
    assert u == pytest.approx(utilization, rel=1e-9)
    phi2, r, a2 = f.phi_model ** 2, DO_NOISE_VARIANCE, math.exp(-2.0 * DT / 1e5)
    q = (0.01 + 1.0 * u ** 4) * DT
    b = r * (1.0 - a2) - q * phi2
    prior = (-b + math.sqrt(b * b + 4.0 * phi2 * q * r)) / (2.0 * phi2)
    assert f.gain_variance == pytest.approx((prior - q) / a2, rel=1e-9)


@pytest.mark.parametrize("offset", [0.1, 0.6, -0.8])
def test_an_offset_beyond_the_current_sensors_is_learned_less_that_offset(offset: float) -> None:
    p = neutral(current_offset=0.15, offset_memory=0.5, model_time_constant=1e-6, accel_time_constant=1e-6)
    dead = 0.15 * p.motor_to_rack_ratio * p.motor_torque_constant * p.steering_arm / p.steering_ratio
    f = ForceFusion(p)
    t = np.arange(8000) * DT
    a_y = 2.0 * np.sin(2 * math.pi * 0.7 * t)
    run(f, np.zeros(t.size), a_y, lag(force_gain(p) * a_y, p) + offset)
    assert f.offset_mean == pytest.approx(offset, abs=0.01)
    expected = 0.0 if abs(offset) <= dead else offset - math.copysign(dead, offset)
    assert f.offset == pytest.approx(expected, abs=0.01)
    assert (f.offset == 0.0) == (abs(offset) < dead)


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
    p = dataclasses.replace(P, grip_memory=0.5, grip_table="0.15:1.0, 0.6:0.99, 0.8:0.92, 0.95:0.7, 1:0.55")
    f = ForceFusion(p)
    torque = rho * force_gain(p) * a_y
    util = 0.0
    for _ in range(int(seconds / DT)):
        f.step(0.0, a_y, torque, DT, SPEED, torque / rho, MOVING)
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
        f.step(r, a, 0.0, DT, SPEED, 0.0, MOVING)
        got.append(f.specific_force)
    got = np.array(got)
    # without the compensation the reading is off by the roll terms: tens of percent
    assert np.max(np.abs(reading[2000:] - specific[2000:])) > 0.3 * np.max(np.abs(specific))
    assert np.max(np.abs(got[2000:] - specific[2000:])) < 0.01 * np.max(np.abs(specific))


def test_first_active_sample_is_the_model_and_standstill_stands_down() -> None:
    e = FusionEstimator()
    out = e.step(DT, 0.02, 20.0, 0.1, 2.0, 5.0, 0.0027)
    assert out.torque_fusion == pytest.approx(out.torque_model, rel=1e-12, abs=1e-12)
    assert out.torque_fusion != out.torque_do
    for _ in range(300):
        out = e.step(DT, 0.02, 20.0, 0.1, 2.0, 5.0, 0.0027)
    assert out.trail_ratio != 1.0 and out.torque_fusion != out.torque_do
    out = e.step(DT, 0.02, 0.5, 0.1, 2.0, 5.0, 0.0027)
    assert out.torque_fusion == out.torque_do and out.trail_ratio == 1.0 and out.front_grip_utilization == 0.0
    assert not e.force.started


def test_a_gap_restarts_the_smoothing_not_the_trail_and_gain() -> None:
    e = FusionEstimator()
    for _ in range(500):
        e.step(DT, 0.02, 20.0, 0.1, 2.0, 5.0, 0.0027)
    trail, gain, relaxed = e.force.grip_trail, e.force.gain, e.force.relaxed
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
    assert abs(e.force.grip_trail - trail) < 0.01 * trail and cmath.isfinite(held)
    assert abs(e.force.gain - gain) < 0.01 * gain and abs(e.force.relaxed - relaxed) < 0.1 * abs(relaxed)

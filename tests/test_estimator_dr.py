"""Dynamics reconstruction (sbw_estimator.dr) against analytic answers.

- steady-state turns of the linear bicycle model with C_f = C_r = k: (v, r) from A x + B δ = 0 solved by
  numpy, a_y = u r, torque (t / i_s) k α_f;
- the k_eq table against numpy.interp;
- each transition of the saturation logic (paper Fig. 4) on synthetic δ and a_y histories. The expected
  switching samples follow in closed form from the documented first-order rate filters: for an input
  whose difference quotient steps from s to s' at sample n0, the filtered rate is s' + (s - s') β^(n - n0),
  β = exp(-Δt / τ).

The parameters are explicit (not the calibrated defaults, which the calibration rewrites).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sbw_estimator.dr import DynamicsReconstruction, KeqTable, SaturationLogic
from sbw_estimator.params import EstimatorParameters

BASE = dict(keq_table="0:60000", total_trail=0.05, observer_bandwidth=40.0, process_noise_v=0.05,
            process_noise_r=0.005, measurement_noise=0.25, saturation_logic=True, derivative_time_constant=0.02,
            steer_rate_dead_band=0.005, lateral_jerk_dead_band=0.2, min_speed=2.0)
DT = 1e-3


def params(**changes) -> EstimatorParameters:
    return EstimatorParameters(**{**BASE, **changes})


def bicycle(p: EstimatorParameters, u: float, k: float) -> tuple[np.ndarray, np.ndarray]:
    """method.md's bicycle model with C_f = C_r = k: x = [v, r], ẋ = A x + B δ."""
    m, iz, a, b = p.mass, p.yaw_inertia, p.cg_to_front_axle, p.cg_to_rear_axle
    A = np.array([[-2 * k / (m * u), -(a * k - b * k) / (m * u) - u],
                  [-(a * k - b * k) / (iz * u), -(a * a * k + b * b * k) / (iz * u)]])
    return A, np.array([k / m, a * k / iz])


def steady_turn(p: EstimatorParameters, u: float, k: float, delta: float) -> tuple[float, float, float, float]:
    """(v, r, a_y, analytic torque) of the steady turn at speed u and steer angle δ."""
    A, B = bicycle(p, u, k)
    v, r = np.linalg.solve(A, -B * delta)
    alpha_f = delta - (v + p.cg_to_front_axle * r) / u
    return float(v), float(r), float(u * r), p.total_trail / p.steering_ratio * k * float(alpha_f)


# ---------------------------------------------------------------- steady state


@pytest.mark.parametrize("k", [40000.0, 60000.0, 135820.0])
@pytest.mark.parametrize("u", [2.5, 8.0, 20.0, 35.0])
@pytest.mark.parametrize("delta", [-0.03, 0.004, 0.025])
@pytest.mark.parametrize("logic", [True, False])
def test_steady_turn_torque_is_analytic(k: float, u: float, delta: float, logic: bool) -> None:
    p = params(keq_table=f"0:{k!r}", total_trail=0.043, saturation_logic=logic)
    v, r, ay, torque = steady_turn(p, u, k, delta)
    dr = DynamicsReconstruction(p)
    for _ in range(50):  # δ held: the saturation logic stays in channel 1
        rec = dr.reconstruct(delta, u, r, ay, DT)
        assert rec is not None
        assert rec.keq == k
        assert rec.delta_e == delta
        assert rec.v_over_u == pytest.approx(v / u, rel=1e-9, abs=1e-12)
        assert rec.alpha_f == pytest.approx(delta - (v + p.cg_to_front_axle * r) / u, rel=1e-9, abs=1e-12)
        assert abs(rec.torque - torque) <= 1e-9
    assert not dr.logic.saturated
    # a sanity check of the reference itself: ISO sign convention, a left turn resists with T > 0
    assert math.copysign(1.0, torque) == math.copysign(1.0, delta)


def test_below_min_speed_the_reconstruction_stands_down() -> None:
    p = params()
    dr = DynamicsReconstruction(p)
    for speed in (1.999, 1.0, 0.0, -0.5):
        assert dr.reconstruct(0.02, speed, 0.1, 1.0, DT) is None
    assert dr.reconstruct(0.02, p.min_speed, 0.1, 1.0, DT) is not None


# ---------------------------------------------------------------- k_eq table

TABLE_AY = [0.5, 2.0, 4.5, 7.0]
TABLE_K = [120000.0, 110000.0, 80000.0, 30000.0]


def test_keq_table_is_numpy_interp_of_abs_ay() -> None:
    table = KeqTable(", ".join(f"{a}:{k}" for a, k in zip(TABLE_AY, TABLE_K, strict=True)))
    ays = np.concatenate([np.linspace(-12.0, 12.0, 2401), TABLE_AY, np.negative(TABLE_AY), [0.0, 1e-12, 1e6]])
    got = np.array([table(float(a)) for a in ays])
    np.testing.assert_allclose(got, np.interp(np.abs(ays), TABLE_AY, TABLE_K), rtol=1e-13)
    # constant beyond the ends, linear between the points (the midpoints are the means)
    assert table(0.0) == table(0.49) == 120000.0
    assert table(7.0) == table(50.0) == table(-50.0) == 30000.0
    for i in range(3):
        mid = 0.5 * (TABLE_AY[i] + TABLE_AY[i + 1])
        assert table(mid) == pytest.approx(0.5 * (TABLE_K[i] + TABLE_K[i + 1]), rel=1e-13)


def test_keq_table_single_point_and_spaces() -> None:
    assert all(KeqTable("0:75000")(a) == 75000.0 for a in (-30.0, 0.0, 3.0, 30.0))
    table = KeqTable(" 0 : 100000 ,  5:50000 ")
    assert table(2.5) == pytest.approx(75000.0, rel=1e-13)


# ---------------------------------------------------------------- saturation logic (paper Fig. 4)

BETA = math.exp(-DT / BASE["derivative_time_constant"])
RATE_BAND = BASE["steer_rate_dead_band"]
JERK_BAND = BASE["lateral_jerk_dead_band"]
STEP = 1e-4  # rad per sample: a steer rate of 0.1 rad/s
GAIN = 80.0  # m/s2 per rad: a_y follows δ with this gain in the linear region


def run_logic(p: EstimatorParameters, deltas, ays) -> list[tuple[float, bool, float]]:
    logic = SaturationLogic(p)
    out = []
    for d, a in zip(deltas, ays, strict=True):
        de = logic.update(float(d), float(a), DT)
        out.append((de, logic.saturated, logic.delta_emax))
    return out


def first_sample(condition, start: int = 1) -> int:
    """Smallest m >= start with condition(m) true."""
    m = start
    while not condition(m):
        m += 1
    return m


def plateau_history(sign: float = 1.0, up: int = 600, hold: int = 300, down: int = 600):
    """δ ramps at ±0.1 rad/s from rest; a_y = GAIN δ until δ reaches the tire's limit at sample `up`, then flat
    while δ keeps rising for `hold` samples, then δ ramps back down for `down` samples (a_y leaves its plateau
    when δ comes back below the limit, and follows δ again)."""
    i = list(range(up + hold + 1)) + [up + hold - j for j in range(1, down + 1)]
    limit = up
    deltas = [sign * STEP * n for n in i]
    ays = [sign * GAIN * STEP * min(n, limit) for n in i]
    return deltas, ays


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_channel_1_to_2_when_ay_stops_following(sign: float) -> None:
    up = 600
    deltas, ays = plateau_history(sign, up=up)
    out = run_logic(params(), deltas, ays)
    # linear region (a_y follows, both filtered rates start from 0 with the same time constant): channel 1
    assert not any(s for _, s, _ in out[: up + 1])
    assert all(de == d for (de, _, _), d in zip(out[: up + 1], deltas, strict=False))
    # after the plateau starts the filtered jerk decays as j_up β^m; a_y counts as not following from the
    # first sample where it is <= the jerk dead band (the steer rate is ~0.1 rad/s, far outside its band)
    j_up = GAIN * STEP / DT * (1.0 - BETA**up)
    m = first_sample(lambda m: j_up * BETA**m <= JERK_BAND)
    assert abs(j_up * BETA**m - JERK_BAND) > 1e-6 and abs(j_up * BETA ** (m - 1) - JERK_BAND) > 1e-6
    n_sat = up + m
    assert [s for _, s, _ in out].index(True) == n_sat
    de, _, emax = out[n_sat]
    assert emax == deltas[n_sat] and de == deltas[n_sat]  # δ_emax := δ at the step the channel is entered


def test_channel_2_holds_delta_emax_while_saturated() -> None:
    up, hold = 600, 300
    deltas, ays = plateau_history(up=up, hold=hold)
    out = run_logic(params(), deltas, ays)
    n_sat = [s for _, s, _ in out].index(True)
    emax = deltas[n_sat]
    # δ keeps rising (then turns back) while a_y stays on its plateau: δ_e = δ_emax, unchanged
    stretch = out[n_sat: up + hold + 1 + 100]
    assert all(s and e == emax and de == emax for de, s, e in stretch)
    assert deltas[up + hold] > emax + 0.02  # δ really moved on


def test_channel_2_to_1_when_ay_follows_again() -> None:
    up, hold, down = 600, 300, 600
    deltas, ays = plateau_history(up=up, hold=hold, down=down)
    out = run_logic(params(), deltas, ays)
    # δ comes back to the limit at sample c (exactly: integer samples); from c + 1 on a_y falls with δ,
    # the jerk's difference quotient steps from 0 to -GAIN s; the steer rate has settled at -s (after 300
    # samples since the reversal), so the sign-weighted jerk is GAIN s (1 - β^m)
    c = up + 2 * hold
    assert deltas[c] == deltas[up]
    s = STEP / DT
    m = first_sample(lambda m: GAIN * s * (1.0 - BETA**m) > JERK_BAND)
    assert abs(GAIN * s * (1.0 - BETA**m) - JERK_BAND) > 1e-3
    n_lin = c + m
    sat = [x[1] for x in out]
    assert all(sat[c - 100: n_lin])  # held through the reversal and the way back along the plateau
    assert not any(sat[n_lin:])
    for n in range(n_lin, len(out)):
        de, _, emax = out[n]
        assert de == deltas[n] and emax == 0.0  # δ_e = δ again, δ_emax reset


def test_steer_rate_dead_band_holds_the_channel() -> None:
    p = params()
    # (a) channel 1, the handwheel creeps at 0.003 rad/s (inside the 0.005 rad/s band) with a_y flat:
    # no evidence, channel 1 stays
    creep = 3e-6  # rad per sample
    deltas = [creep * n for n in range(3000)]
    out = run_logic(p, deltas, [1.0] * 3000)
    assert not any(s for _, s, _ in out)
    assert all(de == d for (de, _, _), d in zip(out, deltas, strict=True))
    # (b) channel 2, then the handwheel stops: the rate decays as s β^m into the band while a_y is flat
    # (still not following), then a_y moves strongly both ways: channel 2 and δ_emax are held
    up = 600
    deltas, ays = plateau_history(up=up, hold=200, down=0)
    n_sat = [x[1] for x in run_logic(p, deltas, ays)].index(True)
    stop = len(deltas)
    s = STEP / DT
    m_in_band = first_sample(lambda m: s * BETA**m <= RATE_BAND)
    ay_flat = ays[-1]
    wait = m_in_band + 5
    deltas += [deltas[-1]] * (wait + 2000)
    ays += [ay_flat] * wait + [ay_flat + 0.01 * j for j in range(1000)]
    ays += [ay_flat + 10.0 - 0.01 * j for j in range(1000)]
    out = run_logic(p, deltas, ays)
    emax = deltas[n_sat]
    assert all(s and e == emax and de == emax for de, s, e in out[n_sat:])
    assert max(ays[stop:]) - min(ays[stop:]) > 5.0  # a_y did move (jerk ±10 m/s3, far outside its band)
    # (c) channel 2, the handwheel stops until its rate is inside the band (a_y flat), then creeps on at
    # 0.003 rad/s while a_y rises with it (jerk 2.4 m/s3, far outside its band): still held
    deltas, ays = plateau_history(up=up, hold=200, down=0)
    deltas += [deltas[-1]] * (m_in_band + 5)
    ays += [ays[-1]] * (m_in_band + 5)
    last, ay_last = deltas[-1], ays[-1]
    deltas += [last + creep * j for j in range(1, 2001)]
    ays += [ay_last + 10 * GAIN * creep * j for j in range(1, 2001)]
    out = run_logic(p, deltas, ays)
    assert all(s and e == emax and de == emax for de, s, e in out[n_sat:])


def test_saturation_logic_off_is_always_channel_1() -> None:
    p = params(saturation_logic=False)
    deltas, ays = plateau_history()
    rng = np.random.default_rng(3)
    deltas = list(np.asarray(deltas) + rng.normal(0.0, 1e-3, len(deltas)))
    out = run_logic(p, deltas, ays)
    assert all(not s and de == d for (de, s, _), d in zip(out, deltas, strict=True))
    # through the DR too: δ_e = δ in the plateau, where the logic would hold δ_emax
    dr = DynamicsReconstruction(p)
    recs = [dr.reconstruct(d, 20.0, 0.2, a, DT) for d, a in zip(deltas, ays, strict=True)]
    assert all(r.delta_e == d for r, d in zip(recs, deltas, strict=True))


def test_dr_uses_delta_emax_in_the_slip_angle_while_saturated() -> None:
    p = params()
    deltas, ays = plateau_history()
    dr = DynamicsReconstruction(p)
    a = p.cg_to_front_axle
    u, r = 20.0, 0.2
    for d, ay in zip(deltas, ays, strict=True):
        rec = dr.reconstruct(d, u, r, ay, DT)
        v_over_u = 0.5 * (d - (p.cg_to_front_axle - p.cg_to_rear_axle) * r / u - p.mass * ay / 60000.0)
        expected_de = dr.logic.delta_emax if dr.logic.saturated else d
        assert rec.delta_e == expected_de
        assert rec.alpha_f == pytest.approx(expected_de - v_over_u - a * r / u, rel=1e-12, abs=1e-15)
        assert rec.torque == pytest.approx(p.total_trail / p.steering_ratio * 60000.0 * rec.alpha_f, rel=1e-12)


@pytest.mark.xfail(strict=True, reason=(
    "saturation logic: a slow linear ramp steer at low speed is declared saturated. At u = 5 m/s the steady "
    "gain a_y/δ of the linear bicycle (k = 60000 N/rad) is 9.52 m/s2/rad, so a road-wheel rate of 0.01 rad/s "
    "(handwheel 8.9 deg/s) gives a lateral jerk of 0.095 m/s3 < lateral_jerk_dead_band = 0.2: 'not following', "
    "channel 2 from the first samples of the ramp (δ_emax = 1.4e-4 rad), and after 3 s T_dr = -5.22 N.m "
    "where the tire is linear and the truth is +0.556 N.m. The absolute jerk band does not scale with the "
    "vehicle's a_y/δ gain (below ~9 m/s any rate with |δ̇| < 0.2 / (a_y/δ) is 'saturated')."))
def test_slow_linear_ramp_at_low_speed_stays_in_channel_1() -> None:
    p = params()
    u, k = 5.0, 60000.0
    A, B = bicycle(p, u, k)
    x_per_rad = np.linalg.solve(A, -B)  # quasi-steady: the ramp is slow against the yaw dynamics
    dr = DynamicsReconstruction(p)
    saturated, errors = [], []
    for n in range(3200):
        d = 0.0 if n < 200 else 0.01 * (n - 200) * DT
        v, r = x_per_rad * d
        rec = dr.reconstruct(d, u, float(r), float(u * r), DT)
        saturated.append(dr.logic.saturated)
        errors.append(rec.torque - p.total_trail / p.steering_ratio * k * (d - (v + p.cg_to_front_axle * r) / u))
    assert not any(saturated)
    assert max(abs(e) for e in errors) < 1e-9


def test_front_force_is_bounded_by_the_table_limit() -> None:
    """Beyond the limit (a spin: large yaw rate and countersteer) k alpha_f of the linear model
    grows without bound; the DR bounds the front force by m b / L times the table's largest
    |a_y|, the most the axle carried in the circular test."""
    import dataclasses

    from sbw_estimator.dr import DynamicsReconstruction
    from sbw_estimator.params import EstimatorParameters

    p = dataclasses.replace(EstimatorParameters(), keq_table="0:100000, 7:20000", saturation_logic=False)
    dr = DynamicsReconstruction(p)
    limit = p.total_trail / p.steering_ratio * p.mass * p.cg_to_rear_axle / (p.cg_to_front_axle + p.cg_to_rear_axle) * 7
    for delta, r in ((-0.3, 1.2), (0.3, -1.2), (0.5, 0.0)):
        rec = dr.reconstruct(delta, 22.0, r, 4.0, 1e-3)
        assert abs(rec.torque) == pytest.approx(limit, rel=1e-12)
    rec = dr.reconstruct(0.01, 22.0, 0.05, 1.0, 1e-3)  # linear: untouched
    assert abs(rec.torque) < limit and rec.torque == pytest.approx(p.total_trail / p.steering_ratio * rec.keq
                                                                     * rec.alpha_f, rel=1e-15)

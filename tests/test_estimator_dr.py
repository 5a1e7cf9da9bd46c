"""Dynamics reconstruction (sbw_estimator.dr) against analytic answers.

- steady-state turns of the linear bicycle model with C_f = C_r = k: (v, r) from A x + B δ = 0 solved by
  numpy, a_y = u r, torque (t / i_s) k α_f;
- the k_eq table against numpy.interp;
- the rate filter (two cascaded first-order low passes, then a difference quotient) against
  scipy.signal.lfilter and, for a ramp, its closed form; its jerk noise from white a_y noise;
- each transition of the saturation logic (paper Fig. 4) on synthetic δ and a_y histories. The expected
  switching samples come from an independent reference: the smoothed steer rate and jerk by lfilter, the
  linear gain G(u) = a_y/δ of the bicycle by numpy.linalg.solve, and the documented rules applied to them
  (no evidence inside the dead bands; following if sign(δ̇) ȧ_y > follow_fraction G |δ̇|; channel 2 after
  saturation_dwell_time of unbroken not-following, δ_emax the δ of its first sample). Every decision of the
  reference is checked to be clear of its threshold, so round-off cannot move a switching sample;
- the DR's δ_e in both the lateral equation and the slip angle, against the formulas written out.

The parameters are explicit (not the calibrated defaults, which the calibration rewrites); the vehicle's
are the data sheet's. Every random draw is seeded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.signal import lfilter, lfilter_zi

from sbw_estimator.dr import DynamicsReconstruction, KeqTable, SaturationLogic, _RateFilter
from sbw_estimator.params import EstimatorParameters

BASE = dict(keq_table="0:60000", total_trail=0.05, observer_bandwidth=40.0, process_noise_v=0.05,
            process_noise_r=0.005, measurement_noise=0.25, saturation_logic=True, derivative_time_constant=0.05,
            steer_rate_dead_band=0.005, lateral_jerk_dead_band=0.3, follow_fraction=0.25,
            saturation_dwell_time=0.3, min_speed=2.0)
DT = 1e-3


def params(**changes) -> EstimatorParameters:
    return EstimatorParameters(**{**BASE, **changes})


def bicycle(p: EstimatorParameters, u: float, k: float) -> tuple[np.ndarray, np.ndarray]:
    """docs/method.md's bicycle model with C_f = C_r = k: x = [v, r], ẋ = A x + B δ."""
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

TAU = BASE["derivative_time_constant"]
RATE_BAND = BASE["steer_rate_dead_band"]
JERK_BAND = BASE["lateral_jerk_dead_band"]
K0 = 60000.0  # N/rad, BASE's one-point table
U = 20.0  # m/s
SLOPE = 1e-4  # rad per sample: a steer rate of 0.1 rad/s
LIMIT = 0.06  # rad: in the plateau histories a_y stops following δ beyond ±LIMIT
MARGIN = 1e-9  # the reference's decisions must be this far from their thresholds (round-off is ~1e-13)


def dwell_samples(seconds: float) -> int:
    """Samples of Δt until the accumulated dwell k Δt reaches ``seconds`` (at least the one sample)."""
    return max(1, math.ceil(seconds / DT - 1e-9))


DWELL = dwell_samples(BASE["saturation_dwell_time"])  # 300


def smoothed_rate(x, tau: float = TAU) -> np.ndarray:
    """The documented _RateFilter, independently: two first-order stages ``s = β s + (1 - β) x`` by
    scipy.signal.lfilter, each started at rest at the first sample (zi = lfilter_zi x[0]: its output at
    sample 0 is x[0]), then the difference quotient of the second stage; at sample 0 the (initial) rate 0."""
    x = np.asarray(x, dtype=float)
    beta = math.exp(-DT / tau)
    b, a = [1.0 - beta], [1.0, -beta]
    zi = lfilter_zi(b, a)
    s1, _ = lfilter(b, a, x, zi=zi * x[0])
    s2, _ = lfilter(b, a, s1, zi=zi * s1[0])
    return np.concatenate([[0.0], np.diff(s2) / DT])


def steady_gain(p: EstimatorParameters, u: float, k: float = K0) -> float:
    """a_y/δ of the linear bicycle (C_f = C_r = k) in a steady turn, by numpy.linalg.solve: the G(u) the
    logic's expected jerk G |δ̇| is built on (for an understeering vehicle, as BASE's)."""
    A, B = bicycle(p, u, k)
    _, r = np.linalg.solve(A, -B)
    return float(u * r)


@dataclass(frozen=True)
class Evidence:
    """What the documented rules see at each sample (computed by the reference, not the code)."""

    rate: np.ndarray  # smoothed δ̇, rad/s
    jerk: np.ndarray  # smoothed ȧ_y, m/s3
    expected: np.ndarray  # G(u) |δ̇|, m/s3
    evidence: np.ndarray  # |δ̇| > steer_rate_dead_band and G |δ̇| > lateral_jerk_dead_band
    would_follow: np.ndarray  # sign(δ̇) ȧ_y > follow_fraction G |δ̇| (dead bands aside)
    following: np.ndarray  # evidence and would_follow
    not_following: np.ndarray  # evidence and not would_follow


def reference(p: EstimatorParameters, deltas, ays, speeds=U) -> Evidence:
    rate = smoothed_rate(deltas, p.derivative_time_constant)
    jerk = smoothed_rate(ays, p.derivative_time_constant)
    speeds = np.broadcast_to(np.asarray(speeds, dtype=float), rate.shape)
    gains = {u: steady_gain(p, u, KeqTable(p.keq_table).k[0]) for u in set(speeds.tolist())}
    expected = np.array([gains[u] for u in speeds.tolist()]) * np.abs(rate)
    signed = np.copysign(1.0, rate) * jerk
    evidence = (np.abs(rate) > p.steer_rate_dead_band) & (expected > p.lateral_jerk_dead_band)
    threshold = np.maximum(p.follow_fraction * expected, p.lateral_jerk_dead_band)  # a jerk beyond its noise too
    would_follow = signed > threshold
    # every decision clear of round-off, so that the code (same recurrences, other arithmetic) must agree
    assert np.all(np.abs(np.abs(rate) - p.steer_rate_dead_band) > MARGIN)
    assert np.all(np.abs(expected - p.lateral_jerk_dead_band) > MARGIN)
    assert np.all(np.abs(signed - threshold)[evidence] > MARGIN)
    return Evidence(rate, jerk, expected, evidence, would_follow, evidence & would_follow, evidence & ~would_follow)


def first(mask, start: int = 0) -> int:
    """Smallest n >= start with mask[n] true."""
    hits = np.flatnonzero(np.asarray(mask)[start:])
    assert hits.size, "the history never gets there"
    return start + int(hits[0])


def dwell_entry(ref: Evidence, samples: int = DWELL, start: int = 0) -> tuple[int, int]:
    """The documented 1 -> 2 rule from sample ``start`` on (in channel 1): the not-following samples are
    counted, a following sample resets the count, no-evidence samples do neither; (first sample of the
    run, sample at which the count reaches ``samples``): δ_emax is δ at the first, channel 2 from the second."""
    count, n0 = 0, None
    for n in range(start, len(ref.rate)):
        if ref.following[n]:
            count = 0
        elif ref.not_following[n]:
            if count == 0:
                n0 = n
            count += 1
            if count == samples:
                return n0, n
    raise AssertionError("the history never enters channel 2")


def dwell_counts(ref: Evidence) -> list[int]:
    """Not-following samples between following samples (each would-be dwell, in samples)."""
    counts, count = [], 0
    for f, nf in zip(ref.following, ref.not_following, strict=True):
        if f and count:
            counts.append(count)
            count = 0
        elif nf:
            count += 1
    return counts + ([count] if count else [])


def ramp(*knots: tuple[int, float]) -> np.ndarray:
    """δ per sample from 0 to the last knot (sample, rad), linear between the knots."""
    n, d = zip(*knots, strict=True)
    return np.interp(np.arange(n[-1] + 1), n, d)


def run_logic(p: EstimatorParameters, deltas, ays, speeds=U) -> list[tuple[float, bool, float]]:
    """(δ_e, saturated, δ_emax) per sample of a fresh SaturationLogic."""
    logic = SaturationLogic(p)
    speeds = np.broadcast_to(np.asarray(speeds, dtype=float), np.shape(deltas))
    out = []
    for d, a, u in zip(deltas, ays, speeds, strict=True):
        de = logic.update(float(d), float(a), DT, float(u))
        out.append((de, logic.saturated, logic.delta_emax))
    return out


def channels(out) -> np.ndarray:
    return np.array([s for _, s, _ in out])


def plateau_history(sign: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """δ ramps at 0.1 rad/s from rest to 0.12 rad (sample 1200), then back at 0.1 rad/s to -0.12 rad (sample
    3600); a_y = G(U) clip(δ, ±LIMIT): it follows δ up to the limit (sample 600), stays flat while δ steers on
    and back, follows δ down from sample 1800, and is flat again below -LIMIT (from sample 3000)."""
    deltas = sign * ramp((0, 0.0), (1200, 1200 * SLOPE), (3600, -1200 * SLOPE))
    return deltas, steady_gain(params(), U) * np.clip(deltas, -LIMIT, LIMIT)


def test_rate_filter_is_the_documented_two_stage_low_pass() -> None:
    """_RateFilter against the lfilter cascade (random input, a restart) and, for a ramp from rest, against
    the closed form of the critically damped discrete filter: rate_n = s (1 - β^n - n (1 - β) β^n)."""
    beta = math.exp(-DT / TAU)
    rng = np.random.default_rng(11)
    x = np.cumsum(rng.normal(0.0, 1e-3, 2000)) + 0.3
    f = _RateFilter(TAU)
    got = [f.update(float(v), DT) for v in x[:1200]]
    f.restart()
    got += [f.update(float(v), DT) for v in x[1200:]]
    want = np.concatenate([smoothed_rate(x[:1200]), smoothed_rate(x[1200:])])
    want[1200] = want[1199]  # after restart() the first sample starts the smoothing anew and holds the rate
    assert got[0] == 0.0 and got[1200] == got[1199]
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    s, n = 0.1, np.arange(1500)
    f = _RateFilter(TAU)
    got = np.array([f.update(float(s * k * DT), DT) for k in n])
    closed = s * (1.0 - beta**n - n * (1.0 - beta) * beta**n)
    np.testing.assert_allclose(got, closed, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(smoothed_rate(s * n * DT), closed, rtol=1e-9, atol=1e-13)  # the reference too


def test_rate_filter_jerk_noise_is_as_documented() -> None:
    """The _RateFilter docstring: white a_y noise of 0.06 m/s2 at 1 kHz leaves 0.085 m/s3 (std) of jerk at
    tau = 0.05 s (analytically 0.06 sqrt(sum h_n^2) = 0.0848, h the impulse response of filter and quotient)."""
    assert TAU == 0.05
    impulse = smoothed_rate(np.r_[0.0, 1.0, np.zeros(20000)])[1:]
    assert 0.06 * math.sqrt(float(np.sum(impulse**2))) == pytest.approx(0.085, rel=0.01)
    noise = np.random.default_rng(2024).normal(0.0, 0.06, 100_000)
    f = _RateFilter(TAU)
    jerk = np.array([f.update(float(a), DT) for a in noise])
    assert float(np.std(jerk[1000:])) == pytest.approx(0.085, rel=0.2)


@pytest.mark.parametrize("k", [40000.0, 60000.0, 135820.0])
@pytest.mark.parametrize("u", [2.5, 5.0, 20.0, 35.0])
def test_linear_gain_is_the_steady_gain_of_the_linear_bicycle(k: float, u: float) -> None:
    p = params(keq_table=f"0:{k!r}, 6:{k / 3!r}")  # the table's first k_eq is the linear tire's
    assert SaturationLogic(p).linear_gain(u) == pytest.approx(steady_gain(p, u, k), rel=1e-12)
    # an oversteering vehicle (a > b): K < 0 is clamped to 0, G = u^2 / L (the neutral-steer gain)
    a, b = p.cg_to_rear_axle, p.cg_to_front_axle
    over = params(keq_table=f"0:{k!r}", cg_to_front_axle=a, cg_to_rear_axle=b)
    assert SaturationLogic(over).linear_gain(u) == pytest.approx(u * u / (a + b), rel=1e-12)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_channel_1_to_2_after_the_dwell_when_ay_stops_following(sign: float) -> None:
    p = params()
    deltas, ays = plateau_history(sign)
    ref = reference(p, deltas, ays)
    assert not ref.not_following[:601].any()  # the linear region: a_y follows (or no evidence at the start)
    n0, n_sat = dwell_entry(ref)
    assert 600 < n0 and n_sat == n0 + DWELL - 1 and ref.not_following[n0: n_sat + 1].all()
    out = run_logic(p, deltas, ays)
    sat = channels(out)
    assert not sat[:n_sat].any() and sat[n_sat]
    assert all(de == d for (de, _, _), d in zip(out[:n_sat], deltas, strict=False))
    de, _, emax = out[n_sat]
    assert emax == deltas[n0] and de == deltas[n0]  # δ_emax: δ at the first sample of the dwell
    assert abs(deltas[n_sat] - deltas[n0]) > 0.025  # not δ at entry: δ moved on 0.1 rad/s x 0.3 s


def test_channel_2_holds_delta_emax_while_saturated() -> None:
    p = params()
    deltas, ays = plateau_history()
    ref = reference(p, deltas, ays)
    n0, n_sat = dwell_entry(ref)
    n_lin = first(ref.following, n_sat)
    assert n_lin > 1800  # only once a_y leaves its plateau (δ back at the limit at sample 1800)
    held = slice(n_sat, n_lin)
    # the stretch has a_y flat while δ steers on, the reversal (no evidence) and δ steering back
    assert (ref.not_following[held] & (ref.rate[held] > 0)).sum() > 100
    assert (~ref.evidence[held]).any()
    assert (ref.not_following[held] & (ref.rate[held] < 0)).sum() > 100
    out = run_logic(p, deltas, ays)
    assert all(s and e == deltas[n0] and de == deltas[n0] for de, s, e in out[held])
    assert deltas.max() > deltas[n0] + 0.04  # δ really moved on


def test_channel_2_to_1_when_ay_follows_again_and_the_dwell_starts_anew() -> None:
    p = params()
    deltas, ays = plateau_history()
    ref = reference(p, deltas, ays)
    _, n_sat = dwell_entry(ref)
    n_lin = first(ref.following, n_sat)
    # back in channel 1 the dwell starts from zero: the plateau below -LIMIT needs its own 0.3 s
    n0b, n_sat2 = dwell_entry(ref, start=n_lin)
    assert n0b > 3000 and n_sat2 == n0b + DWELL - 1 < len(deltas)
    out = run_logic(p, deltas, ays)
    sat = channels(out)
    assert sat[n_sat:n_lin].all() and not sat[n_lin:n_sat2].any() and sat[n_sat2:].all()
    for n in range(n_lin, n_sat2):
        de, _, emax = out[n]
        assert de == deltas[n] and emax == 0.0  # δ_e = δ again, δ_emax reset
    assert out[n_sat2][0] == out[n_sat2][2] == deltas[n0b] < -LIMIT


def test_phase_lag_shorter_than_the_dwell_stays_in_channel_1() -> None:
    """a_y = G δ delayed by 0.1 s on a triangle steer (reversals at 1 s and 3 s): after each reversal a_y
    trails the steering (the paper's δ̇ ȧ_y <= 0) for less than the dwell: channel 1 throughout. The
    not-following stretches add up to more than the dwell, so the dwell must restart at each following."""
    p = params()
    deltas = ramp((0, 0.0), (1000, 0.1), (3000, -0.1), (5000, 0.1))
    ays = steady_gain(p, U) * np.concatenate([np.zeros(100), deltas[:-100]])
    ref = reference(p, deltas, ays)
    counts = dwell_counts(ref)
    assert len(counts) == 3 and all(60 < c < DWELL for c in counts) and sum(counts) > DWELL
    out = run_logic(p, deltas, ays)
    assert not channels(out).any()
    assert all(de == d and e == 0.0 for (de, _, e), d in zip(out, deltas, strict=True))


@pytest.mark.parametrize("dwell", [0.0, 0.05])
def test_phase_lag_longer_than_a_short_dwell_enters_channel_2(dwell: float) -> None:
    """The same history with a dwell of 0 (the paper's test alone) or 0.05 s: channel 2 at the sample the
    documented rule gives, δ_emax the δ of the first not-following sample."""
    p = params(saturation_dwell_time=dwell)
    deltas = ramp((0, 0.0), (1000, 0.1), (3000, -0.1), (5000, 0.1))
    ays = steady_gain(p, U) * np.concatenate([np.zeros(100), deltas[:-100]])
    n0, n_sat = dwell_entry(reference(p, deltas, ays), dwell_samples(dwell))
    assert n_sat - n0 + 1 == dwell_samples(dwell)  # an unbroken run of not-following samples
    out = run_logic(p, deltas, ays)
    sat = channels(out)
    assert not sat[:n_sat].any() and sat[n_sat]
    assert out[n_sat][0] == out[n_sat][2] == deltas[n0]


def test_steer_rate_dead_band_holds_channel_1() -> None:
    """The handwheel creeps at 0.003 rad/s (inside the 0.005 rad/s band) with a_y flat for 3 s: no evidence,
    channel 1. Only the steer-rate band holds it: G |δ̇| = 0.36 m/s3 is above the jerk band."""
    p = params()
    deltas = ramp((0, 0.0), (3000, 3000 * 3e-6))
    ays = np.ones_like(deltas)
    ref = reference(p, deltas, ays)
    assert not ref.evidence.any() and np.all(np.abs(ref.rate) <= RATE_BAND)
    assert (ref.expected > JERK_BAND).sum() > 2 * DWELL and not ref.would_follow.any()
    out = run_logic(p, deltas, ays)
    assert all(not s and de == d for (de, s, _), d in zip(out, deltas, strict=True))


def test_steer_rate_dead_band_holds_channel_2() -> None:
    """Channel 2, then the handwheel slows to a creep of 0.003 rad/s (inside the band) while a_y is flat; once
    the smoothed rate is in the band a_y moves strongly both ways (±10 m/s3; rising it would count as
    following): channel 2 and δ_emax are held. G |δ̇| = 0.36 m/s3 stays above the jerk band: the steer-rate
    band alone holds the channel."""
    p = params()
    creep = 3e-6  # rad per sample
    deltas = ramp((0, 0.0), (1200, 1200 * SLOPE), (5200, 1200 * SLOPE + 4000 * creep))
    quiet = first(np.abs(smoothed_rate(deltas)) <= RATE_BAND, 1200) + 5
    ays = steady_gain(p, U) * np.clip(deltas, -LIMIT, LIMIT)
    moves = np.concatenate([0.01 * np.arange(1000), 10.0 - 0.01 * np.arange(1000)])
    ays[quiet: quiet + 2000] += moves
    ays[quiet + 2000:] += moves[-1]
    ref = reference(p, deltas, ays)
    n0, n_sat = dwell_entry(ref)
    assert n_sat < 1200 < quiet < 1700
    assert np.all(np.abs(ref.rate[quiet:]) <= RATE_BAND) and np.all(ref.expected[quiet:] > JERK_BAND)
    assert ref.would_follow[quiet:].sum() > DWELL and (ref.jerk[quiet:] < -5.0).sum() > DWELL
    out = run_logic(p, deltas, ays)
    assert all(s and e == deltas[n0] and de == deltas[n0] for de, s, e in out[n_sat:])


def test_expected_jerk_dead_band_holds_channel_1() -> None:
    """At 5 m/s (G = 9.5 m/s2/rad) a steer ramp of 0.02 rad/s from rest with a_y flat for 3 s: the steering
    moves (|δ̇| above its band), but what a_y would do, G |δ̇| = 0.19 m/s3, is inside the jerk band: no
    evidence, channel 1 (not 'a_y does not follow')."""
    p = params()
    u = 5.0
    deltas = ramp((0, 0.0), (3000, 3000 * 2e-5))
    ays = np.zeros_like(deltas)
    ref = reference(p, deltas, ays, u)
    assert not ref.evidence.any() and np.all(ref.expected <= JERK_BAND)
    assert (np.abs(ref.rate) > RATE_BAND).sum() > 2 * DWELL and not ref.would_follow.any()
    out = run_logic(p, deltas, ays, u)
    assert all(not s and de == d for (de, s, _), d in zip(out, deltas, strict=True))


def test_expected_jerk_dead_band_holds_channel_2() -> None:
    """At 5 m/s: channel 2 from a plateau of a_y while δ ramps at 0.1 rad/s (G |δ̇| = 0.95 m/s3, evidence),
    then the steering slows to 0.02 rad/s (G |δ̇| = 0.19 m/s3, inside the jerk band, |δ̇| outside its own)
    and a_y rises at 1 m/s3 (it would count as following): channel 2 and δ_emax are held."""
    p = params()
    u = 5.0
    deltas = ramp((0, 0.0), (1200, 1200 * SLOPE), (4200, 1200 * SLOPE + 3000 * 2e-5))
    quiet = first(steady_gain(p, u) * np.abs(smoothed_rate(deltas)) <= JERK_BAND, 1200) + 5
    ays = steady_gain(p, u) * np.clip(deltas, -LIMIT, LIMIT)
    ays[quiet:] += 1e-3 * np.arange(len(deltas) - quiet)
    ref = reference(p, deltas, ays, u)
    n0, n_sat = dwell_entry(ref)
    assert not ref.not_following[:601].any() and n_sat < 1200 < quiet < 1700
    assert np.all(ref.expected[quiet:] <= JERK_BAND) and np.all(np.abs(ref.rate[quiet:]) > RATE_BAND)
    assert ref.would_follow[quiet:].sum() > 2 * DWELL
    out = run_logic(p, deltas, ays, u)
    assert all(s and e == deltas[n0] and de == deltas[n0] for de, s, e in out[n_sat:])


def test_slow_linear_ramp_at_low_speed_stays_in_channel_1() -> None:
    """A slow linear ramp steer at low speed is not saturation. At u = 5 m/s the linear bicycle's a_y/δ is
    9.52 m/s2/rad, so a road-wheel rate of 0.01 rad/s (handwheel 8.9 deg/s) moves a_y at 0.095 m/s3. The
    logic compares it with G |δ̇| (no evidence here: the expected 0.095 m/s3 is inside the 0.3 m/s3 band, so
    the channel holds; a_y does follow fully): channel 1 throughout, and T_dr is the analytic torque. With an
    absolute band of
    0.2 m/s3 on the jerk itself (the logic before the gain scaling: 'following' iff sign(δ̇) ȧ_y > 0.2) this
    test fails: a_y does not 'follow' for ~3 s, far longer than the 0.3 s dwell (checked below), and
    T_dr went to -5.22 N.m where the truth is +0.556 N.m."""
    p = params()
    u, k = 5.0, 60000.0
    A, B = bicycle(p, u, k)
    x_per_rad = np.linalg.solve(A, -B)  # quasi-steady: the ramp is slow against the yaw dynamics
    deltas = np.array([0.0 if n < 200 else 0.01 * (n - 200) * DT for n in range(3200)])
    dr = DynamicsReconstruction(p)
    saturated, errors, ays = [], [], []
    for d in deltas:
        v, r = x_per_rad * d
        ays.append(float(u * r))
        rec = dr.reconstruct(float(d), u, float(r), float(u * r), DT)
        saturated.append(dr.logic.saturated)
        errors.append(rec.torque - p.total_trail / p.steering_ratio * k * (d - (v + p.cg_to_front_axle * r) / u))
    assert not any(saturated)
    assert max(abs(e) for e in errors) < 1e-9
    # the test is meaningful: the absolute-band rule would see 'not following' for > 2.5 s without a break
    ref = reference(p, deltas, ays, u)
    old_not_following = (np.abs(ref.rate) > RATE_BAND) & (np.copysign(1.0, ref.rate) * ref.jerk <= 0.2)
    assert old_not_following[400:].all() and old_not_following.sum() > 2500
    assert not ref.evidence.any()  # the gain-scaled rule: no evidence either way, the channel holds


def test_saturation_logic_off_is_always_channel_1() -> None:
    p = params(saturation_logic=False)
    deltas, ays = plateau_history()
    rng = np.random.default_rng(3)
    deltas = deltas + rng.normal(0.0, 2e-5, len(deltas))
    ays = ays + rng.normal(0.0, 0.06, len(ays))
    out = run_logic(p, deltas, ays)
    assert all(not s and de == d for (de, s, _), d in zip(out, deltas, strict=True))
    # through the DR too: δ_e = δ in the plateau, where the logic on holds δ_emax
    dr = DynamicsReconstruction(p)
    recs = [dr.reconstruct(float(d), U, a / U, float(a), DT) for d, a in zip(deltas, ays, strict=True)]
    assert all(r.delta_e == d for r, d in zip(recs, deltas, strict=True))
    assert channels(run_logic(params(), deltas, ays)).any()  # the same history does saturate with the logic on


def test_dr_uses_delta_e_in_both_equations_while_saturated() -> None:
    """docs/method.md with δ_e from the switching samples of the documented rules (plateau_history, a turn with
    r = a_y / u): v/u = (δ_e - (a - b) r/u - m a_y / k) / 2, α_f = δ_e - v/u - a r/u, T = (t / i_s) k α_f.
    While saturated on the plateau α_f is the slip at the onset of the dwell (and > 0)."""
    p = params()
    a, b, m, k = p.cg_to_front_axle, p.cg_to_rear_axle, p.mass, K0
    deltas, ays = plateau_history()
    ref = reference(p, deltas, ays)
    n0, n_sat = dwell_entry(ref)
    n_lin = first(ref.following, n_sat)
    n0b, n_sat2 = dwell_entry(ref, start=n_lin)
    delta_e = deltas.copy()
    delta_e[n_sat:n_lin] = deltas[n0]
    delta_e[n_sat2:] = deltas[n0b]
    assert np.abs(deltas - delta_e).max() > 0.04  # δ and δ_e far apart: the formulas tell which one is used
    dr = DynamicsReconstruction(p)
    alpha = []
    for d, de, ay in zip(deltas, delta_e, ays, strict=True):
        r = ay / U
        rec = dr.reconstruct(float(d), U, float(r), float(ay), DT)
        v_over_u = 0.5 * (de - (a - b) * r / U - m * ay / k)
        alpha_f = de - v_over_u - a * r / U
        assert rec.delta_e == de
        assert rec.v_over_u == pytest.approx(v_over_u, rel=1e-12, abs=1e-15)
        assert rec.alpha_f == pytest.approx(alpha_f, rel=1e-12, abs=1e-15)
        assert rec.torque == pytest.approx(p.total_trail / p.steering_ratio * k * alpha_f, rel=1e-12, abs=1e-12)
        alpha.append(rec.alpha_f)
    on_plateau = np.asarray(alpha[n_sat:1800])  # saturated, a_y flat at G LIMIT
    assert on_plateau == pytest.approx(alpha[n0], rel=1e-12) and alpha[n0] > 0.0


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


def test_channel_2_holds_when_the_handwheel_comes_to_rest_in_a_saturated_turn() -> None:
    """δ ramps at 0.1 rad/s into a plateau of a_y (channel 2 after the dwell), then stops at 0.12 rad and
    stays for 3 s while a_y stays on its plateau, with the data-sheet sensor noise on it (0.06 m/s2 white,
    three seeds). The paper's test, δ̇ ȧ_y <= 0, holds at δ̇ = 0: channel 2 and δ_emax stay to the end. A
    'following' test without the noise floor (sign(δ̇) ȧ_y > follow_fraction G |δ̇| alone) left channel 2
    on noise while the smoothed steer rate decayed (seen in the low-mu ramp of scenarios/evaluation)."""
    p = params()
    u = 8.0  # m/s: a low gain G(u), so the old threshold falls into the noise while the rate decays
    deltas = ramp((0, 0.0), (1200, 1200 * SLOPE), (4200, 1200 * SLOPE))
    clean = steady_gain(p, u) * np.clip(deltas, -LIMIT, LIMIT)
    rate = smoothed_rate(deltas, p.derivative_time_constant)
    expected = steady_gain(p, u, KeqTable(p.keq_table).k[0]) * np.abs(rate)
    evidence = (np.abs(rate) > p.steer_rate_dead_band) & (expected > p.lateral_jerk_dead_band)
    old_exits = 0
    for seed in (5, 6, 7):
        ays = clean + np.random.default_rng(seed).normal(0.0, 0.06, len(deltas))
        out = run_logic(p, deltas, ays, u)
        sat = channels(out)
        n_sat = int(np.flatnonzero(sat)[0])
        assert 600 < n_sat < 1200
        emax = out[n_sat][2]
        assert sat[n_sat:].all() and all(e == emax and de == emax for de, _, e in out[n_sat:]), seed
        jerk = smoothed_rate(ays, p.derivative_time_constant)
        old_follow = evidence & (np.copysign(1.0, rate) * jerk > p.follow_fraction * expected)
        old_exits += int(old_follow[1200:].any())
    assert old_exits >= 2  # the noise does pass the old criterion after the stop: the test can fail

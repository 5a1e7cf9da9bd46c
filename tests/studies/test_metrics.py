"""sim_harness.studies.metrics against analytic answers and, for the lag, against scipy.signal."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from sim_harness.studies.metrics import (
    LagUndefinedError,
    amplitude_error,
    evaluate,
    lag,
    lag_percent_of_period,
    max_error,
    reduction_percent,
    rmse,
)

DELAY = 0.0373  # s


def sine(t: np.ndarray, frequency: float, amplitude: float = 1.0, delay: float = 0.0) -> np.ndarray:
    return amplitude * np.sin(2.0 * np.pi * frequency * (t - delay))


def grid(rate_hz: float, duration: float = 10.0) -> np.ndarray:
    """``duration`` s sampled at ``rate_hz``, last sample excluded (whole periods of a sine)."""
    return np.arange(round(duration * rate_hz)) / rate_hz


# --- lag ----------------------------------------------------------------------------------

@pytest.mark.parametrize(("rate_hz", "tolerance"), [(1000.0, 0.5e-3), (100.0, 1e-3)])
@pytest.mark.parametrize("frequency", [1.0, 1.5, 2.0])
def test_lag_of_a_delayed_sine(rate_hz, tolerance, frequency):
    t = grid(rate_hz)
    truth = sine(t, frequency, amplitude=3.0)
    est = sine(t, frequency, amplitude=3.0, delay=DELAY)
    found = lag(t, est, truth, max_lag=0.2)  # below half the period of 2 Hz
    assert abs(found - DELAY) < tolerance
    assert abs(lag(t, truth, est, max_lag=0.2) + DELAY) < tolerance  # a leading estimate: negative


def test_sub_sample_refinement_beats_the_sample_grid():
    t = grid(100.0)  # 10 ms samples: 37.3 ms is 3.73 samples
    found = lag(t, sine(t, 1.0, delay=DELAY), sine(t, 1.0))
    assert abs(found - DELAY) < 0.1e-3 and abs(found - 0.04) > 2e-3


def test_lag_ignores_offset_and_scale():
    t = grid(1000.0)
    truth = sine(t, 1.5)
    assert abs(lag(t, 0.6 * sine(t, 1.5, delay=DELAY) + 4.0, truth, max_lag=0.3) - DELAY) < 0.5e-3
    assert lag(t, truth + 2.0, truth) == pytest.approx(0.0, abs=1e-12)


def _scipy_lag(est: np.ndarray, truth: np.ndarray, dt: float, max_lag: float = 0.5) -> tuple[int, float]:
    """Independent: scipy's cross-correlation of the truth with the estimate's middle part (all
    but ``max_lag`` at each end) in "valid" mode, so that every lag sums over the same number of
    samples. Returns the peak lag (samples, positive: the estimate lags) and that refined by a
    parabola through the peak and its neighbours (s)."""
    k = round(max_lag / dt)
    middle = est[k: est.size - k]
    c = signal.correlate(truth - truth.mean(), middle - middle.mean(), mode="valid")
    shifts = k - signal.correlation_lags(truth.size, middle.size, mode="valid")  # est[n] ~ truth[n - shift]
    i = int(np.argmax(c))
    left, mid, right = c[i - 1], c[i], c[i + 1]
    # shifts run backwards along c: the parabola's vertex offset changes sign
    return int(shifts[i]), (shifts[i] - 0.5 * (left - right) / (left - 2 * mid + right)) * dt


@pytest.mark.parametrize("delay_samples", [0, 7, 23, -11])
def test_lag_matches_scipy_correlate_on_filtered_noise(delay_samples):
    rng = np.random.default_rng(20240607)
    dt = 1e-3
    x = signal.lfilter([1.0], [1.0, -0.97], rng.standard_normal(6000))  # a smooth random signal
    truth = x[100:5100]
    est = x[100 - delay_samples: 5100 - delay_samples]  # est[n] = truth[n - delay]
    t = np.arange(truth.size) * dt
    whole, refined = _scipy_lag(est, truth, dt)
    assert whole == delay_samples
    found = lag(t, est, truth)
    assert found == pytest.approx(delay_samples * dt, abs=0.05 * dt)
    assert found == pytest.approx(refined, abs=0.05 * dt)


def test_lag_matches_scipy_on_the_delayed_sine():
    t = grid(1000.0)
    est, truth = sine(t, 1.0, delay=DELAY), sine(t, 1.0)
    whole, refined = _scipy_lag(est, truth, 1e-3)
    assert whole == 37
    assert lag(t, est, truth) == pytest.approx(refined, abs=2e-6)


def test_lag_needs_uniform_sampling():
    t = grid(1000.0, 2.0)
    t[500:] += 0.5e-3
    with pytest.raises(ValueError, match="uniform sampling"):
        lag(t, sine(t, 1.0, delay=DELAY), sine(t, 1.0))


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"max_lag": 1e-4}, r"max_lag = 0.0001 s: allowed \[0.001, inf\) s"),
    ({"max_lag": 1.5}, "max_lag = 1.5 s: allowed up to half the window"),
    ({"max_lag": 0.02}, "edge of the searched range"),  # the true lag, 37.3 ms, is outside
])
def test_lag_rejects_a_search_range_that_cannot_hold_the_answer(kwargs, match):
    t = grid(1000.0, 2.0)
    with pytest.raises(ValueError, match=match):
        lag(t, sine(t, 1.0, delay=DELAY), sine(t, 1.0), **kwargs)


def test_lag_of_a_constant_estimate_is_an_error():
    t = grid(100.0)
    with pytest.raises(ValueError, match="est is constant"):
        lag(t, np.zeros_like(t), sine(t, 1.0))


def test_lag_percent_of_period():
    assert lag_percent_of_period(DELAY, 2.0) == pytest.approx(7.46, rel=1e-12)
    with pytest.raises(ValueError, match=r"frequency_hz = 0.0 Hz: allowed \(0, inf\) Hz"):
        lag_percent_of_period(DELAY, 0.0)


# --- error sizes --------------------------------------------------------------------------

@pytest.mark.parametrize("amplitude", [0.2, 1.0, 7.5])
def test_rmse_of_a_sine_error_is_amplitude_over_sqrt2(amplitude):
    t = grid(1000.0, 4.0)  # whole periods of 1.5 Hz: 6
    truth = 10.0 * sine(t, 0.25) + 3.0
    est = truth + sine(t, 1.5, amplitude)
    assert rmse(t, est, truth) == pytest.approx(amplitude / np.sqrt(2.0), rel=1e-12)
    assert max_error(t, est, truth) == pytest.approx(amplitude, rel=1e-6)  # a sample near each peak


def test_constant_offset():
    t = grid(100.0)
    truth = sine(t, 1.0, 5.0)
    for offset in (-0.7, 2.0):
        est = truth + offset
        assert rmse(t, est, truth) == pytest.approx(abs(offset), rel=1e-12)
        assert max_error(t, est, truth) == pytest.approx(abs(offset), rel=1e-12)
        assert amplitude_error(t, est, truth) == pytest.approx(0.0, abs=1e-12)


def test_amplitude_error_of_a_scaled_sine():
    t = grid(1000.0)  # samples on the peaks of the 1 Hz sine: peak-to-peak exactly 2 A
    truth = sine(t, 1.0, 4.0)
    assert amplitude_error(t, 1.25 * truth, truth) == pytest.approx(0.25 * 8.0, rel=1e-12)
    assert amplitude_error(t, 0.5 * truth, truth) == pytest.approx(-0.5 * 8.0, rel=1e-12)
    assert max_error(t, 1.25 * truth, truth) == pytest.approx(0.25 * 4.0, rel=1e-12)


def test_settle_excludes_the_start():
    t = grid(100.0)
    truth = sine(t, 1.0, 2.0)
    est = truth.copy()
    est[t < 1.5] += 50.0  # a start-up transient
    est[t >= 1.5] += 0.1
    assert rmse(t, est, truth, settle=1.5) == pytest.approx(0.1, rel=1e-9)
    assert max_error(t, est, truth, settle=1.5) == pytest.approx(0.1, rel=1e-9)
    assert max_error(t, est, truth) == pytest.approx(50.0, rel=1e-12)
    assert amplitude_error(t, est, truth, settle=1.5) == pytest.approx(0.0, abs=1e-12)
    # settle counts from the first sample
    shifted = t + 100.0
    assert rmse(shifted, est, truth, settle=1.5) == rmse(t, est, truth, settle=1.5)


def test_reduction_percent():
    assert reduction_percent(2.0, 0.5) == pytest.approx(75.0, rel=1e-15)
    assert reduction_percent(1.0, 1.5) == pytest.approx(-50.0, rel=1e-15)
    with pytest.raises(ValueError, match=r"e_other = 0.0: allowed \(0, inf\)"):
        reduction_percent(0.0, 0.5)
    with pytest.raises(ValueError, match=r"e_fusion = -1.0: allowed \[0, inf\)"):
        reduction_percent(1.0, -1.0)


# --- bad input ----------------------------------------------------------------------------

def _bad(kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    t = grid(100.0, 2.0)
    truth = sine(t, 1.0)
    est = truth + 0.1
    settle = 0.0
    if kind == "short estimate":
        est = est[:-1]
    elif kind == "nan in truth":
        truth = truth.copy()
        truth[17] = np.nan
    elif kind == "settle beyond the end":
        settle = 2.5
    elif kind == "negative settle":
        settle = -0.1
    elif kind == "empty window":
        settle = t[-1] - t[0] - 0.001  # leaves only the last sample
    elif kind == "time not increasing":
        t = t.copy()
        t[5] = t[4]
    return t, est, truth, settle


@pytest.mark.parametrize(("kind", "match"), [
    ("short estimate", r"est has 199 samples: allowed the same length as t \(200\)"),
    ("nan in truth", r"truth\[17\] = nan: allowed finite values"),
    ("settle beyond the end", r"settle = 2.5 s: allowed \[0, 1.99\) s"),
    ("negative settle", r"settle = -0.1 s: allowed \[0, 1.99\) s"),
    ("empty window", r"leaves 1 sample\(s\): allowed a window of at least 2 samples, i.e. settle in \[0, 1.98\] s"),
    ("time not increasing", "t: allowed strictly increasing times"),
])
@pytest.mark.parametrize("metric", [rmse, max_error, amplitude_error, lag])
def test_bad_input_names_the_argument_and_the_allowed_range(kind, match, metric):
    t, est, truth, settle = _bad(kind)
    with pytest.raises(ValueError, match=match):
        metric(t, est, truth, settle)


# --- evaluate -----------------------------------------------------------------------------

def test_evaluate_rows_agree_with_the_single_metrics():
    t = grid(1000.0)
    truth = sine(t, 2.0, 3.0)
    estimates = {"fusion": sine(t, 2.0, 3.0, delay=0.01), "do": 1.1 * sine(t, 2.0, 3.0, delay=DELAY) - 0.2}
    rows = evaluate(t, truth, estimates, settle=1.0, frequency=2.0)
    assert [row["method"] for row in rows] == ["fusion", "do"]
    for row, est in zip(rows, estimates.values(), strict=True):
        assert set(row) == {"method", "rmse", "max_error", "lag_ms", "lag_percent", "amplitude_error"}
        assert row["rmse"] == rmse(t, est, truth, 1.0)
        assert row["max_error"] == max_error(t, est, truth, 1.0)
        assert row["amplitude_error"] == amplitude_error(t, est, truth, 1.0)
    assert rows[0]["lag_ms"] == pytest.approx(10.0, abs=0.5)
    assert rows[1]["lag_ms"] == pytest.approx(1e3 * DELAY, abs=0.5)
    assert rows[1]["lag_percent"] == pytest.approx(100 * DELAY * 2.0, abs=0.1)
    assert rows[1]["amplitude_error"] == pytest.approx(0.1 * 6.0, abs=1e-3)


def test_evaluate_searches_the_lag_within_half_a_period_of_the_sine():
    """At 2 Hz the default max_lag of 0.5 s spans a whole period; with the frequency given the lag
    is searched within a quarter second, where it is unique."""
    t = grid(1000.0)
    truth = sine(t, 2.0)
    row, = evaluate(t, truth, {"late": sine(t, 2.0, delay=0.2)}, settle=0.0, frequency=2.0)
    assert row["lag_ms"] == pytest.approx(200.0, abs=0.5)
    row, = evaluate(t, truth, {"early": sine(t, 2.0, delay=-0.2)}, settle=0.0, frequency=2.0)
    assert row["lag_ms"] == pytest.approx(-200.0, abs=0.5)


def test_evaluate_without_frequency_has_no_lag_percent():
    t = grid(100.0)
    row, = evaluate(t, sine(t, 1.0), {"x": sine(t, 1.0, delay=DELAY)}, settle=0.5)
    assert row["lag_percent"] is None and row["lag_ms"] == pytest.approx(1e3 * DELAY, abs=1.0)


def test_evaluate_names_the_bad_estimate():
    t = grid(100.0)
    with pytest.raises(ValueError, match=r"estimate 'short': est has 999 samples"):
        evaluate(t, sine(t, 1.0), {"good": sine(t, 1.0), "short": sine(t, 1.0)[1:]}, settle=0.0)
    with pytest.raises(ValueError, match="estimates is empty"):
        evaluate(t, sine(t, 1.0), {}, settle=0.0)


def test_evaluate_reports_an_undefined_lag_as_none_and_scores_the_rest():
    """A constant estimate (a method that stood down) has no lag; its RMSE, maximum error and
    amplitude error are still those of the error signal, here against a unit sine."""
    t = grid(100.0)
    truth = sine(t, 1.0)
    row, = evaluate(t, truth, {"flat": np.full(t.size, 0.5)}, settle=0.0, frequency=1.0)
    assert row["lag_ms"] is None and row["lag_percent"] is None
    assert row["rmse"] == pytest.approx(np.sqrt(np.mean((0.5 - truth) ** 2)), rel=1e-12)
    assert row["max_error"] == pytest.approx(np.max(np.abs(0.5 - truth)), rel=1e-12)
    assert row["amplitude_error"] == pytest.approx(0.0 - np.ptp(truth), abs=1e-12)
    with pytest.raises(LagUndefinedError, match="constant after settle"):
        lag(t, np.full(t.size, 0.5), truth, 0.0, 0.3)


def test_the_correlation_of_every_shift_equals_numpy_s_pearson_over_the_overlap():
    """The lag's FFT and cumulative-sum correlations against numpy's corrcoef, shift by shift, on
    seeded noise with an offset, a slow drift and a constant stretch (whose shifts read 0)."""
    from sim_harness.studies.metrics import _correlations

    rng = np.random.default_rng(7)
    n, k_max = 2000, 150
    e = 50.0 + rng.normal(size=n) + np.linspace(0.0, 3.0, n)
    g = np.concatenate((np.full(400, 2.0), rng.normal(size=n - 400)))
    rho = _correlations(e, g, k_max)
    for i, k in enumerate(range(-k_max, k_max + 1)):
        a, b = (e[k:], g[: n - k]) if k >= 0 else (e[: n + k], g[-k:])
        assert rho[i] == pytest.approx(np.corrcoef(a, b)[0, 1], abs=1e-12)
    flat = np.r_[np.full(n - 100, 1.0), rng.normal(size=100)]
    assert np.all(_correlations(e, flat, 150)[-51:] == 0.0)  # k >= 100: flat[: n - k] is constant

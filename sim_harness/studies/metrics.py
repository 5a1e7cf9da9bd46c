"""Error metrics of a torque estimate against the truth, on sampled signals.

The truth is the vehicle plant's ``feedback_torque_true`` (see docs/scenarios.md); an
estimate is any estimator's torque signal sampled at the same times. All functions are pure
numpy on 1-D arrays: ``t`` in s, ``est`` and ``truth`` in N·m. Only the samples with
``t - t[0] >= settle`` count (``settle``: the settling time, s, measured from the first sample).

- :func:`rmse`, :func:`max_error`: root-mean-square and largest absolute error, N·m.
- :func:`lag`: the time shift (s) that maximises the cross-correlation of estimate and truth,
  positive when the estimate lags behind; :func:`lag_percent_of_period` for sine tests.
- :func:`amplitude_error`: peak-to-peak of the estimate minus peak-to-peak of the truth, N·m.
- :func:`reduction_percent`: ``100 (e_other - e_fusion) / e_other``.
- :func:`evaluate`: one row of all of these per estimate.

Bad input raises SamplesError (an InputError, and so a ValueError) naming the argument and the
allowed range.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..cosim.errors import HarnessError, InputError

#: relative deviation of a sample interval from the mean interval still counted as uniform
UNIFORM_RTOL = 1e-6


class SamplesError(InputError):
    """Samples or settings a metric is not defined for (the message names which and what is
    allowed): bad input, e.g. a log's reference channel with a NaN or a settling time past the end."""


class LagUndefinedError(HarnessError, ValueError):
    """The cross-correlation has no interior peak (a constant signal, or the best shift at the
    edge of the searched range): the estimate does not follow the truth's shape closely enough
    for a lag to mean anything. :func:`evaluate` reports such a lag as None."""


def _samples(name: str, values: Any, n: int | None = None) -> np.ndarray:
    """``values`` as a finite 1-D float array (of length ``n`` if given)."""
    a = np.asarray(values, dtype=float)
    if a.ndim != 1:
        raise SamplesError(f"{name}: allowed a 1-D array of samples, got shape {a.shape}")
    if n is not None and a.size != n:
        raise SamplesError(f"{name} has {a.size} samples: allowed the same length as t ({n})")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise SamplesError(f"{name}[{bad[0]}] = {a[bad[0]]}: allowed finite values ({bad.size} non-finite samples)")
    return a


def _window(t: Any, est: Any, truth: Any, settle: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The samples of ``t``, ``est``, ``truth`` with ``t - t[0] >= settle``, after checking them."""
    t = _samples("t", t)
    if t.size < 2:
        raise SamplesError(f"t has {t.size} samples: allowed at least 2")
    if np.any(np.diff(t) <= 0.0):
        raise SamplesError("t: allowed strictly increasing times, s")
    truth = _samples("truth", truth, t.size)
    est = _samples("est", est, t.size)
    span = t[-1] - t[0]
    if not np.isfinite(settle) or not 0.0 <= settle < span:
        raise SamplesError(
            f"settle = {settle!r} s: allowed [0, {span:g}) s (the time from the first to the last sample)")
    keep = t - t[0] >= settle
    if np.count_nonzero(keep) < 2:
        raise SamplesError(f"settle = {settle!r} s leaves {np.count_nonzero(keep)} sample(s): allowed a window of "
                         f"at least 2 samples, i.e. settle in [0, {t[-2] - t[0]:g}] s")
    return t[keep], est[keep], truth[keep]


def rmse(t: Any, est: Any, truth: Any, settle: float = 0.0) -> float:
    """Root-mean-square error of ``est`` against ``truth`` after ``settle``.

    Parameters
    ----------
    t
        Sample times, s (strictly increasing).
    est, truth
        Estimate and truth at ``t``, N·m.
    settle
        Settling time, s after ``t[0]``: earlier samples are left out.

    Returns
    -------
    float
        ``sqrt(mean((est - truth)^2))``, N·m.
    """
    _, e, g = _window(t, est, truth, settle)
    return float(np.sqrt(np.mean((e - g) ** 2)))


def max_error(t: Any, est: Any, truth: Any, settle: float = 0.0) -> float:
    """Largest absolute error ``max |est - truth|`` after ``settle``, N·m (arguments as :func:`rmse`)."""
    _, e, g = _window(t, est, truth, settle)
    return float(np.max(np.abs(e - g)))


def amplitude_error(t: Any, est: Any, truth: Any, settle: float = 0.0) -> float:
    """Peak-to-peak of ``est`` minus peak-to-peak of ``truth`` after ``settle``, N·m.

    Positive when the estimate swings wider than the truth (arguments as :func:`rmse`).
    """
    _, e, g = _window(t, est, truth, settle)
    return float(np.ptp(e) - np.ptp(g))


def _sample_interval(t: np.ndarray) -> float:
    """The interval of uniformly sampled ``t``, s; SamplesError if the sampling is not uniform."""
    steps = np.diff(t)
    dt = (t[-1] - t[0]) / (t.size - 1)
    worst = int(np.argmax(np.abs(steps - dt)))
    if abs(steps[worst] - dt) > UNIFORM_RTOL * dt:
        raise SamplesError(f"t: allowed uniform sampling (intervals within {UNIFORM_RTOL:g} of {dt:g} s), but "
                         f"t[{worst + 1}] - t[{worst}] = {steps[worst]:g} s; resample first")
    return float(dt)


def _correlations(e: np.ndarray, g: np.ndarray, k_max: int) -> np.ndarray:
    """Normalised (Pearson) correlation of ``e[n]`` and ``g[n - k]`` over their overlap, for
    ``k = -k_max .. k_max``.

    Each shift's sums (of a, b, a^2, b^2 over the overlap) come from cumulative sums and its dot
    product from one FFT cross-correlation: O(N log N) for all shifts rather than O(N k_max). The
    signals are centred on their means first (which leaves every correlation as it is and keeps
    the sums' cancellation small). A shift whose overlap of either signal is constant to within
    1e-12 of the signal's whole variation has correlation 0.
    """
    from scipy import fft

    n = e.size
    e = e - e.mean()
    g = g - g.mean()
    size = fft.next_fast_len(n + k_max, real=True)  # no wrap-around for |k| <= k_max
    xc = fft.irfft(fft.rfft(e, size) * np.conj(fft.rfft(g, size)), size)  # xc[k] = sum_n e[n + k] g[n]
    shifts = np.arange(-k_max, k_max + 1)
    dot = xc[shifts % size]
    zero = np.zeros(1)
    ce, cg = np.concatenate((zero, np.cumsum(e))), np.concatenate((zero, np.cumsum(g)))
    ce2, cg2 = np.concatenate((zero, np.cumsum(e * e))), np.concatenate((zero, np.cumsum(g * g)))
    m = n - np.abs(shifts)
    # the overlap: e[lo_e : lo_e + m] against g[lo_g : lo_g + m]
    lo_e, lo_g = np.maximum(shifts, 0), np.maximum(-shifts, 0)
    sa, sb = ce[lo_e + m] - ce[lo_e], cg[lo_g + m] - cg[lo_g]
    var_a = ce2[lo_e + m] - ce2[lo_e] - sa * sa / m
    var_b = cg2[lo_g + m] - cg2[lo_g] - sb * sb / m
    cov = dot - sa * sb / m
    floor_a, floor_b = 1e-12 * ce2[-1], 1e-12 * cg2[-1]
    ok = (var_a > floor_a) & (var_b > floor_b)
    rho = np.zeros(shifts.size)
    rho[ok] = cov[ok] / np.sqrt(var_a[ok] * var_b[ok])
    return rho


def lag(t: Any, est: Any, truth: Any, settle: float = 0.0, max_lag: float = 0.5) -> float:
    """Time shift that maximises the cross-correlation of ``est`` and ``truth``, s.

    The estimate lags by ``L`` when ``est(t) ~ truth(t - L)``: the lag is positive when the
    estimate lags behind the truth. For each whole-sample shift ``k`` with ``|k dt| <= max_lag``
    the normalised (Pearson) correlation of ``est[n]`` and ``truth[n - k]`` over their overlap is
    computed (normalised, so that shifts with fewer overlapping samples and constant offsets do
    not bias the peak); the best ``k`` is refined to a fraction of a sample by the vertex of the
    parabola through the correlation at ``k - 1, k, k + 1``.

    Parameters
    ----------
    t
        Sample times, s: uniformly spaced (SamplesError otherwise).
    est, truth
        Estimate and truth at ``t``, N·m.
    settle
        Settling time, s after ``t[0]``: earlier samples are left out.
    max_lag
        Largest shift searched, s, in either direction. For a periodic signal keep it below half
        the period (the lag is only defined modulo the period).

    Returns
    -------
    float
        The lag, s.

    Raises
    ------
    SamplesError
        Bad samples or ``settle``; non-uniform sampling; ``max_lag`` shorter than one sample
        interval or longer than half the window.
    LagUndefinedError
        An estimate or truth constant over the window; the correlation peak at the edge of the
        searched range (widen ``max_lag``).
    """
    t_w, e, g = _window(t, est, truth, settle)
    dt = _sample_interval(t_w)
    if not np.isfinite(max_lag) or max_lag < dt:
        raise SamplesError(f"max_lag = {max_lag!r} s: allowed [{dt:g}, inf) s (at least one sample interval)")
    k_max = int(np.floor(max_lag / dt * (1.0 + 1e-12)))
    if 2 * k_max >= e.size:
        raise SamplesError(f"max_lag = {max_lag!r} s: allowed up to half the window after settle "
                         f"({(e.size - 1) * dt / 2:g} s)")
    for name, x in (("est", e), ("truth", g)):
        if np.ptp(x) == 0.0:
            raise LagUndefinedError(f"{name} is constant after settle: the lag is undefined (allowed a varying signal)")
    shifts = np.arange(-k_max, k_max + 1)
    rho = _correlations(e, g, k_max)
    i = int(np.argmax(rho))
    if i == 0 or i == rho.size - 1:
        raise LagUndefinedError(f"the correlation peak lies at the edge of the searched range +-{max_lag:g} s: "
                         "allowed a peak inside it (widen max_lag)")
    left, mid, right = rho[i - 1], rho[i], rho[i + 1]
    curvature = left - 2.0 * mid + right
    offset = 0.5 * (left - right) / curvature if curvature < 0.0 else 0.0
    return float((shifts[i] + offset) * dt)


def lag_percent_of_period(lag_s: float, frequency_hz: float) -> float:
    """A lag as a percentage of the period of a sine of ``frequency_hz``: ``100 lag f``.

    Parameters
    ----------
    lag_s
        Lag, s.
    frequency_hz
        Frequency of the sine, Hz, in (0, inf).
    """
    if not np.isfinite(lag_s):
        raise SamplesError(f"lag_s = {lag_s!r} s: allowed a finite number of seconds")
    if not np.isfinite(frequency_hz) or not frequency_hz > 0.0:
        raise SamplesError(f"frequency_hz = {frequency_hz!r} Hz: allowed (0, inf) Hz")
    return 100.0 * lag_s * frequency_hz


def reduction_percent(e_other: float, e_fusion: float) -> float:
    """How much smaller the fusion's error is than another method's, %: ``100 (e_other - e_fusion) / e_other``.

    Parameters
    ----------
    e_other
        The other method's error (e.g. RMSE, N·m), in (0, inf).
    e_fusion
        The fusion estimator's error in the same unit, in [0, inf).
    """
    if not np.isfinite(e_other) or not e_other > 0.0:
        raise SamplesError(f"e_other = {e_other!r}: allowed (0, inf)")
    if not np.isfinite(e_fusion) or e_fusion < 0.0:
        raise SamplesError(f"e_fusion = {e_fusion!r}: allowed [0, inf)")
    return 100.0 * (e_other - e_fusion) / e_other


def evaluate(t: Any, truth: Any, estimates: Mapping[str, Any], settle: float,
             frequency: float | None = None, max_lag: float = 0.5) -> list[dict[str, Any]]:
    """All metrics of each estimate against the truth, one row per estimate.

    Parameters
    ----------
    t
        Sample times, s (uniformly spaced, for the lag).
    truth
        The true torque at ``t``, N·m.
    estimates
        Method name -> estimated torque at ``t``, N·m.
    settle
        Settling time, s after ``t[0]``.
    frequency
        Frequency of a sine manoeuvre, Hz, or None. When given, the lag is also reported in % of
        the period and searched within ``min(max_lag, 0.5 / frequency)`` minus one sample
        (a sine's lag is only defined modulo its period).
    max_lag
        Largest lag searched, s.

    Returns
    -------
    list of dict
        In the order of ``estimates``: ``method``, ``rmse`` (N·m), ``max_error`` (N·m),
        ``lag_ms`` (ms; None where :class:`LagUndefinedError`), ``lag_percent`` (% of the period, None
        without ``frequency`` or lag),
        ``amplitude_error`` (N·m).
    """
    if not estimates:
        raise SamplesError("estimates is empty: allowed a mapping of at least one method name to samples")
    if frequency is not None:
        if not np.isfinite(frequency) or not frequency > 0.0:
            raise SamplesError(f"frequency = {frequency!r} Hz: allowed (0, inf) Hz or None")
        t_w, _, _ = _window(t, truth, truth, settle)
        max_lag = min(max_lag, 0.5 / frequency - _sample_interval(t_w))
    rows = []
    for method, est in estimates.items():
        try:
            try:
                lag_s: float | None = lag(t, est, truth, settle, max_lag)
            except LagUndefinedError:
                lag_s = None
            rows.append({
                "method": method,
                "rmse": rmse(t, est, truth, settle),
                "max_error": max_error(t, est, truth, settle),
                "lag_ms": None if lag_s is None else 1e3 * lag_s,
                "lag_percent": None if frequency is None or lag_s is None else lag_percent_of_period(lag_s, frequency),
                "amplitude_error": amplitude_error(t, est, truth, settle),
            })
        except SamplesError as exc:
            raise SamplesError(f"estimate {method!r}: {exc}") from None
    return rows

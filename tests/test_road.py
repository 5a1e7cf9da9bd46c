"""Tests of the road model (vehicle_models.road) against ISO 8608 and the coherence model."""

from __future__ import annotations

import copy
import math
import pickle

import numpy as np
import pytest
from scipy import signal

from vehicle_models.params import ParameterError
from vehicle_models.road import (
    ISO8608_GD_N0,
    RoadParameters,
    RoadProfile,
    iso8608_psd,
)

CLASSES = (1, 2, 3, 4, 5)


def profile(road_class: int = 3, seed: int = 7, **kw) -> RoadProfile:
    return RoadProfile(RoadParameters(road_class=road_class, road_seed=seed, **kw), 1.5)


def welch(z: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided PSD (m^3) with 4096-point Hann segments (205 m at 0.05 m spacing)."""
    return signal.welch(z, fs=1.0 / spacing, nperseg=4096)


def estimate_gd_n0(z: np.ndarray, spacing: float) -> float:
    """G_d(n0) estimate: the Welch PSD scaled by (n/n0)^2 and averaged over 0.05..0.2 cycle/m."""
    n, psd = welch(z, spacing)
    band = (n >= 0.05) & (n <= 0.2)
    return float(np.mean(psd[band] * (n[band] / 0.1) ** 2))


def test_iso8608_psd_values():
    assert iso8608_psd(0.1, 1) == pytest.approx(16e-6)
    assert iso8608_psd(0.1, 5) == pytest.approx(4096e-6)
    assert iso8608_psd(1.0, 3) == pytest.approx(256e-6 / 100.0)
    np.testing.assert_allclose(iso8608_psd(np.array([0.05, 0.2]), 2), [256e-6, 16e-6])
    assert iso8608_psd(0.3, 0) == 0.0
    with pytest.raises(ParameterError, match="road_class"):
        iso8608_psd(0.1, 7)


@pytest.mark.parametrize("road_class", CLASSES)
def test_psd_at_n0_matches_class(road_class):
    road = profile(road_class)
    _, zl, zr = road.grid()
    assert road.params.road_length == 1000.0
    target = ISO8608_GD_N0[road_class]
    for z in (zl, zr):
        assert estimate_gd_n0(z, road.spacing) == pytest.approx(target, rel=0.25)
    # discriminating: the estimate is not within 25 % of the neighbouring classes' values
    estimate = estimate_gd_n0(zl, road.spacing)
    for other in (road_class - 1, road_class + 1):
        if other in ISO8608_GD_N0:
            assert estimate != pytest.approx(ISO8608_GD_N0[other], rel=0.25)


def test_rms_matches_band_integral():
    """Left-track variance = sum of A_k^2 / 2 = integral of G_d over the harmonics' cells.

    The integral of G_d(n0) (n/n0)^-2 from n_a to n_b is G_d(n0) n0^2 (1/n_a - 1/n_b); each
    harmonic k stands for the cell [(k - 1/2)/L, (k + 1/2)/L].
    """
    road = profile(4)
    _, zl, _ = road.grid()
    k_lo, k_hi = math.ceil(0.011 * 1000.0), math.floor(2.83 * 1000.0)
    k = np.arange(k_lo, k_hi + 1)
    expected = np.sum(iso8608_psd(k / 1000.0, 4) / 1000.0)  # sum of A_k^2 / 2
    assert np.var(zl) == pytest.approx(expected, rel=1e-9)
    n_a, n_b = (k_lo - 0.5) / 1000.0, (k_hi + 0.5) / 1000.0
    assert expected == pytest.approx(1024e-6 * 0.01 * (1 / n_a - 1 / n_b), rel=0.005)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_psd_slope_is_minus_two(seed):
    road = profile(3, seed)
    _, zl, zr = road.grid()
    for z in (zl, zr):
        n, psd = welch(z, road.spacing)
        band = (n >= 0.1) & (n <= 1.0)
        exponent = np.polyfit(np.log(n[band]), np.log(psd[band]), 1)[0]
        assert exponent == pytest.approx(-2.0, abs=0.2)


def test_band_limits():
    road = profile(3, n_min=0.05, n_max=0.5)
    _, zl, _ = road.grid()
    spectrum = np.abs(np.fft.rfft(zl))
    n = np.fft.rfftfreq(zl.size, d=road.spacing)
    outside = (n < 0.05 - 1e-9) | (n > 0.5 + 1e-9)
    assert spectrum[outside].max() < 1e-9 * spectrum.max()
    assert spectrum[(n > 0.06) & (n < 0.45)].min() > 0.0


def test_same_seed_identical_different_seed_differs():
    a = profile(3, 11).grid()
    b = profile(3, 11).grid()
    c = profile(3, 12).grid()
    for u, v in zip(a, b, strict=True):
        assert np.array_equal(u, v)
    assert not np.array_equal(a[1], c[1])
    assert profile(3, 11).elevation(321.7) == profile(3, 11).elevation(321.7)


def test_left_and_right_differ_but_cohere_at_long_wavelengths():
    road = profile(3, 5, road_length=4000.0)
    _, zl, zr = road.grid()
    assert not np.allclose(zl, zr)
    n, msc = signal.coherence(zl, zr, fs=1.0 / road.spacing, nperseg=2**13)
    model = np.exp(-2.0 * road.params.coherence_decay * n * road.track_width)  # c(n)^2
    long_waves = (n >= 0.011) & (n <= 0.05)
    short_waves = (n >= 1.0) & (n <= 2.5)
    assert msc[long_waves].mean() > 0.7
    assert msc[long_waves].mean() == pytest.approx(model[long_waves].mean(), abs=0.1)
    assert msc[short_waves].mean() < 0.15
    # no coherence decay: both tracks identical
    same = profile(3, 5, coherence_decay=0.0).grid()
    np.testing.assert_allclose(same[1], same[2], atol=1e-15)


def test_flat_road_gives_zeros():
    road = RoadProfile(RoadParameters(road_class=0, road_seed=3), 1.5)
    for x in (0.0, 12.3, -5.0, 1e5):
        assert road.elevation(x) == (0.0, 0.0)
        assert road.elevation_and_slope(x) == (0.0, 0.0, 0.0, 0.0)
    assert not road.grid()[1].any()


def test_interpolation_exact_at_nodes_and_linear_between():
    road = profile(3)
    x, zl, zr = road.grid()
    sl, sr = road.grid_slope()
    for i in (0, 1, 17, 5000, x.size - 1):
        z = road.elevation(float(x[i]))
        assert z[0] == pytest.approx(zl[i], abs=1e-12)
        assert z[1] == pytest.approx(zr[i], abs=1e-12)
        e = road.elevation_and_slope(float(x[i]))
        assert e[2] == pytest.approx(sl[i], abs=1e-12) and e[3] == pytest.approx(sr[i], abs=1e-12)
    i, f = 1234, 0.3
    mid = road.elevation((i + f) * road.spacing)
    assert mid[0] == pytest.approx((1 - f) * zl[i] + f * zl[i + 1], abs=1e-12)
    assert all(type(v) is float for v in road.elevation_and_slope(10.01))


def test_periodic_wrap_is_continuous():
    road = profile(4)
    length = road.params.road_length
    for x in (0.0, 3.21, 777.7):
        assert road.elevation(x + length) == pytest.approx(road.elevation(x), abs=1e-12)
        assert road.elevation(x - 2 * length) == pytest.approx(road.elevation(x), abs=1e-12)
    eps = 1e-7
    before, after = road.elevation(length - eps), road.elevation(length + eps)
    step = max(abs(before[0] - after[0]), abs(before[1] - after[1]))
    slope_bound = max(abs(v) for v in road.elevation_and_slope(0.0)[2:]) + 1.0
    assert step < 10 * slope_bound * eps


def test_slope_is_derivative_of_elevation():
    road = profile(3, 2)
    h = 1e-3
    for x in (1.003, 250.51, 999.97):
        zp, zm = road.elevation(x + h), road.elevation(x - h)
        _, _, sl, sr = road.elevation_and_slope(x)
        # spectral slope interpolated vs secant of the interpolated elevation: close, not equal
        assert sl == pytest.approx((zp[0] - zm[0]) / (2 * h), abs=0.02 + 0.1 * abs(sl))
        assert sr == pytest.approx((zp[1] - zm[1]) / (2 * h), abs=0.02 + 0.1 * abs(sr))
    _, zl, _ = road.grid()
    sl_grid, _ = road.grid_slope()
    central = (np.roll(zl, -1) - np.roll(zl, 1)) / (2 * road.spacing)
    assert np.corrcoef(central, sl_grid)[0, 1] > 0.99


def test_deepcopy_and_pickle():
    road = profile(2, 9)
    assert copy.deepcopy(road).elevation(42.0) == road.elevation(42.0)
    again = pickle.loads(pickle.dumps(road))
    assert again.elevation_and_slope(42.0) == road.elevation_and_slope(42.0)
    assert again.mu == road.mu == 1.0


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [({"mu": 0.0}, "mu"), ({"mu": -0.3}, "mu"), ({"mu": math.nan}, "mu"), ({"mu": 1.6}, "mu"),
     ({"road_class": 7}, "road_class"), ({"road_class": 2.0}, "road_class"),
     ({"road_seed": -1}, "road_seed"), ({"road_length": 0.0}, "road_length"),
     ({"road_spacing": 0.0}, "road_spacing"), ({"road_spacing": 1e-6}, "road_spacing"),
     ({"n_min": 3.0}, "n_max")],
)
def test_bad_parameters_raise_naming_the_parameter(kwargs, name):
    with pytest.raises(ParameterError, match=name) as info:
        RoadParameters(**kwargs)
    assert "allowed" in str(info.value)


def test_bad_parameter_messages_give_the_range():
    with pytest.raises(ParameterError, match=r"mu.*\(0\.0, 1\.5\]"):
        RoadParameters(mu=0.0)
    with pytest.raises(ParameterError, match=r"road_class.*one of 0, 1, 2, 3, 4, 5"):
        RoadParameters(road_class=7)
    with pytest.raises(ParameterError, match="track_width"):
        RoadProfile(RoadParameters(), track_width=0.0)

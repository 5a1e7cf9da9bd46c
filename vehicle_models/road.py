"""Road: friction level and an ISO 8608 uneven surface under the left and right wheel tracks.

Elevation profile
-----------------
ISO 8608:2016 describes a road by its one-sided displacement PSD in spatial frequency n (cycle/m),

    G_d(n) = G_d(n0) (n / n0)^-2,    n0 = 0.1 cycle/m,

with the geometric-mean values G_d(n0) = 16, 64, 256, 1024, 4096 x 1e-6 m^3 for classes A..E.
A profile is generated as a sum of harmonics with seeded random phases (ISO 8608 Annex C), on the
frequencies n_k = k / L of a periodic road of length L, so it wraps seamlessly:

    z(x) = sum_k A_k cos(2 pi n_k x + phi_k),    A_k = sqrt(2 G_d(n_k) / L),

restricted to n_min <= n_k <= n_max (default 0.011 .. 2.83 cycle/m, the band of ISO 8608's
octave table; n_max is also kept below the grid's Nyquist frequency). The sum is evaluated by
an inverse real FFT on a grid of spacing ``road_spacing``; the slope dz/dx is the exact (spectral)
derivative on the same grid.

Left-right coherence
--------------------
A simple exponential coherence model: the right track's harmonic k is

    Z_r,k = A_k (c_k e^{i phi_k} + sqrt(1 - c_k^2) e^{i psi_k}),    c_k = exp(-rho n_k B),

with psi_k independent of phi_k and B the track width. Both tracks then have the same expected
PSD, and c_k is the correlation coefficient of the two tracks at n_k (magnitude-squared coherence
c_k^2). The tracks are nearly identical at wavelengths much longer than B and independent at
short ones, the qualitative behaviour of the isotropic road model (Dodds and Robson, J. Sound
Vib. 31(2), 1973); rho (``coherence_decay``, default 2, coherence 0.5 at n B = 0.35) is a
documented choice, not fitted to measured roads.

Between grid nodes the elevation and slope are interpolated linearly. Evaluation is pure Python
on tuples (no numpy scalars), periodic in x, and constant-time; a flat road (class 0) returns
zeros without any table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from vehicle_models.params import ParameterError, quantity, validate

N0 = 0.1
"""Reference spatial frequency of ISO 8608, cycle/m."""

ISO8608_GD_N0 = {1: 16e-6, 2: 64e-6, 3: 256e-6, 4: 1024e-6, 5: 4096e-6}
"""Geometric-mean G_d(n0) of ISO 8608 classes A..E (1..5), m^3."""

ROAD_CLASS_NAMES = {0: "flat", 1: "A", 2: "B", 3: "C", 4: "D", 5: "E"}

_MIN_POINTS = 16
_MAX_POINTS = 2_000_000
"""Allowed number of grid points of a profile, ``round(road_length / road_spacing)``."""


def iso8608_psd(n: Any, road_class: int) -> Any:
    """ISO 8608 displacement PSD G_d(n) = G_d(n0) (n / n0)^-2, m^3 (one-sided).

    Parameters
    ----------
    n
        Spatial frequency, cycle/m (> 0); float or array.
    road_class
        0 (flat: zero PSD) or 1..5 for classes A..E.
    """
    if road_class == 0:
        return 0.0 * np.asarray(n, dtype=float) if np.ndim(n) else 0.0
    if road_class not in ISO8608_GD_N0:
        raise ParameterError("road_class", road_class, "one of 0, 1, 2, 3, 4, 5")
    n = np.asarray(n, dtype=float) if np.ndim(n) else float(n)
    return ISO8608_GD_N0[road_class] * (n / N0) ** -2


def _check_int(name: str, value: Any, allowed: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ParameterError(name, value, "an integer, " + allowed)


@dataclass(frozen=True)
class RoadParameters:
    """Road friction and uneven-road parameters (units in each field)."""

    mu: float = quantity(1.0, "1", "road friction relative to the tyre test surface",
                         low=0.0, high=1.5, low_open=True)
    road_class: int = quantity(0, "1", "0 flat, 1..5 ISO 8608 class A..E",
                               choices=(0, 1, 2, 3, 4, 5))
    road_seed: int = quantity(0, "1", "seed of the road profile's random phases", low=0)
    road_length: float = quantity(1000.0, "m", "length of the periodic road profile",
                                  low=10.0, high=1e6)
    road_spacing: float = quantity(0.05, "m", "grid spacing of the road profile (at least 1 mm: finer "
                                   "is below any tyre's contact patch)", low=1e-3, high=1.0)
    n_min: float = quantity(0.011, "1/m", "lowest spatial frequency of the profile",
                            low=0.0, high=10.0, low_open=True)
    n_max: float = quantity(2.83, "1/m", "highest spatial frequency of the profile",
                            low=0.0, high=100.0, low_open=True)
    coherence_decay: float = quantity(2.0, "1", "rho of the left-right coherence exp(-rho n B)",
                                      low=0.0, high=100.0)
    road_bank_angle: float = quantity(0.0, "rad", "bank (cross-slope) angle, positive when the road falls to the right",
                                      low=-0.5, high=0.5)

    def __post_init__(self) -> None:
        validate(self)
        _check_int("road_class", self.road_class, "one of 0, 1, 2, 3, 4, 5")
        _check_int("road_seed", self.road_seed, "[0, inf)")
        points = round(self.road_length / self.road_spacing)
        if not _MIN_POINTS <= points <= _MAX_POINTS:
            raise ParameterError("road_spacing", self.road_spacing,
                                 f"road_length / road_spacing in [{_MIN_POINTS}, {_MAX_POINTS}]")
        if self.n_max <= self.n_min:
            raise ParameterError("n_max", self.n_max, f"(n_min = {self.n_min!r}, 100.0] 1/m")


class RoadProfile:
    """Seeded two-track road elevation, periodic over ``road_length``; immutable.

    Parameters
    ----------
    params
        Road parameters.
    track_width
        Lateral distance of the left and right wheel tracks, m (enters the coherence only).

    Notes
    -----
    The tables are tuples and never change after construction, so ``copy.deepcopy`` returns the
    object itself (cheap FMU state saving); pickling stores the tables.
    """

    __slots__ = ("params", "track_width", "mu", "spacing", "n_points", "_flat", "_inv_dx",
                 "_zl", "_zr", "_sl", "_sr")

    def __init__(self, params: RoadParameters, track_width: float = 1.5) -> None:
        if (isinstance(track_width, bool) or not isinstance(track_width, (int, float))
                or not 0.0 < track_width <= 10.0):
            raise ParameterError("track_width", track_width, "(0, 10] m")
        self.params = params
        self.track_width = float(track_width)
        self.mu = params.mu
        self.n_points = round(params.road_length / params.road_spacing)
        self.spacing = params.road_length / self.n_points
        self._inv_dx = 1.0 / self.spacing
        self._flat = params.road_class == 0
        if self._flat:
            self._zl = self._zr = self._sl = self._sr = ()
            return
        zl, zr, sl, sr = _generate(params, self.n_points, self.track_width)
        self._zl, self._zr, self._sl, self._sr = (
            tuple(a.tolist() + [float(a[0])]) for a in (zl, zr, sl, sr))

    def __deepcopy__(self, memo: dict) -> RoadProfile:
        return self

    def __copy__(self) -> RoadProfile:
        return self

    def elevation(self, x: float) -> tuple[float, float]:
        """Elevation of the left and right track at distance ``x`` along the road, m."""
        if self._flat:
            return 0.0, 0.0
        s = x * self._inv_dx
        i = math.floor(s)
        f = s - i
        i %= self.n_points
        zl, zr = self._zl, self._zr
        a, b = zl[i], zr[i]
        return a + f * (zl[i + 1] - a), b + f * (zr[i + 1] - b)

    def elevation_and_slope(self, x: float) -> tuple[float, float, float, float]:
        """Elevation (m) and slope dz/dx (-) of the left and right track at ``x``."""
        if self._flat:
            return 0.0, 0.0, 0.0, 0.0
        s = x * self._inv_dx
        i = math.floor(s)
        f = s - i
        i %= self.n_points
        j = i + 1
        zl, zr, sl, sr = self._zl, self._zr, self._sl, self._sr
        a, b, c, d = zl[i], zr[i], sl[i], sr[i]
        return (a + f * (zl[j] - a), b + f * (zr[j] - b),
                c + f * (sl[j] - c), d + f * (sr[j] - d))

    def tables(self) -> tuple[float, int, tuple, tuple, tuple, tuple] | None:
        """``None`` for a flat road, else ``(1/spacing, n_points, zl, zr, sl, sr)``: the tables
        of :meth:`elevation_and_slope` (``n_points + 1`` entries each, the last repeats the first)."""
        if self._flat:
            return None
        return self._inv_dx, self.n_points, self._zl, self._zr, self._sl, self._sr

    def grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Grid positions x (m) and left/right elevations (m) of one period, as arrays."""
        x = np.arange(self.n_points) * self.spacing
        if self._flat:
            return x, np.zeros(self.n_points), np.zeros(self.n_points)
        return x, np.array(self._zl[:-1]), np.array(self._zr[:-1])

    def grid_slope(self) -> tuple[np.ndarray, np.ndarray]:
        """Left/right slopes dz/dx on the grid of :meth:`grid`."""
        if self._flat:
            return np.zeros(self.n_points), np.zeros(self.n_points)
        return np.array(self._sl[:-1]), np.array(self._sr[:-1])


def _generate(
    params: RoadParameters, n_points: int, track_width: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Left/right elevation and slope on the grid (numpy arrays of length ``n_points``)."""
    length = params.road_length
    k = np.arange(n_points // 2 + 1)
    n = k / length
    rng = np.random.default_rng(params.road_seed)
    # draw every harmonic's phases, so the band limits do not shift the random stream
    phi = rng.uniform(0.0, 2.0 * np.pi, size=k.size)
    psi = rng.uniform(0.0, 2.0 * np.pi, size=k.size)
    nyquist = 0.5 * n_points / length
    band = (k > 0) & (k < n_points // 2) & (n >= params.n_min) & (n <= params.n_max)
    band &= n < nyquist
    amp = np.zeros(k.size)
    amp[band] = np.sqrt(2.0 * iso8608_psd(n[band], params.road_class) / length)
    coh = np.exp(-params.coherence_decay * n * track_width)
    left = amp * np.exp(1j * phi)
    right = amp * (coh * np.exp(1j * phi) + np.sqrt(1.0 - coh**2) * np.exp(1j * psi))
    scale = 0.5 * n_points  # irfft divides by N and a one-sided bin stands for two
    derivative = 2j * np.pi * n
    zl = np.fft.irfft(scale * left, n=n_points)
    zr = np.fft.irfft(scale * right, n=n_points)
    sl = np.fft.irfft(scale * derivative * left, n=n_points)
    sr = np.fft.irfft(scale * derivative * right, n=n_points)
    return zl, zr, sl, sr

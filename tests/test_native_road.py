"""The C road (vehicle_models/csrc/sbw_road.c) is vehicle_models.road.RoadProfile.

The tables are checked against RoadProfile.tables() to 1e-12 of each table's largest magnitude
(the inverse FFTs sum in different orders, so rounding differs), for every ISO 8608 class, several
seeds, the default grid and grids whose length is a power of two, small, odd, has factors 7, 11
and 13, or is a large prime (Bluestein's algorithm); n_points, spacing and 1/spacing must be
Python's doubles exactly (round half to even included). elevation_and_slope on the same tables
is checked bit for bit at positions before, inside and far beyond one period. Bad parameters are
refused with ParameterError's message, word for word.
"""

from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest
from native_c import build_library

from vehicle_models.params import ParameterError
from vehicle_models.road import RoadParameters, RoadProfile

TOLERANCE = 1e-12


class Road(ctypes.Structure):
    _fields_ = [("flat", ctypes.c_int), ("n_points", ctypes.c_long), ("spacing", ctypes.c_double),
                ("inv_dx", ctypes.c_double)] + [(name, ctypes.POINTER(ctypes.c_double))
                                                 for name in ("zl", "zr", "sl", "sr")]


DEFAULTS = dict(road_class=3, road_seed=0, road_length=1000.0, road_spacing=0.05, n_min=0.011, n_max=2.83,
                coherence_decay=2.0)


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    lib = build_library(tmp_path_factory.mktemp("road"), ["sbw_rng.c", "sbw_road.c"], name="road")
    d = ctypes.c_double
    lib.sbw_road_build.argtypes = [ctypes.POINTER(Road), ctypes.c_int, ctypes.c_uint64, d, d, d, d, d, d,
                                   ctypes.c_char_p, ctypes.c_size_t]
    lib.sbw_road_build.restype = ctypes.c_int
    lib.sbw_road_free.argtypes = [ctypes.POINTER(Road)]
    lib.sbw_road_free.restype = None
    dp = ctypes.POINTER(d)
    lib.sbw_road_at.argtypes = [ctypes.POINTER(Road), d, dp, dp, dp, dp]
    lib.sbw_road_at.restype = None
    return lib


def build(lib, track_width: float = 1.5, nwhy: int = 512, **kw) -> tuple[int, Road, str]:
    p = {**DEFAULTS, **kw}
    road = Road()
    why = ctypes.create_string_buffer(nwhy)
    rc = lib.sbw_road_build(ctypes.byref(road), p["road_class"], p["road_seed"], p["road_length"],
                            p["road_spacing"], p["n_min"], p["n_max"], p["coherence_decay"], track_width,
                            why, nwhy)
    return rc, road, why.value.decode()


def tables_of(road: Road) -> list[np.ndarray]:
    n = road.n_points + 1
    return [np.ctypeslib.as_array(getattr(road, name), shape=(n,)).copy() for name in ("zl", "zr", "sl", "sr")]


def python_road(track_width: float = 1.5, **kw) -> RoadProfile:
    return RoadProfile(RoadParameters(**{**DEFAULTS, **kw}), track_width)


def compare(lib, track_width: float = 1.5, **kw) -> float:
    """Build both roads, check grid and tables; the largest table difference relative to its table's max."""
    reference = python_road(track_width, **kw)
    rc, road, why = build(lib, track_width, **kw)
    assert rc == 0, why
    try:
        assert road.flat == 0
        assert road.n_points == reference.n_points
        assert road.spacing == reference.spacing
        assert road.inv_dx == reference.tables()[0]
        worst = 0.0
        for mine, theirs in zip(tables_of(road), reference.tables()[2:], strict=True):
            theirs = np.array(theirs)
            assert mine.shape == theirs.shape
            assert mine[-1] == mine[0]
            scale = np.max(np.abs(theirs))
            assert scale > 0.0
            worst = max(worst, float(np.max(np.abs(mine - theirs)) / scale))
        assert worst <= TOLERANCE, worst
        return worst
    finally:
        lib.sbw_road_free(ctypes.byref(road))


@pytest.mark.parametrize("road_class", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("seed", [0, 7, 2**64 - 1])
def test_default_grid_every_class(lib, road_class, seed):
    compare(lib, road_class=road_class, road_seed=seed)


@pytest.mark.parametrize("points", [16, 17, 210, 992, 999, 1024, 16384, 19683, 16016, 10007, 20011])
def test_grid_lengths(lib, points):
    """small, 2 3 5 7, 31 2^5 and 2^4 7 11 13 (the general radix), powers of two, 3^9, and
    37 27 and primes (Bluestein)."""
    length = 1000.0 if points > 1000 else 10.0 * points / 16
    spacing = length / points
    assert round(length / spacing) == points
    compare(lib, road_seed=points, road_length=length, road_spacing=spacing)


def test_large_prime_grid(lib):
    """199999 points: Bluestein's transforms of length 400000 (a direct sum would take minutes)."""
    compare(lib, road_class=4, road_seed=3, road_spacing=1000.0 / 199999)


@pytest.mark.parametrize("decay", [0.0, 0.5, 100.0])
@pytest.mark.parametrize("track_width", [0.01, 1.5, 10.0])
def test_coherence(lib, decay, track_width):
    compare(lib, track_width, road_seed=11, coherence_decay=decay)


def test_band_and_grid_variants(lib):
    # a band reaching the Nyquist frequency, a narrow band, odd lengths, half-way rounding
    compare(lib, road_spacing=0.25, n_max=100.0)
    compare(lib, n_min=0.5, n_max=0.6)
    compare(lib, road_length=10.25, road_spacing=0.5)   # 20.5 points: 20
    compare(lib, road_length=10.75, road_spacing=0.5)   # 21.5 points: 22
    compare(lib, road_length=123456.0, road_spacing=0.37)
    compare(lib, road_length=1e6, road_spacing=1.0, n_min=0.001)


def test_flat_road(lib):
    rc, road, why = build(lib, road_class=0)
    assert rc == 0, why
    reference = python_road(road_class=0)
    assert road.flat == 1 and not road.zl
    assert (road.n_points, road.spacing) == (reference.n_points, reference.spacing)
    out = [ctypes.c_double(1.0) for _ in range(4)]
    lib.sbw_road_at(ctypes.byref(road), 12.3, *map(ctypes.byref, out))
    assert [v.value for v in out] == [0.0, 0.0, 0.0, 0.0]
    lib.sbw_road_free(ctypes.byref(road))


@pytest.mark.parametrize("kw", [{}, dict(road_class=5, road_seed=99, road_length=777.0, road_spacing=0.07)])
def test_elevation_and_slope(lib, kw):
    """sbw_road_at on the C tables is RoadProfile.elevation_and_slope on the same tables, bit for bit."""
    rc, road, why = build(lib, **kw)
    assert rc == 0, why
    reference = python_road(**kw)
    zl, zr, sl, sr = (tuple(t.tolist()) for t in tables_of(road))
    reference._zl, reference._zr, reference._sl, reference._sr = zl, zr, sl, sr
    length = reference.params.road_length
    xs = np.random.default_rng(1).uniform(-3.0 * length, 5.0 * length, size=5000).tolist()
    xs += [0.0, -0.0, reference.spacing, -reference.spacing, length, -length, 2 * length + 1e-9,
           -1e-300, 1e-300, 5e-324, -7.3, 1e9 + 0.123, -1e12 - 0.5, 1e300, -1e300, 1e17, -2.0**53]
    xs += [k * reference.spacing for k in range(-5, 6)]
    out = [ctypes.c_double() for _ in range(4)]
    refs = list(map(ctypes.byref, out))
    try:
        for x in xs:
            lib.sbw_road_at(ctypes.byref(road), x, *refs)
            assert tuple(v.value for v in out) == reference.elevation_and_slope(x), x
        lib.sbw_road_at(ctypes.byref(road), math.inf, *refs)
        assert all(math.isnan(v.value) for v in out)
    finally:
        lib.sbw_road_free(ctypes.byref(road))


NAN, INF = math.nan, math.inf
BAD = [
    dict(road_class=6), dict(road_class=-1),
    dict(road_length=5.0), dict(road_length=2e6), dict(road_length=NAN), dict(road_length=INF),
    dict(road_spacing=0.0), dict(road_spacing=-0.1), dict(road_spacing=1.5), dict(road_spacing=-INF),
    dict(road_length=10.0, road_spacing=1.0), dict(road_length=1e6, road_spacing=0.4),
    dict(road_spacing=1e-7), dict(road_spacing=0.000123), dict(road_length=1000.0, road_spacing=1000.0 / 2000001),
    dict(n_min=0.0), dict(n_min=20.0), dict(n_min=NAN), dict(n_max=0.0), dict(n_max=150.0),
    dict(n_min=3.0, n_max=2.0), dict(n_min=0.25, n_max=0.25), dict(n_min=1e-19, n_max=1e-20),
    dict(coherence_decay=-1.0), dict(coherence_decay=101.0), dict(coherence_decay=INF),
    dict(track_width=0.0), dict(track_width=-1.0), dict(track_width=10.5), dict(track_width=NAN),
    dict(track_width=INF),
    dict(road_class=9, track_width=0.0), dict(road_length=1.0, n_max=-1.0), dict(n_max=-2.0, coherence_decay=-1.0),
    dict(road_class=0, n_min=12.0),
]


@pytest.mark.parametrize("kw", BAD, ids=[",".join(f"{k}={v}" for k, v in kw.items()) for kw in BAD])
def test_bad_parameters_refused_like_python(lib, kw):
    kw = dict(kw)
    track_width = kw.pop("track_width", 1.5)
    with pytest.raises(ParameterError) as refused:
        python_road(track_width, **kw)
    rc, road, why = build(lib, track_width, **kw)
    assert rc == -1
    assert why == str(refused.value)
    assert road.flat == 1 and not road.zl
    lib.sbw_road_free(ctypes.byref(road))  # harmless on a refused road


def test_short_message_buffer(lib):
    rc, _, why = build(lib, nwhy=12, road_class=6)
    assert rc == -1 and why == "parameter '"


@pytest.mark.parametrize("value", [12.5, -3.0, 10.000000000000002, 1e16, 1.5e16, 123456789012345678.0,
                                   1234567890123456.0, 9999999999999998.0, 1e22, 1.7976931348623157e308,
                                   -0.0001, -1e-05, -5e-324, -2.2250738585072014e-308, -0.1, -1 / 3])
def test_values_printed_as_python_repr(lib, value):
    """The refused value appears as Python's repr(float) would print it."""
    with pytest.raises(ParameterError) as refused:
        python_road(value)
    rc, _, why = build(lib, value)
    assert rc == -1 and why == str(refused.value)

"""The C random streams (vehicle_models/csrc/sbw_rng.c) draw numpy's default generator's numbers.

Every check is against numpy itself (``numpy.random.default_rng`` and ``numpy.random.PCG64``),
bit for bit: the seeded state, the raw 64-bit outputs, doubles, uniforms and standard normals
(10^6 of them for several seeds, which passes through the ziggurat's tail and wedges hundreds of
times), and the state after a block of draws, so that the C consumes exactly the outputs numpy
does. The 128-bit arithmetic is checked both with the compiler's __int128 and with the portable
two-word fallback.
"""

from __future__ import annotations

import ctypes
import subprocess
import sys

import numpy as np
import pytest
from native_c import REPO, build_library

SEEDS = (0, 1, 42, 2**31 - 1, 2**32 + 5, 2**63 - 1, 2**64 - 1)
TAIL = 3.6541528853610088  # where the ziggurat's tail starts


class Rng(ctypes.Structure):
    _fields_ = [("state_high", ctypes.c_uint64), ("state_low", ctypes.c_uint64),
                ("inc_high", ctypes.c_uint64), ("inc_low", ctypes.c_uint64)]


def _declare(lib: ctypes.CDLL) -> ctypes.CDLL:
    p = ctypes.POINTER(Rng)
    dp = ctypes.POINTER(ctypes.c_double)
    u64p = ctypes.POINTER(ctypes.c_uint64)
    lib.sbw_rng_seed.argtypes = [p, ctypes.c_uint64]
    lib.sbw_rng_seed.restype = None
    lib.sbw_rng_next_uint64.argtypes = [p]
    lib.sbw_rng_next_uint64.restype = ctypes.c_uint64
    for name in ("sbw_rng_next_double", "sbw_rng_standard_normal"):
        getattr(lib, name).argtypes = [p]
        getattr(lib, name).restype = ctypes.c_double
    lib.sbw_rng_uniform.argtypes = [p, ctypes.c_double, ctypes.c_double]
    lib.sbw_rng_uniform.restype = ctypes.c_double
    lib.sbw_rng_fill_uint64.argtypes = [p, u64p, ctypes.c_size_t]
    lib.sbw_rng_fill_standard_normal.argtypes = [p, dp, ctypes.c_size_t]
    lib.sbw_rng_fill_uniform.argtypes = [p, ctypes.c_double, ctypes.c_double, dp, ctypes.c_size_t]
    lib.sbw_rng_get_words.argtypes = [p, u64p]
    lib.sbw_rng_set_words.argtypes = [p, u64p]
    lib.sbw_rng_set_words.restype = ctypes.c_int
    for name in ("sbw_rng_fill_uint64", "sbw_rng_fill_standard_normal", "sbw_rng_fill_uniform",
                 "sbw_rng_get_words"):
        getattr(lib, name).restype = None
    return lib


@pytest.fixture(scope="module", params=["int128", "two_words"])
def lib(request, tmp_path_factory):
    extra = ("-DSBW_RNG_NO_INT128",) if request.param == "two_words" else ()
    return _declare(build_library(tmp_path_factory.mktemp(request.param), ["sbw_rng.c"],
                                  name=f"rng_{request.param}", extra=extra))


def seeded(lib: ctypes.CDLL, seed: int) -> Rng:
    r = Rng()
    lib.sbw_rng_seed(ctypes.byref(r), seed)
    return r


def state_of(r: Rng) -> tuple[int, int]:
    """(state, increment) as the 128-bit integers numpy reports."""
    return (r.state_high << 64) | r.state_low, (r.inc_high << 64) | r.inc_low


def numpy_state(bit_generator: np.random.PCG64) -> tuple[int, int]:
    s = bit_generator.state["state"]
    return s["state"], s["inc"]


def fill(lib: ctypes.CDLL, r: Rng, kind: str, n: int, *args: float) -> np.ndarray:
    out = np.empty(n, dtype=np.uint64 if kind == "uint64" else np.float64)
    ptype = ctypes.c_uint64 if kind == "uint64" else ctypes.c_double
    getattr(lib, f"sbw_rng_fill_{kind}")(ctypes.byref(r), *args,
                                         out.ctypes.data_as(ctypes.POINTER(ptype)), n)
    return out


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a.view(np.uint64), b.view(np.uint64)))


@pytest.mark.parametrize("seed", SEEDS)
def test_seed_is_numpy_seed_sequence_and_pcg64(lib, seed):
    assert state_of(seeded(lib, seed)) == numpy_state(np.random.PCG64(seed))
    # default_rng(seed) is the same bit generator
    assert state_of(seeded(lib, seed)) == numpy_state(np.random.default_rng(seed).bit_generator)


def test_many_seeds(lib):
    seeds = np.random.default_rng(20240601).integers(0, 2**64, size=200, dtype=np.uint64)
    for seed in [int(s) for s in seeds] + list(range(40)) + [2**32 - 1, 2**32, 2**48 + 3]:
        assert state_of(seeded(lib, seed)) == numpy_state(np.random.PCG64(seed)), seed


@pytest.mark.parametrize("seed", SEEDS)
def test_raw_outputs(lib, seed):
    r = seeded(lib, seed)
    assert np.array_equal(fill(lib, r, "uint64", 100_000), np.random.PCG64(seed).random_raw(100_000))
    r = seeded(lib, seed)
    assert [lib.sbw_rng_next_uint64(ctypes.byref(r)) for _ in range(5)] == \
        [int(v) for v in np.random.PCG64(seed).random_raw(5)]


@pytest.mark.parametrize("seed", SEEDS[:4])
def test_doubles(lib, seed):
    r = seeded(lib, seed)
    mine = np.array([lib.sbw_rng_next_double(ctypes.byref(r)) for _ in range(20_000)])
    assert same_bits(mine, np.random.default_rng(seed).random(20_000))


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("size", [1, 16, 10_001])
def test_uniform_phases(lib, seed, size):
    """The road's phases: uniform(0, 2 pi, size), twice from one generator."""
    rng = np.random.default_rng(seed)
    r = seeded(lib, seed)
    for _ in range(2):
        assert same_bits(fill(lib, r, "uniform", size, 0.0, 2.0 * np.pi),
                         rng.uniform(0.0, 2.0 * np.pi, size=size))
    assert state_of(r) == numpy_state(rng.bit_generator)


def test_uniform_other_bounds_and_single_draws(lib):
    rng = np.random.default_rng(5)
    r = seeded(lib, 5)
    for low, high in ((-3.5, 1.25), (10.0, 10.0), (1e-300, 1e300)):
        assert same_bits(fill(lib, r, "uniform", 1000, low, high), rng.uniform(low, high, size=1000))
        single = np.array([lib.sbw_rng_uniform(ctypes.byref(r), low, high) for _ in range(100)])
        assert same_bits(single, np.array([rng.uniform(low, high) for _ in range(100)]))


@pytest.mark.parametrize("seed", (0, 42, 2**32 + 5, 2**64 - 1))
def test_standard_normal_million(lib, seed):
    n = 1_000_000
    rng = np.random.default_rng(seed)
    expected = rng.standard_normal(n)
    r = seeded(lib, seed)
    mine = fill(lib, r, "standard_normal", n)
    differ = np.flatnonzero(mine.view(np.uint64) != expected.view(np.uint64))
    assert differ.size == 0, (f"{differ.size} of {n} draws differ, first at {differ[:5]}, "
                              f"max |difference| {np.max(np.abs(mine - expected))}")
    # the same number of raw outputs consumed: the streams continue together
    assert state_of(r) == numpy_state(rng.bit_generator)
    # the sample went through the tail (about 260 draws beyond r) and the wedges
    assert np.count_nonzero(np.abs(mine) > TAIL) > 150


def test_block_equals_single_draws(lib):
    n = 20_000
    r_block, r_single = seeded(lib, 3), seeded(lib, 3)
    block = fill(lib, r_block, "standard_normal", n)
    single = np.array([lib.sbw_rng_standard_normal(ctypes.byref(r_single)) for _ in range(n)])
    assert same_bits(block, single)
    assert state_of(r_block) == state_of(r_single)
    # and numpy's single draws are its block (the premise of the native FMUs' one-at-a-time draws)
    rng = np.random.default_rng(3)
    assert same_bits(np.array([rng.standard_normal() for _ in range(n)]),
                     np.random.default_rng(3).standard_normal(n))
    assert same_bits(single, np.random.default_rng(3).standard_normal(n))


def test_interleaved_draws(lib):
    """A bench step draws normals, uniforms and doubles in turn: the stream stays numpy's."""
    rng = np.random.default_rng(77)
    r = seeded(lib, 77)
    p = ctypes.byref(r)
    for i in range(3000):
        kind = i % 3
        if kind == 0:
            assert lib.sbw_rng_standard_normal(p) == rng.standard_normal()
        elif kind == 1:
            assert lib.sbw_rng_uniform(p, -1.0, 4.0) == rng.uniform(-1.0, 4.0)
        else:
            assert lib.sbw_rng_next_double(p) == rng.random()
    assert state_of(r) == numpy_state(rng.bit_generator)


def test_words_round_trip(lib):
    r = seeded(lib, 9)
    fill(lib, r, "standard_normal", 123)
    words = (ctypes.c_uint64 * 4)()
    lib.sbw_rng_get_words(ctypes.byref(r), words)
    assert list(words) == [r.state_high, r.state_low, r.inc_high, r.inc_low]
    copy = Rng()
    assert lib.sbw_rng_set_words(ctypes.byref(copy), words) == 0
    assert same_bits(fill(lib, copy, "standard_normal", 500), fill(lib, r, "standard_normal", 500))
    even = (ctypes.c_uint64 * 4)(1, 2, 3, 4)
    before = state_of(copy)
    assert lib.sbw_rng_set_words(ctypes.byref(copy), even) == -1
    assert state_of(copy) == before


@pytest.mark.skipif(not sys.platform.startswith("linux"),
                    reason="the generator relies on glibc's correctly rounded exp and log")
def test_ziggurat_header_is_generated():
    done = subprocess.run([sys.executable, str(REPO / "tools" / "make_ziggurat_tables.py"), "--check"],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr

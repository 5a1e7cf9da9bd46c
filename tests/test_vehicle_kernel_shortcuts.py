"""The C vehicle kernel's shortcuts (vehicle_models/csrc/sbw_vehicle_kernel.c) keep the Python's bits.

The kernel gives the same values as :meth:`VehicleModel.derivatives_python` with less work: the
Magic Formula evaluations of the load-transfer fixed point stop after the lateral force, a
wheel's MF slip ``-tan(alpha)`` is computed once for both of its evaluations, and a wheel whose
load the fixed point left unchanged keeps its first lateral force. tests/test_vehicle_kernel.py
compares random states; here each branch of the shortcuts is driven on purpose (a wheel lifted in
one evaluation and not in the other, a load left unchanged) and counted, so that a branch no
state reaches cannot hide; and the kernel's public Magic Formula and relaxation length (now
assembled from the shared halves) are compared with vehicle_models.tire's on their own.
"""

from __future__ import annotations

import ctypes
import dataclasses
import random

import numpy as np
import pytest
import test_native_vehicle as native
from native_c import build_library
from test_vehicle_kernel import model, random_state

from sbw_common.params import parameter_fields
from vehicle_models import kernels, tire, vehicle
from vehicle_models.tire import lateral_force_and_aligning_moment, relaxation_length
from vehicle_models.vehicle import VehicleOutputs

#: the kernel of a derived native plant, for ctypes (the struct's layout stays in C)
ACCESSOR = """#include "sbw_vehicle_plant.h"
const sbw_vehicle_kernel *kernel_of(const sbw_vehicle_plant_derived *d) { return &d->kernel; }
"""


def recorded_loads(m, x, delta, accel, monkeypatch) -> tuple[list[float], list[float]]:
    """The loads of the Python's eight Magic Formula evaluations at x: the fixed point's first
    four (elastic-only loads), then the final four."""
    calls = []

    def recording(t, alpha, fz, mu, camber=0.0):
        calls.append(fz)
        return lateral_force_and_aligning_moment(t, alpha, fz, mu, camber)

    with monkeypatch.context() as patch:
        patch.setattr(vehicle, "lateral_force_and_aligning_moment", recording)
        m.derivatives_python(x, delta, accel)
    assert len(calls) == 8
    return calls[:4], calls[4:]


@pytest.mark.skipif(kernels.compiled() is None, reason="kernels not built")
def test_every_branch_of_the_shortcuts_gives_the_pythons_bits(monkeypatch):
    rng = random.Random(21)
    branches = {"lifted, then down": 0, "down, then lifted": 0, "load unchanged": 0, "load changed": 0}
    models = {"flat": model(0, 0.8), "uneven": model(3, 0.8)}
    for k in range(3000):
        x = random_state(rng)
        name = "flat" if k % 2 else "uneven"
        if k % 3 == 0:
            # mirrored slip angles, no roll, equal front quarter cars on the flat road: the fixed
            # point's lateral force estimate is zero, so the loads stay as they were
            name = "flat"
            x[8], x[10], x[12], x[13] = -x[7], -x[9], 0.0, 0.0
            x[20], x[21] = x[16], x[17]
        m = models[name]
        delta = 0.0 if k % 3 == 0 else rng.uniform(-0.6, 0.6)
        accel = rng.uniform(-9.0, 4.0)
        first, final = recorded_loads(m, x, delta, accel, monkeypatch)
        for fz1, fz2 in zip(first, final, strict=True):
            if fz1 <= 0.0 < fz2:
                branches["lifted, then down"] += 1
            elif fz2 <= 0.0 < fz1:
                branches["down, then lifted"] += 1
            elif fz1 > 0.0:
                branches["load unchanged" if fz1 == fz2 else "load changed"] += 1
        ref_out, out = VehicleOutputs(), VehicleOutputs()
        ref = m.derivatives_python(x, delta, accel, ref_out)
        assert m.derivatives(x, delta, accel, out) == ref
        assert out == ref_out
    assert min(branches.values()) >= 10, branches  # seeded: the counts are fixed


@pytest.fixture(scope="module")
def kernel_lib(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("kernel_shortcuts")
    accessor = tmp / "kernel_of.c"
    accessor.write_text(ACCESSOR)
    lib = build_library(tmp, [*native.SOURCES, accessor], name="kernel_shortcuts")
    p, d = ctypes.c_void_p, ctypes.c_double
    lib.sbw_vehicle_plant_sizeof.restype = ctypes.c_size_t
    lib.sbw_vehicle_plant_sizeof.argtypes = [ctypes.c_int]
    lib.sbw_vehicle_plant_derive.argtypes = [p, p, ctypes.c_char_p, ctypes.c_size_t]
    lib.sbw_vehicle_plant_release.argtypes = [p]
    lib.kernel_of.restype = p
    lib.kernel_of.argtypes = [p]
    lib.sbw_vehicle_magic_formula.argtypes = [p, d, d, d, ctypes.POINTER(d), ctypes.POINTER(d)]
    lib.sbw_vehicle_relaxation_length.restype = d
    lib.sbw_vehicle_relaxation_length.argtypes = [p, d]
    n = ctypes.c_int.in_dll(lib, "sbw_vehicle_plant_n_params").value
    lib.fields = list((native.Field * n).in_dll(lib, "sbw_vehicle_plant_param_fields"))
    return lib


def tires() -> list[tire.MagicFormulaTire]:
    """The shipped tire and a few with every coefficient moved (seeded)."""
    rng = np.random.default_rng(8)
    out = [tire.default_tire()]
    for _ in range(3):
        changes = {}
        for f in parameter_fields(tire.MagicFormulaTire):
            base = getattr(tire.default_tire(), f.name)
            changes[f.name] = base * float(rng.uniform(0.8, 1.2)) if base else float(rng.uniform(0.0, 0.1))
        out.append(dataclasses.replace(tire.default_tire(), **changes))
    return out


@pytest.mark.parametrize("index", range(4))
def test_the_kernels_magic_formula_and_relaxation_length_are_the_pythons(kernel_lib, index):
    t = tires()[index]
    sets = native.parameter_sets()
    sets["tire"] = t
    lib = kernel_lib
    params, derived = native.buffer(lib.sbw_vehicle_plant_sizeof(0)), native.buffer(lib.sbw_vehicle_plant_sizeof(2))
    native.fill(lib, params, native.parameter_values(sets))
    why = ctypes.create_string_buffer(native.WHY)
    assert lib.sbw_vehicle_plant_derive(params, derived, why, native.WHY) == 0, why.value
    try:
        kernel = lib.kernel_of(derived)
        rng = random.Random(index)
        fy, mz = ctypes.c_double(), ctypes.c_double()
        for _ in range(3000):
            alpha = rng.choice((rng.uniform(-0.3, 0.3), rng.uniform(-1.5, 1.5), 0.0))
            fz = rng.choice((rng.uniform(-500.0, 12000.0), 0.0, rng.uniform(0.0, 50.0)))
            mu = rng.choice((rng.uniform(0.05, 1.5), 0.0, -0.2))
            lib.sbw_vehicle_magic_formula(kernel, alpha, fz, mu, ctypes.byref(fy), ctypes.byref(mz))
            assert (fy.value, mz.value) == lateral_force_and_aligning_moment(t, alpha, fz, mu)
            assert lib.sbw_vehicle_relaxation_length(kernel, fz) == relaxation_length(t, fz)
    finally:
        lib.sbw_vehicle_plant_release(derived)

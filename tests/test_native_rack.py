"""The rack actuator in C (vehicle_models/csrc/sbw_rack.c) against its Python reference.

The C model of the future SbwRackActuatorNative.fmu must give the bits of the Python FMU
(fmu_src/models/sbw_rack_actuator.py, run in process) and of RackActuator.advance_python: the same
inputs go to both, step by step, and every output and state is compared bit for bit (a failure
reports the largest difference). The sensor's random draws come either from numpy itself (a
replay generator compiled in: it isolates the model's use of the draws, their order and the
Gauss-Markov resampling, from the generator) or, once it exists, from sbw_rng.c.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math

import numpy as np
import pytest

from fmu_src.models.sbw_rack_actuator import SbwRackActuator
from tests.native_c import CSRC, build_library
from vehicle_models.rack import CurrentSensorParameters, RackActuator, RackParameters
from vehicle_models.steering import SteeringLinkage

#: A generator for sbw_rng.h that hands out the standard-normal draws numpy gave (rng_replay_set);
#: its state_high counts the draws taken, so each sbw_rng keeps its own place in the sequence.
RNG_REPLAY = r"""
#include <math.h>
#include <stddef.h>
#include "sbw_rng.h"
static const double *replay_draws;
static size_t replay_count;
void rng_replay_set(const double *draws, size_t count) { replay_draws = draws; replay_count = count; }
void sbw_rng_seed(sbw_rng *r, uint64_t seed) {
    r->state_high = 0; r->state_low = seed; r->inc_high = 0; r->inc_low = 1;
}
double sbw_rng_standard_normal(sbw_rng *r) {
    return r->state_high < replay_count ? replay_draws[r->state_high++] : NAN;
}
"""

#: sizeof of the C structs, to check the ctypes mirrors below
LAYOUT = r"""
#include <stddef.h>
#include "sbw_rack.h"
size_t layout_params(void) { return sizeof(sbw_rack_params); }
size_t layout_rack(void) { return sizeof(sbw_rack); }
size_t layout_outputs(void) { return sizeof(sbw_rack_outputs); }
"""

PARAMETER_SETS = (RackParameters, CurrentSensorParameters, SteeringLinkage)
OUTPUTS = ("steer_angle", "rack_position", "motor_current", "motor_current_true", "rack_position_true",
           "rack_velocity", "rack_position_reference")
DRAWS = 40000  # replayed draws: two per step, more than any run below takes


class Params(ctypes.Structure):
    _fields_ = [(f.name, ctypes.c_int if f.type in (int, "int") else ctypes.c_double)
                for cls in PARAMETER_SETS for f in dataclasses.fields(cls)]


class Rng(ctypes.Structure):
    _fields_ = [(name, ctypes.c_uint64) for name in ("state_high", "state_low", "inc_high", "inc_low")]


class GaussMarkov(ctypes.Structure):
    _fields_ = [("built", ctypes.c_int)] + [
        (name, ctypes.c_double) for name in ("std", "tau", "value", "phi", "gain", "h")]


class Rack(ctypes.Structure):
    _fields_ = [(name, ctypes.c_double) for name in ("position", "velocity", "current", "integral")] + [
        ("colored", GaussMarkov), ("noise", Rng), ("mass", ctypes.c_double), ("gk", ctypes.c_double),
        ("current_gain", ctypes.c_double), ("k", ctypes.c_double * 17)]


class Outputs(ctypes.Structure):
    _fields_ = [(name, ctypes.c_double) for name in OUTPUTS]


def _declare(lib: ctypes.CDLL) -> ctypes.CDLL:
    P, R, Out, d = ctypes.POINTER(Params), ctypes.POINTER(Rack), ctypes.POINTER(Outputs), ctypes.c_double
    for name, args, result in (
        ("sbw_rack_init", (R, P), None),
        ("sbw_rack_rebuild", (R, P), None),
        ("sbw_rack_fmu_init", (R, P, d, Out), None),
        ("sbw_rack_fmu_step", (R, P, d, d, d, Out), None),
        ("sbw_rack_advance_duration", (R, P, d, d, d), None),
        ("sbw_rack_advance", (ctypes.POINTER(d), ctypes.POINTER(d), d, d, d, ctypes.c_ssize_t), None),
        ("sbw_rack_measure_current", (R, P, d), d),
        ("sbw_rack_friction_force", (P, d), d),
        ("sbw_rack_equivalent_mass", (P,), d),
    ):
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = args, result
    for name in ("layout_params", "layout_rack", "layout_outputs"):
        getattr(lib, name).restype = ctypes.c_size_t
    return lib


GENERATORS = ("replay", "sbw_rng")


@pytest.fixture(scope="module", params=GENERATORS)
def lib(request, tmp_path_factory) -> ctypes.CDLL:
    out = tmp_path_factory.mktemp(f"native_rack_{request.param}")
    (out / "layout.c").write_text(LAYOUT)
    if request.param == "replay":
        (out / "rng_replay.c").write_text(RNG_REPLAY)
        library = build_library(out, ["sbw_rack.c", out / "layout.c", out / "rng_replay.c"], name="rack_replay")
        library.rng_replay_set.argtypes = (ctypes.POINTER(ctypes.c_double), ctypes.c_size_t)
    else:
        if not (CSRC / "sbw_rng.c").exists():
            pytest.skip("sbw_rng.c is not in this branch yet")
        library = build_library(out, ["sbw_rack.c", "sbw_rng.c", out / "layout.c"], name="rack_rng")
    library.generator = request.param
    return _declare(library)


def _params(values: dict) -> tuple[Params, tuple]:
    """The C parameters and the Python parameter sets of the defaults with ``values`` changed."""
    sets = tuple(cls(**{k: v for k, v in values.items() if k in {f.name for f in dataclasses.fields(cls)}})
                 for cls in PARAMETER_SETS)
    p = Params()
    for cls, obj in zip(PARAMETER_SETS, sets, strict=True):
        for f in dataclasses.fields(cls):
            setattr(p, f.name, getattr(obj, f.name))
    return p, sets


def _prepare(lib: ctypes.CDLL, seed: int) -> None:
    """Replay: numpy's draws of default_rng(seed) for the next C run (kept alive on lib)."""
    if lib.generator == "replay":
        lib.draws = np.ascontiguousarray(np.random.default_rng(seed).standard_normal(DRAWS))
        lib.rng_replay_set(lib.draws.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), DRAWS)


def _inputs(n: int, seed: int = 7) -> list[tuple[float, float]]:
    """A handwheel angle (rad) and rack force (N) per step: sine steering with steps and a
    random walk on top, a force that follows it like a tire's aligning load, plus bumps."""
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.normal(0.0, 0.01, n))
    out = []
    for i in range(n):
        s = i / n
        theta = 0.8 * math.sin(2.0 * math.pi * 1.3 * 4.0 * s) + (0.6 if 0.3 < s < 0.5 else 0.0) + walk[i]
        force = 2500.0 * math.sin(2.0 * math.pi * 1.3 * 4.0 * s - 0.3) + 400.0 * math.sin(97.0 * s)
        out.append((float(theta), float(force)))
    return out


def _steps(kind: str, n: int) -> list[float]:
    """Communication step sizes, s."""
    if kind == "change":  # 1 ms, 0.5 ms, 2 ms, then 1 ms with nanosecond-clock jitter
        jitter = [1e-3 * (1.0 + 3e-13 * (-1) ** i) for i in range(n // 4)]
        return [1e-3] * (n // 4) + [5e-4] * (n // 4) + [2e-3] * (n // 4) + jitter
    return [float(kind)] * n


def _python_run(values: dict, steps: list[float], inputs: list[tuple[float, float]]) -> list[tuple]:
    """The Python FMU in process: its outputs after initialisation and after every step, and the
    actuator's motion."""
    slave = SbwRackActuator(instance_name="python")
    for name, value in values.items():
        setattr(slave, name, value)
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.handwheel_angle, slave.rack_force = inputs[0]
    slave.exit_initialization_mode()

    def row() -> tuple:
        a = slave.actuator
        return (*(getattr(slave, name) for name in OUTPUTS), a.position, a.velocity, a.current, a.integral)

    rows, t = [row()], 0.0
    for h, (theta, force) in zip(steps, inputs, strict=False):
        slave.handwheel_angle, slave.rack_force = theta, force
        slave.do_step(t, h)
        t += h
        rows.append(row())
    return rows


def _c_run(lib: ctypes.CDLL, values: dict, steps: list[float], inputs: list[tuple[float, float]]) -> list[tuple]:
    p, sets = _params(values)
    _prepare(lib, sets[1].noise_seed)
    rack, out = Rack(), Outputs()

    def row() -> tuple:
        return (*(getattr(out, name) for name in OUTPUTS), rack.position, rack.velocity, rack.current, rack.integral)

    lib.sbw_rack_fmu_init(ctypes.byref(rack), ctypes.byref(p), inputs[0][0], ctypes.byref(out))
    rows = [row()]
    for h, (theta, force) in zip(steps, inputs, strict=False):
        lib.sbw_rack_fmu_step(ctypes.byref(rack), ctypes.byref(p), theta, force, h, ctypes.byref(out))
        rows.append(row())
    return rows


def _assert_same(c_rows: list[tuple], py_rows: list[tuple], names: tuple[str, ...]) -> None:
    """Bit for bit; else the first differing step and the largest difference of each column."""
    c, py = np.array(c_rows), np.array(py_rows)
    assert c.shape == py.shape
    same = (c == py) | (np.isnan(c) & np.isnan(py))
    if not same.all():
        first = int(np.argwhere(~same.all(axis=1))[0][0])
        worst = {n: float(np.nanmax(np.abs(c[:, j] - py[:, j]))) for j, n in enumerate(names) if not same[:, j].all()}
        raise AssertionError(f"C and Python differ first at row {first}; max |difference| {worst}")


NAMES = (*OUTPUTS, "position", "velocity", "current", "integral")

CASES = {
    "defaults": {},
    "friction": dict(coulomb_friction=900.0, static_friction=1500.0, stribeck_velocity=0.01,
                     viscous_friction=8000.0, friction_smoothing_velocity=0.002),
    "no_friction": dict(coulomb_friction=0.0, static_friction=0.0, viscous_friction=0.0),
    "cogging": dict(cogging_torque=0.08, cogging_periods=6, motor_pole_pairs=7),
    "saturated": dict(max_current=12.0, position_ki=4e7),
    "noise_off": dict(current_noise=0.0, current_colored_noise=0.0, commutation_ripple=0.0,
                      current_offset=0.0, current_resolution=0.0, rack_position_resolution=0.0),
    "noise_loud": dict(current_noise=3.0, current_colored_noise=2.5, current_colored_time_constant=0.003,
                       commutation_ripple=0.3, current_offset=-1.7, current_resolution=0.5,
                       rack_position_resolution=1e-3, noise_seed=123456789),
    "solver": dict(rack_solver_step=2e-4, current_loop_time_constant=0.002, rack_mass=4.0,
                   wheel_steer_inertia=0.3, steering_ratio=11.0, steering_arm=0.09),
}


@pytest.mark.parametrize("step", ["1e-3", "5e-4", "2e-3", "change"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_rack_fmu_equals_the_python_fmu(lib, case, step) -> None:
    """Three seconds of the FMU's initialisation and steps, every output and the motion."""
    values = CASES[case]
    n = {"1e-3": 3000, "5e-4": 6000, "2e-3": 1500, "change": 2400}[step]
    steps, inputs = _steps(step, n), _inputs(n)
    py_rows = _python_run(values, steps, inputs)
    _assert_same(_c_run(lib, values, steps, inputs), py_rows, NAMES)
    if case == "saturated":  # the case does what it is named for
        assert max(abs(r[3]) for r in py_rows) == pytest.approx(12.0, rel=1e-6)


def test_seeds_give_their_own_noise(lib) -> None:
    """Other seeds: other draws, still the Python's (and the noise is really there)."""
    steps, inputs = _steps("1e-3", 500), _inputs(500)
    currents = []
    for seed in (0, 1, 2**31 - 1):
        values = {"noise_seed": seed}
        rows = _c_run(lib, values, steps, inputs)
        _assert_same(rows, _python_run(values, steps, inputs), NAMES)
        currents.append([r[2] for r in rows])
    assert currents[0] != currents[1] != currents[2]


def test_integration_equals_advance_python_and_the_compiled_kernel(lib) -> None:
    """sbw_rack_advance (the loop _kernels.c can call) against RackActuator.advance_python and the
    extension's rack_advance, with the kernel constants of the Python, over 2000 steps of 1 ms."""
    from vehicle_models.kernels import compiled

    values = CASES["friction"] | CASES["cogging"]
    p, sets = _params(values)
    python = RackActuator(*sets)
    python.compiled_advance = None
    rack = Rack()
    lib.sbw_rack_init(ctypes.byref(rack), ctypes.byref(p))
    assert tuple(rack.k) == python.kernel_constants
    assert (rack.mass, rack.gk, rack.current_gain) == (python.mass, python.gk, python.current_gain)
    kernels = compiled()
    state = (ctypes.c_double * 4)()
    for theta, force in _inputs(2000, seed=3):
        python.advance_python(theta, force, 1e-3)
        lib.sbw_rack_advance_duration(ctypes.byref(rack), ctypes.byref(p), theta, force, 1e-3)
        assert (rack.position, rack.velocity, rack.current, rack.integral) == (
            python.position, python.velocity, python.current, python.integral)
    # the plain loop with the extension's arguments
    x_ref = python.reference(0.3)
    start = (python.position, python.velocity, python.current, python.integral)
    state[:] = start
    lib.sbw_rack_advance(rack.k, state, x_ref, 1800.0, 1e-4, 500)
    if kernels is not None:
        assert tuple(state) == kernels.rack_advance(python.kernel_constants, start, x_ref, 1800.0, 1e-4, 500)
    python.advance_python(0.3, 1800.0, 0.05)
    assert tuple(state) == (python.position, python.velocity, python.current, python.integral)


def test_friction_and_mass_equal_the_python(lib) -> None:
    from vehicle_models.rack import equivalent_mass, friction_force

    p, sets = _params(CASES["friction"])
    assert lib.sbw_rack_equivalent_mass(ctypes.byref(p)) == equivalent_mass(sets[0], sets[2])
    for v in (0.0, -0.0, 1e-7, -3e-4, 0.002, -0.05, 0.4, -1.3, 1e3):
        assert lib.sbw_rack_friction_force(ctypes.byref(p), v) == friction_force(sets[0], v)


def test_integer_steps_round_half_to_even(lib) -> None:
    """The number of solver steps is Python's round(duration / rack_solver_step) (halves to even),
    at least one: duration 2.5 and 3.5 solver steps, and one far shorter than a solver step."""
    for values, duration in (({"rack_solver_step": 2e-4}, 5e-4), ({"rack_solver_step": 2e-4}, 7e-4),
                             ({"rack_solver_step": 1e-3}, 1e-5), ({"rack_solver_step": 0.25e-3}, 0.625e-3)):
        p, sets = _params(values)
        python = RackActuator(*sets)
        python.compiled_advance = None
        rack = Rack()
        lib.sbw_rack_init(ctypes.byref(rack), ctypes.byref(p))
        for _ in range(20):
            python.advance_python(0.4, 500.0, duration)
            lib.sbw_rack_advance_duration(ctypes.byref(rack), ctypes.byref(p), 0.4, 500.0, duration)
        assert (rack.position, rack.velocity, rack.current, rack.integral) == (
            python.position, python.velocity, python.current, python.integral)


def test_gauss_markov_is_built_at_the_first_measurement_and_resampled_on_a_new_step(lib) -> None:
    """The coloured noise takes the first sample period; a step within a relative 1e-9 keeps it, a
    new one resamples it (same value), as GaussMarkov.same_step and resample do."""
    values = {"current_colored_time_constant": 0.005}
    p, sets = _params(values)
    python = RackActuator(*sets)
    _prepare(lib, sets[1].noise_seed)
    rack = Rack()
    lib.sbw_rack_init(ctypes.byref(rack), ctypes.byref(p))
    assert rack.colored.built == 0
    for h in (1e-3, 1e-3 * (1 + 5e-10), 2e-3, 2e-3, 5e-4, 5e-4 * (1 - 2e-9)):
        python.advance(0.2, 0.0, h)
        lib.sbw_rack_advance_duration(ctypes.byref(rack), ctypes.byref(p), 0.2, 0.0, h)
        assert lib.sbw_rack_measure_current(ctypes.byref(rack), ctypes.byref(p), h) == python.measure_current(h)
        c, g = rack.colored, python.colored
        assert c.built == 1 and (c.value, c.phi, c.gain, c.h) == (g.value, g.phi, g.gain, g.h)
    assert rack.colored.h == 5e-4 * (1 - 2e-9)  # beyond 1e-9: resampled


def test_ctypes_mirrors_match_the_c_structs(lib) -> None:
    assert lib.layout_params() == ctypes.sizeof(Params)
    assert lib.layout_rack() == ctypes.sizeof(Rack)
    assert lib.layout_outputs() == ctypes.sizeof(Outputs)


def test_a_copied_state_continues_as_the_original(lib) -> None:
    """An FMU state is a copy of sbw_rack (no pointers): restored, it repeats the run bit for bit,
    noise included; sbw_rack_rebuild gives the derived constants back from the parameters."""
    values = CASES["noise_loud"]
    p, sets = _params(values)
    _prepare(lib, sets[1].noise_seed)
    rack, out = Rack(), Outputs()
    lib.sbw_rack_fmu_init(ctypes.byref(rack), ctypes.byref(p), 0.0, ctypes.byref(out))
    inputs = _inputs(400)
    for theta, force in inputs[:200]:
        lib.sbw_rack_fmu_step(ctypes.byref(rack), ctypes.byref(p), theta, force, 1e-3, ctypes.byref(out))
    saved = Rack.from_buffer_copy(rack)

    def run() -> list[tuple]:
        rows = []
        for theta, force in inputs[200:]:
            lib.sbw_rack_fmu_step(ctypes.byref(rack), ctypes.byref(p), theta, force, 1e-3, ctypes.byref(out))
            rows.append(tuple(getattr(out, name) for name in OUTPUTS))
        return rows

    first = run()
    ctypes.memmove(ctypes.byref(rack), ctypes.byref(saved), ctypes.sizeof(Rack))
    derived = (rack.mass, rack.gk, rack.current_gain, tuple(rack.k))
    rack.mass = rack.gk = rack.current_gain = 0.0
    rack.k[:] = [0.0] * 17
    lib.sbw_rack_rebuild(ctypes.byref(rack), ctypes.byref(p))
    assert (rack.mass, rack.gk, rack.current_gain, tuple(rack.k)) == derived
    assert run() == first

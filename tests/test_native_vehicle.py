"""The native vehicle plant (vehicle_models/csrc/sbw_vehicle_plant.c) against the Python plant.

The reference is :class:`vehicle_models.plant.VehiclePlantModel` (with the compiled kernel, and
with the Python equations under ``SBW_KERNELS=python``) and the outputs as the VehiclePlant FMU
publishes them (``fmu_src.models.vehicle_plant.VehiclePlant._publish``). The C plant is filled with the
same parameter values, by name, through its table of parameters, driven with the same inputs, and
every state, output and measurement compared: bit for bit on a flat road (the same equations in
the same order on the same libm), and to rounding on an uneven road, whose tables the C builds by
its own inverse FFT (numpy's and the C's agree to ~1e-16, tests/test_native_road.py).

Also: the generated header is current, the C tables name the FMU's parameters and outputs in its
order, the tire constants and the TIR reader give the Python's numbers, the parameter checks
give the Python's messages, a saved state continues the same run after a rebuild.
"""

from __future__ import annotations

import ast
import ctypes
import dataclasses
import inspect
import math
import shutil
import subprocess
import textwrap
import types
from pathlib import Path

import numpy as np
import pytest
from native_c import CFLAGS, CSRC, build_library

from sbw_common.params import ParameterError, parameter_fields
from vehicle_models import csrc_gen, kernels, tire
from vehicle_models.plant import PlantSettings, VehiclePlantModel
from vehicle_models.road import RoadParameters
from vehicle_models.sensors import VehicleSensorParameters
from vehicle_models.steering import KingpinGeometry, SteeringLinkage
from vehicle_models.tire import DEFAULT_TIR, MagicFormulaTire, default_tire, read_tir
from vehicle_models.vehicle import N_STATES, VehicleOutputs, VehicleParameters

SOURCES = ("sbw_vehicle_kernel.c", "sbw_vehicle_plant.c", "sbw_rng.c", "sbw_road.c")
WHY = 2048
PARAMETER_SETS = (("vehicle", VehicleParameters, ""), ("linkage", SteeringLinkage, ""),
                  ("kingpin", KingpinGeometry, ""), ("road", RoadParameters, ""),
                  ("sensors", VehicleSensorParameters, ""), ("settings", PlantSettings, ""),
                  ("tire", MagicFormulaTire, "tire_"))
#: VehicleOutputs flattened (fz, fy, mz: four each), as sbw_vehicle_outputs lays it out
N_OUT_FIELDS = sum(len(v) if isinstance(v, tuple) else 1 for v in dataclasses.astuple(VehicleOutputs()))


class Field(ctypes.Structure):
    _fields_ = [("name", ctypes.c_char_p), ("type", ctypes.c_int), ("offset", ctypes.c_size_t)]


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    lib = build_library(tmp_path_factory.mktemp("native_vehicle"), SOURCES, name="native_vehicle")
    p, i, d, s = ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_size_t
    lib.sbw_vehicle_plant_sizeof.restype = s
    lib.sbw_vehicle_plant_sizeof.argtypes = [i]
    for name in ("sbw_vehicle_plant_init",):
        getattr(lib, name).argtypes = [p, p, p, ctypes.c_char_p, s]
    for name in ("sbw_vehicle_plant_derive", "sbw_vehicle_plant_rebuild"):
        getattr(lib, name).argtypes = [p, p, ctypes.c_char_p, s]
    lib.sbw_vehicle_plant_advance.argtypes = [p, p, d, d, d, ctypes.c_char_p, s]
    lib.sbw_vehicle_plant_outputs_of.argtypes = [p, p]
    lib.sbw_vehicle_plant_release.argtypes = [p]
    lib.sbw_tire_constants.argtypes = [p, p]
    lib.sbw_tire_read.argtypes = [ctypes.c_char_p, p, ctypes.c_char_p, s]
    lib.sbw_format_float.argtypes = [d, ctypes.c_char_p, s]
    n = ctypes.c_int.in_dll(lib, "sbw_vehicle_plant_n_params").value
    lib.fields = list((Field * n).in_dll(lib, "sbw_vehicle_plant_param_fields"))
    n = ctypes.c_int.in_dll(lib, "sbw_vehicle_plant_n_outputs").value
    lib.output_names = [name.decode() for name in (ctypes.c_char_p * n).in_dll(lib, "sbw_vehicle_plant_output_names")]
    return lib


def buffer(size: int):
    """Zeroed memory of ``size`` bytes, aligned for doubles."""
    return (ctypes.c_double * ((size + 7) // 8))()


def parameter_values(sets: dict, tire_file: str = "") -> dict:
    """The FMU parameter values (name -> value) of the Python parameter sets."""
    values = {}
    for key, cls, prefix in PARAMETER_SETS:
        for f in parameter_fields(cls):
            values[prefix + f.name] = getattr(sets[key], f.name)
    values["tire_file"] = tire_file
    return values


def parameter_sets(changes: dict | None = None) -> dict:
    """The Python parameter sets with ``changes`` ({"vehicle": {...}, "road": {...}, ...})."""
    changes = changes or {}
    sets = {}
    for key, cls, _ in PARAMETER_SETS:
        base = default_tire() if cls is MagicFormulaTire else cls()
        sets[key] = dataclasses.replace(base, **changes.get(key, {}))
    return sets


class NativePlant:
    """The C plant through ctypes: params, derived and state in memory owned here."""

    def __init__(self, lib, values: dict) -> None:
        self.lib = lib
        size = lib.sbw_vehicle_plant_sizeof
        self.params, self.state = buffer(size(0)), buffer(size(1))
        self.derived, self.outputs = buffer(size(2)), buffer(size(3))
        fill(lib, self.params, values)
        why = ctypes.create_string_buffer(WHY)
        if lib.sbw_vehicle_plant_init(self.params, self.derived, self.state, why, WHY) != 0:
            raise ValueError(why.value.decode())

    def advance(self, delta: float, accel: float, duration: float) -> None:
        why = ctypes.create_string_buffer(WHY)
        if self.lib.sbw_vehicle_plant_advance(self.derived, self.state, delta, accel, duration, why, WHY) != 0:
            raise ValueError(why.value.decode())

    def row(self) -> list[float]:
        """x (22), VehicleOutputs (19), measured (3): the state struct's leading doubles."""
        return list(self.state[: N_STATES + N_OUT_FIELDS + 3])

    def fmu_outputs(self) -> dict[str, float]:
        self.lib.sbw_vehicle_plant_outputs_of(self.state, self.outputs)
        return dict(zip(self.lib.output_names, self.outputs, strict=False))

    def rng_state(self) -> tuple[int, int]:
        words = (ctypes.c_uint64 * 4).from_buffer(self.state, 8 * (N_STATES + N_OUT_FIELDS + 3))
        return (words[0] << 64) | words[1], (words[2] << 64) | words[3]

    def close(self) -> None:
        self.lib.sbw_vehicle_plant_release(self.derived)


def fill(lib, params, values: dict) -> None:
    names = {f.name.decode() for f in lib.fields}
    assert names == set(values), f"C has {names ^ set(values)} differently"
    base = ctypes.addressof(params)
    for f in lib.fields:
        value = values[f.name.decode()]
        if f.type == 0:
            ctypes.c_double.from_address(base + f.offset).value = value
        elif f.type == 1:
            ctypes.c_int.from_address(base + f.offset).value = value
        else:
            raw = value.encode()
            ctypes.memmove(base + f.offset, raw + b"\0", len(raw) + 1)


def python_row(plant: VehiclePlantModel) -> list[float]:
    o = plant.out
    return [*plant.state, o.accel_x, o.accel_y, o.accel_y_imu, o.front_grip_utilization, *o.fz, *o.fy, *o.mz,
            o.kingpin_moment, o.rack_force, o.feedback_torque, *plant.measured]


def python_fmu_outputs(plant: VehiclePlantModel, names: list[str]) -> dict[str, float]:
    """The outputs as VehiclePlant.fmu publishes them (its own _publish on a stand-in instance)."""
    from fmu_src.models.vehicle_plant import VehiclePlant

    published = types.SimpleNamespace(plant=plant)
    VehiclePlant._publish(published)
    return {name: getattr(published, name) for name in names}


def drive(kind: str, t: float) -> tuple[float, float]:
    """Road-wheel angle (rad) and acceleration demand (m/s2) at time t of an input sequence."""
    if kind == "sine":
        return 0.04 * math.sin(2.0 * math.pi * 0.7 * t), 0.4
    if kind == "step":
        return (0.0 if t < 0.3 else 0.05), (1.5 if t < 1.0 else -4.0)
    if kind == "slalom":  # hard enough to lift an inner wheel
        return 0.2 * math.sin(2.0 * math.pi * 1.1 * t), -2.0
    raise ValueError(kind)


def run(lib, changes: dict, kind: str, seconds: float, dt: float = 1e-3, durations=None, tire_file: str = ""):
    """Drive the Python and the C plant alike; their rows (state, outputs, measurements and the
    FMU's outputs) after every step, and the C plant's rng state and number of draws."""
    sets = parameter_sets(changes)
    py_tire = read_tir(tire_file) if tire_file else sets["tire"]
    py = VehiclePlantModel(sets["vehicle"], sets["linkage"], sets["kingpin"], py_tire, sets["road"],
                           sets["sensors"], sets["settings"])
    c = NativePlant(lib, parameter_values(sets, tire_file))
    try:
        rows_py, rows_c = [], []

        def record():
            out_py = python_fmu_outputs(py, lib.output_names)
            out_c = c.fmu_outputs()
            rows_py.append(python_row(py) + [out_py[n] for n in lib.output_names])
            rows_c.append(c.row() + [out_c[n] for n in lib.output_names])

        record()
        t, k = 0.0, 0
        while t < seconds - 1e-12:
            step = dt if durations is None else durations[k % len(durations)]
            delta, accel = drive(kind, t)
            py.advance(delta, accel, step)
            c.advance(delta, accel, step)
            record()
            t += step
            k += 1
        return np.array(rows_py), np.array(rows_c), c.rng_state(), 3 * (k + 1), py
    finally:
        c.close()


def relative_difference(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))


FLAT_CASES = {
    "defaults": ({}, "sine"),
    "step and braking": ({}, "step"),
    "slalom, wheel lift": ({"settings": {"speed_init": 30.0}}, "slalom"),
    "bank": ({"road": {"road_bank_angle": 0.1}}, "sine"),
    "negative bank": ({"road": {"road_bank_angle": -0.3}}, "step"),
    "roll parameters": ({"vehicle": {"roll_centre_height_front": 0.08, "roll_centre_height_rear": 0.12,
                                     "roll_stiffness": 70000.0, "roll_damping": 1500.0, "roll_inertia": 350.0,
                                     "roll_stiffness_front_share": 0.65, "sprung_cg_height": 0.58}}, "slalom"),
    "imu offset": ({"vehicle": {"imu_position_x": 0.6, "imu_position_y": -0.3, "imu_position_z": 0.2}}, "sine"),
    "sensor noise and biases": ({"sensors": {"speed_noise": 0.3, "speed_scale_error": 0.02, "yaw_rate_noise": 0.01,
                                             "yaw_rate_bias": -0.004, "lateral_accel_noise": 0.2,
                                             "lateral_accel_bias": 0.15, "sensor_seed": 12345}}, "sine"),
    "low mu": ({"road": {"mu": 0.35}}, "slalom"),
    "slow": ({"settings": {"speed_init": 4.0}}, "step"),
    "standing start": ({"settings": {"speed_init": 0.0}}, "step"),
    "fast": ({"settings": {"speed_init": 40.0}}, "sine"),
    "heavy car": ({"vehicle": {"mass": 2600.0, "yaw_inertia": 4800.0, "cg_to_front_axle": 1.45,
                               "cg_to_rear_axle": 1.55, "cg_height": 0.7, "sprung_cg_height": 0.72,
                               "roll_stiffness": 160000.0, "roll_inertia": 700.0, "unsprung_mass_front": 55.0,
                               "unsprung_mass_rear": 60.0, "sprung_mass_front": 600.0,
                               "suspension_stiffness_front": 60000.0, "drag_area": 1.1}}, "slalom"),
    "steering geometry": ({"linkage": {"steering_ratio": 12.0, "steering_arm": 0.11},
                           "kingpin": {"caster_trail": -0.01, "scrub_radius": -0.02, "kingpin_inclination": 0.3,
                                       "caster_angle": -0.05}}, "sine"),
    "tire coefficients": ({"tire": {"lmuy": 0.9, "pdy1": 1.1, "lky": 1.2, "qdz6": 0.01, "lres": 2.0,
                                    "fnomin": 4500.0, "pty1": 1.8}}, "slalom"),
    "substeps": ({"settings": {"solver_step": 3e-4}}, "sine"),
}


@pytest.mark.parametrize("case", list(FLAT_CASES))
def test_the_c_plant_is_bit_identical_to_the_python_on_a_flat_road(lib, case):
    changes, kind = FLAT_CASES[case]
    rows_py, rows_c, rng_state, draws, py = run(lib, changes, kind, seconds=2.0)
    assert py.model.backend == "c"
    np.testing.assert_array_equal(rows_c, rows_py)
    # the sensors drew exactly three normals per sample, as numpy draws them
    reference = np.random.default_rng(py.sensors.sensor_seed)
    reference.standard_normal(draws)
    state = reference.bit_generator.state["state"]
    assert rng_state == (state["state"], state["inc"])


@pytest.mark.parametrize("case", ["defaults", "slalom, wheel lift", "roll parameters", "imu offset", "substeps"])
def test_the_c_plant_is_bit_identical_to_the_python_equations(lib, case, monkeypatch):
    monkeypatch.setenv(kernels.ENV, "python")
    changes, kind = FLAT_CASES[case]
    rows_py, rows_c, _, _, py = run(lib, changes, kind, seconds=1.0)
    assert py.model.backend == "python"
    np.testing.assert_array_equal(rows_c, rows_py)


def test_communication_steps_of_any_length(lib):
    """n = max(1, ceil(duration / solver_step - slack)) steps of duration / n: whole multiples,
    fractions, a step shorter than the solver's, and a zero-length step."""
    durations = [1e-3, 2.5e-3, 3e-3 + 1e-15, 4e-4, 0.0, 7.77e-3]
    rows_py, rows_c, _, _, _ = run(lib, {"settings": {"solver_step": 1e-3}}, "step", 1.5, durations=durations)
    np.testing.assert_array_equal(rows_c, rows_py)


UNEVEN_CASES = {
    f"class {road_class}": ({"road": {"road_class": road_class, "road_seed": 7 + road_class}}, "sine")
    for road_class in (1, 2, 3, 4, 5)
} | {
    "class 3, bank, roll, imu": ({"road": {"road_class": 3, "road_bank_angle": 0.08, "coherence_decay": 0.5,
                                           "road_length": 300.0, "road_spacing": 0.04},
                                  "vehicle": {"roll_centre_height_front": 0.05, "imu_position_y": 0.2}}, "slalom"),
    "class 4, noisy sensors": ({"road": {"road_class": 4, "n_min": 0.05, "n_max": 5.0},
                                "sensors": {"speed_noise": 0.1, "lateral_accel_noise": 0.3, "sensor_seed": 99}},
                               "step"),
}

#: max relative difference (floor 1) of any state, output or measurement over a run on an uneven
#: road, C against Python: the C road's tables differ from numpy's FFT by ~1e-16 m
UNEVEN_TOLERANCE = 1e-9


@pytest.mark.parametrize("case", list(UNEVEN_CASES))
def test_the_c_plant_follows_the_python_on_an_uneven_road(lib, case, record_property):
    changes, kind = UNEVEN_CASES[case]
    rows_py, rows_c, _, _, _ = run(lib, changes, kind, seconds=3.0)
    difference = relative_difference(rows_c, rows_py)
    record_property("max_relative_difference", difference)
    print(f"{case}: max relative difference {difference:.3g}")
    assert difference <= UNEVEN_TOLERANCE
    assert np.ptp(rows_py[:, 14:22]) > 0.0  # the road did move the quarter cars


# --- the generated header and the tables ----------------------------------------------------


def test_the_generated_header_is_current():
    assert csrc_gen.HEADER.read_text(encoding="utf-8") == csrc_gen.generate(), (
        "vehicle_models/csrc/sbw_plant_constants.h is stale: run sbw-fusion plant-constants")


def test_the_magic_formula_unpacks_the_constants_in_the_declared_order():
    """lateral_force_and_aligning_moment unpacks tire._k by position: its names must be TIRE_K_NAMES."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(tire.lateral_force_and_aligning_moment)))
    unpacked = [node for node in ast.walk(tree) if isinstance(node, ast.Assign)
                and isinstance(node.value, ast.Attribute) and node.value.attr == "_k"]
    assert len(unpacked) == 1
    assert tuple(name.id for name in unpacked[0].targets[0].elts) == tire.TIRE_K_NAMES
    assert len(default_tire()._k) == len(tire.TIRE_K_NAMES)


def test_the_tables_name_the_fmus_parameters_and_outputs_in_its_order(lib):
    from fmu_src.models.vehicle_plant import VehiclePlant

    slave = VehiclePlant(instance_name="native_vehicle_test")
    kinds = {"Real": 0, "Integer": 1, "String": 2}
    parameters = [(v.name, kinds[type(v).__name__]) for v in slave.vars.values() if v.causality.name == "parameter"]
    assert [(f.name.decode(), f.type) for f in lib.fields] == parameters
    outputs = [v.name for v in slave.vars.values() if v.causality.name == "output"]
    assert lib.output_names == outputs


def test_the_tire_constants_are_the_pythons(lib):
    rng = np.random.default_rng(5)
    tires = [default_tire()]
    for _ in range(20):
        changes = {}
        for f in parameter_fields(MagicFormulaTire):
            base = getattr(default_tire(), f.name)
            changes[f.name] = base * float(rng.uniform(0.8, 1.2)) if base else float(rng.uniform(0.0, 0.1))
        tires.append(dataclasses.replace(default_tire(), **changes))
    for t in tires:
        coefficients = (ctypes.c_double * len(parameter_fields(MagicFormulaTire)))(
            *[getattr(t, f.name) for f in parameter_fields(MagicFormulaTire)])
        k = (ctypes.c_double * len(tire.TIRE_K_NAMES))()
        lib.sbw_tire_constants(coefficients, k)
        assert tuple(k) == t._k


@pytest.mark.parametrize("value", [0.0, -0.0, 1.0, 0.1, 1e-05, 1e-4, 1e16, 1e15, 123456789012345.6, 2.0**70,
                                   -2.5e-300, 5e-324, 1.7976931348623157e308, math.pi, 100000.0, math.inf,
                                   -math.inf, math.nan, 0.0001234, 9.223372036854776e18])
def test_floats_are_formatted_as_python_repr(lib, value):
    out = ctypes.create_string_buffer(64)
    lib.sbw_format_float(value, out, 64)
    assert out.value.decode() == repr(value)


def test_random_floats_are_formatted_as_python_repr(lib):
    rng = np.random.default_rng(1)
    out = ctypes.create_string_buffer(64)
    for value in [*rng.standard_normal(300) * 10.0 ** rng.integers(-30, 30, 300), *rng.uniform(0, 1, 200)]:
        lib.sbw_format_float(float(value), out, 64)
        assert out.value.decode() == repr(float(value))


# --- parameter errors ---------------------------------------------------------------------


def python_error(values: dict) -> str:
    """The message of the VehiclePlant FMU's initialisation with these parameter values."""
    from fmu_src.models.vehicle_plant import VehiclePlant

    slave = VehiclePlant(instance_name="native_vehicle_errors")
    for name, value in values.items():
        setattr(slave, name, value)
    with pytest.raises((ParameterError, ValueError)) as err:
        slave.initialize_model()
    return str(err.value)


def native_error(lib, values: dict) -> str:
    with pytest.raises(ValueError) as err:
        NativePlant(lib, values).close()
    return str(err.value)


BAD_PARAMETERS = {
    "mass out of range": {"vehicle": {"mass": 0.0}},
    "no sprung mass": {"vehicle": {"mass": 100.0}},
    "rolls over": {"vehicle": {"roll_stiffness": 1000.0}},
    "not finite": {"road": {"mu": math.nan}},
    "road class": {"road": {"road_class": 7}},
    "negative seed": {"sensors": {"sensor_seed": -1}},
    "too few road points": {"road": {"road_length": 10.0, "road_spacing": 0.9}},
    "too many road points": {"road": {"road_length": 1e6, "road_spacing": 0.01}},
    "n_max below n_min": {"road": {"n_min": 3.0, "n_max": 2.0}},
    "tire pdy1 zero": {"tire": {"pdy1": 0.0}},
    "tire out of range": {"tire": {"pky1": 1.0}},
    "solver step": {"settings": {"solver_step": 0.5}},
    "steering arm": {"linkage": {"steering_arm": 0.0}},
    "kingpin": {"kingpin": {"caster_angle": 0.7}},
    "first error wins": {"tire": {"lmuy": -1.0}, "vehicle": {"mass": -1.0}},
}


@pytest.mark.parametrize("case", list(BAD_PARAMETERS))
def test_bad_parameters_are_refused_with_the_pythons_message(lib, case):
    values = parameter_values(parameter_sets())
    for key, changes in BAD_PARAMETERS[case].items():
        prefix = "tire_" if key == "tire" else ""
        values.update({prefix + name: value for name, value in changes.items()})
    expected = python_error(values)
    assert native_error(lib, values) == expected


def test_bad_inputs_are_refused(lib):
    """A bad step size is refused; a NaN or infinite input is not (it flows through the model, as in
    VehiclePlantModel.advance: the FMU then fails or runs on where its twin does)."""
    c = NativePlant(lib, parameter_values(parameter_sets()))
    try:
        for args, message in [((0.0, 0.0, -1e-3), "step size = -0.001 s is invalid: allowed [0.0, 1000000000.0] s")]:
            with pytest.raises(ValueError) as err:
                c.advance(*args)
            assert str(err.value) == message
        c.advance(0.0, math.inf, 1e-3)
        c.advance(math.nan, 0.0, 1e-3)
    finally:
        c.close()


# --- TIR files ----------------------------------------------------------------------------


def tir_text(**changes: str | None) -> str:
    """The shipped TIR file with some keys' lines replaced (value text) or removed (None)."""
    lines = []
    for line in DEFAULT_TIR.read_text(encoding="utf-8").splitlines():
        key = line.split("=", 1)[0].strip().upper() if "=" in line and line.strip()[:1] not in "!$[{" else ""
        if key in changes:
            if changes[key] is None:
                continue
            line = f"{key} = {changes[key]}"
        lines.append(line)
    return "\n".join(lines) + "\n"


def read_native_tire(lib, path: Path) -> list[float]:
    coefficients = (ctypes.c_double * len(parameter_fields(MagicFormulaTire)))()
    why = ctypes.create_string_buffer(WHY)
    if lib.sbw_tire_read(str(path).encode(), coefficients, why, WHY) != 0:
        raise ValueError(why.value.decode())
    return list(coefficients)


GOOD_TIR = {
    "shipped": {},
    "defaults for omitted keys": {"PTY1": None, "PTY2": None, "LMUY": None, "PHY3": None, "QBZ10": None, "PKY4": None},
    "comments, case, quotes ignored": {"PDY1": "1.05   $ positive, as in ADAMS files", "PCY1": "1.2_5",
                                       "LENGTH": "'Meter'"},
    "numbers as Python reads them": {"QEZ3": "-.5e-1", "QHZ3": "1E-1", "QDZ7": "+0."},
}


@pytest.mark.parametrize("case", list(GOOD_TIR))
def test_a_tir_file_reads_as_in_python(lib, tmp_path, case):
    path = tmp_path / "tire.tir"
    path.write_text(tir_text(**GOOD_TIR[case]), encoding="utf-8")
    expected = read_tir(path)
    assert read_native_tire(lib, path) == [getattr(expected, f.name) for f in parameter_fields(MagicFormulaTire)]


def test_the_plant_runs_a_tir_file_as_the_python(lib, tmp_path):
    path = tmp_path / "scaled.tir"
    path.write_text(tir_text(LMUY="0.85", PDY1="1.2", QBZ9="12.0"), encoding="utf-8")
    rows_py, rows_c, _, _, _ = run(lib, {"tire": {"lmuy": 5.0}}, "slalom", 1.0, tire_file=str(path))
    np.testing.assert_array_equal(rows_c, rows_py)


BAD_TIR = {
    "missing coefficient": ({"QBZ1": None}, "required Magic Formula coefficient QBZ1 is missing"),
    "not a number": ({"QDZ2": "fast"}, "QDZ2 = 'fast' is not a number"),
    "a quoted number is a string": ({"QDZ2": "'0.1'"}, "QDZ2 = '0.1' is not a number"),
    "two underscores": ({"QDZ2": "1__0"}, "QDZ2 = '1__0' is not a number"),
    "units": ({"LENGTH": "'mm'"}, "[UNITS] LENGTH = 'mm' is not supported (SI only)"),
    "range": ({"PCY1": "2.5"}, "parameter 'pcy1' = 2.5 is invalid: allowed (0.0, 2.0]"),
    "pdy1 zero": ({"PDY1": "0"}, "parameter 'pdy1' = 0.0 is invalid: allowed [-3.0, 3.0] excluding 0"),
    "nan": ({"QEZ1": "nan"}, "parameter 'qez1' = nan is invalid: allowed a finite number in [-100.0, 1.0]"),
}


@pytest.mark.parametrize("case", list(BAD_TIR))
def test_a_bad_tir_file_is_refused_naming_the_file_and_line(lib, tmp_path, case):
    changes, message = BAD_TIR[case]
    path = tmp_path / "bad.tir"
    path.write_text(tir_text(**changes), encoding="utf-8")
    with pytest.raises((ValueError, ParameterError)) as python:
        read_tir(path)
    assert message in str(python.value)  # the Python says the same
    with pytest.raises(ValueError) as native:
        read_native_tire(lib, path)
    text = str(native.value)
    assert str(path) in text and message in text
    key = next(iter(changes))
    if "is not" in message:  # a value the reader saw: the C names its line
        line = next(i for i, row in enumerate(path.read_text().splitlines(), 1) if row.startswith(key + " ="))
        assert f"{path}, line {line}: " in text
    if case in ("range", "pdy1 zero", "nan"):
        assert text == str(python.value)


def test_a_missing_tir_file_is_named(lib, tmp_path):
    with pytest.raises(ValueError, match=r"tire_file '.*nowhere\.tir' cannot be read: No such file"):
        read_native_tire(lib, tmp_path / "nowhere.tir")


# --- FMU states ---------------------------------------------------------------------------


def test_a_saved_state_continues_the_same_run_after_a_rebuild(lib):
    values = parameter_values(parameter_sets({"sensors": {"speed_noise": 0.2, "sensor_seed": 3}}))
    c = NativePlant(lib, values)
    for k in range(200):
        c.advance(*drive("slalom", k * 1e-3), 1e-3)
    saved_params, saved_state = bytes(c.params), bytes(c.state)
    expected = []
    for k in range(200, 400):
        c.advance(*drive("slalom", k * 1e-3), 1e-3)
        expected.append(c.row())
    # the same derived struct: rebuild keeps it (same parameters), the state is restored
    derived_before = bytes(c.derived)
    why = ctypes.create_string_buffer(WHY)
    assert lib.sbw_vehicle_plant_rebuild(c.params, c.derived, why, WHY) == 0
    assert bytes(c.derived) == derived_before
    # a fresh instance: params and state copied in, derived rebuilt from the params
    other = NativePlant(lib, parameter_values(parameter_sets()))
    try:
        ctypes.memmove(other.params, saved_params, len(saved_params))
        ctypes.memmove(other.state, saved_state, len(saved_state))
        assert lib.sbw_vehicle_plant_rebuild(other.params, other.derived, why, WHY) == 0, why.value
        got = []
        for k in range(200, 400):
            other.advance(*drive("slalom", k * 1e-3), 1e-3)
            got.append(other.row())
        assert got == expected
    finally:
        other.close()
        c.close()


def test_the_sources_compile_for_windows(tmp_path):
    gcc = shutil.which("x86_64-w64-mingw32-gcc")
    if gcc is None:
        pytest.skip("MinGW-w64 gcc not installed (tools/ensure_win64_toolchain.sh)")
    flags = [f for f in CFLAGS if f != "-fPIC"]
    done = subprocess.run([gcc, *flags, f"-I{CSRC}", "-o", str(tmp_path / "plant.dll"),
                           *(str(CSRC / s) for s in SOURCES), "-lm"], capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr

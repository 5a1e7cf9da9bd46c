"""A serialized state of a Python FMU is data, checked as a whole when it is restored: the
crafted states an adversarial review found to crash the host or to be taken as they were, and a
seeded fuzz of the restore.

Every case runs the FMU in a child process (tests/state_fuzz.py), so that a crash is a failed
test. The expectations are the contract of docs/fmu-reference.md: a crafted state through a
valid header and CRC gives fmi2Error and leaves the instance as it was (its own state serializes
to the same bytes after, and it steps on), whatever it names: the fast path's mirror, a method,
a derived constant, an unknown attribute, a name that is not a string, a parameter out of its
range.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

FUZZ = Path(__file__).parent / "state_fuzz.py"
FMI2_ERROR = 3
COMMON = {
    # finding 1: the mirror replaced, then freed under the shim (a segfault at the next fmi2SetReal)
    "mirror": "it holds '_sbw_mirror', which is not part of a {fmu} state",
    # finding 1: a method shadowed (two errors, then a segfault)
    "method": "it holds 'do_step', which is not part of a {fmu} state",
    # finding 1: a first attribute name that is not a string (a segfault at the third try)
    "key": "malformed payload: an attribute name 1 is not a string",
    # finding 1: unknown attributes were accepted silently
    "unknown": "it holds 'extra_attribute', which is not part of a {fmu} state",
}
CASES = {
    "VehiclePlant": {
        **COMMON,
        # finding 2: a nested solver step of 1e-14 made the next doStep run for hours
        "nested_solver_step": "plant.settings is not part of the state",
        "solver_step": "parameter 'solver_step' = 1e-14 is invalid: allowed [1e-05, 0.01] s",
        "road_seed": "road_seed = 1099511627776 is invalid: allowed [-2147483648, 2147483647]",
        "tire_file": "tire_file is a float, not a str",
    },
    "SbwTorqueEstimator": {
        **COMMON,
        # finding 2: a derived constant taken as stored (the estimator then output -87,069 N.m)
        "force_per_amp": "estimator.do.force_per_amp is not part of the state",
        "motor_to_rack_ratio": "parameter 'motor_to_rack_ratio' = -1000000.0 is invalid",
    },
    "SbwRackActuator": COMMON,
    "Driver": COMMON,
}


def _child(*args: str, timeout: float) -> dict:
    done = subprocess.run([sys.executable, str(FUZZ), *args], capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"the host died (exit {done.returncode}): {done.stderr[-3000:]}"
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("name", list(CASES))
def test_a_crafted_state_is_refused_naming_what_is_wrong_and_changes_nothing(plant_fmus, name) -> None:
    cases = CASES[name]
    report = _child("craft", str(plant_fmus[name]), ",".join(cases), timeout=120)
    for case, words in cases.items():
        for attempt, outcome in enumerate(report[case]):
            where = f"{case}, attempt {attempt + 1}: {outcome['log']}"
            assert outcome["status"] == FMI2_ERROR, where
            assert "fmi2SetFMUstate: " in outcome["log"] and words.format(fmu=name) in outcome["log"], where
            assert outcome["unchanged"], where  # its own state serializes to the same bytes
            assert outcome["seconds"] < 5.0, where
    assert report["steps_after"] == 3  # fmi2SetReal and fmi2DoStep on the fast path, after all of them


@pytest.mark.parametrize(("name", "seed"), [("VehiclePlant", 11), ("SbwRackActuator", 12), ("Driver", 13),
                                            ("SbwTorqueEstimator", 14)])
def test_mutated_states_are_refused_or_restored_never_a_crash_or_a_hang(plant_fmus, name, seed) -> None:
    """The fuzz target: 128 seeded mutations per FMU, eight kinds (tests/state_fuzz.py). Each is
    refused with fmi2Error and leaves the instance as it was, or restores a state that
    serializes and restores again and steps within a second; the true state then continues the
    run bit for bit."""
    report = _child(str(plant_fmus[name]), str(seed), "128", timeout=120)
    assert report["violations"] == []
    assert report["slowest_step"] < 1.0
    assert report["continues_bit_for_bit"]
    outcomes = report["outcomes"]
    # the CRC catches a flipped byte, and the header a cut: fmi2DeSerializeFMUstate refuses them
    assert outcomes["flip"] == {"refused by fmi2DeSerializeFMUstate": 16}
    assert outcomes["truncate"] == {"refused by fmi2DeSerializeFMUstate": 16}
    for kind in ("flip_crc", "insert_crc", "rename", "retype", "add", "remove"):  # these reach the reader
        assert sum(outcomes[kind].values()) == 16 and outcomes[kind].get("refused by fmi2SetFMUstate", 0) > 0, kind
    print(name, json.dumps(outcomes))


# --- the declaration is complete: nothing that changes as a model runs is left out -------------

def _excitation(name: str, t: float) -> dict[str, float]:
    """Inputs that keep every part busy: a weaving plant, a moving rack, a driver on the course,
    the estimator above its minimum speed with its saturation logic changing mode."""
    import math

    weave = math.sin(4.0 * t)
    return {
        "VehiclePlant": {"steer_angle": 0.03 * weave, "accel_cmd": 0.3},
        "SbwRackActuator": {"handwheel_angle": 0.5 * weave, "rack_force": 1500.0 * weave},
        "Driver": {"x": 10.0 + 20.0 * t, "y": -0.5, "yaw": 0.01, "vehicle_speed": 18.0},
        "SbwTorqueEstimator": {"steer_angle": 0.06 + 0.05 * weave, "vehicle_speed": 20.0, "yaw_rate": 0.1,
                               "lateral_accel": 2.0 + 0.2 * math.sin(5.0 * t), "motor_current": 7.0 * weave,
                               "rack_position": 0.004 * weave},
    }[name]


def _tree(value, seen=None):
    """Every value an attribute holds, recursively, as plain data: floats by their bits, arrays by
    their bytes, generators by their state, objects by their fields and slots; code by its name."""
    import struct
    import types

    import numpy as np

    if type(value) is float:
        return ("float", struct.pack("<d", value))
    if value is None or type(value) in (bool, int, str):
        return value
    if type(value) in (list, tuple):
        return (type(value).__name__, tuple(_tree(v) for v in value))
    if type(value) is dict:
        return ("dict", tuple((k, _tree(v)) for k, v in value.items()))
    if type(value) is np.ndarray:
        return ("array", value.dtype.str, value.shape, value.tobytes())
    if type(value) is np.random.Generator:
        return ("generator", repr(value.bit_generator.state))
    if isinstance(value, (types.FunctionType, types.BuiltinFunctionType)) or not hasattr(value, "__dict__") \
            and not hasattr(type(value), "__slots__"):
        return ("opaque", type(value).__qualname__)
    fields = dict(getattr(value, "__dict__", {}))
    for name in getattr(type(value), "__slots__", ()):
        fields[name] = getattr(value, name)
    return (type(value).__qualname__, tuple((k, _tree(v)) for k, v in sorted(fields.items())))


@pytest.mark.parametrize("name", ["VehiclePlant", "SbwRackActuator", "Driver", "Driver-csv", "SbwTorqueEstimator"])
def test_the_declared_state_is_all_that_changes_as_the_model_runs(name, tmp_path) -> None:
    """A state serialized after 600 steps and restored into a fresh instance: one step later, and
    300 steps later, every value the two instances hold (caches, lazily built parts and derived
    constants included) is the same, bit for bit. A field the schema left out that the model
    changes as it runs would differ."""
    import importlib

    from fmu_src.runtime.variables import PLUMBING

    model, _, variant = name.partition("-")
    module = {"VehiclePlant": "vehicle_plant", "SbwRackActuator": "sbw_rack_actuator", "Driver": "driver",
              "SbwTorqueEstimator": "sbw_torque_estimator"}[model]
    cls = getattr(importlib.import_module(f"fmu_src.models.{module}"), model)
    parameters = {}
    if variant == "csv":  # the driver's table is read from the file again, not restored
        table = tmp_path / "steer.csv"
        table.write_text("time,handwheel_angle\n0,0\n0.5,0.3\n1,-0.2\n", encoding="utf-8")
        parameters = {"maneuver": "csv", "csv_path": str(table)}
    h = 1e-3

    def started(instance_name: str):
        slave = cls(instance_name=instance_name)
        slave.setup_experiment(0.0)
        slave.enter_initialization_mode()
        for key, value in parameters.items():
            setattr(slave, key, value)
        slave.exit_initialization_mode()
        return slave

    def step(slave, n: int) -> None:
        for key, value in _excitation(model, n * h).items():
            setattr(slave, key, value)
        slave.do_step(n * h, h)

    first = started("first")
    for n in range(600):
        step(first, n)
    data = cls._fmu_state_to_bytes(first._get_fmu_state())
    fresh = started("fresh")
    fresh._set_fmu_state(cls._fmu_state_from_bytes(data))
    assert cls._fmu_state_to_bytes(fresh._get_fmu_state()) == data
    for n in range(600, 900):
        step(first, n)
        step(fresh, n)
        if n in (600, 899):
            held = [{k: _tree(v) for k, v in s.__dict__.items() if k not in PLUMBING} for s in (first, fresh)]
            assert held[0] == held[1], n

"""A seeded fuzz of a Python FMU's state restore, run in a child process by
tests/test_fmu_state_restore.py (a crash is then a failed test, not a dead run).

``python state_fuzz.py FMU SEED COUNT`` runs the FMU to a state, serializes it, and feeds COUNT
mutations of those bytes to fmi2DeSerializeFMUstate and fmi2SetFMUstate, the kinds of the native
FMU's state fuzz (tests/test_native_plant_fmus.py) and more: bytes flipped (the CRC catches them),
flipped under a recomputed CRC, cut short, grown, and, in the decoded tree under a recomputed
length and CRC (so that the mutation reaches the reader), attributes and fields renamed, retyped,
added and removed. Each must be refused with fmi2Error and leave the instance as it was (its own
state serializes to the same bytes), or restore a state that serializes and restores again and
steps (or fails the step with a message) within STEP_BOUND seconds. Prints one JSON line: the
outcomes per kind, the slowest step, and every violation.

``python state_fuzz.py craft FMU CASE,...`` gives the crafted states of :data:`CRAFTED` instead
(:func:`craft_main`).
"""

from __future__ import annotations

import copy
import json
import os
import struct
import sys
import time
import zlib
from pathlib import Path

import fmpy
import numpy as np
from fmpy.fmi1 import FMICallException

sys.path.insert(0, str(Path(__file__).parent))
from fmu_host import Host  # noqa: E402

H = 1e-3
STEP_BOUND = 1.0
"""s, the most one doStep after a restored state may take (a normal one takes well under 1 ms)."""
EXCITATION = {
    "VehiclePlant": {"steer_angle": 0.02, "accel_cmd": 0.3},
    "SbwRackActuator": {"handwheel_angle": 0.5, "rack_force": 1500.0},
    "Driver": {"x": 10.0, "y": -0.5, "yaw": 0.01, "vehicle_speed": 18.0},
    "SbwTorqueEstimator": {"steer_angle": 0.06, "vehicle_speed": 20.0, "yaw_rate": 0.1, "lateral_accel": 2.0,
                           "motor_current": 7.0, "rack_position": 0.004},
}
KINDS = ("flip", "flip_crc", "truncate", "insert_crc", "rename", "retype", "add", "remove")
#: names a crafted state may try: the fast path's mirror, methods, plumbing, derived fields
NAMES = ("_sbw_mirror", "do_step", "set_real", "_report", "__class__", "__dict__", "vars", "log_queue",
         "instance_name", "_sbw_info", "force_per_amp", "settings", "solver_step", "p", "kernel", "model", "table",
         "block", "_dt", "_beta", "mass", "compiled_advance", "road", "colored", "", "x" * 300)
VALUES = (1, -1, 0, 2**31, 2**64, 2**200, True, False, None, 0.0, -0.0, 1e-14, -1e6, 1e308, float("nan"),
          float("inf"), -float("inf"), "", "x", "\x00", "\ud800", {"L": []}, {"L": [1.0, 2.0, 3.0]}, {"T": [0.0]},
          {"D": []}, {"D": [[1, 2]]}, {"O": ["os:system", {}]}, {"O": ["builtins:object", {"x": 1.0}]},
          {"O": ["vehicle_models.sensors:GaussMarkov", {"value": 0.0, "h": 1e-300}]},
          {"G": ["PCG64", {"D": []}]}, {"G": ["MT19937", 0]}, {"A": ["<f8", [0], 0]}, {"A": ["<f8", [1], 0]})


def _split(data: bytes) -> tuple[bytes, bytes]:
    n_model, n_guid = struct.unpack_from("<II", data, 12)
    head = 32 + n_model + n_guid
    return data[:head], data[head:]


def _reframe(data: bytes, payload: bytes) -> bytes:
    """The envelope of ``data`` around another payload, with its length and CRC-32."""
    head, _ = _split(data)
    return head[:20] + struct.pack("<QI", len(payload), zlib.crc32(payload)) + head[32:] + payload


def _tree(data: bytes) -> tuple[object, bytes]:
    _, payload = _split(data)
    (n_json,) = struct.unpack_from("<Q", payload)
    return json.loads(payload[8:8 + n_json]), payload[8 + n_json:]


def _with_tree(data: bytes, tree: object, blob: bytes) -> bytes:
    text = json.dumps(tree, separators=(",", ":")).encode("utf-8", "surrogatepass")
    return _reframe(data, struct.pack("<Q", len(text)) + text + blob)


def _containers(tree: object) -> list[tuple[object, object]]:
    """Every (container, key) of the tree a mutation can change: dict-node entries (by index),
    object fields (by name), list and tuple items (by index)."""
    found: list[tuple[object, object]] = []

    def walk(node: object) -> None:
        if type(node) is not dict or len(node) != 1:
            return
        ((tag, body),) = node.items()
        if tag == "D":
            for pair in body:
                found.append((pair, 1))
                walk(pair[1])
        elif tag == "O":
            for name, value in body[1].items():
                found.append((body[1], name))
                walk(value)
        elif tag in ("L", "T"):
            for i, value in enumerate(body):
                found.append((body, i))
                walk(value)
        elif tag == "G":
            walk(body[1])

    walk(tree)
    return found


def _names(tree: object) -> list[tuple[object, object]]:
    """Every place that holds a name: (dict-node entry, 0) and (object fields, name)."""
    return [(c, k) for c, k in _containers(tree) if type(c) is dict or (type(c) is list and k == 1)]


def _pick(rng: np.random.Generator, items: list | tuple) -> object:
    return items[int(rng.integers(len(items)))]


def mutate(data: bytes, kind: str, rng: np.random.Generator) -> bytes:
    head, payload = _split(data)
    if kind == "flip":
        b = bytearray(data)
        b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
        return bytes(b)
    if kind == "flip_crc":
        b = bytearray(payload)
        for _ in range(int(rng.integers(1, 4))):
            b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
        return _reframe(data, bytes(b))
    if kind == "truncate":
        return data[:int(rng.integers(len(data)))]
    if kind == "insert_crc":
        at = int(rng.integers(len(payload)))
        extra = rng.integers(0, 256, int(rng.integers(1, 9)), dtype=np.uint8).tobytes()
        return _reframe(data, payload[:at] + extra + payload[at:])
    tree, blob = _tree(data)
    places = _containers(tree)
    if kind == "rename":
        container, key = _pick(rng, _names(tree))
        old = key if type(container) is dict else container[0]
        others = [k for c, k in _names(tree) if type(c) is dict and k != old]  # another field's name
        new = _pick(rng, NAMES) if rng.random() < 0.7 or not others else _pick(rng, others)
        if new == old:
            new = f"{old}_"
        if type(container) is dict:  # an object's field
            container[new] = container.pop(key)
        else:  # a dict-node entry: a name, or (sometimes) not a string at all
            container[0] = new if rng.random() < 0.8 else _pick(rng, (1, None, 2.5, True, ["x"]))
    elif kind == "retype":
        container, key = _pick(rng, places)
        if rng.random() < 0.8:
            value = _pick(rng, VALUES)
        else:  # another node of the state: a structure where another is expected
            other, other_key = _pick(rng, places)
            value = other[other_key]
        container[key] = copy.deepcopy(value)
    elif kind == "add":
        container, key = _pick(rng, places)
        target = container[key]
        value = copy.deepcopy(_pick(rng, VALUES))
        name = _pick(rng, NAMES)
        if type(target) is dict and "O" in target:
            target["O"][1][name] = value
        else:
            tree["D"].append([name, value])
    else:  # remove
        container, key = _pick(rng, places)
        if type(container) is dict:
            del container[key]
        elif container in tree["D"]:
            tree["D"].remove(container)
        else:
            del container[key]
    return _with_tree(data, tree, blob)


# --- crafted states: what an adversarial review found to crash or mislead ---------------------


def _attribute(tree: dict, name: str) -> dict:
    """The fields of the object node of top-level attribute ``name``."""
    return next(value for key, value in tree["D"] if key == name)["O"][1]


def _nested_solver_step(tree: dict) -> None:
    fields = _attribute(tree, "plant")
    settings = {"speed_init": 20.0, "solver_step": 1e-14}
    fields.setdefault("settings", {"O": ["vehicle_models.plant:PlantSettings", settings]})["O"][1].update(settings)


def _set_top(name: str, value: object):
    def craft(tree: dict) -> None:
        for pair in tree["D"]:
            if pair[0] == name:
                pair[1] = value
                return
        tree["D"].append([name, value])

    return craft


def _first_name_not_a_string(tree: dict) -> None:
    tree["D"][0][0] = 1


def _derived_force_per_amp(tree: dict) -> None:
    _attribute(tree, "estimator")["do"]["O"][1]["force_per_amp"] = -1e6


CRAFTED = {
    "mirror": _set_top("_sbw_mirror", None),
    "method": _set_top("do_step", 1.0),
    "key": _first_name_not_a_string,
    "unknown": _set_top("extra_attribute", 1.0),
    "nested_solver_step": _nested_solver_step,
    "solver_step": _set_top("solver_step", 1e-14),
    "force_per_amp": _derived_force_per_amp,
    "motor_to_rack_ratio": _set_top("motor_to_rack_ratio", -1e6),
    "road_seed": _set_top("road_seed", 2**40),
    "tire_file": _set_top("tire_file", 1.0),
}
"""Crafted states, by name: each changes the decoded tree of a true state in place."""


def craft_main(path: str, cases: list[str]) -> dict:
    """Each crafted state in ``cases`` given three times to fmi2DeSerializeFMUstate and
    fmi2SetFMUstate: the statuses, the messages, whether the instance was left as it was; then a
    set and a step on the fast path (which a replaced mirror broke)."""
    host = Host(Path(path), fmpy.extract(path))
    name = host.md.coSimulation.modelIdentifier
    host.init()
    host.set(**EXCITATION[name])
    host.step(200, [])
    data = host.serialized_state()
    report: dict = {}
    for case in cases:
        tree, blob = _tree(data)
        CRAFTED[case](tree)
        crafted = _with_tree(data, tree, blob)
        tries = []
        for _ in range(3):
            host.logs.clear()
            started = time.perf_counter()
            try:
                state = host.fmu.deSerializeFMUstate(crafted)
                try:
                    host.fmu.setFMUstate(state)
                    status = 0
                finally:
                    host.fmu.freeFMUstate(state)
            except FMICallException as exc:
                status = exc.status
            tries.append({"status": status, "log": host.log_text(), "seconds": time.perf_counter() - started,
                          "unchanged": host.serialized_state() == data})
        report[case] = tries
    host.set(**{k: v * 1.5 for k, v in EXCITATION[name].items()})
    report["steps_after"] = len(host.step(3, outputs(host)))
    host.free()
    return report


def outputs(host: Host) -> list[str]:
    return [v.name for v in host.md.modelVariables if v.causality == "output" and v.type == "Real"]


def main(path: str, seed: int, count: int) -> dict:
    host = Host(Path(path), fmpy.extract(path))
    name = host.md.coSimulation.modelIdentifier
    names = outputs(host)
    report = {"outcomes": {k: {} for k in KINDS}, "slowest_step": 0.0, "violations": []}
    rng = np.random.default_rng(seed)
    host.init()
    host.set(**EXCITATION[name])
    host.step(200, [])
    good = host.fmu.getFMUstate()
    data = host.serialized_state()
    expected = host.step(50, names)
    host.fmu.setFMUstate(good)

    def violation(trial: int, kind: str, what: str) -> None:
        report["violations"].append(f"trial {trial} ({kind}): {what}: {host.log_text()[-300:]}")

    def count_outcome(kind: str, outcome: str) -> None:
        report["outcomes"][kind][outcome] = report["outcomes"][kind].get(outcome, 0) + 1

    for trial in range(count):
        kind = KINDS[trial % len(KINDS)]
        mutated = mutate(data, kind, rng)
        host.logs.clear()
        try:
            state = host.fmu.deSerializeFMUstate(mutated)
        except FMICallException:
            count_outcome(kind, "refused by fmi2DeSerializeFMUstate")
            if host.serialized_state() != data:
                violation(trial, kind, "a refused state changed the instance")
            continue
        try:
            host.fmu.setFMUstate(state)
        except FMICallException as exc:
            count_outcome(kind, "refused by fmi2SetFMUstate")
            if exc.status != 3 or "fmi2SetFMUstate: " not in host.log_text():
                violation(trial, kind, f"refused with status {exc.status} and no message")
            if host.serialized_state() != data:
                violation(trial, kind, "a refused state changed the instance")
            continue
        finally:
            host.fmu.freeFMUstate(state)
        count_outcome(kind, "restored")
        again = host.serialized_state()  # a restored state is a valid one: it serializes and restores again
        state = host.fmu.deSerializeFMUstate(again)
        try:
            host.fmu.setFMUstate(state)
        except FMICallException:
            violation(trial, kind, "a restored state does not restore again")
        finally:
            host.fmu.freeFMUstate(state)
        started = time.perf_counter()
        try:
            host.fmu.doStep(currentCommunicationPoint=0.2, communicationStepSize=H)
        except FMICallException:
            if not host.logs:
                violation(trial, kind, "a failed step without a message")
        report["slowest_step"] = max(report["slowest_step"], time.perf_counter() - started)
        host.fmu.setFMUstate(good)  # back to the true state (allowed in any state)
    host.n = 200
    report["continues_bit_for_bit"] = host.step(50, names) == expected
    host.fmu.freeFMUstate(good)
    host.free()
    return report


if __name__ == "__main__":
    if sys.argv[1] == "craft":
        result = craft_main(sys.argv[2], sys.argv[3].split(","))
    else:
        result = main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))
    print(json.dumps(result), flush=True)
    os._exit(0)  # without pythonfmu's exit handlers (see sim_harness/cosim/process.py)

"""Child process of tests/test_fmu_error_paths.py: FMI calls that fail, each repeated, on one FMU.

    python tests/error_path_host.py FMU REPEATS CASE [CASE ...]

Every case gets a fresh instance (fmpy, in this process), makes one failing FMI call
``REPEATS`` times through fmpy's raw functions, then checks that the instance still works
(fmi2Reset, initialisation and a step) and frees it. Before each case it prints
``start CASE`` and after it one line ``result {json}``: the statuses of the calls, the
reference counts of the Python slave, its class and its log queue before and after the calls,
whether the instance survived, and the messages logged. A crash kills this process inside a
case; the parent sees the last ``start`` line without its result.

pythonfmu 0.7.0's wrapper dropped a reference on every failed call (see
fmu_src/runtime/pythonfmu_070.py): the second or third failure freed the slave while it was in use.
"""

from __future__ import annotations

import ctypes
import gc
import json
import os
import struct
import sys
import zlib
from collections.abc import Callable
from pathlib import Path

import fmpy
from fmpy.fmi1 import FMICallException

sys.path.insert(0, str(Path(__file__).parent))
from fmu_host import Host  # noqa: E402

FMI2_OK = 0
#: Byte strings that are not UTF-8 (each is refused by Python's strict decoder too).
NOT_UTF8 = (b"\xff\xfe", b"ok\x80", b"\xc0\xaf", b"\xed\xa0\x80", b"abc\xe2\x82", b"\xf4\x90\x80\x80")
#: Text that is UTF-8 (two, three and four bytes): never refused as "not UTF-8".
UTF8 = (b"caf\xc3\xa9", b"\xe2\x82\xac", b"\xf0\x9f\x98\x80")


def status_of(call: Callable[[], object]) -> int:
    try:
        call()
    except FMICallException as exc:
        return exc.status
    return FMI2_OK


def slave_of(host: Host, name: str) -> object:
    """The Python slave behind the host's instance ``name`` (fmpy runs it in this interpreter)."""
    from fmu_src.runtime.slave_base import SbwSlave

    found = [o for o in gc.get_objects() if isinstance(o, SbwSlave) and o.instance_name == name]
    assert len(found) == 1, found
    return found[0]


def references(slave: object) -> list[int]:
    return [sys.getrefcount(o) for o in (slave, type(slave), slave.log_queue)]


class Raw:
    """fmpy's raw FMI functions on one instance: any array, any bytes, no conversion."""

    def __init__(self, host: Host) -> None:
        self.fmu = host.fmu

    def call(self, function: str, vrs: list[int], values: ctypes.Array) -> None:
        getattr(self.fmu, function)(self.fmu.component, (ctypes.c_uint * len(vrs))(*vrs), len(vrs), values)

    def set_string(self, vr: int, value: bytes | None) -> None:
        self.call("fmi2SetString", [vr], (ctypes.c_char_p * 1)(value))

    def get_string(self, vr: int) -> bytes:
        out = (ctypes.c_char_p * 1)()
        self.call("fmi2GetString", [vr], out)
        return out[0]


def interrupt(*_args: object) -> None:
    raise KeyboardInterrupt


# --- the cases: each prepares a fresh host and returns the call to repeat --------------------

def first(host: Host, kind: str, causality: str = "parameter") -> int:
    return next(v.valueReference for v in host.md.modelVariables if v.type == kind and v.causality == causality)


def unknown_vr(kind: str, setter: bool) -> Callable[[Host, object], Callable[[], None]]:
    ctype = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean": ctypes.c_int,
             "String": ctypes.c_char_p}[kind]

    def case(host: Host, slave: object) -> Callable[[], None]:
        host.init()
        values = (ctype * 1)(b"x" if kind == "String" else 1) if setter else (ctype * 1)()
        function = f"fmi2{'Set' if setter else 'Get'}{kind}"
        return lambda: Raw(host).call(function, [99999], values)

    return case


def set_string_not_utf8(host: Host, slave: object) -> Callable[[], None]:
    vr = first(host, "String")
    host.fmu.setupExperiment(startTime=0.0)
    host.fmu.enterInitializationMode()
    forms = iter(NOT_UTF8 * 100)
    return lambda: Raw(host).set_string(vr, next(forms))


def set_string_null(host: Host, slave: object) -> Callable[[], None]:
    vr = first(host, "String")
    host.fmu.setupExperiment(startTime=0.0)
    host.fmu.enterInitializationMode()
    return lambda: Raw(host).set_string(vr, None)


def get_string_not_encodable(host: Host, slave: object) -> Callable[[], None]:
    vr = first(host, "String")
    host.init()
    name = next(v.name for v in host.md.modelVariables if v.valueReference == vr)
    slave.__dict__[name] = "bad \udcff"  # what a restored state could hold
    return lambda: Raw(host).get_string(vr)


def get_integer_out_of_range(host: Host, slave: object) -> Callable[[], None]:
    vr = first(host, "Integer")
    host.init()
    name = next(v.name for v in host.md.modelVariables if v.valueReference == vr)
    values = iter((1 << 40, 1 << 70, -(1 << 31) - 1) * 100)

    def call() -> None:
        slave.__dict__[name] = next(values)
        Raw(host).call("fmi2GetInteger", [vr], (ctypes.c_int * 1)())

    return call


def get_string_of_a_real(host: Host, slave: object) -> Callable[[], None]:
    host.init()
    return lambda: Raw(host).call("fmi2GetString", [first(host, "Real", "output")], (ctypes.c_char_p * 1)())


def set_boolean_of_a_real(host: Host, slave: object) -> Callable[[], None]:
    host.init()
    return lambda: Raw(host).call("fmi2SetBoolean", [first(host, "Real", "input")], (ctypes.c_int * 1)(1))


def exit_initialization_with_a_bad_parameter(host: Host, slave: object) -> Callable[[], None]:
    host.fmu.setupExperiment(startTime=0.0)
    host.fmu.enterInitializationMode()
    name = next(v.name for v in host.md.modelVariables if v.type == "Real" and v.causality == "parameter")
    slave.__dict__[name] = "not a number"  # refused when the model is built
    return host.fmu.exitInitializationMode


def do_step_too_long(host: Host, slave: object) -> Callable[[], None]:
    host.init()
    return lambda: host.fmu.doStep(0.0, 1e6)


def do_step_interrupted(host: Host, slave: object) -> Callable[[], None]:
    host.init()
    slave.step_model = interrupt  # KeyboardInterrupt inside the model's step
    return lambda: host.fmu.doStep(0.0, 1e-3)


def get_real_interrupted(host: Host, slave: object) -> Callable[[], None]:
    host.init()
    slave.get_real = interrupt  # raised outside every check of the base class
    return lambda: Raw(host).call("fmi2GetReal", [99999], (ctypes.c_double * 1)())


def set_a_broken_state(host: Host, slave: object) -> Callable[[], None]:
    """A state whose header is right (its checksum recomputed) and whose payload is garbage:
    fmi2DeSerializeFMUstate takes it, fmi2SetFMUstate refuses it, every time."""
    host.init()
    model, guid, payload = host.md.coSimulation.modelIdentifier, host.md.guid, b"\x00garbage" * 8
    data = (b"SBWSTATE" + struct.pack("<IIIQI", 1, len(model), len(guid), len(payload), zlib.crc32(payload))
            + model.encode() + guid.encode() + payload)
    state = host.fmu.deSerializeFMUstate(data)
    return lambda: host.fmu.setFMUstate(state)


def serialize_interrupted(host: Host, slave: object) -> Callable[[], None]:
    host.init()
    state = host.fmu.getFMUstate()
    type(slave)._fmu_state_to_bytes = classmethod(interrupt)  # the wrapper calls it on the class
    return lambda: host.fmu.serializeFMUstate(state)


def deserialize_interrupted(host: Host, slave: object) -> Callable[[], None]:
    host.init()
    state = host.fmu.getFMUstate()
    data = bytes(host.fmu.serializeFMUstate(state))
    host.fmu.freeFMUstate(state)
    type(slave)._fmu_state_from_bytes = classmethod(interrupt)
    return lambda: host.fmu.deSerializeFMUstate(data)


def reset_interrupted(host: Host, slave: object) -> Callable[[], None]:
    """fmi2Reset makes pythonfmu construct a new slave; that construction is interrupted once,
    then every call on the instance is refused (it has no Python instance any more)."""
    host.init()
    cls = type(slave)
    original = cls.__init__

    def init_once(self: object, **kwargs: object) -> None:
        cls.__init__ = original
        raise KeyboardInterrupt

    cls.__init__ = init_once
    calls = iter([host.fmu.reset] + [lambda: Raw(host).call("fmi2GetReal", [0], (ctypes.c_double * 1)())] * 1000)
    return lambda: next(calls)()


CASES: dict[str, Callable[[Host, object], Callable[[], None]]] = {
    "set_string_not_utf8": set_string_not_utf8,
    "set_string_null": set_string_null,
    "get_string_not_encodable": get_string_not_encodable,
    "get_integer_out_of_range": get_integer_out_of_range,
    "get_string_of_a_real": get_string_of_a_real,
    "set_boolean_of_a_real": set_boolean_of_a_real,
    **{f"{'set' if setter else 'get'}_{kind.lower()}_unknown_vr": unknown_vr(kind, setter)
       for kind in ("Real", "Integer", "Boolean", "String") for setter in (False, True)},
    "exit_initialization_with_a_bad_parameter": exit_initialization_with_a_bad_parameter,
    "do_step_too_long": do_step_too_long,
    "do_step_interrupted": do_step_interrupted,
    "get_real_interrupted": get_real_interrupted,
    "set_a_broken_state": set_a_broken_state,
    "serialize_interrupted": serialize_interrupted,
    "deserialize_interrupted": deserialize_interrupted,
    "reset_interrupted": reset_interrupted,
}


def strings(host: Host) -> list[str]:
    """Every String value (raw bytes, as text) of the instance."""
    return [Raw(host).get_string(v.valueReference).decode() for v in host.md.modelVariables if v.type == "String"]


def run_case(fmu: str, unzipdir: str, name: str, repeats: int) -> dict[str, object]:
    host = Host(fmu, unzipdir, name=f"case_{name}")
    slave = slave_of(host, f"case_{name}")
    cls, patched = type(slave), dict(type(slave).__dict__)
    call = CASES[name](host, slave)
    kept = strings(host) if name.startswith("set_string") else None
    before = references(slave)
    statuses = [status_of(call) for _ in range(repeats)]
    after = references(slave)
    kept = kept is None or kept == strings(host)
    for attribute in ("_fmu_state_to_bytes", "_fmu_state_from_bytes", "__init__"):  # unpatch
        if cls.__dict__.get(attribute) is not patched.get(attribute):
            if attribute in patched:
                setattr(cls, attribute, patched[attribute])
            else:
                delattr(cls, attribute)
    del slave
    survived = False
    if name != "reset_interrupted":  # that instance is refused for good (checked by its statuses)
        host.fmu.reset()
        host.init()
        host.fmu.doStep(0.0, 1e-3)
        survived = True
    host.fmu.freeInstance()
    return {"statuses": statuses, "before": before, "after": after, "survived": survived,
            "kept": kept, "messages": [m for _, m in host.logs]}


def main() -> None:
    fmu, repeats, cases = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    unzipdir = fmpy.extract(fmu)
    for name in cases:
        print("start", name, flush=True)
        print("result", json.dumps({"case": name, **run_case(fmu, unzipdir, name, repeats)}), flush=True)
    os._exit(0)  # a process that hosted pythonfmu FMUs leaves without their exit handlers


if __name__ == "__main__":
    main()

"""The FMUs against a careless or hostile host: the findings of an adversarial review.

Each test drives the built FMUs through fmpy's low-level API, as a host program would:

1. a state file must never run code (a crafted pickle once ran a shell command);
2. calls outside the FMI 2.0 state chart, and a foreign GUID at fmi2Instantiate, are refused;
3. a set call is all or nothing;
4. instantiate/free cycles do not leak (10 KB per cycle once);
5. one communication step is bounded (h = 1e6 s once blocked the plant for minutes);
6. (``sbw-fusion validate`` and ``simulate`` share one archive check: tests/cosim/test_archive_check.py)
7. value references are printed unsigned (4294967295 was reported as -1).

The expected states come from the standard's table of allowed calls (FMI 2.0.x, section 4.2.4,
co-simulation), written out below, not from the code under test.
"""

from __future__ import annotations

import itertools
import pickle
import struct
import subprocess
import sys
import textwrap
import zlib
from pathlib import Path

import fmpy
import pytest
from fmpy.fmi1 import FMICallException
from fmu_host import Host

NAMES = ("VehiclePlant", "SbwRackActuator", "Driver", "SbwTorqueEstimator")
#: the pythonfmu FMUs and the native estimator (fmu_src/native/), for the findings that are not
#: about Python (pickle, the loader's leaks)
WITH_NATIVE = (*NAMES, "SbwTorqueEstimatorNative")
FMI2_OK, FMI2_ERROR = 0, 3
H = 1e-3
EXCITATION = {
    "VehiclePlant": {"steer_angle": 0.02, "accel_cmd": 0.3},
    "SbwRackActuator": {"handwheel_angle": 0.5, "rack_force": 1500.0},
    "Driver": {"x": 10.0, "y": -0.5, "yaw": 0.01, "vehicle_speed": 18.0},
    # winds the saturation logic to channel 2 and keeps the Kalman filter and trail estimator busy
    "SbwTorqueEstimator": {"steer_angle": 0.06, "vehicle_speed": 20.0, "yaw_rate": 0.1,
                           "lateral_accel": 2.0, "motor_current": 7.0, "rack_position": 0.004},
}
EXCITATION["SbwTorqueEstimatorNative"] = EXCITATION["SbwTorqueEstimator"]


@pytest.fixture(scope="module")
def unzipped(plant_fmus) -> dict[str, str]:
    return {name: fmpy.extract(str(path)) for name, path in plant_fmus.items()}


def status_of(call) -> int:
    try:
        call()
    except FMICallException as exc:
        return exc.status
    return FMI2_OK


def outputs(host: Host) -> list[str]:
    return [v.name for v in host.md.modelVariables if v.causality == "output" and v.type == "Real"]


def run(host: Host, steps: int, name: str) -> list[list[float]]:
    host.set(**EXCITATION[name])
    return host.step(steps, outputs(host))


# --- 1. FMU states that cannot run code ---------------------------------------------------------

class _RunsCode:
    """Unpickling this writes a marker file (what a crafted state did with a shell command)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').write('pwned')",))


def header(model: str, guid: str, payload: bytes, version: int = 1) -> bytes:
    """The documented header of a serialized state (fmu_src/runtime/fmu_state.py), written here anew."""
    return (b"SBWSTATE" + struct.pack("<IIIQI", version, len(model), len(guid), len(payload),
                                      zlib.crc32(payload)) + model.encode() + guid.encode() + payload)


@pytest.mark.parametrize("name", NAMES)
def test_a_crafted_pickle_state_runs_no_code(plant_fmus, unzipped, name, tmp_path) -> None:
    host = Host(plant_fmus[name], unzipped[name])
    try:
        host.init()
        reference = run(host, 3, name)
        bare = pickle.dumps(_RunsCode(tmp_path / "bare"))
        framed = header(name, host.md.guid, pickle.dumps(_RunsCode(tmp_path / "framed")))
        with pytest.raises(FMICallException) as info:  # refused by its header
            host.fmu.deSerializeFMUstate(bare)
        assert info.value.status == FMI2_ERROR
        assert "no SBWSTATE magic" in host.log_text()
        # a well-framed one gets through fmi2DeSerializeFMUstate (the payload is read without
        # an instance to log to) and is refused when it is restored
        state = host.fmu.deSerializeFMUstate(framed)
        with pytest.raises(FMICallException) as info:
            host.fmu.setFMUstate(state)
        assert info.value.status == FMI2_ERROR
        host.fmu.freeFMUstate(state)
        assert "malformed payload" in host.log_text()
        assert not (tmp_path / "bare").exists() and not (tmp_path / "framed").exists()
    finally:
        host.fmu.freeInstance()
    assert len(reference) == 3


def test_the_python_side_never_unpickles_either(plant_fmus, tmp_path) -> None:
    """A host that loads pythonfmu's own binary (no shim) hands the bytes to the class itself."""
    from fmu_src.runtime.slave_base import BrokenState, SbwSlave

    crafted = header("SbwSlave", "x", b"\x00" * 8 + pickle.dumps(_RunsCode(tmp_path / "m")))
    for data in (pickle.dumps(_RunsCode(tmp_path / "m")), crafted):
        state = SbwSlave._fmu_state_from_bytes(data)
        assert isinstance(state, BrokenState), state
    assert not (tmp_path / "m").exists()


def _tampered(good: bytes, other_model: bytes) -> dict[str, tuple[bytes, str]]:
    n_model, n_guid = struct.unpack_from("<II", good, 12)
    guid_at = 32 + n_model
    wrong_guid = bytearray(good)
    wrong_guid[guid_at] = ord("0") if good[guid_at] != ord("0") else ord("1")
    flipped = bytearray(good)
    flipped[-5] ^= 0x40
    return {
        "another model": (other_model, "a state of model"),
        "another version": (good[:8] + struct.pack("<I", 2) + good[12:], "format version 2"),
        "another GUID": (bytes(wrong_guid), "GUID"),
        "truncated": (good[:-7], "truncated"),
        "corrupted": (bytes(flipped), "corrupted"),
        "empty": (b"", "no SBWSTATE magic"),
        "trailing bytes": (good + b"\x00", "after the end of the state"),
    }


@pytest.mark.parametrize("name", WITH_NATIVE)
def test_a_foreign_truncated_or_corrupted_state_is_refused_and_the_instance_untouched(
    plant_fmus, unzipped, name
) -> None:
    other = "Driver" if name != "Driver" else "VehiclePlant"
    donor = Host(plant_fmus[other], unzipped[other], "donor")
    host = Host(plant_fmus[name], unzipped[name], "target")
    twin = Host(plant_fmus[name], unzipped[name], "twin")
    try:
        donor.init()
        run(donor, 2, other)
        other_state = donor.serialized_state()
        for h in (host, twin):
            h.init()
            run(h, 5, name)
        good = host.serialized_state()
        for case, (data, words) in _tampered(good, other_state).items():
            host.logs.clear()
            with pytest.raises(FMICallException) as info:
                host.fmu.deSerializeFMUstate(data)
            assert info.value.status == FMI2_ERROR, case
            assert words in host.log_text(), (case, host.log_text())
        # refused before it touched the instance: it runs on exactly as its twin
        assert run(host, 20, name) == run(twin, 20, name)
    finally:
        for h in (donor, host, twin):
            h.free()


def test_a_state_with_a_forged_checksum_that_does_not_fit_is_refused(plant_fmus, unzipped) -> None:
    """A well-framed state whose objects are not the model's (an attacker can compute a CRC)."""
    name = "SbwTorqueEstimator"
    host = Host(plant_fmus[name], unzipped[name])
    twin = Host(plant_fmus[name], unzipped[name], "twin")
    try:
        for h in (host, twin):
            h.init()
            run(h, 5, name)
        good = host.serialized_state()
        n_model, n_guid = struct.unpack_from("<II", good, 12)
        payload = good[32 + n_model + n_guid:]
        (n_json,) = struct.unpack_from("<Q", payload)
        text = payload[8:8 + n_json].replace(b"sbw_estimator.estimator:FusionEstimator",
                                             b"os:system")
        forged = header(name, host.md.guid, struct.pack("<Q", len(text)) + text + payload[8 + n_json:])
        state = host.fmu.deSerializeFMUstate(forged)  # the frame is fine ...
        with pytest.raises(FMICallException):
            host.fmu.setFMUstate(state)  # ... the content is not
        host.fmu.freeFMUstate(state)
        assert "estimator is a os:system in the state, not a sbw_estimator.estimator:FusionEstimator" \
            in host.log_text()
        assert run(host, 10, name) == run(twin, 10, name)  # the refused state left it as it was
    finally:
        host.free()
        twin.free()


@pytest.mark.parametrize("name", WITH_NATIVE)
def test_a_deserialized_state_reproduces_the_run_bit_for_bit_in_a_fresh_instance(
    plant_fmus, unzipped, name
) -> None:
    first = Host(plant_fmus[name], unzipped[name], "first")
    fresh = Host(plant_fmus[name], unzipped[name], "fresh")
    try:
        first.init()
        run(first, 400, name)  # the estimator: the saturation logic on channel 2 by now
        data = first.serialized_state()
        expected = run(first, 300, name)
        state = fresh.fmu.deSerializeFMUstate(data)
        fresh.fmu.setFMUstate(state)
        fresh.fmu.freeFMUstate(state)
        fresh.n = 400
        assert run(fresh, 300, name) == expected
        assert fresh.serialized_state() == first.serialized_state()  # every leaf: covariances, modes, RNGs
    finally:
        first.free()
        fresh.free()


# --- 2. the FMI 2.0 state chart -------------------------------------------------------------------

# The standard's table of allowed calls (co-simulation), for the states a host can reach here.
ALLOWED_BY_THE_STANDARD = {
    "setupExperiment": {"instantiated"},
    "enterInitializationMode": {"instantiated"},
    "exitInitializationMode": {"initializationMode"},
    "doStep": {"stepComplete"},
    "terminate": {"stepComplete"},
    "getReal": {"initializationMode", "stepComplete", "terminated", "error"},
    "setReal": {"instantiated", "initializationMode", "stepComplete"},
    "getFMUstate": {"instantiated", "initializationMode", "stepComplete", "terminated", "error"},
}


def _reach(host: Host, state: str, vr_in: int) -> None:
    host.fmu.reset()
    if state == "instantiated":
        return
    host.fmu.setupExperiment(startTime=0.0)
    host.fmu.enterInitializationMode()
    if state == "initializationMode":
        return
    host.fmu.exitInitializationMode()
    host.n = 0
    if state == "terminated":
        host.fmu.terminate()
    elif state == "error":
        assert status_of(lambda: host.fmu.doStep(0.0, -H)) == FMI2_ERROR


def _call(host: Host, call: str, vr_in: int):
    return {
        "setupExperiment": lambda: host.fmu.setupExperiment(startTime=0.0),
        "enterInitializationMode": host.fmu.enterInitializationMode,
        "exitInitializationMode": host.fmu.exitInitializationMode,
        "doStep": lambda: host.fmu.doStep(0.0, H),
        "terminate": host.fmu.terminate,
        "getReal": lambda: host.fmu.getReal([vr_in]),
        "setReal": lambda: host.fmu.setReal([vr_in], [0.0]),
        "getFMUstate": lambda: host.fmu.freeFMUstate(host.fmu.getFMUstate()),
    }[call]


@pytest.mark.parametrize("name", ["Driver", "SbwTorqueEstimator", "SbwTorqueEstimatorNative"])
def test_every_call_is_allowed_exactly_where_the_standard_allows_it(plant_fmus, unzipped, name) -> None:
    host = Host(plant_fmus[name], unzipped[name])
    vr_in = next(v.valueReference for v in host.md.modelVariables
                 if v.causality == "input" and v.type == "Real")
    try:
        for state in ("instantiated", "initializationMode", "stepComplete", "terminated", "error"):
            for call, allowed in ALLOWED_BY_THE_STANDARD.items():
                _reach(host, state, vr_in)
                host.logs.clear()
                status = status_of(_call(host, call, vr_in))
                if state in allowed:
                    assert status == FMI2_OK, (state, call, host.log_text())
                else:
                    assert status == FMI2_ERROR, (state, call)
                    assert f"fmi2{call[0].upper()}{call[1:]}: not allowed in the state {state}" \
                        in host.log_text(), host.log_text()
    finally:
        host.fmu.freeInstance()


@pytest.mark.parametrize("name", WITH_NATIVE)
def test_set_and_step_after_terminate_are_refused(plant_fmus, unzipped, name) -> None:
    host = Host(plant_fmus[name], unzipped[name])
    vr_in = next(v.valueReference for v in host.md.modelVariables if v.causality == "input")
    try:
        host.init()
        run(host, 2, name)
        host.fmu.terminate()
        assert status_of(lambda: host.fmu.setReal([vr_in], [1.0])) == FMI2_ERROR
        assert status_of(lambda: host.fmu.doStep(2 * H, H)) == FMI2_ERROR
        assert "fmi2SetReal: not allowed in the state terminated" in host.log_text()
        host.fmu.reset()  # back to instantiated
        assert status_of(lambda: host.fmu.getReal([vr_in])) == FMI2_ERROR
        assert "fmi2GetReal: not allowed in the state instantiated" in host.log_text()
        host.fmu.reset()
        host.init()
        assert len(run(host, 2, name)) == 2
    finally:
        host.free()


def _instantiate_raw(fmu: Path, unzipdir: str, guid: str) -> tuple[bool, list[str]]:
    md = fmpy.read_model_description(str(fmu))
    from fmpy.fmi2 import FMU2Slave

    from sim_harness.cosim.master import make_callbacks

    messages: list[str] = []
    slave = FMU2Slave(guid=guid, unzipDirectory=unzipdir,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="g")
    callbacks = make_callbacks(lambda env, inst, status, cat, msg: messages.append(msg.decode()))
    try:
        slave.instantiate(loggingOn=True, callbacks=callbacks)
    except Exception:  # noqa: BLE001 - fmpy raises a bare Exception for a NULL component
        slave.freeLibrary()
        return False, messages
    slave.freeInstance()
    return True, messages


@pytest.mark.parametrize("name", WITH_NATIVE)
def test_a_foreign_guid_is_refused_at_instantiate(plant_fmus, unzipped, name) -> None:
    ok, messages = _instantiate_raw(plant_fmus[name], unzipped[name], "00000000-bad")
    assert not ok
    assert any("GUID 00000000-bad is not this FMU's" in m for m in messages), messages
    md = fmpy.read_model_description(str(plant_fmus[name]))
    assert _instantiate_raw(plant_fmus[name], unzipped[name], md.guid)[0]


# --- 3. all or nothing ----------------------------------------------------------------------------

@pytest.mark.parametrize("name", WITH_NATIVE)
def test_a_failed_set_changes_nothing(plant_fmus, unzipped, name) -> None:
    host = Host(plant_fmus[name], unzipped[name])
    real_inputs = [v for v in host.md.modelVariables if v.causality == "input" and v.type == "Real"]
    try:
        host.init()
        before = host.fmu.getReal([v.valueReference for v in real_inputs])
        vrs = [v.valueReference for v in real_inputs] + [4000]
        assert status_of(lambda: host.fmu.setReal(vrs, [7.5] * len(vrs))) == FMI2_ERROR
        assert host.fmu.getReal([v.valueReference for v in real_inputs]) == before  # in state error
    finally:
        host.fmu.freeInstance()


# --- 5. a bounded step ----------------------------------------------------------------------------

@pytest.mark.parametrize("name", WITH_NATIVE)
def test_a_huge_step_is_refused_naming_the_bound(plant_fmus, name) -> None:
    """In a subprocess with a timeout: the plant used to integrate 1e6 s for minutes."""
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        import fmpy
        from fmpy.fmi1 import FMICallException
        from fmu_host import Host
        host = Host({str(plant_fmus[name])!r}, fmpy.extract({str(plant_fmus[name])!r}))
        host.init()
        try:
            host.fmu.doStep(0.0, 1e6)
            print("accepted")
        except FMICallException as exc:
            print("status", exc.status)
        print(host.log_text())
        host.fmu.freeInstance()
        import os
        os._exit(0)
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert "status 3" in done.stdout, done.stdout + done.stderr
    assert "must be > 0 and at most 1.0 s" in done.stdout


# --- 7. unsigned value references ---------------------------------------------------------------

@pytest.mark.parametrize("name", WITH_NATIVE)
def test_value_references_are_printed_unsigned(plant_fmus, unzipped, name) -> None:
    host = Host(plant_fmus[name], unzipped[name])
    try:
        host.init()
        assert status_of(lambda: host.fmu.getReal([4294967295])) == FMI2_ERROR
        line = next(m for _, m in host.logs if "unknown value reference" in m)
        assert "unknown value reference 4294967295 (valid: 0.." in line and "-1" not in line
    finally:
        host.fmu.freeInstance()


# --- 4. no leak ---------------------------------------------------------------------------------

LEAK_SCRIPT = """
import ctypes, gc, os, sys
import fmpy
from fmpy.fmi2 import FMU2Slave
path = sys.argv[1]
md = fmpy.read_model_description(path)
fmu = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="leak")
def rss():
    gc.collect()
    ctypes.CDLL("libc.so.6").malloc_trim(0)
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
def cycles(n):
    for _ in range(n):
        fmu.instantiate(loggingOn=False)
        fmu.fmi2FreeInstance(fmu.component)
cycles(1000)  # warm-up: imports, caches, the allocator's arenas
marks = [rss()]
for _ in range(3):
    cycles(1000)
    marks.append(rss())
print(*marks)
os._exit(0)
"""


@pytest.mark.parametrize("name", NAMES)
def test_a_thousand_instantiate_free_cycles_grow_memory_by_less_than_a_megabyte(plant_fmus, name) -> None:
    """Resident memory over three blocks of 1000 cycles after a warm-up: less than 1 MiB per
    block on average (Python's allocator takes memory in 1 MiB arenas, so one block can step)."""
    done = subprocess.run([sys.executable, "-c", LEAK_SCRIPT, str(plant_fmus[name])],
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    marks = [int(m) for m in done.stdout.split()[-4:]]
    blocks = [f"{(b - a) / 1024:.0f}" for a, b in itertools.pairwise(marks)]
    assert marks[-1] - marks[0] < 3 << 20, f"{name}: KiB per 1000 cycles: {', '.join(blocks)}"


def test_the_loader_leaves_no_class_object_behind(plant_fmus, unzipped) -> None:
    """The leak was one class object per instance (pythonfmu 0.7.0's loader)."""
    import gc

    name = "Driver"
    md = fmpy.read_model_description(str(plant_fmus[name]))
    from fmpy.fmi2 import FMU2Slave

    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped[name], modelIdentifier=name,
                      instanceName="c")

    def classes() -> int:
        gc.collect()
        return sum(1 for o in gc.get_objects() if isinstance(o, type) and o.__name__ == name)

    slave.instantiate()
    slave.fmi2FreeInstance(slave.component)
    before = classes()
    for _ in range(20):
        slave.instantiate()
        slave.fmi2FreeInstance(slave.component)
    assert classes() == before

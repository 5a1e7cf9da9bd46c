"""The native plant FMUs (fmu_src/native/plants/ on the FMI layer fmu_src/native/fmi/): each is
its Python twin in C.

The references are not the C code: the twin FMU (its modelDescription, its outputs on the same
inputs, its messages for bad inputs and parameters), fmpy's validator, the C host
tests/native_host/fmu_host.c (which compares a restored run with the original bit for bit),
valgrind, and the serialized layout of fmu_src/native/fmi/sbw_state.c.

Each FMU is checked for: the twin's interface; the twin's outputs, bit for bit, on a seeded
excitation with its default and with other parameters; the twin's messages for NaN, infinite
and huge inputs and for bad parameters; a run and an FMU state round trip in the C host with an
empty environment (and under valgrind, and under Wine on its win64 DLL); mutated state bytes
refused (or read) without a crash, the instance usable after; no allocation in a step; sources
that compile alone into a library that needs libc and libm only and has no mutable global.
"""

from __future__ import annotations

import math
import re
import shutil
import struct
import subprocess
import sys
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from fmu_host import Host
from native_c import REGISTRY, mutable_globals
from native_host_tools import (
    Host as CHost,
)
from native_host_tools import (
    Interface,
    ToolMissingError,
    compile_host,
    find_wine,
    find_wineserver,
    read_outputs,
    unzip_fmu,
    wine_environment,
    write_inputs,
)

from fmu_src.builder.native_fmus import MINGW_GCC

REPO = Path(__file__).resolve().parents[1]
H = 1e-3
EMPTY_ENV = {"PATH": "/usr/bin:/bin"}
VALGRIND = ["valgrind", "--error-exitcode=99", "--leak-check=full", "--errors-for-leak-kinds=definite,indirect"]
linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the C hosts are built and run on Linux")
gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")


def _rack_inputs(t: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A handwheel sine sweep against a rack force that follows it, with noise."""
    hw = 1.2 * np.sin(2 * np.pi * 0.8 * t) + 0.3 * np.sin(2 * np.pi * 3.1 * t)
    return {"handwheel_angle": hw, "rack_force": 2500.0 * np.sin(2 * np.pi * 0.8 * t - 0.3)
            + 80.0 * rng.standard_normal(t.size)}


def _driver_inputs(t: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A car at about 20 m/s entering the double lane change (course at x = 40 m) and weaving."""
    speed = 20.0 + 0.5 * np.sin(2 * np.pi * 0.3 * t) + 0.02 * rng.standard_normal(t.size)
    return {"x": 30.0 + 20.0 * t, "y": 0.8 * np.sin(2 * np.pi * 0.4 * t), "yaw": 0.05 * np.sin(2 * np.pi * 0.4 * t),
            "vehicle_speed": speed}


def _vehicle_inputs(t: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Weaving road-wheel angles with a little noise, a slow throttle and brake sine."""
    steer = 0.03 * np.sin(2 * np.pi * 0.5 * t) + 0.01 * np.sin(2 * np.pi * 2.1 * t) + 1e-4 * rng.standard_normal(t.size)
    return {"steer_angle": steer, "accel_cmd": 0.8 * np.sin(2 * np.pi * 0.3 * t)}


@dataclass(frozen=True)
class Case:
    """A native plant FMU, its twin, an excitation, other parameters, and bad parameters.

    ``rounding(parameters)``: the parameters with which the outputs may differ from the twin's by
    rounding (relative 1e-9): the vehicle's rough roads, whose tables come from the C inverse FFT
    (sbw_road.c), not numpy's. ``state_parameters``: the other parameters of the state test.
    """

    native: str
    twin: str
    inputs: Callable[[np.ndarray, np.random.Generator], dict[str, np.ndarray]]
    other_parameters: tuple[dict[str, object], ...]
    bad_parameters: tuple[dict[str, object], ...]
    steps: int = 2000
    rounding: Callable[[dict[str, object]], bool] = lambda parameters: False
    state_parameters: int = 0


CASES = {
    "SbwRackActuatorNative": Case(
        "SbwRackActuatorNative", "SbwRackActuator", _rack_inputs,
        ({"noise_seed": 12345, "current_resolution": 0.0, "rack_position_resolution": 1e-5, "cogging_torque": 0.05,
          "cogging_periods": 6, "motor_pole_pairs": 4},
         {"current_colored_noise": 0.0, "current_noise": 2.0, "max_current": 20.0, "rack_solver_step": 2e-4}),
        ({"rack_mass": 0.0}, {"motor_pole_pairs": 0}, {"motor_pole_pairs": 51}, {"cogging_periods": -1},
         {"noise_seed": -1}, {"rack_solver_step": math.nan}, {"steering_arm": 2.0}, {"current_noise": math.inf},
         {"steering_ratio": 0.5, "rack_mass": -1.0}, {"steering_arm": 0.0, "current_offset": 500.0}),
    ),
    "DriverNative": Case(
        "DriverNative", "Driver", _driver_inputs,
        ({"maneuver": "sine", "sine_start_time": 0.2, "sine_cycles": 1.5},
         {"maneuver": "chirp", "sine_start_time": 0.1, "chirp_duration": 1.0, "steer_lateral_accel": 4.0},
         {"maneuver": "step", "step_time": 0.3, "step_amplitude": -0.8},
         {"maneuver": "steady_circle", "ramp_start_time": 0.1, "ramp_rate": 1.0},
         {"maneuver": "csv", "csv_path": "@table"},
         {"maneuver": "dlc", "driver_lag": 0.0, "course_start": 35.0}),
        ({"maneuver": "zigzag"}, {"maneuver": "it's"}, {"maneuver": "csv", "csv_path": "@missing"},
         {"maneuver": "csv", "csv_path": "@bad"}, {"sine_frequency": 0.0},
         {"target_speed": 0.0, "steer_lateral_accel": 2.0},
         {"maneuver": "bogus", "target_speed": -1.0}, {"driver_lag": math.nan}),
        state_parameters=4,
    ),
    "VehiclePlantNative": Case(
        "VehiclePlantNative", "VehiclePlant", _vehicle_inputs,
        ({"road_class": 3, "road_seed": 5, "sensor_seed": 9}, {"speed_init": 12.0, "mu": 0.6, "road_bank_angle": 0.05},
         {"tire_file": "@tir", "tire_pcy1": -1.0},  # the twin ignores tire_* with a TIR file
         {"solver_step": 5e-4, "yaw_rate_noise": 0.01, "speed_scale_error": 0.02}),
        ({"mass": 0.0}, {"road_class": 7}, {"sensor_seed": -3}, {"solver_step": 0.5}, {"tire_pcy1": -1.0},
         {"tire_file": "@missing"}, {"tire_file": "@folder"}, {"n_max": 0.005},
         {"road_class": 3, "road_spacing": 0.9, "road_length": 10.0}, {"mass": 0.0, "tire_pcy1": -1.0},
         {"lateral_accel_bias": math.inf}),
        rounding=lambda parameters: int(parameters.get("road_class", 0)) > 0,
    ),
}


# --- fixtures ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def built(plant_fmus) -> dict[str, Path]:
    return plant_fmus


def _case_ids() -> list[str]:
    return list(CASES)


@pytest.fixture(scope="module")
def unzipped(built) -> dict[str, str]:
    return {name: fmpy.extract(str(built[name])) for case in CASES.values() for name in (case.native, case.twin)}


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, str]:
    """The files the parameters name: a steering table, a missing file and a malformed one."""
    folder = tmp_path_factory.mktemp("driver_files")
    t = np.arange(0.0, 3.0, 0.01)
    table = folder / "steer.csv"
    table.write_text("time,handwheel_angle\n" + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in
                                                         zip(t, 0.7 * np.sin(2 * np.pi * 0.9 * t), strict=True)))
    bad = folder / "bad.csv"
    bad.write_text("time,handwheel_angle\n0.0,0.1\n0.5,zero\n")
    return {"@table": str(table), "@missing": str(folder / "missing.csv"), "@bad": str(bad), "@folder": str(folder),
            "@tir": str(REPO / "vehicle_models" / "data" / "pacejka2006_205_60R15.tir")}


def _resolve(values: dict[str, object], files: dict[str, str]) -> dict[str, object]:
    return {k: files.get(v, v) if isinstance(v, str) else v for k, v in values.items()}


def _excitation(case: Case, steps: int | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    n = case.steps if steps is None else steps
    time = np.arange(n) * H
    return time, case.inputs(time, np.random.default_rng(2024))


def _hosts(case: Case, built, unzipped) -> list[Host]:
    return [Host(built[n], unzipped[n], n) for n in (case.native, case.twin)]


def _outputs(host: Host) -> list[str]:
    return [v.name for v in host.md.modelVariables if v.causality == "output" and v.type == "Real"]


def _run(host: Host, columns: dict[str, np.ndarray], n: int, start: int = 0) -> np.ndarray:
    names = _outputs(host)
    rows = []
    for k in range(start, start + n):
        host.set(**{name: column[k] for name, column in columns.items()})
        host.fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
        rows.append(host.reals(names))
    return np.array(rows)


def _first_error(host: Host) -> str:
    """The first error the FMU logged, without the instance name."""
    errors = [m for s, m in host.logs if s >= 3]
    return errors[0].split(": ", 1)[1] if errors else "(no error)"


# --- the interface -----------------------------------------------------------------------------

@pytest.mark.parametrize("name", _case_ids())
def test_the_interface_is_the_twins(built, name) -> None:
    case = CASES[name]
    assert validate_fmu(str(built[case.native])) == []
    native, twin = (fmpy.read_model_description(str(built[n])) for n in (case.native, case.twin))
    fields = ("name", "valueReference", "causality", "variability", "initial", "type", "unit", "start",
              "description", "declaredType")
    assert [tuple(getattr(v, f) for f in fields) for v in native.modelVariables] == \
        [tuple(getattr(v, f) for f in fields) for v in twin.modelVariables]
    assert [(u.name, str(u.baseUnit)) for u in native.unitDefinitions] == \
        [(u.name, str(u.baseUnit)) for u in twin.unitDefinitions]
    for f in ("startTime", "stopTime", "stepSize"):
        assert getattr(native.defaultExperiment, f) == getattr(twin.defaultExperiment, f)
    cs = native.coSimulation
    assert cs.modelIdentifier == case.native and native.guid != twin.guid
    assert not cs.needsExecutionTool and not cs.canBeInstantiatedOnlyOncePerProcess
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    with zipfile.ZipFile(built[case.native]) as zf:
        names = set(zf.namelist())
        root = ElementTree.fromstring(zf.read("modelDescription.xml"))
    assert f"binaries/linux64/{case.native}.so" in names
    if shutil.which(MINGW_GCC):
        assert f"binaries/win64/{case.native}.dll" in names
    c_files = {n.removeprefix("sources/") for n in names if n.startswith("sources/") and n.endswith(".c")}
    assert {f.get("name") for f in root.findall("CoSimulation/SourceFiles/File")} == c_files
    assert not any(n.endswith(".py") or "pythonfmu" in n or n.startswith("resources/") for n in names)


def test_the_parameters_are_checked_in_the_twins_order_with_integers_and_choices(built) -> None:
    """The generated table: Integer ranges and choices, String choices, and the twin's dataclass
    order as the check groups (the vehicle's tire is collected first, the rack's sets in order)."""
    with zipfile.ZipFile(built["SbwRackActuatorNative"]) as zf:
        rack = zf.read("sources/sbw_variables.c").decode()
    assert re.search(r'\{"motor_pole_pairs", SBW_INTEGER, SBW_PARAMETER, .*, 1, 0, 1, 0, 1\.0, 50\.0, NULL, 0, '
                     r'"\[1, 50\]", 0\}', rack)
    assert re.search(r'\{"steering_arm", SBW_REAL, SBW_PARAMETER, .*"\[0\.001, 1\.0\] m", 2\}', rack)
    with zipfile.ZipFile(built["DriverNative"]) as zf:
        driver = zf.read("sources/sbw_variables.c").decode()
    assert 'CHOICES_7[] = {"dlc", "sine", "chirp", "steady_circle", "step", "csv"}' in driver


# --- the twin's outputs ------------------------------------------------------------------------

def _parameter_sets(case: Case) -> list[dict[str, object]]:
    return [{}, *case.other_parameters]


@pytest.mark.parametrize("name", _case_ids())
def test_the_outputs_are_the_twins_bit_for_bit(built, unzipped, files, name) -> None:
    """Every Real output at every step, with the default parameters and the case's others."""
    case = CASES[name]
    _, columns = _excitation(case)
    for parameters in _parameter_sets(case):
        hosts = _hosts(case, built, unzipped)
        try:
            runs = []
            for h in hosts:
                h.init(**_resolve(parameters, files))
                runs.append(_run(h, columns, case.steps))
            native, twin = runs
            if case.rounding(parameters):
                scale = np.maximum(np.abs(twin), np.max(np.abs(twin), axis=0) * 1e-6)
                assert np.max(np.abs(native - twin) / scale) <= 1e-9, parameters
            else:
                differ = np.argwhere(native.view(np.uint64) != twin.view(np.uint64))
                assert differ.size == 0, (parameters, _outputs(hosts[0])[differ[0][1]], differ[0][0],
                                          native[tuple(differ[0])], twin[tuple(differ[0])])
            assert np.ptp(native, axis=0).max() > 0.0  # the outputs move
        finally:
            for h in hosts:
                h.free()


@pytest.mark.parametrize("name", _case_ids())
def test_bad_inputs_fail_as_the_twin_fails(built, unzipped, name) -> None:
    """NaN, infinite and huge values of each input after a few good steps: the same first error
    (or none) from both."""
    case = CASES[name]
    _, columns = _excitation(case, 10)
    seen = set()
    for input_name in columns:
        for value in (math.nan, math.inf, -math.inf, 1e300, -1e300):
            results = []
            for h in _hosts(case, built, unzipped):
                try:
                    h.init()
                    _run(h, columns, 3)
                    columns_bad = {k: v.copy() for k, v in columns.items()}
                    columns_bad[input_name][3:] = value
                    try:
                        _run(h, columns_bad, 2, start=3)
                    except FMICallException:
                        pass
                    results.append(_first_error(h))
                finally:
                    h.fmu.freeInstance()
            assert results[0] == results[1], (input_name, value)
            seen.add(results[0])
    print(sorted(seen))
    assert len(seen) >= 2  # the cases reach different outcomes


@pytest.mark.parametrize("name", _case_ids())
def test_bad_parameters_fail_initialization_as_the_twin_fails(built, unzipped, files, name) -> None:
    case = CASES[name]
    for values in case.bad_parameters:
        messages = []
        for h in _hosts(case, built, unzipped):
            try:
                h.fmu.setupExperiment(startTime=0.0)
                h.set(**_resolve(values, files))
                h.fmu.enterInitializationMode()
                with pytest.raises(FMICallException):
                    h.fmu.exitInitializationMode()
                messages.append(_first_error(h))
            finally:
                h.free(terminate=False)
        assert messages[0] == messages[1], values
        assert "fmi2ExitInitializationMode: initialization failed: " in messages[0], messages[0]


# --- FMU states ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name", _case_ids())
def test_a_state_restores_across_instances_and_parameters(built, unzipped, files, name) -> None:
    """A state of an instance with other parameters (the driver's csv manoeuvre: its table is the
    cache) set into an instance with the defaults continues as the original, and back."""
    case = CASES[name]
    _, columns = _excitation(case, 400)
    other = _resolve(case.other_parameters[case.state_parameters], files)
    a, b = (Host(built[case.native], unzipped[case.native], n) for n in ("a", "b"))
    try:
        a.init(**other)
        b.init()
        _run(a, columns, 200)
        _run(b, columns, 100)
        saved = a.fmu.getFMUstate()
        data = bytes(a.fmu.serializeFMUstate(saved))
        expected = _run(a, columns, 200, start=200)
        restored = b.fmu.deSerializeFMUstate(data)
        b.fmu.setFMUstate(restored)
        b.fmu.freeFMUstate(restored)
        assert np.array_equal(_run(b, columns, 200, start=200).view(np.uint64), expected.view(np.uint64))
        a.fmu.setFMUstate(saved)  # its own state again: the cache kept
        assert np.array_equal(_run(a, columns, 200, start=200).view(np.uint64), expected.view(np.uint64))
        a.fmu.freeFMUstate(saved)
        b.fmu.reset()  # an instance at its defaults: its state into a, which had other parameters
        b.init()
        _run(b, columns, 50)
        fresh = b.fmu.getFMUstate()
        expected = _run(b, columns, 100, start=50)
        a.fmu.setFMUstate(fresh)
        b.fmu.freeFMUstate(fresh)
        assert np.array_equal(_run(a, columns, 100, start=50).view(np.uint64), expected.view(np.uint64))
    finally:
        a.free()
        b.free()


def _reframe(data: bytes, payload: bytes) -> bytes:
    """The envelope of ``data`` around another payload, with its length and CRC-32."""
    n_model, n_guid = struct.unpack_from("<II", data, 12)
    return (data[:20] + struct.pack("<QI", len(payload), zlib.crc32(payload)) + data[32:32 + n_model + n_guid]
            + payload)


@pytest.mark.parametrize("name", _case_ids())
def test_mutated_state_bytes_are_refused_without_a_crash(built, unzipped, name) -> None:
    """400 seeded mutations of a serialized state: bytes flipped (the CRC catches them), flipped
    under a recomputed CRC (the payload's checks), cut short, grown. Each is refused with a
    message or read as a state; either way the instance restores the true state after and
    continues bit for bit."""
    case = CASES[name]
    _, columns = _excitation(case, 300)
    host = Host(built[case.native], unzipped[case.native])
    rng = np.random.default_rng(77)
    outcomes = {"refused": 0, "read": 0}
    try:
        host.init()
        _run(host, columns, 200)
        state = host.fmu.getFMUstate()
        data = bytes(host.fmu.serializeFMUstate(state))
        host.fmu.freeFMUstate(state)
        expected = _run(host, columns, 100, start=200)
        n_model, n_guid = struct.unpack_from("<II", data, 12)
        head = 32 + n_model + n_guid
        payload = data[head:]
        for trial in range(400):
            kind = trial % 4
            if kind == 0:
                b = bytearray(data)
                b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
                mutated = bytes(b)
            elif kind == 1:
                b = bytearray(payload)
                for _ in range(int(rng.integers(1, 4))):
                    b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
                mutated = _reframe(data, bytes(b))
            elif kind == 2:
                mutated = data[:int(rng.integers(len(data)))]
            else:
                at = int(rng.integers(len(payload)))
                extra = rng.integers(0, 256, int(rng.integers(1, 9)), dtype=np.uint8).tobytes()
                mutated = _reframe(data, payload[:at] + extra + payload[at:])
            host.logs.clear()
            try:
                forged = host.fmu.deSerializeFMUstate(mutated)
            except FMICallException:
                outcomes["refused"] += 1
                assert "refused the serialized state: " in host.log_text(), host.log_text()
                continue
            outcomes["read"] += 1
            host.fmu.setFMUstate(forged)
            host.fmu.freeFMUstate(forged)
            try:  # whatever it holds, a step either runs or fails with a message
                host.fmu.doStep(currentCommunicationPoint=0.2, communicationStepSize=H)
            except FMICallException:
                assert host.logs
        assert outcomes["refused"] > 250
        print(outcomes)
        good = host.fmu.deSerializeFMUstate(data)
        host.fmu.setFMUstate(good)
        host.fmu.freeFMUstate(good)
        assert np.array_equal(_run(host, columns, 100, start=200).view(np.uint64), expected.view(np.uint64))
    finally:
        host.fmu.freeInstance()


# --- in the C host: an empty environment, valgrind, Wine -------------------------------------------

@pytest.fixture(scope="module")
def c_host(tmp_path_factory) -> CHost:
    try:
        exe = compile_host(tmp_path_factory.mktemp("linux64_host"), "linux64")
    except ToolMissingError as error:
        pytest.skip(str(error))
    return CHost(exe, EMPTY_ENV)


@pytest.fixture(scope="module")
def wine_host(tmp_path_factory):
    try:
        wine = find_wine()
        folder = tmp_path_factory.mktemp("win64_host")
        exe = compile_host(folder, "win64")
    except ToolMissingError as error:
        pytest.skip(f"{error}: the win64 tests need MinGW-w64 and Wine")
    env = wine_environment(folder / "wineprefix")
    yield CHost(exe, env, wine)
    server = find_wineserver(wine)
    if server is not None:
        subprocess.run([server, "-k"], env=env, capture_output=True, timeout=60, check=False)


def _host_files(case: Case, built, tmp_path: Path, steps: int) -> tuple[Path, Interface, Path, np.ndarray, dict]:
    folder = unzip_fmu(built[case.native], tmp_path / "fmu")
    interface = Interface.of(folder)
    time, columns = _excitation(case, steps)
    return folder, interface, write_inputs(tmp_path / "in.csv", time, columns), time, columns


def _twin_run(case: Case, built, unzipped, columns: dict[str, np.ndarray], steps: int) -> np.ndarray:
    twin = Host(built[case.twin], unzipped[case.twin])
    try:
        twin.init()
        return _run(twin, columns, steps)
    finally:
        twin.free()


@linux
@pytest.mark.parametrize("name", _case_ids())
def test_the_c_host_in_an_empty_environment_gets_the_twins_outputs_and_restores_a_state(
        c_host, built, unzipped, name, tmp_path) -> None:
    """fmu_host run (the twin's outputs, bit for bit) and state (saved after 700 steps, the next
    600 recorded, then again after fmi2SetFMUstate and in a second instance after deserializing:
    the host checks the three are bit-identical), with PATH as the whole environment."""
    case = CASES[name]
    folder, interface, inputs, _, columns = _host_files(case, built, tmp_path, case.steps)
    out = tmp_path / "out.csv"
    vrs = interface.vr_options(list(columns))
    run = c_host.run(c_host.command("run", folder, interface, inputs, out, H, *vrs),
                     c_host.command("state", folder, interface, inputs, 700, 600, H, *vrs))
    assert run.returncode == 0 and "bit-identical" in run.stderr and "fmu_host: ok" in run.stderr, run.explain()
    got = read_outputs(out, interface)
    twin = _twin_run(case, built, unzipped, columns, case.steps)
    for j, output in enumerate(interface.reals):
        assert np.array_equal(got[output].view(np.uint64), twin[:, j].view(np.uint64)), output


@linux
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
@pytest.mark.parametrize("name", _case_ids())
def test_the_c_host_under_valgrind_is_clean(c_host, built, name, tmp_path) -> None:
    case = CASES[name]
    folder, interface, inputs, _, columns = _host_files(case, built, tmp_path, 400)
    vrs = interface.vr_options(list(columns))
    run = c_host.run(c_host.command("run", folder, interface, inputs, tmp_path / "out.csv", H, *vrs),
                     c_host.command("state", folder, interface, inputs, 200, 150, H, *vrs),
                     c_host.command("reload", folder, interface, 3, inputs, *vrs),
                     tool=VALGRIND, timeout=600)
    assert run.returncode == 0 and "ERROR SUMMARY: 0 errors" in run.stderr, run.explain()


@linux
@pytest.mark.parametrize("name", _case_ids())
def test_the_win64_dll_under_wine_gets_the_twins_outputs_and_restores_a_state(
        wine_host, built, unzipped, name, tmp_path) -> None:
    """The same run and state test on the FMU's win64 DLL; Windows' libm may round differently
    from glibc's, so the outputs are the twin's within 1e-9 relative (floor 1e-12)."""
    case = CASES[name]
    folder, interface, inputs, _, columns = _host_files(case, built, tmp_path, case.steps)
    assert (folder / "binaries" / "win64" / f"{case.native}.dll").is_file()
    out = tmp_path / "out.csv"
    vrs = interface.vr_options(list(columns))
    run = wine_host.run(wine_host.command("run", folder, interface, inputs, out, H, *vrs),
                        wine_host.command("state", folder, interface, inputs, 700, 600, H, *vrs), timeout=600)
    assert run.returncode == 0 and "bit-identical" in run.stderr, run.explain()
    got = read_outputs(out, interface)
    twin = _twin_run(case, built, unzipped, columns, case.steps)
    for j, output in enumerate(interface.reals):
        b = twin[:, j]
        assert np.all(np.abs(got[output] - b) <= np.maximum(1e-9 * np.abs(b), 1e-12)), output


# --- the C itself -----------------------------------------------------------------------------------

ALLOC_HOST = r"""
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2_types.h"
extern void *__libc_malloc(size_t), *__libc_calloc(size_t, size_t), *__libc_realloc(void *, size_t);
static long allocations;
void *malloc(size_t n) { allocations++; return __libc_malloc(n); }
void *calloc(size_t a, size_t b) { allocations++; return __libc_calloc(a, b); }
void *realloc(void *p, size_t n) { allocations++; return __libc_realloc(p, n); }
static void logger(fmi2ComponentEnvironment e, fmi2String i, fmi2Status s, fmi2String c, fmi2String m, ...) {
    (void)e; (void)i; (void)s; (void)c; fprintf(stderr, "%s\n", m);
}
static size_t parse(const char *text, fmi2ValueReference *vr) {
    size_t n = 0;
    for (char *end; *text; text = *end ? end + 1 : end) vr[n++] = (fmi2ValueReference)strtoul(text, &end, 10);
    return n;
}
int main(int argc, char **argv) {
    /* so guid inputs outputs scales: inputs and outputs comma-separated value references */
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    fmi2CallbackFunctions cb = {logger, NULL, NULL, NULL, NULL};
    fmi2ValueReference in[64], out[256];
    double u[64], y[256], scale[64];
    size_t nin, nout;
    long before;
    fmi2Component c;
    if (argc != 6 || lib == NULL) return 2;
    nin = parse(argv[3], in);
    nout = parse(argv[4], out);
    for (size_t i = 0; i < nin; i++) scale[i] = strtod(i == 0 ? strtok(argv[5], ",") : strtok(NULL, ","), NULL);
    c = ((fmi2InstantiateTYPE *)dlsym(lib, "fmi2Instantiate"))("a", fmi2CoSimulation, argv[2], "", &cb, 0, 0);
    if (c == NULL) return 3;
    ((fmi2SetupExperimentTYPE *)dlsym(lib, "fmi2SetupExperiment"))(c, 0, 0.0, 0.0, 0, 0.0);
    ((fmi2EnterInitializationModeTYPE *)dlsym(lib, "fmi2EnterInitializationMode"))(c);
    ((fmi2ExitInitializationModeTYPE *)dlsym(lib, "fmi2ExitInitializationMode"))(c);
    fmi2SetRealTYPE *set = (fmi2SetRealTYPE *)dlsym(lib, "fmi2SetReal");
    fmi2GetRealTYPE *get = (fmi2GetRealTYPE *)dlsym(lib, "fmi2GetReal");
    fmi2DoStepTYPE *step = (fmi2DoStepTYPE *)dlsym(lib, "fmi2DoStep");
    before = allocations;
    double t = 0.0;
    for (int k = 0; k < 5000; k++) {
        double h = k % 7 == 3 ? 5e-4 : 1e-3; /* the step size changes now and then */
        for (size_t i = 0; i < nin; i++) u[i] = scale[i] * sin(0.003 * k + i);
        if (set(c, in, nin, u) || step(c, t, h, fmi2True) || get(c, out, nout, y)) return 4;
        t += h;
    }
    printf("%ld\n", allocations - before);
    ((fmi2FreeInstanceTYPE *)dlsym(lib, "fmi2FreeInstance"))(c);
    return 0;
}
"""

#: the amplitude of each FMU's inputs in the allocation test (value-reference order)
ALLOC_SCALES = {"SbwRackActuatorNative": "1.0,2000.0", "DriverNative": "1.0,0.5,0.05,20.0",
                "VehiclePlantNative": "0.05,1.0"}


@gcc
@linux
@pytest.mark.parametrize("name", _case_ids())
def test_a_step_allocates_nothing(built, unzipped, name, tmp_path) -> None:
    """5000 rounds of set, doStep (the step size changing now and then) and get, counted by a host
    whose malloc the FMU calls."""
    case = CASES[name]
    source = tmp_path / "alloc_host.c"
    source.write_text(ALLOC_HOST, encoding="utf-8")
    exe = tmp_path / "alloc_host"
    subprocess.run(["gcc", "-std=gnu99", "-O1", "-rdynamic", "-I", str(REPO / "fmu_src" / "runtime" / "shim"),
                    "-o", str(exe),
                    str(source), "-ldl", "-lm"], check=True)
    interface = Interface.of(built[case.native])
    so = Path(unzipped[case.native]) / "binaries" / "linux64" / f"{case.native}.so"
    done = subprocess.run([str(exe), str(so), interface.guid, ",".join(map(str, interface.inputs.values())),
                           ",".join(map(str, interface.reals.values())), ALLOC_SCALES[name]],
                          capture_output=True, text=True, timeout=120, env=EMPTY_ENV)
    assert done.returncode == 0, done.stderr
    assert int(done.stdout) == 0


@gcc
@linux
@pytest.mark.parametrize("name", _case_ids())
def test_the_sources_compile_alone_into_a_library_of_libc_and_libm_without_mutable_globals(
        built, name, tmp_path) -> None:
    case = CASES[name]
    with zipfile.ZipFile(built[case.native]) as zf:
        zf.extractall(tmp_path, [n for n in zf.namelist() if n.startswith("sources/")])
    objects = []
    for c in sorted((tmp_path / "sources").glob("*.c")):
        obj = tmp_path / f"{c.stem}.o"
        done = subprocess.run(["gcc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2",
                               "-ffp-contract=off", "-fPIC", "-c", str(c), "-o", str(obj)],
                              capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        objects.append(obj)
    table = subprocess.run(["objdump", "-t", *map(str, objects)], capture_output=True, text=True, check=True).stdout
    assert mutable_globals(table) == REGISTRY  # the layer's registry of live handles only
    so = tmp_path / "native.so"
    subprocess.run(["gcc", "-shared", "-o", str(so), *map(str, objects), "-lm"], check=True)
    needed = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True, check=True).stdout
    assert set(re.findall(r"\(NEEDED\).*\[(.+)\]", needed)) <= {"libm.so.6", "libc.so.6"}


def test_the_shipped_c_matches_the_repository(built) -> None:
    from fmu_src.native.specs import NATIVE_FMUS

    for name in CASES:
        with zipfile.ZipFile(built[name]) as zf:
            for path in NATIVE_FMUS[name].files():
                assert zf.read(f"sources/{path.name}") == path.read_bytes(), (name, path.name)

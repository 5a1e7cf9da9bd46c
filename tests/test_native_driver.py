"""The driver in C (vehicle_models/csrc/sbw_driver.c) against its Python reference.

The C model of the future DriverNative.fmu must give the bits of the Python Driver FMU
(fmu_src/models/driver.py, run in process) for every manoeuvre, and the errors of DriverParameters and
read_steering_csv word for word: the same inputs go to both, step by step, and every output and
state is compared bit for bit (a failure reports the largest difference).
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from fmu_src.models.driver import Driver as DriverFmu
from fmu_src.runtime.variables import describe_exception
from sbw_common.params import ParameterError
from tests.native_c import REPO, build_library
from vehicle_models.driver import MANEUVERS, Driver, DriverParameters, dlc_path, read_steering_csv

MAX_STRING = 1024
TRACE = REPO / "scenarios" / "evaluation" / "traces" / "random_steer_60kmh.csv"  # random_steer_60kmh.toml's
OUTPUTS = ("handwheel_angle", "accel_cmd", "path_lateral_reference")


class Params(ctypes.Structure):
    _fields_ = [(f.name, ctypes.c_char * MAX_STRING if f.type in (str, "str") else ctypes.c_double)
                for f in dataclasses.fields(DriverParameters)]


class State(ctypes.Structure):
    _fields_ = [("maneuver", ctypes.c_int)] + [
        (name, ctypes.c_double) for name in ("handwheel", "speed_integral", "sine_amplitude", "step_amplitude")]


class Table(ctypes.Structure):
    _fields_ = [("n", ctypes.c_size_t), ("time", ctypes.POINTER(ctypes.c_double)),
                ("angle", ctypes.POINTER(ctypes.c_double))]


class Outputs(ctypes.Structure):
    _fields_ = [(name, ctypes.c_double) for name in OUTPUTS]


LAYOUT = r"""
#include <stddef.h>
#include "sbw_driver.h"
size_t layout_params(void) { return sizeof(sbw_driver_params); }
size_t layout_state(void) { return sizeof(sbw_driver); }
size_t layout_table(void) { return sizeof(sbw_driver_table); }
"""


@pytest.fixture(scope="module")
def lib(tmp_path_factory) -> ctypes.CDLL:
    out = tmp_path_factory.mktemp("native_driver")
    (out / "layout.c").write_text(LAYOUT)
    library = build_library(out, ["sbw_driver.c", out / "layout.c"], name="driver")
    P, S, T, d = ctypes.POINTER(Params), ctypes.POINTER(State), ctypes.POINTER(Table), ctypes.c_double
    why = (ctypes.POINTER(ctypes.c_char_p), ctypes.c_char_p, ctypes.c_size_t)
    for name, args, result in (
        ("sbw_driver_check_maneuver", (P, ctypes.c_char_p, ctypes.c_size_t), ctypes.c_int),
        ("sbw_driver_check_rules", (P, ctypes.c_char_p, ctypes.c_size_t), ctypes.c_int),
        ("sbw_read_steering_csv", (ctypes.c_char_p, T, *why), ctypes.c_int),
        ("sbw_driver_table_free", (T,), None),
        ("sbw_driver_init", (S, T, P, *why), ctypes.c_int),
        ("sbw_driver_fmu_init", (S, T, P, d, ctypes.POINTER(Outputs), *why), ctypes.c_int),
        ("sbw_driver_fmu_step", (S, P, T, d, d, d, d, d, d, ctypes.POINTER(Outputs)), None),
        ("sbw_driver_open_loop_angle", (S, P, T, d), d),
        ("sbw_driver_path_following_angle", (P, d, d, d, d), d),
        ("sbw_driver_steady_handwheel_angle", (P, d), d),
        ("sbw_dlc_path", (d, d), d),
    ):
        fn = getattr(library, name)
        fn.argtypes, fn.restype = args, result
    for name in ("layout_params", "layout_state", "layout_table"):
        getattr(library, name).restype = ctypes.c_size_t
    return library


def _params(values: dict) -> tuple[Params, DriverParameters]:
    """The C parameters (filled from the Python's by name) and the Python's, defaults but ``values``."""
    py = DriverParameters(**values)
    p = Params()
    for f in dataclasses.fields(DriverParameters):
        value = getattr(py, f.name)
        setattr(p, f.name, value.encode() if isinstance(value, str) else value)
    return p, py


def _raw_params(values: dict) -> Params:
    """C parameters that DriverParameters would refuse (defaults but ``values``)."""
    p = Params()
    for f in dataclasses.fields(DriverParameters):
        value = values.get(f.name, f.default)
        setattr(p, f.name, value.encode() if isinstance(value, str) else value)
    return p


def _c_error(lib, fn, *args) -> tuple[int, str, str]:
    kind, why = ctypes.c_char_p(), ctypes.create_string_buffer(4096)
    status = fn(*args, ctypes.byref(kind), why, len(why))
    return status, (kind.value or b"").decode(), why.value.decode()


# --- inputs ---------------------------------------------------------------------------------

def _steps(kind: str, duration: float) -> list[float]:
    if kind == "change":  # 1 ms, 0.5 ms, 2 ms, then 1 ms with nanosecond-clock jitter
        q = int(duration / 4e-3)
        return [1e-3] * q + [5e-4] * (2 * q) + [2e-3] * (q // 2) + [1e-3 * (1 + 3e-13 * (-1) ** i) for i in range(q)]
    h = float(kind)
    return [h] * round(duration / h)


def _wandering_inputs(steps: list[float]) -> list[tuple[float, float, float, float]]:
    """x, y, yaw, speed of a car weaving along x with a speed that swings past the controller's
    limits (the PI saturates and unwinds)."""
    out, t = [], 0.0
    for h in steps:
        speed = 14.0 + 8.0 * math.sin(0.7 * t)
        out.append((-20.0 + 17.0 * t, 0.8 * math.sin(0.9 * t), 0.06 * math.sin(1.7 * t + 0.2), speed))
        t += h
    return out


def _dlc_inputs(values: dict, steps: list[float]) -> list[tuple[float, float, float, float]]:
    """A kinematic bicycle (wheelbase 2.7 m, ratio 15.5, speed lag 0.3 s) driven in closed loop by
    the Python Driver through the double lane change: a vehicle-like trajectory for the C run."""
    driver = Driver(DriverParameters(**values))
    x, y, yaw, speed, accel, t = 0.0, 0.0, 0.0, 17.0, 0.0, 0.0
    out = []
    for h in steps:
        out.append((x, y, yaw, speed))
        theta, demand = driver.step(t, h, x, y, yaw, speed)
        delta = theta / 15.5
        accel += (demand - accel) * h / 0.3
        x += speed * math.cos(yaw) * h
        y += speed * math.sin(yaw) * h
        yaw += speed / 2.7 * math.tan(delta) * h
        speed += accel * h
        t += h
    return out


def _python_run(values: dict, steps, inputs) -> list[tuple]:
    slave = DriverFmu(instance_name="python")
    for name, value in values.items():
        setattr(slave, name, value)
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.x, slave.y, slave.yaw, slave.vehicle_speed = inputs[0]
    slave.exit_initialization_mode()

    def row() -> tuple:
        d = slave.driver
        return (*(getattr(slave, name) for name in OUTPUTS), d.handwheel, d.speed_integral)

    rows, t = [row()], 0.0
    for h, pose in zip(steps, inputs, strict=True):
        slave.x, slave.y, slave.yaw, slave.vehicle_speed = pose
        slave.do_step(t, h)
        t += h
        rows.append(row())
    return rows


def _c_run(lib, values: dict, steps, inputs) -> list[tuple]:
    p, _ = _params(values)
    state, table, out = State(), Table(), Outputs()
    status, kind, why = _c_error(lib, lib.sbw_driver_fmu_init, ctypes.byref(state), ctypes.byref(table),
                                 ctypes.byref(p), inputs[0][0], ctypes.byref(out))
    assert status == 0, f"{kind}: {why}"

    def row() -> tuple:
        return (*(getattr(out, name) for name in OUTPUTS), state.handwheel, state.speed_integral)

    rows, t = [row()], 0.0
    try:
        for h, (x, y, yaw, speed) in zip(steps, inputs, strict=True):
            lib.sbw_driver_fmu_step(ctypes.byref(state), ctypes.byref(p), ctypes.byref(table), t, h, x, y, yaw,
                                    speed, ctypes.byref(out))
            t += h
            rows.append(row())
    finally:
        lib.sbw_driver_table_free(ctypes.byref(table))
    return rows


NAMES = (*OUTPUTS, "handwheel", "speed_integral")


def _assert_same(c_rows, py_rows) -> None:
    """Bit for bit; else the first differing step and the largest difference of each column."""
    c, py = np.array(c_rows), np.array(py_rows)
    assert c.shape == py.shape
    same = (c == py) | (np.isnan(c) & np.isnan(py))
    if not same.all():
        first = int(np.argwhere(~same.all(axis=1))[0][0])
        worst = {n: float(np.nanmax(np.abs(c[:, j] - py[:, j]))) for j, n in enumerate(NAMES) if not same[:, j].all()}
        raise AssertionError(f"C and Python differ first at row {first}; max |difference| {worst}")


@pytest.fixture(scope="module")
def steer_csv(tmp_path_factory) -> Path:
    """A generated steering table: irregular, strictly increasing times from 0.5 s to about 3.5 s
    (held before and after), some knots on the 1 ms grid, angles of a random walk."""
    rng = np.random.default_rng(11)
    times = 0.5 + np.cumsum(rng.choice([0.001, 0.0137, 0.05, 0.1, 0.2], size=40))
    angles = np.cumsum(rng.normal(0.0, 0.2, size=40))
    path = tmp_path_factory.mktemp("steer") / "steer.csv"
    rows = enumerate(zip(times.tolist(), angles.tolist(), strict=True))
    lines = ["extra,handwheel_angle,time"] + [f"x{i},{a!r},{t!r}" for i, (t, a) in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def _case(name: str, steer_csv: Path) -> dict:
    return {
        "sine": dict(maneuver="sine", sine_amplitude=0.7, sine_frequency=1.3, sine_start_time=0.4),
        "sine_cycles": dict(maneuver="sine", sine_frequency=1.7, sine_cycles=2.5, sine_start_time=0.3),
        "sine_lateral_accel": dict(maneuver="sine", steer_lateral_accel=3.0, target_speed=22.0, sine_start_time=0.0),
        "chirp": dict(maneuver="chirp", sine_frequency=0.2, chirp_end_frequency=3.1, chirp_duration=2.2,
                      sine_start_time=0.5),
        "chirp_lateral_accel": dict(maneuver="chirp", steer_lateral_accel=2.0, target_speed=30.0,
                                    chirp_duration=2.0, sine_start_time=0.0),
        "step": dict(maneuver="step", step_amplitude=-0.9, step_time=0.7, step_rate=2.3),
        "step_lateral_accel": dict(maneuver="step", step_amplitude=-5.0, steer_lateral_accel=4.0,
                                   target_speed=33.0, step_time=0.2),
        "steady_circle": dict(maneuver="steady_circle", ramp_rate=0.9, ramp_start_time=0.5, ramp_max=1.6),
        "csv": dict(maneuver="csv", csv_path=str(steer_csv)),
        "dlc": dict(maneuver="dlc", course_start=25.0, target_speed=20.0),
        "dlc_no_lag": dict(maneuver="dlc", course_start=10.0, driver_lag=0.0, target_speed=15.0, preview_time=0.5,
                           speed_integral_gain=0.0),
    }[name]


CASE_NAMES = ("sine", "sine_cycles", "sine_lateral_accel", "chirp", "chirp_lateral_accel", "step",
              "step_lateral_accel", "steady_circle", "csv", "dlc", "dlc_no_lag")


@pytest.mark.parametrize("step", ["1e-3", "5e-4", "2e-3", "change"])
@pytest.mark.parametrize("case", CASE_NAMES)
def test_driver_fmu_equals_the_python_fmu(lib, steer_csv, case, step) -> None:
    """Four seconds (the double lane change: eight) of the FMU's initialisation and steps."""
    values = _case(case, steer_csv)
    if values["maneuver"] == "dlc":
        steps = _steps(step, 8.0)
        inputs = _dlc_inputs(values, steps)
        assert max(y for _, y, _, _ in inputs) > 3.0  # the car did change lanes
    else:
        steps = _steps(step, 4.0)
        inputs = _wandering_inputs(steps)
    _assert_same(_c_run(lib, values, steps, inputs), _python_run(values, steps, inputs))


def test_the_random_steer_trace_equals_the_python(lib) -> None:
    """The scenario random_steer_60kmh's trace, over its 21 s and beyond (held), at 1 ms."""
    values = dict(maneuver="csv", csv_path=str(TRACE), target_speed=16.7)
    steps = _steps("1e-3", 23.0)
    inputs = _wandering_inputs(steps)
    _assert_same(_c_run(lib, values, steps, inputs), _python_run(values, steps, inputs))


def test_csv_interpolation_on_and_between_the_knots(lib, steer_csv) -> None:
    """open_loop_angle at every knot, just beside it, halfway and beyond the ends: bisect_right."""
    values = dict(maneuver="csv", csv_path=str(steer_csv))
    p, py = _params(values)
    driver = Driver(py)
    times = driver.table[0]
    probes = [times[0] - 1.0, times[-1] + 1.0]
    for a, b in zip(times, times[1:], strict=False):
        probes += [a, math.nextafter(a, -math.inf), math.nextafter(a, math.inf), 0.5 * (a + b), b]
    state, table = State(), Table()
    assert _c_error(lib, lib.sbw_driver_init, ctypes.byref(state), ctypes.byref(table), ctypes.byref(p))[0] == 0
    try:
        assert table.n == len(times)
        assert table.time[: table.n] == times and table.angle[: table.n] == driver.table[1]
        for t in probes:
            assert lib.sbw_driver_open_loop_angle(ctypes.byref(state), ctypes.byref(p), ctypes.byref(table), t) \
                == driver.open_loop_angle(t), t
    finally:
        lib.sbw_driver_table_free(ctypes.byref(table))


def test_path_and_pure_pursuit_equal_the_python(lib) -> None:
    """dlc_path over the whole course (both quintic transitions, their ends) and the pure-pursuit
    demand for poses around it."""
    for start in (40.0, -3.3):
        for k in range(-200, 3000):
            x = start + 0.05 * k + 1e-3 * math.sin(k)
            assert lib.sbw_dlc_path(x, start) == dlc_path(x, start)
        for edge in (15.0, 45.0, 70.0, 95.0):
            for x in (start + edge, math.nextafter(start + edge, -math.inf), math.nextafter(start + edge, math.inf)):
                assert lib.sbw_dlc_path(x, start) == dlc_path(x, start)
    values = dict(course_start=12.0, preview_time=0.6, preview_min_distance=8.0)
    p, py = _params(values)
    driver = Driver(py)
    rng = np.random.default_rng(5)
    for x, y, yaw, speed in zip(rng.uniform(-10, 150, 2000), rng.uniform(-1, 5, 2000), rng.uniform(-0.4, 0.4, 2000),
                                rng.uniform(0.0, 40.0, 2000), strict=True):
        x, y, yaw, speed = float(x), float(y), float(yaw), float(speed)
        assert lib.sbw_driver_path_following_angle(ctypes.byref(p), x, y, yaw, speed) == \
            driver.path_following_angle(x, y, yaw, speed)
    assert lib.sbw_driver_steady_handwheel_angle(ctypes.byref(p), 2.5) == driver.steady_handwheel_angle(2.5)


# --- parameter checks -----------------------------------------------------------------------

@pytest.mark.parametrize("maneuver", ["slalom", "", "DLC", "it's", 'say "x"', "tab\there", "dlc "])
def test_an_unknown_maneuver_is_refused_as_the_python_does(lib, maneuver) -> None:
    with pytest.raises(ParameterError) as err:
        DriverParameters(maneuver=maneuver)
    p, why = _raw_params({"maneuver": maneuver}), ctypes.create_string_buffer(1024)
    assert lib.sbw_driver_check_maneuver(ctypes.byref(p), why, len(why)) == -1
    assert why.value.decode() == str(err.value)
    status, kind, text = _c_error(lib, lib.sbw_driver_init, ctypes.byref(State()), ctypes.byref(Table()),
                                  ctypes.byref(p))
    assert (status, f"{kind}: {text}") == (-1, describe_exception(err.value))


def test_every_maneuver_is_accepted(lib) -> None:
    why = ctypes.create_string_buffer(256)
    for maneuver in MANEUVERS:
        p = _raw_params({"maneuver": maneuver})
        assert lib.sbw_driver_check_maneuver(ctypes.byref(p), why, len(why)) == 0, maneuver


@pytest.mark.parametrize("speed", [0.0, -0.0])
def test_a_lateral_acceleration_needs_a_speed(lib, speed) -> None:
    with pytest.raises(ParameterError) as err:
        DriverParameters(maneuver="sine", target_speed=speed, steer_lateral_accel=1.0)
    p, why = _raw_params({"maneuver": "sine", "target_speed": speed, "steer_lateral_accel": 1.0}), \
        ctypes.create_string_buffer(1024)
    assert lib.sbw_driver_check_rules(ctypes.byref(p), why, len(why)) == -1
    assert why.value.decode() == str(err.value)
    p = _raw_params({"maneuver": "sine", "target_speed": 0.0, "steer_lateral_accel": 0.0})
    assert lib.sbw_driver_check_rules(ctypes.byref(p), why, len(why)) == 0  # no amplitude rule then


# --- the csv reader -------------------------------------------------------------------------

H = "time,handwheel_angle\n"
BAD_FILES = {
    "not_a_number": H + "0,0\n1,abc\n",
    "empty_field": H + "0,0\n1,\n",
    "short_row": H + "0,0\n1\n",
    "long_row": H + "0,0\n1,x,3,'4'\n",
    "nan": H + "0,0\n1,nan\n",
    "inf_time": H + "0,0\n-Infinity,1\n",
    "overflow": H + "0,0\n1,1e400\n",
    "backwards": H + "0,0\n0,1\n",
    "backwards_after_blank_lines": H + "0,0\n\n\n1,1\n\r\n0.5,1\n",
    "no_header": "1,2\n3,4\n",
    "header_lacks_a_column": "time,angle\n0,0\n",
    "empty_file": "",
    "blank_first_line": "\n" + H + "0,0\n",
    "no_rows": H,
    "only_blank_rows": H + "\n\n",
    "hex": H + "0,0\n0x1p3,1\n",
    "underscore_misplaced": H + "0,0\n1_,1\n",
    "double_underscore": H + "0,0\n1__0,1\n",
    "point_alone": H + "0,0\n.,1\n",
    "exponent_alone": H + "0,0\n1e,1\n",
    "nan_payload": H + "0,0\nnan(1),1\n",
    "quoted_comma": H + '0,0\n"1,5",2\n',
    "quote_in_value": H + "0,0\n1,it's\n",
    "both_quotes": H + "0,0\n1,\"it's \"\"x\"\"\"\n",
    "control_characters": H + "0,0\n1,a\tb\x01\x7f\n",
    "open_quote_at_the_end": H + '0,0\n1,"0.5\n2,3',
    "duplicate_column_short_row": "time,handwheel_angle,time\n0,0,1\n5,6\n",
    "carriage_returns": "time,handwheel_angle\r0,0\r1,x\r",
    "crlf": "time,handwheel_angle\r\n0,0\r\n1,x\r\n",
    "space_in_header": "time, handwheel_angle\n0,0\n",
    "utf8": H + "0,0\n1,\u00e9\u4e2d\n",
}
GOOD_FILES = {
    "spaces_and_signs": H + " 0 ,+0.5\n\t1e-3\t,-2.5E+01\n2.,.75\n",
    "long_row": H + "0,0\n1,2,3,'4'\n",
    "underscores": H + "0,1_000.5\n1_0,2e1_0\n",
    "quoted": H + '"0","1.5"\n"1",2\n',
    "reordered_with_extras": "a,handwheel_angle,b,time\nx,0.1,y,0\nz,0.2,w,1.5\n",
    "duplicate_column": "time,handwheel_angle,time\n9,0.1,0\n9,0.2,1\n",
    "carriage_returns": "time,handwheel_angle\r0,0.25\r1,0.5",
    "crlf_and_blank_lines": "time,handwheel_angle\r\n\r\n0,0.25\r\n\n1,0.5\r\n",
    "quoted_line_break": 'time,"handwheel\nangle",handwheel_angle\n0,x,1\n1,y,2\n',
    "long_digits": H + "0.1000000000000000055511151231257827,3.141592653589793238462643\n"
                       "1.00000000000000011102230246251565404236316680908203125,1e-320\n",
    "open_quote_at_the_end": H + '0,0\n1,"0.5',
}


def _python_error(path: Path) -> str:
    with pytest.raises(Exception) as err:  # noqa: PT011 - ValueError or an OSError, as the file has it
        read_steering_csv(str(path))
    return describe_exception(err.value)


def _c_read(lib, path: Path) -> tuple[int, str, Table]:
    table = Table()
    status, kind, why = _c_error(lib, lib.sbw_read_steering_csv, str(path).encode(), ctypes.byref(table))
    return status, f"{kind}: {why}", table


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_csv_errors_are_the_pythons(lib, tmp_path, name) -> None:
    path = tmp_path / f"{name}.csv"
    path.write_bytes(BAD_FILES[name].encode())
    status, message, table = _c_read(lib, path)
    assert status == -1 and table.n == 0
    assert message == _python_error(path)


@pytest.mark.parametrize("name", sorted(GOOD_FILES))
def test_csv_files_read_as_the_python_reads_them(lib, tmp_path, name) -> None:
    path = tmp_path / f"{name}.csv"
    path.write_bytes(GOOD_FILES[name].encode())
    times, angles = read_steering_csv(path)
    status, message, table = _c_read(lib, path)
    try:
        assert status == 0, message
        assert (table.time[: table.n], table.angle[: table.n]) == (times, angles)
    finally:
        lib.sbw_driver_table_free(ctypes.byref(table))


def test_csv_file_errors_are_the_pythons(lib, tmp_path) -> None:
    """A file that is not there, and a directory, as Python's open() reports them."""
    for path in (tmp_path / "nope.csv", tmp_path, Path("")):
        status, message, _ = _c_read(lib, path if str(path) else Path(""))
        assert status == -1
        if str(path) == ".":  # Path("") is "."; the FMU's empty csv_path is ""
            table = Table()
            status, kind, why = _c_error(lib, lib.sbw_read_steering_csv, b"", ctypes.byref(table))
            with pytest.raises(OSError) as err:
                read_steering_csv("")
            assert f"{kind}: {why}" == describe_exception(err.value)
        else:
            assert message == _python_error(path)


def test_the_csv_maneuver_fails_at_initialisation_with_the_files_message(lib, tmp_path) -> None:
    """sbw_driver_init reads the file: its error is the Python FMU's (kind and message)."""
    bad = tmp_path / "bad.csv"
    bad.write_text(BAD_FILES["backwards"])
    p, why = _raw_params({"maneuver": "csv", "csv_path": str(bad)}), _python_error(bad)
    status, kind, text = _c_error(lib, lib.sbw_driver_init, ctypes.byref(State()), ctypes.byref(Table()),
                                  ctypes.byref(p))
    assert (status, f"{kind}: {text}") == (-1, why)
    slave = DriverFmu(instance_name="python")
    slave.maneuver, slave.csv_path = "csv", str(bad)
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    with pytest.raises(Exception, match="initialization failed") as err:  # noqa: PT011
        slave.exit_initialization_mode()
    assert str(err.value).endswith(f"initialization failed: {kind}: {text}")


def test_ctypes_mirrors_match_the_c_structs(lib) -> None:
    assert lib.layout_params() == ctypes.sizeof(Params)
    assert lib.layout_state() == ctypes.sizeof(State)
    assert lib.layout_table() == ctypes.sizeof(Table)

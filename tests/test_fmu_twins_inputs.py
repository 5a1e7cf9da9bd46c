"""The Python FMUs and their native twins take the same inputs: strings, times and parameters.

Each case runs on both twins (the pythonfmu FMU and the native C FMU, through fmpy) and must
give the same status and the same logged message. The references are not the code: the
tables' grammar is Python's ``float`` restricted to ASCII (written out here case by case), the
time tolerances are IEEE 754's spacings of doubles (``2**-22`` s at 1.7e9 s, ``2**-12`` s at
``2**40`` s), and a denormal parameter is 5e-324, the smallest positive double.
"""

from __future__ import annotations

import math
import re

import fmpy
import pytest
from fmpy.fmi1 import FMICallException
from fmu_host import Host

ESTIMATOR = ("SbwTorqueEstimator", "SbwTorqueEstimatorNative")
TWINS = (ESTIMATOR, ("Driver", "DriverNative"), ("SbwRackActuator", "SbwRackActuatorNative"),
         ("VehiclePlant", "VehiclePlantNative"))
KEQ = "0:144336, 2.75:142988"  # a valid keq_table (the shipped one's shape)


@pytest.fixture(scope="module")
def unzipped(plant_fmus) -> dict[str, str]:
    return {name: fmpy.extract(str(plant_fmus[name])) for pair in TWINS for name in pair}


def hosts(plant_fmus, unzipped, pair=ESTIMATOR) -> list[Host]:
    return [Host(plant_fmus[name], unzipped[name]) for name in pair]


def errors(host: Host) -> list[str]:
    """The FMU's error messages (not the line pythonfmu's wrapper adds after one)."""
    return [m for status, m in host.logs if status >= 3 and not m.startswith("Fatal py exception")]


def outcome(host: Host, action) -> tuple[str, list[str]]:
    """(what the calls gave, the error messages logged) of ``action(host)``."""
    try:
        action(host)
        result = "ok"
    except FMICallException as exc:
        result = f"refused by {exc}".split(" with status")[0]
    return result, errors(host)


def both(plant_fmus, unzipped, action, pair=ESTIMATOR) -> tuple[str, list[str]]:
    """The outcome of ``action`` on both twins, which must be the same; the Python FMU's."""
    python, native = hosts(plant_fmus, unzipped, pair)
    try:
        got = outcome(python, action), outcome(native, action)
    finally:
        python.fmu.freeInstance()
        native.fmu.freeInstance()
    assert got[0] == got[1], f"the twins differ:\n  python: {got[0]}\n  native: {got[1]}"
    return got[0]


# --- the tables' grammar ------------------------------------------------------------------------

def pairs(n: int) -> str:
    return ", ".join(f"{i}:{144336 - i}" for i in range(n))


def grip(n: int) -> str:
    return ", ".join(f"{(i + 1) / (n + 1):.6f}:{2.0 - (i + 1) / (n + 1):.6f}" for i in range(n))


LONG_NUMBER = "144336." + "0" * 121  # 128 characters, still 144336
assert len(LONG_NUMBER) == 128
#: keq_table -> accepted (True) or refused (False), as float() of ASCII decimal numbers reads them
KEQ_CASES = {
    KEQ: True,
    pairs(64): True,
    pairs(65): False,  # one pair more than both twins hold
    "0:１４４３３６": False,  # fullwidth digits: float() reads them, the grammar is ASCII
    "0:\u00a0144336": False,  # a non-breaking space
    "0:\u0661": False,  # an Arabic-Indic digit one
    f"0:{LONG_NUMBER}": True,
    "0:" + "1" * 300: True,  # a 300-digit number: finite, and any length the string holds
    " 0 :\t144_336 ,\n1:1.5e5 ": True,  # ASCII blanks and underscores between digits
    "0:144__336": False,
    "0:_144336": False,
    "0:144336_": False,
    "0:1._5": False,
    "0:.5": True,
    "0:5.": True,
    "0:1e5_0": True,
    "0:inf": False,
    "0:nan": False,
    "0:1e999": False,  # not finite
    "0:0x10": False,
    "0:1:2": False,
    "0:1,": False,
    "": False,
    "1:5, 0:5": False,  # not increasing: the package's rule
}


@pytest.mark.parametrize("table", list(KEQ_CASES), ids=lambda t: repr(t[:24]) + (f"+{len(t)}" if len(t) > 24 else ""))
def test_the_twins_accept_the_same_keq_tables_with_the_same_message(plant_fmus, unzipped, table) -> None:
    result, logged = both(plant_fmus, unzipped, lambda h: h.init(keq_table=table))
    assert (result == "ok") == KEQ_CASES[table], logged
    if not KEQ_CASES[table]:
        assert len(logged) == 1 and "ParameterError: parameter 'keq_table' = '" in logged[0]
        assert "(at least one pair, at most 64 pairs and 4095 bytes; numbers in ASCII decimal)" in logged[0]
        assert logged[0].isascii()  # a non-ASCII value is shown as '?'


@pytest.mark.parametrize("n, ok", [(2, True), (64, True), (65, False)])
def test_the_twins_hold_the_same_pairs_of_grip_table(plant_fmus, unzipped, n, ok) -> None:
    result, logged = both(plant_fmus, unzipped, lambda h: h.init(grip_table=grip(n)))
    assert (result == "ok") == ok, logged
    if not ok:
        assert "at most 64 pairs and 4095 bytes" in logged[0]


def test_a_long_refused_table_is_shown_by_its_first_200_bytes(plant_fmus, unzipped) -> None:
    table = pairs(65) + "\u00a0"
    _, logged = both(plant_fmus, unzipped, lambda h: h.init(keq_table=table))
    assert f"parameter 'keq_table' = '{table[:200]}...' is invalid" in logged[0]


@pytest.mark.parametrize("size, ok", [(4095, True), (4096, False)])
def test_the_twins_take_strings_of_the_same_bytes(plant_fmus, unzipped, size, ok) -> None:
    table = "0:" + "1" * (size - 2)  # one number of size - 2 digits
    result, logged = both(plant_fmus, unzipped, lambda h: h.set(keq_table=table))
    assert (result == "ok") == ok
    if not ok:
        assert logged == [f"inst: fmi2SetString: the string for 'keq_table' has {size} bytes: allowed at most 4095"]
    wide = "0:" + "１" * ((size - 2) // 3) + "1" * ((size - 2) % 3)  # 3 bytes of UTF-8 each
    result, _ = both(plant_fmus, unzipped, lambda h: h.set(keq_table=wide))
    assert (result == "ok") == ok


@pytest.mark.parametrize("pair", [("Driver", "DriverNative"), ("VehiclePlant", "VehiclePlantNative")], ids=str)
@pytest.mark.parametrize("size, ok", [(1023, True), (1024, False)])
def test_the_plant_twins_take_path_strings_of_the_same_bytes(plant_fmus, unzipped, pair, size, ok) -> None:
    name = {"Driver": "csv_path", "VehiclePlant": "tire_file"}[pair[0]]
    path = "/" + "p" * (size - 1)
    result, logged = both(plant_fmus, unzipped, lambda h: h.set(**{name: path}), pair)
    assert (result == "ok") == ok
    if not ok:
        assert logged == [f"inst: fmi2SetString: the string for '{name}' has {size} bytes: allowed at most 1023"]


def test_the_limits_are_stated_in_the_variable_descriptions_and_the_c(plant_fmus) -> None:
    from pathlib import Path

    from fmu_src.models.tables import MAX_BYTES, MAX_PAIRS

    header = (Path(__file__).resolve().parents[1] / "fmu_src" / "native" / "sbw_core.h").read_text()
    assert int(re.search(r"#define SBW_MAX_TABLE (\d+)", header).group(1)) == MAX_PAIRS == 64
    assert int(re.search(r"#define SBW_MAX_STRING (\d+)", header).group(1)) == MAX_BYTES + 1 == 4096
    for name in ESTIMATOR:
        md = fmpy.read_model_description(str(plant_fmus[name]))
        described = {v.name: v.description for v in md.modelVariables}
        for table in ("keq_table", "grip_table"):
            assert "at most 64 pairs and 4095 bytes" in described[table], (name, table)
    for name in ("Driver", "DriverNative"):
        md = fmpy.read_model_description(str(plant_fmus[name]))
        described = {v.name: v.description for v in md.modelVariables}
        assert "(allowed a string of at most 1023 bytes)" in described["csv_path"]


# --- time ------------------------------------------------------------------------------------------

EPOCH = 1.7e9  # a Unix time, as some hosts start at
assert math.ulp(EPOCH) == 2.0 ** -22  # IEEE 754: 1.7e9 is in [2**30, 2**31)


def run_from(start: float, points):
    def action(h: Host) -> None:
        h.fmu.setupExperiment(startTime=start)
        h.fmu.enterInitializationMode()
        h.fmu.exitInitializationMode()
        for t, step in points:
            h.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=step)
    return action


@pytest.mark.parametrize("pair", [ESTIMATOR, ("Driver", "DriverNative")], ids=str)
def test_the_communication_point_is_held_to_an_absolute_tolerance(plant_fmus, unzipped, pair) -> None:
    h = 1e-3
    counted = [(EPOCH + k * h, h) for k in range(200)]  # a host that counts t = t0 + k h: within it
    assert both(plant_fmus, unzipped, run_from(EPOCH, counted), pair) == ("ok", [])
    late = counted + [(EPOCH + 200 * h + 1e-3, h)]  # a millisecond late: 1e-9 * t would be 1.7 s
    result, logged = both(plant_fmus, unzipped, run_from(EPOCH, late), pair)
    tolerance = 1e-9 + 4 * 2.0 ** -22
    assert result != "ok" and len(logged) == 1
    assert f"within {tolerance!r} s (restore an FMU state" in logged[0]
    near = [(0.0, h), (h + 0.9e-9, h)]  # at t = 1 ms: 1e-9 s and a few ulps
    assert both(plant_fmus, unzipped, run_from(0.0, near), pair) == ("ok", [])
    result, logged = both(plant_fmus, unzipped, run_from(0.0, [(0.0, h), (h + 1.1e-9, h)]), pair)
    tolerance = 1e-9 + 4 * 2.0 ** -62  # 0.001 is in [2**-10, 2**-9)
    assert result != "ok" and f"the end of the last step 0.001 within {tolerance!r} s" in logged[0]


@pytest.mark.parametrize("pair", TWINS, ids=str)
def test_a_time_where_a_step_cannot_advance_is_refused(plant_fmus, unzipped, pair) -> None:
    result, logged = both(plant_fmus, unzipped, lambda h: h.fmu.setupExperiment(startTime=1e17), pair)
    assert result != "ok"  # doubles are 16 s apart at 1e17 s: t + 1 ms is t
    assert logged == ["inst: fmi2SetupExperiment: start time 1e+17 s is too far from t = 0: doubles there are 16.0 s "
                      "apart, and no step of at most 1.0 s (max_step_size) spans 256 of them"]
    t = 2.0 ** 40  # doubles 2**-12 s apart: a step must be at least 2**-4 s
    result, logged = both(plant_fmus, unzipped, run_from(t, [(t, 1e-3)]), pair)
    assert result != "ok" and logged == [
        "inst: fmi2DoStep: communication step size 0.001 s cannot advance the time 1099511627776.0 s: doubles there "
        "are 0.000244140625 s apart and a step must span at least 256 of them (0.0625 s); start nearer t = 0"]
    assert both(plant_fmus, unzipped, run_from(t, [(t, 2.0 ** -4), (t + 2.0 ** -4, 2.0 ** -4)]), pair) == ("ok", [])


# --- parameters: the smallest positive double -----------------------------------------------------

DENORMAL = 5e-324
#: the parameters the issue found accepted as 5e-324, then failing every step (estimator twins)
NAMED = {"mass": "[1.0, 100000.0] kg", "yaw_inertia": "[0.01, 1000000.0] kg.m2", "roll_frequency": "[0.1, 20.0] Hz",
         "observer_bandwidth": "[0.1, 10000.0] rad/s"}


@pytest.mark.parametrize("name", list(NAMED))
def test_a_denormal_is_refused_where_the_estimator_needs_a_positive_value(plant_fmus, unzipped, name) -> None:
    result, logged = both(plant_fmus, unzipped, lambda h: h.init(**{name: DENORMAL}))
    assert result != "ok"
    assert logged == [f"inst: fmi2ExitInitializationMode: initialization failed: ParameterError: parameter "
                      f"'{name}' = 5e-324 is invalid: allowed {NAMED[name]}"]


def real_parameters(fmu) -> list[str]:
    md = fmpy.read_model_description(str(fmu))
    return [v.name for v in md.modelVariables if v.causality == "parameter" and v.type == "Real"
            and v.start is not None and float(v.start) > 0.0]


@pytest.mark.parametrize("pair", TWINS, ids=str)
def test_every_positive_parameter_as_a_denormal_is_refused_or_steps(plant_fmus, unzipped, pair) -> None:
    """A denormal for any positive parameter: refused at initialization, naming it, or a run of
    five steps with finite outputs, never a model that fails at its first step."""
    bad = []
    for name in real_parameters(plant_fmus[pair[1]]):
        result, logged = both(plant_fmus, unzipped, lambda h, n=name: (h.init(**{n: DENORMAL}), h.step(5, [])), pair)
        if result != "ok" and not (len(logged) == 1 and f"parameter '{name}' = 5e-324 is invalid" in logged[0]):
            bad.append((name, logged))
    assert not bad, "\n".join(f"{name}: {logged}" for name, logged in bad)

"""Every error path through pythonfmu's wrapper, repeated: fmi2Error each time, never a crash.

pythonfmu 0.7.0's exception handler drops a reference each to the Python slave, its class and
its log queue on every failed call; the second or third failure used to free them while in use
and kill the host. The base class gave them back before its own errors, but not on the other
paths: bytes that are not UTF-8 in fmi2SetString failed inside pythonfmu before Python was
reached (fmi2Error twice, then a segfault), and a KeyboardInterrupt, an exception raised outside
the base class's checks or in the class methods that (de)serialize states went unbalanced too.
Now the shim holds a reference to each and gives it back after every failure, and it refuses a
NULL or non-UTF-8 string itself, naming the variable.

Each case makes one failing call 50 times on a fresh instance, in a child process
(tests/error_path_host.py) so that a crash is a failed test: every call must return fmi2Error,
the reference counts of the slave, its class and its log queue must be the same after the 50
calls as before (none lost, none leaked), and the instance must still reset, initialise and
step. The expected messages name what the modelDescription.xml says, not the code under test.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import fmpy
import pytest
from error_path_host import CASES, NOT_UTF8, UTF8, Raw
from fmu_host import Host

HOST = Path(__file__).parent / "error_path_host.py"
REPEATS = 50
FMI2_OK, FMI2_ERROR = 0, 3
#: what runs where: every case on the estimator; on the others what their variables allow
#: (strings on the three that have some, integers on the two that have some)
PLAN = {
    "SbwTorqueEstimator": [c for c in CASES if c != "get_integer_out_of_range"],
    "SbwRackActuator": ["get_integer_out_of_range", "set_string_unknown_vr", "do_step_interrupted"],
    "Driver": ["set_string_not_utf8", "set_string_null", "get_string_not_encodable"],
    "VehiclePlant": ["set_string_not_utf8", "get_integer_out_of_range", "get_real_interrupted"],
}
#: a message every call of the case logs (besides pythonfmu's own)
MESSAGE = {
    "set_string_not_utf8": "is not UTF-8 text",
    "set_string_null": "is NULL, not a string; nothing was set",
    "get_string_not_encodable": "holds text that cannot be UTF-8",
    "get_integer_out_of_range": "outside the range of an fmi2Integer [-2147483648, 2147483647]",
    "do_step_interrupted": "fmi2DoStep: interrupted by KeyboardInterrupt",
    "reset_interrupted": "refused: an earlier fmi2Reset failed",
    **{c: "unknown value reference 99999" for c in CASES if c.endswith("_unknown_vr")},
}


def run_plan(path: Path, cases: list[str]) -> dict[str, dict | str]:
    """Each case's result from the child; a case in which the child died gets why (a string),
    and the child is started again for the cases after it."""
    results: dict[str, dict | str] = {}
    remaining = list(cases)
    while remaining:
        done = subprocess.run([sys.executable, str(HOST), str(path), str(REPEATS), *remaining],
                              capture_output=True, text=True, timeout=300)
        running = None
        for line in done.stdout.splitlines():
            if line.startswith("start "):
                running = line.split()[1]
            elif line.startswith("result "):
                result = json.loads(line[len("result "):])
                results[result["case"]] = result
                running = None
        if running is None and done.returncode != 0:
            running = remaining[len([c for c in remaining if c in results])]
        if running is not None:
            results[running] = (f"the host died during this case (exit status {done.returncode}): "
                                f"{done.stderr[-1500:]}")
        remaining = [c for c in remaining if c not in results]
    return results


@pytest.fixture(scope="module")
def outcomes(plant_fmus) -> dict[tuple[str, str], dict | str]:
    return {(fmu, case): result for fmu, cases in PLAN.items()
            for case, result in run_plan(plant_fmus[fmu], cases).items()}


def first_string_parameter(path: Path) -> tuple[str, int]:
    md = fmpy.read_model_description(str(path))
    v = next(v for v in md.modelVariables if v.type == "String" and v.causality == "parameter")
    return v.name, v.valueReference


@pytest.mark.parametrize(("fmu", "case"), [(fmu, case) for fmu, cases in PLAN.items() for case in cases])
def test_a_failing_call_repeated_fails_cleanly_every_time(outcomes, fmu, case) -> None:
    result = outcomes[fmu, case]
    assert isinstance(result, dict), result
    assert result["statuses"] == [FMI2_ERROR] * REPEATS
    if case == "reset_interrupted":  # the old slave was dropped by the reset; the instance is refused
        assert not result["survived"]
    else:
        assert result["after"] == result["before"], "references of the slave, its class, its log queue"
        assert result["survived"]
    assert result["kept"], "a refused fmi2SetString changed a String value"
    if case in MESSAGE:
        logged = [m for m in result["messages"] if MESSAGE[case] in m]
        assert len(logged) >= REPEATS - (case == "reset_interrupted"), result["messages"][-3:]


@pytest.mark.parametrize("fmu", [fmu for fmu, cases in PLAN.items() if "set_string_not_utf8" in cases])
def test_a_string_that_is_not_utf8_is_refused_naming_the_variable(outcomes, plant_fmus, fmu) -> None:
    name, vr = first_string_parameter(plant_fmus[fmu])
    result = outcomes[fmu, "set_string_not_utf8"]
    assert isinstance(result, dict), result
    refused = [m for m in result["messages"] if "not UTF-8" in m]
    assert refused[0] == (f"fmi2SetString: the value for '{name}' (value reference {vr}) is not UTF-8 "
                          "text (byte 0xff at offset 0 does not start a valid UTF-8 sequence); nothing was set")
    # each form of NOT_UTF8 in turn: where its first bad sequence starts
    offsets = [m.split(" at offset ")[1].split()[0] for m in refused[:len(NOT_UTF8)]]
    assert offsets == ["0", "2", "0", "0", "3", "0"]


def test_utf8_text_of_every_length_is_taken_as_it_is(plant_fmus) -> None:
    path = plant_fmus["Driver"]
    name, vr = first_string_parameter(path)
    host = Host(path, fmpy.extract(str(path)))
    try:
        host.fmu.setupExperiment(startTime=0.0)
        host.fmu.enterInitializationMode()
        for text in UTF8:
            Raw(host).set_string(vr, text)
            assert Raw(host).get_string(vr) == text
        assert "not UTF-8" not in host.log_text()
    finally:
        host.fmu.freeInstance()


def test_the_slave_is_linked_to_the_shim_that_hosts_it(plant_fmus) -> None:
    """The link goes to the shim copy that is instantiating (found loaded, not loaded again)."""
    script = f"""
import gc, os, sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
import fmpy
from fmu_host import Host
from fmu_src.runtime.slave_base import SbwSlave
path = {str(plant_fmus["Driver"])!r}
hosts = [Host(path, fmpy.extract(path), name=f"i{{k}}") for k in range(2)]  # two extractions
slaves = [o for o in gc.get_objects() if isinstance(o, SbwSlave)]
print(sorted((s.instance_name, s._sbw_shim_holds) for s in slaves))
with open("/proc/self/maps") as maps:
    print(len({{line.split()[-1] for line in maps if line.rstrip().endswith("Driver.so")}}))
os._exit(0)
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    linked, copies = done.stdout.split("\n")[:2]
    assert linked == "[('i0', True), ('i1', True)]"
    assert copies == "2"


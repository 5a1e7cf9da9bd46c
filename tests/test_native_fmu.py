"""SbwTorqueEstimatorNative.fmu, the estimator in C: the Python FMU's interface, the Python
package's outputs, and an FMU that needs nothing of its host.

The references here are not the C code: the Python FMU's modelDescription and messages, the
Python package ``sbw_estimator`` replayed on the recorded inputs, the FMI standard's validator
(fmpy), the compiler and the binary's symbol tables, and the state layout written out anew
from its documentation.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import re
import shutil
import struct
import subprocess
import sys
import zipfile
import zlib
from pathlib import Path
from xml.etree import ElementTree

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from fmu_host import Host
from native_c import REGISTRY, mutable_globals
from session_systems import system_on

from fmu_src.native.cross_check import cross_check_inputs
from fmu_src.native.specs import MODEL_IDENTIFIER
from sbw_estimator.estimator import FusionEstimator

REPO = Path(__file__).resolve().parents[1]
NATIVE, PYTHON = MODEL_IDENTIFIER, "SbwTorqueEstimator"
INPUTS = ("steer_angle", "vehicle_speed", "yaw_rate", "lateral_accel", "motor_current", "rack_position")
H = 1e-3
REFERENCE_RUNS = sorted(p.stem for p in (REPO / "tests" / "reference").glob("*.csv"))
RTOL, FLOOR = 1e-12, 1e-9  # the required equality: relative, with a floor in N.m (and 1, N/rad, rad)
gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")


@pytest.fixture(scope="module")
def fmus(plant_fmus) -> dict[str, Path]:
    return {NATIVE: plant_fmus[NATIVE], PYTHON: plant_fmus[PYTHON]}


@pytest.fixture(scope="module")
def unzipped(fmus) -> dict[str, str]:
    return {name: fmpy.extract(str(path)) for name, path in fmus.items()}


def outputs_of(host: Host) -> tuple[list[str], list[str]]:
    outs = [v for v in host.md.modelVariables if v.causality == "output"]
    return [v.name for v in outs if v.type == "Real"], [v.name for v in outs if v.type == "Boolean"]


def sample(host: Host) -> list[float]:
    reals, booleans = outputs_of(host)
    return [*host.reals(reals), *map(float, host.fmu.getBoolean([host.vars[n].valueReference for n in booleans]))]


def close(a: float, b: float) -> bool:
    return abs(a - b) <= max(RTOL * abs(b), FLOOR)


# --- the interface -----------------------------------------------------------------------------

def test_the_interface_is_the_python_fmus(fmus) -> None:
    native, python = (fmpy.read_model_description(str(fmus[n])) for n in (NATIVE, PYTHON))
    assert validate_fmu(str(fmus[NATIVE])) == []
    fields = ("name", "valueReference", "causality", "variability", "initial", "type", "unit", "start",
              "description")
    assert [tuple(getattr(v, f) for f in fields) for v in native.modelVariables] == \
        [tuple(getattr(v, f) for f in fields) for v in python.modelVariables]
    assert [(u.name, str(u.baseUnit)) for u in native.unitDefinitions] == \
        [(u.name, str(u.baseUnit)) for u in python.unitDefinitions]
    for f in ("startTime", "stopTime", "stepSize"):
        assert getattr(native.defaultExperiment, f) == getattr(python.defaultExperiment, f)
    cs = native.coSimulation
    assert cs.modelIdentifier == NATIVE and native.guid != python.guid
    assert not cs.needsExecutionTool and not cs.canBeInstantiatedOnlyOncePerProcess
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate and cs.canHandleVariableCommunicationStepSize
    with zipfile.ZipFile(fmus[NATIVE]) as zf:
        names = set(zf.namelist())
        root = ElementTree.fromstring(zf.read("modelDescription.xml"))
    assert f"binaries/linux64/{NATIVE}.so" in names
    c_files = {n.removeprefix("sources/") for n in names if n.startswith("sources/") and n.endswith(".c")}
    listed = {f.get("name") for f in root.findall("CoSimulation/SourceFiles/File")}
    assert listed == c_files and c_files  # <SourceFiles> names every C file
    assert not any("python" in n.lower() or n.startswith("resources/") for n in names)


def test_the_parameter_defaults_are_the_shipped_calibration(fmus) -> None:
    """The starts are the Python FMU's (above); here they are also the package's own defaults."""
    from sbw_estimator.params import EstimatorParameters

    md = fmpy.read_model_description(str(fmus[NATIVE]))
    defaults = dataclasses.asdict(EstimatorParameters())
    # and the tables' array form (tests/test_table_arrays.py), 0 by default: the Strings hold the tables
    defaults.update(dict.fromkeys(("keq_table_points", "grip_table_points"), 0))
    defaults.update(dict.fromkeys((f"{base}_{i}" for base in ("keq_table_lateral_accel", "keq_table_keq",
                                   "grip_table_utilization", "grip_table_trail_ratio") for i in range(1, 33)), 0.0))
    params = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    assert set(params) == set(defaults)
    for name, v in params.items():
        expected = defaults[name]
        start = {"Real": float, "Boolean": lambda s: s in ("true", "1", True), "String": str,
                 "Integer": int}[v.type](v.start)
        assert start == expected, name


#: each system variant: (its base, the FMUs it swaps, its name and description as the base's are)
PLANT_FMUS = ("Driver", "SbwRackActuator", "VehiclePlant")
SYSTEM_VARIANTS = {
    "sbw_hil_native.ssd": ("sbw_hil.ssd", {"SbwTorqueEstimator": "SbwTorqueEstimatorNative"},
                           ("sbw_hil", "sbw_hil_native"), ("bench: driver", "bench, all native: driver")),
    "sbw_hil_python.ssd": ("sbw_hil.ssd", {f"{m}Native": m for m in PLANT_FMUS},
                           ("sbw_hil", "sbw_hil_python"), ("bench: driver", "bench, all pythonfmu: driver")),
    "sbw_plant_python.ssd": ("sbw_plant.ssd", {f"{m}Native": m for m in PLANT_FMUS},
                             ("sbw_plant", "sbw_plant_python"), ("bench: driver", "bench, all pythonfmu: driver")),
}


@pytest.mark.parametrize("variant", sorted(SYSTEM_VARIANTS))
def test_each_system_variant_is_its_base_but_for_the_fmus(variant) -> None:
    """The all-native bench and the all-pythonfmu references are the shipped systems (native plant)
    but for their FMUs' sources and their names: the same connections, order and parameters."""
    base, swaps, (old_name, new_name), (old_text, new_text) = SYSTEM_VARIANTS[variant]
    strip = re.compile(r"<!--.*?-->", re.S)
    expected = strip.sub("", (REPO / "systems" / base).read_text(encoding="utf-8"))
    for old, new in swaps.items():
        assert f"/{old}.fmu" in expected, (base, old)
        expected = expected.replace(f"/{old}.fmu", f"/{new}.fmu")
    expected = expected.replace(f'name="{old_name}"', f'name="{new_name}"').replace(old_text, new_text)
    assert strip.sub("", (REPO / "systems" / variant).read_text(encoding="utf-8")) == expected


def test_the_shipped_systems_run_the_native_plant() -> None:
    """sbw_hil.ssd (the demo's, the sweeps' and the evaluation's bench) and sbw_plant.ssd (the
    calibration's) step the native plant FMUs, the estimator stays the pythonfmu one."""
    for name in ("sbw_hil.ssd", "sbw_plant.ssd"):
        text = (REPO / "systems" / name).read_text(encoding="utf-8")
        sources = re.findall(r'source="\.\./build/fmus/(\w+)\.fmu"', text)
        assert [s for s in sources if s != "SbwTorqueEstimator"] == [f"{m}Native" for m in PLANT_FMUS], name


# --- the C: standalone, libc and libm only, no global mutable state, no allocation in doStep ----

@gcc
def test_the_sources_compile_alone_and_hold_no_mutable_global(fmus, tmp_path) -> None:
    with zipfile.ZipFile(fmus[NATIVE]) as zf:
        zf.extractall(tmp_path, [n for n in zf.namelist() if n.startswith("sources/")])
    sources = tmp_path / "sources"
    objects = []
    for c in sorted(sources.glob("*.c")):
        obj = tmp_path / f"{c.stem}.o"
        done = subprocess.run(["gcc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2",
                               "-ffp-contract=off", "-fPIC", "-c", str(c), "-o", str(obj)],
                              capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        objects.append(obj)
    symbols = subprocess.run(["nm", *map(str, objects)], capture_output=True, text=True, check=True).stdout
    table = subprocess.run(["objdump", "-t", *map(str, objects)], capture_output=True, text=True, check=True).stdout
    # objects in .data, .bss or common are mutable globals; tables of pointers sit in .data.rel.ro
    # (read-only once relocated), constants in .rodata; the one exception is the layer's registry
    # of live handles and its lock (sbw_live.c)
    assert mutable_globals(table) == REGISTRY
    assert re.search(r"\sO\s+\.data\.rel\.ro\S*\s+\S+\s+SBW_VARIABLES", table)  # the check sees tables
    defined = set(re.findall(r"^[0-9a-f]+ [A-Za-z] (\S+)$", symbols, re.M))
    undefined = set(re.findall(r"^\s+U (\S+)$", symbols, re.M)) - defined - {"_GLOBAL_OFFSET_TABLE_"}
    libc_libm = {"pthread_mutex_lock", "pthread_mutex_unlock",  # the registry's lock (sbw_live.c)
                 "calloc", "malloc", "free", "memcpy", "memmove", "memset", "memcmp", "memchr", "strlen",
                 "strcmp", "strcpy", "strcat", "strchr", "strpbrk", "snprintf", "vsnprintf", "strtod",
                 "localeconv", "atoi", "strtol", "exp", "log", "sqrt", "tanh", "pow", "copysign", "fabs", "nextafter",
                 "__stack_chk_fail", "__snprintf_chk", "__vsnprintf_chk", "__memcpy_chk", "__strcat_chk",
                 "__memmove_chk"}
    assert undefined <= libc_libm, undefined - libc_libm
    so = tmp_path / "native.so"
    subprocess.run(["gcc", "-shared", "-o", str(so), *map(str, objects), "-lm"], check=True)
    needed = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True, check=True).stdout
    assert set(re.findall(r"\(NEEDED\).*\[(.+)\]", needed)) <= {"libm.so.6", "libc.so.6"}


ALLOC_HOST = r"""
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2_types.h"
extern void *__libc_malloc(size_t), *__libc_calloc(size_t, size_t), *__libc_realloc(void *, size_t);
static long allocations;
void *malloc(size_t n) { allocations++; return __libc_malloc(n); }
void *calloc(size_t a, size_t b) { allocations++; return __libc_calloc(a, b); }
void *realloc(void *p, size_t n) { allocations++; return __libc_realloc(p, n); }
static void logger(fmi2ComponentEnvironment e, fmi2String i, fmi2Status s, fmi2String c, fmi2String m, ...) {
    (void)e; (void)i; (void)s; (void)c; fprintf(stderr, "%s\n", m);
}
int main(int argc, char **argv) {
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    fmi2CallbackFunctions cb = {logger, NULL, NULL, NULL, NULL};
    fmi2ValueReference in[6] = {0, 1, 2, 3, 4, 5}, out[9] = {6, 7, 8, 12, 13, 14, 15, 16, 17}, flags[3] = {9, 10, 11};
    double u[6] = {0.06, 20.0, 0.1, 2.0, 7.0, 0.004}, y[9];
    int b[3];
    long before;
    fmi2Component c;
    if (lib == NULL) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    c = ((fmi2InstantiateTYPE *)dlsym(lib, "fmi2Instantiate"))("a", fmi2CoSimulation, argv[2], "", &cb, 0, 0);
    if (c == NULL) return 3;
    ((fmi2SetupExperimentTYPE *)dlsym(lib, "fmi2SetupExperiment"))(c, 0, 0.0, 0.0, 0, 0.0);
    ((fmi2EnterInitializationModeTYPE *)dlsym(lib, "fmi2EnterInitializationMode"))(c);
    ((fmi2ExitInitializationModeTYPE *)dlsym(lib, "fmi2ExitInitializationMode"))(c);
    fmi2SetRealTYPE *set = (fmi2SetRealTYPE *)dlsym(lib, "fmi2SetReal");
    fmi2GetRealTYPE *get = (fmi2GetRealTYPE *)dlsym(lib, "fmi2GetReal");
    fmi2GetBooleanTYPE *getb = (fmi2GetBooleanTYPE *)dlsym(lib, "fmi2GetBoolean");
    fmi2DoStepTYPE *step = (fmi2DoStepTYPE *)dlsym(lib, "fmi2DoStep");
    before = allocations;
    for (int k = 0; k < 5000; k++) {
        u[0] = 0.06 * (k % 700) / 700.0; /* ramps: the logic, the filters and the faults all move */
        u[3] = k % 997 == 0 ? 1e9 : 2.0;  /* an out-of-range sample now and then */
        if (set(c, in, 6, u) || step(c, k * 1e-3, 1e-3, fmi2True) || get(c, out, 9, y) || getb(c, flags, 3, b))
            return 4;
    }
    printf("%ld\n", allocations - before);
    ((fmi2FreeInstanceTYPE *)dlsym(lib, "fmi2FreeInstance"))(c);
    return 0;
}
"""


@gcc
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="counts allocations with glibc's __libc_malloc")
def test_a_step_allocates_nothing(fmus, unzipped, tmp_path) -> None:
    """5000 rounds of set, doStep and get, counted by a host whose malloc the FMU calls."""
    source = tmp_path / "alloc_host.c"
    source.write_text(ALLOC_HOST, encoding="utf-8")
    exe = tmp_path / "alloc_host"
    subprocess.run(["gcc", "-std=gnu99", "-O1", "-rdynamic", "-I", str(REPO / "fmu_src" / "runtime" / "shim"),
                    "-o", str(exe),
                    str(source), "-ldl"], check=True)
    so = Path(unzipped[NATIVE]) / "binaries" / "linux64" / f"{NATIVE}.so"
    guid = fmpy.read_model_description(str(fmus[NATIVE])).guid
    done = subprocess.run([str(exe), str(so), guid], capture_output=True, text=True, timeout=60,
                          env={"PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr
    assert int(done.stdout) == 0


# --- the same outputs as the Python package --------------------------------------------------------

@pytest.fixture(scope="module")
def native_runs(plant_fmus, tmp_path_factory) -> dict[str, dict[str, np.ndarray]]:
    """The eight stored reference scenarios on the bench with the native estimator, recording
    its inputs and every output at every step."""
    from sim_harness.studies.scenario import load_scenario, run_scenario

    root = tmp_path_factory.mktemp("native_runs")
    system = system_on("sbw_hil_native.ssd", plant_fmus, root / "systems")
    md = fmpy.read_model_description(str(plant_fmus[NATIVE]))
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    sources = {"steer_angle": "rack.steer_angle", "rack_position": "rack.rack_position",
               "motor_current": "rack.motor_current"}
    record = [sources.get(n, f"vehicle.{n}") for n in INPUTS] + [f"estimator.{n}" for n in outputs]
    runs = {}
    for name in REFERENCE_RUNS:
        scenario = load_scenario(REPO / "scenarios" / "evaluation" / f"{name}.toml")
        scenario = dataclasses.replace(scenario, system=system, record=tuple(record))
        result = run_scenario(scenario, root / "runs" / name, formats=())
        assert result.complete, result.error
        c = result.columns
        runs[name] = {"time": np.asarray(c["time"]), "step": scenario.step_size,
                      **{n: np.asarray(c[r], dtype=float) for n, r in zip(INPUTS, record, strict=False)},
                      **{n: np.asarray(c[f"estimator.{n}"], dtype=float) for n in outputs}}
    return runs


@pytest.mark.parametrize("scenario", REFERENCE_RUNS)
def test_the_native_estimator_gives_the_packages_outputs(native_runs, scenario) -> None:
    """Every output at every step equals the package's on the same inputs (row k: the step with
    row k's inputs, as the estimator runs last in the bench's Gauss-Seidel order)."""
    run = native_runs[scenario]
    est = FusionEstimator()
    names = [n for n in run if n not in ("time", "step", *INPUTS)]
    n = run["time"].size
    assert n > 5000
    worst = {name: 0.0 for name in names}
    for k in range(n):
        out = est.out if k == 0 else est.step(run["step"], *(run[i][k] for i in INPUTS))
        for name in names:
            a, b = run[name][k], float(getattr(out, name))
            assert close(a, b), (scenario, name, run["time"][k], a, b)
            worst[name] = max(worst[name], abs(a - b))
    assert np.max(np.abs(run["torque_fusion"])) > 1.0  # N.m: the run steers
    print(scenario, {k: f"{v:.1e}" for k, v in worst.items()})


def test_the_cross_check_files_are_the_packages_outputs(fmus, plant_fmus) -> None:
    """_in.csv through fmpy.simulate_fmu gives _ref.csv; both FMUs give it."""
    folder = plant_fmus[NATIVE].parent / "cross-check" / NATIVE
    opt = dict(line.split(", ") for line in (folder / f"{NATIVE}_ref.opt").read_text().splitlines())
    assert float(opt["StopTime"]) == float(fmpy.read_model_description(str(fmus[NATIVE])).defaultExperiment.stopTime)
    with open(folder / f"{NATIVE}_in.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["time", *INPUTS]
    signals = np.array([tuple(map(float, r)) for r in rows[1:]],
                       dtype=[("time", float)] + [(n, float) for n in INPUTS])
    np.testing.assert_array_equal(np.array(signals.tolist())[:, 1:],
                                  np.array(cross_check_inputs(list(signals["time"]))))
    ref = np.genfromtxt(folder / f"{NATIVE}_ref.csv", delimiter=",", names=True)
    names = list(ref.dtype.names[1:])
    for fmu in (fmus[NATIVE], fmus[PYTHON]):
        result = fmpy.simulate_fmu(str(fmu), input=signals, output=names, step_size=float(opt["StepSize"]),
                                   output_interval=float(opt["StepSize"]), stop_time=float(opt["StopTime"]))
        assert result.size == ref.size
        for name in names:
            a, b = result[name].astype(float), ref[name]
            assert np.all(np.abs(a - b) <= np.maximum(RTOL * np.abs(b), FLOOR)), (fmu.name, name)
    assert np.max(ref["model_active"]) == 1 and np.max(np.abs(ref["torque_fusion"])) > 0.1


# --- bad input, as in the Python FMU ---------------------------------------------------------------

def _hosts(fmus, unzipped):
    return [Host(fmus[n], unzipped[n], n) for n in (NATIVE, PYTHON)]


def test_bad_inputs_set_input_fault_and_hold_the_outputs_as_the_python_fmu_does(fmus, unzipped) -> None:
    hosts = _hosts(fmus, unzipped)
    rng = np.random.default_rng(16)
    good = {"steer_angle": 0.03, "vehicle_speed": 20.0, "yaw_rate": 0.08, "lateral_accel": 1.5,
            "motor_current": 6.0, "rack_position": 0.004}
    bad = [("lateral_accel", math.nan), ("yaw_rate", math.inf), ("vehicle_speed", -5.0), ("rack_position", 1.0),
           ("motor_current", -math.inf), ("steer_angle", 2.0)]
    try:
        for h in hosts:
            h.init()
        traces = [[], []]
        for k in range(600):
            values = {n: v * (1.0 + 0.2 * math.sin(0.01 * k)) + 0.01 * rng.standard_normal() for n, v in good.items()}
            faulty = 200 <= k < 600 and k % 37 < 3
            if faulty:
                name, value = bad[k % len(bad)]
                values[name] = value
            for trace, h in zip(traces, hosts, strict=True):
                before = sample(h)
                h.set(**values)
                h.step(1, [])
                now = sample(h)
                reals, _ = outputs_of(h)
                fault = now[len(reals) + 1]  # input_fault
                assert fault == float(faulty), (h.md.coSimulation.modelIdentifier, k)
                if faulty:  # held: every output but input_fault as before
                    assert [v for i, v in enumerate(now) if i != len(reals) + 1] == \
                        [v for i, v in enumerate(before) if i != len(reals) + 1]
                trace.append(now)
        assert traces[0] == traces[1]  # bit for bit, faults and recoveries included
    finally:
        for h in hosts:
            h.free()


BAD_PARAMETERS = [
    {"mass": -1.0}, {"observer_bandwidth": 0.0}, {"min_speed": 60.0}, {"steering_ratio": math.nan},
    {"trail_memory": math.inf}, {"keq_table": "not a table"}, {"keq_table": "0:1000, 0:2000"},
    {"keq_table": "0:1e5, 3:-4"}, {"grip_table": "0.5:1"}, {"grip_table": "0:1, 0.5:1.5"},
    {"keq_table": ""}, {"roll_gradient": 0.2, "imu_height_above_roll_axis": 3.0},
]


@pytest.mark.parametrize("values", BAD_PARAMETERS, ids=lambda v: ",".join(v))
def test_a_bad_parameter_fails_exit_initialization_with_the_python_fmus_message(fmus, unzipped, values) -> None:
    messages = []
    for h in _hosts(fmus, unzipped):
        try:
            h.fmu.setupExperiment(startTime=0.0)
            h.set(**values)
            h.fmu.enterInitializationMode()
            with pytest.raises(FMICallException) as info:
                h.fmu.exitInitializationMode()
            assert info.value.status == 3
            messages.append(h.logs[0][1].splitlines()[0].split(": ", 1)[1])  # without the instance name
        finally:
            h.free(terminate=False)
    assert "parameter '" in messages[0] and "allowed" in messages[0], messages[0]
    assert messages[0] == messages[1]


def test_value_references_and_the_call_sequence_are_checked(fmus, unzipped) -> None:
    host = Host(fmus[NATIVE], unzipped[NATIVE])
    try:
        for call, words in [
            (lambda: host.fmu.doStep(0.0, H), "fmi2DoStep: not allowed in the state instantiated"),
            (lambda: host.fmu.getReal([0]), "fmi2GetReal: not allowed in the state instantiated"),
            (lambda: host.fmu.setReal([len(host.md.modelVariables)], [1.0]),
             f"unknown value reference {len(host.md.modelVariables)} (valid: 0..{len(host.md.modelVariables) - 1})"),
            (lambda: host.fmu.setReal([9], [1.0]), "value reference 9 ('saturation_active') is a bool"),
            (lambda: host.fmu.setBoolean([9], [True]), "'saturation_active' is an output and cannot be set"),
            (lambda: host.fmu.setInteger([0], [1]), "value reference 0 ('steer_angle') is a float, not a int"),
        ]:
            host.fmu.reset()
            host.logs.clear()
            with pytest.raises(FMICallException):
                call()
            assert words in host.log_text(), host.log_text()
        host.fmu.reset()
        host.init()
        with pytest.raises(FMICallException):
            host.set(mass=1200.0)
        assert "parameter 'mass' is fixed after initialization" in host.log_text()
        with pytest.raises(FMICallException):
            host.fmu.doStep(0.0, H)  # in the state error now
        assert "the instance failed earlier" in host.log_text()
        host.fmu.reset()
        host.init()
        host.fmu.doStep(0.0, H)
        with pytest.raises(FMICallException):
            host.fmu.doStep(0.5, H)
        assert "communication point 0.5 does not match the end of the last step 0.001" in host.log_text()
    finally:
        host.fmu.freeInstance()


# --- the serialized state, read by its documentation ---------------------------------------------

def _layout(md) -> list[tuple[str, str]]:
    """(name, kind) of the payload after the layout version, as fmi/sbw_state.c documents it (the
    estimator's fields: STATE_FIELDS of sbw_estimator_fmu.c)."""
    fields = [("fmi_state", "u8"), ("initialized", "u8"), ("time", "f64"), ("error", "str")]
    kinds = {"Real": "f64", "Boolean": "u8", "String": "str", "Integer": "i32"}
    fields += [(v.name, kinds[v.type]) for v in md.modelVariables]
    text = (REPO / "fmu_src" / "native" / "sbw_estimator_fmu.c").read_text(encoding="utf-8")
    table = text[text.index("STATE_FIELDS[] = {"):text.index("};", text.index("STATE_FIELDS[] = {"))]
    fields += [(f"est.{n}", "f64" if k == "D" else "u8") for k, n in re.findall(r"\b([DB])\(([\w.]+)\)", table)]
    return fields


def _parse(data: bytes, md) -> tuple[dict[str, object], dict[str, int]]:
    """The values of a serialized state and their offsets in its payload."""
    magic, version, n_model, n_guid, n_payload, crc = struct.unpack_from("<8sIIIQI", data)
    assert magic == b"SBWSTATE" and version == 1
    payload = data[32 + n_model + n_guid:]
    assert len(payload) == n_payload and zlib.crc32(payload) == crc
    assert data[32:32 + n_model].decode() == NATIVE and data[32 + n_model:32 + n_model + n_guid].decode() == md.guid
    (layout,), at, values, offsets = struct.unpack_from("<I", payload), 4, {}, {}
    assert layout == 4  # (4: the fusion's utilisation; 3: the tables' array form; 2: the DO's friction velocity and
    # the fusion's new states)
    for name, kind in _layout(md):
        offsets[name] = at
        if kind == "f64":
            (values[name],), at = struct.unpack_from("<d", payload, at), at + 8
        elif kind == "u8":
            values[name], at = payload[at], at + 1
        elif kind == "i32":
            (values[name],), at = struct.unpack_from("<i", payload, at), at + 4
        else:
            (n,), at = struct.unpack_from("<I", payload, at), at + 4
            values[name], at = payload[at:at + n].decode(), at + n
    assert at == len(payload)
    return values, offsets


def _frame(data: bytes, payload: bytes) -> bytes:
    n_model, n_guid = struct.unpack_from("<II", data, 12)
    return (data[:20] + struct.pack("<QI", len(payload), zlib.crc32(payload)) + data[32:32 + n_model + n_guid]
            + payload)


def test_the_serialized_state_is_its_documented_layout_and_forgeries_are_refused(fmus, unzipped) -> None:
    host = Host(fmus[NATIVE], unzipped[NATIVE])
    try:
        host.init()
        host.set(steer_angle=0.06, vehicle_speed=20.0, yaw_rate=0.1, lateral_accel=2.0, motor_current=7.0,
                 rack_position=0.004)
        host.step(450, [])
        state = host.fmu.getFMUstate()
        data = bytes(host.fmu.serializeFMUstate(state))
        host.fmu.freeFMUstate(state)
        values, at = _parse(data, host.md)
        assert values["fmi_state"] == 2 and values["initialized"] == 1 and values["error"] == ""
        assert values["time"] == pytest.approx(0.45, abs=1e-12) and values["lateral_accel"] == 2.0
        assert values["torque_fusion"] == host.reals(["torque_fusion"])[0]
        assert values["est.force.started"] == 1 and values["est.has_last_steer"] == 1
        assert values["mass"] == float(host.vars["mass"].start)
        payload = data[32 + len(NATIVE) + len(host.md.guid):]
        forged = {
            "a flag of 2": (at["est.force.started"], b"\x02", "not 0 or 1"),
            "a NaN in the estimator": (at["est.kalman.p11"], struct.pack("<d", math.nan), "not finite"),
            "a NaN output": (at["torque_fusion"], struct.pack("<d", math.nan), "not finite"),
            "a negative mass": (at["mass"], struct.pack("<d", -1.0),
                                "its parameters do not build the model: parameter 'mass' = -1.0 is invalid"),
            "an FMI state 9": (4, b"\x09", "FMI state 9 is not one of 0..5"),
            "a grip table of one pair in the arrays": (
                at["grip_table_points"], struct.pack("<i", 1),
                "its parameters do not build the model: parameter 'grip_table_points' = 1 is invalid"),
        }
        for case, (where, value, words) in forged.items():
            host.logs.clear()
            bad = payload[:where] + value + payload[where + len(value):]
            with pytest.raises(FMICallException):
                host.fmu.deSerializeFMUstate(_frame(data, bad))
            assert words in host.log_text(), (case, host.log_text())
        python_state = Host(fmus[PYTHON], unzipped[PYTHON], "py")
        try:
            python_state.init()
            s = python_state.fmu.getFMUstate()
            foreign = bytes(python_state.fmu.serializeFMUstate(s))
            python_state.fmu.freeFMUstate(s)
        finally:
            python_state.free()
        host.logs.clear()
        with pytest.raises(FMICallException):
            host.fmu.deSerializeFMUstate(foreign)
        assert f"a state of model 'SbwTorqueEstimator', not of '{NATIVE}'" in host.log_text()
        # the refusals left the instance as it was: its own state still restores and runs on
        restored = host.fmu.deSerializeFMUstate(data)
        host.fmu.setFMUstate(restored)
        host.fmu.freeFMUstate(restored)
        host.n = 450
        assert len(host.step(10, ["torque_fusion"])) == 10
    finally:
        host.free()


# --- libcosim --------------------------------------------------------------------------------------

LIBCOSIM_RECORD = ("estimator.torque_fusion", "estimator.torque_do", "estimator.torque_dr",
                   "estimator.torque_fusion_paper", "rack.steer_angle", "vehicle.lateral_accel")


def test_libcosim_runs_the_native_bench_as_it_runs_the_python_one(plant_fmus, tmp_path, monkeypatch) -> None:
    """The same .ssd layout as the repository's (../build/fmus), in libcosim's fixed-step master:
    the native estimator's outputs are the Python one's, and our Jacobi master's."""
    pytest.importorskip("libcosimpy")
    from sim_harness.cosim.libcosim import run_libcosim
    from sim_harness.cosim.master import simulate_system
    from sim_harness.cosim.ssp import FMU_DIRS_ENV, load_system

    fmus = tmp_path / "build" / "fmus"
    fmus.mkdir(parents=True)
    for path in plant_fmus.values():
        shutil.copy2(path, fmus / path.name)
    (tmp_path / "systems").mkdir()
    monkeypatch.setenv(FMU_DIRS_ENV, str(fmus))
    runs = {}
    for name in ("sbw_hil.ssd", "sbw_hil_native.ssd"):
        shutil.copyfile(REPO / "systems" / name, tmp_path / "systems" / name)
        runs[name] = run_libcosim(tmp_path / "systems" / name, 3.0, H, LIBCOSIM_RECORD)
    native, python = runs["sbw_hil_native.ssd"], runs["sbw_hil.ssd"]
    for name in LIBCOSIM_RECORD:
        b = python[name]
        assert np.all(np.abs(native[name] - b) <= np.maximum(RTOL * np.abs(b), FLOOR)), name
    jacobi = simulate_system(load_system(tmp_path / "systems" / "sbw_hil_native.ssd"), 3.0, H,
                             record=LIBCOSIM_RECORD, algorithm="jacobi").columns
    for name in LIBCOSIM_RECORD:
        scale = np.maximum(np.abs(jacobi[name]), 1e-3 * np.max(np.abs(jacobi[name])))
        assert np.max(np.abs(native[name] - jacobi[name]) / scale) <= 1e-9, name
    assert np.max(np.abs(native["estimator.torque_fusion"])) > 0.1


# --- an importer compiles the FMU from sources/ ---------------------------------------------------

@gcc
def test_an_importer_builds_the_fmu_from_its_sources_and_gets_the_same_outputs(fmus, tmp_path) -> None:
    """What an importer without our binary does: compile sources/ into the binary, run it."""
    unzipdir = Path(fmpy.extract(str(fmus[NATIVE]), unzipdir=str(tmp_path / "fmu")))
    binary = unzipdir / "binaries" / "linux64" / f"{NATIVE}.so"
    binary.unlink()
    files = sorted(str(p) for p in (unzipdir / "sources").glob("*.c"))
    subprocess.run(["gcc", "-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-o", str(binary),
                    *files, "-lm"], check=True)
    signals = np.array([(k * H, 0.05 * math.sin(2 * math.pi * k * H), 15.0, 0.05, 1.0, 5.0, 0.003)
                        for k in range(1001)], dtype=[("time", float)] + [(n, float) for n in INPUTS])
    names = ["torque_fusion", "torque_fusion_paper", "torque_dr", "front_grip_utilization"]
    built = fmpy.simulate_fmu(str(unzipdir), input=signals, output=names, stop_time=1.0, step_size=H,
                              output_interval=H)
    shipped = fmpy.simulate_fmu(str(fmus[NATIVE]), input=signals, output=names, stop_time=1.0, step_size=H,
                                output_interval=H)
    for name in names:
        np.testing.assert_array_equal(built[name], shipped[name])


def test_the_shipped_c_matches_the_repository(fmus) -> None:
    with zipfile.ZipFile(fmus[NATIVE]) as zf:
        for path in sorted([*(REPO / "fmu_src" / "native").glob("*.[ch]"),
                            *(REPO / "fmu_src" / "native" / "fmi").glob("*.[ch]")]):
            assert zf.read(f"sources/{path.name}") == path.read_bytes(), path.name

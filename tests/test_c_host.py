"""The FMUs in a host without Python of its own: a C program that dlopens the FMU binary.

Such a host (Simulink on Linux, for one) gets libpython through ``LD_PRELOAD`` and the rest of
:func:`sim_harness.cosim.hostenv.host_environment`; the C shim (fmu_src/runtime/shim/fmi2_shim.c) then owns
the interpreter. Before that, the process died at exit (SIGABRT from the heap pythonfmu's
ELF destructor corrupts, or SIGSEGV when Py_FinalizeEx ran inside exit() after scipy's
_uarray had run its static destructors): here every run must end with exit code 0.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import sysconfig
import textwrap
from dataclasses import dataclass
from pathlib import Path

import fmpy
import pytest
from first_order_host import H, analytic_y
from test_estimator_fmu import EXCITATION as ESTIMATOR_INPUTS

import fmu_src.builder.python_fmus as build
from fmu_src.builder.python_fmus import build_fmu
from sbw_estimator.estimator import FusionEstimator
from sim_harness.cosim import hostenv
from sim_harness.cosim.hostenv import (
    HostEnvironmentError,
    format_environment,
    host_environment,
    shared_libpython,
)

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux shim")

SHIM_DIR = build.SHIM_SOURCE.parent  # fmu_src/runtime/shim

C_HOST = r"""
/* A host without Python: loads an FMU's linux64 binary with dlopen and runs it.
 *
 * usage: host FMU.so RESOURCE_URI GUID OUTPUT_VR STEPS STEP_SIZE ROUNDS [s:VR=TEXT | r:VR=NUMBER]...
 *
 * Each round dlopens the binary, instantiates, sets the String (s:) and Real (r:) variables
 * given, in order, sets up, initialises, prints the output, does STEPS steps, prints it again,
 * terminates, frees and dlcloses. Exit codes: 0 every round stepped and freed, 1 usage,
 * 2 a NULL log category, 3 a symbol is missing, 4 dlopen failed, 10 fmi2Instantiate returned
 * NULL, 20.. a call failed.
 */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2_types.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env;
    if (category == NULL) { printf("NULL CATEGORY: %s\n", message); fflush(stdout); exit(2); }
    printf("log [%d] %s %s: %s\n", (int)status, name, category, message);
    fflush(stdout);
}

#define LOAD(name) name##TYPE *name = (name##TYPE *)dlsym(lib, #name); \
    if (name == NULL) { printf("missing %s\n", #name); return 3; }
#define CHECK(call, code) if ((call) != fmi2OK) { printf("%s failed\n", #call); return code; }

/* "s:VR=TEXT" or "r:VR=NUMBER" -> kind 's' or 'r', VR and the text after '='; 0 if malformed. */
static int parse_assignment(const char *arg, char *kind, fmi2ValueReference *vr, const char **text) {
    char *end = NULL;
    if ((arg[0] != 's' && arg[0] != 'r') || arg[1] != ':') return 0;
    *kind = arg[0];
    *vr = (fmi2ValueReference)strtoul(arg + 2, &end, 10);
    if (end == arg + 2 || *end != '=') return 0;
    *text = end + 1;
    if (*kind == 'r') {
        strtod(*text, &end);
        if (end == *text || *end != '\0') return 0;
    }
    return 1;
}

static int run_round(int round, int argc, char **argv) {
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) { printf("dlopen failed: %s\n", dlerror()); return 4; }
    LOAD(fmi2Instantiate) LOAD(fmi2FreeInstance) LOAD(fmi2SetupExperiment)
    LOAD(fmi2EnterInitializationMode) LOAD(fmi2ExitInitializationMode) LOAD(fmi2DoStep)
    LOAD(fmi2GetReal) LOAD(fmi2SetReal) LOAD(fmi2SetString) LOAD(fmi2Terminate)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("chost", fmi2CoSimulation, argv[3], argv[2], &cb,
                                      fmi2False, fmi2True);
    if (c == NULL) { printf("fmi2Instantiate returned NULL\n"); fflush(stdout); return 10; }
    fmi2ValueReference vr = (fmi2ValueReference)atoi(argv[4]), bad = 9999;
    int steps = atoi(argv[5]);
    fmi2Real h = atof(argv[6]), y = -1.0;
    for (int i = 8; i < argc; i++) {
        char kind = 0;
        fmi2ValueReference svr = 0;
        fmi2String text = "";
        parse_assignment(argv[i], &kind, &svr, &text); /* checked in main */
        if (kind == 's') {
            CHECK(fmi2SetString(c, &svr, 1, &text), 26)
        } else {
            fmi2Real value = strtod(text, NULL);
            CHECK(fmi2SetReal(c, &svr, 1, &value), 27)
        }
    }
    CHECK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), 20)
    CHECK(fmi2EnterInitializationMode(c), 21)
    CHECK(fmi2ExitInitializationMode(c), 22)
    CHECK(fmi2GetReal(c, &vr, 1, &y), 24)
    printf("round %d: start = %.17g\n", round, y);
    for (int n = 0; n < steps; n++) CHECK(fmi2DoStep(c, n * h, h, fmi2True), 23)
    CHECK(fmi2GetReal(c, &vr, 1, &y), 24)
    printf("round %d: end = %.17g\n", round, y);
    CHECK(fmi2Terminate(c), 25)
    /* values may be read after fmi2Terminate; a failed call then leaves only free (FMI 2.0) */
    printf("round %d: unknown vr status = %d\n", round, (int)fmi2GetReal(c, &bad, 1, &y));
    printf("round %d: NULL component status = %d\n", round, (int)fmi2GetReal(NULL, &vr, 1, &y));
    fmi2FreeInstance(c);
    dlclose(lib);
    printf("round %d: stepped and freed\n", round);
    fflush(stdout);
    return 0;
}

int main(int argc, char **argv) {
    char kind = 0;
    fmi2ValueReference vr = 0;
    fmi2String text = "";
    int ok = argc >= 8;
    for (int i = 8; ok && i < argc; i++) ok = parse_assignment(argv[i], &kind, &vr, &text);
    if (!ok) {
        fprintf(stderr, "usage: host FMU.so RESOURCE_URI GUID OUTPUT_VR STEPS STEP_SIZE ROUNDS "
                        "[s:VR=TEXT | r:VR=NUMBER]...\n");
        return 1;
    }
    for (int round = 1; round <= atoi(argv[7]); round++) {
        int code = run_round(round, argc, argv);
        if (code != 0) return code;
    }
    printf("returning from main\n");
    fflush(stdout);
    return 0;
}
"""


@pytest.fixture(scope="module")
def c_host(tmp_path_factory) -> Path:
    """The C host above, compiled with gcc."""
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not installed")
    tmp = tmp_path_factory.mktemp("c_host")
    (tmp / "host.c").write_text(C_HOST)
    exe = tmp / "host"
    subprocess.run(["gcc", "-O1", "-Wall", "-Werror", f"-I{SHIM_DIR}", "-o", str(exe),
                    str(tmp / "host.c"), "-ldl"], check=True, capture_output=True, text=True)
    return exe


@dataclass(frozen=True)
class ExtractedFmu:
    """An extracted FMU as the C host needs it."""

    binary: Path
    resources: Path
    guid: str
    vr: dict[str, int]

    @classmethod
    def of(cls, unzipdir: Path | str) -> ExtractedFmu:
        unzipdir = Path(unzipdir)
        md = fmpy.read_model_description(str(unzipdir / "modelDescription.xml"))
        identifier = md.coSimulation.modelIdentifier
        return cls(binary=unzipdir / "binaries" / "linux64" / f"{identifier}.so",
                   resources=unzipdir / "resources", guid=md.guid,
                   vr={v.name: v.valueReference for v in md.modelVariables})


@dataclass
class HostRun:
    returncode: int
    stdout: str
    stderr: str

    def values(self, what: str) -> list[float]:
        """The numbers of the "round N: <what> = x" lines, one per round."""
        marker = f": {what} = "
        return [float(line.split(marker)[1]) for line in self.stdout.splitlines()
                if line.startswith("round ") and marker in line]

    def explain(self) -> str:
        return f"exit {self.returncode}\n--- stdout\n{self.stdout}\n--- stderr\n{self.stderr}"


def run_host(exe: Path, fmu: ExtractedFmu, env: dict[str, str], output: str, steps: int,
             step_size: float, rounds: int = 1, string: tuple[str, str] | None = None,
             reals: dict[str, float] | None = None) -> HostRun:
    """Run the C host on ``fmu`` with exactly the environment ``env``; ``string`` (name, text)
    and ``reals`` (name -> value) are set after fmi2Instantiate."""
    args = [str(exe), str(fmu.binary), fmu.resources.as_uri(), fmu.guid, str(fmu.vr[output]),
            str(steps), repr(step_size), str(rounds)]
    if string is not None:
        args.append(f"s:{fmu.vr[string[0]]}={string[1]}")
    args += [f"r:{fmu.vr[name]}={float(value)!r}" for name, value in (reals or {}).items()]
    done = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300,
                          check=False)
    print(done.returncode, done.stdout, done.stderr)  # what happened (pytest -s)
    return HostRun(done.returncode, done.stdout, done.stderr)


def assert_clean_exit(run: HostRun, rounds: int = 1) -> None:
    assert run.returncode == 0, run.explain()
    assert "NULL CATEGORY" not in run.stdout
    for n in range(1, rounds + 1):
        assert f"round {n}: stepped and freed" in run.stdout, run.explain()
        assert f"round {n}: unknown vr status = 3" in run.stdout
        assert f"round {n}: NULL component status = 3" in run.stdout
    assert run.stdout.rstrip().endswith("returning from main"), run.explain()


@pytest.fixture(scope="module")
def vehicle_plant(plant_fmus, tmp_path_factory) -> ExtractedFmu:
    unzipdir = tmp_path_factory.mktemp("vehicle_plant")
    return ExtractedFmu.of(fmpy.extract(str(plant_fmus["VehiclePlant"]), str(unzipdir)))


@pytest.fixture(scope="module")
def first_order(model) -> ExtractedFmu:
    return ExtractedFmu.of(model[1])


def inherited_env(**extra: str) -> dict[str, str]:
    """os.environ without the variables the tests set, plus ``extra``."""
    env = {k: v for k, v in os.environ.items()
           if k != "LD_PRELOAD" and not k.startswith("PYTHON")}
    env.update(extra)
    return env


# --- sim_harness.cosim.hostenv --------------------------------------------------------------------

def test_host_environment_names_this_python():
    env = host_environment()
    assert set(env) == {"LD_PRELOAD", "PYTHONHOME", "PYTHONPATH", "PYTHONNOUSERSITE"}
    libpython = Path(env["LD_PRELOAD"])
    assert libpython.parent == Path(sysconfig.get_config_var("LIBDIR"))
    assert libpython.name in (sysconfig.get_config_var("LDLIBRARY"),
                              sysconfig.get_config_var("INSTSONAME"))
    assert libpython.resolve() == shared_libpython().resolve()
    assert env["PYTHONHOME"] == sys.base_prefix
    paths = env["PYTHONPATH"].split(os.pathsep)
    assert sysconfig.get_path("purelib") in paths
    assert all(Path(p).is_dir() for p in paths)
    assert env["PYTHONNOUSERSITE"] == "1"


def test_host_environment_does_not_depend_on_path(monkeypatch, tmp_path):
    expected = host_environment()
    fake = tmp_path / "python3"
    fake.write_text("#!/bin/sh\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{tmp_path}{os.pathsep}/usr/bin{os.pathsep}/bin")
    assert host_environment() == expected


def test_static_libpython_is_a_clear_error(monkeypatch, tmp_path):
    config = {"LIBDIR": str(tmp_path), "LDLIBRARY": "libpython3.11.a", "Py_ENABLE_SHARED": 0}
    monkeypatch.setattr(hostenv.sysconfig, "get_config_var", config.get)
    with pytest.raises(HostEnvironmentError, match="--enable-shared") as info:
        host_environment()
    assert str(tmp_path / "libpython3.11.a") in str(info.value)


def test_missing_or_broken_libpython_is_a_clear_error(monkeypatch, tmp_path):
    config = {"LIBDIR": str(tmp_path), "LDLIBRARY": "libpython3.11.so",
              "INSTSONAME": "libpython3.11.so.1.0"}
    monkeypatch.setattr(hostenv.sysconfig, "get_config_var", config.get)
    with pytest.raises(HostEnvironmentError, match="does not exist") as info:
        shared_libpython()
    assert str(tmp_path / "libpython3.11.so") in str(info.value)
    (tmp_path / "libpython3.11.so").write_text("INPUT(libpython3.11.so.1.0)\n")  # not ELF
    with pytest.raises(HostEnvironmentError, match="not an ELF shared library") as info:
        shared_libpython()
    assert str(tmp_path / "libpython3.11.so") in str(info.value)


def test_runtime_libpython_when_the_development_link_is_missing(monkeypatch, tmp_path):
    (tmp_path / "libpython3.11.so.1.0").symlink_to(shared_libpython())
    config = {"LIBDIR": str(tmp_path), "LDLIBRARY": "libpython3.11.so",
              "INSTSONAME": "libpython3.11.so.1.0"}
    monkeypatch.setattr(hostenv.sysconfig, "get_config_var", config.get)
    assert shared_libpython() == tmp_path / "libpython3.11.so.1.0"


def test_format_environment_is_sourceable_sh(tmp_path):
    env = {"LD_PRELOAD": "/opt/lib dir/libpython3.11.so", "PYTHONHOME": "/it's/home",
           "PYTHONPATH": "/a:/b $HOME `x`", "PYTHONNOUSERSITE": "1"}
    text = format_environment(env)
    lines = text.splitlines()
    assert text.endswith("\n")
    header = [line for line in lines if not line.startswith("export ")]
    assert header and all(line.startswith("#") for line in header)
    assert "host without Python" in text and ". ./" in text
    assert [line for line in lines if line.startswith("export ")][0] == \
        "export LD_PRELOAD='/opt/lib dir/libpython3.11.so'"
    script = tmp_path / "env.sh"
    script.write_text(text)
    shell = shutil.which("sh")
    if shell is None:
        pytest.skip("no sh")
    printed = subprocess.run(
        [shell, "-c", f". {script} && for v in LD_PRELOAD PYTHONHOME PYTHONPATH "
                      f"PYTHONNOUSERSITE; do printenv $v; done"],
        env={"PATH": os.environ.get("PATH", "/usr/bin:/bin")}, capture_output=True,
        text=True, check=True).stdout
    assert printed.splitlines() == list(env.values())


def test_format_environment_rejects_other_shells_and_bad_names():
    with pytest.raises(ValueError, match="unsupported shell"):
        format_environment({"A": "1"}, shell="fish")
    with pytest.raises(ValueError, match="not an environment variable name"):
        format_environment({"A;rm -rf": "1"})


# --- the vehicle plant in a C host ----------------------------------------------------------

def test_vehicle_plant_runs_in_a_c_host_and_exits_0(c_host, vehicle_plant):
    """Two rounds of load, instantiate, 100 steps of 1 ms, free, unload; then exit 0."""
    run = run_host(c_host, vehicle_plant, host_environment(), "vehicle_speed", 100, 1e-3,
                   rounds=2)
    assert_clean_exit(run, rounds=2)
    start, end = run.values("start"), run.values("end")
    assert len(start) == len(end) == 2
    assert all(math.isfinite(v) for v in start + end)
    assert start[0] == pytest.approx(20.0, abs=1.0)  # speed_init = 20 m/s, measured
    assert end[0] == pytest.approx(start[0], abs=0.5)  # no acceleration demand
    assert (start[1], end[1]) == (start[0], end[0])  # a fresh instance, the same run
    assert "the host has no Python interpreter: initialising" in run.stdout


def test_vehicle_plant_without_the_environment_fails_readably(c_host, vehicle_plant):
    """No libpython in the process: the pythonfmu binary cannot resolve Py* symbols."""
    run = run_host(c_host, vehicle_plant, {}, "vehicle_speed", 100, 1e-3)
    assert run.returncode == 10, run.explain()  # an exit code, not a signal
    assert "NULL CATEGORY" not in run.stdout
    assert (f"cannot load the pythonfmu binary {vehicle_plant.binary.parent}/"
            f"VehiclePlant_pythonfmu.so") in run.stdout
    assert "undefined symbol: " in run.stdout  # dlerror()
    assert "it needs libpython3 loaded in the host process" in run.stdout


# --- the estimator (the product) in a C host -----------------------------------------------

@pytest.fixture(scope="module")
def estimator(plant_fmus, tmp_path_factory) -> ExtractedFmu:
    unzipdir = tmp_path_factory.mktemp("estimator")
    return ExtractedFmu.of(fmpy.extract(str(plant_fmus["SbwTorqueEstimator"]), str(unzipdir)))


def test_estimator_runs_in_a_c_host_and_exits_0(c_host, estimator):
    """Two rounds of load, instantiate, set the six inputs, 200 steps of 1 ms, free, unload;
    the C host's fusion output is the package's FusionEstimator on the same samples."""
    steps, h = 200, 1e-3
    run = run_host(c_host, estimator, host_environment(), "torque_fusion", steps, h, rounds=2,
                   reals=ESTIMATOR_INPUTS)
    assert_clean_exit(run, rounds=2)
    assert "the host has no Python interpreter: initialising" in run.stdout
    reference = FusionEstimator()
    for _ in range(steps):
        expected = reference.step(h, *ESTIMATOR_INPUTS.values()).torque_fusion
    assert reference.out.model_active and not reference.out.input_fault
    assert abs(expected) > 0.1  # the inputs make the estimator work
    assert run.values("start") == [0.0, 0.0]
    assert run.values("end") == [pytest.approx(expected, rel=0, abs=1e-12)] * 2


def python_path_without(packages: str | tuple[str, ...], root: Path) -> str:
    """host_environment()'s PYTHONPATH with ``packages`` hidden: every entry that holds one is
    replaced by a folder under ``root`` of symbolic links to everything else in that entry."""
    names = (packages,) if isinstance(packages, str) else packages
    entries = []
    for i, entry in enumerate(host_environment()["PYTHONPATH"].split(os.pathsep)):
        items = sorted(Path(entry).iterdir())
        hidden = [p for p in items if any(p.name in (n, f"{n}.py") or p.name.startswith(f"{n}-") for n in names)]
        if not hidden:
            entries.append(entry)
            continue
        mirror = root / f"site_{i}"
        mirror.mkdir()
        for item in items:
            if item not in hidden:
                (mirror / item.name).symlink_to(item)
        entries.append(str(mirror))
    return os.pathsep.join(entries)


def test_estimator_needs_no_package_beyond_its_fmu(c_host, estimator, tmp_path):
    """The estimator's code needs only the standard library and what its FMU carries
    (sbw_estimator, sbw_common, pythonfmu): with numpy and filterpy gone from the Python path it
    still steps, and the host exits 0. (A package an FMU does need and cannot find is a logged
    error naming it and a failed call, never a crash: test_python_error_in_a_c_host_is_readable.)"""
    env = host_environment() | {"PYTHONPATH": python_path_without(("numpy", "filterpy"), tmp_path)}
    for package in ("numpy", "filterpy"):
        assert not any((Path(entry) / package).exists() for entry in env["PYTHONPATH"].split(os.pathsep))
    run = run_host(c_host, estimator, env, "torque_fusion", 200, 1e-3, reals=ESTIMATOR_INPUTS)
    assert_clean_exit(run)


# --- the test model in a C host -------------------------------------------------------------

def test_c_host_with_libpython_preloaded_steps(c_host, first_order):
    """With libpython preloaded and Python's home and packages set, the C host steps, frees
    and exits 0 (it used to die at exit with SIGABRT)."""
    env = inherited_env(**{k: v for k, v in host_environment().items()
                           if k in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH")})
    run = run_host(c_host, first_order, env, "y", 10, H)
    assert_clean_exit(run)
    assert run.values("end") == [pytest.approx(analytic_y(10 * H), abs=1e-12)]
    assert "log [3] chost logStatusError: Fatal py exception" in run.stdout


def test_python_error_in_a_c_host_is_readable(c_host, first_order):
    """A failing import in the shim's interpreter: fmi2Error and a message, then exit code."""
    run = run_host(c_host, first_order, host_environment(), "y", 10, H,
                   string=("extra_module", "no_such_package_sbw"))
    assert run.returncode == 22, run.explain()  # fmi2ExitInitializationMode failed
    assert "NULL CATEGORY" not in run.stdout
    assert "logStatusError" in run.stdout
    assert "missing Python package 'no_such_package_sbw'" in run.stdout, run.explain()


@pytest.mark.parametrize("module", ["numpy", "scipy.stats", "filterpy.common",
                                    "filterpy.kalman"])
def test_c_host_exits_0_after_importing(c_host, first_order, module):
    """scipy's _uarray (imported through filterpy) used to crash Py_FinalizeEx at exit."""
    run = run_host(c_host, first_order, host_environment(), "y", 10, H, rounds=2,
                   string=("extra_module", module))
    assert_clean_exit(run, rounds=2)
    assert run.values("end") == [pytest.approx(analytic_y(10 * H), abs=1e-12)] * 2


KALMAN_MODEL = '''
"""Test model: a scalar Kalman filter from filterpy.kalman, imported with the module."""

import numpy as np
from filterpy.kalman import KalmanFilter
from pythonfmu.default_experiment import DefaultExperiment

from fmu_src.runtime.slave_base import SbwSlave


class KalmanProbe(SbwSlave):
    """Filters a constant measurement z with filterpy's KalmanFilter."""

    description = "filterpy.kalman inside an FMU (test of hosts without Python)"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-3)

    def define_variables(self) -> None:
        self.add_input("z", 1.0, "1", "measurement")
        self.add_output("estimate", 0.0, "1", "filtered measurement")

    def initialize_model(self) -> None:
        kf = KalmanFilter(dim_x=1, dim_z=1)
        kf.x = np.zeros((1, 1))
        kf.F = np.eye(1)
        kf.H = np.eye(1)
        kf.P *= 10.0
        kf.R *= 0.1
        kf.Q *= 1e-4
        self.kf = kf

    def step_model(self, current_time: float, step_size: float) -> None:
        self.kf.predict()
        self.kf.update(np.array([[self.z]]))
        self.estimate = float(self.kf.x[0, 0])
'''


def test_fmu_importing_filterpy_kalman_runs_in_a_c_host(c_host, tmp_path):
    script = tmp_path / "kalman_probe.py"
    script.write_text(textwrap.dedent(KALMAN_MODEL))
    fmu = build_fmu(script, tmp_path / "fmu")
    probe = ExtractedFmu.of(fmpy.extract(str(fmu), str(tmp_path / "x")))
    run = run_host(c_host, probe, host_environment(), "estimate", 100, 1e-3, rounds=2)
    assert_clean_exit(run, rounds=2)
    assert run.values("end") == [pytest.approx(1.0, abs=0.05)] * 2


REPORT_MODULE = '''
import os
import sys

import numpy


def ignored_signals():
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("SigIgn:"):
                return int(line.split()[1], 16)


print("PYINFO base_prefix", sys.base_prefix)
print("PYINFO stdlib", os.__file__)
print("PYINFO numpy", numpy.__file__)
print("PYINFO no_user_site", sys.flags.no_user_site)
print("PYINFO sigpipe_ignored", bool(ignored_signals() >> 12 & 1))  # SIGPIPE = 13
'''


def test_interpreter_of_a_c_host(c_host, first_order, tmp_path):
    """The shim's interpreter: this Python's stdlib and venv whatever python3 PATH finds
    first, the host's SIGPIPE disposition left alone (Py_InitializeEx(0)), and print() output
    not lost although the interpreter is never finalised."""
    unzipdir = tmp_path / "first_order"
    shutil.copytree(first_order.binary.parents[2], unzipdir)
    (unzipdir / "resources" / "report_python.py").write_text(REPORT_MODULE)
    fmu = ExtractedFmu.of(unzipdir)
    env = host_environment() | {"PATH": f"/usr/bin{os.pathsep}/bin"}
    run = run_host(c_host, fmu, env, "y", 1, H, string=("extra_module", "report_python"))
    assert_clean_exit(run)
    info = dict(line.split(" ", 2)[1:] for line in run.stdout.splitlines()
                if line.startswith("PYINFO "))
    assert info["base_prefix"] == sys.base_prefix, run.explain()
    assert Path(info["stdlib"]).is_relative_to(sys.base_prefix)
    assert Path(info["numpy"]).is_relative_to(sysconfig.get_path("purelib"))
    assert info["no_user_site"] == "1"
    assert info["sigpipe_ignored"] == "False"  # Py_Initialize() would have ignored it

"""Tests of the C shim (fmu_src/shim/fmi2_shim.c) that fmu_src.build makes the FMU's binary.

The shim forwards the FMI 2.0 API to pythonfmu's binary (renamed ``<id>_pythonfmu.so`` in the
FMU); it turns fmi2Fatal from a live instance into fmi2Error, gives every log message a
category, and fails fmi2Instantiate with a readable message when the pythonfmu binary cannot be
loaded. The test model is tests/fmu_models/first_order.py (see tests/test_fmu_base.py), whose
exact answer is y(t) = gain u (1 - exp(-t / tau)).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from first_order_host import FMI2_ERROR, FMI2_FATAL, H, Instance, analytic_y
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

import fmu_src.build as build
from fmu_src.build import FmuBuildError

SHIM_DIR = Path(build.__file__).parent / "shim"
PYTHONFMU_BINARIES = Path(__import__("pythonfmu").__file__).parent / "resources" / "binaries"

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux shim")


def call_status(call) -> int:
    with pytest.raises(FMICallException) as info:
        call()
    return info.value.status


# --- the built FMU ------------------------------------------------------------------------

def test_zip_has_the_shim_and_the_pythonfmu_binary(fmu_path):
    fmu_dir = fmu_path.parent
    with zipfile.ZipFile(fmu_path) as fmu:
        names = set(fmu.namelist())
        pythonfmu_so = fmu.read("binaries/linux64/FirstOrder_pythonfmu.so")
        shim_so = fmu.read("binaries/linux64/FirstOrder.so")
        dll = fmu.read("binaries/win64/FirstOrder.dll")
        shim_mode = fmu.getinfo("binaries/linux64/FirstOrder.so").external_attr >> 16
    assert pythonfmu_so == (PYTHONFMU_BINARIES / "linux64" / "libpythonfmu-export.so").read_bytes()
    assert dll == (PYTHONFMU_BINARIES / "win64" / "pythonfmu-export.dll").read_bytes()  # as is
    assert shim_so != pythonfmu_so and shim_so[:4] == b"\x7fELF"
    assert shim_mode & 0o755 == 0o755
    assert len([n for n in names if n.startswith("binaries/linux64/")]) == 2
    assert list(fmu_dir.iterdir()) == [fmu_path]  # the zip was replaced, no temp file left


def test_shim_exports_the_whole_fmi2_api(fmu_path, tmp_path):
    with zipfile.ZipFile(fmu_path) as fmu:
        fmu.extract("binaries/linux64/FirstOrder.so", tmp_path)
        fmu.extract("binaries/linux64/FirstOrder_pythonfmu.so", tmp_path)
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("nm is not installed")

    def exported(name: str) -> set[str]:
        out = subprocess.run([nm, "-D", "--defined-only", str(tmp_path / name)],
                             capture_output=True, text=True, check=True).stdout
        return {line.split()[-1] for line in out.splitlines() if " T fmi2" in line}

    shim = exported("binaries/linux64/FirstOrder.so")
    assert shim == exported("binaries/linux64/FirstOrder_pythonfmu.so")
    assert len(shim) == 34 and {"fmi2DoStep", "fmi2GetStringStatus"} <= shim


def test_model_description_validates(fmu_path):
    assert validate_fmu(str(fmu_path)) == []


def test_build_without_gcc_fails_clearly(monkeypatch, tmp_path):
    monkeypatch.setattr(build.shutil, "which", lambda name: None)
    with pytest.raises(FmuBuildError, match="gcc was not found"):
        build.compile_shim(tmp_path / "x.so")


# --- statuses and log messages ------------------------------------------------------------

def test_bad_parameter_is_fmi2_error_with_a_categorised_message(model):
    inst = Instance(model)
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.fmu.setReal([inst.vr["tau"]], [-1.0])
    assert call_status(inst.fmu.exitInitializationMode) == FMI2_ERROR
    tau_logs = [(s, c) for s, c, m in inst.logs if "'tau'" in m and "(0.0, inf) s" in m]
    assert tau_logs == [(FMI2_ERROR, "logStatusError")], inst.logs
    # pythonfmu's own "Fatal py exception" message (category NULL from pythonfmu) as well:
    assert all(c is not None for _, c, _ in inst.logs), inst.logs
    assert all(s < FMI2_FATAL for s, _, _ in inst.logs), inst.logs
    inst.fmu.reset()  # and the instance is usable again
    inst.init()
    assert inst.step()[0][0] == pytest.approx(analytic_y(H), abs=1e-12)
    inst.free()


def test_unknown_value_reference_is_fmi2_error(model):
    inst = Instance(model)
    calls = [
        lambda: inst.fmu.getReal([9999]),
        lambda: inst.fmu.getInteger([9999]),
        lambda: inst.fmu.getBoolean([9999]),
        lambda: inst.fmu.getString([9999]),
        lambda: inst.fmu.setReal([9999], [1.0]),
    ]
    for call in calls:
        inst.logs.clear()
        assert call_status(call) == FMI2_ERROR
        assert any("value reference 9999" in m for _, _, m in inst.logs)
        assert all(c is not None for _, c, _ in inst.logs)
    inst.init()
    assert inst.step()[0][0] == pytest.approx(analytic_y(H), abs=1e-12)
    inst.free()


def test_failing_step_is_fmi2_error(model):
    inst = Instance(model)
    inst.init(nan_time=0.05)
    inst.step(5)
    with pytest.raises(FMICallException) as info:
        inst.step()
    assert info.value.status == FMI2_ERROR
    assert any("output 'y' is nan" in m for _, _, m in inst.logs)
    assert call_status(lambda: inst.fmu.doStep(0.0, -H)) == FMI2_ERROR
    inst.free()


# --- running through the shim -------------------------------------------------------------

def test_fmu_state_through_the_shim_is_bit_identical(model):
    inst = Instance(model)
    inst.init()
    inst.step(20)
    state = inst.fmu.getFMUstate()
    first = inst.step(30)
    for _ in range(2):
        inst.fmu.setFMUstate(state)
        inst.n = 20
        assert inst.step(30) == first
    copy_of_state = inst.fmu.deSerializeFMUstate(inst.fmu.serializeFMUstate(state))
    inst.fmu.setFMUstate(copy_of_state)
    inst.n = 20
    assert inst.step(30) == first
    inst.fmu.freeFMUstate(copy_of_state)
    inst.fmu.freeFMUstate(state)
    inst.free()


# --- a C host -----------------------------------------------------------------------------

C_HOST = r"""
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2_types.h"

/* exit codes: 0 stepped and freed, 10 fmi2Instantiate returned NULL, 2 NULL log category,
   3 a symbol is missing, 4 the shim did not load, 20.. a call failed */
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

int main(int argc, char **argv) {
    if (argc != 5) { fprintf(stderr, "usage: host SHIM.so RESOURCE_URI GUID VR_Y\n"); return 1; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) { printf("dlopen failed: %s\n", dlerror()); return 4; }
    LOAD(fmi2Instantiate) LOAD(fmi2FreeInstance) LOAD(fmi2SetupExperiment)
    LOAD(fmi2EnterInitializationMode) LOAD(fmi2ExitInitializationMode) LOAD(fmi2DoStep)
    LOAD(fmi2GetReal) LOAD(fmi2Terminate)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("chost", fmi2CoSimulation, argv[3], argv[2], &cb,
                                      fmi2False, fmi2True);
    if (c == NULL) { printf("fmi2Instantiate returned NULL\n"); return 10; }
    fmi2ValueReference vr = (fmi2ValueReference)atoi(argv[4]), bad = 9999;
    fmi2Real y = -1.0;
    CHECK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), 20)
    CHECK(fmi2EnterInitializationMode(c), 21)
    CHECK(fmi2ExitInitializationMode(c), 22)
    for (int n = 0; n < 10; n++) CHECK(fmi2DoStep(c, n * 0.01, 0.01, fmi2True), 23)
    CHECK(fmi2GetReal(c, &vr, 1, &y), 24)
    printf("y = %.17g\n", y);
    printf("unknown vr status = %d\n", (int)fmi2GetReal(c, &bad, 1, &y));
    printf("NULL component status = %d\n", (int)fmi2GetReal(NULL, &vr, 1, &y));
    CHECK(fmi2Terminate(c), 25)
    fmi2FreeInstance(c);
    dlclose(lib);
    printf("stepped and freed\n");
    fflush(stdout);
    return 0;
}
"""


@pytest.fixture(scope="module")
def c_host(model, tmp_path_factory):
    """Compile the C host; return (run, extracted shim path) where run(env) runs it."""
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not installed")
    md, unzipdir = model
    tmp = tmp_path_factory.mktemp("c_host")
    (tmp / "host.c").write_text(C_HOST)
    exe = tmp / "host"
    subprocess.run(["gcc", "-O1", "-Wall", f"-I{SHIM_DIR}", "-o", str(exe), str(tmp / "host.c"),
                    "-ldl"], check=True, capture_output=True, text=True)
    shim = Path(unzipdir) / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    vr_y = next(v.valueReference for v in md.modelVariables if v.name == "y")
    resources = (Path(unzipdir) / "resources").as_uri()

    def run(extra_env: dict[str, str]) -> subprocess.CompletedProcess:
        env = {k: v for k, v in os.environ.items()
               if k not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH")}
        env.update(extra_env)
        return subprocess.run([str(exe), str(shim), resources, md.guid, str(vr_y)], env=env,
                              capture_output=True, text=True, timeout=120)

    return run, shim


def test_c_host_without_libpython_gets_a_readable_error(c_host):
    """No libpython in the process: pythonfmu's binary cannot resolve Py* symbols."""
    run, shim = c_host
    done = run({})
    print(done.stdout, done.stderr)  # what happened (pytest -s)
    assert done.returncode >= 0, f"killed by signal {-done.returncode}: {done.stdout}"
    assert "NULL CATEGORY" not in done.stdout
    if done.returncode == 0:  # libpython found some other way: then it must have worked
        assert "stepped and freed" in done.stdout
    else:
        assert done.returncode == 10, done.stdout + done.stderr
        assert f"cannot load the pythonfmu binary {shim.parent}/FirstOrder_pythonfmu.so" \
            in done.stdout
        assert "undefined symbol: " in done.stdout  # dlerror()


def _python_host_env() -> dict[str, str]:
    libpython = Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("LDLIBRARY")
    if libpython.suffix != ".so" or not libpython.is_file():
        pytest.skip(f"no shared libpython ({libpython})")
    return {
        "LD_PRELOAD": str(libpython),
        "PYTHONHOME": sys.base_prefix,
        "PYTHONPATH": sysconfig.get_path("purelib"),  # the venv's site-packages
    }


def test_c_host_with_libpython_preloaded_steps(c_host):
    """With libpython preloaded and Python's home and packages set, the C host steps.

    The process then dies at exit (SIGABRT, "free(): corrupted unsorted chunks" in numpy's
    bundled libgfortran finaliser), after pythonfmu's library destructor has run Py_Finalize;
    loading pythonfmu's binary directly, without the shim, ends the same way. That is the
    host-env issue's to solve, so only the run up to the end of main() is checked here.
    """
    run, _ = c_host
    done = run(_python_host_env())
    print(done.returncode, done.stdout, done.stderr)
    assert "NULL CATEGORY" not in done.stdout
    assert "stepped and freed" in done.stdout, done.stdout + done.stderr
    y = float(done.stdout.split("y = ")[1].split()[0])
    assert y == pytest.approx(analytic_y(10 * H), abs=1e-12)
    assert "unknown vr status = 3" in done.stdout
    assert "NULL component status = 3" in done.stdout
    assert "log [3] chost logStatusError: Fatal py exception" in done.stdout
    assert done.returncode in (0, -6), done.stderr  # 0 once the exit-time abort is fixed

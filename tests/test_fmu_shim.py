"""Tests of the C shim (fmu_src/runtime/shim/fmi2_shim.c) that fmu_src.builder.python_fmus makes the FMU's binary.

The shim forwards the FMI 2.0 API to pythonfmu's binary (renamed ``<id>_pythonfmu.so`` in the
FMU); it turns fmi2Fatal from a live instance into fmi2Error, gives every log message a
category, and fails fmi2Instantiate with a readable message when the pythonfmu binary cannot be
loaded. The test model is tests/fmu_models/first_order.py (see tests/test_fmu_base.py), whose
exact answer is y(t) = gain u (1 - exp(-t / tau)). The shim in a C host without Python (and
its ownership of the interpreter there) is tested in tests/test_c_host.py.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from first_order_host import FMI2_ERROR, FMI2_FATAL, H, Instance, analytic_y
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

import fmu_src.builder.python_fmus as build
from fmu_src.builder.python_fmus import FmuBuildError

SHIM_DIR = build.SHIM_SOURCE.parent  # fmu_src/runtime/shim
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
        inst.init()
        inst.logs.clear()
        assert call_status(call) == FMI2_ERROR
        assert any("value reference 9999" in m for _, _, m in inst.logs)
        assert all(c is not None for _, c, _ in inst.logs)
        inst.fmu.reset()  # the failure left it in the state error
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
    inst.free(terminate=False)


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


# --- a Python host's exit ------------------------------------------------------------------

#: A child that hosts the bench's four pythonfmu FMUs through fmpy (scipy and filterpy imported,
#: as the estimator imports them), then leaves as any Python program does: through ``exit()``,
#: Python's finalisation and the C exit handlers, not ``os._exit``.
EXIT_HOST = """
import sys
import filterpy.kalman, scipy.stats
from sim_harness.cosim.master import simulate_system
from sim_harness.cosim.ssp import load_system
with load_system(sys.argv[1]) as system:
    result = simulate_system(system, 0.05, 0.001)
print("rows", len(result.columns["time"]), result.complete)
"""


def test_a_python_host_of_the_fmus_exits_normally(plant_fmus, tmp_path):
    """pythonfmu 0.7.0's binary freed its state in exit() and then used it (a use-after-free that
    aborted ``make demo`` at exit, "corrupted double-linked list"), and a Python finalised inside
    exit() crashed in scipy's _uarray. The shim releases that state from an exit handler while it
    is alive (see the top of fmi2_shim.c), so a host leaves normally: the test session itself
    does (tests/conftest.py no longer leaves through os._exit). Several runs: a heap corruption
    shows or not depending on the heap's layout."""
    from session_systems import system_on

    ssd = system_on("sbw_hil_python.ssd", plant_fmus, tmp_path)
    for _ in range(3):
        done = subprocess.run([sys.executable, "-X", "faulthandler", "-c", EXIT_HOST, str(ssd)],
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-3000:]
        assert done.stdout.split() == ["rows", "51", "True"] and "corrupted" not in done.stderr

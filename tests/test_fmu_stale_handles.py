"""A host that frees an FMU state or an instance twice, or uses one it freed, gets fmi2Error from
a Python FMU, not a dead process. The C shim keeps the live instances and FMU states by address
(fmu_src/runtime/shim/fmi2_shim.c) and refuses any other handle before its memory is read; without it a
second fmi2FreeFMUstate made pythonfmu free its state twice (a segfault, every time). Each case
runs in a child process, so a crash is a failed test."""

from __future__ import annotations

import subprocess
import sys

import pytest

PYTHON_FMUS = ("SbwTorqueEstimator", "VehiclePlant", "SbwRackActuator", "Driver")

HOST = r"""
import sys
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

md = read_model_description(sys.argv[1])
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="stale")
fmu.instantiate()
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
fmu.exitInitializationMode()


def refused(call, *args):
    try:
        call(*args)
    except FMICallException as exc:
        return exc.status
    return "accepted"


kept, freed = fmu.getFMUstate(), fmu.getFMUstate()
fmu.freeFMUstate(freed)
print("free again", refused(fmu.freeFMUstate, freed))
print("set freed", refused(fmu.setFMUstate, freed))
print("serialize freed", refused(fmu.serializeFMUstate, freed))
fmu.doStep(0.0, 1e-3)
fmu.setFMUstate(kept)  # a live state still works
fmu.doStep(0.0, 1e-3)
again = fmu.getFMUstate()  # overwrite a live state: the same instance keeps working
print("overwrite", refused(fmu.fmi2GetFMUstate, fmu.component, __import__("ctypes").byref(again)))
fmu.freeFMUstate(again)
fmu.fmi2FreeInstance(fmu.component)
fmu.fmi2FreeInstance(fmu.component)  # a second free: ignored
print("step freed", refused(fmu.doStep, 0.0, 1e-3))
print("survived")
"""


@pytest.mark.parametrize("name", PYTHON_FMUS)
def test_a_freed_state_or_instance_is_refused_and_the_host_survives(plant_fmus, name) -> None:
    done = subprocess.run([sys.executable, "-c", HOST, str(plant_fmus[name])], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, (done.returncode, done.stdout[-2000:], done.stderr[-2000:])
    keys = ("free again", "set freed", "serialize freed", "overwrite", "step freed")
    lines = dict(line.rsplit(" ", 1) for line in done.stdout.split("\n") if line.startswith(keys))
    assert lines == {"free again": "3", "set freed": "3", "serialize freed": "3", "overwrite": "accepted",
                     "step freed": "3"}, done.stdout
    assert done.stdout.rstrip().endswith("survived")
    assert "fmi2SetFMUstate: not a live FMU state of this instance" in done.stdout  # the log says why

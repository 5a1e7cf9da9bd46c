"""A host that misuses a native FMU's handles: the FMU refuses, and touches no freed memory.

FMI 2.0 does not require an FMU to survive a host that frees an instance twice or uses an FMU
state after freeing it, but the FMI layer every native FMU shares (fmu_src/native/fmi) keeps a
registry of its live instances and states and checks each handle there, by address, before it
reads it. Here a C host, compiled together with each FMU's shipped sources under
AddressSanitizer and UndefinedBehaviorSanitizer, runs in a child process: it frees an instance
twice, steps a freed instance, and sets, sizes, serializes and frees a freed state. The
reference is the sanitizers' report (none), the FMI status of each call and its log.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import fmpy
import pytest
from native_c import run_sanitized, sanitized_host

NATIVE = ("SbwTorqueEstimatorNative", "DriverNative", "SbwRackActuatorNative", "VehiclePlantNative")

pytestmark = [
    pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed"),
    pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the sanitizer host is built on Linux"),
]

MISUSE_HOST = r"""
#include <stdio.h>
#include "fmi2_types.h"
fmi2InstantiateTYPE fmi2Instantiate;
fmi2FreeInstanceTYPE fmi2FreeInstance;
fmi2SetupExperimentTYPE fmi2SetupExperiment;
fmi2EnterInitializationModeTYPE fmi2EnterInitializationMode;
fmi2ExitInitializationModeTYPE fmi2ExitInitializationMode;
fmi2DoStepTYPE fmi2DoStep;
fmi2GetFMUstateTYPE fmi2GetFMUstate;
fmi2SetFMUstateTYPE fmi2SetFMUstate;
fmi2FreeFMUstateTYPE fmi2FreeFMUstate;
fmi2SerializedFMUstateSizeTYPE fmi2SerializedFMUstateSize;
fmi2SerializeFMUstateTYPE fmi2SerializeFMUstate;
fmi2ResetTYPE fmi2Reset;
static void logger(fmi2ComponentEnvironment e, fmi2String i, fmi2Status s, fmi2String c, fmi2String m, ...) {
    (void)e; (void)c; printf("log %s %d %s\n", i, (int)s, m);
}
static fmi2Component started(const char *name, const char *guid, fmi2CallbackFunctions *cb) {
    fmi2Component c = fmi2Instantiate(name, fmi2CoSimulation, guid, "", cb, fmi2False, fmi2True);
    if (c == NULL || fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) ||
        fmi2EnterInitializationMode(c) || fmi2ExitInitializationMode(c) || fmi2DoStep(c, 0.0, 1e-3, fmi2True))
        return NULL;
    return c;
}
int main(int argc, char **argv) {
    fmi2CallbackFunctions cb = {logger, NULL, NULL, NULL, NULL};
    fmi2Component a, b;
    fmi2FMUstate state = NULL, stale;
    fmi2Byte bytes[16];
    size_t n = 0;
    if (argc != 2 || (a = started("a", argv[1], &cb)) == NULL || (b = started("b", argv[1], &cb)) == NULL)
        return 3;
    /* a freed state: set, sized, serialized, freed again, overwritten by fmi2GetFMUstate */
    if (fmi2GetFMUstate(a, &state) || state == NULL) return 4;
    stale = state;
    if (fmi2FreeFMUstate(a, &state) || state != NULL) return 5;
    printf("set %d\n", (int)fmi2SetFMUstate(a, stale));
    printf("size %d\n", (int)fmi2SerializedFMUstateSize(a, stale, &n));
    printf("serialize %d\n", (int)fmi2SerializeFMUstate(a, stale, bytes, sizeof bytes));
    state = stale;
    printf("free %d\n", (int)fmi2FreeFMUstate(a, &state));
    state = stale; /* a freed state to overwrite: a new one is made */
    printf("get %d\n", (int)fmi2GetFMUstate(b, &state));
    if (state == NULL || fmi2FreeFMUstate(b, &state)) return 6;
    /* a freed instance: freed again, stepped, reset; the other instance goes on */
    fmi2FreeInstance(a);
    fmi2FreeInstance(a);
    printf("step %d\n", (int)fmi2DoStep(a, 1e-3, 1e-3, fmi2True));
    printf("reset %d\n", (int)fmi2Reset(a));
    printf("other %d\n", (int)fmi2DoStep(b, 1e-3, 1e-3, fmi2True));
    fmi2FreeInstance(b);
    printf("done\n");
    return 0;
}
"""


@pytest.fixture(scope="module")
def fmus(plant_fmus) -> dict[str, Path]:
    return {name: plant_fmus[name] for name in NATIVE}


@pytest.mark.parametrize("name", NATIVE)
def test_a_double_free_and_a_stale_state_are_refused_without_touching_freed_memory(fmus, name, tmp_path) -> None:
    host = tmp_path / "misuse_host.c"
    host.write_text(MISUSE_HOST, encoding="utf-8")
    exe = sanitized_host(fmus[name], host, tmp_path)
    done = run_sanitized(exe, [fmpy.read_model_description(str(fmus[name])).guid])
    assert "Sanitizer" not in done.stderr, done.stderr[-3000:]
    assert done.returncode == 0, done.stdout + done.stderr
    status = dict(line.split() for line in done.stdout.splitlines() if not line.startswith("log ") and " " in line)
    # every call with a freed handle: fmi2Error (3); a freed state to overwrite: a new one (fmi2OK)
    assert status == {"set": "3", "size": "3", "serialize": "3", "free": "3", "get": "0", "step": "3",
                      "reset": "3", "other": "0"}, done.stdout
    refusals = [line for line in done.stdout.splitlines() if line.startswith("log a 3 ")]
    assert [line.split(": ")[1] for line in refusals] == ["fmi2SetFMUstate", "fmi2SerializedFMUstateSize",
                                                         "fmi2SerializeFMUstate", "fmi2FreeFMUstate"]
    assert all(f"not a live FMU state of {name}" in line for line in refusals), refusals
    assert done.stdout.rstrip().endswith("done")

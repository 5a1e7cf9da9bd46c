"""The first-order test model (tests/fmu_models/first_order.py) and an fmpy host for it.

The model is a first-order lag y' = (gain u - y) / tau stepped exactly, so
y(t) = gain u (1 - exp(-t / tau)) from y(0) = 0 (:func:`analytic_y`) is an answer that does
not come from the code under test. Its FMU is built once per session (``conftest.py``).
"""

from __future__ import annotations

import math
from pathlib import Path

from fmpy.fmi2 import FMU2Slave

from sim_harness.cosim.master import make_callbacks

MODEL_SCRIPT = Path(__file__).parent / "fmu_models" / "first_order.py"
TAU, GAIN, U = 0.5, 2.0, 1.0  # the test model's defaults
H = 1e-2
FMI2_ERROR, FMI2_FATAL = 3, 4  # fmi2Status


def analytic_y(t: float, gain: float = GAIN, tau: float = TAU) -> float:
    return gain * U * (1.0 - math.exp(-t / tau))


class Instance:
    """An fmpy FMU2Slave instance with a logger that records (status, category, message)."""

    def __init__(self, model, name: str = "inst") -> None:
        md, unzipdir = model
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.logs: list[tuple[int, str | None, str]] = []
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self._callbacks = make_callbacks(self._log)
        self.fmu.instantiate(loggingOn=True, callbacks=self._callbacks)
        self.n = 0

    def _log(self, env, instance, status, category, message) -> None:
        self.logs.append((status, category.decode() if category else None, message.decode()))

    def log_text(self) -> str:
        return "\n".join(m for _, _, m in self.logs)

    def init(self, **reals: float) -> None:
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for name, value in reals.items():
            self.fmu.setReal([self.vr[name]], [value])
        self.fmu.exitInitializationMode()
        self.n = 0

    def step(self, count: int = 1) -> list[tuple[float, ...]]:
        rows = []
        for _ in range(count):
            self.fmu.doStep(currentCommunicationPoint=self.n * H, communicationStepSize=H)
            self.n += 1
            rows.append(tuple(self.fmu.getReal([self.vr["y"], self.vr["y_measured"],
                                                self.vr["p11"]])))
        return rows

    def free(self, terminate: bool = True) -> None:
        """Terminate and free; ``terminate=False`` after a failed call (FMI 2.0 then allows only
        reset, getters, FMU states and free)."""
        if terminate:
            self.fmu.terminate()
        self.fmu.freeInstance()

"""A small fmpy host for tests: one FMU instance with a recording logger and name lookup."""

from __future__ import annotations

from pathlib import Path

import fmpy
from fmpy.fmi2 import FMU2Slave

from sim_harness.cosim.master import make_callbacks


class Host:
    """Instantiate one co-simulation FMU from an extracted folder and drive it by name."""

    def __init__(self, fmu: Path, unzipdir: str, name: str = "inst") -> None:
        self.md = fmpy.read_model_description(str(fmu))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.logs: list[tuple[int, str]] = []
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=unzipdir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self._callbacks = make_callbacks(self._log)
        self.fmu.instantiate(loggingOn=True, callbacks=self._callbacks)
        self.n = 0
        self.h = 1e-3

    def _log(self, env, instance, status, category, message) -> None:
        self.logs.append((status, message.decode(errors="replace")))

    def log_text(self) -> str:
        return "\n".join(m for _, m in self.logs)

    def set(self, **values) -> None:
        for name, value in values.items():
            v = self.vars[name]
            if v.type == "Real":
                self.fmu.setReal([v.valueReference], [float(value)])
            elif v.type == "Integer":
                self.fmu.setInteger([v.valueReference], [int(value)])
            elif v.type == "Boolean":
                self.fmu.setBoolean([v.valueReference], [bool(value)])
            else:
                self.fmu.setString([v.valueReference], [str(value)])

    def init(self, **parameters) -> None:
        self.fmu.setupExperiment(startTime=0.0)
        self.set(**parameters)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.n = 0

    def reals(self, names) -> list[float]:
        return self.fmu.getReal([self.vars[n].valueReference for n in names])

    def step(self, count: int, outputs) -> list[list[float]]:
        rows = []
        for _ in range(count):
            self.fmu.doStep(currentCommunicationPoint=self.n * self.h, communicationStepSize=self.h)
            self.n += 1
            rows.append(self.reals(outputs))
        return rows

    def serialized_state(self) -> bytes:
        """The bytes of the instance's present FMU state (fmi2SerializeFMUstate)."""
        state = self.fmu.getFMUstate()
        try:
            return bytes(self.fmu.serializeFMUstate(state))
        finally:
            self.fmu.freeFMUstate(state)

    def free(self, terminate: bool = True) -> None:
        """Terminate and free; ``terminate=False`` where FMI 2.0 does not allow fmi2Terminate
        (before initialisation, after a failed call)."""
        if terminate:
            self.fmu.terminate()
        self.fmu.freeInstance()

"""A test model that sends a signal to its own process from inside its FMU code, as a Ctrl-C or
SIGTERM lands while a host runs an FMU's Python: at a chosen moment, with no timing involved.

``SBW_TEST_SELF_SIGNAL`` (read in the host's environment): ``"init SIG"`` sends signal number
``SIG`` from the constructor (fmi2Instantiate), ``"step K SIG"`` from the K-th fmi2DoStep (from
1); unset: never. Otherwise a constant output.
"""

from __future__ import annotations

import os

from pythonfmu.default_experiment import DefaultExperiment

from fmu_src.runtime.slave_base import SbwSlave


def _plan() -> tuple[str, int, int] | None:
    words = os.environ.get("SBW_TEST_SELF_SIGNAL", "").split()
    if not words:
        return None
    if words[0] == "init":
        return "init", 0, int(words[1])
    return "step", int(words[1]), int(words[2])


class SelfSignal(SbwSlave):
    """Sends a signal to its own process from fmi2Instantiate or a chosen fmi2DoStep."""

    description = "Test model: a signal from inside the FMU's code"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-2)

    def __init__(self, **kwargs) -> None:
        plan = _plan()
        if plan is not None and plan[0] == "init" and "logger" in kwargs:  # in a host, not at build
            os.kill(os.getpid(), plan[2])
        super().__init__(**kwargs)

    def define_variables(self) -> None:
        self.add_output("y", 1.0, "1", "a constant")
        self.add_output("step_count", 0, "1", "number of steps taken")

    def initialize_model(self) -> None:
        self.plan = _plan()

    def step_model(self, current_time: float, step_size: float) -> None:
        self.step_count += 1
        if self.plan is not None and self.plan[0] == "step" and self.plan[1] == self.step_count:
            os.kill(os.getpid(), self.plan[2])
        self.y = 1.0

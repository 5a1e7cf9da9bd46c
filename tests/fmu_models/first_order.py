"""A tiny test model for the FMU base class: a first-order lag with hidden state.

y' = (gain * u - y) / tau, stepped exactly; plus state that no FMI variable exposes (a numpy
random Generator and a 2x2 covariance-like matrix), so that saving and restoring an FMU state
is only exact if the base class saves everything.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass

from pythonfmu.default_experiment import DefaultExperiment

from fmu_src.runtime.slave_base import SbwSlave
from fmu_src.runtime.state_schema import Array, Generator, Real
from vehicle_models.params import quantity, validate


@dataclass(frozen=True)
class FirstOrderParams:
    """Parameters of the first-order lag."""

    tau: float = quantity(0.5, "s", "time constant", low=0.0, low_open=True)
    gain: float = quantity(2.0, "1", "static gain", low=-100.0, high=100.0)
    noise_std: float = quantity(0.01, "N", "standard deviation of the measurement noise", low=0.0)
    seed: int = quantity(42, "1", "seed of the noise generator", low=0)

    def __post_init__(self) -> None:
        validate(self)


class FirstOrder(SbwSlave):
    """First-order lag with a noisy measurement and a hidden matrix recursion."""

    description = "First-order lag test model for fmu_src.runtime.slave_base"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=1e-2)
    #: the hidden state (params and A are the parameters')
    state_schema = {"rng": Generator(), "P": Array("<f8", (2, 2)), "x": Real()}

    def define_variables(self) -> None:
        self.add_parameters_from(FirstOrderParams)
        self.add_parameter("nan_time", -1.0, "s", "state becomes NaN from this time (< 0: never)")
        self.add_parameter("extra_module", "", "", "import this module at initialization (test)")
        self.add_input("u", 1.0, "N", "input force")
        self.add_input("hold", False, "", "freeze the state")
        self.add_output("y", 0.0, "N", "lag output")
        self.add_output("y_measured", 0.0, "N", "noisy measurement of y")
        self.add_output("p11", 0.0, "N2", "first diagonal entry of the hidden matrix")
        self.add_output("saturated", False, "", "|y| > 1")
        self.add_output("step_count", 0, "1", "number of steps taken")

    def initialize_model(self) -> None:
        import numpy as np

        if self.extra_module:
            importlib.import_module(self.extra_module)
        self.params = self.collect(FirstOrderParams)
        self.rng = np.random.default_rng(self.params.seed)
        self.P = np.array([[1.0, 0.2], [0.2, 0.5]])
        self.A = np.array([[0.99, 0.01], [-0.02, 0.97]])
        self.x = 0.0

    def step_model(self, current_time: float, step_size: float) -> None:
        import numpy as np

        p = self.params
        if not self.hold:
            decay = math.exp(-step_size / p.tau)
            self.x = decay * self.x + (1.0 - decay) * p.gain * self.u
        if 0.0 <= self.nan_time <= current_time:
            self.x = float("nan")
        self.P = self.A @ self.P @ self.A.T + np.diag(self.rng.uniform(0.0, 1e-3, size=2))
        self.y = self.x
        self.y_measured = self.x + p.noise_std * float(self.rng.standard_normal())
        self.p11 = float(self.P[0, 0])
        self.saturated = abs(self.y) > 1.0
        self.step_count += 1

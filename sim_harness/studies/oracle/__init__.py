"""The oracle of the report's limit column: an unscented Kalman filter on the plant's own model.

No estimator in the car can know the plant's tire, its friction coefficient, its road or its
sensor models; this one does. Fed the same noisy signals as ``sbw_estimator``, with the true
``mu`` and the plant's parameters, it estimates the steering feedback torque and shows how close
each method comes to what the sensors allow. It belongs to the bench: the estimator FMU never
imports it. The method (state, process model, measurements, stand-down, cost, limits) is
described in docs/oracle.md. The modules, each importing only those before it:

- :mod:`.settings`: the state layout, :class:`OracleSettings` and the plant parameters read;
- :mod:`.model`: the process and measurement model on the plant's equations;
- :mod:`.filter`: :class:`OracleEstimator`, the filter (the readable reference);
- :mod:`.compiled`: :class:`CompiledOracle`, the same filter step in C;
- :mod:`.run`: :func:`run_oracle` on recorded columns.
"""

from __future__ import annotations

from .compiled import CompiledOracle, compiled_available
from .filter import OracleEstimator
from .model import ProcessModel
from .run import SIGNALS, run_oracle
from .settings import _PLANT_INDEX as _PLANT_INDEX  # where the oracle's states sit in the plant's (tests)
from .settings import IGNORED_PARAMETERS, STATE_NAMES, OracleParameters, OracleSettings

__all__ = [
    "IGNORED_PARAMETERS",
    "SIGNALS",
    "STATE_NAMES",
    "CompiledOracle",
    "OracleEstimator",
    "OracleParameters",
    "OracleSettings",
    "ProcessModel",
    "compiled_available",
    "run_oracle",
]

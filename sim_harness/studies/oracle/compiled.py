"""The oracle's filter step compiled: :class:`CompiledOracle` on ``sim_harness.studies._oracle``
(``_oracle.c`` on ``csrc/sbw_oracle.c``, which calls the vehicle's compiled kernel)."""

from __future__ import annotations

from types import ModuleType

import numpy as np

from vehicle_models.kernels import compiled

from .filter import OracleEstimator
from .settings import STATE_NAMES


def _compiled_module() -> ModuleType | None:
    """``sim_harness.studies._oracle`` when it is built, else ``None``."""
    try:
        from .. import _oracle
    except ImportError:
        return None
    return _oracle


class CompiledOracle:
    """:class:`OracleEstimator` with its filter step in C (``_oracle.c`` on ``csrc/sbw_oracle.c``).

    The same filter on the same model (the vehicle's right-hand side is the compiled kernel's,
    called from C); only the linear algebra rounds differently from numpy's, so the estimates
    agree with the Python's to about 1e-12 relative (``tests/studies/test_oracle.py`` holds
    them to 1e-9). An order of magnitude cheaper per sample (``benchmarks/bench_oracle.py``).
    Parameters as for :class:`OracleEstimator`; raises ``RuntimeError`` when the extension or the
    vehicle's compiled kernel is not there (``SBW_KERNELS=python`` asks for the Python kernel):
    :func:`run_oracle` then uses the Python.
    """

    def __init__(self, mu: float, **overrides: object) -> None:
        module = _compiled_module()
        reference = OracleEstimator(mu, **overrides)  # reads and checks the parameters
        kernel = reference.model.kernel
        if module is None or kernel is None:
            what = "sim_harness.studies._oracle is not built" if module is None else "no compiled vehicle kernel"
            raise RuntimeError(f"CompiledOracle: {what} (use OracleEstimator)")
        self.constants = reference.compiled_constants()
        self._c = module.Oracle(self.constants, kernel)
        self.model = reference.model

    def step(self, dt: float, steer_angle: float, vehicle_speed: float, yaw_rate: float, lateral_accel: float,
             motor_current: float, rack_position: float) -> float:  # fmt: skip
        """:meth:`OracleEstimator.step`."""
        return self._c.step(dt, steer_angle, vehicle_speed, yaw_rate, lateral_accel, motor_current, rack_position)

    def run(self, dts, *signals) -> np.ndarray:
        """:meth:`step` over sequences of samples (``dts`` and the six signals of :data:`SIGNALS`)."""
        return np.asarray(self._c.run(list(dts), *(list(s) for s in signals)), dtype=float)

    def rack_channel(self, dt: float, steer_angle: float, motor_current: float) -> float:
        """:meth:`OracleEstimator.rack_channel`."""
        return self._c.rack_channel(dt, steer_angle, motor_current)

    def reset(self) -> None:
        """:meth:`OracleEstimator.reset`."""
        self._c.reset()

    def state(self) -> dict[str, object]:
        """The filter's state: ``x``, ``P`` (13 x 13), ``road`` (the plant's 22 states, road part set),
        ``active``, ``output``, ``low_speed_force``, ``restarts`` and ``evaluations`` (model calls)."""
        st = self._c.state()
        st["x"] = np.asarray(st["x"])
        st["P"] = np.asarray(st["P"]).reshape(len(STATE_NAMES), len(STATE_NAMES))
        return st

    @property
    def active(self) -> bool:
        return bool(self._c.state()["active"])

    @property
    def output(self) -> float:
        return float(self._c.state()["output"])

    @property
    def restarts(self) -> int:
        return int(self._c.state()["restarts"])


def compiled_available() -> bool:
    """Whether :class:`CompiledOracle` can run here (its extension and the vehicle's kernel are built)."""
    return _compiled_module() is not None and compiled() is not None

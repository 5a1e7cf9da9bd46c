"""The oracle on recorded columns: :func:`run_oracle` and the signals it reads."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .compiled import CompiledOracle, compiled_available
from .filter import OracleEstimator

SIGNALS = (
    "rack.steer_angle",
    "vehicle.vehicle_speed",
    "vehicle.yaw_rate",
    "vehicle.lateral_accel",
    "rack.motor_current",
    "rack.rack_position",
)
"""The recorded columns :func:`run_oracle` reads (also accepted without the component prefix)."""


def run_oracle(
    columns: Mapping[str, np.ndarray], mu: float, *, backend: str = "auto", **overrides: object
) -> np.ndarray:
    """The oracle's torque estimate (N.m) on recorded columns: ``time`` and :data:`SIGNALS`.

    The first sample's step is taken as the second's. ``overrides`` as for :class:`OracleEstimator`.
    ``backend``: ``"c"`` (:class:`CompiledOracle`), ``"python"`` (:class:`OracleEstimator`, the
    reference) or ``"auto"`` (the C when it is built, else the Python).
    """
    if backend not in ("auto", "c", "python"):
        raise ValueError(f"run_oracle: backend = {backend!r}, allowed 'auto', 'c' or 'python'")

    def column(name: str) -> np.ndarray:
        if name in columns:
            return np.asarray(columns[name], dtype=float)
        short = name.split(".", 1)[-1]
        if short in columns:
            return np.asarray(columns[short], dtype=float)
        raise KeyError(f"run_oracle: column {name!r} missing")

    time = column("time")
    signals = [column(name).tolist() for name in SIGNALS]
    n = len(time)
    if n == 0:
        return np.zeros(0)
    steps = np.diff(time)
    dts = [float(steps[0]) if n > 1 else 1e-3, *steps.tolist()]
    if backend == "c" or (backend == "auto" and compiled_available()):
        return CompiledOracle(mu, **overrides).run(dts, *signals)
    oracle = OracleEstimator(mu, **overrides)
    out = np.empty(n)
    for i in range(n):
        out[i] = oracle.step(dts[i], *(s[i] for s in signals))
    return out

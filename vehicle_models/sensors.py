"""Sensor models: each measurement is the true value plus scale error, bias and noise.

Random draws come from a :class:`numpy.random.Generator` owned by the caller (one per
FMU, seeded by its ``*_seed`` parameter), so a run is a pure function of its seeds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import default_set, quantity, validate

_D = default_set("sensors")


@dataclass(frozen=True)
class VehicleSensorParameters:
    """Noise and bias of the speed, yaw-rate and lateral-acceleration sensors."""

    speed_noise: float = quantity(_D["speed_noise"], "m/s", "speed sensor noise (std per sample)", low=0.0, high=10.0)
    speed_scale_error: float = quantity(_D["speed_scale_error"], "1", "speed sensor relative scale error", low=-0.5, high=0.5)
    yaw_rate_noise: float = quantity(_D["yaw_rate_noise"], "rad/s", "yaw-rate sensor noise (std per sample)", low=0.0, high=1.0)
    yaw_rate_bias: float = quantity(_D["yaw_rate_bias"], "rad/s", "yaw-rate sensor bias", low=-1.0, high=1.0)
    lateral_accel_noise: float = quantity(_D["lateral_accel_noise"], "m/s2", "lateral-acceleration sensor noise (std per sample)", low=0.0, high=10.0)
    lateral_accel_bias: float = quantity(_D["lateral_accel_bias"], "m/s2", "lateral-acceleration sensor bias", low=-10.0, high=10.0)
    sensor_seed: int = quantity(0, "1", "seed of the vehicle sensors' noise", low=0, high=2**63 - 1)

    def __post_init__(self) -> None:
        validate(self)


class NormalDraws:
    """Standard-normal draws from a :class:`numpy.random.Generator`, fetched in blocks.

    :meth:`draw` returns the same sequence as one ``rng.standard_normal()`` per value (numpy's
    Generator keeps no state between draws besides its bit generator, so a block of ``n`` is the
    next ``n`` single draws), at a fraction of the cost of a numpy call per sample. The generator
    runs ahead by up to ``block - 1`` values; nothing else may draw from it.
    """

    def __init__(self, rng: np.random.Generator, block: int = 1024) -> None:
        self.rng = rng
        self.block = block
        self._values: list[float] = []
        self._next = 0

    def draw(self) -> float:
        """The next standard-normal value (a Python float)."""
        i = self._next
        if i >= len(self._values):
            self._values = self.rng.standard_normal(self.block).tolist()
            i = 0
        self._next = i + 1
        return self._values[i]


def measure(true_value: float, noise_draw: float, std: float, bias: float = 0.0, scale: float = 0.0) -> float:
    """``true (1 + scale) + bias + std * noise_draw`` for a standard-normal ``noise_draw``."""
    return true_value * (1.0 + scale) + bias + std * noise_draw


_QUANTUM_LIMIT = 4503599627370496.0  # 2**52


def quantize(value: float, resolution: float) -> float:
    """Round to the nearest multiple of ``resolution`` (no rounding if it is 0, nor where a finite
    value is 2**52 resolutions or more: a resolution below the double's own, such as a denormal,
    leaves the value as it is instead of overflowing; a value that is not finite still raises)."""
    if resolution <= 0.0:
        return value
    steps = value / resolution
    if not -_QUANTUM_LIMIT < steps < _QUANTUM_LIMIT and math.isfinite(value):
        return value
    return resolution * math.floor(steps + 0.5)


class GaussMarkov:
    """First-order Gauss-Markov process with standard deviation ``std`` and correlation
    time ``tau``, sampled exactly at step ``h``: ``x+ = phi x + std sqrt(1 - phi^2) w``."""

    def __init__(self, std: float, tau: float, h: float) -> None:
        self.std, self.tau = std, tau
        self.value = 0.0
        self.resample(h)

    def resample(self, h: float) -> None:
        """Change the sample step to ``h`` (the process keeps its present value)."""
        self.phi = math.exp(-h / self.tau) if self.tau > 0.0 else 0.0
        self.gain = self.std * math.sqrt(1.0 - self.phi * self.phi)
        self.h = h

    def same_step(self, h: float) -> bool:
        """Whether ``h`` is this process's step up to rounding (a relative 1e-9): hosts that keep
        time in integer nanoseconds (libcosim) pass steps that differ in the last bits."""
        return abs(h - self.h) <= 1e-9 * self.h

    def step(self, noise_draw: float) -> float:
        """Advance one sample with a standard-normal ``noise_draw``; return the new value."""
        self.value = self.phi * self.value + self.gain * noise_draw
        return self.value

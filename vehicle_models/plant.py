"""The vehicle plant: the vehicle model stepped in time, with its sensors.

This is what ``VehiclePlant.fmu`` wraps: a fixed internal step (``solver_step``) of the
classical Runge-Kutta scheme inside each communication interval, inputs held constant
over the interval, and after it the true and the measured signals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import quantity, validate
from .road import RoadParameters, RoadProfile
from .sensors import NormalDraws, VehicleSensorParameters, measure
from .steering import KingpinGeometry, SteeringLinkage
from .tire import MagicFormulaTire
from .vehicle import VehicleModel, VehicleOutputs, VehicleParameters

STEP_COUNT_SLACK = 1e-9
"""The number of Runge-Kutta steps of an interval is ``ceil(duration / solver_step - STEP_COUNT_SLACK)``:
an interval that is a whole number of solver steps up to rounding takes that number, not one more."""


@dataclass(frozen=True)
class PlantSettings:
    """Initial condition and integration settings of the vehicle plant."""

    speed_init: float = quantity(20.0, "m/s", "initial longitudinal speed", low=0.0, high=100.0)
    solver_step: float = quantity(1e-3, "s", "internal Runge-Kutta step (upper bound)", low=1e-5, high=0.01)

    def __post_init__(self) -> None:
        validate(self)


class VehiclePlantModel:
    """Vehicle, road and sensors, advanced over communication intervals.

    Parameters
    ----------
    vehicle, linkage, kingpin, tire, road, sensors, settings
        Parameter sets.
    """

    def __init__(
        self,
        vehicle: VehicleParameters,
        linkage: SteeringLinkage,
        kingpin: KingpinGeometry,
        tire: MagicFormulaTire,
        road: RoadParameters,
        sensors: VehicleSensorParameters,
        settings: PlantSettings,
    ) -> None:
        self.model = VehicleModel(
            vehicle, linkage, kingpin, tire, RoadProfile(road, track_width=vehicle.track_front), road.mu
        )
        self.sensors = sensors
        self.settings = settings
        self.noise = NormalDraws(np.random.default_rng(sensors.sensor_seed))
        self.state = self.model.initial_state(settings.speed_init)
        self.out = VehicleOutputs()
        self.model.derivatives(self.state, 0.0, 0.0, self.out)
        self.measured = (0.0, 0.0, 0.0)
        self._measure()

    def advance(self, delta: float, accel_cmd: float, duration: float) -> None:
        """Integrate over ``duration`` s with road-wheel angle ``delta`` (rad) and
        acceleration demand ``accel_cmd`` (m/s2) held; then sample the sensors."""
        n = max(1, math.ceil(duration / self.settings.solver_step - STEP_COUNT_SLACK))
        h = duration / n
        self.state = self.model.advance(self.state, h, n, delta, accel_cmd, self.out)
        self._measure()

    def _measure(self) -> None:
        s = self.sensors
        draw = self.noise.draw
        w0, w1, w2 = draw(), draw(), draw()
        self.measured = (
            measure(self.state[0], w0, s.speed_noise, 0.0, s.speed_scale_error),
            measure(self.state[2], w1, s.yaw_rate_noise, s.yaw_rate_bias),
            measure(self.out.accel_y_imu, w2, s.lateral_accel_noise, s.lateral_accel_bias),
        )

"""The whole estimator, one sample at a time: DR, DO and their fusions.

``torque_fusion`` (the product's output) is the fusion of
:mod:`sbw_estimator.force_fusion`; ``torque_fusion_paper`` is the paper's Kalman filter
(:mod:`sbw_estimator.fusion`), kept as a variant for the reproduction.

:class:`FusionEstimator` is what SbwTorqueEstimator.fmu runs, and what the calibration
commands and the tests run on recorded signals (same code, so the FMU's outputs equal the
package's on the same inputs).

Each :meth:`FusionEstimator.step` takes the six measured inputs of docs/fmu-reference.md:

- **faulty inputs**: a NaN, an infinity, a non-number, a value outside the plausible ranges of
  the parameters (``max_steer_angle``, ...) or a step outside (0, 1] s rejects the whole sample: no state advances, the
  outputs hold their last valid values and ``input_fault`` is True. The next valid sample
  restarts the difference quotients (the gap is not differentiated) and the filters go on
  from where they stopped, so the outputs are back on track within a few observer time
  constants (``1/L``, tens of ms);
- **low speed**: below ``min_speed`` the model-based parts stand down (no division by u):
  ``torque_dr`` is 0, the Kalman state and covariance are reset to zero, and both fusions
  are the DO torque. Above it the paper's fusion starts again from x = 0, P = 0 and the
  product's from its steady state at the present sample, at the model's torque.

No output is ever NaN: every output is computed from inputs checked to be finite and in range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .do import DisturbanceObserver
from .dr import DynamicsReconstruction
from .force_fusion import ForceFusion
from .fusion import KalmanFusion
from .params import EstimatorParameters


@dataclass
class Outputs:
    """The estimator's outputs (docs/fmu-reference.md) and diagnostics."""

    torque_dr: float = 0.0  # N.m
    torque_do: float = 0.0  # N.m
    torque_fusion: float = 0.0  # N.m, the product's fusion
    torque_fusion_paper: float = 0.0  # N.m, the paper's Kalman fusion
    front_grip_utilization: float = 0.0  # 1
    trail_ratio: float = 1.0  # 1, the grip estimate's online trail over the calibrated one
    torque_model: float = 0.0  # N.m, the product fusion's model torque (gain and offset applied)
    saturation_active: bool = False
    input_fault: bool = False
    model_active: bool = False  # speed >= min_speed: DR and the fusion are running
    keq: float = 0.0  # N/rad, the stiffness used this sample
    delta_e: float = 0.0  # rad, the angle the saturation logic passed on


class FusionEstimator:
    """DR + DO + Kalman fusion on one stream of samples."""

    def __init__(self, p: EstimatorParameters | None = None) -> None:
        self.p = p or EstimatorParameters()
        self.dr = DynamicsReconstruction(self.p)
        self.do = DisturbanceObserver(self.p)
        self.fusion = KalmanFusion(self.p)
        self.force = ForceFusion(self.p)
        self.out = Outputs()
        self._bounds = tuple(self.bounds.values())
        self.last_steer: float | None = None
        self._gap = False

    @property
    def bounds(self) -> dict[str, tuple[float, float]]:
        """The plausible range of each input, from the parameters (``max_steer_angle``, ...)."""
        p = self.p
        return {
            "steer_angle": (-p.max_steer_angle, p.max_steer_angle),
            "vehicle_speed": (-1.0, p.max_speed),
            "yaw_rate": (-p.max_yaw_rate, p.max_yaw_rate),
            "lateral_accel": (-p.max_lateral_accel, p.max_lateral_accel),
            "motor_current": (-p.max_motor_current, p.max_motor_current),
            "rack_position": (-p.max_rack_position, p.max_rack_position),
        }

    def fault(self, steer_angle: float, vehicle_speed: float, yaw_rate: float, lateral_accel: float,
              motor_current: float, rack_position: float) -> str | None:
        """Why a sample is rejected (None if it is valid)."""
        values = (steer_angle, vehicle_speed, yaw_rate, lateral_accel, motor_current, rack_position)
        for (name, (low, high)), value in zip(self.bounds.items(), values, strict=True):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and low <= value <= high):
                return f"{name} = {value!r} outside [{low:g}, {high:g}]"
        return None

    def step(self, dt: float, steer_angle: float, vehicle_speed: float, yaw_rate: float, lateral_accel: float,
             motor_current: float, rack_position: float) -> Outputs:
        """Advance one sample of ``dt`` s and return the outputs (the same :class:`Outputs` object
        every call, updated in place: copy it to keep a sample). A ``dt`` outside (0, 1] s is
        rejected like a faulty input."""
        out = self.out
        # (comparisons with NaN are False, so a NaN fails every range test; a non-number raises)
        try:
            valid = self._valid(dt, steer_angle, vehicle_speed, yaw_rate, lateral_accel, motor_current, rack_position)
        except TypeError:
            valid = False
        if not valid:
            out.input_fault = True
            self._gap = True
            return out
        return self._advance(dt, steer_angle, vehicle_speed, yaw_rate, lateral_accel, motor_current, rack_position)

    def _valid(self, dt, steer_angle, vehicle_speed, yaw_rate, lateral_accel, motor_current, rack_position) -> bool:
        # the same ranges as fault(), unrolled: this runs every sample
        (s0, s1), (u0, u1), (r0, r1), (a0, a1), (i0, i1), (x0, x1) = self._bounds
        return (0.0 < dt <= 1.0 and s0 <= steer_angle <= s1 and u0 <= vehicle_speed <= u1
                and r0 <= yaw_rate <= r1 and a0 <= lateral_accel <= a1 and i0 <= motor_current <= i1
                and x0 <= rack_position <= x1)

    def _advance(self, dt, steer_angle, vehicle_speed, yaw_rate, lateral_accel, motor_current,
                 rack_position) -> Outputs:
        out = self.out
        if self._gap:
            self.do.restart()
            self.dr.logic.restart()
            self.force.restart()
            self._gap = False
        out.input_fault = False
        out.torque_do = self.do.update(motor_current, rack_position, dt)
        rec = self.dr.reconstruct(steer_angle, vehicle_speed, yaw_rate, lateral_accel, dt)
        if rec is None:
            self.fusion.reset()
            self.force.reset()
            out.torque_dr, out.torque_fusion, out.torque_fusion_paper = 0.0, out.torque_do, out.torque_do
            out.torque_model, out.trail_ratio, out.front_grip_utilization = 0.0, 1.0, 0.0
            out.saturation_active, out.model_active = False, False
            out.keq, out.delta_e = 0.0, steer_angle
        else:
            prev = steer_angle if self.last_steer is None or not out.model_active else self.last_steer
            out.torque_dr = rec.torque
            # the fusion's measurement equation takes the measured δ: the saturation logic is DR's
            out.torque_fusion_paper = self.fusion.step(prev, vehicle_speed, rec.keq, steer_angle, out.torque_do, dt)
            force = self.force
            out.torque_fusion = force.step(yaw_rate, lateral_accel, out.torque_do, dt, vehicle_speed, rec.torque_linear,
                                           abs(self.do.friction_velocity_estimate))
            out.torque_model = force.model_torque
            out.trail_ratio = force.grip_trail / force.trail0
            out.front_grip_utilization = force.utilization()
            out.saturation_active = self.dr.logic.saturated
            out.model_active = True
            out.keq, out.delta_e = rec.keq, rec.delta_e
        self.last_steer = steer_angle
        return out

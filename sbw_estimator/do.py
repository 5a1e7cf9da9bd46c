"""Disturbance observer (DO) on the rack dynamics, paper Sect. 3 (Eqs. 6-7).

Rack: ``M Ẍ = G K I - d``, ``d = F_f + F_std`` (friction plus the road's load force). With
the rack velocity ``v = Ẋ`` and the motor force ``u = G K I``, the observer (Chen's nonlinear
disturbance observer, for a disturbance that opposes the force)

    d̂ = -(z + L M v),     ż = -L z - L (u + L M v)

gives ``d/dt d̂ = L (d - d̂)``: the estimate follows the disturbance through a first-order lag
with time constant ``1/L`` (``L`` = ``observer_bandwidth``), without differentiating the
velocity. ``z`` is integrated exactly over each sample with ``u`` the mean of the sample's two
ends and ``L M v`` at its end.
The velocity comes from the measured rack position through a first-order filtered difference
(time constant ``velocity_time_constant``). Friction is compensated with the model
``F̂_f(v) = F_c tanh(v / v_f) + c_v v`` and the load force turned into torque by virtual work:
``T_do = (d̂ - F̂_f) l_arm / i_s``.

The trade-off: a larger ``L`` lags less and passes more current noise (``G K`` turns 1 A of
noise into ~130 N); the tuning procedure (:mod:`sbw_estimator.calibration`) chooses it on the
calibration manoeuvres.
"""

from __future__ import annotations

import math

from .params import EstimatorParameters


class DisturbanceObserver:
    """The rack disturbance observer (see the module docstring)."""

    def __init__(self, p: EstimatorParameters) -> None:
        self.p = p
        self.L = p.observer_bandwidth
        self.force_per_amp = p.motor_to_rack_ratio * p.motor_torque_constant  # G K, N/A
        self.torque_per_newton = p.steering_arm / p.steering_ratio
        self.reset()

    def reset(self) -> None:
        self._dt = self._beta = self._alpha = 0.0  # the last dt and its exp() factors
        self.z: float | None = None
        self.last_force = 0.0
        self.velocity = 0.0
        self.last_position: float | None = None
        self.disturbance = 0.0
        self.load_force = 0.0

    def restart(self) -> None:
        """Forget the last position (after a gap of rejected samples)."""
        self.last_position = None

    def friction(self, velocity: float) -> float:
        p = self.p
        return p.coulomb_friction * math.tanh(velocity / p.friction_velocity) + p.viscous_friction * velocity

    def update(self, motor_current: float, rack_position: float, dt: float) -> float:
        """Advance one sample of ``dt`` s; return T_do, N.m."""
        p = self.p
        if dt != self._dt:
            self._dt = dt
            self._beta, self._alpha = math.exp(-dt / p.velocity_time_constant), math.exp(-self.L * dt)
        if self.last_position is not None and dt > 0.0:
            beta = self._beta
            self.velocity = beta * self.velocity + (1.0 - beta) * (rack_position - self.last_position) / dt
        self.last_position = rack_position
        u = self.force_per_amp * motor_current
        lmv = self.L * p.rack_equivalent_mass * self.velocity
        if self.z is None:  # start at the steady state of the present force: d = u
            self.z = -u - lmv
        else:
            # the force over the sample: the mean of its two ends (the current is a sampled
            # continuous signal; the end value alone would lead by half a sample)
            alpha = self._alpha
            self.z = alpha * self.z - (1.0 - alpha) * (0.5 * (u + self.last_force) + lmv)
        self.last_force = u
        self.disturbance = -(self.z + lmv)
        self.load_force = self.disturbance - self.friction(self.velocity)
        return self.load_force * self.torque_per_newton

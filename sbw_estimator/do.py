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
(time constant ``velocity_time_constant``). Friction is compensated with the steering gear's
static friction curve of its data sheet (Coulomb ``F_c``, breakaway ``F_s`` and Stribeck velocity
``v_st``, viscous ``c_v``; Olsson et al., "Friction models and friction compensation", European
Journal of Control 4, 1998),

    F̂_f(v_s) = (F_c + (F_s - F_c) exp(-(v_s / v_st)^2)) tanh(v_s / v_f) + c_v v_s,

and the load force turned into torque by virtual work:
``T_do = (d̂ - F̂_f) l_arm / i_s``.

The friction is read at ``v_s``, the same difference quotient through a slower low pass
(``friction_velocity_time_constant``), not at ``v``. The rack position is quantised (10 um on the
bench's motor-angle sensor): a rack creeping at 0.7 mm/s (a steady-circle ramp, an on-centre
weave) moves one step every 14 ms, so the 2 ms velocity is a train of spikes with zeros between
them, and the compensation, read on it, was off most of the time. On the recorded circle ramp
(``circle_ramp_mu10``, mu = 1.0) the DO then read 2.5 N.m high for 30 s, the friction the
compensation missed (250 to 290 N at the rack); on the 0.2 Hz weave the error was +2.0 N.m on
average, with the sign of the rack's motion, wherever |v| < 1 mm/s. Over 20 ms the steps average
into the creep they are, and the observer itself keeps the fast ``v`` for its inertia term.
Both time constants and ``v_f`` are tuned with ``L`` on the calibration manoeuvres. Where the rack
stands still the friction is anything between its static limits and no velocity tells it:
:attr:`DisturbanceObserver.friction_velocity_estimate` is the slow velocity, which the fusion
reads to know when the DO is unreliable.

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
        self._dt = self._beta = self._alpha = self._gamma = 0.0  # the last dt and its exp() factors
        self.z: float | None = None
        self.last_force = 0.0
        self.velocity = 0.0
        self.friction_velocity_estimate = 0.0  # v_s, m/s
        self.last_position: float | None = None
        self.disturbance = 0.0
        self.load_force = 0.0

    def restart(self) -> None:
        """Forget the last position (after a gap of rejected samples)."""
        self.last_position = None

    def friction(self, velocity: float) -> float:
        """The friction model of the module docstring at ``velocity`` (m/s), N."""
        p = self.p
        s = velocity / p.stribeck_velocity
        level = p.coulomb_friction + (p.static_friction - p.coulomb_friction) * math.exp(-s * s)
        return level * math.tanh(velocity / p.friction_velocity) + p.viscous_friction * velocity

    def update(self, motor_current: float, rack_position: float, dt: float) -> float:
        """Advance one sample of ``dt`` s; return T_do, N.m."""
        p = self.p
        if dt != self._dt:
            self._dt = dt
            self._beta, self._alpha = math.exp(-dt / p.velocity_time_constant), math.exp(-self.L * dt)
            self._gamma = math.exp(-dt / p.friction_velocity_time_constant)
        if self.last_position is not None and dt > 0.0:
            beta, gamma = self._beta, self._gamma
            quotient = (rack_position - self.last_position) / dt
            self.velocity = beta * self.velocity + (1.0 - beta) * quotient
            self.friction_velocity_estimate = gamma * self.friction_velocity_estimate + (1.0 - gamma) * quotient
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
        self.load_force = self.disturbance - self.friction(self.friction_velocity_estimate)
        return self.load_force * self.torque_per_newton

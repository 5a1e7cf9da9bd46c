"""Dynamics reconstruction (DR), paper Sect. 2, in the form of docs/method.md.

From the measured road-wheel angle δ, speed u, yaw rate r and lateral acceleration a_y:

- ``k_eq`` from the table of equivalent (axle) cornering stiffness against |a_y|, linear
  interpolation, constant beyond the ends (:class:`KeqTable`), looked up on a_y low-passed
  over ``keq_lookup_time_constant`` (first order): the table is steep near the limit (k_eq falls
  from ~68 to ~13 kN/rad between 6.3 and 7.8 m/s2), so a lookup on the raw measurement turned
  one sample of a_y noise into a k_eq jump of a factor of five and a torque drop of 11 N.m
  (dlc_uneven at t = 6.44 s). 30 ms leave 0.008 m/s2 of the 0.06 m/s2 white noise (1 kHz),
  under 400 N/rad on the table's steepest segment, for a lag far below the vehicle's;
- lateral velocity from the lateral equation with C_f = C_r = k_eq:
  ``v/u = (δ_e - (a - b) r/u - m a_y / k_eq) / 2``;
- front slip angle ``α_f = δ_e - v/u - a r/u`` and torque ``T_dr = (t / i_s) k_eq α_f``, where
  δ_e is the angle the saturation logic (:class:`SaturationLogic`) passes on (δ in channel 1).
  The logic's δ_e replaces δ in both equations: with δ in the lateral equation and δ_emax in
  the slip angle, α_f fell by half of every radian steered past the limit and went negative in
  a held saturated turn; with δ_e in both, a saturated front axle holds the slip (and torque) it
  had at the onset, which is what Fig. 4 means by the tire being saturated. The front force
  ``k_eq α_f`` is bounded by ``m b / L`` times the table's largest |a_y| (the most the axle
  carried in the circular test), so a spin cannot drive T_dr to hundreds of N.m.

Each sample also gives ``torque_linear``, the same torque with the measured δ in both equations
(the logic's channel 1 always): the product's fusion (:mod:`sbw_estimator.force_fusion`) reads it
and judges for itself when the linear tire holds.

Below ``min_speed`` the reconstruction stands down (``reconstruct`` returns None): the
equations divide by u.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .params import EstimatorParameters, interpolate, parse_keq_table


class KeqTable:
    """k_eq(|a_y|): piecewise linear through the table's points, constant beyond its ends."""

    def __init__(self, text: str) -> None:
        self.ay, self.k = parse_keq_table(text)

    def __call__(self, lateral_accel: float) -> float:
        return interpolate(self.ay, self.k, abs(lateral_accel))


class _RateFilter:
    """d/dt of a sampled signal through two cascaded first-order low passes (``tau`` each).

    A critically damped second-order smoothing before the difference quotient: the first-order
    one it replaces left a lateral jerk noise of 3.0 m/s3 (std) from the data-sheet a_y noise
    (0.06 m/s2 white at 1 kHz, tau = 0.02 s), which decided the logic's test sample by sample;
    two stages of 0.05 s leave 0.085 m/s3, at a group delay of 2 tau.
    """

    def __init__(self, tau: float) -> None:
        self.tau = tau
        self.previous: float | None = None  # the first stage's state (None: no sample yet)
        self.smoothed = 0.0  # the second stage's state
        self.rate = 0.0
        self._dt, self._beta = 0.0, 0.0  # exp(-dt / tau) of the last dt

    def update(self, value: float, dt: float) -> float:
        """Advance one sample; a ``dt`` <= 0 (or NaN) restarts the smoothing at ``value``."""
        if self.previous is None or not dt > 0.0:
            self.previous = self.smoothed = value
            return self.rate
        if dt != self._dt:
            self._dt, self._beta = dt, math.exp(-dt / self.tau)
        beta = self._beta
        self.previous = first = beta * self.previous + (1.0 - beta) * value
        second = beta * self.smoothed + (1.0 - beta) * first
        self.rate = (second - self.smoothed) / dt
        self.smoothed = second
        return self.rate

    def restart(self) -> None:
        """Forget the samples (after a gap): the next one starts the smoothing anew, the rate held."""
        self.previous = None


class SaturationLogic:
    """The saturation logic of the paper's Fig. 4, made to work on noisy signals.

    Channel 1 (linear): δ_e = δ. Channel 2 (saturated): δ_e = δ_emax, the δ at which a_y stopped
    following the steering. Each step, with the smoothed steer rate δ̇ and lateral jerk ȧ_y and
    the jerk the linear model would give, ``G(u) |δ̇|`` (G = a_y/δ of the linear bicycle in a
    steady turn with the table's first k_eq: ``1 / (L / u² + max(K, 0))``, K the understeer
    gradient ``m (b - a) / (L k_eq)``):

    - no evidence, the channel is held: ``|δ̇| <= steer_rate_dead_band`` (the steering does not
      move) or ``G |δ̇| <= lateral_jerk_dead_band`` (what a_y would do is within its noise);
    - a_y follows (the paper's δ̇ ȧ_y > 0): ``sign(δ̇) ȧ_y > max(follow_fraction G |δ̇|,
      lateral_jerk_dead_band)``, a jerk beyond its noise too: channel 1, δ_emax and the dwell
      are reset (without the noise floor, a_y noise on a handwheel coming to rest in a saturated
      turn read as "following" and left channel 2; the paper's test, δ̇ ȧ_y <= 0 at δ̇ = 0,
      stays there);
    - a_y does not follow (the paper's δ̇ ȧ_y <= 0): channel 2 once that has held for
      ``saturation_dwell_time`` without a following sample (a sample without evidence neither
      adds to the dwell nor breaks it), with δ_emax the δ of its first sample. The dwell
      tells the vehicle's response lag (a_y trails the steering by ~0.1-0.2 s after every
      reversal, which the paper's test alone takes for saturation) from a tire at its limit.

    Scaling the test by G(u) makes it independent of speed: an absolute jerk band declared a
    slow ramp at 5 m/s saturated (its a_y moves 0.095 m/s3). With ``enabled = False`` the logic
    is channel 1 always.
    """

    def __init__(self, p: EstimatorParameters) -> None:
        self.enabled = p.saturation_logic
        self.steer_rate = _RateFilter(p.derivative_time_constant)
        self.jerk = _RateFilter(p.derivative_time_constant)
        self.rate_band = p.steer_rate_dead_band
        self.jerk_band = p.lateral_jerk_dead_band
        self.fraction = p.follow_fraction
        self.dwell_time = p.saturation_dwell_time
        k0 = KeqTable(p.keq_table).k[0]
        self.wheelbase = p.cg_to_front_axle + p.cg_to_rear_axle
        self.understeer = max(p.mass * (p.cg_to_rear_axle - p.cg_to_front_axle) / (self.wheelbase * k0), 0.0)
        self.saturated = False
        self.delta_emax = 0.0
        self.dwell = 0.0  # s the "not following" condition has held
        self.candidate = 0.0  # δ at its first sample

    def linear_gain(self, speed: float) -> float:
        """G(u): steady-state a_y per road-wheel angle of the linear bicycle, m/s2/rad."""
        return 1.0 / (self.wheelbase / (speed * speed) + self.understeer)

    def update(self, steer_angle: float, lateral_accel: float, dt: float, speed: float) -> float:
        """Advance one sample (``speed`` > 0, m/s); return δ_e, rad."""
        rate = self.steer_rate.update(steer_angle, dt)
        jerk = self.jerk.update(lateral_accel, dt)
        if not self.enabled:
            return steer_angle
        expected = self.linear_gain(speed) * abs(rate)
        if abs(rate) > self.rate_band and expected > self.jerk_band:
            if math.copysign(1.0, rate) * jerk > max(self.fraction * expected, self.jerk_band):
                self.saturated = False
                self.delta_emax = 0.0
                self.dwell = 0.0
            elif not self.saturated:
                if self.dwell == 0.0:
                    self.candidate = steer_angle
                self.dwell += dt
                # (a sum of n steps against the dwell time: equal to it within rounding counts,
                # so that steps jittered in the last bit, as libcosim's, enter on the same sample)
                if self.dwell >= self.dwell_time - 1e-9 * max(self.dwell_time, dt):
                    self.saturated = True
                    self.delta_emax = self.candidate
        return self.delta_emax if self.saturated else steer_angle

    def restart(self) -> None:
        self.steer_rate.restart()
        self.jerk.restart()

    def reset(self) -> None:
        self.restart()
        self.steer_rate.rate = self.jerk.rate = 0.0
        self.saturated = False
        self.delta_emax = 0.0
        self.dwell = 0.0


@dataclass(frozen=True)
class Reconstruction:
    """One DR sample: stiffness, lateral velocity ratio, effective angle, slip angle, torque."""

    keq: float  # N/rad
    v_over_u: float  # rad
    delta_e: float  # rad
    alpha_f: float  # rad
    torque: float  # N.m
    torque_linear: float  # N.m, the same with the measured delta in place of delta_e (no saturation logic)


class DynamicsReconstruction:
    """DR torque from δ, u, r, a_y (see the module docstring)."""

    def __init__(self, p: EstimatorParameters) -> None:
        self.p = p
        self.table = KeqTable(p.keq_table)
        self.logic = SaturationLogic(p)
        self.torque_gain = p.total_trail / p.steering_ratio  # T = (t / i_s) k alpha
        # The front axle cannot carry more lateral force than at the largest steady a_y the
        # table was measured to (F_yf = m a_y b / L in a steady turn): beyond the limit (a spin,
        # heavy countersteer) k alpha_f of the linear model grows without bound.
        # A one-point table (a constant k_eq, a linear tire) has no measured limit: no bound.
        wheelbase = p.cg_to_front_axle + p.cg_to_rear_axle
        top = self.table.ay[-1]
        self.force_limit = p.mass * p.cg_to_rear_axle / wheelbase * top if top > 0.0 else float("inf")
        self.lookup_tau = p.keq_lookup_time_constant
        self.reset()

    def reset(self) -> None:
        """Forget the filtered a_y of the stiffness lookup (the next sample starts it anew)."""
        self.lookup_accel: float | None = None
        self._dt = self._beta = 0.0

    def lookup_lateral_accel(self, lateral_accel: float, dt: float) -> float:
        """The low-passed a_y the k_eq table is read at (first order, ``keq_lookup_time_constant``)."""
        if self.lookup_accel is None:
            self.lookup_accel = lateral_accel
            return lateral_accel
        if dt != self._dt:
            self._dt, self._beta = dt, math.exp(-dt / self.lookup_tau)
        self.lookup_accel = value = self._beta * self.lookup_accel + (1.0 - self._beta) * lateral_accel
        return value

    def reconstruct(self, steer_angle: float, speed: float, yaw_rate: float, lateral_accel: float,
                    dt: float) -> Reconstruction | None:
        """Advance one sample of ``dt`` s; None below ``min_speed`` (the logic is reset then)."""
        p = self.p
        if speed < p.min_speed:
            self.logic.reset()
            self.reset()
            return None
        delta_e = self.logic.update(steer_angle, lateral_accel, dt, speed)
        k = self.table(self.lookup_lateral_accel(lateral_accel, dt))
        a, b = p.cg_to_front_axle, p.cg_to_rear_axle
        r_over_u = yaw_rate / speed
        v_over_u = 0.5 * (delta_e - (a - b) * r_over_u - p.mass * lateral_accel / k)
        alpha_f = delta_e - v_over_u - a * r_over_u
        force = min(max(k * alpha_f, -self.force_limit), self.force_limit)
        torque = self.torque_gain * force
        if delta_e == steer_angle:  # channel 1: the logic passed delta on
            return Reconstruction(k, v_over_u, delta_e, alpha_f, torque, torque)
        alpha_lin = steer_angle - 0.5 * (steer_angle - (a - b) * r_over_u - p.mass * lateral_accel / k) - a * r_over_u
        linear = self.torque_gain * min(max(k * alpha_lin, -self.force_limit), self.force_limit)
        return Reconstruction(k, v_over_u, delta_e, alpha_f, torque, linear)

"""Dynamics reconstruction (DR), paper Sect. 2, in the form of method.md.

From the measured road-wheel angle δ, speed u, yaw rate r and lateral acceleration a_y:

- ``k_eq`` from the table of equivalent (axle) cornering stiffness against |a_y|, linear
  interpolation, constant beyond the ends (:class:`KeqTable`);
- lateral velocity from the lateral equation with C_f = C_r = k_eq:
  ``v/u = (δ - (a - b) r/u - m a_y / k_eq) / 2``;
- front slip angle ``α_f = δ_e - v/u - a r/u`` and torque ``T_dr = (t / i_s) k_eq α_f``, where
  δ_e is the angle the saturation logic (:class:`SaturationLogic`) passes on; the front force
  ``k_eq α_f`` is bounded by ``m b / L`` times the table's largest |a_y| (the most the axle
  carried in the circular test), so a spin cannot drive T_dr to hundreds of N.m.

Below ``min_speed`` the reconstruction stands down (``reconstruct`` returns None): the
equations divide by u.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

from .params import EstimatorParameters, parse_keq_table


class KeqTable:
    """k_eq(|a_y|): piecewise linear through the table's points, constant beyond its ends."""

    def __init__(self, text: str) -> None:
        self.ay, self.k = parse_keq_table(text)

    def __call__(self, lateral_accel: float) -> float:
        x = abs(lateral_accel)
        ay, k = self.ay, self.k
        if x <= ay[0]:
            return k[0]
        if x >= ay[-1]:
            return k[-1]
        i = bisect_right(ay, x) - 1
        w = (x - ay[i]) / (ay[i + 1] - ay[i])
        return k[i] + w * (k[i + 1] - k[i])


class _RateFilter:
    """d/dt of a sampled signal through a first-order low pass with time constant ``tau``."""

    def __init__(self, tau: float) -> None:
        self.tau = tau
        self.previous: float | None = None
        self.rate = 0.0
        self._dt, self._beta = 0.0, 0.0  # exp(-dt / tau) of the last dt

    def update(self, value: float, dt: float) -> float:
        if self.previous is not None and dt > 0.0:
            if dt != self._dt:
                self._dt, self._beta = dt, math.exp(-dt / self.tau)
            beta = self._beta
            self.rate = beta * self.rate + (1.0 - beta) * (value - self.previous) / dt
        self.previous = value
        return self.rate

    def restart(self) -> None:
        """Forget the last sample (after a gap): the next sample starts the difference anew."""
        self.previous = None


class SaturationLogic:
    """The saturation logic of the paper's Fig. 4, with filtered rates and dead bands.

    Channel 1 (linear): δ_e = δ. Channel 2 (saturated): δ_e = δ_emax, the δ at the step the
    channel was entered. Each step, with the filtered steer rate δ̇ and lateral jerk ȧ_y:

    - |δ̇| <= ``steer_rate_dead_band``: the steering does not move, there is no evidence:
      the channel is held (in channel 2, δ_emax too);
    - else, if ``sign(δ̇) ȧ_y > lateral_jerk_dead_band``, a_y follows the steering (the
      paper's δ̇ ȧ_y > 0): channel 1, δ_emax is reset;
    - else a_y does not follow (flat or opposite, the paper's δ̇ ȧ_y <= 0): channel 2; on
      entering it δ_emax := δ.

    The dead band on the jerk makes a plateau of a_y (the tire at its limit while the driver
    keeps steering) count as saturation, as in the paper, while sensor noise on a still
    handwheel changes nothing. With ``enabled = False`` the logic is channel 1 always.
    """

    def __init__(self, p: EstimatorParameters) -> None:
        self.enabled = p.saturation_logic
        self.steer_rate = _RateFilter(p.derivative_time_constant)
        self.jerk = _RateFilter(p.derivative_time_constant)
        self.rate_band = p.steer_rate_dead_band
        self.jerk_band = p.lateral_jerk_dead_band
        self.saturated = False
        self.delta_emax = 0.0

    def update(self, steer_angle: float, lateral_accel: float, dt: float) -> float:
        """Advance one sample; return δ_e, rad."""
        rate = self.steer_rate.update(steer_angle, dt)
        jerk = self.jerk.update(lateral_accel, dt)
        if not self.enabled:
            return steer_angle
        if abs(rate) > self.rate_band:
            following = math.copysign(1.0, rate) * jerk > self.jerk_band
            if following:
                self.saturated = False
                self.delta_emax = 0.0
            elif not self.saturated:
                self.saturated = True
                self.delta_emax = steer_angle
        return self.delta_emax if self.saturated else steer_angle

    def restart(self) -> None:
        self.steer_rate.restart()
        self.jerk.restart()

    def reset(self) -> None:
        self.restart()
        self.steer_rate.rate = self.jerk.rate = 0.0
        self.saturated = False
        self.delta_emax = 0.0


@dataclass(frozen=True)
class Reconstruction:
    """One DR sample: stiffness, lateral velocity ratio, effective angle, slip angle, torque."""

    keq: float  # N/rad
    v_over_u: float  # rad
    delta_e: float  # rad
    alpha_f: float  # rad
    torque: float  # N.m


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

    def reconstruct(self, steer_angle: float, speed: float, yaw_rate: float, lateral_accel: float,
                    dt: float) -> Reconstruction | None:
        """Advance one sample of ``dt`` s; None below ``min_speed`` (the logic is reset then)."""
        p = self.p
        if speed < p.min_speed:
            self.logic.reset()
            return None
        delta_e = self.logic.update(steer_angle, lateral_accel, dt)
        k = self.table(lateral_accel)
        a, b = p.cg_to_front_axle, p.cg_to_rear_axle
        r_over_u = yaw_rate / speed
        v_over_u = 0.5 * (steer_angle - (a - b) * r_over_u - p.mass * lateral_accel / k)
        alpha_f = delta_e - v_over_u - a * r_over_u
        force = min(max(k * alpha_f, -self.force_limit), self.force_limit)
        return Reconstruction(k, v_over_u, delta_e, alpha_f, self.torque_gain * force)

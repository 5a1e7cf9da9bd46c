"""The oracle's filter: filterpy's unscented Kalman filter on :class:`~.model.ProcessModel`.

:class:`OracleEstimator` is the readable reference of the oracle (the compiled
:class:`~.compiled.CompiledOracle` is held to it): it starts, stands down and restarts the filter,
runs one prediction and update per sample, and carries the torque through the update as an extra
output of the sigma points. The method is described in docs/oracle.md.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.linalg import LinAlgError

from vehicle_models.vehicle import MIN_RELAXATION_LENGTH

from .model import ProcessModel
from .settings import STATE_NAMES, OracleParameters


class OracleEstimator:
    """UKF on the plant's own vehicle, tire, steering and rack models (see docs/oracle.md).

    Parameters
    ----------
    mu
        The road's true friction coefficient (the plant's ``mu``).
    **overrides
        Plant parameters under their FMU names (``mass``, ``steering_ratio``, ``tire_pdy1``,
        ``yaw_rate_noise``, ``current_noise``, ``road_class``, ...; give the values of the plant
        run, less ``mu``) and :class:`OracleSettings` fields. ``speed_init``, seeds and solver
        steps are accepted and ignored.

    Notes
    -----
    One instance follows one stream of samples from the plant's start (``t = 0``): the first
    sample is taken as the plant's initial state (no prediction before it), and on an uneven road
    the distance travelled, hence the road under the wheels, is counted from it. The plant's
    parameter sets are :attr:`parameters`, the model on them :attr:`process`.
    """

    def __init__(self, mu: float, **overrides: object) -> None:
        self.parameters = OracleParameters.from_overrides(mu, overrides)
        self.process = ProcessModel(self.parameters)
        self.mu, self.solver_step = self.parameters.mu, self.parameters.solver_step
        self.settings = self.parameters.settings
        self.model = self.process.model  # the plant's VehicleModel
        s = self.settings
        self.points = MerweScaledSigmaPoints(
            len(STATE_NAMES), alpha=s.sigma_alpha, beta=s.sigma_beta, kappa=s.sigma_kappa
        )
        self.ukf = UnscentedKalmanFilter(len(STATE_NAMES), 4, 1e-3, self.process.hx, self.process.fx, self.points)
        self.ukf.R = self.process.measurement_noise()
        self.reset()

    def _fx(self, x: np.ndarray, dt: float, delta: float) -> np.ndarray:
        """:meth:`ProcessModel.fx` (the UKF's process function)."""
        return self.process.fx(x, dt, delta)

    def _hx(self, x: np.ndarray, delta: float) -> np.ndarray:
        """:meth:`ProcessModel.hx` (the UKF's measurement function)."""
        return self.process.hx(x, delta)

    def rack_channel(self, dt: float, steer_angle: float, motor_current: float) -> float:
        """Rack force from the motor current through the rack equation, N (:meth:`ProcessModel.rack_channel`)."""
        return self.process.rack_channel(dt, steer_angle, motor_current)

    # ------------------------------------------------------------------ state handling
    def reset(self) -> None:
        """Forget everything: the next sample is taken as the plant's initial state."""
        self.active = False  # the UKF is running (speed >= min_speed)
        self.output = 0.0
        self.low_speed_force: float | None = None  # low-passed rack channel, N
        self.restarts = 0  # filter restarts after a numerical failure
        self._started = False  # the first sample has been seen
        self._skipped = 0.0  # time of rejected samples since the last valid one, s
        self.process.reset()

    def _start(self, speed: float, yaw_rate: float, lateral_accel: float, steer_angle: float) -> None:
        """(Re)start the filter from the measurements, straight-ahead slip, P = P0."""
        vs, vehicle = self.parameters.sensors, self.parameters.vehicle
        u = speed / (1.0 + vs.speed_scale_error)
        r = yaw_rate - vs.yaw_rate_bias
        a, b = vehicle.cg_to_front_axle, vehicle.cg_to_rear_axle
        alpha_f = steer_angle - math.atan(a * r / u)
        alpha_r = math.atan(b * r / u)
        phi = vehicle.roll_gradient() * (lateral_accel - vs.lateral_accel_bias)  # steady roll
        self.ukf.x = np.array([u, 0.0, r, alpha_f, alpha_f, alpha_r, alpha_r, 0.0, phi, 0.0, 0.0, 0.0, 0.0])
        self.ukf.P = np.diag(self._initial_std()) ** 2
        self.active = True

    def _initial_std(self) -> list[float]:
        """The initial standard deviations of the state (P0 = diag of their squares)."""
        col = max(self.parameters.current_sensor.current_colored_noise, self.settings.colored_noise_floor)
        return [0.1, 0.3, 0.02, 0.01, 0.01, 0.005, 0.005, 0.3, 0.01, 0.05, 0.5, self.settings.residual_force_init, col]

    # ------------------------------------------------------------------ one sample
    def step(
        self,
        dt: float,
        steer_angle: float,
        vehicle_speed: float,
        yaw_rate: float,
        lateral_accel: float,
        motor_current: float,
        rack_position: float,
    ) -> float:
        """Advance one sample of ``dt`` s (> 0) and return the torque estimate, N.m.

        ``dt`` is the time since the previous sample (ignored for the first one). A sample with
        a non-finite value or ``dt <= 0`` is skipped: the output is held and its time is added to
        the next valid sample's step.
        """
        values = (dt, steer_angle, vehicle_speed, yaw_rate, lateral_accel, motor_current, rack_position)
        process = self.process
        if not all(math.isfinite(v) for v in values) or dt <= 0.0:
            process.history.clear()  # do not difference across the gap
            if math.isfinite(dt) and dt > 0.0:
                self._skipped += dt
            return self.output
        first = not self._started
        self._started = True
        dt_model, self._skipped = dt + self._skipped, 0.0
        z_rack = process.rack_channel(dt, steer_angle, motor_current)
        if self.low_speed_force is None:
            self.low_speed_force = z_rack
        else:
            beta = math.exp(-self.settings.low_speed_bandwidth * dt)
            self.low_speed_force = beta * self.low_speed_force + (1.0 - beta) * z_rack
        low_speed_torque = self.low_speed_force * process.torque_per_newton
        if not (first or process.flat_road):
            process.set_road()  # road part of the plant: t_k-1 -> t_k
            process.advance_road(dt_model, steer_angle, vehicle_speed, self.ukf.x if self.active else None)
        threshold = self.settings.min_speed - (self.settings.speed_hysteresis if self.active else 0.0)
        if vehicle_speed < threshold:
            self.active = False
            self.output = low_speed_torque
            return self.output
        ukf = self.ukf
        fresh = not self.active
        if fresh:
            self._start(vehicle_speed, yaw_rate, lateral_accel, steer_angle)
        ukf.Q = process.process_noise(dt_model)
        z = np.array([vehicle_speed, yaw_rate, lateral_accel, z_rack])
        try:
            process.clear_cache()
            if fresh:  # the state is this sample's: no prediction
                ukf.sigmas_f = ukf.points_fn.sigma_points(ukf.x, ukf.P)
            else:
                ukf.predict(dt=dt_model, delta=steer_angle)
            process.set_road()
            process.torques = []
            ukf.update(z, delta=steer_angle)
            ukf.P = 0.5 * (ukf.P + ukf.P.T)
            torque = self._torque_posterior()
        except (LinAlgError, ValueError, FloatingPointError):
            torque = math.nan
        if not (math.isfinite(torque) and np.all(np.isfinite(ukf.x))):
            self.restarts += 1
            self.active = False  # restart from the next sample's measurements
            torque = low_speed_torque
        self.output = torque
        return torque

    def _torque_posterior(self) -> float:
        """Unscented mean of the sigma points' torques plus P_Tz S^-1 (z - z_hat)."""
        ukf = self.ukf
        t = np.asarray(self.process.torques)
        wm, wc = ukf.Wm, ukf.Wc
        t_mean = float(wm @ t)
        dz = ukf.sigmas_h - wm @ ukf.sigmas_h
        p_tz = (wc * (t - t_mean)) @ dz
        return t_mean + float(p_tz @ ukf.SI @ ukf.y)

    # ------------------------------------------------------------------ the compiled twin
    def compiled_constants(self) -> dict[str, object]:
        """The constants of the compiled filter by name (``sbw_oracle_constants`` of
        ``csrc/sbw_oracle.h``): the values this instance computes with, so that there is one source."""
        pr, pm = self.parameters, self.process
        p, t, k, ln = pr.vehicle, pr.tire, pr.kingpin, pr.linkage
        rp, cs, vs, s = pr.rack, pr.current_sensor, pr.sensors, pr.settings
        lambda_ = self.points.alpha**2 * (self.points.n + self.points.kappa) - self.points.n  # as filterpy
        col = max(cs.current_colored_noise, s.colored_noise_floor)
        return {
            "flat_road": pm.flat_road, "solver_step": self.solver_step,
            "speed_scale_error": vs.speed_scale_error, "yaw_rate_bias": vs.yaw_rate_bias,
            "lateral_accel_bias": vs.lateral_accel_bias,
            "cg_to_front_axle": p.cg_to_front_axle, "cg_to_rear_axle": p.cg_to_rear_axle,
            "track_front": p.track_front, "track_rear": p.track_rear,
            "load_transfer_time_constant": p.load_transfer_time_constant, "roll_gradient": p.roll_gradient(),
            "tire_pty1": t.pty1, "tire_pty2": t.pty2, "tire_fz0": t._k[0], "tire_unloaded_radius": t.unloaded_radius,
            "tire_lfzo": t.lfzo, "min_relaxation_length": MIN_RELAXATION_LENGTH,
            "caster_trail": k.caster_trail, "scrub_radius": k.scrub_radius, "caster_angle": k.caster_angle,
            "kingpin_inclination": k.kingpin_inclination, "steering_arm": ln.steering_arm,
            "steering_ratio": ln.steering_ratio,
            "motor_to_rack_ratio": rp.motor_to_rack_ratio, "motor_pole_pairs": rp.motor_pole_pairs,
            "cogging_torque": rp.cogging_torque, "cogging_periods": rp.cogging_periods,
            "coulomb_friction": rp.coulomb_friction, "static_friction": rp.static_friction,
            "stribeck_velocity": rp.stribeck_velocity, "friction_smoothing_velocity": rp.friction_smoothing_velocity,
            "viscous_friction": rp.viscous_friction,
            "current_offset": cs.current_offset, "commutation_ripple": cs.commutation_ripple,
            "current_colored_time_constant": cs.current_colored_time_constant,
            "torque_per_newton": pm.torque_per_newton, "force_per_amp": pm.force_per_amp,
            "mass_rack": pm.mass_rack,
            "q_density": (s.q_speed, s.q_lateral_velocity, s.q_yaw_rate, *([s.q_slip_angle] * 4), s.q_lagged_accel,
                          s.q_roll_angle, s.q_roll_rate, s.q_accel_cmd, s.q_residual_force),
            "colored_variance": col**2, "p0_std": tuple(self._initial_std()),
            "r_diag": tuple(np.diag(self.ukf.R).tolist()),
            "wm": tuple(self.points.Wm.tolist()), "wc": tuple(self.points.Wc.tolist()),
            "sigma_scale": lambda_ + self.points.n,
            "min_speed": s.min_speed, "speed_hysteresis": s.speed_hysteresis,
            "low_speed_bandwidth": s.low_speed_bandwidth,
        }  # fmt: skip

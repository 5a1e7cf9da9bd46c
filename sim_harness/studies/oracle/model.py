"""The oracle's process and measurement model: the plant's own equations at the oracle's state.

:class:`ProcessModel` evaluates :meth:`vehicle_models.vehicle.VehicleModel.derivatives` (one
source of the equations) on the plant's state vector, steps it over one sample (``fx``), predicts
the four measurements and each sigma point's torque (``hx``), turns the motor current into the
rack channel's force, and advances the road-driven states. Why each step is taken as it is, and
how close it comes to the plant's RK4, is in docs/oracle.md.
"""

from __future__ import annotations

import math

import numpy as np

from vehicle_models.rack import equivalent_mass, friction_force
from vehicle_models.road import RoadProfile
from vehicle_models.tire import relaxation_length
from vehicle_models.vehicle import MIN_RELAXATION_LENGTH, N_STATES, VehicleModel, VehicleOutputs, rk4_step

from .settings import _ACCEL_CMD, _PLANT_INDEX, _ROAD_INDEX, OracleParameters


def _lag_factor(rate: float, dt: float) -> float:
    """(1 - exp(-rate dt)) / rate: the exact step of dy/dt = rate (y_in - y) per unit derivative."""
    x = rate * dt
    if x < 1e-9:
        return dt
    return -math.expm1(-x) / rate


class ProcessModel:
    """The plant's vehicle, tire, steering and rack models as the oracle's UKF uses them.

    ``model`` is the plant's :class:`~vehicle_models.vehicle.VehicleModel` (on the plant's own
    seeded road profile); ``torques`` collects the torque of each sigma point ``hx`` sees, for
    the filter's posterior. The road-driven plant states and the last rack displacements are the
    model's own state (:meth:`reset` forgets them).
    """

    def __init__(self, parameters: OracleParameters) -> None:
        pr = self.parameters = parameters
        self.vehicle, self.tire, self.linkage, self.sensors = pr.vehicle, pr.tire, pr.linkage, pr.sensors
        self.rack, self.current_sensor, self.settings = pr.rack, pr.current_sensor, pr.settings
        road = RoadProfile(pr.road, track_width=pr.vehicle.track_front)
        self.model = VehicleModel(pr.vehicle, pr.linkage, pr.kingpin, pr.tire, road, pr.mu)
        self.flat_road = pr.road.road_class == 0
        self.mass_rack = equivalent_mass(pr.rack, pr.linkage)
        self.force_per_amp = pr.rack.motor_to_rack_ratio * pr.rack.motor_torque_constant  # G K, N/A
        self.torque_per_newton = pr.linkage.steering_arm / pr.linkage.steering_ratio
        self._x21 = [0.0] * N_STATES  # plant state handed to the model; road part set per phase
        self._out = VehicleOutputs()
        self.torques: list[float] = []
        self._cache: dict[tuple, tuple] = {}
        self._dt_q: float | None = None
        self._phi_dt: float | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the road part and the rack displacements: the next sample is the plant's start."""
        self.history: list[float] = []  # last rack displacements X, newest last
        self._road = [0.0] * N_STATES  # the road-driven plant states (_ROAD_INDEX) at the last sample

    # ------------------------------------------------------------------ noise
    def measurement_noise(self) -> np.ndarray:
        """R: the sensors' noise variances (with the settings' floors) and the rack channel's."""
        s, vs, cs = self.settings, self.sensors, self.current_sensor
        return np.diag(
            [
                max(vs.speed_noise, s.speed_noise_floor) ** 2,
                max(vs.yaw_rate_noise, s.yaw_rate_noise_floor) ** 2,
                max(vs.lateral_accel_noise, s.lateral_accel_noise_floor) ** 2,
                self.force_per_amp**2 * (cs.current_noise**2 + cs.current_resolution**2 / 12.0) + s.rack_force_floor**2,
            ]
        )

    def colored_phi(self, dt: float) -> float:
        """AR(1) factor of the Gauss-Markov current noise over ``dt``."""
        if self._phi_dt != dt:
            self._phi_c, self._phi_dt = math.exp(-dt / self.current_sensor.current_colored_time_constant), dt
        return self._phi_c

    def process_noise(self, dt: float) -> np.ndarray:
        """Q over ``dt``: the settings' spectral densities times ``dt``, and the AR(1) noise's share."""
        if self._dt_q != dt:
            s, cs = self.settings, self.current_sensor
            col = max(cs.current_colored_noise, s.colored_noise_floor)
            phi = self.colored_phi(dt)
            self._q = np.diag([
                s.q_speed * dt, s.q_lateral_velocity * dt, s.q_yaw_rate * dt,
                *([s.q_slip_angle * dt] * 4), s.q_lagged_accel * dt, s.q_roll_angle * dt, s.q_roll_rate * dt,
                s.q_accel_cmd * dt, s.q_residual_force * dt, col**2 * (1.0 - phi * phi),
            ])  # fmt: skip
            self._dt_q = dt
        return self._q

    # ------------------------------------------------------------------ model functions
    def clear_cache(self) -> None:
        """Forget the cached model evaluations (at each new sample)."""
        self._cache.clear()

    def evaluate(self, x: np.ndarray, delta: float) -> tuple:
        """The plant's model at the oracle state ``x``: (derivatives, loads, a_y, rack force, T).

        Sigma points that differ from another only in ``f_res`` and ``c`` (which the model does
        not see) reuse its evaluation; the cache is emptied whenever the road part changes.
        """
        xs = x.tolist()
        key = (*xs[: _ACCEL_CMD + 1], delta)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        x21 = self._x21
        for i, j in enumerate(_PLANT_INDEX):
            x21[j] = xs[i]
        out = self._out
        d = self.model.derivatives(x21, delta, xs[_ACCEL_CMD], out)
        value = (d, out.fz, out.accel_y_imu, out.rack_force, out.feedback_torque)
        self._cache[key] = value
        return value

    def fx(self, x: np.ndarray, dt: float, delta: float) -> np.ndarray:
        """One sample of the plant's dynamics with ``delta`` held (exponential Euler for the lags)."""
        d, fz, _, _, _ = self.evaluate(x, delta)
        u, r = float(x[0]), float(x[2])
        p = self.vehicle
        hf, hr = 0.5 * p.track_front, 0.5 * p.track_rear
        new = x.copy()
        new[0] += dt * d[0]
        new[1] += dt * d[1]
        new[2] += dt * d[2]
        for k, (vx, load) in enumerate(
            ((u - r * hf, fz[0]), (u + r * hf, fz[1]), (u - r * hr, fz[2]), (u + r * hr, fz[3]))
        ):
            rate = abs(vx) / max(relaxation_length(self.tire, load), MIN_RELAXATION_LENGTH)
            new[3 + k] += d[7 + k] * _lag_factor(rate, dt)
        factor = _lag_factor(1.0 / p.load_transfer_time_constant, dt)
        new[7] += d[11] * factor
        new[8] += dt * (d[12] + 0.5 * dt * d[13])
        new[9] += dt * d[13]
        new[_ACCEL_CMD + 2] *= self.colored_phi(dt)
        return new

    def hx(self, x: np.ndarray, delta: float) -> np.ndarray:
        """Predicted measurements [speed, yaw rate, a_y, rack force]; records the sigma point's torque."""
        _, _, accel_y, rack_force, torque = self.evaluate(x, delta)
        vs = self.sensors
        f_res = float(x[_ACCEL_CMD + 1])
        self.torques.append(torque + f_res * self.torque_per_newton)
        return np.array(
            [
                x[0] * (1.0 + vs.speed_scale_error),
                x[2] + vs.yaw_rate_bias,
                accel_y + vs.lateral_accel_bias,
                rack_force + f_res + self.force_per_amp * x[_ACCEL_CMD + 2],
            ]
        )

    def rack_channel(self, dt: float, steer_angle: float, motor_current: float) -> float:
        """Rack force from the motor current through the rack equation, N (see docs/oracle.md)."""
        rp, cs = self.rack, self.current_sensor
        G = rp.motor_to_rack_ratio
        X = self.linkage.steering_arm * steer_angle
        h = self.history
        h.append(X)
        if len(h) > 4:
            del h[0]
        n = len(h)
        if n >= 3:
            vel = (3.0 * h[-1] - 4.0 * h[-2] + h[-3]) / (2.0 * dt)
        elif n == 2:
            vel = (h[-1] - h[-2]) / dt
        else:
            vel = 0.0
        if n >= 4:
            acc = (2.0 * h[-1] - 5.0 * h[-2] + 4.0 * h[-3] - h[-4]) / (dt * dt)
        elif n == 3:
            acc = (h[-1] - 2.0 * h[-2] + h[-3]) / (dt * dt)
        else:
            acc = 0.0
        current = motor_current - cs.current_offset
        ripple = cs.commutation_ripple * abs(current) * math.cos(6.0 * rp.motor_pole_pairs * G * X)
        cogging = G * rp.cogging_torque * math.sin(rp.cogging_periods * G * X)
        return self.force_per_amp * (current - ripple) + cogging - friction_force(rp, vel) - self.mass_rack * acc

    # ------------------------------------------------------------------ the road part
    def advance_road(self, dt: float, steer_angle: float, speed: float, mean: np.ndarray | None) -> None:
        """Advance distance and quarter cars over ``dt`` with the plant's RK4 at the filter's state
        ``mean`` (``None`` while the filter stands down: the measured speed, no acceleration)."""
        x = [0.0] * N_STATES
        if mean is not None:
            for i, j in enumerate(_PLANT_INDEX):
                x[j] = float(mean[i])
            accel_cmd = float(mean[_ACCEL_CMD])
        else:
            x[0], accel_cmd = speed / (1.0 + self.sensors.speed_scale_error), 0.0
        for j in _ROAD_INDEX:
            x[j] = self._road[j]
        n = max(1, math.ceil(dt / self.parameters.solver_step - 1e-9))  # as VehiclePlantModel.advance
        for _ in range(n):
            x = rk4_step(self.model.derivatives, x, dt / n, steer_angle, accel_cmd)
        for j in _ROAD_INDEX:
            self._road[j] = x[j]

    def set_road(self) -> None:
        """Hand the road part of the last sample to the model (and forget cached evaluations)."""
        self._cache.clear()
        for j in _ROAD_INDEX:
            self._x21[j] = self._road[j]

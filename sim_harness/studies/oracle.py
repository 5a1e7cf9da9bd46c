"""The oracle of the report's limit column: an unscented Kalman filter on the plant's own model.

No estimator in the car can know the plant's tire, its friction coefficient, its road or its
sensor models; this one does. It is fed the same noisy signals as ``sbw_estimator`` (steer angle,
speed, yaw rate, lateral acceleration, motor current, rack position) and estimates the steering
feedback torque ``T_std`` with filterpy's ``UnscentedKalmanFilter`` (``MerweScaledSigmaPoints``)
on the plant's equations with the true ``mu`` and the plant's parameter sets (the defaults of
``vehicle_models``, or the overrides given under the plant FMUs' parameter names, including the
sensors' biases and scale error, which it therefore removes). It shows how close each method
comes to what the sensors allow. It belongs to the bench: the estimator FMU never imports it.

State (13)
----------
``u, v, r`` (speed, lateral velocity, yaw rate), the four relaxed slip angles
``alpha_fl, alpha_fr, alpha_rl, alpha_rr``, the lagged longitudinal acceleration ``ax_lag`` of the
load transfer, the body's roll angle and rate ``phi, phi_dot``, the driver's acceleration demand
``accel_cmd`` (random walk: the oracle does not see the driver; through the plant's model it
gives drive and brake forces), a residual rack force
``f_res`` (random walk, off by default: see below) and the Gauss-Markov part ``c`` of the
current-sensor noise (the sensor model's own AR(1): that noise is coloured, so it is a state,
not measurement noise).

Process model
-------------
:meth:`vehicle_models.vehicle.VehicleModel.derivatives` itself (one source of the equations) on
the plant's 21-state vector. The road-driven states (distance and the two front quarter cars) are
not filtered: they depend on the road alone, so they are advanced once per sample with the
plant's RK4 at the state mean, from zero at the first sample as in the plant, on the plant's own
seeded profile (``road_class``, ``road_seed``, ...; flat by default, then they stay zero). Each
sample of ``dt`` is one step with that sample's steer angle held (as in the co-simulation,
where the vehicle steps after the rack): exponential Euler for the relaxed slip angles and the
lagged acceleration (exact for frozen inputs; at ``|v_x| / sigma ~ 50 1/s`` explicit Euler
would shorten the relaxation time by 2.5 %), explicit Euler for ``u, v, r`` and the roll
rate, a second-order Taylor step for the roll angle: one model evaluation per sigma point.
Against the plant's RK4 the one-step error is below 1e-5 (m/s, rad/s, rad) in ``u, v, r`` and
the slip angles (measured on the DLC recordings), 2e-9 rad in the roll angle and 6e-6 rad/s in
the roll rate (on a 1 Hz sine steer at 22 m/s; ``tests/studies/test_oracle.py`` checks it), so the process
noise is small: the ``q_*`` of :class:`OracleSettings` are 1 to 250 times those one-step
variances per second (u 1e-8, v 1e-7, r 1e-8, slip angles 1e-8, roll angle 1e-12, roll rate
1e-6 against measured 1e-10, 9e-9, 2e-9, 1.3e-8, 4e-15, 3.6e-8), except
``accel_cmd``'s, which stands for the driver.

Measurements (4)
----------------
- speed ``u (1 + speed_scale_error)``, yaw rate ``r + yaw_rate_bias``, lateral acceleration
  ``a_y + lateral_accel_bias`` with ``a_y`` the plant's IMU model (``accel_y_imu``: the
  accelerometer on the rolling sprung mass at the IMU position, gravity through roll and bank,
  the lever-arm terms; the oracle knows ``imu_position_*`` and ``road_bank_angle``); noise
  variances from the plant's sensor parameters (with small floors, so that noise-free sensors
  keep the filter well-posed);
- rack force from the motor current through the rack's own equation,
  ``z = G K (I - offset - ripple) + G T_cog sin(n G X) - F_f(X') - M X''``, predicted as
  ``F_rack(x) + f_res + G K c``. ``X = l_arm delta`` from the steer angle, which on this bench is
  the actuator's unquantised angle (``rack_position`` is the same displacement quantised to
  10 um: the oracle takes the finer of the two and does not use ``rack_position``); ``X'`` and
  ``X''`` are second-order backward differences. Variance: the white current noise and the ADC
  step times ``(G K)^2``, plus ``rack_force_floor^2`` for what the differences miss (noise-free
  runs: 5-6 N RMS, but correlated over 0.13-0.28 s, i.e. 100-140 N as white noise at 1 kHz).

On flat roads the rack channel adds nothing measurable (switching it off changes the RMSE by
< 0.001 N.m): with the true tire and friction the yaw-rate and lateral-acceleration sensors fix
the slip angles to ~1e-4 rad. For the same reason ``f_res`` is off (``q_residual_force = 0``,
1 N initial std): the plant has no rack force outside the model, and a random-walk ``f_res``
only lets the current noise in (with ``q = 1 N2/s`` the RMSE on the 80 km/h DLC rose from
0.013 to 0.05 N.m). Raise it to run the oracle on a plant it does not model completely.

Output
------
``T = (F_rack(x) + f_res) l_arm / i_s`` with ``F_rack`` from the plant's steering geometry
(resisting kingpin moment -> rack force -> feedback torque). It is carried through the update as
an extra output of the sigma points (its unscented mean plus ``P_Tz S^-1 (z - z_hat)``), so no
further model evaluation is needed.

Below ``min_speed`` (2 m/s, as the product) the filter stands down and the output is the rack
channel ``z l_arm / i_s`` low-passed at ``low_speed_bandwidth`` (as good as the product's DO,
no better); once running, the filter stands down only below ``min_speed - speed_hysteresis``
(speed noise near the threshold would restart it again and again), and it starts again from the
measurements. A sample with a non-finite input or ``dt <= 0`` is skipped (output held); a failed
Cholesky factorisation or a non-finite state restarts the filter. No output is ever NaN and no
random draw is made.

Cost: 46 model evaluations per sample (27 sigma points in the prediction and again in the
update; the four that differ from the mean only in ``f_res`` and ``c`` share its evaluation). In
this class most of the time is the Python around the compiled model (``_fx``, ``_hx``, the
steering geometry of ``VehicleModel._fill_outputs``), the rest filterpy's numpy calls on small
arrays. :class:`CompiledOracle` is the same filter with the whole step in C
(``csrc/sbw_oracle.c``, which calls the vehicle's compiled kernel), an order of magnitude cheaper
(``benchmarks/bench_oracle.py``); :func:`run_oracle` uses it when it is built. This class stays the
readable reference it is tested against (to 1e-9: the two round the linear algebra differently).

Known limits: the rack channel refers to the rack force one sample earlier (the co-simulation's
order), which is ignored; the distance travelled (hence the road under the wheels) is integrated
from the estimated speed, so the recording must start at the plant's start; the filter runs at the
recording's sample time (1 ms), not at the plant's 0.1 ms rack step.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from types import ModuleType

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.linalg import LinAlgError

from vehicle_models.kernels import compiled
from vehicle_models.params import from_mapping, quantity, validate
from vehicle_models.plant import PlantSettings
from vehicle_models.rack import (
    CurrentSensorParameters,
    RackParameters,
    equivalent_mass,
    friction_force,
)
from vehicle_models.road import RoadParameters, RoadProfile
from vehicle_models.sensors import VehicleSensorParameters
from vehicle_models.steering import KingpinGeometry, SteeringLinkage
from vehicle_models.tire import MagicFormulaTire, relaxation_length
from vehicle_models.vehicle import (
    MIN_RELAXATION_LENGTH,
    N_STATES,
    VehicleModel,
    VehicleOutputs,
    VehicleParameters,
    rk4_step,
)

STATE_NAMES = (
    "u", "v", "r", "alpha_fl", "alpha_fr", "alpha_rl", "alpha_rr",
    "ax_lag", "roll_angle", "roll_rate", "accel_cmd", "f_res", "current_noise_colored",
)  # fmt: skip
"""The oracle's state, in order (units: m/s, m/s, rad/s, rad x 4, m/s2, rad, rad/s, m/s2, N, A)."""

_PLANT_INDEX = (0, 1, 2, 7, 8, 9, 10, 11, 12, 13)
"""Where the first ten oracle states sit in the plant's state vector (vehicle.STATE_NAMES)."""

_ACCEL_CMD = len(_PLANT_INDEX)
"""Index of ``accel_cmd`` in the oracle's state (then ``f_res`` and the coloured current noise)."""

_ROAD_INDEX = (6, 14, 15, 16, 17, 18, 19, 20, 21)
"""The plant states the road drives: distance and the two front quarter cars (propagated at the mean)."""

IGNORED_PARAMETERS = frozenset({"speed_init", "sensor_seed", "noise_seed", "rack_solver_step"})
"""Plant FMU parameters accepted and ignored: the initial speed (the oracle starts from the first
sample's measurements), seeds and the rack's integration step. (``solver_step``, the vehicle's RK4
step, is used for the road part.)"""


@dataclass(frozen=True)
class OracleSettings:
    """Tuning of the oracle filter (process noise as spectral densities: Q = q dt)."""

    q_speed: float = quantity(1e-8, "m2/s3", "process noise of u", low=0.0, high=1e6)
    q_lateral_velocity: float = quantity(1e-7, "m2/s3", "process noise of v", low=0.0, high=1e6)
    q_yaw_rate: float = quantity(1e-8, "rad2/s3", "process noise of r", low=0.0, high=1e6)
    q_slip_angle: float = quantity(1e-8, "rad2/s", "process noise of each relaxed slip angle", low=0.0, high=1.0)
    q_lagged_accel: float = quantity(1e-5, "m2/s5", "process noise of ax_lag", low=0.0, high=1e6)
    q_roll_angle: float = quantity(1e-12, "rad2/s", "process noise of the roll angle", low=0.0, high=1.0)
    q_roll_rate: float = quantity(1e-6, "rad2/s3", "process noise of the roll rate", low=0.0, high=1e4)
    q_accel_cmd: float = quantity(0.1, "m2/s5", "random walk of the driver's acceleration demand", low=0.0, high=1e6)
    q_residual_force: float = quantity(0.0, "N2/s", "random walk of the residual rack force f_res", low=0.0, high=1e9)
    residual_force_init: float = quantity(1.0, "N", "initial std of f_res", low=0.0, high=1e5, low_open=True)
    rack_force_floor: float = quantity(
        100.0, "N", "white-noise equivalent of the rack channel's kinematic error", low=0.0, high=1e4, low_open=True
    )
    speed_noise_floor: float = quantity(
        1e-3, "m/s", "least std of the speed measurement", low=0.0, high=1.0, low_open=True
    )
    yaw_rate_noise_floor: float = quantity(
        1e-4, "rad/s", "least std of the yaw-rate measurement", low=0.0, high=1.0, low_open=True
    )
    lateral_accel_noise_floor: float = quantity(
        1e-3, "m/s2", "least std of the a_y measurement", low=0.0, high=10.0, low_open=True
    )
    colored_noise_floor: float = quantity(
        1e-3, "A", "least std of the Gauss-Markov current state", low=0.0, high=10.0, low_open=True
    )
    sigma_alpha: float = quantity(0.5, "1", "alpha of MerweScaledSigmaPoints", low=0.0, high=1.0, low_open=True)
    sigma_beta: float = quantity(2.0, "1", "beta of MerweScaledSigmaPoints", low=0.0, high=10.0)
    sigma_kappa: float = quantity(0.0, "1", "kappa of MerweScaledSigmaPoints", low=-20.0, high=20.0)
    min_speed: float = quantity(2.0, "m/s", "the filter starts at this measured speed", low=1.0, high=50.0)
    speed_hysteresis: float = quantity(
        0.5, "m/s", "a running filter stands down below min_speed minus this", low=0.0, high=1.0
    )
    low_speed_bandwidth: float = quantity(
        40.0, "rad/s", "low pass of the rack channel used below min_speed", low=0.0, high=1e4, low_open=True
    )

    def __post_init__(self) -> None:
        validate(self)


def _split_overrides(overrides: Mapping[str, object]) -> dict[type, dict[str, object]]:
    """Sort plant FMU parameter names (and OracleSettings fields) into their parameter sets."""
    sets = (
        VehicleParameters,
        SteeringLinkage,
        KingpinGeometry,
        VehicleSensorParameters,
        RoadParameters,
        RackParameters,
        CurrentSensorParameters,
        OracleSettings,
    )
    owner = {f.name: cls for cls in sets for f in fields(cls)}
    tire_names = {f.name for f in fields(MagicFormulaTire)}
    out: dict[type, dict[str, object]] = {cls: {} for cls in (*sets, MagicFormulaTire)}
    for key, value in overrides.items():
        if key in IGNORED_PARAMETERS:
            continue
        if key.startswith("tire_") and key[5:] in tire_names:
            out[MagicFormulaTire][key[5:]] = value
        elif key in owner:
            out[owner[key]][key] = value
        else:
            raise TypeError(f"OracleEstimator: unknown parameter {key!r} (plant FMU or OracleSettings names)")
    return out


class OracleEstimator:
    """UKF on the plant's own vehicle, tire, steering and rack models (see the module docstring).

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
    the distance travelled, hence the road under the wheels, is counted from it.
    """

    def __init__(self, mu: float, **overrides: object) -> None:
        if isinstance(mu, bool) or not isinstance(mu, (int, float)) or not 0.0 < mu <= 1.5:
            raise ValueError(f"mu = {mu!r}: expected a number in (0, 1.5]")
        overrides = dict(overrides)
        self.solver_step = PlantSettings(
            solver_step=overrides.pop("solver_step", PlantSettings().solver_step)
        ).solver_step
        groups = _split_overrides(overrides)
        self.mu = float(mu)
        self.vehicle = from_mapping(VehicleParameters, groups[VehicleParameters])
        self.linkage = from_mapping(SteeringLinkage, groups[SteeringLinkage])
        self.kingpin = from_mapping(KingpinGeometry, groups[KingpinGeometry])
        self.tire = from_mapping(MagicFormulaTire, groups[MagicFormulaTire], prefix="tire_")
        self.sensors = from_mapping(VehicleSensorParameters, groups[VehicleSensorParameters])
        self.road_params = from_mapping(RoadParameters, {**groups[RoadParameters], "mu": self.mu})
        self.rack = from_mapping(RackParameters, groups[RackParameters])
        self.current_sensor = from_mapping(CurrentSensorParameters, groups[CurrentSensorParameters])
        self.settings = from_mapping(OracleSettings, groups[OracleSettings])
        road = RoadProfile(self.road_params, track_width=self.vehicle.track_front)
        self.model = VehicleModel(self.vehicle, self.linkage, self.kingpin, self.tire, road, self.mu)
        self.flat_road = self.road_params.road_class == 0
        self.mass_rack = equivalent_mass(self.rack, self.linkage)
        self.force_per_amp = self.rack.motor_to_rack_ratio * self.rack.motor_torque_constant  # G K, N/A
        self.torque_per_newton = self.linkage.steering_arm / self.linkage.steering_ratio
        s, vs, cs = self.settings, self.sensors, self.current_sensor
        self.points = MerweScaledSigmaPoints(
            len(STATE_NAMES), alpha=s.sigma_alpha, beta=s.sigma_beta, kappa=s.sigma_kappa
        )
        self.ukf = UnscentedKalmanFilter(len(STATE_NAMES), 4, 1e-3, self._hx, self._fx, self.points)
        self.ukf.R = np.diag(
            [
                max(vs.speed_noise, s.speed_noise_floor) ** 2,
                max(vs.yaw_rate_noise, s.yaw_rate_noise_floor) ** 2,
                max(vs.lateral_accel_noise, s.lateral_accel_noise_floor) ** 2,
                self.force_per_amp**2 * (cs.current_noise**2 + cs.current_resolution**2 / 12.0) + s.rack_force_floor**2,
            ]
        )
        self._x21 = [0.0] * N_STATES  # plant state handed to the model; road part set per phase
        self._out = VehicleOutputs()
        self._torques: list[float] = []
        self._cache: dict[tuple, tuple] = {}
        self._dt_q: float | None = None
        self._phi_dt: float | None = None
        self.reset()

    # ------------------------------------------------------------------ state handling
    def reset(self) -> None:
        """Forget everything: the next sample is taken as the plant's initial state."""
        self.active = False  # the UKF is running (speed >= min_speed)
        self.output = 0.0
        self.low_speed_force: float | None = None  # low-passed rack channel, N
        self.restarts = 0  # filter restarts after a numerical failure
        self._history: list[float] = []  # last rack displacements X, newest last
        self._started = False  # the first sample has been seen
        self._skipped = 0.0  # time of rejected samples since the last valid one, s
        self._road = [0.0] * N_STATES  # the road-driven plant states (_ROAD_INDEX) at the last sample

    def _start(self, speed: float, yaw_rate: float, lateral_accel: float, steer_angle: float) -> None:
        """(Re)start the filter from the measurements, straight-ahead slip, P = P0."""
        vs = self.sensors
        u = speed / (1.0 + vs.speed_scale_error)
        r = yaw_rate - vs.yaw_rate_bias
        a, b = self.vehicle.cg_to_front_axle, self.vehicle.cg_to_rear_axle
        alpha_f = steer_angle - math.atan(a * r / u)
        alpha_r = math.atan(b * r / u)
        phi = self.vehicle.roll_gradient() * (lateral_accel - vs.lateral_accel_bias)  # steady roll
        self.ukf.x = np.array([u, 0.0, r, alpha_f, alpha_f, alpha_r, alpha_r, 0.0, phi, 0.0, 0.0, 0.0, 0.0])
        self.ukf.P = np.diag(self._initial_std()) ** 2
        self.active = True

    def _initial_std(self) -> list[float]:
        """The initial standard deviations of the state (P0 = diag of their squares)."""
        col = max(self.current_sensor.current_colored_noise, self.settings.colored_noise_floor)
        return [0.1, 0.3, 0.02, 0.01, 0.01, 0.005, 0.005, 0.3, 0.01, 0.05, 0.5, self.settings.residual_force_init, col]

    def _colored_phi(self, dt: float) -> float:
        """AR(1) factor of the Gauss-Markov current noise over ``dt``."""
        if self._phi_dt != dt:
            self._phi_c, self._phi_dt = math.exp(-dt / self.current_sensor.current_colored_time_constant), dt
        return self._phi_c

    def _process_noise(self, dt: float) -> np.ndarray:
        if self._dt_q != dt:
            s, cs = self.settings, self.current_sensor
            col = max(cs.current_colored_noise, s.colored_noise_floor)
            phi = self._colored_phi(dt)
            self._q = np.diag([
                s.q_speed * dt, s.q_lateral_velocity * dt, s.q_yaw_rate * dt,
                *([s.q_slip_angle * dt] * 4), s.q_lagged_accel * dt, s.q_roll_angle * dt, s.q_roll_rate * dt,
                s.q_accel_cmd * dt, s.q_residual_force * dt, col**2 * (1.0 - phi * phi),
            ])  # fmt: skip
            self._dt_q = dt
        return self._q

    def _advance_road(self, dt: float, steer_angle: float, speed: float) -> None:
        """Advance distance and quarter cars over ``dt`` with the plant's RK4 (at the state mean)."""
        x = [0.0] * N_STATES
        if self.active:
            for i, j in enumerate(_PLANT_INDEX):
                x[j] = float(self.ukf.x[i])
            accel_cmd = float(self.ukf.x[_ACCEL_CMD])
        else:
            x[0], accel_cmd = speed / (1.0 + self.sensors.speed_scale_error), 0.0
        for j in _ROAD_INDEX:
            x[j] = self._road[j]
        n = max(1, math.ceil(dt / self.solver_step - 1e-9))  # as VehiclePlantModel.advance
        for _ in range(n):
            x = rk4_step(self.model.derivatives, x, dt / n, steer_angle, accel_cmd)
        for j in _ROAD_INDEX:
            self._road[j] = x[j]

    def _set_road(self) -> None:
        """Hand the road part of the last sample to the model (and forget cached evaluations)."""
        self._cache.clear()
        for j in _ROAD_INDEX:
            self._x21[j] = self._road[j]

    def compiled_constants(self) -> dict[str, object]:
        """The constants of the compiled filter by name (``sbw_oracle_constants`` of
        ``csrc/sbw_oracle.h``): the values this instance computes with, so that there is one source."""
        p, t, k, ln = self.vehicle, self.tire, self.kingpin, self.linkage
        rp, cs, vs, s = self.rack, self.current_sensor, self.sensors, self.settings
        lambda_ = self.points.alpha**2 * (self.points.n + self.points.kappa) - self.points.n  # as filterpy
        col = max(cs.current_colored_noise, s.colored_noise_floor)
        return {
            "flat_road": self.flat_road, "solver_step": self.solver_step,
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
            "torque_per_newton": self.torque_per_newton, "force_per_amp": self.force_per_amp,
            "mass_rack": self.mass_rack,
            "q_density": (s.q_speed, s.q_lateral_velocity, s.q_yaw_rate, *([s.q_slip_angle] * 4), s.q_lagged_accel,
                          s.q_roll_angle, s.q_roll_rate, s.q_accel_cmd, s.q_residual_force),
            "colored_variance": col**2, "p0_std": tuple(self._initial_std()),
            "r_diag": tuple(np.diag(self.ukf.R).tolist()),
            "wm": tuple(self.points.Wm.tolist()), "wc": tuple(self.points.Wc.tolist()),
            "sigma_scale": lambda_ + self.points.n,
            "min_speed": s.min_speed, "speed_hysteresis": s.speed_hysteresis,
            "low_speed_bandwidth": s.low_speed_bandwidth,
        }  # fmt: skip

    # ------------------------------------------------------------------ model functions
    def _evaluate(self, x: np.ndarray, delta: float) -> tuple:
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

    def _fx(self, x: np.ndarray, dt: float, delta: float) -> np.ndarray:
        """One sample of the plant's dynamics with ``delta`` held (exponential Euler for the lags)."""
        d, fz, _, _, _ = self._evaluate(x, delta)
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
        new[_ACCEL_CMD + 2] *= self._colored_phi(dt)
        return new

    def _hx(self, x: np.ndarray, delta: float) -> np.ndarray:
        """Predicted measurements [speed, yaw rate, a_y, rack force]; records the sigma point's torque."""
        _, _, accel_y, rack_force, torque = self._evaluate(x, delta)
        vs = self.sensors
        f_res = float(x[_ACCEL_CMD + 1])
        self._torques.append(torque + f_res * self.torque_per_newton)
        return np.array(
            [
                x[0] * (1.0 + vs.speed_scale_error),
                x[2] + vs.yaw_rate_bias,
                accel_y + vs.lateral_accel_bias,
                rack_force + f_res + self.force_per_amp * x[_ACCEL_CMD + 2],
            ]
        )

    def rack_channel(self, dt: float, steer_angle: float, motor_current: float) -> float:
        """Rack force from the motor current through the rack equation, N (see the module docstring)."""
        rp, cs = self.rack, self.current_sensor
        G = rp.motor_to_rack_ratio
        X = self.linkage.steering_arm * steer_angle
        h = self._history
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
        if not all(math.isfinite(v) for v in values) or dt <= 0.0:
            self._history.clear()  # do not difference across the gap
            if math.isfinite(dt) and dt > 0.0:
                self._skipped += dt
            return self.output
        first = not self._started
        self._started = True
        dt_model, self._skipped = dt + self._skipped, 0.0
        z_rack = self.rack_channel(dt, steer_angle, motor_current)
        if self.low_speed_force is None:
            self.low_speed_force = z_rack
        else:
            beta = math.exp(-self.settings.low_speed_bandwidth * dt)
            self.low_speed_force = beta * self.low_speed_force + (1.0 - beta) * z_rack
        low_speed_torque = self.low_speed_force * self.torque_per_newton
        if not (first or self.flat_road):
            self._set_road()
            self._advance_road(dt_model, steer_angle, vehicle_speed)  # road part of the plant: t_k-1 -> t_k
        threshold = self.settings.min_speed - (self.settings.speed_hysteresis if self.active else 0.0)
        if vehicle_speed < threshold:
            self.active = False
            self.output = low_speed_torque
            return self.output
        ukf = self.ukf
        fresh = not self.active
        if fresh:
            self._start(vehicle_speed, yaw_rate, lateral_accel, steer_angle)
        ukf.Q = self._process_noise(dt_model)
        z = np.array([vehicle_speed, yaw_rate, lateral_accel, z_rack])
        try:
            self._cache.clear()
            if fresh:  # the state is this sample's: no prediction
                ukf.sigmas_f = ukf.points_fn.sigma_points(ukf.x, ukf.P)
            else:
                ukf.predict(dt=dt_model, delta=steer_angle)
            self._set_road()
            self._torques = []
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
        t = np.asarray(self._torques)
        wm, wc = ukf.Wm, ukf.Wc
        t_mean = float(wm @ t)
        dz = ukf.sigmas_h - wm @ ukf.sigmas_h
        p_tz = (wc * (t - t_mean)) @ dz
        return t_mean + float(p_tz @ ukf.SI @ ukf.y)


def _lag_factor(rate: float, dt: float) -> float:
    """(1 - exp(-rate dt)) / rate: the exact step of dy/dt = rate (y_in - y) per unit derivative."""
    x = rate * dt
    if x < 1e-9:
        return dt
    return -math.expm1(-x) / rate


SIGNALS = (
    "rack.steer_angle",
    "vehicle.vehicle_speed",
    "vehicle.yaw_rate",
    "vehicle.lateral_accel",
    "rack.motor_current",
    "rack.rack_position",
)
"""The recorded columns :func:`run_oracle` reads (also accepted without the component prefix)."""


def _compiled_module() -> ModuleType | None:
    """``sim_harness.studies._oracle`` when it is built, else ``None``."""
    try:
        from . import _oracle
    except ImportError:
        return None
    return _oracle


class CompiledOracle:
    """:class:`OracleEstimator` with its filter step in C (``_oracle.c`` on ``csrc/sbw_oracle.c``).

    The same filter on the same model (the vehicle's right-hand side is the compiled kernel's,
    called from C); only the linear algebra rounds differently from numpy's, so the estimates
    agree with the Python's to about 1e-12 relative (``tests/studies/test_oracle.py`` holds
    them to 1e-9). An order of magnitude cheaper per sample (``benchmarks/bench_oracle.py``).
    Parameters as for :class:`OracleEstimator`; raises ``RuntimeError`` when the extension or the
    vehicle's compiled kernel is not there (``SBW_KERNELS=python`` asks for the Python kernel):
    :func:`run_oracle` then uses the Python.
    """

    def __init__(self, mu: float, **overrides: object) -> None:
        module = _compiled_module()
        reference = OracleEstimator(mu, **overrides)  # reads and checks the parameters
        kernel = reference.model.kernel
        if module is None or kernel is None:
            what = "sim_harness.studies._oracle is not built" if module is None else "no compiled vehicle kernel"
            raise RuntimeError(f"CompiledOracle: {what} (use OracleEstimator)")
        self.constants = reference.compiled_constants()
        self._c = module.Oracle(self.constants, kernel)
        self.model = reference.model

    def step(self, dt: float, steer_angle: float, vehicle_speed: float, yaw_rate: float, lateral_accel: float,
             motor_current: float, rack_position: float) -> float:
        """:meth:`OracleEstimator.step`."""
        return self._c.step(dt, steer_angle, vehicle_speed, yaw_rate, lateral_accel, motor_current, rack_position)

    def run(self, dts, *signals) -> np.ndarray:
        """:meth:`step` over sequences of samples (``dts`` and the six signals of :data:`SIGNALS`)."""
        return np.asarray(self._c.run(list(dts), *(list(s) for s in signals)), dtype=float)

    def rack_channel(self, dt: float, steer_angle: float, motor_current: float) -> float:
        """:meth:`OracleEstimator.rack_channel`."""
        return self._c.rack_channel(dt, steer_angle, motor_current)

    def reset(self) -> None:
        """:meth:`OracleEstimator.reset`."""
        self._c.reset()

    def state(self) -> dict[str, object]:
        """The filter's state: ``x``, ``P`` (13 x 13), ``road`` (the plant's 22 states, road part set),
        ``active``, ``output``, ``low_speed_force``, ``restarts`` and ``evaluations`` (model calls)."""
        st = self._c.state()
        st["x"] = np.asarray(st["x"])
        st["P"] = np.asarray(st["P"]).reshape(len(STATE_NAMES), len(STATE_NAMES))
        return st

    @property
    def active(self) -> bool:
        return bool(self._c.state()["active"])

    @property
    def output(self) -> float:
        return float(self._c.state()["output"])

    @property
    def restarts(self) -> int:
        return int(self._c.state()["restarts"])


def compiled_available() -> bool:
    """Whether :class:`CompiledOracle` can run here (its extension and the vehicle's kernel are built)."""
    return _compiled_module() is not None and compiled() is not None


def run_oracle(columns: Mapping[str, np.ndarray], mu: float, *, backend: str = "auto",
               **overrides: object) -> np.ndarray:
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

"""The estimator's parameters: one frozen dataclass, every field with a unit and a range.

Defaults come from two data files in ``sbw_estimator/data/``: ``vehicle.toml`` (nominal data
sheet values of the vehicle and steering machine) and ``calibration.toml`` (what
``sbw-fusion calibrate`` measured and tuned). Each FMU parameter of SbwTorqueEstimator.fmu is
one field here, same name and unit.
"""

from __future__ import annotations

import math
import tomllib
from bisect import bisect_right
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sbw_common.params import ParameterError, quantity, validate

DATA_DIR = Path(__file__).resolve().parent / "data"
VEHICLE_FILE = DATA_DIR / "vehicle.toml"
CALIBRATION_FILE = DATA_DIR / "calibration.toml"


def _table(path: Path, *sections: str) -> dict[str, Any]:
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    out: dict[str, Any] = {}
    for s in sections:
        out.update(data[s])
    return out


_V = _table(VEHICLE_FILE, "vehicle", "roll", "imu", "steering", "rack", "current_sensor")
_C = _table(CALIBRATION_FILE, "dr", "tuning")


def _parse_pairs(text: str, name: str, allowed: str) -> tuple[list[float], list[float]]:
    """``"x:y, x:y, ..."`` -> ([x, ...], [y, ...]), finite numbers; a ParameterError naming the
    parameter and ``allowed`` for anything else."""
    xs, ys = [], []
    try:
        for item in str(text).split(","):
            x, y = (float(v) for v in item.split(":"))
            xs.append(x)
            ys.append(y)
    except ValueError:
        raise ParameterError(name, text, allowed) from None
    if not all(math.isfinite(v) for v in xs + ys):
        raise ParameterError(name, text, allowed)
    return xs, ys


def _increasing(values: list[float]) -> bool:
    return all(b > a for a, b in zip(values, values[1:], strict=False))


def interpolate(xs: tuple[float, ...], ys: tuple[float, ...], x: float) -> float:
    """The piecewise-linear function through (xs, ys), xs strictly increasing, constant beyond
    its ends."""
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    i = bisect_right(xs, x) - 1
    w = (x - xs[i]) / (xs[i + 1] - xs[i])
    return ys[i] + w * (ys[i + 1] - ys[i])


def parse_keq_table(text: str, name: str = "keq_table") -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``"ay:k, ay:k, ..."`` -> (|a_y| points in m/s2, increasing; k_eq in N/rad, > 0).

    Raises
    ------
    ParameterError
        For anything else, naming the parameter and the allowed form.
    """
    allowed = "'ay:k, ay:k, ...' with ay >= 0 m/s2 strictly increasing and k > 0 N/rad (at least one pair)"
    ays, ks = _parse_pairs(text, name, allowed)
    if not (ays and all(a >= 0 for a in ays) and all(k > 0 for k in ks) and _increasing(ays)):
        raise ParameterError(name, text, allowed)
    return tuple(ays), tuple(ks)


def parse_grip_table(text: str, name: str = "grip_table") -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``"util:ratio, ..."`` -> (front-axle utilisation in [0, 1], strictly increasing; trail ratio
    t / t_0 in [0, 2], strictly decreasing).

    Raises
    ------
    ParameterError
        For anything else, naming the parameter and the allowed form.
    """
    allowed = ("'util:ratio, util:ratio, ...' with utilisation in [0, 1] strictly increasing and the "
               "trail ratio in [0, 2] strictly decreasing (at least two pairs)")
    utils, ratios = _parse_pairs(text, name, allowed)
    ok = len(utils) >= 2 and all(0.0 <= u <= 1.0 for u in utils) and all(0.0 <= r <= 2.0 for r in ratios)
    if not (ok and _increasing(utils) and _increasing(ratios[::-1])):
        raise ParameterError(name, text, allowed)
    return tuple(utils), tuple(ratios)


def format_keq_table(ays, ks) -> str:
    return ", ".join(f"{a:.6g}:{k:.6g}" for a, k in zip(ays, ks, strict=True))


@dataclass(frozen=True)
class EstimatorParameters:
    """Everything the three estimators need (see docs/method.md for the symbols)."""

    # vehicle and steering (data sheet)
    mass: float = quantity(_V["mass"], "kg", "vehicle mass m", low=0.0, high=1e5, low_open=True)
    yaw_inertia: float = quantity(_V["yaw_inertia"], "kg.m2", "yaw moment of inertia I_z", low=0.0, high=1e6, low_open=True)
    cg_to_front_axle: float = quantity(_V["cg_to_front_axle"], "m", "a: CG to front axle", low=0.0, high=10.0, low_open=True)
    cg_to_rear_axle: float = quantity(_V["cg_to_rear_axle"], "m", "b: CG to rear axle", low=0.0, high=10.0, low_open=True)
    roll_gradient: float = quantity(_V["roll_gradient"], "rad.s2/m", "steady body roll per lateral specific force (0: no roll compensation of the accelerometer)", low=0.0, high=0.2)
    roll_frequency: float = quantity(_V["roll_frequency"], "Hz", "undamped natural frequency of body roll", low=0.0, high=20.0, low_open=True)
    roll_damping_ratio: float = quantity(_V["roll_damping_ratio"], "1", "damping ratio of body roll", low=0.0, high=5.0)
    imu_position_x: float = quantity(_V["imu_position_x"], "m", "lateral accelerometer's position ahead of the CG", low=-5.0, high=5.0)
    imu_height_above_roll_axis: float = quantity(_V["imu_height_above_roll_axis"], "m", "lateral accelerometer's height above the roll axis", low=-2.0, high=3.0)
    steering_ratio: float = quantity(_V["steering_ratio"], "1", "i_s: handwheel angle per road-wheel angle", low=1.0, high=100.0)
    steering_arm: float = quantity(_V["steering_arm"], "m", "l_arm: rack travel per road-wheel angle", low=0.0, high=1.0, low_open=True)
    # rack (data sheet)
    rack_equivalent_mass: float = quantity(_V["rack_equivalent_mass"], "kg", "M: rack plus reflected motor and wheel inertia", low=0.0, high=1e5, low_open=True)
    motor_to_rack_ratio: float = quantity(_V["motor_to_rack_ratio"], "rad/m", "G: motor angle per rack displacement", low=0.0, high=1e6, low_open=True)
    motor_torque_constant: float = quantity(_V["motor_torque_constant"], "N.m/A", "K: motor torque per current", low=0.0, high=10.0, low_open=True)
    coulomb_friction: float = quantity(_V["coulomb_friction"], "N", "Coulomb friction of the friction model", low=0.0, high=1e5)
    static_friction: float = quantity(_V["static_friction"], "N", "breakaway friction of the friction model (at the Stribeck curve's top)", low=0.0, high=1e5)
    stribeck_velocity: float = quantity(_V["stribeck_velocity"], "m/s", "Stribeck velocity of the friction model", low=0.0, high=1.0, low_open=True)
    viscous_friction: float = quantity(_V["viscous_friction"], "N.s/m", "viscous friction of the friction model", low=0.0, high=1e6)
    friction_velocity: float = quantity(_C.get("friction_velocity", 0.002), "m/s", "velocity of the tanh in the friction compensation", low=0.0, high=1.0, low_open=True)
    friction_velocity_time_constant: float = quantity(_C.get("friction_velocity_time_constant", 0.02), "s", "low-pass time constant of the rack velocity the friction compensation reads", low=0.0, high=1.0, low_open=True)
    # dynamics reconstruction (calibrated)
    total_trail: float = quantity(_C["total_trail"], "m", "t: caster plus pneumatic trail", low=0.0, high=1.0)
    keq_table: str = quantity(_C["keq_table"], "-", "equivalent cornering stiffness table '|a_y| m/s2 : k_eq N/rad, ...'")
    keq_lookup_time_constant: float = quantity(0.03, "s", "time constant of the first-order low pass of a_y at which the k_eq table is read", low=0.0, high=1.0, low_open=True)
    saturation_logic: bool = quantity(True, "-", "use the saturation logic of the paper's Fig. 4", choices=(True, False))
    derivative_time_constant: float = quantity(0.05, "s", "time constant of each of the two low-pass stages of the steer-rate and jerk estimates", low=0.0, high=1.0, low_open=True)
    steer_rate_dead_band: float = quantity(0.005, "rad/s", "|steer rate| below which the logic holds its channel", low=0.0, high=10.0)
    lateral_jerk_dead_band: float = quantity(0.3, "m/s3", "expected jerk (linear gain times |steer rate|) below which the logic holds its channel (~3.5 std of the smoothed jerk noise)", low=0.0, high=100.0)
    follow_fraction: float = quantity(0.25, "1", "a_y follows the steering when its jerk exceeds this fraction of the linear model's", low=0.0, high=1.0)
    saturation_dwell_time: float = quantity(0.3, "s", "how long a_y must not follow before the logic enters channel 2", low=0.0, high=10.0)
    # disturbance observer (tuned)
    observer_bandwidth: float = quantity(_C["observer_bandwidth"], "rad/s", "L: bandwidth of the disturbance observer (time constant 1/L)", low=0.0, high=1e4, low_open=True)
    velocity_time_constant: float = quantity(0.002, "s", "low-pass time constant of the rack velocity estimate", low=0.0, high=1.0, low_open=True)
    # Kalman fusion (tuned)
    process_noise_v: float = quantity(_C["process_noise_v"], "m2/s3", "Q: spectral density of the lateral-velocity process noise", low=0.0, high=1e6)
    process_noise_r: float = quantity(_C["process_noise_r"], "rad2/s3", "Q: spectral density of the yaw-rate process noise", low=0.0, high=1e6)
    measurement_noise: float = quantity(_C["measurement_noise"], "N2.m2", "R: variance of the DO torque as a measurement", low=0.0, high=1e6, low_open=True)
    # the product's fusion, the default torque_fusion (sbw_estimator/force_fusion.py)
    model_trail: float = quantity(_C["model_trail"], "m", "t_0: total trail of the force model (circle test, linear range, roll-compensated a_y)", low=0.0, high=1.0, low_open=True)
    model_time_constant: float = quantity(_C["model_time_constant"], "s", "time constant of each of the two low passes of the yaw rate (and its derivative) in the force model", low=0.0, high=1.0, low_open=True)
    accel_time_constant: float = quantity(_C["accel_time_constant"], "s", "time constant of each of the two low passes of a_y in the force model", low=0.0, high=1.0, low_open=True)
    trail_memory: float = quantity(_C["trail_memory"], "s", "memory of the online model gain (the trail over t_0): its return time to 1", low=0.0, high=1e5, low_open=True)
    gain_process_noise: float = quantity(_C.get("gain_process_noise", 5e-4), "1/s", "spectral density of the online model gain's random walk", low=0.0, high=1e3)
    gain_limit_process_noise: float = quantity(_C.get("gain_limit_process_noise", 0.06), "1/s", "what the gain's random walk adds at the front axle's limit: times the estimated utilisation to the 4th power", low=0.0, high=1e3)
    gain_significance: float = quantity(_C.get("gain_significance", 2.0), "1", "standard deviations of the online model gain within which it is not applied (1 is)", low=0.0, high=100.0)
    offset_memory: float = quantity(_C.get("offset_memory", 3.3), "s", "time constant of the mean of the DO's residual that gives the model's offset", low=0.0, high=1e5, low_open=True)
    current_offset: float = quantity(_V["current_offset"], "A", "the motor-current sensor's offset (data sheet): the DO's own steady error, the dead zone of the model's offset", low=0.0, high=100.0)
    grip_memory: float = quantity(1.0, "s", "memory of the trail estimate behind the grip output (exponential forgetting)", low=0.0, high=100.0, low_open=True)
    trail_prior_force: float = quantity(500.0, "N", "weight of the calibrated trail in the online estimate: a front force seen over the whole memory", low=0.0, high=1e5, low_open=True)
    fusion_crossover: float = quantity(_C["fusion_crossover"], "rad/s", "w_c0: the complementary filter's crossover (DO below, model above) where nothing raises or lowers it", low=0.0, high=1e4, low_open=True)
    doubt_crossover: float = quantity(_C.get("doubt_crossover", 0.55), "rad/s", "the crossover where the model is in doubt: DR and the force model disagree, the road is rough, or the low-passed innovation (DO minus model) is 1 N.m or more", low=0.0, high=1e4)
    innovation_time_constant: float = quantity(_C.get("innovation_time_constant", 0.67), "s", "time constant of the innovation's low pass", low=0.0, high=100.0, low_open=True)
    stiction_factor: float = quantity(_C.get("stiction_factor", 0.2), "1", "where the rack stands still the DO's weight is divided by 1 + this factor (it cannot tell its friction there)", low=0.0, high=1e4)
    stiction_velocity: float = quantity(_C.get("stiction_velocity", 0.039), "m/s", "rack speed at which that division has fallen to 1 + factor / e", low=0.0, high=10.0, low_open=True)
    dr_relaxation_length: float = quantity(_C.get("dr_relaxation_length", 0.393), "m", "relaxation length the fusion applies to DR's linear-tire torque (its lag: length over speed)", low=0.0, high=10.0, low_open=True)
    dr_weight: float = quantity(1.0, "1", "share of the relaxed DR torque in the fusion's model torque where DR holds (the rest: the force model's)", low=0.0, high=1.0)
    dr_consistency_ratio: float = quantity(_C.get("dr_consistency_ratio", 1.48), "1", "ratio of DR's to the force model's torque (either way) at which DR's share has fallen to 0", low=1.0, high=100.0, low_open=True)
    dr_linear_consistency_ratio: float = quantity(_C.get("dr_linear_consistency_ratio", 3.0), "1", "that ratio where the estimated front-axle utilisation is 0 (in between, its logarithm is interpolated: dr_consistency_ratio from a utilisation of 0.5)", low=1.0, high=100.0, low_open=True)
    dr_consistency_time: float = quantity(_C.get("dr_consistency_time", 0.1), "s", "memory of the ratio of DR's to the force model's torque", low=0.0, high=100.0, low_open=True)
    roughness_threshold: float = quantity(_C.get("roughness_threshold", 0.185), "N.m", "RMS of the force model's torque above 20 Hz, against DR's, above which DR's share falls (a rough road)", low=0.0, high=100.0)
    roughness_width: float = quantity(_C.get("roughness_width", 0.0046), "N.m", "how much further that RMS rises before DR's share is 0", low=0.0, high=100.0, low_open=True)
    front_force_limit: float = quantity(_C["front_force_limit"], "N", "front axle's lateral force at the circle test's limit (the grip output's reference)", low=0.0, high=1e6, low_open=True)
    grip_table: str = quantity(_C["grip_table"], "-", "front-axle utilisation against trail ratio 'util:t/t0, ...' (circle test)")
    min_speed: float = quantity(2.0, "m/s", "below this speed the model-based parts stand down", low=0.1, high=50.0)
    # input plausibility (a value outside is a fault)
    max_steer_angle: float = quantity(1.0, "rad", "largest plausible |road-wheel angle|", low=0.0, high=10.0, low_open=True)
    max_speed: float = quantity(100.0, "m/s", "largest plausible speed (and -1 m/s the lowest)", low=0.0, high=1e3, low_open=True)
    max_yaw_rate: float = quantity(5.0, "rad/s", "largest plausible |yaw rate|", low=0.0, high=100.0, low_open=True)
    max_lateral_accel: float = quantity(30.0, "m/s2", "largest plausible |lateral acceleration|", low=0.0, high=1e3, low_open=True)
    max_motor_current: float = quantity(1000.0, "A", "largest plausible |motor current|", low=0.0, high=1e5, low_open=True)
    max_rack_position: float = quantity(0.3, "m", "largest plausible |rack position|", low=0.0, high=10.0, low_open=True)

    def __post_init__(self) -> None:
        validate(self)
        parse_keq_table(self.keq_table)
        parse_grip_table(self.grip_table)
        w2h = (2.0 * math.pi * self.roll_frequency) ** 2 * self.imu_height_above_roll_axis
        if w2h * self.roll_gradient >= 0.9:
            raise ParameterError("roll_gradient", self.roll_gradient,
                                 f"< 0.9 / ((2 pi roll_frequency)^2 imu_height_above_roll_axis) = {0.9 / w2h!r} "
                                 "rad.s2/m (else the accelerometer's roll acceleration term cannot be inverted)")

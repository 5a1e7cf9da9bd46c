"""Driver: open-loop steering profiles and a closed-loop double-lane-change path follower.

Every manoeuvre keeps the speed at ``target_speed`` with a PI controller. The steering
profiles give the handwheel angle ``theta`` (rad):

- ``sine``: ``A sin(2 pi f (t - t0))`` for ``t >= t0`` (``sine_cycles`` periods, 0: endless);
- ``chirp``: a swept sine (ISO 7401's frequency-response input), the frequency rising linearly
  from ``sine_frequency`` f0 to ``chirp_end_frequency`` f1 over ``chirp_duration`` D:
  ``A sin(2 pi (f0 tau + (f1 - f0) tau^2 / (2 D)))``, ``tau = t - t0`` in ``[0, D]``, 0 outside;
- ``step``: a ramp at ``step_rate`` from 0 to ``step_amplitude`` starting at ``step_time``;
- ``steady_circle``: ISO 4138 constant-speed, slowly increasing steer,
  ``ramp_rate (t - t0)`` for ``t >= t0`` up to ``ramp_max``;
- ``csv``: a table with a header row and columns ``time`` and ``handwheel_angle``,
  linearly interpolated and held at its ends;
- ``dlc``: ISO 3888-1 double lane change, tracked by a pure-pursuit driver with a
  look-ahead of ``max(preview_min_distance, preview_time u)``, understeer compensation
  ``delta = (L + K_us u^2) kappa`` and a first-order neuromuscular lag.

With ``steer_lateral_accel`` a_s > 0, the sine, chirp and step amplitudes are not handwheel angles
but the handwheel angle of a steady lateral acceleration a_s on the driver's internal model at the
target speed u, ``i_s (L + K_us u^2) a_s / u^2`` (the step keeps the sign of ``step_amplitude``):
ISO 7401 and ISO 13674-1 state their inputs so, and a sweep over speed then stays at one level of
lateral acceleration.

The ISO 3888-1 course (Sect. 1 15 m, Sect. 2 30 m, Sect. 3 25 m, Sect. 4 25 m, Sect. 5
15 m, Sect. 6 15 m; lateral offset of the centre lines 3.5 m) starts at
``x = course_start``; the reference path is the centre line of the lanes, joined in
sections 2 and 4 by quintic (minimum-jerk) transitions.
"""

from __future__ import annotations

import bisect
import csv
import math
from dataclasses import dataclass
from pathlib import Path

from .params import ParameterError, default_set, quantity, validate

_D = default_set("driver")
_STEER = default_set("steering")
_VEH = default_set("vehicle")

MANEUVERS = ("dlc", "sine", "chirp", "steady_circle", "step", "csv")

ISO3888_SECTIONS = (15.0, 30.0, 25.0, 25.0, 15.0, 15.0)
"""m, lengths of the six sections of the ISO 3888-1 course."""
ISO3888_OFFSET = 3.5
"""m, lateral offset between the centre lines of the outer lanes and the middle lane."""


@dataclass(frozen=True)
class DriverParameters:
    """Manoeuvre definition and driver-model constants."""

    maneuver: str = quantity("dlc", "-", "manoeuvre: dlc, sine, chirp, steady_circle, step or csv", choices=MANEUVERS)
    target_speed: float = quantity(20.0, "m/s", "speed the driver keeps", low=0.0, high=100.0)
    sine_frequency: float = quantity(1.0, "Hz", "frequency of the sine steer", low=0.0, high=20.0, low_open=True)
    sine_amplitude: float = quantity(0.5, "rad", "handwheel amplitude of the sine steer", low=0.0, high=20.0)
    sine_start_time: float = quantity(1.0, "s", "start of the sine steer", low=0.0, high=1e5)
    sine_cycles: float = quantity(0.0, "1", "number of sine periods (0: endless)", low=0.0, high=1e6)
    chirp_end_frequency: float = quantity(2.0, "Hz", "frequency at the end of the chirp (it starts at sine_frequency)", low=0.0, high=20.0, low_open=True)
    chirp_duration: float = quantity(10.0, "s", "duration of the chirp's sweep", low=0.0, high=1e5, low_open=True)
    step_amplitude: float = quantity(0.5, "rad", "handwheel angle of the step", low=-20.0, high=20.0)
    step_time: float = quantity(1.0, "s", "start of the step", low=0.0, high=1e5)
    step_rate: float = quantity(10.0, "rad/s", "handwheel rate of the step ramp", low=0.0, high=1e3, low_open=True)
    ramp_rate: float = quantity(0.05, "rad/s", "handwheel rate of the steady-circle ramp", low=0.0, high=10.0, low_open=True)
    ramp_start_time: float = quantity(2.0, "s", "start of the steady-circle ramp", low=0.0, high=1e5)
    ramp_max: float = quantity(6.0, "rad", "largest handwheel angle of the steady-circle ramp", low=0.0, high=20.0)
    steer_lateral_accel: float = quantity(0.0, "m/s2", "steady lateral acceleration the sine, chirp and step amplitudes are set for on the driver's internal model (0: sine_amplitude and step_amplitude are handwheel angles)", low=0.0, high=20.0)
    csv_path: str = quantity("", "-", "CSV file with columns time, handwheel_angle (maneuver csv)")
    course_start: float = quantity(40.0, "m", "x where the ISO 3888-1 course begins", low=-1e4, high=1e4)
    preview_time: float = quantity(_D["preview_time"], "s", "look-ahead time of the path follower", low=0.0, high=5.0, low_open=True)
    preview_min_distance: float = quantity(_D["preview_min_distance"], "m", "shortest look-ahead distance (at least 0.1 m: the path follower divides by it at standstill)", low=0.1, high=100.0)
    driver_lag: float = quantity(_D["driver_lag"], "s", "neuromuscular lag of the steering", low=0.0, high=2.0)
    driver_understeer_gradient: float = quantity(_D["driver_understeer_gradient"], "s2/m", "driver's internal understeer gradient", low=-1.0, high=1.0)
    driver_wheelbase: float = quantity(_VEH["cg_to_front_axle"] + _VEH["cg_to_rear_axle"], "m", "driver's internal wheelbase", low=0.0, high=20.0, low_open=True)
    driver_steering_ratio: float = quantity(_STEER["steering_ratio"], "1", "driver's internal steering ratio", low=1.0, high=100.0)
    speed_gain: float = quantity(_D["speed_gain"], "1/s", "proportional gain of the speed controller", low=0.0, high=100.0)
    speed_integral_gain: float = quantity(_D["speed_integral_gain"], "1/s2", "integral gain of the speed controller", low=0.0, high=100.0)
    max_accel: float = quantity(_D["max_accel"], "m/s2", "limit of the acceleration demand", low=0.0, high=20.0)

    def __post_init__(self) -> None:
        validate(self)
        if self.steer_lateral_accel > 0.0 and self.target_speed <= 0.0:
            raise ParameterError("target_speed", self.target_speed,
                                 "> 0 m/s when steer_lateral_accel > 0 (the amplitude is set for that speed)")


def _quintic(s: float) -> float:
    """Minimum-jerk blend 0 -> 1 on s in [0, 1]."""
    if s <= 0.0:
        return 0.0
    if s >= 1.0:
        return 1.0
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def dlc_path(x: float, course_start: float) -> float:
    """Lateral position of the ISO 3888-1 reference line at longitudinal position ``x``, m."""
    l1, l2, l3, l4 = ISO3888_SECTIONS[:4]
    xi = x - course_start
    if xi < l1 + l2 + l3:
        return ISO3888_OFFSET * _quintic((xi - l1) / l2)
    return ISO3888_OFFSET * (1.0 - _quintic((xi - l1 - l2 - l3) / l4))


def read_steering_csv(path: str | Path) -> tuple[list[float], list[float]]:
    """Read ``time``/``handwheel_angle`` columns; raise ValueError naming the file and row."""
    times: list[float] = []
    angles: list[float] = []
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None or not {"time", "handwheel_angle"} <= set(reader.fieldnames):
            raise ValueError(f"{path}: needs a header with columns 'time' and 'handwheel_angle'")
        for row_no, row in enumerate(reader, start=2):
            try:
                t, a = float(row["time"]), float(row["handwheel_angle"])
            except (TypeError, ValueError):
                raise ValueError(f"{path}:{row_no}: not a number in {row}") from None
            if not (math.isfinite(t) and math.isfinite(a)):
                raise ValueError(f"{path}:{row_no}: non-finite value in {row}")
            if times and t <= times[-1]:
                raise ValueError(f"{path}:{row_no}: time must increase strictly")
            times.append(t)
            angles.append(a)
    if not times:
        raise ValueError(f"{path}: no data rows")
    return times, angles


class Driver:
    """A driver executing one manoeuvre.

    Parameters
    ----------
    params
        Manoeuvre and driver constants.
    """

    def __init__(self, params: DriverParameters) -> None:
        self.p = params
        self.handwheel = 0.0
        self.speed_integral = 0.0
        self.table = read_steering_csv(params.csv_path) if params.maneuver == "csv" else None
        #: the sine's (and chirp's) handwheel amplitude and the step's size, rad
        self.sine_amplitude, self.step_amplitude = params.sine_amplitude, abs(params.step_amplitude)
        if params.steer_lateral_accel > 0.0 and params.maneuver in ("sine", "chirp", "step"):
            self.sine_amplitude = self.step_amplitude = self.steady_handwheel_angle(params.steer_lateral_accel)

    def steady_handwheel_angle(self, lateral_accel: float) -> float:
        """Handwheel angle of a steady lateral acceleration on the driver's internal model at the
        target speed, ``i_s (L + K_us u^2) a / u^2``, rad (u > 0)."""
        p = self.p
        u2 = p.target_speed * p.target_speed
        return p.driver_steering_ratio * (p.driver_wheelbase + p.driver_understeer_gradient * u2) * lateral_accel / u2

    def open_loop_angle(self, t: float) -> float:
        """Handwheel angle of an open-loop manoeuvre at time ``t``, rad."""
        p = self.p
        if p.maneuver == "sine":
            tau = t - p.sine_start_time
            if tau < 0.0 or (p.sine_cycles > 0.0 and tau * p.sine_frequency > p.sine_cycles):
                return 0.0
            return self.sine_amplitude * math.sin(2.0 * math.pi * p.sine_frequency * tau)
        if p.maneuver == "chirp":
            tau = t - p.sine_start_time
            if tau < 0.0 or tau > p.chirp_duration:
                return 0.0
            f0, f1 = p.sine_frequency, p.chirp_end_frequency
            return self.sine_amplitude * math.sin(2.0 * math.pi * (f0 * tau + 0.5 * (f1 - f0) * tau * tau / p.chirp_duration))
        if p.maneuver == "step":
            ramp = max(0.0, t - p.step_time) * p.step_rate
            return math.copysign(min(ramp, self.step_amplitude), p.step_amplitude)
        if p.maneuver == "steady_circle":
            return min(p.ramp_max, max(0.0, t - p.ramp_start_time) * p.ramp_rate)
        if p.maneuver == "csv":
            times, angles = self.table
            if t <= times[0]:
                return angles[0]
            if t >= times[-1]:
                return angles[-1]
            k = bisect.bisect_right(times, t)
            w = (t - times[k - 1]) / (times[k] - times[k - 1])
            return angles[k - 1] + w * (angles[k] - angles[k - 1])
        raise ValueError(f"no open-loop angle for maneuver {p.maneuver!r}")

    def reference(self, x: float) -> float:
        """Lateral position of the double-lane-change reference line at ``x``, m."""
        return dlc_path(x, self.p.course_start)

    def path_following_angle(self, x: float, y: float, yaw: float, speed: float) -> float:
        """Pure-pursuit handwheel demand on the double-lane-change path, rad."""
        p = self.p
        look = max(p.preview_min_distance, p.preview_time * speed)
        cy, sy = math.cos(yaw), math.sin(yaw)
        # preview point: `look` ahead along the path's x axis from the car's front
        xp = x + look * cy
        yp = self.reference(xp)
        dx = (xp - x) * cy + (yp - y) * sy
        dy = -(xp - x) * sy + (yp - y) * cy
        kappa = 2.0 * dy / (dx * dx + dy * dy)
        delta = (p.driver_wheelbase + p.driver_understeer_gradient * speed * speed) * kappa
        return p.driver_steering_ratio * delta

    def step(self, t: float, h: float, x: float, y: float, yaw: float, speed: float) -> tuple[float, float]:
        """Advance by ``h`` s from time ``t`` with the measured pose and speed.

        Returns
        -------
        handwheel_angle, accel_cmd
            The commands for the interval (rad, m/s2).
        """
        p = self.p
        if p.maneuver == "dlc":
            demand = self.path_following_angle(x, y, yaw, speed)
            w = 1.0 - math.exp(-h / p.driver_lag) if p.driver_lag > 0.0 else 1.0
            self.handwheel += (demand - self.handwheel) * w
        else:
            self.handwheel = self.open_loop_angle(t + h)
        err = p.target_speed - speed
        accel = p.speed_gain * err + p.speed_integral_gain * self.speed_integral
        if abs(accel) < p.max_accel:
            self.speed_integral += err * h
        accel = max(-p.max_accel, min(p.max_accel, accel))
        return self.handwheel, accel

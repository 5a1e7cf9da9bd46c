"""Is a manoeuvre drivable? A scenario's plant on its own (``systems/sbw_plant.ssd``: driver, rack
and vehicle, no estimator), so that a scenario's speed and friction are chosen from the plant's
motion, never from estimator results.

``sbw-fusion drivability SCENARIO.toml [component.variable=value ...]`` prints, for a double lane
change, the largest deviation from the ISO 3888-1 course's centre line (m), and for every
manoeuvre the largest |yaw| (rad), the largest rear slip angle (rad), the peak |a_y| as a share of
mu g, the peak true feedback torque (N.m) and the lowest speed as a share of the target speed (1).
A lane change's stop time is set to pass the course's end by 1 s. The scenario robustness block
(``scenarios/evaluation/``) quotes these figures; "drivable" there means a deviation below 1 m,
|yaw| below 0.3 rad and a rear slip angle below 0.12 rad.

The course is computed here (a copy of ``vehicle_models.driver.dlc_path``), not imported: the FMUs
bring their own copy of ``vehicle_models``, and a module of the source tree imported first would
be the one they run.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from ..cosim.errors import RunError
from .scenario import load_scenario, simulate_scenario

PLANT = Path(__file__).resolve().parents[2] / "systems" / "sbw_plant.ssd"
#: ISO 3888-1 course: sections (m) and the lateral offset of the middle lane (m)
_SECTIONS, _OFFSET = (15.0, 30.0, 25.0, 25.0, 15.0, 15.0), 3.5
_COURSE = sum(_SECTIONS[:4])  # m, from the first cone to the end of the return transition
_RECORD = ["vehicle.x", "vehicle.y", "vehicle.yaw", "vehicle.vehicle_speed_true", "vehicle.lateral_accel_true",
           "vehicle.slip_angle_rl", "vehicle.slip_angle_rr", "vehicle.feedback_torque_true"]


def _quintic(s: float) -> float:
    return 0.0 if s <= 0.0 else 1.0 if s >= 1.0 else s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)


def dlc_path(x: float, course_start: float) -> float:
    """Lateral position (m) of the ISO 3888-1 centre line at ``x`` (as vehicle_models.driver)."""
    l1, l2, l3, l4 = _SECTIONS[:4]
    xi = x - course_start
    if xi < l1 + l2 + l3:
        return _OFFSET * _quintic((xi - l1) / l2)
    return _OFFSET * (1.0 - _quintic((xi - l1 - l2 - l3) / l4))


def check(path: str | Path, **extra: Any) -> dict[str, Any]:
    """The figures of the module docstring for the scenario at ``path`` with ``extra`` parameters."""
    import numpy as np

    s = load_scenario(path)
    params = {**s.parameters, **extra}
    stop = s.stop_time
    dlc = params.get("driver.maneuver") == "dlc"
    start = float(params.get("driver.course_start", 40.0))
    if dlc:
        stop = round((start + _COURSE + 30.0) / float(params["driver.target_speed"]) + 1.0, 1)
    s = dataclasses.replace(s, system=PLANT, parameters=params, stop_time=stop)
    result = simulate_scenario(s, _RECORD)
    if not result.complete:
        raise RunError(f"{path}: the plant-only run stopped early: {result.error}")
    c = result.columns
    out: dict[str, Any] = {}
    if dlc:
        x, y = np.asarray(c["vehicle.x"]), np.asarray(c["vehicle.y"])
        on = (x > start) & (x < start + _COURSE + 30.0)
        out["max_deviation_m"] = float(max(abs(yy - dlc_path(xx, start)) for xx, yy in zip(x[on], y[on], strict=True)))
    mu = float(params.get("vehicle.mu", 1.0))
    slip = np.maximum(np.abs(c["vehicle.slip_angle_rl"]), np.abs(c["vehicle.slip_angle_rr"]))
    n = len(c["time"])
    out.update(max_yaw_rad=float(np.max(np.abs(c["vehicle.yaw"]))), max_rear_slip_rad=float(np.max(slip)),
               peak_ay_of_mu_g=float(np.max(np.abs(c["vehicle.lateral_accel_true"]))) / (mu * 9.81),
               peak_truth_nm=float(np.max(np.abs(c["vehicle.feedback_torque_true"]))),
               min_speed_of_target=float(np.min(c["vehicle.vehicle_speed_true"][n // 10:]))
               / float(params.get("driver.target_speed", 20.0)))
    return out


def parse_value(text: str) -> Any:
    """A parameter value given on the command line: an int, else a float, else the text."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text

"""The tuning objective of the product's fusion (sbw_estimator.calibration.objective_value) against its
formula, and the replay it rests on (fusion_series) against the estimator itself."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sbw_estimator import calibration as cal
from sbw_estimator.estimator import FusionEstimator
from sbw_estimator.params import EstimatorParameters


def _branches(n: int, dr_error: float, do_error: float) -> cal.Branches:
    t = np.arange(n) * 1e-3
    zero = np.zeros(n)
    return cal.Branches(t, np.full(n, 1e-3), np.ones(n, bool), np.full(n, 20.0), zero, zero, np.full(n, do_error),
                      zero, zero, np.full(n, dr_error), zero)


def test_the_objective_is_the_log_errors_plus_the_excess_over_the_better_input() -> None:
    a, b = _branches(2000, 0.5, 0.8), _branches(2000, 0.3, 0.2)
    errors = [(0.4, 0.9), (0.25, 0.1)]  # a: below both inputs in RMSE, above them in max; b: above in RMSE
    got = cal.objective_value([a, b], errors, settle=0.5)
    base = (math.log(0.4) + 0.5 * math.log(0.9) + math.log(0.25) + 0.5 * math.log(0.1)) / 2
    excess = cal.LOSS_WEIGHT * (0.5 * math.log(0.9 / 0.5) + math.log(0.25 / 0.2)) / 2
    assert got == pytest.approx(base + excess, rel=1e-12)
    assert cal.objective_value([a, b], errors, settle=0.5, model_only=True) == pytest.approx(base, rel=1e-12)
    # with a floor e_0 the errors' logs are of error + e_0; the excess over the inputs stays a plain ratio
    floored = (math.log(0.5) + 0.5 * math.log(1.0) + math.log(0.35) + 0.5 * math.log(0.2)) / 2
    assert cal.objective_value([a, b], errors, settle=0.5, floor=0.1) == pytest.approx(floored + excess, rel=1e-12)


def test_the_error_floor_is_the_current_sensors_offset_as_torque() -> None:
    """I_0 G K l_arm / i_s with the data sheet's rack (vehicle.toml), recomputed from its numbers."""
    import tomllib
    from importlib.resources import files

    sheet = tomllib.loads(files("sbw_estimator").joinpath("data/vehicle.toml").read_text(encoding="utf-8"))
    p = EstimatorParameters()
    expected = (sheet["current_sensor"]["current_offset"] * p.motor_to_rack_ratio * p.motor_torque_constant
                * p.steering_arm / p.steering_ratio)
    assert cal.error_floor(p) == pytest.approx(expected, rel=1e-12)
    assert 0.1 < cal.error_floor(p) < 0.3


def test_the_replay_of_the_fusion_is_the_estimators_own() -> None:
    """fusion_series on the Branches of a recording gives the estimator's torque_fusion sample for sample."""
    rng = np.random.default_rng(3)
    n = 3000
    t = np.arange(n) * 1e-3
    steer = 0.03 * np.sin(2 * math.pi * 0.8 * t)
    cols = {"time": t, "rack.steer_angle": steer, "vehicle.vehicle_speed": np.full(n, 20.0),
            "vehicle.yaw_rate": 8.0 * steer + 0.004 * rng.standard_normal(n),
            "vehicle.lateral_accel": 160.0 * steer + 0.06 * rng.standard_normal(n),
            "rack.motor_current": 30.0 * steer + 0.6 * rng.standard_normal(n),
            "rack.rack_position": np.round(0.135 * steer / 1e-5) * 1e-5,
            "vehicle.feedback_torque_true": 60.0 * steer}
    p = EstimatorParameters()
    b = cal.branches(cols, p)
    replay = cal.fusion_series(b, p)
    est = FusionEstimator(p)
    direct = [est.out.torque_fusion] + [est.step(b.dt[i], *(cols[k][i] for k in (
        "rack.steer_angle", "vehicle.vehicle_speed", "vehicle.yaw_rate", "vehicle.lateral_accel",
        "rack.motor_current", "rack.rack_position"))).torque_fusion for i in range(1, n)]
    # (the replay steps by the recording's time differences, as run_estimator does; row 0: the estimator
    # has not stepped, the replay holds the DO's there)
    assert np.array_equal(replay[1:], np.asarray(direct)[1:])

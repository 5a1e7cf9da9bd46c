"""The oracle (sim_harness/studies/oracle.py) on recorded plant runs: accuracy, noise-free tracking, robustness.

The plant runs are short double lane changes (course at 10 m, so the steering starts within
the first second) with the plant's default (noisy, biased) sensors: 80 km/h on mu 0.8, 14 m/s on
mu 0.2, where the front tires saturate (front slip angle ~0.12 rad, force peak near 0.05 rad),
and 80 km/h on an ISO 8608 class C road; the mu 0.8 one also with every sensor error set to zero.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from sbw_estimator.calibration import run_estimator
from sbw_estimator.params import EstimatorParameters
from sim_harness.studies.bench import run_plant
from sim_harness.studies.metrics import max_error, rmse
from sim_harness.studies.oracle import _PLANT_INDEX as PLANT_INDEX
from sim_harness.studies.oracle import SIGNALS, OracleEstimator, run_oracle
from vehicle_models.vehicle import rk4_step

SETTLE = 0.5  # s, left out of every metric (filter start-up on straight running)
RECORD = (*SIGNALS, "vehicle.feedback_torque_true", "vehicle.vehicle_speed_true", "vehicle.slip_angle_fl",
          "driver.accel_cmd")  # fmt: skip

#: every sensor error of the plant set to zero (vehicle_models/sensors.py, rack.py CurrentSensorParameters)
NOISE_FREE_VEHICLE = {"speed_noise": 0.0, "speed_scale_error": 0.0, "yaw_rate_noise": 0.0, "yaw_rate_bias": 0.0,
                      "lateral_accel_noise": 0.0, "lateral_accel_bias": 0.0}  # fmt: skip
NOISE_FREE_RACK = {"current_noise": 0.0, "current_colored_noise": 0.0, "commutation_ripple": 0.0,
                   "current_offset": 0.0, "current_resolution": 0.0, "rack_position_resolution": 0.0}  # fmt: skip

CASES = {
    # name: (stop time s, speed m/s, mu, ISO 8608 road class)
    "dlc_80kmh_mu08": (4.5, 22.22, 0.8, 0),
    "dlc_14ms_mu02": (5.0, 14.0, 0.2, 0),
    "dlc_80kmh_class_c": (3.5, 22.22, 0.8, 3),
}


def _record(fmu_dir, case: str, noise_free: bool) -> dict[str, np.ndarray]:
    stop, speed, mu, road_class = CASES[case]
    vehicle = {"speed_init": speed, "mu": mu, "road_class": road_class, **(NOISE_FREE_VEHICLE if noise_free else {})}
    res = run_plant(
        fmu_dir,
        stop,
        driver={"maneuver": "dlc", "target_speed": speed, "course_start": 10.0},
        vehicle=vehicle,
        rack=NOISE_FREE_RACK if noise_free else {},
        record=RECORD,
    )
    assert res.complete, res.error
    return {k: np.asarray(v) for k, v in res.columns.items()}


@pytest.fixture(scope="module")
def recordings(plant_fmus):
    """(case, noise_free) -> (columns, oracle estimate, seconds per oracle sample)."""
    fmu_dir = plant_fmus["VehiclePlant"].parent
    out = {}
    runs = [(case, False) for case in CASES] + [("dlc_80kmh_mu08", True)]
    for case, noise_free in runs:
        cols = _record(fmu_dir, case, noise_free)
        overrides = {**NOISE_FREE_VEHICLE, **NOISE_FREE_RACK} if noise_free else {}
        t0 = time.perf_counter()
        est = run_oracle(cols, CASES[case][2], road_class=CASES[case][3], **overrides)
        out[case, noise_free] = cols, est, (time.perf_counter() - t0) / len(est)
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_oracle_beats_the_fusion_estimator_on_noisy_signals(recordings, case) -> None:
    """Measured RMSE, oracle against fusion: 0.013 vs 0.68 (mu 0.8), 0.002 vs 0.93 (mu 0.2),
    0.03 vs 1.9 N.m (class C road: the oracle knows the profile, see the module docstring)."""
    cols, est, _ = recordings[case, False]
    t, truth = cols["time"], cols["vehicle.feedback_torque_true"]
    assert np.all(np.isfinite(est))
    if case == "dlc_14ms_mu02":  # the case is meant to saturate the front tires
        assert np.max(np.abs(cols["vehicle.slip_angle_fl"])) > 0.1
    product = run_estimator(cols, EstimatorParameters())
    e_oracle = rmse(t, est, truth, SETTLE)
    e_fusion = rmse(t, product["torque_fusion"], truth, SETTLE)
    e_do = rmse(t, product["torque_do"], truth, SETTLE)
    print(
        f"{case}: RMSE oracle {e_oracle:.4f}, fusion {e_fusion:.3f}, DO {e_do:.3f}, "
        f"DR {rmse(t, product['torque_dr'], truth, SETTLE):.3f} N.m"
    )
    assert e_oracle < 0.05
    assert max_error(t, est, truth, SETTLE) < 0.2
    assert e_oracle < e_fusion
    assert e_oracle < e_do


def test_oracle_tracks_the_truth_with_noise_free_sensors(recordings) -> None:
    """Noise-free sensors, 80 km/h DLC (|T| up to 8.3 N.m): measured RMSE 0.002 N.m, max 0.005 N.m.

    What is left is the filter's own compromise, not model error (the plant's model at the true
    state reproduces T to 4e-4 N.m RMS): a noise-free sensor still gets a small variance (floors
    1e-4 rad/s, 1e-3 m/s2, 1e-3 m/s, 100 N on the rack channel, whose finite-difference error is
    5 N RMS correlated over ~0.1 s) against a small process noise, so the front slip angles come
    out within ~1e-5 rad, and dT/d(alpha_f) is ~200 N.m/rad.
    """
    cols, est, _ = recordings["dlc_80kmh_mu08", True]
    t, truth = cols["time"], cols["vehicle.feedback_torque_true"]
    assert np.max(np.abs(truth)) > 7.0
    print(f"noise-free: RMSE {rmse(t, est, truth, SETTLE):.4f}, max {max_error(t, est, truth, SETTLE):.4f} N.m")
    assert rmse(t, est, truth, SETTLE) < 0.006
    assert max_error(t, est, truth, SETTLE) < 0.02


def test_cost_per_sample(recordings) -> None:
    """A loose bound on the oracle's cost per sample (printed), for slow and shared machines too."""
    per_sample = [recordings[key][2] for key in recordings]
    print("oracle cost per sample (ms):", [round(1e3 * s, 3) for s in per_sample])
    assert max(per_sample) < 10e-3


def test_process_model_is_the_plant_one_step_ahead() -> None:
    """From the plant's own state, one oracle prediction lands where the plant's RK4 step does."""
    oracle = OracleEstimator(0.8)
    model = oracle.model
    dt = 1e-3
    x = model.initial_state(22.0)
    worst = np.zeros(10)
    for k in range(1500):
        delta = 0.04 * math.sin(2.0 * math.pi * 1.0 * k * dt)
        x_oracle = np.array([*(x[j] for j in PLANT_INDEX), 0.3, 0.0, 0.0])
        predicted = oracle._fx(x_oracle, dt, delta)
        x = rk4_step(model.derivatives, x, dt, delta, 0.3)
        truth = np.array([x[j] for j in PLANT_INDEX])
        worst = np.maximum(worst, np.abs(predicted[:10] - truth))
    assert np.max(np.abs(x[7:11])) > 0.02  # the sine did load the tires
    assert np.all(worst[[1, 2]] < 2e-5)  # v (m/s), r (rad/s)
    assert np.all(worst[3:7] < 2e-5)  # relaxed slip angles, rad
    print("one-step error, roll angle (rad), roll rate (rad/s):", worst[8], worst[9])
    assert worst[8] < 1e-8  # roll angle, rad
    assert worst[9] < 2e-5  # roll rate, rad/s


def test_no_nan_from_standstill_with_faulty_samples() -> None:
    """Standstill, a start-up through min_speed, NaN/inf samples and a zero step: finite output always."""
    oracle = OracleEstimator(0.8)
    outputs = []
    n = 3000
    for k in range(n):
        speed = 0.0 if k < 1000 else 4.0 * (k - 1000) / 2000  # at rest, then accelerating to 4 m/s
        steer = 0.05 * math.sin(2.0 * math.pi * 0.5 * k * 1e-3)
        current = 0.5 + 0.3 * math.sin(0.01 * k)
        dt = 1e-3
        inputs = [dt, steer, speed, 0.0, 0.0, current, 0.135 * steer]
        if k in (500, 1500, 2500):
            inputs[1 + k % 6] = math.nan
        if k in (600, 2600):
            inputs[3] = math.inf
        if k == 2700:
            inputs[0] = 0.0
        outputs.append(oracle.step(*inputs))
    outputs = np.asarray(outputs)
    assert np.all(np.isfinite(outputs))
    assert oracle.active  # the filter did start above min_speed
    assert oracle.restarts == 0


def test_no_nan_on_a_standing_start(plant_fmus) -> None:
    """A recorded run from standstill (sine steer while pulling away through min_speed)."""
    res = run_plant(plant_fmus["VehiclePlant"].parent, 3.0,
                    driver={"maneuver": "sine", "target_speed": 4.0, "sine_amplitude": 2.0,
                            "sine_frequency": 0.5, "sine_start_time": 0.2},
                    vehicle={"speed_init": 0.0, "mu": 0.8}, record=RECORD)  # fmt: skip
    cols = {k: np.asarray(v) for k, v in res.columns.items()}
    est = run_oracle(cols, 0.8)
    assert np.all(np.isfinite(est))
    assert cols["vehicle.vehicle_speed_true"][0] == 0.0 and cols["vehicle.vehicle_speed_true"][-1] > 3.0
    fast = cols["vehicle.vehicle_speed"] > 2.5
    assert rmse(cols["time"][fast], est[fast], cols["vehicle.feedback_torque_true"][fast]) < 0.1


def test_deterministic_and_strict_about_parameters(recordings) -> None:
    cols, est, _ = recordings["dlc_80kmh_mu08", False]
    short = {k: v[:300] for k, v in cols.items()}
    assert np.array_equal(run_oracle(short, 0.8), est[:300])
    with pytest.raises(TypeError, match="unknown parameter 'not_a_parameter'"):
        OracleEstimator(0.8, not_a_parameter=1.0)
    with pytest.raises(ValueError, match="mu"):
        OracleEstimator(0.0)
    OracleEstimator(
        0.8, speed_init=20.0, sensor_seed=3, noise_seed=4, solver_step=1e-3, road_class=0
    )  # the plant's own names

"""The oracle (sim_harness/studies/oracle/) on recorded plant runs: accuracy, noise-free tracking, robustness.

The plant runs are short double lane changes (course at 10 m, so the steering starts within
the first second) with the plant's default (noisy, biased) sensors: 80 km/h on mu 0.8, 14 m/s on
mu 0.2, where the front tires saturate (front slip angle ~0.12 rad, force peak near 0.05 rad),
and 80 km/h on an ISO 8608 class C road; the mu 0.8 one also with every sensor error set to zero.
The compiled oracle (CompiledOracle, csrc/sbw_oracle.c) is held to the Python one, its reference,
on those recordings and on synthetic faulty samples.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from sbw_estimator.calibration import run_estimator
from sbw_estimator.params import EstimatorParameters
from sim_harness.studies.bench import run_plant
from sim_harness.studies.metrics import max_error, rmse
from sim_harness.studies.oracle import _PLANT_INDEX as PLANT_INDEX
from sim_harness.studies.oracle import SIGNALS, CompiledOracle, OracleEstimator, compiled_available, run_oracle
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


# ------------------------------------------------------------------ the compiled oracle

needs_compiled = pytest.mark.skipif(not compiled_available(), reason="sim_harness.studies._oracle is not built")

TOLERANCE = 1e-9
"""The compiled oracle against the Python one: |fast - reference| <= 1e-9 max(1, |reference|)."""


def _worst(fast, reference) -> float:
    fast, reference = np.asarray(fast, dtype=float), np.asarray(reference, dtype=float)
    return float(np.max(np.abs(fast - reference) / np.maximum(1.0, np.abs(reference))))


def _reference_run(oracle: OracleEstimator, dts, signals) -> tuple[np.ndarray, int]:
    """The Python oracle over the samples, and how many model evaluations it made (the road's
    RK4 steps, which pass no outputs, not counted)."""
    model = oracle.model
    plain = model.derivatives
    count = [0]

    def counting(x, delta, accel_cmd, out=None):
        count[0] += out is not None
        return plain(x, delta, accel_cmd, out)

    model.derivatives = counting
    try:
        out = np.array([oracle.step(dt, *row) for dt, *row in zip(dts, *signals, strict=True)])
    finally:
        del model.derivatives
    return out, count[0]


def _inputs(cols, n: int | None = None) -> tuple[list[float], list[list[float]]]:
    """run_oracle's dts and SIGNALS of a recording (its first n samples)."""
    t = np.asarray(cols["time"], dtype=float)[:n]
    steps = np.diff(t)
    dts = [float(steps[0]), *steps.tolist()]
    return dts, [np.asarray(cols[name], dtype=float)[:n].tolist() for name in SIGNALS]


#: recording -> samples compared (None: all); flat and class C roads in full
COMPARED = {("dlc_80kmh_mu08", False): None, ("dlc_80kmh_class_c", False): None,
            ("dlc_14ms_mu02", False): 2500, ("dlc_80kmh_mu08", True): 2500}  # fmt: skip


@needs_compiled
@pytest.mark.parametrize("key", list(COMPARED), ids=[f"{c}{'-noise_free' if nf else ''}" for c, nf in COMPARED])
def test_compiled_oracle_is_the_python_one(recordings, key) -> None:
    """On recorded plant runs (flat road at mu 0.8 and 0.2, ISO 8608 class C, noise-free
    sensors), sample by sample: the torque and the final state to 1e-9 (measured: ~1e-12, the
    linear algebra's rounding), and the same number of model evaluations (the sigma points' cache)."""
    case, noise_free = key
    cols = recordings[key][0]
    overrides = {"road_class": CASES[case][3], **({**NOISE_FREE_VEHICLE, **NOISE_FREE_RACK} if noise_free else {})}
    dts, signals = _inputs(cols, COMPARED[key])
    reference = OracleEstimator(CASES[case][2], **overrides)
    expected, evaluations = _reference_run(reference, dts, signals)
    fast = CompiledOracle(CASES[case][2], **overrides)
    got = fast.run(dts, *signals)
    worst = _worst(got, expected)
    print(f"{key}: {len(got)} samples, worst relative difference {worst:.2e}, {evaluations} model evaluations")
    assert worst <= TOLERANCE
    state = fast.state()
    assert _worst(state["x"], reference.ukf.x) <= TOLERANCE
    assert _worst(state["P"], reference.ukf.P) <= TOLERANCE
    assert (state["active"], state["restarts"]) == (reference.active, reference.restarts) == (True, 0)
    assert state["evaluations"] == evaluations
    assert np.array_equal(run_oracle({k: v[: len(got)] for k, v in cols.items()}, CASES[case][2], backend="c",
                                     **overrides), got)  # fmt: skip


def _faulty_inputs() -> tuple[list[float], list[list[float]]]:
    """Standstill, a pull-away through min_speed, a slow-down through its hysteresis and a
    second start, NaN and inf samples, a zero and a negative step, steps of 1 and 2 ms."""
    speed_at = np.interp(np.arange(1700), [0, 300, 900, 1100, 1300, 1700], [0.0, 0.0, 4.0, 1.0, 4.0, 4.0])
    dts, rows = [], []
    for k in range(1700):
        steer = 0.05 * math.sin(2.0 * math.pi * 1.0 * k * 1e-3)
        dt = 2e-3 if 700 <= k < 800 else 1e-3
        row = [dt, steer, float(speed_at[k]), 0.4 * steer, 3.0 * steer, 0.5 + 0.3 * math.sin(0.01 * k), 0.135 * steer]
        if k in (200, 850, 1400):
            row[1 + k % 6] = math.nan
        if k in (250, 1000):
            row[3] = math.inf
        if k == 1450:
            row[0] = 0.0
        if k == 1460:
            row[0] = -1e-3
        dts.append(row[0])
        rows.append(row[1:])
    return dts, [list(column) for column in zip(*rows, strict=True)]


@needs_compiled
def test_compiled_oracle_is_the_python_one_on_faulty_samples() -> None:
    """Skipped samples, the low-speed channel, start, stand-down and restart from the
    measurements, with sensor errors the oracle removes: the same estimates to 1e-9."""
    dts, signals = _faulty_inputs()
    overrides = {"speed_scale_error": 0.01, "yaw_rate_bias": 0.002, "lateral_accel_bias": -0.05, "current_offset": 0.1}
    reference = OracleEstimator(0.8, **overrides)
    expected, evaluations = _reference_run(reference, dts, signals)
    fast = CompiledOracle(0.8, **overrides)
    got = fast.run(dts, *signals)
    assert np.all(np.isfinite(got))
    assert _worst(got, expected) <= TOLERANCE
    assert fast.state()["evaluations"] == evaluations > 0
    assert fast.active and reference.active  # running again after the stand-down
    assert np.array_equal(got[:300], expected[:300])  # standstill, the low-speed channel: the same bits


@needs_compiled
def test_compiled_rack_channel_is_the_python_bit_for_bit() -> None:
    """The rack channel (differences over 1 to 4 samples, ripple, cogging, friction) on seeded
    random samples, with a history cleared by reset: the same bits."""
    rng = np.random.default_rng(20261221)
    overrides = {"current_offset": 0.05, "commutation_ripple": 0.02}
    reference, fast = OracleEstimator(0.8, **overrides), CompiledOracle(0.8, **overrides)
    for k in range(500):
        if k == 250:
            reference.reset()
            fast.reset()
        dt = float(rng.uniform(5e-4, 2e-3))
        steer, current = float(rng.normal(0.0, 0.05)), float(rng.normal(0.0, 5.0))
        assert fast.rack_channel(dt, steer, current) == reference.rack_channel(dt, steer, current)


@needs_compiled
def test_compiled_oracle_refuses_bad_constants_and_backends() -> None:
    from sim_harness.studies import _oracle

    oracle = OracleEstimator(0.8)
    constants = oracle.compiled_constants()
    assert set(constants) == set(_oracle.constant_names())
    kernel = oracle.model.kernel
    with pytest.raises(ValueError, match=r"steering_arm = 0: allowed \(0, 1\]"):
        _oracle.Oracle({**constants, "steering_arm": 0.0}, kernel)
    with pytest.raises(ValueError, match=r"r_diag\[2\] = -1: allowed \(0, "):
        _oracle.Oracle({**constants, "r_diag": (1.0, 1.0, -1.0, 1.0)}, kernel)
    with pytest.raises(ValueError, match=r"constants\[wm\]: 26 values, expected 27"):
        _oracle.Oracle({**constants, "wm": constants["wm"][1:]}, kernel)
    with pytest.raises(KeyError, match="solver_step missing"):
        _oracle.Oracle({**{k: v for k, v in constants.items() if k != "solver_step"}, "extra": 1.0}, kernel)
    with pytest.raises(TypeError, match="expected a vehicle_models._kernels.Kernel"):
        _oracle.Oracle(constants, object())
    with pytest.raises(ValueError, match="backend = 'fortran', allowed"):
        run_oracle({"time": np.zeros(1)}, 0.8, backend="fortran")


def test_compiled_oracle_core_is_warning_free_c99(tmp_path) -> None:
    """csrc/sbw_oracle.c compiles with the native bench's flags (C99, -Wall -Wextra -pedantic -Werror)."""
    from native_c import build_library

    csrc = Path(__file__).resolve().parents[2] / "sim_harness" / "studies" / "csrc"
    library = build_library(tmp_path, [csrc / "sbw_oracle.c"], name="sbw_oracle", include_dirs=[csrc])
    assert hasattr(library, "sbw_oracle_step")

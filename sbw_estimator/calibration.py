"""Calibration of the estimator from measured signals (what a proving ground gives).

Two steps, both on signals only, never on the vehicle model's parameters:

1. **Steady-state circular test** (ISO 4138, constant speed, slowly increasing steer):
   :func:`steady_state_points` averages δ, u, r, a_y and the measured steering torque in bins of
   |a_y| (the ramp is slow, so each bin is quasi-steady). In each bin the two steady equations of
   the bicycle model with ``C_f = C_r = k`` (the paper's Eq. 5 with ṙ = 0) give the two unknowns:
   the yaw equation ``0 = a δ - (a - b) v/u - (a² + b²) r/u`` the lateral velocity, the lateral
   equation ``m a_y = k (δ - 2 v/u - (a - b) r/u)`` the stiffness. :func:`fit_keq_table` makes
   the k_eq(|a_y|) table (non-increasing: a tire's secant stiffness falls with its force; pool
   adjacent violators), and :func:`fit_total_trail` the total trail t by least squares of
   ``T = (t / i_s) k α_f`` over the linear range (|a_y| up to ``linear_limit``).
2. **Tuning** on the tuning manoeuvres (:func:`tune`): first the observer bandwidth L, which
   minimises the DO's own RMSE (the DO ships as an output of its own), by a golden-section search
   on log L; then Q (``process_noise_v``, ``process_noise_r``) and R with L fixed, by Nelder-Mead on
   their logarithms, minimising the fusion's mean RMSE over the manoeuvres. One set results, for
   every scenario.
"""

from __future__ import annotations

import dataclasses
import math
import operator
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .do import DisturbanceObserver
from .estimator import FusionEstimator
from .params import EstimatorParameters, format_keq_table

#: where the Q, R search starts (engineering guesses), so that the result depends on the
#: calibration's inputs only, not on the calibration file installed before it
TUNING_START = {"process_noise_v": 0.05, "process_noise_r": 0.005, "measurement_noise": 0.25}

#: recorded column names the calibration reads (the bench's, see systems/sbw_hil.ssd)
SIGNALS = {
    "steer_angle": "rack.steer_angle",
    "vehicle_speed": "vehicle.vehicle_speed",
    "yaw_rate": "vehicle.yaw_rate",
    "lateral_accel": "vehicle.lateral_accel",
    "motor_current": "rack.motor_current",
    "rack_position": "rack.rack_position",
    "torque": "vehicle.feedback_torque_true",
}


@dataclasses.dataclass(frozen=True)
class SteadyPoint:
    """Bin averages of a circular test: SI units; ``keq`` N/rad, ``alpha_f`` rad."""

    lateral_accel: float
    steer_angle: float
    speed: float
    yaw_rate: float
    torque: float
    keq: float
    alpha_f: float
    samples: int


def steady_state_points(columns: Mapping[str, np.ndarray], p: EstimatorParameters, *, bin_width: float = 0.5,
                        min_lateral_accel: float = 1.0, start_time: float = 3.0,
                        min_samples: int = 20) -> list[SteadyPoint]:
    """Quasi-steady points of a circular test, one per |a_y| bin (see the module docstring)."""
    t = np.asarray(columns["time"])
    d, u, r, ay, T = (np.asarray(columns[SIGNALS[k]]) for k in
                      ("steer_angle", "vehicle_speed", "yaw_rate", "lateral_accel", "torque"))
    a, b, m = p.cg_to_front_axle, p.cg_to_rear_axle, p.mass
    if math.isclose(a, b, rel_tol=1e-3):
        raise ValueError("cg_to_front_axle == cg_to_rear_axle: the yaw equation cannot give v (a - b = 0)")
    points = []
    sign = np.sign(np.median(ay[t > start_time])) or 1.0
    lo = min_lateral_accel
    while lo < np.max(np.abs(ay)):
        sel = (t > start_time) & (sign * ay >= lo) & (sign * ay < lo + bin_width)
        if np.count_nonzero(sel) >= min_samples:
            D, U, R, A, TT = (float(np.mean(x[sel])) * s for x, s in ((d, sign), (u, 1.0), (r, sign),
                                                                        (ay, sign), (T, sign)))
            v_u = (a * D - (a * a + b * b) * R / U) / (a - b)
            k = m * A / (D - 2.0 * v_u - (a - b) * R / U)
            if k > 0 and math.isfinite(k):
                points.append(SteadyPoint(A, D, U, R, TT, k, D - v_u - a * R / U, int(np.count_nonzero(sel))))
        lo += bin_width
    if len(points) < 2:
        raise ValueError(f"the circular test gave {len(points)} steady points above |a_y| = {min_lateral_accel} "
                         "m/s2: steer further or slower")
    return points


def _non_increasing(values: Sequence[float], weights: Sequence[float]) -> list[float]:
    """Weighted least-squares non-increasing fit (pool adjacent violators)."""
    blocks: list[list[float]] = []  # [mean, weight, count]
    for v, w in zip(values, weights, strict=True):
        blocks.append([v, w, 1])
        while len(blocks) > 1 and blocks[-2][0] < blocks[-1][0]:
            v2, w2, n2 = blocks.pop()
            v1, w1, n1 = blocks.pop()
            blocks.append([(v1 * w1 + v2 * w2) / (w1 + w2), w1 + w2, n1 + n2])
    out: list[float] = []
    for v, _, n in blocks:
        out += [v] * n
    return out


def fit_keq_table(points: Sequence[SteadyPoint]) -> tuple[list[float], list[float]]:
    """(|a_y| points, k_eq) of the table: the first point extended to |a_y| = 0."""
    ks = _non_increasing([pt.keq for pt in points], [pt.samples for pt in points])
    ays = [0.0] + [pt.lateral_accel for pt in points]
    return ays, [ks[0]] + ks


def fit_total_trail(points: Sequence[SteadyPoint], p: EstimatorParameters, linear_limit: float = 4.0) -> float:
    """Least-squares t of ``T = (t / i_s) k α_f`` over the points with |a_y| <= ``linear_limit``."""
    lin = [pt for pt in points if pt.lateral_accel <= linear_limit]
    if not lin:
        raise ValueError(f"no steady point with |a_y| <= {linear_limit} m/s2 to fit the trail on")
    x = np.array([pt.keq * pt.alpha_f / p.steering_ratio for pt in lin])
    y = np.array([pt.torque for pt in lin])
    return float(np.dot(x, y) / np.dot(x, x))


# --- tuning -------------------------------------------------------------------------------

def _inputs(columns: Mapping[str, np.ndarray]) -> list[np.ndarray]:
    return [np.asarray(columns[SIGNALS[k]], dtype=float) for k in
            ("steer_angle", "vehicle_speed", "yaw_rate", "lateral_accel", "motor_current", "rack_position")]


#: the estimator outputs :func:`run_estimator` returns (attributes of ``estimator.Outputs``)
REPLAY_OUTPUTS = ("torque_dr", "torque_do", "torque_fusion", "torque_fusion_paper", "saturation_active",
                  "front_grip_utilization", "trail_ratio", "torque_model")


def run_estimator(columns: Mapping[str, np.ndarray], p: EstimatorParameters,
                  step: float | None = None) -> dict[str, np.ndarray]:
    """The estimator run offline over recorded columns (1 sample per row): each of
    :data:`REPLAY_OUTPUTS` (torques in N.m, the grip outputs in 1, the flag 0 or 1).

    Aligned as SbwTorqueEstimator.fmu runs in the bench (last in the Gauss-Seidel order): row 0
    holds the outputs after initialisation (no step), row k >= 1 the outputs of one step of
    ``t_k - t_(k-1)`` (or ``step``, s, the run's communication step: what the FMU was given, where
    the recorded times differ from multiples of it in the last bit) with row k's inputs. The
    bench's FMU outputs equal this replay with ``step`` exactly (``tests/test_estimator_fmu.py``,
    and ``replay_difference`` in ``sbw-fusion paper``).
    """
    t = np.asarray(columns["time"], dtype=float)
    dts = np.diff(t, prepend=t[0]) if step is None else np.full(t.size, float(step))
    est = FusionEstimator(p)
    n = t.size
    names = REPLAY_OUTPUTS
    rows = np.empty((n, len(names)))
    get = operator.attrgetter(*names)
    d, u, r, ay, cur, x = _inputs(columns)
    if n:
        rows[0] = get(est.out)
    step = est.step
    for i in range(1, n):
        rows[i] = get(step(dts[i], d[i], u[i], r[i], ay[i], cur[i], x[i]))
    return {name: rows[:, j].copy() for j, name in enumerate(names)}


def _rmse(columns: Mapping[str, np.ndarray], estimate: np.ndarray, settle: float) -> float:
    t = np.asarray(columns["time"])
    sel = t - t[0] >= settle
    return float(np.sqrt(np.mean((estimate[sel] - np.asarray(columns[SIGNALS["torque"]])[sel]) ** 2)))


def _do_rmse(recordings, p: EstimatorParameters, settle: float) -> float:
    total = 0.0
    for cols in recordings:
        t = np.asarray(cols["time"], dtype=float)
        obs = DisturbanceObserver(p)
        _, _, _, _, cur, x = _inputs(cols)
        est = np.empty(t.size)
        dt = float(t[1] - t[0])
        for i in range(t.size):
            est[i] = obs.update(cur[i], x[i], dt)
        total += _rmse(cols, est, settle)
    return total / len(recordings)


def _golden(f, lo: float, hi: float, iterations: int = 18) -> float:
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iterations):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return (a + b) / 2.0


def tune(recordings: Sequence[Mapping[str, np.ndarray]], p: EstimatorParameters, *, settle: float = 0.5,
         bandwidth_range: tuple[float, float] = (5.0, 300.0), max_evaluations: int = 60,
         log=print) -> tuple[EstimatorParameters, dict[str, Any]]:
    """Tune L, then Q and R, on ``recordings`` (see the module docstring); return the tuned
    parameters and a record of the search (objective values, evaluations)."""
    from scipy.optimize import minimize

    p = dataclasses.replace(p, **TUNING_START)

    def with_l(log_l: float) -> EstimatorParameters:
        return dataclasses.replace(p, observer_bandwidth=float(math.exp(log_l)))

    log_l = _golden(lambda x: _do_rmse(recordings, with_l(x), settle), *map(math.log, bandwidth_range))
    p_l = with_l(log_l)
    do_rmse = _do_rmse(recordings, p_l, settle)
    log(f"observer bandwidth L = {p_l.observer_bandwidth:.4g} rad/s (DO mean RMSE {do_rmse:.4f} N.m)")

    def params(z: np.ndarray) -> EstimatorParameters:
        return dataclasses.replace(p_l, process_noise_v=float(math.exp(z[0])), process_noise_r=float(math.exp(z[1])),
                                   measurement_noise=float(math.exp(z[2])))

    history: list[tuple[list[float], float]] = []

    def objective(z: np.ndarray) -> float:
        q = params(z)
        value = float(np.mean([_rmse(c, run_estimator(c, q)["torque_fusion"], settle) for c in recordings]))
        history.append(([q.process_noise_v, q.process_noise_r, q.measurement_noise], value))
        return value

    z0 = np.log([p_l.process_noise_v, p_l.process_noise_r, p_l.measurement_noise])
    res = minimize(objective, z0, method="Nelder-Mead",
                   options={"maxfev": max_evaluations, "xatol": 0.05, "fatol": 1e-4, "initial_simplex":
                            np.array([z0, z0 + [1.5, 0, 0], z0 + [0, 1.5, 0], z0 + [0, 0, 1.5]])})
    best = params(res.x)
    log(f"Q = diag({best.process_noise_v:.4g}, {best.process_noise_r:.4g}), R = {best.measurement_noise:.4g} "
        f"(fusion mean RMSE {res.fun:.4f} N.m, {len(history)} evaluations)")
    return best, {"do_rmse": do_rmse, "fusion_rmse": float(res.fun), "evaluations": len(history)}


def calibration_toml(p: EstimatorParameters, provenance: Mapping[str, Any]) -> str:
    """The text of ``calibration.toml`` for parameters ``p``."""
    lines = ["# Calibrated and tuned estimator constants, written by `sbw-fusion calibrate`",
             "# (sbw_estimator/calibration.py). Do not edit by hand: rerun the calibration.", "#"]
    lines += [f"# {k}: {v}" for k, v in provenance.items()]
    lines += ["", "[dr]",
              f"total_trail = {p.total_trail!r}        # m, caster plus pneumatic trail (circle test, linear range)",
              f'keq_table = "{p.keq_table}"  # |a_y| m/s2 : k_eq N/rad (circle test)',
              "", "[tuning]",
              f"observer_bandwidth = {p.observer_bandwidth!r}  # rad/s",
              f"process_noise_v = {p.process_noise_v!r}     # (m/s)^2 / s",
              f"process_noise_r = {p.process_noise_r!r}     # (rad/s)^2 / s",
              f"measurement_noise = {p.measurement_noise!r}   # (N.m)^2", ""]
    return "\n".join(lines)


def circle_parameters(columns: Mapping[str, np.ndarray], p: EstimatorParameters) -> tuple[EstimatorParameters,
                                                                                          list[SteadyPoint]]:
    """``p`` with the k_eq table and the total trail of a circular test's recording."""
    points = steady_state_points(columns, p)
    ays, ks = fit_keq_table(points)
    p2 = dataclasses.replace(p, keq_table=format_keq_table(ays, ks))
    return dataclasses.replace(p2, total_trail=fit_total_trail(points, p2)), points

"""Calibration of the estimator from measured signals (what a proving ground gives).

Two steps, both on signals only, never on the vehicle model's parameters:

1. **Steady-state circular test** (ISO 4138, constant speed, slowly increasing steer):
   :func:`steady_state_points` averages δ, u, r, a_y and the measured steering torque in bins of
   |a_y| (the ramp is slow, so each bin is quasi-steady). In each bin the two steady equations of
   the bicycle model with ``C_f = C_r = k`` (the paper's Eq. 5 with ṙ = 0) give the two unknowns:
   the yaw equation ``0 = a δ - (a - b) v/u - (a² + b²) r/u`` the lateral velocity, the lateral
   equation ``m a_y = k (δ - 2 v/u - (a - b) r/u)`` the stiffness. :func:`fit_keq_table` makes
   the k_eq(|a_y|) table (non-increasing: a tire's secant stiffness falls with its force; pool
   adjacent violators), :func:`fit_total_trail` the total trail t by least squares of
   ``T = (t / i_s) k α_f`` over the linear range (|a_y| up to ``linear_limit``), and
   for the force-based fusion :func:`fit_model_trail` its trail t_0 the same way from
   ``T = t_0 F_yf / i_s`` (``F_yf = m b f_y / l`` in a steady turn, f_y the roll-compensated a_y)
   and :func:`fit_grip_table` its grip table: in each bin the trail ratio ``T / (t_0 F_yf / i_s)``
   against the front axle's utilisation, |a_y| over the test's largest steady |a_y| (the circle
   is run to the limit), and the front force at that limit (``front_force_limit``).
2. **Tuning** on the tuning manoeuvres (:func:`tune`): first the observer bandwidth L, which
   minimises the DO's own RMSE (the DO ships as an output of its own), by a golden-section search
   on log L; then, with L fixed, the force-based fusion's crossover, smoothing time constants
   and trail memory, and the paper's Q (``process_noise_v``, ``process_noise_r``) and R, each by
   Nelder-Mead on their logarithms, minimising that fusion's mean RMSE over the manoeuvres. One
   set results, for every scenario.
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
from .force_fusion import GRAVITY, ForceFusion
from .params import EstimatorParameters, format_keq_table

#: where the Q, R search starts (engineering guesses), so that the result depends on the
#: calibration's inputs only, not on the calibration file installed before it
TUNING_START = {"process_noise_v": 0.05, "process_noise_r": 0.005, "measurement_noise": 0.25,
                "fusion_crossover": 10.0, "model_time_constant": 0.01, "accel_time_constant": 0.01,
                "trail_memory": 1.0}
#: the force-based fusion's tuned parameters, in the order of the search
FORCE_TUNED = ("fusion_crossover", "model_time_constant", "accel_time_constant", "trail_memory")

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


def steady_front_force(point: SteadyPoint, p: EstimatorParameters) -> float:
    """The front axle's lateral force in a steady turn, N: ``m b f_y / l`` with the specific force
    ``f_y = a_y / (1 + g G)`` (the accelerometer reads the body's roll ``G f_y`` too), as the
    force-based model reads it."""
    specific = float(point.lateral_accel) / (1.0 + GRAVITY * p.roll_gradient)
    return p.mass * p.cg_to_rear_axle / (p.cg_to_front_axle + p.cg_to_rear_axle) * specific


def fit_model_trail(points: Sequence[SteadyPoint], p: EstimatorParameters, linear_limit: float = 4.0) -> float:
    """Least-squares t_0 of ``T = t_0 F_yf / i_s`` over the points with |a_y| <= ``linear_limit``."""
    lin = [pt for pt in points if pt.lateral_accel <= linear_limit]
    if not lin:
        raise ValueError(f"no steady point with |a_y| <= {linear_limit} m/s2 to fit the trail on")
    x = np.array([steady_front_force(pt, p) / p.steering_ratio for pt in lin])
    y = np.array([pt.torque for pt in lin])
    return float(np.dot(x, y) / np.dot(x, x))


def fit_grip_table(points: Sequence[SteadyPoint], p: EstimatorParameters) -> str:
    """The ``grip_table`` text from the circle test's points (see the module docstring).

    The trail ratio is made non-increasing in utilisation (pool adjacent violators, weighted by
    the samples); a run of equal ratios (the linear range, where the trail does not move) becomes
    one point at its lowest utilisation, so that the table is strictly monotonic.
    """
    top = max(pt.lateral_accel for pt in points)
    utils = [pt.lateral_accel / top for pt in points]
    ratios = [pt.torque / (p.model_trail * steady_front_force(pt, p) / p.steering_ratio) for pt in points]
    pooled = _non_increasing(ratios, [pt.samples for pt in points])
    table: list[tuple[float, float]] = []
    for u, r in zip(utils, pooled, strict=True):
        r = min(max(r, 0.0), 2.0)
        if table and r >= table[-1][1]:
            continue
        table.append((u, r))
    if len(table) < 2:
        raise ValueError("the circle test's trail ratio does not fall with |a_y|: run it to the limit")
    return ", ".join(f"{u:.6g}:{r:.6g}" for u, r in table)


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


def _do_series(cols: Mapping[str, np.ndarray], p: EstimatorParameters) -> np.ndarray:
    """The DO's torque over a recording, as the estimator runs it (row 0: no step yet)."""
    t = np.asarray(cols["time"], dtype=float)
    obs = DisturbanceObserver(p)
    _, _, _, _, cur, x = _inputs(cols)
    est = np.zeros(t.size)
    dts = np.diff(t, prepend=t[0])
    for i in range(1, t.size):
        est[i] = obs.update(cur[i], x[i], dts[i])
    return est


def _do_rmse(recordings, p: EstimatorParameters, settle: float) -> float:
    return sum(_rmse(cols, _do_series(cols, p), settle) for cols in recordings) / len(recordings)


def _force_fusion_rmse(recordings, torques_do, p: EstimatorParameters, settle: float) -> float:
    """Mean RMSE of the force-based fusion alone (:class:`ForceFusion` on the recorded signals and
    the DO's torque), as :class:`FusionEstimator` runs it: the same samples, the same stand-down."""
    total = 0.0
    for cols, tdo in zip(recordings, torques_do, strict=True):
        t = np.asarray(cols["time"], dtype=float)
        _, u, r, ay, _, _ = _inputs(cols)
        fusion = ForceFusion(p)
        est = np.empty(t.size)
        est[0] = tdo[0]
        dts = np.diff(t, prepend=t[0])
        for i in range(1, t.size):
            if u[i] < p.min_speed:
                fusion.reset()
                est[i] = tdo[i]
            else:
                est[i] = fusion.step(r[i], ay[i], tdo[i], dts[i])
        total += _rmse(cols, est, settle)
    return total / len(recordings)


def _nelder_mead(objective, p: EstimatorParameters, names: Sequence[str], max_evaluations: int):
    """Minimise ``objective(params)`` over the logarithms of the fields ``names`` of ``p``,
    each kept inside its declared range; return (best parameters, best value, evaluations)."""
    from scipy.optimize import minimize

    limits = {f.name: _log_limits(f) for f in dataclasses.fields(p) if f.name in names}

    def params(z: np.ndarray) -> EstimatorParameters:
        values = {n: float(math.exp(min(max(zi, limits[n][0]), limits[n][1]))) for n, zi in zip(names, z, strict=True)}
        return dataclasses.replace(p, **values)

    count = [0]

    def f(z: np.ndarray) -> float:
        count[0] += 1
        return objective(params(z))

    z0 = np.log([getattr(p, n) for n in names])
    simplex = np.array([z0] + [z0 + 1.5 * np.eye(len(names))[i] for i in range(len(names))])
    res = minimize(f, z0, method="Nelder-Mead", options={"maxfev": max_evaluations, "xatol": 0.05, "fatol": 1e-4,
                                                         "initial_simplex": simplex})
    return params(res.x), float(res.fun), count[0]


def _log_limits(f: dataclasses.Field) -> tuple[float, float]:
    low, high = f.metadata.get("low") or 0.0, f.metadata.get("high")
    high = math.inf if high is None else high
    # (exp(log(x)) may differ from x in the last bit: stay a relative 1e-9 inside)
    return (math.log(max(low, 1e-300) * (1.0 + 1e-9)),
            math.log(high * (1.0 - 1e-9)) if math.isfinite(high) else math.inf)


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
    p = dataclasses.replace(p, **TUNING_START)

    def with_l(log_l: float) -> EstimatorParameters:
        return dataclasses.replace(p, observer_bandwidth=float(math.exp(log_l)))

    log_l = _golden(lambda x: _do_rmse(recordings, with_l(x), settle), *map(math.log, bandwidth_range))
    p_l = with_l(log_l)
    do_rmse = _do_rmse(recordings, p_l, settle)
    log(f"observer bandwidth L = {p_l.observer_bandwidth:.4g} rad/s (DO mean RMSE {do_rmse:.4f} N.m)")

    torques_do = [_do_series(c, p_l) for c in recordings]
    p_f, force_rmse, n_force = _nelder_mead(lambda q: _force_fusion_rmse(recordings, torques_do, q, settle),
                                            p_l, FORCE_TUNED, max_evaluations)
    log(f"force-based fusion: crossover {p_f.fusion_crossover:.4g} rad/s, smoothing of r "
        f"{p_f.model_time_constant * 1e3:.3g} ms and of a_y {p_f.accel_time_constant * 1e3:.3g} ms, trail memory "
        f"{p_f.trail_memory:.3g} s "
        f"(mean RMSE {force_rmse:.4f} N.m, {n_force} evaluations)")

    def paper_rmse(q: EstimatorParameters) -> float:
        return float(np.mean([_rmse(c, run_estimator(c, q)["torque_fusion_paper"], settle) for c in recordings]))

    best, paper, n_paper = _nelder_mead(paper_rmse, p_f, ("process_noise_v", "process_noise_r", "measurement_noise"),
                                        max_evaluations)
    log(f"paper's fusion: Q = diag({best.process_noise_v:.4g}, {best.process_noise_r:.4g}), "
        f"R = {best.measurement_noise:.4g} (mean RMSE {paper:.4f} N.m, {n_paper} evaluations)")
    return best, {"do_rmse": do_rmse, "fusion_rmse": force_rmse, "fusion_paper_rmse": paper,
                  "evaluations": n_force + n_paper}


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
              f"measurement_noise = {p.measurement_noise!r}   # (N.m)^2",
              f"model_trail = {p.model_trail!r}   # m, the force-based model's trail (circle test, linear range)",
              f"fusion_crossover = {p.fusion_crossover!r}   # rad/s",
              f"model_time_constant = {p.model_time_constant!r}   # s",
              f"accel_time_constant = {p.accel_time_constant!r}   # s",
              f"trail_memory = {p.trail_memory!r}   # s",
              f"front_force_limit = {p.front_force_limit!r}   # N, front force at the circle test's limit",
              f'grip_table = "{p.grip_table}"  # front-axle utilisation : trail ratio (circle test)', ""]
    return "\n".join(lines)


def circle_parameters(columns: Mapping[str, np.ndarray], p: EstimatorParameters) -> tuple[EstimatorParameters,
                                                                                          list[SteadyPoint]]:
    """``p`` with the k_eq table, the total trail and the grip table of a circular test's recording."""
    points = steady_state_points(columns, p)
    ays, ks = fit_keq_table(points)
    p2 = dataclasses.replace(p, keq_table=format_keq_table(ays, ks))
    p3 = dataclasses.replace(p2, total_trail=fit_total_trail(points, p2), model_trail=fit_model_trail(points, p2))
    top = max(points, key=lambda pt: pt.lateral_accel)
    return dataclasses.replace(p3, grip_table=fit_grip_table(points, p3),
                               front_force_limit=steady_front_force(top, p3)), points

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
   for the product's fusion :func:`fit_model_trail` its force model's trail t_0 the same way from
   ``T = t_0 F_yf / i_s`` (``F_yf = m b f_y / l`` in a steady turn, f_y the roll-compensated a_y)
   and :func:`fit_grip_table` its grip table: in each bin the trail ratio ``T / (t_0 F_yf / i_s)``
   against the front axle's utilisation, |a_y| over the test's largest steady |a_y| (the circle
   is run to the limit), and the front force at that limit (``front_force_limit``).
2. **Tuning** on the tuning manoeuvres (:func:`tune`): first the DO, which minimises its own RMSE
   (the DO ships as an output of its own): a golden-section search on log L, then Nelder-Mead on
   the logarithms of L and the friction compensation's two velocities (:data:`DO_TUNED`); then the
   product's fusion in two stages, its model branch on the model torque's own error
   (:data:`MODEL_TUNED`) and then the DO's corrections on the fusion's (:data:`FUSION_TUNED`), each
   by Nelder-Mead on their logarithms for :func:`fusion_objective`; then the paper's Q
   (``process_noise_v``, ``process_noise_r``) and R for that filter's mean RMSE over the
   manoeuvres. One set results, for every scenario.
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

#: where the searches start (engineering guesses, those of the product's fusion from the design work that
#: docs/fusion.md describes), so that the result depends on the calibration's inputs only, not on the
#: calibration file installed before it
TUNING_START = {"process_noise_v": 0.05, "process_noise_r": 0.005, "measurement_noise": 0.25,
                "friction_velocity": 0.001, "friction_velocity_time_constant": 0.02,
                "model_time_constant": 0.01, "accel_time_constant": 0.0015, "dr_relaxation_length": 0.4,
                "dr_consistency_ratio": 1.5, "dr_linear_consistency_ratio": 3.0, "dr_consistency_time": 0.1,
                "roughness_threshold": 0.19, "roughness_width": 0.005, "fusion_crossover": 0.001,
                "doubt_crossover": 0.5, "innovation_time_constant": 0.7, "stiction_factor": 0.2,
                "stiction_velocity": 0.04, "gain_process_noise": 0.003, "gain_limit_process_noise": 0.3,
                "trail_memory": 2000.0, "offset_memory": 3.0, "gain_significance": 0.8}
#: the DO's tuned parameters (with L from a golden-section search first)
DO_TUNED = ("observer_bandwidth", "friction_velocity", "friction_velocity_time_constant")
#: the product fusion's model branch, tuned first on its own error (no DO)
MODEL_TUNED = ("model_time_constant", "accel_time_constant", "dr_relaxation_length", "dr_consistency_ratio",
               "dr_linear_consistency_ratio", "dr_consistency_time", "roughness_threshold", "roughness_width")
#: then, with the model branch fixed, how the fusion uses the DO
FUSION_TUNED = ("fusion_crossover", "doubt_crossover", "innovation_time_constant", "stiction_factor",
                "stiction_velocity", "gain_process_noise", "gain_limit_process_noise", "trail_memory",
                "offset_memory", "gain_significance")
#: every tuned parameter of the product's fusion
FORCE_TUNED = MODEL_TUNED + FUSION_TUNED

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
    force model reads it."""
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
    n = t.size
    # Python floats, not numpy scalars: the estimator's arithmetic on numpy scalars is about twice
    # as slow, with the same IEEE results (the FMU is given Python floats too)
    dts = np.diff(t, prepend=t[0]).tolist() if step is None else [float(step)] * n
    est = FusionEstimator(p)
    names = REPLAY_OUTPUTS
    get = operator.attrgetter(*names)
    rows = [get(est.out)] if n else []
    step_once = est.step
    samples = zip(dts, *(x.tolist() for x in _inputs(columns)), strict=True)
    next(samples, None)  # row 0: the outputs after initialisation, no step
    rows.extend(get(step_once(*sample)) for sample in samples)
    rows = np.array(rows, dtype=float).reshape(n, len(names))
    return {name: rows[:, j].copy() for j, name in enumerate(names)}


def _rmse(columns: Mapping[str, np.ndarray], estimate: np.ndarray, settle: float) -> float:
    t = np.asarray(columns["time"])
    sel = t - t[0] >= settle
    return float(np.sqrt(np.mean((estimate[sel] - np.asarray(columns[SIGNALS["torque"]])[sel]) ** 2)))


def _do_series(cols: Mapping[str, np.ndarray], p: EstimatorParameters) -> tuple[np.ndarray, np.ndarray]:
    """The DO's torque (N.m) and its friction velocity's magnitude (m/s) over a recording, as the
    estimator runs it (row 0: no step yet)."""
    t = np.asarray(cols["time"], dtype=float)
    obs = DisturbanceObserver(p)
    _, _, _, _, cur, x = _inputs(cols)
    est, speed = np.zeros(t.size), np.zeros(t.size)
    dts = np.diff(t, prepend=t[0])
    for i in range(1, t.size):
        est[i] = obs.update(cur[i], x[i], dts[i])
        speed[i] = abs(obs.friction_velocity_estimate)
    return est, speed


def _do_rmse(recordings, p: EstimatorParameters, settle: float) -> float:
    return sum(_rmse(cols, _do_series(cols, p)[0], settle) for cols in recordings) / len(recordings)


@dataclasses.dataclass(frozen=True)
class Branches:
    """What the product's fusion is fed over one recording, as :class:`FusionEstimator` feeds it
    (N.m, m/s, rad/s, m/s2; ``active``: the model-based parts run), and the truth and DR's and
    the DO's torques it is judged against."""

    time: np.ndarray
    dt: np.ndarray
    active: np.ndarray
    speed: np.ndarray
    yaw_rate: np.ndarray
    lateral_accel: np.ndarray
    torque_do: np.ndarray
    rack_speed: np.ndarray
    torque_linear: np.ndarray
    torque_dr: np.ndarray
    truth: np.ndarray


def branches(cols: Mapping[str, np.ndarray], p: EstimatorParameters) -> Branches:
    """The DO and DR run over a recording with ``p`` (neither depends on the fusion's parameters)."""
    from .dr import DynamicsReconstruction

    t = np.asarray(cols["time"], dtype=float)
    tdo, rack_speed = _do_series(cols, p)
    d, u, r, ay, _, _ = _inputs(cols)
    dts = np.diff(t, prepend=t[0])
    dr = DynamicsReconstruction(p)
    linear, torque, active = np.zeros(t.size), np.zeros(t.size), np.zeros(t.size, dtype=bool)
    for i in range(1, t.size):
        rec = dr.reconstruct(d[i], u[i], r[i], ay[i], dts[i])
        if rec is not None:
            linear[i], torque[i], active[i] = rec.torque_linear, rec.torque, True
    return Branches(t, dts, active, u, r, ay, tdo, rack_speed, linear, torque,
                    np.asarray(cols[SIGNALS["torque"]], dtype=float))


def fusion_series(b: Branches, p: EstimatorParameters, *, model_only: bool = False) -> np.ndarray:
    """The product's fusion (:class:`ForceFusion`) over one recording's :class:`Branches`, as
    :class:`FusionEstimator` runs it: the same samples, the same stand-down (row 0: no step yet,
    the DO's torque). ``model_only``: its model torque before the DO's corrections
    (:attr:`ForceFusion.model`) instead."""
    fusion = ForceFusion(p)
    est = np.empty(b.time.size)
    est[0] = 0.0 if model_only else b.torque_do[0]
    step = fusion.step
    for i in range(1, b.time.size):
        if not b.active[i]:
            fusion.reset()
            est[i] = 0.0 if model_only else b.torque_do[i]
            continue
        value = step(b.yaw_rate[i], b.lateral_accel[i], b.torque_do[i], b.dt[i], b.speed[i], b.torque_linear[i],
                     b.rack_speed[i])
        est[i] = fusion.model if model_only else value
    return est


def _errors(b: Branches, estimate: np.ndarray, settle: float) -> tuple[float, float]:
    """(RMSE, maximum error) of ``estimate`` against the truth after ``settle`` s, N.m."""
    sel = b.time - b.time[0] >= settle
    e = estimate[sel] - b.truth[sel]
    return float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e)))


#: the weight of a manoeuvre where the fusion does worse than its better input, per unit of the log of
#: the excess (RMSE; the maximum error with half of it)
LOSS_WEIGHT = 4.0


_WORKER_SERIES: list[Branches] = []


def _set_worker_series(series: list[Branches]) -> None:
    global _WORKER_SERIES
    _WORKER_SERIES = series


def _worker_errors(index: int, p: EstimatorParameters, settle: float, model_only: bool) -> tuple[float, float]:
    b = _WORKER_SERIES[index]
    return _errors(b, fusion_series(b, p, model_only=model_only), settle)


class FusionErrors:
    """The fusion's (RMSE, maximum error) on each of ``series``, computed on ``workers`` processes
    (each holds the series from the start; only the parameters travel)."""

    def __init__(self, series: Sequence[Branches], settle: float, workers: int = 1) -> None:
        self.series, self.settle = list(series), settle
        self._pool = None
        if workers > 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_set_worker_series, initargs=(self.series,))

    def __call__(self, p: EstimatorParameters, model_only: bool = False) -> list[tuple[float, float]]:
        n = len(self.series)
        if self._pool is None:
            return [_errors(b, fusion_series(b, p, model_only=model_only), self.settle) for b in self.series]
        # the longest first, so that the workers finish together
        order = sorted(range(n), key=lambda i: -self.series[i].time.size)
        futures = {i: self._pool.submit(_worker_errors, i, p, self.settle, model_only) for i in order}
        return [futures[i].result() for i in range(n)]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()


def error_floor(p: EstimatorParameters) -> float:
    """The error below which the tuning does not tell estimates apart, N.m: the current sensor's
    offset of its data sheet (``current_offset``) as torque, ``I_0 G K l_arm / i_s`` (0.17 N.m for
    the shipped rack). The DO cannot be held to less, and so neither can the truth the bench is
    compared against on a real rig."""
    return p.current_offset * p.motor_to_rack_ratio * p.motor_torque_constant * p.steering_arm / p.steering_ratio


def objective_value(series: Sequence[Branches], errors: Sequence[tuple[float, float]], settle: float, *,
                    model_only: bool = False, floor: float = 0.0) -> float:
    """:func:`fusion_objective` from the fusion's errors on each series."""
    total = 0.0
    for b, (rmse, worst) in zip(series, errors, strict=True):
        total += math.log(rmse + floor) + 0.5 * math.log(worst + floor)
        if not model_only:
            (dr_rmse, dr_max), (do_rmse, do_max) = _errors(b, b.torque_dr, settle), _errors(b, b.torque_do, settle)
            total += LOSS_WEIGHT * (max(0.0, math.log(rmse / min(dr_rmse, do_rmse)))
                                    + 0.5 * max(0.0, math.log(worst / min(dr_max, do_max))))
    return total / len(series)


def fusion_objective(series: Sequence[Branches], p: EstimatorParameters, settle: float, *,
                     model_only: bool = False) -> float:
    """What the tuning minimises: the mean over the manoeuvres of ``log(RMSE + e_0) + 0.5
    log(max error + e_0)`` of the fusion (or of its model torque alone), ``e_0`` the
    :func:`error_floor`, plus, where the fusion's RMSE or maximum error is above that of the better
    of DR and the DO, :data:`LOSS_WEIGHT` times the log of the excess (half for the maximum error).
    Logarithms, so that a manoeuvre in the linear range, whose errors are a tenth of one at the
    limit, weighs as much in relative terms; the floor, so that halving an error already below the
    current sensor's own offset (0.04 -> 0.02 N.m) does not weigh as much as halving one of 1 N.m;
    the maximum error with half the weight, as the evaluation judges both; and the excess over the
    better input because the fusion exists to beat both (the model torque alone is not held to that)."""
    errors = [_errors(b, fusion_series(b, p, model_only=model_only), settle) for b in series]
    return objective_value(series, errors, settle, model_only=model_only, floor=error_floor(p))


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
         fusion_evaluations: int = 600, workers: int = 1, log=print) -> tuple[EstimatorParameters, dict[str, Any]]:
    """Tune the DO, then the product's fusion in two stages, then the paper's Q and R, on
    ``recordings`` (see the module docstring); return the tuned parameters and a record of the
    search (objective values, evaluations)."""
    p = dataclasses.replace(p, **TUNING_START)

    def with_l(log_l: float) -> EstimatorParameters:
        return dataclasses.replace(p, observer_bandwidth=float(math.exp(log_l)))

    log_l = _golden(lambda x: _do_rmse(recordings, with_l(x), settle), *map(math.log, bandwidth_range))
    p_do, do_rmse, n_do = _nelder_mead(lambda q: _do_rmse(recordings, q, settle), with_l(log_l), DO_TUNED,
                                       max_evaluations)
    log(f"DO: bandwidth L = {p_do.observer_bandwidth:.4g} rad/s, friction read at a "
        f"{p_do.friction_velocity_time_constant * 1e3:.3g} ms velocity, tanh velocity "
        f"{p_do.friction_velocity * 1e3:.3g} mm/s (mean RMSE {do_rmse:.4f} N.m, {n_do} evaluations)")

    series = [branches(c, p_do) for c in recordings]
    errors = FusionErrors(series, settle, workers)
    floor = error_floor(p_do)
    try:
        p_model, model_obj, n_model = _nelder_mead(
            lambda q: objective_value(series, errors(q, model_only=True), settle, model_only=True, floor=floor), p_do,
            MODEL_TUNED, fusion_evaluations // 3)
        log("fusion, model branch: " + ", ".join(f"{n} {getattr(p_model, n):.4g}" for n in MODEL_TUNED)
            + f" (objective {model_obj:.4f}, {n_model} evaluations)")
        p_f, fusion_obj, n_fusion = _nelder_mead(lambda q: objective_value(series, errors(q), settle, floor=floor),
                                                 p_model, FUSION_TUNED, fusion_evaluations)
        force_rmse = float(np.mean([e[0] for e in errors(p_f)]))
    finally:
        errors.close()
    log("fusion, the DO's corrections: " + ", ".join(f"{n} {getattr(p_f, n):.4g}" for n in FUSION_TUNED)
        + f" (objective {fusion_obj:.4f}, mean RMSE {force_rmse:.4f} N.m, {n_fusion} evaluations)")

    def paper_rmse(q: EstimatorParameters) -> float:
        return float(np.mean([_rmse(c, run_estimator(c, q)["torque_fusion_paper"], settle) for c in recordings]))

    best, paper, n_paper = _nelder_mead(paper_rmse, p_f, ("process_noise_v", "process_noise_r", "measurement_noise"),
                                        max_evaluations)
    log(f"paper's fusion: Q = diag({best.process_noise_v:.4g}, {best.process_noise_r:.4g}), "
        f"R = {best.measurement_noise:.4g} (mean RMSE {paper:.4f} N.m, {n_paper} evaluations)")
    return best, {"do_rmse": do_rmse, "fusion_rmse": force_rmse, "fusion_objective": fusion_obj,
                  "fusion_paper_rmse": paper, "evaluations": n_do + n_model + n_fusion + n_paper}


def calibration_toml(p: EstimatorParameters, provenance: Mapping[str, Any]) -> str:
    """The text of ``calibration.toml`` for parameters ``p``: the circle test's results under
    ``[dr]`` and ``[circle]``, every tuned parameter under ``[tuning]``, each with its unit."""
    units = {f.name: f.metadata.get("unit", "-") for f in dataclasses.fields(p)}
    lines = ["# Calibrated and tuned estimator constants, written by `sbw-fusion calibrate`",
             "# (sbw_estimator/calibration.py). Do not edit by hand: rerun the calibration.", "#"]
    lines += [f"# {k}: {v}" for k, v in provenance.items()]
    lines += ["", "[dr]",
              f"total_trail = {p.total_trail!r}        # m, caster plus pneumatic trail (circle test, linear range)",
              f'keq_table = "{p.keq_table}"  # |a_y| m/s2 : k_eq N/rad (circle test)',
              "", "[tuning]"]
    tuned = (*DO_TUNED, "process_noise_v", "process_noise_r", "measurement_noise", *FORCE_TUNED)
    lines += [f"{name} = {getattr(p, name)!r}   # {units[name]}" for name in tuned]
    lines += [f"model_trail = {p.model_trail!r}   # m, the force model's trail (circle test, linear range)",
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

"""Disturbance observer (sbw_estimator.do) on racks simulated here, independent of the package and the plant.

Rack: ``M Ẍ = G K I - F_f(Ẋ) - F_std`` with the estimator's own M, G, K and friction model (so the
simulation and the observer agree on everything but the load), X and the actual current I sampled every
1 ms. Two simulations:

- closed loop: a continuous PID position controller (the plant's gains) and a first-order current loop
  (0.8 ms), integrated with a 50 µs semi-implicit Euler step, holding the rack against a load step;
- prescribed motion: X(t) given in closed form, I(t) from the inverse dynamics, with Coulomb and viscous
  friction; a run without the load step is subtracted, which leaves the observer's step response alone
  (the observer is linear in the current, and the friction compensation sees the same X in both runs).

Answers: the designed first-order lag with time constant 1/L, the load force converted by virtual work
(T = F l_arm / i_s), and for white current noise the variance of a first-order discrete filter.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import curve_fit

from sbw_estimator.do import DisturbanceObserver
from sbw_estimator.params import EstimatorParameters

DT = 1e-3


def params(**changes) -> EstimatorParameters:
    """The estimator's parameters with a fast velocity filter and no friction unless given; a Coulomb
    level without a breakaway level has none above it (no Stribeck peak)."""
    base = dict(observer_bandwidth=40.0, velocity_time_constant=0.002, coulomb_friction=0.0, viscous_friction=0.0)
    changes.setdefault("static_friction", changes.get("coulomb_friction", 0.0))
    return EstimatorParameters(**{**base, **changes})


def force_to_torque(p: EstimatorParameters, force: float) -> float:
    return force * p.steering_arm / p.steering_ratio


def closed_loop_rack(p: EstimatorParameters, duration: float, load, x_ref: float = 0.01, sub: int = 20,
                     kp: float = 4.0e6, ki: float = 1.5e7, kd: float = 1.1e5, tau_i: float = 8e-4):
    """Samples (X, I) every DT of the rack held at x_ref by a PID against the load force load(t).

    Starts at rest in equilibrium with load(0) (integrator and current preloaded)."""
    M, gk, cv = p.rack_equivalent_mass, p.motor_to_rack_ratio * p.motor_torque_constant, p.viscous_friction
    assert p.coulomb_friction == 0.0  # a held rack with Coulomb friction sticks: not this simulation
    h = DT / sub
    g_i = 1.0 - math.exp(-h / tau_i)
    x, v = x_ref, 0.0
    current = load(0.0) / gk
    integral = current * gk / ki
    n = int(round(duration / DT))
    xs, cs = np.empty(n), np.empty(n)
    for k in range(n):
        xs[k], cs[k] = x, current
        t0 = k * DT
        for j in range(sub):
            e = x_ref - x
            integral += e * h
            command = (kp * e + ki * integral - kd * v) / gk
            current += g_i * (command - current)
            v += h * (gk * current - cv * v - load(t0 + j * h)) / M
            x += h * v
    return xs, cs


def observe(p: EstimatorParameters, currents, positions) -> np.ndarray:
    do = DisturbanceObserver(p)
    return np.array([do.update(float(i), float(x), DT) for i, x in zip(currents, positions, strict=True)])


def first_order_fit(t: np.ndarray, y: np.ndarray) -> float:
    """Least-squares time constant of y = 1 - exp(-t / τ)."""
    (tau,), _ = curve_fit(lambda t, tau: 1.0 - np.exp(-t / tau), t, y, p0=[0.02])
    return float(tau)


def time_to_63_percent(t: np.ndarray, y: np.ndarray) -> float:
    level = 1.0 - math.exp(-1.0)
    i = int(np.argmax(y >= level))
    assert i > 0 and np.all(y[:i] < level)
    return float(t[i - 1] + (t[i] - t[i - 1]) * (level - y[i - 1]) / (y[i] - y[i - 1]))


# ---------------------------------------------------------------- closed loop


@pytest.mark.parametrize(("bandwidth", "viscous"), [(40.0, 0.0), (40.0, 2500.0), (25.0, 2500.0)])
def test_load_step_on_a_position_controlled_rack(bandwidth: float, viscous: float) -> None:
    p = params(observer_bandwidth=bandwidth, viscous_friction=viscous)
    t_step, f0, f1 = 0.2005, 500.0, 3500.0  # the step falls between two samples, as a real one does
    xs, cs = closed_loop_rack(p, t_step + 8.0 / bandwidth, lambda t: f1 if t >= t_step else f0)
    assert np.ptp(xs) > 1e-4  # the load does move the rack: the observer must see its acceleration
    torque = observe(p, cs, xs)
    t = np.arange(len(torque)) * DT
    before = torque[(t > 0.05) & (t < t_step)]
    assert np.abs(before - force_to_torque(p, f0)).max() < 1e-6 * force_to_torque(p, f0)
    after = t >= t_step
    y = (torque[after] - force_to_torque(p, f0)) / force_to_torque(p, f1 - f0)
    ts = t[after] - t_step
    tau = first_order_fit(ts[ts <= 6.0 / bandwidth], y[ts <= 6.0 / bandwidth])
    assert tau == pytest.approx(1.0 / bandwidth, rel=0.05)
    assert y[-1] == pytest.approx(1.0, abs=0.005)  # e^-8 of the step left after 8 time constants



@pytest.mark.parametrize("bandwidth", [40.0, 80.0])
def test_closed_loop_63_percent_time_is_one_over_l(bandwidth: float) -> None:
    p = params(observer_bandwidth=bandwidth)
    t_step, f0, f1 = 0.2005, 500.0, 3500.0
    xs, cs = closed_loop_rack(p, t_step + 8.0 / bandwidth, lambda t: f1 if t >= t_step else f0)
    torque = observe(p, cs, xs)
    t = np.arange(len(torque)) * DT
    after = t >= t_step
    y = (torque[after] - force_to_torque(p, f0)) / force_to_torque(p, f1 - f0)
    ts = t[after] - t_step
    assert time_to_63_percent(ts, y) == pytest.approx(1.0 / bandwidth, rel=0.05)
    assert first_order_fit(ts[ts <= 6.0 / bandwidth], y[ts <= 6.0 / bandwidth]) == pytest.approx(1.0 / bandwidth,
                                                                                                 rel=0.05)

def test_white_current_noise_leaves_the_estimate_unbiased() -> None:
    p = params()
    load = 2500.0
    xs, cs = closed_loop_rack(p, 6.0, lambda t: load if t >= 0.1 else 0.0)
    rng = np.random.default_rng(20240611)
    sigma = 0.6  # A per sample, the plant's white component
    torque = observe(p, cs + rng.normal(0.0, sigma, len(cs)), xs)
    window = torque[1500:]
    truth = force_to_torque(p, load)
    assert window.mean() == pytest.approx(truth, rel=0.01)
    # the spread is that of the exact first-order discretisation of the observer: var = σ² (1 - α) / (1 + α)
    alpha = math.exp(-p.observer_bandwidth * DT)
    spread = sigma * p.motor_to_rack_ratio * p.motor_torque_constant * math.sqrt((1 - alpha) / (1 + alpha))
    assert window.std() == pytest.approx(force_to_torque(p, spread), rel=0.1)


# ---------------------------------------------------------------- prescribed motion


def prescribed(p: EstimatorParameters, n: int, load, amplitude: float = 0.005, freq: float = 1.0):
    """(X, I) samples of X = 0.01 + A sin(ω t) against the load force load(t), friction included."""
    t = np.arange(n) * DT
    w = 2 * math.pi * freq
    x = 0.01 + amplitude * np.sin(w * t)
    v = amplitude * w * np.cos(w * t)
    acc = -amplitude * w * w * np.sin(w * t)
    friction = p.coulomb_friction * np.tanh(v / p.friction_velocity) + p.viscous_friction * v
    force = p.rack_equivalent_mass * acc + friction + np.array([load(ti) for ti in t])
    return x, force / (p.motor_to_rack_ratio * p.motor_torque_constant)


@pytest.mark.parametrize("bandwidth", [25.0, 40.0])
def test_load_step_under_prescribed_motion_with_friction(bandwidth: float) -> None:
    p = params(observer_bandwidth=bandwidth, coulomb_friction=250.0, viscous_friction=2500.0)
    t_step, f0, f1 = 0.5005, 300.0, 2300.0
    n = int(round((t_step + 8.0 / bandwidth) / DT))
    x, i_step = prescribed(p, n, lambda t: f1 if t >= t_step else f0)
    _, i_flat = prescribed(p, n, lambda t: f0)
    y = (observe(p, i_step, x) - observe(p, i_flat, x)) / force_to_torque(p, f1 - f0)
    t = np.arange(n) * DT
    assert np.abs(y[t < t_step]).max() < 1e-9
    ts, ys = t[t >= t_step] - t_step, y[t >= t_step]
    assert time_to_63_percent(ts, ys) == pytest.approx(1.0 / bandwidth, rel=0.05)
    assert first_order_fit(ts[ts <= 6 / bandwidth], ys[ts <= 6 / bandwidth]) == pytest.approx(1.0 / bandwidth,
                                                                                               rel=0.05)
    assert ys[-1] == pytest.approx(1.0, abs=0.005)


def test_friction_compensation_recovers_a_constant_load_in_motion() -> None:
    """Away from velocity reversals (where the filtered velocity lags), T_do is the load torque: the friction
    model is subtracted, not estimated as load."""
    p = params(coulomb_friction=250.0, viscous_friction=2500.0)
    load = 1800.0
    n = 3000
    x, i = prescribed(p, n, lambda t: load)
    torque = observe(p, i, x)
    t = np.arange(n) * DT
    speed = np.abs(0.005 * 2 * math.pi * np.cos(2 * math.pi * t))
    fast = (t > 0.5) & (speed > 0.02)  # |Ẋ| > 10 v_f: tanh saturated, and no reversal within 10 ms
    err = np.abs(torque[fast] - force_to_torque(p, load))
    # what is left is the observer's response to its velocity estimate's lag: M Ẍ and c_v Ẋ over ~2.5 ms
    assert err.max() < 0.02 * force_to_torque(p, load)

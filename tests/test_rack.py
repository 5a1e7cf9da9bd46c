"""The SBW rack actuator against analytic answers."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from vehicle_models.params import ParameterError
from vehicle_models.rack import (
    CurrentSensorParameters,
    RackActuator,
    RackParameters,
    equivalent_mass,
    friction_force,
)
from vehicle_models.steering import SteeringLinkage

LINK = SteeringLinkage()
RISE_TIME_LIMIT = 0.060  # s: the README states the 10-90 % rise time of the default actuator


def _actuator(**changes) -> RackActuator:
    return RackActuator(dataclasses.replace(RackParameters(), **changes), CurrentSensorParameters(), LINK)


def step_response(act: RackActuator, angle: float, load: float, h: float = 1e-3, n: int = 1500):
    """Rack position normalised by its reference after a handwheel step at t = 0."""
    xs = np.empty(n)
    for k in range(n):
        act.advance(angle, load, h)
        xs[k] = act.position
    return np.arange(1, n + 1) * h, xs / act.reference(angle)


def rise_time(t: np.ndarray, y: np.ndarray) -> float:
    return float(t[np.argmax(y >= 0.9)] - t[np.argmax(y >= 0.1)])


def test_equivalent_mass_by_free_acceleration() -> None:
    """With control and friction off, a constant load gives x = -F t^2 / (2 M)."""
    act = _actuator(position_kp=0.0, position_ki=0.0, position_kd=0.0, coulomb_friction=0.0,
                    static_friction=0.0, viscous_friction=0.0, cogging_torque=0.0)
    rp = act.rp
    m_expected = (rp.rack_mass + rp.motor_inertia * rp.motor_to_rack_ratio**2
                  + 2 * rp.wheel_steer_inertia / LINK.steering_arm**2)
    assert equivalent_mass(rp, LINK) == pytest.approx(m_expected, rel=1e-12)
    force, t_end = 1000.0, 0.2
    act.advance(0.0, force, t_end)
    # semi-implicit Euler: x_n = -a h^2 n (n + 1) / 2
    n = round(t_end / rp.rack_solver_step)
    exact_discrete = -force / m_expected * rp.rack_solver_step**2 * n * (n + 1) / 2
    assert act.position == pytest.approx(exact_discrete, rel=1e-9)
    assert act.position == pytest.approx(-force * t_end**2 / (2 * m_expected), rel=2e-3)


def test_step_rise_time_and_overshoot() -> None:
    t, y = step_response(_actuator(), angle=1.0, load=0.0)
    assert rise_time(t, y) < RISE_TIME_LIMIT
    assert y.max() < 1.10
    assert abs(y[-1] - 1.0) < 0.01


def test_step_under_load_settles_without_offset() -> None:
    t, y = step_response(_actuator(), angle=1.0, load=2000.0, n=3000)
    assert abs(y[-1] - 1.0) < 0.01  # the integrator removes the load's offset


@pytest.mark.parametrize("force", [500.0, 3000.0, -6000.0])
def test_steady_current_at_rest_equals_force_over_gk(force: float) -> None:
    act = _actuator()
    act.advance(0.3, force, 5.0)
    expected = force / act.gk
    cog = act.rp.cogging_torque / act.rp.motor_torque_constant  # bound of the cogging share, A
    assert abs(act.velocity) < 1e-5  # at rest: 10 um/s is 0.1 % of the rack speed of a slow turn
    assert act.current == pytest.approx(expected, rel=0.02, abs=cog)


def test_steady_current_while_moving_includes_friction_share() -> None:
    """A handwheel ramp moves the rack at constant speed: I = (F + F_f(v)) / (G K)."""
    act = _actuator()
    force, rate, h = 2000.0, 0.5, 1e-3  # N, rad/s at the handwheel
    n, last = 3000, 500  # the handwheel command is a staircase of 1 ms: average the last 0.5 s
    currents, x0 = [], 0.0
    for k in range(n):
        act.advance(rate * (k + 1) * h, force, h)
        if k == n - last - 1:
            x0 = act.position
        if k >= n - last:
            currents.append(act.current)
    v = LINK.steering_arm * rate / LINK.steering_ratio
    assert (act.position - x0) / (last * h) == pytest.approx(v, rel=0.01)
    expected = (force + friction_force(act.rp, v)) / act.gk
    current = float(np.mean(currents))
    assert current == pytest.approx(expected, rel=0.02)
    # the friction share is not negligible: dropping it would fail the check
    assert abs(force / act.gk - current) > 0.02 * abs(current)


def test_friction_is_odd_and_has_stribeck_peak() -> None:
    rp = RackParameters()
    assert friction_force(rp, 0.0) == 0.0
    for v in (1e-4, 1e-3, 0.01, 0.1):
        assert friction_force(rp, -v) == pytest.approx(-friction_force(rp, v), rel=1e-12)
    near = friction_force(rp, 3 * rp.friction_smoothing_velocity)
    far = friction_force(rp, 5 * rp.stribeck_velocity) - rp.viscous_friction * 5 * rp.stribeck_velocity
    assert near > far  # breakaway above Coulomb
    assert far == pytest.approx(rp.coulomb_friction, rel=1e-3)


def test_current_noise_is_coloured_and_seeded() -> None:
    """Measured current: offset, white plus Gauss-Markov noise (correlated), reproducible."""

    def record(seed: int, n: int = 20000) -> np.ndarray:
        act = RackActuator(RackParameters(), dataclasses.replace(CurrentSensorParameters(), noise_seed=seed), LINK)
        return np.array([act.measure_current(1e-3) for _ in range(n)])

    sp = CurrentSensorParameters()
    a, b, c = record(1), record(1), record(2)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.mean() == pytest.approx(sp.current_offset, abs=0.1)
    total_std = math.hypot(sp.current_noise, sp.current_colored_noise)
    assert a.std() == pytest.approx(total_std, rel=0.1)
    e = a - a.mean()
    lag = 10  # 10 ms, half the correlation time
    rho = np.dot(e[:-lag], e[lag:]) / np.dot(e, e)
    expected = sp.current_colored_noise**2 * math.exp(-lag * 1e-3 / sp.current_colored_time_constant) / total_std**2
    assert rho == pytest.approx(expected, abs=0.05)
    assert rho > 0.2  # clearly not white
    steps = np.unique(np.round(np.diff(np.unique(a)) / sp.current_resolution, 6))
    assert steps.min() >= 1.0  # quantised to the ADC step


@pytest.mark.parametrize(
    ("name", "value"),
    [("rack_mass", -1.0), ("motor_torque_constant", 0.0), ("max_current", math.nan)],
)
def test_bad_rack_parameter_names_itself(name: str, value: float) -> None:
    with pytest.raises(ParameterError, match=name) as info:
        dataclasses.replace(RackParameters(), **{name: value})
    assert "allowed" in str(info.value)


def test_current_noise_ignores_step_jitter_and_keeps_its_state_across_a_step_change() -> None:
    """A host that keeps time in integer nanoseconds (libcosim) passes steps that differ from
    1 ms in the last bit: the noise must be the same as with exact 1 ms steps. A real change of
    the step re-discretises the Gauss-Markov process without resetting its value."""
    from vehicle_models.sensors import GaussMarkov

    def run(steps):
        act = RackActuator(RackParameters(), CurrentSensorParameters(noise_seed=3), SteeringLinkage())
        return [act.measure_current(h) for h in steps]

    h = 1e-3
    jitter = [h * (1.0 + s * 2.2e-16) for s in np.tile([1.0, -1.0, 3.0, 0.0], 50)]
    assert run(jitter) == run([h] * 200)

    gm = GaussMarkov(0.3, 0.02, h)
    for w in (1.0, -0.5, 2.0):
        gm.step(w)
    before = gm.value
    gm.resample(2e-3)
    assert gm.value == before and gm.h == 2e-3
    assert gm.phi == pytest.approx(math.exp(-2e-3 / 0.02), rel=1e-15)
    assert gm.gain == pytest.approx(0.3 * math.sqrt(1.0 - math.exp(-4e-3 / 0.02)), rel=1e-15)
    assert gm.same_step(2e-3 * (1 + 1e-12)) and not gm.same_step(2.0001e-3)

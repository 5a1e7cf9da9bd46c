"""Driver manoeuvres against their definitions."""

from __future__ import annotations

import math

import pytest

from vehicle_models.driver import (
    ISO3888_OFFSET,
    ISO3888_SECTIONS,
    Driver,
    DriverParameters,
    dlc_path,
    read_steering_csv,
)
from vehicle_models.params import ParameterError


def test_dlc_path_follows_iso3888_sections() -> None:
    s = ISO3888_SECTIONS
    start = 10.0
    edges = [start + sum(s[:k]) for k in range(7)]
    assert s == (15.0, 30.0, 25.0, 25.0, 15.0, 15.0)
    for x in (start - 5.0, edges[0], edges[1] - 0.01):
        assert dlc_path(x, start) == 0.0  # lane 1
    for x in (edges[2], 0.5 * (edges[2] + edges[3]), edges[3]):
        assert dlc_path(x, start) == pytest.approx(ISO3888_OFFSET)  # lane 3
    for x in (edges[4], edges[5], edges[6] + 50.0):
        assert dlc_path(x, start) == pytest.approx(0.0, abs=1e-12)  # lane 5 and after
    mid = 0.5 * (edges[1] + edges[2])
    assert dlc_path(mid, start) == pytest.approx(0.5 * ISO3888_OFFSET)  # quintic is symmetric
    # smooth: no jump anywhere along the course
    ys = [dlc_path(start + 0.01 * k, start) for k in range(13000)]
    assert max(abs(b - a) for a, b in zip(ys, ys[1:], strict=False)) < 0.01


def test_open_loop_profiles() -> None:
    sine = Driver(DriverParameters(maneuver="sine", sine_amplitude=0.4, sine_frequency=1.5,
                                   sine_start_time=1.0, sine_cycles=2.0))
    assert sine.open_loop_angle(0.9) == 0.0
    assert sine.open_loop_angle(1.0 + 1 / 6) == pytest.approx(0.4 * math.sin(2 * math.pi * 1.5 / 6))
    assert sine.open_loop_angle(1.0 + 2 / 1.5 + 0.01) == 0.0  # after two cycles
    step = Driver(DriverParameters(maneuver="step", step_amplitude=-0.6, step_time=0.5, step_rate=3.0))
    assert step.open_loop_angle(0.5) == 0.0
    assert step.open_loop_angle(0.6) == pytest.approx(-0.3)
    assert step.open_loop_angle(2.0) == pytest.approx(-0.6)
    circle = Driver(DriverParameters(maneuver="steady_circle", ramp_rate=0.1, ramp_start_time=2.0, ramp_max=1.0))
    assert circle.open_loop_angle(7.0) == pytest.approx(0.5)
    assert circle.open_loop_angle(100.0) == pytest.approx(1.0)


def test_chirp_sweeps_its_frequency_linearly() -> None:
    """The zero crossings of a linear chirp: phase f0 tau + (f1 - f0) tau^2 / (2 D) = k / 2."""
    p = DriverParameters(maneuver="chirp", sine_amplitude=0.3, sine_frequency=0.2, chirp_end_frequency=2.2,
                         chirp_duration=10.0, sine_start_time=1.0)
    d = Driver(p)
    assert d.open_loop_angle(0.99) == 0.0 and d.open_loop_angle(11.01) == 0.0
    t = [1.0 + 1e-4 * k for k in range(100001)]
    theta = [d.open_loop_angle(x) for x in t]
    assert max(abs(v) for v in theta) == pytest.approx(0.3, rel=1e-6)
    crossings = [t[i] for i in range(1, len(t) - 1) if theta[i - 1] > 0.0 >= theta[i] or theta[i - 1] < 0.0 <= theta[i]]
    rate = (2.2 - 0.2) / 10.0
    for k, tc in enumerate(crossings, start=1):
        tau = (-0.2 + math.sqrt(0.04 + 2.0 * rate * k / 2.0)) / rate  # root of 0.2 tau + rate tau^2 / 2 = k / 2
        assert tc - 1.0 == pytest.approx(tau, abs=2e-4)
    # 12 cycles in all: 24 zero crossings, the last at the very end of the sweep (not counted here)
    assert len(crossings) == 2 * (0.2 * 10 + rate * 100 / 2) - 1


def test_csv_profile_interpolates_and_reports_bad_rows(tmp_path) -> None:
    good = tmp_path / "steer.csv"
    good.write_text("time,handwheel_angle\n0,0\n1,0.5\n3,-0.5\n")
    drv = Driver(DriverParameters(maneuver="csv", csv_path=str(good)))
    assert drv.open_loop_angle(0.5) == pytest.approx(0.25)
    assert drv.open_loop_angle(2.0) == pytest.approx(0.0)
    assert drv.open_loop_angle(10.0) == pytest.approx(-0.5)
    bad = tmp_path / "bad.csv"
    bad.write_text("time,handwheel_angle\n0,0\n1,abc\n")
    with pytest.raises(ValueError, match=r"bad.csv:3"):
        read_steering_csv(bad)
    backwards = tmp_path / "back.csv"
    backwards.write_text("time,handwheel_angle\n0,0\n0,1\n")
    with pytest.raises(ValueError, match="increase"):
        read_steering_csv(backwards)
    with pytest.raises(ValueError, match="header"):
        (tmp_path / "nohead.csv").write_text("1,2\n")
        read_steering_csv(tmp_path / "nohead.csv")


def test_pure_pursuit_steers_towards_the_path() -> None:
    drv = Driver(DriverParameters(maneuver="dlc", course_start=0.0))
    # car 1 m right of a straight path, heading along it: steer left
    assert drv.path_following_angle(-50.0, -1.0, 0.0, 20.0) > 0.0
    # on the path, straight: no steer
    assert drv.path_following_angle(-50.0, 0.0, 0.0, 20.0) == pytest.approx(0.0, abs=1e-12)
    # kinematic check: look-ahead L_d, lateral offset e -> kappa = 2 e / L_d^2
    p = drv.p
    look = p.preview_time * 20.0
    kappa = 2.0 * 1.0 / (look**2 + 1.0)
    expected = p.driver_steering_ratio * (p.driver_wheelbase + p.driver_understeer_gradient * 400.0) * kappa
    assert drv.path_following_angle(-100.0, -1.0, 0.0, 20.0) == pytest.approx(expected, rel=1e-12)


def test_speed_controller_pushes_towards_target_and_saturates() -> None:
    drv = Driver(DriverParameters(maneuver="sine", target_speed=20.0))
    _, acc = drv.step(0.0, 1e-3, 0.0, 0.0, 0.0, 19.0)
    assert acc == pytest.approx(drv.p.speed_gain * 1.0, rel=1e-3)
    _, acc = drv.step(0.0, 1e-3, 0.0, 0.0, 0.0, 0.0)
    assert acc == drv.p.max_accel


def test_unknown_maneuver_is_refused() -> None:
    with pytest.raises(ParameterError, match="maneuver"):
        DriverParameters(maneuver="slalom")


def test_steer_lateral_accel_sets_the_amplitude_of_a_steady_lateral_acceleration() -> None:
    """The amplitude of steer_lateral_accel is i_s (L + K u^2) a / u^2: at the driver model's own
    steady state (delta = (L + K u^2) kappa with kappa = a / u^2) it is a's handwheel angle."""
    u, a = 25.0, 2.0
    base = dict(target_speed=u, steer_lateral_accel=a, driver_wheelbase=2.6, driver_understeer_gradient=0.003,
                driver_steering_ratio=16.0)
    expected = 16.0 * (2.6 + 0.003 * u * u) * a / (u * u)
    sine = Driver(DriverParameters(maneuver="sine", sine_amplitude=5.0, sine_frequency=0.25, sine_start_time=0.0,
                                   **base))
    assert sine.open_loop_angle(1.0) == pytest.approx(expected)  # a quarter period: the crest
    step = Driver(DriverParameters(maneuver="step", step_amplitude=-9.0, step_time=0.0, step_rate=100.0, **base))
    assert step.open_loop_angle(5.0) == pytest.approx(-expected)  # the step keeps its sign
    plain = Driver(DriverParameters(maneuver="sine", sine_amplitude=0.4, sine_frequency=0.25, sine_start_time=0.0))
    assert plain.open_loop_angle(1.0) == pytest.approx(0.4)  # 0: the amplitude is the handwheel angle
    with pytest.raises(ParameterError, match="target_speed"):
        DriverParameters(maneuver="sine", target_speed=0.0, steer_lateral_accel=1.0)

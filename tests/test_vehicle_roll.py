"""Body roll, road bank, the IMU's lever arm and the front grip utilisation, each against a closed form.

Closed forms (vehicle_models/vehicle.py's docstring has the equations and the IMU derivation):

- roll equation linearised with no tire forces: a damped oscillator with ``omega_n^2 = (K_phi -
  m_s g h') / I_x`` and ``zeta = C_phi / (2 sqrt((K_phi - m_s g h') I_x))``;
- steady state of the roll equation: ``K_phi phi = m_s h' (f_y cos phi + g cos theta sin phi)``;
- whole-vehicle roll moment balance in a steady turn: ``sum_axles dFz T = f_y (m_u h_u + m_s
  h_rc) + K_phi phi`` (the plant's lateral transfer, written from the parameters);
- the IMU in a steady turn: ``u r cos phi + g sin(phi + theta)`` at the CG, and the lever-arm
  terms ``(u r - r^2 (y c - z_b s)) c + g sin(phi + theta)`` off it;
- straight on a bank with zero yaw rate: tire forces ``m g sin theta``, reading ``g sin(phi +
  theta)``;
- Magic-Formula peak ``D_y``: half the span of ``F_y`` over slip angle, found numerically.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle_models.plant import PlantSettings, VehiclePlantModel
from vehicle_models.road import RoadParameters
from vehicle_models.sensors import VehicleSensorParameters
from vehicle_models.steering import KingpinGeometry, SteeringLinkage
from vehicle_models.tire import default_tire, lateral_force_and_aligning_moment, peak_lateral_force
from vehicle_models.vehicle import STATE_NAMES, VehicleParameters

EXACT_SENSORS = VehicleSensorParameters(speed_noise=0.0, speed_scale_error=0.0, yaw_rate_noise=0.0, yaw_rate_bias=0.0,
                                        lateral_accel_noise=0.0, lateral_accel_bias=0.0)  # fmt: skip
AT_CG = {"imu_position_x": 0.0, "imu_position_y": 0.0, "imu_position_z": 0.0}
PHI, PHID = STATE_NAMES.index("roll_angle"), STATE_NAMES.index("roll_rate")


def plant(speed: float = 20.0, mu: float = 1.0, bank: float = 0.0, **vehicle) -> VehiclePlantModel:
    return VehiclePlantModel(VehicleParameters(**vehicle), SteeringLinkage(), KingpinGeometry(), default_tire(),
                             RoadParameters(mu=mu, road_bank_angle=bank), EXACT_SENSORS,
                             PlantSettings(speed_init=speed))  # fmt: skip


def steady_turn(p: VehiclePlantModel, delta: float, seconds: float = 15.0) -> None:
    """Constant steer, speed held by a P controller on the true speed, until everything settles."""
    u0 = p.state[0]
    for _ in range(int(seconds * 1000)):
        p.advance(delta, 2.0 * (u0 - p.state[0]), 1e-3)


def test_roll_gradient_and_frequency_are_a_saloons() -> None:
    v = VehicleParameters()
    gradient = math.degrees(v.roll_gradient())
    f_n, zeta = v.roll_natural_frequency(), v.roll_damping_ratio()
    print(f"roll gradient {gradient:.3f} deg/(m/s2), natural frequency {f_n:.3f} Hz, damping ratio {zeta:.3f}")
    assert 0.4 < gradient < 0.8
    assert 1.2 < f_n < 2.0
    assert 0.1 < zeta < 0.7


def test_free_roll_oscillation_is_the_linear_oscillators() -> None:
    """At rest with (almost) no friction the tires carry nothing: the body rolls freely from 0.01 rad."""
    v = VehicleParameters()
    p = plant(speed=0.0, mu=1e-9)
    p.state[PHI] = 0.01
    t, phi = [], []
    for k in range(3000):
        p.advance(0.0, 0.0, 1e-3)
        t.append((k + 1) * 1e-3)
        phi.append(p.state[PHI])
    t, phi = np.array(t), np.array(phi)
    w_n = 2.0 * math.pi * v.roll_natural_frequency()
    zeta = v.roll_damping_ratio()
    w_d = w_n * math.sqrt(1.0 - zeta**2)
    expected = 0.01 * np.exp(-zeta * w_n * t) * (np.cos(w_d * t) + zeta / math.sqrt(1.0 - zeta**2) * np.sin(w_d * t))
    err = np.max(np.abs(phi - expected))
    print(f"free roll: max deviation from the linear oscillator {err:.2e} rad of 1e-2")
    assert err < 2e-5  # sin(phi) ~ phi: the cubic term is ~1e-6 of phi at 0.01 rad


@pytest.mark.parametrize("imu", ["cg", "offset"])
def test_steady_turn_roll_load_transfer_and_imu_reading(imu) -> None:
    changes = AT_CG if imu == "cg" else {"imu_position_x": 0.6, "imu_position_y": -0.4, "imu_position_z": 0.3}
    changes = {**changes, "roll_centre_height_front": 0.08, "roll_centre_height_rear": 0.12}
    v = VehicleParameters(**changes)
    p = plant(**changes)
    steady_turn(p, 0.03)
    x, o, g = p.state, p.out, v.gravity
    u, r, phi = x[0], x[2], x[PHI]
    d = p.model.derivatives(x, 0.03, 2.0 * (20.0 - u))
    assert max(abs(d[1]), abs(d[2]), abs(d[PHID])) < 1e-6 and abs(x[PHID]) < 1e-7  # settled
    f_y = sum(o.fy[:2]) * math.cos(0.03) / v.mass + sum(o.fy[2:]) / v.mass  # fx sin(delta) is ~1e-3 of it
    assert o.accel_y == pytest.approx(f_y, rel=2e-3)
    assert f_y > 4.0 and phi > 0.03  # a real turn, rolling to the outside (left turn: phi > 0)
    # roll equation at rest: K phi = m_s h' (f_y cos phi + g sin phi)
    msh = v.sprung_mass * v.roll_lever
    assert v.roll_stiffness * phi == pytest.approx(msh * (o.accel_y * math.cos(phi) + g * math.sin(phi)), rel=1e-6)
    # lateral load transfer: elastic through the springs, geometric through the roll centres, unsprung
    m_s, L = v.sprung_mass, v.wheelbase
    transfer = 0.5 * (o.fz[1] - o.fz[0]) * v.track_front + 0.5 * (o.fz[3] - o.fz[2]) * v.track_rear
    geometric = o.accel_y * (m_s * (v.cg_to_rear_axle * v.roll_centre_height_front
                                    + v.cg_to_front_axle * v.roll_centre_height_rear) / L
                             + 2.0 * (v.unsprung_mass_front + v.unsprung_mass_rear) * v.wheel_radius)
    # geometric and unsprung parts use f_y at the elastic-only loads (one fixed-point step): within 1.5 %
    print(f"load transfer {transfer:.2f} N.m, closed form {geometric + v.roll_stiffness * phi:.2f} "
          f"(geometric + unsprung {geometric:.2f}) N.m")
    assert transfer - v.roll_stiffness * phi == pytest.approx(geometric, rel=0.015)
    # the IMU
    y_b = v.imu_position_y
    z_b = v.cg_height + v.imu_position_z - v.roll_axis_height(v.imu_position_x)
    expected = (u * r - r * r * (y_b * math.cos(phi) - z_b * math.sin(phi))) * math.cos(phi) + g * math.sin(phi)
    print(f"steady turn, IMU {imu}: a_y,meas {p.measured[2]:.6f}, closed form {expected:.6f} m/s2, "
          f"f_y {o.accel_y:.4f}, phi {phi:.5f} rad")
    assert p.measured[2] == o.accel_y_imu
    assert p.measured[2] == pytest.approx(expected, abs=2e-5)
    if imu == "cg":  # less only the CG's own roll displacement about the raised roll axis (r^2 z_b sin phi cos phi)
        assert p.measured[2] == pytest.approx(u * r * math.cos(phi) + g * math.sin(phi), abs=1e-3)


def test_straight_on_a_bank_with_zero_yaw_rate() -> None:
    """A PI controller on the yaw rate steers the car straight across a 0.08 rad bank: the tires hold
    m g sin(theta), the body rolls to K phi = m_s h' g sin(theta + phi), the IMU reads g sin(phi + theta)."""
    theta = 0.08
    v = VehicleParameters(**AT_CG)
    p = plant(bank=theta, **AT_CG)
    integral, delta = 0.0, 0.0
    for _ in range(15000):
        r = p.state[2]
        integral += r * 1e-3
        delta = -0.2 * r - 2.0 * integral
        p.advance(delta, 2.0 * (20.0 - p.state[0]), 1e-3)
    x, o, g = p.state, p.out, v.gravity
    phi = x[PHI]
    assert abs(x[2]) < 1e-7 and delta > 0.0  # straight, steering uphill (left)
    assert o.accel_y * v.mass == pytest.approx(v.mass * g * math.sin(theta), rel=1e-5)
    phi_expected = 0.0
    for _ in range(50):  # fixed point of K phi = m_s h' g sin(theta + phi)
        phi_expected = v.sprung_mass * v.roll_lever * g * math.sin(theta + phi_expected) / v.roll_stiffness
    assert phi == pytest.approx(phi_expected, rel=1e-5)
    print(f"bank {theta} rad: phi {phi:.6f} rad (closed form {phi_expected:.6f}), a_y,meas {p.measured[2]:.6f}, "
          f"g sin(phi + theta) {g * math.sin(phi + theta):.6f} m/s2")
    assert p.measured[2] == pytest.approx(g * math.sin(phi + theta), abs=1e-5)


def test_a_banked_road_pulls_the_car_downhill_with_the_wheel_straight() -> None:
    p = plant(bank=0.05)
    for _ in range(3000):
        p.advance(0.0, 0.0, 1e-3)
    assert p.state[4] < -0.2  # y, m: drifted to the right, down the slope (no tires: -2.2 m)
    assert p.state[PHI] > 0.0  # rolled downhill too
    flat = plant()
    for _ in range(3000):
        flat.advance(0.0, 0.0, 1e-3)
    assert abs(flat.state[4]) < 0.05


@pytest.mark.parametrize("mu", [0.3, 1.0])
@pytest.mark.parametrize("fz", [1500.0, 4000.0, 7000.0])
def test_peak_lateral_force_is_half_the_span_of_fy_over_slip(fz, mu) -> None:
    tire = default_tire()
    alphas = np.linspace(-0.6, 0.6, 24001)
    fy = np.array([lateral_force_and_aligning_moment(tire, float(a), fz, mu)[0] for a in alphas])
    numerical = 0.5 * (fy.max() - fy.min())
    assert peak_lateral_force(tire, fz, mu) == pytest.approx(numerical, rel=1e-6)


def test_front_grip_utilization_from_numerical_peaks() -> None:
    p = plant(mu=0.6)
    steady_turn(p, 0.04, seconds=5.0)
    o, tire = p.out, default_tire()
    alphas = np.linspace(-0.6, 0.6, 12001)
    peaks = [0.5 * np.ptp([lateral_force_and_aligning_moment(tire, float(a), fz, 0.6)[0] for a in alphas])
             for fz in o.fz[:2]]
    expected = abs(o.fy[0] + o.fy[1]) / sum(peaks)
    assert 0.3 < expected < 1.0
    assert o.front_grip_utilization == pytest.approx(expected, rel=1e-5)

"""Kalman fusion (sbw_estimator.fusion) against answers that do not come from the code under test.

- Φ, Γ, H built here from the bicycle model of docs/method.md (general C_f, C_r, then C_f = C_r = k) and the
  discretisation stated in the fusion module's docstring, compared with ``KalmanFusion.matrices``;
- the covariance of the filter at constant speed and stiffness against the solution of the discrete
  algebraic Riccati equation (scipy.linalg.solve_discrete_are);
- one update against a Joseph-form update written out with numpy;
- a whole run with speed, stiffness and step changing every sample against a plain numpy Kalman filter and
  filterpy's KalmanFilter.

The parameters are explicit (not the calibrated defaults, which the calibration rewrites).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from filterpy.kalman import KalmanFilter

from sbw_estimator.fusion import KalmanFusion
from sbw_estimator.params import EstimatorParameters

BASE = dict(keq_table="0:60000", total_trail=0.05, observer_bandwidth=40.0,
            process_noise_v=0.05, process_noise_r=0.005, measurement_noise=0.25)


def params(**changes) -> EstimatorParameters:
    return EstimatorParameters(**{**BASE, **changes})


def bicycle(p: EstimatorParameters, u: float, cf: float, cr: float) -> tuple[np.ndarray, np.ndarray]:
    """A, B of docs/method.md's bicycle model (states v, r; input δ) with axle stiffnesses C_f, C_r."""
    m, iz, a, b = p.mass, p.yaw_inertia, p.cg_to_front_axle, p.cg_to_rear_axle
    A = np.array([[-(cf + cr) / (m * u), -(a * cf - b * cr) / (m * u) - u],
                  [-(a * cf - b * cr) / (iz * u), -(a * a * cf + b * b * cr) / (iz * u)]])
    B = np.array([[cf / m], [a * cf / iz]])
    return A, B


def model(p: EstimatorParameters, u: float, k: float, dt: float):
    """(Φ, Γ, H, Q, c) from the fusion docstring: second-order Φ, Γ = (I Δt + A Δt²/2) B, Q = diag(q) Δt."""
    A, B = bicycle(p, u, k, k)
    I2 = np.eye(2)
    phi = I2 + A * dt + (A @ A) * dt**2 / 2.0
    gamma = (I2 * dt + A * dt**2 / 2.0) @ B
    c = p.total_trail * k / p.steering_ratio
    H = -c * np.array([[1.0 / u, p.cg_to_front_axle / u]])
    Q = np.diag([p.process_noise_v, p.process_noise_r]) * dt
    return phi, gamma, H, Q, c


CASES = [(20.0, 60000.0, 0.001), (5.0, 135820.0, 0.001), (35.0, 90000.0, 0.005), (2.0, 40000.0, 0.002),
         (12.0, 150000.0, 0.01)]


@pytest.mark.parametrize(("u", "k", "dt"), CASES)
def test_matrices_follow_the_docstring(u: float, k: float, dt: float) -> None:
    p = params()
    phi, gamma, H = KalmanFusion(p).matrices(u, k, dt)
    phi_ref, gamma_ref, H_ref, _, _ = model(p, u, k, dt)
    np.testing.assert_allclose(phi, phi_ref, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(gamma, gamma_ref, rtol=1e-13, atol=1e-18)
    np.testing.assert_allclose(H, H_ref, rtol=1e-13, atol=0.0)
    # and the discretisation is what it says: the exact zero-order hold (scipy's expm) with an error of
    # third order in |A Δt| in Φ and of second order in Γ / Δt
    A, B = bicycle(p, u, k, k)
    M = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, 3))]]) * dt)
    a_dt = np.abs(A * dt).sum(axis=1).max()
    np.testing.assert_allclose(phi, M[:2, :2], rtol=0.0, atol=a_dt**3)
    np.testing.assert_allclose(gamma, M[:2, 2:], rtol=0.0, atol=a_dt**2 * dt * np.abs(B).max())


def a_posteriori(P_prior: np.ndarray, H: np.ndarray, R: np.ndarray) -> np.ndarray:
    S = H @ P_prior @ H.T + R
    return P_prior - P_prior @ H.T @ np.linalg.solve(S, H @ P_prior)


@pytest.mark.parametrize(("u", "k", "dt", "q_v", "q_r", "r"), [
    (20.0, 60000.0, 0.01, 0.05, 0.005, 0.25),
    (5.0, 135820.0, 0.005, 0.628, 3.5e-6, 18.1),
    (35.0, 90000.0, 0.01, 1.0, 0.1, 1.0),
    (10.0, 100000.0, 0.002, 0.2, 0.02, 0.05),
])
def test_covariance_converges_to_the_riccati_solution(u, k, dt, q_v, q_r, r) -> None:
    p = params(process_noise_v=q_v, process_noise_r=q_r, measurement_noise=r)
    kf = KalmanFusion(p)
    phi, _, H, Q, _ = model(p, u, k, dt)
    R = np.array([[r]])
    P_prior = scipy.linalg.solve_discrete_are(phi.T, H.T, Q, R)
    np.testing.assert_allclose(phi @ a_posteriori(P_prior, H, R) @ phi.T + Q, P_prior, rtol=1e-9)  # a fixed point
    P_post = a_posteriori(P_prior, H, R)
    previous = None
    for _ in range(40000):
        kf.step(0.01, u, k, 0.01, 1.5, dt)  # constant inputs: P does not depend on them
        P = kf.covariance
        if previous is not None and np.abs(P - previous).max() <= 1e-15 * np.abs(P).max():
            break
        previous = P.copy()
    else:
        pytest.fail("P did not settle")
    np.testing.assert_allclose(kf.covariance, P_post, rtol=1e-6, atol=1e-6 * np.abs(P_post).max())


def joseph_step(x, P, phi, gamma, H, Q, R, u_prev, z):
    x = phi @ x + gamma * u_prev
    P = phi @ P @ phi.T + Q
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    x = x + K @ (z - H @ x)
    IKH = np.eye(2) - K @ H
    return x, IKH @ P @ IKH.T + K @ R @ K.T


@pytest.mark.parametrize(("u", "k", "dt"), CASES[:3])
def test_one_update_is_the_joseph_form_and_the_output_is_hx_plus_c_delta_e(u, k, dt) -> None:
    p = params()
    kf = KalmanFusion(p)
    rng = np.random.default_rng(5)
    for _ in range(40):  # to a state and covariance that are not zero
        kf.step(rng.normal(0.0, 0.03), u, k, rng.normal(0.0, 0.03), rng.normal(0.0, 3.0), dt)
    x0, P0 = kf.x.copy(), kf.covariance.copy()
    assert np.abs(x0).min() > 0 and np.abs(P0).min() > 0
    delta_prev, delta_e, torque_do = 0.021, 0.023, 3.7
    out = kf.step(delta_prev, u, k, delta_e, torque_do, dt)
    phi, gamma, H, Q, c = model(p, u, k, dt)
    z = np.array([[torque_do - c * delta_e]])
    x_ref, P_ref = joseph_step(x0, P0, phi, gamma, H, Q, np.array([[p.measurement_noise]]), delta_prev, z)
    np.testing.assert_allclose(kf.x, x_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(kf.covariance, P_ref, rtol=1e-12, atol=1e-18)
    assert out == pytest.approx(float((H @ x_ref)[0, 0]) + c * delta_e, rel=1e-12, abs=1e-12)


def test_start_up_from_zero_state_and_covariance() -> None:
    """x = 0, P = 0: the first prediction makes P = Q Δt, so the first update already weighs the DO."""
    p = params()
    kf = KalmanFusion(p)
    assert not kf.x.any() and not kf.covariance.any()
    u, k, dt, delta, torque_do = 20.0, 60000.0, 0.001, 0.02, 5.0
    out = kf.step(delta, u, k, delta, torque_do, dt)
    phi, gamma, H, Q, c = model(p, u, k, dt)
    x_ref, P_ref = joseph_step(np.zeros((2, 1)), np.zeros((2, 2)), phi, gamma, H, Q,
                               np.array([[p.measurement_noise]]), delta, np.array([[torque_do - c * delta]]))
    np.testing.assert_allclose(kf.x, x_ref, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(kf.covariance, P_ref, rtol=1e-12, atol=1e-20)
    assert out == pytest.approx(float((H @ x_ref)[0, 0]) + c * delta, rel=1e-12)
    kf.reset()
    assert not kf.x.any() and not kf.covariance.any()


def test_time_varying_run_against_numpy_and_filterpy() -> None:
    """Φ, Γ, H rebuilt every sample from u and k_eq: 2000 samples of random u, k, δ, T_do, against a plain numpy
    filter and filterpy's KalmanFilter (predict, then its Joseph-form update) with the matrices built here."""
    p = params()
    kf = KalmanFusion(p)
    ref = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
    ref.x, ref.P, ref.R = np.zeros((2, 1)), np.zeros((2, 2)), np.array([[p.measurement_noise]])
    rng = np.random.default_rng(7)
    x, P = np.zeros((2, 1)), np.zeros((2, 2))
    R = np.array([[p.measurement_noise]])
    delta_prev = 0.0
    for _ in range(2000):
        u = rng.uniform(2.0, 40.0)
        k = rng.uniform(3e4, 1.5e5)
        dt = rng.choice([5e-4, 1e-3, 2e-3])
        delta = rng.uniform(-0.05, 0.05)
        delta_e = delta if rng.random() < 0.7 else rng.uniform(-0.05, 0.05)
        torque_do = rng.normal(0.0, 4.0)
        out = kf.step(delta_prev, u, k, delta_e, torque_do, dt)
        phi, gamma, H, Q, c = model(p, u, k, dt)
        z = np.array([[torque_do - c * delta_e]])
        x, P = joseph_step(x, P, phi, gamma, H, Q, R, delta_prev, z)
        ref.F, ref.B, ref.H, ref.Q = phi, gamma, H, Q
        ref.predict(u=np.array([[delta_prev]]))
        ref.update(z)
        assert out == pytest.approx(float((H @ x)[0, 0]) + c * delta_e, rel=1e-9, abs=1e-9)
        assert out == pytest.approx(float((H @ ref.x)[0, 0]) + c * delta_e, rel=1e-9, abs=1e-9)
        delta_prev = delta
    for mine, theirs in ((kf.x, x), (kf.covariance, P), (kf.x, ref.x), (kf.covariance, ref.P)):
        np.testing.assert_allclose(mine, theirs, rtol=1e-8, atol=1e-12 * np.abs(theirs).max())

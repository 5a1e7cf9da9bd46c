"""Kalman fusion of DR and DO, paper Sect. 4, in the consistent form of method.md.

State ``x = [v, r]`` (lateral velocity m/s, yaw rate rad/s). Prediction: the bicycle model with
``C_f = C_r = k_eq`` driven by the measured δ,

    A = [[-2k/(m u),        -(a - b) k/(m u) - u],
         [-(a - b) k/(I_z u), -(a² + b²) k/(I_z u)]],     B = [k/m, a k/I_z]

discretised over the sample ``Δt`` to second order, ``Φ = I + A Δt + (A Δt)²/2``,
``Γ = (I Δt + A Δt²/2) B`` (the paper's Eq. 8 is first order; the second-order term costs
nothing and keeps Φ accurate at low speed where ``|A| Δt`` grows), ``Q = diag(q_v, q_r) Δt``.
Measurement: the DO torque, written as a linear function of the state,

    z = T_do - (t k / i_s) δ_e = H x,     H = -(t k / i_s) [1/u, a/u],

variance ``R``. Update: filterpy's ``KalmanFilter.update`` (gain ``P Hᵀ (H P Hᵀ + R)⁻¹`` and the
Joseph form ``P = (I - K H) P (I - K H)ᵀ + K R Kᵀ``; not the paper's misprinted Eqs. 11, 13).
Output ``T_fusion = H x + (t k / i_s) δ_e``. Φ, Γ, H are rebuilt every sample from u and
k_eq(a_y).

Start-up, as the paper says: ``x = 0`` and ``P = 0`` (a vehicle at rest). The first prediction
adds ``Q Δt`` to ``P``, so the first update already weighs the DO by ``P / (P + R)``: a zero P
does not lock the filter onto the model.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from .params import EstimatorParameters


class KalmanFusion:
    """The fusion filter (see the module docstring)."""

    def __init__(self, p: EstimatorParameters) -> None:
        self.p = p
        self.kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
        self.kf.R = np.array([[p.measurement_noise]])
        self._q = np.array([p.process_noise_v, p.process_noise_r])
        self.reset()

    def reset(self) -> None:
        """x = 0, P = 0."""
        self.kf.x = np.zeros((2, 1))
        self.kf.P = np.zeros((2, 2))

    def matrices(self, speed: float, keq: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Φ, Γ, H) at speed ``u`` (> 0) m/s and stiffness ``keq`` N/rad over ``dt`` s."""
        p = self.p
        m, iz, a, b = p.mass, p.yaw_inertia, p.cg_to_front_axle, p.cg_to_rear_axle
        k, u = keq, speed
        A = np.array([[-2.0 * k / (m * u), -(a - b) * k / (m * u) - u],
                      [-(a - b) * k / (iz * u), -(a * a + b * b) * k / (iz * u)]])
        B = np.array([[k / m], [a * k / iz]])
        Ad = A * dt
        phi = np.eye(2) + Ad + 0.5 * Ad @ Ad
        gamma = (np.eye(2) * dt + 0.5 * Ad * dt) @ B
        c = p.total_trail * k / p.steering_ratio
        H = np.array([[-c / u, -c * a / u]])
        return phi, gamma, H

    def step(self, steer_angle_prev: float, speed: float, keq: float, delta_e: float, torque_do: float,
             dt: float) -> float:
        """Predict over ``dt`` with the previous sample's δ, update with T_do; return T_fusion, N.m."""
        phi, gamma, H = self.matrices(speed, keq, dt)
        kf = self.kf
        kf.F, kf.B, kf.H = phi, gamma, H
        kf.Q = np.diag(self._q * dt)
        kf.predict(u=np.array([[steer_angle_prev]]))
        c = self.p.total_trail * keq / self.p.steering_ratio
        kf.update(np.array([[torque_do - c * delta_e]]))
        return float((H @ kf.x)[0, 0]) + c * delta_e

    @property
    def x(self) -> np.ndarray:
        return self.kf.x

    @property
    def covariance(self) -> np.ndarray:
        """P, the state covariance."""
        return self.kf.P

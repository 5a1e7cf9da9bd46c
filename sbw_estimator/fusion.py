"""Kalman fusion of DR and DO, paper Sect. 4, in the consistent form of docs/method.md.

State ``x = [v, r]`` (lateral velocity m/s, yaw rate rad/s). Prediction: the bicycle model with
``C_f = C_r = k_eq`` driven by the measured δ,

    A = [[-2k/(m u),        -(a - b) k/(m u) - u],
         [-(a - b) k/(I_z u), -(a² + b²) k/(I_z u)]],     B = [k/m, a k/I_z]

discretised over the sample ``Δt`` to second order, ``Φ = I + A Δt + (A Δt)²/2``,
``Γ = (I Δt + A Δt²/2) B`` (the paper's Eq. 8 is first order; the second-order term costs
nothing and keeps Φ accurate at low speed where ``|A| Δt`` grows), ``Q = diag(q_v, q_r) Δt``.
Measurement: the DO torque, written as a linear function of the state,

    z = T_do - (t k / i_s) δ_e = H x,     H = -(t k / i_s) [1/u, a/u],

variance ``R``. Update: gain ``K = P Hᵀ (H P Hᵀ + R)⁻¹`` and the Joseph form
``P = (I - K H) P (I - K H)ᵀ + K R Kᵀ`` (not the paper's misprinted Eqs. 11, 13).

The filter is written out in scalar arithmetic for the 2-state, 1-measurement case: filterpy's
``KalmanFilter`` does the same predict and update (the Joseph form is its update), but its
numpy calls on 2x2 arrays cost many times a whole trivial FMU step per sample, and the
estimator FMU's step budget is a few of those. ``tests/test_fusion_filterpy.py`` holds this
filter against filterpy's ``KalmanFilter`` (state, covariance and gain) to 1e-12 over long
random sequences, so filterpy stays the reference implementation.
Output ``T_fusion = H x + (t k / i_s) δ_e``. Φ, Γ, H are rebuilt every sample from u and
k_eq(a_y). :class:`sbw_estimator.estimator.FusionEstimator` passes the measured δ as ``δ_e``:
the saturation logic is DR's (paper Sect. 2); with its held δ_emax in this measurement
equation the tuned fusion's mean RMSE on the calibration manoeuvres was 0.912 N.m, with δ
0.781 N.m (the filter's state already follows the saturated tire through the DO).

Start-up, as the paper says: ``x = 0`` and ``P = 0`` (a vehicle at rest). The first prediction
adds ``Q Δt`` to ``P``, so the first update already weighs the DO by ``P / (P + R)``: a zero P
does not lock the filter onto the model.
"""

from __future__ import annotations

from .params import EstimatorParameters


class KalmanFusion:
    """The fusion filter (see the module docstring). State ``x = (v, r)``, covariance
    ``P = [[p11, p12], [p12, p22]]``, last gain ``K = (k1, k2)``."""

    def __init__(self, p: EstimatorParameters) -> None:
        self.p = p
        self.R = p.measurement_noise
        self.q_v, self.q_r = p.process_noise_v, p.process_noise_r
        a, b, m, iz = p.cg_to_front_axle, p.cg_to_rear_axle, p.mass, p.yaw_inertia
        # A = k/u * [[a11, a12'], [a21, a22]] - [[0, u], [0, 0]], B = k * [b1, b2]
        self._a = (-2.0 / m, -(a - b) / m, -(a - b) / iz, -(a * a + b * b) / iz)
        self._b = (1.0 / m, a / iz)
        self._c = p.total_trail / p.steering_ratio
        self._front = a
        self.reset()

    def reset(self) -> None:
        """x = 0, P = 0."""
        self.x1 = self.x2 = 0.0
        self.p11 = self.p12 = self.p22 = 0.0
        self.k1 = self.k2 = 0.0

    def _phi_gamma_h(self, speed: float, keq: float, dt: float):
        a11, a12, a21, a22 = self._a
        ku = keq / speed
        # A dt
        e11, e12, e21, e22 = a11 * ku * dt, (a12 * ku - speed) * dt, a21 * ku * dt, a22 * ku * dt
        # (A dt)^2 / 2
        s11 = 0.5 * (e11 * e11 + e12 * e21)
        s12 = 0.5 * (e11 * e12 + e12 * e22)
        s21 = 0.5 * (e21 * e11 + e22 * e21)
        s22 = 0.5 * (e21 * e12 + e22 * e22)
        phi = (1.0 + e11 + s11, e12 + s12, e21 + s21, 1.0 + e22 + s22)
        b1, b2 = self._b[0] * keq, self._b[1] * keq
        # (I dt + A dt^2 / 2) B
        gamma = (dt * (b1 + 0.5 * (e11 * b1 + e12 * b2)), dt * (b2 + 0.5 * (e21 * b1 + e22 * b2)))
        c = self._c * keq
        h = (-c / speed, -c * self._front / speed)
        return phi, gamma, h

    def matrices(self, speed: float, keq: float, dt: float):
        """(Φ, Γ, H) as numpy arrays (2x2, 2x1, 1x2) at speed u (> 0) m/s, stiffness keq N/rad
        over ``dt`` s."""
        import numpy as np

        phi, gamma, h = self._phi_gamma_h(speed, keq, dt)
        return (np.array([[phi[0], phi[1]], [phi[2], phi[3]]]), np.array([[gamma[0]], [gamma[1]]]),
                np.array([[h[0], h[1]]]))

    def step(self, steer_angle_prev: float, speed: float, keq: float, delta_e: float, torque_do: float,
             dt: float) -> float:
        """Predict over ``dt`` with the previous sample's δ, update with T_do; return T_fusion, N.m."""
        (f11, f12, f21, f22), (g1, g2), (h1, h2) = self._phi_gamma_h(speed, keq, dt)
        # predict: x = F x + G u, P = F P F' + Q dt
        x1 = f11 * self.x1 + f12 * self.x2 + g1 * steer_angle_prev
        x2 = f21 * self.x1 + f22 * self.x2 + g2 * steer_angle_prev
        p11, p12, p22 = self.p11, self.p12, self.p22
        fp11, fp12 = f11 * p11 + f12 * p12, f11 * p12 + f12 * p22
        fp21, fp22 = f21 * p11 + f22 * p12, f21 * p12 + f22 * p22
        p11 = fp11 * f11 + fp12 * f12 + self.q_v * dt
        p12 = fp11 * f21 + fp12 * f22
        p22 = fp21 * f21 + fp22 * f22 + self.q_r * dt
        # update with z = T_do - c delta_e
        c = self._c * keq
        y = torque_do - c * delta_e - (h1 * x1 + h2 * x2)
        ph1, ph2 = p11 * h1 + p12 * h2, p12 * h1 + p22 * h2
        s = h1 * ph1 + h2 * ph2 + self.R
        k1, k2 = ph1 / s, ph2 / s
        x1 += k1 * y
        x2 += k2 * y
        # Joseph form: P = M P M' + R K K', M = I - K H
        m11, m12, m21, m22 = 1.0 - k1 * h1, -k1 * h2, -k2 * h1, 1.0 - k2 * h2
        mp11, mp12 = m11 * p11 + m12 * p12, m11 * p12 + m12 * p22
        mp21, mp22 = m21 * p11 + m22 * p12, m21 * p12 + m22 * p22
        r = self.R
        self.p11 = mp11 * m11 + mp12 * m12 + r * k1 * k1
        self.p12 = mp11 * m21 + mp12 * m22 + r * k1 * k2
        self.p22 = mp21 * m21 + mp22 * m22 + r * k2 * k2
        self.x1, self.x2, self.k1, self.k2 = x1, x2, k1, k2
        return h1 * x1 + h2 * x2 + c * delta_e

    # numpy views, for tests and diagnostics

    @property
    def x(self):
        """The state (v, r) as a 2x1 array."""
        import numpy as np

        return np.array([[self.x1], [self.x2]])

    @property
    def covariance(self):
        """P as a 2x2 array."""
        import numpy as np

        return np.array([[self.p11, self.p12], [self.p12, self.p22]])

    @property
    def gain(self):
        """The last update's gain K as a 2x1 array."""
        import numpy as np

        return np.array([[self.k1], [self.k2]])

    def set_state(self, x, covariance) -> None:
        """Set x (2 values) and P (2x2, symmetric: its upper triangle is used)."""
        self.x1, self.x2 = float(x[0][0] if hasattr(x[0], "__len__") else x[0]), \
            float(x[1][0] if hasattr(x[1], "__len__") else x[1])
        self.p11, self.p12, self.p22 = float(covariance[0][0]), float(covariance[0][1]), float(covariance[1][1])

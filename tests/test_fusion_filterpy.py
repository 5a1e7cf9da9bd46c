"""The scalar Kalman fusion against filterpy's KalmanFilter, the reference implementation.

sbw_estimator.fusion writes the 2-state, 1-measurement filter out in floats (for speed);
filterpy's KalmanFilter with the same Φ, Γ, H, Q, R (predict, then its Joseph-form update) must
give the same state, covariance and gain to 1e-12 over long sequences with varying speed,
stiffness and step.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from sbw_estimator.fusion import KalmanFusion
from sbw_estimator.params import EstimatorParameters


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_scalar_filter_equals_filterpy(seed):
    rng = np.random.default_rng(seed)
    p = dataclasses.replace(EstimatorParameters(), process_noise_v=float(rng.uniform(0.01, 1.0)),
                            process_noise_r=float(rng.uniform(1e-6, 1e-2)),
                            measurement_noise=float(rng.uniform(0.05, 20.0)))
    ours = KalmanFusion(p)
    ref = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
    ref.x, ref.P, ref.R = np.zeros((2, 1)), np.zeros((2, 2)), np.array([[p.measurement_noise]])
    c = p.total_trail / p.steering_ratio
    worst = 0.0
    for _ in range(3000):
        u, k, dt = rng.uniform(3.0, 40.0), rng.uniform(1e4, 1.5e5), rng.choice([1e-3, 2e-3, 5e-4])
        d_prev, d_e, t_do = rng.normal(0, 0.05), rng.normal(0, 0.05), rng.normal(0, 3.0)
        phi, gamma, H = ours.matrices(u, k, dt)
        fused = ours.step(d_prev, u, k, d_e, t_do, dt)
        ref.F, ref.B, ref.H = phi, gamma, H
        ref.Q = np.diag([p.process_noise_v * dt, p.process_noise_r * dt])
        ref.predict(u=np.array([[d_prev]]))
        ref.update(np.array([[t_do - c * k * d_e]]))
        ref_fused = float((H @ ref.x)[0, 0]) + c * k * d_e
        for a, b in ((ours.x, ref.x), (ours.covariance, ref.P), (ours.gain, ref.K)):
            scale = np.max(np.abs(b))
            worst = max(worst, float(np.max(np.abs(a - b)) / scale) if scale > 0 else 0.0)
        assert fused == pytest.approx(ref_fused, rel=1e-12, abs=1e-12)
    assert worst <= 1e-12, worst

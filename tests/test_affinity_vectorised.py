"""The one local affinity of a homography (engine.matching.affinity.affinity_at), vectorised
over points as the rotation-only relative pose uses it: A and ∂A/∂x against central finite
differences of y(x) = π(H x̃), and the vectorised form equal to the per-point form."""

from __future__ import annotations

import numpy as np

from engine.matching.affinity import affinity_at, affinity_dx


def _project(H, x):
    q = H @ np.array([x[0], x[1], 1.0])
    return q[:2] / q[2]


def test_vectorised_affinity_and_its_point_derivative_against_finite_differences():
    rng = np.random.default_rng(3)
    H = np.eye(3) + 0.2 * rng.standard_normal((3, 3))
    X = rng.uniform(-1, 1, size=(5, 2))
    y, A, yh = affinity_at(H, X)
    dA = affinity_dx(H, A, yh)
    h = 1e-5
    for n, x in enumerate(X):
        y1, A1, yh1 = affinity_at(H, x)
        # equal up to the summation order of the BLAS kernels
        np.testing.assert_allclose(y1, y[n], rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(A1, A[n], rtol=1e-15, atol=1e-15)
        assert abs(yh1 - yh[n]) <= 1e-15 * abs(yh1)
        np.testing.assert_allclose(y[n], _project(H, x), rtol=1e-14)
        for k in range(2):
            e = np.zeros(2)
            e[k] = h
            fd_y = (_project(H, x + e) - _project(H, x - e)) / (2 * h)
            np.testing.assert_allclose(A[n][:, k], fd_y, rtol=1e-7, atol=1e-9)
            fd_A = (affinity_at(H, x + e)[1] - affinity_at(H, x - e)[1]) / (2 * h)
            np.testing.assert_allclose(dA[n][:, :, k], fd_A, rtol=1e-6, atol=1e-8)

"""The compiled per-point kernels of the point-model fits (issue 17): the second-order bias
pass of the Gauss–Helmert linearity check and the ellipse constraint, checked against
independent computations, the closed-form 2×2 block solves of the Gauss–Helmert iteration
against LAPACK, and the warm-up compiling the kernels with the argument types of real fits."""

from __future__ import annotations

import numpy as np

from engine.gauss_helmert import _lower_solve, _solve_blocks
from engine.linearity import _inverse_blocks
from engine.linearity_kernels import bias_rhs
from engine.models.ellipse2d import Ellipse2D
from engine.models.ellipse2d_kernels import constraint_and_gradients


def _spd(rng, n, m):
    L = rng.normal(size=(n, m, m))
    return L @ np.swapaxes(L, 1, 2) + m * np.eye(m)


def _bias_rhs_batched(A, B, M, S, gxx, gxy, gyy, Cxx):
    """The same sum written with batched matrix products over the groups (the joint
    covariance Z of [δx; e] formed explicitly)."""
    n_pts, _, d = B.shape
    k = A.shape[2]
    gxx = 0.5 * (gxx + np.swapaxes(gxx, 2, 3))
    gyy = 0.5 * (gyy + np.swapaxes(gyy, 2, 3))
    G = np.swapaxes(A, 1, 2) @ M @ B
    P = -Cxx @ G
    Tl = M @ np.concatenate([A, B], axis=2)
    Ty = -(S @ np.swapaxes(B, 1, 2)) @ Tl
    Ty[:, :, k:] += np.eye(d)
    Z = np.zeros((n_pts, k + d, k + d))
    Z[:, :k, :k] = Cxx
    Z[:, :k, k:] = P @ S
    Z[:, k:, :k] = np.swapaxes(P @ S, 1, 2)
    Z[:, k:, k:] = S
    ZTy = Z @ np.swapaxes(Ty, 1, 2)
    Cxy, Cyy = ZTy[:, :k], Ty @ ZTy
    Clx, Cly = Tl @ Z[:, :, :k], Tl @ ZTy
    s3 = ((gxx * Cxx).sum(axis=(2, 3)) + 2 * (gxy * Cxy[:, None]).sum(axis=(2, 3))
          + (gyy * Cyy[:, None]).sum(axis=(2, 3)))
    s1 = 2 * ((gxy * Clx[:, :, :, None]).sum(axis=(1, 2))
              + (gyy * Cly[:, :, None, :]).sum(axis=(1, 3)))
    s2 = 2 * ((gxx * Clx[:, :, None, :]).sum(axis=(1, 3))
              + (gxy * Cly[:, :, None, :]).sum(axis=(1, 3)))
    t = (B @ S @ (-0.5 * s1)[:, :, None])[:, :, 0] + 0.5 * s3
    return (-0.5 * s2).sum(axis=0) - np.einsum("icu,icj,ij->u", A, M, t)


def test_bias_kernel_matches_the_batched_products():
    rng = np.random.default_rng(5)
    for n, c, k, d in ((7, 1, 3, 2), (5, 2, 4, 3), (4, 3, 2, 4)):
        A, B = rng.normal(size=(n, c, k)), rng.normal(size=(n, c, d))
        S = _spd(rng, n, d)
        M = np.linalg.inv(B @ S @ np.swapaxes(B, 1, 2))
        gxx, gxy, gyy = (rng.normal(size=(n, c, *s)) for s in ((k, k), (k, d), (d, d)))
        Cxx = _spd(rng, 1, k)[0]
        args = (A, B, M, S, gxx, gxy, gyy, Cxx)
        np.testing.assert_allclose(bias_rhs(*args), _bias_rhs_batched(*args), rtol=1e-10,
                                   atol=1e-10 * np.abs(_bias_rhs_batched(*args)).max())


def test_ellipse_kernel_on_a_circle_is_the_radial_distance():
    """ρ = r, e = 0: s = |d|/r, t = |d|/r², g = s (s − 1)/t = |d| − r; ∂g/∂p the unit vector,
    ∂g/∂ρ = −1 (the radius of a circle)."""
    rng = np.random.default_rng(1)
    Y = rng.normal(size=(20, 2)) * 3 + [1.0, -2.0]
    x = np.array([1.0, -2.0, 2.5, 0.0, 0.0])
    g, gp, gT = constraint_and_gradients(x, Y)
    d = Y - x[:2]
    rho = np.hypot(*d.T)
    np.testing.assert_allclose(g, rho - 2.5, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(gp, d / rho[:, None], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(gT[:, 0], -1.0, rtol=1e-12)


def test_ellipse_kernel_gradients_match_central_differences():
    rng = np.random.default_rng(2)
    Y = rng.normal(size=(15, 2)) * 3
    x = np.array([0.3, -0.2, 2.0, 0.6, -0.4])
    _, gp, gT = constraint_and_gradients(x, Y)
    h = 1e-6
    for j in range(5):
        e = np.zeros(5)
        e[j] = h
        num = (constraint_and_gradients(x + e, Y)[0] - constraint_and_gradients(x - e, Y)[0]) \
            / (2 * h)
        want = -gp[:, j] if j < 2 else gT[:, j - 2]       # ∂g/∂c = −∂g/∂p
        np.testing.assert_allclose(num, want, rtol=1e-6, atol=1e-8)
    for j in range(2):
        E = np.zeros_like(Y)
        E[:, j] = h
        num = (constraint_and_gradients(x, Y + E)[0] - constraint_and_gradients(x, Y - E)[0]) \
            / (2 * h)
        np.testing.assert_allclose(num, gp[:, j], rtol=1e-6, atol=1e-8)


def test_ellipse_model_results_are_not_shared_writable():
    """The cached arrays are read-only: a caller cannot change the next caller's values."""
    model = Ellipse2D()
    x, Y = np.array([0.0, 0.0, 2.0, 0.5, 0.1]), np.ones((3, 2))
    J = model.jacobian_y(x, Y)
    assert not J.flags.writeable
    np.testing.assert_array_equal(model.jacobian_y(x, Y), J)


def test_closed_form_2x2_block_solves_match_lapack():
    rng = np.random.default_rng(3)
    S = _spd(rng, 50, 2)
    L = np.linalg.cholesky(S)
    b, Bm = rng.normal(size=(50, 2)), rng.normal(size=(50, 2, 4))
    np.testing.assert_allclose(_solve_blocks(S, b), np.linalg.solve(S, b[..., None])[..., 0],
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(_lower_solve(L, b), np.linalg.solve(L, b[..., None])[..., 0],
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(_lower_solve(L, Bm), np.linalg.solve(L, Bm), rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(_inverse_blocks(S), np.linalg.inv(S), rtol=1e-12, atol=1e-12)


def test_warm_up_compiles_the_kernels_the_fits_call():
    """After the warm-up (run by ``app.warmup``) a circle and an ellipse fit add no
    signature: no compilation on the first request."""
    from engine import linearity_kernels
    from engine.models import ellipse2d_kernels
    from engine.models.base import fit_point_model
    from engine.models.circle2d import Circle2D
    from engine.models.ellipse2d import fit_ellipse
    kernels = (linearity_kernels.bias_rhs, ellipse2d_kernels.constraint_and_gradients)
    linearity_kernels.warm_up()
    ellipse2d_kernels.warm_up()
    before = [len(k.signatures) for k in kernels]
    assert all(before)
    t = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    P = np.c_[3 * np.cos(t), np.sin(t)] + np.random.default_rng(4).normal(0, 0.01, (12, 2))
    fit_point_model(Circle2D(), P, sigma=0.01)
    fit_ellipse(P, sigma=0.01)
    assert [len(k.signatures) for k in kernels] == before

"""The blocked tall-skinny QR of ``engine.linalg.LeastSquaresFactor`` against an explicit
Householder QR (numpy) of the same column-scaled design: R up to row signs, the hat
diagonal, the solution, to the digits the conditioning allows."""

import numpy as np
import pytest

from engine.linalg import CHUNK_ROWS, LeastSquaresFactor

EPS = np.finfo(float).eps


def _design(n: int, u: int, decay: float, seed: int = 3) -> np.ndarray:
    """n×u with singular values from 1 down to 10^-decay (random orthogonal factors)."""
    rng = np.random.default_rng(seed)
    Uq, _ = np.linalg.qr(rng.normal(size=(n, u)))
    Vq, _ = np.linalg.qr(rng.normal(size=(u, u)))
    return (Uq * np.logspace(0, -decay, u)) @ Vq.T * rng.uniform(0.1, 10.0, u)


@pytest.mark.parametrize("n", [50, 3 * CHUNK_ROWS + 17])
@pytest.mark.parametrize("decay", [0.0, 6.0])
def test_agrees_with_explicit_householder(n, decay):
    A = _design(n, 7, decay)
    b = A @ np.arange(1.0, 8.0) + np.random.default_rng(1).normal(size=n)
    f = LeastSquaresFactor(A, [f"x{j}" for j in range(7)], rhs=b)
    D = np.sqrt((A ** 2).sum(axis=0))
    Q0, R0 = np.linalg.qr(A / D)
    kappa = np.linalg.cond(R0)
    tol = 50 * kappa * EPS * np.sqrt(n)
    sign = np.sign(np.diag(f.R)) * np.sign(np.diag(R0))
    np.testing.assert_allclose(f.R * sign[:, None], R0, atol=tol * np.abs(R0).max())
    np.testing.assert_allclose(np.einsum("ij,ij->i", f.Q, f.Q),
                               np.einsum("ij,ij->i", Q0, Q0), atol=tol)
    x0 = np.linalg.solve(R0, Q0.T @ b) / D
    xs = np.abs(x0).max()
    np.testing.assert_allclose(f.solve(b), x0, atol=tol * kappa * xs)
    # any other right-hand side: corrected semi-normal equations
    c = b[::-1].copy()
    np.testing.assert_allclose(f.solve(c), np.linalg.solve(R0, Q0.T @ c) / D,
                               atol=tol * kappa * np.abs(x0).max() * 10)
    assert f.condition == pytest.approx(kappa, rel=1e-6)


def test_q_is_orthonormal_and_never_square():
    A = _design(2 * CHUNK_ROWS + 5, 4, 2.0)
    Q = LeastSquaresFactor(A, list("abcd")).Q
    assert Q.shape == A.shape
    np.testing.assert_allclose(Q.T @ Q, np.eye(4), atol=1e-12)


@pytest.mark.parametrize("order", ["C", "F"])
def test_either_memory_layout_of_the_design(order):
    A = np.array(_design(40, 3, 1.0), order=order)
    before = A.copy()
    f = LeastSquaresFactor(A, list("abc"))
    np.testing.assert_allclose(f.Q.T @ f.Q, np.eye(3), atol=1e-13)
    np.testing.assert_array_equal(A, before)


@pytest.mark.parametrize("decay", [0.0, 6.0, 9.0, 10.5, 11.5, 13.0])
def test_rank_decision_and_condition_equal_the_svd(decay):
    """The κ₁ shortcut decides the rank as the singular values of R would: a defect exactly
    when σ_min/σ_max ≤ RANK_RTOL (1e-11), and the condition number is that of the SVD."""
    from engine.errors import RankDeficient
    from engine.linalg import RANK_RTOL
    A = _design(200, 6, decay)
    D = np.sqrt((A ** 2).sum(axis=0))
    s = np.linalg.svd(np.linalg.qr(A / D)[1], compute_uv=False)
    names = [f"x{j}" for j in range(6)]
    if s[-1] <= RANK_RTOL * s[0]:
        with pytest.raises(RankDeficient):
            LeastSquaresFactor(A, names)
    else:
        f = LeastSquaresFactor(A, names)
        assert f.condition == pytest.approx(s[0] / s[-1], rel=1e-6)


@pytest.mark.parametrize("overwrite", [False, True])
@pytest.mark.parametrize("with_rhs", [False, True])
def test_one_block_paths_agree_with_explicit_householder(overwrite, with_rhs):
    """The one-block path (the design scaled straight into the QR's array, the copy that
    becomes Q formed only when Q is asked for), with and without overwriting the design and
    a right-hand side: R, N⁻¹, Q and the solution of an explicit Householder QR (numpy)."""
    A = _design(60, 4, 4.0)
    b = A @ np.arange(1.0, 5.0) + np.random.default_rng(2).normal(size=60)
    D = np.sqrt((A ** 2).sum(axis=0))
    Q0, R0 = np.linalg.qr(A / D)
    kappa = np.linalg.cond(R0)
    tol = 50 * kappa * EPS * np.sqrt(60)
    work = A.copy()
    f = LeastSquaresFactor(work, list("abcd"), rhs=b if with_rhs else None,
                           overwrite_design=overwrite)
    if not overwrite:
        np.testing.assert_array_equal(work, A)
    sign = np.sign(np.diag(f.R)) * np.sign(np.diag(R0))
    np.testing.assert_allclose(f.R * sign[:, None], R0, atol=tol * np.abs(R0).max())
    np.testing.assert_allclose(f.Q * sign, Q0, atol=tol)
    Ninv = np.linalg.inv((A / D).T @ (A / D)) / np.outer(D, D)
    np.testing.assert_allclose(f.covariance(), Ninv, rtol=tol * kappa)
    x0 = np.linalg.solve(R0, Q0.T @ b) / D
    np.testing.assert_allclose(f.solve(b), x0, atol=tol * kappa * np.abs(x0).max())
    s = np.linalg.svd(R0, compute_uv=False)
    np.testing.assert_allclose(f.singular_values, s, rtol=tol)


def test_singular_values_of_a_non_finite_factor_raise():
    """LAPACK's dgesdd flags a NaN argument and returns zeros; the factor then falls back to
    numpy's SVD, which raises: never singular values of zero (a false rank defect)."""
    f = LeastSquaresFactor(_design(30, 3, 0.0), list("abc"))
    f.R = f.R.copy()
    f.R[0, 1] = np.nan
    f._s = None
    with pytest.raises(np.linalg.LinAlgError):
        _ = f.singular_values
    A = _design(30, 3, 0.0)
    A[4, 1] = np.nan
    with pytest.raises(np.linalg.LinAlgError):
        LeastSquaresFactor(A, list("abc"))

"""The 2×2 closed forms of the per-group diagnostics (engine/diagnostics.py) against LAPACK:
eigenvalues (also of nearly singular and of indefinite matrices), Cholesky factors, the
congruence C⁻¹ P C⁻ᵀ behind the pencil eigenvalues, and the solve."""

import numpy as np
import pytest

from engine.diagnostics import _cholesky2, _congruence2, _eigvalsh2, _lambda_max_pencil, _solve2


def spd(n, seed, condition=1.0):
    rng = np.random.default_rng(seed)
    Q = np.linalg.qr(rng.normal(size=(n, 2, 2)))[0]
    w = np.stack([rng.uniform(0.5, 2.0, n), rng.uniform(0.5, 2.0, n) / condition], axis=1)
    return (Q * w[:, None, :]) @ np.swapaxes(Q, 1, 2)


@pytest.mark.parametrize("condition", [1.0, 1e6, 1e12])
def test_eigenvalues_of_symmetric_2x2(condition):
    S = spd(200, 1, condition)
    lo, hi = _eigvalsh2((S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]))
    ref = np.linalg.eigvalsh(S)
    np.testing.assert_allclose(hi, ref[:, 1], rtol=1e-14)
    # the small eigenvalue to the absolute accuracy ε·λmax that LAPACK has too
    np.testing.assert_allclose(lo, ref[:, 0], rtol=1e-12, atol=1e-15 * ref[:, 1].max())


def test_eigenvalues_of_indefinite_diagonal_and_zero_matrices():
    S = np.array([[[1.0, 2.0], [2.0, -3.0]], [[-2.0, 0.5], [0.5, -1.0]], [[3.0, 0.0], [0.0, 3.0]],
                  [[0.0, 0.0], [0.0, 0.0]], [[0.0, 1.0], [1.0, 0.0]], [[2.0, 0.0], [0.0, -5.0]]])
    lo, hi = _eigvalsh2((S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]))
    ref = np.linalg.eigvalsh(S)
    np.testing.assert_allclose(np.c_[lo, hi], ref, rtol=1e-14, atol=1e-15)


def test_cholesky_solve_and_pencil():
    M = spd(100, 2, 1e3)
    P = spd(100, 3)
    np.testing.assert_allclose(_cholesky2(M), np.linalg.cholesky(M), rtol=1e-13, atol=1e-16)
    w = np.random.default_rng(4).normal(size=(100, 2))
    np.testing.assert_allclose(_solve2(M, w), np.linalg.solve(M, w[..., None])[..., 0],
                               rtol=1e-10)
    C = np.linalg.cholesky(M)
    X = np.linalg.solve(C, np.swapaxes(np.linalg.solve(C, P), 1, 2))
    x00, x01, x11 = _congruence2(C, P)
    np.testing.assert_allclose(np.stack([x00, x01, x11], axis=1),
                               np.stack([X[:, 0, 0], 0.5 * (X[:, 0, 1] + X[:, 1, 0]),
                                         X[:, 1, 1]], axis=1), rtol=1e-12)
    # λmax of the pencil P u = λ M u: the generalised symmetric eigenproblem, independently
    ref = np.array([np.max(np.linalg.eigvals(np.linalg.solve(m, p)).real) for m, p in
                    zip(M, P, strict=True)])
    np.testing.assert_allclose(_lambda_max_pencil(P, C), ref, rtol=1e-10)


def test_cholesky_rejects_a_matrix_that_is_not_positive_definite():
    S = np.array([[[1.0, 0.0], [0.0, 1.0]], [[1.0, 2.0], [2.0, 1.0]]])
    with pytest.raises(np.linalg.LinAlgError):
        _cholesky2(S)

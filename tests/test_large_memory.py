"""Memory of the large-N dense path (issue 17 part 1): the linear Gauss–Markov adjustment with
its full diagnosis allocates at most 3× the design matrix (tracemalloc counts every numpy
buffer: independent of the BLAS), and scaling the whitened design in place changes nothing."""

import tracemalloc

import numpy as np

from engine.covariance import build_covariance
from engine.gauss_markov import adjust_linear
from engine.groups import Groups
from engine.linalg import LeastSquaresFactor


def _problem(n: int, u: int = 10):
    rng = np.random.default_rng(17)
    A = rng.normal(size=(n, u))
    s = rng.uniform(0.5, 2.0, n)
    return A, A @ rng.normal(size=u) + rng.normal(size=n) * s, s


def test_peak_memory_at_most_three_designs():
    n = 200_000
    A, l, s = _problem(n)
    g = Groups(n)
    cov = build_covariance(n, g, sigmas=s)
    tracemalloc.start()
    try:
        result = adjust_linear(A, l, covariance=cov, groups=g)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert result.diagnostics.redundancy.size == n
    assert peak <= 3.0 * A.nbytes, peak / A.nbytes


def test_in_place_scaling_gives_the_same_factor():
    A, l, s = _problem(5_000, 6)
    At, bt = A / s[:, None], l / s
    ref = LeastSquaresFactor(At.copy(), list("abcdef"), rhs=bt)
    mine = At.copy()
    fac = LeastSquaresFactor(mine, list("abcdef"), rhs=bt, overwrite_design=True)
    assert np.shares_memory(fac.Q, mine)                       # no N×U copy was made
    np.testing.assert_allclose(fac.solve(bt), ref.solve(bt), rtol=1e-12, atol=0)
    np.testing.assert_allclose(fac.Q, ref.Q, rtol=0, atol=1e-13)
    np.testing.assert_allclose(fac.Q.T @ fac.Q, np.eye(6), atol=1e-13)
    x_ls = np.linalg.lstsq(At, bt, rcond=None)[0]               # independent solution
    np.testing.assert_allclose(fac.solve(bt), x_ls, rtol=1e-10)

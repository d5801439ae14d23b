"""The scalar diagnostics by slices (group g is observation g) and by gathers (any order)
give the same numbers, with a zero-redundancy observation among them."""

import numpy as np

from engine.covariance import build_covariance
from engine.diagnostics import diagnose_groups
from engine.gauss_markov import adjust_linear
from engine.groups import Groups
from engine.stats import TestLevels


def _problem():
    rng = np.random.default_rng(3)
    n = 40
    A = np.c_[np.ones(n), rng.normal(size=n), np.zeros(n)]
    A[7, 2] = 1.0                  # the third parameter rests on observation 7 alone
    s = rng.uniform(0.5, 2.0, n)
    l = A @ [1.0, 2.0, 3.0] + rng.normal(size=n) * s
    return A, l, s


def test_plain_and_permuted_scalar_groups_agree():
    A, l, s = _problem()
    n = A.shape[0]
    plain = adjust_linear(A, l, covariance=build_covariance(n, Groups(n), sigmas=s))
    d = plain.diagnostics
    assert not d.available[7] and d.available.sum() == n - 1
    # redundancy numbers sum to the total redundancy (Förstner (6.73)); r_7 = 0
    np.testing.assert_allclose(np.nansum(d.redundancy), n - 3, rtol=1e-12)
    assert abs(d.redundancy[7]) < 1e-12
    # the same observations as groups listed in reverse order: the gathered path
    order = np.arange(n)[::-1]
    groups = Groups(n, [[int(i)] for i in order])
    cov = build_covariance(n, groups, sigmas=s)
    g = diagnose_groups(plain.factor, cov, groups, plain.residuals, TestLevels(None))
    for field in ("redundancy", "test_statistic", "mdb", "sensitivity", "p_value"):
        np.testing.assert_allclose(getattr(g, field), getattr(d, field)[order], rtol=1e-12,
                                   atol=1e-14, err_msg=field)
    np.testing.assert_array_equal(g.available, d.available[order])
    np.testing.assert_allclose(g.estimated_error, d.estimated_error[order], rtol=1e-12)

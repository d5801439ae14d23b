"""Diagnostics with the sparse factor (engine.sparse) against the dense QR path (adjust_linear,
itself checked against the naive oracle in test_diagnostics_oracle) and, for one problem,
directly against the naive oracle: scalar groups, 3-dim groups with full 3×3 blocks, 3-dim
groups with uncorrelated components (entries outside the selected inverse's pattern)."""

import numpy as np
import pytest
import scipy.sparse as sp

from bench.sparse_selected_inverse import grid_network
from engine.covariance import build_covariance
from engine.diagnostics import diagnose_groups
from engine.errors import InvalidInput
from engine.gauss_markov import adjust_linear
from engine.groups import Groups
from engine.result import TestOptions
from engine.sparse import SparseNormalFactor, assemble_sparse_result
from engine.stats import TestLevels
from tests.oracle import naive_diagnostics

# geometry (no residuals): 1e-9 relative, entry by entry
GEOMETRY = ("redundancy", "redundancy_min", "mdb", "sensitivity", "sensitivity_of_interest")
# from the residuals v = A x − l, which both solvers compute with a rounding error of about
# eps·|l|·κ: 1e-9 relative to the largest entry (test statistics near 0 are not compared to
# 1e-9 of themselves)
RESIDUAL = ("test_statistic", "chi2", "p_value", "estimated_error")


def network_3d(n_pts: int, seed: int):
    """3-D network: GNSS-like baselines (3 rows: X_j − X_i) along a chain and between random
    pairs, scalar distances between random pairs, and points 0 and 1 observed (3 rows each,
    so that both have redundancy) for the datum.
    Returns the design (dense, U = 3·n_pts), the groups' members and the group dimensions."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(0, 1000, (n_pts, 3))
    u = 3 * n_pts
    rows, members = [], []
    pairs = [(k, k + 1) for k in range(n_pts - 1)] + [
        (int(a), int(b)) for a, b in rng.integers(0, n_pts, (2 * n_pts, 2)) if a != b]
    for i, j in pairs:
        for c in range(3):
            r = np.zeros(u)
            r[3 * j + c], r[3 * i + c] = 1.0, -1.0
            rows.append(r)
        members.append(list(range(len(rows) - 3, len(rows))))
    for a, b in rng.integers(0, n_pts, (n_pts, 2)):
        if a == b:
            continue
        e = (X[b] - X[a]) / np.linalg.norm(X[b] - X[a])
        r = np.zeros(u)
        r[3 * b:3 * b + 3], r[3 * a:3 * a + 3] = e, -e
        rows.append(r)
        members.append([len(rows) - 1])
    for p in (0, 1):
        for c in range(3):
            r = np.zeros(u)
            r[3 * p + c] = 1.0
            rows.append(r)
        members.append([len(rows) - 3, len(rows) - 2, len(rows) - 1])
    return np.array(rows), members


def random_blocks(rng, members):
    out = []
    for m in members:
        d = len(m)
        B = rng.normal(size=(d, d)) * 0.004
        out.append(B @ B.T + np.eye(d) * 1e-5)
    return out


def observations(A, cov, rng, outliers=(), size=0.05):
    x_true = rng.normal(size=A.shape[1]) * 10
    L = cov.color(rng.normal(size=A.shape[0]))
    l = A @ x_true + L
    for k in outliers:
        l[k] += size
    return l


def sparse_adjust(A, l, cov, groups, names, interest, options):
    At = sp.csr_matrix(cov.whiten(A))                     # whitened design, sparse
    f = SparseNormalFactor(At, names)
    x = f.solve(cov.whiten(l))
    v = A @ x - l
    vt = cov.whiten(v)
    res = assemble_sparse_result(names=names, values=x, factor=f, cov=cov, groups=groups,
                                 residual=v, omega=float(vt @ vt),
                                 redundancy=A.shape[0] - A.shape[1], options=options,
                                 interest=interest)
    return res, f


def assert_same(sparse_res, dense_res, rtol=1e-9):
    np.testing.assert_allclose(sparse_res.values, dense_res.values, rtol=rtol,
                               atol=rtol * np.abs(dense_res.values).max())
    np.testing.assert_allclose(sparse_res.variances_theoretical,
                               np.diag(dense_res.covariance_theoretical), rtol=rtol)
    assert sparse_res.variance_factor.estimate == pytest.approx(
        dense_res.variance_factor.estimate, rel=rtol)
    a, b = sparse_res.diagnostics, dense_res.diagnostics
    for k in GEOMETRY + RESIDUAL:
        x, y = getattr(a, k), getattr(b, k)
        if y is None:
            assert x is None
            continue
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y))
        ok = ~np.isnan(y)
        atol = (1e-12 if k in GEOMETRY else rtol) * np.abs(y[ok]).max()
        np.testing.assert_allclose(x[ok], y[ok], rtol=rtol, atol=atol, err_msg=k)
    np.testing.assert_array_equal(a.outlier, b.outlier)
    np.testing.assert_array_equal(a.available, b.available)
    assert sparse_res.summary.verdict == dense_res.summary.verdict
    assert sparse_res.summary.max_test_statistic.at == dense_res.summary.max_test_statistic.at


def test_scalar_groups_grid_network_against_dense():
    Aw, names = grid_network(13, 11, seed=7)            # whitened with σ; unwhiten to A
    rng = np.random.default_rng(7)
    n = Aw.shape[0]
    sig = rng.uniform(0.5, 2.0, n)
    A = (sp.diags(sig) @ Aw).toarray()
    groups = Groups(n)
    cov = build_covariance(n, groups, sigmas=sig)
    l = observations(A, cov, rng, outliers=(5, 100), size=30.0)
    interest = [10, 11, 40]
    opts = TestOptions(delta0=4.13)
    dense = adjust_linear(A, l, covariance=cov, groups=groups, parameter_names=names,
                          parameters_of_interest=interest, options=opts)
    res, f = sparse_adjust(A, l, cov, groups, names, interest, opts)
    assert f.n_params == 286
    assert_same(res, dense)
    assert res.diagnostics.redundancy.sum() == pytest.approx(n - f.n_params, rel=1e-10)
    assert res.diagnostics.outlier[[5, 100]].all()
    pts = np.arange(f.n_params).reshape(-1, 2)
    np.testing.assert_allclose(res.covariance_blocks(pts), dense.covariance_theoretical[
        pts[:, :, None], pts[:, None, :]], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(res.covariance_blocks(pts[:3], empirical=True),
                               dense.covariance_empirical[pts[:3, :, None], pts[:3, None, :]],
                               rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("correlated", [True, False])
def test_three_dim_groups_against_dense(correlated):
    A, members = network_3d(110, seed=3 if correlated else 4)
    rng = np.random.default_rng(11)
    n, u = A.shape
    names = [f"P{k // 3}.{'XYZ'[k % 3]}" for k in range(u)]
    groups = Groups(n, members)
    if correlated:                                       # full 3×3 blocks
        cov = build_covariance(n, groups, blocks=random_blocks(rng, members))
    else:                                                # uncorrelated components
        cov = build_covariance(n, groups, sigmas=rng.uniform(0.002, 0.006, n))
    l = observations(A, cov, rng, outliers=(4,))
    interest = [3, 4, 5]
    opts = TestOptions(delta0=4.13)
    dense = adjust_linear(A, l, covariance=cov, groups=groups, parameter_names=names,
                          parameters_of_interest=interest, options=opts)
    res, _ = sparse_adjust(A, l, cov, groups, names, interest, opts)
    assert 3 in groups.by_dimension and 1 in groups.by_dimension
    assert_same(res, dense)
    assert res.diagnostics.redundancy.sum() == pytest.approx(n - u, rel=1e-10)


def test_sparse_against_naive_oracle():
    A, members = network_3d(25, seed=9)
    rng = np.random.default_rng(2)
    n, u = A.shape
    groups = Groups(n, members)
    blocks = random_blocks(rng, members)
    cov = build_covariance(n, groups, blocks=blocks)
    Sigma = np.zeros((n, n))
    for m, B in zip(members, blocks, strict=True):
        Sigma[np.ix_(m, m)] = B
    l = observations(A, cov, rng, outliers=(0,))
    interest = [6, 7]
    res, _ = sparse_adjust(A, l, cov, groups, [f"x{k}" for k in range(u)], interest,
                           TestOptions(delta0=4.13))
    o = naive_diagnostics(A, l, Sigma, members, 4.13, interest)
    d = res.diagnostics
    np.testing.assert_allclose(res.values, o["x"], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(res.variances_theoretical, np.diag(o["Ninv"]), rtol=1e-9)
    np.testing.assert_allclose(d.redundancy, o["redundancy"], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(d.redundancy_min, o["redundancy_min"], rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(d.chi2, o["X"], rtol=1e-7)
    np.testing.assert_allclose(d.estimated_error, np.concatenate(o["est"]), rtol=1e-7,
                               atol=1e-10)
    np.testing.assert_allclose(d.mdb, o["mdb"], rtol=1e-8)
    np.testing.assert_allclose(d.sensitivity, o["sens"], rtol=1e-7)
    np.testing.assert_allclose(d.sensitivity_of_interest, o["sens_k"], rtol=1e-7)


def test_full_covariance_matrix_is_refused():
    A, names = grid_network(4, 4, seed=1)
    n = A.shape[0]
    groups = Groups(n)
    cov = build_covariance(n, groups, matrix=np.eye(n))
    f = SparseNormalFactor(A, names)
    with pytest.raises(InvalidInput) as e:
        diagnose_groups(f, cov, groups, np.zeros(n), TestLevels(None))
    assert "block diagonal" in e.value.detail


@pytest.mark.parametrize("max_solve", [0, 10**9])
def test_group_grams_outside_the_pattern(monkeypatch, max_solve):
    """Uncorrelated 3-dim groups: pairs (X_i, Y_j) of a baseline are not in the pattern of N;
    the grams come from solves (few) or an augmented pattern (many), both = dense."""
    import engine.sparse.factor as factor_module
    monkeypatch.setattr(factor_module, "_MAX_SOLVE_GROUPS", max_solve)
    A, members = network_3d(40, seed=5)
    rng = np.random.default_rng(8)
    At = sp.csr_matrix(A / rng.uniform(0.002, 0.006, A.shape[0])[:, None])
    f = SparseNormalFactor(At, [f"x{k}" for k in range(A.shape[1])])
    idx = np.array([m for m in members if len(m) == 3])
    _, ok = f._own().grams(f._design_scaled, idx)
    assert (~ok).sum() > 20                           # the fallbacks are exercised
    Ad = At.toarray()
    Ninv = np.linalg.inv(Ad.T @ Ad)
    ref = np.einsum("gaj,jk,gbk->gab", Ad[idx], Ninv, Ad[idx])
    np.testing.assert_allclose(f.whitened_grams(idx), ref, rtol=1e-9, atol=1e-12)

"""engine.sparse: sparse LDLᵀ of the normal equations and the Takahashi selected inverse,
against dense numpy/scipy (np.linalg.inv, lstsq, the dense QR factor's null space)."""

import numpy as np
import pytest
import qdldl
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.sparse_selected_inverse import grid_network
from engine.errors import InvalidInput, NotEnoughObservations, RankDeficient
from engine.linalg import LeastSquaresFactor
from engine.sparse import SparseNormalFactor
from engine.sparse.takahashi import supernodes, takahashi_csc


def random_design(n, u, density, seed):
    rng = np.random.default_rng(seed)
    A = sp.random(n, u, density=density, random_state=rng, format="csr")
    return (A + sp.vstack([sp.eye(u, format="csr")] * (n // u) + [sp.csr_matrix(
        (n % u, u))])).tocsr()


def assert_selected_inverse(A, names, rtol=1e-10):
    f = SparseNormalFactor(A, names)
    Ad = A.toarray()
    Ninv = np.linalg.inv(Ad.T @ Ad)
    Z = f.selected_inverse().tocoo()
    scale = np.sqrt(np.abs(np.diag(Ninv)))
    err = np.abs(Z.data - Ninv[Z.row, Z.col]) / (scale[Z.row] * scale[Z.col])
    assert err.max() < rtol
    # pattern: symmetric and contains that of N
    pattern = sp.csr_matrix((np.ones(Z.nnz), (Z.row, Z.col)), shape=Ninv.shape)
    assert (pattern != pattern.T).nnz == 0
    Np = sp.csr_matrix(Ad.T @ Ad != 0)
    assert Np.multiply(pattern).nnz == Np.nnz
    assert Z.nnz == 2 * f.nnz_factor + f.n_params
    np.testing.assert_allclose(f.variances(), np.diag(Ninv), rtol=rtol)
    return f, Ninv


@settings(max_examples=25, deadline=None)
@given(u=st.integers(1, 70), density=st.floats(0.0, 0.3), seed=st.integers(0, 10_000))
def test_takahashi_kernel_on_random_spd(u, density, seed):
    rng = np.random.default_rng(seed)
    B = sp.random(u, u, density=density, random_state=rng, format="csc")
    N = (B @ B.T + sp.diags(rng.uniform(0.5, 2.0, u))).tocsc()
    L, D, p = qdldl.Solver(sp.triu(N, format="csc"), upper=True).factors()
    L = sp.csc_matrix(L)
    L.sort_indices()
    Lp, Li = L.indptr.astype(np.int64), L.indices.astype(np.int64)
    Zx, Zd = takahashi_csc(u, Lp, Li, L.data, np.asarray(D), supernodes(Lp, Li))
    Zp = np.linalg.inv(N.toarray()[np.ix_(p, p)])
    cols = np.repeat(np.arange(u), np.diff(L.indptr))
    np.testing.assert_allclose(Zx, Zp[L.indices, cols], rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(Zd, np.diag(Zp), rtol=1e-11)


def test_takahashi_kernel_fill_and_supernodes():
    rng = np.random.default_rng(5)
    u = 80
    B = sp.random(u, u, density=0.05, random_state=rng, format="csc")
    N = (B @ B.T + sp.diags(rng.uniform(0.5, 2.0, u))).tocsc()
    L, D, p = qdldl.Solver(sp.triu(N, format="csc"), upper=True).factors()
    L = sp.csc_matrix(L)
    L.sort_indices()
    Lp, Li = L.indptr.astype(np.int64), L.indices.astype(np.int64)
    starts = supernodes(Lp, Li)
    assert np.diff(starts).max() > 1                  # supernodes of more than one column
    assert L.nnz > 2 * N.nnz // 3                     # fill: the filled pattern is covered
    Zx, _ = takahashi_csc(u, Lp, Li, L.data, np.asarray(D), starts)
    Zp = np.linalg.inv(N.toarray()[np.ix_(p, p)])
    cols = np.repeat(np.arange(u), np.diff(L.indptr))
    np.testing.assert_allclose(Zx, Zp[L.indices, cols], rtol=1e-10, atol=1e-13)


def test_simplicial_fallback_gives_the_same_selected_inverse(monkeypatch):
    """When SuperLU cannot be used (here: made to fail), qdldl (AMD) factorises; both give
    N⁻¹ on their patterns to the dense inverse's digits, and solves agree."""
    import engine.sparse.factor as factor
    A = random_design(400, 150, 0.02, 7)
    names = [f"x{k}" for k in range(150)]
    supernodal, Ninv = assert_selected_inverse(A, names)

    def refuse(*args, **kwargs):
        raise RuntimeError("refused")
    monkeypatch.setattr(factor, "splu", refuse)
    simplicial, _ = assert_selected_inverse(A, names)
    assert (supernodal.ordering, simplicial.ordering) == ("MMD", "AMD")
    b = np.random.default_rng(1).normal(size=(150, 3))
    np.testing.assert_allclose(supernodal.solve_normal(b), Ninv @ b, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(simplicial.solve_normal(b), Ninv @ b, rtol=1e-9, atol=1e-12)


def test_selected_inverse_random_designs():
    for seed, (n, u, dens) in enumerate([(300, 100, 0.02), (500, 250, 0.01), (120, 60, 0.08)]):
        A = random_design(n, u, dens, seed)
        f, _ = assert_selected_inverse(A, [f"x{k}" for k in range(u)])
        assert f.nnz_factor >= 0 and f.ordering == "MMD"      # supernodal SuperLU path


def test_selected_inverse_grid_network():
    A, names = grid_network(12, 10)
    f, _ = assert_selected_inverse(A, names)
    assert f.n_params == 240
    assert f.nnz_normal == (A.T @ A).nnz


@settings(max_examples=12, deadline=None)
@given(nx=st.integers(2, 9), ny=st.integers(2, 9), seed=st.integers(0, 10_000))
def test_selected_inverse_property(nx, ny, seed):
    A, names = grid_network(nx, ny, seed=seed)
    assert_selected_inverse(A, names, rtol=1e-9)


def test_solve_and_blocks_against_dense():
    A, names = grid_network(15, 12, seed=2)
    rng = np.random.default_rng(1)
    b = rng.normal(size=A.shape[0])
    f = SparseNormalFactor(A, names)
    Ad = A.toarray()
    x_ref = np.linalg.lstsq(Ad, b, rcond=None)[0]
    np.testing.assert_allclose(f.solve(b), x_ref, rtol=1e-9, atol=1e-12 * np.abs(x_ref).max())
    Ninv = np.linalg.inv(Ad.T @ Ad)
    R = rng.normal(size=(f.n_params, 3))
    np.testing.assert_allclose(f.solve_normal(R), Ninv @ R, rtol=1e-9,
                               atol=1e-12 * np.abs(Ninv @ R).max())
    # point blocks (in the pattern) and relative pairs of far-apart points (need solves)
    pts = np.c_[np.arange(0, f.n_params, 2), np.arange(1, f.n_params, 2)]
    blocks = f.covariance_blocks(pts)
    tiny = 1e-10 * np.diag(Ninv).max()
    np.testing.assert_allclose(blocks, Ninv[pts[:, :, None], pts[:, None, :]], rtol=1e-10,
                               atol=tiny)
    far = np.array([[0, 1, f.n_params - 2, f.n_params - 1], [2, 3, f.n_params - 40,
                                                              f.n_params - 39]])
    Zp = f.selected_inverse()
    assert Zp[0, f.n_params - 1] == 0.0           # really outside the pattern
    np.testing.assert_allclose(f.covariance_blocks(far), Ninv[far[:, :, None], far[:, None, :]],
                               rtol=1e-9, atol=tiny)
    with pytest.raises(NotImplementedError):
        f.covariance()


def test_free_levelling_network_names_the_datum_defect():
    rng = np.random.default_rng(3)
    n_pts = 30
    names = [f"h{k + 1}" for k in range(n_pts)]
    pairs = [(k, k + 1) for k in range(n_pts - 1)] + [(int(a), int(b)) for a, b in
                                                      rng.integers(0, n_pts, (40, 2)) if a != b]
    rows = np.repeat(np.arange(len(pairs)), 2)
    cols = np.array(pairs).ravel()
    sig = rng.uniform(0.001, 0.01, len(pairs))
    vals = (np.array([[-1.0, 1.0]]) / sig[:, None]).ravel()
    A = sp.csr_matrix((vals, (rows, cols)), shape=(len(pairs), n_pts))
    with pytest.raises(RankDeficient) as e:
        SparseNormalFactor(A, names)
    assert e.value.extra["null_space"] == [{n: 1.0 for n in names}]
    assert "h1 + h2 + h3 + h4" in e.value.detail
    assert e.value.detail.startswith("the observations do not determine 1 parameter combination")
    # one height observed: determined
    fix = sp.csr_matrix(([100.0], ([0], [7])), shape=(1, n_pts))
    f = SparseNormalFactor(sp.vstack([A, fix]), names)
    assert f.variances()[7] == pytest.approx(1e-4, rel=1e-9)


@pytest.mark.parametrize("azimuths, defect", [(False, 3), (True, 2)])
def test_free_2d_network_defect_same_as_dense(azimuths, defect):
    A, names = grid_network(5, 4, seed=4, datum=False, azimuths=azimuths)
    with pytest.raises(RankDeficient) as dense:
        LeastSquaresFactor(A.toarray(), names)
    with pytest.raises(RankDeficient) as sparse:
        SparseNormalFactor(A, names)
    cs, cd = sparse.value.extra["null_space"], dense.value.extra["null_space"]
    assert len(cs) == len(cd) == defect
    for a, b in zip(cs, cd, strict=True):
        assert a.keys() == b.keys()
        np.testing.assert_allclose([a[k] for k in a], [b[k] for k in a], atol=1e-8)


def test_zero_column_and_shapes():
    A = sp.csr_matrix(np.c_[np.eye(6)[:, :2], np.zeros(6), np.eye(6)[:, 2:4]])
    with pytest.raises(RankDeficient) as e:
        SparseNormalFactor(A, list("abcde"))
    assert e.value.extra["null_space"] == [{"c": 1.0}]
    assert "determine 1 parameter combination: c." in e.value.detail
    with pytest.raises(NotEnoughObservations):
        SparseNormalFactor(sp.csr_matrix(np.eye(3, 4)), list("abcd"))
    with pytest.raises(InvalidInput):
        SparseNormalFactor(sp.csr_matrix(np.eye(4)), list("abc"))
    bad = sp.csr_matrix(np.eye(4))
    bad.data[1] = np.nan
    with pytest.raises(InvalidInput):
        SparseNormalFactor(bad, list("abcd"))


@pytest.mark.parametrize("max_solve", [0, 10**9])
def test_relative_covariance_of_many_far_pairs(monkeypatch, max_solve):
    """Blocks outside the pattern: by solves (few) or from an augmented pattern (many)."""
    import engine.sparse.factor as factor_module
    monkeypatch.setattr(factor_module, "_MAX_SOLVE_GROUPS", max_solve)
    A, names = grid_network(14, 9, seed=6)
    f = SparseNormalFactor(A, names)
    rng = np.random.default_rng(4)
    a, b = rng.integers(0, f.n_params // 2, (2, 60))
    idx = np.c_[2 * a, 2 * a + 1, 2 * b, 2 * b + 1]
    assert (~f._own().pairs(idx)[1]).sum() > 30
    Ad = A.toarray()
    Ninv = np.linalg.inv(Ad.T @ Ad)
    np.testing.assert_allclose(f.covariance_blocks(idx), Ninv[idx[:, :, None], idx[:, None, :]],
                               rtol=1e-9, atol=1e-10 * np.diag(Ninv).max())


def test_pattern_closure_of_the_factor_is_checked():
    """Column 0 of L has rows {1, 2}; its parent, column 1, must hold row 2."""
    import scipy.sparse as sp

    from engine.sparse.takahashi import pattern_closed

    def closed(rows_by_column):
        indptr = np.cumsum([0] + [len(r) for r in rows_by_column]).astype(np.int64)
        indices = np.asarray([i for r in rows_by_column for i in r], dtype=np.int64)
        L = sp.csc_matrix((np.ones(indices.size), indices, indptr), shape=(3, 3))
        return pattern_closed(3, L.indptr.astype(np.int64), L.indices.astype(np.int64))

    assert not closed([[1, 2], [], []])
    assert closed([[1, 2], [2], []])
    assert closed([[2], [2], []])


def test_solves_never_export_the_supernodal_factor(monkeypatch):
    """A Gauss–Newton step only solves: SuperLU's L is not exported for it (made to fail
    here), and the solve agrees with the dense one; the selected inverse exports it."""
    import engine.sparse.factor as factor
    A, names = grid_network(9, 8, seed=3)
    Ad = A.toarray()
    Ninv = np.linalg.inv(Ad.T @ Ad)
    b = np.random.default_rng(4).normal(size=A.shape[1])
    exported = factor._supernodal_lower

    def refuse(lu):
        raise AssertionError("L exported for a solve")
    monkeypatch.setattr(factor, "_supernodal_lower", refuse)
    f = SparseNormalFactor(A, names)
    np.testing.assert_allclose(f.solve_normal(b), Ninv @ b, rtol=1e-9, atol=1e-12)
    monkeypatch.setattr(factor, "_supernodal_lower", exported)
    assert f.ordering == "MMD"
    np.testing.assert_allclose(f.variances(), np.diag(Ninv), rtol=1e-10)


def test_open_supernodal_pattern_falls_back_when_the_selected_inverse_is_needed(monkeypatch):
    """If SuperLU's L turns out open (dropped exact zeros; simulated), the factor is redone by
    qdldl when the selected inverse is first needed: solves before and after, and N⁻¹ on
    the new pattern, agree with the dense inverse."""
    import engine.sparse.factor as factor
    monkeypatch.setattr(factor, "_supernodal_lower", lambda lu: None)
    A = random_design(400, 150, 0.02, 11)
    names = [f"x{k}" for k in range(150)]
    Ad = A.toarray()
    Ninv = np.linalg.inv(Ad.T @ Ad)
    b = np.random.default_rng(2).normal(size=(150, 2))
    f = SparseNormalFactor(A, names)
    np.testing.assert_allclose(f.solve_normal(b), Ninv @ b, rtol=1e-9, atol=1e-12)
    assert f.ordering == "AMD"
    Z = f.selected_inverse().tocoo()
    scale = np.sqrt(np.diag(Ninv))
    assert (np.abs(Z.data - Ninv[Z.row, Z.col]) / (scale[Z.row] * scale[Z.col])).max() < 1e-10
    np.testing.assert_allclose(f.solve_normal(b), Ninv @ b, rtol=1e-9, atol=1e-12)

"""engine.gauge: S-transformations, reduced coordinates, criterion matrices and the sparse-friendly
gauge change (seed ch. 15, 16). Every expected value comes from an independent computation: the
seed notes' exact rationals (K3 levelling), a distance network built here with its own
Jacobian (checked by finite differences), the complex polygon of ch. 16 with conjugate
transposes, dense S Σ Sᵀ, and scipy's generalised eigenvalues."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy import linalg
from scipy.sparse.linalg import splu
from scipy.spatial.transform import Rotation

from engine.errors import InvalidCovariance, InvalidInput, RankDeficient
from engine.gauge import (
    GaugeCovariance,
    compare_covariances,
    criterion_matrix,
    gauge_basis,
    reduced_basis,
    s_matrix,
    s_transform,
)

# -- fixtures ------------------------------------------------------------------------------------
K3 = np.array([[-1.0, 1, 0], [0, -1, 1], [1, 0, -1]])          # h2−h1, h3−h2, h1−h3
PINV_K3 = np.array([[2.0, -1, -1], [-1, 2, -1], [-1, -1, 2]]) / 9

POINTS = np.array([[0.0, 0.0], [100.0, 5.0], [110.0, 95.0], [-5.0, 105.0], [45.0, 60.0]])
PAIRS = [(i, j) for i in range(5) for j in range(i + 1, 5) if (i, j) != (0, 2)]   # 9 distances
SIGMA_D = 0.005


def distances(X: np.ndarray, pairs) -> np.ndarray:
    return np.array([np.linalg.norm(X[j] - X[i]) for i, j in pairs])


def distance_design(X: np.ndarray, pairs) -> np.ndarray:
    """∂d_ij/∂(x_i, y_i, x_j, y_j) = (−e, e), e the unit vector from i to j."""
    A = np.zeros((len(pairs), X.size))
    for r, (i, j) in enumerate(pairs):
        e = (X[j] - X[i]) / np.linalg.norm(X[j] - X[i])
        A[r, 2 * i:2 * i + 2] = -e
        A[r, 2 * j:2 * j + 2] = e
    return A


def fixed_gauge_covariance(N: np.ndarray, fixed) -> np.ndarray:
    """Σ of the network with the parameters ``fixed`` held (zero rows/columns there)."""
    keep = np.setdiff1d(np.arange(N.shape[0]), fixed)
    S = np.zeros_like(N)
    S[np.ix_(keep, keep)] = np.linalg.inv(N[np.ix_(keep, keep)])
    return S


@pytest.fixture(scope="module")
def network():
    A = distance_design(POINTS, PAIRS)
    N = A.T @ A / SIGMA_D**2
    return A, N, np.linalg.pinv(N, hermitian=True, rtol=1e-10)


def point_weights(points, n_points: int, dim: int) -> np.ndarray:
    w = np.zeros(n_points * dim)
    for p in points:
        w[dim * p:dim * p + dim] = 1.0
    return w


# -- K3 levelling triangle: the seed notes' exact rationals --------------------------------------
def test_k3_levelling_reference_vectors() -> None:
    N = K3.T @ K3
    H = gauge_basis([[0.0], [1.0], [2.0]], gauge_type="height").H
    assert np.abs(N @ H).max() == 0.0
    P = np.linalg.pinv(N)
    np.testing.assert_allclose(P, PINV_K3, atol=1e-12)
    one = s_transform(P, H, [1, 0, 0])
    np.testing.assert_allclose(one.covariance, np.array([[0, 0, 0], [0, 2, 1], [0, 1, 2]]) / 3,
                               atol=1e-12)
    two = s_transform(P, H, [0, 1, 1])
    np.testing.assert_allclose(two.covariance,
                               np.array([[9, 0, 0], [0, 3, -3], [0, -3, 3]]) / 18, atol=1e-12)
    # back to the minimum-trace gauge from either: the pseudo-inverse
    np.testing.assert_allclose(s_transform(two.covariance, H).covariance, PINV_K3, atol=1e-12)
    # regular: fixing point 1 leaves (1/3)[[2, 1], [1, 2]] = inverse of the reduced normals
    reg = s_transform(P, H, mode="regular", datum_parameters=[0])
    np.testing.assert_allclose(reg.covariance, np.linalg.inv(N[1:, 1:]), atol=1e-12)
    assert reg.parameters.tolist() == [1, 2]
    for r in (one, two, reg):
        assert r.checks["rank"] == r.checks["expected_rank"] == 2
        assert r.checks["SH"] < 1e-15


# -- the notes' verification list on a 2D distance network --------------------------------------
def test_distance_design_matches_finite_differences() -> None:
    A = distance_design(POINTS, PAIRS)
    h = 1e-6
    num = np.zeros_like(A)
    for u in range(POINTS.size):
        e = np.zeros(POINTS.size)
        e[u] = h
        num[:, u] = (distances(POINTS + e.reshape(5, 2), PAIRS)
                     - distances(POINTS - e.reshape(5, 2), PAIRS)) / (2 * h)
    np.testing.assert_allclose(A, num, atol=1e-9)


def test_distance_network_verification_list(network) -> None:
    A, N, P = network
    g = gauge_basis(POINTS, gauge_type="rigid")
    assert g.freedoms == ("translation x", "translation y", "rotation")
    assert np.abs(A @ g.H).max() < 1e-14                                     # A H = 0
    w = point_weights([0, 1, 3], 5, 2)
    S = s_matrix(g.H, w)
    assert np.abs(S @ g.H).max() < 1e-13                                    # S H = 0
    assert np.abs(S @ S - S).max() < 1e-13                                  # S² = S
    assert np.abs(S - S.T).max() > 0.1                                      # oblique
    fix3 = fixed_gauge_covariance(N, [0, 1, 3])                              # x1, y1, y2
    a = s_transform(P, g.H, w).covariance
    b = s_transform(fix3, g.H, w).covariance
    np.testing.assert_allclose(a, S @ P @ S.T, rtol=0, atol=1e-12 * np.abs(a).max())
    assert np.abs(a - b).max() < 1e-12 * np.abs(a).max()                    # gauge-independent
    assert np.abs(g.H.T @ np.diag(w) @ a).max() < 1e-12 * np.abs(a).max()   # HᵀWΣ' = 0
    # w = 1: the pseudo-inverse, the minimum-trace gauge
    mn = s_transform(fix3, g.H).covariance
    np.testing.assert_allclose(mn, P, rtol=0, atol=1e-12 * np.abs(P).max())
    for other in (fix3, a, fixed_gauge_covariance(N, [2, 3, 8])):
        assert np.trace(mn) < np.trace(other)
    # regular S-transformation = fixing the datum parameters
    reg = s_transform(P, g.H, mode="regular", datum_parameters=[0, 1, 3])
    keep = np.setdiff1d(np.arange(10), [0, 1, 3])
    np.testing.assert_allclose(reg.covariance, np.linalg.inv(N[np.ix_(keep, keep)]),
                               rtol=0, atol=1e-12 * np.abs(reg.covariance).max())
    # the same from 0/1 weights
    reg_w = s_transform(P, g.H, point_weights([], 5, 2) + np.isin(np.arange(10), [0, 1, 3]),
                        mode="regular")
    np.testing.assert_allclose(reg_w.covariance, reg.covariance, atol=1e-12)


def test_correction_vector_is_projected(network) -> None:
    _A, _N, P = network
    g = gauge_basis(POINTS, gauge_type="rigid")
    w = point_weights([2, 4], 5, 2)
    dx = np.random.default_rng(3).normal(size=10)
    r = s_transform(P, g.H, w, x=dx)
    # S Δx: the part of Δx along H removed so that HᵀW(SΔx) = 0, the rest unchanged
    t = r.transformed
    assert np.abs(g.H.T @ (w * t)).max() < 1e-12
    coeff = np.linalg.lstsq(g.H, dx - t, rcond=None)[0]
    np.testing.assert_allclose(g.H @ coeff, dx - t, atol=1e-12)
    reg = s_transform(P, g.H, mode="regular", datum_parameters=[0, 1, 2], x=dx)
    T = g.H[3:] @ np.linalg.inv(g.H[:3])                     # H₂H₁⁻¹, (15.19)
    np.testing.assert_allclose(reg.transformed, dx[3:] - T @ dx[:3], atol=1e-12)


def test_generalised_eigenvalues_equal_in_both_forms(network) -> None:
    """(15.28) with S read as S_rᵀ: λ(S_rCS_rᵀ, S_rQS_rᵀ) = λ(J_rᵀCJ_r, J_rᵀQJ_r)."""
    _A, N, P = network
    g = gauge_basis(POINTS, gauge_type="rigid")
    Q = criterion_matrix(POINTS, kind="distance", c=2e-7)
    H1, H2 = g.H[:3], g.H[3:]
    Sr = np.hstack([-H2 @ np.linalg.inv(H1), np.eye(7)])
    lam_s = linalg.eigh(Sr @ P @ Sr.T, Sr @ Q @ Sr.T, eigvals_only=True)
    J = reduced_basis(g.H)
    assert J.shape == (10, 7)
    np.testing.assert_allclose(J.T @ J, np.eye(7), atol=1e-14)
    assert np.abs(g.H.T @ J).max() < 1e-13
    lam_j = linalg.eigh(J.T @ P @ J, J.T @ Q @ J, eigvals_only=True)
    np.testing.assert_allclose(lam_s, lam_j, rtol=1e-10)
    res = compare_covariances(fixed_gauge_covariance(N, [4, 5, 7]), Q, g.H)
    np.testing.assert_allclose(res.eigenvalues, lam_s, rtol=1e-10)
    assert res.lambda_max == pytest.approx(lam_s[-1], rel=1e-10)


# -- gauge bases: the derivative of a transformation of the points --------------------------------
@pytest.mark.parametrize("dim", [2, 3])
def test_similarity_columns_are_derivatives_of_a_similarity(dim: int) -> None:
    rng = np.random.default_rng(dim)
    X = rng.normal(scale=50.0, size=(6, dim)) + 1000.0
    g = gauge_basis(X, gauge_type="similarity")
    c, s = g.centroid, g.scale
    np.testing.assert_allclose(c, X.mean(axis=0))
    assert s == pytest.approx(np.sqrt(np.mean(np.sum((X - c) ** 2, axis=1))))
    h = 1e-6
    n_rot = 1 if dim == 2 else 3
    for j, name in enumerate(g.freedoms):
        def moved(e, name=name, j=j):
            if name.startswith("translation"):
                return X + e * np.eye(dim)[j]
            if name == "scale":
                return c + (1 + e / s) * (X - c)
            if dim == 2:
                a = e / s
                R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            else:
                R = Rotation.from_rotvec(e / s * np.eye(3)[j - dim]).as_matrix()
            return c + (X - c) @ R.T
        num = (moved(h) - moved(-h)).ravel() / (2 * h)
        np.testing.assert_allclose(g.H[:, j], num, atol=1e-6)
    assert g.k == dim + n_rot + 1
    # columns of comparable size (conditioning): ‖column‖ = √P for translations, ≈ √P others
    norms = np.linalg.norm(g.H, axis=0)
    assert norms.max() / norms.min() < 2.0


def test_3d_rigid_basis_is_null_space_of_3d_distances() -> None:
    rng = np.random.default_rng(7)
    X = rng.uniform(-20, 20, size=(6, 3))
    pairs = [(i, j) for i in range(6) for j in range(i + 1, 6)]
    A = np.zeros((len(pairs), 18))
    for r, (i, j) in enumerate(pairs):
        e = (X[j] - X[i]) / np.linalg.norm(X[j] - X[i])
        A[r, 3 * i:3 * i + 3], A[r, 3 * j:3 * j + 3] = -e, e
    g = gauge_basis(X, gauge_type="rigid")
    assert g.k == 6 and np.abs(A @ g.H).max() < 1e-13
    assert np.linalg.matrix_rank(A) == 18 - 6


@pytest.mark.parametrize("dim,kind,k", [(1, "height", 1), (1, "translation", 1),
                                        (2, "translation", 2), (2, "rigid", 3),
                                        (2, "similarity", 4), (3, "translation", 3),
                                        (3, "rigid", 6), (3, "similarity", 7)])
def test_gauge_type_shorthands(dim: int, kind: str, k: int) -> None:
    X = np.random.default_rng(1).normal(size=(4, dim))
    assert gauge_basis(X, gauge_type=kind).k == k


def test_index_map_places_rows_and_leaves_others_zero() -> None:
    X = POINTS[:3]
    idx = np.array([[-1, -1], [0, 1], [2, 3]])          # point 0 fixed; 2 orientation unknowns
    g = gauge_basis(X, gauge_type="rigid", index=idx, n_parameters=6)
    full = gauge_basis(X, gauge_type="rigid").H
    np.testing.assert_allclose(g.H[:4], full[2:])
    assert np.all(g.H[4:] == 0)


# -- ch. 16: the octagon polygon ------------------------------------------------------------------
OCTAGON_OPEN = [0, 0, 0.076537, 0.160804, 0.244949, 0.316228, 0.366254, 0.392609]
OCTAGON_CLOSED = [0, 0, 0.066283, 0.119972, 0.151423, 0.151423, 0.119972, 0.066283]


def _triples(n: int, closed: bool):
    t = [(i - 1, i, i + 1) for i in range(1, n - 1)]       # Π_jik at i = 2 … I−1 (16.10)
    return [*t, (n - 1, 0, 1), (n - 2, n - 1, 0)] if closed else t   # (16.11)


def _complex_sigmas(z: np.ndarray, closed: bool, sigma: float) -> np.ndarray:
    """Independent formulation: complex Jacobian rows (16.25), D(Π) = 2σ², gauge H = [1, z]
    with W on points 1, 2 and S = I − H(H*WH)⁻¹H*W (conjugate transposes), σ_x = √(Σ_ii/2)."""
    T = _triples(len(z), closed)
    A = np.zeros((len(T), len(z)), dtype=complex)
    for r, (j, i, k) in enumerate(T):
        zij, zik = z[j] - z[i], z[k] - z[i]
        A[r, j], A[r, i], A[r, k] = -1 / zij, 1 / zij - 1 / zik, 1 / zik
    N = A.conj().T @ A / (2 * sigma**2)
    Hc = np.c_[np.ones_like(z), z]
    assert np.abs(A @ Hc).max() < 1e-14
    W = np.diag([1.0, 1.0] + [0.0] * (len(z) - 2))
    S = np.eye(len(z)) - Hc @ np.linalg.solve(Hc.conj().T @ W @ Hc, Hc.conj().T @ W)
    Sig = S @ np.linalg.pinv(N, hermitian=True, rtol=1e-10) @ S.conj().T
    return np.sqrt(np.clip(Sig.diagonal().real, 0, None) / 2)


def _scaled_rotations(X: np.ndarray, T) -> np.ndarray:
    z = X[:, 0] + 1j * X[:, 1]
    q = np.array([(z[k] - z[i]) / (z[j] - z[i]) for j, i, k in T])
    return np.c_[np.log(np.abs(q)), np.angle(q)].ravel()                   # (ln r, α) pairs


@pytest.mark.parametrize("closed,expected", [(False, OCTAGON_OPEN), (True, OCTAGON_CLOSED)])
def test_octagon_reference_vectors(closed: bool, expected) -> None:
    sigma = 0.01
    z = 10 * np.exp(2j * np.pi * np.arange(8) / 8)
    np.testing.assert_allclose(_complex_sigmas(z, closed, sigma), expected, atol=6e-7)
    # real 2D through the engine: numeric Jacobian of (ln r, α), similarity gauge on points 1, 2
    X = np.c_[z.real, z.imag]
    T = _triples(8, closed)
    h = 1e-5
    A = np.zeros((2 * len(T), 16))
    for u in range(16):
        e = np.zeros(16)
        e[u] = h
        A[:, u] = (_scaled_rotations(X + e.reshape(8, 2), T)
                   - _scaled_rotations(X - e.reshape(8, 2), T)) / (2 * h)
    g = gauge_basis(X, gauge_type="similarity")
    assert np.abs(A @ g.H).max() < 1e-8
    N = A.T @ A / sigma**2
    start = fixed_gauge_covariance(N, [6, 7, 10, 11])           # held: points 4 and 6
    r = s_transform(start, g.H, point_weights([0, 1], 8, 2))
    sd = np.sqrt(np.clip(np.diag(r.covariance), 0, None))
    np.testing.assert_allclose(sd[0::2], expected, atol=6e-7)
    np.testing.assert_allclose(sd[1::2], expected, atol=6e-7)   # σ_x = σ_y (16.34)


# -- criterion matrices ---------------------------------------------------------------------------
def test_compare_equal_quarter_and_gauge_independence(network) -> None:
    _A, N, P = network
    g = gauge_basis(POINTS, gauge_type="rigid")
    Q = criterion_matrix(POINTS, kind="isotropic", sigma=0.01)
    same = compare_covariances(P, P, g.H)
    np.testing.assert_allclose(same.eigenvalues, 1.0, rtol=1e-10)
    assert same.precise_enough
    quarter = compare_covariances(P / 4, P, g.H)
    np.testing.assert_allclose(quarter.eigenvalues, 0.25, rtol=1e-10)
    c1 = compare_covariances(fixed_gauge_covariance(N, [0, 1, 3]), Q, g.H)
    c2 = compare_covariances(s_transform(P, g.H, point_weights([2, 4], 5, 2)).covariance, Q,
                             g.H)
    np.testing.assert_allclose(c1.eigenvalues, c2.eigenvalues, rtol=1e-10)
    # λ_max is the largest variance ratio over gauge-invariant functions, and f attains it
    f = c1.worst_function
    assert abs(g.H.T @ f).max() < 1e-12
    ratio = (f @ P @ f) / (f @ Q @ f)
    assert ratio == pytest.approx(c1.lambda_max, rel=1e-10)
    assert c1.worst_sigma == pytest.approx(np.sqrt(f @ P @ f), rel=1e-10)
    J = reduced_basis(g.H)
    F = J @ np.random.default_rng(5).normal(size=(7, 2000))
    r = np.einsum("ij,ik,kj->j", F, P, F) / np.einsum("ij,ik,kj->j", F, Q, F)
    assert r.max() <= c1.lambda_max * (1 + 1e-12) and r.min() >= c1.lambda_min * (1 - 1e-12)
    # the isotropic criterion: λ are the eigenvalues of J_rᵀPJ_r / σ²
    np.testing.assert_allclose(c1.eigenvalues, np.linalg.eigvalsh(J.T @ P @ J) / 1e-4,
                               rtol=1e-10)
    assert c1.precise_enough == (c1.lambda_max <= 1)


def test_distance_criterion_structure() -> None:
    c = 4e-6
    Q = criterion_matrix(POINTS, kind="distance", c=c)
    for i in range(5):
        for j in range(5):
            for d in range(2):
                a, b = 2 * i + d, 2 * j + d
                var = Q[a, a] + Q[b, b] - 2 * Q[a, b]
                assert var == pytest.approx(c * np.linalg.norm(POINTS[i] - POINTS[j]), abs=1e-15)
            assert Q[2 * i, 2 * j + 1] == 0
    # −d is conditionally positive definite (Schoenberg): PSD on translation-free functions
    Jt = reduced_basis(gauge_basis(POINTS, gauge_type="translation").H)
    assert np.linalg.eigvalsh(Jt.T @ Q @ Jt).min() > 0
    assert np.linalg.eigvalsh(Q).min() > 0                        # default d0² = c · max d
    with pytest.raises(InvalidCovariance):
        criterion_matrix(POINTS, kind="distance", c=c, d0=1e-4)
    # d0 only adds a translation term: invisible on gauge-invariant functions
    Q2 = criterion_matrix(POINTS, kind="distance", c=c, d0=0.1)
    J = reduced_basis(gauge_basis(POINTS, gauge_type="rigid").H)
    np.testing.assert_allclose(J.T @ Q @ J, J.T @ Q2 @ J, atol=1e-15)


# -- sparse-friendly blocks -----------------------------------------------------------------------
def test_gauge_covariance_blocks_match_dense(network) -> None:
    _A, N, P = network
    g = gauge_basis(POINTS, gauge_type="rigid")
    held = [0, 1, 3]
    keep = np.setdiff1d(np.arange(10), held)
    lu = splu(sp.csc_matrix(N[np.ix_(keep, keep)]))
    Sigma0 = fixed_gauge_covariance(N, held)

    def solve(R):
        out = np.zeros_like(R)
        out[keep] = lu.solve(R[keep])
        return out

    def blocks(index_blocks):
        return [Sigma0[np.ix_(ia, ia)] for ia in index_blocks]

    rng = np.random.default_rng(11)
    for w in (np.ones(10), point_weights([2, 4], 5, 2), rng.uniform(0.2, 1.0, 10)):
        gc = GaugeCovariance(solve, blocks, g.H, w)
        S = s_matrix(g.H, w)
        dense = S @ Sigma0 @ S.T
        idx = [np.array([2 * p, 2 * p + 1]) for p in range(5)] + [np.array([0, 5, 9])]
        scale = np.abs(dense).max()
        for ia, blk in zip(idx, gc.blocks(idx), strict=True):          # mixed sizes
            np.testing.assert_allclose(blk, dense[np.ix_(ia, ia)], rtol=0, atol=1e-12 * scale)
        for ia, blk in zip(idx[:5], gc.blocks(idx[:5]), strict=True):  # equal sizes
            np.testing.assert_allclose(blk, dense[np.ix_(ia, ia)], rtol=0, atol=1e-12 * scale)
        a, b = np.array([2, 3]), np.array([6, 7])
        np.testing.assert_allclose(gc.cross_block(Sigma0[np.ix_(a, b)], a, b),
                                   dense[np.ix_(a, b)], rtol=0, atol=1e-12 * scale)
        dx = rng.normal(size=10)
        np.testing.assert_allclose(gc.transform(dx), S @ dx, atol=1e-12)
    # w = 1 from a held gauge gives the pseudo-inverse's blocks
    gc = GaugeCovariance(solve, blocks, g.H, np.ones(10))
    np.testing.assert_allclose(gc.blocks([np.arange(10)])[0], P, atol=1e-12 * np.abs(P).max())


# -- refusals ------------------------------------------------------------------------------------
def test_refusals(network) -> None:
    _A, _N, P = network
    rigid = gauge_basis(POINTS, gauge_type="rigid").H
    sim = gauge_basis(POINTS, gauge_type="similarity")
    # HᵀWH singular: one datum point cannot fix rotation and scale of a similarity
    with pytest.raises(RankDeficient) as e:
        s_matrix(sim.H, point_weights([1], 5, 2), names=sim.freedoms)
    assert e.value.path == ("weights",)
    combos = e.value.extra["null_space"]       # rotation and scale about point 2
    assert len(combos) == 2
    for combo in combos:
        v = sim.H @ np.array([combo.get(f, 0.0) for f in sim.freedoms])
        assert np.abs(v[2:4]).max() < 1e-9 and np.abs(v).max() > 0.1
    # partial H: translation only for a rigid defect → the result would stay singular
    trans = gauge_basis(POINTS, gauge_type="translation").H
    with pytest.raises(RankDeficient, match="partial H"):
        s_transform(P, trans)
    # H with more freedoms than the covariance lacks
    with pytest.raises(InvalidInput, match="defect of 3 < k = 4"):
        s_transform(P, sim.H)
    # wrong freedoms of the right number: caught only by the stated input gauge
    wrong = sim.H[:, [0, 1, 3]]
    with pytest.raises(InvalidInput) as e:
        s_transform(P, wrong, input_weights=np.ones(10))
    assert e.value.path == ("input_weights",)
    ok = s_transform(P, rigid, input_weights=np.ones(10))
    assert ok.checks["input_gauge_residual"] < 1e-12
    # a singular Σ whose null space contains an invariant function
    h = rigid[:, 2]
    f = reduced_basis(rigid)[:, 0]                        # an invariant function
    bad = P + np.outer(h, h) * np.abs(P).max()            # rank 8 …
    bad = bad - np.outer(bad @ f, bad @ f) / (f @ bad @ f)  # … 7 = U − k, but f in the null
    with pytest.raises(RankDeficient, match="transformed covariance has rank"):
        s_transform(bad, rigid)
    # regular mode: H₁ singular (only x-coordinates)
    with pytest.raises(RankDeficient, match="H₁"):
        s_transform(P, rigid, mode="regular", datum_parameters=[0, 2, 4])
    with pytest.raises(InvalidInput, match="exactly k = 3"):
        s_transform(P, rigid, mode="regular", datum_parameters=[0, 1])
    # non-symmetric, non-PSD, wrong shapes
    asym = P.copy()
    asym[0, 1] += 1e-3
    with pytest.raises(InvalidCovariance, match="symmetric"):
        s_transform(asym, rigid)
    with pytest.raises(InvalidCovariance):
        s_transform(-P, rigid)
    with pytest.raises(InvalidInput, match="square"):
        s_transform(P[:, :9], rigid)
    with pytest.raises(InvalidInput, match="U = 10"):
        s_transform(P, rigid[:9])
    with pytest.raises(InvalidInput, match=r"\[0, 1\]"):
        s_transform(P, rigid, -np.ones(10))
    with pytest.raises(RankDeficient, match="coincident"):
        gauge_basis([[1.0, 2.0], [1.0, 2.0]], gauge_type="rigid")
    with pytest.raises(InvalidInput, match="for 1D points"):
        gauge_basis(POINTS, gauge_type="height")
    # criterion singular on invariant functions
    with pytest.raises(InvalidCovariance) as e:
        compare_covariances(P, P * 0, rigid)
    assert e.value.path == ("criterion",)

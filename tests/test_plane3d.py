"""Plane fit (seed ch. 19/20): finite-difference Jacobians, exact recovery, the closed forms
for isotropic points (seed (19.18)–(19.25)), the ML solution with correlated covariances
against an independent minimisation of the Mahalanobis distances, Monte Carlo calibration of
the parameters and the centroid form, invariance under rigid motions and permutations, the
planarity test, degeneracies and the API."""

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize, stats
from scipy.spatial.transform import Rotation

from app.catalog_examples import PLANE3D_EXAMPLE as EXAMPLE
from app.catalog_examples import PLANE3D_SCANNER_EXAMPLE as SCANNER_EXAMPLE
from app.main import app
from engine.covariance import build_covariance
from engine.errors import DegenerateConfiguration, NotEnoughObservations
from engine.groups import Groups
from engine.manifolds import tangent_basis
from engine.models.plane3d import CentredPlane, Plane3D, direct_plane, fit_plane3d

H = 1e-6
N_TRUE = np.array([2.0, -1.0, 2.0]) / 3.0
D_TRUE = 5.0


def plane_points(I=20, seed=0, n=N_TRUE, d=D_TRUE, extent=(3.0, 1.0)):
    """Points on the plane n·X = d, spread anisotropically in it."""
    rng = np.random.default_rng(seed)
    T = tangent_basis(n)
    uv = rng.uniform(-1, 1, (I, 2)) * extent
    return d * n + uv @ T.T + np.array([0.7, 0.2, -0.4]) @ T @ T.T


def random_blocks(I, seed=1, sigma=0.01):
    """Anisotropic, correlated 3×3 covariances of very different shapes."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(I, 3, 3)) * sigma
    return A @ np.swapaxes(A, 1, 2) + (0.2 * sigma) ** 2 * np.eye(3)


def cov_blocks(S):
    return build_covariance(3 * len(S), Groups.uniform(len(S), 3), blocks=list(S))


def cov_sigma(I, sigma):
    return build_covariance(3 * I, Groups.uniform(I, 3), sigma=sigma)


def aligned(n, ref):
    return n if n @ ref >= 0 else -n


# -- derivatives ---------------------------------------------------------------------------

def test_jacobians_by_finite_differences():
    rng = np.random.default_rng(3)
    model = Plane3D(reference=[1.0, -2.0, 0.5])
    x = np.r_[N_TRUE, 0.3]
    Y = rng.normal(size=(6, 3)) * 4
    fx = np.stack([(model.constraint(x + H * e, Y) - model.constraint(x - H * e, Y)) / (2 * H)
                   for e in np.eye(4)], axis=-1)
    np.testing.assert_allclose(model.jacobian_x(x, Y), fx, atol=1e-8)
    fy = np.stack([(model.constraint(x, Y + H * E) - model.constraint(x, Y - H * E)) / (2 * H)
                   for E in [np.outer(np.ones(6), e) for e in np.eye(3)]], axis=-1)
    np.testing.assert_allclose(model.jacobian_y(x, Y), fy, atol=1e-8)
    # the parameter block: ∂x/∂δ and ∂[n, d]/∂δ through its own update
    block = CentredPlane(model.reference)
    fa = np.stack([(block.plus(x, H * e) - block.plus(x, -H * e)) / (2 * H) for e in np.eye(3)],
                  axis=1)
    np.testing.assert_allclose(block.ambient_jacobian(x), fa, atol=1e-8)
    fr = np.stack([(block.report_values(block.plus(x, H * e))
                    - block.report_values(block.plus(x, -H * e))) / (2 * H) for e in np.eye(3)],
                  axis=1)
    np.testing.assert_allclose(block.report_jacobian(x), fr, atol=1e-8)


def test_geometry_jacobians_by_finite_differences():
    """Centroid form and homogeneous vector: their Jacobians against finite differences of
    the defining formulas, along the tangent coordinates of the normal and d."""
    r = fit_plane3d(plane_points(seed=5) + np.random.default_rng(5).normal(0, 0.01, (20, 3)),
                    cov_blocks(random_blocks(20)))
    n, d = r.values[:3], r.values[3]
    T = tangent_basis(n)
    g = r.geometry
    X0, q1, q2 = (g["centroid"][k] for k in ("centroid", "q1", "q2"))

    def centroid_form(h):
        nn = h[:3] / np.linalg.norm(h[:3])
        return np.array([(h[3] - nn @ X0) / (nn @ n), q1 @ nn, q2 @ nn])

    def homogeneous(h):
        nn = h[:3] / np.linalg.norm(h[:3])
        v = np.r_[nn, -h[3]]
        return v / np.linalg.norm(v)

    steps = [np.r_[T[:, 0], 0], np.r_[T[:, 1], 0], np.r_[0, 0, 0, 1.0]]
    h0 = np.r_[n, d]
    J_tan = np.zeros((4, 3))          # ∂[n, d]/∂(tangent coordinates)
    J_tan[:3, :2], J_tan[3, 2] = T, 1.0
    for name, f in (("centroid", centroid_form), ("homogeneous", homogeneous)):
        fd = np.stack([(f(h0 + H * s) - f(h0 - H * s)) / (2 * H) for s in steps], axis=1)
        C = g[name].covariance
        Cfd = fd @ np.linalg.pinv(J_tan) @ r.covariance_theoretical @ np.linalg.pinv(J_tan).T \
            @ fd.T
        np.testing.assert_allclose(C, Cfd, rtol=1e-5, atol=1e-7 * np.abs(C).max())


# -- exact data and closed forms ----------------------------------------------------------

def test_exact_data_with_correlated_covariances():
    P = plane_points()
    S = random_blocks(len(P))
    r = fit_plane3d(P, cov_blocks(S))
    np.testing.assert_allclose(r.values, np.r_[N_TRUE, D_TRUE], atol=1e-12)
    np.testing.assert_allclose(direct_plane(P), np.r_[N_TRUE, D_TRUE], atol=1e-12)
    assert r.variance_factor.omega < 1e-20
    assert r.variance_factor.redundancy == len(P) - 3           # not I − 4 (seed (20.21))
    c = r.geometry["centroid"]
    assert c["centroid"] @ N_TRUE == pytest.approx(D_TRUE, abs=1e-12)
    C = c.covariance
    np.testing.assert_allclose(C, np.diag(np.diag(C)), atol=1e-14 * np.abs(C).max())
    assert c["phi"].std <= c["psi"].std
    Q = np.c_[c["q1"], c["q2"], c["normal"]]
    np.testing.assert_allclose(Q.T @ Q, np.eye(3), atol=1e-14)
    assert np.linalg.det(Q) == pytest.approx(1.0)
    # the Hessian covariance is singular along [n; 0]; the homogeneous one along A
    hess = r.geometry["hessian"].covariance
    np.testing.assert_allclose(hess @ np.r_[N_TRUE, 0], 0, atol=1e-15)
    hom = r.geometry["homogeneous"]
    A = hom["vector"].value
    np.testing.assert_allclose(A, np.r_[N_TRUE, -D_TRUE] / np.sqrt(1 + D_TRUE ** 2),
                               atol=1e-12)
    CA = hom.covariance
    np.testing.assert_allclose(CA @ A, 0, atol=1e-15)
    Jr = hom["reduced"]["basis"].T
    np.testing.assert_allclose(Jr.T @ Jr, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(Jr @ hom["reduced"]["covariance"]["theoretical"] @ Jr.T, CA,
                               atol=1e-12 * np.abs(CA).max())


def test_isotropic_points_reproduce_the_closed_forms_of_ch19():
    """Equal σ: n is the eigenvector of the smallest eigenvalue of the scatter, the centroid
    the mean, σ_q² = σ²/I, σ_φ² = σ²/λ₁, σ_ψ² = σ²/λ₂, σ̂₀² = λ₃/(σ²(I − 3)) (19.23)/(19.25);
    the Hessian covariance is J diag(σ_q², σ_φ², σ_ψ²) Jᵀ, J = [[0, q₁, q₂], [1, X₀ᵀq₁,
    X₀ᵀq₂]] (seed notes §2.1)."""
    I, sigma = 40, 0.05
    P = plane_points(I, seed=8) + np.random.default_rng(8).normal(0, sigma, (I, 3))
    r = fit_plane3d(P, cov_sigma(I, sigma))
    m = P.mean(axis=0)
    lam, V = np.linalg.eigh((P - m).T @ (P - m))
    n = aligned(V[:, 0], N_TRUE)
    np.testing.assert_allclose(r.values, np.r_[n, n @ m], atol=1e-10)
    c = r.geometry["centroid"]
    np.testing.assert_allclose(c["centroid"], m, atol=1e-10)
    assert abs(c["q1"] @ V[:, 2]) == pytest.approx(1.0, abs=1e-10)    # the major axis
    np.testing.assert_allclose([c["offset"].std, c["phi"].std, c["psi"].std],
                               sigma / np.sqrt([I, lam[2], lam[1]]), rtol=1e-9)
    assert r.variance_factor.estimate == pytest.approx(lam[0] / sigma ** 2 / (I - 3), rel=1e-9)
    J = np.zeros((4, 3))
    J[:3, 1], J[:3, 2], J[3] = c["q1"], c["q2"], [1.0, m @ c["q1"], m @ c["q2"]]
    Sigma = J @ np.diag(sigma ** 2 / np.array([I, lam[2], lam[1]])) @ J.T
    np.testing.assert_allclose(r.covariance_theoretical, Sigma, rtol=1e-8,
                               atol=1e-12 * np.abs(Sigma).max())


def test_weights_per_point_and_the_weighted_moment_matrix():
    """σ_i per point: centroid Σwᵢpᵢ/Σwᵢ, normal from the weighted moment matrix (19.18, the
    weighted one), σ_q² = 1/Σwᵢ, σ_φ² = 1/λ₁, σ_ψ² = 1/λ₂ (19.24)."""
    I = 25
    rng = np.random.default_rng(9)
    s = rng.uniform(0.005, 0.05, I)
    P = plane_points(I, seed=9) + rng.normal(size=(I, 3)) * s[:, None]
    r = fit_plane3d(P, build_covariance(3 * I, Groups.uniform(I, 3), sigmas=np.repeat(s, 3)))
    w = 1 / s ** 2
    m = w @ P / w.sum()
    lam, V = np.linalg.eigh((w[:, None] * (P - m)).T @ (P - m))
    np.testing.assert_allclose(r.values[:3], aligned(V[:, 0], N_TRUE), atol=1e-10)
    np.testing.assert_allclose(direct_plane(P, w)[:3], aligned(V[:, 0], N_TRUE), atol=1e-12)
    c = r.geometry["centroid"]
    np.testing.assert_allclose(c["centroid"], m, atol=1e-10)
    np.testing.assert_allclose([c["offset"].std, c["phi"].std, c["psi"].std],
                               1 / np.sqrt([w.sum(), lam[2], lam[1]]), rtol=1e-9)


def spherical(a):
    return np.array([np.sin(a[0]) * np.cos(a[1]), np.sin(a[0]) * np.sin(a[1]), np.cos(a[0])])


def test_correlated_ml_agrees_with_an_independent_mahalanobis_fit():
    """The ML plane minimises Σ (n·p − d)²/(nᵀΣ_p n) (the Mahalanobis distance of p from the
    plane: min vᵀΣ⁻¹v subject to n·(p + v) = d); scipy's least_squares in spherical angles
    finds the same plane, Ω, and — at exact data, where the weights' derivative does not
    matter — the same covariance."""
    I = 15
    S = random_blocks(I, seed=11, sigma=0.02)
    L = np.linalg.cholesky(S)
    P0 = plane_points(I, seed=11)
    P = P0 + np.einsum("iab,ib->ia", L, np.random.default_rng(12).normal(size=(I, 3)))
    r = fit_plane3d(P, cov_blocks(S))

    def residuals(a, P):
        n = spherical(a)
        return (P @ n - a[2]) / np.sqrt(np.einsum("a,iab,b->i", n, S, n))

    a0 = np.array([np.arccos(N_TRUE[2]), np.arctan2(N_TRUE[1], N_TRUE[0]), D_TRUE])
    ind = optimize.least_squares(residuals, a0, args=(P,), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(r.values, np.r_[spherical(ind.x), ind.x[2]], atol=1e-8)
    assert r.variance_factor.omega == pytest.approx(2 * ind.cost, rel=1e-8)
    # covariance at exact data: (JᵀJ)⁻¹ in the angles, propagated to [n, d]
    ex = optimize.least_squares(residuals, a0, args=(P0,))
    Ja = np.linalg.inv(ex.jac.T @ ex.jac)
    G = np.zeros((4, 3))
    for k in range(2):
        e = np.zeros(3)
        e[k] = H
        G[:3, k] = (spherical(a0 + e) - spherical(a0 - e)) / (2 * H)
    G[3, 2] = 1.0
    r0 = fit_plane3d(P0, cov_blocks(S))
    np.testing.assert_allclose(r0.covariance_theoretical, G @ Ja @ G.T, rtol=1e-5,
                               atol=1e-6 * np.abs(Ja).max())


# -- Monte Carlo --------------------------------------------------------------------------

def whitened_sum(X, C):
    L = np.linalg.cholesky(C)
    z = np.linalg.solve(L, X.T)
    return float(np.sum(z * z))


def test_monte_carlo_calibration_of_parameters_and_centroid_form():
    rng = np.random.default_rng(19)
    I, K = 20, 300
    S = random_blocks(I, seed=20, sigma=0.01)
    L = np.linalg.cholesky(S)
    P0 = plane_points(I, seed=21)
    cov = cov_blocks(S)
    ref = fit_plane3d(P0, cov)
    T = tangent_basis(N_TRUE)
    Lt = np.zeros((3, 4))
    Lt[:2, :3], Lt[2, 3] = T.T, 1.0
    C_par = Lt @ ref.covariance_theoretical @ Lt.T          # tangent coordinates at the truth
    c = ref.geometry["centroid"]
    X0, q1, q2 = c["centroid"], c["q1"], c["q2"]
    C_cen = c.covariance
    par, cen, vf, rejected = [], [], [], 0
    for _ in range(K):
        P = P0 + np.einsum("iab,ib->ia", L, rng.normal(size=(I, 3)))
        r = fit_plane3d(P, cov)
        n, d = r.values[:3], r.values[3]
        par.append([*(T.T @ n), d - D_TRUE])
        cen.append([(d - n @ X0) / (n @ N_TRUE), q1 @ n, q2 @ n])
        vf.append(r.variance_factor.estimate)
        rejected += not r.geometry.planarity["test"]["accepted"]
    par, cen = np.array(par), np.array(cen)
    R = I - 3
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], K * R) / (K * R)
    assert lo < np.mean(vf) < hi
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], 3 * K)
    for X, C in ((par, C_par), (cen, C_cen)):
        assert lo < whitened_sum(X, C) < hi
        bias = X.mean(axis=0)
        assert K * bias @ np.linalg.solve(C, bias) < stats.chi2.ppf(0.999, 3)
    # the centroid form is diagonal: its empirical correlations vanish
    corr = np.corrcoef(cen.T)
    assert np.max(np.abs(corr - np.eye(3))) < 4 / np.sqrt(K)
    assert rejected <= stats.binom.isf(0.001, K, 0.001)     # planarity false alarms at α


# -- invariance ---------------------------------------------------------------------------

@settings(max_examples=15, deadline=None)
@given(rotvec=st.tuples(*[st.floats(-3, 3)] * 3),
       shift=st.tuples(*[st.floats(-1000, 1000)] * 3), seed=st.integers(0, 999))
def test_a_rigid_motion_moves_the_plane_alike(rotvec, shift, seed):
    rng = np.random.default_rng(seed)
    I = 12
    S = random_blocks(I, seed=seed)
    P = plane_points(I, seed=seed) + np.einsum("iab,ib->ia", np.linalg.cholesky(S),
                                               rng.normal(size=(I, 3)))
    Rm = Rotation.from_rotvec(rotvec).as_matrix()
    t = np.array(shift)
    a = fit_plane3d(P, cov_blocks(S))
    b = fit_plane3d(P @ Rm.T + t, cov_blocks(Rm @ S @ Rm.T))
    n = Rm @ a.values[:3]
    s = 1.0 if b.values[:3] @ n > 0 else -1.0              # the sign convention d ≥ 0
    np.testing.assert_allclose(s * b.values[:3], n, atol=1e-9)
    assert s * b.values[3] == pytest.approx(a.values[3] + n @ t, abs=1e-8 * (1 + abs(t).max()))
    assert b.variance_factor.omega == pytest.approx(a.variance_factor.omega, rel=1e-6, abs=1e-12)
    np.testing.assert_allclose(s * b.diagnostics.test_statistic, a.diagnostics.test_statistic,
                               rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(b.diagnostics.redundancy, a.diagnostics.redundancy, atol=1e-8)
    ca, cb = a.geometry["centroid"], b.geometry["centroid"]
    np.testing.assert_allclose(cb["centroid"], Rm @ ca["centroid"] + t,
                               atol=1e-8 * (1 + abs(t).max()))
    for k in ("offset", "phi", "psi"):
        assert cb[k].std == pytest.approx(ca[k].std, rel=1e-6)
    p = rng.permutation(I)
    c = fit_plane3d(P[p], cov_blocks(S[p]))
    np.testing.assert_allclose(c.values, a.values, atol=1e-10)
    np.testing.assert_allclose(c.diagnostics.redundancy, a.diagnostics.redundancy[p],
                               rtol=1e-8)
    np.testing.assert_allclose(c.diagnostics.test_statistic, a.diagnostics.test_statistic[p],
                               rtol=1e-6, atol=1e-9)
    assert c.geometry.planarity["max_at"] == p.tolist().index(a.geometry.planarity["max_at"])


def test_far_from_the_origin_the_centroid_form_keeps_its_precision():
    """5·10⁶ away (UTM-like coordinates), spread 3: the closed forms still hold to 1e-9."""
    I, sigma = 30, 0.01
    rng = np.random.default_rng(2)
    P = plane_points(I, seed=2) + np.array([4.0e6, 3.0e6, 0.0]) + rng.normal(0, sigma, (I, 3))
    r = fit_plane3d(P, cov_sigma(I, sigma))
    m = P.mean(axis=0)
    lam = np.linalg.eigvalsh((P - m).T @ (P - m))
    c = r.geometry["centroid"]
    np.testing.assert_allclose([c["offset"].std, c["phi"].std, c["psi"].std],
                               sigma / np.sqrt([I, lam[2], lam[1]]), rtol=1e-9)
    np.testing.assert_allclose(c["centroid"], m, atol=1e-6)


# -- planarity ----------------------------------------------------------------------------

def test_planarity_test_rejects_a_curved_surface():
    I, sigma = 60, 0.002
    rng = np.random.default_rng(31)
    uv = rng.uniform(-1, 1, (I, 2))
    flat = np.c_[uv, np.zeros(I)] + rng.normal(0, sigma, (I, 3))
    curved = np.c_[uv, 0.01 * (uv ** 2).sum(axis=1)] + rng.normal(0, sigma, (I, 3))  # bulge 2 cm
    ok = fit_plane3d(flat, cov_sigma(I, sigma)).geometry.planarity
    bad_fit = fit_plane3d(curved, cov_sigma(I, sigma))
    bad = bad_fit.geometry.planarity
    assert ok["test"]["accepted"] and not bad["test"]["accepted"]
    assert bad["test"]["p_value"] < 1e-10
    n, d = bad_fit.values[:3], bad_fit.values[3]
    dist = curved @ n - d
    assert bad["rms_distance"] == pytest.approx(np.sqrt(np.mean(dist ** 2)), rel=1e-12)
    assert bad["omega"] == pytest.approx(np.sum(dist ** 2) / sigma ** 2, rel=1e-8)
    assert bad["sigma0"] == pytest.approx(np.sqrt(bad["omega"] / (I - 3)), rel=1e-12)
    assert bad["test"]["critical_value"] == pytest.approx(stats.chi2.isf(0.001, I - 3))
    assert bad["max_abs_distance"] == pytest.approx(np.abs(dist).max())


# -- degeneracies -------------------------------------------------------------------------

def test_degenerate_inputs_are_named():
    line = np.outer(np.arange(6.0), [1.0, 2.0, -1.0]) + np.array([3.0, 0.0, 1.0])
    with pytest.raises(DegenerateConfiguration, match="collinear"):
        fit_plane3d(line)
    with pytest.raises(DegenerateConfiguration, match="collinear"):
        fit_plane3d(line, start=[0.0, 0.0, 1.0, 1.0])
    with pytest.raises(DegenerateConfiguration, match="coincide"):
        fit_plane3d(np.ones((5, 3)))
    with pytest.raises(NotEnoughObservations):
        fit_plane3d(plane_points()[:2])
    r = fit_plane3d(plane_points()[:3])                   # minimal: exact, no test possible
    assert r.variance_factor.redundancy == 0 and r.geometry.planarity["test"] is None


# -- API ----------------------------------------------------------------------------------

def test_api_plane3d():
    client = TestClient(app)
    for example in (EXAMPLE, SCANNER_EXAMPLE):
        doc = client.post("/v1/fit/plane3d", json=example).json()
        P = np.array(example["points"])
        cov = example["covariance"]
        S = (np.array(cov["blocks"]) if "blocks" in cov
             else np.repeat(cov["sigma"] ** 2 * np.eye(3)[None], len(P), axis=0))
        n0 = np.array(doc["parameters"]["values"][:3])

        def residuals(a, P=P, S=S):
            n = spherical(a)
            return (P @ n - a[2]) / np.sqrt(np.einsum("a,iab,b->i", n, S, n))

        a0 = np.array([np.arccos(n0[2]), np.arctan2(n0[1], n0[0]), 0.0])
        ind = optimize.least_squares(residuals, a0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
        np.testing.assert_allclose(doc["parameters"]["values"],
                                   np.r_[spherical(ind.x), ind.x[2]], atol=1e-8)
        assert doc["variance_factor"]["omega"] == pytest.approx(2 * ind.cost, rel=1e-6)
        assert set(doc["geometry"]) == {"model", "centroid", "hessian", "homogeneous", "start",
                                        "planarity"}
        assert set(doc["representation"]) == {"parameters", "centroid", "hessian",
                                              "homogeneous"}
        assert doc["geometry"]["centroid"]["order"] == ["offset", "phi", "psi"]
        assert doc["geometry"]["planarity"]["test"]["distribution"] == "chi2(7)"
        assert len(doc["diagnostics"]) == len(P)
    start = dict(zip(("nx", "ny", "nz", "d"), doc["parameters"]["values"], strict=True))
    again = client.post("/v1/fit/plane3d", json={**SCANNER_EXAMPLE, "start": start}).json()
    np.testing.assert_allclose(again["parameters"]["values"], doc["parameters"]["values"],
                               atol=1e-10)
    bad = client.post("/v1/fit/plane3d", json={"points": [[0, 0, 0], [1, 1, 1], [2, 2, 2],
                                                          [3, 3, 3]]})
    assert bad.status_code == 422 and bad.json()["code"] == "degenerate_configuration"
    assert "collinear" in bad.json()["detail"]
    bad = client.post("/v1/fit/plane3d", json={"points": [[0, 0, 0], [1, 0, 0]]})
    assert bad.status_code == 422 and bad.json()["code"] == "not_enough_observations"
    bad = client.post("/v1/fit/plane3d", json={"points": [[0, 0], [1, 0], [0, 1]]})
    assert bad.status_code == 422 and bad.json()["code"] == "invalid_input"
    bad = client.post("/v1/fit/plane3d", json={**EXAMPLE, "start": {"nx": 0, "ny": 0, "nz": 1}})
    assert bad.status_code == 422 and bad.json()["code"] == "invalid_input"

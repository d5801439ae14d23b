"""Sphere fit: finite-difference Jacobians, exact recovery and the algebraic start, agreement
with independent orthogonal-distance and full maximum-likelihood fits (correlated
covariances), Monte Carlo calibration of centre/radius and of the cap, invariance under
similarities and permutations, the sphericity test, degeneracies and the API."""

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize, stats
from scipy.spatial.transform import Rotation

from app.catalog_examples import SPHERE3D_EXAMPLE as EXAMPLE
from app.main import app
from engine.covariance import build_covariance
from engine.errors import DegenerateConfiguration, NotEnoughObservations
from engine.groups import Groups
from engine.models.sphere3d import Sphere3D, direct_sphere, fit_sphere3d
from tests.test_plane3d import random_blocks, whitened_sum

H = 1e-6
C_TRUE = np.array([1.0, -2.0, 0.5])
R_TRUE = 4.0


def unit(theta, phi):
    return np.c_[np.cos(theta), np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi)]


def cap_points(I=25, half_angle=1.0, seed=0, c=C_TRUE, r=R_TRUE):
    """Points on a cap around +x (polar angle from the x axis up to ``half_angle``)."""
    rng = np.random.default_rng(seed)
    th = half_angle * np.sqrt(rng.uniform(0, 1, I))
    ph = rng.uniform(0, 2 * np.pi, I)
    return c + r * unit(th, ph)


def cov_blocks(S):
    return build_covariance(3 * len(S), Groups.uniform(len(S), 3), blocks=list(S))


def cov_sigma(I, sigma):
    return build_covariance(3 * I, Groups.uniform(I, 3), sigma=sigma)


def noisy(P, S, rng):
    return P + np.einsum("iab,ib->ia", np.linalg.cholesky(S), rng.normal(size=P.shape))


def test_jacobians_by_finite_differences():
    rng = np.random.default_rng(3)
    model = Sphere3D()
    x = np.r_[C_TRUE, R_TRUE]
    Y = rng.normal(size=(6, 3)) * 4
    fx = np.stack([(model.constraint(x + H * e, Y) - model.constraint(x - H * e, Y)) / (2 * H)
                   for e in np.eye(4)], axis=-1)
    np.testing.assert_allclose(model.jacobian_x(x, Y), fx, atol=1e-8)
    fy = np.stack([(model.constraint(x, Y + H * E) - model.constraint(x, Y - H * E)) / (2 * H)
                   for E in [np.outer(np.ones(6), e) for e in np.eye(3)]], axis=-1)
    np.testing.assert_allclose(model.jacobian_y(x, Y), fy, atol=1e-8)


def cap_quantities(x, cap):
    """The cap representation of the sphere x = [c, r] at the fixed reference of ``cap``."""
    t0, n0, a1, a2 = (cap[k] for k in ("tangent_point", "normal", "a1", "a2"))
    c, r = x[:3], x[3]
    u = (t0 - c) / np.linalg.norm(t0 - c)
    T = c + r * u
    return np.array([n0 @ (T - t0), a1 @ -u, a2 @ -u, 1 / r])


def test_cap_jacobian_by_finite_differences():
    P = noisy(cap_points(seed=4), random_blocks(25, seed=4), np.random.default_rng(4))
    r = fit_sphere3d(P, cov_blocks(random_blocks(25, seed=4)))
    cap = r.geometry["cap"]
    x = r.values
    fd = np.stack([(cap_quantities(x + H * e, cap) - cap_quantities(x - H * e, cap)) / (2 * H)
                   for e in np.eye(4)], axis=1)
    np.testing.assert_allclose(cap.covariance,
                               fd @ r.covariance_theoretical @ fd.T, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(cap_quantities(x, cap), [0, 0, 0, 1 / x[3]], atol=1e-12)


def test_exact_data_and_the_algebraic_start():
    P = cap_points()
    S = random_blocks(len(P))
    np.testing.assert_allclose(direct_sphere(P), np.r_[C_TRUE, R_TRUE], atol=1e-10)
    r = fit_sphere3d(P, cov_blocks(S))
    np.testing.assert_allclose(r.values, np.r_[C_TRUE, R_TRUE], atol=1e-12)
    assert r.variance_factor.omega < 1e-20 and r.variance_factor.redundancy == len(P) - 4
    # a small cap: centre and radius almost perfectly correlated, the cap is not
    Pc = cap_points(half_angle=0.25)
    rc = fit_sphere3d(Pc, cov_sigma(len(Pc), 0.01))
    corr = lambda C: C / np.sqrt(np.outer(np.diag(C), np.diag(C)))  # noqa: E731
    assert abs(corr(rc.covariance_theoretical)[0, 3]) > 0.99
    assert np.max(np.abs(corr(rc.geometry["cap"].covariance)
                         - np.eye(4))) < 0.9


def test_isotropic_fit_agrees_with_an_independent_orthogonal_distance_fit():
    sigma = 0.02
    P = cap_points(seed=6) + np.random.default_rng(6).normal(0, sigma, (25, 3))
    r = fit_sphere3d(P, cov_sigma(25, sigma))
    ind = optimize.least_squares(lambda q: np.linalg.norm(P - q[:3], axis=1) - q[3],
                                 [0, 0, 0, 1], xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(r.values, ind.x, atol=1e-8)
    assert r.variance_factor.omega == pytest.approx(2 * ind.cost / sigma ** 2, rel=1e-8)
    # the covariance: σ² (JᵀJ)⁻¹ of the orthogonal distances at the estimate
    np.testing.assert_allclose(r.covariance_theoretical,
                               sigma ** 2 * np.linalg.inv(ind.jac.T @ ind.jac), rtol=1e-3)
    dist = np.linalg.norm(P - ind.x[:3], axis=1) - ind.x[3]
    sph = r.geometry.sphericity
    assert sph["rms_distance"] == pytest.approx(np.sqrt(np.mean(dist ** 2)), rel=1e-7)


def test_correlated_fit_agrees_with_an_independent_full_ml_fit():
    """With anisotropic correlated covariances the ML sphere minimises Σ vᵢᵀΣᵢ⁻¹vᵢ over the
    sphere and the foot points c + r u(θᵢ, φᵢ): solved here with all 4 + 2I unknowns."""
    I = 12
    S = random_blocks(I, seed=7, sigma=0.03)
    P = noisy(cap_points(I, seed=7), S, np.random.default_rng(7))
    r = fit_sphere3d(P, cov_blocks(S))
    Linv = np.linalg.inv(np.linalg.cholesky(S))

    def residuals(z):
        c, rad, th, ph = z[:3], z[3], z[4:4 + I], z[4 + I:]
        return np.einsum("iab,ib->ia", Linv, c + rad * unit(th, ph) - P).ravel()

    u = (P - C_TRUE) / np.linalg.norm(P - C_TRUE, axis=1)[:, None]
    z0 = np.r_[C_TRUE, R_TRUE, np.arccos(u[:, 0]), np.arctan2(u[:, 2], u[:, 1])]
    ind = optimize.least_squares(residuals, z0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(r.values, ind.x[:4], atol=1e-8)
    assert r.variance_factor.omega == pytest.approx(2 * ind.cost, rel=1e-7)
    np.testing.assert_allclose(r.fitted.reshape(-1, 3),
                               ind.x[:3] + ind.x[3] * unit(ind.x[4:4 + I], ind.x[4 + I:]),
                               atol=1e-8)


def test_monte_carlo_calibration_of_sphere_and_cap():
    rng = np.random.default_rng(23)
    I, K = 25, 300
    S = random_blocks(I, seed=24, sigma=0.01)
    cov = cov_blocks(S)
    P0 = cap_points(I, half_angle=0.8, seed=25)
    ref = fit_sphere3d(P0, cov)
    cap = ref.geometry["cap"]
    truth = np.r_[C_TRUE, R_TRUE]
    est, caps, vf = [], [], []
    for _ in range(K):
        r = fit_sphere3d(noisy(P0, S, rng), cov)
        est.append(r.values - truth)
        caps.append(cap_quantities(r.values, cap) - [0, 0, 0, 1 / R_TRUE])
        vf.append(r.variance_factor.estimate)
    est, caps = np.array(est), np.array(caps)
    R = I - 4
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], K * R) / (K * R)
    assert lo < np.mean(vf) < hi
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], 4 * K)
    for X, C in ((est, ref.covariance_theoretical), (caps, cap.covariance)):
        assert lo < whitened_sum(X, C) < hi
        bias = X.mean(axis=0)
        assert K * bias @ np.linalg.solve(C, bias) < stats.chi2.ppf(0.999, 4)


@settings(max_examples=15, deadline=None)
@given(rotvec=st.tuples(*[st.floats(-3, 3)] * 3), scale=st.floats(0.1, 10.0),
       shift=st.tuples(*[st.floats(-100, 100)] * 3), seed=st.integers(0, 999))
def test_a_similarity_moves_the_sphere_alike(rotvec, scale, shift, seed):
    rng = np.random.default_rng(seed)
    I = 12
    S = random_blocks(I, seed=seed)
    P = noisy(cap_points(I, seed=seed), S, rng)
    Rm = Rotation.from_rotvec(rotvec).as_matrix()
    t = np.array(shift)
    a = fit_sphere3d(P, cov_blocks(S))
    b = fit_sphere3d(scale * P @ Rm.T + t, cov_blocks(scale ** 2 * Rm @ S @ Rm.T))
    tol = 1e-8 * (1 + scale * 10 + abs(t).max())
    np.testing.assert_allclose(b.values[:3], scale * Rm @ a.values[:3] + t, atol=tol)
    assert b.values[3] == pytest.approx(scale * a.values[3], rel=1e-8)
    np.testing.assert_allclose(b.covariance_theoretical[:3, :3],
                               scale ** 2 * Rm @ a.covariance_theoretical[:3, :3] @ Rm.T,
                               rtol=1e-5, atol=1e-9 * scale ** 2)
    assert b.variance_factor.omega == pytest.approx(a.variance_factor.omega, rel=1e-6)
    np.testing.assert_allclose(b.diagnostics.test_statistic, a.diagnostics.test_statistic,
                               rtol=1e-5, atol=1e-7)
    p = rng.permutation(I)
    c = fit_sphere3d(P[p], cov_blocks(S[p]))
    np.testing.assert_allclose(c.diagnostics.redundancy, a.diagnostics.redundancy[p],
                               rtol=1e-8)
    np.testing.assert_allclose(c.diagnostics.test_statistic, a.diagnostics.test_statistic[p],
                               rtol=1e-6, atol=1e-9)


def test_sphericity_test_rejects_an_ellipsoid():
    I, sigma = 60, 0.002
    rng = np.random.default_rng(41)
    u = rng.normal(size=(I, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    sphere = u + rng.normal(0, sigma, (I, 3))
    ellipsoid = u * [1.0, 1.0, 1.02] + rng.normal(0, sigma, (I, 3))
    ok = fit_sphere3d(sphere, cov_sigma(I, sigma)).geometry.sphericity
    bad = fit_sphere3d(ellipsoid, cov_sigma(I, sigma)).geometry.sphericity
    assert ok["test"]["accepted"] and not bad["test"]["accepted"]
    assert bad["test"]["p_value"] < 1e-10 and bad["redundancy"] == I - 4
    assert bad["sigma0"] > 3


def test_degenerate_inputs_are_named():
    circle = np.c_[np.cos(np.arange(6.0)), np.sin(np.arange(6.0)), np.full(6, 2.0)]
    with pytest.raises(DegenerateConfiguration, match="coplanar"):
        fit_sphere3d(circle)
    with pytest.raises(DegenerateConfiguration, match="coplanar"):
        fit_sphere3d(circle, start=[0.0, 0.0, 0.0, 2.0])
    with pytest.raises(DegenerateConfiguration, match="collinear"):
        fit_sphere3d(np.outer(np.arange(5.0), [1.0, 1.0, 0.5]))
    with pytest.raises(DegenerateConfiguration, match="coincide"):
        fit_sphere3d(np.ones((5, 3)))
    with pytest.raises(NotEnoughObservations):
        fit_sphere3d(cap_points()[:3])


def test_api_sphere3d():
    client = TestClient(app)
    doc = client.post("/v1/fit/sphere3d", json=EXAMPLE).json()
    P = np.array(EXAMPLE["points"])
    ind = optimize.least_squares(lambda q: np.linalg.norm(P - q[:3], axis=1) - q[3],
                                 [1.3, -0.4, 0.9, 0.12], xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(doc["parameters"]["values"], ind.x, atol=1e-9)
    sphere = doc["geometry"]["sphere"]
    assert sphere["order"] == ["center[0]", "center[1]", "center[2]", "radius"]
    assert sphere["radius"]["value"] == pytest.approx(ind.x[3], abs=1e-9)
    assert set(doc["representation"]) == {"parameters", "sphere", "cap"}
    assert doc["geometry"]["sphericity"]["test"]["distribution"] == "chi2(8)"
    assert len(doc["diagnostics"]) == len(P)
    bad = client.post("/v1/fit/sphere3d", json={"points": [[0, 0, 0], [1, 0, 0], [0, 1, 0],
                                                           [1, 1, 0], [2, 3, 0]]})
    assert bad.status_code == 422 and bad.json()["code"] == "degenerate_configuration"
    assert "coplanar" in bad.json()["detail"]
    bad = client.post("/v1/fit/sphere3d", json={"points": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]})
    assert bad.json()["code"] == "not_enough_observations"
    bad = client.post("/v1/fit/sphere3d", json={**EXAMPLE, "covariance": {"sigmas": [0.1]}})
    assert bad.json()["code"] == "invalid_input"

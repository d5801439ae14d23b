"""Straight-line fit with errors in both coordinates (Horn 1.1(e), corrected): the vertical
line, exact recovery, Horn's closed-form TLS for equal isotropic σ (and the printed errata),
correlated point covariances against an independent scipy fit on the Mahalanobis distances,
Monte Carlo calibration of both representations, invariance, degeneracies and the API."""

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize, stats

from app.catalog_examples import LINE2D_EXAMPLE as EXAMPLE
from app.main import app
from engine.covariance import build_covariance
from engine.errors import DegenerateConfiguration, NotEnoughObservations
from engine.groups import Groups
from engine.models.line2d import Line2D, fit_line2d
from tests.montecarlo import bias_test, mean_variance_factor_test, whitened_scatter_test


def cov_iso(n, sigma):
    return build_covariance(2 * n, Groups.uniform(n, 2), sigma=sigma)


def cov_blocks(blocks):
    n = len(blocks)
    return build_covariance(2 * n, Groups.uniform(n, 2), blocks=list(blocks),
                            allow_singular=True)


def random_blocks(rng, n, sd=(0.005, 0.03), max_corr=0.8):
    out = []
    for _ in range(n):
        s = rng.uniform(*sd, 2)
        rho = rng.uniform(-max_corr, max_corr)
        out.append(np.array([[s[0] ** 2, rho * s[0] * s[1]], [rho * s[0] * s[1], s[1] ** 2]]))
    return np.array(out)


def horn_tls(P):
    """Horn 1.1(e) with the errata applied: centred sums (l.198), θ = ½·atan2(a, b) (l.212),
    line x sinθ − y cosθ + ρ = 0 through the centroid; e1², e2² = ½(d ∓ c)."""
    x0, y0 = P.mean(axis=0)
    xc, yc = P[:, 0] - x0, P[:, 1] - y0
    a = 2 * np.sum(xc * yc)
    b = np.sum(xc ** 2) - np.sum(yc ** 2)
    c = np.hypot(a, b)
    d = np.sum(xc ** 2) + np.sum(yc ** 2)
    theta = 0.5 * np.arctan2(a, b)
    rho = -(x0 * np.sin(theta) - y0 * np.cos(theta))
    return theta, rho, 0.5 * (d - c), 0.5 * (d + c)


def homogeneous(phi, d):
    return np.array([np.cos(phi), np.sin(phi), -d])


def same_line(l1, l2, atol):
    s = np.sign(l1 @ l2)
    np.testing.assert_allclose(l1, s * l2, atol=atol)


def test_vertical_line_exact_recovery_and_closed_form_precision():
    y = np.linspace(1.0, 9.0, 9)
    P = np.c_[np.full(9, 2.0), y]
    sigma = 0.01
    r = fit_line2d(P, cov_iso(9, sigma))
    np.testing.assert_allclose(r.values, [0.0, 2.0], atol=1e-12)
    # independent: g = x cos φ + y sin φ − d at φ = 0 has ∂g/∂(φ, d) = (y, −1), so the
    # closed forms of the notes: var φ = σ²/Σ(y−ȳ)², var d = σ²/n + ȳ² var φ, cov = ȳ var φ
    Syy = np.sum((y - y.mean()) ** 2)
    vphi = sigma ** 2 / Syy
    expected = np.array([[vphi, y.mean() * vphi], [y.mean() * vphi,
                                                   sigma ** 2 / 9 + y.mean() ** 2 * vphi]])
    np.testing.assert_allclose(r.covariance_theoretical, expected, rtol=1e-10)
    g = r.geometry
    np.testing.assert_allclose(g["homogeneous"]["vector"].value, [1, 0, -2], atol=1e-12)
    cen = g["centroid"]
    np.testing.assert_allclose(cen["point"], [2.0, y.mean()], atol=1e-10)
    np.testing.assert_allclose(np.abs(cen["direction_vector"]), [0, 1], atol=1e-12)
    np.testing.assert_allclose(np.diag(cen.covariance),
                               [sigma ** 2 / 9, vphi], rtol=1e-10)
    assert abs(cen.covariance[0, 1]) < 1e-12 * vphi
    assert g["line"]["form_factor"] == pytest.approx(0.0, abs=1e-7)
    # the homogeneous covariance has rank 2 with null space (a, b, 0)
    H = g["homogeneous"].covariance
    assert np.linalg.norm(H @ [1.0, 0.0, 0.0]) < 1e-15
    assert r.variance_factor.redundancy == 7


def test_direct_solution_is_horn_corrected_and_the_printed_forms_are_wrong():
    rng = np.random.default_rng(11)
    t = rng.uniform(-3, 3, 30)
    P = np.c_[40 + 0.8 * t, -25 + 0.6 * t] + rng.normal(0, 0.05, (30, 2))
    phi, d = Line2D().initial(P, np.ones(30))
    theta, rho, _, _ = horn_tls(P)
    same_line(homogeneous(phi, d), np.array([np.sin(theta), -np.cos(theta), rho]), 1e-9)
    # l.198 as printed (uncentred b) gives another direction
    a = 2 * np.sum((P[:, 0] - P[:, 0].mean()) * (P[:, 1] - P[:, 1].mean()))
    b_printed = np.sum(P[:, 0] ** 2) - np.sum(P[:, 1] ** 2)
    assert abs(0.5 * np.arctan2(a, b_printed) - theta) > 0.1
    # weighting (l.244): the weighted moment sums are right; multiplying coordinates by w is not
    w = rng.uniform(0.2, 3.0, 30)
    phi_w, d_w = Line2D().initial(P, w)
    m = w @ P / w.sum()
    Q = P - m
    a_w = 2 * np.sum(w * Q[:, 0] * Q[:, 1])
    b_w = np.sum(w * Q[:, 0] ** 2) - np.sum(w * Q[:, 1] ** 2)
    th_w = 0.5 * np.arctan2(a_w, b_w)
    same_line(homogeneous(phi_w, d_w),
              np.array([np.sin(th_w), -np.cos(th_w), -(m[0] * np.sin(th_w) - m[1] * np.cos(
                  th_w))]), 1e-9)
    th_literal = horn_tls(P * w[:, None])[0]
    assert abs(np.sin(th_literal - th_w)) > 1e-3


def test_equal_isotropic_sigma_is_the_closed_form_tls_with_horns_precision():
    rng = np.random.default_rng(5)
    n, sigma = 25, 0.02
    t = np.sort(rng.uniform(-4, 4, n))
    P = np.c_[12 + np.cos(2.5) * t, 30 + np.sin(2.5) * t] + rng.normal(0, sigma, (n, 2))
    r = fit_line2d(P, cov_iso(n, sigma))
    theta, rho, e1, e2 = horn_tls(P)
    nH = np.array([np.sin(theta), -np.cos(theta)])
    phi, d = r.values
    same_line(homogeneous(phi, d), np.array([*nH, rho]), 1e-10)
    line = r.geometry["line"]
    np.testing.assert_allclose(line["principal_moments"], [e1, e2], rtol=1e-9)
    assert line["form_factor"] == pytest.approx(np.sqrt(e1 / e2), rel=1e-9)
    # Ω = e1²/σ² (Horn's minimum sum of squares)
    assert r.variance_factor.omega == pytest.approx(e1 / sigma ** 2, rel=1e-9)
    # the notes' covariance of (θ, ρ): var θ = σ²/e2², var ρ = σ²/n + t0² var θ,
    # cov(ρ, θ) = −t0 var θ with t0 the along-line position of the centroid
    x0, y0 = P.mean(axis=0)
    t0 = x0 * np.cos(theta) + y0 * np.sin(theta)
    vth = sigma ** 2 / e2
    C_H = np.array([[vth, -t0 * vth], [-t0 * vth, sigma ** 2 / n + t0 ** 2 * vth]])
    s = np.sign(np.array([np.cos(phi), np.sin(phi)]) @ nH)      # d = −s ρ
    J = np.diag([1.0, -s])
    np.testing.assert_allclose(r.covariance_theoretical, J @ C_H @ J, rtol=1e-8)


def mahalanobis_fit(P, blocks, start):
    def res(q):
        n = np.array([np.cos(q[0]), np.sin(q[0])])
        return (P @ n - q[1]) / np.sqrt(np.einsum("i,kij,j->k", n, blocks, n))
    sol = optimize.least_squares(res, start, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    h = 1e-6
    J = np.stack([(res(sol.x + h * e) - res(sol.x - h * e)) / (2 * h) for e in np.eye(2)], 1)
    return sol, np.linalg.inv(J.T @ J)


def test_correlated_covariances_agree_with_an_independent_mahalanobis_fit():
    rng = np.random.default_rng(8)
    n = 18
    blocks = random_blocks(rng, n)
    t = np.linspace(-6, 6, n)
    P0 = np.c_[3 + np.cos(0.3) * t, -1 + np.sin(0.3) * t]
    P = P0 + np.array([rng.multivariate_normal([0, 0], B) for B in blocks])
    r = fit_line2d(P, cov_blocks(blocks))
    sol, C = mahalanobis_fit(P, blocks, r.geometry.start)
    np.testing.assert_allclose(r.values, sol.x, atol=1e-10)
    assert r.variance_factor.omega == pytest.approx(2 * sol.cost, rel=1e-9)
    np.testing.assert_allclose(r.covariance_theoretical, C, rtol=1e-5)
    # the centroid point is the foot of the centroid of the fitted points weighted by
    # 1/(nᵀ Σ_i n), the inverse variances across the line
    phi, d = r.values
    nn = np.array([np.cos(phi), np.sin(phi)])
    w = 1 / np.einsum("i,kij,j->k", nn, blocks, nn)
    Y = r.fitted.reshape(-1, 2)
    np.testing.assert_allclose(Y @ nn, d, atol=1e-10)             # fitted points on the line
    m = w @ Y / w.sum()
    cen = r.geometry["centroid"]
    np.testing.assert_allclose(cen["point"], m - (m @ nn - d) * nn, atol=1e-9)


def test_exact_abscissae_reduce_to_the_regression_of_y_on_x():
    # σ_x = 0 (a singular covariance: x held fixed): the line is Horn 2.3's y = a + b x
    rng = np.random.default_rng(6)
    x = np.linspace(-3, 7, 15)
    y = 1.5 + 0.4 * x + rng.normal(0, 0.05, 15)
    blocks = np.array([np.diag([0.0, 0.05 ** 2])] * 15)
    r = fit_line2d(np.c_[x, y], cov_blocks(blocks))
    fit = stats.linregress(x, y)
    a, b = fit.intercept, fit.slope

    def normal_form(q):                    # −b x + y − a = 0 → (φ, d) (here a > 0: d > 0)
        h = np.hypot(q[1], 1.0)
        n, d = np.array([-q[1], 1.0]) / h, q[0] / h
        return np.array([np.arctan2(n[1], n[0]), d])

    np.testing.assert_allclose(r.values, normal_form([a, b]), atol=1e-10)
    X = np.c_[np.ones(15), x]
    Cab = 0.05 ** 2 * np.linalg.inv(X.T @ X)
    h = 1e-7
    J = np.stack([(normal_form(np.array([a, b]) + h * e) - normal_form(np.array([a, b]) - h * e))
                  / (2 * h) for e in np.eye(2)], 1)
    np.testing.assert_allclose(r.covariance_theoretical, J @ Cab @ J.T, rtol=1e-6)
    # the fitted points keep their abscissae
    np.testing.assert_allclose(r.fitted.reshape(-1, 2)[:, 0], x, atol=1e-12)


def test_geometry_jacobians_by_finite_differences():
    rng = np.random.default_rng(2)
    P = np.c_[np.linspace(0, 5, 8), 1 + 0.5 * np.linspace(0, 5, 8)] + rng.normal(0, .05, (8, 2))
    r = fit_line2d(P, cov_iso(8, 0.05))
    model = Line2D()
    blocks = {b.name: b for b in model.geometry(r.values, r)}
    x0 = blocks["centroid"].extra["point"]

    def centroid(q):                      # offset along the normal of the line at x0, α
        n = np.array([np.cos(q[0]), np.sin(q[0])])
        return np.array([q[1] - n @ x0, q[0] - np.pi / 2])

    def hom(q):
        return homogeneous(*q)

    for name, f in (("centroid", centroid), ("homogeneous", hom)):
        h = 1e-6
        J = np.stack([(f(r.values + h * e) - f(r.values - h * e)) / (2 * h)
                      for e in np.eye(2)], 1)
        np.testing.assert_allclose(blocks[name].jacobian, J, atol=1e-8)
    # constraint Jacobians
    x = r.values + np.array([0.01, -0.02])
    Y = P + 0.01
    h = 1e-6
    Jx = np.stack([(model.constraint(x + h * e, Y) - model.constraint(x - h * e, Y))[:, 0]
                   / (2 * h) for e in np.eye(2)], 1)
    np.testing.assert_allclose(model.jacobian_x(x, Y)[:, 0, :], Jx, atol=1e-8)
    for k in range(2):
        E = np.zeros_like(Y)
        E[:, k] = h
        Jy = (model.constraint(x, Y + E) - model.constraint(x, Y - E))[:, 0] / (2 * h)
        np.testing.assert_allclose(model.jacobian_y(x, Y)[:, 0, k], Jy, atol=1e-8)


def test_monte_carlo_calibration_with_correlated_anisotropic_points():
    rng = np.random.default_rng(2024)
    n = 15
    blocks = random_blocks(rng, n, sd=(0.01, 0.04))
    truth = np.array([2.2, 4.0])                       # φ, d
    nn = np.array([np.cos(truth[0]), np.sin(truth[0])])
    t = np.array([np.sin(truth[0]), -np.cos(truth[0])])
    s = np.linspace(-3, 5, n)
    P0 = truth[1] * nn + s[:, None] * t
    cov = cov_blocks(blocks)
    # reference covariance at the truth (dense textbook GH formula), independent of the engine
    Bx = np.c_[-(P0 @ t), -np.ones(n)]
    wgt = 1 / np.einsum("i,kij,j->k", nn, blocks, nn)
    C_ref = np.linalg.inv((Bx * wgt[:, None]).T @ Bx)
    ref = fit_line2d(P0, cov)
    np.testing.assert_allclose(ref.values, truth, atol=1e-12)
    np.testing.assert_allclose(ref.covariance_theoretical, C_ref, rtol=1e-9)
    cen0 = ref.geometry["centroid"]
    x0, C_cen = cen0["point"], cen0.covariance
    L = np.stack([np.linalg.cholesky(B) for B in blocks])
    K = 300
    est, cen, vf = [], [], []
    for _ in range(K):
        r = fit_line2d(P0 + np.einsum("kij,kj->ki", L, rng.standard_normal((n, 2))), cov)
        phi, d = r.values
        est.append([phi, d])
        cen.append([d - np.array([np.cos(phi), np.sin(phi)]) @ x0, phi - np.pi / 2])
        vf.append(r.variance_factor.estimate)
    est, cen = np.array(est), np.array(cen)
    checks = [mean_variance_factor_test(np.array(vf), n - 2),
              whitened_scatter_test(est, C_ref), bias_test(est, truth, C_ref),
              whitened_scatter_test(cen, C_cen),
              bias_test(cen, np.array([0.0, truth[0] - np.pi / 2]), C_cen)]
    for c in checks:
        assert c.accepted, str(c)
    # the centroid form is well conditioned: correlation 0, unlike (φ, d) far from the origin
    corr = C_ref[0, 1] / np.sqrt(C_ref[0, 0] * C_ref[1, 1])
    assert abs(corr) > 0.3 and abs(C_cen[0, 1]) < 1e-12 * np.sqrt(C_cen[0, 0] * C_cen[1, 1])


@settings(max_examples=20, deadline=None)
@given(angle=st.floats(-np.pi, np.pi), scale=st.floats(0.1, 10.0),
       shift=st.tuples(st.floats(-100, 100), st.floats(-100, 100)), seed=st.integers(0, 999),
       direction=st.floats(0, np.pi))
def test_a_similarity_of_the_points_moves_the_line_alike(angle, scale, shift, seed, direction):
    rng = np.random.default_rng(seed)
    n = 12
    blocks = random_blocks(rng, n)
    s = np.linspace(-5, 5, n)
    P = np.c_[1 + np.cos(direction) * s, 2 + np.sin(direction) * s] + np.array(
        [rng.multivariate_normal([0, 0], B) for B in blocks])
    R = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    Q = scale * P @ R.T + np.array(shift)
    a = fit_line2d(P, cov_blocks(blocks))
    b = fit_line2d(Q, cov_blocks(scale ** 2 * R @ blocks @ R.T))
    na = np.array([np.cos(a.values[0]), np.sin(a.values[0])])
    nb = R @ na
    expected = np.array([*nb, -(scale * a.values[1] + nb @ np.array(shift))])
    same_line(homogeneous(*b.values), expected, 1e-7 * (1 + scale * 10 + 100))
    assert b.variance_factor.estimate == pytest.approx(a.variance_factor.estimate, rel=1e-6)
    np.testing.assert_allclose(np.abs(b.diagnostics.test_statistic),
                               np.abs(a.diagnostics.test_statistic), rtol=1e-5, atol=1e-8)
    assert b.geometry["line"]["form_factor"] == pytest.approx(
        a.geometry["line"]["form_factor"], rel=1e-6)
    p = rng.permutation(n)
    c = fit_line2d(P[p], cov_blocks(blocks[p]))
    np.testing.assert_allclose(c.diagnostics.redundancy, a.diagnostics.redundancy[p], rtol=1e-8)
    np.testing.assert_allclose(c.diagnostics.test_statistic, a.diagnostics.test_statistic[p],
                               rtol=1e-6, atol=1e-9)


def test_degenerate_inputs_are_named():
    with pytest.raises(DegenerateConfiguration, match="coincide"):
        fit_line2d(np.tile([3.0, -1.0], (5, 1)))
    with pytest.raises(DegenerateConfiguration, match="coincide"):
        fit_line2d([[1.0, 1.0], [1.0, 1.0]])
    with pytest.raises(DegenerateConfiguration, match="isotropic"):
        fit_line2d([[0, 0], [1, 0], [0, 1], [1, 1]])
    hexagon = np.c_[np.cos(np.arange(6) * np.pi / 3), np.sin(np.arange(6) * np.pi / 3)]
    with pytest.raises(DegenerateConfiguration, match="direction of the line is undetermined"):
        fit_line2d(5 + 2 * hexagon, start=[0.3, 1.0])        # refused even with a start
    with pytest.raises(NotEnoughObservations):
        fit_line2d([[1.0, 2.0]])
    # two distinct points: the line through them, redundancy 0
    r = fit_line2d([[0.0, 1.0], [2.0, 3.0]])
    same_line(homogeneous(*r.values), np.array([1, -1, 1]) / np.sqrt(2), 1e-12)
    assert r.variance_factor.estimate is None


def test_api_line2d():
    client = TestClient(app)
    res = client.post("/v1/fit/line2d", json=EXAMPLE)
    assert res.status_code == 200
    doc = res.json()
    P = np.array(EXAMPLE["points"])
    blocks = np.array(EXAMPLE["covariance"]["blocks"])
    sol, C = mahalanobis_fit(P, blocks, [0.0, 2.0])
    np.testing.assert_allclose(doc["parameters"]["values"], sol.x, atol=1e-9)
    np.testing.assert_allclose(doc["covariance"]["theoretical"], C, rtol=1e-5)
    assert doc["parameters"]["names"] == ["phi", "d"]
    assert abs(doc["parameters"]["values"][0]) < 0.01            # vertical: φ ≈ 0
    assert set(doc["geometry"]) == {"model", "line", "homogeneous", "centroid", "start"}
    assert set(doc["representation"]) == {"parameters", "line", "homogeneous", "centroid"}
    assert 0 < doc["geometry"]["line"]["form_factor"] < 0.01
    assert doc["geometry"]["centroid"]["order"] == ["offset", "direction"]
    assert len(doc["diagnostics"]) == len(P)
    bad = client.post("/v1/fit/line2d", json={"points": [[0, 0], [1, 0], [1, 1], [0, 1]]})
    assert bad.status_code == 422 and bad.json()["code"] == "degenerate_configuration"
    assert "isotropic" in bad.json()["detail"]
    bad = client.post("/v1/fit/line2d", json={"points": [[2, 2], [2, 2], [2, 2]]})
    assert bad.json()["code"] == "degenerate_configuration"
    bad = client.post("/v1/fit/line2d", json={"points": [[0, 0]]})
    assert bad.json()["code"] == "not_enough_observations"
    bad = client.post("/v1/fit/line2d", json={**EXAMPLE, "start": {"phi": 0.0}})
    assert bad.json()["code"] == "invalid_input"

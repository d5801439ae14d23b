"""The point nearest to several uncertain lines (Horn 1.1(f), 5.6, corrected): exact recovery
with the textbook covariance, Horn's closed form (and its printed sign error), an independent
maximum-likelihood fit with scipy, Monte Carlo calibration, invariance, lines from
/v1/fit/line2d in both output forms, the near-parallel check, outlier lines, and the API."""

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize

from app.main import app
from app.routers.intersection2d import EXAMPLE, HOMOGENEOUS_EXAMPLE
from engine.covariance import build_covariance
from engine.errors import (
    DegenerateConfiguration,
    InvalidCovariance,
    InvalidInput,
    NotEnoughObservations,
)
from engine.groups import Groups
from engine.models.intersection2d import (
    Intersection2D,
    LineObservation,
    direct_solution,
    fit_intersection2d,
    homogeneous_jacobian,
    line_from_homogeneous,
    line_from_point_direction,
)
from engine.models.line2d import fit_line2d
from tests.montecarlo import bias_test, mean_variance_factor_test, whitened_scatter_test

X_TRUE = np.array([3.0, -2.0])
ANGLES = np.array([0.1, 0.9, 1.7, 2.3, 2.9])
ALONG = np.array([-4.0, 2.0, 6.0, -1.5, 3.0])      # reference points' distance from X_TRUE


def t_of(a):
    return np.array([np.cos(a), np.sin(a)])


def nu_of(a):
    return np.array([-np.sin(a), np.cos(a)])


def covariances(rng, m, sq=(0.01, 0.03), sa=(0.001, 0.004), max_corr=0.6):
    out = []
    for _ in range(m):
        s = np.array([rng.uniform(*sq), rng.uniform(*sa)])
        rho = rng.uniform(-max_corr, max_corr)
        out.append(np.array([[s[0] ** 2, rho * s[0] * s[1]], [rho * s[0] * s[1], s[1] ** 2]]))
    return np.array(out)


def star(C, angles=ANGLES, along=ALONG, X=X_TRUE, noise=None):
    """Lines through X with reference points X + along·t; noise (m×2) on (q, α)."""
    noise = np.zeros((len(angles), 2)) if noise is None else noise
    return [LineObservation(X + s * t_of(a), a + e[1], Ci, offset=e[0])
            for a, s, Ci, e in zip(angles, along, C, noise, strict=True)]


def reference_covariance(C, angles=ANGLES, along=ALONG):
    """Textbook GH at the truth: N = Σ ν νᵀ / (b Σ bᵀ), b = [−1, −s] with s = t·(X − x0)."""
    N = np.zeros((2, 2))
    for a, s, Ci in zip(angles, along, C, strict=True):
        b = np.array([-1.0, s])            # s = t·(X − x0) = −along
        N += np.outer(nu_of(a), nu_of(a)) / (b @ Ci @ b)
    return np.linalg.inv(N)


def test_exact_recovery_and_textbook_covariance():
    C = covariances(np.random.default_rng(1), 5)
    r = fit_intersection2d(star(C))
    np.testing.assert_allclose(r.values, X_TRUE, atol=1e-12)
    np.testing.assert_allclose(r.covariance_theoretical, reference_covariance(C), rtol=1e-9)
    g = r.geometry["point"]
    np.testing.assert_allclose(g["distances"], 0, atol=1e-12)
    ev = np.linalg.eigvalsh(reference_covariance(C))
    np.testing.assert_allclose(g["error_ellipse"]["semi_axes"], np.sqrt(ev[::-1]), rtol=1e-8)
    assert r.variance_factor.redundancy == 3
    assert r.diagnostics.n_groups == 5                       # one group per line


def horn_lines(lines):
    """Horn's x sinθ − y cosθ + ρ = 0 for each line (θ = direction angle)."""
    th = np.array([ln.angle for ln in lines])
    x0 = np.array([ln.point for ln in lines])
    rho = -(x0[:, 0] * np.sin(th) - x0[:, 1] * np.cos(th))
    return np.sin(th), np.cos(th), rho


def test_horn_closed_form_corrected_and_the_printed_sign_error():
    rng = np.random.default_rng(3)
    m = 6
    angles = rng.uniform(0, np.pi, m)
    # offsets only (σ_α = 0, equal σ_q): the rigorous point is Horn's least-squares point
    C = np.array([np.diag([0.02 ** 2, 0.0])] * m)
    lines = [LineObservation(X_TRUE + rng.uniform(-5, 5) * t_of(a) + rng.normal(0, 0.02)
                             * nu_of(a), a, Ci) for a, Ci in zip(angles, C, strict=True)]
    r = fit_intersection2d(lines)
    s, c, rho = horn_lines(lines)
    D = np.sum(s * s) * np.sum(c * c) - np.sum(s * c) ** 2
    x = (-np.sum(c * c) * np.sum(rho * s) + np.sum(s * c) * np.sum(rho * c)) / D
    y = (-np.sum(s * c) * np.sum(rho * s) + np.sum(s * s) * np.sum(rho * c)) / D
    np.testing.assert_allclose(r.values, [x, y], atol=1e-10)
    np.testing.assert_allclose(direct_solution(lines), [x, y], atol=1e-10)
    # covariance σ²(AᵀA)⁻¹ with rows (sinθ, −cosθ) (notes, 1.1(f) quality)
    A = np.c_[s, -c]
    np.testing.assert_allclose(r.covariance_theoretical, 0.02 ** 2 * np.linalg.inv(A.T @ A),
                               rtol=1e-9)
    # as printed (l.262–265) the point is wrong
    xp = (np.sum(c * c) * np.sum(rho * s) + np.sum(s * c) * np.sum(rho * c)) / D
    yp = (np.sum(s * c) * np.sum(rho * s) + np.sum(s * s) * np.sum(rho * c)) / D
    assert np.hypot(xp - x, yp - y) > 1.0
    # Δ = Σ_{i<j} sin²(θ_i − θ_j) (notes), the determinant the near-parallel check is built on
    i, j = np.triu_indices(m, 1)
    np.testing.assert_allclose(D, np.sum(np.sin(angles[i] - angles[j]) ** 2), rtol=1e-12)


def ml_fit(lines, start):
    """Independent maximum likelihood: unknowns X and the true angles α_i; the true offsets
    follow, q_i = ν(α_i)·(X − x0_i); whitened residuals of (q_i, α_i)."""
    m = len(lines)
    Linv = [np.linalg.inv(np.linalg.cholesky(ln.covariance)) for ln in lines]

    def res(p):
        X, al = p[:2], p[2:]
        out = []
        for ln, a, W in zip(lines, al, Linv, strict=True):
            q = nu_of(a) @ (X - ln.point)
            out.append(W @ np.array([q - ln.offset, a - ln.angle]))
        return np.concatenate(out)

    p0 = np.r_[start, [ln.angle for ln in lines]]
    sol = optimize.least_squares(res, p0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    h = 1e-7
    J = np.stack([(res(sol.x + h * e) - res(sol.x - h * e)) / (2 * h)
                  for e in np.eye(2 + m)], 1)
    return sol, np.linalg.inv(J.T @ J)[:2, :2]


def test_agrees_with_an_independent_maximum_likelihood_fit():
    rng = np.random.default_rng(7)
    C = covariances(rng, 5, sq=(0.05, 0.2), sa=(0.01, 0.03))
    noise = np.array([rng.multivariate_normal([0, 0], Ci) for Ci in C])
    lines = star(C, noise=noise)
    r = fit_intersection2d(lines)
    sol, Cx = ml_fit(lines, r.geometry.start)
    np.testing.assert_allclose(r.values, sol.x[:2], atol=1e-9)
    assert r.variance_factor.omega == pytest.approx(2 * sol.cost, rel=1e-8)
    np.testing.assert_allclose(r.covariance_theoretical, Cx, rtol=1e-5)


def test_jacobians_by_finite_differences():
    rng = np.random.default_rng(9)
    lines = star(covariances(rng, 5))
    model = Intersection2D(np.array([ln.point for ln in lines]))
    x = X_TRUE + np.array([0.3, -0.2])
    Y = np.c_[rng.normal(0, 0.1, 5), ANGLES + 0.05]
    h = 1e-6
    Jx = np.stack([(model.constraint(x + h * e, Y) - model.constraint(x - h * e, Y))[:, 0]
                   / (2 * h) for e in np.eye(2)], 1)
    np.testing.assert_allclose(model.jacobian_x(x, Y)[:, 0, :], Jx, atol=1e-8)
    for k in range(2):
        E = np.zeros_like(Y)
        E[:, k] = h
        Jy = (model.constraint(x, Y + E) - model.constraint(x, Y - E))[:, 0] / (2 * h)
        np.testing.assert_allclose(model.jacobian_y(x, Y)[:, 0, k], Jy, atol=1e-8)
    # homogeneous (a, b, c) → (q, α) at a point of the line
    lv = np.array([0.6, -1.3, 2.2])
    p = np.array([1.0, (2.2 + 0.6) / 1.3])                   # on the line

    def qa(l):
        h_ = np.hypot(l[0], l[1])
        return np.array([-(l[0] * p[0] + l[1] * p[1] + l[2]) / h_, np.arctan2(-l[0], l[1])])

    J = np.stack([(qa(lv + h * e) - qa(lv - h * e)) / (2 * h) for e in np.eye(3)], 1)
    np.testing.assert_allclose(homogeneous_jacobian(lv, p), J, atol=1e-8)


def test_monte_carlo_calibration():
    rng = np.random.default_rng(55)
    C = covariances(rng, 5)
    C_ref = reference_covariance(C)
    L = np.stack([np.linalg.cholesky(Ci) for Ci in C])
    K = 300
    est, vf, z = [], [], []
    for k in range(K):
        noise = np.einsum("kij,kj->ki", L, rng.standard_normal((5, 2)))
        r = fit_intersection2d(star(C, noise=noise))
        est.append(r.values)
        vf.append(r.variance_factor.estimate)
        z.append(r.diagnostics.test_statistic[k % 5])
    est = np.array(est)
    for c in (mean_variance_factor_test(np.array(vf), 3), whitened_scatter_test(est, C_ref),
              bias_test(est, X_TRUE, C_ref)):
        assert c.accepted, str(c)
    # the per-line test statistics are standard normal
    z = np.array(z)
    assert abs(z.mean()) < 4 / np.sqrt(K) and abs(z.std() - 1) < 0.15


@settings(max_examples=20, deadline=None)
@given(angle=st.floats(-np.pi, np.pi), scale=st.floats(0.1, 10.0),
       shift=st.tuples(st.floats(-100, 100), st.floats(-100, 100)), seed=st.integers(0, 999))
def test_a_similarity_of_the_lines_moves_the_point_alike(angle, scale, shift, seed):
    rng = np.random.default_rng(seed)
    C = covariances(rng, 5)
    noise = np.array([rng.multivariate_normal([0, 0], Ci) for Ci in C])
    lines = star(C, noise=noise)
    R = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    S = np.diag([scale, 1.0])                       # offsets scale, angles do not
    moved = [LineObservation(scale * R @ ln.point + shift, ln.angle + angle, S @ ln.covariance
                             @ S, offset=scale * ln.offset) for ln in lines]
    a, b = fit_intersection2d(lines), fit_intersection2d(moved)
    np.testing.assert_allclose(b.values, scale * R @ a.values + shift, atol=1e-8 * (1 + scale))
    np.testing.assert_allclose(b.covariance_theoretical,
                               scale ** 2 * R @ a.covariance_theoretical @ R.T,
                               rtol=1e-6, atol=1e-12 * scale ** 2)
    assert b.variance_factor.estimate == pytest.approx(a.variance_factor.estimate, rel=1e-6)
    np.testing.assert_allclose(b.diagnostics.test_statistic, a.diagnostics.test_statistic,
                               rtol=1e-5, atol=1e-8)
    p = rng.permutation(5)
    c = fit_intersection2d([lines[i] for i in p])
    np.testing.assert_allclose(c.values, a.values, atol=1e-10)
    np.testing.assert_allclose(c.diagnostics.redundancy, a.diagnostics.redundancy[p], rtol=1e-8)


def test_lines_from_line2d_in_both_output_forms_give_the_same_point():
    rng = np.random.default_rng(21)
    obs_c, obs_h = [], []
    for a in (0.2, 1.3, 2.4):
        s = np.linspace(-4, 4, 10)
        P = X_TRUE + 3 * t_of(a) + s[:, None] * t_of(a) + rng.normal(0, 0.01, (10, 2))
        g = fit_line2d(P, build_covariance(20, Groups.uniform(10, 2), sigma=0.01)).geometry
        cen, hom = g["centroid"], g["homogeneous"]
        obs_c.append(line_from_point_direction(
            cen["point"], cen["direction_vector"], sigma_offset=cen["offset"].std,
            sigma_angle=cen["direction"].std))
        obs_h.append(line_from_homogeneous(hom["vector"].value,
                                           hom.covariance))
        np.testing.assert_allclose(obs_h[-1].point, cen["point"], atol=1e-9)
        np.testing.assert_allclose(obs_h[-1].covariance, cen.covariance,
                                   rtol=1e-7, atol=1e-15)
    a, b = fit_intersection2d(obs_c), fit_intersection2d(obs_h)
    np.testing.assert_allclose(a.values, b.values, atol=1e-10)
    np.testing.assert_allclose(a.covariance_theoretical, b.covariance_theoretical, rtol=1e-6)
    assert np.linalg.norm(a.values - X_TRUE) < 0.05


def test_an_outlying_line_is_found():
    rng = np.random.default_rng(4)
    angles = np.linspace(0, np.pi, 8, endpoint=False)
    along = rng.uniform(-3, 3, 8)
    C = np.array([np.diag([0.01 ** 2, 0.001 ** 2])] * 8)
    noise = np.c_[rng.normal(0, 0.01, 8), rng.normal(0, 0.001, 8)]
    noise[5, 0] += 0.12                                   # 12 σ across the line
    r = fit_intersection2d(star(C, angles, along, noise=noise))
    # data snooping: the largest test statistic points at the line (others may be dragged
    # along, as in any adjustment with redundancy numbers below 1)
    assert r.diagnostics.outlier[5]
    assert int(np.argmax(np.abs(r.diagnostics.test_statistic))) == 5
    assert r.summary.max_test_statistic.at == 5


def test_parallel_and_other_bad_lines_are_named():
    C = np.diag([1e-4, 1e-6])
    par = [LineObservation(np.array([0.0, k]), 0.3, C) for k in range(3)]
    with pytest.raises(DegenerateConfiguration, match="parallel") as exc:
        fit_intersection2d(par)
    assert exc.value.extra["max_crossing_angle"] == pytest.approx(0.0, abs=1e-12)
    near = [LineObservation(np.zeros(2), 0.3, C), LineObservation(np.ones(2), 0.3 + 1e-5, C)]
    with pytest.raises(DegenerateConfiguration, match="1e-05 rad") as exc:
        fit_intersection2d(near)
    assert exc.value.extra["condition_number"] > 1e8
    ok = [LineObservation(np.zeros(2), 0.3, C), LineObservation(np.array([0.0, 1.0]),
                                                                0.3 + 1e-3, C)]
    r = fit_intersection2d(ok)                       # 1 mrad apart: far, but determined
    assert r.geometry["point"]["conditioning"]["max_crossing_angle"] == \
        pytest.approx(1e-3, rel=1e-6)
    with pytest.raises(NotEnoughObservations):
        fit_intersection2d(par[:1])
    with pytest.raises(InvalidInput, match="zero vector"):
        line_from_point_direction([0, 0], [0, 0], sigma_offset=1)
    with pytest.raises(InvalidInput, match="uncertainty"):
        line_from_point_direction([0, 0], [1, 0])
    with pytest.raises(InvalidCovariance):
        line_from_point_direction([0, 0], [1, 0], covariance=[[1, 2], [2, 1]])
    with pytest.raises(DegenerateConfiguration, match="infinity"):
        line_from_homogeneous([0, 0, 1], np.eye(3))


def test_api_intersection2d():
    client = TestClient(app)
    res = client.post("/v1/fit/intersection2d", json=EXAMPLE)
    assert res.status_code == 200
    doc = res.json()
    lines = [line_from_point_direction(ln["point"], ln["direction"],
                                       sigma_offset=ln["sigma_offset"],
                                       sigma_angle=ln["sigma_angle"]) for ln in EXAMPLE["lines"]]
    sol, Cx = ml_fit(lines, [12.0, 7.5])
    np.testing.assert_allclose(doc["parameters"]["values"], sol.x[:2], atol=1e-9)
    np.testing.assert_allclose(doc["covariance"]["theoretical"], Cx, rtol=1e-5)
    assert len(doc["diagnostics"]) == 3 and doc["variance_factor"]["redundancy"] == 1
    assert set(doc["representation"]) == {"parameters", "point", "observations"}
    assert doc["geometry"]["point"]["order"] == ["point[0]", "point[1]"]
    assert doc["geometry"]["point"]["conditioning"]["max_crossing_angle"] == pytest.approx(
        np.pi / 3, abs=1e-3)
    res = client.post("/v1/fit/intersection2d", json=HOMOGENEOUS_EXAMPLE)
    assert res.status_code == 200
    np.testing.assert_allclose(res.json()["parameters"]["values"], [12.0, 7.5], atol=0.05)
    par = {"lines": [{"point": [0, 0], "direction": [1, 0], "sigma_offset": 0.1},
                     {"point": [0, 1], "direction": [-1, 1e-6], "sigma_offset": 0.1}]}
    bad = client.post("/v1/fit/intersection2d", json=par)
    assert bad.status_code == 422 and bad.json()["code"] == "degenerate_configuration"
    assert bad.json()["max_crossing_angle"] == pytest.approx(1e-6, rel=1e-3)
    bad = client.post("/v1/fit/intersection2d", json={"lines": [
        {"point": [0, 0], "direction": [1, 0]}]})
    assert bad.json()["code"] == "validation_error"
    bad = client.post("/v1/fit/intersection2d", json={"lines": [
        {"homogeneous": [1, 0, 0], "sigma_offset": 1}]})
    assert bad.json()["code"] == "validation_error"
    bad = client.post("/v1/fit/intersection2d", json={"lines": [
        {"point": [0, 0], "direction": [1, 0], "covariance": [[1, 0, 0]]},
        {"point": [0, 0], "direction": [0, 1], "sigma_offset": 1}]})
    assert bad.json()["code"] == "invalid_input"
    assert bad.json()["errors"][0]["path"] == "lines[0].covariance"
    bad = client.post("/v1/fit/intersection2d", json={"lines": EXAMPLE["lines"][:1]})
    assert bad.json()["code"] == "not_enough_observations"


def test_api_chain_from_line2d():
    """Three edges fitted by /v1/fit/line2d, their centroid forms (and homogeneous vectors)
    posted to /v1/fit/intersection2d as they come."""
    client = TestClient(app)
    rng = np.random.default_rng(31)
    lines_c, lines_h = [], []
    for a in (0.4, 1.6, 2.7):
        s = np.linspace(1, 6, 8)
        P = X_TRUE + s[:, None] * t_of(a) + rng.normal(0, 0.02, (8, 2))
        doc = client.post("/v1/fit/line2d", json={"points": P.tolist(),
                                                  "covariance": {"sigma": 0.02}}).json()
        cen, hom = doc["geometry"]["centroid"], doc["geometry"]["homogeneous"]
        lines_c.append({"point": cen["point"], "direction": cen["direction_vector"],
                        "sigma_offset": cen["offset"]["std"],
                        "sigma_angle": cen["direction"]["std"]})
        lines_h.append({"homogeneous": hom["vector"]["value"],
                        "covariance": hom["covariance"]["theoretical"]})
    a = client.post("/v1/fit/intersection2d", json={"lines": lines_c}).json()
    b = client.post("/v1/fit/intersection2d", json={"lines": lines_h}).json()
    np.testing.assert_allclose(a["parameters"]["values"], b["parameters"]["values"], atol=1e-9)
    np.testing.assert_allclose(a["covariance"]["theoretical"], b["covariance"]["theoretical"],
                               rtol=1e-6)
    assert np.linalg.norm(np.array(a["parameters"]["values"]) - X_TRUE) < 0.1

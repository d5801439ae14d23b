"""Model selection (issue 4, item 8): ``engine.model_selection`` and /v1/compare/*.

Oracles: statsmodels OLS/WLS ``llf``, ``aic``, ``bic`` (σ estimated; statsmodels counts only the
U regression coefficients, ours counts σ² too: aic_ours = aic_sm + 2, bic_ours = bic_sm + ln N);
scipy.stats.multivariate_normal.logpdf at the fitted values (σ known, also a full covariance);
numpy slogdet; the seed's (1.50) written out term by term; Monte Carlo selection rates against
exact values (nested linear models with known σ: Ω_small − Ω_large ~ χ²₁ exactly; with estimated
σ an F(1, N − 3) statistic), exact two-sided binomial tests at α = 0.001."""

from __future__ import annotations

import numpy as np
import pytest
import statsmodels.api as sm
from fastapi.testclient import TestClient
from scipy import stats

from app.main import create_app
from app.settings import Settings
from engine.covariance import build_covariance
from engine.errors import EngineError, InvalidCovariance, InvalidInput
from engine.gauss_markov import adjust_linear
from engine.groups import Groups
from engine.model_selection import (
    compare_explicit,
    compare_points,
    log_det_covariance,
    point_normals,
)
from engine.models.base import fit_point_model
from engine.models.circle2d import Circle2D
from engine.models.ellipse2d import Ellipse2D, fit_ellipse
from engine.models.line2d import Line2D, fit_line2d
from schemas.compare import CompareResponse
from tests.montecarlo import binomial_test

client = TestClient(create_app(Settings()))


def poly(t, degree):
    return np.vander(np.asarray(t, float), degree + 1, increasing=True)


def formula(degree):
    names = "abcdefg"[:degree + 1]
    terms = [names[0]] + [f"{names[j]}*t**{j}" for j in range(1, degree + 1)]
    return "+".join(terms), {n: 0.0 for n in names}


# -- log-likelihoods, AIC, BIC against independent computations ---------------------------------
def test_log_det_from_the_factor_equals_slogdet():
    rng = np.random.default_rng(3)
    s = rng.uniform(0.1, 3, 7)
    diag = build_covariance(7, Groups(7), sigmas=s)
    assert log_det_covariance(diag) == pytest.approx(np.linalg.slogdet(np.diag(s ** 2))[1])
    M = rng.normal(size=(6, 6))
    S = M @ M.T + 6 * np.eye(6)
    dense = build_covariance(6, Groups(6), matrix=S.tolist())
    assert log_det_covariance(dense) == pytest.approx(np.linalg.slogdet(S)[1])
    B = [(lambda m: m @ m.T + np.eye(2))(rng.normal(size=(2, 2))) for _ in range(4)]
    blocks = build_covariance(8, Groups.uniform(4, 2), blocks=[b.tolist() for b in B])
    assert log_det_covariance(blocks) == pytest.approx(sum(np.linalg.slogdet(b)[1] for b in B))
    singular = build_covariance(3, Groups(3), sigmas=[1.0, 0.0, 1.0], allow_singular=True)
    with pytest.raises(InvalidCovariance):
        log_det_covariance(singular)


@pytest.mark.parametrize("weighted", [False, True])
def test_estimated_variance_equals_statsmodels(weighted):
    rng = np.random.default_rng(11)
    n = 15
    t = np.linspace(-2, 3, n)
    s = rng.uniform(0.5, 2.0, n) if weighted else np.ones(n)
    y = 1.0 - 0.5 * t + 0.2 * t ** 2 + rng.normal(0, s)
    cov = build_covariance(n, Groups(n), sigmas=s)
    cands = [(f"deg{d}", adjust_linear(poly(t, d), y, covariance=cov)) for d in (1, 2, 3)]
    comp = compare_explicit(cands, cov, variance="estimated")
    for d, score in zip((1, 2, 3), comp.scores, strict=True):
        ref = (sm.WLS(y, poly(t, d), weights=1 / s ** 2) if weighted
               else sm.OLS(y, poly(t, d))).fit()
        assert score.log_likelihood == pytest.approx(ref.llf, rel=1e-10)
        assert score.k == d + 2                              # d + 1 coefficients and σ²
        assert score.criteria["aic"] == pytest.approx(ref.aic + 2, rel=1e-10)
        assert score.criteria["bic"] == pytest.approx(ref.bic + np.log(n), rel=1e-10)
        k = d + 2
        assert score.criteria["aicc"] == pytest.approx(ref.aic + 2 + 2 * k * (k + 1)
                                                       / (n - k - 1), rel=1e-10)
        assert score.variance_factor == pytest.approx(ref.ssr / n if not weighted
                                                      else np.sum(ref.wresid ** 2) / n)


@pytest.mark.parametrize("kind", ["sigmas", "matrix"])
def test_known_variance_equals_multivariate_normal(kind):
    rng = np.random.default_rng(5)
    n = 6
    t = np.linspace(0, 1, n)
    if kind == "sigmas":
        S = np.diag(rng.uniform(0.2, 1.0, n) ** 2)
        cov = build_covariance(n, Groups(n), sigmas=np.sqrt(np.diag(S)))
    else:
        M = rng.normal(size=(n, n))
        S = 0.1 * (M @ M.T) + 0.05 * np.eye(n)
        cov = build_covariance(n, Groups(n), matrix=S.tolist())
    y = 2 + t + rng.multivariate_normal(np.zeros(n), S)
    W = np.linalg.inv(S)
    cands = []
    for d in (0, 1, 2):
        A = poly(t, d)
        x = np.linalg.solve(A.T @ W @ A, A.T @ W @ y)
        ll = stats.multivariate_normal(A @ x, S).logpdf(y)
        cands.append((f"deg{d}", adjust_linear(A, y, covariance=cov), ll, d + 1))
    comp = compare_explicit([c[:2] for c in cands], cov)
    for (_n, _r, ll, u), score in zip(cands, comp.scores, strict=True):
        assert score.log_likelihood == pytest.approx(ll, rel=1e-10)
        assert score.criteria["aic"] == pytest.approx(-2 * ll + 2 * u, rel=1e-10)
        assert score.criteria["bic"] == pytest.approx(-2 * ll + u * np.log(n), rel=1e-10)
        aicc = -2 * ll + 2 * u + 2 * u * (u + 1) / (n - u - 1)
        assert score.criteria["aicc"] == pytest.approx(aicc, rel=1e-10)
    # rankings: differences to the best, Akaike weights exp(−Δ/2) normalised
    aic = np.array([s.criteria["aic"] for s in comp.scores])
    r = comp.rankings["aic"]
    w = np.exp(-(aic - aic.min()) / 2)
    w /= w.sum()
    for (name, *_), a, wi in zip(cands, aic, w, strict=True):
        assert r.differences[name] == pytest.approx(a - aic.min(), abs=1e-10)
        assert r.weights[name] == pytest.approx(wi, rel=1e-10)
    assert r.preferred == cands[int(np.argmin(aic))][0]
    assert r.order == [cands[i][0] for i in np.argsort(aic)]


def test_description_length_of_the_mean_is_seed_1_50():
    """Seed (1.50) without outliers for one parameter (the mean) with σ_p = σ/√n:
    Φ = lb(R/σ_p) + Σ [(lb e/2)(v/σ)² + ½ lb 2π(σ/ε)²], R = 256, ε = 1/8 (the seed's)."""
    rng = np.random.default_rng(8)
    n, sigma, R, eps = 18, 5.8, 256.0, 1 / 8
    y = 100 + rng.normal(0, sigma, n)
    v = y.mean() - y
    phi = np.log2(R / (sigma / np.sqrt(n))) + np.sum(
        np.log2(np.e) / 2 * (v / sigma) ** 2 + 0.5 * np.log2(2 * np.pi * (sigma / eps) ** 2))
    cov = build_covariance(n, Groups(n), sigma=sigma)
    comp = compare_explicit([("mean", adjust_linear(np.ones((n, 1)), y, covariance=cov))], cov,
                            parameter_range=R, resolution=eps)
    assert comp.scores[0].criteria["description_length"] == pytest.approx(phi, rel=1e-12)
    # a bit difference is a log₂ likelihood ratio: the resolution shifts all equally
    comp8 = compare_explicit([("mean", adjust_linear(np.ones((n, 1)), y, covariance=cov))],
                             cov, parameter_range=R, resolution=1.0)
    assert (comp.scores[0].criteria["description_length"]
            - comp8.scores[0].criteria["description_length"]) == pytest.approx(3 * n)
    # σ estimated (ML σ̂² = Ω/N), the variance factor coded to its relative precision √(2/N)
    s_hat = np.sqrt(np.mean(v ** 2))
    phi_est = np.log2(R / (s_hat / np.sqrt(n))) + 0.5 * np.log2(n / 2) + np.sum(
        np.log2(np.e) / 2 * (v / s_hat) ** 2 + 0.5 * np.log2(2 * np.pi * (s_hat / eps) ** 2))
    est = compare_explicit([("mean", adjust_linear(np.ones((n, 1)), y, covariance=cov))], cov,
                           parameter_range=R, resolution=eps, variance="estimated")
    assert est.scores[0].criteria["description_length"] == pytest.approx(phi_est, rel=1e-12)


def test_description_length_of_a_line_through_points_is_seed_1_50():
    """The seed's coding of points on a line (x uniform over R to ε, y Gaussian about the line
    to ε, the two parameters over R to σ_p = σ/√n): a horizontal line, isotropic σ, so the
    normal offset is the y residual and the position along the line is x."""
    rng = np.random.default_rng(21)
    n, sigma, R, eps = 12, 0.3, 50.0, 0.125
    x = np.linspace(-10, 10, n)
    P = np.c_[x, 4.0 + rng.normal(0, sigma, n)]
    cov = build_covariance(2 * n, Groups.uniform(n, 2), sigma=sigma)
    res = fit_line2d(P, cov)
    comp = compare_points([("line", res, point_normals(Line2D(), res, 2))], cov, 2,
                          parameter_range=R, resolution=eps)
    F = res.fitted.reshape(-1, 2)
    phi, d = res.values
    v = P[:, 1] * np.sin(phi) + P[:, 0] * np.cos(phi) - d        # signed normal offsets
    phi_par = 2 * np.log2(R / (sigma / np.sqrt(n)))
    phi_pts = np.sum(np.log2(R / eps) + np.log2(np.e) / 2 * (v / sigma) ** 2
                     + 0.5 * np.log2(2 * np.pi * (sigma / eps) ** 2))
    s = comp.scores[0]
    assert s.criteria["description_length"] == pytest.approx(phi_par + phi_pts, rel=1e-6)
    omega = np.sum((v / sigma) ** 2)
    assert s.k == n + 2 and s.n_latent == n and s.n_parameters == 2
    assert s.criteria["geometric_aic"] == pytest.approx(omega + 2 * (n + 2), rel=1e-6)
    assert s.criteria["geometric_mdl"] == pytest.approx(
        omega + (n + 2) * np.log(R ** 2 / sigma ** 2), rel=1e-6)
    # aic: the same with the Gaussian constant of all 2n coordinates
    ll = stats.multivariate_normal(F.ravel(), sigma ** 2 * np.eye(2 * n)).logpdf(P.ravel())
    assert s.log_likelihood == pytest.approx(ll, rel=1e-8)
    assert s.criteria["aic"] == pytest.approx(-2 * ll + 2 * (n + 2), rel=1e-8)


def test_points_with_estimated_variance_use_the_most_general_candidate():
    """Kanatani: σ̂0² = Ω/R of the candidate with the most parameters (the ellipse), then
    every candidate is scored as with the known covariance σ̂0² Σ."""
    rng = np.random.default_rng(12)
    a = np.linspace(0, 2.5, 14)
    P = np.c_[1 + 3 * np.cos(a), 3 * np.sin(a)] + rng.normal(0, 0.05, (14, 2))
    cov = build_covariance(28, Groups.uniform(14, 2), sigma=0.02)   # σ too small: σ̂0² > 1
    fits = [("line", Line2D(), fit_line2d(P, cov)),
            ("circle", Circle2D(), fit_point_model(Circle2D(), P, cov)),
            ("ellipse", Ellipse2D(), fit_ellipse(P, cov))]
    cands = [(n, r, point_normals(m, r, 2)) for n, m, r in fits]
    est = compare_points(cands, cov, 2, variance="estimated", parameter_range=5.0)
    ell = fits[2][2].variance_factor
    s2 = ell.omega / ell.redundancy
    assert ell.redundancy == 28 - 14 - 5 and est.variance_source == "ellipse"
    cov2 = cov.scaled(s2)                        # refitted with σ̂0² Σ as the known covariance
    refits = [("line", Line2D(), fit_line2d(P, cov2)),
              ("circle", Circle2D(), fit_point_model(Circle2D(), P, cov2)),
              ("ellipse", Ellipse2D(), fit_ellipse(P, cov2))]
    known = compare_points([(n, r, point_normals(m, r, 2)) for n, m, r in refits], cov2, 2,
                           parameter_range=5.0)
    for e, k in zip(est.scores, known.scores, strict=True):
        assert e.variance_factor == pytest.approx(s2)
        for c in ("aic", "geometric_aic", "geometric_mdl", "description_length"):
            assert e.criteria[c] == pytest.approx(k.criteria[c], rel=1e-6)


def test_only_identical_observations_are_comparable():
    t = np.linspace(0, 1, 8)
    a = adjust_linear(poly(t, 1), np.sin(t))
    b = adjust_linear(poly(t, 1), np.cos(t))
    with pytest.raises(InvalidInput) as e:
        compare_explicit([("a", a), ("b", b)], None)
    assert e.value.path == ("candidates", 1)
    with pytest.raises(InvalidInput):
        compare_explicit([("a", a), ("a", a)], None)


# -- Monte Carlo: selection rates with exact values ----------------------------------------------
def test_polynomial_degree_selection_rates():
    """Data from a line, candidates degree 1 and 2, N = 20. σ known: Ω1 − Ω2 ~ χ²₁, so AIC
    prefers degree 2 with P(χ²₁ > 2) = 0.1573, BIC with P(χ²₁ > ln N), AICc with
    P(χ²₁ > 2 + 24/(N−4) − 12/(N−3)), the description length (one parameter more costs
    lb(R/σ_p) bits, σ_p = σ/√N) with P(χ²₁ > 2 ln(R √N / σ)). σ estimated: AIC prefers
    degree 2 iff Ω1/Ω2 > e^{2/N}, i.e. F = (Ω1 − Ω2)/(Ω2/(N−3)) > (e^{2/N} − 1)(N − 3),
    F ~ F(1, N − 3)."""
    rng = np.random.default_rng(2024)
    n, K, R, sigma = 20, 800, 1.0, 0.5
    t = np.linspace(-1, 1, n)
    A1, A2 = poly(t, 1), poly(t, 2)
    cov = build_covariance(n, Groups(n), sigma=sigma)
    picks = {c: np.zeros(K, bool) for c in ("aic", "aicc", "bic", "description_length",
                                           "aic_estimated")}
    for i in range(K):
        y = 1 + 2 * t + rng.normal(0, sigma, n)
        cands = [("d1", adjust_linear(A1, y, covariance=cov)),
                 ("d2", adjust_linear(A2, y, covariance=cov))]
        comp = compare_explicit(cands, cov, parameter_range=R)
        for c in ("aic", "aicc", "bic", "description_length"):
            picks[c][i] = comp.rankings[c].preferred == "d2"
        est = compare_explicit(cands, cov, variance="estimated")
        picks["aic_estimated"][i] = est.rankings["aic"].preferred == "d2"
    chi1 = stats.chi2(1)
    expected = {
        "aic": chi1.sf(2.0),
        "aicc": chi1.sf(2 + 2 * 3 * 4 / (n - 4) - 2 * 2 * 3 / (n - 3)),
        "bic": chi1.sf(np.log(n)),
        "description_length": chi1.sf(2 * np.log(R * np.sqrt(n) / sigma)),
        "aic_estimated": stats.f(1, n - 3).sf((np.exp(2 / n) - 1) * (n - 3)),
    }
    assert expected["aic"] == pytest.approx(0.1573, abs=1e-4)
    for c, p in expected.items():
        check = binomial_test(f"{c} prefers degree 2", picks[c], p)
        assert check.accepted, str(check)


def _omega_pick(P, cov, fits, criterion="geometric_aic"):
    """The preferred candidate of ``fits`` (name → (model, fitter)); a candidate that cannot be
    fitted is left out (as the endpoint does)."""
    cands = []
    for name, (model, fit) in fits.items():
        try:
            r = fit(P, cov)
        except EngineError:          # a failing candidate is not compared
            continue
        cands.append((name, r, point_normals(model, r, 2)))
    return compare_points(cands, cov, 2).rankings[criterion].preferred


def test_line_or_circle_selection_rates():
    """G-AIC with σ known: on points from a line, the circle (one parameter more; the line is
    its limit of curvature 0) is preferred iff Ω_line − Ω_circle > 2, asymptotically (small
    noise) χ²₁: P = 0.1573; a circle fit that does not converge (curvature ≈ 0) counts as the
    line. On points from a half circle the line is never preferred, and the ellipse (two
    parameters more) is preferred with P(χ²₂ > 4) = e⁻² = 0.1353."""
    rng = np.random.default_rng(77)
    K, sigma = 90, 0.05
    x = np.linspace(0, 10, 12)
    cov12 = build_covariance(24, Groups.uniform(12, 2), sigma=sigma)
    line_or_circle = {"line": (Line2D(), fit_line2d),
                      "circle": (Circle2D(), lambda P, c: fit_point_model(Circle2D(), P, c))}
    picks = [_omega_pick(np.c_[x, 0.3 * x + 1] + rng.normal(0, sigma, (12, 2)), cov12,
                         line_or_circle) == "circle" for _ in range(K)]
    check = binomial_test("circle preferred on a line", np.array(picks), stats.chi2(1).sf(2))
    assert check.accepted, str(check)

    a = np.linspace(0, np.pi, 15)
    cov15 = build_covariance(30, Groups.uniform(15, 2), sigma=sigma)
    three = {**line_or_circle, "ellipse": (Ellipse2D(), fit_ellipse)}
    picks = [_omega_pick(np.c_[3 * np.cos(a), 3 * np.sin(a)] + rng.normal(0, sigma, (15, 2)),
                         cov15, three) for _ in range(K)]
    assert "line" not in picks
    check = binomial_test("ellipse preferred on a circle", np.array(picks) == "ellipse",
                          np.exp(-2.0))
    assert check.accepted, str(check)


# -- the endpoints ---------------------------------------------------------------------------------
def test_expression_endpoint_matches_statsmodels():
    rng = np.random.default_rng(4)
    n = 14
    t = np.linspace(0, 5, n)
    s = rng.uniform(0.05, 0.2, n)
    y = 0.5 + 0.3 * t + rng.normal(0, s)
    cands = []
    for d in (1, 2):
        model, start = formula(d)
        cands.append({"name": f"degree {d}", "model": model, "parameters": start})
    body = {"variables": {"t": t.tolist()}, "observations": y.tolist(),
            "covariance": {"sigmas": s.tolist()}, "candidates": cands,
            "variance": "estimated", "include_estimation": True}
    r = client.post("/v1/compare/expression", json=body)
    assert r.status_code == 200, r.text
    doc = CompareResponse.model_validate(r.json())
    for d, c in zip((1, 2), doc.candidates, strict=True):
        ref = sm.WLS(y, poly(t, d), weights=1 / s ** 2).fit()
        assert c.status == "ok" and c.k == d + 2
        assert c.log_likelihood == pytest.approx(ref.llf, rel=1e-8)
        assert c.criteria["aic"] == pytest.approx(ref.aic + 2, rel=1e-8)
        assert c.criteria["bic"] == pytest.approx(ref.bic + np.log(n), rel=1e-8)
        assert c.parameters.values == pytest.approx(ref.params, rel=1e-6, abs=1e-9)
        assert c.estimation is not None and c.estimation.diagnostics   # a typed document
    assert set(doc.preferred) == {"aic", "aicc", "bic", "description_length"}
    best = min(doc.candidates, key=lambda c: c.criteria["bic"]).name
    assert doc.preferred["bic"] == best


def test_points_endpoint_prefers_the_circle_and_reports_a_failing_candidate():
    a = np.linspace(0, 1.5 * np.pi, 10)
    rng = np.random.default_rng(9)
    P = np.c_[2 + 3 * np.cos(a), 1 + 3 * np.sin(a)] + rng.normal(0, 0.01, (10, 2))
    body = {"points": P.tolist(), "covariance": {"sigma": 0.01},
            "candidates": [{"model": "line2d"}, {"model": "circle2d"},
                           {"model": "circle2d", "name": "circle (bad start)",
                            "start": {"cx": 0.0}}]}
    r = client.post("/v1/compare/points", json=body)
    assert r.status_code == 200, r.text
    doc = CompareResponse.model_validate(r.json())
    failed = doc.candidates[2]
    assert failed.status == "failed" and failed.criteria is None
    assert failed.error.code == "invalid_input" and failed.error.path == "candidates[2].start"
    assert doc.candidates[1].status == "ok"
    assert set(doc.preferred.values()) == {"circle2d"}
    circle = doc.candidates[1]
    assert circle.n_latent == 10 and circle.n_parameters == 3 and circle.k == 13
    assert circle.criteria["geometric_aic"] == pytest.approx(circle.omega + 26)
    assert doc.candidates[0].k == 12
    # every candidate failing: the first one's error, all listed
    doc = _problem(client.post("/v1/compare/points", json={**body, "max_iterations": 1}))
    assert doc["code"] == "not_converged" and len(doc["candidates"]) == 3


def _problem(r, status=422):
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    return r.json()


@pytest.mark.parametrize("body, code, path", [
    ({"points": [[0, 0], [1, 1], [2, 2.1]], "candidates": [{"model": "plane3d"}]},
     "invalid_input", "candidates[0].model"),
    ({"points": [[0, 0], [1, 1], [2, 2.1]], "candidates": [{"model": "torus"}]},
     "validation_error", "candidates[0].model"),
    ({"points": [[0, 0], [1, 1], [2, 2.1]], "candidates": [{"model": "line2d"}],
      "parameter_range": -1}, "validation_error", "parameter_range"),
    ({"points": [[0, 0], [1, 1], [2, 2.1]], "candidates": [{"model": "line2d"},
                                                          {"model": "line2d"}]},
     "invalid_input", "candidates"),
    ({"points": [[0, 0], [1, 1], [2, 2.1]],
      "candidates": [{"model": "line2d", "start": {"phi": 0.1, "q": 1}}]},
     "invalid_input", "candidates[0].start.q"),
])
def test_points_bad_requests(body, code, path):
    doc = _problem(client.post("/v1/compare/points", json=body))
    assert doc["code"] == code
    assert path in [e["path"] for e in doc["errors"]]


def test_expression_all_failing_and_bad_requests():
    t = [0, 1, 2, 3, 4]
    y = [0.1, 1.1, 1.9, 3.2, 3.9]
    body = {"variables": {"t": t}, "observations": y,
            "candidates": [{"name": "bad", "model": "a + b*u", "parameters": {"a": 0, "b": 1}},
                           {"name": "too many", "model": "a+b*t+c*t**2+d*t**3+e*t**4+f*t**5",
                            "parameters": {k: 0 for k in "abcdef"}}]}
    doc = _problem(client.post("/v1/compare/expression", json=body))
    assert doc["code"] in ("invalid_expression", "not_enough_observations")
    assert len(doc["candidates"]) == 2
    assert all(c["code"] for c in doc["candidates"])
    # one good candidate: the failing ones are listed, the good one compared
    body["candidates"].append({"name": "line", "model": "a + b*t",
                               "parameters": {"a": 0, "b": 1}})
    r = client.post("/v1/compare/expression", json=body)
    assert r.status_code == 200, r.text
    out = r.json()
    assert [c["status"] for c in out["candidates"]] == ["failed", "failed", "ok"]
    assert out["preferred"]["aic"] == "line"
    assert out["candidates"][0]["error"]["path"].startswith("candidates[0]")
    # shared inputs are the request's own 422
    bad_cov = {**body, "covariance": {"sigmas": [1, 1]}}
    doc = _problem(client.post("/v1/compare/expression", json=bad_cov))
    assert "covariance.sigmas" in [e["path"] for e in doc["errors"]]
    doc = _problem(client.post("/v1/compare/expression", json={**body, "variance": "free"}))
    assert doc["code"] == "validation_error" and doc["errors"][0]["path"] == "variance"
    doc = _problem(client.post("/v1/compare/expression", json={**body, "candidates": []}))
    assert doc["errors"][0]["path"] == "candidates"

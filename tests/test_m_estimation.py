"""Robust M-estimation (issue 4, item 2): ``engine.m_estimation`` and ``options.robust`` of
/v1/adjust/linear, /v1/fit/expression (explicit and implicit) and the point-model catalog.

Oracles: statsmodels RLM (HuberT, TukeyBiweight, TrimmedMean) with a fixed scale on the
whitened model for the ``whitened`` argument; an independent dense numpy IRLS (explicit
leave-one-group-out refits) for the ``normalised`` argument;
dense least squares of the inliers for the final estimate; seed ch. 1.7 (Table 1.1 models)
for the description-length cut-off; a Monte Carlo rate with an exact binomial test."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
import statsmodels.api as sm
from fastapi.testclient import TestClient
from scipy import stats
from statsmodels.robust import norms as sm_norms

from app.main import create_app
from app.settings import Settings
from engine.covariance import build_covariance
from engine.errors import InvalidInput, NotConverged, RankDeficient
from engine.groups import Groups
from engine.m_estimation import DEFAULT_TUNING, Norm, _Arguments, m_estimate, mdl_cutoff
from engine.models.base import fit_point_model
from engine.models.circle2d import Circle2D
from engine.problem import LinearProblem, PointProblem
from engine.result import TestOptions
from tests.api import ok
from tests.montecarlo import binomial_test

SM_FIT = {"update_scale": False, "start_scale": 1.0, "conv": "coefs", "tol": 1e-14,
          "maxiter": 2000}


def regression(n: int = 30, seed: int = 3, sigma=0.1, blunders=((4, 1.0), (17, -0.6))):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 10.0, n)
    A = np.c_[np.ones(n), t, (t - 5.0) ** 2 / 10.0]
    s = np.broadcast_to(np.asarray(sigma, float), (n,)).copy()
    lv = A @ [1.0, 0.5, -0.2] + rng.normal(0.0, 1.0, n) * s
    for i, b in blunders:
        lv[i] += b
    return t, A, lv, s


def dense_ls(A, lv, Sigma):
    """Textbook least squares with everything dense: x̂, Σ_x̂x̂, v, R, σ̂0², Σ_vv."""
    W = np.linalg.inv(Sigma)
    Ninv = np.linalg.inv(A.T @ W @ A)
    x = Ninv @ A.T @ W @ lv
    v = A @ x - lv
    R = np.eye(len(lv)) - A @ Ninv @ A.T @ W
    red = len(lv) - A.shape[1]
    return x, Ninv, v, R, float(v @ W @ v) / red, Sigma - A @ Ninv @ A.T


# -- the norms --------------------------------------------------------------------------------
@pytest.mark.parametrize(("name", "ref"), [("huber", sm_norms.HuberT(1.345)),
                                           ("biweight", sm_norms.TukeyBiweight(4.685)),
                                           ("truncated", sm_norms.TrimmedMean(2.5))])
def test_norm_functions_match_statsmodels_and_psi_is_rho_prime(name, ref) -> None:
    c = {"huber": 1.345, "biweight": 4.685, "truncated": 2.5}[name]
    norm = Norm(name, c)
    u = np.r_[np.linspace(-8.0, 8.0, 321), 0.0, c, -c]
    assert np.allclose(norm.rho(u), ref.rho(u), rtol=1e-13, atol=1e-15)
    assert np.allclose(norm.psi(u), ref.psi(u), rtol=1e-13, atol=1e-15)
    assert np.allclose(norm.weight(u), np.asarray(ref.weights(u), float), rtol=1e-13)
    h = 1e-6
    away = u[np.abs(np.abs(u) - c) > 1e-3]
    fd = (norm.rho(away + h) - norm.rho(away - h)) / (2 * h)
    assert np.allclose(fd, norm.psi(away), atol=1e-7)
    assert DEFAULT_TUNING == {"huber": 1.345, "biweight": 4.685}


# -- description length (seed ch. 1.7) --------------------------------------------------------
@pytest.mark.parametrize(("n_in", "n_out", "sigma", "k"), [(10, 8, 5.8, 2.487),
                                                           (6, 12, 1.6, 2.632),
                                                           (12, 6, 8.7, 2.512)])
def test_mdl_cutoff_reproduces_seed_models_and_equalises_code_lengths(n_in, n_out, sigma,
                                                                      k) -> None:
    """Seed (1.50): a point costs −lb(n_I/n) + (lb e/2)(v/σ)² + ½ lb 2π(σ/ε)² + lb(R/ε) bits as
    an inlier, −lb(n_O/n) + 2 lb(R/ε) as an outlier (R = 256, ε = 1/8). At the cut-off both
    cost the same; the cut-offs of models A, B, D are those of the seed notes."""
    n, R, eps = n_in + n_out, 256.0, 1.0 / 8.0
    got = mdl_cutoff(n_out / n, R / sigma)
    assert got == pytest.approx(k, abs=5e-4)
    lb = np.log2
    inlier = -lb(n_in / n) + lb(np.e) / 2 * got ** 2 + 0.5 * lb(2 * np.pi * (sigma / eps) ** 2) \
        + lb(R / eps)
    outlier = -lb(n_out / n) + 2 * lb(R / eps)
    assert inlier == pytest.approx(outlier, abs=1e-10)
    with pytest.raises(InvalidInput) as err:
        mdl_cutoff(0.9, 1.5)                  # every observation cheaper as an outlier
    assert err.value.path == ("options", "robust", "outlier_fraction")


# -- statsmodels RLM, whitened argument -------------------------------------------------------
@pytest.mark.parametrize("hetero", [False, True])
def test_whitened_argument_agrees_with_statsmodels_rlm(hetero: bool) -> None:
    """Fixed scale (σ known): RLM on the whitened model l/σ = (A/σ) x. Biweight and the
    truncated quadratic start from the Huber estimate in both."""
    sigma = np.linspace(0.05, 0.2, 30) if hetero else 0.1
    _t, A, lv, s = regression(sigma=sigma)
    cov = build_covariance(30, Groups(30), sigmas=s)
    huber = sm.RLM(lv / s, A / s[:, None], M=sm_norms.HuberT(1.345)).fit(**SM_FIT)
    refs = {"huber": huber}
    for name, M in (("biweight", sm_norms.TukeyBiweight(4.685)),
                    ("truncated", sm_norms.TrimmedMean(2.8))):
        refs[name] = sm.RLM(lv / s, A / s[:, None], M=M).fit(start_params=huber.params,
                                                              **SM_FIT)
    for name, ref in refs.items():
        r = m_estimate(LinearProblem(A, lv, covariance=cov), name, argument="whitened",
                       tuning=2.8 if name == "truncated" else None, tolerance=1e-12,
                       max_iterations=1000)
        assert np.allclose(r.robust_values, ref.params, rtol=0, atol=1e-8), name
        assert np.allclose(r.weights, np.asarray(ref.weights, float), rtol=0, atol=1e-8), name
        u_ref = (lv - A @ ref.params) / s           # statsmodels' resid / scale = −v/σ
        assert np.allclose(r.arguments, u_ref, atol=1e-7), name
    assert r.start.startswith("huber")
    w = m_estimate(LinearProblem(A, lv, covariance=cov), "biweight", argument="whitened").weights
    assert w[4] == 0.0 and (hetero or w[17] == 0.0)     # 17 is a 6σ blunder only at σ = 0.1


# -- dense oracle, normalised argument --------------------------------------------------------
def leave_out(A, lv, Sigma, members, w):
    """Each group's test against a dense least-squares fit of the others with weights w
    (Σ_jj / w_j, weight-0 groups left out): z = ∇/σ_∇ for scalars, sqrt(X/d) for groups."""
    u = np.zeros(len(members))
    for g, m in enumerate(members):
        others = [h for h in range(len(members)) if h != g and w[h] > 0]
        rows = [j for h in others for j in members[h]]
        f = np.concatenate([[1.0 / np.sqrt(w[h])] * len(members[h]) for h in others])
        x, Ninv = dense_ls(A[rows], lv[rows], Sigma[np.ix_(rows, rows)] * np.outer(f, f))[:2]
        nab = lv[m] - A[m] @ x
        D = Sigma[np.ix_(m, m)] + A[m] @ Ninv @ A[m].T
        u[g] = nab[0] / np.sqrt(D[0, 0]) if len(m) == 1 else \
            np.sqrt(nab @ np.linalg.solve(D, nab) / len(m))
    return u


def dense_irls(A, lv, Sigma, members, weight, start=None, iters=3000):
    """IRLS w ← weight(u(w)) with the leave-out argument."""
    w = np.ones(len(members)) if start is None else start.copy()
    for _ in range(iters):
        new = weight(leave_out(A, lv, Sigma, members, w))
        if np.max(np.abs(new - w)) < 1e-13:
            break
        w = new
    keep = [j for g in np.flatnonzero(new > 0) for j in members[g]]
    f = np.concatenate([[1.0 / np.sqrt(new[g])] * len(members[g])
                        for g in np.flatnonzero(new > 0)])
    x = dense_ls(A[keep], lv[keep], Sigma[np.ix_(keep, keep)] * np.outer(f, f))[0]
    return x, new


def huber_w(u, c=1.345):
    return np.minimum(1.0, c / np.maximum(np.abs(u), 1e-300))


def biweight_w(u, c=4.685):
    return np.where(np.abs(u) < c, (1 - (u / c) ** 2) ** 2, 0.0)


def test_normalised_argument_matches_dense_leave_out_irls() -> None:
    """Scalar groups: the argument is exactly the leave-one-out test (others at their weights,
    own σ), Baarda's z at least squares; Huber, and biweight from the Huber start."""
    _t, A, lv, s = regression(n=24, blunders=((4, 0.6), (17, -0.5), (20, 0.35)))
    Sigma = np.diag(s ** 2)
    cov = build_covariance(24, Groups(24), sigma=0.1)
    members = [[i] for i in range(24)]
    prob = LinearProblem(A, lv, covariance=cov)
    ls = prob.estimate()
    _x0, _N, v0, _R, _s2, Svv = dense_ls(A, lv, Sigma)
    assert np.allclose(_Arguments(prob, ls, "normalised").values(ls, np.arange(24), np.ones(24)),
                       -v0 / np.sqrt(np.diag(Svv)), rtol=1e-10)
    r = m_estimate(prob, "huber", tolerance=1e-12, max_iterations=1000)
    x, w = dense_irls(A, lv, Sigma, members, huber_w)
    assert np.allclose(r.robust_values, x, atol=1e-9) and np.allclose(r.weights, w, atol=1e-9)
    assert np.allclose(r.arguments, leave_out(A, lv, Sigma, members, r.weights), atol=1e-9)
    rb = m_estimate(prob, "biweight", tolerance=1e-12, max_iterations=1000)
    xb, wb = dense_irls(A, lv, Sigma, members, biweight_w, start=w)
    assert np.allclose(rb.robust_values, xb, atol=1e-9)
    assert np.allclose(rb.weights, wb, atol=1e-9)
    assert rb.weights[4] == 0.0 and rb.arguments[4] > 4.685
    assert {h.norm for h in rb.history} == {"huber", "biweight"}


def test_normalised_argument_for_groups_with_full_blocks() -> None:
    """2-D groups with correlated 2×2 blocks: at least squares u = sqrt(X/2) exactly; at the
    robust fit the exact leave-out test for every weight (``reweighted_chi2`` for 0 < w < 1,
    ``predict`` for weight-0 groups; the mean-redundancy approximation it replaces was off by
    2.7 % Huber, 1.3 % biweight), so the IRLS is the dense leave-out IRLS."""
    rng = np.random.default_rng(8)
    n = 24
    t = np.linspace(0.0, 5.0, n)
    A = np.c_[np.ones(n), t, np.sin(t)]
    members = [[2 * k, 2 * k + 1] for k in range(n // 2)]
    blocks = []
    Sigma = np.zeros((n, n))
    for m in members:
        M = rng.normal(size=(2, 2))
        B = 0.01 * (M @ M.T + 0.5 * np.eye(2))
        blocks.append(B)
        Sigma[np.ix_(m, m)] = B
    lv = A @ [1.0, 0.3, 2.0] + np.linalg.cholesky(Sigma) @ rng.normal(size=n)
    lv[[6, 7]] += [1.0, -0.8]
    lv[14] += 0.35
    groups = Groups(n, members)
    cov = build_covariance(n, groups, blocks=blocks)
    prob = LinearProblem(A, lv, covariance=cov, groups=groups)
    ls = prob.estimate()
    u0 = _Arguments(prob, ls, "normalised").values(ls, np.arange(12), np.ones(12))
    assert np.allclose(u0, leave_out(A, lv, Sigma, members, np.ones(12)), rtol=1e-9)
    start = None
    for name in ("huber", "biweight"):
        r = m_estimate(prob, name, tolerance=1e-12, max_iterations=1000)
        exact = leave_out(A, lv, Sigma, members, r.weights)
        assert np.allclose(r.arguments, exact, rtol=1e-9), name
        x, w = dense_irls(A, lv, Sigma, members, huber_w if name == "huber" else biweight_w,
                          start=start)
        assert np.allclose(r.robust_values, x, atol=1e-9), name
        assert np.allclose(r.weights, w, atol=1e-9), name
        start = w                       # the biweight starts from the Huber weights
    assert [e.group for e in r.excluded] == [3] and r.weights[3] == 0.0


# -- the final estimate -----------------------------------------------------------------------
@pytest.mark.parametrize("name", ["huber", "biweight", "truncated"])
def test_final_estimate_is_least_squares_of_the_inliers(name: str) -> None:
    _t, A, lv, s = regression(n=20, seed=5, blunders=((6, 1.2),))
    cov = build_covariance(20, Groups(20), sigma=0.1)
    r = m_estimate(LinearProblem(A, lv, covariance=cov), name)
    assert [e.group for e in r.excluded] == [6]
    (ex,) = r.excluded
    if name == "huber":
        assert 0.0 < ex.weight < 0.2 and ex.reason.startswith("rejected")
    else:
        assert ex.weight == 0.0 and ex.reason.startswith("weight 0")
    keep = np.delete(np.arange(20), 6)
    assert r.inliers.tolist() == keep.tolist()
    x, Ninv, v, _R, s2, Svv = dense_ls(A[keep], lv[keep], np.diag(s[keep] ** 2))
    fin = r.result
    assert np.allclose(fin.values, x, rtol=1e-10)
    assert np.allclose(fin.covariance_theoretical, Ninv, rtol=1e-10)
    assert np.allclose(fin.covariance_empirical, s2 * Ninv, rtol=1e-10)
    assert fin.variance_factor.redundancy == 16
    assert np.allclose(fin.residuals, v, atol=1e-12)
    assert np.allclose(fin.diagnostics.test_statistic, -v / np.sqrt(np.diag(Svv)), rtol=1e-9)
    assert r.kept_observations.tolist() == keep.tolist()
    # the excluded group against the final estimate: w = a_6ᵀx̂ − l_6, D(w) = σ² + a Σ_x̂x̂ aᵀ
    w = A[6] @ x - lv[6]
    assert ex.final_test_statistic == pytest.approx(-w / np.sqrt(0.01 + A[6] @ Ninv @ A[6]),
                                                    rel=1e-9)
    assert ex.final_p_value == pytest.approx(stats.chi2.sf(ex.final_test_statistic ** 2, 1),
                                             rel=1e-6)
    assert fin.summary.messages[-1].startswith(f"robust {name} estimate: 1 group(s) excluded")


def test_truncated_default_cutoff_is_the_test_critical_value() -> None:
    _t, A, lv, _s = regression(n=20, seed=5, blunders=((6, 1.2),))
    cov = build_covariance(20, Groups(20), sigma=0.1)
    for alpha in (0.001, 0.01):
        r = m_estimate(LinearProblem(A, lv, covariance=cov, options=TestOptions(alpha=alpha)),
                       "truncated")
        assert r.tuning == pytest.approx(stats.norm.isf(alpha / 2), rel=1e-9)
        assert r.tuning_source == "test"
    r = m_estimate(LinearProblem(A, lv, covariance=cov), "truncated", outlier_fraction=0.1,
                   outlier_range=50.0)
    assert r.tuning_source == "mdl"
    assert r.tuning == pytest.approx(np.sqrt(2 * np.log(9) + 2 * np.log(50 / np.sqrt(
        2 * np.pi))), rel=1e-12)


def test_non_convergence_carries_the_history_and_bad_options_are_named() -> None:
    _t, A, lv, _s = regression()
    cov = build_covariance(30, Groups(30), sigma=0.1)
    prob = LinearProblem(A, lv, covariance=cov)
    with pytest.raises(NotConverged) as err:
        m_estimate(prob, "huber", max_iterations=2)
    assert len(err.value.extra["history"]) == 2
    assert err.value.path == ("options", "robust", "max_iterations")
    for kwargs, field in [({"norm": "cauchy"}, "norm"), ({"argument": "raw"}, "argument"),
                          ({"norm": "huber", "outlier_fraction": 0.1}, "outlier_fraction"),
                          ({"norm": "huber", "tuning": -1.0}, "tuning")]:
        with pytest.raises(InvalidInput) as err:
            m_estimate(prob, **kwargs)
        assert err.value.path == ("options", "robust", field)


def test_weight_zero_for_every_observation_of_a_parameter_is_named() -> None:
    """Parameter c is observed twice, 20 σ apart: each observation fails against the other,
    both get weight 0 and c is lost — a RankDeficient naming the groups and c."""
    n = 10
    t = np.linspace(0.0, 9.0, n)
    A = np.zeros((n + 2, 3))
    A[:n, 0], A[:n, 1], A[n:, 2] = 1.0, t, 1.0
    lv = np.r_[1 + 0.5 * t + np.random.default_rng(0).normal(0, 0.1, n), 5.0, 7.0]
    prob = LinearProblem(A, lv, covariance=build_covariance(12, Groups(12), sigma=0.1),
                         parameter_names=["a", "b", "c"])
    with pytest.raises(RankDeficient) as err:
        m_estimate(prob, "biweight")
    assert err.value.detail.startswith("the biweight norm gives weight 0 to groups [10, 11]: "
                                       "estimating without them leaves the problem "
                                       "undetermined")
    assert "combination: c" in err.value.detail and err.value.path == ("options", "robust")


# -- Monte Carlo ------------------------------------------------------------------------------
def test_monte_carlo_good_groups_excluded_at_about_alpha() -> None:
    """Good data only: the outlier test against the robust (Huber) fit excludes good groups
    at about the test's α = 0.05 (measured: 0.044 per observation, K = 150, N = 20; the
    least-squares test: 0.049) — the robust fit does not make good data look bad."""
    n = 20
    t = np.linspace(-1.0, 1.0, n)
    A = np.c_[np.ones(n), t, t ** 2]
    cov = build_covariance(n, Groups(n), sigma=1.0)
    opts = TestOptions(alpha=0.05)
    rng = np.random.default_rng(21)
    out = np.zeros((150, n), dtype=bool)
    for k in range(150):
        r = m_estimate(LinearProblem(A, rng.normal(size=n), covariance=cov, options=opts),
                       "huber")
        out[k, [e.group for e in r.excluded]] = True
    check = binomial_test("good groups excluded", out, 0.05)
    assert check.accepted, str(check)


# -- HTTP -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings()))


def test_api_linear_robust_maps_back_and_matches_engine(client: TestClient) -> None:
    _t, A, lv, s = regression(n=20, seed=5, blunders=((6, 1.2),))
    body = {"design_matrix": A.tolist(), "observations": lv.tolist(),
            "covariance": {"sigma": 0.1}, "options": {"robust": {"norm": "biweight"}}}
    doc = ok(client.post("/v1/adjust/linear", json=body))
    rob = doc["robust"]
    assert rob["method"] == "m_estimation" and rob["norm"] == "biweight"
    assert rob["tuning"] == 4.685 and rob["argument"] == "normalised"
    assert rob["tuning_source"] == "default" and rob["start"].startswith("huber")
    keep = [k for k in range(20) if k != 6]
    assert rob["inliers"] == keep and rob["kept_indices"] == keep
    assert [e["group"] for e in rob["excluded"]] == [6] and rob["excluded"][0]["indices"] == [6]
    assert rob["weights"][6] == 0.0 and len(rob["weights"]) == 20
    assert [d["group"] for d in doc["diagnostics"]] == keep
    x, Ninv, v, _R, s2, _ = dense_ls(A[keep], lv[keep], np.diag(s[keep] ** 2))
    assert np.allclose(doc["parameters"]["values"], x)
    assert np.allclose(doc["covariance"]["theoretical"], Ninv)
    assert np.allclose(doc["covariance"]["empirical"], s2 * Ninv)
    assert np.allclose(doc["residuals"], v)
    members = [[i] for i in range(20)]
    xb, wb = dense_irls(A, lv, np.diag(s ** 2), members, biweight_w,
                        start=dense_irls(A, lv, np.diag(s ** 2), members, huber_w)[1])
    assert np.allclose(rob["parameters"]["values"], xb, atol=1e-6)
    assert np.allclose(rob["weights"], wb, atol=1e-6)
    assert len(rob["history"]) == rob["iterations"]
    assert {h["norm"] for h in rob["history"]} == {"huber", "biweight"}


def test_api_expression_explicit_and_implicit(client: TestClient) -> None:
    t, A, lv, s = regression(n=20, seed=5, blunders=((6, 1.2),))
    body = {"model": "a + b*t + c*(t-5)**2/10", "variables": {"t": t.tolist()},
            "observations": lv.tolist(), "parameters": {"a": 0, "b": 0, "c": 0},
            "covariance": {"sigma": 0.1}, "options": {"robust": {"norm": "truncated"}}}
    doc = ok(client.post("/v1/fit/expression", json=body))
    keep = [k for k in range(20) if k != 6]
    assert [e["group"] for e in doc["robust"]["excluded"]] == [6]
    assert np.allclose(doc["parameters"]["values"],
                       dense_ls(A[keep], lv[keep], np.diag(s[keep] ** 2))[0], atol=1e-8)
    # implicit: a circle as a constraint; point 5 is off by 0.3 (30 σ)
    rng = np.random.default_rng(1)
    phi = np.linspace(0.0, 5.0, 20)
    x = 1 + 3 * np.cos(phi) + rng.normal(0, 0.01, 20)
    y = -2 + 3 * np.sin(phi) + rng.normal(0, 0.01, 20)
    x[5] += 0.3
    body = {"constraint": "(x-a)**2 + (y-b)**2 - r**2",
            "observed": {"x": x.tolist(), "y": y.tolist()},
            "parameters": {"a": 0, "b": 0, "r": 2}, "covariance": {"sigma": 0.01},
            "options": {"robust": {"norm": "biweight"}}}
    doc = ok(client.post("/v1/fit/expression", json=body))
    rob = doc["robust"]
    assert [e["group"] for e in rob["excluded"]] == [5] and rob["weights"][5] == 0.0
    keep = [k for k in range(20) if k != 5]
    assert [d["indices"] for d in doc["diagnostics"]] == [[k] for k in keep]
    assert rob["kept_indices"] == [c for k in keep for c in (2 * k, 2 * k + 1)]
    ref = ok(client.post("/v1/fit/expression", json={
        **body, "observed": {"x": x[keep].tolist(), "y": y[keep].tolist()}, "options": None}))
    assert np.allclose(doc["parameters"]["values"], ref["parameters"]["values"], atol=1e-9)
    assert np.allclose(doc["covariance"]["theoretical"], ref["covariance"]["theoretical"],
                       rtol=1e-6)


def test_api_catalog_circle_and_argument_equals_test_statistic(client: TestClient) -> None:
    """circle2d with correlated 2×2 blocks: at least squares u_i² = Ω_i/r_i equals the
    diagnostics' X_i (one constraint per point), so the Huber weights are min(1, c/|z_i|) of
    the robust fit's own diagnostics (checked at the engine level)."""
    rng = np.random.default_rng(2)
    phi = np.linspace(0.0, 5.0, 15)
    P = np.c_[2 + 3 * np.cos(phi), -1 + 3 * np.sin(phi)] + rng.normal(0, 0.01, (15, 2))
    P[4] += [0.3, 0.2]
    blocks = []
    for _ in range(15):
        M = rng.normal(size=(2, 2))
        blocks.append((1e-4 * (M @ M.T + np.eye(2))).tolist())
    body = {"points": P.tolist(), "covariance": {"blocks": blocks},
            "options": {"robust": {"norm": "huber"}}}
    doc = ok(client.post("/v1/fit/circle2d", json=body))
    rob = doc["robust"]
    assert [e["group"] for e in rob["excluded"]] == [4]
    assert rob["excluded"][0]["final_test_statistic"] is not None
    keep = [k for k in range(15) if k != 4]
    assert [d["group"] for d in doc["diagnostics"]] == keep and "geometry" in doc
    ref = ok(client.post("/v1/fit/circle2d", json={
        "points": P[keep].tolist(), "covariance": {"blocks": [blocks[k] for k in keep]}}))
    assert np.allclose(doc["parameters"]["values"], ref["parameters"]["values"], atol=1e-9)
    # engine: the normalised argument at least squares is the diagnostics' test statistic
    cov = build_covariance(30, Groups.uniform(15, 2), blocks=[np.array(b) for b in blocks])
    prob = PointProblem(partial(fit_point_model, Circle2D()), P, cov)
    ls = prob.estimate()
    args = _Arguments(prob, ls, "normalised")
    assert np.allclose(np.abs(args.values(ls, np.arange(15), np.ones(15))),
                       np.abs(ls.diagnostics.test_statistic), rtol=1e-8)


def test_api_undetermined_after_removal_and_bad_options(client: TestClient) -> None:
    P = [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0], [5, 0], [2.5, 0.05]]
    r = client.post("/v1/fit/circle2d", json={"points": P, "covariance": {"sigma": 0.01},
                                              "options": {"robust": {"norm": "huber"}}})
    assert r.status_code == 422
    err = r.json()
    assert err["code"] == "degenerate_configuration"
    assert err["detail"].startswith("removing the groups that the robust estimate rejects "
                                    "([6]) leaves the problem undetermined")
    r = client.post("/v1/fit/circle2d", json={"points": P, "covariance": {"sigma": 0.01},
                                              "options": {"robust": {"norm": "biweight"}}})
    assert r.status_code == 422 and r.json()["code"] == "degenerate_configuration"
    detail = r.json()["detail"]
    assert "[6]" in detail and "leaves the problem undetermined: the points are collinear" \
        in detail
    assert r.json()["errors"][0]["path"] == "options.robust"
    _t, A, lv, _s = regression(n=12, blunders=())
    base = {"design_matrix": A.tolist(), "observations": lv.tolist(),
            "covariance": {"sigma": 0.1}}
    for robust, where in [({"norm": "cauchy"}, "norm"), ({"norm": "huber", "tuning": 0},
                                                         "tuning"),
                          ({"norm": "huber", "max_iterations": 0}, "max_iterations"),
                          ({"norm": "huber", "argument": "raw"}, "argument"),
                          ({"norm": "huber", "outlier_fraction": 0.1}, None),
                          ({"norm": "truncated", "outlier_fraction": 0.1}, None),
                          ({"norm": "truncated", "tuning": 2.0, "outlier_fraction": 0.1,
                            "outlier_range": 10.0}, None),
                          ({"norm": "huber", "scale": 1.0}, "scale"), ({}, "norm")]:
        r = client.post("/v1/adjust/linear", json={**base, "options": {"robust": robust}})
        assert r.status_code == 422, robust
        paths = [e["path"] for e in r.json()["errors"]]
        want = "options.robust" + ("" if where is None else f".{where}")
        assert want in paths, (robust, paths)
    r = client.post("/v1/adjust/linear", json={**base, "options": {
        "robust": {"norm": "huber"}, "outliers": "snooping"}})
    assert r.status_code == 422 and "choose one of" in r.text
    r = client.post("/v1/adjust/linear", json={**base, "options": {"robust": {
        "norm": "truncated", "outlier_fraction": 0.9, "outlier_range": 1.5}}})
    assert r.status_code == 422 and r.json()["code"] == "invalid_input"
    assert r.json()["errors"][0]["path"] == "options.robust.outlier_fraction"

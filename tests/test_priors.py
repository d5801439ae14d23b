"""Prior information on parameters (issue 4, item 5): ``engine.priors`` and the request field
``priors`` of /v1/adjust/linear, /v1/fit/expression (explicit and implicit) and the point
catalog.

Oracles: the dense closed form of the MAP estimate (N + Σ_P⁻¹)⁻¹(AᵀWl + Σ_P⁻¹μ) (seed (5.39))
and the dense redundancy matrix of the stacked model (seed (5.33)); the ch. 9 test
d = x̂_data − μ, D(d) = Σ_x̂x̂,data + Σ_P from a separate dense data-only fit; non-linear
MAP estimates from scipy.optimize.least_squares on the stacked whitened residuals (for circles
the geometric distance is the exact ML criterion); Monte Carlo with fixed seeds and exact
binomial / χ² tests at a lenient level."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import optimize, stats

from app.main import create_app
from app.settings import Settings
from engine.covariance import build_covariance
from engine.errors import InvalidCovariance, InvalidInput, RankDeficient
from engine.gauss_markov import adjust_linear
from engine.groups import Groups
from engine.priors import ParameterPrior, compare_prior
from engine.problem import LinearProblem
from engine.result import TestOptions
from engine.robust import snoop
from schemas.catalog import CatalogResponse
from schemas.result import EstimationResponse

client = TestClient(create_app(Settings()))


# -- oracles -----------------------------------------------------------------------------------
def dense_map(A, l, Sigma, idx, mu, SP):
    """Seed (5.39) and the stacked model (5.33), dense: x̂, Σ_x̂x̂, and the redundancy
    matrix R = I − Ã M⁻¹ Ãᵀ W̃ of the stacked observations."""
    n, u = A.shape
    k = len(idx)
    E = np.zeros((k, u))
    E[np.arange(k), idx] = 1.0
    W, WP = np.linalg.inv(Sigma), np.linalg.inv(SP)
    M = A.T @ W @ A + E.T @ WP @ E
    x = np.linalg.solve(M, A.T @ W @ l + E.T @ WP @ mu)
    At = np.vstack([A, E])
    Wt = np.zeros((n + k, n + k))
    Wt[:n, :n], Wt[n:, n:] = W, WP
    R = np.eye(n + k) - At @ np.linalg.solve(M, At.T @ Wt)
    return x, np.linalg.inv(M), R


def ch9_test(A, l, Sigma, idx, mu, SP):
    """X = dᵀ(Σ_x̂x̂,data + Σ_P)⁻¹d with the data-only GLS estimate."""
    W = np.linalg.inv(Sigma)
    C = np.linalg.inv(A.T @ W @ A)
    xd = C @ A.T @ W @ l
    d = xd[idx] - mu
    return float(d @ np.linalg.solve(C[np.ix_(idx, idx)] + SP, d)), xd, C


def quadratic(n=12, seed=0, sigma=0.1):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 5.0, n)
    A = np.c_[np.ones(n), t, t ** 2]
    l = A @ [1.0, 2.0, 0.3] + rng.normal(0.0, sigma, n)
    return A, l


SP2 = np.array([[0.01, 0.002], [0.002, 0.004]])


def _covariances(n):
    """Σ as σ per observation, 2×2 blocks per pair, and a full matrix; with their groups."""
    rng = np.random.default_rng(5)
    sig = rng.uniform(0.05, 0.2, n)
    grp_pairs = Groups(n, [[2 * i, 2 * i + 1] for i in range(n // 2)])
    blocks = []
    for _ in range(n // 2):
        B = rng.normal(size=(2, 2)) * 0.05
        blocks.append(B @ B.T + 0.01 * np.eye(2))
    M = rng.normal(size=(n, n)) * 0.03
    D = M @ M.T + np.diag(sig ** 2)
    dense_blocks = np.zeros((n, n))
    for i, B in enumerate(blocks):
        dense_blocks[2 * i:2 * i + 2, 2 * i:2 * i + 2] = B
    return [("sigmas", Groups(n), build_covariance(n, Groups(n), sigmas=sig), np.diag(sig ** 2)),
            ("blocks", grp_pairs, build_covariance(n, grp_pairs, blocks=blocks), dense_blocks),
            ("matrix", Groups(n), build_covariance(n, Groups(n), matrix=D), D)]


# -- linear: MAP, the prior group, ch. 9 ---------------------------------------------------------
@pytest.mark.parametrize("kind", ["sigmas", "blocks", "matrix"])
@pytest.mark.parametrize("full_prior", [False, True])
def test_linear_map_equals_closed_form(kind, full_prior):
    A, l = quadratic()
    n = len(l)
    _, grp, cov, Sigma = next(c for c in _covariances(n) if c[0] == kind)
    SP = SP2 if full_prior else np.diag(np.diag(SP2))
    mu = np.array([2.05, 0.29])
    prior = ParameterPrior.build(["x2", "x3"], mu, matrix=SP)
    r = adjust_linear(A, l, covariance=cov, groups=grp, priors=prior)
    x, C, R = dense_map(A, l, Sigma, [1, 2], mu, SP)
    assert np.allclose(r.values, x, rtol=1e-10, atol=1e-12)
    assert np.allclose(r.covariance_theoretical, C, rtol=1e-9, atol=1e-14)
    # the prior is the last group, with its pseudo-observations after the observations
    d = r.diagnostics
    assert d.groups.n_groups == grp.n_groups + 1
    assert d.groups.members(grp.n_groups).tolist() == [n, n + 1]
    assert np.allclose(r.residuals[n:], x[1:] - mu)
    assert r.variance_factor.redundancy == n - 3 + 2
    assert d.redundancy[-1] == pytest.approx(np.trace(R[n:, n:]), abs=1e-10)
    assert d.redundancy.sum() == pytest.approx(n - 1, abs=1e-9)
    X, _, _ = ch9_test(A, l, Sigma, [1, 2], mu, SP)
    assert d.chi2[-1] == pytest.approx(X, rel=1e-8)        # group test = ch. 9 test (linear)
    assert d.p_value[-1] == pytest.approx(stats.chi2.sf(X, 2), rel=1e-7)


@pytest.mark.parametrize("kind", ["sigmas", "blocks", "matrix"])
def test_ch9_comparison_matches_independent_formula(kind):
    A, l = quadratic(seed=2)
    n = len(l)
    _, grp, cov, Sigma = next(c for c in _covariances(n) if c[0] == kind)
    mu = np.array([2.1, 0.28])
    problem = LinearProblem(A, l, covariance=cov, groups=grp,
                            priors=ParameterPrior.build(["x2", "x3"], mu, matrix=SP2))
    r = problem.estimate()
    c = compare_prior(problem, r)
    X, xd, Cd = ch9_test(A, l, Sigma, [1, 2], mu, SP2)
    assert c.chi2 == pytest.approx(X, rel=1e-8)
    assert c.p_value == pytest.approx(stats.chi2.sf(X, 2), rel=1e-7)
    assert c.test_statistic == pytest.approx(np.sqrt(X / 2), rel=1e-8)
    assert np.allclose(c.data_only.values, xd[1:], rtol=1e-10)
    assert np.allclose(c.data_only.covariance_theoretical, Cd[1:, 1:], rtol=1e-9)
    x, C, _ = dense_map(A, l, Sigma, [1, 2], mu, SP2)
    assert np.allclose(c.posterior.values, x[1:], rtol=1e-10)
    assert np.allclose(c.posterior.covariance_theoretical, C[1:, 1:], rtol=1e-9)
    # seed (9.3): D(x̂|B) ≤ D(x̂|A): the prior never loses precision (Loewner order)
    assert np.linalg.eigvalsh(Cd[1:, 1:] - C[1:, 1:]).min() > -1e-15
    assert c.group == problem.n_groups - 1 and c.in_estimate
    assert c.critical_value == pytest.approx(stats.chi2.isf(c.alpha, 2))
    # the removed-group prediction test is the same test
    z, p = problem.predict(problem.estimate(np.arange(problem.n_groups - 1)), c.group)
    assert z == pytest.approx(np.sqrt(X / 2), rel=1e-8) and p == pytest.approx(c.p_value)


def test_scalar_prior_sign_convention():
    """k = 1: the test statistic is −d/σ_d, the group convention z = −v/σ_v."""
    A, l = quadratic(seed=3)
    Sigma = 0.01 * np.eye(len(l))
    problem = LinearProblem(A, l, covariance=build_covariance(len(l), Groups(len(l)), sigma=0.1),
                            priors=ParameterPrior.build(["x1"], [1.2], sigmas=[0.05]))
    r = problem.estimate()
    c = compare_prior(problem, r)
    X, xd, Cd = ch9_test(A, l, Sigma, [0], np.array([1.2]), np.array([[0.0025]]))
    z = -(xd[0] - 1.2) / np.sqrt(Cd[0, 0] + 0.0025)
    assert c.test_statistic == pytest.approx(z, rel=1e-8)
    assert r.diagnostics.test_statistic[-1] == pytest.approx(z, rel=1e-8)
    assert c.chi2 == pytest.approx(X, rel=1e-8)


def test_contradicting_prior_is_flagged_and_snooped():
    A, l = quadratic(n=20, seed=4)
    n = len(l)
    Sigma = 0.01 * np.eye(n)
    cov = build_covariance(n, Groups(n), sigma=0.1)
    _, xd, Cd = ch9_test(A, l, Sigma, [1], np.array([0.0]), np.array([[1.0]]))
    sd = np.sqrt(Cd[1, 1] + 0.02 ** 2)
    mu = xd[1] + 8 * sd                                   # 8σ from the data-only estimate
    problem = LinearProblem(A, l, covariance=cov,
                            priors=ParameterPrior.build(["x2"], [mu], sigmas=[0.02]))
    r = problem.estimate()
    c = compare_prior(problem, r)
    X = ((xd[1] - mu) / sd) ** 2
    assert c.chi2 == pytest.approx(X, rel=1e-8)
    assert c.p_value == pytest.approx(stats.chi2.sf(X, 1), rel=1e-6)
    assert c.verdict == "contradicts" and c.accepted is False
    assert bool(r.diagnostics.outlier[-1]) and r.summary.verdict == "suspect"
    # data snooping removes the prior (the data alone determine everything)
    s = snoop(problem)
    assert [q.group for q in s.removed] == [n]
    assert s.removed[0].indices == [n]
    assert s.removed[0].final_test_statistic == pytest.approx(-(xd[1] - mu) / sd, rel=1e-8)
    assert s.kept_groups.tolist() == list(range(n))
    assert np.allclose(s.result.values, xd, rtol=1e-10)
    c2 = compare_prior(problem, s.result, s.kept_groups)
    assert not c2.in_estimate and c2.posterior is None
    assert c2.chi2 == pytest.approx(X, rel=1e-8) and c2.verdict == "contradicts"


def test_rank_deficient_data_made_determinable_by_prior():
    """Seed 5.5: x1 + x2 is observed, x1 − x2 is not; a prior on x1 determines both. The
    prior then has zero redundancy: it cannot be checked, and snooping keeps it."""
    rng = np.random.default_rng(7)
    n = 8
    t = np.linspace(0, 1, n)
    A = np.c_[np.ones(n), np.ones(n), t]
    l = A @ [1.0, 2.0, 0.5] + rng.normal(0, 0.1, n)
    cov = build_covariance(n, Groups(n), sigma=0.1)
    with pytest.raises(RankDeficient):
        adjust_linear(A, l, covariance=cov)
    prior = ParameterPrior.build(["x1"], [1.1], sigmas=[0.05])
    problem = LinearProblem(A, l, covariance=cov, priors=prior)
    r = problem.estimate()
    x, C, R = dense_map(A, l, 0.01 * np.eye(n), [0], np.array([1.1]), np.array([[0.0025]]))
    assert np.allclose(r.values, x, rtol=1e-9) and np.allclose(r.covariance_theoretical, C)
    assert r.std[0] == pytest.approx(0.05, rel=1e-9)       # x1 rests on the prior alone
    assert abs(R[n, n]) < 1e-10 and not r.diagnostics.available[-1]
    c = compare_prior(problem, r)
    assert c.verdict == "untestable" and c.data_only is None and c.chi2 is None
    assert "x1 - x2" in c.data_only_reason


def test_prior_group_rescaled_like_any_group():
    """variance_scale multiplies Σ_P too: scaling the prior group by s is the prior s·Σ_P."""
    A, l = quadratic(seed=8)
    n = len(l)
    cov = build_covariance(n, Groups(n), sigma=0.1)
    problem = LinearProblem(A, l, covariance=cov,
                            priors=ParameterPrior.build(["x2", "x3"], [2.0, 0.3], matrix=SP2))
    scale = np.ones(n + 1)
    scale[-1] = 4.0
    r = problem.estimate(variance_scale=scale)
    x, C, _ = dense_map(A, l, 0.01 * np.eye(n), [1, 2], np.array([2.0, 0.3]), 4 * SP2)
    assert np.allclose(r.values, x, rtol=1e-10) and np.allclose(r.covariance_theoretical, C)


@pytest.mark.parametrize("kind", ["sigmas", "blocks", "matrix"])
def test_subsets_keep_the_prior_group(kind):
    """estimate(keep) without data group 0 but with the prior is the MAP estimate of the
    other observations (the covariance split back into data and prior after the subset)."""
    A, l = quadratic(seed=9)
    n = len(l)
    _, grp, cov, Sigma = next(c for c in _covariances(n) if c[0] == kind)
    mu = np.array([2.0, 0.3])
    problem = LinearProblem(A, l, covariance=cov, groups=grp,
                            priors=ParameterPrior.build(["x2", "x3"], mu, matrix=SP2))
    keep = np.arange(1, problem.n_groups)
    r = problem.estimate(keep)
    rows = np.setdiff1d(np.arange(n), grp.members(0))
    x, C, _ = dense_map(A[rows], l[rows], Sigma[np.ix_(rows, rows)], [1, 2], mu, SP2)
    assert np.allclose(r.values, x, rtol=1e-10) and np.allclose(r.covariance_theoretical, C)
    assert problem.kept_observations(keep)[-2:].tolist() == [n, n + 1]
    assert r.fitted.size == rows.size + 2


def test_engine_errors_name_their_paths():
    with pytest.raises(InvalidInput) as e:
        ParameterPrior.build(["a", "a"], [1, 2], sigmas=[1, 1])
    assert e.value.path == ("priors", "parameters", 1)
    with pytest.raises(InvalidInput) as e:
        ParameterPrior.build(["a"], [1, 2], sigmas=[1])
    assert e.value.path == ("priors", "mean")
    with pytest.raises(InvalidCovariance) as e:
        ParameterPrior.build(["a", "b"], [1, 2], matrix=[[1, 2], [2, 1]])
    assert e.value.path == ("priors", "covariance", "matrix")
    with pytest.raises(InvalidCovariance) as e:
        ParameterPrior.build(["a", "b"], [1, 2], matrix=[[1, 0.5], [0.4, 1]])
    assert e.value.path[:3] == ("priors", "covariance", "matrix")
    with pytest.raises(InvalidInput) as e:
        adjust_linear(np.eye(3), [1, 2, 3], priors=ParameterPrior.build(["x9"], [0], sigmas=[1]))
    assert e.value.path == ("priors", "parameters", 0)


# -- Monte Carlo -----------------------------------------------------------------------------------
def test_monte_carlo_false_alarms_and_map_covariance():
    """A correct prior: truth x̃; per sample the data l = A x̃ + e and the pre-calibration
    μ = x̃_P + e_P, e_P ~ N(0, Σ_P). The ch. 9 test (α = 0.05) rejects at rate α, its X has
    mean k (Σ X ~ χ²_{Kk}), and the MAP errors scatter as the reported Σ_x̂x̂:
    Σ_k (x̂−x̃)ᵀΣ⁻¹(x̂−x̃) ~ χ²_{K·U}."""
    rng = np.random.default_rng(11)
    A, _ = quadratic(n=10)
    n, u = A.shape
    xt = np.array([1.0, 2.0, 0.3])
    cov = build_covariance(n, Groups(n), sigma=0.1)
    LP = np.linalg.cholesky(SP2)
    K = 200
    opts = TestOptions(alpha=0.05)
    rejected, chi2s, maha = 0, [], []
    for _ in range(K):
        l = A @ xt + rng.normal(0, 0.1, n)
        mu = xt[1:] + LP @ rng.normal(size=2)
        problem = LinearProblem(A, l, covariance=cov, options=opts,
                                priors=ParameterPrior.build(["x2", "x3"], mu, matrix=SP2))
        r = problem.estimate()
        c = compare_prior(problem, r)
        rejected += int(not c.accepted)
        chi2s.append(c.chi2)
        e = r.values - xt
        maha.append(float(e @ np.linalg.solve(r.covariance_theoretical, e)))
    alpha2 = c.alpha                      # B-method significance of the 2-dimensional test
    assert stats.binomtest(rejected, K, alpha2).pvalue > 0.001
    assert stats.chi2.sf(np.sum(chi2s), 2 * K) > 0.0005
    assert stats.chi2.cdf(np.sum(chi2s), 2 * K) > 0.0005
    total = np.sum(maha)
    assert 0.0005 < stats.chi2.cdf(total, u * K) < 0.9995


# -- through the API ---------------------------------------------------------------------------
LINEAR = {"design_matrix": [[1, -1], [1, 1], [1, 2], [1, 14]],
          "observations": [0.1271, 1.8932, 3.0604, 10.9139],
          "covariance": {"sigma": 0.5}, "parameter_names": ["intercept", "slope"]}


def test_linear_api_with_prior_and_snooping():
    body = {**LINEAR, "priors": {"parameters": ["slope"], "mean": [0.7],
                                 "covariance": {"sigmas": [0.01]}}}
    body["options"] = {"delta0": 4}
    r = client.post("/v1/adjust/linear", json=body)
    assert r.status_code == 200, r.text
    doc = r.json()
    A, l = np.array(LINEAR["design_matrix"], float), np.array(LINEAR["observations"])
    x, _, _ = dense_map(A, l, 0.25 * np.eye(4), [1], np.array([0.7]), np.array([[1e-4]]))
    assert np.allclose(doc["parameters"]["values"], x, rtol=1e-10)
    p = doc["priors"]
    X, xd, _ = ch9_test(A, l, 0.25 * np.eye(4), [1], np.array([0.7]), np.array([[1e-4]]))
    assert p["group"] == 4 and p["in_estimate"] and p["verdict"] == "consistent"
    assert p["test"]["chi2"] == pytest.approx(X, rel=1e-8)
    assert p["data_only"]["values"][0] == pytest.approx(xd[1], rel=1e-10)
    assert doc["diagnostics"][-1]["group"] == 4 and doc["diagnostics"][-1]["indices"] == [4]
    assert len(doc["fitted"]) == 5
    EstimationResponse.model_validate(doc)
    # a contradicting prior: flagged. (Snooping would remove observation 3 first, t = 14, the
    # leverage point whose test is nearly the same test as the prior's: with four points the
    # slope rests on it; the removal of a prior by snooping is tested below.)
    body["priors"]["mean"] = [0.9]
    doc = client.post("/v1/adjust/linear", json=body).json()
    X, _, _ = ch9_test(A, l, 0.25 * np.eye(4), [1], np.array([0.9]), np.array([[1e-4]]))
    assert doc["priors"]["verdict"] == "contradicts"
    assert doc["priors"]["test"]["chi2"] == pytest.approx(X, rel=1e-8)
    assert doc["priors"]["test"]["p_value"] == pytest.approx(stats.chi2.sf(X, 1), rel=1e-6)
    assert doc["diagnostics"][-1]["outlier"] is True
    # snooping removes a contradicting prior where the data determine the slope well
    A, l = quadratic(n=20, seed=4)
    body = {"design_matrix": A.tolist(), "observations": l.tolist(), "covariance": {"sigma": 0.1},
            "priors": {"parameters": ["x2"], "mean": [3.0], "covariance": {"sigmas": [0.02]}},
            "options": {"outliers": "snooping"}}
    doc = client.post("/v1/adjust/linear", json=body).json()
    _, xd, _ = ch9_test(A, l, 0.01 * np.eye(20), [1], np.array([3.0]), np.array([[4e-4]]))
    assert [q["group"] for q in doc["outliers"]["removed"]] == [20]
    assert doc["priors"]["in_estimate"] is False and doc["priors"]["posterior"] is None
    assert doc["priors"]["verdict"] == "contradicts"
    assert np.allclose(doc["parameters"]["values"], xd, rtol=1e-10)
    assert doc["outliers"]["kept_indices"] == list(range(20))


def _misra():
    x = np.array([77.6, 141.1, 239.9, 332.8, 434.8, 536.8, 689.1, 800.0])
    rng = np.random.default_rng(2)
    y = 240 * (1 - np.exp(-5.5e-4 * x)) + rng.normal(0, 0.1, x.size)
    return x, y


def test_explicit_formula_api_matches_scipy_map():
    x, y = _misra()
    mu, sp = 5.4e-4, 1e-5
    body = {"model": "b1*(1-exp(-b2*x))", "variables": {"x": x.tolist()},
            "observations": y.tolist(), "parameters": {"b1": 200, "b2": 5e-4},
            "covariance": {"sigma": 0.1},
            "priors": {"parameters": ["b2"], "mean": [mu], "covariance": {"sigmas": [sp]}}}
    r = client.post("/v1/fit/expression", json=body)
    assert r.status_code == 200, r.text
    doc = r.json()

    def f(b):
        return b[0] * (1 - np.exp(-b[1] * x))

    def jac(b):
        return np.c_[1 - np.exp(-b[1] * x), b[0] * x * np.exp(-b[1] * x)]

    fit = optimize.least_squares(lambda b: np.r_[(f(b) - y) / 0.1, (b[1] - mu) / sp],
                                 [200, 5e-4], xtol=1e-15, ftol=1e-15, gtol=1e-15,
                                 x_scale=[100, 1e-4])
    assert np.allclose(doc["parameters"]["values"], fit.x, rtol=1e-7)
    data = optimize.least_squares(lambda b: (f(b) - y) / 0.1, [200, 5e-4], xtol=1e-15,
                                  ftol=1e-15, gtol=1e-15, x_scale=[100, 1e-4])
    Jw = jac(data.x) / 0.1
    Cd = np.linalg.inv(Jw.T @ Jw)
    X = (data.x[1] - mu) ** 2 / (Cd[1, 1] + sp ** 2)
    p = doc["priors"]
    assert p["data_only"]["values"][0] == pytest.approx(data.x[1], rel=1e-7)
    assert p["test"]["chi2"] == pytest.approx(X, rel=1e-5)
    # the prior group's test in the joint fit agrees to first order
    assert doc["diagnostics"][-1]["test_statistic"] ** 2 == pytest.approx(X, rel=0.05)


def test_explicit_prior_determines_a_parameter_the_model_ignores():
    body = {"model": "a*x", "variables": {"x": [1, 2, 3, 4]}, "observations": [1.1, 1.9, 3.2, 3.9],
            "parameters": {"a": 1, "c": 0}, "covariance": {"sigma": 0.1},
            "priors": {"parameters": ["c"], "mean": [5.0], "covariance": {"sigmas": [0.3]}}}
    doc = client.post("/v1/fit/expression", json=body).json()
    assert doc["parameters"]["values"][1] == pytest.approx(5.0, abs=1e-9)
    assert doc["parameters"]["std"][1] == pytest.approx(0.3, rel=1e-9)
    assert doc["priors"]["verdict"] == "untestable"


def _arc(n=9, seed=3, sigma=0.01):
    rng = np.random.default_rng(seed)
    th = np.linspace(0.0, 1.5, n)
    return np.c_[2 + 3 * np.cos(th), 1 + 3 * np.sin(th)] + rng.normal(0, sigma, (n, 2))


def _circle_map(P, sigma, idx, mu, sp):
    """ML circle (geometric distance, exact for isotropic σ) plus the prior rows."""
    def res(q):
        rho = np.hypot(P[:, 0] - q[0], P[:, 1] - q[1])
        return np.r_[(rho - q[2]) / sigma, (q[idx] - mu) / sp]
    return optimize.least_squares(res, [2.2, 1.2, 2.8], xtol=1e-15, ftol=1e-15, gtol=1e-15).x


def test_implicit_formula_api_matches_geometric_map():
    P = _arc()
    body = {"constraint": "(x-xc)**2+(y-yc)**2-r**2",
            "observed": {"x": P[:, 0].tolist(), "y": P[:, 1].tolist()},
            "parameters": {"xc": 1.5, "yc": 0.5, "r": 2.5},
            "covariance": {"per_variable": {"x": {"sigma": 0.01}, "y": {"sigma": 0.01}}},
            "priors": {"parameters": ["r"], "mean": [3.01], "covariance": {"sigmas": [0.002]}}}
    r = client.post("/v1/fit/expression", json=body)
    assert r.status_code == 200, r.text
    doc = r.json()
    q = _circle_map(P, 0.01, [2], np.array([3.01]), np.array([0.002]))
    assert np.allclose(doc["parameters"]["values"], q, rtol=1e-7, atol=1e-9)
    assert doc["diagnostics"][-1]["group"] == len(P)
    assert doc["priors"]["test"]["dimension"] == 1
    # data-only radius from the geometric fit without prior
    q0 = optimize.least_squares(
        lambda s: (np.hypot(P[:, 0] - s[0], P[:, 1] - s[1]) - s[2]) / 0.01, [2.2, 1.2, 2.8],
        xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    assert doc["priors"]["data_only"]["values"][0] == pytest.approx(q0[2], rel=1e-8)
    # unit vectors cannot carry a prior
    body2 = {"constraint": "a*x+b*y-d", "observed": body["observed"],
             "parameters": {"a": 0.6, "b": 0.8, "d": 3}, "unit_vectors": [["a", "b"]],
             "priors": {"parameters": ["d", "a"], "mean": [3, 0.6],
                        "covariance": {"sigmas": [1, 1]}}}
    r = client.post("/v1/fit/expression", json=body2)
    assert r.status_code == 422 and r.json()["errors"][0]["path"] == "priors.parameters[1]"


def test_catalog_circle_with_full_prior_and_snooping():
    P = _arc(n=10, seed=5)
    mu = np.array([2.0, 1.0])
    SP = np.array([[1e-4, 3e-5], [3e-5, 2e-4]])
    body = {"points": P.tolist(), "covariance": {"sigma": 0.01},
            "priors": {"parameters": ["cx", "cy"], "mean": mu.tolist(),
                       "covariance": {"matrix": SP.tolist()}}}
    r = client.post("/v1/fit/circle2d", json=body)
    assert r.status_code == 200, r.text
    doc = r.json()
    L = np.linalg.cholesky(np.linalg.inv(SP))

    def res(q):
        rho = np.hypot(P[:, 0] - q[0], P[:, 1] - q[1])
        return np.r_[(rho - q[2]) / 0.01, L.T @ (q[:2] - mu)]
    q = optimize.least_squares(res, [2.2, 1.2, 2.8], xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    assert np.allclose(doc["parameters"]["values"], q, rtol=1e-7, atol=1e-9)
    assert doc["geometry"]["circle"]["radius"]["value"] == pytest.approx(q[2], rel=1e-7)
    last = doc["diagnostics"][-1]
    assert last["group"] == 10 and last["indices"] == [10, 11]
    assert doc["priors"]["verdict"] == "consistent"
    # a contradicting centre (100 σ) is removed by snooping; its constraints are named
    body["priors"]["mean"] = [2.5, 1.0]
    body["options"] = {"outliers": "snooping"}
    doc = client.post("/v1/fit/circle2d", json=body).json()
    removed = doc["outliers"]["removed"]
    assert [q["group"] for q in removed] == [10] and removed[0]["indices"] == [10, 11]
    assert doc["priors"]["in_estimate"] is False and doc["priors"]["verdict"] == "contradicts"
    assert removed[0]["final_p_value"] == pytest.approx(doc["priors"]["test"]["p_value"])
    CatalogResponse.model_validate(doc)


def test_catalog_snooping_keeps_a_consistent_prior():
    """A blunder among the points is removed; the prior stays the last group, numbered after
    all the original points (group 10, constraint 10, pseudo-observation 20)."""
    P = _arc(n=10, seed=5)
    P[3, 0] += 0.2
    body = {"points": P.tolist(), "covariance": {"sigma": 0.01},
            "options": {"outliers": "snooping"},
            "priors": {"parameters": ["r"], "mean": [3.0], "covariance": {"sigmas": [0.01]}}}
    doc = client.post("/v1/fit/circle2d", json=body).json()
    assert [q["group"] for q in doc["outliers"]["removed"]] == [3]
    last = doc["diagnostics"][-1]
    assert (last["group"], last["indices"]) == (10, [10]) and len(doc["diagnostics"]) == 10
    assert doc["outliers"]["kept_indices"][-1] == 20 and len(doc["fitted"]) == 19
    assert doc["priors"]["in_estimate"] and doc["priors"]["group"] == 10
    keep = np.delete(np.arange(10), 3)
    q = _circle_map(P[keep], 0.01, [2], np.array([3.0]), np.array([0.01]))
    assert np.allclose(doc["parameters"]["values"], q, rtol=1e-7, atol=1e-9)


def test_catalog_plane_prior_refused_and_unknown_name():
    rng = np.random.default_rng(1)
    pts = np.c_[rng.normal(size=(8, 2)), rng.normal(0, 0.01, 8)]
    body = {"points": pts.tolist(), "covariance": {"sigma": 0.01},
            "priors": {"parameters": ["d"], "mean": [0], "covariance": {"sigmas": [0.01]}}}
    r = client.post("/v1/fit/plane3d", json=body)
    assert r.status_code == 422 and r.json()["errors"][0]["path"] == "priors.parameters[0]"
    body = {"points": _arc().tolist(), "priors": {"parameters": ["radius"], "mean": [3],
                                                  "covariance": {"sigmas": [1]}}}
    r = client.post("/v1/fit/circle2d", json=body)
    assert r.status_code == 422 and r.json()["errors"][0]["path"] == "priors.parameters[0]"


@pytest.mark.parametrize("prior, path", [
    ({"parameters": ["slop"], "mean": [0.7], "covariance": {"sigmas": [0.01]}},
     "priors.parameters[0]"),
    ({"parameters": ["slope", "slope"], "mean": [0.7, 1], "covariance": {"sigmas": [1, 1]}},
     "priors.parameters[1]"),
    ({"parameters": ["slope"], "mean": [0.7, 1], "covariance": {"sigmas": [0.01]}},
     "priors.mean"),
    ({"parameters": ["slope"], "mean": [0.7], "covariance": {"sigmas": [0.01, 2]}},
     "priors.covariance.sigmas"),
    ({"parameters": ["slope"], "mean": [0.7], "covariance": {"sigmas": [0]}},
     "priors.covariance.sigmas[0]"),
    ({"parameters": ["slope", "intercept"], "mean": [0.7, 1],
      "covariance": {"matrix": [[1, 2], [2, 1]]}}, "priors.covariance.matrix"),
    ({"parameters": ["slope", "intercept"], "mean": [0.7, 1],
      "covariance": {"matrix": [[1, 0]]}}, "priors.covariance.matrix"),
    ({"parameters": ["slope"], "mean": [0.7], "covariance": {"sigmas": [1], "matrix": [[1]]}},
     "priors.covariance"),
    ({"parameters": [], "mean": [], "covariance": {"sigmas": []}}, "priors.parameters"),
    ({"parameters": ["slope"], "mean": [0.7]}, "priors.covariance"),
])
def test_bad_priors_are_422_with_paths(prior, path):
    r = client.post("/v1/adjust/linear", json={**LINEAR, "priors": prior})
    assert r.status_code == 422, r.text
    assert r.json()["errors"][0]["path"] == path


def test_priors_refuse_ransac_and_say_why():
    """RANSAC's minimal samples come from the data alone: priors are refused with it."""
    body = {"points": _arc(n=10, seed=5).tolist(), "covariance": {"sigma": 0.01},
            "priors": {"parameters": ["cx"], "mean": [2.0], "covariance": {"sigmas": [0.01]}},
            "options": {"ransac": {"seed": 1}}}
    r = client.post("/v1/fit/circle2d", json=body)
    assert r.status_code == 422 and r.json()["errors"][0]["path"] == "priors"
    assert "minimal samples" in r.json()["detail"]


def test_monte_carlo_self_check_resamples_the_prior():
    """/v1/check/monte-carlo with a prior: the prior's mean is one more observation (drawn
    with Σ_P); the reported theoretical covariance is the MAP one, (N + Σ_P⁻¹)⁻¹."""
    lin = {**LINEAR, "priors": {"parameters": ["slope"], "mean": [0.7],
                                "covariance": {"sigmas": [0.01]}}}
    r = client.post("/v1/check/monte-carlo", json={
        "linear": lin, "samples": 100, "seed": 3, "truth": {"intercept": 0.5, "slope": 0.7}})
    assert r.status_code == 200, r.text
    doc = r.json()
    A = np.array(LINEAR["design_matrix"], float)
    _, C, _ = dense_map(A, np.zeros(4), 0.25 * np.eye(4), [1], np.array([0.7]),
                        np.array([[1e-4]]))
    assert np.allclose(doc["covariance"]["theoretical"], C, rtol=1e-9)
    assert doc["samples"]["used"] == 100

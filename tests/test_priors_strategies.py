"""Priors with the other strategies (issue 4 follow-up): robust M-estimation (the prior is one
group, downweighted and excluded like a data group), variance components (the prior a fixed,
known component unless named), RANSAC refused; and ``ImplicitProblem.predict``, the test of a
point left out of an implicit-formula estimate.

Oracles: the dense MAP / GLS closed forms (seed (5.39)); a dense REML log-likelihood of the
stacked model maximised by scipy.optimize; first-order predictions of a left-out point with
A = ∂g/∂x and B = ∂g/∂p by central finite differences; circle fits by
scipy.optimize.least_squares on geometric distances."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import optimize, stats

from app.main import create_app
from app.settings import Settings
from engine.covariance import ObservationCovariance
from engine.problem import ImplicitProblem
from engine.robust import snoop
from schemas.result import EstimationResponse

client = TestClient(create_app(Settings()))
SIGMA = 0.1


def quadratic(n=20, seed=0, sigma=SIGMA):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 5.0, n)
    A = np.c_[np.ones(n), t, t ** 2]
    return A, A @ [1.0, 2.0, 0.3] + rng.normal(0.0, sigma, n)


def gls(A, l, Sigma):
    W = np.linalg.inv(Sigma)
    C = np.linalg.inv(A.T @ W @ A)
    return C @ A.T @ W @ l, C


def dense_map(A, l, Sigma, idx, mu, SP):
    """Seed (5.39): the data with the prior's rows E x = μ appended, dense GLS."""
    k, u = len(idx), A.shape[1]
    E = np.zeros((k, u))
    E[np.arange(k), idx] = 1.0
    n = len(l)
    St = np.zeros((n + k, n + k))
    St[:n, :n], St[n:, n:] = Sigma, SP
    return gls(np.vstack([A, E]), np.r_[l, mu], St)


def linear_body(A, l, prior, options):
    return {"design_matrix": A.tolist(), "observations": l.tolist(),
            "covariance": {"sigma": SIGMA}, "priors": prior, "options": options}


def post(path, body):
    r = client.post(path, json=body)
    assert r.status_code == 200, r.text
    return r.json()


# -- robust M-estimation with a prior -----------------------------------------------------------
@pytest.mark.parametrize("norm", ["huber", "biweight"])
def test_robust_consistent_prior_keeps_weight_one_and_gives_the_map(norm):
    A, l = quadratic()
    n = len(l)
    xd, Cd = gls(A, l, SIGMA ** 2 * np.eye(n))
    sp = 0.05
    mu = xd[1] + 0.3 * np.sqrt(Cd[1, 1] + sp ** 2)          # 0.3 σ_d off: consistent
    prior = {"parameters": ["x2"], "mean": [mu], "covariance": {"sigmas": [sp]}}
    doc = post("/v1/adjust/linear", linear_body(A, l, prior, {"robust": {"norm": norm}}))
    rob = doc["robust"]
    assert rob["excluded"] == [] and rob["inliers"] == list(range(n + 1))
    assert rob["weights"][n] > 0.99
    x, C = dense_map(A, l, SIGMA ** 2 * np.eye(n), [1], [mu], np.array([[sp ** 2]]))
    assert np.allclose(doc["parameters"]["values"], x, rtol=1e-10)
    assert np.allclose(doc["covariance"]["theoretical"], C, rtol=1e-9)
    p = doc["priors"]
    assert p["in_estimate"] and p["verdict"] == "consistent"
    assert p["test"]["chi2"] == pytest.approx(0.09, rel=1e-8)
    assert p["posterior"]["values"][0] == pytest.approx(x[1], rel=1e-10)
    EstimationResponse.model_validate(doc)


def test_robust_excludes_a_contradicting_prior_and_gives_the_data_only_estimate():
    A, l = quadratic()
    n = len(l)
    xd, Cd = gls(A, l, SIGMA ** 2 * np.eye(n))
    sp = 0.05
    sd = np.sqrt(Cd[1, 1] + sp ** 2)
    mu = xd[1] + 8.0 * sd                                     # 8 σ_d off
    prior = {"parameters": ["x2"], "mean": [mu], "covariance": {"sigmas": [sp]}}
    doc = post("/v1/adjust/linear", linear_body(A, l, prior, {"robust": {"norm": "biweight"}}))
    rob = doc["robust"]
    assert [e["group"] for e in rob["excluded"]] == [n]
    ex = rob["excluded"][0]
    assert ex["weight"] == 0.0 and ex["indices"] == [n]
    # the prior against the final (data-only) estimate: d = x̂_d − μ = −8 σ_d, z = −d/σ_d
    assert ex["final_test_statistic"] == pytest.approx(8.0, rel=1e-9)
    assert ex["final_p_value"] == pytest.approx(stats.chi2.sf(64.0, 1), rel=1e-6)
    assert rob["inliers"] == list(range(n))
    assert np.allclose(doc["parameters"]["values"], xd, rtol=1e-10)
    assert np.allclose(doc["covariance"]["theoretical"], Cd, rtol=1e-9)
    assert len(doc["diagnostics"]) == n
    p = doc["priors"]
    assert not p["in_estimate"] and p["posterior"] is None and p["verdict"] == "contradicts"
    assert p["test"]["chi2"] == pytest.approx(64.0, rel=1e-9)
    assert p["data_only"]["values"][0] == pytest.approx(xd[1], rel=1e-10)
    EstimationResponse.model_validate(doc)


def test_robust_excludes_a_data_blunder_and_keeps_a_good_prior():
    A, l = quadratic(seed=4)                 # without the blunder: max |z| = 2.4 (oracle)
    n = len(l)
    l[7] += 1.0                                               # 10 σ
    keep = [i for i in range(n) if i != 7]
    sp = 0.05
    mu = 2.0                                                  # the true slope
    prior = {"parameters": ["x2"], "mean": [mu], "covariance": {"sigmas": [sp]}}
    doc = post("/v1/adjust/linear", linear_body(A, l, prior, {"robust": {"norm": "biweight"}}))
    rob = doc["robust"]
    assert [e["group"] for e in rob["excluded"]] == [7]
    assert rob["inliers"] == [*keep, n] and rob["weights"][n] > 0.5
    S = SIGMA ** 2 * np.eye(n - 1)
    x, C = dense_map(A[keep], l[keep], S, [1], [mu], np.array([[sp ** 2]]))
    assert np.allclose(doc["parameters"]["values"], x, rtol=1e-10)
    assert np.allclose(doc["covariance"]["theoretical"], C, rtol=1e-9)
    assert doc["diagnostics"][-1]["group"] == n
    xd, Cd = gls(A[keep], l[keep], S)
    X = (xd[1] - mu) ** 2 / (Cd[1, 1] + sp ** 2)
    p = doc["priors"]
    assert p["in_estimate"] and p["verdict"] == "consistent"
    assert p["test"]["chi2"] == pytest.approx(X, rel=1e-8)
    assert p["data_only"]["values"] == pytest.approx(xd[1:2].tolist(), rel=1e-10)
    EstimationResponse.model_validate(doc)


def test_robust_prior_needed_to_determine_the_estimate():
    """Data that do not determine b: an untestable prior keeps weight 1 (the MAP); a prior
    and the only observation of b that contradict each other cannot both go: the clear 422."""
    A = np.array([[1.0, 0.0]] * 4 + [[0.0, 1.0]])
    l = np.array([1.02, 0.97, 1.01, 0.99, 2.0])
    prior = {"parameters": ["x2"], "mean": [0.0], "covariance": {"sigmas": [SIGMA]}}
    body = linear_body(A[:4], l[:4], prior, {"robust": {"norm": "biweight"}})
    doc = post("/v1/adjust/linear", body)
    assert doc["robust"]["excluded"] == [] and doc["robust"]["weights"][4] == 1.0
    assert doc["parameters"]["values"] == pytest.approx([np.mean(l[:4]), 0.0], abs=1e-12)
    assert doc["priors"]["verdict"] == "untestable"
    r = client.post("/v1/adjust/linear", json=linear_body(A, l, prior,
                                                           {"robust": {"norm": "biweight"}}))
    assert r.status_code == 422, r.text
    err = r.json()
    assert err["errors"][0]["path"] == "options.robust"
    assert "[4, 5]" in err["detail"] and "undetermined" in err["detail"]


def test_robust_catalog_circle_excludes_a_contradicting_centre_prior():
    rng = np.random.default_rng(5)
    th = np.linspace(0.0, 1.5, 10)
    P = np.c_[2 + 3 * np.cos(th), 1 + 3 * np.sin(th)] + rng.normal(0, 0.01, (10, 2))
    body = {"points": P.tolist(), "covariance": {"sigma": 0.01},
            "priors": {"parameters": ["cx", "cy"], "mean": [2.5, 1.0],
                       "covariance": {"sigmas": [0.01, 0.01]}},
            "options": {"robust": {"norm": "biweight"}}}
    doc = post("/v1/fit/circle2d", body)
    ex = doc["robust"]["excluded"]
    assert [e["group"] for e in ex] == [10] and ex[0]["indices"] == [10, 11]
    geo = optimize.least_squares(lambda q: np.hypot(P[:, 0] - q[0], P[:, 1] - q[1]) - q[2],
                                 [2.2, 1.2, 2.8], xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    assert np.allclose(doc["parameters"]["values"], geo, rtol=1e-7, atol=1e-9)
    assert [d["group"] for d in doc["diagnostics"]] == list(range(10))
    assert doc["priors"]["in_estimate"] is False and doc["priors"]["verdict"] == "contradicts"
    assert ex[0]["final_p_value"] == pytest.approx(doc["priors"]["test"]["p_value"])


# -- variance components with a prior ----------------------------------------------------------
def reml_oracle(A, l, blocks, fixed=None):
    """Dense REML: Σ(θ) = blockdiag(θ_j V_j …, fixed), maximise
    −½[log|Σ| + log|AᵀΣ⁻¹A| + lᵀ P l] over log θ (scipy.optimize)."""
    def sigma(theta):
        mats = [t * V for t, V in zip(theta, blocks, strict=True)]
        if fixed is not None:
            mats.append(fixed)
        n = sum(m.shape[0] for m in mats)
        S, o = np.zeros((n, n)), 0
        for m in mats:
            S[o:o + m.shape[0], o:o + m.shape[0]] = m
            o += m.shape[0]
        return S

    def neg(log_theta):
        S = sigma(np.exp(log_theta))
        W = np.linalg.inv(S)
        N = A.T @ W @ A
        P = W - W @ A @ np.linalg.solve(N, A.T @ W)
        return 0.5 * (np.linalg.slogdet(S)[1] + np.linalg.slogdet(N)[1] + l @ P @ l)

    res = optimize.minimize(neg, np.zeros(len(blocks)), method="BFGS",
                            options={"gtol": 1e-10})
    res = optimize.minimize(neg, res.x, method="Nelder-Mead",
                            options={"xatol": 1e-10, "fatol": 1e-15, "maxiter": 4000})
    theta = np.exp(res.x)
    return theta, sigma(theta)


def two_kinds(seed=11, n=30):
    """Observations 0..14 stated σ = 0.1 but drawn with 0.2, 15..29 with 0.1."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 5.0, n)
    A = np.c_[np.ones(n), t, t ** 2]
    true_sd = np.where(np.arange(n) < n // 2, 0.2, 0.1)
    return A, A @ [1.0, 2.0, 0.3] + rng.normal(0.0, true_sd)


def stacked(A, l, idx, mu):
    E = np.zeros((len(idx), A.shape[1]))
    E[np.arange(len(idx)), idx] = 1.0
    return np.vstack([A, E]), np.r_[l, mu]


def test_variance_components_keep_the_prior_fixed_by_default():
    A, l = two_kinds()
    n = len(l)
    idx, mu, sp = [1, 2], np.array([2.05, 0.29]), np.array([0.03, 0.01])
    SP = np.diag(sp ** 2)
    prior = {"parameters": ["x2", "x3"], "mean": mu.tolist(),
             "covariance": {"sigmas": sp.tolist()}}
    comps = {"first": list(range(15)), "second": list(range(15, 30))}
    doc = post("/v1/adjust/linear", linear_body(
        A, l, prior, {"variance_components": {"components": comps, "tolerance": 1e-9}}))
    vc = doc["variance_components"]
    V = SIGMA ** 2 * np.eye(15)
    At, lt = stacked(A, l, idx, mu)
    theta, St = reml_oracle(At, lt, [V, V], fixed=SP)
    got = [c["variance"] for c in vc["components"]]
    assert got == pytest.approx(theta.tolist(), rel=1e-5)
    assert vc["fixed_groups"] == [n] and vc["group_factors"][n] == 1.0
    assert any("keeps its stated covariance" in m for m in vc["messages"])
    x, C = gls(At, lt, St)
    assert np.allclose(doc["parameters"]["values"], x, rtol=1e-6)
    assert np.allclose(doc["covariance"]["theoretical"], C, rtol=1e-5)
    # ch. 9 test with the estimated data components: D(d) = Σ_x̂x̂,data(θ̂) + Σ_P
    xd, Cd = gls(A, l, St[:n, :n])
    d = xd[idx] - mu
    X = float(d @ np.linalg.solve(Cd[np.ix_(idx, idx)] + SP, d))
    assert doc["priors"]["test"]["chi2"] == pytest.approx(X, rel=1e-5)
    EstimationResponse.model_validate(doc)


def test_variance_components_estimate_a_named_prior_factor():
    """The prior's group named as a component of its own: its factor is estimated too (the
    in-situ check of the pre-calibration's precision). The prior is 3 parameters, stated 3×
    too precise."""
    A, l = two_kinds(seed=12)
    n = len(l)
    idx = [0, 1, 2]
    sp = np.array([0.1, 0.08, 0.015])        # about the data-only precision
    mu = np.array([1.0, 2.0, 0.3]) + 3.0 * sp * np.array([1.0, -1.0, 1.0])
    prior = {"parameters": ["x1", "x2", "x3"], "mean": mu.tolist(),
             "covariance": {"sigmas": sp.tolist()}}
    comps = {"first": list(range(15)), "second": list(range(15, 30)), "prior": [n]}
    doc = post("/v1/adjust/linear", linear_body(
        A, l, prior, {"variance_components": {"components": comps, "tolerance": 1e-9}}))
    vc = doc["variance_components"]
    V = SIGMA ** 2 * np.eye(15)
    At, lt = stacked(A, l, idx, mu)
    theta, St = reml_oracle(At, lt, [V, V, np.diag(sp ** 2)])
    assert theta[2] > 1.5                                     # an interior optimum
    got = [c["variance"] for c in vc["components"]]
    assert got == pytest.approx(theta.tolist(), rel=1e-5)
    assert vc["fixed_groups"] == [] and vc["components"][2]["groups"] == [n]
    assert vc["group_factors"][n] == pytest.approx(theta[2], rel=1e-5)
    # ch. 9 test with the estimated factors of the data and of the prior
    xd, Cd = gls(A, l, St[:n, :n])
    d = xd - mu
    X = float(d @ np.linalg.solve(Cd + theta[2] * np.diag(sp ** 2), d))
    assert doc["priors"]["test"]["chi2"] == pytest.approx(X, rel=1e-5)
    x, C = gls(At, lt, St)
    assert np.allclose(doc["parameters"]["values"], x, rtol=1e-6)
    assert np.allclose(doc["covariance"]["theoretical"], C, rtol=1e-5)
    EstimationResponse.model_validate(doc)


@pytest.mark.parametrize("vc, path", [
    ({"components": {"a": list(range(15)), "b": [*range(15, 30), 30]}},
     "options.variance_components.components.b"),
    ({"components": {"a": list(range(15)), "b": list(range(15, 29))}},
     "options.variance_components.components"),
    ({"model": "constant_plus_scale", "scale": [1.0] * 31},
     "options.variance_components.scale"),
])
def test_variance_components_with_a_prior_bad_requests(vc, path):
    A, l = two_kinds()
    prior = {"parameters": ["x2"], "mean": [2.0], "covariance": {"sigmas": [0.03]}}
    r = client.post("/v1/adjust/linear", json=linear_body(A, l, prior,
                                                           {"variance_components": vc}))
    assert r.status_code == 422, r.text
    assert r.json()["errors"][0]["path"] == path


@pytest.mark.slow  # a comparison with a dense REML oracle (scipy optimize)
def test_variance_components_constant_plus_scale_with_a_fixed_prior():
    rng = np.random.default_rng(13)
    n = 40
    t = np.linspace(0.0, 5.0, n)
    A = np.c_[np.ones(n), t, t ** 2]
    s = np.linspace(0.5, 3.0, n)
    l = A @ [1.0, 2.0, 0.3] + rng.normal(0.0, SIGMA * np.sqrt(1.0 + 0.8 * s ** 2))
    prior = {"parameters": ["x2"], "mean": [2.0], "covariance": {"sigmas": [0.03]}}
    doc = post("/v1/adjust/linear", linear_body(
        A, l, prior, {"variance_components": {"model": "constant_plus_scale",
                                              "scale": s.tolist(), "tolerance": 1e-9}}))
    vc = doc["variance_components"]
    At, lt = stacked(A, l, [1], [2.0])
    V1, V2 = SIGMA ** 2 * np.eye(n), SIGMA ** 2 * np.diag(s ** 2)
    # Σ(θ) = θ1 V1 + θ2 V2 on the data, Σ_P fixed: a dense oracle with the sum
    def neg(log_theta):
        th = np.exp(log_theta)
        S = np.zeros((n + 1, n + 1))
        S[:n, :n] = th[0] * V1 + th[1] * V2
        S[n, n] = 0.03 ** 2
        W = np.linalg.inv(S)
        N = At.T @ W @ At
        P = W - W @ At @ np.linalg.solve(N, At.T @ W)
        return 0.5 * (np.linalg.slogdet(S)[1] + np.linalg.slogdet(N)[1] + lt @ P @ lt)
    res = optimize.minimize(neg, np.zeros(2), method="BFGS", options={"gtol": 1e-10})
    res = optimize.minimize(neg, res.x, method="Nelder-Mead",
                            options={"xatol": 1e-10, "fatol": 1e-15, "maxiter": 4000})
    got = [c["variance"] for c in vc["components"]]
    assert got == pytest.approx(np.exp(res.x).tolist(), rel=1e-4)
    assert vc["fixed_groups"] == [n] and vc["group_factors"][n] == 1.0


# -- ImplicitProblem.predict -------------------------------------------------------------------
def fd_jacobian(f, z, h=1e-6):
    z = np.asarray(z, dtype=float)
    cols = []
    for j in range(z.size):
        e = np.zeros_like(z)
        e[j] = h
        cols.append((np.atleast_1d(f(z + e)) - np.atleast_1d(f(z - e))) / (2 * h))
    return np.stack(cols, axis=-1)


def first_order_test(g, x, p, C, Sp):
    """z = −w/σ_w (or sqrt(X/c)) of w = g(x, p), D(w) = B Σ_p Bᵀ + A C Aᵀ by differences."""
    w = np.atleast_1d(g(x, p))
    A = fd_jacobian(lambda q: g(q, p), x)
    B = fd_jacobian(lambda q: g(x, q), p)
    D = B @ Sp @ B.T + A @ C @ A.T
    if w.size == 1:
        return float(-w[0] / np.sqrt(D[0, 0]))
    return float(np.sqrt(w @ np.linalg.solve(D, w) / w.size))


def test_implicit_snooping_tests_the_removed_point_against_the_final_estimate():
    rng = np.random.default_rng(1)
    phi = np.linspace(0.0, 5.0, 20)
    x = 1 + 3 * np.cos(phi) + rng.normal(0, 0.01, 20)
    y = -2 + 3 * np.sin(phi) + rng.normal(0, 0.01, 20)
    x[5] += 0.3
    body = {"constraint": "(x-a)**2 + (y-b)**2 - r**2",
            "observed": {"x": x.tolist(), "y": y.tolist()},
            "parameters": {"a": 0, "b": 0, "r": 2}, "covariance": {"sigma": 0.01},
            "options": {"outliers": "snooping"}}
    doc = post("/v1/fit/expression", body)
    removed = doc["outliers"]["removed"]
    assert [q["group"] for q in removed] == [5]
    keep = np.arange(20) != 5
    geo = optimize.least_squares(
        lambda q: np.hypot(x[keep] - q[0], y[keep] - q[1]) - q[2], [1, -2, 3],
        xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    xh = np.array(doc["parameters"]["values"])
    assert np.allclose(xh, geo, atol=1e-9)
    C = np.array(doc["covariance"]["theoretical"])

    def g(q, p):
        return (p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 - q[2] ** 2
    z = first_order_test(g, xh, np.array([x[5], y[5]]), C, 1e-4 * np.eye(2))
    assert removed[0]["final_test_statistic"] == pytest.approx(z, rel=1e-6)
    assert abs(z) > 5                       # 0.3 in x, about 0.075 = 7.5 σ radially
    assert removed[0]["final_p_value"] == pytest.approx(stats.chi2.sf(z * z, 1), rel=1e-5)


def test_implicit_predict_with_a_unit_vector_and_two_constraints():
    """A line n1 x + n2 y − d = 0 with (n1, n2) a unit vector: the report covariance is
    singular (rank 2); and a point with two constraints per point (x and y on a 2D point with
    known direction) for the sqrt(X/c) branch."""
    rng = np.random.default_rng(4)
    s = np.linspace(-3, 3, 15)
    n_true = np.array([np.cos(0.7), np.sin(0.7)])
    P = 2.0 * n_true + np.outer(s, [-n_true[1], n_true[0]]) + rng.normal(0, 0.02, (15, 2))
    P[9] += 0.4 * n_true
    cov = ObservationCovariance("diagonal", 30, sigmas=np.full(30, 0.02))
    prob = ImplicitProblem("n1*x + n2*y - d", {"x": P[:, 0], "y": P[:, 1]},
                           {"n1": 0.7, "n2": 0.7, "d": 1.0}, covariance=cov,
                           unit_vectors=[["n1", "n2"]])
    keep = np.array([i for i in range(15) if i != 9])
    res = prob.estimate(keep)
    xh, C = res.values, res.covariance_theoretical
    assert np.linalg.matrix_rank(C, tol=1e-12) == 2 and np.hypot(xh[0], xh[1]) == \
        pytest.approx(1.0, abs=1e-12)

    def g(q, p):
        return q[0] * p[0] + q[1] * p[1] - q[2]
    for k in (9, 3):
        z = first_order_test(g, xh, P[k], C, 4e-4 * np.eye(2))
        got = prob.predict(res, k)
        assert got[0] == pytest.approx(z, rel=1e-6)
        assert got[1] == pytest.approx(stats.chi2.sf(z * z, 1), rel=1e-5)
    assert abs(prob.predict(res, 9)[0]) > 10
    # snooping finds point 9; its final test is the same prediction
    sn = snoop(prob)
    assert [q.group for q in sn.removed] == [9]
    assert sn.removed[0].final_test_statistic == pytest.approx(prob.predict(res, 9)[0],
                                                               rel=1e-6)
    # two constraints per point: p − (q0 + t·dir) with observed t as a variable
    t = np.linspace(0, 4, 12)
    Q = np.c_[1 + 0.6 * t, -1 + 0.8 * t] + rng.normal(0, 0.02, (12, 2))
    cov2 = ObservationCovariance("diagonal", 24, sigmas=np.full(24, 0.02))
    prob2 = ImplicitProblem(["x - (a + 0.6*t)", "y - (b + 0.8*t)"], {"x": Q[:, 0], "y": Q[:, 1]},
                            {"a": 0.0, "b": 0.0}, variables={"t": t}, covariance=cov2)
    keep2 = np.arange(1, 12)
    r2 = prob2.estimate(keep2)

    def g2(q, p):
        return np.array([p[0] - (q[0] + 0.6 * t[0]), p[1] - (q[1] + 0.8 * t[0])])
    z2 = first_order_test(g2, r2.values, Q[0], r2.covariance_theoretical, 4e-4 * np.eye(2))
    got2 = prob2.predict(r2, 0)
    assert got2[0] == pytest.approx(z2, rel=1e-6)
    assert got2[1] == pytest.approx(stats.chi2.sf(2 * z2 * z2, 2), rel=1e-5)


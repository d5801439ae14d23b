"""Monte Carlo self-check (issue 4, item 7): ``engine.monte_carlo.monte_carlo_check`` and
``POST /v1/check/monte-carlo`` (seed 6.3.3, App. 28.8.3).

Oracles: for the linear model the whole simulation is replayed with numpy (same generator,
same draws, textbook least squares) and every reported number is recomputed from the printed
formulas (28.143)–(28.149); the bias of a strongly curved explicit model is predicted by
Box's (1971) second-order formula and confirmed by an independent vectorised Gauss–Newton
simulation with another seed; noise draws are compared with their covariance for every
covariance form."""

from __future__ import annotations

import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import stats
from threadpoolctl import threadpool_limits

from app.main import create_app
from app.settings import Settings
from engine.covariance import ObservationCovariance, build_covariance
from engine.errors import ComputeLimitExceeded, InvalidInput
from engine.groups import Groups
from engine.monte_carlo import monte_carlo_check, noise_generator
from engine.problem import LinearProblem
from schemas.check import MonteCarloResponse

URL = "/v1/check/monte-carlo"

# seed ch. 6.3: y = x1 + x2 t, σ = 0.5, true parameters (0.5, 1.0) (Example 6.3.19)
T_SEED = np.array([-1.0, 1.0, 2.0, 14.0])
A_SEED = np.c_[np.ones(4), T_SEED]
Y_SEED = [0.1271, 1.8932, 3.0604, 10.9139]
LINEAR = {"design_matrix": A_SEED.tolist(), "observations": Y_SEED,
          "covariance": {"sigma": 0.5}, "parameter_names": ["intercept", "slope"]}

# NIST Misra1a-like exponential rise at 7 abscissae, σ = 0.1: b1 and b2 correlate −0.999, and
# the second-order bias lies along the thin axis of the error ellipse
MISRA_X = np.array([77.6, 141.1, 239.9, 332.8, 434.8, 536.8, 689.1])
MISRA_TRUTH = np.array([240.0, 5.5e-4])
MISRA_SIGMA = 0.1


def misra(b, x=MISRA_X):
    return b[..., 0:1] * (1.0 - np.exp(-b[..., 1:2] * x))


def misra_request(**more):
    y = misra(MISRA_TRUTH).ravel()
    return {"expression": {"model": "b1*(1-exp(-b2*x))", "variables": {"x": MISRA_X.tolist()},
                           "observations": y.tolist(),
                           "parameters": {"b1": 240.0, "b2": 5.5e-4},
                           "covariance": {"sigma": MISRA_SIGMA}, **more}}

CIRCLE_POINTS = [[4.954, 1.522], [3.032, 3.846], [-0.127, 3.111], [-0.972, 0.467],
                 [0.965, -1.809], [3.909, -1.291], [4.6, 0.0], [1.0, 3.8]]


@pytest.fixture(scope="module", autouse=True)
def _single_threaded_blas():
    """Thousands of tiny fits: BLAS threads only add synchronisation cost here."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield


@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings()))


def post(client, body, status=200):
    r = client.post(URL, json=body)
    assert r.status_code == status, r.text
    doc = r.json()
    if status == 200:
        MonteCarloResponse.model_validate(doc)
        assert "NaN" not in r.text and "Infinity" not in r.text
    return doc


def checks_of(doc):
    t = doc["tests"]
    return t["variance_factor"], t["covariance"], t["bias"]


# -- the linear model: replayed independently -------------------------------------------------
def test_linear_report_matches_an_independent_replay(client):
    """The same draws (numpy's default generator with the seed, one standard-normal N-vector
    per sample, e = σ z), textbook least squares per sample, and the three statistics from the
    printed formulas: every reported number agrees to rounding."""
    K, seed = 200, 15
    doc = post(client, {"linear": LINEAR, "samples": K, "seed": seed,
                        "truth": {"intercept": 0.5, "slope": 1.0}})
    truth = np.array([0.5, 1.0])
    rng = np.random.default_rng(seed)
    Ninv = np.linalg.inv(A_SEED.T @ A_SEED / 0.25)
    X, vf = [], []
    for _ in range(K):
        lk = A_SEED @ truth + 0.5 * rng.standard_normal(4)
        x = np.linalg.lstsq(A_SEED, lk, rcond=None)[0]
        X.append(x)
        vf.append(np.sum((A_SEED @ x - lk) ** 2 / 0.25) / 2)
    X, vf = np.array(X), np.array(vf)
    m, S = X.mean(axis=0), np.cov(X, rowvar=False)

    assert doc["seed"] == seed and doc["truth_source"] == "given" and doc["redundancy"] == 2
    assert doc["samples"] == {**doc["samples"], "requested": K, "done": K, "used": K,
                              "failed": {}, "stopped": "completed"}
    cov = doc["covariance"]
    np.testing.assert_allclose(cov["theoretical"], Ninv, rtol=1e-12)
    np.testing.assert_allclose(cov["reported_mean"], Ninv, rtol=1e-12)
    np.testing.assert_allclose(cov["empirical"], S, rtol=1e-9)
    par = doc["parameters"]
    np.testing.assert_allclose([p["mean"] for p in par], m, rtol=1e-10)
    np.testing.assert_allclose([p["bias"] for p in par], m - truth, rtol=1e-8, atol=1e-13)

    vft, covt, biast = checks_of(doc)
    # (28.143)-(28.144)
    kr = 2 * K
    assert vft["mean"] == pytest.approx(vf.mean(), rel=1e-10)
    assert vft["statistic"] == pytest.approx(kr * vf.mean(), rel=1e-10)
    assert vft["p_value"] == pytest.approx(2 * min(stats.chi2.cdf(kr * vf.mean(), kr),
                                                   stats.chi2.sf(kr * vf.mean(), kr)), rel=1e-8)
    assert vft["interval"] == pytest.approx([kr * vf.mean() / stats.chi2.isf(5e-4, kr),
                                             kr * vf.mean() / stats.chi2.ppf(5e-4, kr)])
    # (28.147) with Box's factor
    U, n = 2, K - 1
    X2 = n * (np.log(np.linalg.det(Ninv) / np.linalg.det(S)) - U
              + np.trace(S @ np.linalg.inv(Ninv)))
    rho = 1 - (2 * U * U + 3 * U - 1) / (6 * n * (U + 1))
    assert covt["statistic"] == pytest.approx(rho * X2, rel=1e-8)
    assert covt["distribution"] == "chi2(3)"
    dev = X - m
    assert covt["scatter"]["statistic"] == pytest.approx(
        np.einsum("ki,ij,kj->", dev, np.linalg.inv(Ninv), dev), rel=1e-10)
    # (28.149)
    d = m - truth
    assert biast["statistic"] == pytest.approx(K * d @ np.linalg.solve(Ninv, d), rel=1e-8)
    half = stats.norm.isf(5e-4) * np.sqrt(np.diag(Ninv) / K)
    np.testing.assert_allclose([p["bias_interval"] for p in par],
                               np.c_[d - half, d + half], rtol=1e-8, atol=1e-13)
    # a correct model passes all three
    assert vft["accepted"] and covt["accepted"] and biast["accepted"]
    assert doc["verdict"] == "passed"


def test_misscaled_sigma_is_flagged(client):
    """The user's σ is half the true one (noise_scale 2): s² → 4, the variance factor test
    and the covariance tests reject, the empirical/theoretical std ratios are ≈ 2, the outlier
    tests fire far above α; the bias test (exact for a linear model) still accepts with the
    same draws at their correct scale of 4 × Σ."""
    t = np.linspace(0.0, 10.0, 12)
    body = {"linear": {"design_matrix": np.c_[np.ones(12), t].tolist(),
                       "observations": (1 + 0.5 * t).tolist(), "covariance": {"sigma": 0.1}},
            "samples": 100, "seed": 4, "noise_scale": 2.0}
    doc = post(client, body)
    vft, covt, biast = checks_of(doc)
    assert not vft["accepted"] and not covt["accepted"] and not covt["scatter"]["accepted"]
    assert doc["verdict"] == "failed"
    lo, hi = vft["interval"]
    assert lo < 4.0 < hi and lo > 3.0
    for p in doc["parameters"]:
        assert p["std_ratio_interval"][0] < 2.0 < p["std_ratio_interval"][1]
    assert doc["false_alarms"]["rate"] > 0.05 and not doc["false_alarms"]["test"]["accepted"]
    # the same run told the true scale is fine
    good = post(client, {**body, "noise_scale": 1.0})
    assert good["verdict"] == "passed"
    assert biast["statistic"] / 4.0 < stats.chi2.isf(0.001, 2)


# -- the bias of a curved model --------------------------------------------------------------
def box_bias() -> tuple[np.ndarray, np.ndarray]:
    """Box (1971): b = −½ N⁻¹ Jᵀ W d, d_i = tr(H_i N⁻¹), for f = b1 (1 − exp(−b2 x))."""
    b1, b2 = MISRA_TRUTH
    e = np.exp(-b2 * MISRA_X)
    J = np.c_[1 - e, b1 * MISRA_X * e]
    H = np.zeros((MISRA_X.size, 2, 2))
    H[:, 0, 1] = H[:, 1, 0] = MISRA_X * e
    H[:, 1, 1] = -b1 * MISRA_X ** 2 * e
    Ninv = np.linalg.inv(J.T @ J / MISRA_SIGMA ** 2)
    d = np.einsum("nij,ji->n", H, Ninv)
    return -0.5 * Ninv @ J.T @ d / MISRA_SIGMA ** 2, Ninv


def gauss_newton_bias(M: int, seed: int) -> np.ndarray:
    """Mean of M Gauss–Newton estimates (vectorised, from the truth) minus the truth."""
    rng = np.random.default_rng(seed)
    Y = misra(MISRA_TRUTH) + MISRA_SIGMA * rng.standard_normal((M, MISRA_X.size))
    B = np.tile(MISRA_TRUTH, (M, 1))
    for _ in range(30):
        e = np.exp(-B[:, 1:2] * MISRA_X)
        J = np.stack([1 - e, B[:, 0:1] * MISRA_X * e], axis=-1)
        step = np.linalg.solve(np.einsum("mni,mnj->mij", J, J),
                               np.einsum("mni,mn->mi", J, Y - misra(B))[..., None])[..., 0]
        B = B + step
        if np.max(np.abs(step) / MISRA_TRUTH) < 1e-12:
            break
    return B.mean(axis=0) - MISRA_TRUTH


def test_bias_of_a_curved_model_is_detected_and_matches_second_order_theory(client):
    """Box's bias has a Mahalanobis length² bᵀN b ≈ 0.20 per sample (0.02 σ for b1, but along
    the thin axis of the −0.999-correlated ellipse); an independent simulation agrees. With
    K = 200 the bias statistic is noncentral χ²(2, 200·0.20 ≈ 40): the check must reject, its
    statistic must lie in the central 99.9 % of that law, and the bias test against
    truth + b must accept."""
    b, Ninv = box_bias()
    lam = float(b @ np.linalg.solve(Ninv, b))
    assert 0.18 < lam < 0.22
    mc = gauss_newton_bias(40000, seed=2024)
    assert mc @ np.linalg.solve(Ninv, mc) == pytest.approx(lam, rel=0.1)

    K = 200
    doc = post(client, {**misra_request(), "samples": K, "seed": 11,
                        "truth": {"b1": 240.0, "b2": 5.5e-4}})
    np.testing.assert_allclose(doc["covariance"]["theoretical"], Ninv, rtol=1e-6)
    bias = checks_of(doc)[2]
    assert not bias["accepted"] and doc["verdict"] == "failed"
    nc = stats.ncx2(2, K * lam)
    assert nc.ppf(5e-4) < bias["statistic"] < nc.isf(5e-4)
    m = np.array([p["mean"] for p in doc["parameters"]])
    d = m - (MISRA_TRUTH + b)
    assert K * d @ np.linalg.solve(Ninv, d) < stats.chi2.isf(0.001, 2)
    # the same configuration with 10× smaller noise is unbiased within K samples
    small = misra_request()
    small["expression"]["covariance"] = {"sigma": MISRA_SIGMA / 10}
    assert checks_of(post(client, {**small, "samples": 60, "seed": 11}))[2]["accepted"]


# -- the four problem kinds through the API ---------------------------------------------------
def test_explicit_implicit_and_catalog_models_pass(client):
    """A correct model passes: an explicit formula (truth = its estimate), the circle as an
    implicit formula with correlated 2×2 blocks, and the catalog circle2d."""
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 4.0, 15)
    y = 2.0 * np.exp(-0.7 * t) + 0.3 + rng.normal(0, 0.01, t.size)
    explicit = {"expression": {"model": "b1*exp(-b2*t)+b3", "variables": {"t": t.tolist()},
                               "observations": y.tolist(),
                               "parameters": {"b1": 2, "b2": 0.7, "b3": 0.3},
                               "covariance": {"sigma": 0.01}}, "samples": 60, "seed": 1}
    P = np.array(CIRCLE_POINTS)
    blocks = [[[4e-4, 1e-4], [1e-4, 2e-4]]] * len(P)
    implicit = {"expression": {"constraint": "(x-xc)**2+(y-yc)**2-r**2",
                               "observed": {"x": P[:, 0].tolist(), "y": P[:, 1].tolist()},
                               "parameters": {"xc": 2, "yc": 1, "r": 3},
                               "covariance": {"blocks": blocks}}, "samples": 60, "seed": 2}
    catalog = {"catalog": {"model": "circle2d", "points": CIRCLE_POINTS,
                           "covariance": {"blocks": blocks}}, "samples": 60, "seed": 2}
    docs = [post(client, body) for body in (explicit, implicit, catalog)]
    for doc in docs:
        assert doc["verdict"] == "passed", doc["messages"]
        assert doc["truth_source"] == "estimate"
        assert doc["samples"]["used"] == doc["samples"]["requested"]
    # explicit: redundancy 15 − 3; the circle: 8 points, 3 parameters
    assert [d["redundancy"] for d in docs] == [12, 5, 5]
    # the implicit formula and the catalog model are the same estimator on the same draws
    a, c = docs[1], docs[2]
    np.testing.assert_allclose([p["mean"] for p in a["parameters"]],
                               [p["mean"] for p in c["parameters"]], rtol=1e-7)
    np.testing.assert_allclose(a["covariance"]["empirical"], c["covariance"]["empirical"],
                               rtol=1e-5)


def test_false_alarm_rate_matches_configured_alpha(client):
    """With α = 0.05 for the outlier tests the flagged fraction over 12 groups × 300 samples
    is binomial-compatible with 0.05 (exact two-sided test at 0.001)."""
    t = np.linspace(0.0, 10.0, 12)
    body = {"linear": {"design_matrix": np.c_[np.ones(12), t].tolist(),
                       "observations": (1 + 0.5 * t).tolist(), "covariance": {"sigma": 0.1},
                       "options": {"alpha": 0.05}}, "samples": 300, "seed": 8}
    fa = post(client, body)["false_alarms"]
    assert fa["tests"] == 12 * 300 and fa["expected_rate"] == pytest.approx(0.05)
    assert stats.binomtest(fa["flagged"], fa["tests"], 0.05).pvalue > 0.001
    assert fa["test"]["accepted"]


# -- failures, bounds, time, reproducibility --------------------------------------------------
def test_failed_samples_are_counted_not_raised(client):
    """Observations exactly on the model, started at the truth: the problem itself converges
    at once, but noisy samples need more than 1 (resp. 3) iterations."""
    none = post(client, {**misra_request(max_iterations=1), "samples": 30, "seed": 3})
    assert none["samples"]["failed"] == {"not_converged": 30} and none["samples"]["used"] == 0
    assert "not_converged" in none["samples"]["failure_examples"]
    assert none["verdict"] == "inconclusive" and none["parameters"] is None
    assert set(none["tests"]["reasons"]) == {"variance_factor", "covariance", "bias"}
    some = post(client, {**misra_request(max_iterations=3), "samples": 40, "seed": 3})
    s = some["samples"]
    assert s["failed"]["not_converged"] > 0 and s["used"] > 0
    assert s["used"] + s["failed"]["not_converged"] == s["done"] == 40
    assert any("could not be estimated" in m for m in some["messages"])


def test_bounds_are_clear_errors(client):
    ok = {"linear": LINEAR, "seed": 1}
    too_many = post(client, {**ok, "samples": 2001}, status=413)
    assert too_many["code"] == "limit_exceeded"
    too_few = post(client, {**ok, "samples": 3}, status=422)
    assert too_few["code"] == "invalid_input" and "U + 2" in too_few["detail"]
    n = 1001
    big = {"design_matrix": np.c_[np.ones(n), np.arange(n)].tolist(),
           "observations": np.arange(n, dtype=float).tolist()}
    product = post(client, {"linear": big, "samples": 1999, "seed": 1}, status=413)
    assert product["code"] == "limit_exceeded" and "1998" in product["detail"]
    circle = {"catalog": {"model": "circle2d", "points": CIRCLE_POINTS}, "samples": 10}
    bad_truth = post(client, {**circle, "truth": {"xc": 2, "yc": 1, "r": 3}}, status=422)
    assert bad_truth["code"] == "invalid_input"
    unknown = post(client, {**ok, "samples": 10, "truth": {"a": 1, "slope": 1}}, status=422)
    assert unknown["code"] == "invalid_input"
    snooping = {**LINEAR, "options": {"outliers": "snooping"}}
    refused = post(client, {"linear": snooping, "samples": 10}, status=422)
    assert refused["code"] == "invalid_input" and "outliers" in refused["detail"]
    two = post(client, {**ok, **circle}, status=422)
    assert two["code"] == "validation_error"
    # the server's limit is a setting
    small = TestClient(create_app(Settings(max_monte_carlo_samples=50)))
    assert small.post(URL, json={**ok, "samples": 51}).status_code == 413


def test_engine_bounds_and_progress():
    cov = build_covariance(4, Groups(4), sigma=0.5)
    problem = LinearProblem(A_SEED, Y_SEED, covariance=cov)
    with pytest.raises(ComputeLimitExceeded):
        monte_carlo_check(problem, 101, 1, max_samples=100)
    with pytest.raises(ComputeLimitExceeded):
        monte_carlo_check(problem, 100, 1, max_sample_observations=399)
    with pytest.raises(InvalidInput):
        monte_carlo_check(problem, 10, 1, truth=[1.0])
    calls = []
    rep = monte_carlo_check(problem, 20, 1, progress=lambda k, K: calls.append((k, K)))
    assert calls == [(k, 20) for k in range(1, 21)] and rep.samples_used == 20


def test_time_limit_gives_a_partial_report(client):
    """max_seconds = 1 for 2000 implicit-circle samples (≈ 10 ms each): the report comes
    back in time with the samples done, and its tests computed on them."""
    P = np.array(CIRCLE_POINTS)
    body = {"expression": {"constraint": "(x-xc)**2+(y-yc)**2-r**2",
                           "observed": {"x": P[:, 0].tolist(), "y": P[:, 1].tolist()},
                           "parameters": {"xc": 2, "yc": 1, "r": 3},
                           "covariance": {"sigma": 0.01}},
            "samples": 2000, "seed": 5, "max_seconds": 1.0}
    start = time.monotonic()
    doc = post(client, body)
    assert time.monotonic() - start < 4.0
    s = doc["samples"]
    assert s["stopped"] == "time_limit" and 5 <= s["done"] < 2000 and s["used"] == s["done"]
    assert s["elapsed_seconds"] < 1.8
    assert doc["tests"]["variance_factor"] is not None
    assert any("time limit" in m for m in doc["messages"])
    # the engine's deadline: already passed after the first sample
    cov = build_covariance(4, Groups(4), sigma=0.5)
    rep = monte_carlo_check(LinearProblem(A_SEED, Y_SEED, covariance=cov), 100, 1,
                            deadline=time.monotonic())
    assert rep.stopped == "time_limit" and rep.samples_done == 1 and rep.verdict == "inconclusive"


def test_reproducible_with_a_seed(client):
    body = {"catalog": {"model": "circle2d", "points": CIRCLE_POINTS,
                        "covariance": {"sigma": 0.01}}, "samples": 20}
    first = post(client, body)
    again = post(client, {**body, "seed": first["seed"]})
    for doc in (first, again):
        doc["samples"].pop("elapsed_seconds")
    assert first == again
    other = post(client, {**body, "seed": first["seed"] + 1})
    assert other["parameters"][0]["mean"] != first["parameters"][0]["mean"]


# -- noise for every covariance form ----------------------------------------------------------
@pytest.mark.parametrize("kind", ["diagonal", "blocks", "dense"])
def test_noise_has_the_covariance_and_fixed_observations_stay(kind):
    """e = F z for 20000 draws: sample covariance ≈ Σ (within 5 standard errors of each
    element), exactly zero for observations of zero variance (singular forms)."""
    grp = Groups(4, [[0, 1], [2, 3]])
    if kind == "diagonal":
        Sigma = np.diag([0.04, 0.0, 0.09, 0.01])
        cov = build_covariance(4, grp, sigmas=[0.2, 0.0, 0.3, 0.1], allow_singular=True)
    elif kind == "blocks":
        B1 = np.array([[0.04, 0.0], [0.0, 0.0]])
        B2 = np.array([[0.09, 0.024], [0.024, 0.01]])
        Sigma = np.block([[B1, np.zeros((2, 2))], [np.zeros((2, 2)), B2]])
        cov = build_covariance(4, grp, blocks=[B1, B2], allow_singular=True)
    else:
        v = np.array([[0.2, 0.0, 0.1, 0.05], [0.0, 0.0, 0.2, -0.1]])
        Sigma = v.T @ v                                      # rank 2, observation 1 fixed
        cov = ObservationCovariance("dense", 4, dense=Sigma, allow_singular=True)
    assert cov.singular
    draw = noise_generator(cov)
    rng = np.random.default_rng(0)
    E = np.array([draw(rng.standard_normal(4)) for _ in range(20000)])
    assert np.all(E[:, 1] == 0.0)
    S = E.T @ E / E.shape[0]
    se = np.sqrt((Sigma ** 2 + np.outer(np.diag(Sigma), np.diag(Sigma))) / E.shape[0])
    assert np.all(np.abs(S - Sigma) <= 5 * se + 1e-15)
    regular = build_covariance(4, grp, blocks=[np.eye(2) * 0.01, B2]) if kind == "blocks" \
        else None
    if regular is not None:
        z = rng.standard_normal(4)
        np.testing.assert_allclose(noise_generator(regular)(z), regular.color(z))


def test_fixed_observations_and_a_singular_parameter_covariance(client):
    """An implicit line y − a − b x = 0 with x held fixed (σ_x = 0) is the linear regression:
    its theoretical covariance is σ²(AᵀA)⁻¹. The catalog plane (unit normal + distance, 4
    parameters) has a rank-3 covariance: the checks work on its range (χ²(6) for the
    covariance, χ²(3) for the bias)."""
    x = np.linspace(0.0, 10.0, 8)
    y = 1 + 0.5 * x + np.random.default_rng(1).normal(0, 0.1, 8)
    body = {"expression": {"constraint": "y-a-b*x",
                           "observed": {"x": x.tolist(), "y": y.tolist()},
                           "parameters": {"a": 1, "b": 0.5},
                           "covariance": {"per_variable": {"x": {"sigma": 0},
                                                           "y": {"sigma": 0.1}}}},
            "samples": 40, "seed": 1}
    doc = post(client, body)
    A = np.c_[np.ones(8), x]
    np.testing.assert_allclose(doc["covariance"]["theoretical"], 0.01 * np.linalg.inv(A.T @ A),
                               rtol=1e-8)
    assert doc["verdict"] == "passed" and doc["redundancy"] == 6

    rng = np.random.default_rng(2)
    P = np.c_[rng.uniform(-1, 1, (12, 2)), np.zeros(12)]
    P[:, 2] = 0.3 * P[:, 0] - 0.2 * P[:, 1] + 1.0 + rng.normal(0, 0.01, 12)
    doc = post(client, {"catalog": {"model": "plane3d", "points": P.tolist(),
                                    "covariance": {"sigma": 0.01}}, "samples": 40, "seed": 3})
    _, cov, bias = checks_of(doc)
    assert [p["name"] for p in doc["parameters"]] == ["nx", "ny", "nz", "d"]
    assert np.linalg.matrix_rank(np.array(doc["covariance"]["theoretical"]), tol=1e-12) == 3
    assert cov["distribution"] == "chi2(6)" and bias["distribution"] == "chi2(3)"
    assert doc["verdict"] == "passed"


def test_seed_example_6_3_19_regions(client):
    """Seed Example 6.3.19 (K = 25, significance 0.01, the line of ch. 6.3 with σ = 0.5 and
    truth (0.5, 1.0)): Σ_θθ (6.29) and the acceptance regions of the covariance test
    [0.0717, 12.8382] (6.33) and the bias test [0.0100, 10.5966] (6.34) to the printed digits.
    The printed region of s² in (6.31), [0.5593, 1.5923], is not the F(50, ∞) one
    [0.5598, 1.5898] (the text prints a second, different one, [0.4981, 1.6983], as well)."""
    doc = post(client, {"linear": LINEAR, "samples": 25, "seed": 15, "alpha": 0.01,
                        "truth": {"intercept": 0.5, "slope": 1.0}})
    np.testing.assert_allclose(doc["covariance"]["theoretical"],
                               [[0.0915, -0.0072], [-0.0072, 0.0018]], atol=5e-5)
    vf, cov, bias = checks_of(doc)
    assert (round(cov["lower"], 4), round(cov["upper"], 4)) == (0.0717, 12.8382)
    assert (round(bias["lower"], 4), round(bias["upper"], 4)) == (0.0100, 10.5966)
    assert (round(vf["lower"] / 50, 4), round(vf["upper"] / 50, 4)) == (0.5598, 1.5898)
    assert not any("U(U+1)/2" in m for m in doc["messages"])   # K = 25 > 3

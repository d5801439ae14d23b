"""The verdict weighs the largest test statistic (familywise, Šidák): on clean data it says
`suspect` about as often as alpha_familywise + the variance-factor test's α allow, and a
single MDB-sized blunder makes it `suspect` at least as often as the power of that familywise
test says. Expected values come from scipy.stats and dense numpy, not from the engine."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from engine.assemble import variance_factor
from engine.covariance import ObservationCovariance, build_covariance
from engine.diagnostics import diagnose_groups, summarize
from engine.gauss_markov import adjust_linear
from engine.groups import Groups
from engine.stats import TestLevels, delta0_for, familywise_p_value, familywise_threshold

ALPHA_FW, ALPHA_VF = 0.01, 0.001
DELTA0 = delta0_for(0.001, 0.8)


# -- the familywise p-value and threshold against closed forms -------------------------------

def test_familywise_p_value_of_scalars_is_sidak_over_normal_tails():
    for n, z in [(1, 3.29), (10, 3.29), (63, 5.51), (10_000, 4.5)]:
        each = 2 * stats.norm.sf(z)
        assert familywise_p_value(z, {1: n}) == pytest.approx(1 - (1 - each) ** n, rel=1e-9)


def test_familywise_p_value_of_mixed_dimensions_uses_each_distribution():
    # d = 2: P(sqrt(X/2) ≥ t) = exp(−t²); d = 3 through scipy's χ²_3
    t, n1, n2, n3 = 3.0, 7, 5, 4
    none = ((1 - 2 * stats.norm.sf(t)) ** n1 * (1 - np.exp(-t * t)) ** n2
            * (1 - stats.chi2.sf(3 * t * t, 3)) ** n3)
    assert familywise_p_value(t, {1: n1, 2: n2, 3: n3}) == pytest.approx(1 - none, rel=1e-9)


@pytest.mark.parametrize("counts", [{1: 10}, {1: 10_000}, {2: 50}, {1: 7, 2: 5, 3: 4}])
def test_familywise_threshold_is_where_the_p_value_equals_alpha(counts):
    t = familywise_threshold(ALPHA_FW, counts)
    assert familywise_p_value(t, counts) == pytest.approx(ALPHA_FW, rel=1e-8)
    if counts == {1: 10}:       # z of 1 − (1 − α)^(1/10) two-sided
        assert t == pytest.approx(stats.norm.isf((1 - 0.99 ** 0.1) / 2), rel=1e-10)


# -- Monte Carlo: clean data and a single MDB-sized blunder ----------------------------------

def _line(n: int):
    t = np.linspace(0.0, 10.0, n)
    A = np.column_stack([np.ones(n), t])
    return A, None, None, None


def _correlated_quadratic(n: int):
    """Full covariance: heteroscedastic with AR(1) correlation 0.5^|i−j|."""
    t = np.linspace(-1.0, 1.0, n)
    A = np.vander(t, 3, increasing=True)
    s = 0.01 * (1.0 + np.abs(t))
    i = np.arange(n)
    Sigma = 0.5 ** np.abs(i[:, None] - i[None, :]) * np.outer(s, s)
    return A, Sigma, build_covariance(n, Groups(n), matrix=Sigma), None


def _similarity_points(n_points: int):
    """Planar similarity from 2D points with correlated 2×2 blocks (groups of two)."""
    rng = np.random.default_rng(3)
    src = rng.uniform(-10, 10, (n_points, 2))
    A = np.vstack([[[x, -y, 1.0, 0.0], [y, x, 0.0, 1.0]] for x, y in src])
    blocks = np.array([[[0.04, 0.01], [0.01, 0.02]]] * n_points)
    groups = [[2 * k, 2 * k + 1] for k in range(n_points)]
    Sigma = np.zeros((2 * n_points, 2 * n_points))
    for k, b in enumerate(blocks):
        Sigma[2 * k:2 * k + 2, 2 * k:2 * k + 2] = b
    cov = build_covariance(2 * n_points, Groups(2 * n_points, groups), blocks=blocks.tolist())
    return A, Sigma, cov, groups


MODELS = {  # name: (builder, argument, Monte Carlo runs)
    "line N=10": (_line, 10, 3000),
    "correlated quadratic N=40": (_correlated_quadratic, 40, 1000),
    "similarity, 40 points in 2x2 blocks": (_similarity_points, 40, 1200),
    "line N=10^4": (_line, 10_000, 300),
}


def _simulate(A, Sigma, cov, groups, K, seed, blunder=None):
    """Runs with e ~ N(0, Σ) (Σ = None: identity); the number of `suspect` verdicts and the
    summary of the last run. The first run goes through ``adjust_linear``; the others reuse
    its factor (the design does not change) and run the same diagnostics and summary."""
    L = None if Sigma is None else np.linalg.cholesky(Sigma)
    rng = np.random.default_rng(seed)
    x = np.arange(1.0, A.shape[1] + 1.0)
    n, u = A.shape
    suspect, levels, first = 0, TestLevels(), None
    for _ in range(K):
        e = rng.standard_normal(n)
        e = e if L is None else L @ e
        lv = A @ x + e + (0.0 if blunder is None else blunder)
        if first is None:
            first = adjust_linear(A, lv, covariance=cov, groups=groups)
            factor, c, g = first.factor, cov or ObservationCovariance.identity(n), \
                first.diagnostics.groups
            summary = first.summary
        else:
            v = A @ factor.solve(c.whiten(lv)) - lv
            vt = c.whiten(v)
            diag = diagnose_groups(factor, c, g, v, levels)
            summary = summarize(diag, variance_factor(float(vt @ vt), n - u, levels), False)
        suspect += summary.verdict == "suspect"
    return suspect, summary


def test_clean_data_are_suspect_about_as_often_as_the_two_levels_allow():
    p0 = ALPHA_FW + ALPHA_VF        # the familywise level plus the variance factor's
    total = runs = 0
    for name, (build, arg, K) in MODELS.items():
        A, Sigma, cov, groups = build(arg)
        count, _ = _simulate(A, Sigma, cov, groups, K, seed=11)
        assert count <= stats.binom.ppf(0.9995, K, p0), f"{name}: {count}/{K} suspect"
        total, runs = total + count, runs + K
    lo, hi = stats.binom.ppf([0.0005, 0.9995], runs, p0)
    # Šidák is conservative for correlated residuals: the pooled rate may fall short of p0
    # a little, never exceed it
    assert stats.binom.ppf(0.0005, runs, 0.7 * p0) <= total <= hi, (total, runs, lo, hi)


def _hat_diagonal(A):
    Q, _ = np.linalg.qr(A)
    return np.einsum("ij,ij->i", Q, Q)


@pytest.mark.parametrize("n, at", [(10, 7), (200, 120)])
def test_an_mdb_sized_blunder_is_suspect_as_often_as_the_familywise_power(n, at):
    A, Sigma, _, _ = _line(n)
    r = 1.0 - _hat_diagonal(A)[at]
    blunder = np.zeros(n)
    blunder[at] = DELTA0 / np.sqrt(r)              # MDB = δ0 σ/√r, σ = 1 (seed (6.25))
    K = 1000
    count, last = _simulate(A, Sigma, None, None, K, seed=5, blunder=blunder)
    t_fw = familywise_threshold(ALPHA_FW, {1: n})
    assert last.max_test_statistic.threshold_familywise == pytest.approx(t_fw, rel=1e-9)
    # z of the blunder's observation ~ N(δ0, 1): the familywise test's power
    power = stats.norm.sf(t_fw - DELTA0) + stats.norm.cdf(-t_fw - DELTA0)
    assert count >= stats.binom.ppf(0.0005, K, power), (count, K, power)
    if n == 10:     # ten groups: the familywise threshold is the w-test's, power β0 = 0.8
        assert power == pytest.approx(0.8, abs=0.01)


def test_an_mdb_sized_blunder_in_a_point_is_found_with_its_chi2_power():
    A, Sigma, cov, groups = _similarity_points(40)
    W = np.linalg.inv(Sigma)
    N = A.T @ W @ A
    k = 17
    H = np.zeros((A.shape[0], 2))
    H[2 * k, 0] = H[2 * k + 1, 1] = 1.0
    M = H.T @ W @ H - H.T @ W @ A @ np.linalg.solve(N, A.T @ W @ H)   # D(Hᵀ W v)
    lam, U = np.linalg.eigh(M)
    blunder = H @ (DELTA0 * U[:, 0] / np.sqrt(lam[0]))   # non-centrality δ0², least detectable
    K = 800
    count, last = _simulate(A, Sigma, cov, groups, K, seed=9, blunder=blunder)
    t_fw = last.max_test_statistic.threshold_familywise
    assert t_fw == pytest.approx(familywise_threshold(ALPHA_FW, {2: 40}), rel=1e-9)
    power = stats.ncx2.sf(2 * t_fw * t_fw, 2, DELTA0 ** 2)
    assert count >= stats.binom.ppf(0.0005, K, power), (count, K, power)


def test_the_braced_quadrilateral_with_12_mm_on_a_distance_is_suspect():
    """docs/networks.md's quadrilateral, +12 mm on the distance A–D: w = 4.39 (p = 1e-5)
    among 18 observations, one rejection, the variance factor accepted. The count rule alone
    called that "consistent with good data"; the largest statistic is not."""
    import copy

    from fastapi.testclient import TestClient

    from app.main import create_app
    from tests.api import docs_request

    body = docs_request("networks.md", "quad")
    body = copy.deepcopy(body)
    k = next(i for i, o in enumerate(body["observations"])
             if o["type"] == "distance" and {o["from"], o["to"]} == {"A", "D"})
    body["observations"][k]["value"] += 0.012
    r = TestClient(create_app()).post("/v1/adjust/network", json=body)
    assert r.status_code == 200, r.text[:300]
    doc = r.json()
    z = np.array([g["test_statistic"] for g in doc["diagnostics"]])
    s = doc["summary"]
    assert s["max_test_statistic"]["at"] == k and abs(z[k]) == pytest.approx(4.39, abs=0.01)
    assert doc["variance_factor"]["test"]["accepted"] is True
    expected = 1 - (1 - 2 * stats.norm.sf(np.max(np.abs(z)))) ** len(z)
    assert s["max_test_statistic"]["p_value_familywise"] == pytest.approx(expected, rel=1e-6)
    assert s["max_test_statistic"]["threshold_familywise"] == pytest.approx(
        stats.norm.isf((1 - 0.99 ** (1 / len(z))) / 2), rel=1e-9)
    assert s["verdict"] == "suspect"
    message = next(m for m in s["messages"] if "familywise" in m)
    assert f"group {k}" in message and "snooping" in message and "p = 1.1e-05" in message

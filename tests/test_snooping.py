"""Data snooping (issue 4, item 1): ``engine.robust`` and ``options.outliers = "snooping"`` of
/v1/adjust/linear, /v1/fit/expression (explicit models) and the point-model catalog.

Oracles are independent dense numpy computations (textbook least squares on the kept rows,
z = −v/σ_v from Σ_vv = Σ − A N⁻¹ Aᵀ); the rates are checked by Monte Carlo with exact binomial
tests at a lenient level."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import stats

from app.main import create_app
from app.routers.intersection2d import EXAMPLE as INTERSECTION_EXAMPLE
from app.settings import Settings
from engine.covariance import ObservationCovariance, build_covariance
from engine.errors import InvalidInput, RankDeficient
from engine.gauss_markov import adjust_linear
from engine.groups import Groups
from engine.result import TestOptions
from engine.robust import data_snooping, default_max_removals, snoop_explicit, snoop_linear
from tests.api import ok
from tests.montecarlo import binomial_test

T_SEED = [-1.0, 1.0, 2.0, 14.0]
Y_SEED = [0.1271, 1.8932, 3.0604, 10.9139]


def naive_fit(A, l, sigma):
    """Dense textbook least squares: x̂, v, z = −v/σ_v (diagonal Σ = σ² I)."""
    A, l = np.asarray(A, float), np.asarray(l, float)
    Sigma = np.diag(np.broadcast_to(np.asarray(sigma, float) ** 2, l.shape))
    W = np.linalg.inv(Sigma)
    Ninv = np.linalg.inv(A.T @ W @ A)
    x = Ninv @ A.T @ W @ l
    v = A @ x - l
    Svv = Sigma - A @ Ninv @ A.T
    return x, v, -v / np.sqrt(np.diag(Svv)), Ninv


def line(n: int = 12, seed: int = 1, blunder_at: int | None = 7, blunder: float = 1.5):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 10.0, n)
    A = np.c_[np.ones(n), t]
    lv = 1.0 + 0.5 * t + rng.normal(0.0, 0.1, n)
    if blunder_at is not None:
        lv[blunder_at] += blunder
    return t, A, lv


# -- covariance subset ------------------------------------------------------------------------
def test_covariance_subset_diagonal_dense_and_blocks() -> None:
    grp = Groups(6, [[4, 5], [0], [1, 2, 3]])
    keep = np.array([0, 2])
    sig = np.arange(1.0, 7.0)
    cov, sub = ObservationCovariance("diagonal", 6, sigmas=sig).subset(grp, keep)
    obs = np.array([1, 2, 3, 4, 5])          # new observation k = k-th smallest kept index
    assert np.allclose(cov.sigmas, sig[obs])
    assert sub.members_list() == [[3, 4], [0, 1, 2]]   # renumbered over the kept observations
    rng = np.random.default_rng(3)
    M = rng.normal(size=(6, 6))
    D = M @ M.T + 6 * np.eye(6)
    cov, _ = build_covariance(6, grp, matrix=D).subset(grp, keep)
    assert np.allclose(cov.dense, D[np.ix_(obs, obs)])
    blocks = [np.array([[4.0, 1.0], [1.0, 3.0]]), np.array([[2.0]]),
              np.array([[5.0, 1.0, 0.0], [1.0, 4.0, 1.0], [0.0, 1.0, 3.0]])]
    full = build_covariance(6, grp, blocks=blocks)
    cov, sub = full.subset(grp, keep)
    got = cov.group_blocks(sub)
    assert np.allclose(got[2][0], blocks[0]) and np.allclose(got[3][0], blocks[2])
    # the subset serves the subset's groups, and whitening agrees with the dense sub-matrix
    dense = np.zeros((6, 6))
    for g, B in enumerate(blocks):
        m = grp.members(g)
        dense[np.ix_(m, m)] = B
    x = rng.normal(size=5)
    assert cov.follows(sub)
    assert np.isclose(cov.whiten(x) @ cov.whiten(x),
                      x @ np.linalg.solve(dense[np.ix_(obs, obs)], x))
    # keeping everything changes nothing
    same, _ = full.subset(grp, np.arange(3))
    assert all(np.allclose(same.blocks[d], full.blocks[d]) for d in full.blocks)


# -- seed ch. 6.3 -----------------------------------------------------------------------------
def test_seed_regression_planted_error_is_not_detectable() -> None:
    """Seed ch. 6.3: observation 4 (t = 14) carries a planted error of about −4, but it is a
    lever point with redundancy r₄ = 0.025: only 2.5 % of an error shows in its residual, its
    test statistic is −1.16, its MDB is 13 (= 26σ) and no test rejects. Snooping can
    only act on what the tests see, so it must remove nothing — the estimate is the ordinary
    one and the self-diagnosis ('weak', small redundancy) is what warns the user."""
    A = [[1.0, t] for t in T_SEED]
    cov = build_covariance(4, Groups(4), sigma=0.5)
    for opts in (TestOptions(), TestOptions(delta0=4.0), TestOptions(alpha=0.05)):
        s = snoop_linear(A, Y_SEED, covariance=cov, options=opts)
        assert s.removed == [] and s.refused == []
        assert s.iterations == 1 and s.stopped == "no group is rejected"
        d = s.result.diagnostics
        assert d.redundancy[3] == pytest.approx(0.0254, abs=1e-3)
        assert abs(d.test_statistic[3]) < 1.2 and not d.outlier.any()
        plain = adjust_linear(A, Y_SEED, covariance=cov, options=opts)
        assert np.allclose(s.result.values, plain.values)
    assert s.result.summary.verdict == "weak"


# -- a detectable blunder ---------------------------------------------------------------------
def test_planted_blunder_removed_with_the_right_test_value() -> None:
    _t, A, lv = line()
    cov = build_covariance(12, Groups(12), sigma=0.1)
    s = snoop_linear(A, lv, covariance=cov)
    assert [r.group for r in s.removed] == [7]
    r = s.removed[0]
    _x, v, z, _ = naive_fit(A, lv, 0.1)
    assert int(np.argmax(np.abs(z))) == 7
    assert r.test_statistic == pytest.approx(z[7], rel=1e-9)
    assert r.chi2 == pytest.approx(z[7] ** 2, rel=1e-9)
    keep = np.delete(np.arange(12), 7)
    x_kept, _v, z_kept, Ninv = naive_fit(A[keep], lv[keep], 0.1)
    assert r.estimated_error == pytest.approx([-v[7] / (1 - (A @ np.linalg.inv(
        A.T @ A) @ A.T)[7, 7])], rel=1e-9)
    assert np.allclose(s.result.values, x_kept, rtol=1e-10)
    assert np.allclose(s.result.diagnostics.test_statistic, z_kept, rtol=1e-9)
    assert s.kept_groups.tolist() == keep.tolist()
    assert s.kept_observations.tolist() == keep.tolist()
    # its test against the final model: predicted misclosure w = a_7ᵀ x̂ − l_7
    w = A[7] @ x_kept - lv[7]
    z_pred = -w / np.sqrt(0.01 + A[7] @ Ninv @ A[7])
    assert r.final_test_statistic == pytest.approx(z_pred, rel=1e-9)
    # for a single blunder in a linear model the two coincide (leave-one-out identity)
    assert r.final_test_statistic == pytest.approx(r.test_statistic, rel=1e-9)
    assert s.iterations == 2 and s.stopped == "no group is rejected"


def test_two_blunders_removed_in_order_and_bounded() -> None:
    _t, A, lv = line(n=16, blunder_at=3, blunder=2.0)
    lv[11] -= 1.0
    cov = build_covariance(16, Groups(16), sigma=0.1)
    s = snoop_linear(A, lv, covariance=cov)
    assert [r.group for r in s.removed] == [3, 11]
    assert [r.iteration for r in s.removed] == [1, 2]
    assert s.max_removals == default_max_removals(16) == 4
    bounded = snoop_linear(A, lv, covariance=cov, max_removals=1)
    assert [r.group for r in bounded.removed] == [3]
    assert bounded.stopped == "max_removals (1) reached"
    assert bounded.result.diagnostics.outlier.any()
    none = snoop_linear(A, lv, covariance=cov, max_removals=0)
    assert none.removed == [] and np.allclose(
        none.result.values, adjust_linear(A, lv, covariance=cov).values)
    with pytest.raises(InvalidInput):
        snoop_linear(A, lv, covariance=cov, max_removals=-1)


def test_selection_by_p_value_across_dimensions() -> None:
    """A 2-D group and a scalar group both rejected: the smaller p-value goes first."""
    calls = []

    class Fake:  # minimal stand-in for an EstimationResult
        def __init__(self, keep):
            from engine.result import GroupDiagnostics, VarianceFactor
            k = len(keep)
            grp = Groups(sum(1 + (g == 0) for g in keep),
                         np.split(np.arange(sum(1 + (g == 0) for g in keep)),
                                  np.cumsum([1 + (g == 0) for g in keep])[:-1]))
            chi2 = {0: 30.0, 1: 25.0, 2: 1.0}
            p = {0: 3e-7, 1: 6e-7, 2: 0.3}     # group 0 (d = 2) has the larger χ² and smaller p
            arr = np.array
            self.diagnostics = GroupDiagnostics(
                groups=grp, residual=np.zeros(grp.n_obs), redundancy=np.ones(k),
                redundancy_min=np.ones(k), test_statistic=np.ones(k),
                chi2=arr([chi2[g] for g in keep]), p_value=arr([p[g] for g in keep]),
                estimated_error=np.zeros(grp.n_obs), mdb=np.ones(k), sensitivity=np.ones(k),
                sensitivity_of_interest=None, outlier=arr([p[g] < 1e-3 for g in keep]),
                available=np.ones(k, bool))
            self.variance_factor = VarianceFactor(1.0, 5, 5.0, None)
            self.fitted = np.zeros(grp.n_obs)
            self.parameters_of_interest = None
            self.summary = None

    def estimate(keep):
        calls.append(keep.tolist())
        return Fake(keep.tolist())

    s = data_snooping(estimate, 3, max_removals=5)
    assert [r.group for r in s.removed] == [0, 1]
    assert calls == [[0, 1, 2], [1, 2], [2]]


# -- refusals ---------------------------------------------------------------------------------
def test_linear_group_needed_for_a_parameter_is_untestable_and_kept() -> None:
    """x3 is observed only by the 2-D group {10, 11}. In the linear model removing a group
    leaves the parameters determined exactly when its R_ii is regular (a bias parameter per
    observation of the group is the same as removing it), and groups with singular R_ii are
    untestable (``available`` false) — so they are never rejected, never removed. Here the
    group's two observations even contradict each other; it is kept and its diagnostic says
    why it cannot be tested."""
    _t, A2, lv = line(n=10, blunder_at=None)
    A = np.zeros((12, 3))
    A[:10, :2] = A2
    A[10:, 2] = 1.0
    lv = np.r_[lv, 5.0, 5.0 + 2.0]
    lv[4] += 1.5
    groups = Groups(12, [[k] for k in range(10)] + [[10, 11]])
    cov = build_covariance(12, groups, sigma=0.1)
    names = ["a", "b", "c"]
    with pytest.raises(RankDeficient):
        adjust_linear(A[:10], lv[:10], covariance=build_covariance(10, Groups(10), sigma=0.1),
                      parameter_names=names)
    s = snoop_linear(A, lv, covariance=cov, groups=groups, parameter_names=names)
    assert [r.group for r in s.removed] == [4]
    d = s.result.diagnostics
    assert not d.available[-1] and "redundancy of this group is zero" in d.reasons[d.n_groups - 1]


def test_refusal_mechanism_names_the_group_and_the_engine_detail() -> None:
    """A rejected group whose re-estimate is rank deficient is kept and reported; the next
    rejected group is tried instead (stub estimator: removing group 0 loses parameter c)."""
    _t, A, lv = line(n=12, blunder_at=None)
    lv[0] += 2.0
    lv[5] += 1.5
    cov = build_covariance(12, Groups(12), sigma=0.1)

    def estimate(keep):
        if 0 not in keep:
            raise RankDeficient("parameter c cannot be determined", path=("design_matrix",))
        sub, grp = cov.subset(Groups(12), keep)
        return adjust_linear(A[keep], lv[keep], covariance=sub, groups=grp)

    s = data_snooping(estimate, 12, max_removals=3, groups=Groups(12))
    assert [f.group for f in s.refused] == [0]
    assert s.refused[0].reason == ("removing group 0 would leave the problem undetermined: "
                                   "parameter c cannot be determined")
    assert s.removed[0].group == 5 and s.removed[0].iteration == 1
    assert s.refused[0].iteration == 1       # 0 was tried first (smaller p), then 5
    assert 0 in s.kept_groups and 0 not in [r.group for r in s.removed]
    once = data_snooping(estimate, 12, max_removals=1)
    assert [r.group for r in once.removed] == [5] and len(once.refused) == 1


def test_refused_when_removal_leaves_no_redundancy() -> None:
    A = [[1.0, 0.0], [1.0, 1.0], [1.0, 2.0]]
    lv = [0.0, 1.0, 5.0]
    cov = build_covariance(3, Groups(3), sigma=0.1)
    s = snoop_linear(A, lv, covariance=cov, max_removals=2)
    assert s.removed == []
    assert len(s.refused) >= 1
    assert all("no redundancy" in f.reason for f in s.refused)


# -- Monte Carlo ------------------------------------------------------------------------------
MC_N = 20
MC_T = np.linspace(-1.0, 1.0, MC_N)
MC_A = np.c_[np.ones(MC_N), MC_T, MC_T ** 2]
MC_COV = build_covariance(MC_N, Groups(MC_N), sigma=1.0)


@pytest.mark.parametrize("alpha", [0.01, 0.05])
def test_monte_carlo_blunder_of_size_mdb_found_with_power_beta0(alpha: float) -> None:
    """A blunder of the reported MDB of observation 12 is removed in about β0 = 80 % of the
    samples (measured: 79 % at α = 0.01 and 0.05, K = 300)."""
    opts = TestOptions(alpha=alpha)
    i = 12
    mdb = adjust_linear(MC_A, np.zeros(MC_N), covariance=MC_COV,
                        options=opts).diagnostics.mdb[i]
    rng = np.random.default_rng(7)
    found = []
    for _ in range(300):
        lv = rng.normal(0.0, 1.0, MC_N)
        lv[i] += mdb
        s = snoop_linear(MC_A, lv, covariance=MC_COV, options=opts)
        found.append(i in [r.group for r in s.removed])
    check = binomial_test("blunder of size MDB removed", np.array(found), 0.8)
    assert check.accepted, str(check)


def test_monte_carlo_good_data_removed_at_about_alpha() -> None:
    """Without a blunder, good observations are removed at about the per-test α = 0.01
    (measured: 0.0088 per observation, K = 300, N = 20). It cannot exceed α much: the first
    round rejects each observation with probability exactly α, and each later round tests the
    others against a model fitted to fewer (good) observations, one removal per round."""
    opts = TestOptions(alpha=0.01)
    rng = np.random.default_rng(11)
    removed = np.zeros((300, MC_N), dtype=bool)
    for k in range(300):
        s = snoop_linear(MC_A, rng.normal(0.0, 1.0, MC_N), covariance=MC_COV, options=opts)
        removed[k, [r.group for r in s.removed]] = True
    check = binomial_test("good observations removed", removed, 0.01)
    assert check.accepted, str(check)


# -- explicit formulas ------------------------------------------------------------------------
def test_explicit_formula_snooping_matches_linear_and_moves_groups_together() -> None:
    t, A, lv = line()
    cov = build_covariance(12, Groups(12), sigma=0.1)
    s = snoop_explicit("a + b*t", {"t": t.tolist()}, lv.tolist(), {"a": 0.0, "b": 0.0},
                       covariance=cov)
    ref = snoop_linear(A, lv, covariance=cov)
    assert [r.group for r in s.removed] == [7]
    assert s.removed[0].test_statistic == pytest.approx(ref.removed[0].test_statistic, rel=1e-6)
    assert np.allclose(s.result.values, ref.result.values, rtol=1e-7)
    # pairs of observations as groups: the pair with the blunder leaves as a whole
    groups = Groups(12, [[2 * k, 2 * k + 1] for k in range(6)])
    cov = build_covariance(12, groups, sigma=0.1)
    s = snoop_explicit("a + b*t", {"t": t.tolist()}, lv.tolist(), {"a": 0.0, "b": 0.0},
                       covariance=cov, groups=groups)
    assert [r.group for r in s.removed] == [3]
    assert s.removed[0].indices == [6, 7]
    keep = np.delete(np.arange(12), [6, 7])
    assert np.allclose(s.result.values, naive_fit(A[keep], lv[keep], 0.1)[0], rtol=1e-7)
    assert s.kept_observations.tolist() == keep.tolist()


def test_explicit_nonlinear_removed_group_tested_against_final_model() -> None:
    """Exponential decay with a blunder: the removed observation's predicted misclosure
    w = f(x̂; t_7) − l_7 with D(w) = σ² + J Σ_x̂x̂ Jᵀ, J by central differences (independent of
    the engine's symbolic derivative)."""
    rng = np.random.default_rng(4)
    t = np.linspace(0.0, 4.0, 15)

    def f(x, tt):
        return x[0] * np.exp(-x[1] * tt)

    lv = f([5.0, 0.7], t) + rng.normal(0, 0.02, t.size)
    lv[9] += 0.4
    cov = build_covariance(15, Groups(15), sigma=0.02)
    s = snoop_explicit("a*exp(-b*t)", {"t": t.tolist()}, lv.tolist(), {"a": 4.0, "b": 0.5},
                       covariance=cov)
    assert [r.group for r in s.removed] == [9]
    x = s.result.values
    h = 1e-6
    J = np.array([(f(x + h * e, t[9]) - f(x - h * e, t[9])) / (2 * h) for e in np.eye(2)])
    w = f(x, t[9]) - lv[9]
    z = -w / np.sqrt(0.02 ** 2 + J @ s.result.covariance_theoretical @ J)
    r = s.removed[0]
    assert r.final_test_statistic == pytest.approx(z, rel=1e-6)
    assert r.final_p_value == pytest.approx(2 * stats.norm.sf(abs(z)), rel=1e-6)


# -- HTTP -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings()))


def test_api_linear_snooping_maps_back_to_original_indices(client: TestClient) -> None:
    _t, A, lv = line()
    body = {"design_matrix": A.tolist(), "observations": lv.tolist(),
            "covariance": {"sigma": 0.1}, "options": {"outliers": "snooping"}}
    doc = ok(client.post("/v1/adjust/linear", json=body))
    out = doc["outliers"]
    assert out["method"] == "snooping" and out["iterations"] == 2 and out["max_removals"] == 3
    (rem,) = out["removed"]
    _x, _v, z, _ = naive_fit(A, lv, 0.1)
    assert rem["group"] == 7 and rem["indices"] == [7] and rem["iteration"] == 1
    assert rem["test_statistic"] == pytest.approx(z[7], rel=1e-9)
    assert out["refused"] == []
    keep = [k for k in range(12) if k != 7]
    assert out["kept_indices"] == keep
    assert [d["group"] for d in doc["diagnostics"]] == keep
    assert [d["indices"] for d in doc["diagnostics"]] == [[k] for k in keep]
    x_kept, v_kept, z_kept, _ = naive_fit(A[keep], lv[keep], 0.1)
    assert np.allclose(doc["parameters"]["values"], x_kept)
    assert np.allclose(doc["residuals"], v_kept) and len(doc["fitted"]) == 11
    assert np.allclose([d["test_statistic"] for d in doc["diagnostics"]], z_kept)
    at = doc["summary"]["max_test_statistic"]["at"]
    assert at == keep[int(np.argmax(np.abs(z_kept)))]
    # without the option: unchanged v1 response, no `outliers`
    body["options"] = {}
    plain = ok(client.post("/v1/adjust/linear", json=body))
    assert "outliers" not in plain and len(plain["diagnostics"]) == 12


def test_api_linear_snooping_with_groups(client: TestClient) -> None:
    _t, A2, lv = line(n=10, blunder_at=None)
    A = np.zeros((12, 3))
    A[:10, :2] = A2
    A[10:, 2] = 1.0
    lv = np.r_[lv, 5.0, 5.1]
    lv[4] += 1.5
    groups = [[k] for k in range(9)] + [[9, 11, 10]]
    body = {"design_matrix": A.tolist(), "observations": lv.tolist(), "groups": groups,
            "covariance": {"sigma": 0.1}, "parameter_names": ["a", "b", "c"],
            "options": {"outliers": "snooping", "max_removals": 3}}
    doc = ok(client.post("/v1/adjust/linear", json=body))
    out = doc["outliers"]
    assert [r["group"] for r in out["removed"]] == [4] and out["max_removals"] == 3
    assert doc["diagnostics"][-1]["group"] == 9
    assert doc["diagnostics"][-1]["indices"] == [9, 11, 10]
    assert out["kept_indices"] == [0, 1, 2, 3, 5, 6, 7, 8, 9, 10, 11]
    assert len(doc["residuals"]) == 11


def test_api_catalog_refuses_removal_that_leaves_collinear_points(client: TestClient) -> None:
    """Six collinear points and one 0.05 off the line: the circle through them is rejected at
    the off point, but without it the radius (curvature) is undetermined — refused."""
    P = [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0], [5, 0], [2.5, 0.05]]
    doc = ok(client.post("/v1/fit/circle2d", json={
        "points": P, "covariance": {"sigma": 0.01},
        "options": {"outliers": "snooping", "max_removals": 3}}))
    out = doc["outliers"]
    assert out["removed"] == []
    (ref,) = out["refused"]
    assert ref["group"] == 6 and "collinear" in ref["reason"]
    assert ref["reason"].startswith("removing group 6 would leave the problem undetermined")
    assert out["stopped"] == "every rejected group is needed to determine the problem"


def test_api_expression_snooping(client: TestClient) -> None:
    t, A, lv = line()
    body = {"model": "a + b*t", "variables": {"t": t.tolist()}, "observations": lv.tolist(),
            "parameters": {"a": 0, "b": 0}, "covariance": {"sigma": 0.1},
            "options": {"outliers": "snooping", "alpha": 0.01}}
    doc = ok(client.post("/v1/fit/expression", json=body))
    assert [r["group"] for r in doc["outliers"]["removed"]] == [7]
    keep = [k for k in range(12) if k != 7]
    assert [d["indices"] for d in doc["diagnostics"]] == [[k] for k in keep]
    assert np.allclose(doc["parameters"]["values"], naive_fit(A[keep], lv[keep], 0.1)[0])
    bad = dict(body, options={"outliers": "ransac"})
    assert client.post("/v1/fit/expression", json=bad).status_code == 422


def test_api_implicit_snooping_matches_refit_without_the_blunder(client: TestClient) -> None:
    """Implicit formula (circle as a constraint): the planted blunder at point 5 is removed,
    the kept estimate equals an independent fit of the other points, and the diagnostics
    name the kept points' constraints."""
    rng = np.random.default_rng(1)
    phi = np.linspace(0.0, 5.0, 20)
    x = 1 + 3 * np.cos(phi) + rng.normal(0, 0.01, 20)
    y = -2 + 3 * np.sin(phi) + rng.normal(0, 0.01, 20)
    x[5] += 0.3
    body = {"constraint": "(x-a)**2 + (y-b)**2 - r**2",
            "observed": {"x": x.tolist(), "y": y.tolist()},
            "parameters": {"a": 0, "b": 0, "r": 2}, "covariance": {"sigma": 0.01},
            "options": {"outliers": "snooping"}}
    doc = ok(client.post("/v1/fit/expression", json=body))
    out = doc["outliers"]
    assert [r["group"] for r in out["removed"]] == [5] and out["removed"][0]["indices"] == [5]
    keep = [k for k in range(20) if k != 5]
    assert [d["indices"] for d in doc["diagnostics"]] == [[k] for k in keep]
    assert out["kept_indices"] == [c for k in keep for c in (2 * k, 2 * k + 1)]
    ref = ok(client.post("/v1/fit/expression", json={
        **body, "observed": {"x": x[keep].tolist(), "y": y[keep].tolist()}, "options": None}))
    assert np.allclose(doc["parameters"]["values"], ref["parameters"]["values"], atol=1e-9)
    assert np.allclose(doc["covariance"]["theoretical"], ref["covariance"]["theoretical"],
                       rtol=1e-6)


def test_api_a_strategy_not_offered_is_refused_naming_it(client: TestClient) -> None:
    # intersection2d goes through the dispatcher (snooping offered) but has no RANSAC
    body = dict(INTERSECTION_EXAMPLE, options={"ransac": {"seed": 1}})
    r = client.post("/v1/fit/intersection2d", json=body)
    assert r.status_code == 422 and r.json()["errors"][0]["path"] == "options.ransac"
    body = dict(INTERSECTION_EXAMPLE, options={"outliers": "snooping"})
    assert "outliers" in ok(client.post("/v1/fit/intersection2d", json=body))


@pytest.mark.parametrize("endpoint", ["circle2d", "ellipse2d"])
def test_api_catalog_circle_snooping(client: TestClient, endpoint: str) -> None:
    rng = np.random.default_rng(2)
    phi = np.linspace(0.0, 5.0, 15)
    P = np.c_[2 + 3 * np.cos(phi), -1 + 3 * np.sin(phi)] + rng.normal(0, 0.01, (15, 2))
    P[4] += [0.3, 0.2]
    body = {"points": P.tolist(), "covariance": {"sigma": 0.01},
            "options": {"outliers": "snooping"}}
    doc = ok(client.post(f"/v1/fit/{endpoint}", json=body))
    out = doc["outliers"]
    assert [r["group"] for r in out["removed"]] == [4]
    keep = [k for k in range(15) if k != 4]
    assert [d["group"] for d in doc["diagnostics"]] == keep
    assert out["kept_indices"] == [c for k in keep for c in (2 * k, 2 * k + 1)]
    ref = ok(client.post(f"/v1/fit/{endpoint}", json={"points": P[keep].tolist(),
                                                      "covariance": {"sigma": 0.01}}))
    assert np.allclose(doc["parameters"]["values"], ref["parameters"]["values"], atol=1e-9)
    assert "geometry" in doc


@pytest.mark.parametrize("endpoint", ["plane3d", "sphere3d", "line2d"])
def test_api_catalog_other_models_snooping(client: TestClient, endpoint: str) -> None:
    rng = np.random.default_rng(5)
    if endpoint == "line2d":
        t = np.linspace(0, 5, 12)
        P = np.c_[t, 0.5 * t + 1] + rng.normal(0, 0.01, (12, 2))
        P[6, 1] += 0.5
        bad = 6
    elif endpoint == "plane3d":
        P = np.c_[rng.normal(0, 1, (12, 2)), 0.01 * rng.normal(size=12)]
        P[3, 2] += 1.0
        bad = 3
    else:
        u = rng.normal(size=(14, 3))
        P = 2.0 * u / np.linalg.norm(u, axis=1)[:, None] + rng.normal(0, 0.01, (14, 3))
        P[3] *= 1.2
        bad = 3
    doc = ok(client.post(f"/v1/fit/{endpoint}", json={
        "points": P.tolist(), "covariance": {"sigma": 0.01},
        "options": {"outliers": "snooping"}}))
    assert [r["group"] for r in doc["outliers"]["removed"]] == [bad]
    assert bad not in [d["group"] for d in doc["diagnostics"]]

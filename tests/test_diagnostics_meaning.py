"""What the self-diagnosis numbers mean, checked against independent dense numpy:

- `influence` (δ0·μ) is the largest shift of any function of the parameters, in units of its
  standard deviation, caused by planting an error of MDB size (ratio 1);
- with a full covariance matrix the general definitions of docs/reading-the-self-diagnosis.md
  (w = Σ⁻¹v, D(w), the decorrelated redundancy, R = Σ_vv W) are what the API answers;
- `summary.conditioning` is the condition number of the column-scaled normal equations, and a
  rank defect says whether it is structural or numerical;
- arg-max ties go to the lowest group."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import linalg, stats

from app.main import create_app
from app.settings import Settings
from engine.diagnostics import _extreme
from engine.sparse.factor import SparseNormalFactor
from engine.stats import delta0_for
from tests.api import docs_request

DOCS = Path(__file__).resolve().parents[1] / "docs"
DELTA0 = delta0_for(0.001, 0.8)


@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings()))


def _post(client, body, status=200):
    r = client.post("/v1/adjust/linear", json=body)
    assert r.status_code == status, r.text[:400]
    return r.json()


def _dense(A, Sigma):
    """W, N, N⁻¹ and D(w) = W − W A N⁻¹ Aᵀ W (w = W v)."""
    W = np.linalg.inv(Sigma)
    N = A.T @ W @ A
    Ninv = np.linalg.inv(N)
    Sww = W - W @ A @ Ninv @ A.T @ W
    return W, N, Ninv, Sww


# -- influence = δ0·μ: the worst shift of a parameter function by an MDB-sized error ---------

def test_influence_of_a_scalar_is_the_shift_an_mdb_sized_error_causes(client):
    body = docs_request("reading-the-self-diagnosis.md", "correlated")
    body = {**body, "parameters_of_interest": ["slope"]}
    A, lv = np.array(body["design_matrix"], float), np.array(body["observations"], float)
    Sigma = np.array(body["covariance"]["matrix"], float)
    W, N, Ninv, Sww = _dense(A, Sigma)
    base = _post(client, body)
    x0 = np.array(base["parameters"]["values"])
    for i, g in enumerate(base["diagnostics"]):
        mdb = DELTA0 / np.sqrt(Sww[i, i])                    # non-centrality δ0²
        assert g["mdb"] == pytest.approx(mdb, rel=1e-9)
        planted = lv.copy()
        planted[i] += mdb
        dx = np.array(_post(client, {**body, "observations": planted.tolist()})
                      ["parameters"]["values"]) - x0
        assert dx == pytest.approx(Ninv @ A.T @ W[:, i] * mdb, rel=1e-7, abs=1e-12)
        worst = np.sqrt(dx @ N @ dx)          # max_f |fᵀΔx| / sqrt(fᵀ N⁻¹ f), at f = N Δx
        f = N @ dx
        assert abs(f @ dx) / np.sqrt(f @ Ninv @ f) == pytest.approx(worst, rel=1e-9)
        assert g["influence"] / worst == pytest.approx(1.0, rel=1e-7)
        assert g["influence"] == pytest.approx(DELTA0 * g["sensitivity"], rel=1e-12)
        # the slope alone (the intercept as nuisance): |Δslope| / σ_slope
        assert g["influence_of_interest"] / (abs(dx[1]) / np.sqrt(Ninv[1, 1])) == \
            pytest.approx(1.0, rel=1e-7)
    top = max(range(len(base["diagnostics"])),
              key=lambda k: base["diagnostics"][k]["influence"])
    m = base["summary"]["max_influence"]
    assert m["at"] == top
    assert m["value"] == pytest.approx(base["diagnostics"][top]["influence"], rel=1e-12)
    assert m["threshold"] == pytest.approx(10 * DELTA0, rel=1e-9)


def test_influence_of_a_point_is_the_worst_shift_over_error_directions(client):
    rng = np.random.default_rng(8)
    src = rng.uniform(-10, 10, (6, 2))
    A = np.vstack([[[x, -y, 1.0, 0.0], [y, x, 0.0, 1.0]] for x, y in src])
    blocks = [[[0.04, 0.015], [0.015, 0.02]], [[0.01, 0.0], [0.0, 0.09]]] * 3
    Sigma = linalg.block_diag(*map(np.array, blocks))
    lv = A @ [1.1, 0.2, 3.0, -2.0] + np.linalg.cholesky(Sigma) @ rng.standard_normal(12)
    groups = [[2 * k, 2 * k + 1] for k in range(6)]
    body = {"design_matrix": A.tolist(), "observations": lv.tolist(),
            "covariance": {"blocks": blocks}, "groups": groups}
    W, N, Ninv, Sww = _dense(A, Sigma)
    base = _post(client, body)
    x0 = np.array(base["parameters"]["values"])
    for k, g in enumerate(base["diagnostics"]):
        H = np.zeros((12, 2))
        H[groups[k], [0, 1]] = 1.0
        M = H.T @ Sww @ H                                    # D(w_k)
        G = Ninv @ A.T @ W @ H                               # Δx per unit error ∇
        _, U = linalg.eigh(G.T @ N @ G, M)                   # worst direction: largest λ
        nabla = DELTA0 * U[:, -1] / np.sqrt(U[:, -1] @ M @ U[:, -1])    # ∇ᵀM∇ = δ0²
        planted = lv + H @ nabla
        dx = np.array(_post(client, {**body, "observations": planted.tolist()})
                      ["parameters"]["values"]) - x0
        worst = np.sqrt(dx @ N @ dx)
        assert g["influence"] / worst == pytest.approx(1.0, rel=1e-7)
        for angle in np.linspace(0, np.pi, 7):               # no direction does more
            u = np.array([np.cos(angle), np.sin(angle)])
            u *= DELTA0 / np.sqrt(u @ M @ u)
            assert np.sqrt(u @ G.T @ N @ G @ u) <= g["influence"] * (1 + 1e-9)


# -- correlated observations: the docs' general definitions are what the API answers ----------

def test_correlated_observations_follow_the_documented_general_forms(client):
    body = docs_request("reading-the-self-diagnosis.md", "correlated")
    A, lv = np.array(body["design_matrix"], float), np.array(body["observations"], float)
    Sigma = np.array(body["covariance"]["matrix"], float)
    W, _, Ninv, Sww = _dense(A, Sigma)
    x = Ninv @ A.T @ W @ lv
    v = A @ x - lv
    w = W @ v
    R = np.eye(len(lv)) - A @ Ninv @ A.T @ W                 # = Σ_vv W
    Svv = Sigma - A @ Ninv @ A.T
    assert np.allclose(R, Svv @ W, rtol=0, atol=1e-12)
    sigma_bar = 1 / np.sqrt(np.diag(W))                      # σ of l_i given the others
    r_bar = np.diag(Sww) / np.diag(W)                        # decorrelated redundancy
    v_bar = w / np.diag(W)
    doc = _post(client, body)
    d = doc["diagnostics"]
    col = {k: np.array([g[k] for g in d]) for k in d[0] if k not in ("indices", "reason")}
    assert col["residual"] == pytest.approx(v, rel=1e-9)
    assert col["redundancy_number"] == pytest.approx(np.diag(R), rel=1e-9)
    assert col["redundancy_number"].sum() == pytest.approx(len(lv) - 2, rel=1e-12)
    assert col["redundancy_number"].max() > 1          # the example shows the case the docs explain
    assert col["redundancy_number_min"] == pytest.approx(r_bar, rel=1e-9)
    assert np.all((r_bar >= 0) & (r_bar <= 1))
    z = -w / np.sqrt(np.diag(Sww))
    assert col["test_statistic"] == pytest.approx(z, rel=1e-9)
    assert z == pytest.approx(-v_bar / (sigma_bar * np.sqrt(r_bar)), rel=1e-12)
    assert col["estimated_error"] == pytest.approx(-v_bar / r_bar, rel=1e-9)
    assert col["mdb"] == pytest.approx(DELTA0 * sigma_bar / np.sqrt(r_bar), rel=1e-9)
    assert col["sensitivity"] == pytest.approx(np.sqrt((1 - r_bar) / r_bar), rel=1e-9)
    # the uncorrelated formulas (σ_i, r_i = R_ii) would not give these numbers
    naive_z = -v / (np.sqrt(np.diag(Sigma)) * np.sqrt(np.abs(np.diag(R))))
    assert np.max(np.abs(naive_z - z)) > 0.5


# -- conditioning and rank ---------------------------------------------------------------------

def _scaled_condition(A):
    s = np.linalg.svd(A / np.linalg.norm(A, axis=0), compute_uv=False)
    return (s[0] / s[-1]) ** 2


def test_conditioning_is_that_of_the_column_scaled_normal_equations(client):
    t = np.linspace(0, 10, 30)
    lv = (1 + 0.3 * t - 0.01 * t ** 3 + 0.01 * np.sin(7 * t)).tolist()
    good = _post(client, {"design_matrix": np.vander(t, 2, increasing=True).tolist(),
                          "observations": lv, "covariance": {"sigma": 0.05}})
    c = good["summary"]["conditioning"]
    assert c["value"] == pytest.approx(_scaled_condition(np.vander(t, 2, increasing=True)),
                                       rel=1e-8)
    assert c["digits_lost"] == pytest.approx(np.log10(c["value"]), rel=1e-12)
    assert c["acceptable"] is True
    assert not any("condition number" in m for m in good["summary"]["messages"])
    A = np.vander(t, 7, increasing=True)                     # raw monomials up to t⁶
    bad = _post(client, {"design_matrix": A.tolist(), "observations": lv,
                         "covariance": {"sigma": 0.05}})
    c = bad["summary"]["conditioning"]
    assert c["value"] == pytest.approx(_scaled_condition(A), rel=1e-6)
    assert c["digits_lost"] > 8 and c["acceptable"] is False
    assert any("condition number" in m for m in bad["summary"]["messages"])


def _nearly_collinear(eps):
    t = np.linspace(0, 1, 12)
    u = np.cos(5 * t)
    return np.column_stack([np.ones(12), t, t + eps * u])


def test_a_design_of_condition_1e10_answers_with_a_note(client):
    A = _nearly_collinear(1e-9)
    kappa = np.sqrt(_scaled_condition(A))
    assert 1e9 < kappa < 1e11
    doc = _post(client, {"design_matrix": A.tolist(), "observations": np.cos(A[:, 1]).tolist()})
    assert doc["summary"]["conditioning"]["value"] == pytest.approx(kappa ** 2, rel=1e-4)
    assert any("condition number" in m for m in doc["summary"]["messages"])


def test_rank_defects_say_whether_they_are_structural_or_numerical(client):
    y = np.cos(np.linspace(0, 1, 12)).tolist()
    A = _nearly_collinear(1e-12)
    kappa = np.sqrt(_scaled_condition(A))
    assert 1e11 < kappa < 1e13
    num = _post(client, {"design_matrix": A.tolist(), "observations": y}, status=422)
    assert num["code"] == "rank_deficient" and num["defect"] == "numerical"
    assert num["condition_number"] == pytest.approx(kappa, rel=1e-2)
    assert "cannot be resolved in double precision" in num["detail"]
    assert "do not determine" not in num["detail"]
    A = _nearly_collinear(0.0)
    exact = _post(client, {"design_matrix": A.tolist(), "observations": y}, status=422)
    assert exact["defect"] == "structural"
    assert "do not determine" in exact["detail"]


def test_sparse_factor_condition_matches_the_dense_eigenvalues():
    import scipy.sparse as sp
    rng = np.random.default_rng(2)
    u = 240
    rows = [np.eye(u)[j] - np.eye(u)[(j + 1) % u] * rng.uniform(0.5, 2) for j in range(u)]
    A = np.vstack([*rows, np.eye(u)[: u // 3] * 1e-2, rng.standard_normal((20, u))])
    f = SparseNormalFactor(sp.csr_matrix(A), [f"p{j}" for j in range(u)])
    assert f.normal_condition == pytest.approx(_scaled_condition(A), rel=1e-2)


# -- ties ------------------------------------------------------------------------------------

def test_ties_go_to_the_lowest_group():
    z = np.array([1.0, -3.0, 3.0 * (1 + 1e-12), 2.0, 3.0])
    assert _extreme(z, largest=True, threshold=None, absolute=True).at == 1
    assert _extreme(z[::-1], largest=True, threshold=None, absolute=True).at == 0
    r = np.array([0.5, 0.2 * (1 + 1e-11), 0.2, 0.7])
    assert _extreme(r, largest=False, threshold=0.1, acceptable_if_below=False).at == 1
    # a real difference is not a tie
    assert _extreme(np.array([3.0, 3.0 * (1 + 1e-6)]), largest=True, threshold=None).at == 1


# -- options ---------------------------------------------------------------------------------

def test_every_test_options_schema_has_alpha_familywise(client):
    schemas = client.app.openapi()["components"]["schemas"]
    with_levels = [n for n, s in schemas.items()
                   if {"alpha", "beta0", "delta0"} <= set(s.get("properties", {}))]
    assert {"TestOptions", "EstimationOptions", "NetworkOptions"} <= set(with_levels)
    assert all("alpha_familywise" in schemas[n]["properties"] for n in with_levels)


def test_alpha_familywise_sets_the_familywise_threshold(client):
    body = docs_request("reading-the-self-diagnosis.md", "correlated")
    for a in (0.05, 0.001):
        s = _post(client, {**body, "options": {"alpha_familywise": a}})["summary"]
        assert s["max_test_statistic"]["threshold_familywise"] == pytest.approx(
            stats.norm.isf((1 - (1 - a) ** (1 / 6)) / 2), rel=1e-9)
    bad = _post(client, {**body, "options": {"alpha_familywise": 1.5}}, status=422)
    assert "alpha_familywise" in json.dumps(bad)


def test_sparse_rank_defects_say_whether_they_are_structural_or_numerical():
    import scipy.sparse as sp

    from engine.errors import RankDeficient
    u = 300
    chain = sp.diags([np.ones(u - 1), -np.ones(u - 1)], [0, 1], shape=(u - 1, u))
    differences = sp.vstack([chain, 2.0 * chain])          # only differences: the sum is free
    anchor = sp.csr_matrix(np.r_[1e-5, np.zeros(u - 1)][None, :])    # too weak to resolve it
    names = [f"p{j}" for j in range(u)]
    with pytest.raises(RankDeficient) as exact:
        SparseNormalFactor(differences, names)
    assert exact.value.extra["defect"] == "structural"
    assert "do not determine" in exact.value.detail
    with pytest.raises(RankDeficient) as weak:
        SparseNormalFactor(sp.vstack([differences, anchor]), names)
    assert weak.value.extra["defect"] == "numerical"
    assert "cannot be resolved in double precision" in weak.value.detail

"""POST /v1/adjust/linear through HTTP: the seed ch. 6.3 regression, covariance forms, groups,
parameters of interest and zero redundancy, against independent dense numpy computations."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from schemas.result import EstimationResponse
from tests.api import strict_json

T = [-1.0, 1.0, 2.0, 14.0]
Y = [0.1271, 1.8932, 3.0604, 10.9139]
DESIGN = [[1.0, t] for t in T]
SEED = {"design_matrix": DESIGN, "observations": Y, "covariance": {"sigma": 0.5},
        "options": {"delta0": 4}}


@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings()))


@pytest.fixture(scope="module")
def seed(client: TestClient) -> dict:
    r = client.post("/v1/adjust/linear", json=SEED)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/json"
    return strict_json(r)


def naive(A, l, Sigma):
    """Dense textbook oracle: R = I − A (AᵀWA)⁻¹ AᵀW."""
    A, l, Sigma = np.asarray(A, float), np.asarray(l, float), np.asarray(Sigma, float)
    W = np.linalg.inv(Sigma)
    Ninv = np.linalg.inv(A.T @ W @ A)
    x = Ninv @ A.T @ W @ l
    v = A @ x - l
    Svv = Sigma - A @ Ninv @ A.T
    R = Svv @ W
    return x, v, Ninv, Svv, R, W


# -- seed ch. 6.3 ------------------------------------------------------------------------------
def test_seed_estimates_and_covariance(seed: dict) -> None:
    p = seed["parameters"]
    assert p["names"] == ["x1", "x2"]
    assert p["values"] == pytest.approx([1.19566, 0.70075], abs=1e-4)
    cov = np.array(seed["covariance"]["theoretical"])
    np.testing.assert_allclose(cov, [[0.091486, -0.0072464], [-0.0072464, 0.0018116]],
                               rtol=1e-4)
    assert p["std"] == pytest.approx(np.sqrt(np.diag(cov)).tolist(), rel=1e-12)


def test_seed_both_standard_deviations(seed: dict) -> None:
    vf = seed["variance_factor"]
    assert vf["estimate"] == pytest.approx(0.716795, rel=1e-5)
    assert vf["redundancy"] == 2
    p = seed["parameters"]
    expected = np.array(p["std"]) * np.sqrt(0.716795)
    np.testing.assert_allclose(p["std_empirical"], expected, rtol=1e-5)
    np.testing.assert_allclose(seed["covariance"]["empirical"],
                               np.array(seed["covariance"]["theoretical"]) * vf["estimate"],
                               rtol=1e-12)


def test_seed_variance_factor_test(seed: dict) -> None:
    test = seed["variance_factor"]["test"]
    assert test["distribution"] == "F(2, inf)"
    assert test["accepted"] is True
    assert test["alpha"] == 0.001
    # chi2(2) quantiles at 0.0005 / 0.9995, divided by R = 2
    assert test["lower"] == pytest.approx(-np.log1p(-0.0005), rel=1e-9)
    assert test["upper"] == pytest.approx(-np.log(0.0005), rel=1e-9)
    assert test["lower"] < test["statistic"] < test["upper"]


def test_seed_diagnostics(seed: dict) -> None:
    d = seed["diagnostics"]
    assert [g["group"] for g in d] == [0, 1, 2, 3]
    assert [g["indices"] for g in d] == [[0], [1], [2], [3]]

    def col(k):
        return [g[k] for g in d]

    assert col("redundancy_number") == pytest.approx([0.56884, 0.68478, 0.72101, 0.025362],
                                                  rel=1e-4)
    assert col("redundancy_number_min") == pytest.approx(col("redundancy_number"), rel=1e-12)
    assert sum(col("redundancy_number")) == pytest.approx(2.0, abs=1e-12)
    assert col("test_statistic") == pytest.approx([-0.97536, -0.0077550, 1.0911, -1.1582],
                                                  rel=1e-4)
    assert col("estimated_error") == pytest.approx([-0.64660, -0.0046857, 0.64249, -3.6361],
                                                   rel=1e-4)
    assert col("mdb") == pytest.approx([2.6518, 2.4169, 2.3554, 12.558], rel=1e-4)
    assert col("sensitivity") == pytest.approx([0.87061, 0.67847, 0.62204, 6.1991], rel=1e-4)
    # v = fitted − observed, and z = −v/σ_v
    v = np.array(seed["fitted"]) - np.array(Y)
    np.testing.assert_allclose(seed["residuals"], v, atol=1e-12)
    np.testing.assert_allclose(col("residual"), v, atol=1e-12)
    r = np.array(col("redundancy_number"))
    np.testing.assert_allclose(col("test_statistic"), -v / (0.5 * np.sqrt(r)), rtol=1e-9)
    assert col("outlier") == [False] * 4
    assert col("available") == [True] * 4
    assert col("reason") == [None] * 4
    assert all("sensitivity_of_interest" not in g for g in d)
    # two-sided p-value of z
    from scipy import stats
    np.testing.assert_allclose(col("p_value"),
                               2 * stats.norm.sf(np.abs(col("test_statistic"))), rtol=1e-9)


def test_seed_summary(seed: dict) -> None:
    s = seed["summary"]
    assert s["verdict"] == "weak"
    mr = s["min_redundancy_number"]
    assert mr["at"] == 3
    assert mr["acceptable"] is False
    assert mr["threshold"] == 0.1
    assert mr["value"] == pytest.approx(0.025362, rel=1e-4)
    assert s["max_mdb"]["at"] == 3 and s["max_mdb"]["value"] == pytest.approx(12.558, rel=1e-4)
    assert s["max_sensitivity"]["at"] == 3
    assert s["max_sensitivity"]["acceptable"] is True
    assert s["max_test_statistic"]["value"] == pytest.approx(1.1582, rel=1e-4)
    assert s["max_test_statistic"]["at"] == 3
    assert s["max_residual"]["at"] == 2
    assert s["max_sensitivity_of_interest"] is None
    assert any("group 3" in m for m in s["messages"])
    assert seed["convergence"] is None


def test_seed_test_levels(seed: dict) -> None:
    from scipy import stats
    lv = seed["test_levels"]
    assert lv["delta0"] == 4.0
    alpha = lv["alpha_by_dimension"]["1"]
    crit = lv["critical_values"]["1"]
    assert crit == pytest.approx(stats.chi2.isf(alpha, 1), rel=1e-9)
    # power 0.8 at delta0 = 4 (B-method)
    assert stats.ncx2.sf(crit, 1, 16.0) == pytest.approx(0.8, abs=1e-8)


def test_seed_matches_response_schema(seed: dict) -> None:
    model = EstimationResponse.model_validate(seed)
    assert model.parameters.values == seed["parameters"]["values"]
    assert model.summary.verdict == "weak"


def test_default_delta0_is_4_13(client: TestClient) -> None:
    body = {k: v for k, v in SEED.items() if k != "options"}
    out = strict_json(client.post("/v1/adjust/linear", json=body))
    assert out["test_levels"]["delta0"] == pytest.approx(4.13, abs=0.005)
    assert out["test_levels"]["alpha_by_dimension"]["1"] == 0.001
    # MDB scales with delta0: δ0 σ / √r
    r = np.array([g["redundancy_number"] for g in out["diagnostics"]])
    np.testing.assert_allclose([g["mdb"] for g in out["diagnostics"]],
                               out["test_levels"]["delta0"] * 0.5 / np.sqrt(r), rtol=1e-9)


# -- covariance forms, constant, names ---------------------------------------------------------
@pytest.mark.parametrize("covariance, groups", [
    ({"sigmas": [0.5, 0.5, 0.5, 0.5]}, None),
    ({"matrix": (0.25 * np.eye(4)).tolist()}, None),
    ({"blocks": [[[0.25]], [[0.25]], [[0.25]], [[0.25]]]}, None),
    ({"blocks": [[[0.25]], [[0.25]], [[0.25]], [[0.25]]]}, [[0], [1], [2], [3]]),
])
def test_covariance_forms_agree(client: TestClient, seed: dict, covariance, groups) -> None:
    body = {**SEED, "covariance": covariance}
    if groups is not None:
        body["groups"] = groups
    out = strict_json(client.post("/v1/adjust/linear", json=body))
    np.testing.assert_allclose(out["parameters"]["values"], seed["parameters"]["values"],
                               rtol=1e-12)
    np.testing.assert_allclose(out["covariance"]["theoretical"],
                               seed["covariance"]["theoretical"], rtol=1e-10)
    np.testing.assert_allclose([g["mdb"] for g in out["diagnostics"]],
                               [g["mdb"] for g in seed["diagnostics"]], rtol=1e-10)


def test_default_sigma_is_one(client: TestClient) -> None:
    body = {k: v for k, v in SEED.items() if k != "covariance"}
    out = strict_json(client.post("/v1/adjust/linear", json=body))
    _x, _v, Ninv, *_ = naive(DESIGN, Y, np.eye(4))
    np.testing.assert_allclose(out["covariance"]["theoretical"], Ninv, rtol=1e-10)


def test_constant_and_names(client: TestClient, seed: dict) -> None:
    a = [0.5, -1.0, 2.0, 3.0]
    body = {**SEED, "observations": (np.array(Y) + a).tolist(), "constant": a,
            "parameter_names": ["intercept", "slope"]}
    out = strict_json(client.post("/v1/adjust/linear", json=body))
    assert out["parameters"]["names"] == ["intercept", "slope"]
    np.testing.assert_allclose(out["parameters"]["values"], seed["parameters"]["values"],
                               rtol=1e-10)
    np.testing.assert_allclose(out["fitted"], np.array(seed["fitted"]) + a, rtol=1e-10)
    np.testing.assert_allclose(out["residuals"], seed["residuals"], atol=1e-10)


def test_correlated_matrix_against_oracle(client: TestClient) -> None:
    rng = np.random.default_rng(11)
    A = rng.normal(size=(7, 3))
    l = rng.normal(size=7)
    B = rng.normal(size=(7, 7))
    Sigma = B @ B.T + 7 * np.eye(7)
    out = strict_json(client.post("/v1/adjust/linear", json={
        "design_matrix": A.tolist(), "observations": l.tolist(),
        "covariance": {"matrix": Sigma.tolist()}}))
    x, v, Ninv, _Svv, R, W = naive(A, l, Sigma)
    np.testing.assert_allclose(out["parameters"]["values"], x, rtol=1e-9)
    np.testing.assert_allclose(out["covariance"]["theoretical"], Ninv, rtol=1e-9)
    np.testing.assert_allclose(out["residuals"], v, atol=1e-10)
    np.testing.assert_allclose([g["redundancy_number"] for g in out["diagnostics"]], np.diag(R),
                               rtol=1e-9)
    assert out["variance_factor"]["estimate"] == pytest.approx(v @ W @ v / 4, rel=1e-9)


# -- groups ------------------------------------------------------------------------------------
def test_group_diagnostics_against_oracle(client: TestClient) -> None:
    rng = np.random.default_rng(5)
    n, u = 10, 3
    A = rng.normal(size=(n, u))
    l = A @ [1.0, -2.0, 0.5] + rng.normal(scale=0.1, size=n)
    groups = [[1, 0], [2, 3], [4, 5], [7, 6], [8, 9]]
    blocks = []
    Sigma = np.zeros((n, n))
    for g in groups:
        B = rng.normal(size=(2, 2)) * 0.05
        S = B @ B.T + 0.01 * np.eye(2)
        blocks.append(S.tolist())
        Sigma[np.ix_(g, g)] = S
    r = client.post("/v1/adjust/linear", json={
        "design_matrix": A.tolist(), "observations": l.tolist(), "groups": groups,
        "covariance": {"blocks": blocks}})
    assert r.status_code == 200, r.text
    out = strict_json(r)
    x, v, _Ninv, Svv, R, _W = naive(A, l, Sigma)
    np.testing.assert_allclose(out["parameters"]["values"], x, rtol=1e-9)
    diag = out["diagnostics"]
    assert len(diag) == 5
    delta0 = out["test_levels"]["delta0"]
    for gi, g in enumerate(groups):
        e = diag[gi]
        assert e["indices"] == g
        assert isinstance(e["residual"], list) and len(e["residual"]) == 2
        np.testing.assert_allclose(e["residual"], v[g], atol=1e-10)
        Rii = R[np.ix_(g, g)]
        Svv_ii = Svv[np.ix_(g, g)]
        S_ii = Sigma[np.ix_(g, g)]
        assert e["redundancy_number"] == pytest.approx(np.trace(Rii), rel=1e-8)
        X = v[g] @ np.linalg.solve(Svv_ii, v[g])
        assert e["test_statistic"] == pytest.approx(np.sqrt(X / 2), rel=1e-8)
        np.testing.assert_allclose(e["estimated_error"],
                                   -S_ii @ np.linalg.solve(Svv_ii, v[g]), rtol=1e-7)
        lam = np.linalg.eigvals(np.linalg.solve(Rii, S_ii)).real.max()
        assert e["mdb"] == pytest.approx(delta0 * np.sqrt(lam), rel=1e-8)
        mu2 = np.linalg.eigvals(np.linalg.inv(Rii) - np.eye(2)).real.max()
        assert e["sensitivity"] == pytest.approx(np.sqrt(mu2), rel=1e-7)
    assert sum(e["redundancy_number"] for e in diag) == pytest.approx(n - u, abs=1e-9)
    assert "2" in out["test_levels"]["alpha_by_dimension"]
    assert out["test_levels"]["alpha_by_dimension"]["2"] > 0.001  # B-method: α_2 ≈ 0.3 %


def test_permuting_observations_permutes_diagnostics(client: TestClient, seed: dict) -> None:
    perm = [2, 0, 3, 1]
    body = {**SEED, "design_matrix": [DESIGN[i] for i in perm],
            "observations": [Y[i] for i in perm]}
    out = strict_json(client.post("/v1/adjust/linear", json=body))
    for k in ("redundancy_number", "test_statistic", "mdb", "sensitivity",
              "estimated_error"):
        np.testing.assert_allclose([g[k] for g in out["diagnostics"]],
                                   [seed["diagnostics"][i][k] for i in perm], rtol=1e-9)
    assert out["summary"]["min_redundancy_number"]["at"] == perm.index(3)


# -- parameters of interest --------------------------------------------------------------------
@pytest.mark.parametrize("interest", [["slope"], [1]])
def test_sensitivity_of_interest(client: TestClient, interest) -> None:
    body = {**SEED, "parameter_names": ["intercept", "slope"],
            "parameters_of_interest": interest}
    out = strict_json(client.post("/v1/adjust/linear", json=body))
    A = np.array(DESIGN)
    _x, _v, Ninv, _Svv, R, W = naive(A, Y, 0.25 * np.eye(4))
    # influence of an error ∇ in l_i on the slope, per unit of the slope's σ, per unit of the
    # MDB-scaled error: |(N⁻¹AᵀW)_{1i}| σ_i / (√r_i σ_slope)
    G = Ninv @ A.T @ W
    r = np.diag(R)
    expected = np.abs(G[1]) * 0.5 / (np.sqrt(r) * np.sqrt(Ninv[1, 1]))
    got = [g["sensitivity_of_interest"] for g in out["diagnostics"]]
    np.testing.assert_allclose(got, expected, rtol=1e-8)
    k = out["summary"]["max_sensitivity_of_interest"]
    assert k["at"] == int(np.argmax(expected))
    assert k["value"] == pytest.approx(expected.max(), rel=1e-8)
    assert k["threshold"] == 10.0


# -- zero redundancy ---------------------------------------------------------------------------
def test_zero_redundancy_is_200_unchecked(client: TestClient) -> None:
    r = client.post("/v1/adjust/linear", json={
        "design_matrix": [[1, -1], [1, 2]], "observations": [0.5, 2.0],
        "covariance": {"sigma": 0.5}})
    assert r.status_code == 200
    out = strict_json(r)
    vf = out["variance_factor"]
    assert vf["estimate"] is None and vf["test"] is None and vf["redundancy"] == 0
    assert "redundancy is zero" in vf["reason"]
    assert out["parameters"]["values"] == pytest.approx([1.0, 0.5], abs=1e-12)
    assert out["parameters"]["std_empirical"] is None
    assert out["covariance"]["empirical"] is None
    np.testing.assert_allclose(out["covariance"]["theoretical"],
                               naive([[1, -1], [1, 2]], [0.5, 2.0], 0.25 * np.eye(2))[2],
                               rtol=1e-10)
    for g in out["diagnostics"]:
        assert g["available"] is False
        assert "zero" in g["reason"]
        for key in ("test_statistic", "p_value", "estimated_error", "mdb", "sensitivity",
                    "outlier"):
            assert g[key] is None, key
        assert g["redundancy_number"] == pytest.approx(0.0, abs=1e-12)
    assert out["summary"]["verdict"] == "unchecked"
    assert out["summary"]["min_redundancy_number"]["acceptable"] is False
    EstimationResponse.model_validate(out)


# -- size ---------------------------------------------------------------------------------------
def test_many_observations(client: TestClient) -> None:
    n = 20_000
    rng = np.random.default_rng(3)
    t = rng.uniform(0, 10, n)
    A = np.column_stack([np.ones(n), t])
    l = A @ [1.0, 2.0] + rng.normal(scale=0.1, size=n)
    r = client.post("/v1/adjust/linear", json={
        "design_matrix": A.tolist(), "observations": l.tolist(), "covariance": {"sigma": 0.1}})
    assert r.status_code == 200
    out = strict_json(r)
    assert len(out["diagnostics"]) == n and len(out["residuals"]) == n
    x = np.linalg.lstsq(A, l, rcond=None)[0]
    np.testing.assert_allclose(out["parameters"]["values"], x, rtol=1e-9)
    assert sum(g["redundancy_number"] for g in out["diagnostics"]) == pytest.approx(n - 2, rel=1e-9)
    assert out["diagnostics"][-1]["indices"] == [n - 1]

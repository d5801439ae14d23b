"""Design mode: precision and reliability without observations.

Oracles: dense numpy (R = I − A N⁻¹ Aᵀ W, Q_vv = Σ − A N⁻¹ Aᵀ, the group formulas of
docs/reading-the-self-diagnosis.md: MDB = δ0 √λmax(R_ii⁻¹Σ_ii), sensitivity =
√λmax(R_ii⁻¹ − I)), the full estimation of noise-free observations, and a Monte Carlo of
the outlier test with a blunder of the reported MDB (exact binomial test against β0 = 0.8)."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from scipy import stats
from scipy.spatial.transform import Rotation

from app.main import app
from app.routers import design as design_router
from engine.covariance import ObservationCovariance
from engine.design import design_explicit, design_implicit, design_linear, design_point_model
from engine.errors import RankDeficient
from engine.expression_fit import fit_explicit, fit_implicit
from engine.gauss_markov import adjust_linear
from engine.groups import Groups
from engine.models.circle2d import Circle2D
from engine.stats import delta0_for

client = TestClient(app)
DELTA0 = delta0_for(0.001, 0.8)
RESIDUAL_KEYS = {"residual", "residuals", "test_statistic", "p_value", "estimated_error",
                 "outlier", "chi2", "variance_factor", "fitted", "convergence"}


def _sign(u: np.ndarray) -> np.ndarray:
    return u if u[np.argmax(np.abs(u))] >= 0 else -u


def dense_oracle(A: np.ndarray, S: np.ndarray, members: list[list[int]]):
    """Per group (block-diagonal Σ along the groups): tr R_ii, λmin(R_ii), MDB, sensitivity,
    the MDB direction and its effect N⁻¹AᵀW H_i ∇_i, from dense matrices."""
    W = np.linalg.inv(S)
    Ni = np.linalg.inv(A.T @ W @ A)
    R = np.eye(len(A)) - A @ Ni @ A.T @ W
    Qvv = S - A @ Ni @ A.T
    M_all = W @ Qvv @ W
    out = {k: [] for k in ("redundancy", "redundancy_min", "mdb", "sensitivity", "effect")}
    for idx in members:
        ix = np.ix_(idx, idx)
        Rii, Sii = R[ix], S[ix]
        out["redundancy"].append(np.trace(Rii))
        out["redundancy_min"].append(np.min(np.linalg.eigvals(Rii).real))
        out["mdb"].append(DELTA0 * np.sqrt(np.max(np.linalg.eigvals(np.linalg.inv(Rii) @ Sii)
                                                  .real)))
        out["sensitivity"].append(np.sqrt(np.max(np.linalg.eigvals(np.linalg.inv(Rii)).real)
                                          - 1))
        V = np.linalg.eigh(M_all[ix])[1]
        nabla = out["mdb"][-1] * _sign(V[:, 0])
        assert nabla @ M_all[ix] @ nabla == pytest.approx(DELTA0 ** 2, rel=1e-9)  # at δ0
        out["effect"].append(Ni @ A.T @ W[:, idx] @ nabla)
    return {k: np.array(v) for k, v in out.items()}, Ni


def _check(design, oracle, Ni, rtol=1e-8):
    dd = design.diagnostics
    for key in ("redundancy", "redundancy_min", "mdb", "sensitivity"):
        np.testing.assert_allclose(getattr(dd, key), oracle[key], rtol=rtol, atol=1e-12,
                                   err_msg=key)
    np.testing.assert_allclose(dd.mdb_effect, oracle["effect"], rtol=rtol,
                               atol=1e-10 * np.abs(oracle["effect"]).max())
    np.testing.assert_allclose(design.covariance_theoretical, Ni, rtol=rtol, atol=1e-14)


# -- linear ---------------------------------------------------------------------------------------
def _linear_case():
    """12 observations, 4 parameters; scalar groups and two correlated 2-D and one 3-D group."""
    rng = np.random.default_rng(11)
    A = rng.normal(size=(12, 4))
    members = [[0], [1], [2, 3], [4], [5, 6, 7], [8], [9, 10], [11]]
    S = np.zeros((12, 12))
    blocks = []
    for idx in members:
        d = len(idx)
        G = rng.normal(size=(d, d))
        B = G @ G.T + d * np.diag(rng.uniform(0.2, 1.0, d))
        S[np.ix_(idx, idx)] = B
        blocks.append(B)
    groups = Groups(12, members)
    stacks = {d: np.stack([b for b, m in zip(blocks, members, strict=True) if len(m) == d])
              for d in (1, 2, 3)}
    cov = ObservationCovariance("blocks", 12, blocks=stacks, groups=groups)
    return A, S, members, groups, cov


def test_linear_design_equals_dense_oracle_and_noise_free_estimate():
    A, S, members, groups, cov = _linear_case()
    d = design_linear(A, covariance=cov, groups=groups)
    oracle, Ni = dense_oracle(A, S, members)
    _check(d, oracle, Ni)
    assert d.redundancy == 8
    assert d.diagnostics.redundancy.sum() == pytest.approx(8.0)
    # a full estimation on noise-free observations gives the same residual-free quantities
    r = adjust_linear(A, A @ np.array([1.0, -2.0, 0.5, 3.0]), covariance=cov, groups=groups)
    for key in ("redundancy", "redundancy_min", "mdb", "sensitivity"):
        np.testing.assert_allclose(getattr(d.diagnostics, key), getattr(r.diagnostics, key),
                                   rtol=1e-10)
    np.testing.assert_allclose(d.covariance_theoretical, r.covariance_theoretical, rtol=1e-10)


def test_linear_dense_covariance_and_sensitivity_of_interest():
    """Full covariance (correlated across observations), scalar groups: r_i = R_ii,
    MDB = δ0/√(W Q_vv W)_ii; the sensitivity factors from the effect of the MDB itself,
    √(∇xᵀ N ∇x)/δ0 and √(∇x_kᵀ (N⁻¹)_kk⁻¹ ∇x_k)/δ0 (seed (6.26), (6.27))."""
    rng = np.random.default_rng(5)
    t = np.linspace(0, 1, 9)
    A = np.vander(t, 3, increasing=True)
    L = np.tril(rng.normal(size=(9, 9)) * 0.2) + np.diag(rng.uniform(0.5, 1.5, 9))
    S = L @ L.T
    d = design_linear(A, covariance=ObservationCovariance("dense", 9, dense=S),
                      parameters_of_interest=[2])
    W = np.linalg.inv(S)
    N = A.T @ W @ A
    Ni = np.linalg.inv(N)
    R = np.eye(9) - A @ Ni @ A.T @ W
    M = np.diag(W @ (S - A @ Ni @ A.T) @ W)
    mdb = DELTA0 / np.sqrt(M)
    effect = (Ni @ A.T @ W * mdb).T
    dd = d.diagnostics
    np.testing.assert_allclose(dd.redundancy, np.diag(R), rtol=1e-9)
    np.testing.assert_allclose(dd.mdb, mdb, rtol=1e-9)
    np.testing.assert_allclose(dd.mdb_effect, effect, rtol=1e-8, atol=1e-12)
    sens = np.sqrt(np.einsum("gu,uv,gv->g", effect, N, effect)) / DELTA0
    sens_k = np.abs(effect[:, 2]) / np.sqrt(Ni[2, 2]) / DELTA0
    np.testing.assert_allclose(dd.sensitivity, sens, rtol=1e-8)
    np.testing.assert_allclose(dd.sensitivity_of_interest, sens_k, rtol=1e-8)
    assert d.summary.max_sensitivity_of_interest.value == pytest.approx(sens_k.max())


# -- non-linear: explicit and implicit ------------------------------------------------------------
X_EXP = np.array([77.6, 141.1, 239.9, 332.8, 434.8, 536.8, 689.1])


def test_explicit_design_equals_oracle_and_noise_free_fit():
    b1, b2 = 240.0, 5.5e-4
    sig = np.linspace(0.05, 0.2, 7)
    cov = ObservationCovariance("diagonal", 7, sigmas=sig)
    d = design_explicit("b1*(1-exp(-b2*x))", {"x": X_EXP}, {"b1": b1, "b2": b2},
                        covariance=cov, parameters_of_interest=["b2"])
    e = np.exp(-b2 * X_EXP)
    J = np.c_[1 - e, b1 * X_EXP * e]          # analytic Jacobian
    oracle, Ni = dense_oracle(J, np.diag(sig ** 2), [[i] for i in range(7)])
    _check(d, oracle, Ni, rtol=1e-7)
    np.testing.assert_allclose(d.values, [b1, b2])
    # noise-free observations, fitted from a start off the truth
    r = fit_explicit("b1*(1-exp(-b2*x))", {"x": X_EXP}, b1 * (1 - e), {"b1": 200, "b2": 7e-4},
                     covariance=cov, parameters_of_interest=["b2"])
    for key in ("redundancy", "mdb", "sensitivity", "sensitivity_of_interest"):
        np.testing.assert_allclose(getattr(d.diagnostics, key), getattr(r.diagnostics, key),
                                   rtol=1e-6)
    np.testing.assert_allclose(d.covariance_theoretical, r.covariance_theoretical, rtol=1e-6)


def _circle_points(n=7, c=(2.0, 1.0), rad=3.0, arc=2.5):
    t = np.linspace(0, arc, n)
    return np.c_[c[0] + rad * np.cos(t), c[1] + rad * np.sin(t)]


def gh_oracle(P: np.ndarray, c, rad, S_pts: np.ndarray):
    """Quasi Gauss–Markov model of g = |p − c|² − r² per point: X_i = ∂g/∂x, B_i = ∂g/∂p,
    D(c_g) = B Σ Bᵀ; its dense design (scalar constraint groups)."""
    dlt = P - c
    X = np.c_[-2 * dlt, -2 * rad * np.ones(len(P))]
    B = 2 * dlt
    sgg = np.einsum("ij,ijk,ik->i", B, S_pts, B)
    return dense_oracle(X, np.diag(sgg), [[i] for i in range(len(P))])


def test_implicit_design_equals_gauss_helmert_oracle_and_exact_fit():
    P = _circle_points()
    rng = np.random.default_rng(3)
    blocks = []
    for _ in range(len(P)):
        G = rng.normal(size=(2, 2)) * 0.01
        blocks.append(G @ G.T + np.diag([1e-4, 2e-4]))
    blocks = np.array(blocks)
    grp = Groups.uniform(len(P), 2)
    cov = ObservationCovariance("blocks", 2 * len(P), blocks={2: blocks}, groups=grp)
    obs = {"x": P[:, 0], "y": P[:, 1]}
    d = design_implicit("(x-xc)**2+(y-yc)**2-r**2", obs, {"xc": 2, "yc": 1, "r": 3},
                        covariance=cov)
    oracle, Ni = gh_oracle(P, np.array([2.0, 1.0]), 3.0, blocks)
    _check(d, oracle, Ni, rtol=1e-8)
    assert d.redundancy == len(P) - 3
    r = fit_implicit("(x-xc)**2+(y-yc)**2-r**2", obs, {"xc": 1.5, "yc": 0.5, "r": 2.5},
                     covariance=cov)
    for key in ("redundancy", "mdb", "sensitivity"):
        np.testing.assert_allclose(getattr(d.diagnostics, key), getattr(r.diagnostics, key),
                                   rtol=1e-6)
    np.testing.assert_allclose(d.covariance_theoretical, r.covariance_theoretical, rtol=1e-6)


# -- catalog: circle2d ----------------------------------------------------------------------------
def test_circle2d_design_equals_estimation_on_exact_points():
    P = _circle_points(n=8, c=(2.0, -1.0), rad=5.0, arc=2.0)
    req = {"points": P.tolist(), "covariance": {"sigma": 0.01}, "parameters_of_interest": ["r"]}
    fit = client.post("/v1/fit/circle2d", json=req).json()
    des = client.post("/v1/design/circle2d", json=req)
    assert des.status_code == 200, des.text
    des = des.json()
    assert des["geometry"]["parameters_from"] == "fit of the planned points"
    np.testing.assert_allclose(des["parameters"]["values"], [2.0, -1.0, 5.0], atol=1e-9)
    np.testing.assert_allclose(des["parameters"]["std"], fit["parameters"]["std"], rtol=1e-7)
    np.testing.assert_allclose(des["covariance"]["theoretical"],
                               fit["covariance"]["theoretical"], rtol=1e-7, atol=1e-14)
    for key in ("redundancy_number", "redundancy_number_min", "mdb", "sensitivity",
                "sensitivity_of_interest"):
        np.testing.assert_allclose([g[key] for g in des["diagnostics"]],
                                   [g[key] for g in fit["diagnostics"]], rtol=1e-7, err_msg=key)
    # with the planned parameters given: the same design; and the dense oracle (the circle
    # constraint |p − c| − r has B = unit radial, X = [−e, −1])
    given = client.post("/v1/design/circle2d", json={
        **req, "parameters": {"cx": 2.0, "cy": -1.0, "r": 5.0}}).json()
    assert given["geometry"]["parameters_from"] == "given"
    np.testing.assert_allclose([g["mdb"] for g in given["diagnostics"]],
                               [g["mdb"] for g in des["diagnostics"]], rtol=1e-7)
    e = (P - [2.0, -1.0]) / 5.0
    oracle, Ni = dense_oracle(np.c_[-e, -np.ones(8)], np.eye(8) * 1e-4, [[i] for i in range(8)])
    np.testing.assert_allclose([g["mdb"] for g in given["diagnostics"]], oracle["mdb"],
                               rtol=1e-9)
    np.testing.assert_allclose([g["mdb_effect"] for g in given["diagnostics"]],
                               oracle["effect"], rtol=1e-8, atol=1e-14)
    d = design_point_model(Circle2D(), P, ObservationCovariance.identity(16).scaled(1e-4),
                           parameters=[2.0, -1.0, 5.0])
    np.testing.assert_allclose(d.covariance_theoretical, Ni, rtol=1e-9)


# -- Monte Carlo: a blunder of MDB size is found with power β0 ------------------------------------
def test_blunder_of_mdb_size_is_detected_with_power_beta0():
    """Linear model with a scalar and a 2-D group: a blunder mdb · mdb_direction in that group,
    estimated K times with noise; the outlier test rejects in about β0 = 80 % of the cases
    (the 2-D group at α_2 of the B-method). Exact two-sided binomial test at 10⁻³."""
    A, S, members, groups, cov = _linear_case()
    d = design_linear(A, covariance=cov, groups=groups)
    rng = np.random.default_rng(2024)
    L = np.linalg.cholesky(S)
    K = 300
    for g in (1, 4):                      # scalar observation 1, 3-D group [5, 6, 7]
        idx = members[g]
        off = groups.offsets[g]
        blunder = np.zeros(12)
        blunder[idx] = d.diagnostics.mdb[g] * d.diagnostics.mdb_direction[off:off + len(idx)]
        hits = 0
        for _ in range(K):
            lv = A @ np.ones(4) + L @ rng.normal(size=12) + blunder
            hits += bool(adjust_linear(A, lv, covariance=cov, groups=groups)
                         .diagnostics.outlier[g])
        p = stats.binomtest(hits, K, 0.8).pvalue
        assert p > 1e-3, (g, hits / K)


# -- verdicts, rank deficiency, bad input ---------------------------------------------------------
def test_linear_example_is_weak_at_the_leverage_point_and_square_design_undetermined():
    A = np.array([[1, -1], [1, 1], [1, 2], [1, 14]], dtype=float)
    r = client.post("/v1/design/linear", json={"design_matrix": A.tolist(),
                                               "covariance": {"sigma": 0.5}}).json()
    h = np.diag(A @ np.linalg.inv(A.T @ A) @ A.T)
    np.testing.assert_allclose([g["redundancy_number"] for g in r["diagnostics"]], 1 - h,
                               rtol=1e-10)
    np.testing.assert_allclose([g["mdb"] for g in r["diagnostics"]],
                               DELTA0 * 0.5 / np.sqrt(1 - h), rtol=1e-9)
    assert r["summary"]["verdict"] == "weak"
    assert r["summary"]["min_redundancy_number"]["at"] == 3
    assert r["redundancy"] == 2
    assert r["parameters"]["values"] is None
    np.testing.assert_allclose(r["parameters"]["std"],
                               0.5 * np.sqrt(np.diag(np.linalg.inv(A.T @ A))), rtol=1e-10)
    for key in RESIDUAL_KEYS:
        assert key not in r
        assert all(key not in g for g in r["diagnostics"])
        assert key not in r["summary"] and "max_" + key not in r["summary"]
    sq = client.post("/v1/design/linear", json={"design_matrix": [[1, 0], [1, 1]]}).json()
    assert sq["summary"]["verdict"] == "undetermined"
    assert sq["redundancy"] == 0
    assert all(g["available"] is False and g["mdb"] is None for g in sq["diagnostics"])


def test_rank_deficient_design_names_the_combination():
    r = client.post("/v1/design/linear", json={
        "design_matrix": [[1, 2, 3], [1, 2, 1], [1, 2, 0], [1, 2, 5]],
        "parameter_names": ["a", "b", "c"]})
    assert r.status_code == 422
    body = r.json()
    assert body["code"] == "rank_deficient"
    (combo,) = body["null_space"]
    assert combo == pytest.approx({"a": 1.0, "b": -0.5})        # 2a − b undetermined
    # an explicit formula whose parameters enter only as a sum
    r = client.post("/v1/design/expression", json={
        "model": "(a+b)*x", "variables": {"x": [1, 2, 3]}, "parameters": {"a": 1, "b": 2}})
    assert r.status_code == 422 and r.json()["code"] == "rank_deficient"
    assert r.json()["null_space"] == [pytest.approx({"a": 1.0, "b": -1.0})]
    with pytest.raises(RankDeficient):
        design_linear([[1, 1], [2, 2], [3, 3]])


@pytest.mark.parametrize(("path", "body", "where"), [
    ("/v1/design/linear", {"design_matrix": [[1, 0], [0, 1], [1, 1]],
                           "covariance": {"sigmas": [1, 2]}}, ["covariance", "sigmas"]),
    ("/v1/design/linear", {"design_matrix": [[1, 0], [0, 1], [1, 1]],
                           "covariance": {"sigma": -1}}, ["covariance", "sigma"]),
    ("/v1/design/linear", {"design_matrix": [[1, 0], [0, 1], [1, 1]],
                           "parameters_of_interest": ["q"]}, ["parameters_of_interest", 0]),
    ("/v1/design/expression", {"model": "a*x", "parameters": {"a": 1}}, ["n_observations"]),
    ("/v1/design/expression", {"model": "a*x", "variables": {"x": [1, 2]},
                               "parameters": {"a": 1, "b": 2}}, ["parameters", "b"]),
    ("/v1/design/circle2d", {"points": [[1, 0], [0, 1], [-1, 0], [0, -1]],
                             "parameters": {"cx": 0, "cy": 0, "rr": 1}}, ["parameters", "rr"]),
    ("/v1/design/circle2d", {"points": [[1, 0], [0, 1], [-1, 0], [0, -1]],
                             "parameters": {"cx": 0, "cy": 0}}, ["parameters"]),
    ("/v1/design/circle2d", {"points": [[1, 0, 2], [0, 1, 2], [-1, 0, 2]]}, ["points"]),
    ("/v1/design/linear", {"design_matrix": [[1, 0], [0, 1]], "observations": [1, 2]},
     ["observations"]),
])
def test_bad_input_is_422_with_path(path, body, where):
    r = client.post(path, json=body)
    assert r.status_code == 422, r.text
    doc = r.json()
    assert any(e["loc"] == where for e in doc["errors"]), doc


def test_planned_points_off_the_model_are_reported():
    P = _circle_points(n=6, c=(0.0, 0.0), rad=1.0, arc=3.0)
    d = design_point_model(Circle2D(), P, ObservationCovariance.identity(12).scaled(1e-6),
                           parameters=[0.0, 0.0, 1.01])
    assert any("off the model" in m for m in d.summary.messages)


# -- OpenAPI examples -----------------------------------------------------------------------------
def test_openapi_examples_answer_200():
    only = FastAPI()
    only.include_router(design_router.router)
    spec = only.openapi()
    n = 0
    for path, item in spec["paths"].items():
        examples = item["post"]["requestBody"]["content"]["application/json"]["examples"]
        for name, ex in examples.items():
            r = client.post(path, json=ex["value"])
            assert r.status_code == 200, (path, name, r.text)
            body = r.json()
            assert body["summary"]["verdict"] in ("ok", "weak", "undetermined")
            assert "NaN" not in r.text
            n += 1
    assert n >= 10


# -- every planned catalog model equals its estimation on the exact planned observations --------
def _fit_request(path: str, body: dict) -> tuple[str, dict]:
    body = {k: v for k, v in body.items() if k != "parameters"}
    if path.endswith("/basis"):
        body = {**body, "y": [0.0] * len(body["x"])}     # c = 0: an exact combination
    return path.replace("/v1/design/", "/v1/fit/"), body


@pytest.mark.parametrize("path", [
    "/v1/design/line2d", "/v1/design/ellipse2d", "/v1/design/sphere3d", "/v1/design/plane3d",
    "/v1/design/transform2d", "/v1/design/transform3d", "/v1/design/basis",
    "/v1/design/intersection2d", "/v1/design/triangulation"])
def test_catalog_design_equals_estimation_on_planned_observations(path):
    only = FastAPI()
    only.include_router(design_router.router)
    op = only.openapi()["paths"][path]["post"]
    for example in op["requestBody"]["content"]["application/json"]["examples"].values():
        _design_equals_fit(path, example["value"])


def _design_equals_fit(path: str, body: dict) -> None:
    des = client.post(path, json=body)
    assert des.status_code == 200, des.text
    des = des.json()
    fit_path, fit_body = _fit_request(path, body)
    fit = client.post(fit_path, json=fit_body)
    assert fit.status_code == 200, fit.text
    fit = fit.json()
    rtol = 1e-5       # the examples' planned observations are rounded to 6–9 digits
    np.testing.assert_allclose(des["parameters"]["std"], fit["parameters"]["std"], rtol=rtol)
    if des["parameters"]["values"] is not None:
        np.testing.assert_allclose(des["parameters"]["values"], fit["parameters"]["values"],
                                   rtol=1e-6, atol=1e-6)
    assert des["redundancy"] == fit["variance_factor"]["redundancy"]
    for key in ("redundancy_number", "redundancy_number_min", "mdb", "sensitivity"):
        np.testing.assert_allclose([g[key] for g in des["diagnostics"]],
                                   [g[key] for g in fit["diagnostics"]], rtol=rtol, atol=1e-9,
                                   err_msg=key)
    assert [g["indices"] for g in des["diagnostics"]] == \
        [g["indices"] for g in fit["diagnostics"]]


def test_circle_blunder_of_mdb_size_is_detected_with_power_beta0():
    """Gauss–Helmert (catalog circle): a point moved radially by its constraint group's MDB is
    rejected in about β0 = 80 % of K noisy fits (linearisation: lenient exact binomial test)."""
    from engine.models.base import fit_point_model

    P = _circle_points(n=10, c=(0.0, 0.0), rad=1.0, arc=4.0)
    sigma = 0.01
    cov = ObservationCovariance.identity(20).scaled(sigma ** 2)
    d = design_point_model(Circle2D(), P, cov, parameters=[0.0, 0.0, 1.0])
    g = 7
    shifted = P.copy()
    shifted[g] *= 1 - d.diagnostics.mdb[g]     # radially inward by the MDB (|p| = 1)
    rng = np.random.default_rng(99)
    K = 150
    hits = sum(bool(fit_point_model(Circle2D(), shifted + sigma * rng.normal(size=P.shape),
                                    cov).diagnostics.outlier[g]) for _ in range(K))
    assert stats.binomtest(hits, K, 0.8).pvalue > 1e-3, hits / K


def test_implicit_unit_vector_and_parameter_constraint_designs():
    """A plane as an implicit formula with a unit-normal parameter block gives the catalog
    plane's design; a circle with r held by a parameter constraint gives the design of the
    circle with r known (one more redundancy, zero variance of r)."""
    pts = np.array([[x, y, 0.5 * y + 2.0] for x in (0.0, 4.0, 8.0) for y in (0.0, 3.0)])
    cov = ObservationCovariance.identity(18).scaled(0.003 ** 2)
    n = np.array([0.0, -0.5, 1.0]) / np.hypot(0.5, 1.0)
    planned = {"n1": n[0], "n2": n[1], "n3": n[2], "d": 2.0 * n[2]}
    d = design_implicit("n1*x+n2*y+n3*z-d", {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]},
                        planned, covariance=cov, unit_vectors=[["n1", "n2", "n3"]])
    from engine.models.plane3d import Plane3D
    ref = design_point_model(Plane3D(), pts, cov, parameters=[*n, 2.0 * n[2]])
    np.testing.assert_allclose(d.covariance_theoretical, ref.covariance_theoretical,
                               rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(d.diagnostics.mdb, ref.diagnostics.mdb, rtol=1e-9)
    assert d.redundancy == ref.redundancy == 3

    P = _circle_points()
    obs = {"x": P[:, 0], "y": P[:, 1]}
    c = ObservationCovariance.identity(2 * len(P)).scaled(1e-4)
    held = design_implicit("(x-xc)**2+(y-yc)**2-r**2", obs, {"xc": 2, "yc": 1, "r": 3},
                           covariance=c, parameter_constraints=["r-3"])
    known = design_implicit("(x-xc)**2+(y-yc)**2-9", obs, {"xc": 2, "yc": 1}, covariance=c)
    assert held.redundancy == known.redundancy == len(P) - 2
    np.testing.assert_allclose(held.diagnostics.redundancy, known.diagnostics.redundancy,
                               rtol=1e-9)
    np.testing.assert_allclose(held.covariance_theoretical[:2, :2],
                               known.covariance_theoretical, rtol=1e-9)
    assert abs(held.covariance_theoretical[2, 2]) < 1e-20


# -- camera calibration (DLT) ---------------------------------------------------------------------
def _camera_plan():
    from app.routers.design import CAMERA_EXAMPLE
    X = np.array(CAMERA_EXAMPLE["points_3d"])
    P = np.array(CAMERA_EXAMPLE["projection"])
    rng = np.random.default_rng(17)
    G = rng.normal(size=(len(X), 2, 2)) * 0.3
    S2 = G @ np.swapaxes(G, 1, 2) + np.diag([0.2, 0.3])
    cov2 = ObservationCovariance("blocks", 2 * len(X), blocks={2: S2},
                                 groups=Groups.uniform(len(X), 2))
    return X, P, S2, cov2


def test_camera_design_equals_dense_oracle_and_calibration_of_exact_points():
    """Dense oracle: the Gauss–Markov model of the reprojections x_i = π(P X̃_i), A = ∂π/∂p
    (original units, independent of the calibration's conditioning) restricted to the tangent
    space of |p| = 1 (basis E ⟂ p): Σ_p = E N⁻¹ Eᵀ, per point 2×2 groups."""
    from engine.design import design_camera
    from engine.models.camera import calibrate_camera, project

    X, P, S2, cov2 = _camera_plan()
    d = design_camera(X, projection=P, covariance_2d=cov2)
    p = d.values
    q = P.ravel() / np.linalg.norm(P)
    np.testing.assert_allclose(p, q * np.sign(p @ q), atol=1e-12)
    assert d.redundancy == 2 * len(X) - 11
    # dense oracle
    xh = np.c_[X, np.ones(len(X))]
    A = np.zeros((2 * len(X), 12))
    for i, Xi in enumerate(xh):
        w = P.ravel()[8:] @ Xi
        u, v = (P[:2] @ Xi) / w
        A[2 * i, 0:4], A[2 * i, 8:12] = Xi / w, -u * Xi / w
        A[2 * i + 1, 4:8], A[2 * i + 1, 8:12] = Xi / w, -v * Xi / w
    A *= np.linalg.norm(P)                         # ∂π/∂p at p = P/|P|
    E = np.linalg.svd(p[None, :])[2][1:].T        # 12×11, ⟂ p
    S = np.zeros((2 * len(X), 2 * len(X)))
    for i in range(len(X)):
        S[2 * i:2 * i + 2, 2 * i:2 * i + 2] = S2[i]
    oracle, Ni = dense_oracle(A @ E, S, [[2 * i, 2 * i + 1] for i in range(len(X))])
    oracle["effect"] = oracle["effect"] @ E.T
    _check(d, oracle, E @ Ni @ E.T, rtol=1e-6)
    # the full calibration of the exact planned image points
    r = calibrate_camera(X, project(P, X), cov2)
    for key in ("redundancy", "redundancy_min", "mdb", "sensitivity"):
        np.testing.assert_allclose(getattr(d.diagnostics, key), getattr(r.diagnostics, key),
                                   rtol=1e-6, err_msg=key)
    np.testing.assert_allclose(d.covariance_theoretical, r.covariance_theoretical, rtol=1e-6,
                               atol=1e-6 * np.abs(r.covariance_theoretical).max())
    # the camera's planned precision equals the calibration's (K, R, C by propagation)
    for part in ("focal_u", "focal_v", "skew"):
        assert d.geometry.blocks["camera"][part].std == pytest.approx(
            r.geometry["camera"][part].std, rel=1e-6)


def test_camera_design_api_image_points_observed_3d_and_coplanar_plan():
    from app.routers.design import CAMERA_EXAMPLE
    from engine.models.camera import project

    X = np.array(CAMERA_EXAMPLE["points_3d"])
    x = project(np.array(CAMERA_EXAMPLE["projection"]), X)
    body = {"points_3d": X.tolist(), "points_2d": x.tolist(), "covariance": {"sigma": 0.5},
            "covariance_3d": {"sigma": 0.01}}
    des = client.post("/v1/design/camera", json=body)
    assert des.status_code == 200, des.text
    des = des.json()
    assert des["geometry"]["parameters_from"] == "calibration of the planned image points"
    fit = client.post("/v1/fit/camera", json=body).json()
    assert des["redundancy"] == fit["variance_factor"]["redundancy"] == 9
    np.testing.assert_allclose(des["parameters"]["std"], fit["parameters"]["std"], rtol=1e-6)
    for key in ("redundancy_number", "redundancy_number_min", "mdb", "sensitivity"):
        np.testing.assert_allclose([g[key] for g in des["diagnostics"]],
                                   [g[key] for g in fit["diagnostics"]], rtol=1e-6, err_msg=key)
    # from the planned P: the same design as from its exact image points
    via_p = client.post("/v1/design/camera", json={
        **{k: v for k, v in body.items() if k != "points_2d"},
        "projection": CAMERA_EXAMPLE["projection"]}).json()
    np.testing.assert_allclose([g["mdb"] for g in via_p["diagnostics"]],
                               [g["mdb"] for g in des["diagnostics"]], rtol=1e-9)
    # coplanar control points: P is not determined (a plane gives only a homography)
    flat = X.copy()
    flat[:, 2] = -10.0
    r = client.post("/v1/design/camera", json={"points_3d": flat.tolist(),
                                               "projection": CAMERA_EXAMPLE["projection"]})
    assert r.status_code == 422, r.text
    assert r.json()["code"] == "degenerate_configuration"
    assert "coplanar" in r.json()["detail"] and "rank 8 of 11" in r.json()["detail"]
    both = client.post("/v1/design/camera", json={**body, "projection": [[0] * 4] * 3})
    assert both.status_code == 422


# -- transform3d with plane pairs -----------------------------------------------------------------
def _skew(a):
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def test_transform3d_planes_design_equals_dense_oracle_and_fit_of_exact_pairs():
    """Rigid motion from two exact point pairs and three plane pairs (source fixed). Dense
    oracle (Gauss–Markov, uncentred, left small rotation δr and t): t_i = R s_i + t, per plane
    the tangent coordinates Qᵀ n_t (n_t = R n_s) and d_t = d_s + (R n_s)·t, with Jacobians
    −[R s]×, I; −Qᵀ[R n]×; (R n × t)ᵀ, (R n)ᵀ. Redundancy numbers and sensitivities are
    invariant under regular maps within a group, Σ_tt under the rotation's parametrisation."""
    from engine.design import design_transform3d
    from engine.models import transform3d
    from engine.models.transform3d import fit_transform3d

    rng = np.random.default_rng(8)
    Rm = Rotation.from_rotvec([0.1, -0.2, 0.4]).as_matrix()
    t = np.array([50.0, -20.0, 3.0])
    S = np.array([[0.0, 0.0, 0.0], [9.0, 2.0, 1.0]])
    T = S @ Rm.T + t
    ns = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.6, 0.8]])
    ds = np.array([0.5, 10.0, 4.0])
    nt = ns @ Rm.T
    dt = ds + nt @ t
    G = rng.normal(size=(3, 4, 4)) * np.array([5e-4, 5e-4, 5e-4, 2e-3])
    Ct = G @ np.swapaxes(G, 1, 2)
    sig = 0.003
    tc = ObservationCovariance.identity(6).scaled(sig ** 2)
    args = {"planes_source": np.c_[ns, ds], "planes_target": np.c_[nt, dt],
            "planes_source_covariance": np.zeros((3, 4, 4)), "planes_target_covariance": Ct}
    d = design_transform3d(transform3d.model_for("rigid"), S, T, None, tc, **args)
    assert d.redundancy == 2 * 3 + 3 * 3 - 6
    # oracle
    rows, blocks = [], []
    for s in S:
        rows.append(np.c_[-_skew(Rm @ s), np.eye(3)])
        blocks.append(np.eye(3) * sig ** 2)
    for n, C in zip(nt, Ct, strict=True):
        Q = np.linalg.svd(n[None, :])[2][1:].T              # 3×2 ⟂ n
        rows.append(np.r_[np.c_[-Q.T @ _skew(n), np.zeros((2, 3))], [np.r_[np.cross(n, t), n]]])
        Tm = np.zeros((3, 4))
        Tm[:2, :3], Tm[2, 3] = Q.T, 1.0
        blocks.append(Tm @ C @ Tm.T)
    A = np.vstack(rows)
    Sd = np.zeros((15, 15))
    for g, B in enumerate(blocks):
        Sd[3 * g:3 * g + 3, 3 * g:3 * g + 3] = B
    oracle, Ni = dense_oracle(A, Sd, [[3 * g, 3 * g + 1, 3 * g + 2] for g in range(5)])
    dd = d.diagnostics
    for key in ("redundancy", "redundancy_min", "sensitivity"):
        np.testing.assert_allclose(getattr(dd, key), oracle[key], rtol=1e-6, err_msg=key)
    np.testing.assert_allclose(d.covariance_theoretical[3:, 3:], Ni[3:, 3:], rtol=1e-6)
    # point pairs: the same constraint as the oracle's observations, so the same MDB
    np.testing.assert_allclose(dd.mdb[:2], oracle["mdb"][:2], rtol=1e-6)
    # the full estimation of the exact planned pairs (started off the truth by the solver)
    r = fit_transform3d(transform3d.model_for("rigid"), S, T, None, tc, **args)
    for key in ("redundancy", "redundancy_min", "mdb", "sensitivity"):
        np.testing.assert_allclose(getattr(dd, key), getattr(r.diagnostics, key), rtol=1e-6,
                                   err_msg=key)
    np.testing.assert_allclose(d.covariance_theoretical, r.covariance_theoretical, rtol=1e-6,
                               atol=1e-9 * np.abs(r.covariance_theoretical).max())


def test_transform3d_planes_design_api_and_undetermined_plan():
    from app.routers.design import TRANSFORM3D_PLANES_EXAMPLE

    body = TRANSFORM3D_PLANES_EXAMPLE
    des = client.post("/v1/design/transform3d", json=body)
    assert des.status_code == 200, des.text
    des = des.json()
    assert len(des["diagnostics"]) == 3 + 2
    assert des["diagnostics"][3]["indices"] == [9, 10, 11]
    fit = client.post("/v1/fit/transform3d", json=body).json()
    assert des["redundancy"] == fit["variance_factor"]["redundancy"] == 3 * 5 - 6
    for key in ("redundancy_number", "mdb", "sensitivity"):
        np.testing.assert_allclose([g[key] for g in des["diagnostics"]],
                                   [g[key] for g in fit["diagnostics"]], rtol=1e-6, err_msg=key)
    # planes alone with parallel normals (and no points): the rotation is undetermined
    flat = {"kind": "rigid", "planes": [
        {"source": [0, 0, 1, 0], "target": [0, 0, 1, 1], "target_covariance": np.eye(4).tolist()},
        {"source": [0, 0, 1, 2], "target": [0, 0, 1, 3], "target_covariance": np.eye(4).tolist()}]}
    r = client.post("/v1/design/transform3d", json=flat)
    assert r.status_code == 422, r.text
    assert r.json()["code"] == "degenerate_configuration"
    assert "rotation is undetermined" in r.json()["detail"]

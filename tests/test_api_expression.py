"""POST /v1/fit/expression through HTTP: explicit models (NIST Misra1a against its certified
values) and implicit models (a circle against an independent orthogonal-distance fit)."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.optimize import least_squares

from app.main import create_app
from app.settings import Settings
from schemas.expression import EXPLICIT_EXAMPLE, IMPLICIT_EXAMPLE
from schemas.result import EstimationResponse
from tests.api import strict_json

URL = "/v1/fit/expression"

# NIST StRD Misra1a (lower difficulty), certified values.
MISRA_X = [77.6, 114.9, 141.1, 190.8, 239.9, 289.0, 332.8, 378.4, 434.8, 477.3, 536.8, 593.1,
           689.1, 760.0]
MISRA_Y = [10.07, 14.73, 17.94, 23.93, 29.61, 35.18, 40.02, 44.82, 50.76, 55.05, 61.01, 66.40,
           75.47, 81.78]
MISRA_B = [2.3894212918e02, 5.5015643181e-04]
MISRA_SD = [2.7070075241e00, 7.2668688436e-06]
MISRA_RSS = 1.2455138894e-01

CX = IMPLICIT_EXAMPLE["observed"]["x"]
CY = IMPLICIT_EXAMPLE["observed"]["y"]
CIRCLE = {"constraint": "(x-xc)**2+(y-yc)**2-r**2", "observed": {"x": CX, "y": CY},
          "parameters": {"xc": 1.5, "yc": 0.5, "r": 2.5}}


def ok(response) -> dict:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/json"
    return strict_json(response)


def problem(response, status: int, code: str) -> dict:
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == "application/problem+json"
    doc = strict_json(response)
    assert doc["code"] == code and doc["status"] == status
    return doc


@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings()))


@pytest.fixture(scope="module")
def orthogonal_fit() -> np.ndarray:
    """Independent geometric circle fit: minimise the orthogonal distances (what the
    Gauss–Helmert model with equal isotropic σ converges to)."""
    x, y = np.array(CX), np.array(CY)
    res = least_squares(lambda p: np.hypot(x - p[0], y - p[1]) - p[2], [1.5, 0.5, 2.5],
                        xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return res.x


# -- explicit ----------------------------------------------------------------------------------
def test_misra1a_certified_values(client: TestClient) -> None:
    out = ok(client.post(URL, json={"model": "b1*(1-exp(-b2*x))", "variables": {"x": MISRA_X},
                                    "observations": MISRA_Y,
                                    "parameters": {"b1": 500, "b2": 1e-4}}))
    p = out["parameters"]
    assert p["names"] == ["b1", "b2"]
    assert p["values"] == pytest.approx(MISRA_B, rel=1e-7)
    # σ = 1 a priori: the empirical standard deviations are NIST's certified ones
    assert p["std_empirical"] == pytest.approx(MISRA_SD, rel=1e-6)
    vf = out["variance_factor"]
    assert vf["redundancy"] == 12
    assert vf["estimate"] * 12 == pytest.approx(MISRA_RSS, rel=1e-8)
    conv = out["convergence"]
    assert conv["converged"] is True and conv["iterations"] >= 1
    assert conv["method"] == "levenberg-marquardt"
    assert len(conv["history"]) >= 2
    v = np.array(out["fitted"]) - MISRA_Y
    np.testing.assert_allclose(out["residuals"], v, atol=1e-10)
    b1, b2 = p["values"]
    np.testing.assert_allclose(out["fitted"], b1 * (1 - np.exp(-b2 * np.array(MISRA_X))),
                               rtol=1e-10)
    assert sum(g["redundancy_number"] for g in out["diagnostics"]) == pytest.approx(12, abs=1e-8)
    EstimationResponse.model_validate(out)


def test_explicit_example(client: TestClient) -> None:
    out = ok(client.post(URL, json=EXPLICIT_EXAMPLE))
    assert out["parameters"]["names"] == ["b1", "b2"]
    assert out["variance_factor"]["redundancy"] == 5
    assert out["convergence"]["converged"] is True
    assert len(out["diagnostics"]) == 7
    assert out["summary"]["verdict"] in {"ok", "weak", "suspect"}


def test_explicit_sensitivity_of_interest(client: TestClient) -> None:
    out = ok(client.post(URL, json={**EXPLICIT_EXAMPLE, "parameters_of_interest": ["b1"]}))
    vals = [g["sensitivity_of_interest"] for g in out["diagnostics"]]
    assert all(isinstance(s, float) and s >= 0 for s in vals)
    # a single parameter of interest cannot be more sensitive than all parameters together
    assert all(s <= g["sensitivity"] + 1e-12 for s, g in zip(vals, out["diagnostics"],
                                                            strict=True))
    assert out["summary"]["max_sensitivity_of_interest"]["value"] == pytest.approx(max(vals))


def test_explicit_sigma_scales_covariance(client: TestClient) -> None:
    a = ok(client.post(URL, json={**EXPLICIT_EXAMPLE, "covariance": {"sigma": 0.1}}))
    b = ok(client.post(URL, json={**EXPLICIT_EXAMPLE, "covariance": {"sigma": 0.2}}))
    np.testing.assert_allclose(a["parameters"]["values"], b["parameters"]["values"], rtol=1e-7)
    np.testing.assert_allclose(np.array(b["covariance"]["theoretical"]),
                               4 * np.array(a["covariance"]["theoretical"]), rtol=1e-6)
    np.testing.assert_allclose(b["covariance"]["empirical"], a["covariance"]["empirical"],
                               rtol=1e-6)



@pytest.mark.parametrize("sigma", [1e-20, 1e20])
def test_misra1a_with_extreme_sigma_has_the_certified_values(client: TestClient,
                                                             sigma: float) -> None:
    """A common σ of 1e±20 only scales the theoretical covariance (by σ²): the iteration
    still reaches NIST's certified values (it once stopped at the start values at 1e20)."""
    out = ok(client.post(URL, json={"model": "b1*(1-exp(-b2*x))", "variables": {"x": MISRA_X},
                                    "observations": MISRA_Y, "covariance": {"sigma": sigma},
                                    "parameters": {"b1": 500, "b2": 1e-4}}))
    p = out["parameters"]
    assert p["values"] == pytest.approx(MISRA_B, rel=1e-7)
    assert p["std_empirical"] == pytest.approx(MISRA_SD, rel=1e-6)
    assert out["convergence"]["iterations"] > 1
    rss = out["variance_factor"]["estimate"] * 12 * sigma**2
    assert rss == pytest.approx(MISRA_RSS, rel=1e-8)

# -- implicit ----------------------------------------------------------------------------------
def test_implicit_example_is_the_orthogonal_fit(client: TestClient,
                                                orthogonal_fit: np.ndarray) -> None:
    out = ok(client.post(URL, json=IMPLICIT_EXAMPLE))
    assert out["parameters"]["names"] == ["xc", "yc", "r"]
    np.testing.assert_allclose(out["parameters"]["values"], orthogonal_fit, atol=1e-7)
    xc, yc, r = orthogonal_fit
    d = np.hypot(np.array(CX) - xc, np.array(CY) - yc) - r
    vf = out["variance_factor"]
    assert vf["redundancy"] == 3
    assert vf["estimate"] == pytest.approx((d @ d) / 0.02 ** 2 / 3, rel=1e-6)
    # residuals are point-major [vx_0, vy_0, vx_1, …]; corrected points lie on the circle
    v = np.array(out["residuals"]).reshape(6, 2)
    np.testing.assert_allclose(np.hypot(v[:, 0], v[:, 1]), np.abs(d), atol=1e-7)
    corrected = np.column_stack([CX, CY]) + v
    np.testing.assert_allclose(np.array(out["fitted"]).reshape(6, 2), corrected, atol=1e-10)
    xc_, yc_, r_ = out["parameters"]["values"]
    np.testing.assert_allclose(np.hypot(corrected[:, 0] - xc_, corrected[:, 1] - yc_), r_,
                               atol=1e-8)
    assert len(out["diagnostics"]) == 6
    assert out["convergence"]["converged"] is True
    EstimationResponse.model_validate(out)


@pytest.mark.parametrize("covariance", [
    {"sigma": 0.02},
    {"per_variable": {"x": {"sigma": 0.02}, "y": {"sigmas": [0.02] * 6}}},
    {"blocks": [[[0.0004, 0.0], [0.0, 0.0004]]] * 6},
])
def test_implicit_covariance_forms_agree(client: TestClient, covariance) -> None:
    ref = ok(client.post(URL, json=IMPLICIT_EXAMPLE))
    out = ok(client.post(URL, json={**CIRCLE, "covariance": covariance}))
    np.testing.assert_allclose(out["parameters"]["values"], ref["parameters"]["values"],
                               rtol=1e-9)
    np.testing.assert_allclose(out["covariance"]["theoretical"],
                               ref["covariance"]["theoretical"], rtol=1e-6)


def test_constraint_as_list(client: TestClient) -> None:
    ref = ok(client.post(URL, json=IMPLICIT_EXAMPLE))
    out = ok(client.post(URL, json={**IMPLICIT_EXAMPLE,
                                    "constraint": [IMPLICIT_EXAMPLE["constraint"]]}))
    np.testing.assert_allclose(out["parameters"]["values"], ref["parameters"]["values"],
                               rtol=1e-12)
    doc = problem(client.post(URL, json={**IMPLICIT_EXAMPLE, "constraint": []}), 422,
                  "invalid_input")
    assert doc["errors"][0]["path"] == "constraint"


def test_implicit_per_variable_is_point_major(client: TestClient) -> None:
    """σ_x ≠ σ_y: swapping the variables' σ must matter, and match blocks diag(σx², σy²)."""
    per = ok(client.post(URL, json={**CIRCLE, "covariance": {
        "per_variable": {"x": {"sigma": 0.01}, "y": {"sigma": 0.05}}}}))
    blocks = ok(client.post(URL, json={**CIRCLE, "covariance": {
        "blocks": [[[0.01 ** 2, 0.0], [0.0, 0.05 ** 2]]] * 6}}))
    swapped = ok(client.post(URL, json={**CIRCLE, "covariance": {
        "per_variable": {"x": {"sigma": 0.05}, "y": {"sigma": 0.01}}}}))
    np.testing.assert_allclose(per["parameters"]["values"], blocks["parameters"]["values"],
                               rtol=1e-9)
    assert not np.allclose(per["parameters"]["values"], swapped["parameters"]["values"],
                           rtol=1e-6)


def test_implicit_zero_sigma_holds_values_fixed(client: TestClient) -> None:
    out = ok(client.post(URL, json={**CIRCLE, "covariance": {
        "per_variable": {"x": {"sigma": 0.0}, "y": {"sigma": 0.02}}}}))
    v = np.array(out["residuals"]).reshape(6, 2)
    np.testing.assert_allclose(v[:, 0], 0.0, atol=1e-12)
    assert np.abs(v[:, 1]).max() > 1e-4
    xc, yc, r = out["parameters"]["values"]
    np.testing.assert_allclose(np.hypot(np.array(CX) - xc, np.array(CY) + v[:, 1] - yc), r,
                               atol=1e-8)


def test_implicit_negative_sigma_path(client: TestClient) -> None:
    doc = problem(client.post(URL, json={**CIRCLE, "covariance": {
        "per_variable": {"x": {"sigma": -0.1}, "y": {"sigma": 0.02}}}}), 422,
        "invalid_covariance")
    assert doc["errors"][0]["path"] == "covariance.per_variable.x.sigma"
    doc = problem(client.post(URL, json={**CIRCLE, "covariance": {
        "per_variable": {"x": {"sigma": 0.1}, "y": {"sigmas": [0.1, 0.1, -0.1, 0.1, 0.1, 0.1]}}}
    }), 422, "invalid_covariance")
    assert doc["errors"][0]["path"] == "covariance.per_variable.y.sigmas[2]"
    assert "point 2" in doc["detail"]


def test_implicit_per_variable_names(client: TestClient) -> None:
    doc = problem(client.post(URL, json={**CIRCLE, "covariance": {
        "per_variable": {"x": {"sigma": 0.1}}}}), 422, "invalid_input")
    assert doc["errors"][0]["path"] == "covariance.per_variable"
    assert "y" in doc["detail"]
    doc = problem(client.post(URL, json={**CIRCLE, "covariance": {
        "per_variable": {"x": {"sigma": 0.1}, "y": {"sigma": 0.1}, "z": {"sigma": 0.1}}}}),
        422, "invalid_input")
    assert doc["errors"][0]["path"] == "covariance.per_variable.z"
    doc = problem(client.post(URL, json={**CIRCLE, "covariance": {
        "per_variable": {"x": {"sigma": 0.1}, "y": {"sigmas": [0.1] * 5}}}}), 422,
        "invalid_input")
    assert doc["errors"][0]["path"] == "covariance.per_variable.y.sigmas"


def test_implicit_blocks_wrong_size(client: TestClient) -> None:
    doc = problem(client.post(URL, json={**CIRCLE, "covariance": {
        "blocks": [[[1.0]]] * 6}}), 422, "invalid_input")
    assert doc["errors"][0]["path"] == "covariance.blocks[0]"


def test_implicit_observed_lengths(client: TestClient) -> None:
    doc = problem(client.post(URL, json={**CIRCLE, "observed": {"x": CX, "y": CY[:5]}}), 422,
                  "invalid_input")
    assert doc["errors"][0]["path"] == "observed.y"


# -- request structure -------------------------------------------------------------------------
@pytest.mark.parametrize("change, message", [
    ({"constraint": "x-a"}, "exactly one of model, constraint"),
    ({"model": None}, "exactly one of model, constraint"),
    ({"observed": {"x": [1.0]}}, "observed is for implicit models"),
    ({"observations": None}, "needs observations"),
    ({"covariance": {"per_variable": {"x": {"sigma": 1}}}}, "per_variable is for implicit"),
])
def test_explicit_or_implicit(client: TestClient, change: dict, message: str) -> None:
    body = {k: v for k, v in {**EXPLICIT_EXAMPLE, **change}.items() if v is not None}
    doc = problem(client.post(URL, json=body), 422, "validation_error")
    assert message in doc["errors"][0]["detail"]


def test_implicit_rejects_sigmas(client: TestClient) -> None:
    doc = problem(client.post(URL, json={**CIRCLE, "covariance": {"sigmas": [0.1] * 12}}), 422,
                  "validation_error")
    assert "sigma, per_variable or blocks" in doc["errors"][0]["detail"]


@pytest.mark.parametrize("field, value", [("max_iterations", 0), ("max_iterations", 10001),
                                          ("max_iterations", 2.5), ("tolerance", 0),
                                          ("tolerance", -1e-6)])
def test_iteration_limits(client: TestClient, field: str, value) -> None:
    doc = problem(client.post(URL, json={**EXPLICIT_EXAMPLE, field: value}), 422,
                  "validation_error")
    assert doc["errors"][0]["path"] == field


def test_unsafe_expression(client: TestClient) -> None:
    doc = problem(client.post(URL, json={**EXPLICIT_EXAMPLE,
                                         "model": "__import__('os').system('true')"}), 422,
                  "invalid_expression")
    assert doc["errors"][0]["path"].startswith("model")


def test_unused_parameter(client: TestClient) -> None:
    doc = problem(client.post(URL, json={**EXPLICIT_EXAMPLE,
                                         "start": {"b1": 500, "b2": 1e-4, "b3": 1}}), 422,
                  "invalid_input")
    assert doc["errors"][0]["path"] == "start.b3"


def test_not_converged_carries_history(client: TestClient) -> None:
    doc = problem(client.post(URL, json={**EXPLICIT_EXAMPLE, "max_iterations": 1}), 422,
                  "not_converged")
    assert isinstance(doc["history"], list) and doc["history"]
    assert all(isinstance(h, dict) for h in doc["history"])


def _plane_points() -> np.ndarray:
    rng = np.random.default_rng(21)
    n = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    u = np.linalg.svd(n[None, :])[2][1:].T                  # two directions in the plane
    return 1.7 * n + rng.uniform(-2, 2, (30, 2)) @ u.T + rng.normal(0, 0.01, (30, 3))


@pytest.mark.parametrize("extra", [{"unit_vectors": [["n1", "n2", "n3"]]},
                                   {"parameter_constraints": ["n1**2 + n2**2 + n3**2 - 1"]}])
def test_plane_with_unit_normal_is_total_least_squares(client: TestClient, extra) -> None:
    P = _plane_points()
    body = {"constraint": "n1*x + n2*y + n3*z - d",
            "observed": {"x": P[:, 0].tolist(), "y": P[:, 1].tolist(), "z": P[:, 2].tolist()},
            "parameters": {"n1": 0.35, "n2": -0.45, "n3": 0.75, "d": 1.6},
            "covariance": {"sigma": 0.01}, **extra}
    doc = ok(client.post(URL, json=body))
    c = P.mean(axis=0)
    w, V = np.linalg.eigh((P - c).T @ (P - c))                 # independent closed form
    n = V[:, 0] * np.sign(V[:, 0] @ doc["parameters"]["values"][:3])
    np.testing.assert_allclose(doc["parameters"]["values"][:3], n, atol=1e-9)
    assert doc["parameters"]["values"][3] == pytest.approx(n @ c, abs=1e-9)
    assert doc["variance_factor"]["redundancy"] == 30 - 3
    assert doc["variance_factor"]["omega"] == pytest.approx(w[0] / 0.01**2, rel=1e-8)
    S = np.array(doc["covariance"]["theoretical"])[:3, :3]
    assert np.linalg.norm(S @ n) < 1e-10 * np.linalg.norm(S)   # singular along the normal


def test_unit_vector_options_are_checked(client: TestClient) -> None:
    P = _plane_points()
    body = {"constraint": "n1*x + n2*y + n3*z - d",
            "observed": {"x": P[:, 0].tolist(), "y": P[:, 1].tolist(), "z": P[:, 2].tolist()},
            "parameters": {"n1": 0.35, "d": 1.6, "n2": -0.45, "n3": 0.75},
            "unit_vectors": [["n1", "n2", "n3"]]}
    doc = problem(client.post(URL, json=body), 422, "invalid_input")
    assert "consecutive" in doc["detail"]
    body = {**CIRCLE, "unit_vectors": [["xc", "nope"]]}
    problem(client.post(URL, json=body), 422, "invalid_input")
    bad = {"model": "b1*x", "variables": {"x": [1, 2, 3]}, "observations": [1, 2, 3],
           "parameters": {"b1": 1.0}, "unit_vectors": [["b1"]]}
    problem(client.post(URL, json=bad), 422, "validation_error")

"""``/v1/gauge/s-transform`` and ``/v1/gauge/compare`` through HTTP: the OpenAPI examples
against independent dense oracles (the square's normal matrix built here, S from an H of our
own — S depends only on the span of H and on W), the client method, and bad input as
problem+json with field paths."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import linalg

from app.main import create_app
from app.settings import Settings
from baarda.client import Client
from schemas.gauge import (
    COMPARE_EXAMPLE,
    LEVELLING_EXAMPLE,
    NETWORK_EXAMPLE,
    REGULAR_EXAMPLE,
    SQUARE,
    SQUARE_COVARIANCE,
)
from tests.api import strict_json

CLIENT = TestClient(create_app(Settings(max_parameters=50)))
ST, CMP = "/v1/gauge/s-transform", "/v1/gauge/compare"
X = np.array(SQUARE)


def square_normals() -> np.ndarray:
    """Six distances of the braced square, σ = 1 mm (so N⁻¹ is in mm²)."""
    pairs = [(i, j) for i in range(4) for j in range(i + 1, 4)]
    A = np.zeros((6, 8))
    for r, (i, j) in enumerate(pairs):
        e = (X[j] - X[i]) / np.linalg.norm(X[j] - X[i])
        A[r, 2 * i:2 * i + 2], A[r, 2 * j:2 * j + 2] = -e, e
    return A.T @ A


def own_rigid_basis() -> np.ndarray:
    """Translations and an un-centred, unscaled rotation (−y, x): same span as the engine's."""
    H = np.zeros((8, 3))
    H[0::2, 0] = 1
    H[1::2, 1] = 1
    H[0::2, 2], H[1::2, 2] = -X[:, 1], X[:, 0]
    return H


def oracle(Sigma: np.ndarray, H: np.ndarray, w: np.ndarray) -> np.ndarray:
    S = np.eye(len(w)) - H @ np.linalg.inv(H.T @ np.diag(w) @ H) @ H.T @ np.diag(w)
    return S @ Sigma @ S.T


def ok(r) -> dict:
    assert r.status_code == 200, r.text
    return strict_json(r)


def test_example_covariance_is_the_held_network() -> None:
    N = square_normals()
    keep = [2, 4, 5, 6, 7]                                   # A and y_B held
    np.testing.assert_allclose(np.array(SQUARE_COVARIANCE)[np.ix_(keep, keep)],
                               np.linalg.inv(N[np.ix_(keep, keep)]), atol=1e-14)


def test_levelling_example_exact() -> None:
    doc = ok(CLIENT.post(ST, json=LEVELLING_EXAMPLE))
    np.testing.assert_allclose(doc["covariance"],
                               np.array([[0, 0, 0], [0, 2, 1], [0, 1, 2]]) / 3, atol=1e-12)
    assert doc["gauge"]["datum_points"] == ["1"] and doc["gauge"]["weights"] == [1, 0, 0]
    assert doc["checks"]["input_gauge_residual"] < 1e-15
    assert "K-transformation" in doc["note"]
    two = ok(CLIENT.post(ST, json={**LEVELLING_EXAMPLE, "datum_points": ["2", "3"]}))
    np.testing.assert_allclose(two["covariance"],
                               np.array([[9, 0, 0], [0, 3, -3], [0, -3, 3]]) / 18, atol=1e-12)


def test_network_example_minimum_norm_and_corrections() -> None:
    doc = ok(CLIENT.post(ST, json=NETWORK_EXAMPLE))
    N = square_normals()
    P = np.linalg.pinv(N, hermitian=True, rtol=1e-10)
    np.testing.assert_allclose(doc["covariance"], P, atol=1e-12)        # w = 1: pinv
    H, w = own_rigid_basis(), np.ones(8)
    np.testing.assert_allclose(doc["covariance"], oracle(np.array(SQUARE_COVARIANCE), H, w),
                               atol=1e-12)
    S = np.eye(8) - H @ np.linalg.inv(H.T @ H) @ H.T
    np.testing.assert_allclose(doc["transformed"], S @ np.array(NETWORK_EXAMPLE["x"]),
                               atol=1e-12)
    c = doc["checks"]
    assert c["rank"] == c["expected_rank"] == 5 and c["SH"] < 1e-14 and c["HtWSigma"] < 1e-14
    assert doc["gauge"]["freedoms"] == ["translation x", "translation y", "rotation"]
    np.testing.assert_allclose(doc["gauge"]["centroid"], [50, 50])
    np.testing.assert_allclose(doc["std"], np.sqrt(np.diag(P)), atol=1e-12)
    # datum C and D by name, and the same from explicit H and weights
    by_name = ok(CLIENT.post(ST, json={**NETWORK_EXAMPLE, "datum_points": ["C", "D"]}))
    w = np.array([0, 0, 0, 0, 1, 1, 1, 1.0])
    np.testing.assert_allclose(by_name["covariance"],
                               oracle(np.array(SQUARE_COVARIANCE), H, w), atol=1e-12)
    explicit = ok(CLIENT.post(ST, json={"covariance": SQUARE_COVARIANCE, "H": H.tolist(),
                                        "weights": w.tolist()}))
    np.testing.assert_allclose(explicit["covariance"], by_name["covariance"], atol=1e-12)
    assert explicit["gauge"]["freedoms"] == ["freedom 0", "freedom 1", "freedom 2"]
    named = ok(CLIENT.post(ST, json={**NETWORK_EXAMPLE, "gauge_type": None,
                                     "freedoms": ["translation x", "translation y",
                                                  "rotation"]}))
    np.testing.assert_allclose(named["covariance"], doc["covariance"], atol=1e-12)


def test_regular_example_equals_fixing() -> None:
    doc = ok(CLIENT.post(ST, json=REGULAR_EXAMPLE))
    N = square_normals()
    keep = [0, 1, 2, 3, 6]
    assert doc["parameters"] == keep
    np.testing.assert_allclose(doc["covariance"], np.linalg.inv(N[np.ix_(keep, keep)]),
                               atol=1e-12)
    assert doc["checks"]["HtWSigma"] is None


def test_compare_examples_and_properties() -> None:
    doc = ok(CLIENT.post(CMP, json=COMPARE_EXAMPLE))
    J = linalg.null_space(own_rigid_basis().T)
    C = np.array(SQUARE_COVARIANCE)
    lam = linalg.eigh(J.T @ C @ J, J.T @ J, eigvals_only=True)          # Q = 1 mm² · I
    np.testing.assert_allclose(doc["eigenvalues"], lam, atol=1e-12)
    assert doc["lambda_max"] == pytest.approx(lam[-1]) and doc["precise_enough"] is True
    f = np.array(doc["worst_function"]["coefficients"])
    assert (f @ C @ f) / (f @ f) == pytest.approx(lam[-1], rel=1e-10)
    assert doc["worst_function"]["multiplicity"] == int(np.sum(lam > lam[-1] * (1 - 1e-9)))
    # C = Q: λ = 1; C = Q/4: 0.25; explicit Q = generated Q; C in another gauge: same λ
    P = ok(CLIENT.post(ST, json=NETWORK_EXAMPLE))["covariance"]
    same = ok(CLIENT.post(CMP, json={**COMPARE_EXAMPLE, "criterion": P}))
    np.testing.assert_allclose(same["eigenvalues"], 1.0, atol=1e-10)
    quarter = ok(CLIENT.post(CMP, json={**COMPARE_EXAMPLE, "criterion": (4 * C).tolist()}))
    np.testing.assert_allclose(quarter["eigenvalues"], 0.25, atol=1e-10)
    assert quarter["precise_enough"] is True
    explicit = ok(CLIENT.post(CMP, json={**COMPARE_EXAMPLE,
                                         "criterion": np.eye(8).tolist()}))
    np.testing.assert_allclose(explicit["eigenvalues"], doc["eigenvalues"], atol=1e-12)
    other = ok(CLIENT.post(CMP, json={**COMPARE_EXAMPLE, "covariance": P}))
    np.testing.assert_allclose(other["eigenvalues"], doc["eigenvalues"], atol=1e-12)
    worse = ok(CLIENT.post(CMP, json={**COMPARE_EXAMPLE,
                                      "criterion": {"kind": "isotropic", "sigma": 0.5}}))
    np.testing.assert_allclose(worse["lambda_max"], 4 * lam[-1], rtol=1e-12)
    assert worse["precise_enough"] is False and "less precise" in worse["verdict"]


def test_client_methods_local() -> None:
    with Client() as c:
        r = c.gauge_s_transform(LEVELLING_EXAMPLE)
        assert r.covariance[1][1] == pytest.approx(2 / 3, abs=1e-12)
        q = c.gauge_compare(COMPARE_EXAMPLE)
        assert q.precise_enough


# -- bad input ------------------------------------------------------------------------------------
SIM = {**NETWORK_EXAMPLE, "gauge_type": "similarity"}
TRANS = {**NETWORK_EXAMPLE, "gauge_type": "translation"}
ASYM = [row[:] for row in SQUARE_COVARIANCE]
ASYM[2][4] = 0.5
BIG = {"covariance": np.eye(60).tolist(), "gauge_type": "translation",
       "coordinates": [[float(i), 0.0] for i in range(30)]}
CASES: list[tuple[str, str, dict[str, Any], int, str, str | None, str | None]] = [
    # (name, url, body, status, code, errors[].path, phrase in detail)
    ("one-datum-point-rigid", ST, {**NETWORK_EXAMPLE, "datum_points": ["A"]},
     422, "rank_deficient", "datum_points", "HᵀWH is singular"),
    ("similarity-too-many-freedoms", ST, SIM, 422, "invalid_input", "covariance", "defect"),
    ("partial-h", ST, TRANS, 422, "rank_deficient", "covariance", "partial H"),
    ("wrong-input-gauge", ST, {**NETWORK_EXAMPLE, "input_weights": [1] * 8}, 422,
     "invalid_input", "input_weights", "stated input gauge"),
    ("coordinates-mismatch", ST, {**NETWORK_EXAMPLE, "coordinates": SQUARE[:3]}, 422,
     "invalid_input", "coordinates", "parameters"),
    ("non-symmetric", ST, {**NETWORK_EXAMPLE, "covariance": ASYM}, 422, "invalid_covariance",
     "covariance", "symmetric"),
    ("unknown-datum-point", ST, {**NETWORK_EXAMPLE, "datum_points": ["A", "Z"]}, 422,
     "invalid_input", "datum_points[1]", "unknown point"),
    ("weights-out-of-range", ST, {**NETWORK_EXAMPLE, "weights": [1, 1, 1, 1, 1, 1, 1, 2]},
     422, "invalid_input", "weights[7]", "[0, 1]"),
    ("regular-datum-points-count", ST, {**REGULAR_EXAMPLE, "datum_parameters": None,
                                        "datum_points": ["C", "D"]},
     422, "invalid_input", "datum_points", "exactly k = 3"),
    ("regular-h1-singular", ST, {**REGULAR_EXAMPLE, "datum_parameters": [0, 2, 4]}, 422,
     "rank_deficient", "datum_parameters", "H₁"),
    ("h-wrong-rows", ST, {"covariance": SQUARE_COVARIANCE, "H": [[1, 0]] * 7}, 422,
     "invalid_input", "H", "U = 8"),
    ("two-gauges", ST, {**NETWORK_EXAMPLE, "H": [[1, 0]] * 8}, 422, "validation_error", None,
     "exactly one of"),
    ("no-coordinates", ST, {"covariance": SQUARE_COVARIANCE, "gauge_type": "rigid"}, 422,
     "validation_error", None, "coordinates"),
    ("singular-criterion", CMP, {**COMPARE_EXAMPLE, "criterion": np.zeros((8, 8)).tolist()},
     422, "invalid_covariance", "criterion", "criterion"),
    ("criterion-shape", CMP, {**COMPARE_EXAMPLE, "criterion": np.eye(7).tolist()}, 422,
     "invalid_input", "criterion", "8×8"),
    ("criterion-without-sigma", CMP, {**COMPARE_EXAMPLE, "criterion": {"kind": "isotropic"}},
     422, "invalid_input", "criterion.sigma", "sigma"),
    ("too-many-parameters", ST, BIG, 413, "limit_exceeded", "covariance", "at most 50"),
    ("gauge-type-dimension", ST, {**LEVELLING_EXAMPLE, "gauge_type": "rigid"}, 422,
     "invalid_input", "gauge_type", "2D, 3D points"),
]


@pytest.mark.parametrize(("name", "url", "body", "status", "code", "path", "phrase"), CASES,
                         ids=[c[0] for c in CASES])
def test_bad_input(name: str, url: str, body: dict, status: int, code: str, path: str | None,
                   phrase: str | None) -> None:
    body = {k: v for k, v in body.items() if v is not None}
    r = CLIENT.post(url, json=body)
    assert r.status_code == status, r.text[:2000]
    assert r.headers["content-type"] == "application/problem+json"
    doc = strict_json(r)
    assert doc["code"] == code and doc["instance"] == url, doc
    if phrase is not None:
        assert phrase in doc["detail"] or any(phrase in e["detail"] for e in doc.get(
            "errors", [])), doc
    if path is not None:
        assert path in [e["path"] for e in doc["errors"]], doc["errors"]


def test_rank_deficient_names_the_free_freedoms() -> None:
    doc = strict_json(CLIENT.post(ST, json={**NETWORK_EXAMPLE, "datum_points": ["A"]}))
    assert doc["code"] == "rank_deficient"
    (combo,) = doc["null_space"]                   # the rotation about A is left free
    assert "rotation" in combo
    assert "rotation" in doc["detail"]

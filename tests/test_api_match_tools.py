"""The matching-tool endpoints over HTTP: every OpenAPI example answers 200 with strict JSON
that parses into the response model, the answers carry the seed's test vectors (computed
independently in the engine tests), bad input is a problem document with the field path, and
the client methods call them."""

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import app
from baarda.client import Client
from schemas import match_tools as m
from tests.api import strict_json

client = TestClient(app)
ROUTES = {"/v1/match/triplet-check": m.TripletCheckResponse,
          "/v1/match/local-affinity": m.LocalAffinityResponse,
          "/v1/match/surface-slope": m.SurfaceSlopeResponse,
          "/v1/filters/noise-suppression": m.NoiseSuppressionResponse}


def _examples():
    spec = client.get("/openapi.json").json()
    for path in ROUTES:
        op = spec["paths"][path]["post"]
        assert "422" in op["responses"]
        for name, ex in op["requestBody"]["content"]["application/json"]["examples"].items():
            yield pytest.param(path, ex["value"], id=f"{path}:{name}")


@pytest.mark.parametrize(("path", "body"), list(_examples()))
def test_every_example_is_answered(path, body):
    r = client.post(path, json=body)
    assert r.status_code == 200, r.text
    ROUTES[path].model_validate(strict_json(r))


def test_answers_carry_the_seed_vectors():
    doc = strict_json(client.post("/v1/match/local-affinity", json=m.LOCAL_AFFINITY_EXAMPLE))
    p = doc["points"][0]
    np.testing.assert_allclose(p["A"], [[1.03842951, 0.0661511], [0.0118025, 0.93068412]],
                               atol=1e-8)
    assert p["decomposition"]["condition_number"] == pytest.approx(1.14479816, abs=1e-8)
    assert np.degrees(p["decomposition"]["rotation_svd"]) == pytest.approx(-1.580993, abs=1e-6)
    assert len(p["decomposition_std"]) == 8 and p["window"]["max_error"] <= p["window"]["bound"]
    doc = strict_json(client.post("/v1/match/surface-slope", json=m.SLOPE_RECTIFIED_EXAMPLE))
    np.testing.assert_allclose(doc["plane"], [10.0, 0.3, -0.2], atol=1e-12)
    # σ(A0) = (c B_X/a0²) σ(a0) = 0.8/0.0064 · 0.001 = 0.125 (30.9)
    assert doc["std"][0] == pytest.approx(0.125, rel=1e-12)
    doc = strict_json(client.post("/v1/match/surface-slope", json=m.SLOPE_GENERAL_EXAMPLE))
    np.testing.assert_allclose(doc["plane"], [10.0, 0.25, -0.1], atol=2e-3)   # rounded input
    doc = strict_json(client.post("/v1/filters/noise-suppression",
                                  json=m.NOISE_BINOMIAL_EXAMPLE))
    assert doc["c2"] == pytest.approx(35 / 128, rel=1e-14)
    doc = strict_json(client.post("/v1/filters/noise-suppression", json=m.NOISE_KERNEL_EXAMPLE))
    assert doc["c2"] == pytest.approx(0.23046875, rel=1e-14)
    doc = strict_json(client.post("/v1/filters/noise-suppression", json=m.NOISE_GAUSS_EXAMPLE))
    assert doc["approximation"]["c2"] == pytest.approx(1 / (2 * np.pi * 1.7**6), rel=1e-12)
    assert doc["sigma_filtered"] == pytest.approx(2.0 * doc["c"], rel=1e-12)
    doc = strict_json(client.post("/v1/match/triplet-check", json=m.TRIPLET_SHIFT_EXAMPLE))
    np.testing.assert_allclose(doc["misclosure"], [0.05, 0.05], atol=1e-12)   # p12 + p23 − p13
    # Σ_cc = Σ1 + Σ2 + Σ3 + 2 Cov(1, 2)
    np.testing.assert_allclose(doc["covariance"], [[0.0015, 0.0001], [0.0001, 0.002]],
                               atol=1e-15)
    assert doc["test"]["degrees_of_freedom"] == 2 and doc["test"]["accepted"]


def _problem(path, body, code, loc):
    r = client.post(path, json=body)
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    doc = r.json()
    assert doc["code"] == code, doc
    assert loc in [e["loc"] for e in doc.get("errors", [])], doc


def test_bad_input_names_the_field():
    T = m.TRIPLET_EXAMPLE
    bad = [dict(t) for t in T["transformations"]]
    bad[0]["parameters"] = [1.0, 0.0]
    _problem("/v1/match/triplet-check", {**T, "transformations": bad}, "invalid_input",
             ["transformations", 0, "parameters"])
    bad = [dict(t) for t in T["transformations"]]
    C = np.array(bad[2]["covariance"])
    C[0, 1] = 1e-3
    bad[2]["covariance"] = C.tolist()
    _problem("/v1/match/triplet-check", {**T, "transformations": bad}, "invalid_covariance",
             ["transformations", 2, "covariance"])
    _problem("/v1/match/triplet-check", {**T, "correlation": -0.9}, "invalid_covariance",
             ["correlation"])
    L = m.LOCAL_AFFINITY_EXAMPLE
    _problem("/v1/match/local-affinity", {**L, "homography": [[1, 2, 3], [2, 4, 6], [0, 0, 1]]},
             "degenerate_configuration", ["homography"])
    _problem("/v1/match/local-affinity", {**L, "homography": [[-1, 0, 0], [0, 1, 0], [0, 0, 1]],
                                          "covariance": None},
             "degenerate_configuration", ["points", 0])
    _problem("/v1/match/local-affinity", {**L, "covariance": np.eye(7).tolist()},
             "invalid_input", ["covariance"])
    _problem("/v1/match/local-affinity", {**L, "homography": [[1, 0], [0, 1]]},
             "invalid_input", ["homography"])
    R = m.SLOPE_RECTIFIED_EXAMPLE["rectified"]
    _problem("/v1/match/surface-slope", {"rectified": {**R, "covariance": (-np.eye(3)).tolist()}},
             "invalid_covariance", ["rectified", "covariance"])
    G = m.SLOPE_GENERAL_EXAMPLE["general"]
    _problem("/v1/match/surface-slope", {"general": {**G, "base": [-1.0, -0.05, 0.0]}},
             "degenerate_configuration", ["general", "points"])
    _problem("/v1/match/surface-slope", {"rectified": R, "general": G}, "validation_error", [])
    _problem("/v1/filters/noise-suppression", {"filter": "box", "dimension": 1, "size": 3,
                                               "derivative": "x"},
             "invalid_input", ["derivative"])
    _problem("/v1/filters/noise-suppression", {"filter": "box", "dimension": 3, "size": 3},
             "validation_error", ["dimension"])


def test_client_methods():
    with Client() as c:
        r = c.match_triplet_check(m.TRIPLET_EXAMPLE)
        assert isinstance(r, m.TripletCheckResponse) and r.test.degrees_of_freedom == 6
        assert isinstance(c.match_local_affinity(m.LOCAL_AFFINITY_EXAMPLE),
                          m.LocalAffinityResponse)
        assert isinstance(c.match_surface_slope(m.SLOPE_GENERAL_EXAMPLE), m.SurfaceSlopeResponse)
        f = c.filters_noise_suppression(m.NOISE_BINOMIAL_EXAMPLE)
        assert f.c2 == pytest.approx(35 / 128)

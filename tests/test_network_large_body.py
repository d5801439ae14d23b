"""A large ``POST /v1/adjust/network`` body (above ``strict_json.OFF_LOOP_BYTES``) takes the
body ``StrictJSONMiddleware`` decoded and runs with the cyclic GC paused: the answer is the
engine's for the same request decoded afresh, errors keep their field paths, and the GC is
on again afterwards."""

from __future__ import annotations

import copy
import gc

import numpy as np
import orjson
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from app.strict_json import OFF_LOOP_BYTES
from bench.network_generator import generate_network
from engine.network import adjust_network
from schemas.network import NetworkRequest

CLIENT = TestClient(create_app(Settings()))
URL = "/v1/adjust/network"
BODY = {**generate_network(120, seed=5).request, "solver": "sparse"}


def test_large_body_answers_the_engine_result_and_restores_the_gc():
    payload = orjson.dumps(BODY)
    assert len(payload) > OFF_LOOP_BYTES
    assert gc.isenabled()
    r = CLIENT.post(URL, content=payload, headers={"Content-Type": "application/json"})
    assert r.status_code == 200, r.text[:500]
    assert gc.isenabled()
    doc = r.json()
    result = adjust_network(NetworkRequest.model_validate(orjson.loads(payload)).spec())
    got = np.array([p["coordinates"] for p in doc["points"]])
    names = [p["name"] for p in doc["points"]]
    assert names == list(result.point_names)
    np.testing.assert_allclose(got, result.coordinates, rtol=0, atol=1e-9)
    assert doc["variance_factor"]["estimate"] == result.variance_factor.estimate


def test_large_body_error_keeps_its_field_path_and_restores_the_gc():
    body = copy.deepcopy(BODY)
    body["observations"][700]["to"] = "nowhere"
    r = CLIENT.post(URL, json=body)
    assert r.status_code == 422, r.text[:500]
    assert gc.isenabled()
    problem = r.json()
    assert "nowhere" in problem["detail"]
    assert "700" in orjson.dumps(problem).decode()

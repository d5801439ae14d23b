"""Every worked example in the OpenAPI document is a valid request: it answers 200 with a
strict JSON body (no NaN or Infinity), and every POST endpoint has at least one example."""

import json

import pytest
from fastapi.testclient import TestClient

from app.main import app

client = TestClient(app)
SPEC = app.openapi()


def _examples():
    for path, ops in SPEC["paths"].items():
        op = ops.get("post")
        if op is None:
            continue
        content = op["requestBody"]["content"]["application/json"]
        examples = content.get("examples") or {}
        assert examples, f"{path} has no worked example"
        for name, ex in examples.items():
            # a path parameter takes the example's name (the motion examples are named after
            # their operation)
            url = path.replace("{operation}", name)
            yield pytest.param(url, ex["value"], id=f"{path}:{name}")


def _reject(token):
    raise AssertionError(f"non-JSON constant {token} in the response")


@pytest.mark.parametrize("path, body", list(_examples()))
def test_example_answers_200_with_strict_json(path, body):
    r = client.post(path, json=body)
    assert r.status_code == 200, r.text[:500]
    if r.headers["content-type"].startswith("text/html"):      # /v1/report: the HTML page
        assert r.text.startswith("<!DOCTYPE html>")
        return
    json.loads(r.text, parse_constant=_reject)

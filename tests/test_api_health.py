"""Service endpoints and the OpenAPI document."""

from __future__ import annotations

import numpy
import pytest
import scipy
from fastapi.testclient import TestClient

from app.main import app, create_app
from app.settings import Settings
from baarda.version import __version__


@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings()))


def test_health(client: TestClient) -> None:
    r = client.get("/v1/health")
    assert r.status_code == 200
    assert r.json() == {"status": "ok"}
    assert r.headers["content-type"] == "application/json"


def test_version(client: TestClient) -> None:
    r = client.get("/v1/version")
    assert r.status_code == 200
    assert r.json() == {"name": "baarda", "version": __version__, "numpy": numpy.__version__,
                        "scipy": scipy.__version__}


def test_module_level_app() -> None:
    assert app.title == "baarda"
    assert app.version == __version__
    paths = set(app.openapi()["paths"])
    assert {"/v1/health", "/v1/version", "/v1/adjust/linear", "/v1/fit/expression"} <= paths


def test_docs_page(client: TestClient) -> None:
    r = client.get("/docs")
    assert r.status_code == 200
    assert "swagger-ui" in r.text.lower()
    assert "/openapi.json" in r.text


def test_openapi_examples(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    assert spec["info"]["title"] == "baarda" and spec["info"]["version"] == __version__
    linear = spec["paths"]["/v1/adjust/linear"]["post"]
    ex = linear["requestBody"]["content"]["application/json"]["examples"]["regression"]["value"]
    assert ex["observations"] == [0.1271, 1.8932, 3.0604, 10.9139]
    assert ex["design_matrix"] == [[1, -1], [1, 1], [1, 2], [1, 14]]
    assert ex["covariance"] == {"sigma": 0.5}
    fit = spec["paths"]["/v1/fit/expression"]["post"]
    examples = fit["requestBody"]["content"]["application/json"]["examples"]
    assert examples["explicit"]["value"]["model"] == "b1*(1-exp(-b2*x))"
    assert examples["explicit"]["value"]["start"] == {"b1": 500, "b2": 1e-4}
    assert examples["implicit"]["value"]["constraint"] == "(x-xc)**2+(y-yc)**2-r**2"
    assert len(examples["implicit"]["value"]["observed"]["x"]) == 6
    for op in (linear, fit):
        assert "application/problem+json" in op["responses"]["422"]["content"]
        ref = op["responses"]["200"]["content"]["application/json"]["schema"]["$ref"]
        assert ref.endswith("/EstimationResponse")
    schemas = spec["components"]["schemas"]
    assert schemas["LinearAdjustmentRequest"]["additionalProperties"] is False
    assert schemas["LinearAdjustmentRequest"]["examples"][0]["options"] == {"delta0": 4}


def test_examples_run(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    for path, name in [("/v1/adjust/linear", "regression"), ("/v1/fit/expression", "explicit"),
                       ("/v1/fit/expression", "implicit")]:
        body = spec["paths"][path]["post"]["requestBody"]["content"]["application/json"][
            "examples"][name]["value"]
        r = client.post(path, json=body)
        assert r.status_code == 200, (path, name, r.text)
        assert r.json()["summary"]["verdict"] in {"ok", "weak"}


def test_the_version_is_written_once() -> None:
    """pyproject.toml takes the version from baarda/version.py (no second copy to forget)."""
    import tomllib
    from pathlib import Path

    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {
        "attr": "baarda.version.__version__"}

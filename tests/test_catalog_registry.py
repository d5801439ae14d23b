"""The one registry of point models (app/catalog.py): every registered model has its fit,
design and check routes, worked examples with stored answers, and its name in the schemas'
list; the routes are generated from the entries, not written per model."""

from __future__ import annotations

import importlib
import typing

import pytest
from fastapi.routing import APIRoute

from app.catalog import POINT_MODELS, catalog_model
from app.main import ROUTER_MODULES, app
from schemas.catalog import CATALOG_POINT_MODEL_NAMES
from schemas.check import CatalogProblem
from schemas.compare import PointCandidate
from schemas.examples import load

SPEC = app.openapi()
STORED = load()
OWNERS = {(r.path, m): name for name in ROUTER_MODULES
          for r in importlib.import_module(f"app.routers.{name}").router.routes
          if isinstance(r, APIRoute) for m in r.methods}
"""(path, method) → the router module that serves it."""


def test_the_schemas_list_the_registered_names():
    assert tuple(POINT_MODELS) == CATALOG_POINT_MODEL_NAMES
    for model in (CatalogProblem, PointCandidate):
        assert typing.get_args(model.model_fields["model"].annotation) == tuple(POINT_MODELS)


@pytest.mark.parametrize("name", list(POINT_MODELS))
def test_every_registered_model_has_its_routes_and_examples(name):
    entry = POINT_MODELS[name]
    assert entry.examples, f"{name}: no worked example for /v1/fit/{name}"
    for path in (f"/v1/fit/{name}", f"/v1/design/{name}"):
        assert (path, "POST") in OWNERS, f"{name}: no route {path}"
        examples = SPEC["paths"][path]["post"]["requestBody"]["content"][
            "application/json"]["examples"]
        assert examples, f"{path}: no request example"
        assert set(STORED.get(path, {})) == set(examples), f"{path}: stored answers missing"
    fit = SPEC["paths"][f"/v1/fit/{name}"]["post"]
    assert fit["operationId"] == f"{name}_v1_fit_{name}_post"
    assert set(fit["requestBody"]["content"]["application/json"]["examples"]) == {
        e.name for e in entry.examples}
    assert SPEC["paths"][f"/v1/design/{name}"]["post"]["operationId"] == (
        f"design_{name}_v1_design_{name}_post")
    model, fitter = catalog_model(name)
    assert callable(fitter) and len(model.parameter_names) > 0
    assert entry.design_example.value["points"], f"{name}: no planned points"


def test_the_fit_routes_come_from_the_registry_alone():
    """No hand-written point-model router: the fit routes of the catalog's point models are
    those the registry generates (app/routers/point_models.py)."""
    from app.routers import point_models

    generated = {r.path for r in point_models.router.routes}
    assert generated == {f"/v1/fit/{n}" for n in POINT_MODELS}
    for n in POINT_MODELS:
        assert OWNERS[(f"/v1/fit/{n}", "POST")] == "point_models"
        assert OWNERS[(f"/v1/design/{n}", "POST")] == "design"


@pytest.mark.parametrize("name", list(POINT_MODELS))
def test_every_registered_model_is_a_monte_carlo_problem(name):
    """The check route takes every registered model (its first worked example, a few
    samples): the names of the check's schema are the registry's."""
    from fastapi.testclient import TestClient

    body = {"catalog": {"model": name, **POINT_MODELS[name].examples[0].value},
            "samples": 12, "seed": 3}
    r = TestClient(app).post("/v1/check/monte-carlo", json=body)
    assert r.status_code == 200, r.text[:300]
    samples = r.json()["samples"]
    assert samples["done"] == 12 and samples["used"] + sum(samples["failed"].values()) == 12

"""The typed geometry of an answer (issue 16 item 4): the engine's result carries one frozen
dataclass per model (``engine.geometry``), the serialisation layer turns it into the model's
class of ``schemas.geometry`` (``extra="forbid"``), and no untyped member comes back."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from app.catalog import POINT_MODELS, catalog_model
from app.main import app
from engine.covariance import covariance_or_sigma
from engine.geometry import Block, ModelGeometry, Quantity
from schemas import geometry as geo
from schemas.catalog import point_model_response

client = TestClient(app)


@pytest.mark.parametrize("name", list(POINT_MODELS))
def test_point_model_result_carries_its_frozen_geometry_dataclass(name):
    entry = POINT_MODELS[name]
    model, fit = catalog_model(name)
    example = entry.examples[0].value
    P = np.asarray(example["points"], dtype=float)
    cov = covariance_or_sigma(None, (example.get("covariance") or {}).get("sigma"), P.size)
    r = fit(P, cov)
    g = r.geometry
    assert type(g) is model.geometry_type and isinstance(g, ModelGeometry)
    assert g.model == name and set(g.blocks) <= set(model.geometry_type.block_names)
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.start = None
    for block in g.blocks.values():
        assert isinstance(block, Block)
        assert all(isinstance(q, Quantity) for q in block.quantities.values())
        assert isinstance(block.covariance, np.ndarray)
        assert block.covariance.shape == (len(block.order),) * 2
    assert entry.geometry is geo.GEOMETRY_BY_MODEL[name]
    assert entry.response is point_model_response(name)


def test_circle_geometry_is_the_propagated_parameter_covariance():
    """centre and radius are the parameters themselves (J = I): their block covariance is the
    parameter covariance, the std its diagonal's root, the empirical one scaled by σ̂0²."""
    P = np.array([[1.0, 0.02], [0.0, 1.01], [-0.99, 0.0], [0.01, -1.0], [0.71, 0.7]])
    _model, fit = catalog_model("circle2d")
    r = fit(P, sigma=0.01)
    circle = r.geometry["circle"]
    np.testing.assert_allclose(circle.covariance, r.covariance_theoretical, rtol=1e-12)
    np.testing.assert_allclose(circle["center"].value, r.values[:2], rtol=0, atol=0)
    assert circle["radius"].std == pytest.approx(np.sqrt(r.covariance_theoretical[2, 2]),
                                                 rel=1e-12)
    s0 = r.variance_factor.estimate
    np.testing.assert_allclose(circle.covariance_empirical, s0 * r.covariance_theoretical,
                               rtol=1e-12)
    assert circle.order == ("center[0]", "center[1]", "radius")


def test_answer_validates_against_the_model_class_and_refuses_extra_members():
    body = POINT_MODELS["circle2d"].examples[0].value
    doc = client.post("/v1/fit/circle2d", json=body).json()
    assert "extras" not in doc
    g = doc["geometry"]
    assert g["model"] == "circle2d" and set(g) == {"model", "circle", "segment", "start"}
    point_model_response("circle2d").model_validate(doc)
    with pytest.raises(ValidationError):
        geo.Circle2dGeometry.model_validate({**g, "unexpected": 1})
    with pytest.raises(ValidationError):                 # the discriminator picks the class
        point_model_response("circle2d").model_validate(
            {**doc, "geometry": {**g, "model": "line2d"}})


def test_design_and_formula_answers_have_typed_geometry():
    d = client.post("/v1/design/circle2d",
                    json=POINT_MODELS["circle2d"].design_example.value).json()
    assert "extras" not in d
    geo.DesignGeometry.model_validate(d["geometry"])
    assert d["geometry"]["parameters_from"] in ("given", "fit of the planned points")
    body = {"model": "b1*(1-exp(-b2*x))", "variables": {"x": [1, 2, 3, 5, 7, 10]},
            "observations": [0.5, 0.9, 1.2, 1.6, 1.8, 1.9], "start": {"b1": 2, "b2": 0.3}}
    e = client.post("/v1/fit/expression", json=body)
    assert e.status_code == 200, e.text
    assert e.json()["geometry"] == {"model": "expression", "formula": "b1*(1-exp(-b2*x))"}


def test_planarity_without_redundancy_validates():
    """A rarer shape of a member: the planarity test without redundancy (three points: no
    test, a reason) is still its class."""
    body = {"points": [[0, 0, 1], [1, 0, 1.1], [0, 1, 0.9]], "covariance": {"sigma": 0.01}}
    r = client.post("/v1/fit/plane3d", json=body)
    assert r.status_code == 200, r.text
    doc = r.json()
    planarity = doc["geometry"]["planarity"]
    assert planarity["redundancy"] == 0 and planarity["test"] is None and planarity["reason"]
    point_model_response("plane3d").model_validate(doc)

"""The geometry of an answer (``schemas.geometry``): the engine's typed geometry
(``engine.geometry``) as the JSON document of its response class, and the catalog's answer
(``schemas.catalog.CatalogResponse``): the estimation document plus ``geometry`` (each
derived quantity with both covariances) and ``representation``."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from engine.geometry import Block, ModelGeometry, PointsBlock, Quantity
from engine.result import EstimationResult

from .. import serialize
from ..problems import json_safe


def quantity_document(q: Quantity) -> dict[str, Any]:
    return {"value": q.value, "std": q.std, "std_empirical": q.std_empirical}


def block_document(b: Block | PointsBlock) -> dict[str, Any]:
    """One representation: its quantities (value, std, std_empirical), ``order``,
    ``covariance`` (theoretical, empirical), ``representation`` and its additions."""
    if isinstance(b, PointsBlock):
        return {"points": b.points, "std": b.std, "std_empirical": b.std_empirical,
                "covariance": {"theoretical": b.covariance, "empirical": b.covariance_empirical},
                "order": list(b.order), "representation": b.representation}
    return {**{name: quantity_document(q) for name, q in b.quantities.items()},
            "order": list(b.order),
            "covariance": {"theoretical": b.covariance, "empirical": b.covariance_empirical},
            "representation": b.representation, **b.extra}


def geometry_members(g: ModelGeometry) -> dict[str, Any]:
    """The model's own members of ``g`` (all but its blocks and parameter representation;
    an optional member only when it is set)."""
    return {f.name: getattr(g, f.name) for f in fields(g)
            if f.name not in ("blocks", "parameter_representation")
            and not (f.default is None and getattr(g, f.name) is None)}


def model_geometry_document(g: ModelGeometry) -> dict[str, Any]:
    """``g`` as its ``schemas.geometry`` class: ``model`` (the discriminator), one member per
    representation (block) and the model's own members."""
    return json_safe({"model": g.model,
                      **{name: block_document(b) for name, b in g.blocks.items()},
                      **geometry_members(g)})


def geometry_document(result: EstimationResult) -> dict[str, Any]:
    """The estimation document plus ``geometry`` and ``representation``."""
    g = result.geometry
    doc = serialize.estimation(result)
    doc["representation"] = {
        "parameters": {"order": list(result.parameter_names),
                       "description": g.parameter_representation},
        **{name: {"order": list(b.order), "description": b.representation}
           for name, b in g.blocks.items()},
    }
    return doc

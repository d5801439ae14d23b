"""The catalog's answer (``schemas.catalog.CatalogResponse``): the estimation document plus
``geometry`` (each derived quantity with both covariances) and ``representation``."""

from __future__ import annotations

from typing import Any

from engine.result import EstimationResult

from .. import serialize
from ..problems import json_safe


def geometry_document(result: EstimationResult) -> dict[str, Any]:
    """The estimation document plus ``geometry`` and ``representation``."""
    extras = dict(result.extras)
    geometry = extras.pop("geometry", {})
    extras.pop("ambient_parameters", None)
    description = extras.pop("parameter_representation", "")
    result.extras = extras
    doc = serialize.estimation(result)
    doc["geometry"] = json_safe(geometry)
    doc["representation"] = {
        "parameters": {"order": list(result.parameter_names),
                       "description": description},
        **{name: {"order": block["order"], "description": block["representation"]}
           for name, block in geometry.items()},
    }
    return doc

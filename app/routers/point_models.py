"""``POST /v1/fit/<name>`` for every point model of the registry ``app.catalog.POINT_MODELS``
(circle, ellipse, line, plane, sphere, cylinder): geometric (maximum-likelihood) fits of
points that are each one observation group, through the one dispatcher
(``app.estimation.run``: snooping, robust estimation, RANSAC, priors, variance components)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Depends

from ..adapters.points import points_problem
from ..catalog import POINT_MODELS, PointModelEntry
from ..documents.catalog import geometry_document
from ..estimation import run
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["catalog"])


def fit_points(name: str, req) -> dict:
    """A points request through the registered point model ``name`` (runs in a worker
    thread)."""
    return run(points_problem(name, req), req.options, geometry_document)


def _fit_route(entry: PointModelEntry) -> None:
    name = entry.name

    async def endpoint(req, settings) -> ORJSONResponse:
        return await estimate(lambda: fit_points(name, req), settings)

    # real objects, not strings: the entry is local to this function
    endpoint.__annotations__ = {
        "req": Annotated[entry.request, Body(openapi_examples={
            e.name: {"summary": e.summary, "value": e.value} for e in entry.examples})],
        "settings": Annotated[Settings, Depends(get_settings)], "return": ORJSONResponse}
    endpoint.__name__ = name                        # operationId <name>_v1_fit_<name>_post
    endpoint.__doc__ = entry.description
    router.post(f"/{name}", response_model=entry.response, responses=ESTIMATION_ERRORS,
                summary=entry.summary)(endpoint)


for _entry in POINT_MODELS.values():
    _fit_route(_entry)

"""``POST /v1/fit/intersection2d``: the point nearest to several uncertain lines (Horn 1.1(f),
5.6, corrected), a Gauss–Helmert model with one observation group per line."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from schemas.catalog import CatalogResponse
from schemas.intersection2d import IntersectionRequest

from ..adapters.intersection import intersection_problem
from ..documents.catalog import geometry_document
from ..estimation import run
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["catalog"])

# Horn 5.6: the three lines of a calibration mark centred near (12, 7.5), each from the two
# opposite threshold crossings on a sampling circle of radius 3 (σ 0.02 across, 0.005 rad)
EXAMPLE = {"lines": [
    {"point": [12.01, 7.482], "direction": [1.0, 0.0], "sigma_offset": 0.02,
     "sigma_angle": 0.005},
    {"point": [11.985, 7.51], "direction": [0.5, 0.866], "sigma_offset": 0.02,
     "sigma_angle": 0.005},
    {"point": [12.02, 7.525], "direction": [-0.5, 0.866], "sigma_offset": 0.02,
     "sigma_angle": 0.005}]}

# the same point from three homogeneous lines a x + b y + c = 0 (e.g. from /v1/fit/line2d)
HOMOGENEOUS_EXAMPLE = {"lines": [
    {"homogeneous": [0.0, 1.0, -7.49], "covariance": [[2.5e-5, 0, 0], [0, 0, 0], [0, 0, 4e-4]]},
    {"homogeneous": [0.866, -0.5, -6.67], "covariance": [[1e-5, 1.7e-5, 0],
                                                         [1.7e-5, 3e-5, 0], [0, 0, 4e-4]]},
    {"point": [12.02, 7.5], "direction": [-0.5, 0.866],
     "covariance": [[4e-4, 1e-5], [1e-5, 2.5e-5]]}]}


def intersection_document(result) -> dict[str, Any]:
    """The catalog answer plus the representation of the lines' observations."""
    reps = result.geometry.observation_representation
    doc = geometry_document(result)
    doc["geometry"].pop("observation_representation")
    doc["representation"]["observations"] = {"order": ["offset", "angle"],
                                             "description": reps}
    return doc


def solve(req: IntersectionRequest) -> dict[str, Any]:
    return run(intersection_problem(req), req.options, intersection_document)


@router.post("/intersection2d", response_model=CatalogResponse, responses=ESTIMATION_ERRORS,
             summary="The point nearest to several uncertain lines")
async def intersection2d(
    req: Annotated[IntersectionRequest, Body(openapi_examples={
        "calibration_mark": {"summary": "Horn 5.6: the centre of a three-line mark",
                             "value": EXAMPLE},
        "homogeneous": {"summary": "Lines as homogeneous vectors with 3×3 covariances (and one "
                                   "in point form)", "value": HOMOGENEOUS_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """The maximum-likelihood point on all lines: each line is one observation group (its
    offset across itself and its direction angle, with their covariance), so a line's lateral
    uncertainty grows with the distance from where it was measured. Returns the point with
    both covariances, the self-diagnosis per line (test of each line's distance from the
    point), and `geometry.point` with the error ellipse, the distances from the lines and the
    conditioning of the directions. (Nearly) parallel lines are a 422
    `degenerate_configuration` that reports the angle between them. Through the one
    dispatcher: `options.outliers = "snooping"` removes rejected lines one by one,
    `options.robust` downweights them, `options.variance_components` estimates one factor per
    set of lines, `priors` adds prior knowledge of the point (`options.ransac` is refused:
    see the schema)."""
    return await estimate(lambda: solve(req), settings)

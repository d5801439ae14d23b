"""``POST /v1/fit/triangulation``: a 3D point from rays and/or views (Förstner ch. 39) with
covariance, per-ray tests, and the rule-of-thumb precision of Förstner ch. 38 beside the
achieved one."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from schemas.catalog import CatalogResponse
from schemas.triangulation import TriangulationRequest

from ..adapters.triangulation import triangulation_problem
from ..documents.catalog import geometry_document
from ..estimation import run
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["catalog"])

# three cameras (f = 800 px, principal point (320, 240)) 0.5–1 m apart, 5 m from the point
# (0.3, −0.2, 5.0); image points with 0.3 px noise
VIEWS_EXAMPLE = {
    "views": [
        {"P": [[783.0069, 0.0, 359.5834, 391.5034], [-11.995, 800.0, 239.7001, -5.9975],
               [-0.05, 0.0, 0.9988, -0.025]], "point": [489.49, 207.95], "sigma": 0.3},
        {"P": [[814.9935, 0.0, 279.6167, -407.4968], [11.995, 800.0, 239.7001, -5.9975],
               [0.05, 0.0, 0.9988, -0.025]], "point": [247.92, 207.5], "sigma": 0.3},
        {"P": [[800.0, 0.0, 320.0, -64.0], [0.0, 800.0, 240.0, -368.0],
               [0.0, 0.0, 1.0, -0.2]], "point": [370.27, 140.13],
         "covariance": [[0.09, 0.02], [0.02, 0.16]]},
    ]}

# three theodolite-like stations observing a target near (12, 7.5, 3.2), σ = 0.2 mrad
RAYS_EXAMPLE = {
    "rays": [
        {"center": [0.0, 0.0, 1.5], "direction": [0.841855, 0.526342, 0.119351],
         "sigma_angle": 0.0002},
        {"center": [20.0, 0.0, 1.5], "direction": [-0.720882, 0.675888, 0.153309],
         "sigma_angle": 0.0002},
        {"center": [10.0, 18.0, 1.6], "direction": [0.184905, -0.971557, 0.147945],
         "sigma_angle": 0.0002},
    ]}


def solve(req: TriangulationRequest) -> dict[str, Any]:
    return run(triangulation_problem(req), req.options, geometry_document)


@router.post("/triangulation", response_model=CatalogResponse, responses=ESTIMATION_ERRORS,
             summary="3-D point from rays and/or views (multi-view triangulation)")
async def triangulation(
    req: Annotated[TriangulationRequest, Body(openapi_examples={
        "views": {"summary": "Three calibrated cameras with image points (pixels)",
                  "value": VIEWS_EXAMPLE},
        "rays": {"summary": "Three stations with observed directions (σ = 0.2 mrad)",
                 "value": RAYS_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Maximum-likelihood triangulation (Förstner ch. 39, corrected): each ray or view is one
    observation group of two — a ray's direction error in the tangent plane of its observed
    direction (radians), a view's reprojection error (pixels) — tested with the full
    self-diagnosis. `geometry.point` gives the point with both covariances, per ray the depth,
    range, distance and angle to the estimate, the parallax, the eigenvalues of the normal
    matrix, and `precision`: the rule of thumb of Förstner (38.14) (predicted lateral and depth
    standard deviations) beside the achieved ones. Fewer than two rays, parallel rays (point
    at infinity, with the parallax angle), a zero baseline and a point behind a camera are
    answered with 422. Through the one dispatcher: `options.outliers = "snooping"` removes
    rejected rays or views one by one, `options.robust` downweights them,
    `options.variance_components` estimates one factor per named set (e.g. rays and views),
    `priors` adds prior knowledge of X, Y, Z (`options.ransac` is refused: see the schema)."""
    return await estimate(lambda: solve(req), settings)

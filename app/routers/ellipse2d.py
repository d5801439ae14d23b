"""``POST /v1/fit/ellipse2d``: geometric ellipse fit with the uncertainty of centre, semi-axes
and angle, of the conic (Förstner ch. 23) and of the shape matrix."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from schemas.catalog import CatalogResponse, PointsRequest

from ..catalog import fit_points
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["catalog"])

# edge points of an ellipse in an image (pixels, σ = 0.5 px) over 240° of its perimeter:
# centre (412, 305), semi-axes 86 and 51, major axis at 0.52 rad
EXAMPLE = {"points": [[412.13, 249.41], [436.85, 259.32], [459.56, 275.2], [477.35, 295.32],
                      [488.15, 315.22], [490.89, 333.32], [485.45, 350.16], [472.55, 360.51],
                      [453.43, 365.83], [430.26, 365.36], [404.98, 357.97], [380.25, 345.61],
                      [358.56, 328.8], [344.03, 309.15]],
           "covariance": {"sigma": 0.5}}


def fit(req: PointsRequest) -> dict[str, Any]:
    """Request → engine (with the ellipse's degeneracy checks) → response document."""
    return fit_points("ellipse2d", req)


@router.post("/ellipse2d", response_model=CatalogResponse, responses=ESTIMATION_ERRORS,
             summary="Ellipse through 2-D points (geometric fit)")
async def ellipse2d(
    req: Annotated[PointsRequest, Body(openapi_examples={
        "image_edge": {"summary": "Edge points of an ellipse in an image (σ = 0.5 px)",
                       "value": EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Geometric (maximum-likelihood: Mahalanobis distances of the points to the curve)
    ellipse fit; every point is one observation group with its own covariance. Parameters:
    centre and radius matrix (cx, cy, rho, e1, e2), regular also for circles. `geometry`:
    `ellipse` (centre, semi-axes a ≥ b, major-axis angle in (−π/2, π/2], with a circularity
    test and `angle_determined`), `conic` (spectrally normalised 6-vector, rank-5 covariance),
    `conic_minimal` (Förstner (23.10)) and `shape_matrix`. Coincident or collinear points, points
    whose best conic is a hyperbola, parabola or pair of lines, and ellipses whose minor axis
    is not resolved from the points' scatter are a 422 `degenerate_configuration` naming the
    degeneracy (`conic_type`)."""
    return await estimate(lambda: fit(req), settings)

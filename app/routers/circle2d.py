"""``POST /v1/fit/circle2d``: geometric circle fit with centre/radius and circle-segment
uncertainty (Förstner ch. 33)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Depends

from schemas.catalog import CatalogResponse, PointsRequest

from ..catalog import fit_points
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["catalog"])

# a 0.6 rad arc of the circle with centre (2, −1) and radius 5, σ = 0.01
EXAMPLE = {"points": [[6.8923, -0.0199], [6.7742, 0.4818], [6.6167, 0.9482], [6.3824, 1.3893],
                      [6.1342, 1.8396], [5.8269, 2.2088], [5.474, 2.6028]],
           "covariance": {"sigma": 0.01}}

# fourteen points (σ = 0.01, simulated) on 4.6 rad of the circle with centre (12, −3) and radius
# 4, and six gross outliers (points 0, 1, 5, 6, 12, 17) uniform in the box around it
RANSAC_EXAMPLE = {
    "points": [[8.027, -6.3346], [15.5663, -1.4717], [8.4404, -1.2059], [12.3436, -6.9824],
               [15.4052, -0.9045], [16.722, -4.889], [14.8429, -6.3835], [14.4653, 0.147],
               [15.9132, -2.195], [11.8112, 0.9847], [10.9479, -6.8349], [9.2592, -0.0744],
               [11.0896, -0.8777], [10.4489, 0.6946], [8.6916, -5.2223], [8.0247, -2.5588],
               [9.6803, -6.2366], [14.9773, -2.764], [8.1134, -3.9565], [13.2236, 0.8233]],
    "covariance": {"sigma": 0.01},
    "options": {"ransac": {"seed": 42}}}


@router.post("/circle2d", response_model=CatalogResponse, responses=ESTIMATION_ERRORS,
             summary="Circle through 2-D points (geometric fit)")
async def circle2d(
    req: Annotated[PointsRequest, Body(openapi_examples={
        "short_arc": {"summary": "A short arc (0.6 rad): centre and radius are correlated "
                                 "−0.999, the segment representation is not",
                      "value": EXAMPLE},
        "ransac": {"summary": "20 points, 6 of them gross outliers: an MSAC start (fixed seed), "
                              "then the rigorous fit of the consensus",
                   "value": RANSAC_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Geometric (orthogonal-distance, maximum-likelihood) circle fit: every point is one
    observation group with its own covariance. Returns centre and radius (`geometry.circle`)
    and the circle segment at the tangent point nearest to the data (`geometry.segment`:
    offset across the tangent, direction, curvature), whose covariance stays well conditioned
    on short arcs. Collinear points are a 422 `degenerate_configuration`."""
    return await estimate(lambda: fit_points("circle2d", req), settings)

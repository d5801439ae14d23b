"""``POST /v1/fit/line2d``: straight line with errors in both coordinates (total least squares
as a Gauss–Helmert model, Horn 1.1 corrected)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from schemas.catalog import CatalogResponse, PointsRequest

from ..catalog import fit_points
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["catalog"])

# an edge x ≈ 2 (a vertical line), σ = 0.01 per coordinate, the third point measured with a
# covariance elongated along the edge
EXAMPLE = {"points": [[2.0131, -4.0], [1.9934, -2.5], [2.0046, -1.0], [1.9898, 0.5],
                      [2.0102, 2.0], [1.9957, 3.5], [2.0013, 5.0]],
           "covariance": {"blocks": [[[1e-4, 0], [0, 1e-4]], [[1e-4, 0], [0, 1e-4]],
                                     [[1e-4, 0], [0, 4e-4]], [[1e-4, 0], [0, 1e-4]],
                                     [[1e-4, 0], [0, 1e-4]], [[1e-4, 0], [0, 1e-4]],
                                     [[1e-4, 0], [0, 1e-4]]]}}

# fourteen points (σ = 0.02, simulated) on y = 0.5 x + 1, 0 ≤ x ≤ 13, and six gross outliers
# (points 0, 6, 13, 14, 15, 19) uniform in the box around them
RANSAC_EXAMPLE = {
    "points": [[2.0124, 8.3174], [3.009, 2.4878], [4.9945, 3.4818], [1.034, 1.5077],
               [9.014, 5.4945], [9.9819, 5.9974], [2.5637, -0.7155], [6.0202, 4.0375],
               [12.9941, 7.4734], [4.0152, 3.0124], [1.9777, 2.0366], [0.0336, 1.0015],
               [11.9902, 7.017], [12.7596, 3.668], [2.7845, 6.6381], [0.2843, -1.2275],
               [6.9873, 4.5343], [10.9783, 6.4946], [7.9883, 5.0157], [0.4357, 7.9272]],
    "covariance": {"sigma": 0.02},
    "options": {"ransac": {"seed": 42}}}


def fit(req: PointsRequest) -> dict[str, Any]:
    return fit_points("line2d", req)


@router.post("/line2d", response_model=CatalogResponse, responses=ESTIMATION_ERRORS,
             summary="Straight line through 2-D points with errors in both coordinates")
async def line2d(
    req: Annotated[PointsRequest, Body(openapi_examples={
        "vertical_edge": {"summary": "A vertical edge x ≈ 2 (φ = 0): the normal form has no "
                                     "singularity there, unlike y = m x + c",
                          "value": EXAMPLE},
        "ransac": {"summary": "20 points, 6 of them gross outliers: an MSAC start (fixed seed), "
                              "then the rigorous fit of the consensus",
                   "value": RANSAC_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Total-least-squares line (orthogonal, maximum-likelihood distances) through points that
    are each one observation group with their own (also anisotropic, correlated) covariance.
    Parameters: the Hessian normal form n·p = d, n = (cos φ, sin φ), order [phi, d]. Geometry:
    `line` (φ, d, with Horn's principal moments e1², e2² and form factor e1/e2),
    `homogeneous` (a, b, c) with its rank-2 covariance, and `centroid` (point of the line
    nearest to the weighted centroid, direction, and the uncorrelated covariance of the offset
    across the line and the direction angle — directly usable as a line of
    `/v1/fit/intersection2d`). Coincident points or an isotropic scatter (no direction) are
    a 422 `degenerate_configuration`."""
    return await estimate(lambda: fit(req), settings)

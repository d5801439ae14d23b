"""``POST /v1/fit/sphere3d``: geometric sphere fit through 3-D points with arbitrary point
covariances, centre/radius and cap representation, with the sphericity test."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from schemas.catalog import CatalogResponse, PointsRequest

from ..catalog import fit_points
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["catalog"])

# a reference sphere (r = 0.1 m, centre (1.25, −0.4, 0.9)) scanned from one side, σ = 0.5 mm
EXAMPLE = {"points": [[1.14923, -0.40024, 0.89951], [1.16184, -0.44741, 0.8996],
                      [1.16223, -0.39816, 0.85179], [1.16219, -0.35204, 0.89804],
                      [1.16163, -0.39937, 0.94862], [1.18707, -0.45415, 0.84387],
                      [1.18752, -0.34124, 0.84747], [1.18724, -0.3431, 0.95416],
                      [1.18774, -0.45517, 0.95523], [1.2141, -0.49248, 0.89966],
                      [1.21387, -0.36145, 0.81531], [1.21317, -0.3546, 0.98114]],
           "covariance": {"sigma": 0.0005}}


def fit(req: PointsRequest) -> dict[str, Any]:
    """A points request through the sphere model (runs in a worker thread)."""
    return fit_points("sphere3d", req)


@router.post("/sphere3d", response_model=CatalogResponse, responses=ESTIMATION_ERRORS,
             summary="Sphere through 3-D points (geometric fit, sphericity test)")
async def sphere3d(
    req: Annotated[PointsRequest, Body(openapi_examples={
        "reference_sphere": {"summary": "A reference sphere scanned from one side "
                                        "(a 70° cap), σ = 0.5 mm", "value": EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Geometric (orthogonal-distance, maximum-likelihood) sphere fit: constraint
    |p − c| − r = 0 per point, each point one observation group with its own 3×3 covariance.
    Returns centre and radius (`geometry.sphere`) and the cap at the sphere point nearest to
    the data (`geometry.cap`: offset along the normal, two tilts, curvature), well conditioned
    where centre and radius are almost perfectly correlated (small caps). `extras.sphericity`:
    Ω ~ χ²(I − 4) against the stated point precision, RMS and largest radial distance, σ̂₀.
    Fewer than 4 points, coincident, collinear or coplanar points are a 422."""
    return await estimate(lambda: fit(req), settings)

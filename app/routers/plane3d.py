"""``POST /v1/fit/plane3d``: plane through 3-D points with arbitrary point covariances
(Gauss–Helmert, Förstner ch. 19/20), presented in centroid form, with the planarity test."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from schemas.catalog import CatalogResponse, PointsRequest

from ..catalog import fit_points
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["catalog"])

# a roof patch (normal tilted 30° from the vertical), total-station points with σ = 3 mm
POINTS = [[12.0, 5.0009, 7.9992], [13.9973, 5.2584, 8.147], [16.0002, 4.8308, 7.8985],
          [17.9981, 5.0881, 8.0511], [12.5003, 7.1623, 9.2499], [14.5021, 7.4208, 9.3986],
          [16.4943, 6.9014, 9.0945], [18.1993, 7.2479, 9.3008], [13.0005, 6.1253, 8.6424],
          [16.9984, 6.2123, 8.7003]]
EXAMPLE = {"points": POINTS, "covariance": {"sigma": 0.003}}
# the same points from a laser scanner at the origin: 5 mm along the line of sight, 2 mm across
SCANNER_BLOCKS = [
    [[1.698e-05, 5.409e-06, 8.652e-06], [5.409e-06, 6.254e-06, 3.605e-06],
     [8.652e-06, 3.605e-06, 9.767e-06]],
    [[1.819e-05, 5.331e-06, 8.259e-06], [5.331e-06, 6.003e-06, 3.103e-06],
     [8.259e-06, 3.103e-06, 8.807e-06]],
    [[1.973e-05, 4.75e-06, 7.766e-06], [4.75e-06, 5.434e-06, 2.345e-06],
     [7.766e-06, 2.345e-06, 7.834e-06]],
    [[2.041e-05, 4.638e-06, 7.339e-06], [4.638e-06, 5.311e-06, 2.075e-06],
     [7.339e-06, 2.075e-06, 7.283e-06]],
    [[1.519e-05, 6.414e-06, 8.284e-06], [6.414e-06, 7.675e-06, 4.746e-06],
     [8.284e-06, 4.746e-06, 1.013e-05]],
    [[1.649e-05, 6.389e-06, 8.092e-06], [6.389e-06, 7.269e-06, 4.141e-06],
     [8.092e-06, 4.141e-06, 9.244e-06]],
    [[1.82e-05, 5.941e-06, 7.828e-06], [5.941e-06, 6.486e-06, 3.275e-06],
     [7.828e-06, 3.275e-06, 8.316e-06]],
    [[1.879e-05, 5.891e-06, 7.559e-06], [5.891e-06, 6.346e-06, 3.01e-06],
     [7.559e-06, 3.01e-06, 7.863e-06]],
    [[1.662e-05, 5.946e-06, 8.39e-06], [5.946e-06, 6.802e-06, 3.953e-06],
     [8.39e-06, 3.953e-06, 9.577e-06]],
    [[1.905e-05, 5.499e-06, 7.702e-06], [5.499e-06, 6.01e-06, 2.815e-06],
     [7.702e-06, 2.815e-06, 7.942e-06]]]
SCANNER_EXAMPLE = {"points": POINTS, "covariance": {"blocks": SCANNER_BLOCKS}}


def fit(req: PointsRequest) -> dict[str, Any]:
    """A points request through the plane model (runs in a worker thread)."""
    return fit_points("plane3d", req)


@router.post("/plane3d", response_model=CatalogResponse, responses=ESTIMATION_ERRORS,
             summary="Plane through 3-D points (centroid form, planarity test)")
async def plane3d(
    req: Annotated[PointsRequest, Body(openapi_examples={
        "roof": {"summary": "A roof patch, isotropic σ = 3 mm", "value": EXAMPLE},
        "scanner": {"summary": "The same points with laser-scanner covariances (5 mm along "
                               "the line of sight, 2 mm across: correlated coordinates)",
                    "value": SCANNER_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Maximum-likelihood plane through 3-D points, each with its own (also anisotropic,
    correlated) 3×3 covariance: the sum of the squared Mahalanobis distances
    (n·p − d)²/(nᵀΣn) is minimised (Gauss–Helmert model, Förstner ch. 19.3.2/20). The parameters
    are the Hessian form `nx, ny, nz, d` (plane n·X = d, covariance singular along [n; 0]);
    `start` takes them by name. `geometry.centroid` is the well-conditioned headline: the
    centroid (point of least cross-plane variance), the in-plane axes q1, q2 and the diagonal
    covariance of [offset, phi, psi]; `geometry.hessian` and `geometry.homogeneous` (the
    spherically normalised 4-vector with its rank-3 and reduced covariance) follow.
    `extras.planarity`: the planarity test Ω ~ χ²(I − 3) against the stated point precision
    (one-sided), the RMS and largest orthogonal distance, and σ̂₀. Fewer than 3 points,
    coincident or collinear points are a 422."""
    return await estimate(lambda: fit(req), settings)

"""``POST /v1/fit/camera``: DLT camera calibration (Horn 6.1–6.2 with normalisation, not
a34 = 1), refined rigorously, decomposed into calibration, rotation and projection centre with
their covariance."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from schemas.camera import CameraRequest
from schemas.catalog import CatalogResponse

from ..adapters.camera import camera_problem
from ..documents.catalog import geometry_document
from ..estimation import run
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["catalog"])

# Horn 6.5's typical arm-eye transform (θ = 30°, x0 = 30", ℓ = 50", α = β = 2000, u0 = v0 =
# 512): the tips of an octahedron (±8") and four more points in front of the camera, image
# points with σ = 0.5 units. det A = −1: the image frame is mirrored (focal_v < 0).
EXAMPLE = {
    "points_3d": [[20.7, 0.0, -10.0], [4.7, 0.0, -10.0], [12.7, 8.0, -10.0],
                  [12.7, -8.0, -10.0], [12.7, 0.0, -2.0], [12.7, 0.0, -18.0],
                  [7.27, 0.22, -11.5], [9.44, 5.3, -8.87], [10.05, -5.48, -14.27],
                  [6.83, -2.22, -15.69]],
    "points_2d": [[512.34, 385.72], [511.96, 616.32], [740.5, 511.05], [283.64, 511.02],
                  [512.29, 721.93], [512.51, 323.98], [517.91, 549.15], [659.23, 584.8],
                  [364.62, 447.22], [454.6, 460.53]],
    "covariance": {"sigma": 0.5},
    "predict": [[12.7, 0.0, -10.0]],
}


def solve(req: CameraRequest) -> dict[str, Any]:
    return run(camera_problem(req), req.options, geometry_document)


@router.post("/camera", response_model=CatalogResponse, responses=ESTIMATION_ERRORS,
             summary="Camera projection matrix from 3D–2D correspondences (DLT, refined)")
async def camera(
    req: Annotated[CameraRequest, Body(openapi_examples={
        "horn_6_5": {"summary": "Horn 6.5's arm-eye camera: 10 points, σ = 0.5 units",
                     "value": EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """The projection matrix P (unit 12-vector, sign with the points in front) by the
    Hartley-normalised DLT, refined by a Gauss–Helmert model on the image points (pixels,
    2×2 covariances; the 3D points fixed or, with `covariance_3d`, observed too). Each
    correspondence is one group in the self-diagnosis. `geometry.camera` gives K (focal
    lengths, skew, principal point), R (rotation vector with the covariance of a left small
    rotation) and the projection centre C with their joint covariance; `geometry.projection`
    the depth-normalised P; `geometry.predicted` the projections of `predict` points with
    their covariance. Fewer than 6 points, coplanar or collinear 3D points are answered with
    422. Through the one dispatcher: `options.outliers = "snooping"` removes rejected
    correspondences one by one, `options.robust` downweights them,
    `options.variance_components` estimates one factor per named set of correspondences
    (`priors` and `options.ransac` are refused: see the schema)."""
    return await estimate(lambda: solve(req), settings)

"""Request of ``POST /v1/fit/camera``: 3D–2D correspondences for a DLT camera calibration."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from .catalog import PointCovariance
from .common import EstimationOptions, Matrix, StrictModel, Vector


class CameraRequest(StrictModel):
    """At least 6 correspondences of 3D points (not all coplanar) and their image points;
    each correspondence is one observation group (its two reprojection constraints). There is
    no `priors` field (a 422 naming `priors`): the parameters are the homogeneous 12-vector of
    P, defined up to scale and estimated on the unit sphere, so a prior on its components has
    no meaning; prior knowledge of K, R or C would need that parametrisation."""

    points_3d: list[Vector] = Field(description="3D points [X, Y, Z] (object frame).",
                                    min_length=1)
    points_2d: list[Vector] = Field(description="Their image points [u, v] (pixels), in the "
                                                "same order.", min_length=1)
    covariance: PointCovariance | None = Field(
        None, description="Uncertainty of the image points (sigma, sigmas per point or 2×2 "
                          "blocks); default σ = 1 pixel.")
    covariance_3d: PointCovariance | None = Field(
        None, description="Uncertainty of the 3D points (sigma, sigmas per point or 3×3 "
                          "blocks); default: the 3D points are exact (fixed). A zero variance "
                          "holds a coordinate fixed.")
    predict: list[Vector] | None = Field(
        None, description="3D points to project with the estimated camera; their image "
                          "points come with a joint covariance (`geometry.predicted`).",
        max_length=1000)
    start: Matrix | None = Field(None, description="Start value for P (3×4, any scale); "
                                                   "default: the normalised DLT.")
    options: EstimationOptions | None = Field(
        None, description="Test options and the strategy: `outliers` (data snooping over the "
                          "correspondences), `robust` or `variance_components` (groups = "
                          "correspondence indices). `ransac` is not offered (a 422 naming "
                          "`options.ransac`): the dispatcher draws minimal samples only "
                          "through a point model's minimal solver, and the normalised DLT "
                          "needs no start; use `robust` (biweight) or `outliers`.")
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=1000)] = 100

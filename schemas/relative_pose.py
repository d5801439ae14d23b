"""Request of ``POST /v1/fit/relative-pose``: affine correspondences between two calibrated
views (points and local affinities with their uncertainty)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from .common import FiniteFloat, Matrix, ParametersOfInterest, StrictModel, TestOptions, Vector


class AffineCorrespondence(StrictModel):
    """One affine correspondence: one observation group of 8 values
    [x1, y1, x2, y2, a11, a21, a12, a22] (the affinity column-wise, seed convention), tested
    together (3 constraints in the general model, 6 in the rotation-only model)."""

    point1: Vector = Field(description="Point [x, y] in image 1 (normalised image coordinates, "
                                       "or pixels [u, v] when K1 is given).")
    point2: Vector = Field(description="Corresponding point [x, y] in image 2 (same units).")
    affinity: Matrix = Field(description="Local affinity A (2×2, rows [[a11, a12], [a21, a22]])"
                                         " mapping image-1 neighbourhoods to image 2: "
                                         "d point2 = A · d point1 (same units).")
    covariance: Matrix | None = Field(None, description="Full 8×8 covariance of [x1, y1, x2, "
                                                        "y2, a11, a21, a12, a22] (the affinity "
                                                        "column-wise).")
    point1_covariance: Matrix | None = Field(None, description="2×2 covariance of point1 "
                                             "(instead of covariance.sigma_point).")
    point2_covariance: Matrix | None = Field(None, description="2×2 covariance of point2.")
    affinity_covariance: Matrix | None = Field(None, description="4×4 covariance of [a11, a21, "
                                               "a12, a22] (column-wise vec A), e.g. from least "
                                               "squares matching; instead of "
                                               "covariance.sigma_affinity.")


class SigmaModel(StrictModel):
    """The default uncertainty of every correspondence without its own: independent, isotropic
    standard deviations of the point coordinates and of the affinity entries."""

    sigma_point: Annotated[FiniteFloat, Field(gt=0)] | None = Field(
        None, description="Standard deviation of each point coordinate (units of the points).")
    sigma_affinity: Annotated[FiniteFloat, Field(gt=0)] | None = Field(
        None, description="Standard deviation of each affinity entry (dimensionless for equal "
                          "units in both images).")


class PoseStart(StrictModel):
    """Start values of the general model."""

    rotation_vector: Vector = Field(description="Rotation vector of R (radians), X₂ = R(X − b).")
    baseline: Vector = Field(description="Baseline direction b in the camera-1 frame (any "
                                         "length > 0).")


class RelativePoseRequest(StrictModel):
    """Two or more affine correspondences between two calibrated views. Camera 1 is [I | 0];
    X₂ = R (X − b) with b the direction of the second projection centre (|b| = 1), E = S(b) Rᵀ,
    x̃1ᵀ E x̃2 = 0. Normalised image coordinates are x = X/Z, y = Y/Z of the camera frame
    (x right, y down, z the viewing direction); pixels [u, v] = (column, row) relate to them by
    K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]."""

    correspondences: list[AffineCorrespondence] = Field(description="The affine "
                                                                    "correspondences (≥ 2).")
    K1: Matrix | None = Field(None, description="Calibration matrix of camera 1 (3×3, last row "
                                                "[0, 0, 1]): the points and affinities are in "
                                                "pixels. Omitted: normalised coordinates.")
    K2: Matrix | None = Field(None, description="Calibration matrix of camera 2 (default: K1).")
    covariance: SigmaModel | None = Field(
        None, description="Default uncertainty for correspondences without their own. Every "
                          "correspondence needs one: the zero-baseline test and the variance "
                          "factor test rest on it.")
    model: Literal["auto", "general", "rotation_only"] = Field(
        "auto", description="`auto`: test the zero-baseline hypothesis and answer with the "
                            "rotation-only model when it is accepted, else with the general "
                            "model; `general` / `rotation_only`: that model.")
    start: PoseStart | None = Field(None, description="Start of the general model (default: "
                                                      "multi-start with cheirality).")
    parameters_of_interest: ParametersOfInterest = None
    options: TestOptions | None = None
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=1000)] = 100

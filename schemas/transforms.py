"""Requests of the transformation endpoints (``/v1/fit/transform2d``, ``/v1/fit/transform3d``):
point pairs with the uncertainty of both point sets, and optional points to transfer."""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import ConfigDict, Field, model_validator

from .catalog import CatalogOptions, PointCovariance
from .common import (
    Matrix,
    ParametersOfInterest,
    Renamed,
    StrictModel,
    Vector,
    any_of_nonempty,
    schema_rules,
)


class TransformRequest(Renamed):
    """Pairs (source_i, target_i) with target_i = T(source_i); each pair is one observation
    group of the self-diagnosis."""

    source: list[Vector] = Field(min_length=1, description="Source points (list of "
                                                           "coordinate lists).")
    target: list[Vector] = Field(min_length=1, description="Target points, one per source "
                                                           "point, in the same order.")
    source_covariance: PointCovariance | None = Field(
        None, description="Uncertainty of the source points. Omitted: the source is fixed "
                          "(error-free; Gauss–Markov model). Given: both point sets are "
                          "observed (Gauss–Helmert model).")
    target_covariance: PointCovariance | None = Field(
        None, description="Uncertainty of the target points (default σ = 1).")
    transfer: list[Vector] | None = Field(
        None, description="Points to map with the estimated transformation; the response "
                          "gives them with their covariance in `geometry.transfer`.")
    transfer_covariance: PointCovariance | None = Field(
        None, description="Uncertainty of the transfer points (omitted: exact).")
    parameters_of_interest: ParametersOfInterest = None
    options: CatalogOptions | None = Field(
        None, description="Test options; `outliers` (data snooping) and `ransac` (RANSAC / "
                          "MSAC over the pairs) for point pairs without `planes`.")
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=1000)] = 100


class Transform2DRequest(TransformRequest):
    RENAMED: ClassVar[dict[str, str]] = {"kind": "model"}

    model: Literal["rigid", "similarity", "affine", "homography"] = Field(
        description="rigid (angle, tx, ty); similarity (a, b, c, d of Förstner (6.62)); affine "
                    "(a11, a12, a21, a22, tx, ty); homography (unit 3×3 H, 8 degrees of "
                    "freedom).")


class PlanePair(StrictModel):
    """A plane correspondence in Hessian form n·x = d with |n| = 1: target = T(source), normals
    oriented consistently (n_t = R n_s; affine: n_t a positive multiple of A⁻ᵀ n_s)."""

    source: Vector = Field(min_length=4, max_length=4,
                           description="Source plane [nx, ny, nz, d], |n| = 1.")
    target: Vector = Field(min_length=4, max_length=4,
                           description="Target plane [nx, ny, nz, d], |n| = 1.")
    source_covariance: Matrix | None = Field(
        None, description="4×4 covariance of the source plane [nx, ny, nz, d] (may be "
                          "singular along [n, 0]; it is projected onto the tangent space of "
                          "the unit normal plus d). Omitted: the source plane is fixed.")
    target_covariance: Matrix = Field(
        description="4×4 covariance of the target plane [nx, ny, nz, d] (projected likewise).")


class Transform3DRequest(TransformRequest):
    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        any_of_nonempty("source", "planes")))
    RENAMED: ClassVar[dict[str, str]] = {"kind": "model"}

    model: Literal["rigid", "similarity", "affine"] = Field(
        description="rigid (rotation, translation); similarity (rotation, translation, "
                    "scale); affine (3×3 matrix and translation).")
    source: list[Vector] = Field(default_factory=list, description=(
        "Source points (list of coordinate lists); may be empty when `planes` are given."))
    target: list[Vector] = Field(default_factory=list, description=(
        "Target points, one per source point, in the same order."))
    planes: list[PlanePair] | None = Field(
        None, min_length=1, description=(
            "Plane correspondences beside or instead of the points (rigid, similarity and "
            "affine; Förstner ch. 19.5/21). Each pair is one observation group with three "
            "constraints, listed after the point pairs in the diagnostics. An affinity needs "
            "e.g. 4 planes in general position, or 3 points and 3 planes. With planes, "
            "`options` offers `outliers`, `robust` and `variance_components` over the point "
            "and plane pairs; `options.ransac` does not (a 422 naming `options.ransac`): its "
            "minimal samples are drawn from point pairs through their minimal solver, which "
            "plane pairs do not have. There is no `priors` field (a 422 naming `priors`): "
            "the parameters are estimated on the rotation manifold and reported in the "
            "original frame from the centred estimate, so a Gaussian on their components is "
            "not a distribution of the estimated quantities."))

    @model_validator(mode="after")
    def _points_or_planes(self):
        if not self.planes and not self.source:
            raise ValueError("give point pairs (source, target) or plane pairs (planes)")
        return self

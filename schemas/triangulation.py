"""Request of ``POST /v1/fit/triangulation``: rays (centre and direction with angular
uncertainty) and/or views (projection matrix and image point with pixel uncertainty)."""

from __future__ import annotations

from typing import Annotated

from pydantic import ConfigDict, Field, model_validator

from .common import (
    EstimationOptions,
    FiniteFloat,
    Matrix,
    ParametersOfInterest,
    StrictModel,
    Vector,
    any_of_nonempty,
    at_most_one,
    one_of,
    schema_rules,
)
from .priors import Priors


class Ray(StrictModel):
    """A ray from a known centre in an observed direction; one observation group of two
    (the direction error across the direction, 2 degrees of freedom)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        one_of("sigma_angle", "direction_covariance")))

    center: Vector = Field(description="Projection centre [x, y, z] (fixed).")
    direction: Vector = Field(description="Observed direction [dx, dy, dz] from the centre "
                                          "towards the point (any length > 0).")
    sigma_angle: FiniteFloat | None = Field(None, description="Isotropic angular standard "
                                                              "deviation of the direction "
                                                              "(radians).")
    direction_covariance: Matrix | None = Field(None, description="3×3 covariance of the "
                                                "given direction vector; only its part across "
                                                "the direction matters (it may be singular "
                                                "along the direction).")

    @model_validator(mode="after")
    def _one_form(self) -> Ray:
        if (self.sigma_angle is None) == (self.direction_covariance is None):
            raise ValueError("ray: give exactly one of sigma_angle and direction_covariance")
        return self


class View(StrictModel):
    """An image point observed by a camera with known projection matrix; one observation
    group of two (the image coordinates)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        at_most_one("sigma", "covariance")))

    P: Matrix = Field(description="3×4 projection matrix P = [H | h] (any scale and sign; "
                                  "the camera looks along the third row of sign(det H)·P, "
                                  "i.e. P ≅ K [R | t] with R a rotation and K's diagonal "
                                  "positive).")
    point: Vector = Field(description="Observed image point [u, v] (pixels).")
    sigma: FiniteFloat | None = Field(None, description="Isotropic standard deviation of u "
                                                        "and v (pixels; default 1).")
    covariance: Matrix | None = Field(None, description="2×2 covariance of [u, v].")
    mirrored: bool = Field(False, description="The image frame is left-handed (det K < 0, "
                                              "e.g. `geometry.camera.mirrored` of "
                                              "/v1/fit/camera): the camera looks along the "
                                              "third row of −sign(det H)·P.")

    @model_validator(mode="after")
    def _at_most_one(self) -> View:
        if self.sigma is not None and self.covariance is not None:
            raise ValueError("view: give at most one of sigma and covariance")
        return self


class TriangulationRequest(StrictModel):
    """Rays and/or views of one 3D point (at least two in total). Diagnostics list the rays
    first, then the views, each as one group."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        any_of_nonempty("rays", "views")))

    rays: list[Ray] | None = Field(None, description="Rays (centre, direction).")
    views: list[View] | None = Field(None, description="Views (projection matrix, image "
                                                       "point).")
    start: dict[str, FiniteFloat] | None = Field(
        None, description="Start values {X, Y, Z} (default: the weighted ray midpoint, Förstner "
                          "(39.12) iterated with (39.21)).")
    parameters_of_interest: ParametersOfInterest = None
    priors: Priors | None = Field(None, description="Prior information (mean and covariance) "
                                                   "on X, Y and/or Z, one more observation "
                                                   "group after the rays and views; see "
                                                   "`Priors`.")
    options: EstimationOptions | None = Field(
        None, description="Test options and the strategy: `outliers` (data snooping over the "
                          "rays and views), `robust` or `variance_components` (groups: the "
                          "rays, then the views, numbered as in `diagnostics`). `ransac` is "
                          "not offered (a 422 naming `options.ransac`): the dispatcher draws "
                          "minimal samples only through a point model's minimal solver, and "
                          "the weighted ray midpoint start converges from any consensus of "
                          "rays; use `robust` (biweight) or `outliers`.")
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=1000)] = 100

    @model_validator(mode="after")
    def _something(self) -> TriangulationRequest:
        if not self.rays and not self.views:
            raise ValueError("give rays, views or both")
        return self

"""Request of ``POST /v1/fit/intersection2d``: uncertain lines in the plane, each given by a
point and a direction (with the uncertainty of its offset across itself at that point and of
its direction angle) or as a homogeneous vector with its 3×3 covariance."""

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
    absent,
    given,
    schema_rules,
)
from .priors import Priors


class LineInput(StrictModel):
    """One uncertain line: `point` + `direction` (with `sigma_offset`/`sigma_angle` or a 2×2
    `covariance` of [offset, angle]) or `homogeneous` (with a 3×3 `covariance` of [a, b, c]).
    The offset is the displacement of the line across itself at `point`, along the left
    normal (−sin α, cos α) of the direction (cos α, sin α); angles in radians. A line fitted by
    `/v1/fit/line2d` is used as `geometry.centroid`: point = `point`, direction =
    `direction_vector`, sigma_offset = `offset.std`, sigma_angle = `direction.std` (or
    `homogeneous.vector.value` with its covariance)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules({"oneOf": [
        {"allOf": [given("point"), given("direction"), absent("homogeneous"),
                   {"oneOf": [{"anyOf": [given("sigma_offset"), given("sigma_angle")]},
                              given("covariance")]}]},
        {"allOf": [given("homogeneous"), given("covariance"), absent("point"),
                   absent("direction"), absent("sigma_offset"), absent("sigma_angle")]}]}))

    point: Vector | None = Field(None, description="A point [x, y] of the line (the point "
                                                   "where its uncertainty is given).")
    direction: Vector | None = Field(None, description="Direction [dx, dy] of the line (any "
                                                       "length except 0).")
    homogeneous: Vector | None = Field(None, description="The line a·x + b·y + c = 0 as "
                                                         "[a, b, c] (any scale); its direction "
                                                         "is (b, −a).")
    sigma_offset: FiniteFloat | None = Field(None, ge=0, description="Standard deviation of "
                                             "the offset of the line across itself at `point`"
                                             " (default 0 if `sigma_angle` is given).")
    sigma_angle: FiniteFloat | None = Field(None, ge=0, description="Standard deviation of "
                                            "the direction angle, radians (default 0: the "
                                            "direction is known exactly).")
    covariance: Matrix | None = Field(None, description="2×2 covariance of [offset, angle] "
                                                        "(point form) or 3×3 covariance of "
                                                        "[a, b, c] (homogeneous form; may be "
                                                        "singular, e.g. rank 2).")

    @model_validator(mode="after")
    def _one_form(self) -> LineInput:
        point_form = self.point is not None or self.direction is not None
        if point_form == (self.homogeneous is not None):
            raise ValueError("a line is given either by point and direction or by homogeneous "
                             "[a, b, c]")
        if point_form:
            if self.point is None or self.direction is None:
                raise ValueError("a line in point form needs both point and direction")
            sig = self.sigma_offset is not None or self.sigma_angle is not None
            if sig == (self.covariance is not None):
                raise ValueError("give the line's uncertainty as sigma_offset/sigma_angle or "
                                 "as covariance (2×2 of [offset, angle]), exactly one of them")
        else:
            if self.sigma_offset is not None or self.sigma_angle is not None:
                raise ValueError("a homogeneous line takes its uncertainty as covariance "
                                 "(3×3 of [a, b, c]), not sigma_offset/sigma_angle")
            if self.covariance is None:
                raise ValueError("a homogeneous line needs its covariance (3×3 of [a, b, c])")
        return self


class IntersectionRequest(StrictModel):
    """Two or more uncertain lines; each line is one observation group."""

    lines: list[LineInput] = Field(min_length=1, description="The observed lines.")
    start: dict[str, FiniteFloat] | None = Field(
        None, description="Start values {\"x\": …, \"y\": …} (default: the least-squares "
                          "point of the lines).")
    parameters_of_interest: ParametersOfInterest = None
    priors: Priors | None = Field(None, description="Prior information (mean and covariance) "
                                                   "on x and/or y, one more observation group "
                                                   "after the lines; see `Priors`.")
    options: EstimationOptions | None = Field(
        None, description="Test options and the strategy: `outliers` (data snooping over the "
                          "lines), `robust` or `variance_components` (groups = line indices). "
                          "`ransac` is not offered (a 422 naming `options.ransac`): the "
                          "dispatcher draws minimal samples only through a point model's "
                          "minimal solver, and the least-squares point of the lines (Horn "
                          "1.1(f)) needs no start to be found; use `robust` (biweight) or "
                          "`outliers`.")
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=1000)] = 100

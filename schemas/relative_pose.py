"""Request of ``POST /v1/fit/relative-pose``: affine correspondences between two calibrated
views (points and local affinities with their uncertainty)."""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import ConfigDict, Field, model_validator

from .common import (
    EstimationOptions,
    Matrix,
    ParametersOfInterest,
    PositiveFloat,
    Renamed,
    StrictModel,
    Vector,
    absent,
    at_most_one,
    given,
    schema_rules,
)
from .matching import LSM_COVARIANCE_DESCRIPTION, LsmCovarianceChoice, LsmResult


class AffineCorrespondence(StrictModel):
    """One affine correspondence: one observation group of 8 values
    [x1, y1, x2, y2, a11, a21, a12, a22] (the affinity column-wise, Förstner's convention), tested
    together (3 constraints in the general model, 6 in the rotation-only model)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        {"oneOf": [{"allOf": [given("lsm"), given("patch1_centre"), given("patch2_centre"),
                              absent("point1"), absent("point2"), absent("affinity")]},
                   {"allOf": [given("point1"), given("point2"), given("affinity"), absent("lsm"),
                              absent("patch1_centre"), absent("patch2_centre")]}]},
        *(at_most_one("lsm", name) for name in ("covariance", "point1_covariance",
                                                 "point2_covariance", "affinity_covariance"))))

    point1: Vector | None = Field(None, description="Point [x, y] in image 1 (normalised "
                                  "image coordinates, or pixels [u, v] when K1 is given).")
    point2: Vector | None = Field(None, description="Corresponding point [x, y] in image 2 "
                                                    "(same units).")
    affinity: Matrix | None = Field(None, description="Local affinity A (2×2, rows [[a11, "
                                    "a12], [a21, a22]]) mapping image-1 neighbourhoods to "
                                    "image 2: d point2 = A · d point1 (same units).")
    lsm: LsmResult | None = Field(None, description="Instead of point1, point2, affinity and "
                                  "their covariances: the answer of `POST /v1/match/lsm` "
                                  "(parameters: affine) of a patch of image 1 (patch 1) and "
                                  "one of image 2; needs K1 (pixels), `patch1_centre` and "
                                  "`patch2_centre`. point1 = patch1_centre, point2 = "
                                  "patch2_centre + t, affinity = A; the 8×8 covariance from "
                                  "LSM's (the centres exact).")
    patch1_centre: Vector | None = Field(None, description="With `lsm`: the pixel [u, v] = "
                                         "(column, row) of image 1 at the centre of patch 1 "
                                         "(array position ((W−1)/2, (H−1)/2)); integer u, v "
                                         "at pixel centres, as K assumes.")
    patch2_centre: Vector | None = Field(None, description="With `lsm`: the pixel [u, v] of "
                                                           "image 2 at the centre of patch 2.")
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

    @model_validator(mode="after")
    def _explicit_or_lsm(self) -> AffineCorrespondence:
        explicit = ("point1", "point2", "affinity")
        if self.lsm is None:
            missing = [n for n in explicit if getattr(self, n) is None]
            if missing:
                raise ValueError(f"correspondence: give point1, point2 and affinity, or lsm "
                                 f"(missing {', '.join(missing)})")
            if self.patch1_centre is not None or self.patch2_centre is not None:
                raise ValueError("correspondence: patch1_centre and patch2_centre go with lsm")
            return self
        extra = [n for n in (*explicit, "covariance", "point1_covariance", "point2_covariance",
                             "affinity_covariance") if getattr(self, n) is not None]
        if extra:
            raise ValueError(f"correspondence: lsm replaces {', '.join(extra)}; give one or "
                             "the other")
        if self.patch1_centre is None or self.patch2_centre is None:
            raise ValueError("correspondence: lsm needs patch1_centre and patch2_centre (the "
                             "image pixels [u, v] of the two patch centres)")
        return self


class SigmaModel(StrictModel):
    """The default uncertainty of every correspondence without its own: independent, isotropic
    standard deviations of the point coordinates and of the affinity entries."""

    sigma_point: PositiveFloat | None = Field(
        None, description="Standard deviation of each point coordinate (units of the points).")
    sigma_affinity: PositiveFloat | None = Field(
        None, description="Standard deviation of each affinity entry (dimensionless for equal "
                          "units in both images).")


class PoseStart(StrictModel):
    """Start values of the general model."""

    rotation_vector: Vector = Field(description="Rotation vector of R (radians), X₂ = R(X − b).")
    baseline: Vector = Field(description="Baseline direction b in the camera-1 frame (any "
                                         "length > 0).")


class RelativePoseRequest(Renamed):
    """Two or more affine correspondences between two calibrated views. Camera 1 is [I | 0];
    X₂ = R (X − b) with b the direction of the second projection centre (|b| = 1), E = S(b) Rᵀ,
    x̃1ᵀ E x̃2 = 0. Normalised image coordinates are x = X/Z, y = Y/Z of the camera frame
    (x right, y down, z the viewing direction); pixels [u, v] = (column, row) relate to them by
    K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]. There is no `priors` field (a 422 naming
    `priors`): the parameters are a rotation and a unit baseline direction, estimated on their
    manifolds, where a Gaussian on the components is not a distribution."""

    RENAMED: ClassVar[dict[str, str]] = {"covariance": "std_model"}

    correspondences: list[AffineCorrespondence] = Field(description="The affine "
                                                                    "correspondences (≥ 2).")
    K1: Matrix | None = Field(None, description="Calibration matrix of camera 1 (3×3, last row "
                                                "[0, 0, 1]): the points and affinities are in "
                                                "pixels. Omitted: normalised coordinates.")
    K2: Matrix | None = Field(None, description="Calibration matrix of camera 2 (default: K1).")
    std_model: SigmaModel | None = Field(
        None, description="Default standard deviations for correspondences without their own "
                          "covariance (not a covariance form: `SigmaModel`). Every "
                          "correspondence needs one: the zero-baseline test and the variance "
                          "factor test rest on it.")
    model: Literal["auto", "general", "rotation_only"] = Field(
        "auto", description="`auto`: test the zero-baseline hypothesis and answer with the "
                            "rotation-only model when it is accepted, else with the general "
                            "model; `general` / `rotation_only`: that model.")
    start: PoseStart | None = Field(None, description="Start of the general model (default: "
                                                      "multi-start with cheirality).")
    parameters_of_interest: ParametersOfInterest = None
    options: EstimationOptions | None = Field(
        None, description="Test options and the strategy: `outliers` (data snooping over the "
                          "correspondences), `robust` or `variance_components` (groups = "
                          "correspondence indices); re-estimates keep the model that the "
                          "estimate from all correspondences accepted (`model: auto`). "
                          "`ransac` is not offered (a 422 naming `options.ransac`): the "
                          "dispatcher draws minimal samples only through a point model's "
                          "minimal solver, and the multi-start already searches the pose; use "
                          "`robust` (biweight) or `outliers`.")
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=1000)] = 100
    lsm_covariance: LsmCovarianceChoice = Field("theoretical",
                                                description=LSM_COVARIANCE_DESCRIPTION)

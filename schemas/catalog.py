"""Requests and responses shared by the fitting catalog (``/v1/fit/<model>``): observed points
with their uncertainty, and the ``geometry`` / ``representation`` every catalog result adds to
the estimation skeleton."""

from __future__ import annotations

from functools import cache
from typing import Annotated, Literal

from pydantic import ConfigDict, Field, create_model, model_validator

from .common import (
    EstimationOptions,
    FiniteFloat,
    Matrix,
    ParametersOfInterest,
    StrictModel,
    Vector,
    exactly_one,
    one_of,
    schema_rules,
)
from .geometry import GEOMETRY_BY_MODEL, CatalogGeometry
from .priors import Priors
from .result import EstimationResponse, Typed

CATALOG_POINT_MODEL_NAMES = ("circle2d", "ellipse2d", "line2d", "plane3d", "sphere3d",
                             "cylinder3d")
"""The names of the catalog's point models (``/v1/fit/<name>``): those of the registry
``app.catalog.POINT_MODELS`` (checked there at import; the schemas import no app module)."""


POINT_COVARIANCE_FORMS = ("sigma", "sigmas", "blocks", "matrix")


class PointCovariance(StrictModel):
    """Uncertainty of points: the one covariance spec of a list of points (observations that
    are not points have `Covariance`). Exactly one form; default σ = 1 for every coordinate.
    Coordinates are point-major: [x0, y0, (z0,) x1, …]. `matrix` (correlations between
    points) is taken by the propagation of areas and circularity only; elsewhere it is a 422
    naming it (the estimation treats the points as independent groups)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        one_of(*POINT_COVARIANCE_FORMS)))

    sigma: FiniteFloat | None = Field(None, description="Isotropic: one standard deviation "
                                                        "for every coordinate of every point.")
    sigmas: Vector | None = Field(None, description="Isotropic per point: one standard "
                                                    "deviation per point (for each of its "
                                                    "coordinates).")
    blocks: list[Matrix] | None = Field(None, description="One d×d covariance matrix per "
                                                          "point (correlated coordinates).")
    matrix: Matrix | None = Field(None, description="Propagation of areas and circularity "
                                                    "only: the full (n·d)×(n·d) covariance, "
                                                    "point-major (correlations between points "
                                                    "allowed).")

    @model_validator(mode="after")
    def _one_form(self) -> PointCovariance:
        exactly_one(self, POINT_COVARIANCE_FORMS, "covariance")
        return self


class RansacOptions(StrictModel):
    """RANSAC / MSAC start: minimal samples solved directly, scored by the normalised
    (Sampson) distance of every point, then the rigorous estimate from the consensus."""

    threshold: Annotated[FiniteFloat, Field(gt=0)] | None = Field(
        None, description="Largest distance of an inlier in units of its standard deviation: "
                          "sqrt(X) with X = gᵀ(BΣBᵀ)⁻¹g the first-order (Sampson) χ² of the "
                          "point's constraints (for one constraint |g|/σ_g). Default: sqrt of "
                          "the χ²_c critical value of the test level (options.alpha, B-method)"
                          ", 3.29 for α0 = 0.001 and one constraint per point.")
    confidence: Annotated[FiniteFloat, Field(gt=0, lt=1)] = Field(
        0.999, description="Probability of drawing at least one all-inlier sample: the number "
                           "of samples adapts to the best inlier ratio ε found, "
                           "log(1 − confidence)/log(1 − ε^m).")
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=100000)] = Field(
        1000, description="At most this many samples (degenerate ones included).")
    seed: Annotated[int, Field(strict=True, ge=0, lt=2 ** 53)] | None = Field(
        None, description="Seed of numpy's default generator; omitted: one is drawn. Echoed "
                          "in `ransac.seed`: the same seed gives the same response.")
    scoring: Literal["msac", "ransac"] = Field(
        "msac", description="`msac`: minimise Σ min(X_j, threshold²) (truncated quadratic); "
                            "`ransac`: maximise the number of inliers.")


class CatalogOptions(EstimationOptions):
    """Estimation options of the point catalog, plus the RANSAC / MSAC start."""

    ransac: RansacOptions | None = Field(
        None, description="Robust start by RANSAC / MSAC; the response is the rigorous "
                          "estimate from the consensus, with `ransac` reporting the inliers and"
                          " the test of every rejected point against the final estimate.")


class PointsRequest(StrictModel):
    """Points observed with uncertainty; each point is one observation group."""

    points: list[Vector] = Field(description="Observed points, each [x, y] (or [x, y, z]).",
                                 min_length=1)
    covariance: PointCovariance | None = None
    start: dict[str, FiniteFloat] | None = Field(
        None, description="Start values by parameter name (default: the model's direct "
                          "solution).")
    parameters_of_interest: ParametersOfInterest = None
    priors: Priors | None = Field(None, description="Prior information (mean and "
                                                   "covariance) on some parameters; see "
                                                   "`Priors`.")
    options: CatalogOptions | None = None
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=1000)] = 100


EstimationResponse.model_rebuild()      # its report fields name classes defined after it


@cache
def point_model_response(name: str) -> type[CatalogResponse]:
    """The response class of ``/v1/fit/<name>``: ``CatalogResponse`` with the model's geometry
    class (``schemas.geometry.GEOMETRY_BY_MODEL[name]``), e.g. ``Circle2dResponse``."""
    geometry = GEOMETRY_BY_MODEL[name]
    return create_model(
        f"{geometry.__name__.removesuffix('Geometry')}Response", __base__=CatalogResponse,
        __module__=CatalogResponse.__module__, __doc__=CatalogResponse.__doc__,
        geometry=(geometry, Field(description=(
            f"The {name} geometry (`{geometry.__name__}`): its representations, each quantity "
            "with `value`, `std`, `std_empirical`; `order`, `covariance`, `representation`; "
            "and the model's own members."))))


class RepresentationEntry(Typed):
    order: list[str] = Field(description="Component order of the covariance.")
    description: str


class CatalogResponse(EstimationResponse):
    """The estimation skeleton plus the model's natural quantities with their uncertainty."""

    geometry: CatalogGeometry = Field(
        description="The model's geometry (`schemas.geometry`, by `model`): per representation "
                    "(e.g. `circle`, `segment`) each quantity with `value`, `std`, "
                    "`std_empirical`; `order`, `covariance` (theoretical, empirical) and "
                    "`representation`; and the model's own members (`initial`, tests, …).")
    representation: dict[str, RepresentationEntry] = Field(
        description="What every uncertain quantity returned means, and its component order.")

"""Design mode (``/v1/design/...``): a planned experiment without observations. Requests give
the configuration (design matrix, or model with planned parameters and planned points) and
the observations' covariance; the response gives the precision (theoretical covariance,
σ0² = 1) and reliability (redundancy numbers, MDB, sensitivity) — no residuals, no tests, no
variance factor: they need observations."""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .basis import BasisSpec
from .catalog import PointCovariance
from .common import (
    Covariance,
    FiniteFloat,
    Groups,
    Matrix,
    ParametersOfInterest,
    Renamed,
    StrictModel,
    TestOptions,
    Vector,
    absent,
    any_of_nonempty,
    exactly_one,
    given,
    nested,
    one_of,
    schema_rules,
)
from .geometry import DesignGeometry
from .intersection2d import LineInput
from .result import Conditioning, Extreme, TestLevels
from .transforms import PlanePair
from .triangulation import Ray, View

# Förstner ch. 6.3's straight line through four points (t = −1, 1, 2, 14), σ = 0.5: the point at
# t = 14 is a leverage point with a small redundancy number
LINEAR_DESIGN_EXAMPLE = {
    "design_matrix": [[1, -1], [1, 1], [1, 2], [1, 14]],
    "covariance": {"sigma": 0.5},
    "parameter_names": ["intercept", "slope"],
}

# exponential growth b1 (1 − exp(−b2 x)) planned at seven abscissae, σ = 0.1
EXPLICIT_DESIGN_EXAMPLE = {
    "model": "b1*(1-exp(-b2*x))",
    "variables": {"x": [77.6, 141.1, 239.9, 332.8, 434.8, 536.8, 689.1]},
    "start": {"b1": 240, "b2": 5.5e-4},
    "covariance": {"sigma": 0.1},
}

# six planned points on the circle with centre (2, 1) and radius 3
IMPLICIT_DESIGN_EXAMPLE = {
    "constraint": "(x-xc)**2+(y-yc)**2-r**2",
    "observed": {"x": [5.0, 3.5, 0.5, -1.0, 0.5, 3.5],
                 "y": [1.0, 3.598076, 3.598076, 1.0, -1.598076, -1.598076]},
    "start": {"xc": 2, "yc": 1, "r": 3},
    "covariance": {"sigma": 0.02},
}


class DesignLinearRequest(StrictModel):
    """A linear model E(l) = A x + a, D(l) = Σ: its design depends on A and Σ only."""

    model_config = ConfigDict(extra="forbid",
                              json_schema_extra={"examples": [LINEAR_DESIGN_EXAMPLE]})

    design_matrix: Matrix = Field(description="Design matrix A, N rows × U columns.")
    covariance: Covariance | None = Field(None, description="Covariance of the planned "
                                                            "observations; default sigma = 1.")
    groups: Groups = None
    parameter_names: list[str] | None = Field(None, description="Names of the U parameters; "
                                                                "default x1, x2, …")
    parameters_of_interest: ParametersOfInterest = None
    options: TestOptions | None = None


class DesignExpressionRequest(Renamed):
    """A formula at planned parameter values: explicit ``model`` (one planned observation per
    row of ``variables``) or implicit ``constraint`` (planned points in ``observed``, which
    should lie on the model)."""

    RENAMED: ClassVar[dict[str, str]] = {"parameters": "start"}

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        {"oneOf": [{"allOf": [given("model"), absent("constraint"), absent("observed"),
                              absent("parameter_constraints"),
                              absent("unit_vectors"),
                              nested("covariance", absent("per_variable"))]},
                   {"allOf": [given("constraint"), absent("model"), given("observed"),
                              absent("n_observations"),
                              absent("groups"),
                              nested("covariance", {"allOf": [absent("sigmas"),
                                                              absent("matrix")]})]}]},
        examples=[EXPLICIT_DESIGN_EXAMPLE, IMPLICIT_DESIGN_EXAMPLE]))

    model: str | None = Field(None, description="Explicit model f(parameters, variables).")
    constraint: str | list[str] | None = Field(
        None, description="Implicit model g(parameters, observed, variables) = 0 per point.")
    variables: dict[str, Vector] | None = Field(None, description="Error-free variables, one "
                                                                  "list per name.")
    n_observations: Annotated[int, Field(strict=True, ge=1)] | None = Field(
        None, description="Explicit models without variables: the number of planned "
                          "observations.")
    observed: dict[str, Annotated[Vector, Field(min_length=1)]] | None = Field(
        None, min_length=1, description="Implicit models: the "
                                                                 "planned values of the "
                                                                 "observed variables, one "
                                                                 "list per name.")
    start: dict[str, FiniteFloat] = Field(description="Parameters with their planned values "
                                                      "(the linearisation point).")
    covariance: Covariance | None = None
    groups: Groups = None
    parameters_of_interest: ParametersOfInterest = None
    options: TestOptions | None = None
    parameter_constraints: list[Annotated[str, Field(max_length=2000)]] | None = Field(
        None, max_length=50, description="Implicit models only: h(parameters) = 0.")
    unit_vectors: list[list[str]] | None = Field(
        None, max_length=50, description="Implicit models only: consecutive parameters "
                                         "forming a unit vector.")

    @model_validator(mode="after")
    def _explicit_or_implicit(self) -> DesignExpressionRequest:
        exactly_one(self, ("model", "constraint"), "model")
        cov = self.covariance
        if self.model is not None:
            if self.observed is not None:
                raise ValueError("observed is for implicit models (constraint); an explicit "
                                 "model is planned by its variables (or n_observations)")
            if cov is not None and cov.per_variable is not None:
                raise ValueError("covariance.per_variable is for implicit models (constraint)")
            if self.parameter_constraints is not None or self.unit_vectors is not None:
                raise ValueError("parameter_constraints and unit_vectors are for implicit "
                                 "models (constraint)")
        else:
            if self.observed is None:
                raise ValueError("an implicit model (constraint) needs the planned points in "
                                 "observed")
            if self.n_observations is not None:
                raise ValueError("n_observations is for explicit models (model)")
            if self.groups is not None:
                raise ValueError("in an implicit model every point is one group; groups are "
                                 "not supported")
            if cov is not None and (cov.sigmas is not None or cov.matrix is not None):
                raise ValueError("an implicit model takes covariance as sigma, per_variable or "
                                 "blocks")
        return self


class DesignPointsRequest(Renamed):
    """Planned points on a catalog model, with their uncertainty."""

    RENAMED: ClassVar[dict[str, str]] = {"parameters": "start"}

    points: list[Vector] = Field(min_length=1, description="Planned points, each [x, y] (or "
                                                           "[x, y, z]), lying on the model.")
    covariance: PointCovariance | None = None
    start: dict[str, FiniteFloat] | None = Field(
        None, description="Planned parameters by name (all of them). Omitted: the fit of the "
                          "planned points (which lie on the model, so the fit reproduces "
                          "them); `geometry.parameters_from` says which.")
    parameters_of_interest: ParametersOfInterest = None
    options: TestOptions | None = None


class DesignTransformRequest(Renamed):
    """Planned pairs: source points and where the planned transformation maps them."""

    source: list[Vector] = Field(min_length=1, description="Planned source points.")
    target: list[Vector] = Field(min_length=1, description="Their images under the planned "
                                                           "transformation, same order.")
    source_covariance: PointCovariance | None = Field(
        None, description="Omitted: the source is fixed (Gauss–Markov).")
    target_covariance: PointCovariance | None = Field(None, description="Default σ = 1.")
    parameters_of_interest: ParametersOfInterest = None
    options: TestOptions | None = None


class DesignTransform2DRequest(DesignTransformRequest):
    RENAMED: ClassVar[dict[str, str]] = {"kind": "model"}

    model: Literal["rigid", "similarity", "affine", "homography"]


class DesignTransform3DRequest(DesignTransformRequest):
    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        any_of_nonempty("source", "planes")))
    RENAMED: ClassVar[dict[str, str]] = {"kind": "model"}

    model: Literal["rigid", "similarity", "affine"]
    source: list[Vector] = Field(default_factory=list, description="Planned source points; "
                                                                   "may be empty with planes.")
    target: list[Vector] = Field(default_factory=list, description="Their images under the "
                                                                   "planned transformation.")
    planes: list[PlanePair] | None = Field(
        None, min_length=1, description="Planned plane pairs (Hessian form, target = "
                                        "T(source)) beside or instead of the points, as for "
                                        "`/v1/fit/transform3d`; listed after the point pairs.")

    @model_validator(mode="after")
    def _points_or_planes(self) -> DesignTransform3DRequest:
        if not self.planes and not self.source:
            raise ValueError("give point pairs (source, target) or plane pairs (planes)")
        return self


class DesignBasisRequest(StrictModel):
    """A linear combination of basis functions observed at planned abscissae."""

    x: Vector = Field(min_length=1, description="Planned abscissae x_i (exact).")
    basis: BasisSpec
    covariance: Covariance | None = None
    parameters_of_interest: ParametersOfInterest = None
    options: TestOptions | None = None


class DesignIntersectionRequest(StrictModel):
    """Planned lines through the planned point, with their uncertainty."""

    lines: list[LineInput] = Field(min_length=1, description="The planned lines (through the "
                                                            "planned point).")
    parameters_of_interest: ParametersOfInterest = None
    options: TestOptions | None = None


class DesignTriangulationRequest(StrictModel):
    """Planned rays and/or views pointing at the planned point."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        any_of_nonempty("rays", "views")))

    rays: list[Ray] | None = Field(None, description="Planned rays: centre and the direction "
                                                     "towards the planned point.")
    views: list[View] | None = Field(None, description="Planned views: projection matrix and "
                                                       "the projection of the planned point.")
    parameters_of_interest: ParametersOfInterest = None
    options: TestOptions | None = None

    @model_validator(mode="after")
    def _rays_or_views(self) -> DesignTriangulationRequest:
        if not self.rays and not self.views:
            raise ValueError("give planned rays and/or views")
        return self


class DesignCameraRequest(StrictModel):
    """Planned control points of a DLT camera calibration and where the planned camera images
    them: the planned image points, or the planned projection matrix (then the image points
    are its projections π(P X̃))."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        one_of("points_2d", "projection")))

    points_3d: list[Vector] = Field(min_length=1, description="Planned 3D control points "
                                                              "[X, Y, Z], not all coplanar.")
    points_2d: list[Vector] | None = Field(
        None, min_length=1, description="Their planned image points [u, v] (on a projection "
                                        "of the control points); or give `projection`.")
    projection: Matrix | None = Field(None, description="Planned projection matrix P (3×4, "
                                                        "any scale); or give `points_2d`.")
    covariance: PointCovariance | None = Field(None, description="Uncertainty of the image "
                                                                 "points; default σ = 1.")
    covariance_3d: PointCovariance | None = Field(
        None, description="Uncertainty of the control points; omitted: they are exact.")
    predict: list[Vector] | None = Field(None, max_length=1000, description="3D points whose "
                                         "projections' planned precision is wanted.")
    options: TestOptions | None = None

    @model_validator(mode="after")
    def _image_points_or_projection(self) -> DesignCameraRequest:
        exactly_one(self, ("points_2d", "projection"), "the planned image")
        return self


# -- response -------------------------------------------------------------------------------------
Number = float | None


class DesignParameters(BaseModel):
    names: list[str]
    values: list[float] | None = Field(description="Planned values (the linearisation "
                                                   "point); null for a linear model.")
    std: list[Number] = Field(description="Theoretical standard deviations (σ0² = 1).")


class DesignCovariance(BaseModel):
    theoretical: list[list[Number]] = Field(description="Σ_x̂x̂ = N⁻¹ (σ0² = 1), U×U.")


class DesignGroup(BaseModel):
    group: int
    indices: list[int] = Field(description="Observations (Gauss–Helmert: constraints) of the "
                                           "group.")
    redundancy_number: Number = Field(description="tr R_ii (sums to the total redundancy).")
    redundancy_number_min: Number = Field(description="Smallest eigenvalue of R_ii (r_i for a "
                                               "scalar).")
    mdb: Number = Field(description="Minimal detectable bias at δ0: δ0 σ/√r for a scalar, "
                                    "δ0 √λmax(M_i⁻¹) for a group.")
    mdb_direction: Number | list[Number] = Field(
        description="Unit direction of the least detectable error (1 for a scalar).")
    mdb_effect: list[Number] | None = Field(
        description="Change of the parameters caused by an error mdb · mdb_direction in the "
                    "group (Gauss–Helmert: in the contradiction c_g = −g of its constraints).")
    sensitivity: Number = Field(description="Sensitivity factor μ (Förstner (6.26)/(6.75)): an "
                                            "error of MDB size moves a function of the "
                                            "parameters by up to δ0·μ (`influence`) times its "
                                            "standard deviation.")
    influence: Number = Field(None, description="δ0·μ: the largest shift of any function of "
                                                "the parameters, in units of its standard "
                                                "deviation, by an undetectable (MDB-sized) "
                                                "error in this group.")
    sensitivity_of_interest: Number = Field(None, description="Only when parameters of "
                                                              "interest were named.")
    influence_of_interest: Number = Field(None, description="Only when parameters of interest"
                                                            " were named: δ0·μ for them.")
    available: bool = Field(description="False for a group of zero redundancy (its errors "
                                        "are undetectable).")
    reason: str | None


class DesignSummary(BaseModel):
    min_redundancy_number: Extreme
    max_mdb: Extreme
    max_sensitivity: Extreme
    max_sensitivity_of_interest: Extreme | None
    max_influence: Extreme | None = Field(None, description="Largest `influence` δ0·μ; "
                                          "acceptable if ≤ 10·δ0.")
    conditioning: Conditioning | None = None
    verdict: Literal["ok", "weak", "undetermined"] = Field(
        description="ok: every group is controlled; weak: a redundancy number below 0.1 or "
                    "a sensitivity factor above 10 (or groups without redundancy); "
                    "undetermined: no redundancy at all, no error can be detected.")
    messages: list[str]


class DesignResponse(BaseModel):
    """Precision and reliability of the planned configuration."""

    parameters: DesignParameters
    covariance: DesignCovariance
    redundancy: int = Field(description="Total redundancy R (observations or constraints − "
                                        "free parameters).")
    diagnostics: list[DesignGroup]
    summary: DesignSummary
    test_levels: TestLevels
    geometry: DesignGeometry | None = Field(
        None, description="The planned model: `model`, `parameters_from`, "
                          "`parameter_representation` and the model's additions.")

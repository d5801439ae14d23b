"""``POST /v1/compare/expression`` and ``/v1/compare/points``: candidate models fitted to the
same observations with the same covariance, ranked by AIC, AICc, BIC, Kanatani's geometric
AIC / MDL and the description length of Förstner ch. 1.7 (``engine.model_selection``)."""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field

from .catalog import CATALOG_POINT_MODEL_NAMES, CatalogResponse, PointCovariance
from .common import (
    Covariance,
    FiniteFloat,
    Groups,
    Renamed,
    StrictModel,
    TestOptions,
    Vector,
)
from .result import EstimationResponse, IterationStep, Parameters, Typed, VarianceFactor

Number = float | None
Name = Annotated[str, Field(min_length=1, max_length=100)]
PositiveFloat = Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)]
PointModelName = Literal[CATALOG_POINT_MODEL_NAMES]  # type: ignore[valid-type]
MAX_CANDIDATES = 20

# A curved profile 1 + 0.25 t + 0.1 t² with noise σ = 0.05: line, parabola or cubic?
EXPRESSION_EXAMPLE = {
    "variables": {"t": [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]},
    "observations": [1.0, 1.365, 1.886, 2.605, 3.577, 4.7, 6.103, 7.717, 9.375, 11.319],
    "covariance": {"sigma": 0.05},
    "candidates": [
        {"name": "line", "model": "a + b*t", "start": {"a": 0, "b": 1}},
        {"name": "parabola", "model": "a + b*t + c*t**2",
         "start": {"a": 0, "b": 1, "c": 0}},
        {"name": "cubic", "model": "a + b*t + c*t**2 + d*t**3",
         "start": {"a": 0, "b": 1, "c": 0, "d": 0}},
    ],
}

# Eight points on an arc of the circle with centre (2, 1) and radius 3, noise σ = 0.02.
POINTS_EXAMPLE = {
    "points": [[5.0098, 1.0071], [4.8999, 1.7578], [4.5975, 2.5139], [4.0944, 3.1122],
               [3.462, 3.5723], [2.7396, 3.8931], [1.9747, 4.0054], [1.2267, 3.894]],
    "covariance": {"sigma": 0.02},
    "candidates": [{"model": "line2d"}, {"model": "circle2d"}, {"model": "ellipse2d"}],
}


class _CompareOptions(StrictModel):
    variance: Literal["known", "estimated"] = Field(
        "known", description="`known`: Σ is the covariance (σ0² = 1). `estimated`: σ0² is "
                             "estimated — explicit models: by maximum likelihood Ω/N per "
                             "candidate, counted as one more parameter (profile likelihood); "
                             "point models: once, as Ω/R of the candidate with the most "
                             "parameters (Kanatani), then used as known for all.")
    parameter_range: PositiveFloat | None = Field(
        None, description="Range R over which parameters (and, for point models, the positions"
                          " of the points along the model) are coded in the description "
                          "length, and Kanatani's reference length L of the geometric MDL. "
                          "Default: the largest extent of the observed values (of one "
                          "coordinate, for points), like Förstner's image size.")
    resolution: PositiveFloat = Field(
        1.0, description="Resolution ε to which observations are coded in the description "
                         "length (Förstner ch. 1.7: 1/8 pixel). Shifts every candidate's length by"
                         " the same −N lb ε bits: differences do not depend on it.")
    options: TestOptions | None = Field(None, description="Test levels of each candidate's "
                                                          "self-diagnosis (its verdict).")
    include_estimation: bool = Field(False, description="Add each candidate's full "
                                                        "estimation document.")


class ExpressionCandidate(Renamed):
    RENAMED: ClassVar[dict[str, str]] = {"parameters": "start"}

    name: Name = Field(description="Distinct name of the candidate.")
    model: Annotated[str, Field(min_length=1, max_length=2000)] = Field(
        description="Explicit model f(parameters, variables) predicting each observation.")
    start: dict[str, FiniteFloat] = Field(description="Parameters with start values.")


class ExpressionCompareRequest(_CompareOptions):
    """Explicit formulas fitted to the same observations with the same covariance."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [EXPRESSION_EXAMPLE]})

    variables: dict[str, Vector] | None = Field(None, description="Error-free variables, one "
                                                                  "value per observation.")
    observations: Vector = Field(min_length=1)
    covariance: Covariance | None = None
    groups: Groups = None
    candidates: list[ExpressionCandidate] = Field(min_length=1, max_length=MAX_CANDIDATES)
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=10_000)] = 500
    tolerance: Annotated[float, Field(strict=True, gt=0, le=1, allow_inf_nan=False)] = 1e-8


class PointCandidate(StrictModel):
    model: PointModelName = Field(description="Catalog model (`/v1/fit/<model>`); its point "
                                              "dimension must match the points.")
    name: Name | None = Field(None, description="Distinct name (default: the model name).")
    start: dict[str, FiniteFloat] | None = Field(None, description="Start values by parameter "
                                                                   "name (default: the "
                                                                   "model's direct solution).")


class PointsCompareRequest(_CompareOptions):
    """Catalog point models fitted to the same points with the same covariance."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [POINTS_EXAMPLE]})

    points: list[Vector] = Field(min_length=1, description="Observed points, each [x, y] or "
                                                           "[x, y, z].")
    covariance: PointCovariance | None = None
    candidates: list[PointCandidate] = Field(min_length=1, max_length=MAX_CANDIDATES)
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=1000)] = 100


class ErrorMembers(Typed):
    """The extension members of an engine error, as its problem document carries them (each
    only with its `code`)."""

    null_space: list[dict[str, float]] | None = Field(None, description="rank_deficient: the "
                                                      "undeterminable directions, parameter "
                                                      "name → coefficient.")
    components: list[list[str]] | None = Field(None, description="disconnected_network: the "
                                                                 "parts' point names.")
    history: list[IterationStep] | None = Field(None, description="not_converged: the "
                                                                  "iterations.")
    token: str | None = Field(None, description="invalid_expression: the offending token.")
    position: int | None = None
    failed_check: str | None = None


class CandidateError(BaseModel):
    code: str
    detail: str
    path: str | None = Field(description="JSON path of the offending field, if any.")
    extra: ErrorMembers | None = None


class CandidateResult(BaseModel):
    name: str
    model: str
    status: Literal["ok", "failed"]
    error: CandidateError | None = Field(None, description="Why the candidate could not be "
                                                           "fitted (status `failed`).")
    parameters: Parameters | None = None
    variance_factor: VarianceFactor | None = Field(None, description="The candidate's own "
                                                                     "σ̂0² = Ω/R and its test.")
    verdict: str | None = Field(None, description="Its self-diagnosis verdict.")
    n_parameters: int | None = Field(None, description="Free model parameters U.")
    n_latent: int | None = Field(None, description="Latent coordinates d·I of the true points "
                                                   "(point models; 0 for explicit models).")
    k: int | None = Field(None, description="Parameters counted by the criteria: U + d·I, "
                                            "+1 for an estimated variance factor (explicit).")
    omega: Number = Field(None, description="Ω = vᵀ Σ⁻¹ v (σ0² = 1).")
    likelihood_variance_factor: Number = Field(
        None, description="σ0² in the likelihood: 1 (known), Ω/N (explicit, estimated) or "
                          "Kanatani's σ̂0² (points, estimated).")
    log_likelihood: Number = Field(None, description="ln L at the estimate, correctly "
                                                     "normalised (with ln det Σ and N ln 2π).")
    criteria: dict[str, Number] | None = Field(None, description="Criterion values (smaller "
                                                                 "is better); null where a "
                                                                 "criterion is undefined.")
    estimation: CatalogResponse | EstimationResponse | None = Field(
        None, description="With `include_estimation`: the full estimation document (point "
                          "models: with `geometry`).")


class RankingResult(BaseModel):
    criterion: str
    order: list[str] = Field(description="Candidate names, best first.")
    values: dict[str, float]
    differences: dict[str, float] = Field(description="Value − best value.")
    weights: dict[str, float] = Field(description="Akaike weights exp(−Δ/2) normalised; for "
                                                  "the description length (bits) 2^(−Δ) "
                                                  "normalised.")
    preferred: str


class CompareResponse(BaseModel):
    kind: Literal["explicit", "points"]
    variance: Literal["known", "estimated"]
    variance_source: str | None = Field(description="Points with `estimated`: the candidate "
                                                    "σ̂0² was estimated from.")
    n_observations: int
    parameter_range: float
    resolution: float
    criteria: dict[str, str] = Field(description="What each criterion is.")
    preferred: dict[str, str] = Field(description="The preferred candidate per criterion.")
    rankings: dict[str, RankingResult]
    candidates: list[CandidateResult]

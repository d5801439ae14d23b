"""``POST /v1/check/monte-carlo``: the Monte Carlo self-check of an estimation (Förstner 6.3.3,
App. 28.8.3). The problem is one estimation request of the service (linear adjustment,
formula, or a catalog point model); the check simulates samples from it and tests what the
estimator reports."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import ConfigDict, Field, model_validator

from .catalog import CATALOG_POINT_MODEL_NAMES, PointsRequest
from .common import (
    FiniteFloat,
    StrictModel,
    exactly_one,
    one_of,
    schema_rules,
)
from .expression import ExpressionFitRequest
from .linear import LINEAR_EXAMPLE, LinearAdjustmentRequest

# Förstner's straight line (ch. 6.3) with its true parameters, as in Example 6.3.19
MONTE_CARLO_LINEAR_EXAMPLE = {"linear": LINEAR_EXAMPLE, "samples": 200, "seed": 15,
                              "truth": {"intercept": 0.5, "slope": 1.0}}
# six points of a circle (the expression example), 100 samples
MONTE_CARLO_IMPLICIT_EXAMPLE = {
    "expression": {
        "constraint": "(x-xc)**2+(y-yc)**2-r**2",
        "observed": {"x": [4.954, 3.032, -0.127, -0.972, 0.965, 3.909],
                     "y": [1.522, 3.846, 3.111, 0.467, -1.809, -1.291]},
        "start": {"xc": 2, "yc": 1, "r": 3},
        "covariance": {"sigma": 0.02}},
    "samples": 100, "seed": 7}
MONTE_CARLO_CATALOG_EXAMPLE = {
    "catalog": {"model": "circle2d",
                "points": [[6.8923, -0.0199], [6.7742, 0.4818], [6.6167, 0.9482],
                           [6.3824, 1.3893], [6.1342, 1.8396], [5.8269, 2.2088],
                           [5.474, 2.6028]],
                "covariance": {"sigma": 0.01}},
    "samples": 100, "seed": 1, "noise_scale": 2}


class CatalogProblem(PointsRequest):
    """A catalog point model by name and its points request (as for ``/v1/fit/<model>``)."""

    model: Literal[CATALOG_POINT_MODEL_NAMES] = Field(  # type: ignore[valid-type]
        description="The catalog model (`/v1/fit/<model>`).")


class MonteCarloRequest(StrictModel):
    """Exactly one problem (``linear``, ``expression`` or ``catalog``: the request body of
    that endpoint) and the simulation settings."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        one_of("linear", "expression", "catalog"), examples=[MONTE_CARLO_LINEAR_EXAMPLE]))

    linear: LinearAdjustmentRequest | None = Field(None, description="A `/v1/adjust/linear` "
                                                                     "request.")
    expression: ExpressionFitRequest | None = Field(None, description="A `/v1/fit/expression`"
                                                                      " request.")
    catalog: CatalogProblem | None = Field(None, description="A `/v1/fit/<model>` request "
                                                             "with the model's name.")
    samples: Annotated[int, Field(strict=True, ge=1)] = Field(
        200, description="K, the number of simulated samples: at least U + 2, at most the "
                         "server's limit (default 2000) and K·N ≤ 2·10⁶. Förstner recommends "
                         "K > 25 and more than U(U+1)/2.")
    seed: Annotated[int, Field(strict=True, ge=0, lt=2 ** 53)] | None = Field(
        None, description="Seed of numpy's default generator; omitted: one is drawn. Echoed: "
                          "the same seed gives the same report.")
    truth: dict[str, FiniteFloat] | None = Field(
        None, description="True parameter values by name (linear and explicit models only); "
                          "default: the problem's own estimate, whose fitted (adjusted) "
                          "observations satisfy the model exactly.")
    noise_scale: Annotated[FiniteFloat, Field(gt=0)] = Field(
        1.0, description="Simulate with c·σ (c² Σ) while the estimator is told Σ: c ≠ 1 "
                         "shows what the checks see when the given σ is wrong by the factor "
                         "c.")
    alpha: Annotated[FiniteFloat, Field(gt=0, lt=0.5)] = Field(
        0.001, description="Significance of each check.")
    max_seconds: Annotated[FiniteFloat, Field(gt=0)] | None = Field(
        None, description="Stop simulating after about this many seconds and report the "
                          "samples done (at most the server's time limit, which applies "
                          "anyway).")

    @model_validator(mode="after")
    def _one_problem(self) -> MonteCarloRequest:
        exactly_one(self, ("linear", "expression", "catalog"), "problem")
        return self


class CheckResult(StrictModel):
    """One statistical test: accepted iff p_value ≥ alpha; [lower, upper] is the acceptance
    region of the statistic."""

    name: str
    statistic: float | None
    distribution: str
    lower: float | None
    upper: float | None
    p_value: float | None
    alpha: float
    accepted: bool
    detail: str = ""


class VarianceFactorCheck(CheckResult):
    """Förstner (28.143)–(28.144): K·R·s² ~ χ²(K·R) with s² the mean of the K σ̂0²."""

    mean: float | None = Field(description="s², the mean estimated variance factor.")
    interval: list[float | None] = Field(description="1 − alpha confidence interval of the "
                                                     "true variance factor.")


class CovarianceCheck(CheckResult):
    """Förstner (28.147): Box-corrected likelihood-ratio test of Σ̂ against Σ_x̂x̂; ``scatter``:
    the exact trace test Σ_k |z_k − z̄|² ~ χ²((K−1)U)."""

    scatter: CheckResult


class MonteCarloTests(StrictModel):
    variance_factor: VarianceFactorCheck | None
    covariance: CovarianceCheck | None
    bias: CheckResult | None = Field(description="Förstner (28.149): K (m − x̃)ᵀ Σ⁻¹ (m − x̃) ~ "
                                                 "χ²(U).")
    reasons: dict[str, str] = Field(description="Why a test is missing (null).")


class ParameterCheck(StrictModel):
    name: str
    truth: float | None
    mean: float | None
    bias: float | None
    bias_interval: list[float | None]
    std_theoretical: float | None
    std_empirical: float | None
    std_ratio: float | None = Field(description="std_empirical / std_theoretical.")
    std_ratio_interval: list[float | None]


class SampleCount(StrictModel):
    requested: int
    done: int = Field(description="Simulated (fewer than requested when stopped at the time "
                                  "limit).")
    used: int = Field(description="Estimated successfully and used in the tests.")
    failed: dict[str, int] = Field(description="Samples that could not be estimated, by "
                                               "error code (e.g. `not_converged`).")
    failure_examples: dict[str, str]
    stopped: Literal["completed", "time_limit"]
    elapsed_seconds: float


class MonteCarloCovariance(StrictModel):
    order: list[str]
    theoretical: list[list[float | None]] = Field(description="Σ_x̂x̂ at the truth (σ0² = 1).")
    empirical: list[list[float | None]] = Field(description="Sample covariance of the K "
                                                            "estimates (28.145).")
    reported_mean: list[list[float | None]] = Field(description="Mean of the K reported "
                                                                "theoretical covariances.")


class FalseAlarmCheck(StrictModel):
    flagged: int
    tests: int
    rate: float | None
    expected_rate: float | None = Field(description="Mean configured α_d of the group tests.")
    alpha_by_dimension: dict[str, float]
    test: CheckResult | None


class MonteCarloResponse(StrictModel):
    verdict: Literal["passed", "failed", "inconclusive"]
    messages: list[str]
    seed: int
    noise_scale: float
    alpha: float
    redundancy: int
    truth_source: Literal["estimate", "given"]
    samples: SampleCount
    parameters: list[ParameterCheck] | None
    covariance: MonteCarloCovariance | None
    tests: MonteCarloTests
    false_alarms: FalseAlarmCheck | None

"""The response of every estimation endpoint (documentation of the contract; responses are
serialised directly from the engine result, see app/serialize.py). ``null`` marks values that
do not exist (e.g. tests of a group with zero redundancy); responses never contain NaN."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field

Number = float | None


class Parameters(BaseModel):
    names: list[str]
    values: list[float]
    std: list[Number] = Field(description="Theoretical standard deviations (σ0² = 1).")
    std_empirical: list[Number] | None = Field(description="Standard deviations scaled by the "
                                                           "estimated variance factor; null "
                                                           "when the redundancy is 0.")


class ParameterCovariance(BaseModel):
    theoretical: list[list[Number]] = Field(description="Σ_x̂x̂ = N⁻¹ (σ0² = 1), U×U.")
    empirical: list[list[Number]] | None = Field(description="σ̂0² N⁻¹; null when the "
                                                             "redundancy is 0.")


class StatisticalTest(BaseModel):
    statistic: Number
    distribution: str
    p_value: Number
    lower: Number
    upper: Number
    accepted: bool
    alpha: float


class VarianceFactor(BaseModel):
    estimate: Number = Field(description="σ̂0² = vᵀWv / R; null when R = 0.")
    redundancy: int
    omega: Number = Field(description="vᵀWv, the weighted sum of squared residuals.")
    test: StatisticalTest | None = Field(description="Two-sided test of σ̂0² against 1, "
                                                     "F(R, ∞).")
    reason: str | None


class GroupDiagnostic(BaseModel):
    group: int
    indices: list[int] = Field(description="Observations (or constraints) of the group.")
    residual: Number | list[Number] = Field(description="v = fitted − observed; a number for "
                                                        "a scalar group, a list for d > 1.")
    redundancy: Number = Field(description="tr R_ii (the redundancy numbers sum to R).")
    redundancy_min: Number = Field(description="Smallest eigenvalue of R_ii (r_i for a "
                                               "scalar).")
    test_statistic: Number = Field(description="z = −v/σ_v for a scalar, sqrt(X/d) for a "
                                               "group.")
    p_value: Number
    estimated_error: Number | list[Number] = Field(description="−v/r for a scalar, the group "
                                                               "analogue otherwise.")
    mdb: Number = Field(description="Minimal detectable bias at δ0.")
    sensitivity: Number = Field(description="Largest influence of an undetectable error on the"
                                            " parameters, in units of their std.")
    sensitivity_of_interest: Number = Field(None, description="Only when parameters of "
                                                              "interest were named.")
    outlier: bool | None = Field(description="Whether the test rejects; null when it cannot "
                                             "be carried out.")
    available: bool
    reason: str | None


class Extreme(BaseModel):
    value: Number
    at: int | None = Field(description="Group where the extreme occurs.")
    acceptable: bool | None
    threshold: Number


class Summary(BaseModel):
    max_residual: Extreme
    min_redundancy_number: Extreme
    max_test_statistic: Extreme
    max_mdb: Extreme
    max_sensitivity: Extreme
    max_sensitivity_of_interest: Extreme | None
    verdict: str = Field(description="ok, weak (geometry), suspect (a test rejects) or "
                                     "unchecked (no redundancy).")
    messages: list[str]


class Convergence(BaseModel):
    converged: bool
    iterations: int
    method: str
    criterion: str = Field("", description="The convergence criterion that was met.")
    history: list[dict[str, Any]]


class TestLevels(BaseModel):
    delta0: float
    alpha_by_dimension: dict[str, float] = Field(description="Significance per group "
                                                             "dimension (B-method).")
    critical_values: dict[str, float] = Field(description="χ²_d critical value per group "
                                                          "dimension.")


class SnoopingRemoval(BaseModel):
    group: int = Field(description="Original group number.")
    indices: list[int] = Field(description="Original observation indices of the group.")
    iteration: int = Field(description="Round (1-based) in which the group was removed.")
    test_statistic: Number = Field(description="Its test statistic when it was removed.")
    chi2: Number = Field(description="X = vᵀ Σ_vv⁻¹ v of the group when it was removed.")
    p_value: Number
    estimated_error: Number | list[Number] = Field(description="Its estimated error when it "
                                                               "was removed.")
    final_test_statistic: Number = Field(None, description="Its test against the final "
                                                           "estimate (predicted misclosure), "
                                                           "where computed (not with a full "
                                                           "covariance matrix).")
    final_p_value: Number = None


class SnoopingRefusal(BaseModel):
    group: int = Field(description="Original group number of a rejected group that was kept.")
    iteration: int
    reason: str


class OutlierReport(BaseModel):
    """What data snooping did. The rest of the response is the final estimate from the kept
    groups; its `diagnostics` (`group`, `indices`) and `summary` (`at`) use the original
    group numbers and observation indices."""

    method: str = Field(description="`snooping`.")
    removed: list[SnoopingRemoval] = Field(description="Removed groups in order of removal.")
    refused: list[SnoopingRefusal] = Field(description="Rejected groups that were not removed "
                                                       "because the problem would become "
                                                       "undeterminable, and why.")
    iterations: int = Field(description="Test rounds, the final one included (removals + 1).")
    max_removals: int
    stopped: str = Field(description="Why the iteration stopped.")
    kept_indices: list[int] = Field(description="Original indices of the observations of the "
                                                "final estimate: `fitted[k]` and `residuals[k]`"
                                                " belong to observation `kept_indices[k]`.")


class EstimationResponse(BaseModel):
    """Estimated parameters, both covariances and the self-diagnosis (seed ch. 6)."""

    parameters: Parameters
    covariance: ParameterCovariance
    fitted: list[Number] = Field(description="f(x̂) per observation. With data snooping: "
                                             "for the kept observations only, in the order of "
                                             "`outliers.kept_indices`.")
    residuals: list[Number] = Field(description="v = fitted − observed (with data snooping: "
                                                "kept observations only, see `fitted`).")
    variance_factor: VarianceFactor
    diagnostics: list[GroupDiagnostic]
    summary: Summary
    convergence: Convergence | None
    test_levels: TestLevels
    extras: dict[str, Any] | None = Field(None, description="Model-specific additions.")
    outliers: OutlierReport | None = Field(None, description="Only with `options.outliers`: "
                                                             "the data snooping report.")

"""The response of every estimation endpoint (documentation of the contract; responses are
serialised directly from the engine result, see app/serialize.py). ``null`` marks values that
do not exist (e.g. tests of a group with zero redundancy); responses never contain NaN."""

from __future__ import annotations

import math
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

Number = float | None


class Parameters(BaseModel):
    names: list[str]
    values: list[float]
    std: list[Number] = Field(description="Theoretical standard deviations (σ0² = 1).")
    std_empirical: list[Number] | None = Field(description="Standard deviations scaled by the "
                                                           "estimated variance factor; null "
                                                           "when the redundancy is 0.")


class Typed(BaseModel):
    """A response class that replaced a plain object (0.2.0): its members can still be read
    as items (``block["value"]``), deprecated until 0.4.0; read attributes instead."""

    def __getitem__(self, key: str) -> Any:
        extra = self.__pydantic_extra__ or {}
        if key in extra:
            return extra[key]
        if key in type(self).model_fields:
            return getattr(self, key)
        raise KeyError(key)

    def __contains__(self, key: object) -> bool:
        return key in (self.__pydantic_extra__ or {}) or (
            key in type(self).model_fields and getattr(self, key) is not None)

    def get(self, key: str, default: Any = None) -> Any:
        try:
            return self[key]
        except KeyError:
            return default


class ParameterValues(Typed):
    """Parameter values by name, without their uncertainty (e.g. the robust IRLS estimate)."""

    names: list[str]
    values: list[Number]


JsonScalar = bool | int | float | str | None
ColumnValue = JsonScalar | list[JsonScalar] | list[list[JsonScalar]]
"""The value of one field of a row (a number, a string, a flag, a vector or a matrix)."""


class IterationStep(Typed):
    """One iteration of the estimation; which fields are given depends on the method
    (`convergence.method`): Levenberg–Marquardt `damping` and `accepted`; Gauss–Helmert
    `max_observation_change_over_sigma`, `step_length` and `step_kind`; networks
    `step_length` and `refactorised`."""

    iteration: int
    omega: Number = Field(None, description="vᵀWv after the iteration.")
    max_step_over_sigma: Number = Field(None, description="Largest |Δx_u|/σ_u of the step.")
    damping: Number = Field(None, description="Levenberg–Marquardt damping λ.")
    accepted: bool | None = Field(None, description="The step lowered Ω and was taken.")
    max_observation_change_over_sigma: Number = Field(
        None, description="Gauss–Helmert: largest change of a fitted observation in units of "
                          "its standard deviation.")
    step_length: Number = Field(None, description="The fraction of the computed step taken "
                                                  "(Gauss–Helmert: the line-search factor; "
                                                  "networks: 0 when the step was rejected).")
    step_kind: str | None = Field(None, description="Gauss–Helmert: the kind of step (e.g. "
                                                    "`gauss-newton`).")
    refactorised: bool | None = Field(None, description="Networks: the normal matrix was "
                                                        "factorised afresh.")


class VarianceComponentsStep(Typed):
    """One iteration of the variance component estimation (Förstner ch. 8)."""

    iteration: int
    variances: list[Number] = Field(description="σ_j² used in this iteration.")
    factors: list[Number] = Field(description="f_j² = Ω_j / r_j, the update factors.")
    redundancy: list[Number] = Field(description="r_j, each component's redundancy share.")


class ParameterCovariance(BaseModel):
    """The theoretical and the empirical covariance of an estimate (of the parameters:
    Σ_x̂x̂ = N⁻¹, U×U)."""

    theoretical: list[list[Number]] = Field(description="σ0² = 1 (the stated precision "
                                                        "taken as right), e.g. N⁻¹.")
    empirical: list[list[Number]] | None = Field(description="× σ̂0² (e.g. σ̂0² N⁻¹); null "
                                                             "when the redundancy is 0.")


class Estimate(Typed):
    """A value with its standard deviations and covariance (docs/api-conventions.md): its
    components' `names`, `values`, the theoretical (σ0² = 1) `std` and the empirical
    (× σ̂0²) `std_empirical`, and both covariances, in the order of `names`."""

    names: list[str]
    values: list[Number]
    std: list[Number] = Field(description="Theoretical standard deviations (σ0² = 1).")
    std_empirical: list[Number] | None = Field(description="Scaled by the estimate's σ̂0²; "
                                                           "null when its redundancy is 0.")
    covariance: ParameterCovariance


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
    redundancy_number: Number = Field(
        description="tr R_ii of R = Σ_v̂v̂ W (the redundancy numbers sum to R). With "
                    "observations correlated across groups R is not symmetric and a "
                    "group's share may exceed 1 (or be negative): use "
                    "`redundancy_number_min`, which lies in [0, 1].")
    redundancy_number_min: Number = Field(
        description="Smallest eigenvalue of the pencil (Σ_ww, W_ii) with w = Wv: for "
                    "uncorrelated groups the smallest eigenvalue of R_ii (r_i for a "
                    "scalar); with correlations the decorrelated redundancy, always in "
                    "[0, 1]; the MDB, the test and the sensitivity use it.")
    test_statistic: Number = Field(description="z = −w/σ_w with w = Σ⁻¹v (= −v/σ_v for "
                                               "uncorrelated observations) for a scalar, "
                                               "sqrt(X/d) with X = wᵢᵀ Σ_wᵢwᵢ⁻¹ wᵢ for a "
                                               "group.")
    p_value: Number
    estimated_error: Number | list[Number] = Field(description="−Σ_wᵢwᵢ⁻¹ wᵢ (−v/r for an "
                                                               "uncorrelated scalar).")
    mdb: Number = Field(description="Minimal detectable bias at δ0: δ0 sqrt(λmax(Σ_wᵢwᵢ⁻¹)) "
                                    "(δ0 σ/√r for an uncorrelated scalar).")
    sensitivity: Number = Field(description="Sensitivity factor μ (Förstner (6.26)/(6.75)): an "
                                            "error of MDB size moves a function of the "
                                            "parameters by up to δ0·μ (`influence`) times its "
                                            "standard deviation; μ alone is that effect per "
                                            "unit of non-centrality.")
    influence: Number = Field(None, description="δ0·μ: the largest shift of any function of "
                                                "the parameters, in units of its standard "
                                                "deviation, that an undetectable (MDB-sized) "
                                                "error in this group causes.")
    sensitivity_of_interest: Number = Field(None, description="Only when parameters of "
                                                              "interest were named: μ for "
                                                              "them, the others as nuisance.")
    influence_of_interest: Number = Field(None, description="Only when parameters of interest"
                                                            " were named: δ0·μ for functions "
                                                            "of them.")
    outlier: bool | None = Field(description="Whether the test rejects; null when it cannot "
                                             "be carried out.")
    available: bool
    reason: str | None


class DiagnosticColumns(BaseModel):
    """The diagnostics with `options.layout` = `columns`: the fields of `GroupDiagnostic`, one
    array each (entry k of every array belongs to the same group), compacted. Numbers carry
    7 significant digits (relative 5·10⁻⁸, far below the uncertainty of these statistics;
    the estimates and covariances elsewhere keep full precision). A field left out because it
    follows from the others is named in `derived` with its formula (checked on the numbers
    sent: the derivation agrees to 6 digits, p-values to 4); a field whose entries are all
    equal is given once in `equal`. `schemas.result.expand_columns` (and the baarda client)
    restore every field."""

    count: int = Field(description="Number of groups listed.")
    group: list[int] | None = Field(None, description="Absent when 0 … count − 1.")
    indices: list[list[int]] | None = Field(None, description="Absent when each group is "
                                                              "the observation of its number.")
    residual: list[Number | list[Number]] | None = None
    redundancy_number: list[Number] | None = None
    redundancy_number_min: list[Number] | None = Field(None, description="Absent when equal to "
                                                                  "`redundancy_number`.")
    test_statistic: list[Number] | None = None
    p_value: list[Number] | None = Field(None, description="Scalar groups: erfc(|z|/√2).")
    estimated_error: list[Number | list[Number]] | None = Field(
        None, description="Scalar groups: test_statistic · mdb / delta0 (Förstner's lecture "
                          "notes ch. 6, (6.53)).")
    mdb: list[Number] | None = None
    sensitivity: list[Number] | None = Field(None, description="Scalar groups: "
                                                               "√((1 − r̄)/r̄), r̄ = "
                                                               "redundancy_number_min (6.26).")
    influence: list[Number] | None = Field(None, description="delta0 · sensitivity.")
    sensitivity_of_interest: list[Number] | None = None
    influence_of_interest: list[Number] | None = None
    outlier: list[bool | None] | None = Field(None, description="Scalar groups: "
                                                                "test_statistic² > "
                                                                "chi2_critical.")
    available: list[bool] | None = None
    reason: list[str | None] | None = None
    derived: dict[str, str] = Field(default_factory=dict, description="Fields left out, with "
                                                                      "how they follow.")
    equal: dict[str, bool | float | str | None] = Field(
        default_factory=dict, description="Fields whose entries are all this value.")
    delta0: float | None = Field(None, description="δ0 of the derivations.")
    chi2_critical: float | None = Field(None, description="χ²₁ critical value of the "
                                                          "derivations.")


ROW_FIELDS = ("group", "indices", "residual", "redundancy_number", "redundancy_number_min",
              "test_statistic", "p_value", "estimated_error", "mdb", "sensitivity", "influence",
              "sensitivity_of_interest", "influence_of_interest", "outlier", "available",
              "reason")
"""The fields of a diagnostics row, in order (those of interest only when named)."""


def _derive(name: str, c: dict[str, list], d0: float | None, crit: float | None) -> list:
    """One derived column of a compact columns object (``DiagnosticColumns.derived``)."""
    def each(f, *names):
        return [None if any(x is None for x in xs) else f(*xs)
                for xs in zip(*(c[k] for k in names), strict=True)]
    if name == "group":
        return list(range(c["#"]))
    if name == "indices":
        return [[g] for g in c["group"]]
    if name == "redundancy_number_min":
        return list(c["redundancy_number"])
    if name == "p_value":
        return each(lambda z: math.erfc(abs(z) / math.sqrt(2.0)), "test_statistic")
    if name == "estimated_error":
        return each(lambda z, m: z * m / d0, "test_statistic", "mdb")
    if name == "sensitivity":
        return each(lambda r: math.sqrt((1.0 - r) / r) if r > 0 else None, "redundancy_number_min")
    if name in ("influence", "influence_of_interest"):
        base = "sensitivity" if name == "influence" else "sensitivity_of_interest"
        return each(lambda s: d0 * s, base)
    if name == "outlier":
        return each(lambda z: z * z > crit, "test_statistic")
    raise ValueError(f"cannot derive {name}")


def expand_columns(columns: dict[str, Any]) -> dict[str, list]:
    """Every field of a columns object (``DiagnosticColumns``) as a full list: derived fields
    computed, equal ones repeated; in the order of a row. Accepts the uncompacted form too."""
    lists = {k: v.tolist() if hasattr(v, "tolist") else list(v) for k, v in columns.items()
             if isinstance(v, (list, tuple)) or hasattr(v, "tolist")}
    n = columns.get("count")
    if not isinstance(n, int):
        n = max((len(v) for v in lists.values()), default=0)
    lists["#"] = n
    for k, v in (columns.get("equal") or {}).items():
        lists[k] = [v] * n
    derived = columns.get("derived") or {}
    d0, crit = columns.get("delta0"), columns.get("chi2_critical")
    for k in ROW_FIELDS:                 # in row order: a derivation's inputs come first
        if k in derived and k not in lists:
            lists[k] = _derive(k, lists, d0, crit)
    return {k: lists[k] for k in ROW_FIELDS if k in lists}


class RecordColumns(BaseModel):
    """A list of the answer (a network's `points`, `observations`) with `options.layout` =
    `columns`: one array per field of its rows (entry k of every array belongs to row k), a
    field holding an object in every row as a nested columns object, fields whose entries
    are all equal given once in `equal`, fields some rows lack named in `absent` (a null there
    means the row has no such key), fields that follow from others named in `derived`.
    Numbers as in rows (estimates and covariances at full precision).
    `schemas.result.expand_records` (and `schemas.network.network_rows`) restore the rows."""

    model_config = ConfigDict(extra="allow")
    __pydantic_extra__: dict[str, list[ColumnValue] | RecordColumns] = Field(init=False)
    """Every other member is a field of the rows: its array, or a nested columns object."""

    count: int = Field(description="Number of rows.")
    equal: dict[str, ColumnValue] = Field(default_factory=dict, description="Fields whose "
                                          "entries are all this value.")
    absent: list[str] = Field(default_factory=list)
    derived: dict[str, str] = Field(default_factory=dict)


RECORD_KEYS = ("count", "equal", "absent", "derived")
"""The keys of a columns object that are not fields."""


def expand_records(columns: dict[str, Any]) -> list[dict[str, Any]]:
    """The rows of a columns object (``RecordColumns``): nested columns objects expanded,
    equal fields repeated, absent nulls dropped (derived fields are the caller's)."""
    n = columns.get("count")
    fields: dict[str, list] = {}
    for k, v in columns.items():
        if k in RECORD_KEYS:
            continue
        if isinstance(v, dict) and "count" in v:
            fields[k] = expand_records(v)
        else:
            fields[k] = v.tolist() if hasattr(v, "tolist") else list(v)
    if not isinstance(n, int):
        n = max((len(v) for v in fields.values()), default=0)
    for k, v in (columns.get("equal") or {}).items():
        fields[k] = [v] * n
    absent = set(columns.get("absent") or ())
    keys = list(fields)
    rows = [dict(zip(keys, values, strict=True)) for values in zip(*fields.values(),
                                                                   strict=True)]
    if not keys:
        rows = [{} for _ in range(n)]
    if absent:
        for row in rows:
            for k in absent & row.keys():
                if row[k] is None:
                    del row[k]
    return rows


def diagnostic_rows(diagnostics: list | dict | None) -> list[dict[str, Any]]:
    """The diagnostics of an answer as one dict per group, whichever ``options.layout`` it
    has (rows are returned as they are, columns are expanded and zipped into rows)."""
    if isinstance(diagnostics, list):
        return diagnostics
    if not isinstance(diagnostics, dict):
        return []
    try:
        cols = expand_columns(diagnostics)
    except (TypeError, ValueError, ZeroDivisionError):   # a malformed document: no rows
        return []
    keys = list(cols)
    return [dict(zip(keys, values, strict=True))       # a malformed (ragged) document: cut
            for values in zip(*cols.values(), strict=False)]


class Extreme(BaseModel):
    value: Number
    at: int | None = Field(description="Group where the extreme occurs.")
    acceptable: bool | None
    threshold: Number


class TestStatisticExtreme(Extreme):
    """The largest test statistic (|z| for scalars, sqrt(X/d) for groups); `acceptable`:
    its own test does not reject."""

    p_value_familywise: Number = Field(None, description="Probability under H0 that the "
                                       "largest test statistic over all tested groups is at "
                                       "least this one (Šidák over the groups, each through "
                                       "its own distribution). Below "
                                       "`options.alpha_familywise`: verdict `suspect`.")
    threshold_familywise: Number = Field(None, description="Critical value of the largest "
                                         "test statistic at `options.alpha_familywise` "
                                         "(default 0.01), in the unit of the statistic: a z "
                                         "for scalars, sqrt(X/d) for groups.")


class Conditioning(BaseModel):
    value: Number = Field(description="Condition number of the column-scaled normal "
                                      "equations (λmax/λmin).")
    digits_lost: Number = Field(description="log10 of it: the decimal digits rounding can "
                                            "cost in solving the normal equations (of about "
                                            "16).")
    acceptable: bool | None = Field(description="Whether at least half of the digits "
                                                "remain (digits_lost ≤ 8); otherwise a message"
                                                " says so.")


class Linearity(BaseModel):
    """Whether the first-order covariance can be trusted: the second-order bias of the
    estimate in standard deviations (docs/reading-the-self-diagnosis.md#linearity)."""

    value: Number = Field(description="Mahalanobis norm √(bᵀ Σ⁻¹ b) of the second-order bias "
                                      "b (empirical covariance); 0 for linear models.")
    threshold: Number
    acceptable: bool | None = Field(description="value ≤ threshold; otherwise the verdict "
                                                "is at least `weak`.")
    measure: str = Field(description="What was computed.")
    value_theoretical: Number = Field(None, description="The same with σ0 = 1.")
    bias: list[float] | None = Field(None, description="The bias vector b of the "
                                                       "parameters (empirical).")


class Summary(BaseModel):
    max_residual: Extreme
    min_redundancy_number: Extreme
    max_test_statistic: TestStatisticExtreme
    max_mdb: Extreme
    max_sensitivity: Extreme
    max_sensitivity_of_interest: Extreme | None
    max_influence: Extreme | None = Field(None, description="Largest `influence` δ0·μ; "
                                          "acceptable if ≤ 10·δ0 (the sensitivity threshold "
                                          "10 times δ0).")
    conditioning: Conditioning | None = None
    verdict: str = Field(description="ok, weak (geometry), suspect (a test rejects, the "
                                     "largest test statistic is more extreme than chance "
                                     "explains, or more groups are rejected than chance "
                                     "explains) or unchecked (no redundancy).")
    messages: list[str]
    linearity: Linearity | None = Field(None, description="Second-order (non-linearity) "
                                                          "check of an iterative estimate; "
                                                          "null where not computed.")


class Convergence(BaseModel):
    converged: bool
    iterations: int
    method: str
    criterion: str = Field("", description="The convergence criterion that was met.")
    history: list[IterationStep]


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
    """Estimated parameters, both covariances and the self-diagnosis (Förstner ch. 6)."""

    parameters: Parameters
    covariance: ParameterCovariance
    fitted: list[Number] | None = Field(
        description="f(x̂) per observation. With data snooping: for the kept observations "
                    "only, in the order of `outliers.kept_indices`. Null with `options.layout`"
                    " = `columns`: it is observed + `residuals`.")
    residuals: list[Number] | None = Field(
        description="v = fitted − observed (with data snooping: kept observations only, see "
                    "`fitted`). Null with `options.layout` = `columns` when the diagnostics' "
                    "`residual` column holds them (every group one observation, in order).")
    variance_factor: VarianceFactor
    diagnostics: list[GroupDiagnostic] | DiagnosticColumns = Field(
        description="Per group (`options.layout`: `rows`, the default) or per field "
                    "(`columns`); only the groups `options.diagnostics` asks for.")
    summary: Summary
    convergence: Convergence | None
    test_levels: TestLevels
    geometry: EstimationGeometry | None = Field(
        None, description="The model's geometry (`schemas.geometry`, by `model`): of a "
                          "formula fit its formula; null for a linear adjustment.")
    outliers: OutlierReport | None = Field(None, description="Only with `options.outliers`: "
                                                             "the data snooping report.")
    priors: PriorReport | None = Field(None, description="Only with `priors`: the prior "
                                                     "compared with the data-only estimate "
                                                     "(Förstner ch. 9).")
    variance_components: VarianceComponentsReport | None = Field(
        None, description="Only with `options.variance_components`: the estimated variance "
                          "components (the rest of the response is the estimate with them).")
    robust: RobustReport | None = Field(None, description="Only with `options.robust`: the "
                                                          "robust M-estimation report.")
    ransac: RansacReport | None = Field(None, description="Only with `options.ransac`: the "
                                                          "RANSAC / MSAC report.")


class RansacRejection(BaseModel):
    point: int = Field(description="Original point number.")
    indices: list[int] = Field(description="Its constraint indices.")
    distance: Number = Field(description="Its distance from the final estimate as scored: "
                                         "sqrt(X), X = gᵀ(BΣBᵀ)⁻¹g (σ units).")
    test_statistic: Number = Field(description="Its test against the final estimate: "
                                               "misclosure w = g(x̂, p) with D(w) = BΣBᵀ + "
                                               "AΣ_x̂x̂Aᵀ; z = −w/σ_w for one constraint, "
                                               "sqrt(X/c) for c.")
    p_value: Number
    rejected: bool | None = Field(description="Whether that test rejects at the configured "
                                              "level (α_c of the B-method).")


class RansacReport(BaseModel):
    """What RANSAC / MSAC did. The rest of the response is the rigorous estimate from the
    inliers; its `diagnostics` (`group`, `indices`) and `summary` (`at`) use the original
    point numbers and constraint indices."""

    method: str = Field(description="`msac` or `ransac` (the scoring).")
    seed: int = Field(description="Seed of the sampling (given or drawn): repeat it to get "
                                  "the same response.")
    seed_given: bool
    iterations: int = Field(description="Minimal samples drawn (degenerate ones included).")
    degenerate_samples: int = Field(description="Samples the direct solution refused.")
    required_iterations: Number = Field(description="log(1 − confidence)/log(1 − ε^m) for the "
                                                    "best inlier ratio ε (null: infinite).")
    max_iterations: int
    confidence: float
    sample_size: int = Field(description="m, the points of a minimal sample.")
    threshold: float = Field(description="Inlier threshold on sqrt(X) (σ units).")
    threshold_default: bool = Field(description="Whether it is the default: sqrt of the χ²_c "
                                                "critical value of the test level.")
    inlier_ratio: float
    inliers: list[int] = Field(description="Original numbers of the points of the final "
                                           "estimate, ascending.")
    kept_indices: list[int] = Field(description="Original indices of the coordinates of the "
                                                "final estimate: `fitted[k]` and "
                                                "`residuals[k]` belong to `kept_indices[k]`.")
    rejected: list[RansacRejection] = Field(description="The other points, each tested "
                                                        "against the final estimate.")
    refinements: int = Field(description="Rigorous estimates of the local optimisation "
                                         "(consensus → estimate → consensus).")
    consensus_stable: bool = Field(description="Whether the final estimate reproduces its "
                                               "own consensus.")
    stopped: str
    best_sample: list[int] = Field(description="The minimal sample of the best hypothesis.")


class RobustStep(BaseModel):
    iteration: int
    norm: str = Field(description="The norm of this reweighting (`huber` for the start of a "
                                  "redescending norm).")
    objective: float = Field(description="Σ ρ(u_i) at the estimate the weights came from.")
    max_weight_change: float
    max_parameter_change: float = Field(description="In units of the least-squares std.")
    zero_weights: int


class RobustExclusion(BaseModel):
    group: int = Field(description="Original group number.")
    indices: list[int] = Field(description="Original observation (point models: constraint) "
                                           "indices of the group.")
    argument: Number = Field(description="Its argument u at the robust fit.")
    weight: Number = Field(description="Its final weight.")
    test_statistic: Number = Field(description="Its outlier test against the robust fit "
                                               "(normalised: z for a scalar, sqrt(X̃/d)).")
    chi2: Number = Field(description="X̃ = d·u² (normalised argument).")
    p_value: Number
    reason: str = Field(description="`weight 0` and/or `rejected by the outlier test against "
                                    "the robust fit`.")
    final_test_statistic: Number = Field(None, description="Its test against the final "
                                                           "estimate (predicted misclosure), "
                                                           "where computed (linear model, "
                                                           "no full covariance matrix).")
    final_p_value: Number = None


class RobustReport(BaseModel):
    """What robust M-estimation did. The rest of the response is least squares from the
    inliers; its `diagnostics` (`group`, `indices`) and `summary` (`at`) use the original group
    numbers and observation indices."""

    method: str = Field(description="`m_estimation`.")
    norm: str
    tuning: float = Field(description="Tuning constant c in units of the argument.")
    tuning_source: str = Field(description="`given`, `default`, `test` (critical value of the "
                                           "1-D outlier test) or `mdl` (description length).")
    outlier_fraction: Number = None
    outlier_range: Number = None
    argument: str = Field(description="`normalised` (sqrt(Ω_i/r_i)) or `whitened` "
                                      "(sqrt(Ω_i)).")
    start: str = Field(description="Where the iteration started.")
    iterations: int
    parameters: ParameterValues = Field(description="The robust (IRLS) estimate.")
    weights: list[Number] = Field(description="Final weight per original group.")
    arguments: list[Number] = Field(description="Argument u per original group at the robust "
                                                "fit (signed as z = −v/σ_v for scalars).")
    inliers: list[int] = Field(description="Original groups of the final estimate.")
    excluded: list[RobustExclusion]
    history: list[RobustStep]
    kept_indices: list[int] = Field(description="Original indices of the observations of the "
                                                "final estimate: `fitted[k]` and "
                                                "`residuals[k]` belong to `kept_indices[k]`.")


class VarianceComponentEstimate(BaseModel):
    name: str = Field(description="Component name (`constant`, `scale` for "
                                  "constant_plus_scale).")
    variance: float = Field(description="σ̂_j²: the factor of the stated covariance of its "
                                        "groups (1: the stated precision fits).")
    std: Number = Field(description="Standard deviation of σ̂_j² (see `precision`); null when "
                                    "the components are not separable.")
    redundancy: float = Field(description="r_j: the component's share of the redundancy (the "
                                          "shares sum to the total redundancy R).")
    omega: float = Field(description="Ω_j: its share of the weighted sum of squared residuals "
                                     "(σ̂_j² scaled Ω_j / r_j = 1 at convergence).")
    groups: list[int] | None = Field(None, description="per_group: the groups it owns.")
    at_zero: bool = Field(description="The component went to zero and is held at the floor.")


class VarianceComponentsReport(BaseModel):
    """Variance component estimation (Förstner ch. 8). The rest of the response is the estimate
    with the covariance Σ_g of every group multiplied by `group_factors[g]`."""

    model: str = Field(description="`per_group` or `constant_plus_scale`.")
    method: str = Field(description="`scoring` or `multiplicative`.")
    components: list[VarianceComponentEstimate]
    covariance: list[list[Number]] | None = Field(description="Covariance of the σ̂_j² (see "
                                                              "`precision`).")
    correlation: list[list[Number]] | None
    precision: str = Field(description="How `std` and `covariance` are computed.")
    separable: bool = Field(description="Whether the data tell the components apart (no "
                                        "correlation of their estimates beyond 0.99).")
    converged: bool
    iterations: int
    tolerance: float
    history: list[VarianceComponentsStep] = Field(description="Per iteration: `variances` used, "
                                                      "update `factors` f_j², `redundancy` "
                                                      "shares.")
    group_factors: list[float] = Field(description="Factor of the stated covariance of each "
                                                   "observation group in the final estimate.")
    fixed_groups: list[int] = Field(default_factory=list, description="Groups in no "
                                    "component, keeping their stated covariance (factor 1): a "
                                    "prior not named in `components`.")
    messages: list[str]


PriorEstimate = Estimate
"""The prior's parameters in one estimate (`names` = `priors.parameters`)."""


class PriorValues(BaseModel):
    values: list[Number] = Field(description="The prior mean μ.")
    std: list[Number]
    covariance: list[list[Number]] = Field(description="Σ_P.")


class PriorTest(BaseModel):
    """Test of the prior against the data-only estimate (Förstner ch. 9: pre-calibration vs in-situ
    self-calibration): d = x̂_data − μ, D(d) = Σ_x̂x̂,data + Σ_P (theoretical), X = dᵀD(d)⁻¹d ~
    χ²_k. For a linear model X equals the prior group's χ² in the joint adjustment."""

    chi2: Number = Field(description="X = dᵀ D(d)⁻¹ d.")
    dimension: int = Field(description="k, the number of prior parameters.")
    test_statistic: Number = Field(description="−d/σ_d for k = 1 (the group convention "
                                               "z = −v/σ_v), sqrt(X/k) otherwise.")
    p_value: Number
    alpha: float = Field(description="Significance for dimension k (B-method, as for the "
                                     "groups).")
    critical_value: float = Field(description="χ²_k critical value.")
    accepted: bool = Field(description="Whether the prior is consistent with the data.")


class PriorReport(BaseModel):
    """Prior information compared with the data (Förstner ch. 9). The prior is also one group of
    `diagnostics` (number `group`), tested like the others; data snooping may remove it."""

    parameters: list[str]
    group: int = Field(description="The prior's group number in `diagnostics` (= number of "
                                   "data groups).")
    in_estimate: bool = Field(description="Whether the estimate uses the prior (false when "
                                          "data snooping removed it).")
    prior: PriorValues
    posterior: PriorEstimate | None = Field(description="The maximum a posteriori estimate "
                                                        "(the response's parameters); null "
                                                        "when the prior is not in the "
                                                        "estimate.")
    data_only: PriorEstimate | None = Field(description="The estimate from the data alone "
                                                        "(kept data groups); null when the "
                                                        "data alone do not determine it.")
    data_only_reason: str | None
    test: PriorTest | None = Field(description="Null when there is no data-only estimate.")
    verdict: str = Field(description="consistent, contradicts or untestable.")
    message: str

from .geometry import EstimationGeometry  # noqa: E402  (it builds on the classes above)

"""Building blocks shared by the request models: finite numbers, covariance forms, groups,
parameter references and test options. The schema checks types and structure; shapes and
values (lengths, positive definiteness, partitions, ranges) are checked by the engine, which
reports the JSON path of the offending field."""

from __future__ import annotations

from contextvars import ContextVar
from typing import Annotated, Any, ClassVar, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    GetJsonSchemaHandler,
    PlainValidator,
    WithJsonSchema,
    model_validator,
)
from pydantic_core import CoreSchema, PydanticCustomError

from .units import Units

MAX_MAGNITUDE = 1e50
"""Largest magnitude of a number in a request (app/strict_json.py also refuses nonzero
magnitudes below 1e-50, which a JSON schema cannot say)."""
FiniteFloat = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-MAX_MAGNITUDE,
                                     le=MAX_MAGNITUDE)]
"""A JSON number (integers accepted) of magnitude ≤ 1e50; NaN, ±Infinity, strings and
booleans are rejected."""
PositiveFloat = Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)]
Probability = Annotated[float, Field(strict=True, gt=0, lt=1)]
"""A significance level or probability strictly between 0 and 1."""

Vector = list[FiniteFloat]
Matrix = list[list[FiniteFloat]]
Index = Annotated[int, Field(strict=True, ge=-(2 ** 63), le=2 ** 63 - 1)]


def _parameter_ref(value: Any) -> str | int:
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise ValueError("a parameter is named by its name (string) or its index (integer)")
    return value


ParameterRef = Annotated[
    str | int,
    PlainValidator(_parameter_ref),
    WithJsonSchema({"anyOf": [{"type": "string"}, {"type": "integer", "minimum": 0}]}),
]

Groups = Annotated[
    list[list[Index]] | None,
    Field(description="Observation groups tested together: a list of lists of observation "
                      "indices (0-based) that partitions all observations. Default: one group "
                      "per scalar observation.",
          examples=[[[0, 1], [2, 3]]]),
]

ParametersOfInterest = Annotated[
    list[ParameterRef] | None,
    Field(description="Parameters (names or 0-based indices) whose sensitivity to undetected "
                      "errors is reported separately (`sensitivity_of_interest`); the others are "
                      "treated as nuisance parameters."),
]


class StrictModel(BaseModel):
    """Request models reject unknown fields, so typos are reported instead of ignored."""

    model_config = ConfigDict(extra="forbid")


SENT_AS: ContextVar[dict[str, str] | None] = ContextVar("baarda_sent_as", default=None)
"""Canonical field name → the deprecated name the current request used for it (set while the
request is validated; ``app/problems.py`` names the field as it was sent in error paths)."""

REMOVED_IN = "0.4.0"
"""The version that drops the deprecated field names of 0.2.0 (docs/api-conventions.md:
a renamed field keeps its old name as an accepted alias for one minor version)."""


class Renamed(StrictModel):
    """A request model some of whose fields were renamed: ``RENAMED`` maps each deprecated
    name to its canonical name. The old name is still accepted (and listed in the schema as a
    ``deprecated`` property) for one minor version; a body giving both names is refused with a
    422. The old name also reads the new field as a Python attribute, for the callers in
    ``app/`` not yet moved to the new name."""

    RENAMED: ClassVar[dict[str, str]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        for old, new in cls.__dict__.get("RENAMED", {}).items():
            setattr(cls, old, property(lambda self, new=new: getattr(self, new),
                                       doc=f"Deprecated: `{new}`."))

    @model_validator(mode="before")
    @classmethod
    def _deprecated_names(cls, data: Any) -> Any:
        if not isinstance(data, dict) or not any(old in data for old in cls.RENAMED):
            return data
        data = dict(data)
        for old, new in cls.RENAMED.items():
            if old not in data:
                continue
            if data[old] is None:       # null is absent (as in the schema's rules)
                del data[old]
                continue
            if data.get(new) is not None:
                raise PydanticCustomError(
                    "renamed_field_twice", "`{old}` is the deprecated name of `{new}` (until "
                    "{removed}): give `{new}` only, not both",
                    {"old": old, "new": new, "removed": REMOVED_IN})
            data[new] = data.pop(old)
            SENT_AS.set({**(SENT_AS.get() or {}), new: old})
        return data

    @classmethod
    def __get_pydantic_json_schema__(cls, core_schema: CoreSchema,
                                     handler: GetJsonSchemaHandler) -> dict[str, Any]:
        schema = handler(core_schema)
        target = handler.resolve_ref_schema(schema)
        properties = target.get("properties", {})
        for old, new in cls.RENAMED.items():
            if new not in properties or old in properties:
                continue
            properties[old] = {**properties[new], "deprecated": True,
                               "description": f"Deprecated name of `{new}` (accepted until "
                                              f"{REMOVED_IN}; give one of the two)."}
            properties[old].pop("title", None)
            properties[old].pop("default", None)
            rules = target.setdefault("allOf", [])
            rules.append(at_most_one(old, new))
            if new in target.get("required", []):
                target["required"].remove(new)
                rules.append({"anyOf": [{"required": [new]}, {"required": [old]}]})
        return schema


def given(name: str, unset: dict[str, list[Any]] | None = None) -> dict[str, Any]:
    """JSON Schema: property ``name`` is present and not null (nor one of its ``unset``
    values: ``{"outliers": [None, "none"]}``)."""
    values = (unset or {}).get(name, [None])
    return {"required": [name], "properties": {name: {"not": {"enum": values}}}}


def absent(name: str) -> dict[str, Any]:
    """JSON Schema: property ``name`` is absent or null."""
    return {"not": given(name)}


def nested(name: str, rule: dict[str, Any]) -> dict[str, Any]:
    """JSON Schema: property ``name``, where given, satisfies ``rule``."""
    return {"properties": {name: {"anyOf": [{"type": "null"}, rule]}}}


def one_of(*names: str) -> dict[str, Any]:
    """JSON Schema of ``exactly_one``: exactly one of ``names`` is given (and not null)."""
    return {"oneOf": [given(n) for n in names]}


def at_most_one(*names: str, unset: dict[str, list[Any]] | None = None) -> dict[str, Any]:
    """JSON Schema: at most one of ``names`` is given (and not null)."""
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
    return {"not": {"anyOf": [{"allOf": [given(a, unset), given(b, unset)]}
                              for a, b in pairs]}}


def any_of_nonempty(*names: str) -> dict[str, Any]:
    """JSON Schema: at least one of the lists ``names`` is given and not empty."""
    return {"anyOf": [{"required": [n], "properties": {n: {"type": "array", "minItems": 1}}}
                      for n in names]}


def schema_rules(*rules: dict[str, Any], **extra: Any) -> dict[str, Any]:
    """``json_schema_extra`` of a model: its cross-field ``rules`` (``one_of``, ``at_most_one``,
    ...) as one ``allOf``, plus ``extra`` (e.g. ``examples``)."""
    return {"allOf": list(rules), **extra}


UNSET_STRATEGY = {"outliers": [None, "none"]}
"""Values of the strategy options that choose no strategy."""


def exactly_one(model: BaseModel, names: tuple[str, ...], what: str) -> None:
    given = [n for n in names if getattr(model, n) is not None]
    if len(given) != 1:
        found = f"got {', '.join(given)}" if given else "got none"
        raise ValueError(f"{what}: give exactly one of {', '.join(names)} ({found})")


class VariableSigma(StrictModel):
    """Standard deviation of one observed variable: one value or one per point (0 allowed:
    the value is held fixed)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        one_of("sigma", "sigmas")))

    sigma: FiniteFloat | None = None
    sigmas: Vector | None = None

    @model_validator(mode="after")
    def _one_form(self) -> VariableSigma:
        exactly_one(self, ("sigma", "sigmas"), "per_variable entry")
        return self


COVARIANCE_FORMS = ("sigma", "sigmas", "matrix", "blocks", "per_variable")


class Covariance(StrictModel):
    """Covariance of observations, D(l) = Σ: the one covariance spec of a vector of
    observations (points have `PointCovariance`). Exactly one form; omitted altogether it
    means σ = 1 for every observation. Where a form does not apply the answer is a 422 naming
    it: `per_variable` is for implicit formulas only; a prior (`priors.covariance`) takes
    `sigma`, `sigmas` or `matrix`."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        one_of(*COVARIANCE_FORMS)))

    sigma: FiniteFloat | None = Field(None, description="One standard deviation for all "
                                                        "observations.")
    sigmas: Vector | None = Field(None, description="One standard deviation per observation.")
    matrix: Matrix | None = Field(None, description="Full N×N covariance matrix (correlations "
                                                    "across groups allowed; N ≤ 4000).")
    blocks: list[Matrix] | None = Field(None, description="One d×d covariance block per "
                                                          "observation group, in the order of "
                                                          "`groups` (implicit formulas: one "
                                                          "d×d block per point, d observed "
                                                          "variables in the order of "
                                                          "`observed`).")
    per_variable: dict[str, VariableSigma] | None = Field(
        None, description="Implicit formulas only: the standard deviation of each observed "
                          "variable.")

    @model_validator(mode="after")
    def _one_form(self) -> Covariance:
        exactly_one(self, COVARIANCE_FORMS, "covariance")
        return self


class TestOptions(StrictModel):
    """Significance and power of the tests. Defaults: alpha = 0.001, beta0 = 0.8, hence
    delta0 = 4.13 (Baarda's B-method: the same delta0 for groups of every dimension). Give
    `alpha` or `delta0`, not both: the other one follows from beta0."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        at_most_one("alpha", "delta0")))

    alpha: FiniteFloat | None = Field(None, ge=1e-12,
                                      description="Significance of one-dimensional "
                                                  "outlier tests (default 0.001).")
    beta0: FiniteFloat | None = Field(None, ge=0.01, le=0.9999,
                                      description="Power of the tests (default 0.8).")
    delta0: FiniteFloat | None = Field(None, le=100,
                                       description="Non-centrality (lower bound of a "
                                                         "detectable error in units of its "
                                                         "standard deviation); default: from "
                                                         "alpha and beta0 (4.13).")
    alpha_variance_factor: FiniteFloat | None = Field(None, ge=1e-12,
                                                      description="Two-sided "
                                                      "significance of the variance factor "
                                                      "test (default 0.001).")
    alpha_familywise: FiniteFloat | None = Field(None, description="Significance of the "
                                                 "largest test statistic over all tested "
                                                 "groups (familywise, Šidák; default 0.01): "
                                                 "below it the verdict is `suspect`.")
    units: Units | None = Field(None, exclude=True,
                                description="Units of the parameters and observations, shown "
                                            "in the HTML report and the CLI summary next to "
                                            "the values (labels only: not used in the "
                                            "computation; docs/reports.md).")

    @model_validator(mode="after")
    def _alpha_or_delta0(self) -> TestOptions:
        if self.alpha is not None and self.delta0 is not None:
            raise ValueError("options: give alpha (delta0 is derived from alpha and beta0) or "
                             "delta0 (alpha is derived from delta0 and beta0), not both")
        return self


class RobustOptions(StrictModel):
    """Robust M-estimation by iteratively reweighted least squares (engine.m_estimation). The
    response is least squares from the inliers the robust fit finds (groups with weight 0, and
    groups the outlier test rejects against the robust fit, are excluded), with honest
    diagnostics; `robust` reports the robust fit, the weights and the excluded groups."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules({"anyOf": [
        {"allOf": [absent("outlier_fraction"), absent("outlier_range")]},
        {"allOf": [given("outlier_fraction"), given("outlier_range"), absent("tuning"),
                   {"required": ["norm"], "properties": {"norm": {"const": "truncated"}}}]}]}))

    norm: Literal["huber", "biweight", "truncated"] = Field(
        description="`huber` (convex), `biweight` (Tukey, redescending) or `truncated` "
                    "(truncated quadratic, Förstner (1.52): weights 1 or 0). Redescending norms "
                    "start from the Huber estimate.")
    tuning: Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)] | None = Field(
        None, description="Tuning constant c in units of the argument. Defaults: huber 1.345, "
                          "biweight 4.685 (95 % efficiency at the normal distribution); "
                          "truncated: the critical value of the one-dimensional outlier test "
                          "(3.29 at alpha = 0.001), or derived from `outlier_fraction`.")
    argument: Literal["normalised", "whitened"] = Field(
        "normalised", description="Argument u of the weight function per group. `normalised` "
                                  "(default): sqrt(Ω_i / r_i), Ω_i = v_iᵀΣ_ii⁻¹v_i, r_i the "
                                  "group's least-squares redundancy (for a scalar |v|/σ_v, "
                                  "Baarda's normalised residual). `whitened`: sqrt(Ω_i) (for "
                                  "a scalar |v|/σ, as statsmodels RLM with a fixed scale).")
    outlier_fraction: Annotated[float, Field(strict=True, gt=0, lt=1)] | None = Field(
        None, description="Truncated only: the expected fraction ε of outliers; with "
                          "`outlier_range` the cut-off follows from description length (Förstner "
                          "ch. 1.7): k² = 2 ln((1−ε)/ε) + 2 ln(R/√(2π)).")
    outlier_range: Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)] | None = \
        Field(None, description="Truncated only: R, the width of the outliers' uniform "
                                "distribution in units of the argument's standard deviation "
                                "(e.g. 256 px / σ = 5.8 px gives 44.1).")
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=1000)] = Field(
        100, description="At most this many reweightings (per phase: Huber start, then the "
                         "redescending norm).")

    @model_validator(mode="after")
    def _mdl_cutoff(self) -> RobustOptions:
        mdl = self.outlier_fraction is not None or self.outlier_range is not None
        if mdl and self.norm != "truncated":
            raise ValueError("robust: outlier_fraction and outlier_range derive the cut-off of "
                             "the truncated quadratic; use them with norm = truncated")
        if mdl and self.tuning is not None:
            raise ValueError("robust: give tuning or outlier_fraction/outlier_range (the "
                             "cut-off is derived from them), not both")
        if mdl and (self.outlier_fraction is None or self.outlier_range is None):
            raise ValueError("robust: the description-length cut-off needs both "
                             "outlier_fraction and outlier_range")
        return self


class VarianceComponentsOptions(StrictModel):
    """Variance component estimation (Förstner ch. 8): one variance factor per component of the
    stated covariance, estimated by REML (Förstner's iteration); the estimate is then
    computed with the estimated components."""

    model: Literal["per_group", "constant_plus_scale"] = Field(
        "per_group", description="`per_group`: each named component owns observation groups "
                                 "(`components`). `constant_plus_scale`: D(group g) = "
                                 "(σ1² + σ2² s_g²) Σ_g with `scale` s_g per group (Förstner 8.1).")
    components: dict[str, list[Index]] | None = Field(
        None, description="per_group: component name → its observation group ids (0-based, "
                          "as in `diagnostics[].group`; for point data: point indices); every "
                          "group in exactly one component. With `priors`, the prior is the "
                          "group after the data's (`priors.group`): left out, it keeps its "
                          "stated covariance (a known component: the pre-calibration's own "
                          "precision); named as a component of its own, its factor is "
                          "estimated too (the in-situ check of the pre-calibration's "
                          "precision, Förstner ch. 9).",
        examples=[{"distances": [0, 1, 2], "directions": [3, 4, 5]}])
    scale: Vector | None = Field(None, description="constant_plus_scale: s_g per observation "
                                                   "group (with `priors`: per data group; the "
                                                   "prior keeps its stated covariance).")
    method: Literal["scoring", "multiplicative"] = Field(
        "scoring", description="`scoring`: Fisher scoring of the REML score (fast; the "
                               "multiplicative step where a component would fall). "
                               "`multiplicative`: Förstner (8.3) only, σ_j² ← f_j² σ_j² (slow when "
                               "components are correlated). Same fixed point.")
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=10000)] = Field(
        100, description="Iterations allowed (each is a full estimate).")
    tolerance: Annotated[float, Field(strict=True, gt=0, lt=1)] = Field(
        1e-6, description="Converged when every |f_j² − 1| is below this.")


class EstimationOptions(TestOptions):
    """Test options plus what to do about outliers (the endpoints that support it: the linear
    adjustment, explicit formulas and the point-model catalog)."""

    outliers: Literal["none", "snooping"] = Field(
        "none", description="`snooping`: Baarda's iterated data snooping. Estimate, remove the "
                            "rejected group with the smallest p-value, re-estimate and re-test, "
                            "until no group is rejected or `max_removals` is reached. A group "
                            "whose removal would leave the parameters undetermined (or no "
                            "redundancy) is kept and reported in `outliers.refused`.")
    max_removals: Annotated[int, Field(strict=True, ge=0, le=1000)] | None = Field(
        None, description="Snooping: at most this many groups are removed (default: a quarter "
                          "of the groups, at least 1, at most 10).")
    robust: RobustOptions | None = Field(
        None, description="Robust M-estimation (IRLS); the estimate is least squares from the "
                          "inliers it finds, reported in `robust`.")
    variance_components: VarianceComponentsOptions | None = Field(
        None, description="Variance component estimation (Förstner ch. 8); the estimate uses the "
                          "estimated components, reported in `variance_components`.")

    diagnostics: Literal["all", "flagged", "none"] = Field(
        "all", description="Which groups' diagnostics the answer lists: `all`, `flagged` (only "
                           "the groups the outlier test rejects) or `none`. The estimate, the "
                           "summary and the verdict always cover every group.")
    layout: Literal["rows", "columns"] = Field(
        "rows", description="`rows`: `diagnostics` is a list with one object per group; "
                            "`columns`: one object with one array per field (same order of "
                            "groups), compact for large problems: the diagnostics to 7 "
                            "significant digits (estimates and covariances at full "
                            "precision), fields that follow from the others named in "
                            "`derived`, all-equal fields given once in `equal`, `fitted` "
                            "null (observed + residuals) and `residuals` null when the "
                            "`residual` column holds them (see `DiagnosticColumns`).")

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        at_most_one("alpha", "delta0"), at_most_one("outliers", "robust", "variance_components",
                                                    "ransac", unset=UNSET_STRATEGY)))

    @model_validator(mode="after")
    def _one_strategy(self) -> EstimationOptions:
        chosen = [name for name in STRATEGIES
                  if getattr(self, name, None) not in (None, "none", False)]
        if len(chosen) > 1:
            raise ValueError(f"options: choose one of {', '.join(STRATEGIES)} (got "
                             f"{', '.join(chosen)})")
        return self


STRATEGIES = ("outliers", "robust", "ransac", "variance_components")
"""Options that choose how the estimate is computed; at most one per request."""


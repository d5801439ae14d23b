"""Building blocks shared by the request models: finite numbers, covariance forms, groups,
parameter references and test options. The schema checks types and structure; shapes and
values (lengths, positive definiteness, partitions, ranges) are checked by the engine, which
reports the JSON path of the offending field."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PlainValidator, WithJsonSchema, model_validator

FiniteFloat = Annotated[float, Field(strict=True, allow_inf_nan=False)]
"""A JSON number (integers accepted); NaN, ±Infinity, strings and booleans are rejected."""

Vector = list[FiniteFloat]
Matrix = list[list[FiniteFloat]]
Index = Annotated[int, Field(strict=True)]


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


def exactly_one(model: BaseModel, names: tuple[str, ...], what: str) -> None:
    given = [n for n in names if getattr(model, n) is not None]
    if len(given) != 1:
        found = f"got {', '.join(given)}" if given else "got none"
        raise ValueError(f"{what}: give exactly one of {', '.join(names)} ({found})")


class Covariance(StrictModel):
    """Covariance of the observations, D(l) = Σ. Exactly one of the four forms; omitted
    altogether it means σ = 1 for every observation."""

    sigma: FiniteFloat | None = Field(None, description="One standard deviation for all "
                                                        "observations.")
    sigmas: Vector | None = Field(None, description="One standard deviation per observation.")
    matrix: Matrix | None = Field(None, description="Full N×N covariance matrix (correlations "
                                                    "across groups allowed; N ≤ 4000).")
    blocks: list[Matrix] | None = Field(None, description="One d×d covariance block per "
                                                          "observation group, in the order of "
                                                          "`groups`.")

    @model_validator(mode="after")
    def _one_form(self) -> Covariance:
        exactly_one(self, ("sigma", "sigmas", "matrix", "blocks"), "covariance")
        return self


class TestOptions(StrictModel):
    """Significance and power of the tests. Defaults: alpha = 0.001, beta0 = 0.8, hence
    delta0 = 4.13 (Baarda's B-method: the same delta0 for groups of every dimension). Give
    `alpha` or `delta0`, not both: the other one follows from beta0."""

    alpha: FiniteFloat | None = Field(None, description="Significance of one-dimensional "
                                                        "outlier tests (default 0.001).")
    beta0: FiniteFloat | None = Field(None, description="Power of the tests (default 0.8).")
    delta0: FiniteFloat | None = Field(None, description="Non-centrality (lower bound of a "
                                                         "detectable error in units of its "
                                                         "standard deviation); default: from "
                                                         "alpha and beta0 (4.13).")
    alpha_variance_factor: FiniteFloat | None = Field(None, description="Two-sided "
                                                      "significance of the variance factor "
                                                      "test (default 0.001).")

    @model_validator(mode="after")
    def _alpha_or_delta0(self) -> TestOptions:
        if self.alpha is not None and self.delta0 is not None:
            raise ValueError("options: give alpha (delta0 is derived from alpha and beta0) or "
                             "delta0 (alpha is derived from delta0 and beta0), not both")
        return self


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


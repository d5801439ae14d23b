"""Prior information on parameters (request field ``priors``): a Gaussian prior N(mean, Σ_P)
on some of the parameters, used as pseudo-observations that form one more observation group
(see engine/priors.py). Names, sizes and positive definiteness are checked by the engine,
which reports the JSON path of the offending field."""

from __future__ import annotations

from pydantic import ConfigDict, Field, model_validator

from .common import (
    Matrix,
    StrictModel,
    Vector,
    exactly_one,
    one_of,
    schema_rules,
)


class PriorCovariance(StrictModel):
    """Σ_P of the prior: standard deviations (uncorrelated) or a full k×k matrix."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        one_of("sigmas", "matrix")))

    sigmas: Vector | None = Field(None, description="One standard deviation per prior "
                                                    "parameter (uncorrelated).")
    matrix: Matrix | None = Field(None, description="Full k×k covariance matrix, symmetric "
                                                    "positive definite, in the order of "
                                                    "`parameters`.")

    @model_validator(mode="after")
    def _one_form(self) -> PriorCovariance:
        exactly_one(self, ("sigmas", "matrix"), "priors.covariance")
        return self


class Priors(StrictModel):
    """A prior (e.g. a pre-calibration) for some parameters: μ = x_P + e, D(e) = Σ_P. It is
    appended to the observations as one more group (its `group` number is the number of data
    groups, its pseudo-observations follow the observations in `fitted` / `residuals`), so the
    self-diagnosis tests it like any other group, and the estimate is the maximum a posteriori
    one. The response's `priors` compares it with the estimate from the data alone (Förstner ch. 9).
    Parameters on manifolds (unit vectors, rotations, plane normals) cannot carry a prior."""

    parameters: list[str] = Field(min_length=1, description="Names of the parameters the "
                                                            "prior is about (each once).")
    mean: Vector = Field(description="Prior values μ, one per parameter.")
    covariance: PriorCovariance = Field(description="Covariance Σ_P of the prior values.")

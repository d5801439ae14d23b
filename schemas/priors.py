"""Prior information on parameters (request field ``priors``): a Gaussian prior N(mean, Σ_P)
on some of the parameters, used as pseudo-observations that form one more observation group
(see engine/priors.py). Names, sizes and positive definiteness are checked by the engine,
which reports the JSON path of the offending field."""

from __future__ import annotations

from pydantic import Field

from .common import (
    Covariance,
    StrictModel,
    Vector,
)

PriorCovariance = Covariance
"""Deprecated name (until 0.4.0) of ``Covariance``; a prior takes sigma, sigmas or matrix."""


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
    covariance: Covariance = Field(description="Covariance Σ_P of the prior values: `sigma` "
                                               "(one for all), `sigmas` (one per parameter, "
                                               "uncorrelated) or `matrix` (k×k, symmetric "
                                               "positive definite, in the order of "
                                               "`parameters`).")

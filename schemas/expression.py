"""``POST /v1/fit/expression``: a model given as a formula.

Explicit (``model``): l + v = f(x, variables), one observation per row of the variables.
Implicit (``constraint``): g(x, observed + v, variables) = 0 per point (Gauss–Helmert); the
observation vector is point-major, l = [x_0, y_0, x_1, y_1, …] for ``observed = {"x": …,
"y": …}``, and by default each point is one observation group."""

from __future__ import annotations

from typing import Annotated, ClassVar

from pydantic import ConfigDict, Field, model_validator

from .common import (
    Covariance,
    EstimationOptions,
    FiniteFloat,
    Groups,
    ParametersOfInterest,
    Renamed,
    Vector,
    absent,
    exactly_one,
    given,
    nested,
    schema_rules,
)
from .common import VariableSigma as VariableSigma  # moved to schemas.common (re-exported)
from .priors import Priors

MAX_ITERATIONS = 10_000

# NIST StRD Misra1a (every other point), start 1: b1 = 500, b2 = 1e-4.
EXPLICIT_EXAMPLE = {
    "model": "b1*(1-exp(-b2*x))",
    "variables": {"x": [77.6, 141.1, 239.9, 332.8, 434.8, 536.8, 689.1]},
    "observations": [10.07, 17.94, 29.61, 40.02, 50.76, 61.01, 75.47],
    "start": {"b1": 500, "b2": 1e-4},
    "covariance": {"sigma": 0.1},
}

# Six points near the circle with centre (2, 1) and radius 3.
IMPLICIT_EXAMPLE = {
    "constraint": "(x-xc)**2+(y-yc)**2-r**2",
    "observed": {"x": [4.954, 3.032, -0.127, -0.972, 0.965, 3.909],
                 "y": [1.522, 3.846, 3.111, 0.467, -1.809, -1.291]},
    "start": {"xc": 1.5, "yc": 0.5, "r": 2.5},
    "covariance": {"per_variable": {"x": {"sigma": 0.02}, "y": {"sigma": 0.02}}},
}

# Fourteen points (σ = 0.01, simulated) on the ellipse with centre (5, 2) and semi-axes 3 and
# 1.5; point 4 is displaced 0.15 off the ellipse: data snooping removes it.
IMPLICIT_SNOOPING_EXAMPLE = {
    "constraint": "(x-xc)**2/a**2+(y-yc)**2/b**2-1",
    "observed": {"x": [8.0026, 7.7082, 6.8722, 5.6863, 4.3163, 3.1215, 2.295, 2.0063, 2.3037,
                       3.1242, 4.3054, 5.6767, 6.8862, 7.6932],
                 "y": [1.9915, 2.6535, 3.1773, 3.4597, 3.6151, 3.1722, 2.6464, 1.9955, 1.3391,
                       0.8307, 0.5385, 0.5363, 0.84, 1.3611]},
    "start": {"xc": 4.8, "yc": 2.1, "a": 2.8, "b": 1.6},
    "covariance": {"per_variable": {"x": {"sigma": 0.01}, "y": {"sigma": 0.01}}},
    "options": {"outliers": "snooping"},
}


ExpressionCovariance = Covariance
"""Deprecated name (until 0.4.0) of ``Covariance``, which took over ``per_variable``."""


class ExpressionFitRequest(Renamed):
    """Fit a formula by least squares: ``model`` (explicit) or ``constraint`` (implicit)."""

    RENAMED: ClassVar[dict[str, str]] = {"parameters": "start"}

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        {"oneOf": [{"allOf": [given("model"), absent("constraint"), given("observations"),
                              absent("observed"),
                              absent("parameter_constraints"), absent("unit_vectors"),
                              nested("covariance", absent("per_variable"))]},
                   {"allOf": [given("constraint"), absent("model"), given("observed"),
                              absent("observations"),
                              nested("covariance", {"allOf": [absent("sigmas"),
                                                              absent("matrix")]})]}]},
        examples=[EXPLICIT_EXAMPLE, IMPLICIT_EXAMPLE]))

    model: str | None = Field(None, description="Explicit model f(parameters, variables) "
                                                "predicting each observation.")
    constraint: str | list[str] | None = Field(
        None, description="Implicit model g(parameters, observed, variables) = 0 for every "
                          "point; a list gives several constraints per point.")
    variables: dict[str, Vector] | None = Field(None, description="Error-free variables, one "
                                                                  "list per name (one value "
                                                                  "per observation or point).")
    observations: Vector | None = Field(None, description="Explicit models: the observations.")
    observed: dict[str, Annotated[Vector, Field(min_length=1)]] | None = Field(
        None, min_length=1, description="Implicit models: the observed"
                                                                 " variables, one list per "
                                                                 "name (one value per point).")
    start: dict[str, FiniteFloat] = Field(description="Parameters with their start values.")
    covariance: Covariance | None = None
    groups: Groups = None
    parameters_of_interest: ParametersOfInterest = None
    priors: Priors | None = Field(None, description="Prior information (mean and "
                                                   "covariance) on some parameters; see "
                                                   "`Priors`.")
    options: EstimationOptions | None = None
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=MAX_ITERATIONS)] = 500
    tolerance: Annotated[float, Field(strict=True, gt=0, le=1, allow_inf_nan=False)] = Field(
        1e-8, description="Converged when every parameter update is below tolerance × its "
                          "standard deviation.")
    parameter_constraints: list[Annotated[str, Field(max_length=2000)]] | None = Field(
        None, max_length=50,
        description="Implicit models only: formulas h(parameters) = 0 the estimate must obey "
                    "exactly (e.g. \"a**2 + b**2 - 1\").")
    unit_vectors: list[list[str]] | None = Field(
        None, max_length=50,
        description="Implicit models only: groups of consecutive parameters that form a unit "
                    "vector (e.g. a plane normal [\"n1\", \"n2\", \"n3\"]); they are updated in "
                    "its tangent space and their covariance is singular along the vector.")

    @model_validator(mode="after")
    def _explicit_or_implicit(self) -> ExpressionFitRequest:
        exactly_one(self, ("model", "constraint"), "model")
        cov = self.covariance
        if self.model is not None:
            if self.observations is None:
                raise ValueError("an explicit model needs observations")
            if self.observed is not None:
                raise ValueError("observed is for implicit models (constraint); an explicit "
                                 "model takes observations")
            if cov is not None and cov.per_variable is not None:
                raise ValueError("covariance.per_variable is for implicit models (constraint);"
                                 " an explicit model takes sigma, sigmas, matrix or blocks")
            if self.parameter_constraints is not None or self.unit_vectors is not None:
                raise ValueError("parameter_constraints and unit_vectors are for implicit "
                                 "models (constraint)")
        else:
            if self.observed is None:
                raise ValueError("an implicit model (constraint) needs observed")
            if self.observations is not None:
                raise ValueError("observations are for explicit models (model); an implicit "
                                 "model takes observed")
            if cov is not None and (cov.sigmas is not None or cov.matrix is not None):
                raise ValueError("an implicit model takes covariance as sigma, per_variable or "
                                 "blocks")
        return self


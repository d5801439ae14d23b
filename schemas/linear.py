"""``POST /v1/adjust/linear``: the linear Gauss–Markov model E(l) = A x + a, D(l) = Σ."""

from __future__ import annotations

from pydantic import ConfigDict, Field

from .common import (
    Covariance,
    EstimationOptions,
    Groups,
    Matrix,
    ParametersOfInterest,
    StrictModel,
    Vector,
)
from .priors import Priors

# Seed ch. 6.3: straight line y = x1 + x2 t through four points, sigma = 0.5.
LINEAR_EXAMPLE = {
    "design_matrix": [[1, -1], [1, 1], [1, 2], [1, 14]],
    "observations": [0.1271, 1.8932, 3.0604, 10.9139],
    "covariance": {"sigma": 0.5},
    "parameter_names": ["intercept", "slope"],
    "options": {"delta0": 4},
}

# The same line with a pre-calibrated slope (seed ch. 9): MAP estimate, the prior as group 4.
LINEAR_PRIOR_EXAMPLE = {**LINEAR_EXAMPLE,
                        "priors": {"parameters": ["slope"], "mean": [0.70],
                                   "covariance": {"sigmas": [0.02]}}}


class LinearAdjustmentRequest(StrictModel):
    """Observations l (N), design matrix A (N×U), optional constant a (N) and the covariance
    of the observations. Residuals are v = A x̂ + a − l."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [LINEAR_EXAMPLE]})

    design_matrix: Matrix = Field(description="Design matrix A, N rows × U columns.")
    observations: Vector = Field(description="Observations l, N values.")
    constant: Vector | None = Field(None, description="Constant term a (N values), default 0.")
    covariance: Covariance | None = Field(None, description="Covariance of the observations; "
                                                            "default sigma = 1.")
    groups: Groups = None
    parameter_names: list[str] | None = Field(None, description="Names of the U parameters; "
                                                                "default x1, x2, …")
    parameters_of_interest: ParametersOfInterest = None
    priors: Priors | None = Field(None, description="Prior information (mean and "
                                                   "covariance) on some parameters; see "
                                                   "`Priors`.")
    options: EstimationOptions | None = None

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

# Förstner ch. 6.3: straight line y = x1 + x2 t through four points, sigma = 0.5.
LINEAR_EXAMPLE = {
    "design_matrix": [[1, -1], [1, 1], [1, 2], [1, 14]],
    "observations": [0.1271, 1.8932, 3.0604, 10.9139],
    "covariance": {"sigma": 0.5},
    "parameter_names": ["intercept", "slope"],
    "options": {"delta0": 4},
}

# The same line with a pre-calibrated slope (Förstner ch. 9): MAP estimate, the prior as group 4.
LINEAR_PRIOR_EXAMPLE = {**LINEAR_EXAMPLE,
                        "priors": {"parameters": ["slope"], "mean": [0.70],
                                   "covariance": {"sigmas": [0.02]}}}

# A line y = 2 + 0.35 t at t = 0…11 (σ = 0.05, simulated) with a blunder of +0.8 on
# observation 7: Tukey's biweight gives it weight 0.
LINEAR_ROBUST_EXAMPLE = {
    "design_matrix": [[1, t] for t in range(12)],
    "observations": [2.0249, 2.3533, 2.6224, 3.1964, 3.4211, 3.7023, 4.1867, 5.2187, 4.8975,
                     5.1015, 5.5202, 5.8648],
    "covariance": {"sigma": 0.05},
    "parameter_names": ["intercept", "slope"],
    "options": {"robust": {"norm": "biweight"}},
}

# Heights h = h0 + gradient·s along a profile (s in km; simulated, h0 = 412.35 m, 3.12 m/km)
# from levelling (groups 0–11, stated σ = 2 mm, simulated with 4 mm) and GNSS (groups 12–23,
# stated 10 mm, simulated with 6 mm): variance components estimate the factors (about 4 and
# 0.36).
LINEAR_VARIANCE_COMPONENTS_EXAMPLE = {
    "design_matrix": [[1, 0.5 * k] for k in range(12)] + [[1, 0.25 + 0.5 * k]
                                                            for k in range(12)],
    "observations": [412.3553, 413.908, 415.4656, 417.0339, 418.587, 420.1524, 421.7053,
                     423.2727, 424.8309, 426.3862, 427.9519, 429.5111,
                     413.1352, 414.6949, 416.2454, 417.8177, 419.3765, 420.9337, 422.4983,
                     424.0383, 425.614, 427.1674, 428.7355, 430.3044],
    "covariance": {"sigmas": [0.002] * 12 + [0.010] * 12},
    "parameter_names": ["h0", "gradient"],
    "options": {"variance_components": {"components": {"levelling": list(range(12)),
                                                       "gnss": list(range(12, 24))}}},
}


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

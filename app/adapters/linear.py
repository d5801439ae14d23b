"""``/v1/adjust/linear`` requests as engine problems."""

from __future__ import annotations

from engine.gauss_markov import as_matrix
from engine.problem import LinearProblem
from schemas.linear import LinearAdjustmentRequest

from .. import convert


def linear_problem(req: LinearAdjustmentRequest) -> LinearProblem:
    """The request as an engine problem."""
    A = as_matrix(req.design_matrix, ("design_matrix",), "design_matrix")
    n = A.shape[0]
    grp = convert.groups(n, req.groups)
    cov = convert.covariance(req.covariance, n, grp)
    return LinearProblem(A, req.observations, constant=req.constant, covariance=cov,
                         groups=grp, parameter_names=req.parameter_names,
                         parameters_of_interest=req.parameters_of_interest,
                         options=convert.options(req.options),
                         priors=convert.prior(req.priors))

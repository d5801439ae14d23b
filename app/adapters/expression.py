"""``/v1/fit/expression`` requests as engine problems: an explicit model (Gauss–Markov,
Levenberg–Marquardt) or an implicit constraint (Gauss–Helmert)."""

from __future__ import annotations

from engine.groups import Groups
from engine.problem import ExplicitProblem, ImplicitProblem
from schemas.expression import ExpressionFitRequest

from .. import convert


def expression_problem(req: ExpressionFitRequest) -> ExplicitProblem | ImplicitProblem:
    """The request as an engine problem."""
    opts = convert.options(req.options)
    common = {"parameters_of_interest": req.parameters_of_interest, "options": opts,
              "max_iterations": req.max_iterations, "tolerance": req.tolerance,
              "priors": convert.prior(req.priors)}
    if req.model is not None:
        n = len(req.observations)
        grp = convert.groups(n, req.groups)
        cov = convert.covariance(req.covariance, n, grp)
        return ExplicitProblem(req.model, req.variables or {}, req.observations,
                               req.start, covariance=cov, groups=grp, **common)
    names, n_points = convert.implicit_layout(req.observed)
    n_obs = n_points * len(names)
    grp = (convert.groups(n_obs, req.groups) if req.groups is not None
           else Groups.uniform(n_points, len(names)))
    cov = convert.implicit_covariance(req.covariance, names, n_points, grp)
    return ImplicitProblem(req.constraint, req.observed, req.start,
                           variables=req.variables, covariance=cov, groups=grp,
                           parameter_constraints=req.parameter_constraints,
                           unit_vectors=req.unit_vectors, **common)

"""``POST /v1/fit/expression``: least-squares fit of a formula, explicit (Gauss–Markov) or
implicit (Gauss–Helmert), with self-diagnosis."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Depends

from engine.groups import Groups
from engine.problem import ExplicitProblem, ImplicitProblem
from schemas.expression import (
    EXPLICIT_EXAMPLE,
    IMPLICIT_EXAMPLE,
    IMPLICIT_SNOOPING_EXAMPLE,
    ExpressionFitRequest,
)
from schemas.result import EstimationResponse

from .. import convert
from ..estimation import run
from ..problems import ProblemError
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["fit"])


def _engine():
    """The expression fitter (imported lazily: a missing module is a 501, not a startup
    failure)."""
    try:
        from engine import expression_fit
    except ImportError as exc:
        raise ProblemError(501, "not_available",
                           "expression fitting is not available in this build") from exc
    return expression_fit


def expression_problem(req: ExpressionFitRequest) -> ExplicitProblem | ImplicitProblem:
    """The request as an engine problem."""
    _engine()
    opts = convert.options(req.options)
    common = {"parameters_of_interest": req.parameters_of_interest, "options": opts,
              "max_iterations": req.max_iterations, "tolerance": req.tolerance,
              "priors": convert.prior(req.priors)}
    if req.model is not None:
        n = len(req.observations)
        grp = convert.groups(n, req.groups)
        cov = convert.covariance(req.covariance, n, grp)
        problem = ExplicitProblem(req.model, req.variables or {}, req.observations,
                                  req.parameters, covariance=cov, groups=grp, **common)
    else:
        names, n_points = convert.implicit_layout(req.observed)
        n_obs = n_points * len(names)
        grp = (convert.groups(n_obs, req.groups) if req.groups is not None
               else Groups.uniform(n_points, len(names)))
        cov = convert.implicit_covariance(req.covariance, names, n_points, grp)
        problem = ImplicitProblem(req.constraint, req.observed, req.parameters,
                                  variables=req.variables, covariance=cov, groups=grp,
                                  parameter_constraints=req.parameter_constraints,
                                  unit_vectors=req.unit_vectors, **common)
    return problem


def solve_expression(req: ExpressionFitRequest) -> dict:
    """Request → engine → response document (runs in a worker thread)."""
    return run(expression_problem(req), req.options)


@router.post("/expression", response_model=EstimationResponse,
             responses={**ESTIMATION_ERRORS, 501: ESTIMATION_ERRORS[422] | {
                 "description": "Expression fitting not available (`not_available`)."}},
             summary="Fit a formula (explicit model or implicit constraint)")
async def expression(
    req: Annotated[ExpressionFitRequest, Body(openapi_examples={
        "explicit": {"summary": "Explicit model: NIST Misra1a-like exponential",
                     "value": EXPLICIT_EXAMPLE},
        "implicit": {"summary": "Implicit constraint: circle through six points",
                     "value": IMPLICIT_EXAMPLE},
        "implicit_snooping": {"summary": "Implicit ellipse with one displaced point: data "
                                         "snooping over the Gauss–Helmert model removes it",
                              "value": IMPLICIT_SNOOPING_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """`model`: l + v = f(x, variables), fitted by Levenberg–Marquardt. `constraint`:
    g(x, observed + v, variables) = 0 per point (Gauss–Helmert); observations are point-major
    and each point is one observation group by default. Not converging is a 422
    `not_converged` with the iteration history."""
    return await estimate(lambda: solve_expression(req), settings)

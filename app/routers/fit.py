"""``POST /v1/fit/expression``: least-squares fit of a formula, explicit (Gauss–Markov) or
implicit (Gauss–Helmert), with self-diagnosis."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Depends

from schemas.expression import (
    EXPLICIT_EXAMPLE,
    IMPLICIT_EXAMPLE,
    IMPLICIT_SNOOPING_EXAMPLE,
    ExpressionFitRequest,
)
from schemas.result import EstimationResponse

from ..adapters.expression import expression_problem
from ..estimation import run
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["fit"])


def solve_expression(req: ExpressionFitRequest) -> dict:
    """Request → engine → response document (runs in a worker thread)."""
    return run(expression_problem(req), req.options)


@router.post("/expression", response_model=EstimationResponse,
             responses=ESTIMATION_ERRORS,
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

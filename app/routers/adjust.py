"""``POST /v1/adjust/linear``: linear Gauss–Markov adjustment with self-diagnosis."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Depends

from schemas.linear import (
    LINEAR_EXAMPLE,
    LINEAR_PRIOR_EXAMPLE,
    LINEAR_ROBUST_EXAMPLE,
    LINEAR_VARIANCE_COMPONENTS_EXAMPLE,
    LinearAdjustmentRequest,
)
from schemas.result import EstimationResponse

from ..adapters.linear import linear_problem
from ..estimation import run
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/adjust", tags=["adjustment"])


def solve_linear(req: LinearAdjustmentRequest) -> dict:
    """Request → engine → response document (runs in a worker thread)."""
    return run(linear_problem(req), req.options)


@router.post("/linear", response_model=EstimationResponse, responses=ESTIMATION_ERRORS,
             summary="Linear least-squares adjustment with self-diagnosis")
async def linear(
    req: Annotated[LinearAdjustmentRequest, Body(openapi_examples={
        "regression": {"summary": "Förstner ch. 6.3: straight line through four points",
                       "value": LINEAR_EXAMPLE},
        "prior": {"summary": "The same line with prior information on the slope (MAP "
                             "estimate; `priors` compares prior and data)",
                  "value": LINEAR_PRIOR_EXAMPLE},
        "robust": {"summary": "A line with one blunder: robust M-estimation (Tukey's "
                              "biweight) gives it weight 0",
                   "value": LINEAR_ROBUST_EXAMPLE},
        "variance_components": {"summary": "Levelling and GNSS heights with mis-stated "
                                           "precisions: one variance factor per observation "
                                           "type (REML)",
                                "value": LINEAR_VARIANCE_COMPONENTS_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Estimate x in E(l) = A x + a, D(l) = Σ, with both parameter covariances, the variance
    factor test and, per observation group, redundancy, test statistic, estimated error, MDB
    and sensitivity. Residuals are v = fitted − observed; z = −v/σ_v. With
    `options.outliers = "snooping"` rejected groups are removed one at a time (see `outliers`
    in the response); the estimate is then that of the kept observations. `priors` adds prior
    information on parameters as one more observation group (see `priors` in the
    response)."""
    return await estimate(lambda: solve_linear(req), settings)

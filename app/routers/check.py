"""``POST /v1/check/monte-carlo``: the Monte Carlo self-check of an estimation (Förstner 6.3.3,
App. 28.8.3; ``engine.monte_carlo``). The problem is built exactly as its own endpoint builds
it."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from engine.errors import EngineError
from engine.monte_carlo import monte_carlo_check
from schemas.check import (
    MONTE_CARLO_CATALOG_EXAMPLE,
    MONTE_CARLO_IMPLICIT_EXAMPLE,
    MONTE_CARLO_LINEAR_EXAMPLE,
    MonteCarloRequest,
    MonteCarloResponse,
)

from ..adapters.check import inner_name, monte_carlo_problem
from ..documents.check import monte_carlo_document
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/check", tags=["self-check"])

TIME_SHARE = 0.8
"""The simulation stops at this share of the server's time limit (the rest: the statistics
and the response)."""


def check_monte_carlo(req: MonteCarloRequest, settings: Settings,
                      progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Request → engine → response document (runs in a worker thread); ``progress(k, K)``
    after every sample (the CLI's progress bar)."""
    budget = TIME_SHARE * settings.max_seconds
    if req.max_seconds is not None:
        budget = min(budget, req.max_seconds)
    deadline = time.monotonic() + budget
    try:
        problem = monte_carlo_problem(req)
        report = monte_carlo_check(problem, req.samples, req.seed, truth=req.truth,
                                   noise_scale=req.noise_scale, alpha=req.alpha,
                                   deadline=deadline, progress=progress,
                                   max_samples=settings.max_monte_carlo_samples)
    except EngineError as exc:
        # errors of the inner problem point into it: design_matrix → linear.design_matrix
        if exc.path and exc.path[0] not in MonteCarloRequest.model_fields:
            exc.path = (inner_name(req), *exc.path)
        raise
    return monte_carlo_document(report)


@router.post("/monte-carlo", response_model=MonteCarloResponse, responses=ESTIMATION_ERRORS,
             summary="Monte Carlo self-check of an estimation (Förstner 28.8.3)")
async def monte_carlo(
    req: Annotated[MonteCarloRequest, Body(openapi_examples={
        "linear": {"summary": "Förstner Example 6.3.19: the straight line with its true "
                              "parameters, 200 samples",
                   "value": MONTE_CARLO_LINEAR_EXAMPLE},
        "implicit": {"summary": "A circle as an implicit formula (Gauss–Helmert), truth = "
                                "its own estimate",
                     "value": MONTE_CARLO_IMPLICIT_EXAMPLE},
        "misscaled": {"summary": "Catalog circle simulated with twice the given σ: the "
                                 "variance factor and covariance tests fail",
                      "value": MONTE_CARLO_CATALOG_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Simulate K observation vectors l_k = l̃ + e_k, e_k ~ N(0, c²Σ) from the problem (l̃:
    its fitted or adjusted observations, or f(x̃) for given true parameters; zero-variance
    observations stay fixed), estimate each exactly as its endpoint would (without outlier
    strategies), and test (Förstner 28.8.3) the mean variance factor (K·R·s² ~ χ²(K·R)), the
    empirical against the theoretical covariance of the estimates (Box-corrected likelihood
    ratio, plus the exact trace test) and the bias of their mean (χ²(U)), each with its
    acceptance region, p-value and confidence intervals; plus the false-alarm rate of the
    outlier tests against the configured α. Samples that cannot be estimated are counted by
    error code. The simulation stops early at the time limit (`samples.stopped =
    "time_limit"`) and reports what it did."""
    return await estimate(lambda: check_monte_carlo(req, settings), settings)

"""``POST /v1/check/monte-carlo``: the Monte Carlo self-check of an estimation (Förstner 6.3.3,
App. 28.8.3; ``engine.monte_carlo``). The problem is built exactly as its own endpoint builds
it."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from engine.errors import EngineError, InvalidInput
from engine.monte_carlo import Check, MonteCarloReport, monte_carlo_check
from engine.problem import Problem
from schemas.check import (
    MONTE_CARLO_CATALOG_EXAMPLE,
    MONTE_CARLO_IMPLICIT_EXAMPLE,
    MONTE_CARLO_LINEAR_EXAMPLE,
    MonteCarloRequest,
    MonteCarloResponse,
)
from schemas.common import STRATEGIES

from ..catalog import points_problem
from ..problems import json_safe
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .adjust import linear_problem
from .common import ESTIMATION_ERRORS, estimate
from .fit import expression_problem

router = APIRouter(prefix="/v1/check", tags=["self-check"])

TIME_SHARE = 0.8
"""The simulation stops at this share of the server's time limit (the rest: the statistics
and the response)."""


def _problem(req: MonteCarloRequest) -> Problem:
    """The request's problem, as its endpoint builds it; strategies (snooping, …) refused."""
    name = next(k for k in ("linear", "expression", "catalog") if getattr(req, k) is not None)
    sub = getattr(req, name)
    options = sub.options
    for option in STRATEGIES:
        if getattr(options, option, None) not in (None, "none", False):
            raise InvalidInput(f"the Monte Carlo check simulates the plain estimate; remove "
                               f"options.{option}", path=(name, "options", option))
    if name == "linear":
        return linear_problem(sub)
    if name == "expression":
        return expression_problem(sub)
    return points_problem(sub.model, sub)


def _check(c: Check | None, **more: Any) -> dict[str, Any] | None:
    if c is None:
        return None
    return {"name": c.name, "statistic": c.statistic, "distribution": c.distribution,
            "lower": c.lower, "upper": c.upper, "p_value": c.p_value, "alpha": c.alpha,
            "accepted": c.accepted, "detail": c.detail, **more}


def document(rep: MonteCarloReport) -> dict[str, Any]:
    """The report as the response document (schemas.check.MonteCarloResponse)."""
    p = rep.parameters
    fa = rep.false_alarms
    doc = {
        "verdict": rep.verdict, "messages": rep.messages, "seed": rep.seed,
        "noise_scale": rep.noise_scale, "alpha": rep.alpha, "redundancy": rep.redundancy,
        "truth_source": rep.truth_source,
        "samples": {"requested": rep.samples_requested, "done": rep.samples_done,
                    "used": rep.samples_used, "failed": rep.failed,
                    "failure_examples": rep.failure_examples, "stopped": rep.stopped,
                    "elapsed_seconds": rep.elapsed_seconds},
        "parameters": None if p is None else [
            {"name": n, "truth": p.truth[i], "mean": p.mean[i], "bias": p.bias[i],
             "bias_interval": [p.bias_lower[i], p.bias_upper[i]],
             "std_theoretical": p.std_theoretical[i], "std_empirical": p.std_empirical[i],
             "std_ratio": p.std_ratio[i],
             "std_ratio_interval": [p.std_ratio_lower[i], p.std_ratio_upper[i]]}
            for i, n in enumerate(p.names)],
        "covariance": None if p is None else {
            "order": p.names, "theoretical": p.covariance_theoretical,
            "empirical": p.covariance_empirical, "reported_mean": p.covariance_reported_mean},
        "tests": {
            "variance_factor": _check(rep.variance_factor, mean=rep.variance_factor_mean,
                                      interval=rep.variance_factor_interval),
            "covariance": _check(rep.covariance, scatter=_check(rep.covariance_scatter)),
            "bias": _check(rep.bias), "reasons": rep.reasons},
        "false_alarms": None if fa is None else {
            "flagged": fa.flagged, "tests": fa.tests, "rate": fa.rate,
            "expected_rate": fa.expected_rate, "alpha_by_dimension": fa.alpha_by_dimension,
            "test": _check(fa.check)},
    }
    return json_safe(doc)


def check_monte_carlo(req: MonteCarloRequest, settings: Settings,
                      progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Request → engine → response document (runs in a worker thread); ``progress(k, K)``
    after every sample (the CLI's progress bar)."""
    budget = TIME_SHARE * settings.max_seconds
    if req.max_seconds is not None:
        budget = min(budget, req.max_seconds)
    deadline = time.monotonic() + budget
    try:
        problem = _problem(req)
        report = monte_carlo_check(problem, req.samples, req.seed, truth=req.truth,
                                   noise_scale=req.noise_scale, alpha=req.alpha,
                                   deadline=deadline, progress=progress,
                                   max_samples=settings.max_monte_carlo_samples)
    except EngineError as exc:
        # errors of the inner problem point into it: design_matrix → linear.design_matrix
        if exc.path and exc.path[0] not in MonteCarloRequest.model_fields:
            name = next(k for k in ("linear", "expression", "catalog")
                        if getattr(req, k) is not None)
            exc.path = (name, *exc.path)
        raise
    return document(report)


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

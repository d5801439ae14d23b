"""``POST /v1/compare/expression`` and ``POST /v1/compare/points``: model selection among
candidates fitted to the same observations (``engine.model_selection``). A candidate that
cannot be fitted is reported with its error; the others are still compared. All failing is
the first candidate's error (422) with every candidate's error in ``candidates``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from engine.errors import EngineError
from engine.model_selection import (
    EXPLICIT_CRITERIA,
    POINT_CRITERIA,
    compare_explicit,
    compare_points,
)
from schemas.compare import (
    EXPRESSION_EXAMPLE,
    POINTS_EXAMPLE,
    CompareResponse,
    ExpressionCompareRequest,
    PointsCompareRequest,
)

from .. import serialize
from ..adapters.compare import expression_candidates, point_candidates
from ..documents.catalog import geometry_document
from ..documents.compare import comparison_document
from ..problems import format_path, json_safe
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/compare", tags=["model selection"])


def _moved(path: tuple, i: int) -> tuple:
    """An error path of candidate ``i``'s own inputs, inside the compare request."""
    if path and path[0] in ("model", "parameters", "start", "max_iterations"):
        return ("candidates", i, *path)
    return path


def _failure(exc: EngineError, i: int) -> dict[str, Any]:
    path = _moved(exc.path, i)
    return {"code": exc.code, "detail": exc.detail, "path": format_path(path) if path else None,
            "extra": json_safe(serialize.extension_members(exc.extra)) or None}


def _fit_all(names: list[str], models: list[str], fits: list[Callable[[], Any]]):
    """Run every candidate's fit; the successes and a row per candidate (failures filled)."""
    done, rows = [], []
    first: tuple[EngineError, int] | None = None
    for i, (name, model, fit) in enumerate(zip(names, models, fits, strict=True)):
        row: dict[str, Any] = {"name": name, "model": model, "status": "ok"}
        try:
            done.append((i, name, fit()))
        except EngineError as exc:
            row.update(status="failed", error=_failure(exc, i))
            first = first or (exc, i)
        rows.append(row)
    if not done:
        exc, i = first
        raise type(exc)(f"every candidate failed; candidate '{names[i]}': {exc.detail}",
                        path=_moved(exc.path, i),
                        **{**exc.extra, "candidates": [r["error"] for r in rows]})
    return done, rows


def solve_expression(req: ExpressionCompareRequest) -> dict[str, Any]:
    """Fit every explicit candidate (same observations, covariance, groups) and compare."""
    names, fits, cov = expression_candidates(req)
    done, rows = _fit_all(names, [c.model for c in req.candidates], fits)
    comparison = compare_explicit([(nm, r) for _i, nm, r in done], cov, variance=req.variance,
                                  parameter_range=req.parameter_range,
                                  resolution=req.resolution)
    docs = [serialize.estimation(r) for _i, _nm, r in done]
    return comparison_document(comparison, done, rows, docs, EXPLICIT_CRITERIA,
                               req.include_estimation)


def solve_points(req: PointsCompareRequest) -> dict[str, Any]:
    """Fit every catalog candidate to the same points and compare (geometric criteria)."""
    names, fits, cov, dim = point_candidates(req)
    done, rows = _fit_all(names, [c.model for c in req.candidates], fits)
    comparison = compare_points([(nm, r, nr) for _i, nm, (r, nr) in done], cov, dim,
                                variance=req.variance, parameter_range=req.parameter_range,
                                resolution=req.resolution)
    docs = [geometry_document(r) for _i, _nm, (r, _nr) in done]
    done = [(i, nm, r) for i, nm, (r, _nr) in done]
    return comparison_document(comparison, done, rows, docs, POINT_CRITERIA,
                               req.include_estimation)


@router.post("/expression", response_model=CompareResponse, responses=ESTIMATION_ERRORS,
             summary="Compare explicit models on the same observations (AIC, AICc, BIC, "
                     "description length)")
async def expression(
    req: Annotated[ExpressionCompareRequest, Body(openapi_examples={
        "polynomial_degree": {"summary": "Line, parabola or cubic for a curved profile",
                              "value": EXPRESSION_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Every candidate formula is fitted to the same `observations`, `variables`,
    `covariance` and `groups` (as /v1/fit/expression), then scored by the correctly
    normalised Gaussian log-likelihood: σ0² known, −2 ln L = Ω + N ln 2π + ln det Σ with k = U;
    σ0² estimated (`variance`), the profile likelihood with σ̂0² = Ω/N and k = U + 1. Criteria:
    AIC, AICc, BIC and the description length in bits of Förstner ch. 1.7. Per criterion: the
    ranking, differences to the best, Akaike weights and the preferred candidate. Only
    candidates in one request are comparable (same observations and covariance). A candidate
    that fails (not converged, rank deficient, …) is listed with its error; if all fail, the
    first candidate's error is the 422."""
    return await estimate(lambda: solve_expression(req), settings)


@router.post("/points", response_model=CompareResponse, responses=ESTIMATION_ERRORS,
             summary="Compare catalog point models on the same points (geometric AIC / MDL, "
                     "description length)")
async def points(
    req: Annotated[PointsCompareRequest, Body(openapi_examples={
        "line_circle_ellipse": {"summary": "Points on an arc: line, circle or ellipse?",
                                "value": POINTS_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Every candidate catalog model (line2d, circle2d, ellipse2d for 2-D points; plane3d, sphere3d,
    cylinder3d for 3-D points) is fitted to the same points and covariance (as /v1/fit/<model>).
    The true points are latent parameters (d per point, d = 1 for a curve in the plane, 2 for a
    surface in space), so the criteria are Kanatani's geometric AIC = Ω + 2(d·I + U) and
    geometric MDL, `aic` (the same with the likelihood's constant) and the description length of
    Förstner ch. 1.7 (a point coded by its foot on the model and its normal offset). With
    `variance` = `estimated`, σ0² is estimated as Ω/R of the candidate with the most parameters
    and used for all."""
    return await estimate(lambda: solve_points(req), settings)


"""``/v1/compare/expression`` and ``/v1/compare/points`` requests: one deferred fit per
candidate, all on the same observations and covariance."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from engine.covariance import ObservationCovariance
from engine.errors import InvalidInput
from engine.model_selection import point_normals
from engine.models.base import as_points
from engine.problem import ExplicitProblem, PointProblem
from schemas.compare import ExpressionCompareRequest, PointsCompareRequest

from .. import convert
from ..catalog import catalog_model
from .points import point_covariance, start_vector


def expression_candidates(req: ExpressionCompareRequest
                          ) -> tuple[list[str], list[Callable[[], Any]], ObservationCovariance]:
    """The candidates' names, a fit per candidate (its ``ExplicitProblem`` estimated) and the
    common covariance."""
    n = len(req.observations)
    grp = convert.groups(n, req.groups)
    cov = convert.covariance(req.covariance, n, grp)
    opts = convert.options(req.options)
    names = [c.name for c in req.candidates]
    if len(set(names)) != len(names):
        raise InvalidInput("candidate names must be distinct", path=("candidates",))

    def fitter(c):
        return lambda: ExplicitProblem(c.model, req.variables or {}, req.observations,
                                       c.start, covariance=cov, groups=grp, options=opts,
                                       max_iterations=req.max_iterations,
                                       tolerance=req.tolerance).estimate()

    return names, [fitter(c) for c in req.candidates], cov


def point_candidates(req: PointsCompareRequest) -> tuple[
        list[str], list[Callable[[], Any]], ObservationCovariance | None, int]:
    """The candidates' names, a fit per candidate (its ``PointProblem`` estimated, with the
    model's normals at the fitted points), the points' covariance and their dimension."""
    dim = len(req.points[0])
    models = [catalog_model(c.model) for c in req.candidates]
    for i, (c, (model, _fit)) in enumerate(zip(req.candidates, models, strict=True)):
        if model.point_dim != dim:
            raise InvalidInput(f"candidate '{c.model}' needs points of dimension "
                               f"{model.point_dim}, the points have {dim}",
                               path=("candidates", i, "model"))
    P = as_points(req.points, dim)
    cov = point_covariance(req.covariance, len(P), dim)
    opts = convert.options(req.options)
    names = [c.name or c.model for c in req.candidates]
    if len(set(names)) != len(names):
        raise InvalidInput("candidate names must be distinct (give `name` to candidates of the"
                           " same model)", path=("candidates",))

    def fitter(c, model, f):
        def fit():
            start = start_vector(model, c.start)
            result = PointProblem(f, P, cov, start=start, options=opts,
                                  max_iterations=req.max_iterations, model=model).estimate()
            return result, point_normals(model, result, dim)
        return fit

    fits = [fitter(c, m, f) for c, (m, f) in zip(req.candidates, models, strict=True)]
    return names, fits, cov, dim

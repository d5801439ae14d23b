"""``/v1/fit/triangulation`` requests as an engine ``Problem`` (one group per ray or view)."""

from __future__ import annotations

from engine.errors import InvalidInput
from engine.models.triangulation import (
    PARAMETER_NAMES,
    RayObservation,
    TriangulationProblem,
    ViewObservation,
)
from schemas.triangulation import TriangulationRequest

from .. import convert


def triangulation_start(start: dict[str, float] | None) -> list[float] | None:
    """``start`` {X, Y, Z} as the engine's start vector."""
    if start is None:
        return None
    unknown = [k for k in start if k not in PARAMETER_NAMES]
    if unknown:
        raise InvalidInput(f"unknown parameter '{unknown[0]}' (parameters: X, Y, Z)",
                           path=("start", unknown[0]))
    missing = [k for k in PARAMETER_NAMES if k not in start]
    if missing:
        raise InvalidInput(f"start values needed for X, Y and Z; missing: {', '.join(missing)}",
                           path=("start",))
    return [start[k] for k in PARAMETER_NAMES]


def triangulation_problem(req: TriangulationRequest) -> TriangulationProblem:
    """A triangulation request as an engine problem (rays first, then views)."""
    rays = [RayObservation(**r.model_dump()) for r in req.rays or []]
    views = [ViewObservation(**v.model_dump()) for v in req.views or []]
    return TriangulationProblem(rays, views, start=triangulation_start(req.start),
                                options=convert.options(req.options),
                                parameters_of_interest=req.parameters_of_interest,
                                max_iterations=req.max_iterations,
                                priors=convert.prior(req.priors))

"""The ``lines`` of ``/v1/fit/intersection2d`` and ``/v1/design/intersection2d`` requests as
the engine's uncertain lines, and the request as an engine ``Problem``."""

from __future__ import annotations

import numpy as np

from engine.errors import InvalidInput
from engine.models.intersection2d import (
    Intersection2D,
    Intersection2DProblem,
    line_from_homogeneous,
    line_from_point_direction,
)
from schemas.intersection2d import IntersectionRequest

from .. import convert


def uncertain_lines(req) -> list:
    """The request's lines (homogeneous, or point and direction) as uncertain lines."""
    lines = []
    for i, ln in enumerate(req.lines):
        path = ("lines", i)
        if ln.homogeneous is not None:
            lines.append(line_from_homogeneous(ln.homogeneous, ln.covariance, path=path))
        else:
            lines.append(line_from_point_direction(ln.point, ln.direction,
                                                   covariance=ln.covariance,
                                                   sigma_offset=ln.sigma_offset,
                                                   sigma_angle=ln.sigma_angle, path=path))
    return lines


def intersection_problem(req: IntersectionRequest) -> Intersection2DProblem:
    """An intersection request as an engine problem (one group per line)."""
    start = None
    if req.start is not None:
        names = list(Intersection2D.parameter_names)
        unknown = [k for k in req.start if k not in names]
        if unknown or len(req.start) != 2:
            raise InvalidInput("start needs exactly x and y", path=("start",))
        start = np.array([req.start["x"], req.start["y"]])
    return Intersection2DProblem(uncertain_lines(req), start=start,
                                 options=convert.options(req.options),
                                 parameters_of_interest=req.parameters_of_interest,
                                 max_iterations=req.max_iterations,
                                 priors=convert.prior(req.priors))

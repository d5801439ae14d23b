"""The ``lines`` of ``/v1/fit/intersection2d`` and ``/v1/design/intersection2d`` requests as
the engine's uncertain lines."""

from __future__ import annotations

from engine.models.intersection2d import line_from_homogeneous, line_from_point_direction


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

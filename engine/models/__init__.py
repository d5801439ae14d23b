"""The fitting catalog: one module per model. A model declares its parameters, its
constraint (or function) with analytic Jacobians, a direct solution for start values, its
degeneracies and how its result is presented (``geometry`` with a stated representation).
Solvers and diagnostics know nothing about the models.

The models and their fitters are importable from here (loaded on first use, so that
``import engine.models`` costs nothing)::

    from engine.models import Circle2D, fit_point_model
    result = fit_point_model(Circle2D(), points, sigma=0.01)
    print(result)                       # the text summary; result.geometry
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    # point models of the catalog (``/v1/fit/<name>``) and their fitters
    "PointModel": "base", "fit_point_model": "base",
    "Circle2D": "circle2d",
    "Ellipse2D": "ellipse2d", "fit_ellipse": "ellipse2d",
    "Line2D": "line2d", "fit_line2d": "line2d",
    "Plane3D": "plane3d", "fit_plane3d": "plane3d",
    "Sphere3D": "sphere3d", "fit_sphere3d": "sphere3d",
    # curves in a basis
    "PolynomialBasis": "basis", "FourierBasis": "basis", "ExponentialBasis": "basis",
    "fit_basis": "basis",
    # transformations between point sets
    "TransformModel": "transforms_common", "fit_transform": "transforms_common",
    "Rigid2D": "transform2d", "Similarity2D": "transform2d", "Affine2D": "transform2d",
    "Homography2D": "transform2d",
    "Rigid3D": "transform3d", "Similarity3D": "transform3d", "Affine3D": "transform3d",
    "fit_transform3d": "transform3d",
    # geometry of rays, lines and cameras
    "RayObservation": "triangulation", "ViewObservation": "triangulation",
    "triangulate": "triangulation",
    "LineObservation": "intersection2d", "fit_intersection2d": "intersection2d",
    "calibrate_camera": "camera",
    "fit_relative_pose": "relative_pose",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    """``engine.models.<name>`` from its module, imported on first access (PEP 562)."""
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'engine.models' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})

"""Turning catalog requests into engine calls: the points' covariance forms, start values by
name, and the response with ``geometry`` and ``representation``."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from engine.covariance import ObservationCovariance, build_covariance
from engine.errors import InvalidInput
from engine.groups import Groups
from engine.models.base import PointModel, as_points, fit_point_model
from engine.models.circle2d import Circle2D
from engine.models.ellipse2d import Ellipse2D, fit_ellipse
from engine.models.line2d import Line2D, fit_line2d
from engine.models.plane3d import Plane3D, fit_plane3d
from engine.models.sphere3d import Sphere3D, fit_sphere3d
from engine.problem import PointProblem
from engine.result import EstimationResult
from schemas.catalog import CATALOG_POINT_MODEL_NAMES, PointCovariance, PointsRequest

from . import convert, serialize
from .estimation import run
from .problems import json_safe

PointFitter = Callable[..., EstimationResult]

CATALOG_POINT_MODELS: dict[str, tuple[Callable[[], PointModel], PointFitter | None]] = {
    "circle2d": (Circle2D, None), "ellipse2d": (Ellipse2D, fit_ellipse),
    "line2d": (Line2D, fit_line2d), "plane3d": (Plane3D, fit_plane3d),
    "sphere3d": (Sphere3D, fit_sphere3d)}
"""Catalog name → (model, fitter with ``fit_point_model``'s keywords but without the model;
None: ``fit_point_model`` itself): the one registry of ``/v1/fit/<name>``, ``/v1/design/<name>``,
``/v1/check/monte-carlo`` and ``/v1/compare/points``."""
assert tuple(CATALOG_POINT_MODELS) == CATALOG_POINT_MODEL_NAMES


def catalog_model(name: str) -> tuple[PointModel, PointFitter]:
    """A fresh model of the catalog's point model ``name`` and its fitter
    ``fit(points, covariance, *, start, options, …)``."""
    make, fitter = CATALOG_POINT_MODELS[name]
    model = make()
    return model, fitter or partial(fit_point_model, model)


def point_covariance(spec: PointCovariance | None, n_points: int, dim: int,
                     path: tuple = ("covariance",)) -> ObservationCovariance | None:
    """Σ of the point-major coordinates from σ, σ per point (isotropic) or d×d blocks."""
    if spec is None:
        return None
    groups = Groups.uniform(n_points, dim)
    if spec.sigmas is not None:
        if len(spec.sigmas) != n_points:
            raise InvalidInput(f"sigmas must have one standard deviation per point ({n_points})"
                               f", got {len(spec.sigmas)}", path=(*path, "sigmas"))
        return build_covariance(n_points * dim, groups,
                                sigmas=np.repeat(np.asarray(spec.sigmas, dtype=float), dim),
                                allow_singular=True, path=path)
    return build_covariance(n_points * dim, groups, sigma=spec.sigma, blocks=spec.blocks,
                            allow_singular=True, path=path)


def start_vector(model: PointModel, start: dict[str, float] | None) -> np.ndarray | None:
    if start is None:
        return None
    names = list(model.parameter_names)
    unknown = [k for k in start if k not in names]
    if unknown:
        raise InvalidInput(f"unknown parameter '{unknown[0]}' (parameters: {', '.join(names)})",
                           path=("start", unknown[0]))
    missing = [k for k in names if k not in start]
    if missing:
        raise InvalidInput(f"start values needed for every parameter; missing: "
                           f"{', '.join(missing)}", path=("start",))
    return np.array([start[k] for k in names])


def response(result) -> dict[str, Any]:
    """The estimation document plus ``geometry`` and ``representation``."""
    extras = dict(result.extras)
    geometry = extras.pop("geometry", {})
    extras.pop("ambient_parameters", None)
    description = extras.pop("parameter_representation", "")
    result.extras = extras
    doc = serialize.estimation(result)
    doc["geometry"] = json_safe(geometry)
    doc["representation"] = {
        "parameters": {"order": list(result.parameter_names),
                       "description": description},
        **{name: {"order": block["order"], "description": block["representation"]}
           for name, block in geometry.items()},
    }
    return doc


def points_problem(name: str, req: PointsRequest) -> PointProblem:
    """A points request as an engine problem of the catalog's point model ``name``."""
    model, fit = catalog_model(name)
    P = as_points(req.points, model.point_dim)
    cov = point_covariance(req.covariance, len(P), model.point_dim)
    problem = PointProblem(fit, P, cov, start=start_vector(model, req.start),
                           options=convert.options(req.options),
                           parameters_of_interest=req.parameters_of_interest,
                           max_iterations=req.max_iterations, model=model,
                           priors=convert.prior(req.priors))
    return problem


def fit_points(name: str, req: PointsRequest) -> dict[str, Any]:
    """A points request through the catalog's point model ``name`` (runs in a worker
    thread)."""
    return run(points_problem(name, req), req.options, response)

"""Point-model requests (``/v1/fit/<model>``, ``/v1/design/<model>``, the ``catalog`` problem of
``/v1/check/monte-carlo``): the points' covariance forms, values by parameter name and the
engine problem of a registered point model (``app.catalog.POINT_MODELS``)."""

from __future__ import annotations

import numpy as np

from engine.covariance import ObservationCovariance, build_covariance
from engine.errors import InvalidInput
from engine.groups import Groups
from engine.models.base import PointModel, as_points
from engine.problem import PointProblem
from schemas.catalog import PointCovariance, PointsRequest

from .. import convert
from ..catalog import catalog_model


def point_covariance(spec: PointCovariance | None, n_points: int, dim: int,
                     path: tuple = ("covariance",)) -> ObservationCovariance | None:
    """Σ of the point-major coordinates from σ, σ per point (isotropic) or d×d blocks."""
    if spec is None:
        return None
    if spec.matrix is not None:
        raise InvalidInput("a full covariance across points (matrix) is taken by "
                           "/v1/propagate/area and /v1/propagate/circularity only; the "
                           "estimation treats every point as one group: give sigma, sigmas or "
                           "one d×d block per point", path=(*path, "matrix"))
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


def by_name(model: PointModel, values: dict[str, float] | None, field: str = "start",
            what: str = "start values") -> np.ndarray | None:
    """The model's parameter vector from values given by name (all of them, no others)."""
    if values is None:
        return None
    names = list(model.parameter_names)
    unknown = [k for k in values if k not in names]
    if unknown:
        raise InvalidInput(f"unknown parameter '{unknown[0]}' (parameters: {', '.join(names)})",
                           path=(field, unknown[0]))
    missing = [k for k in names if k not in values]
    if missing:
        raise InvalidInput(f"{what} needed for every parameter; missing: "
                           f"{', '.join(missing)}", path=(field,))
    return np.array([values[k] for k in names])


def start_vector(model: PointModel, start: dict[str, float] | None) -> np.ndarray | None:
    """``start`` by name as the model's start vector."""
    return by_name(model, start)


def points_problem(name: str, req: PointsRequest) -> PointProblem:
    """A points request as an engine problem of the registered point model ``name``."""
    model, fit = catalog_model(name)
    P = as_points(req.points, model.point_dim)
    cov = point_covariance(req.covariance, len(P), model.point_dim)
    return PointProblem(fit, P, cov, start=start_vector(model, req.start),
                        options=convert.options(req.options),
                        parameters_of_interest=req.parameters_of_interest,
                        max_iterations=req.max_iterations, model=model,
                        priors=convert.prior(req.priors))

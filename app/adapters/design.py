"""Design-mode requests (``/v1/design/...``) as the engine's design calls: the planned
experiment (linear model, formula, point model, transformation, basis, intersection,
triangulation, camera) with its covariance, linearised without observations."""

from __future__ import annotations

from engine.design import (
    Design,
    design_basis,
    design_camera,
    design_explicit,
    design_implicit,
    design_intersection2d,
    design_linear,
    design_point_model,
    design_transform,
    design_triangulation,
)
from engine.design import design_transform3d as design_pairs_and_planes3d
from engine.gauss_markov import as_matrix
from engine.groups import Groups
from engine.models import transform3d
from engine.models.base import as_points
from engine.models.triangulation import RayObservation, ViewObservation
from schemas.design import (
    DesignBasisRequest,
    DesignCameraRequest,
    DesignExpressionRequest,
    DesignIntersectionRequest,
    DesignLinearRequest,
    DesignPointsRequest,
    DesignTransform3DRequest,
    DesignTransformRequest,
    DesignTriangulationRequest,
)

from .. import convert
from ..catalog import catalog_model
from .basis import basis_of
from .intersection import uncertain_lines
from .points import by_name, point_covariance
from .transforms import pairs_and_planes


def plan_linear(req: DesignLinearRequest) -> Design:
    A = as_matrix(req.design_matrix, ("design_matrix",), "design_matrix")
    n = A.shape[0]
    grp = convert.groups(n, req.groups)
    return design_linear(A, covariance=convert.covariance(req.covariance, n, grp), groups=grp,
                         parameter_names=req.parameter_names,
                         parameters_of_interest=req.parameters_of_interest,
                         options=convert.options(req.options))


def plan_expression(req: DesignExpressionRequest) -> Design:
    opts = convert.options(req.options)
    common = {"parameters_of_interest": req.parameters_of_interest, "options": opts}
    if req.model is not None:
        n = (len(next(iter(req.variables.values()))) if req.variables
             else req.n_observations)
        grp = convert.groups(n, req.groups) if n is not None else None
        cov = convert.covariance(req.covariance, n, grp) if n is not None else None
        return design_explicit(req.model, req.variables, req.start,
                               n_observations=req.n_observations, covariance=cov, groups=grp,
                               **common)
    names, n_points = convert.implicit_layout(req.observed)
    grp = Groups.uniform(n_points, len(names))
    cov = convert.implicit_covariance(req.covariance, names, n_points, grp)
    return design_implicit(req.constraint, req.observed, req.start,
                           variables=req.variables, covariance=cov,
                           parameter_constraints=req.parameter_constraints,
                           unit_vectors=req.unit_vectors, **common)


def plan_points(name: str, req: DesignPointsRequest) -> Design:
    """Planned points of the registered point model ``name``."""
    model, fit = catalog_model(name)
    P = as_points(req.points, model.point_dim)
    cov = point_covariance(req.covariance, len(P), model.point_dim)
    planned = by_name(model, req.start, "start", "planned values")
    return design_point_model(model, P, cov, parameters=planned,
                              fit=fit, options=convert.options(req.options),
                              parameters_of_interest=req.parameters_of_interest)


def plan_pairs(model, req: DesignTransformRequest) -> Design:
    d = model.dim
    n = len(req.source)
    src = point_covariance(req.source_covariance, n, d, path=("source_covariance",))
    tgt = point_covariance(req.target_covariance, n, d, path=("target_covariance",))
    return design_transform(model, req.source, req.target, src, tgt,
                            options=convert.options(req.options),
                            parameters_of_interest=req.parameters_of_interest)


def plan_pairs3d(req: DesignTransform3DRequest) -> Design:
    model = transform3d.model_for(req.model)
    if req.planes is None:
        return plan_pairs(model, req)
    inputs = pairs_and_planes(req)
    return design_pairs_and_planes3d(
        model, *inputs["pairs"], **inputs["planes"], options=convert.options(req.options),
        parameters_of_interest=req.parameters_of_interest)


def plan_basis(req: DesignBasisRequest) -> Design:
    basis = basis_of(req.basis)
    n = len(req.x)
    cov = convert.covariance(req.covariance, n, Groups(n))
    return design_basis(req.x, basis, covariance=cov, options=convert.options(req.options),
                        parameters_of_interest=req.parameters_of_interest)


def plan_intersection(req: DesignIntersectionRequest) -> Design:
    return design_intersection2d(uncertain_lines(req), options=convert.options(req.options),
                                 parameters_of_interest=req.parameters_of_interest)


def plan_triangulation(req: DesignTriangulationRequest) -> Design:
    rays = [RayObservation(**r.model_dump()) for r in req.rays or []]
    views = [ViewObservation(**v.model_dump()) for v in req.views or []]
    return design_triangulation(rays, views, options=convert.options(req.options),
                                parameters_of_interest=req.parameters_of_interest)


def plan_camera(req: DesignCameraRequest) -> Design:
    n = len(req.points_3d)
    return design_camera(
        req.points_3d, req.points_2d, projection=req.projection,
        covariance_2d=point_covariance(req.covariance, n, 2, path=("covariance",)),
        covariance_3d=point_covariance(req.covariance_3d, n, 3, path=("covariance_3d",)),
        predict=req.predict, options=convert.options(req.options))

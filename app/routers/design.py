"""``POST /v1/design/...``: design mode — precision and reliability of a planned experiment
without observations (covariance σ0² = 1, redundancy numbers, MDB, sensitivity), for the
linear model, formulas, the catalog's point models and transformations (point and plane
pairs) and the camera calibration."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Body, Depends

from engine.covariance import build_covariance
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
from engine.errors import InvalidInput
from engine.gauss_markov import as_matrix
from engine.groups import Groups
from engine.models import transform2d, transform3d
from engine.models.base import PointModel, as_points
from engine.models.triangulation import RayObservation, ViewObservation
from schemas.design import (
    EXPLICIT_DESIGN_EXAMPLE,
    IMPLICIT_DESIGN_EXAMPLE,
    LINEAR_DESIGN_EXAMPLE,
    DesignBasisRequest,
    DesignCameraRequest,
    DesignExpressionRequest,
    DesignIntersectionRequest,
    DesignLinearRequest,
    DesignPointsRequest,
    DesignResponse,
    DesignTransform2DRequest,
    DesignTransform3DRequest,
    DesignTransformRequest,
    DesignTriangulationRequest,
)

from .. import convert
from ..catalog import catalog_model, point_covariance
from ..problems import json_safe
from ..responses import ORJSONResponse
from ..serialize import column, extreme, group_indices, per_group, test_levels
from ..serialize import conditioning as serialize_conditioning
from ..settings import Settings, get_settings
from .basis import basis_of
from .common import ESTIMATION_ERRORS, estimate
from .intersection2d import uncertain_lines
from .transform3d import pairs_and_planes

router = APIRouter(prefix="/v1/design", tags=["design"])


# -- response -------------------------------------------------------------------------------------
def document(d: Design) -> dict[str, Any]:
    """A ``Design`` as the JSON document of ``schemas.design.DesignResponse``."""
    diag = d.diagnostics
    n = diag.n_groups
    available = np.asarray(diag.available, dtype=bool)
    effect = column(diag.mdb_effect)
    cols: dict[str, Any] = {
        "group": range(n),
        "indices": group_indices(diag),
        "redundancy": column(diag.redundancy),
        "redundancy_min": column(diag.redundancy_min),
        "mdb": column(diag.mdb),
        "mdb_direction": per_group(diag.mdb_direction, diag, blank=~available),
        "mdb_effect": [e if a else None for e, a in zip(effect, available.tolist(),
                                                        strict=True)],
        "sensitivity": column(diag.sensitivity),
        "influence": column(diag.influence),
    }
    if diag.sensitivity_of_interest is not None:
        cols["sensitivity_of_interest"] = column(diag.sensitivity_of_interest)
        cols["influence_of_interest"] = column(diag.influence_of_interest)
    cols["available"] = available.tolist()
    cols["reason"] = [diag.reasons.get(g) for g in range(n)]
    keys = list(cols)
    s = d.summary
    extras = {k: v for k, v in d.extras.items() if k != "ambient_parameters"}
    doc: dict[str, Any] = {
        "parameters": {"names": list(d.parameter_names), "values": column(d.values),
                       "std": column(d.std)},
        "covariance": {"theoretical": column(d.covariance_theoretical)},
        "redundancy": int(d.redundancy),
        "diagnostics": [dict(zip(keys, row, strict=True))
                        for row in zip(*cols.values(), strict=True)],
        "summary": {"min_redundancy_number": extreme(s.min_redundancy_number),
                    "max_mdb": extreme(s.max_mdb),
                    "max_sensitivity": extreme(s.max_sensitivity),
                    "max_sensitivity_of_interest": extreme(s.max_sensitivity_of_interest),
                    "max_influence": extreme(s.max_influence),
                    "conditioning": serialize_conditioning(s.conditioning),
                    "verdict": s.verdict, "messages": list(s.messages)},
        "test_levels": test_levels(diag),
    }
    if extras:
        doc["extras"] = json_safe(extras)
    return doc


def _run(work: Callable[[], Design], settings: Settings):
    return estimate(lambda: document(work()), settings)


# -- linear and formulas --------------------------------------------------------------------------
def plan_linear(req: DesignLinearRequest) -> Design:
    A = as_matrix(req.design_matrix, ("design_matrix",), "design_matrix")
    n = A.shape[0]
    grp = convert.groups(n, req.groups)
    return design_linear(A, covariance=convert.covariance(req.covariance, n, grp), groups=grp,
                         parameter_names=req.parameter_names,
                         parameters_of_interest=req.parameters_of_interest,
                         options=convert.options(req.options))


@router.post("/linear", response_model=DesignResponse, responses=ESTIMATION_ERRORS,
             summary="Design of a linear model: precision and reliability without "
                     "observations")
async def linear(
    req: Annotated[DesignLinearRequest, Body(openapi_examples={
        "regression": {"summary": "Förstner ch. 6.3's line through four points: a leverage point",
                       "value": LINEAR_DESIGN_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Theoretical covariance N⁻¹ and, per observation group, redundancy number, MDB, its
    direction and effect on the parameters, and sensitivity of E(l) = A x + a, D(l) = Σ —
    everything that does not need observations. A rank-deficient design is a 422
    `rank_deficient` naming the undetermined parameter combinations."""
    return await _run(lambda: plan_linear(req), settings)


def plan_expression(req: DesignExpressionRequest) -> Design:
    opts = convert.options(req.options)
    common = {"parameters_of_interest": req.parameters_of_interest, "options": opts}
    if req.model is not None:
        n = (len(next(iter(req.variables.values()))) if req.variables
             else req.n_observations)
        grp = convert.groups(n, req.groups) if n is not None else None
        cov = convert.covariance(req.covariance, n, grp) if n is not None else None
        return design_explicit(req.model, req.variables, req.parameters,
                               n_observations=req.n_observations, covariance=cov, groups=grp,
                               **common)
    names, n_points = convert.implicit_layout(req.observed)
    grp = Groups.uniform(n_points, len(names))
    cov = convert.implicit_covariance(req.covariance, names, n_points, grp)
    return design_implicit(req.constraint, req.observed, req.parameters,
                           variables=req.variables, covariance=cov,
                           parameter_constraints=req.parameter_constraints,
                           unit_vectors=req.unit_vectors, **common)


@router.post("/expression", response_model=DesignResponse, responses=ESTIMATION_ERRORS,
             summary="Design of a formula (explicit model or implicit constraint)")
async def expression(
    req: Annotated[DesignExpressionRequest, Body(openapi_examples={
        "explicit": {"summary": "Exponential growth planned at seven abscissae",
                     "value": EXPLICIT_DESIGN_EXAMPLE},
        "implicit": {"summary": "Six planned points on a circle",
                     "value": IMPLICIT_DESIGN_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """`model`: l + v = f(x, variables) linearised at the planned `parameters`, one planned
    observation per row of `variables` (or `n_observations`). `constraint`: g(x, y) = 0 per
    planned point y (`observed`, point-major; the points should lie on the model),
    linearised at the planned parameters and points; the groups are the points' constraint
    groups."""
    return await _run(lambda: plan_expression(req), settings)


# -- catalog point models -------------------------------------------------------------------------
def _planned(model: PointModel, values: dict[str, float] | None) -> np.ndarray | None:
    if values is None:
        return None
    names = list(model.parameter_names)
    for k in values:
        if k not in names:
            raise InvalidInput(f"unknown parameter '{k}' (parameters: {', '.join(names)})",
                               path=("parameters", k))
    missing = [k for k in names if k not in values]
    if missing:
        raise InvalidInput(f"planned values needed for every parameter; missing: "
                           f"{', '.join(missing)}", path=("parameters",))
    return np.array([values[k] for k in names])


def plan_points(name: str, req: DesignPointsRequest) -> Design:
    model, fit = catalog_model(name)
    P = as_points(req.points, model.point_dim)
    cov = point_covariance(req.covariance, len(P), model.point_dim)
    return design_point_model(model, P, cov, parameters=_planned(model, req.parameters),
                              fit=fit, options=convert.options(req.options),
                              parameters_of_interest=req.parameters_of_interest)


def _on(points, digits: int = 6) -> list[list[float]]:
    return np.round(np.asarray(points, dtype=float), digits).tolist()


_t = np.linspace(0.0, 2.0, 8)
_u, _w = np.meshgrid(np.linspace(0.3, 1.3, 3), np.linspace(0.0, 2.0, 4))
POINT_EXAMPLES: dict[str, tuple[str, dict]] = {
    "circle2d": ("Circle: eight planned points on a 2 rad arc",
                 {"points": _on(np.c_[2 + 5 * np.cos(_t), -1 + 5 * np.sin(_t)]),
                  "covariance": {"sigma": 0.01}, "parameters_of_interest": ["r"]}),
    "line2d": ("Line: five planned points 1 m apart, planned φ and d",
               {"points": _on(np.c_[np.arange(5.0), 0.5 * np.arange(5.0) + 1]),
                "covariance": {"sigma": 0.01},
                "parameters": {"phi": float(np.arctan2(1, -0.5)),
                               "d": float(1 / np.hypot(1, 0.5))}}),
    "ellipse2d": ("Ellipse: ten planned points over 270°",
                  {"points": _on(np.c_[412 + 86 * np.cos(np.linspace(0, 4.7, 10)),
                                       305 + 51 * np.sin(np.linspace(0, 4.7, 10))]),
                   "covariance": {"sigma": 0.5}}),
    "sphere3d": ("Sphere: twelve planned points on one side",
                 {"points": _on(np.c_[(np.cos(_u) * np.cos(_w)).ravel(),
                                      (np.cos(_u) * np.sin(_w)).ravel(),
                                      np.sin(_u).ravel()] * 0.1 + [1.25, -0.4, 0.9]),
                  "covariance": {"sigma": 0.0005}}),
    "plane3d": ("Plane: six planned points on a tilted roof patch",
                {"points": _on([[x, y, 0.5 * y + 2] for x in (0.0, 4.0, 8.0)
                                for y in (0.0, 3.0)]),
                 "covariance": {"sigma": 0.003}}),
}


def _point_endpoint(name: str, summary: str, example: dict) -> None:
    async def endpoint(req, settings) -> ORJSONResponse:
        return await _run(lambda: plan_points(name, req), settings)

    # real objects, not strings: the example is local to this function
    endpoint.__annotations__ = {
        "req": Annotated[DesignPointsRequest, Body(openapi_examples={
            "planned": {"summary": summary, "value": example}})],
        "settings": Annotated[Settings, Depends(get_settings)], "return": ORJSONResponse}
    endpoint.__name__ = f"design_{name}"
    endpoint.__doc__ = (
        f"Design of the `{name}` model at planned points (which lie on the model) with their "
        f"covariance, as `/v1/fit/{name}` linearises its estimate: theoretical covariance and "
        "per point (constraint group) redundancy, MDB (in the units of the constraint), its "
        "effect on the parameters and sensitivity. `parameters` (planned values by name) are "
        "optional: omitted, they are the fit of the planned points (`extras.parameters_from`).")
    router.post(f"/{name}", response_model=DesignResponse, responses=ESTIMATION_ERRORS,
                summary=f"Design of the {name} model at planned points")(endpoint)


for _name, (_summary, _example) in POINT_EXAMPLES.items():
    _point_endpoint(_name, _summary, _example)


# -- transformations ------------------------------------------------------------------------------
def plan_pairs(model, req: DesignTransformRequest) -> Design:
    d = model.dim
    n = len(req.source)
    src = point_covariance(req.source_covariance, n, d, path=("source_covariance",))
    tgt = point_covariance(req.target_covariance, n, d, path=("target_covariance",))
    return design_transform(model, req.source, req.target, src, tgt,
                            options=convert.options(req.options),
                            parameters_of_interest=req.parameters_of_interest)


_src2 = [[-7.0, 7.0], [1.0, 1.0], [2.0, 2.0], [-1.0, -2.0], [-2.0, -1.0]]
TRANSFORM2D_EXAMPLE = {
    "kind": "similarity", "source": _src2,
    "target": _on(np.asarray(_src2) @ np.array([[1.5, -1.0], [1.0, 1.5]]).T + [2.0, -1.0]),
    "target_covariance": {"sigma": 0.01}, "parameters_of_interest": ["c", "d"]}
_src3 = [[0, 0, 0], [10, 0, 0.5], [10, 8, 1.2], [0, 8, 0.3], [5, 4, 6.0]]
_c, _s = np.cos(0.3), np.sin(0.3)
TRANSFORM3D_EXAMPLE = {
    "kind": "rigid", "source": _src3,
    "target": _on(np.asarray(_src3, dtype=float) @ np.array([[_c, -_s, 0], [_s, _c, 0],
                                                             [0, 0, 1]]).T + [512, 1043, 97]),
    "target_covariance": {"sigma": 0.003}}
# three of those control points and two reference planes (floor z = 0, wall x = 10), exact
# under the planned motion; normals σ = 0.5 mrad, distances σ = 2 mm
_R3 = np.array([[_c, -_s, 0], [_s, _c, 0], [0, 0, 1]])
_n3 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]) @ _R3.T
_SIG3 = [[2.5e-7, 0, 0, 0], [0, 2.5e-7, 0, 0], [0, 0, 2.5e-7, 0], [0, 0, 0, 4e-6]]
TRANSFORM3D_PLANES_EXAMPLE = {
    **TRANSFORM3D_EXAMPLE, "source": _src3[:3], "target": TRANSFORM3D_EXAMPLE["target"][:3],
    "planes": [{"source": [0.0, 0.0, 1.0, 0.0],
                "target": [*_on(_n3[0], 9), round(float(_n3[0] @ [512, 1043, 97]), 6)],
                "target_covariance": _SIG3},
               {"source": [1.0, 0.0, 0.0, 10.0],
                "target": [*_on(_n3[1], 9), round(10 + float(_n3[1] @ [512, 1043, 97]), 6)],
                "target_covariance": _SIG3}]}


@router.post("/transform2d", response_model=DesignResponse, responses=ESTIMATION_ERRORS,
             summary="Design of a plane transformation from planned point pairs")
async def design_transform2d(
    req: Annotated[DesignTransform2DRequest, Body(openapi_examples={
        "similarity": {"summary": "Förstner ch. 6.4's five source points, a planned similarity",
                       "value": TRANSFORM2D_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Planned pairs (source_i, target_i = T(source_i)) as `/v1/fit/transform2d` models them
    (source fixed without `source_covariance`): the parameters are those of the fit of the
    planned pairs, which reproduces the planned transformation. Per pair: redundancy, MDB (in
    target units), its effect on the parameters, sensitivity."""
    return await _run(lambda: plan_pairs(transform2d.model_for(req.kind), req), settings)


@router.post("/transform3d", response_model=DesignResponse, responses=ESTIMATION_ERRORS,
             summary="Design of a spatial transformation from planned point pairs")
async def design_transform3d(
    req: Annotated[DesignTransform3DRequest, Body(openapi_examples={
        "rigid": {"summary": "Five control points, a planned rigid motion, σ = 3 mm",
                  "value": TRANSFORM3D_EXAMPLE},
        "planes": {"summary": "Three control points and two reference planes",
                   "value": TRANSFORM3D_PLANES_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """As `/v1/design/transform2d` for rigid, similarity and affine transformations in space,
    from planned point pairs and/or plane pairs (`planes`, Hessian form n·x = d, target =
    T(source), as for `/v1/fit/transform3d`; one group of three constraints each, after the
    point pairs). Planes that leave a parameter undetermined are a 422
    `degenerate_configuration` naming it."""
    return await _run(lambda: plan_pairs3d(req), settings)


def plan_pairs3d(req: DesignTransform3DRequest) -> Design:
    model = transform3d.model_for(req.kind)
    if req.planes is None:
        return plan_pairs(model, req)
    inputs = pairs_and_planes(req)
    return design_pairs_and_planes3d(
        model, *inputs["pairs"], **inputs["planes"], options=convert.options(req.options),
        parameters_of_interest=req.parameters_of_interest)


# -- basis, intersection, triangulation -----------------------------------------------------------
def plan_basis(req: DesignBasisRequest) -> Design:
    basis = basis_of(req.basis)
    n = len(req.x)
    c = req.covariance
    cov = None if c is None else build_covariance(n, Groups(n), sigma=c.sigma, sigmas=c.sigmas,
                                                  matrix=c.matrix)
    return design_basis(req.x, basis, covariance=cov, options=convert.options(req.options),
                        parameters_of_interest=req.parameters_of_interest)


BASIS_EXAMPLE = {"x": [1000.0 + k for k in range(11)],
                 "basis": {"kind": "polynomial", "degree": 6}, "covariance": {"sigma": 0.01}}


@router.post("/basis", response_model=DesignResponse, responses=ESTIMATION_ERRORS,
             summary="Design of a basis-function fit at planned abscissae")
async def design_basis_endpoint(
    req: Annotated[DesignBasisRequest, Body(openapi_examples={
        "polynomial": {"summary": "A degree-6 curve at eleven planned abscissae: the ends are "
                                  "barely controlled", "value": BASIS_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """The linear model of `/v1/fit/basis` (polynomial in Chebyshev form, Fourier,
    exponential) at planned abscissae `x`: coefficient covariance and, per observation,
    redundancy, MDB, its effect on the coefficients and sensitivity."""
    return await _run(lambda: plan_basis(req), settings)


def plan_intersection(req: DesignIntersectionRequest) -> Design:
    return design_intersection2d(uncertain_lines(req), options=convert.options(req.options),
                                 parameters_of_interest=req.parameters_of_interest)


INTERSECTION_EXAMPLE = {"lines": [
    {"point": [12.0, 7.5], "direction": [1.0, 0.0], "sigma_offset": 0.02, "sigma_angle": 0.005},
    {"point": [12.0, 7.5], "direction": [0.5, 0.866025], "sigma_offset": 0.02,
     "sigma_angle": 0.005},
    {"point": [12.0, 7.5], "direction": [-0.5, 0.866025], "sigma_offset": 0.02,
     "sigma_angle": 0.005}]}


@router.post("/intersection2d", response_model=DesignResponse, responses=ESTIMATION_ERRORS,
             summary="Design of the intersection of planned lines")
async def design_intersection_endpoint(
    req: Annotated[DesignIntersectionRequest, Body(openapi_examples={
        "three_lines": {"summary": "Three lines at 60° through (12, 7.5)",
                        "value": INTERSECTION_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Planned lines (as for `/v1/fit/intersection2d`) through the planned point, which is
    their fit: the point's covariance and, per line, redundancy, MDB (of the line's
    constraint: a distance), its effect on the point and sensitivity."""
    return await _run(lambda: plan_intersection(req), settings)


def plan_triangulation(req: DesignTriangulationRequest) -> Design:
    rays = [RayObservation(**r.model_dump()) for r in req.rays or []]
    views = [ViewObservation(**v.model_dump()) for v in req.views or []]
    return design_triangulation(rays, views, options=convert.options(req.options),
                                parameters_of_interest=req.parameters_of_interest)


_target = np.array([12.0, 7.5, 3.2])
_stations = np.array([[0.0, 0.0, 1.5], [20.0, 0.0, 1.5], [10.0, 18.0, 1.6]])
TRIANGULATION_EXAMPLE = {"rays": [
    {"center": c.tolist(),
     "direction": np.round((_target - c) / np.linalg.norm(_target - c), 9).tolist(),
     "sigma_angle": 0.0002} for c in _stations]}


@router.post("/triangulation", response_model=DesignResponse, responses=ESTIMATION_ERRORS,
             summary="Design of a triangulation from planned rays and/or views")
async def design_triangulation_endpoint(
    req: Annotated[DesignTriangulationRequest, Body(openapi_examples={
        "rays": {"summary": "Three stations aiming at (12, 7.5, 3.2), σ = 0.2 mrad",
                 "value": TRIANGULATION_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Planned rays (centre, direction towards the planned point) and/or views (projection
    matrix, projection of the planned point), as for `/v1/fit/triangulation`; the point is
    their fit. Per ray or view (a group of two): redundancy, MDB, its effect on the point,
    sensitivity."""
    return await _run(lambda: plan_triangulation(req), settings)


# -- camera calibration ---------------------------------------------------------------------------
def plan_camera(req: DesignCameraRequest) -> Design:
    n = len(req.points_3d)
    return design_camera(
        req.points_3d, req.points_2d, projection=req.projection,
        covariance_2d=point_covariance(req.covariance, n, 2, path=("covariance",)),
        covariance_3d=point_covariance(req.covariance_3d, n, 3, path=("covariance_3d",)),
        predict=req.predict, options=convert.options(req.options))


# the ten control points of /v1/fit/camera's example (Horn 6.5's arm-eye camera) and its DLT
# camera rounded to 0.01 (depth-normalised), image points with σ = 0.5
CAMERA_EXAMPLE = {
    "points_3d": [[20.7, 0.0, -10.0], [4.7, 0.0, -10.0], [12.7, 8.0, -10.0],
                  [12.7, -8.0, -10.0], [12.7, 0.0, -2.0], [12.7, 0.0, -18.0],
                  [7.27, 0.22, -11.5], [9.44, 5.3, -8.87], [10.05, -5.48, -14.27],
                  [6.83, -2.22, -15.69]],
    "projection": [[-427.01, 2135.94, -279.59, 40919.1], [-1500.04, 2.82, 1573.51, 73018.82],
                   [-0.84, 0.0, -0.54, 79.96]],
    "covariance": {"sigma": 0.5},
    "predict": [[12.7, 0.0, -10.0]]}


@router.post("/camera", response_model=DesignResponse, responses=ESTIMATION_ERRORS,
             summary="Design of a DLT camera calibration from planned control points")
async def design_camera_endpoint(
    req: Annotated[DesignCameraRequest, Body(openapi_examples={
        "horn_6_5": {"summary": "Ten control points, a planned camera, σ = 0.5 pixel",
                     "value": CAMERA_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Planned control points with either their planned image points (`points_2d`, on a
    projection of the points) or a planned projection matrix (`projection`: the image points
    are then π(P X̃)), as `/v1/fit/camera` models them (3D points exact without
    `covariance_3d`). The parameters are the calibration of the planned correspondences,
    which reproduces the planned camera (`extras.parameters_from`). Per control point (a
    group of two reprojection constraints): redundancy, MDB (pixels), its effect on p,
    sensitivity; `extras.geometry` gives the planned precision of K, R, C (and of the
    projections of `predict` points). Coplanar or collinear control points: 422 (the DLT
    cannot determine P)."""
    return await _run(lambda: plan_camera(req), settings)

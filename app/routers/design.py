"""``POST /v1/design/...``: design mode — precision and reliability of a planned experiment
without observations (covariance σ0² = 1, redundancy numbers, MDB, sensitivity), for the
linear model, formulas, the catalog's point models and transformations (point and plane
pairs) and the camera calibration."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated

import numpy as np
from fastapi import APIRouter, Body, Depends

from engine.design import Design
from engine.models import transform2d
from schemas.design import (
    EXPLICIT_DESIGN_EXAMPLE,
    IMPLICIT_DESIGN_EXAMPLE,
    LINEAR_DESIGN_EXAMPLE,
    DesignBasisRequest,
    DesignCameraRequest,
    DesignExpressionRequest,
    DesignIntersectionRequest,
    DesignLinearRequest,
    DesignResponse,
    DesignTransform2DRequest,
    DesignTransform3DRequest,
    DesignTriangulationRequest,
)

from ..adapters import design
from ..catalog import POINT_MODELS, PointModelEntry
from ..catalog_examples import rounded
from ..documents.design import design_document
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/design", tags=["design"])


def _run(work: Callable[[], Design], settings: Settings):
    return estimate(lambda: design_document(work()), settings)


# -- linear and formulas --------------------------------------------------------------------------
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
    return await _run(lambda: design.plan_linear(req), settings)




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
    return await _run(lambda: design.plan_expression(req), settings)


# -- catalog point models (generated from the registry, app/catalog.py) ----------------------------
def _point_endpoint(entry: PointModelEntry) -> None:
    name, example = entry.name, entry.design_example
    async def endpoint(req, settings) -> ORJSONResponse:
        return await _run(lambda: design.plan_points(name, req), settings)

    # real objects, not strings: the example is local to this function
    endpoint.__annotations__ = {
        "req": Annotated[entry.design_request, Body(openapi_examples={
            example.name: {"summary": example.summary, "value": example.value}})],
        "settings": Annotated[Settings, Depends(get_settings)], "return": ORJSONResponse}
    endpoint.__name__ = f"design_{name}"
    endpoint.__doc__ = (
        f"Design of the `{name}` model at planned points (which lie on the model) with their "
        f"covariance, as `/v1/fit/{name}` linearises its estimate: theoretical covariance and "
        "per point (constraint group) redundancy, MDB (in the units of the constraint), its "
        "effect on the parameters and sensitivity. `parameters` (planned values by name) are "
        "optional: omitted, they are the fit of the planned points (`geometry.parameters_from`).")
    router.post(f"/{name}", response_model=entry.design_response, responses=ESTIMATION_ERRORS,
                summary=f"Design of the {name} model at planned points")(endpoint)


for _entry in POINT_MODELS.values():
    _point_endpoint(_entry)


# -- transformations ------------------------------------------------------------------------------
_src2 = [[-7.0, 7.0], [1.0, 1.0], [2.0, 2.0], [-1.0, -2.0], [-2.0, -1.0]]
TRANSFORM2D_EXAMPLE = {
    "model": "similarity", "source": _src2,
    "target": rounded(np.asarray(_src2) @ np.array([[1.5, -1.0], [1.0, 1.5]]).T + [2.0, -1.0]),
    "target_covariance": {"sigma": 0.01}, "parameters_of_interest": ["c", "d"]}
_src3 = [[0, 0, 0], [10, 0, 0.5], [10, 8, 1.2], [0, 8, 0.3], [5, 4, 6.0]]
_c, _s = np.cos(0.3), np.sin(0.3)
TRANSFORM3D_EXAMPLE = {
    "model": "rigid", "source": _src3,
    "target": rounded(np.asarray(_src3, dtype=float) @ np.array([[_c, -_s, 0], [_s, _c, 0],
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
                "target": [*rounded(_n3[0], 9), round(float(_n3[0] @ [512, 1043, 97]), 6)],
                "target_covariance": _SIG3},
               {"source": [1.0, 0.0, 0.0, 10.0],
                "target": [*rounded(_n3[1], 9), round(10 + float(_n3[1] @ [512, 1043, 97]), 6)],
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
    return await _run(lambda: design.plan_pairs(transform2d.model_for(req.model), req), settings)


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
    return await _run(lambda: design.plan_pairs3d(req), settings)




# -- basis, intersection, triangulation -----------------------------------------------------------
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
    return await _run(lambda: design.plan_basis(req), settings)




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
    return await _run(lambda: design.plan_intersection(req), settings)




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
    return await _run(lambda: design.plan_triangulation(req), settings)


# -- camera calibration ---------------------------------------------------------------------------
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
    which reproduces the planned camera (`geometry.parameters_from`). Per control point (a
    group of two reprojection constraints): redundancy, MDB (pixels), its effect on p,
    sensitivity; `geometry` gives the planned precision of K, R, C (and of the
    projections of `predict` points). Coplanar or collinear control points: 422 (the DLT
    cannot determine P)."""
    return await _run(lambda: design.plan_camera(req), settings)

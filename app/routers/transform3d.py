"""``POST /v1/fit/transform3d``: absolute orientation — rigid, similarity or affine spatial
transformation from point pairs (Horn 6.6 corrected, Förstner ch. 18.6)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from engine.models import transform3d
from schemas.catalog import CatalogResponse
from schemas.transforms import Transform3DRequest

from ..adapters.transforms import pairs_problem, plane_pairs_problem
from ..documents.catalog import geometry_document
from ..estimation import run
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["catalog"])

# six control points in a local frame (fixed) and as measured in a survey frame, σ = 3 mm
EXAMPLE = {"model": "similarity",
           "source": [[0, 0, 0], [10, 0, 0.5], [10, 8, 1.2], [0, 8, 0.3], [5, 4, 6.0],
                      [2, 6, 3.1]],
           "target": [[512.3, 1043.8009, 97.1992], [520.567, 1049.4463, 97.1145],
                      [516.0925, 1056.0804, 97.8425], [507.8007, 1050.4183, 97.5282],
                      [514.4664, 1050.0972, 102.9138], [510.7217, 1049.9712, 100.1983]],
           "target_covariance": {"sigma": 0.003}}


# two fixed reference planes of a building model and their scanned counterparts (normals
# σ = 0.5 mrad, distances σ = 2 mm), beside three of the control points above
_SIG = [[2.5e-7, 0, 0, 0], [0, 2.5e-7, 0, 0], [0, 0, 2.5e-7, 0], [0, 0, 0, 4e-6]]
EXAMPLE_PLANES = {
    "model": "rigid",
    "source": [[0, 0, 0], [10, 0, 0.5], [10, 8, 1.2]],
    "target": [[512.2976, 1043.796, 97.1993], [520.3013, 1049.8034, 97.7003],
               [515.4983, 1056.1976, 98.4022]],
    "target_covariance": {"sigma": 0.003},
    "planes": [
        {"source": [0.0, 0.0, 1.0, 0.0], "target": [0.0, 0.0, 1.0, 97.2013],
         "target_covariance": _SIG},
        {"source": [1.0, 0.0, 0.0, 10.0], "target": [0.8, 0.6, 0.0, 1046.1187],
         "target_covariance": _SIG}],
}

# a slightly sheared survey frame (affine): three control points and four reference planes
# (floor, two walls, a roof face), normals σ = 0.5 mrad, distances σ = 2 mm
EXAMPLE_AFFINE_PLANES = {
    "model": "affine",
    "source": [[0, 0, 0], [10, 0, 0.5], [10, 8, 1.2]],
    "target": [[512.3, 1043.8, 97.2], [520.3022, 1049.7978, 97.703],
               [515.5018, 1056.1999, 98.4047]],
    "target_covariance": {"sigma": 0.003},
    "planes": [
        {"source": [0.0, 0.0, 1.0, 0.0], "target": [-0.00012, -0.00034, 1.0, 96.783628],
         "target_covariance": _SIG},
        {"source": [1.0, 0.0, 0.0, 10.0], "target": [0.80006, 0.59992, -0.00016, 1046.052091],
         "target_covariance": _SIG},
        {"source": [0.0, 1.0, 0.0, 8.0], "target": [-0.599776, 0.800168, 0.00062, 536.01244],
         "target_covariance": _SIG},
        {"source": [0.0, 0.6, 0.8, 4.0], "target": [-0.359843, 0.479671, 0.800268, 398.118431],
         "target_covariance": _SIG}],
}


def fit_pairs3d(model, req: Transform3DRequest) -> dict[str, Any]:
    """A transform3d request through ``model`` and the one dispatcher
    (``app.estimation.run``): point pairs alone as a ``PairProblem``, with ``planes`` as a
    ``PlanePairsProblem`` (runs in a worker thread)."""
    if req.planes is None:
        return run(pairs_problem(model, req), req.options, geometry_document)
    return run(plane_pairs_problem(model, req), req.options, geometry_document)


@router.post("/transform3d", response_model=CatalogResponse, responses=ESTIMATION_ERRORS,
             summary="Spatial transformation from point pairs (absolute orientation)")
async def transform3d_endpoint(
    req: Annotated[Transform3DRequest, Body(openapi_examples={
        "similarity": {"summary": "Six control points, local frame fixed, survey frame "
                                  "observed with σ = 3 mm", "value": EXAMPLE},
        "planes": {"summary": "Rigid motion from three control points and two reference "
                              "planes (Hessian form n·x = d)", "value": EXAMPLE_PLANES},
        "affine_planes": {"summary": "Affinity from three control points and four reference "
                                     "planes", "value": EXAMPLE_AFFINE_PLANES}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Rigorous absolute orientation t = λ R s + τ (rigid: λ = 1; or affine t = A s + τ) from
    pairs (source_i, target_i), each pair one observation group; the source is fixed without
    `source_covariance` (Gauss–Markov) and observed with it (Gauss–Helmert). Closed-form
    Kabsch/Umeyama start, refinement on SO(3). The rotation's covariance is that of the
    left-multiplied small rotation δr (R̂ = exp(S(δr)) R, radians); `geometry` gives the
    rotation also as quaternion [w, x, y, z] and rotation vector, each with its covariance,
    and the 3×4 matrix. Too few pairs, coincident or collinear points (coplanar for affine)
    and a needed reflection are a 422 `degenerate_configuration`.

    `planes` (rigid, similarity, affine): plane pairs in Hessian form n·x = d, |n| = 1, consistently
    oriented, with 4×4 covariances of [nx, ny, nz, d] (projected onto the tangent space of the
    unit normal plus d; rank ≤ 3), each pair one group with three constraints (n_t = R n_s: two,
    d_t = λ d_s + n_t·τ: one), after the point pairs in `diagnostics`, `fitted` and
    `residuals` (8 values [ns, ds, nt, dt] per plane pair). Planes alone determine a rigid
    motion when three normals are linearly independent; the rotation needs two non-parallel
    directions (normals or point differences), the translation a point or normals spanning
    space, the scale two points or planes not all through one point — otherwise a 422
    `degenerate_configuration` naming what is undetermined. Affine (12 parameters; a plane
    maps to n_t = A⁻ᵀn_s/|A⁻ᵀn_s|, d_t = (d_s + (A⁻ᵀn_s)·τ)/|A⁻ᵀn_s|, three constraints per
    pair): each point or plane pair gives 3 equations; 4 non-coplanar points, 4 planes in
    general position (not through one point, no three normals dependent), or 3 non-collinear
    points and 3 planes with independent normals determine it (a plane adds only one equation
    across the plane of coplanar points); otherwise — decided by the rank of the direct
    linear solution — a 422 `degenerate_configuration` naming it, as for target normals
    opposite to A⁻ᵀn_s. With planes too the request goes through the one dispatcher:
    `options.outliers = "snooping"`, `options.robust` and `options.variance_components` over
    the point and plane pairs (groups numbered points first); `options.ransac` is for point
    pairs alone (a 422 with planes)."""
    return await estimate(lambda: fit_pairs3d(transform3d.model_for(req.model), req), settings)

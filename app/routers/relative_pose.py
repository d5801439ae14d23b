"""``POST /v1/fit/relative-pose``: rotation and baseline direction of two calibrated views from
affine correspondences (Förstner ch. 29, corrected Jacobians) with covariance, per-correspondence
tests, and zero-baseline detection (Förstner ch. 37)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from schemas.catalog import CatalogResponse
from schemas.relative_pose import RelativePoseRequest

from ..adapters.relative_pose import relative_pose_problem
from ..documents.catalog import geometry_document
from ..estimation import run
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["catalog"])

# four points 4–8 units in front of camera 1 on local planes, camera 2 one unit to the right
# (b ≈ [0.99, 0.05, 0.10]) and turned by 0.15 rad; noise σ = 2e-4 (points), 2e-3 (affinities)
GENERAL_EXAMPLE = {
    "correspondences": [
        {"point1": [0.12513, 0.39718], "point2": [-0.16823, 0.37693],
         "affinity": [[1.0395, -0.0544], [-0.0515, 1.0142]]},
        {"point1": [0.27518, -0.2749], "point2": [-0.0388, -0.30821],
         "affinity": [[1.0643, -0.109], [0.0639, 1.0111]]},
        {"point1": [-0.19984, 0.37358], "point2": [-0.5845, 0.3708],
         "affinity": [[1.0712, -0.0637], [-0.0464, 1.0807]]},
        {"point1": [-0.49504, 0.32113], "point2": [-0.95311, 0.32708],
         "affinity": [[1.2718, -0.1267], [-0.0462, 1.1431]]}],
    "std_model": {"sigma_point": 0.0002, "sigma_affinity": 0.002}}

# the same camera turned by the same rotation without moving: the zero-baseline hypothesis
# is accepted and the rotation-only model answers
ROTATION_EXAMPLE = {
    "correspondences": [
        {"point1": [0.12472, 0.39696], "point2": [-0.02972, 0.37192],
         "affinity": [[0.9755, -0.0117], [-0.0484, 0.9764]]},
        {"point1": [0.27532, -0.27484], "point2": [0.12287, -0.28616],
         "affinity": [[0.9492, -0.0151], [0.0499, 0.9829]]},
        {"point1": [-0.20009, 0.37361], "point2": [-0.36361, 0.36353],
         "affinity": [[1.0788, -0.0049], [-0.0473, 1.028]]}],
    "std_model": {"sigma_point": 0.0002, "sigma_affinity": 0.002}}


def solve(req: RelativePoseRequest) -> dict[str, Any]:
    problem, from_lsm = relative_pose_problem(req)
    return run(problem, req.options, lambda result: pose_document(result, req, from_lsm))


def pose_document(result, req: RelativePoseRequest, from_lsm: list[int]) -> dict[str, Any]:
    """The catalog answer plus, for correspondences from LSM, how they were converted."""
    doc = geometry_document(result)
    if from_lsm:
        doc["geometry"]["lsm_inputs"] = {
            "correspondences": from_lsm, "covariance": req.lsm_covariance,
            "mapping": "point1 = patch1_centre, point2 = patch2_centre + [tx, ty], affinity = "
                       "[[a11, a12], [a21, a22]] (pixels); Σ of [x1, y1, x2, y2, a11, a21, a12,"
                       " a22] = rows and columns [–, –, tx, ty, a11, a21, a12, a22] of LSM's "
                       "covariance (the patch centres exact: x1, y1 have zero variance)"}
    return doc


@router.post("/relative-pose", response_model=CatalogResponse, responses=ESTIMATION_ERRORS,
             summary="Relative pose (R, baseline direction) from affine correspondences")
async def relative_pose(
    req: Annotated[RelativePoseRequest, Body(openapi_examples={
        "general": {"summary": "Four affine correspondences, normalised coordinates",
                    "value": GENERAL_EXAMPLE},
        "pure_rotation": {"summary": "A camera that only turned: zero baseline detected",
                          "value": ROTATION_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Relative orientation of two calibrated views from affine correspondences (points and
    local affinities, e.g. from least squares matching), Förstner ch. 29 with the corrected
    Jacobians: each correspondence gives 3 constraints on E = S(b)Rᵀ, so two determine the 5
    degrees of freedom (redundancy 3I − 5). Gauss–Helmert estimate from a multi-start with
    cheirality, with the full self-diagnosis per correspondence (one 3-dim group).
    `model: auto` first tests the zero-baseline hypothesis (Förstner ch. 37; rotation-only model
    x̃₂ ≅ R x̃₁, A = local affinity of H = R; Ω₀ against χ²(6I − 3)): accepted, the answer is
    the rotation-only model with its covariance and `geometry.baseline_status.determinable = false`.
    `geometry.accepted_model` says which model answered. `geometry`: `pose` (5×5 tangent
    covariance of δr, δb), `baseline`, `rotation_vector`, `rotation_matrix`, `quaternion`,
    `essential_matrix`, `translation` (OpenCV's t = −R b). Through the one dispatcher:
    `options.outliers = "snooping"` removes rejected correspondences one by one,
    `options.robust` downweights them, `options.variance_components` estimates one factor per
    named set of correspondences; re-estimates keep the model the estimate from all
    correspondences accepted (`priors` and `options.ransac` are refused: see the schema)."""
    return await estimate(lambda: solve(req), settings)

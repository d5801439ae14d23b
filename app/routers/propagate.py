"""``POST /v1/propagate/...``: uncertainty utilities. Each takes quantities with their
covariance and returns the result with covariance, standard deviations, the Jacobian used and
the representation (Förstner ch. 12, 14, 18, 22, 25, 35, 40, 41)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Depends, Path

from engine.errors import InvalidInput
from engine.propagation.areas import polygon_area, polyhedron_volume
from engine.propagation.circularity import circularity_test
from engine.propagation.common import Propagation, joint_covariance, point_covariance
from engine.propagation.expression import propagate_expression
from engine.propagation.matrix_inverse import matrix_inverse
from engine.propagation.motions import motion, propagate_motion
from engine.propagation.rotations import Parametrisation, convert_rotation
from schemas.catalog import PointCovariance
from schemas.propagation import (
    CIRCULARITY_EXAMPLE,
    EXPRESSION_BIAS_EXAMPLE,
    EXPRESSION_EXAMPLE,
    MATRIX_INVERSE_EXAMPLE,
    MOTION_EXAMPLES,
    POLYGON_EXAMPLE,
    ROTATION_EXAMPLE,
    ROTATION_TANGENT_EXAMPLE,
    VOLUME_EXAMPLE,
    AreaRequest,
    AreaResponse,
    CircularityRequest,
    CircularityResponse,
    ExpressionPropagationResponse,
    ExpressionRequest,
    MatrixInverseRequest,
    MatrixInverseResponse,
    MotionRequest,
    MotionResponse,
    RotationRequest,
    RotationResponse,
)

from ..problems import json_safe
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/propagate", tags=["propagation"])


def _document(result: Propagation) -> dict[str, Any]:
    return json_safe(result.as_dict())


def _vertex_covariance(spec: PointCovariance, n: int, d: int):
    return point_covariance(n, d, sigma=spec.sigma, sigmas=spec.sigmas, blocks=spec.blocks,
                            matrix=spec.matrix, path=("covariance",))


def solve_motion(operation: str, req: MotionRequest) -> dict[str, Any]:
    motions = [motion(rotation=m.rotation, rotation_vector=m.rotation_vector,
                      translation=m.translation, path=("motions", i))
               for i, m in enumerate(req.motions)]
    n = len(motions)
    if req.joint_covariance is not None:
        given = [i for i, m in enumerate(req.motions) if m.covariance is not None]
        if given or req.cross_covariance is not None:
            where = ("motions", given[0], "covariance") if given else ("cross_covariance",)
            raise InvalidInput("give either joint_covariance or the per-motion covariances "
                               "(with cross_covariance), not both", path=where)
        S, path = req.joint_covariance, ("joint_covariance",)
    else:
        if all(m.covariance is None for m in req.motions):
            raise InvalidInput("no covariance given: give each motion's covariance (omit it "
                               "for an exact motion) or joint_covariance", path=("motions",))
        if req.cross_covariance is not None and n != 2:
            raise InvalidInput("cross_covariance needs two motions", path=("cross_covariance",))
        zero = [[0.0] * 6 for _ in range(6)]
        blocks = [m.covariance if m.covariance is not None else zero for m in req.motions]
        cross = {(0, 1): req.cross_covariance} if req.cross_covariance is not None else {}
        S = joint_covariance(blocks, [6] * n, cross,
                             [("motions", i, "covariance") for i in range(n)],
                             {(0, 1): ("cross_covariance",)})
        path = ("motions",)
    return _document(propagate_motion(operation, motions, S, representation=req.representation,
                                      to=req.to, covariance_path=path))


def _parametrisation(spec) -> Parametrisation:
    return Parametrisation(spec.kind, order=spec.order, sequence=spec.sequence,
                           frame=spec.frame)


def solve_area(req: AreaRequest) -> dict[str, Any]:
    n = len(req.vertices)
    if req.faces is None:
        if any(len(v) != 2 for v in req.vertices):
            bad = next(i for i, v in enumerate(req.vertices) if len(v) != 2)
            raise InvalidInput("polygon vertices are [x, y] (give faces for a closed surface "
                               "of [x, y, z] vertices)", path=("vertices", bad))
        return _document(polygon_area(req.vertices, _vertex_covariance(req.covariance, n, 2)))
    if any(len(v) != 3 for v in req.vertices):
        bad = next(i for i, v in enumerate(req.vertices) if len(v) != 3)
        raise InvalidInput("surface vertices are [x, y, z]", path=("vertices", bad))
    if any(len(f) != 3 for f in req.faces):
        bad = next(i for i, f in enumerate(req.faces) if len(f) != 3)
        raise InvalidInput("faces are triangles: three vertex indices", path=("faces", bad))
    return _document(polyhedron_volume(req.vertices, req.faces,
                                       _vertex_covariance(req.covariance, n, 3)))


def solve_expression(req: ExpressionRequest) -> dict[str, Any]:
    if req.expression is not None:
        texts, paths = [req.expression], [("expression",)]
    else:
        texts, paths = req.expressions, [("expressions", i) for i in range(len(req.expressions))]
    n = len(req.names)
    if req.sigmas is not None:
        if len(req.sigmas) != n:
            raise InvalidInput(f"sigmas must have one standard deviation per name ({n}), got "
                               f"{len(req.sigmas)}", path=("sigmas",))
        if any(s < 0 for s in req.sigmas):
            raise InvalidInput("standard deviations must be ≥ 0", path=("sigmas",))
        cov = [[req.sigmas[i] ** 2 if i == j else 0.0 for j in range(n)] for i in range(n)]
    else:
        cov = req.covariance
    return _document(propagate_expression(texts, req.names, req.mean, cov, order=req.order,
                                          expression_paths=paths))


@router.post("/motion/{operation}", response_model=MotionResponse,
             responses=ESTIMATION_ERRORS, summary="Uncertain motions: compose, invert, "
                                                  "relative, convert (Förstner ch. 18)")
async def propagate_motions(
    operation: Annotated[Literal["compose", "invert", "relative", "convert"],
                         Path(description="compose: M₂·M₁; invert: M⁻¹; relative: M₁⁻¹·M₂; "
                                          "convert: the covariance in the other "
                                          "representation.")],
    req: Annotated[MotionRequest, Body(openapi_examples=MOTION_EXAMPLES)],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Motions x ↦ R x + Z with the covariance of a 6-vector of small deviations, rotation
    first: `exponential` s = [r; t] (uncertain motion exp(A(s))·M, A(s) = [[S(r), t], [0ᵀ,
    0]]) or `partially_exponential` ζ = [ρ; τ] (rotation exp(S(ρ))·R, translation Z + τ).
    Both are left (global-frame) perturbations; they share the rotation part and differ in
    the translation part by S(Z)·dρ. Pairs may be correlated (`cross_covariance` or
    `joint_covariance`). The result carries its covariance in the chosen representation and,
    in `alternative`, in the other one."""
    return await estimate(lambda: solve_motion(operation, req), settings)


@router.post("/rotation", response_model=RotationResponse, responses=ESTIMATION_ERRORS,
             summary="Rotation parametrisations with covariance (Förstner ch. 35, 40, 41)")
async def propagate_rotation(
    req: Annotated[RotationRequest, Body(openapi_examples={
        "euler_to_quaternion": {"summary": "Yaw, pitch, roll (intrinsic zyx) → quaternion "
                                           "[w, x, y, z]", "value": ROTATION_EXAMPLE},
        "fitted_rotation_to_euler": {"summary": "A fitted rotation (rotation vector with the "
                                                "covariance of the left small rotation) → "
                                                "Euler angles",
                                     "value": ROTATION_TANGENT_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Converts between rotation matrix, rotation vector, quaternion (order stated), Cayley
    (Gibbs) vector and Euler angles (any sequence, intrinsic or extrinsic) with analytic
    Jacobians. Every conversion passes through the left small rotation δr (uncertain rotation
    exp(S(δr))·R), whose covariance is returned as `left_small_rotation`. Euler angles carry
    a gimbal-lock measure; converting *to* Euler angles at the gimbal lock, or to a Cayley
    vector at θ = π, is a 422 `degenerate_configuration`."""
    return await estimate(lambda: _document(convert_rotation(
        _parametrisation(req.source), req.value, _parametrisation(req.target), req.covariance,
        covariance_of=req.covariance_of)), settings)


@router.post("/area", response_model=AreaResponse, responses=ESTIMATION_ERRORS,
             summary="Area of a polygon or volume of a closed surface with σ (Förstner ch. 25)")
async def propagate_area(
    req: Annotated[AreaRequest, Body(openapi_examples={
        "polygon": {"summary": "Pentagon, σ = 0.1 (Förstner ch. 25: A = 20, σ_A = 0.6285)",
                    "value": POLYGON_EXAMPLE},
        "volume": {"summary": "A 2 × 1.5 × 1 box as 12 triangles, σ = 5 mm",
                   "value": VOLUME_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Without `faces`: the signed area of the polygon through the 2-D vertices (shoelace),
    σ_A from the exact gradient (first order) and, in `second_order`, the exact Gaussian
    mean and variance (the area is quadratic in the coordinates). With `faces`: the signed
    volume of the closed, consistently oriented triangle mesh and σ_V (first order). A mesh
    that is not closed or not consistently oriented is a 422 `degenerate_configuration`
    naming the edge."""
    return await estimate(lambda: solve_area(req), settings)


@router.post("/circularity", response_model=CircularityResponse, responses=ESTIMATION_ERRORS,
             summary="Test whether four points lie on a circle (Förstner ch. 22)")
async def propagate_circularity(
    req: Annotated[CircularityRequest, Body(openapi_examples={
        "nearly_cocircular": {"summary": "Four points measured on a circle of radius 10, "
                                         "σ = 0.01", "value": CIRCULARITY_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """t = Im of the cross ratio of the points as complex numbers is 0 iff they are
    co-circular (or collinear). Returns t with σ_t, T = t/σ_t ~ N(0, 1), its two-sided
    p-value and the decision at `alpha`; |T| does not depend on the order of the points.
    Coincident points are a 422 `degenerate_configuration`."""
    return await estimate(lambda: _document(circularity_test(
        req.points, _vertex_covariance(req.covariance, 4, 2), alpha=req.alpha)), settings)


@router.post("/matrix-inverse", response_model=MatrixInverseResponse,
             responses=ESTIMATION_ERRORS,
             summary="Inverse of an uncertain matrix (Förstner ch. 14)")
async def propagate_matrix_inverse(
    req: Annotated[MatrixInverseRequest, Body(openapi_examples={
        "calibration": {"summary": "Inverse of a camera calibration matrix with uncertain "
                                   "focal length and principal point",
                        "value": MATRIX_INVERSE_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """B = A⁻¹ with Σ_bb = J Σ_aa Jᵀ, J = −(B ⊗ Bᵀ) for row-major and −(Bᵀ ⊗ B) for
    column-major vec (first order; Σ_aa may be singular). A (nearly) singular matrix is a 422
    `degenerate_configuration`."""
    return await estimate(lambda: _document(matrix_inverse(
        req.matrix, req.covariance, vec_order=req.vec_order)), settings)


@router.post("/expression", response_model=ExpressionPropagationResponse,
             responses=ESTIMATION_ERRORS,
             summary="Formulas of uncertain inputs, first or second order (Förstner ch. 12)")
async def propagate_expression_endpoint(
    req: Annotated[ExpressionRequest, Body(openapi_examples={
        "polar": {"summary": "Distance and direction of a point, second order",
                  "value": EXPRESSION_EXAMPLE},
        "product_bias": {"summary": "x·y: the second-order mean −1.8 and variance 2.21 "
                                    "differ from first order (−2, 2.01)",
                         "value": EXPRESSION_BIAS_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Formulas in the safe language of `/v1/fit/expression` (numbers, declared names, + − *
    / **, and exp, log, sqrt, sin, cos, tan, asin, acos, atan, atan2, sinh, cosh, tanh,
    abs). Order 1: f(μ) and JΣJᵀ. Order 2 (Gaussian inputs): the mean f(μ) + ½tr(HΣ) and
    the covariance JΣJᵀ + ½[tr(HᵢΣHⱼΣ)] (Förstner (12.12) and the corrected (12.20)), the
    Hessians by central differences of the analytic gradient, and a linearisation check."""
    return await estimate(lambda: solve_expression(req), settings)

"""``POST /v1/match/triplet-check``, ``/v1/match/local-affinity``, ``/v1/match/surface-slope``
and ``/v1/filters/noise-suppression``: the small tools around affine matches (Förstner ch. 26,
30, 31, 32)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from engine.errors import EngineError
from engine.matching.affinity import local_affinity
from engine.matching.filters import noise_suppression
from engine.matching.pipeline import triplet_parameters
from engine.matching.slope import slope_general, slope_rectified
from engine.matching.triplet import triplet_check, triplet_input
from schemas.match_tools import (
    LOCAL_AFFINITY_EXAMPLE,
    NOISE_BINOMIAL_EXAMPLE,
    NOISE_GAUSS_EXAMPLE,
    NOISE_KERNEL_EXAMPLE,
    SLOPE_GENERAL_EXAMPLE,
    SLOPE_RECTIFIED_EXAMPLE,
    TRIPLET_EXAMPLE,
    TRIPLET_SHIFT_EXAMPLE,
    LocalAffinityRequest,
    LocalAffinityResponse,
    NoiseSuppressionRequest,
    NoiseSuppressionResponse,
    SurfaceSlopeRequest,
    SurfaceSlopeResponse,
    TripletCheckRequest,
    TripletCheckResponse,
)

from ..problems import json_safe
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter()

_PAIRS = {"t1_t2": (0, 1), "t1_t3": (0, 2), "t2_t3": (1, 2)}


def solve_triplet(req: TripletCheckRequest) -> dict[str, Any]:
    cross = {}
    if req.cross_covariances is not None:
        cross = {_PAIRS[k]: v for k, v in req.cross_covariances.model_dump().items()
                 if v is not None}
    parameters, covariances, from_lsm = [], [], []
    for i, t in enumerate(req.transformations):
        if t.lsm is None:
            parameters.append(t.parameters)
            covariances.append(t.covariance)
            continue
        theta, cov = triplet_parameters(
            t.lsm.parameter_names, t.lsm.values, getattr(t.lsm.covariance, req.lsm_covariance),
            req.model, ("transformations", i, "lsm"))
        parameters.append(theta)
        covariances.append(None if req.joint_covariance is not None else cov)
        from_lsm.append(i)
    inp = triplet_input(parameters, covariances, req.model, cross=cross,
                        joint=req.joint_covariance, rho=req.correlation)
    out = triplet_check(inp, req.model, maps=req.maps or "first_to_second", chain=req.chain,
                        alpha=req.alpha)
    if from_lsm:
        out["lsm_inputs"] = {
            "transformations": from_lsm, "covariance": req.lsm_covariance,
            "mapping": "a11, a21, a12, a22 = LSM's a11, a21, a12, a22; p1, p2 = tx, ty; "
                       "s, t = contrast, brightness; Σ_θθ = the same rows and columns of "
                       "LSM's covariance (replaced by joint_covariance when given)"}
    return json_safe(out)


def solve_slope(req: SurfaceSlopeRequest) -> dict[str, Any]:
    if req.rectified is not None:
        r = req.rectified
        return json_safe(slope_rectified(r.affinity, principal_distance=r.principal_distance,
                                         base=r.base, maps=r.maps, covariance=r.covariance))
    g = req.general
    return json_safe(slope_general(g.affinity, rotation=g.rotation, base=g.base,
                                   point1=g.point1, point2=g.point2,
                                   principal_distance=g.principal_distance,
                                   covariance=g.covariance))


def _paths(prefix: str, fn):
    """Engine errors of a sub-object carry its name first (``rectified.affinity``)."""

    def run() -> dict[str, Any]:
        try:
            return fn()
        except EngineError as exc:
            if prefix and exc.path:
                exc.path = (prefix, *exc.path)
            raise
    return run


@router.post("/v1/match/triplet-check", response_model=TripletCheckResponse,
             responses=ESTIMATION_ERRORS, tags=["matching"],
             summary="Closure test of three pairwise matching results (Förstner ch. 26)")
async def triplet_check_endpoint(
    req: Annotated[TripletCheckRequest, Body(openapi_examples={
        "affine_cyclic": {"summary": "Three affine results 1→2, 2→3, 3→1, independent",
                          "value": TRIPLET_EXAMPLE},
        "shift_open": {"summary": "Shifts 1→2, 2→3 and the direct 1→3, the first two "
                                  "correlated", "value": TRIPLET_SHIFT_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """The results of three pairwise matchings (shift, affine, or affine with the radiometric
    s, t) must compose to the identity. Returns the misclosure c (the parameters of the
    composed transformation minus those of the identity, or of the direct 1→3 result for an
    open chain), its covariance Σ_cc = J Σ_θθ Jᵀ by first-order propagation through the matrix
    product, and the test X = cᵀ Σ_cc⁻¹ c ~ χ²_d (Förstner (26.27); d = 2, 6 or 8). The results
    are independent unless cross-covariances, a joint covariance or the correlation model of
    Förstner (26.25) (`correlation` = ρ) are given. A misclosure covariance of reduced rank is
    tested in its determined directions (fewer degrees of freedom, with a warning)."""
    return await estimate(lambda: solve_triplet(req), settings)


@router.post("/v1/match/local-affinity", response_model=LocalAffinityResponse,
             responses=ESTIMATION_ERRORS, tags=["matching"],
             summary="Local affinity of a homography and its decomposition (Förstner ch. 31)")
async def local_affinity_endpoint(
    req: Annotated[LocalAffinityRequest, Body(openapi_examples={
        "seed_vector": {"summary": "The notes' test homography at (30, 10), uncertain H, "
                                   "window ±10", "value": LOCAL_AFFINITY_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Per point x: A = ∂y/∂x = (A_H − y pᵀ)/y_h (Förstner (31.9)) and the affine map [A | a],
    a = y − A x; its decomposition (det A > 0) into scale √det A, rotations (SVD, A = R·S,
    A = S·R; radians), the exponential parameters p1…p4 of A = exp(Σ pᵢBᵢ) (31.22)–(31.26),
    the shear measure d_s and the condition number (cond ≈ e^{2 d_s}, the corrected (31.34)),
    and whether A is a scaled rotation (cond ≤ 1.5). With the covariance of H: the covariance
    of the affine parameters and of the decomposition (first order) and the χ² test of
    'no shear'. With `window_half_width`: the exact largest deviation of H from A over the
    window and a bound. A point mapped to infinity, a singular H, or det A ≤ 0 with
    decompose = true are 422 `degenerate_configuration`."""
    return await estimate(lambda: json_safe(local_affinity(
        req.homography, req.points, covariance=req.covariance, decompose_affinity=req.decompose,
        window_half_width=req.window_half_width,
        similarity_threshold=req.similarity_threshold)), settings)


@router.post("/v1/match/surface-slope", response_model=SurfaceSlopeResponse,
             responses=ESTIMATION_ERRORS, tags=["matching"],
             summary="Surface slope from an affine match (Förstner ch. 30)")
async def surface_slope_endpoint(
    req: Annotated[SurfaceSlopeRequest, Body(openapi_examples={
        "rectified": {"summary": "Rectified pair, the notes' test vector (A0 = 10, A1 = 0.3, "
                                 "A2 = −0.2)", "value": SLOPE_RECTIFIED_EXAMPLE},
        "general": {"summary": "General pose, plane Z = 10 + 0.25 X − 0.1 Y",
                    "value": SLOPE_GENERAL_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """The plane Z = A0 + A1 X + A2 Y (frame of camera 1) from the local affinity between two
    views. `rectified`: closed form (30.8) from the 1D affinity x'' = a0 + a1 x' + a2 y' with
    the covariance from (30.9). `general`: camera 2 sees R (Z − B); the point is triangulated
    from the pair and the slope solved from the corrected linear system A J_c(Z) J_Z =
    J_c(Z'') R J_Z ((30.17)–(30.21)), with the covariance from that of A and a χ² test of the
    consistency of A with the geometry (2 degrees of freedom). Also: unit normal, slope angle
    and aspect (radians) with their standard deviations."""
    prefix = "rectified" if req.rectified is not None else "general"
    return await estimate(_paths(prefix, lambda: solve_slope(req)), settings)


@router.post("/v1/filters/noise-suppression", response_model=NoiseSuppressionResponse,
             responses=ESTIMATION_ERRORS, tags=["filters"],
             summary="Noise suppression factors of smoothing and derivative filters "
                     "(Förstner ch. 32)")
async def noise_suppression_endpoint(
    req: Annotated[NoiseSuppressionRequest, Body(openapi_examples={
        "laplacian_of_gaussian": {"summary": "2D Laplacian of Gaussian, σ = 1.7, σ_n = 2",
                                  "value": NOISE_GAUSS_EXAMPLE},
        "binomial": {"summary": "1D binomial of order 4 (Förstner: c² = 35/128)",
                     "value": NOISE_BINOMIAL_EXAMPLE},
        "scharr": {"summary": "An explicit kernel: the Scharr derivative (Förstner (28.81))",
                   "value": NOISE_KERNEL_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """σ_n̄ = c σ_n for white noise filtered with the kernel H: c² = Σ H² of the discrete
    kernel (exact), and for box, binomial and Gaussian filters also Förstner's continuous
    approximation in the kernel width (Table 32.2, (32.25)–(32.31), the Laplacian of Gaussian
    corrected to 1/(2πσ⁶)) with its relative difference; the approximations hold for large
    kernels only."""
    def run() -> dict:
        out = json_safe(noise_suppression(
            req.filter, dimension=req.dimension, size=req.size, sigma=req.sigma,
            derivative=req.derivative, truncate=req.truncate, kernel=req.kernel,
            sigma_n=req.sigma_n))
        if "sigma_n" in out:
            out["sigma_noise"] = out["sigma_n"]     # its deprecated name (until 0.4.0)
        return out
    return await estimate(run, settings)

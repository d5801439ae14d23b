"""``POST /v1/match/lsm`` (least squares matching of two patches, Förstner ch. 27/28) and
``POST /v1/match/precision`` (the precision potential of one patch, Förstner ch. 28.6)."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Body, Depends

from engine.errors import InvalidInput
from engine.matching.lsm import affine_from_keypoints, match
from engine.matching.precision import precision_potential
from schemas.matching import LsmRequest, LsmResponse, PrecisionRequest, PrecisionResponse

from ..adapters.matching import sigma_pair
from ..documents.matching import CONVENTION, as_list, lsm_document, noise_document
from ..images import patch_array
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/match", tags=["matching"])

def _texture(seed: int, shape: tuple[int, int], A: np.ndarray, t: np.ndarray,
             noise_seed: int) -> list:
    """A smooth example patch (sum of sinusoids) seen through x ↦ A x + t, with white noise
    σ = 0.5 (seeded), rounded to 0.01."""
    rng = np.random.default_rng(seed)
    r, a = rng.uniform(0.03, 0.07, 30), rng.uniform(0, np.pi, 30)
    f = np.column_stack([r * np.cos(a), r * np.sin(a)])
    ph = rng.uniform(0, 2 * np.pi, 30)
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    X = np.stack([xx - (w - 1) / 2, yy - (h - 1) / 2], -1)
    Y = (X - t) @ np.linalg.inv(A).T
    g = 128 + 40 * np.sqrt(2 / 30) * np.cos(2 * np.pi * (Y[..., :1] * f[:, 0]
                                                         + Y[..., 1:] * f[:, 1]) + ph).sum(-1)
    g = g + np.random.default_rng(noise_seed).normal(0, 0.5, g.shape)
    return np.round(g, 2).tolist()


EXAMPLE_A = np.array([[1.03, 0.02], [-0.03, 0.98]])
EXAMPLE = {"patch1": _texture(1, (15, 15), np.eye(2), np.zeros(2), 11),
           "patch2": _texture(1, (15, 15), EXAMPLE_A, np.array([0.35, -0.45]), 12),
           "mode": "symmetric", "model": "affine", "radiometric": False,
           "sigma_n": 0.5}
EXAMPLE_PRECISION = {"patch": _texture(2, (15, 15), np.eye(2), np.zeros(2), 13),
                     "model": "affine", "radiometric": True, "sigma_n": 0.5}


def solve_lsm(req: LsmRequest) -> dict[str, Any]:
    g1 = patch_array(req.patch1, ("patch1",))
    g2 = patch_array(req.patch2, ("patch2",))
    ap = req.approximate
    A0, t0, rad0 = None, None, (1.0, 0.0)
    if ap is not None:
        rad0 = (ap.contrast, ap.brightness)
        if ap.shift is not None:
            t0 = ap.shift
            if len(t0) != 2:
                raise InvalidInput("approximate.shift must be [tx, ty]",
                                   path=("approximate", "shift"))
        elif ap.affine is not None:
            M = ap.affine
            if len(M) != 2 or any(len(row) != 3 for row in M):
                raise InvalidInput("approximate.affine must be 2×3 [[a11, a12, tx], "
                                   "[a21, a22, ty]]", path=("approximate", "affine"))
            A0 = [row[:2] for row in M]
            t0 = [row[2] for row in M]
        elif ap.keypoints is not None:
            k = ap.keypoints
            A0 = affine_from_keypoints(k.scale1, k.orientation1_rad, k.scale2,
                                       k.orientation2_rad)
    r = match(g1, g2, mode=req.mode, parameters=req.model, radiometric=req.radiometric,
              approximate_A=A0, approximate_t=t0, approximate_radiometric=rad0,
              sigma_n=sigma_pair(req.sigma_n), interpolation=req.interpolation,
              interpolation_aware=req.interpolation_aware,
              max_iterations=req.max_iterations, stop_ratio=req.stop_ratio,
              alpha_variance_factor=req.alpha_variance_factor,
              coarse_to_fine=req.coarse_to_fine, search_start=req.ncc_start,
              ambiguity=req.ambiguity, alpha_ambiguity=req.alpha_ambiguity)
    return lsm_document(r, np.shape(g1), np.shape(g2))


def solve_precision(req: PrecisionRequest) -> dict[str, Any]:
    g = patch_array(req.patch, ("patch",))
    r = precision_potential(g, parameters=req.model, radiometric=req.radiometric,
                            sigma_n=req.sigma_n, second_patch_noise=req.second_patch_noise,
                            bias_corrected=req.bias_corrected, mode=req.mode,
                            interpolation=req.interpolation, whole_patch=req.whole_patch)
    return {"parameter_names": r.names, "std": as_list(r.std), "covariance": as_list(r.covariance),
            "sigma_n": r.sigma_n, "second_patch_noise": r.second_patch_noise,
            "noise": noise_document(r.noise), "closed_form": r.closed_form,
            "n_pixels": r.n_pixels,
            "gradient_std": r.gradient_std, "convention": CONVENTION}


@router.post("/lsm", response_model=LsmResponse, responses=ESTIMATION_ERRORS,
             summary="Least squares matching of two image patches with covariance")
async def lsm_endpoint(
    req: Annotated[LsmRequest, Body(openapi_examples={
        "symmetric_affine": {"summary": "Symmetric affine matching of two 15×15 patches "
                                        "(σ_n = 0.5 given)", "value": EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Least squares matching (Förstner ch. 27, 28): T(x) = A x + t and g2(T(x)) = contrast·g1(x)
    + brightness, estimated asymmetrically (patch 1 the template) or symmetrically (both
    patches move half-way). Returns the estimate with both covariances (theoretical from the
    noise σ_n, empirical × σ̂0²), the variance factor with its F-test, the stopping rule that
    ended the iteration and its history, and the matched point pair (patch-1 centre and its
    image in patch 2) with its 2×2 covariance. Variances are interpolation-aware (Förstner 27.7
    corrected). Too little texture (a constant patch, an edge) is a 422 `rank_deficient`
    naming what cannot be determined; non-convergence a 422 `not_converged` with the
    history."""
    return await estimate(lambda: solve_lsm(req), settings)


@router.post("/precision", response_model=PrecisionResponse, responses=ESTIMATION_ERRORS,
             summary="Precision potential of matching one patch (for planning)")
async def precision_endpoint(
    req: Annotated[PrecisionRequest, Body(openapi_examples={
        "affine": {"summary": "Predicted σ of the affine parameters of a 15×15 patch",
                   "value": EXAMPLE_PRECISION}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Predicted standard deviations of the shift (and affine, radiometric) parameters from
    the patch's gradients and its noise (Förstner ch. 28.6, (28.79) generalised):
    Σ = (σ₁² + σ₂²)(Σ a aᵀ − noise part)⁻¹; plus the closed form of (28.79)."""
    return await estimate(lambda: solve_precision(req), settings)

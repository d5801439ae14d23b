"""Precision potential of least squares matching for one patch (Förstner ch. 28.6, (28.79); ch. 29
(29.46)–(29.51)): the covariance the matching of this patch with a second one would achieve,
from the patch's gradients and the noise, without the second patch (for planning).

Σ = (σ₁² + σ₂²) (Σ_i a_i a_iᵀ − E_noise)⁻¹, with a_i the row of the design at pixel i for the
identity approximation: shift [g_x, g_y]; shift_scale [g_x, g_y, x g_x + y g_y]; affine
[x g_x, x g_y, y g_x, y g_y, g_x, g_y] (column-wise order a11, a21, a12, a22, tx, ty, Förstner
(28.4); the text's (28.79) orders the gradients differently, errata §4.3); radiometric [g, 1].
σ₁ is the noise of this patch, σ₂ that of the second one (``second_patch_noise``; 0 for
template matching with a noise-free template). The noise of the measured gradients inflates
Σ a aᵀ: E_noise = σ₁² Σ_i blockdiag(½ D_i D_iᵀ, 1, 0) (½ = Σ d² of the central difference,
D_i the rows' dependence on the gradient) is subtracted (``bias_corrected``).

The closed form (28.79) for iid gradients of variance σ_g'² on a K×K window is returned too:
σ_shift = σ_n/(K σ_g'), σ_affine = √(12/(K²(K²−1))) σ_n/σ_g' (the text's √12/K² is the large-K
form, and its "σ_p² I₃" should be I₂)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InvalidInput, RankDeficient
from ..linalg import LeastSquaresFactor
from . import patches as pt
from .lsm import GEOMETRIC, RADIOMETRIC, as_patch, patch_noise, texture_check


@dataclass
class PrecisionResult:
    names: list[str]
    std: np.ndarray
    covariance: np.ndarray
    sigma_n: float
    second_patch_noise: float
    noise: dict
    gradient_std: float
    closed_form: dict
    n_pixels: int


def design_rows(patch: np.ndarray, parameters: str, radiometric: bool) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    """The rows a_i (K×U) at the identity, and D_i: which columns carry g_x, g_y (K×U×2)."""
    X = pt.grid(patch.shape)
    G = pt.gradient_on_grid(patch)
    x, y = X[:, 0], X[:, 1]
    K = len(X)
    if parameters == "shift":
        D = np.zeros((K, 2, 2))
        D[:, 0, 0] = D[:, 1, 1] = 1
    elif parameters == "shift_scale":
        D = np.zeros((K, 3, 2))
        D[:, 0, 0] = D[:, 1, 1] = 1
        D[:, 2, 0], D[:, 2, 1] = x, y
    else:
        D = np.zeros((K, 6, 2))
        D[:, 0, 0] = x
        D[:, 1, 1] = x
        D[:, 2, 0] = y
        D[:, 3, 1] = y
        D[:, 4, 0] = D[:, 5, 1] = 1
    rows = np.einsum("kua,ka->ku", D, G)
    if radiometric:
        rows = np.hstack([rows, patch.reshape(-1, 1), np.ones((K, 1))])
        D = np.concatenate([D, np.zeros((K, 2, 2))], axis=1)
    return rows, D


def window_mask(shape: tuple[int, int], mode: str, interpolation: str) -> np.ndarray:
    """The pixels a matching at a generic sub-pixel position uses (row-major mask): the
    interpolation support (1 px below, 2 above for bicubic; 0 and 1 for bilinear) costs a
    frame of lo + hi pixels per axis (asymmetric: rows/cols lo … W−hi−1), symmetric matching
    one more (both patches are resampled: lo+1 … W−hi−1)."""
    if interpolation not in pt.INTERPOLATIONS:
        raise InvalidInput(f"interpolation must be one of {', '.join(pt.INTERPOLATIONS)}",
                           path=("interpolation",))
    lo, hi = pt.support_margin(interpolation)
    if mode == "symmetric":
        lo += 1
    elif mode != "asymmetric":
        raise InvalidInput("mode must be asymmetric or symmetric", path=("mode",))
    h, w = shape
    m = np.zeros(shape, dtype=bool)
    m[lo:h - hi, lo:w - hi] = True
    return m.ravel()


def precision_potential(patch, *, parameters: str = "shift", radiometric: bool = True,
                        sigma_n: float | None = None, second_patch_noise: float | None = None,
                        bias_corrected: bool = True, mode: str = "symmetric",
                        interpolation: str = "bicubic", whole_patch: bool = False
                        ) -> PrecisionResult:
    """Predicted covariance of matching ``patch`` (Förstner (28.79) generalised to the patch's own
    gradients) over the window ``window_mask`` of the matching (``whole_patch``: every
    pixel). ``second_patch_noise``: σ of the other patch (default: the same as this one)."""
    g = as_patch(patch, ("patch",))
    names = GEOMETRIC[parameters] + (RADIOMETRIC if radiometric else [])
    s1, info = patch_noise(g, sigma_n, ("sigma_n",))
    s2 = s1 if second_patch_noise is None else float(second_patch_noise)
    if s1 == 0 and s2 == 0:
        raise InvalidInput("the noise must be positive", path=("sigma_n",))
    texture_check(g, s1 if s1 > 0 else s2, names, ("patch",))
    rows, D = design_rows(g, parameters, radiometric)
    if not whole_patch:
        use = window_mask(g.shape, mode, interpolation)
        if use.sum() <= len(names):
            raise InvalidInput(f"the patch is too small: the matching window has "
                               f"{int(use.sum())} pixels", path=("patch",))
        rows, D = rows[use], D[use]
    N = rows.T @ rows
    if bias_corrected:
        E = pt.CENTRAL_DIFFERENCE_NOISE * np.einsum("kua,kva->uv", D, D)
        if radiometric:
            E[-2, -2] += len(rows)
        N = N - s1 * s1 * E
    lam = np.linalg.eigvalsh(N)
    if lam[0] <= 1e-12 * max(lam[-1], 1e-300):
        # the bias-corrected gradients leave a direction without signal
        raise RankDeficient("too little texture: after removing the noise the gradients "
                            "do not determine all parameters", path=("patch",),
                            null_space=[])
    L = np.linalg.cholesky(N)
    factor = LeastSquaresFactor(L.T, names, path=("patch",))
    cov = (s1 * s1 + s2 * s2) * factor.covariance()
    G = pt.gradient_on_grid(g)
    gstd = float(np.sqrt(max(np.mean(G * G) - s1 * s1 * pt.CENTRAL_DIFFERENCE_NOISE
                             * bias_corrected, 0.0)))
    kk = float(np.sqrt(len(rows)))
    closed = {"window": kk, "gradient_std": gstd}
    if gstd > 0:
        kappa = np.sqrt(s1 * s1 + s2 * s2) / gstd
        closed.update(kappa=float(kappa), std_shift=float(kappa / kk),
                      std_affine=float(np.sqrt(12.0 / (kk * kk * (kk * kk - 1))) * kappa))
    return PrecisionResult(names=names, std=np.sqrt(np.diag(cov)), covariance=cov,
                           sigma_n=s1, second_patch_noise=s2, noise=info, gradient_std=gstd,
                           closed_form=closed, n_pixels=len(rows))

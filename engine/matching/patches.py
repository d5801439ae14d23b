"""Image patches for least squares matching: centred coordinates, local interpolation with its
gradient and its noise propagation, and a robust estimate of the image noise.

Axis convention (used throughout ``engine.matching``): a patch is ``array[row][col]``; the
patch coordinates are x = col − (W−1)/2, y = row − (H−1)/2, i.e. the origin is the patch
centre (the centre of the middle pixel for odd sizes), x to the right, y downwards.

Interpolation is local and explicit (Förstner ch. 27.7): bilinear (27.212–27.214) or cubic
convolution (Keys a = −½, Catmull–Rom, Förstner (27.231)/(28.86)) with its exact derivative (M₁
= D M₀, (27.242)/(28.96)). Each interpolated value is Σ_s w_s g_s over a 2×2 or 4×4 support, so
the noise of the interpolated values is known exactly: variance factor q² = Σ w_s² (bilinear
(27.140); cubic (28.102), *not* the printed (27.248), see the errata) and the correlations
between neighbouring interpolated values (27.223) follow from the shared support.
(scipy's ``map_coordinates(order=3)`` is a prefiltered B-spline with unbounded support, which
would make this propagation expensive; order 1 equals our bilinear.)"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy import ndimage, sparse, stats

from ..errors import InvalidInput

INTERPOLATIONS = ("bilinear", "bicubic")


def centre(shape: tuple[int, int]) -> tuple[float, float]:
    """(cx, cy): the array position (col, row) of the patch origin."""
    h, w = shape
    return (w - 1) / 2.0, (h - 1) / 2.0


def grid(shape: tuple[int, int]) -> np.ndarray:
    """Patch coordinates (x, y) of every pixel, row-major, shape (H·W, 2)."""
    h, w = shape
    cx, cy = centre(shape)
    yy, xx = np.mgrid[0:h, 0:w]
    return np.column_stack([xx.ravel() - cx, yy.ravel() - cy]).astype(float)


def kernel_1d(r: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Offsets (S,), weights and derivative weights (K×S) for fractional positions r ∈ [0, 1).

    bilinear: w = [1 − r, r] (27.212); bicubic (Keys a = −½, (27.243)–(27.246)):
    w = ½[−r + 2r² − r³, 2 − 5r² + 3r³, r + 4r² − 3r³, −r² + r³] at offsets −1, 0, 1, 2."""
    r = np.asarray(r, dtype=float)
    if kind == "bilinear":
        off = np.array([0, 1])
        w = np.empty((r.size, 2))
        w[:, 0], w[:, 1] = 1 - r, r
        dw = np.empty((r.size, 2))
        dw[:, 0], dw[:, 1] = -1.0, 1.0
    elif kind == "bicubic":
        off = np.array([-1, 0, 1, 2])
        r2, r3 = r * r, r * r * r
        w = np.empty((r.size, 4))
        w[:, 0], w[:, 1] = -r + 2 * r2 - r3, 2 - 5 * r2 + 3 * r3
        w[:, 2], w[:, 3] = r + 4 * r2 - 3 * r3, -r2 + r3
        w *= 0.5
        dw = np.empty((r.size, 4))
        dw[:, 0], dw[:, 1] = -1 + 4 * r - 3 * r2, -10 * r + 9 * r2
        dw[:, 2], dw[:, 3] = 1 + 8 * r - 9 * r2, -2 * r + 3 * r2
        dw *= 0.5
    else:
        raise InvalidInput(f"interpolation must be one of {', '.join(INTERPOLATIONS)}",
                           path=("interpolation",))
    return off, w, dw


def support_margin(kind: str) -> tuple[int, int]:
    """Pixels needed below and above the integer part: (0, 1) bilinear, (1, 2) bicubic."""
    return (0, 1) if kind == "bilinear" else (1, 2)


INSIDE_TOLERANCE = 1e-6


def inside(image_shape: tuple[int, int], points: np.ndarray, kind: str) -> np.ndarray:
    """Which patch-coordinate points have their interpolation support in the image. A point
    within ``INSIDE_TOLERANCE`` of a pixel column/row counts as on it (the support pixel that
    would be outside then has weight ≈ 0; ``sample`` clips it), so the overlap does not
    flicker with rounding at integer positions."""
    h, w = image_shape
    cx, cy = centre(image_shape)
    lo, hi = support_margin(kind)
    u, v = points[..., 0] + cx, points[..., 1] + cy
    t = INSIDE_TOLERANCE
    return ((np.floor(u + t) - lo >= 0) & (np.floor(u - t) + hi <= w - 1)
            & (np.floor(v + t) - lo >= 0) & (np.floor(v - t) + hi <= h - 1))


@dataclass
class Samples:
    """Interpolated values at K points with the gradient (d/dx, d/dy) of the interpolant, and
    the interpolation as a sparse K×(H·W) matrix: row i has weights ``weights[i]`` at the flat
    pixel indices ``index[i]``. ``q2`` = Σ_s w_s² is the noise variance factor, ``q2_gradient``
    its derivative with respect to (x, y). The 2-D weights are the products of the 1-D ones
    (K×S each: ``wx``, ``wy`` and their derivatives ``dwx``, ``dwy``), formed on first use."""

    value: np.ndarray
    gradient: np.ndarray
    index: np.ndarray
    wx: np.ndarray
    wy: np.ndarray
    dwx: np.ndarray
    dwy: np.ndarray

    @cached_property
    def weights(self) -> np.ndarray:
        return (self.wy[:, :, None] * self.wx[:, None, :]).reshape(len(self.wx), -1)

    @cached_property
    def gradient_weights(self) -> np.ndarray:
        """K×S²×2: the weights of d/dx, d/dy."""
        k, n_s = self.wx.shape
        gw = np.empty((k, n_s, n_s, 2))
        np.multiply(self.wy[:, :, None], self.dwx[:, None, :], out=gw[..., 0])
        np.multiply(self.dwy[:, :, None], self.wx[:, None, :], out=gw[..., 1])
        return gw.reshape(k, -1, 2)

    @cached_property
    def q2(self) -> np.ndarray:
        """Σ_s w_s² = (Σ wx²)(Σ wy²)."""
        return (np.einsum("ks,ks->k", self.wx, self.wx)
                * np.einsum("ks,ks->k", self.wy, self.wy))

    @property
    def q2_gradient(self) -> np.ndarray:
        qx, qy = (np.einsum("ks,ks->k", w, w) for w in (self.wx, self.wy))
        return np.column_stack([2 * np.einsum("ks,ks->k", self.wx, self.dwx) * qy,
                                qx * 2 * np.einsum("ks,ks->k", self.wy, self.dwy)])


def sample(image: np.ndarray, points: np.ndarray, kind: str) -> Samples:
    """Interpolate ``image`` at patch-coordinate ``points`` (K×2, (x, y)). Points whose
    support leaves the image use the nearest border pixels (callers select with ``inside``).
    A stack of images (P×H×W) with points P×K×2: the samples of all, image after image (P·K
    rows, ``index`` into the flattened stack)."""
    h, w = image.shape[-2:]
    cx, cy = centre((h, w))
    pts = points.reshape(-1, 2)
    u = pts[:, 0] + cx
    v = pts[:, 1] + cy
    iu, iv = np.floor(u), np.floor(v)
    k = len(pts)
    off, w_uv, dw_uv = kernel_1d(np.concatenate([u - iu, v - iv]), kind)   # both axes at once
    wu, wv, dwu, dwv = w_uv[:k], w_uv[k:], dw_uv[:k], dw_uv[k:]
    cols = np.minimum(np.maximum(iu.astype(int)[:, None] + off[None, :], 0), w - 1)   # K×S
    rows = np.minimum(np.maximum(iv.astype(int)[:, None] + off[None, :], 0), h - 1)
    base = rows * w
    if image.ndim == 3:
        base += np.repeat(np.arange(image.shape[0]) * (h * w), points.shape[1])[:, None]
    flat = base[:, :, None] + cols[:, None, :]                            # K×S(row)×S(col)
    vals = np.take(image.ravel(), flat)
    along = np.einsum("krc,kc->kr", vals, wu)          # interpolated along x, per support row
    along_d = np.einsum("krc,kc->kr", vals, dwu)
    value = np.einsum("kr,kr->k", along, wv)
    gradient = np.column_stack([np.einsum("kr,kr->k", along_d, wv),
                                np.einsum("kr,kr->k", along, dwv)])
    return Samples(value=value, gradient=gradient, index=flat.reshape(k, -1),
                   wx=wu, wy=wv, dwx=dwu, dwy=dwv)


def scatter_transpose(samples: Samples, rows: np.ndarray, n_pixels: int) -> np.ndarray:
    """Φᵀ X for the interpolation matrix Φ (K×n_pixels) and X (K×U), without forming Φ."""
    idx = samples.index.ravel()
    return np.column_stack([
        np.bincount(idx, weights=(samples.weights * rows[:, u:u + 1]).ravel(),
                    minlength=n_pixels) for u in range(rows.shape[1])])


def gradient_on_grid(image: np.ndarray) -> np.ndarray:
    """Gradient (d/dx, d/dy) of the bicubic interpolant at the pixels (= central differences,
    the derivative weights ½[−1, 0, 1] at r = 0), borders one-sided; shape (H·W, 2)."""
    gy, gx = np.gradient(np.asarray(image, dtype=float))
    return np.column_stack([gx.ravel(), gy.ravel()])


GRADIENT_SMOOTHING = 1.0
"""σ (pixels) of the Gaussian-derivative gradients of the matching's estimating equation."""


def smoothed_gradient_images(image: np.ndarray, sigma: float = GRADIENT_SMOOTHING
                             ) -> tuple[np.ndarray, np.ndarray]:
    """(∂/∂x, ∂/∂y) of the Gaussian-smoothed image (scipy, σ px, borders mirrored). White
    noise of σ_n gives gradient noise of variance σ_n²/(8π σ⁴) (Förstner (28.135), (32.29)):
    12.6× less than central differences at σ = 1. A stack (P×H×W): each image on its own."""
    g = np.asarray(image, dtype=float)
    lead = (0,) * (g.ndim - 2)
    s = (*lead, sigma, sigma)
    gx = ndimage.gaussian_filter(g, s, order=(*lead, 0, 1), mode="mirror", truncate=3.0)
    gy = ndimage.gaussian_filter(g, s, order=(*lead, 1, 0), mode="mirror", truncate=3.0)
    return gx, gy


def smoothed_gradient_matrices(shape: tuple[int, int], sigma: float = GRADIENT_SMOOTHING
                               ) -> tuple[sparse.csr_matrix, sparse.csr_matrix]:
    """The linear maps of ``smoothed_gradient_images`` as sparse (H·W)×(H·W) matrices on the
    row-major flattened patch: G_x = S_rows ⊗ D_cols, G_y = D_rows ⊗ S_cols with the 1-D
    smoothing S and derivative D of scipy's filters (same kernels, mirrored borders); about
    (6σ + 1)² entries per row."""
    h, w = shape

    def one(n: int, order: int) -> sparse.csr_matrix:
        m = ndimage.gaussian_filter1d(np.eye(n), sigma, axis=0, order=order, mode="mirror",
                                      truncate=3.0)
        return sparse.csr_matrix(np.where(np.abs(m) > 0, m, 0.0))

    gx = sparse.kron(one(h, 0), one(w, 1), format="csr")
    gy = sparse.kron(one(h, 1), one(w, 0), format="csr")
    return gx, gy


def interpolation_matrix(samples: Samples, n_pixels: int, derivative: int | None = None
                         ) -> sparse.csr_matrix:
    """Φ (K×n_pixels, sparse): row i holds the interpolation weights of sample i (or, with
    ``derivative`` 0 / 1, those of the interpolant's d/dx / d/dy)."""
    k, s = samples.index.shape
    w = samples.weights if derivative is None else samples.gradient_weights[:, :, derivative]
    return sparse.csr_matrix((w.ravel(), samples.index.ravel(), np.arange(0, k * s + 1, s)),
                             shape=(k, n_pixels))


CENTRAL_DIFFERENCE_NOISE = 0.5
"""Σ d_k² of the central difference ½[−1, 0, 1]: the noise variance factor of a gradient."""


# -- image noise ------------------------------------------------------------------------------

IMMERKAER = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])
"""Difference of two discrete Laplacians (Immerkær 1996): a high-pass that suppresses smooth
signal (it annihilates every polynomial of degree < 2 in x or in y); Σ H² = 36, so white noise
of σ_n gives a response of standard deviation 6 σ_n."""

TRUNCATION_K = 2.5


def _truncated_factor(k: float) -> float:
    """E[z² | |z| < k] for z ~ N(0, 1): 1 − 2kφ(k)/(2Φ(k) − 1)."""
    return float(1 - 2 * k * stats.norm.pdf(k) / (2 * stats.norm.cdf(k) - 1))


@dataclass
class NoiseEstimate:
    sigma: float
    start: float
    iterations: int
    n_values: int
    method: str


def estimate_noise(image: np.ndarray, path: tuple = ("patch",)) -> NoiseEstimate:
    """σ_n of white noise from one patch (Förstner ch. 28.8.2, after Förstner 2000) in the
    robust form the notes recommend: the homogeneity measure is the high-pass response
    r = H ∗ g (Immerkær mask, Σ H² = 36, instead of |∇g|², which textured patches inflate); start
    σ⁰ = 1.4826·median|r| / 6 (MAD, robust); then the fixed point of the truncated second
    moment, σ² ← mean(r² | |r| < k·6σ) / (36 c(k)), k = 2.5, c(k) = E[z² | |z| < k] (the ch. 28
    iteration (28.140)–(28.141) with the consistency factor of a truncated normal instead of
    (e−1)/(e−2) of a truncated exponential), iterated to a relative change < 1e-9."""
    g = np.asarray(image, dtype=float)
    if min(g.shape) < 3:
        raise InvalidInput("a patch needs at least 3×3 pixels to estimate its noise", path=path)
    r = ndimage.correlate(g, IMMERKAER, mode="constant")[1:-1, 1:-1].ravel()
    scale = float(np.sqrt(np.sum(IMMERKAER ** 2)))
    start = 1.4826 * float(np.median(np.abs(r))) / scale
    if not start > 0:
        spread = float(np.sqrt(np.mean(r * r))) / scale
        if not spread > 0:
            raise InvalidInput("the noise cannot be estimated: the patch has no high-frequency "
                               "content (constant or a linear ramp); give sigma_n", path=path)
        start = spread
    c = _truncated_factor(TRUNCATION_K)
    sigma, it = start, 0
    for it in range(1, 101):  # noqa: B007 - the count is reported
        keep = np.abs(r) < TRUNCATION_K * scale * sigma
        new = float(np.sqrt(np.mean(r[keep] ** 2) / (scale * scale * c))) if keep.any() \
            else sigma
        done = abs(new - sigma) <= 1e-9 * sigma
        sigma = new
        if done:
            break
    return NoiseEstimate(sigma=sigma, start=start, iterations=it, n_values=int(r.size),
                         method=("MAD of the Immerkaer high-pass (sum H^2 = 36) as start, then "
                                 "the truncated second moment (k = 2.5, Förstner ch. 28.8.2 "
                                 "iteration with a normal consistency factor)"))

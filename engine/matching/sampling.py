"""The interpolation of ``patches.sample`` for a whole stack of patches in one compiled pass
(numba): value, gradient and noise variance factor q² = Σ w_s² at every point, without the
K×S² index and weight arrays (the iterations of ``lsm_batch`` need only these three).

Same kernels as ``patches.kernel_1d`` (bilinear (27.212); Keys a = −½ cubic convolution
(27.243)–(27.246) with its exact derivative), same border rule (support pixels outside the
image clipped to the nearest one), the same sums up to rounding."""

from __future__ import annotations

import numpy as np
from numba import njit

from .patches import centre


@njit(cache=True)
def _weights(r: float, cubic: bool, w: np.ndarray, dw: np.ndarray) -> None:
    if cubic:
        r2, r3 = r * r, r * r * r
        w[0], w[1] = 0.5 * (-r + 2 * r2 - r3), 0.5 * (2 - 5 * r2 + 3 * r3)
        w[2], w[3] = 0.5 * (r + 4 * r2 - 3 * r3), 0.5 * (-r2 + r3)
        dw[0], dw[1] = 0.5 * (-1 + 4 * r - 3 * r2), 0.5 * (-10 * r + 9 * r2)
        dw[2], dw[3] = 0.5 * (1 + 8 * r - 9 * r2), 0.5 * (-2 * r + 3 * r2)
    else:
        w[0], w[1] = 1 - r, r
        dw[0], dw[1] = -1.0, 1.0


@njit(cache=True)
def sample_stack_kernel(images: np.ndarray, which: np.ndarray, u: np.ndarray, v: np.ndarray,
                        cubic: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """images (a stack ·×H×W), row p of the array positions u (col), v (row) (P×K) in image
    ``which[p]``: value, gradient (P×K×2), q²."""
    P, K = u.shape
    h, wd = images.shape[1], images.shape[2]
    S = 4 if cubic else 2
    lo = 1 if cubic else 0
    value = np.empty((P, K))
    grad = np.empty((P, K, 2))
    q2 = np.empty((P, K))
    wu, dwu = np.empty(S), np.empty(S)
    wv, dwv = np.empty(S), np.empty(S)
    cols, rows = np.empty(S, np.int64), np.empty(S, np.int64)
    for p in range(P):
        img = images[which[p]]
        for k in range(K):
            x, y = u[p, k], v[p, k]
            fx, fy = np.floor(x), np.floor(y)
            _weights(x - fx, cubic, wu, dwu)
            _weights(y - fy, cubic, wv, dwv)
            # (bounded before the integer conversion: far points stay finite, as in numpy)
            ix = int(min(max(fx, -8.0), wd + 8.0)) if fx == fx else 0
            iy = int(min(max(fy, -8.0), h + 8.0)) if fy == fy else 0
            for s in range(S):
                cols[s] = min(max(ix - lo + s, 0), wd - 1)
                rows[s] = min(max(iy - lo + s, 0), h - 1)
            val = 0.0
            gx = 0.0
            gy = 0.0
            for a in range(S):
                along = 0.0
                along_d = 0.0
                row = rows[a]
                for b in range(S):
                    g = img[row, cols[b]]
                    along += g * wu[b]
                    along_d += g * dwu[b]
                val += along * wv[a]
                gx += along_d * wv[a]
                gy += along * dwv[a]
            qx = 0.0
            qy = 0.0
            for s in range(S):
                qx += wu[s] * wu[s]
                qy += wv[s] * wv[s]
            value[p, k] = val
            grad[p, k, 0] = gx
            grad[p, k, 1] = gy
            q2[p, k] = qx * qy
    return value, grad, q2


def sample_stack(images: np.ndarray, points: np.ndarray, kind: str,
                 which: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``patches.sample`` of a stack (images ·×H×W, points P×K×2 in patch coordinates, row p in
    image ``which[p]``, default p): value (P×K), gradient (P×K×2) and q² (P×K)."""
    cx, cy = centre(images.shape[1:])
    if which is None:
        which = np.arange(len(points))
    return sample_stack_kernel(np.ascontiguousarray(images, dtype=float),
                               np.asarray(which, dtype=np.int64),
                               np.ascontiguousarray(points[..., 0] + cx),
                               np.ascontiguousarray(points[..., 1] + cy), kind == "bicubic")


def warm_up() -> None:
    """Compile (or load from numba's cache) both variants of the kernel."""
    g = np.zeros((1, 5, 5))
    pts = np.zeros((1, 1, 2))
    for kind in ("bilinear", "bicubic"):
        sample_stack(g, pts, kind)

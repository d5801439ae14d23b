"""Compiled (numba) kernels of the batched least squares matching (``lsm_batch``).

``sample_stack``: the interpolation of ``patches.sample`` for a whole stack of patches in one
pass: value, gradient and noise variance factor q² = Σ w_s² at every point, without the K×S²
index and weight arrays. Same kernels as ``patches.kernel_1d`` (bilinear (27.212); Keys
a = −½ cubic convolution (27.243)–(27.246) with its exact derivative), same border rule
(support pixels outside the image clipped to the nearest one), the same sums up to rounding.

``normal_equations``: one iteration's sums of ``lsm_batch._Stack.evaluate`` for every pair
without forming the P×N×U Jacobians: per pixel of the overlap the residual, the rows of J_s
(smoothed gradients of patch 1) and J_n (interpolated gradients of patch 2) and the weight,
accumulated into J_nᵀWJ_n, J_sᵀWJ_s, J_sᵀWJ_n, J_sᵀWe, J_nᵀWe, eᵀWe and ΣW (Förstner's
lecture notes, ch. 28, the asymmetric model with the estimating equation)."""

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
def _point(img: np.ndarray, x: float, y: float, cubic: bool, wu: np.ndarray, dwu: np.ndarray,
           wv: np.ndarray, dwv: np.ndarray) -> tuple[float, float, float, float]:
    """Value, d/dx, d/dy and q² of the interpolant of ``img`` at array position (x, y)."""
    h, wd = img.shape
    S = 4 if cubic else 2
    lo = 1 if cubic else 0
    fx, fy = np.floor(x), np.floor(y)
    _weights(x - fx, cubic, wu, dwu)
    _weights(y - fy, cubic, wv, dwv)
    # (bounded before the integer conversion: far points stay finite, as in numpy)
    ix = int(min(max(fx, -8.0), wd + 8.0)) if fx == fx else 0
    iy = int(min(max(fy, -8.0), h + 8.0)) if fy == fy else 0
    val = 0.0
    gx = 0.0
    gy = 0.0
    for a in range(S):
        row = min(max(iy - lo + a, 0), h - 1)
        along = 0.0
        along_d = 0.0
        for b in range(S):
            g = img[row, min(max(ix - lo + b, 0), wd - 1)]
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
    return val, gx, gy, qx * qy


@njit(cache=True)
def sample_stack_kernel(images: np.ndarray, which: np.ndarray, u: np.ndarray, v: np.ndarray,
                        cubic: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """images (a stack ·×H×W), row p of the array positions u (col), v (row) (P×K) in image
    ``which[p]``: value, gradient (P×K×2), q²."""
    P, K = u.shape
    value = np.empty((P, K))
    grad = np.empty((P, K, 2))
    q2 = np.empty((P, K))
    wu, dwu, wv, dwv = np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    for p in range(P):
        img = images[which[p]]
        for k in range(K):
            val, gx, gy, q = _point(img, u[p, k], v[p, k], cubic, wu, dwu, wv, dwv)
            value[p, k] = val
            grad[p, k, 0] = gx
            grad[p, k, 1] = gy
            q2[p, k] = q
    return value, grad, q2


@njit(cache=True)
def _rows(kind: int, radiometric: bool, gx: float, gy: float, x: float, y: float,
          m0x: float, m0y: float, v1: float, out: np.ndarray) -> None:
    """A row of J: shift (gx, gy), shift_scale (gx, gy, g·M0x), affine (gx x, gy x, gx y,
    gy y, gx, gy), then (−g₁, −1) with radiometry (``lsm_batch._Stack._geometric``)."""
    if kind == 2:
        out[0], out[1], out[2], out[3], out[4], out[5] = gx * x, gy * x, gx * y, gy * y, gx, gy
        k = 6
    else:
        out[0], out[1] = gx, gy
        k = 2
        if kind == 1:
            out[2] = gx * m0x + gy * m0y
            k = 3
    if radiometric:
        out[k], out[k + 1] = -v1, -1.0


@njit(cache=True)
def normal_equations(G1: np.ndarray, smooth1: np.ndarray, G2: np.ndarray, X: np.ndarray,
                     M0x: np.ndarray, which: np.ndarray, M: np.ndarray, c: np.ndarray,
                     al1: np.ndarray, beta: np.ndarray, frozen: np.ndarray, s1: float,
                     s2: float, kind: int, radiometric: bool, cubic: bool, aware: bool,
                     u: int, inside_lo: int, inside_hi: int, tol: float):
    """For the pairs ``which`` (patch 1 flattened P×N, its smoothed gradient P×N×2, patch 2
    P×H×W, grid X N×2, M0 x P×N×2 (shift_scale), the transformations M (Q×2×2), c (Q×2),
    contrast, brightness, overlap mask ``frozen`` Q×N): Nn, Ns, B (Q×U×U), gs, gn (Q×U),
    omega, wsum (Q), valid, unfrozen (Q×N), n (Q). ``inside``: ``patches.inside``."""
    Q = len(which)
    N = X.shape[0]
    h, wd = G2.shape[1], G2.shape[2]
    cx, cy = (wd - 1) / 2.0, (h - 1) / 2.0
    Nn = np.zeros((Q, u, u))
    Ns = np.zeros((Q, u, u))
    B = np.zeros((Q, u, u))
    gs = np.zeros((Q, u))
    gn = np.zeros((Q, u))
    omega = np.zeros(Q)
    wsum = np.zeros(Q)
    n = np.zeros(Q, np.int64)
    valid = np.zeros((Q, N), np.bool_)
    unfrozen = np.zeros((Q, N), np.bool_)
    wu, dwu, wv, dwv = np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    js, jn = np.empty(u), np.empty(u)
    for q in range(Q):
        p = which[q]
        img = G2[p]
        m00, m01, m10, m11 = M[q, 0, 0], M[q, 0, 1], M[q, 1, 0], M[q, 1, 1]
        det = m00 * m11 - m01 * m10
        i00, i01, i10, i11 = m11 / det, -m01 / det, -m10 / det, m00 / det
        a, bb = al1[q], beta[q]
        s1a = a * a * s1 * s1
        Ls, Ln, Lb = np.zeros((u, u)), np.zeros((u, u)), np.zeros((u, u))
        ls, ln = np.zeros(u), np.zeros(u)
        om = 0.0
        ws = 0.0
        for i in range(N):
            x, y = X[i, 0], X[i, 1]
            px = x * m00 + y * m01 + c[q, 0] + cx
            py = x * m10 + y * m11 + c[q, 1] + cy
            ins = (np.floor(px + tol) - inside_lo >= 0) and (np.floor(px - tol) + inside_hi
                                                             <= wd - 1) \
                and (np.floor(py + tol) - inside_lo >= 0) and (np.floor(py - tol) + inside_hi
                                                               <= h - 1)
            unfrozen[q, i] = ins
            if not (ins and frozen[q, i]):
                continue
            valid[q, i] = True
            n[q] += 1
            v2, g2x, g2y, q2 = _point(img, px, py, cubic, wu, dwu, wv, dwv)
            v1 = G1[p, i]
            sx, sy = smooth1[p, i, 0], smooth1[p, i, 1]
            g1x = a * (sx * i00 + sy * i10)
            g1y = a * (sx * i01 + sy * i11)
            e = v2 - a * v1 - bb
            m0x, m0y = (M0x[p, i, 0], M0x[p, i, 1]) if kind == 1 else (0.0, 0.0)
            _rows(kind, radiometric, g1x, g1y, x, y, m0x, m0y, v1, js)
            _rows(kind, radiometric, g2x, g2y, x, y, m0x, m0y, v1, jn)
            var = s2 * s2 * q2 + s1a if aware else s2 * s2 + s1a
            w = 1.0 / var
            om += w * e * e
            ws += w
            for r in range(u):
                wjs, wjn = w * js[r], w * jn[r]
                ls[r] += wjs * e
                ln[r] += wjn * e
                for t in range(r, u):
                    Ls[r, t] += wjs * js[t]
                    Ln[r, t] += wjn * jn[t]
                for t in range(u):
                    Lb[r, t] += wjs * jn[t]
        omega[q], wsum[q] = om, ws
        for r in range(u):
            gs[q, r], gn[q, r] = ls[r], ln[r]
            for t in range(u):
                B[q, r, t] = Lb[r, t]
            for t in range(r, u):
                Ns[q, r, t] = Ns[q, t, r] = Ls[r, t]
                Nn[q, r, t] = Nn[q, t, r] = Ln[r, t]
    return Nn, Ns, B, gs, gn, omega, wsum, valid, unfrozen, n


@njit(cache=True)
def interpolation_gram(shape: tuple[int, int], u: np.ndarray, v: np.ndarray, W: np.ndarray,
                       rows: np.ndarray, cubic: bool) -> np.ndarray:
    """Σ_pixels B_pᵀ B_p per pair with B_p = Φ_pᵀ X_p (npix×C): Φ_p the interpolation matrix
    of pair p's K points at array positions u, v (P×K) in an image of ``shape``, X_p
    (``rows``, P×K×C) its rows; points of weight W = 0 are skipped (their rows are zero).
    The propagation of the noise of patch 2 through the interpolation (seed (27.223))."""
    h, wd = shape
    P, K, C = rows.shape
    S = 4 if cubic else 2
    lo = 1 if cubic else 0
    out = np.zeros((P, C, C))
    buf = np.zeros((h * wd, C))
    used = np.zeros(h * wd, np.bool_)
    wu, dwu, wv, dwv = np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    for p in range(P):
        buf[:] = 0.0
        used[:] = False
        for k in range(K):
            if W[p, k] == 0.0:
                continue
            x, y = u[p, k], v[p, k]
            fx, fy = np.floor(x), np.floor(y)
            _weights(x - fx, cubic, wu, dwu)
            _weights(y - fy, cubic, wv, dwv)
            ix = int(min(max(fx, -8.0), wd + 8.0)) if fx == fx else 0
            iy = int(min(max(fy, -8.0), h + 8.0)) if fy == fy else 0
            for a in range(S):
                row = min(max(iy - lo + a, 0), h - 1)
                for b in range(S):
                    pix = row * wd + min(max(ix - lo + b, 0), wd - 1)
                    wt = wv[a] * wu[b]
                    used[pix] = True
                    for c in range(C):
                        buf[pix, c] += wt * rows[p, k, c]
        for pix in range(h * wd):
            if not used[pix]:
                continue
            for r in range(C):
                br = buf[pix, r]
                for c in range(r, C):
                    out[p, r, c] += br * buf[pix, c]
        for r in range(C):
            for c in range(r):
                out[p, r, c] = out[p, c, r]
    return out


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
    """Compile (or load from numba's cache) the kernels (one signature each: the flags are
    run-time arguments)."""
    g = np.zeros((1, 5, 5))
    pts = np.zeros((1, 1, 2))
    for kind in ("bilinear", "bicubic"):
        sample_stack(g, pts, kind)
    interpolation_gram((5, 5), np.zeros((1, 1)), np.zeros((1, 1)), np.ones((1, 1)),
                       np.zeros((1, 1, 2)), True)
    X = np.zeros((1, 2))
    normal_equations(np.zeros((1, 1)), np.zeros((1, 1, 2)), g, X, np.zeros((1, 1, 2)),
                     np.zeros(1, np.int64), np.eye(2)[None], np.zeros((1, 2)), np.ones(1),
                     np.zeros(1), np.ones((1, 1), bool), 1.0, 1.0, 2, True, True, True, 8,
                     1, 2, 1e-6)

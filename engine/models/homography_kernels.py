"""Compiled (numba) per-pair kernels of the fixed-source homography fit
(``engine.models.homography_fit``): the contradictions and the whitened design of one
linearisation, Ω*(x), and the g_xx part of the second-order bias, in one pass over the pairs.

Per pair i with p̃_i = [s₁ (s_i − m_s), 1] and w = H̄ p̃_i (H̄ the 3×3 of the unit vector h):
T'_i = π(w)/s₂, c_i = t'_i − T'_i and A_i = ∂T'_i/∂δ with rows
(p̃ᵀ J_a − π_a(w) p̃ᵀ J_3) / (w₃ s₂), J_j rows 3j…3j+2 of the tangent basis J of h;
L_i⁻¹ whitens with the Cholesky factor [[l00, 0], [l10, l11]] of Σ_t,i."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _row(Ph: np.ndarray, i: int, h: np.ndarray, J: np.ndarray, s2: float,
         A: np.ndarray) -> tuple[float, float]:
    """π(w)/s₂ of pair i and its 2×k design rows A (written in place)."""
    k = J.shape[1]
    p0, p1, p2 = Ph[i, 0], Ph[i, 1], Ph[i, 2]
    w0 = h[0] * p0 + h[1] * p1 + h[2] * p2
    w1 = h[3] * p0 + h[4] * p1 + h[5] * p2
    w2 = h[6] * p0 + h[7] * p1 + h[8] * p2
    q0, q1 = w0 / w2, w1 / w2
    ws = w2 * s2
    for u in range(k):
        g0 = p0 * J[0, u] + p1 * J[1, u] + p2 * J[2, u]
        g1 = p0 * J[3, u] + p1 * J[4, u] + p2 * J[5, u]
        g2 = p0 * J[6, u] + p1 * J[7, u] + p2 * J[8, u]
        A[0, u] = (g0 - q0 * g2) / ws
        A[1, u] = (g1 - q1 * g2) / ws
    return q0 / s2, q1 / s2


@njit(cache=True)
def linearise(Ph: np.ndarray, Tc: np.ndarray, h: np.ndarray, J: np.ndarray, s2: float,
              l00: np.ndarray, l10: np.ndarray, l11: np.ndarray, c: np.ndarray,
              A: np.ndarray, Xw: np.ndarray, cw: np.ndarray) -> None:
    """c (n×2), A (n×2×k), the whitened design Xw (2n×k) and contradictions cw (2n), in
    place."""
    n, k = Ph.shape[0], J.shape[1]
    for i in range(n):
        f0, f1 = _row(Ph, i, h, J, s2, A[i])
        c0 = Tc[i, 0] - f0
        c1 = Tc[i, 1] - f1
        c[i, 0], c[i, 1] = c0, c1
        a, b, d = l00[i], l10[i], l11[i]
        y0 = c0 / a
        cw[2 * i] = y0
        cw[2 * i + 1] = (c1 - b * y0) / d
        for u in range(k):
            z0 = A[i, 0, u] / a
            Xw[2 * i, u] = z0
            Xw[2 * i + 1, u] = (A[i, 1, u] - b * z0) / d


@njit(cache=True)
def merit(Ph: np.ndarray, Tc: np.ndarray, h: np.ndarray, s2: float, w00: np.ndarray,
          w01: np.ndarray, w11: np.ndarray, c: np.ndarray) -> float:
    """The contradictions c (n×2, in place) at h and Ω* = Σ cᵀ Σ_t⁻¹ c."""
    omega = 0.0
    for i in range(Ph.shape[0]):
        p0, p1, p2 = Ph[i, 0], Ph[i, 1], Ph[i, 2]
        w0 = h[0] * p0 + h[1] * p1 + h[2] * p2
        w1 = h[3] * p0 + h[4] * p1 + h[5] * p2
        w2 = h[6] * p0 + h[7] * p1 + h[8] * p2
        c0 = Tc[i, 0] - w0 / w2 / s2
        c1 = Tc[i, 1] - w1 / w2 / s2
        c[i, 0], c[i, 1] = c0, c1
        omega += c0 * (w00[i] * c0 + w01[i] * c1) + c1 * (w01[i] * c0 + w11[i] * c1)
    return omega


@njit(cache=True)
def tangent_basis(x: np.ndarray) -> np.ndarray:
    """``engine.manifolds.tangent_basis``: the Householder basis of x⊥ (n×(n−1))."""
    dim = x.size
    k = 0
    for j in range(dim):
        if abs(x[j]) > abs(x[k]):
            k = j
    s = 1.0 if x[k] >= 0 else -1.0
    u = x.copy()
    u[k] += s
    uu = 0.0
    for j in range(dim):
        uu += u[j] * u[j]
    out = np.empty((dim, dim - 1))
    for r in range(dim):
        col = 0
        for j in range(dim):
            if j == k:
                continue
            out[r, col] = (1.0 if r == j else 0.0) - 2.0 * u[r] * u[j] / uu
            col += 1
    return out


@njit(cache=True)
def bias_rhs(Ph: np.ndarray, x: np.ndarray, J: np.ndarray, hx: np.ndarray, Cxx: np.ndarray,
             s2: float, MA: np.ndarray) -> np.ndarray:
    """Σ_i (Σ_t,i⁻¹ A_i)ᵀ r_i with r_i = −½ Σ_uv (∂A_i/∂δ)[·, u, v] Σ_δδ[u, v], ∂A/∂δ_m by
    central differences at N(x ± h_m J_m) (their own tangent bases)."""
    n, k = Ph.shape[0], J.shape[1]
    r = np.zeros((n, 2))
    Ahi = np.empty((2, k))
    Alo = np.empty((2, k))
    yh = np.empty(x.size)
    yl = np.empty(x.size)
    for m in range(k):
        nh, nl = 0.0, 0.0
        for j in range(x.size):
            yh[j] = x[j] + hx[m] * J[j, m]
            yl[j] = x[j] - hx[m] * J[j, m]
            nh += yh[j] * yh[j]
            nl += yl[j] * yl[j]
        hi = yh / np.sqrt(nh)
        lo = yl / np.sqrt(nl)
        Jhi, Jlo = tangent_basis(hi), tangent_basis(lo)
        scale = -0.5 / (2.0 * hx[m])
        for i in range(n):
            _row(Ph, i, hi, Jhi, s2, Ahi)
            _row(Ph, i, lo, Jlo, s2, Alo)
            for a in range(2):
                acc = 0.0
                for u in range(k):
                    acc += (Ahi[a, u] - Alo[a, u]) * Cxx[u, m]
                r[i, a] += scale * acc
    rhs = np.zeros(k)
    for i in range(n):
        for u in range(k):
            rhs[u] += MA[i, 0, u] * r[i, 0] + MA[i, 1, u] * r[i, 1]
    return rhs


@njit(cache=True)
def gauss_newton_step(Xw: np.ndarray, cw: np.ndarray, dx: np.ndarray,
                      var: np.ndarray) -> float:
    """The least-squares step of one iteration as ``engine.linalg.LeastSquaresFactor`` takes
    it: columns of Xw scaled to unit norm D, Householder QR of [Xw D⁻¹ | cw], Δx = D⁻¹ R⁻¹ Qᵀcw
    and the variances diag N⁻¹ = rows of D⁻¹ R⁻¹ squared (``dx``, ``var`` in place). Returns
    the rank estimate U·κ₁(R) (∞ for a zero column); the caller leaves above 1e-3 / RANK_RTOL."""
    m, k = Xw.shape
    W = np.empty((m, k + 1))
    norms = np.empty(k)
    for j in range(k):
        acc = 0.0
        for i in range(m):
            acc += Xw[i, j] * Xw[i, j]
        norms[j] = np.sqrt(acc)
        if norms[j] == 0.0:
            return np.inf
    for i in range(m):
        for j in range(k):
            W[i, j] = Xw[i, j] / norms[j]
        W[i, k] = cw[i]
    for j in range(k):                             # Householder reflections, column j
        alpha = 0.0
        for i in range(j, m):
            alpha += W[i, j] * W[i, j]
        alpha = np.sqrt(alpha)
        if alpha == 0.0:
            return np.inf
        if W[j, j] > 0:
            alpha = -alpha
        v0 = W[j, j] - alpha
        vv = v0 * v0
        for i in range(j + 1, m):
            vv += W[i, j] * W[i, j]
        W[j, j] = v0
        for c in range(j + 1, k + 1):
            acc = 0.0
            for i in range(j, m):
                acc += W[i, j] * W[i, c]
            f = 2.0 * acc / vv
            for i in range(j, m):
                W[i, c] -= f * W[i, j]
        W[j, j] = alpha
    Rinv = np.zeros((k, k))                        # R⁻¹ by back substitution
    for j in range(k):
        Rinv[j, j] = 1.0 / W[j, j]
        for i in range(j - 1, -1, -1):
            acc = 0.0
            for q in range(i + 1, j + 1):
                acc += W[i, q] * Rinv[q, j]
            Rinv[i, j] = -acc / W[i, i]
    n1, n2 = 0.0, 0.0
    for j in range(k):
        a, b = 0.0, 0.0
        for i in range(j + 1):
            a += abs(W[i, j])
            b += abs(Rinv[i, j])
        n1, n2 = max(n1, a), max(n2, b)
    for i in range(k):
        acc, sq = 0.0, 0.0
        for j in range(i, k):
            acc += Rinv[i, j] * W[j, k]
            sq += Rinv[i, j] * Rinv[i, j]
        dx[i] = acc / norms[i]
        var[i] = sq / (norms[i] * norms[i])
    return k * n1 * n2


@njit(cache=True)
def linearised_update(c: np.ndarray, A: np.ndarray, dx: np.ndarray, w00: np.ndarray,
                      w01: np.ndarray, w11: np.ndarray, T: np.ndarray,
                      Y: np.ndarray) -> float:
    """u = c − A Δx per pair, the fitted targets of the linearised step Y = t − u (in place)
    and Ω = Σ uᵀ Σ_t⁻¹ u."""
    omega = 0.0
    for i in range(c.shape[0]):
        u0, u1 = c[i, 0], c[i, 1]
        for j in range(dx.size):
            u0 -= A[i, 0, j] * dx[j]
            u1 -= A[i, 1, j] * dx[j]
        Y[i, 0], Y[i, 1] = T[i, 0] - u0, T[i, 1] - u1
        omega += u0 * (w00[i] * u0 + w01[i] * u1) + u1 * (w01[i] * u0 + w11[i] * u1)
    return omega


@njit(cache=True)
def step_measures(x: np.ndarray, J: np.ndarray, dx: np.ndarray, var: np.ndarray,
                  omega: float, redundancy: int, Y_new: np.ndarray, Y: np.ndarray,
                  sd: np.ndarray) -> tuple[float, bool, float, bool]:
    """The convergence measures of ``GaussHelmertIteration.step``: max |Δx| / σ and max |ΔY| /
    σ_t in empirical standard deviations (σ̂0 = √(Ω / max(R, 1)) times the theoretical ones:
    invariant to a common scale of the σs), whether Δx is at the rounding level of x and
    whether ΔY is at the rounding level of Y (NaN propagates). The caller hands Ω at its
    rounding level (exact data) to the general iteration, which floors σ̂0 there."""
    eps = 2.220446049250313e-16
    f = np.sqrt(omega / max(redundancy, 1))
    ratio_x, rounding, nan = 0.0, True, False
    for j in range(dx.size):
        sig = np.sqrt(var[j]) * f
        r = abs(dx[j]) / (sig if sig > 0 else 1.0)
        nan = nan or r != r
        ratio_x = max(ratio_x, r)
        mag = 0.0
        for q in range(x.size):
            mag += abs(x[q]) * abs(J[q, j])
        rounding = rounding and abs(dx[j]) <= 1e3 * eps * max(mag, 1.0)
    ratio_y, y_rounding = 0.0, True
    for i in range(Y.shape[0]):
        for a in range(2):
            ch = abs(Y_new[i, a] - Y[i, a])
            r = ch / (sd[i, a] * f)
            nan = nan or r != r
            ratio_y = max(ratio_y, r)
            y_rounding = y_rounding and ch <= 1e3 * eps * max(abs(Y_new[i, a]), 1.0)
    if nan:
        return np.nan, False, np.nan, False
    return ratio_x, rounding, ratio_y, y_rounding


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels (one signature each)."""
    n, k = 4, 8
    Ph = np.ones((n, 3))
    h = np.eye(3).ravel() / np.sqrt(3.0)
    J = tangent_basis(h)
    one = np.ones(n)
    c = np.empty((n, 2))
    linearise(Ph, np.zeros((n, 2)), h, J, 1.0, one, one * 0.0, one, c, np.empty((n, 2, k)),
              np.empty((2 * n, k)), np.empty(2 * n))
    merit(Ph, np.zeros((n, 2)), h, 1.0, one, one * 0.0, one, c)
    bias_rhs(Ph, h, J, np.full(k, 1e-6), np.eye(k), 1.0, np.zeros((n, 2, k)))
    gauss_newton_step(np.eye(2 * n, k), np.ones(2 * n), np.empty(k), np.empty(k))
    Y = np.zeros((n, 2))
    linearised_update(c, np.zeros((n, 2, k)), np.zeros(k), one, one * 0.0, one, Y, Y.copy())
    step_measures(h, J, np.zeros(k), np.ones(k), 1.0, 1, Y, Y.copy(), np.ones((n, 2)))

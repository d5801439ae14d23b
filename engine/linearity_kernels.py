"""Compiled (numba) kernel of the Gauss–Helmert second-order bias (``linearity._gauss_helmert``):
the per-group part of the right-hand side, in one pass over the groups without the I×(k+d)×
(k+d) temporaries of the batched form.

Per group i (c constraints, k tangent parameters, d observations; A = ∂g/∂x, B = ∂g/∂y,
M = (B Σ Bᵀ)⁻¹, C_xx the parameters' covariance), from the first-order responses of δx, δλ and
δỹ to the noise e of the group (the linearisation of the estimating equations, see
``engine.linearity``): Cov(δx, e) = −C_xx Aᵀ M B Σ, δλ = M [A B] [δx; e],
δỹ = −Σ Bᵀ δλ + e, the joint covariance Z of z = [δx; e], and from it the expectations of the
second-order terms of g (g_xx, g_xy, g_yy); the bias is C_xx Σ_i rhs_i."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def bias_rhs(A: np.ndarray, B: np.ndarray, M: np.ndarray, S: np.ndarray, gxx: np.ndarray,
             gxy: np.ndarray, gyy: np.ndarray, Cxx: np.ndarray) -> np.ndarray:
    """Σ_i (r2 − Aᵀ M (B Σ r1 − r3)) over the groups: A (I×c×k), B (I×c×d), M (I×c×c),
    S = Σ (I×d×d), the second derivatives gxx (I×c×k×k), gxy (I×c×k×d), gyy (I×c×d×d) (gxx
    and gyy symmetrised here) and C_xx (k×k)."""
    n_pts, c, k = A.shape
    d = B.shape[2]
    n = k + d
    rhs = np.zeros(k)
    Tl = np.empty((c, n))        # δλ = Tl z
    Ty = np.empty((d, n))        # δỹ = Ty z
    Z = np.empty((n, n))         # Cov(z)
    G = np.empty((k, d))         # Aᵀ M B
    P = np.empty((k, d))
    ZTy = np.empty((n, d))
    Cyy = np.empty((d, d))
    Clx = np.empty((c, k))
    Cly = np.empty((c, d))
    SBt = np.empty((d, c))
    r1 = np.empty(d)
    r3 = np.empty(c)
    t = np.empty(c)
    for i in range(n_pts):
        Ai, Bi, Mi, Si = A[i], B[i], M[i], S[i]
        for a in range(c):
            for u in range(k):
                acc = 0.0
                for b in range(c):
                    acc += Mi[a, b] * Ai[b, u]
                Tl[a, u] = acc
            for e in range(d):
                acc = 0.0
                for b in range(c):
                    acc += Mi[a, b] * Bi[b, e]
                Tl[a, k + e] = acc
        for u in range(k):
            for e in range(d):
                acc = 0.0
                for a in range(c):
                    acc += Ai[a, u] * Tl[a, k + e]
                G[u, e] = acc
        for u in range(k):
            for e in range(d):
                acc = 0.0
                for v in range(k):
                    acc -= Cxx[u, v] * G[v, e]
                P[u, e] = acc
        # Z = [[Cxx, P Σ], [(P Σ)ᵀ, Σ]]
        for u in range(k):
            for v in range(k):
                Z[u, v] = Cxx[u, v]
            for e in range(d):
                acc = 0.0
                for f in range(d):
                    acc += P[u, f] * Si[f, e]
                Z[u, k + e] = acc
                Z[k + e, u] = acc
        for e in range(d):
            for f in range(d):
                Z[k + e, k + f] = Si[e, f]
        for e in range(d):
            for a in range(c):
                acc = 0.0
                for f in range(d):
                    acc += Si[e, f] * Bi[a, f]
                SBt[e, a] = acc
        for e in range(d):
            for m in range(n):
                acc = 0.0
                for a in range(c):
                    acc -= SBt[e, a] * Tl[a, m]
                Ty[e, m] = acc
            Ty[e, k + e] += 1.0
        for m in range(n):
            for e in range(d):
                acc = 0.0
                for q in range(n):
                    acc += Z[m, q] * Ty[e, q]
                ZTy[m, e] = acc
        for e in range(d):
            for f in range(d):
                acc = 0.0
                for m in range(n):
                    acc += Ty[e, m] * ZTy[m, f]
                Cyy[e, f] = acc
        for a in range(c):
            for u in range(k):
                acc = 0.0
                for m in range(n):
                    acc += Tl[a, m] * Z[m, u]
                Clx[a, u] = acc
            for e in range(d):
                acc = 0.0
                for m in range(n):
                    acc += Tl[a, m] * ZTy[m, e]
                Cly[a, e] = acc
        # r = −½ s: s3 (per constraint), s1 (per observation), s2 (per parameter)
        for a in range(c):
            acc = 0.0
            for u in range(k):
                for v in range(k):
                    acc += 0.5 * (gxx[i, a, u, v] + gxx[i, a, v, u]) * Cxx[u, v]
                for e in range(d):
                    acc += 2.0 * gxy[i, a, u, e] * ZTy[u, e]
            for e in range(d):
                for f in range(d):
                    acc += 0.5 * (gyy[i, a, e, f] + gyy[i, a, f, e]) * Cyy[e, f]
            r3[a] = -0.5 * acc
        for e in range(d):
            acc = 0.0
            for a in range(c):
                for u in range(k):
                    acc += gxy[i, a, u, e] * Clx[a, u]
                for f in range(d):
                    acc += 0.5 * (gyy[i, a, e, f] + gyy[i, a, f, e]) * Cly[a, f]
            r1[e] = -acc
        for u in range(k):
            acc = 0.0
            for a in range(c):
                for v in range(k):
                    acc += 0.5 * (gxx[i, a, u, v] + gxx[i, a, v, u]) * Clx[a, v]
                for e in range(d):
                    acc += gxy[i, a, u, e] * Cly[a, e]
            rhs[u] -= acc                                   # r2 = −½ s2
        # − Aᵀ M (B Σ r1 − r3)
        for a in range(c):
            acc = 0.0
            for e in range(d):
                acc += SBt[e, a] * r1[e]                    # Σ symmetric: (B Σ r1)_a
            t[a] = acc - r3[a]
        for u in range(k):
            acc = 0.0
            for a in range(c):
                acc += Tl[a, u] * t[a]                      # (M A)ᵀ t, M symmetric
            rhs[u] -= acc
    return rhs


@njit(cache=True)
def bias_rhs_scalar(A: np.ndarray, B: np.ndarray, M: np.ndarray, S: np.ndarray,
                    gxx: np.ndarray, gxy: np.ndarray, gyy: np.ndarray,
                    Cxx: np.ndarray) -> np.ndarray:
    """``bias_rhs`` for one constraint per group (c = 1, the same arguments), with the
    products written out: with a = A_i, b = B_i, m = M_i, s_b = Σ b, δλ = Tl z, Tl = m [a; b],
    the joint covariance Z = [[C_xx, −m C_xx a s_bᵀ], [·ᵀ, Σ]] enters only through ζ = Z Tl and
    q = Tlᵀ ζ: Cov(z, δỹ_e) = Z_{·,k+e} − s_b,e ζ, Cov(δλ, δx) = ζ_x,
    Cov(δλ, δỹ) = ζ_y − q s_b, Cov(δỹ) = Σ − s_b ζ_yᵀ − ζ_y s_bᵀ + q s_b s_bᵀ."""
    n_pts, _, k = A.shape
    d = B.shape[2]
    rhs = np.zeros(k)
    ca = np.empty(k)
    sb = np.empty(d)
    zx = np.empty(k)
    zy = np.empty(d)
    cly = np.empty(d)
    for i in range(n_pts):
        m = M[i, 0, 0]
        for u in range(k):
            acc = 0.0
            for v in range(k):
                acc += Cxx[u, v] * A[i, 0, v]
            ca[u] = acc
        beta = 0.0
        for e in range(d):
            acc = 0.0
            for f in range(d):
                acc += S[i, e, f] * B[i, 0, f]
            sb[e] = acc
            beta += acc * B[i, 0, e]
        # ζ = Z Tl: ζ_x = m C_xx a − m² (b·Σb) C_xx a, ζ_y = −m² (a·C_xx a) s_b + m Σ b
        aca = 0.0
        for u in range(k):
            aca += A[i, 0, u] * ca[u]
        for u in range(k):
            zx[u] = m * ca[u] - m * m * beta * ca[u]
        for e in range(d):
            zy[e] = -m * m * aca * sb[e] + m * sb[e]
        q = 0.0
        for u in range(k):
            q += m * A[i, 0, u] * zx[u]
        for e in range(d):
            q += m * B[i, 0, e] * zy[e]
        for e in range(d):
            cly[e] = zy[e] - q * sb[e]
        # r3 = −½ (g_xx : C_xx + 2 g_xy : Cov(δx, δỹ) + g_yy : Cov(δỹ))
        acc = 0.0
        for u in range(k):
            for v in range(k):
                acc += 0.5 * (gxx[i, 0, u, v] + gxx[i, 0, v, u]) * Cxx[u, v]
            for e in range(d):
                acc += 2.0 * gxy[i, 0, u, e] * (-m * ca[u] * sb[e] - sb[e] * zx[u])
        for e in range(d):
            for f in range(d):
                cyy = S[i, e, f] - sb[e] * zy[f] - zy[e] * sb[f] + q * sb[e] * sb[f]
                acc += 0.5 * (gyy[i, 0, e, f] + gyy[i, 0, f, e]) * cyy
        r3 = -0.5 * acc
        # t = b Σ r1 − r3 with r1 = −(g_xyᵀ ζ_x + g_yy Cov(δλ, δỹ))
        t = -r3
        for e in range(d):
            acc = 0.0
            for u in range(k):
                acc += gxy[i, 0, u, e] * zx[u]
            for f in range(d):
                acc += 0.5 * (gyy[i, 0, e, f] + gyy[i, 0, f, e]) * cly[f]
            t -= sb[e] * acc
        for u in range(k):
            acc = 0.0
            for v in range(k):
                acc += 0.5 * (gxx[i, 0, u, v] + gxx[i, 0, v, u]) * zx[v]
            for e in range(d):
                acc += gxy[i, 0, u, e] * cly[e]
            rhs[u] -= acc + m * A[i, 0, u] * t
    return rhs


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels (one signature each)."""
    z = np.zeros
    bias_rhs_scalar(z((1, 1, 1)), z((1, 1, 1)), np.ones((1, 1, 1)), np.ones((1, 1, 1)),
                    z((1, 1, 1, 1)), z((1, 1, 1, 1)), z((1, 1, 1, 1)), np.ones((1, 1)))
    bias_rhs(z((1, 1, 1)), z((1, 1, 1)), np.ones((1, 1, 1)), np.ones((1, 1, 1)),
             z((1, 1, 1, 1)), z((1, 1, 1, 1)), z((1, 1, 1, 1)), np.ones((1, 1)))

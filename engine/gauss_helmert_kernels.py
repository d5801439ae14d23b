"""Compiled (numba) passes of the Gauss–Helmert iteration for blocks with one constraint per
group (c = 1: circle, ellipse, …) whose model supplies a compiled evaluation of g, A = ∂g/∂x
and B = ∂g/∂y (``engine.observation_block.ConstraintKernel``): per group the quasi
Gauss–Markov model (Förstner's lecture notes, ch. 7.5, (7.115)), its whitening, the update of
the fitted observations (7.103) and the step-length projection, each in one pass over the
groups instead of a dozen batched numpy calls. The generic path of ``engine.gauss_helmert``
(any c, any model) is the reference; these compute the same numbers to rounding.

With σ_g² = B Σ Bᵀ (a scalar per group), B Σ (1×d), c_g = −(g + B (l − y)):
whitened row A/σ_g, c_g/σ_g; λ = u/σ_g² and y = l + (B Σ)ᵀ λ for u = c_g − A Δx."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def first_non_finite(g: np.ndarray, A: np.ndarray, B: np.ndarray, with_x: bool) -> int:
    """0 when g (I), B (I×d) and, ``with_x``, A (I×k) are finite; else 1, 2 or 3 for the first
    of g, B, A that is not."""
    for i in range(g.shape[0]):
        if not math.isfinite(g[i]):
            return 1
    for i in range(B.shape[0]):
        for e in range(B.shape[1]):
            if not math.isfinite(B[i, e]):
                return 2
    if with_x:
        for i in range(A.shape[0]):
            for j in range(A.shape[1]):
                if not math.isfinite(A[i, j]):
                    return 3
    return 0


@njit(cache=True)
def scalar_contradictions(g: np.ndarray, B: np.ndarray, L: np.ndarray, Y: np.ndarray,
                          S: np.ndarray):
    """c_g (I), σ_g² = B Σ Bᵀ (I) and B Σ (I×d) at the fitted observations Y (I×d) for the
    observations L, constraint values g (I), B = ∂g/∂y (I×d), Σ per group S (I×d×d)."""
    n, d = B.shape
    cg = np.empty(n)
    sgg = np.empty(n)
    BS = np.empty((n, d))
    for i in range(n):
        acc = 0.0
        for e in range(d):
            acc += B[i, e] * (L[i, e] - Y[i, e])
        cg[i] = -(g[i] + acc)
        s = 0.0
        for e in range(d):
            v = 0.0
            for f in range(d):
                v += B[i, f] * S[i, f, e]
            BS[i, e] = v
            s += v * B[i, e]
        sgg[i] = s
    return cg, sgg, BS


@njit(cache=True)
def scalar_whiten(A: np.ndarray, cg: np.ndarray, sgg: np.ndarray):
    """The whitened rows A_i/σ_g (I×k), c_g/σ_g (I) and σ_g (I)."""
    n, k = A.shape
    Xw = np.empty((n, k))
    cw = np.empty(n)
    lg = np.empty(n)
    for i in range(n):
        s = math.sqrt(sgg[i])
        lg[i] = s
        for j in range(k):
            Xw[i, j] = A[i, j] / s
        cw[i] = cg[i] / s
    return Xw, cw, lg


@njit(cache=True)
def scalar_update(cg: np.ndarray, A: np.ndarray, dx: np.ndarray, sgg: np.ndarray,
                  BS: np.ndarray, L: np.ndarray):
    """u = c_g − A Δx (I), the fitted observations l + (B Σ)ᵀ u/σ_g² (I×d) (7.103) and
    Ω = Σ u²/σ_g²."""
    n, k = A.shape
    d = BS.shape[1]
    u = np.empty(n)
    Ynew = np.empty((n, d))
    omega = 0.0
    for i in range(n):
        acc = 0.0
        for j in range(k):
            acc += A[i, j] * dx[j]
        ui = cg[i] - acc
        u[i] = ui
        lam = ui / sgg[i]
        omega += ui * lam
        for e in range(d):
            Ynew[i, e] = L[i, e] + BS[i, e] * lam
    return u, Ynew, omega


@njit(cache=True, error_model="numpy")
def scalar_projection(g: np.ndarray, B: np.ndarray, L: np.ndarray, Y: np.ndarray,
                      S: np.ndarray, sd_safe: np.ndarray, free: np.ndarray):
    """One projection pass with Δx = 0: λ = c_g/σ_g², the new fitted observations
    l + (B Σ)ᵀ λ (I×d), Ω = Σ c_g λ and max |Δy|/σ over the free observations (``free``: σ > 0,
    I×d). Ω is NaN when it and some λ are not finite (the caller shortens the step)."""
    n, d = B.shape
    Ynew = np.empty((n, d))
    omega = 0.0
    change = 0.0
    finite = True
    for i in range(n):
        acc = 0.0
        for e in range(d):
            acc += B[i, e] * (L[i, e] - Y[i, e])
        cgi = -(g[i] + acc)
        s = 0.0
        for e in range(d):
            v = 0.0
            for f in range(d):
                v += B[i, f] * S[i, f, e]
            Ynew[i, e] = v                    # B Σ, overwritten below
            s += v * B[i, e]
        lam = cgi / s
        omega += cgi * lam
        if not math.isfinite(lam):
            finite = False
        for e in range(d):
            y = L[i, e] + Ynew[i, e] * lam
            Ynew[i, e] = y
            if free[i, e]:
                r = abs(y - Y[i, e]) / sd_safe[i, e]
                if r > change:
                    change = r
    if not finite and not math.isfinite(omega):
        omega = np.nan
    return Ynew, omega, change


@njit(cache=True)
def observation_change(Ynew: np.ndarray, Y: np.ndarray, sd_safe: np.ndarray,
                       free: np.ndarray, rounding: float):
    """max |Δy|/σ over the free observations, and whether every |Δy| is at most
    ``rounding``·max(|y_new|, 1) (changes at the observations' own rounding level)."""
    n, d = Y.shape
    change = 0.0
    at_rounding = True
    for i in range(n):
        for e in range(d):
            diff = abs(Ynew[i, e] - Y[i, e])
            if free[i, e]:
                r = diff / sd_safe[i, e]
                if r > change:
                    change = r
            if not diff <= rounding * max(abs(Ynew[i, e]), 1.0):
                at_rounding = False
    return change, at_rounding


@njit(cache=True)
def step_ratio(EF: np.ndarray, dx: np.ndarray, scale: float, magnitude: np.ndarray,
               rounding: float):
    """max |Δx_j|/σ_j with σ_j = ``scale``·‖row j of E F‖ (1 where σ_j = 0), and whether every
    |Δx_j| ≤ ``rounding``·max(magnitude_j, 1) (steps at the parameters' rounding level)."""
    ratio = 0.0
    at_rounding = True
    for j in range(EF.shape[0]):
        acc = 0.0
        for i in range(EF.shape[1]):
            acc += EF[j, i] * EF[j, i]
        sig = math.sqrt(acc) * scale
        r = abs(dx[j]) / (sig if sig > 0 else 1.0)
        if math.isnan(r) or r > ratio:         # NaN propagates, as in np.max
            ratio = r if not math.isnan(ratio) else ratio
        if not abs(dx[j]) <= rounding * max(magnitude[j], 1.0):
            at_rounding = False
    return ratio, at_rounding


def warm_up() -> None:
    """Compile (or load from numba's cache) the passes (one signature each)."""
    g, L, B, S = np.zeros(1), np.ones((1, 2)), np.ones((1, 2)), np.ones((1, 2, 2))
    first_non_finite(g, np.ones((1, 3)), B, True)
    cg, sgg, BS = scalar_contradictions(g, B, L, L, S)
    scalar_whiten(np.ones((1, 3)), cg, sgg)
    scalar_update(cg, np.ones((1, 3)), np.zeros(3), sgg, BS, L)
    free = np.ones((1, 2), dtype=np.bool_)
    scalar_projection(g, B, L, L, S, L, free)
    observation_change(L, L, L, free, 1e-13)
    step_ratio(np.eye(3), np.zeros(3), 1.0, np.ones(3), 1e-13)

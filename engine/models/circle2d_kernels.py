"""Compiled (numba) kernel of the circle constraint (``Circle2D``): per point g = |p − c| − r,
∂g/∂(cx, cy, r) = (−uᵀ, −1) and ∂g/∂p = uᵀ with the unit vector u = (p − c)/|p − c| (u = 0
at p = c), in one pass (the same numbers as the model's batched form); and the second
derivatives for the linearity check: with the projector (I − u uᵀ)/ρ = ∂²ρ/∂p²,
g_pp = g_cc = (I − u uᵀ)/ρ, g_cp = −(I − u uᵀ)/ρ, every derivative involving r zero."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def radial_values(x: np.ndarray, Y: np.ndarray):
    """g (I), ∂g/∂x (I×3) and ∂g/∂p (I×2) at x = (cx, cy, r) for the points Y (I×2)."""
    n = Y.shape[0]
    cx, cy, r = x[0], x[1], x[2]
    g = np.empty(n)
    A = np.empty((n, 3))
    B = np.empty((n, 2))
    for i in range(n):
        d0, d1 = Y[i, 0] - cx, Y[i, 1] - cy
        rho = math.sqrt(d0 * d0 + d1 * d1)
        safe = rho if rho != 0 else 1.0
        u0, u1 = d0 / safe, d1 / safe
        g[i] = rho - r
        A[i, 0], A[i, 1], A[i, 2] = -u0, -u1, -1.0
        B[i, 0], B[i, 1] = u0, u1
    return g, A, B


@njit(cache=True)
def radial_second(x: np.ndarray, Y: np.ndarray):
    """g_xx (I×1×3×3), g_xy (I×1×3×2) and g_yy (I×1×2×2) at x = (cx, cy, r) for the points Y
    (I×2), in the layout of ``engine.linearity_kernels.bias_rhs`` (zero at p = c)."""
    n = Y.shape[0]
    cx, cy = x[0], x[1]
    gxx = np.zeros((n, 1, 3, 3))
    gxy = np.zeros((n, 1, 3, 2))
    gyy = np.empty((n, 1, 2, 2))
    for i in range(n):
        d0, d1 = Y[i, 0] - cx, Y[i, 1] - cy
        rho = math.sqrt(d0 * d0 + d1 * d1)
        if rho == 0:
            gyy[i, 0] = 0.0
            continue
        u0, u1 = d0 / rho, d1 / rho
        p00, p01, p11 = (1 - u0 * u0) / rho, -u0 * u1 / rho, (1 - u1 * u1) / rho
        gyy[i, 0, 0, 0], gyy[i, 0, 0, 1] = p00, p01
        gyy[i, 0, 1, 0], gyy[i, 0, 1, 1] = p01, p11
        gxx[i, 0, 0, 0], gxx[i, 0, 0, 1] = p00, p01
        gxx[i, 0, 1, 0], gxx[i, 0, 1, 1] = p01, p11
        gxy[i, 0, 0, 0], gxy[i, 0, 0, 1] = -p00, -p01
        gxy[i, 0, 1, 0], gxy[i, 0, 1, 1] = -p01, -p11
    return gxx, gxy, gyy


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels (one signature each)."""
    x, Y = np.array([0.0, 0.0, 1.0]), np.ones((1, 2))
    radial_values(x, Y)
    radial_second(x, Y)

"""Compiled (numba) kernel of the circle constraint (``Circle2D``): per point g = |p − c| − r,
∂g/∂(cx, cy, r) = (−uᵀ, −1) and ∂g/∂p = uᵀ with the unit vector u = (p − c)/|p − c| (u = 0
at p = c), in one pass (the same numbers as the model's batched form)."""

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


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernel (one signature)."""
    radial_values(np.array([0.0, 0.0, 1.0]), np.ones((1, 2)))

"""Compiled (numba) kernel of the ellipse constraint (``Ellipse2D``): per point the value and
both gradients in one pass, without the I×2 and 3×I×2 temporaries of the batched form.

With T⁻¹ of the radius matrix T = ρ I + e1 P + e2 Q, w = T⁻¹ d, u = T⁻¹ w (d = p − c),
s = |w|, t = |u|: g = s (s − 1)/t, dg = α ds − β dt with α = (2s − 1)/t, β = g/t;
ds/dp = uᵀ/s, dt/dp = uᵀT⁻¹/t, and for each generator G ∈ {I, P, Q} of T (dT⁻¹ = −T⁻¹ G T⁻¹):
dw = −T⁻¹ G w, du = T⁻¹ dw − T⁻¹ G u (the derivation in ``engine.models.ellipse2d``)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def constraint_and_gradients(x: np.ndarray, Y: np.ndarray):
    """g (I), ∂g/∂p (I×2) and ∂g/∂(ρ, e1, e2) (I×3) at x = (cx, cy, ρ, e1, e2) for the
    points Y (I×2); non-finite where the ellipse degenerates (the solver rejects those)."""
    n = Y.shape[0]
    cx, cy, rho, e1, e2 = x[0], x[1], x[2], x[3], x[4]
    det = rho * rho - e1 * e1 - e2 * e2
    a00, a01, a11 = (rho - e1) / det, -e2 / det, (rho + e1) / det      # T⁻¹ (symmetric)
    b00 = a00 * a00 + a01 * a01                                          # T⁻²
    b01 = a00 * a01 + a01 * a11
    b11 = a01 * a01 + a11 * a11
    g = np.empty(n)
    gp = np.empty((n, 2))
    gT = np.empty((n, 3))
    for i in range(n):
        d0, d1 = Y[i, 0] - cx, Y[i, 1] - cy
        w0, w1 = d0 * a00 + d1 * a01, d0 * a01 + d1 * a11
        u0, u1 = w0 * a00 + w1 * a01, w0 * a01 + w1 * a11
        s = math.sqrt(w0 * w0 + w1 * w1)
        t = math.sqrt(u0 * u0 + u1 * u1)
        gi = s * (s - 1) / t
        alpha, beta = (2 * s - 1) / t, gi / t
        g[i] = gi
        gp[i, 0] = alpha * (u0 / s) - beta * ((u0 * b00 + u1 * b01) / t)
        gp[i, 1] = alpha * (u1 / s) - beta * ((u0 * b01 + u1 * b11) / t)
        for j in range(3):          # G w, G u for G = I, P = diag(1, −1), Q = [[0, 1], [1, 0]]
            if j == 0:
                p0, p1, q0, q1 = w0, w1, u0, u1
            elif j == 1:
                p0, p1, q0, q1 = w0, -w1, u0, -u1
            else:
                p0, p1, q0, q1 = w1, w0, u1, u0
            dw0 = -(p0 * a00 + p1 * a01)
            dw1 = -(p0 * a01 + p1 * a11)
            du0 = (dw0 * a00 + dw1 * a01) - (q0 * a00 + q1 * a01)
            du1 = (dw0 * a01 + dw1 * a11) - (q0 * a01 + q1 * a11)
            gT[i, j] = alpha * ((w0 * dw0 + w1 * dw1) / s) - beta * ((u0 * du0 + u1 * du1) / t)
    return g, gp, gT


@njit(cache=True, error_model="numpy")
def ellipse_values(x: np.ndarray, Y: np.ndarray):
    """g (I), ∂g/∂x (I×5: −∂g/∂p, ∂g/∂(ρ, e1, e2)) and ∂g/∂p (I×2): the model's constraint
    and Jacobians for the Gauss–Helmert kernels (``engine.gauss_helmert_kernels``)."""
    g, gp, gT = constraint_and_gradients(x, Y)
    n = Y.shape[0]
    A = np.empty((n, 5))
    for i in range(n):
        A[i, 0], A[i, 1] = -gp[i, 0], -gp[i, 1]
        A[i, 2], A[i, 3], A[i, 4] = gT[i, 0], gT[i, 1], gT[i, 2]
    return g, A, gp


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels (one signature each)."""
    x, Y = np.array([0.0, 0.0, 2.0, 0.5, 0.1]), np.ones((1, 2))
    constraint_and_gradients(x, Y)
    ellipse_values(x, Y)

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


@njit(cache=True, inline="always")
def _inv_times(a00, a01, a11, z0, z1):
    """T⁻¹ z (T⁻¹ symmetric: a00, a01, a11)."""
    return a00 * z0 + a01 * z1, a01 * z0 + a11 * z1


@njit(cache=True, inline="always")
def _generator_times(j, z0, z1):
    """G_j z for the generators G_0 = I, G_1 = P = diag(1, −1), G_2 = Q = [[0, 1], [1, 0]]."""
    if j == 0:
        return z0, z1
    if j == 1:
        return z0, -z1
    return z1, z0


@njit(cache=True, inline="always")
def _d_inverse_times(a00, a01, a11, j, z0, z1):
    """(∂T⁻¹/∂θ_j) z = −T⁻¹ G_j T⁻¹ z."""
    y0, y1 = _inv_times(a00, a01, a11, z0, z1)
    y0, y1 = _generator_times(j, y0, y1)
    y0, y1 = _inv_times(a00, a01, a11, y0, y1)
    return -y0, -y1


@njit(cache=True, error_model="numpy")
def ellipse_second(x: np.ndarray, Y: np.ndarray):
    """g_xx (I×1×5×5), g_xy (I×1×5×2), g_yy (I×1×2×2) of g = s (s − 1)/t at x = (cx, cy, ρ,
    e1, e2) for the points Y (I×2), in the layout of ``engine.linearity_kernels.bias_rhs``.

    Seven directions v: p (2), c (2), θ = (ρ, e1, e2) (3), with d = p − c (dd = ±e_v) and
    ∂T/∂θ_j = G_j. Then dw = T⁻¹ dd + dT⁻¹ d, du = T⁻¹ dw + dT⁻¹ w, d²T⁻¹ = T⁻¹ G T⁻¹ G' T⁻¹ +
    T⁻¹ G' T⁻¹ G T⁻¹, d²w = dT⁻¹ dd' + dT⁻¹' dd + d²T⁻¹ d, d²u = d²T⁻¹ w + dT⁻¹ dw' +
    dT⁻¹' dw + T⁻¹ d²w; ds = w·dw/s, d²s = (dw·dw' + w·d²w)/s − ds ds'/s (t likewise from u);
    and from g t = s² − s: d²g = (2 ds ds' + (2s − 1) d²s − dg dt' − dg' dt − g d²t)/t."""
    n = Y.shape[0]
    cx, cy, rho, e1, e2 = x[0], x[1], x[2], x[3], x[4]
    det = rho * rho - e1 * e1 - e2 * e2
    a00, a01, a11 = (rho - e1) / det, -e2 / det, (rho + e1) / det      # T⁻¹ (symmetric)
    gxx = np.empty((n, 1, 5, 5))
    gxy = np.empty((n, 1, 5, 2))
    gyy = np.empty((n, 1, 2, 2))
    dd = np.zeros((7, 2))
    dd[0, 0] = dd[1, 1] = 1.0
    dd[2, 0] = dd[3, 1] = -1.0
    dw = np.empty((7, 2))
    du = np.empty((7, 2))
    ds = np.empty(7)
    dt = np.empty(7)
    dg = np.empty(7)
    H = np.empty((7, 7))
    for i in range(n):
        d0, d1 = Y[i, 0] - cx, Y[i, 1] - cy
        w0, w1 = _inv_times(a00, a01, a11, d0, d1)
        u0, u1 = _inv_times(a00, a01, a11, w0, w1)
        s = math.sqrt(w0 * w0 + w1 * w1)
        t = math.sqrt(u0 * u0 + u1 * u1)
        g = s * (s - 1) / t
        for v in range(7):
            if v < 4:
                p0, p1 = _inv_times(a00, a01, a11, dd[v, 0], dd[v, 1])
                q0, q1 = _inv_times(a00, a01, a11, p0, p1)
            else:
                p0, p1 = _d_inverse_times(a00, a01, a11, v - 4, d0, d1)
                r0, r1 = _inv_times(a00, a01, a11, p0, p1)
                q0, q1 = _d_inverse_times(a00, a01, a11, v - 4, w0, w1)
                q0, q1 = q0 + r0, q1 + r1
            dw[v, 0], dw[v, 1], du[v, 0], du[v, 1] = p0, p1, q0, q1
            ds[v] = (w0 * p0 + w1 * p1) / s
            dt[v] = (u0 * q0 + u1 * q1) / t
            dg[v] = ((2 * s - 1) * ds[v] - g * dt[v]) / t
        for v in range(7):
            for vv in range(v, 7):
                # d²w and d²u along (v, vv)
                h0 = h1 = 0.0                              # d²w
                k0 = k1 = 0.0                              # d²u
                if v >= 4:
                    y0, y1 = _d_inverse_times(a00, a01, a11, v - 4, dd[vv, 0], dd[vv, 1])
                    h0, h1 = h0 + y0, h1 + y1
                    y0, y1 = _d_inverse_times(a00, a01, a11, v - 4, dw[vv, 0], dw[vv, 1])
                    k0, k1 = k0 + y0, k1 + y1
                if vv >= 4:
                    y0, y1 = _d_inverse_times(a00, a01, a11, vv - 4, dd[v, 0], dd[v, 1])
                    h0, h1 = h0 + y0, h1 + y1
                    y0, y1 = _d_inverse_times(a00, a01, a11, vv - 4, dw[v, 0], dw[v, 1])
                    k0, k1 = k0 + y0, k1 + y1
                if v >= 4 and vv >= 4:
                    for z0, z1, toh in ((d0, d1, True), (w0, w1, False)):
                        # d²T⁻¹ z = −dT⁻¹_v (G_vv T⁻¹ z) − dT⁻¹_vv (G_v T⁻¹ z)
                        m0, m1 = _inv_times(a00, a01, a11, z0, z1)
                        y0, y1 = _generator_times(vv - 4, m0, m1)
                        y0, y1 = _d_inverse_times(a00, a01, a11, v - 4, y0, y1)
                        x0, x1 = _generator_times(v - 4, m0, m1)
                        x0, x1 = _d_inverse_times(a00, a01, a11, vv - 4, x0, x1)
                        if toh:
                            h0, h1 = h0 - y0 - x0, h1 - y1 - x1
                        else:
                            k0, k1 = k0 - y0 - x0, k1 - y1 - x1
                m0, m1 = _inv_times(a00, a01, a11, h0, h1)
                k0, k1 = k0 + m0, k1 + m1
                d2s = (dw[v, 0] * dw[vv, 0] + dw[v, 1] * dw[vv, 1] + w0 * h0 + w1 * h1) / s \
                    - ds[v] * ds[vv] / s
                d2t = (du[v, 0] * du[vv, 0] + du[v, 1] * du[vv, 1] + u0 * k0 + u1 * k1) / t \
                    - dt[v] * dt[vv] / t
                h = (2 * ds[v] * ds[vv] + (2 * s - 1) * d2s - dg[v] * dt[vv] - dg[vv] * dt[v]
                     - g * d2t) / t
                H[v, vv] = H[vv, v] = h
        for a in range(5):
            for b in range(5):
                gxx[i, 0, a, b] = H[2 + a, 2 + b]
            for e in range(2):
                gxy[i, 0, a, e] = H[2 + a, e]
        for e in range(2):
            for f in range(2):
                gyy[i, 0, e, f] = H[e, f]
    return gxx, gxy, gyy


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels (one signature each)."""
    x, Y = np.array([0.0, 0.0, 2.0, 0.5, 0.1]), np.ones((1, 2))
    constraint_and_gradients(x, Y)
    ellipse_values(x, Y)
    ellipse_second(x, Y)

"""Compiled (numba) kernels of the batched least squares matching (``lsm_batch``).

``sample_stack``: the interpolation of ``patches.sample`` for a whole stack of patches in one
pass: value, gradient and noise variance factor q² = Σ w_s² at every point, without the K×S²
index and weight arrays. Same kernels as ``patches.kernel_1d`` (bilinear (27.212); Keys
a = −½ cubic convolution (27.243)–(27.246) with its exact derivative), same border rule
(support pixels outside the image clipped to the nearest one), the same sums up to rounding.

``sample_stack`` exposes the interpolation ``_point`` that the other kernels use (tested
against ``patches.sample``).

``iterate_stack``: ``lsm._iterate`` (asymmetric) for every pair of a stack, each pair start
to end in one compiled loop. Per iteration ``_pair_normals`` evaluates the overlap without
forming the P×N×U Jacobians in numpy: per pixel the residual, the rows of J_s (smoothed
gradients of patch 1) and J_n (interpolated gradients of patch 2) and the weight, then
J_nᵀWJ_n, J_sᵀWJ_s, J_sᵀWJ_n, J_sᵀWe, J_nᵀWe as products of the row blocks (Förstner's
lecture notes, ch. 28, the asymmetric model with the estimating equation); then the rank
and positive-definiteness tests, the step, the stopping rule and the overlap freezing.

``statistics_stack``: the arrays of ``lsm._statistics`` for the converged pairs."""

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
def _transform(kind: int, th: np.ndarray, M0: np.ndarray, M: np.ndarray, c: np.ndarray
               ) -> None:
    """``lsm_batch._transforms`` of one pair: M (2×2), c (2) from the geometric θ."""
    if kind == 2:
        M[0, 0], M[1, 0], M[0, 1], M[1, 1] = th[0], th[1], th[2], th[3]
        c[0], c[1] = th[4], th[5]
    else:
        f = th[2] if kind == 1 else 1.0
        for a in range(2):
            for b in range(2):
                M[a, b] = f * M0[a, b]
        c[0], c[1] = th[0], th[1]


@njit(cache=True)
def _inside(px: float, py: float, tol: float, inside_lo: int, inside_hi: int, width: int,
            height: int) -> bool:
    """Whether the interpolation stencil at (px, py) lies inside a width × height image (the
    floor taken ± ``tol`` so that a position within rounding of a pixel counts on both
    sides): ``inside_lo`` pixels needed before it, ``inside_hi`` after it."""
    return (np.floor(px + tol) - inside_lo >= 0) and (np.floor(px - tol) + inside_hi
                                                      <= width - 1) \
        and (np.floor(py + tol) - inside_lo >= 0) and (np.floor(py - tol) + inside_hi
                                                       <= height - 1)


@njit(cache=True)
def _pair_normals(G1: np.ndarray, smooth1: np.ndarray, img: np.ndarray, X: np.ndarray,
                  M0x: np.ndarray, M: np.ndarray, c: np.ndarray, a: float, bb: float,
                  frozen: np.ndarray, s1: float, s2: float, kind: int, radiometric: bool,
                  cubic: bool, aware: bool, u: int, inside_lo: int, inside_hi: int,
                  tol: float, need_s: bool, Nn: np.ndarray, Ns: np.ndarray, B: np.ndarray,
                  gs: np.ndarray, gn: np.ndarray, valid: np.ndarray, unfrozen: np.ndarray,
                  work: np.ndarray, rows: np.ndarray, ev: np.ndarray
                  ) -> tuple[float, float, int]:
    """One pair of ``normal_equations`` (patch 1 flattened G1 (N), its smoothed gradient N×2,
    patch 2 ``img``, M0 x N×2): fills Nn, gn, and (if ``need_s``) Ns, B, gs (U×U, U),
    valid, unfrozen (N) (scratch: work 6×max(U, 4), rows 4×N×U, ev N); returns omega, wsum,
    n."""
    N = X.shape[0]
    h, wd = img.shape
    cx, cy = (wd - 1) / 2.0, (h - 1) / 2.0
    m00, m01, m10, m11 = M[0, 0], M[0, 1], M[1, 0], M[1, 1]
    det = m00 * m11 - m01 * m10
    i00, i01, i10, i11 = m11 / det, -m01 / det, -m10 / det, m00 / det
    s1a = a * a * s1 * s1
    wu, dwu, wv, dwv = work[0], work[1], work[2], work[3]
    js, jn = work[4], work[5]
    Js, Jn_, WJs, WJn = rows[0], rows[1], rows[2], rows[3]
    om = 0.0
    ws = 0.0
    n = 0
    for i in range(N):
        x, y = X[i, 0], X[i, 1]
        px = x * m00 + y * m01 + c[0] + cx
        py = x * m10 + y * m11 + c[1] + cy
        ins = _inside(px, py, tol, inside_lo, inside_hi, wd, h)
        unfrozen[i] = ins
        valid[i] = ins and frozen[i]
        if not valid[i]:
            continue
        n += 1
        v2, g2x, g2y, q2 = _point(img, px, py, cubic, wu, dwu, wv, dwv)
        v1 = G1[i]
        e = v2 - a * v1 - bb
        m0x, m0y = (M0x[i, 0], M0x[i, 1]) if kind == 1 else (0.0, 0.0)
        _rows(kind, radiometric, g2x, g2y, x, y, m0x, m0y, v1, jn)
        var = s2 * s2 * q2 + s1a if aware else s2 * s2 + s1a
        w = 1.0 / var
        om += w * e * e
        ws += w
        for r in range(u):
            Jn_[n - 1, r], WJn[n - 1, r] = jn[r], w * jn[r]
        ev[n - 1] = e
        if need_s:
            sx, sy = smooth1[i, 0], smooth1[i, 1]
            _rows(kind, radiometric, a * (sx * i00 + sy * i10), a * (sx * i01 + sy * i11),
                  x, y, m0x, m0y, v1, js)
            for r in range(u):
                Js[n - 1, r], WJs[n - 1, r] = js[r], w * js[r]
    # the sums over the overlap as products of the n×U row blocks
    a_n, w_n, e_ = Jn_[:n], WJn[:n], ev[:n]
    Nn[:] = w_n.T @ a_n
    gn[:] = w_n.T @ e_
    if need_s:
        a_s, w_s = Js[:n], WJs[:n]
        Ns[:] = w_s.T @ a_s
        B[:] = w_s.T @ a_n
        gs[:] = w_s.T @ e_
    return om, ws, n


@njit(cache=True)
def _all_finite(a: np.ndarray) -> bool:
    return np.all(np.isfinite(a))


@njit(cache=True)
def rank_ok(N: np.ndarray, limit: float) -> bool:
    """The relative singular values of the column-scaled whitened design (λ(D⁻¹ N D⁻¹) = s²)
    above ``limit`` for sure. From the normal matrix a ratio s_min/s_max is resolved only
    down to ≈ √eps ≈ 1e-8, so ``limit`` (``lsm_batch.RANK_ROUTE``) is far above the single
    match's RANK_RTOL: False sends the pair to the single match's own test on the design."""
    u = N.shape[0]
    d = np.empty(u)
    for i in range(u):
        d[i] = np.sqrt(N[i, i])
        if not d[i] > 0:
            return False
    S = np.empty((u, u))
    for i in range(u):
        for j in range(u):
            S[i, j] = N[i, j] / d[i] / d[j]
    if not _all_finite(S):
        return False
    # κ₂(S) ≤ U κ₁(S): a κ₁ far below 1/limit² needs no eigenvalues (λ_min/λ_max = 1/κ₂)
    try:
        Sinv = np.linalg.inv(S)
        k1 = np.abs(S).sum(axis=0).max() * np.abs(Sinv).sum(axis=0).max()
        if np.isfinite(k1) and u * k1 < 1e-3 / (limit * limit):
            return True
    except Exception:  # (numba: the LinAlgError of a singular matrix)
        pass
    lam = np.linalg.eigvalsh(S)
    return np.sqrt(max(lam[0], 0.0) / lam[u - 1]) > limit


@njit(cache=True)
def definite_above(B: np.ndarray, N: np.ndarray, tau: float) -> bool:
    """Whether the smallest eigenvalue of the symmetric part S of B relative to the positive
    definite N (λ_min of L⁻¹ S L⁻ᵀ, N = L Lᵀ: ``lsm._relative_eigenvalue``) exceeds ``tau``:
    S − τ N has a Cholesky factor (False also where N has none or a value is not finite).
    Two Cholesky factorisations instead of the eigenvalues (4× cheaper); it decides as the
    eigenvalue does up to rounding, far inside the safety margin of the thresholds."""
    if not (_all_finite(N) and _all_finite(B)):
        return False
    try:    # (N not positive definite: no Cholesky factor, as in scipy's eigh(B, N))
        np.linalg.cholesky(N)
    except Exception:  # (numba: the LinAlgError of a matrix that is not positive definite)
        return False
    try:
        np.linalg.cholesky(0.5 * (B + B.T) - tau * N)
    except Exception:  # (numba: the LinAlgError of a matrix that is not positive definite)
        return False
    return True


@njit(cache=True)
def _inverse(N: np.ndarray, out: np.ndarray) -> None:
    """N⁻¹ into ``out`` (NaN where N is exactly singular)."""
    try:
        out[:] = np.linalg.inv(N)
    except Exception:  # (numba: the LinAlgError of a singular matrix)
        out[:] = np.nan


FAILURES = {1: "singular_affinity", 2: "outside_search_window", 3: "rank_deficient",
            4: "near_threshold", 5: "rank_deficient_final", 9: "near_threshold"}
"""Why ``iterate_stack`` stopped a pair: 1, 2 the single evaluation raises for sure (the
affinity became singular, the overlap is too small); 3, 5 a rank test (J_n in a
Gauss–Newton step, J_s at the last evaluation) within the safety margin or failed; 4, 9 a
decision within the safety margin of its threshold."""


@njit(cache=True)
def iterate_stack(G1: np.ndarray, smooth1: np.ndarray, G2: np.ndarray, X: np.ndarray,
                  M0: np.ndarray, M0x: np.ndarray, theta0: np.ndarray, s1v: np.ndarray,
                  s2v: np.ndarray,
                  kind: int, radiometric: bool, cubic: bool, aware: bool, ug: int,
                  inside_lo: int, inside_hi: int, tol: float, max_iterations: int,
                  stop_ratio: float, freeze_ratio: float, refine: bool, stop_shift: float,
                  min_overlap: int, switch_ratio: float, unfreeze_ratio: float,
                  max_refreeze: int, indefinite_tol: float, safety: float,
                  rank_limit: float):
    """``lsm_batch._iterate`` (the two-phase iteration of ``lsm._iterate``: Gauss–Newton, then
    the estimating equation of Förstner's lecture notes, ch. 28, with its stopping rule and
    overlap freezing) for every pair of the stack, each pair start to end in one pass.
    ``s1v``, ``s2v``: each pair's noise σ of patch 1, 2. ``stop_shift`` < 0: the stopping rule
    on the step ratios. Returns the last evaluation's
    θ and overlap, converged, failed (where the single iteration raises or a decision is
    within the safety margin) and why (``FAILURES``), fallback (a Gauss–Newton step in the
    estimating-equation phase), last_gn (the last step a Gauss–Newton one), and the
    history of each pair (its length; per entry iteration, θ, Ω, n, max step ratio and its
    parameter, the step a Gauss–Newton one, the overlap frozen)."""
    P, u = theta0.shape
    N = X.shape[0]
    T = max_iterations + 1
    last_theta = theta0.copy()
    last_frozen = np.ones((P, N), np.bool_)
    converged = np.zeros(P, np.bool_)
    failed = np.zeros(P, np.bool_)
    fallback = np.zeros(P, np.bool_)
    last_gn = np.zeros(P, np.bool_)
    h_len = np.zeros(P, np.int64)
    reason = np.zeros(P, np.int64)
    h_it = np.zeros((P, T), np.int64)
    h_theta = np.zeros((P, T, u))
    h_omega = np.zeros((P, T))
    h_n = np.zeros((P, T), np.int64)
    h_rmax = np.zeros((P, T))
    h_kmax = np.zeros((P, T), np.int64)
    h_gn = np.zeros((P, T), np.bool_)
    h_frozen = np.zeros((P, T), np.bool_)
    Nn, Ns, B = np.empty((u, u)), np.empty((u, u)), np.empty((u, u))
    gsv, gnv = np.empty(u), np.empty(u)
    inv, cov1 = np.empty((u, u)), np.empty((u, u))
    delta, grad = np.empty(u), np.empty(u)
    theta, th = np.empty(u), np.empty(u)
    valid, unfrozen = np.empty(N, np.bool_), np.empty(N, np.bool_)
    frozen, previous = np.empty(N, np.bool_), np.empty(N, np.bool_)
    M, c = np.empty((2, 2)), np.empty(2)
    work = np.empty((6, max(u, 4)))
    rows = np.empty((4, N, u))
    evec = np.empty(N)
    least = max(min_overlap, u + 1)
    for p in range(P):
        theta[:] = theta0[p]
        frozen[:] = True
        is_frozen = False
        has_prev = False
        ee = False
        refrozen = 0
        conv = False
        bad = False
        with_s = False
        m0x = M0x[p] if kind == 1 else M0x[0]
        s1, s2 = s1v[p], s2v[p]
        for it in range(max_iterations + 1):
            th[:] = theta
            _transform(kind, th, M0[p], M, c)
            det = np.linalg.det(M)
            bad = not (_all_finite(th) and abs(det) >= 1e-9)
            if bad:   # the single evaluation raises (singular affinity), unless det ≈ 1e-9
                reason[p] = 1 if not (abs(det) * safety >= 1e-9) else 9
            a, bb = (th[ug], th[ug + 1]) if radiometric else (1.0, 0.0)
            if bad:
                M[:] = 0.0
                M[0, 0] = M[1, 1] = 1.0
                c[:] = 0.0
                a, bb = 1.0, 0.0
            with_s = ee         # J_s is needed in the estimating-equation phase only
            omega, wsum, n = _pair_normals(
                G1[p], smooth1[p], G2[p], X, m0x, M, c, a, bb,
                frozen, s1, s2, kind, radiometric, cubic, aware, u, inside_lo, inside_hi,
                tol, with_s, Nn, Ns, B, gsv, gnv, valid, unfrozen, work, rows, evec)
            if not bad and n < least:
                bad = True      # the single evaluation raises (overlap too small)
                reason[p] = 2
            gn = not ee
            if gn and not bad:
                bad = not rank_ok(Nn, rank_limit)
                reason[p] = 3 if bad else 0
            delta[:] = np.nan
            cov1[:] = np.nan
            if gn and not bad:
                _inverse(Nn, inv)
                delta[:] = -(inv @ gnv)
                cov1[:] = inv
            elif not bad and not rank_ok(Nn, rank_limit):
                bad = True      # J_n nearly rank-deficient: the single match decides
                reason[p] = 3
            elif not bad:
                grad[:] = gsv
                if radiometric:     # E[J_s e] of the contrast column: a σ₁² (errors in g₁)
                    grad[ug] -= a * s1 * s1 * wsum
                if definite_above(B, Nn, indefinite_tol * safety):
                    Binv = np.linalg.inv(B)
                    delta[:] = -(Binv @ grad)
                    cov1[:] = Binv @ Ns @ Binv.T
                elif definite_above(B, Nn, indefinite_tol / safety):
                    bad = True          # too near the threshold: the single match decides
                    reason[p] = 4
                else:                   # not positive definite: a Gauss–Newton step
                    gn = True
                    fallback[p] = True
                    if rank_ok(Nn, rank_limit):
                        _inverse(Nn, inv)
                        delta[:] = -(inv @ gnv)
                        cov1[:] = inv
                    else:
                        bad = True
                        reason[p] = 3
            kmax = 0
            best = -1.0
            rmax = np.nan
            for k in range(u):
                r = abs(delta[k]) / np.sqrt(max(cov1[k, k], 1e-300)) \
                    if cov1[k, k] == cov1[k, k] else np.nan
                key = r if np.isfinite(r) else np.inf
                if k == 0 or key > best:
                    best, kmax = key, k
            r = abs(delta[kmax]) / np.sqrt(max(cov1[kmax, kmax], 1e-300)) \
                if cov1[kmax, kmax] == cov1[kmax, kmax] else np.nan
            rmax = r
            last_theta[p] = th
            last_frozen[p] = frozen
            last_gn[p] = gn
            if bad:
                break
            j = h_len[p]
            h_it[p, j], h_theta[p, j], h_omega[p, j], h_n[p, j] = it, th, omega, n
            h_rmax[p, j], h_kmax[p, j], h_gn[p, j], h_frozen[p, j] = rmax, kmax, gn, is_frozen
            h_len[p] = j + 1
            if not _all_finite(delta):
                break
            if gn and not ee and refine and rmax < switch_ratio:
                ee = True
                continue
            if stop_shift < 0:
                small = rmax < stop_ratio
            else:
                small = max(abs(delta[0]), abs(delta[1])) < stop_shift
            if small and (ee or not refine):
                same = True
                for i in range(N):
                    if unfrozen[i] != valid[i]:
                        same = False
                        break
                if same or refrozen >= max_refreeze:
                    conv = True
                    break
                frozen[:] = unfrozen
                is_frozen = True
                refrozen += 1
                continue
            if it == max_iterations:
                break
            theta[:] = th + delta
            if rmax >= unfreeze_ratio:
                frozen[:] = True
                is_frozen = False
            elif rmax < freeze_ratio:
                frozen[:] = valid
                is_frozen = True
            elif has_prev:
                flip = False
                for i in range(N):
                    if previous[i] != valid[i]:
                        flip = True
                        break
                if flip:
                    for i in range(N):
                        frozen[i] = previous[i] and valid[i]
                    is_frozen = True
            previous[:] = valid
            has_prev = True
        # the rank of J_s matters at the last evaluation only (the final factorisation)
        if not bad and not with_s:      # (its J_s not formed yet: once more, with it)
            _transform(kind, last_theta[p], M0[p], M, c)
            th[:] = last_theta[p]
            a, bb = (th[ug], th[ug + 1]) if radiometric else (1.0, 0.0)
            frozen[:] = last_frozen[p]
            _pair_normals(G1[p], smooth1[p], G2[p], X, m0x, M, c, a, bb, frozen, s1, s2,
                          kind, radiometric, cubic, aware, u, inside_lo, inside_hi, tol,
                          True, Nn, Ns, B, gsv, gnv, valid, unfrozen, work, rows, evec)
        if not bad and not rank_ok(Ns, rank_limit):
            bad = True
            reason[p] = 5
        failed[p] = bad
        converged[p] = conv and not bad
    return (last_theta, last_frozen, converged, failed, reason, fallback, last_gn, h_len,
            h_it, h_theta, h_omega, h_n, h_rmax, h_kmax, h_gn, h_frozen)


@njit(cache=True)
def statistics_stack(G1: np.ndarray, smooth1: np.ndarray, G2: np.ndarray, X: np.ndarray,
                     M0: np.ndarray, M0x: np.ndarray, which: np.ndarray, theta: np.ndarray,
                     frozen: np.ndarray, use_jn: np.ndarray, s1v: np.ndarray, s2v: np.ndarray,
                     kind: int,
                     radiometric: bool, cubic: bool, aware: bool, ug: int, inside_lo: int,
                     inside_hi: int, tol: float, min_overlap: int, indefinite_limit: float,
                     rank_limit: float):
    """The arrays of ``lsm._statistics`` (asymmetric) for the converged pairs ``which`` at θ
    with the overlap ``frozen`` and pair p's noise σ ``s1v[p]``, ``s2v[p]`` (J = J_n where
    ``use_jn``: a Gauss–Newton last step), one pass per pair: the sandwich covariance B⁻¹ M B⁻ᵀ
    with B = JᵀWJ_n and M the covariance of the estimating equation — with interpolation-aware
    weights the noise of patch 2 propagated through the interpolation weights Φ (Σ_pixels (Φᵀ
    W[J, J_n])ᵀ(Φᵀ W[J, J_n]), Förstner (27.223)) plus patch 1's noise, effective redundancy n − 2
    tr(B⁻¹ M_sn) + tr(N_n C), else B⁻¹ N_s B⁻ᵀ and n − U —, Ω, the variance factor, the hat
    diagonal h_i = w_i J_iᵀ N_s⁻¹ J_i and the condition number of the column-scaled N_s.
    Returns ok (the positive-definiteness, rank and redundancy checks passed, with the safety
    margin), cov, r_eff, vf, omega, n, kappa, and per pixel e, var, W, h (0, 1, 0, 0 outside the
    overlap), valid."""
    Q, u = theta.shape
    N = X.shape[0]
    h2, wd = G2.shape[1], G2.shape[2]
    cx, cy = (wd - 1) / 2.0, (h2 - 1) / 2.0
    S = 4 if cubic else 2
    lo = 1 if cubic else 0
    C = 2 * u
    ok = np.zeros(Q, np.bool_)
    cov = np.full((Q, u, u), np.nan)
    r_eff = np.full(Q, np.nan)
    vf = np.full(Q, np.nan)
    omega = np.zeros(Q)
    n = np.zeros(Q, np.int64)
    kappa = np.full(Q, np.nan)
    e = np.zeros((Q, N))
    var = np.ones((Q, N))
    W = np.zeros((Q, N))
    hat = np.zeros((Q, N))
    valid = np.zeros((Q, N), np.bool_)
    Jrows = np.zeros((N, u))
    Js, Jn_, WJ = np.empty((N, u)), np.empty((N, u)), np.empty((N, C))
    WJs, WJn = np.empty((N, u)), np.empty((N, u))
    js, jn, row = np.empty(max(u, 4)), np.empty(max(u, 4)), np.empty(C)
    wu, dwu, wv, dwv = np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    buf = np.zeros((h2 * wd, C))
    M, c = np.empty((2, 2)), np.empty(2)
    least = max(min_overlap, u + 1)
    for q in range(Q):
        p = which[q]
        s1, s2 = s1v[p], s2v[p]
        img = G2[p]
        th = theta[q]
        _transform(kind, th, M0[p], M, c)
        det = np.linalg.det(M)
        if not (_all_finite(th) and abs(det) >= 1e-9):
            continue
        m00, m01, m10, m11 = M[0, 0], M[0, 1], M[1, 0], M[1, 1]
        i00, i01, i10, i11 = m11 / det, -m01 / det, -m10 / det, m00 / det
        a, bb = (th[ug], th[ug + 1]) if radiometric else (1.0, 0.0)
        s1a = a * a * s1 * s1
        jn_only = use_jn[q]
        buf[:] = 0.0
        om = 0.0
        nq = 0
        for i in range(N):
            x, y = X[i, 0], X[i, 1]
            px = x * m00 + y * m01 + c[0] + cx
            py = x * m10 + y * m11 + c[1] + cy
            ins = _inside(px, py, tol, inside_lo, inside_hi, wd, h2)
            if not (ins and frozen[q, i]):
                continue
            valid[q, i] = True
            nq += 1
            v2, g2x, g2y, q2 = _point(img, px, py, cubic, wu, dwu, wv, dwv)
            v1 = G1[p, i]
            m0x, m0y = (M0x[p, i, 0], M0x[p, i, 1]) if kind == 1 else (0.0, 0.0)
            _rows(kind, radiometric, g2x, g2y, x, y, m0x, m0y, v1, jn)
            if jn_only:
                js[:u] = jn[:u]
            else:
                sx, sy = smooth1[p, i, 0], smooth1[p, i, 1]
                _rows(kind, radiometric, a * (sx * i00 + sy * i10), a * (sx * i01 + sy * i11),
                      x, y, m0x, m0y, v1, js)
            ei = v2 - a * v1 - bb
            vi = s2 * s2 * q2 + s1a if aware else s2 * s2 + s1a
            w = 1.0 / vi
            e[q, i], var[q, i], W[q, i] = ei, vi, w
            om += w * ei * ei
            k_ = nq - 1
            for r in range(u):
                Jrows[i, r] = js[r]
                Js[k_, r], Jn_[k_, r] = js[r], jn[r]
                row[r], row[u + r] = w * js[r], w * jn[r]
                WJ[k_, r], WJ[k_, u + r] = row[r], row[u + r]
                WJs[k_, r], WJn[k_, r] = row[r], row[u + r]
            if aware:
                # the interpolation weights of this point, scattered onto patch 2's pixels
                fx, fy = np.floor(px), np.floor(py)
                ix = int(min(max(fx, -8.0), wd + 8.0))
                iy = int(min(max(fy, -8.0), h2 + 8.0))
                for aa in range(S):
                    rr = min(max(iy - lo + aa, 0), h2 - 1)
                    for b in range(S):
                        pix = rr * wd + min(max(ix - lo + b, 0), wd - 1)
                        wt = wv[aa] * wu[b]
                        for k in range(C):
                            buf[pix, k] += wt * row[k]
        omega[q], n[q] = om, nq
        # the sums over the overlap as products of the n×U row blocks
        Ns = WJs[:nq].T @ Js[:nq]
        Nn = WJn[:nq].T @ Jn_[:nq]
        Bm = WJs[:nq].T @ Jn_[:nq]
        if nq < least or not rank_ok(Ns, rank_limit):
            continue
        if not definite_above(Bm, Ns, indefinite_limit):
            continue
        Binv = np.linalg.inv(Bm)
        if aware:
            gram = buf.T @ buf          # (the rows of unused pixels are zero)
            Mb = WJ[:nq].T @ WJ[:nq]
            Mm = np.empty((C, C))
            for r in range(C):
                for t in range(r, C):
                    Mm[r, t] = Mm[t, r] = s2 * s2 * gram[r, t] + s1a * Mb[r, t]
            cq = Binv @ np.ascontiguousarray(Mm[:u, :u]) @ Binv.T
            cq = 0.5 * (cq + cq.T)
            BM = Binv @ np.ascontiguousarray(Mm[:u, u:])
            re = float(nq)
            for r in range(u):
                re -= 2 * BM[r, r]
                for t in range(u):
                    re += Nn[r, t] * cq[t, r]
        else:
            cq = Binv @ Ns @ Binv.T
            cq = 0.5 * (cq + cq.T)
            re = float(nq - u)
        v = om / re if re != 0 else np.nan
        cov[q], r_eff[q], vf[q] = cq, re, v
        if not (np.isfinite(re) and re > 0 and np.isfinite(v) and v >= 0):
            continue
        Ninv = np.empty((u, u))
        _inverse(Ns, Ninv)
        JN = Jrows @ Ninv
        for i in range(N):
            if valid[q, i]:
                s = 0.0
                for r in range(u):
                    s += JN[i, r] * Jrows[i, r]
                hat[q, i] = W[q, i] * s
        d = np.sqrt(np.diag(Ns))
        Sc = np.empty((u, u))
        for r in range(u):
            for t in range(u):
                Sc[r, t] = Ns[r, t] / d[r] / d[t]
        lam = np.linalg.eigvalsh(Sc)
        kappa[q] = lam[u - 1] / lam[0]
        ok[q] = True
    return ok, cov, r_eff, vf, omega, n, kappa, e, var, W, hat, valid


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
    X = np.zeros((25, 2))
    iterate_stack(np.zeros((1, 25)), np.zeros((1, 25, 2)), g, X, np.eye(2)[None],
                  np.zeros((1, 1, 2)), np.zeros((1, 8)), np.ones(1), np.ones(1), 2, True, True,
                  True, 6,
                  1, 2, 1e-6, 1, 0.1, 0.5, True, -1.0, 25, 1.0, 3.0, 3, 0.02, 1.000001,
                  1e-10)
    statistics_stack(np.zeros((1, 25)), np.zeros((1, 25, 2)), g, X, np.eye(2)[None],
                     np.zeros((1, 1, 2)), np.zeros(1, np.int64), np.zeros((1, 8)),
                     np.ones((1, 25), bool), np.zeros(1, bool), np.ones(1), np.ones(1), 2, True,
                     True,
                     True, 6, 1, 2, 1e-6, 25, 0.02, 1e-10)

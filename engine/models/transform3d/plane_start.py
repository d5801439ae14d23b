"""Direct solutions from point and plane pairs, the start of the Gauss–Helmert estimate:
weighted Kabsch for the rotation, linear least squares for translation and scale
(Förstner (19.156)–(19.158), (21.29)–(21.33), corrected), and the direct linear solution
of an affinity; each raises ``DegenerateConfiguration`` naming what is undetermined."""

from __future__ import annotations

import numpy as np
from scipy import stats

from ...errors import DegenerateConfiguration
from ..transforms_common import (
    DEGENERATE_RTOL,
)
from .models import _Orientation3D


def _rank(M: np.ndarray) -> int:
    if M.size == 0:
        return 0
    sv = np.linalg.svd(M, compute_uv=False)
    return int(np.sum(sv > DEGENERATE_RTOL * max(sv[0], 1e-300) * 1e3)) if sv[0] > 0 else 0


def plane_start(model: _Orientation3D, P: np.ndarray, Q: np.ndarray, w: np.ndarray,
                As: np.ndarray, At: np.ndarray, wn: np.ndarray, wd: np.ndarray,
                alpha: float, length: float = 1.0) -> np.ndarray:
    """Direct solution from centred point pairs (P, Q) and centred plane pairs: R by weighted
    Kabsch on C = Σ w_i q_i p_iᵀ + Σ w_n,j n'_j n_jᵀ (Förstner (19.156)–(19.158), corrected:
    H = Σ n'ᵢnᵢᵀ, R = U diag(1, 1, det) Vᵀ), then τ' (and λ) by weighted linear least squares
    on q_i = λ R p_i + τ' and d'_j = λ d_j + (R n_j)·τ' (Förstner (21.29)–(21.33) corrected:
    d' = λ d + n'·τ). ``length``: the magnitude of the given (uncentred) source coordinates,
    the reference for the rank of the scale. Raises ``DegenerateConfiguration`` naming what
    is undetermined."""
    kind = model.kind
    # the rotation: vector correspondences must span two directions
    scale_p = float(np.max(np.linalg.norm(P, axis=1))) if len(P) else 0.0
    dirs = np.vstack([P / scale_p if scale_p > 0 else np.zeros((0, 3)), As[:, :3]])
    if _rank(dirs) < 2:
        raise DegenerateConfiguration(
            "the rotation is undetermined: all plane normals are parallel (and the source "
            "points, if any, lie on one line along them or coincide) — a rotation about that "
            "direction changes nothing; give planes with at least two non-parallel normals or "
            "points off that line", path=("planes",))
    C = (Q * w[:, None]).T @ P + (At[:, :3] * wn[:, None]).T @ As[:, :3]
    U, sv, Vt = np.linalg.svd(C)
    sign = 1.0 if np.linalg.det(U @ Vt) >= 0 else -1.0
    R = (U * np.array([1.0, 1.0, sign])) @ Vt
    if sign < 0 and 4 * sv[-1] > stats.chi2.isf(alpha, 1):
        raise DegenerateConfiguration(
            "a reflection is needed: the target points and plane normals are (nearly) a mirror "
            f"image of the source (ΔΩ = {4 * sv[-1]:.4g} for the best rotation); a {kind} "
            "transformation cannot mirror — check the orientation of the normals",
            path=("planes",))
    # translation (and scale) by linear least squares
    nR = As[:, :3] @ R.T
    rows_t = [np.broadcast_to(np.eye(3), (len(P), 3, 3)).reshape(-1, 3), nR]
    cols_s = [(P @ R.T).ravel(), As[:, 3]]
    sw = np.sqrt(np.concatenate([np.repeat(w, 3), wd]))
    At_ = np.vstack(rows_t)
    if _rank(At_) < 3:
        raise DegenerateConfiguration(
            "the translation is undetermined: there is no point pair and the plane normals "
            "are coplanar (all planes parallel to one line), so a shift along that line "
            "changes nothing; give a point pair or a plane whose normal leaves that plane",
            path=("planes",))
    if model.scale:
        D = np.c_[At_, np.concatenate(cols_s)]
        # the scale column holds lengths: compare it with the magnitude of the given source
        # coordinates (centred values at rounding level of far-off input are zero)
        if _rank(np.c_[At_, D[:, 3] / length]) < 4:
            raise DegenerateConfiguration(
                "the scale is undetermined: all planes (and the single point, if any) pass "
                "through one common point, so a similarity about that point changes nothing; "
                "a similarity needs two distinct points, or planes not through one point",
                path=("planes",))
        rhs = np.concatenate([Q.ravel(), At[:, 3]])
        sol = np.linalg.lstsq(D * sw[:, None], rhs * sw, rcond=None)[0]
        t, lam = sol[:3], float(sol[3])
        if lam <= 0:
            raise DegenerateConfiguration(
                f"the direct solution has scale {lam:.4g} ≤ 0: the data do not fit a "
                "similarity (check the orientation of the normals)", path=("planes",))
    else:
        rhs = np.concatenate([(Q - P @ R.T).ravel(), At[:, 3] - As[:, 3]])
        t = np.linalg.lstsq(At_ * sw[:, None], rhs * sw, rcond=None)[0]
        lam = 1.0
    return np.concatenate([R.ravel(), t] + ([[lam]] if model.scale else []))


def affine_plane_start(P: np.ndarray, Q: np.ndarray, w: np.ndarray, As: np.ndarray,
                       At: np.ndarray, wn: np.ndarray, wd: np.ndarray,
                       length: float = 1.0) -> np.ndarray:
    """Direct linear solution of t' = A s' + τ' from centred point pairs (P, Q) and centred
    plane pairs (A_s, A_t): the target plane pulled back, Aᵀn_t·s' = d_t' − n_t·τ', is the
    source plane times an unknown μ_j > 0 (μ_j = 1/|A⁻ᵀ n_s|), which is linear in
    z = [A (row-major), τ', μ_1 … μ_J]:

        A p_i + τ' = q_i (3 per point),   Aᵀn_t,j − μ_j n_s,j = 0 (3),
        n_t,j·τ' + μ_j d_s,j = d_t,j (1 per plane)

    — 3 net equations per pair for the 12 parameters. The rank of this design (lengths scaled
    to O(1)) decides whether the combination determines the affinity; otherwise
    ``DegenerateConfiguration`` names what is undetermined. Weighted least squares (points w,
    normals w_n, distances w_d); μ_j ≤ 0 means inconsistently oriented normals. ``length``:
    the magnitude of the given (uncentred) coordinates; centred lengths below 10⁻⁶ of it are
    rounding noise (e.g. planes through one point, centred at it) and do not set the scale."""
    n, J = len(P), len(As)
    L = max(float(np.max(np.abs(P), initial=0.0)), float(np.max(np.abs(Q), initial=0.0)),
            float(np.max(np.abs(As[:, 3]))), float(np.max(np.abs(At[:, 3]))),
            1e-6 * length, 1e-300)
    size = 12 + J
    rows, rhs, sw = [], [], []
    if n:
        Dp = np.zeros((n, 3, size))
        for j in range(3):
            Dp[:, j, 3 * j:3 * j + 3] = P / L
            Dp[:, j, 9 + j] = 1.0
        rows.append(Dp.reshape(-1, size))
        rhs.append((Q / L).ravel())
        sw.append(np.repeat(np.sqrt(w) * L, 3))
    Dn = np.zeros((J, 3, size))
    for k in range(3):
        for i in range(3):
            Dn[:, k, 3 * i + k] = At[:, i]
        Dn[np.arange(J), k, 12 + np.arange(J)] = -As[:, k]
    Dd = np.zeros((J, size))
    Dd[:, 9:12] = At[:, :3]
    Dd[np.arange(J), 12 + np.arange(J)] = As[:, 3] / L
    rows += [Dn.reshape(-1, size), Dd]
    rhs += [np.zeros(3 * J), At[:, 3] / L]
    sw += [np.repeat(np.sqrt(wn), 3), np.sqrt(wd) * L]
    D, b, sw = np.vstack(rows), np.concatenate(rhs), np.concatenate(sw)
    rank = _rank(D)
    if rank < size:
        _, _, Vt = np.linalg.svd(D)
        null = Vt[rank:, :12]
        what = [name for name, sl in (("the matrix A", slice(0, 9)),
                                      ("the translation", slice(9, 12)))
                if np.linalg.norm(null[:, sl]) > 1e-6]
        causes = []
        if 3 * (n + J) < 12:
            causes.append(f"too few correspondences: {n} point pair(s) and {J} plane pair(s) "
                          f"give {3 * (n + J)} equations for the 12 parameters")
        if n == 0 and _rank(np.c_[As[:, :3], As[:, 3] / L]) < 4:
            causes.append("all planes pass through one common point, or are all parallel "
                          "to one line (coplanar normals: a common point at infinity), so an "
                          "affinity fixing that point changes nothing")
        if n and _rank(np.c_[P / L, np.ones(n)]) < 4:
            causes.append("the source points are coplanar and the planes do not fix the "
                          "affinity across their plane (each plane pair adds only one "
                          "equation there: three planes with independent target normals are "
                          "needed)")
        if not causes:
            causes.append("the correspondences do not fix all 12 parameters")
        raise DegenerateConfiguration(
            f"the affinity is undetermined ({' and '.join(what) or 'A'}; the direct linear "
            f"solution has rank {rank - J} of 12): " + "; ".join(causes) + " — an affine "
            "transformation needs e.g. 4 non-coplanar points, 4 planes in general position "
            "(not through one point, no three normals dependent), or 3 non-collinear points "
            "and 3 planes with independent normals", path=("planes",))
    z = np.linalg.lstsq(D * sw[:, None], b * sw, rcond=None)[0]
    mu = z[12:]
    if np.any(mu <= 0):
        j = int(np.argmin(mu))
        raise DegenerateConfiguration(
            f"plane pair {j} is inconsistently oriented: its target normal is opposite to the "
            "source normal mapped by the affinity (A⁻ᵀ n_s); orient the normals consistently",
            path=("planes", j))
    A = z[:9].reshape(3, 3)
    sv = np.linalg.svd(A, compute_uv=False)
    if sv[-1] <= 1e-9 * sv[0]:
        raise DegenerateConfiguration(
            "the direct solution has a singular matrix A: planes cannot be mapped (the target "
            "points are coplanar although the source points are not?)", path=("planes",))
    return np.r_[z[:9], z[9:12] * L]

"""Start values of the relative pose: the rotation-only start (Wahba / Kabsch), the linear
essential matrix (Förstner (29.65)), and the multi-start search for the general model with its
algebraic refinement and cheirality."""

from __future__ import annotations

import warnings

import numpy as np
from scipy import stats
from scipy.spatial.transform import Rotation

from ...covariance import ObservationCovariance
from ...deadline import check_deadline
from ...groups import Groups
from ...manifolds import skew, tangent_basis
from .affine_epipolar import (
    _hom,
    _parts,
    _skews,
    affine_constraints,
    affine_jacobian_pose,
    affine_jacobian_y,
)
from .cheirality import _resolve_fourfold


def _weights(cov: ObservationCovariance, n: int) -> np.ndarray:
    S = cov.group_blocks(Groups.uniform(n, 8))[8]
    var = np.einsum("ijj->ij", S)[:, :4].mean(axis=1)
    return 1.0 / np.maximum(var, 1e-300)


def rotation_start(Yn: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """R minimising Σ w |N(x̃₂) − R N(x̃₁)|² (Wahba / Kabsch via scipy)."""
    a = _hom(Yn[:, 2:4])
    c = _hom(Yn[:, :2])
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    with warnings.catch_warnings():     # one distinct direction: any fitting R will do
        warnings.simplefilter("ignore", UserWarning)
        return Rotation.align_vectors(a, c, weights=weights)[0].as_matrix()


def _baseline_matrix(R: np.ndarray, Yn: np.ndarray) -> np.ndarray:
    """c = K(R) b (c is linear in b): K_i = Xᵀ Sᵀ(Rᵀ x̃₂) + Zᵀ R S(x̃₁), stacked 3I×3."""
    x, z, _, X, Z = _parts(Yn)
    Sz1 = _skews(z @ R)
    Sx = _skews(x)
    K = -np.einsum("nki,nkl->nil", X, Sz1) + np.einsum("nki,kl,nlm->nim", Z, R, Sx)
    return K.reshape(-1, 3)


def _sampson(p: np.ndarray, Yn: np.ndarray, Sn: np.ndarray) -> float:
    """First-order χ² Σ cᵀ(B Σ Bᵀ)⁻¹c of the constraints at p (normalised observations)."""
    c = affine_constraints(p, Yn)
    B = affine_jacobian_y(p, Yn)
    S = B @ Sn @ np.swapaxes(B, 1, 2)
    try:
        return float(np.einsum("ni,ni->", c, np.linalg.solve(S, c[..., None])[..., 0]))
    except np.linalg.LinAlgError:
        return np.inf


def _linear_essential(Yn: np.ndarray) -> np.ndarray | None:
    """E from the 3I ≥ 9 linear constraints c = (x̃₂ᵀ ⊗ Xᵀ + Zᵀ ⊗ x̃₁ᵀ) vec E (29.65), row-major
    vec here; None for I < 3."""
    if 3 * len(Yn) < 9:
        return None
    C = linear_constraint_matrix(Yn)
    E = np.linalg.svd(C)[2][-1].reshape(3, 3)
    U, _, Vt = np.linalg.svd(E)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt


def linear_constraint_matrix(Yn: np.ndarray) -> np.ndarray:
    """The 3I×9 matrix C with C vec(E) = stacked c_i (E row-major), conditioned row-wise."""
    x, z, _, X, Z = _parts(Yn)
    # c_i = Σ_kl E_kl (X_k· z_l + Z_l· x_k): ∂c_i/∂E_kl = X[k, i] z_l + Z[l, i] x_k
    C = np.einsum("nki,nl->nikl", X, z) + np.einsum("nli,nk->nikl", Z, x)
    C = C.reshape(-1, 9)
    return C / np.maximum(np.linalg.norm(C, axis=1, keepdims=True), 1e-300)


def _decompose(E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One (R, b) with E ∝ S(b) Rᵀ (the others follow by the four-fold ambiguity)."""
    U, _, Vt = np.linalg.svd(E)
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    Rt = U @ W @ Vt                  # Rᵀ
    b = U[:, 2]
    return Rt.T, b


def _rodrigues(r: np.ndarray) -> np.ndarray:
    """exp(S(r)) (Rodrigues' formula)."""
    th = float(np.linalg.norm(r))
    S = skew(r)
    if th < 1e-8:
        return np.eye(3) + S + 0.5 * S @ S
    return np.eye(3) + np.sin(th) / th * S + (1 - np.cos(th)) / th ** 2 * S @ S


def _refine_algebraic(R: np.ndarray, b: np.ndarray, Yn: np.ndarray,
                      iterations: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg–Marquardt on the algebraic residuals c (29.62) with the tangent Jacobian
    (29.146): a cheap local refinement of a candidate start (same updates as the manifolds:
    R ← exp(S(δr)) R, b ← N(b + J_b δb))."""
    parts = _parts(Yn)
    p = np.r_[R.ravel(), b]
    c = affine_constraints(p, Yn, parts).ravel()
    cost, mu = float(c @ c), 1e-3
    for _ in range(iterations):
        D = affine_jacobian_pose(p, Yn, parts).reshape(-1, 5)       # [δb, δr]
        N = D.T @ D
        g = D.T @ c
        Jb = tangent_basis(p[9:])
        while True:
            floor = 1e-12 * float(np.trace(N)) / 5 + 1e-300
            step = -np.linalg.solve(N + mu * np.diag(np.diag(N) + floor), g)
            bn = p[9:] + Jb @ step[:2]
            q = np.r_[(_rodrigues(step[2:]) @ p[:9].reshape(3, 3)).ravel(),
                      bn / np.linalg.norm(bn)]
            cq = affine_constraints(q, Yn, parts).ravel()
            if cq @ cq < cost or mu > 1e8:
                break
            mu *= 10
        if not cq @ cq < cost:
            break
        done = cost - float(cq @ cq) <= 1e-6 * cost
        p, c, cost, mu = q, cq, float(cq @ cq), max(mu / 10, 1e-9)
        if done or cost == 0:
            break
    return p[:9].reshape(3, 3), p[9:]


def general_start(Yn: np.ndarray, Sn: np.ndarray, R_rotation: np.ndarray,
                  dof_alpha: float = 0.001) -> dict:
    """Start for the general model: candidate rotations (the linear E for I ≥ 3, the
    rotation-only estimate, and it composed with the 24 rotations of the cube), each refined
    by minimising the smallest singular value of K(R) (b its singular vector); the candidate
    with the most correspondences in front of both cameras after resolving its four-fold
    ambiguity (cheirality), then the smallest first-order χ², wins (for I ≥ 4 the search ends
    at the first candidate with all in front that passes the χ² test at level ``dof_alpha``).
    Distinct candidates that fit as well are returned as ``alternatives``."""
    n = len(Yn)
    dof = 3 * n - 5
    good = float(stats.chi2.isf(dof_alpha, dof)) if dof > 0 else 0.0
    starts: list[np.ndarray] = []
    E0 = _linear_essential(Yn)
    if E0 is not None:
        starts.append(_decompose(E0)[0])
    starts.append(R_rotation)
    group = Rotation.create_group("O")
    order = np.argsort(group.magnitude(), kind="stable")[1:]          # without the identity
    starts += [G @ R_rotation for G in group.as_matrix()[order]]

    candidates: list[tuple[int, float, np.ndarray, np.ndarray]] = []
    tried = 0
    for R0 in starts:
        check_deadline()
        tried += 1
        b0 = np.linalg.svd(_baseline_matrix(R0, Yn))[2][-1]
        R, b = _refine_algebraic(R0, b0, Yn)
        chi2 = _sampson(np.r_[R.ravel(), b], Yn, Sn)
        score, R, b = _resolve_fourfold(R, b, Yn)
        candidates.append((score, chi2, R, b))
        if n >= 4 and score == n and chi2 <= good:
            break
    candidates.sort(key=lambda c: (-c[0], c[1]))
    score, chi2, R, b = candidates[0]
    alternatives: list[dict] = []
    for sc, ch, Rc, bc in candidates[1:]:
        distinct = all(Rotation.from_matrix(Rc @ a["R"].T).magnitude() > 1e-3
                       or bc @ a["b"] < 1 - 1e-6
                       for a in [{"R": R, "b": b}, *alternatives])
        if distinct and sc == score and ch <= good:
            alternatives.append({"R": Rc, "b": bc, "first_order_chi2": ch, "in_front": sc})
    for a in alternatives:
        a["rotation_vector"] = Rotation.from_matrix(a["R"]).as_rotvec()
    return {"R": R, "b": b, "first_order_chi2": chi2, "starts_tried": tried,
            "in_front": score, "alternatives": alternatives,
            "alternatives_description": "other poses (R, b) that fit the correspondences as well "
                                        "(first-order χ² below the 1 − 0.001 quantile of "
                                        "χ²(3I − 5), as many in front of both cameras): with "
                                        "little redundancy the data may not decide between "
                                        "them; empty when the solution is unique"}

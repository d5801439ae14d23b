"""Depths of the two rays of a correspondence and the four-fold ambiguity of E resolved
by cheirality (points in front of both cameras)."""

from __future__ import annotations

import numpy as np

from .affine_epipolar import _hom


def depths(R: np.ndarray, b: np.ndarray, Yn: np.ndarray) -> np.ndarray:
    """(λ₁, λ₂) per correspondence with X = λ₁ x̃₁ and R(X − b) = λ₂ x̃₂ (least squares of
    λ₁ R x̃₁ − λ₂ x̃₂ = R b): both positive = in front of both cameras (cheirality); NaN for
    parallel rays (depth undetermined)."""
    n = len(Yn)
    x = _hom(Yn[:, :2])
    z = _hom(Yn[:, 2:4])
    M = np.stack([x @ R.T, -z], axis=2)                    # n×3×2
    rhs = np.broadcast_to(R @ b, (n, 3))
    MtM = np.swapaxes(M, 1, 2) @ M
    det = np.linalg.det(MtM)
    regular = det > 1e-14 * np.einsum("nii->n", MtM) ** 2     # parallel rays: no depth
    lam = np.full((n, 2), np.nan)
    rhs_n = np.einsum("nki,nk->ni", M, rhs)
    lam[regular] = np.linalg.solve(MtM[regular], rhs_n[regular][..., None])[..., 0]
    return lam


def _resolve_fourfold(R: np.ndarray, b: np.ndarray, Yn: np.ndarray):
    """Of the four (R, b) with the same E up to sign — (R, ±b), (R (2bbᵀ − I), ±b) — the one
    with the most correspondences in front of both cameras."""
    Rt = R @ (2 * np.outer(b, b) - np.eye(3))
    best = None
    for Rc in (R, Rt):
        for bc in (b, -b):
            lam = depths(Rc, bc, Yn)
            score = int(np.sum(np.all(lam > 0, axis=1)))
            if best is None or score > best[0]:
                best = (score, Rc, bc)
    return best

"""The general relative pose model: the three affine epipolar constraints per
correspondence c = Xᵀ E x̃₂ + Zᵀ Eᵀ x̃₁ (Förstner (29.60)–(29.62), Eichhardt–Chetverikov)
with their Jacobians (29.138), (29.146) corrected, and the observation block on
SO(3) × S²."""

from __future__ import annotations

import numpy as np

from ...covariance import ObservationCovariance
from ...manifolds import ParameterSpace, Rotation3, UnitVector, skew, tangent_basis
from ...observation_block import ObservationBlock
from .correspondences import Correspondences


def _parts(Yn: np.ndarray):
    """x̃₁, x̃₂, A, X, Z of (29.60)–(29.62) per correspondence."""
    n = len(Yn)
    x, z = _hom(Yn[:, :2]), _hom(Yn[:, 2:4])
    A = Yn[:, 4:].reshape(n, 2, 2).transpose(0, 2, 1)
    X = np.zeros((n, 3, 3))
    X[:, [0, 1, 2], [0, 1, 2]] = 1.0
    X[:, :2, 2] = x[:, :2]
    Z = X.copy()
    Z[:, :2, :2], Z[:, :2, 2] = A, z[:, :2]
    return x, z, A, X, Z


def _hom(P: np.ndarray) -> np.ndarray:
    """Homogeneous [x, y, 1] rows."""
    out = np.ones((len(P), 3))
    out[:, :2] = P
    return out


def _skews(V: np.ndarray) -> np.ndarray:
    """S(v) for every row v of V (n×3 → n×3×3)."""
    out = np.zeros((len(V), 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -V[:, 2], V[:, 1], -V[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = V[:, 2], -V[:, 1], V[:, 0]
    return out


def _pose(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    R = p[:9].reshape(3, 3)
    b = p[9:12]
    return R, b, skew(b) @ R.T


def affine_constraints(p: np.ndarray, Yn: np.ndarray, parts=None) -> np.ndarray:
    """c_i = X_iᵀ E x̃₂ + Z_iᵀ Eᵀ x̃₁ (29.62), I×3, for p = [vec R (row-major), b] and
    normalised observations Yn (I×8) (``parts``: ``_parts(Yn)`` if already computed)."""
    x, z, _, X, Z = parts or _parts(Yn)
    _, _, E = _pose(p)
    return (np.einsum("nki,kl,nl->ni", X, E, z) + np.einsum("nki,lk,nl->ni", Z, E, x))


def affine_jacobian_y(p: np.ndarray, Yn: np.ndarray) -> np.ndarray:
    """∂c/∂y (I×3×8), y = [x₁, y₁, x₂, y₂, vec A]: Förstner's (29.138) B_rᵀ for [vec A, x₂],
    [[I₂ ⊗ l_hᵀ, E₁:₂,₁:₂], [0ᵀ, 2 l_hᵀ]] with l = Eᵀ x̃₁ (the printed (29.125) has l₂ for I₂),
    completed by the image-1 point: [[Aᵀ E₁:₂,₁:₂ᵀ], [2 (E x̃₂)₁:₂ᵀ]]."""
    x, z, A, _, _ = _parts(Yn)
    _, _, E = _pose(p)
    n = len(Yn)
    lh = (x @ E)[:, :2]                 # (Eᵀ x̃₁)₁:₂
    mh = (z @ E.T)[:, :2]               # (E x̃₂)₁:₂
    B = np.zeros((n, 3, 8))
    B[:, :2, :2] = np.einsum("nki,lk->nil", A, E[:2, :2])       # Aᵀ E₁:₂,₁:₂ᵀ
    B[:, 2, :2] = 2 * mh
    B[:, :2, 2:4] = E[:2, :2]
    B[:, 2, 2:4] = 2 * lh
    B[:, 0, 4:6] = lh                   # I₂ ⊗ l_hᵀ (column-wise vec A)
    B[:, 1, 6:8] = lh
    return B


def affine_jacobian_pose(p: np.ndarray, Yn: np.ndarray, parts=None) -> np.ndarray:
    """∂c/∂[δb, δr] (I×3×5) in tangent coordinates (b ← N(b + J_b δb), R ← exp(S(δr)) R):
    Förstner (29.146), corrected (Alg. 6 lines 13/14):
    D = [(Xᵀ Sᵀ(Rᵀ x̃₂) + Zᵀ R S(x̃₁)) J_b | Xᵀ E S(x̃₂) + Zᵀ Sᵀ(Eᵀ x̃₁)]
    (printed: Sᵀ(R x̃₂) and E Sᵀ(x̃₂), both wrong)."""
    x, z, _, X, Z = parts or _parts(Yn)
    R, b, E = _pose(p)
    Jb = tangent_basis(b / np.linalg.norm(b))
    Sz1 = _skews(z @ R)                  # S(Rᵀ x̃₂)
    Sx = _skews(x)                       # S(x̃₁)
    Sz = _skews(z)                       # S(x̃₂)
    Sl = _skews(x @ E)                   # S(Eᵀ x̃₁)
    Kb = -np.einsum("nki,nkl->nil", X, Sz1) + np.einsum("nki,kl,nlm->nim", Z, R, Sx)
    Kr = np.einsum("nki,kl,nlm->nim", X, E, Sz) - np.einsum("nki,nkl->nil", Z, Sl)
    return np.concatenate([Kb @ Jb, Kr], axis=2)


def _ambient(D_tangent: np.ndarray, P: np.ndarray) -> np.ndarray:
    """An ambient Jacobian G with G P = D for the solver, which uses only ∂g/∂x · ∂x/∂δ
    (P has full column rank, so G = D P⁺ is exact for that product)."""
    return D_tangent @ np.linalg.pinv(P)


def _general_block(C: Correspondences, cov: ObservationCovariance) -> ObservationBlock:
    T = C.T
    space = _general_space()

    def g(p, Y):
        return affine_constraints(p, C.normalised(Y))

    def gx(p, Y):
        D = affine_jacobian_pose(p, C.normalised(Y))
        Dt = np.concatenate([D[:, :, 2:], D[:, :, :2]], axis=2)   # order [δr, δb]
        return _ambient(Dt, space.ambient_jacobian(p))

    def gy(p, Y):
        return affine_jacobian_y(p, C.normalised(Y)) @ T

    return ObservationBlock(g, gx, gy, C.Y, cov, ("correspondences",))


def _general_space() -> ParameterSpace:
    return ParameterSpace([Rotation3(), UnitVector(3)])

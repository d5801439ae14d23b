"""The rotation-only (zero-baseline) relative pose model: x̃₂ ≅ R x̃₁ and A the local
affinity of the homography H = R (Förstner (29.220), ch. 37.4), six constraints per
correspondence, with their Jacobians and the observation block on SO(3)."""

from __future__ import annotations

import numpy as np

from ...covariance import ObservationCovariance
from ...manifolds import ParameterSpace, Rotation3, skew
from ...matching.affinity import affinity_at, affinity_dx
from ...observation_block import ObservationBlock
from .affine_epipolar import _ambient, _hom, _skews
from .correspondences import Correspondences


def rotation_constraints(R: np.ndarray, Yn: np.ndarray) -> np.ndarray:
    """g_i = [π(R x̃₁) − x₂; vec(J(x₁)) − vec A] (I×6), J = (R₁:₂,₁:₂ − π(Rx̃₁) R₃,₁:₂)/w,
    w = (R x̃₁)₃: the local affinity of the homography R, Förstner (29.220)."""
    n = len(Yn)
    zp, J, _ = affinity_at(R, Yn[:, :2])
    return np.c_[zp - Yn[:, 2:4], J.transpose(0, 2, 1).reshape(n, 4) - Yn[:, 4:]]


def rotation_jacobian_y(R: np.ndarray, Yn: np.ndarray) -> np.ndarray:
    """∂g/∂y (I×6×8): ∂π/∂x₁ = J, ∂J_ij/∂x_k = −(J_ik R_3j + J_ij R_3k)/w, −I for x₂ and A."""
    n = len(Yn)
    _, J, w = affinity_at(R, Yn[:, :2])
    dJ = affinity_dx(R, J, w)
    B = np.zeros((n, 6, 8))
    B[:, :2, :2] = J
    B[:, :2, 2:4] = -np.eye(2)
    B[:, 2:, :2] = dJ.transpose(0, 2, 1, 3).reshape(n, 4, 2)      # rows in column-wise order
    B[:, 2:, 4:] = -np.eye(4)
    return B


def rotation_jacobian_r(R: np.ndarray, Yn: np.ndarray) -> np.ndarray:
    """∂g/∂δr (I×6×3) for R ← exp(S(δr)) R: dq = −S(q) δr, dH_{:,j} = −S(H_{:,j}) δr."""
    n = len(Yn)
    q = _hom(Yn[:, :2]) @ R.T
    zp, J, w = affinity_at(R, Yn[:, :2])
    dq = -_skews(q)                           # n×3×3
    dzp = (dq[:, :2] - zp[:, :, None] * dq[:, 2:3]) / w[:, None, None]
    dH = np.stack([-skew(R[:, j]) for j in range(2)])              # j×3×3: d(H_{:,j})
    # dJ_ij = (dH_ij − dzp_i H_3j − zp_i dH_3j)/w − J_ij dw/w
    dJ = (dH[None, :, :2].transpose(0, 2, 1, 3)
          - np.einsum("nia,j->nija", dzp, R[2, :2])
          - np.einsum("ni,ja->nija", zp, dH[:, 2])) / w[:, None, None, None] \
        - np.einsum("nij,na->nija", J, dq[:, 2]) / w[:, None, None, None]
    out = np.zeros((n, 6, 3))
    out[:, :2] = dzp
    out[:, 2:] = dJ.transpose(0, 2, 1, 3).reshape(n, 4, 3)
    return out


def _rotation_block(C: Correspondences, cov: ObservationCovariance) -> ObservationBlock:
    space = ParameterSpace([Rotation3()])

    def g(p, Y):
        return rotation_constraints(p.reshape(3, 3), C.normalised(Y))

    def gx(p, Y):
        return _ambient(rotation_jacobian_r(p.reshape(3, 3), C.normalised(Y)),
                        space.ambient_jacobian(p))

    def gy(p, Y):
        return rotation_jacobian_y(p.reshape(3, 3), C.normalised(Y)) @ C.T

    return ObservationBlock(g, gx, gy, C.Y, cov, ("correspondences",))

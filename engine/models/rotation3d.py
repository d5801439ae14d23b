"""Jacobians of rotations in 3-D (SO(3)) for the left-multiplied small rotation
R ← exp(S(δr)) R of the manifolds: the left Jacobian of the rotation vector (Förstner (18.58))
and the derivative of the unit quaternion, shared by the 3-D transformations and the relative
pose."""

from __future__ import annotations

import numpy as np

from ..manifolds import skew


def left_jacobian(r: np.ndarray) -> np.ndarray:
    """J_l(r) = I + (1 − cos θ)/θ² S + (θ − sin θ)/θ³ S², exp(S(r + dr)) ≈ exp(S(J_l dr))
    exp(S(r)) (Förstner (18.58) with its erratum: (θ − sin θ)/θ³, not (1 − sin θ)/θ³)."""
    th = float(np.linalg.norm(r))
    S = skew(r)
    if th < 1e-6:
        return np.eye(3) + 0.5 * S + S @ S / 6.0
    return (np.eye(3) + (1 - np.cos(th)) / th ** 2 * S
            + (th - np.sin(th)) / th ** 3 * S @ S)


def quaternion_jacobian(q: np.ndarray) -> np.ndarray:
    """∂q/∂δr of q(exp(S(δr)) R) = q_δ ⊗ q, q = [w, x, y, z] (Hamilton, scalar first):
    ½ [−vᵀ; w I − S(v)]."""
    w, v = q[0], q[1:]
    return 0.5 * np.vstack([-v[None, :], w * np.eye(3) - skew(v)])

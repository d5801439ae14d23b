"""Planes in Hessian form n·x = d as observations: checked input, the covariance in the
minimal representation (tangent space of the unit normal plus d) and the unit-normal helpers
of the plane constraints (Förstner ch. 19.5)."""

from __future__ import annotations

import numpy as np

from ...errors import InvalidInput


def _tangent_basis(n: np.ndarray) -> np.ndarray:
    """(I, 3, 2) orthonormal bases of the planes ⟂ the unit vectors n (I, 3)."""
    a = np.where(np.abs(n[:, [0]]) < 0.9, np.eye(3)[0], np.eye(3)[1])
    q1 = np.cross(n, a)
    q1 /= np.linalg.norm(q1, axis=1, keepdims=True)
    q2 = np.cross(n, q1)
    return np.stack([q1, q2], axis=2)


def _unit(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """n̂ = n/|n| and ∂n̂/∂n = (I − n̂n̂ᵀ)/|n| (I, 3, 3)."""
    r = np.linalg.norm(n, axis=1)
    u = n / r[:, None]
    P = (np.eye(3) - u[:, :, None] * u[:, None, :]) / r[:, None, None]
    return u, P


def as_planes(planes, path: tuple = ("planes",)) -> np.ndarray:
    """(I, 4) planes [nx, ny, nz, d]; |n| must be 1 within 1e-4 and is then normalised."""
    try:
        A = np.asarray(planes, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput("planes must be lists [nx, ny, nz, d]", path=path) from exc
    if A.ndim != 2 or A.shape[1] != 4:
        raise InvalidInput(f"planes must be lists [nx, ny, nz, d], got shape {A.shape}",
                           path=path)
    if not np.all(np.isfinite(A)):
        i = int(np.argwhere(~np.isfinite(A))[0, 0])
        raise InvalidInput("a plane contains a non-finite number", path=(*path, i))
    r = np.linalg.norm(A[:, :3], axis=1)
    bad = np.abs(r - 1) > 1e-4
    if bad.any():
        i = int(np.argmax(bad))
        raise InvalidInput(f"plane {i} is not in Hessian form: |n| = {r[i]:.6g}, must be 1",
                           path=(*path, i))
    return A / r[:, None]


def plane_covariance_blocks(cov, A: np.ndarray, path: tuple) -> np.ndarray:
    """(I, 4, 4) covariances projected onto the tangent space of the unit normal plus d:
    P Σ P, P = diag(I − n nᵀ, 1) (the minimal representation; rank ≤ 3). ``None``: fixed."""
    n = len(A)
    if cov is None:
        return np.zeros((n, 4, 4))
    C = np.asarray(cov, dtype=float)
    if C.shape != (n, 4, 4) or not np.all(np.isfinite(C)):
        raise InvalidInput(f"a plane covariance must be a finite 4×4 matrix per plane (got "
                           f"shape {C.shape})", path=path)
    P = np.zeros((n, 4, 4))
    P[:, :3, :3] = np.eye(3) - A[:, :3, None] * A[:, None, :3]
    P[:, 3, 3] = 1.0
    C = P @ (0.5 * (C + np.swapaxes(C, 1, 2))) @ P
    return 0.5 * (C + np.swapaxes(C, 1, 2))

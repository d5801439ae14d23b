"""Standard error ellipses (2D) and ellipsoids (3D) of stacks of point covariances."""

from __future__ import annotations

import numpy as np

from .result import ErrorEllipses


def error_ellipses(cov: np.ndarray, cov_emp: np.ndarray | None, unit: float
                   ) -> ErrorEllipses | None:
    """Standard ellipses / ellipsoids of a stack of 2×2 / 3×3 covariances; azimuth of the
    major axis (2D) in [0, π) divided by ``unit`` (radians per angle unit)."""
    d = cov.shape[-1]
    if d == 1:
        return None
    lam, V = np.linalg.eigh(cov)
    lam, V = lam[:, ::-1], V[:, :, ::-1]
    semi = np.sqrt(np.clip(lam, 0.0, None))
    zero = ~(np.abs(cov).reshape(len(cov), -1).max(axis=1) > 0)
    V[zero] = np.eye(d)
    az = None
    if d == 2:
        az = np.mod(np.arctan2(V[:, 0, 0], V[:, 1, 0]), np.pi)
        az[zero] = 0.0
        az = az / unit
    semi_e = None
    if cov_emp is not None:
        semi_e = np.sqrt(np.clip(np.linalg.eigvalsh(cov_emp)[:, ::-1], 0.0, None))
    return ErrorEllipses(semi_axes=semi, axes=V, azimuth=az, semi_axes_empirical=semi_e)

"""Affine correspondences of two calibrated views as observations: the validated
points and local affinities (Förstner (29.14), (29.19)), the map from pixels to normalised
coordinates by the calibration matrices, and their 8×8 covariance blocks."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ...covariance import ObservationCovariance
from ...errors import (
    InvalidCovariance,
    InvalidInput,
    NotEnoughObservations,
)
from ...groups import Groups
from ...propagation.common import finite_array


@dataclass
class Correspondences:
    """Validated affine correspondences: observations (I×8, the user's units) and the linear
    map to normalised coordinates y_n = y T̃ᵀ + t̃ (shared by all correspondences)."""

    Y: np.ndarray
    T: np.ndarray
    t: np.ndarray

    @property
    def n(self) -> int:
        return len(self.Y)

    def normalised(self, Y: np.ndarray) -> np.ndarray:
        return Y @ self.T.T + self.t


def _calibration(K, path: tuple) -> tuple[np.ndarray, np.ndarray]:
    """M, m with x_normalised = M x_pixel + m from K (3×3, upper part affine: last row
    ∝ [0, 0, 1])."""
    if K is None:
        return np.eye(2), np.zeros(2)
    K = finite_array(K, path, "calibration matrix", (3, 3))
    if K[2, 2] == 0 or np.any(K[2, :2] != 0):
        raise InvalidInput("the calibration matrix must have last row [0, 0, k] with k ≠ 0",
                           path=path)
    K = K / K[2, 2]
    M = K[:2, :2]
    det = float(np.linalg.det(M))
    if not abs(det) > 1e-12 * max(float(np.max(np.abs(M))), 1e-300) ** 2:
        raise InvalidInput("the calibration matrix is singular", path=path)
    Mi = np.linalg.inv(M)
    return Mi, -Mi @ K[:2, 2]


def correspondences(points1, points2, affinities, K1=None, K2=None,
                    path: tuple = ("correspondences",)) -> Correspondences:
    """Validate I ≥ 2 correspondences: ``points1``, ``points2`` (I×2), ``affinities``
    (I×2×2, A[r][c], mapping image-1 to image-2 neighbourhoods), optional calibration
    matrices. A singular affinity is refused (it maps a neighbourhood onto a line)."""
    try:
        n = len(points1)
        lengths = (len(points2), len(affinities))
    except TypeError as exc:
        raise InvalidInput("points1, points2 and affinities must be lists", path=path) from exc
    if n < 2:
        raise NotEnoughObservations(
            f"a relative pose (5 degrees of freedom) needs at least 2 affine correspondences "
            f"(3 constraints each), got {n}", path=path)
    if lengths != (n, n):
        raise InvalidInput(f"points1, points2 and affinities must be equally long, got {n}, "
                           f"{lengths[0]}, {lengths[1]}", path=path)
    x1 = np.array([finite_array(v, (*path, i, "point1"), "point1", (2,))
                   for i, v in enumerate(points1)])
    x2 = np.array([finite_array(v, (*path, i, "point2"), "point2", (2,))
                   for i, v in enumerate(points2)])
    A = np.array([finite_array(v, (*path, i, "affinity"), "affinity", (2, 2))
                  for i, v in enumerate(affinities)])
    scale = np.max(np.abs(A), axis=(1, 2))
    det = np.linalg.det(A)
    bad = ~(np.abs(det) > 1e-10 * np.maximum(scale, 1e-300) ** 2)
    if bad.any():
        i = int(np.argmax(bad))
        raise InvalidInput(f"the affinity of correspondence {i} is singular (det {det[i]:.3g}):"
                           " it maps a neighbourhood onto a line or a point",
                           path=(*path, i, "affinity"))
    M1, m1 = _calibration(K1, ("K1",))
    M2, m2 = _calibration(K2, ("K2",))
    T = np.zeros((8, 8))
    T[:2, :2], T[2:4, 2:4] = M1, M2
    T[4:, 4:] = np.kron(np.linalg.inv(M1).T, M2)       # vec(M₂ A M₁⁻¹), column-wise
    t = np.r_[m1, m2, np.zeros(4)]
    Y = np.c_[x1, x2, A.transpose(0, 2, 1).reshape(n, 4)]
    return Correspondences(Y, T, t)


def correspondence_covariance(n: int, *, blocks: Sequence | None = None,
                              point1: Sequence | None = None, point2: Sequence | None = None,
                              affinity: Sequence | None = None,
                              sigma_point: float | None = None,
                              sigma_affinity: float | None = None,
                              path: tuple = ("correspondences",)) -> ObservationCovariance:
    """Σ of the I·8 observations in 8×8 blocks, per correspondence i either ``blocks[i]`` (8×8
    over [x₁, y₁, x₂, y₂, a₁₁, a₂₁, a₁₂, a₂₂]) or assembled from ``point1[i]``, ``point2[i]``
    (2×2) and ``affinity[i]`` (4×4, column-wise vec A), each falling back to σ²I of
    ``sigma_point`` / ``sigma_affinity`` (uncorrelated blocks). Entries may be None lists.
    Positive semi-definite (a singular block holds values fixed)."""
    out = np.zeros((n, 8, 8))

    def item(seq, i):
        return None if seq is None or i >= len(seq) else seq[i]

    for name, s in (("sigma_point", sigma_point), ("sigma_affinity", sigma_affinity)):
        if s is not None and not (np.isfinite(s) and s > 0):
            raise InvalidInput(f"{name} must be positive, got {s}", path=("std_model", name))
    for i in range(n):
        p = (*path, i)
        full = item(blocks, i)
        if full is not None:
            out[i] = finite_array(full, (*p, "covariance"), "covariance", (8, 8))
            continue
        for sl, given, sigma, size, name, default in (
                (slice(0, 2), item(point1, i), sigma_point, 2, "point1_covariance",
                 "sigma_point"),
                (slice(2, 4), item(point2, i), sigma_point, 2, "point2_covariance",
                 "sigma_point"),
                (slice(4, 8), item(affinity, i), sigma_affinity, 4, "affinity_covariance",
                 "sigma_affinity")):
            if given is not None:
                out[i, sl, sl] = finite_array(given, (*p, name), name, (size, size))
            elif sigma is not None:
                out[i, sl, sl] = sigma ** 2 * np.eye(size)
            else:
                raise InvalidInput(f"correspondence {i} has no uncertainty for its {name[:-11]}:"
                                   f" give {name} (or covariance) or the request's "
                                   f"std_model.{default}", path=(*p, name))
    for i, S in enumerate(out):
        where = (*path, i, _cov_field(blocks, point1, point2, affinity, i, S))
        if np.max(np.abs(S - S.T)) > 1e-9 * (np.max(np.abs(S)) + 1e-300):
            raise InvalidCovariance(f"the covariance of correspondence {i} is not symmetric",
                                    path=where)
        w = np.linalg.eigvalsh(0.5 * (S + S.T))
        if w[0] < -1e-12 * 8 * max(abs(w[-1]), 1e-300):
            raise InvalidCovariance(f"the covariance of correspondence {i} is not positive "
                                    f"semi-definite (smallest eigenvalue {w[0]:.3g})",
                                    path=where)
        if not w[-1] > 0:
            raise InvalidCovariance(f"the covariance of correspondence {i} is zero", path=where)
    return ObservationCovariance("blocks", 8 * n, blocks={8: out}, groups=Groups.uniform(n, 8),
                                 allow_singular=True, path=path)


def _cov_field(blocks, point1, point2, affinity, i: int, S: np.ndarray) -> str:
    """The field of correspondence i whose matrix is not a covariance."""
    if blocks is not None and i < len(blocks) and blocks[i] is not None:
        return "covariance"
    for sl, seq, name in ((slice(0, 2), point1, "point1_covariance"),
                          (slice(2, 4), point2, "point2_covariance"),
                          (slice(4, 8), affinity, "affinity_covariance")):
        B = S[sl, sl]
        if seq is not None and i < len(seq) and seq[i] is not None and (
                np.max(np.abs(B - B.T)) > 1e-9 * (np.max(np.abs(B)) + 1e-300)
                or np.linalg.eigvalsh(0.5 * (B + B.T))[0]
                < -1e-12 * B.shape[0] * max(np.max(np.abs(B)), 1e-300)):
            return name
    return "covariance"

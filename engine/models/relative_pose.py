"""Relative pose of two calibrated views from affine correspondences (Förstner ch. 29, with its
Jacobians corrected), with zero-baseline detection (Förstner ch. 37).

Conventions. Camera 1 is [I | 0]; a point X (camera-1 frame) is X₂ = R (X − b) in camera 2,
so b is the direction of the second projection centre in the camera-1 frame (|b| = 1: the
scale is not observable) and E = S(b) Rᵀ (29.8)–(29.10) with x̃₁ᵀ E x̃₂ = 0 for homogeneous
normalised image points x̃ = [x, y, 1] (x = X₁/X₃, y = X₂/X₃; the camera looks along +z).
OpenCV's convention X₂ = R X + t has the same R and t = −R b.

An affine correspondence i is one observation group of 8 values
y_i = [x₁, y₁, x₂, y₂, a₁₁, a₂₁, a₁₂, a₂₂]: the point in image 1, in image 2, and the local
affinity A (column-wise vectorised, Förstner's convention (29.19)) that maps image-1 neighbourhoods
to image 2, dx₂ = A dx₁ (29.14). Pixel coordinates with calibration matrices K₁, K₂ (last row
[0, 0, 1] after scaling) are mapped linearly to normalised ones inside the constraints, so
residuals and fitted values stay in the units given.

General model: the three constraints per correspondence (Eichhardt–Chetverikov; Förstner
(29.60)–(29.62)) c = Xᵀ E x̃₂ + Zᵀ Eᵀ x̃₁ = 0 with X = [[I₂, x₁], [0ᵀ, 1]],
Z = [[A, x₂], [0ᵀ, 1]]: rows 1–2 (E x̃₂)₁:₂ + Aᵀ (Eᵀ x̃₁)₁:₂, row 3 twice the epipolar
constraint. Parameters on manifolds: R ← exp(S(δr)) R (left small rotation, (29.102)) and
b ← N(b + J_b δb), J_b = null(bᵀ) (29.103)–(29.105). Redundancy 3I − 5.

Rotation-only model (b = 0, Förstner ch. 37.4: the ML model with the baseline removed, not the
E-based N_pp whose value depends on the arbitrary b): x̃₂ ≅ R x̃₁ and A = the local affinity
of the homography H = R at x₁ (29.220), six constraints per correspondence, redundancy 6I − 3.

Zero-baseline test: H0 "b = 0" is the rotation-only model; its weighted sum of squared
residuals Ω₀ ~ χ²(6I − 3) under H0 (8 values per correspondence minus the 2 of its ray,
minus the 3 of R). Ω₀ above the 1 − α quantile rejects H0. The Förstner's own indicator, the
singular values of the linear constraint matrix (three ≈ 0 for a pure rotation, (37.13)–
(37.17) carried over to affine constraints), is reported beside it."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats
from scipy.spatial.transform import Rotation

from ..covariance import ObservationCovariance
from ..deadline import check_deadline
from ..errors import (
    DegenerateConfiguration,
    EngineError,
    InvalidCovariance,
    InvalidInput,
    NotEnoughObservations,
)
from ..gauss_helmert import fit_gauss_helmert_blocks
from ..groups import Groups
from ..manifolds import ParameterSpace, Rotation3, UnitVector, skew, tangent_basis
from ..matching.affinity import affinity_at, affinity_dx
from ..observation_block import ObservationBlock
from ..problem import _PointRows
from ..propagation.common import finite_array
from ..result import EstimationResult, TestOptions
from .base import GeometryBlock, present
from .transform3d import left_jacobian, quaternion_jacobian

GENERAL_NAMES = ("rx", "ry", "rz", "bx", "by", "bz")
ROTATION_NAMES = ("rx", "ry", "rz")
MODELS = ("auto", "general", "rotation_only")
OBSERVATION_ORDER = ("x1", "y1", "x2", "y2", "a11", "a21", "a12", "a22")
GENERAL_REPRESENTATION = (
    "relative pose X₂ = R (X − b) (camera 1 = [I | 0], E = S(b) Rᵀ): rotation vector "
    "(rx, ry, rz) of R (radians) and the unit baseline direction (bx, by, bz) in the camera-1 "
    "frame; the covariance of the rotation part is that of the left-multiplied small rotation "
    "δr, R̂ = exp(S(δr)) R (not that of the rotation vector); the 3×3 covariance of b is "
    "singular along b (2 degrees of freedom, see geometry.pose for the 5×5 tangent covariance)")
ROTATION_REPRESENTATION = (
    "rotation-only relative pose X₂ = R X (zero baseline): rotation vector (rx, ry, rz) of R "
    "(radians); its covariance is that of the left-multiplied small rotation δr, "
    "R̂ = exp(S(δr)) R")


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
            raise InvalidInput(f"{name} must be positive, got {s}", path=("covariance", name))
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
                                   f"covariance.{default}", path=(*p, name))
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


# -- general model: the affine epipolar constraints (29.62) ------------------------------------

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


# -- rotation-only model: x̃₂ ≅ R x̃₁, A = local affinity of H = R (29.220) ---------------------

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


# -- start values ----------------------------------------------------------------------------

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


# -- the estimate ----------------------------------------------------------------------------

def _normalised_blocks(C: Correspondences, cov: ObservationCovariance) -> np.ndarray:
    S = cov.group_blocks(Groups.uniform(C.n, 8))[8]
    return C.T @ S @ C.T.T


def _rotation_geometry(R: np.ndarray, n_report: int) -> list[GeometryBlock]:
    r = Rotation.from_matrix(R).as_rotvec()
    q = Rotation.from_matrix(R).as_quat(scalar_first=True)
    if q[0] < 0:
        q = -q
    Jr = np.zeros((3, n_report))
    Jr[:, :3] = np.linalg.inv(left_jacobian(r))
    Jq = np.zeros((4, n_report))
    Jq[:, :3] = quaternion_jacobian(q)
    Jm = np.zeros((9, n_report))
    for k in range(3):
        Jm[:, k] = (skew(np.eye(3)[k]) @ R).ravel()
    return [
        GeometryBlock("rotation_vector", [("rotation_vector", 3)], r, Jr,
                      "rotation vector r = θ·axis (radians) of R = exp(S(r)) (X₂ = R (X − b)),"
                      " with its own covariance J_l(r)⁻¹ Σ_δrδr J_l(r)⁻ᵀ"),
        GeometryBlock("rotation_matrix", [("matrix", 9)], R.ravel(), Jm,
                      "rotation matrix R row-major; covariance 9×9 of rank 3 from the small "
                      "rotation, ∂R/∂δr_k = S(e_k) R"),
        GeometryBlock("quaternion", [("quaternion", 4)], q, Jq,
                      "unit quaternion [w, x, y, z] of R (Hamilton, scalar first, w ≥ 0)"),
    ]


def _general_geometry(x: np.ndarray, C: Correspondences) -> list[GeometryBlock]:
    R, b, E = _pose(x)
    Jb = tangent_basis(b)
    Yn = C.normalised(C.Y)
    lam = depths(R, b, Yn)
    J5 = np.zeros((5, 6))
    J5[:3, :3] = np.eye(3)
    J5[3:, 3:] = Jb.T
    pose = GeometryBlock(
        "pose", [("small_rotation", 3), ("baseline_tangent", 2)], np.zeros(5), J5,
        "the 5 degrees of freedom: left small rotation δr (R̂ = exp(S(δr)) R, radians) and the "
        "baseline direction's tangent coordinates δb in baseline_tangent_basis (b̂ = N(b + J δb),"
        " radians); order [δr1, δr2, δr3, δb1, δb2]; this 5×5 covariance is regular",
        extra={"baseline_tangent_basis": Jb})
    Jt2 = np.zeros((2, 6))
    Jt2[:, 3:] = Jb.T
    tangent = GeometryBlock(
        "baseline_tangent", [("tangent", 2)], np.zeros(2), Jt2,
        "the baseline direction's 2 degrees of freedom: tangent coordinates δb (radians) in "
        "basis (columns: orthonormal, ⊥ b), b̂ = N(b + basis·δb); 2×2 regular covariance",
        extra={"basis": Jb})
    Jbase = np.zeros((3, 6))
    Jbase[:, 3:] = np.eye(3)
    baseline = GeometryBlock(
        "baseline", [("direction", 3)], b, Jbase,
        "unit baseline direction b (the second projection centre in the camera-1 frame, scale "
        "unobservable); covariance 3×3 of rank 2 (singular along b)")
    JE = np.zeros((9, 6))
    for k in range(3):
        JE[:, k] = (-E @ skew(np.eye(3)[k])).ravel()
        JE[:, 3 + k] = (skew(np.eye(3)[k]) @ R.T).ravel()
    ess = GeometryBlock("essential_matrix", [("matrix", 9)], E.ravel(), JE,
                        "E = S(b) Rᵀ row-major, x̃₁ᵀ E x̃₂ = 0 (normalised image points); "
                        "covariance 9×9 of rank 5")
    t = -R @ b
    Jt = np.zeros((3, 6))
    Jt[:, :3] = skew(R @ b)
    Jt[:, 3:] = -R
    trans = GeometryBlock("translation", [("direction", 3)], t, Jt,
                          "OpenCV convention X₂ = R X + t: t = −R b (unit)")
    geo = [pose, baseline, tangent, *_rotation_geometry(R, 6), ess, trans]
    geo[0].extra["depths"] = lam
    geo[0].extra["in_front"] = np.all(lam > 0, axis=1)
    return geo


def _zero_baseline_test(omega: float, n: int, alpha: float) -> dict:
    dof = 6 * n - 3
    crit = float(stats.chi2.isf(alpha, dof))
    return {"hypothesis": "zero baseline: the correspondences are explained by the rotation "
                          "alone (x̃₂ ≅ R x̃₁, A = local affinity of the homography H = R)",
            "statistic": float(omega), "distribution": f"chi2({dof})", "dof": dof,
            "critical_value": crit, "p_value": float(stats.chi2.sf(omega, dof)),
            "alpha": alpha, "accepted": bool(omega <= crit),
            "description": "Ω₀ = weighted sum of squared residuals of the rotation-only model "
                           "(6 constraints per correspondence, 3 parameters), one-sided "
                           "against the 1 − alpha quantile of χ²(6I − 3); assumes the stated "
                           "covariances (σ0 = 1)"}


def fit_relative_pose(points1, points2, affinities, covariance: ObservationCovariance, *,
                      K1=None, K2=None, model: str = "auto",
                      start: tuple[Sequence[float], Sequence[float]] | None = None,
                      options: TestOptions | None = None,
                      parameters_of_interest: Sequence[str | int] | None = None,
                      max_iterations: int = 100, tolerance: float = 1e-8) -> EstimationResult:
    """Relative pose (R, b) from I ≥ 2 affine correspondences, each one group of 8 observations
    [x₁, y₁, x₂, y₂, a₁₁, a₂₁, a₁₂, a₂₂] with ``covariance`` (I·8 values, point-major,
    diagonal or 8×8 blocks) in the units given (pixels when K1/K2 are given, else normalised).
    ``model``: ``auto`` (the rotation-only model when the zero-baseline test accepts it, else
    the general one), ``general`` or ``rotation_only``. ``start``: (rotation vector, baseline)
    for the general model (default: ``general_start``). Gauss–Helmert estimate with the full
    self-diagnosis (one 3-dim (general) or 6-dim (rotation-only) constraint group per
    correspondence); ``extras`` carry the geometry, the zero-baseline test and the start."""
    if model not in MODELS:
        raise InvalidInput(f"model must be one of {', '.join(MODELS)}, got {model!r}",
                           path=("model",))
    C = correspondences(points1, points2, affinities, K1, K2)
    if covariance.n_obs != 8 * C.n:
        raise InvalidInput(f"the covariance is for {covariance.n_obs} values, the "
                           f"correspondences have {8 * C.n}", path=("covariance",))
    opts = options or TestOptions()
    Yn = C.normalised(C.Y)
    Sn = _normalised_blocks(C, covariance)
    sv = np.linalg.svd(linear_constraint_matrix(Yn), compute_uv=False)
    seed_indicator = {"singular_values": sv / sv[0],
                      "description": "singular values (relative to the largest) of the 3I×9 "
                                     "linear constraint matrix of E (29.65): a pure rotation "
                                     "leaves three ≈ 0 (every E = S(b)Rᵀ fits, Förstner "
                                     "(37.17)), a general pose one; informative for I ≥ 3"}

    R_rot = rotation_start(Yn, _weights(covariance, C.n))
    rot_result = None
    rot_error = None
    rot_interest = None
    if parameters_of_interest is not None:
        rot_interest = [p for p in parameters_of_interest
                        if p in ROTATION_NAMES or (isinstance(p, int) and 0 <= p < 3)] or None
    if model != "general":
        try:
            rot_result = fit_gauss_helmert_blocks(
                [_rotation_block(C, covariance)], R_rot.ravel(),
                space=ParameterSpace([Rotation3()]), parameter_names=list(ROTATION_NAMES),
                parameters_of_interest=rot_interest, options=options,
                max_iterations=max_iterations, tolerance=tolerance)
        except EngineError as exc:
            if model == "rotation_only":
                raise
            rot_error = exc
    test = None
    if rot_result is not None:
        test = _zero_baseline_test(rot_result.variance_factor.omega, C.n,
                                   opts.alpha_variance_factor)
    elif rot_error is not None:
        test = {"accepted": False, "statistic": None,
                "description": f"the rotation-only model could not be fitted: "
                               f"{rot_error.detail}"}
    use_rotation = model == "rotation_only" or (model == "auto" and test["accepted"])
    if use_rotation:
        result = rot_result
        R = result.extras["ambient_parameters"].reshape(3, 3)
        geo = _rotation_geometry(R, 3)
        geo.append(GeometryBlock(
            "homography", [("matrix", 9)], R.ravel(), geo[1].jacobian,
            "the homography x̃₂ ≅ H x̃₁ of a pure rotation, H = R (normalised coordinates)"))
        result.extras["geometry"] = present(geo, result)
        result.extras["model"] = "relative_pose_rotation_only"
        result.extras["parameter_representation"] = ROTATION_REPRESENTATION
        result.extras["accepted_model"] = "rotation_only"
        result.extras["baseline"] = {
            "determinable": False,
            "reason": ("the zero-baseline hypothesis is accepted: the correspondences are "
                       "explained by the rotation alone, the baseline direction is not "
                       "determinable" if model == "auto" else
                       "the rotation-only model was requested")}
    else:
        if start is not None:
            r0 = finite_array(start[0], ("start", "rotation_vector"), "start rotation vector", (3,))
            b0 = finite_array(start[1], ("start", "baseline"), "start baseline", (3,))
            if not np.linalg.norm(b0) > 0:
                raise InvalidInput("the start baseline is the zero vector",
                                   path=("start", "baseline"))
            init = {"R": Rotation.from_rotvec(r0).as_matrix(), "b": b0 / np.linalg.norm(b0),
                    "method": "given"}
        else:
            init = general_start(Yn, Sn, R_rot if rot_result is None else
                                 rot_result.extras["ambient_parameters"].reshape(3, 3))
            init["method"] = "multi-start: smallest first-order chi2, cheirality"
        result = fit_gauss_helmert_blocks(
            [_general_block(C, covariance)], np.r_[init["R"].ravel(), init["b"]],
            space=_general_space(), parameter_names=list(GENERAL_NAMES),
            parameters_of_interest=parameters_of_interest, options=options,
            max_iterations=max_iterations, tolerance=tolerance)
        x = result.extras["ambient_parameters"]
        R, b, _ = _pose(x)
        lam = depths(R, b, Yn)
        front = np.all(lam > 0, axis=1)
        if np.all(np.isnan(lam)):
            raise DegenerateConfiguration(
                "the rays of every correspondence are parallel for the estimated pose: a pure "
                "rotation (zero baseline), whose baseline direction is not determinable; use "
                "model 'auto' or 'rotation_only'", path=("correspondences",))
        if not front.any():
            raise DegenerateConfiguration(
                "no correspondence lies in front of both cameras for the estimated pose",
                path=("correspondences",))
        result.extras["geometry"] = present(_general_geometry(x, C), result)
        result.extras["model"] = "relative_pose_general"
        result.extras["parameter_representation"] = GENERAL_REPRESENTATION
        result.extras["accepted_model"] = "general"
        result.extras["start"] = {"rotation_vector": Rotation.from_matrix(init["R"]).as_rotvec(),
                                  **{k: v for k, v in init.items() if k != "R"}}
        for a in result.extras["start"].get("alternatives", []):
            a.pop("R")
        result.extras["baseline"] = {"determinable": True, "in_front": int(front.sum()),
                                     "ambiguous": bool(init.get("alternatives")),
                                     "behind": [int(i) for i in np.flatnonzero(~front)]}
    result.extras["zero_baseline_test"] = test
    result.extras["linear_constraints"] = seed_indicator
    result.extras["observation_order"] = list(OBSERVATION_ORDER)
    return result


class RelativePoseProblem(_PointRows):
    """The relative pose as an ``engine.problem.Problem``: one group of 8 observations per
    correspondence, so that data snooping, robust estimation, variance components and the
    Monte Carlo check of the dispatcher apply. With ``model="auto"`` the estimate from every
    correspondence decides the model (the zero-baseline test); re-estimates keep it, so that
    every estimate has the same parameters."""

    def __init__(self, points1, points2, affinities, covariance: ObservationCovariance, *,
                 K1=None, K2=None, model: str = "auto",
                 start: tuple[Sequence[float], Sequence[float]] | None = None,
                 options: TestOptions | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 max_iterations: int = 100) -> None:
        self.points1 = [np.asarray(p, dtype=float) for p in points1]
        self.points2 = [np.asarray(p, dtype=float) for p in points2]
        self.affinities = [np.asarray(a, dtype=float) for a in affinities]
        n = len(self.points1)
        self.groups = Groups.uniform(n, 8)
        self.cov = covariance
        self.model = model
        self.common = {"K1": K1, "K2": K2, "start": start, "options": options,
                       "parameters_of_interest": parameters_of_interest,
                       "max_iterations": max_iterations}

    def _estimate(self, cov, groups, obs):
        rows = range(len(self.points1)) if obs is None else obs[::8] // 8
        pick = [int(i) for i in rows]
        result = fit_relative_pose([self.points1[i] for i in pick],
                                   [self.points2[i] for i in pick],
                                   [self.affinities[i] for i in pick], cov, model=self.model,
                                   **self.common)
        if obs is None and self.model == "auto":
            self.model = result.extras["accepted_model"]
        return self._remember(result, len(pick))

    def predict(self, result, g):
        """Correspondence g (not used in ``result``) against the pose, Förstner 6.5.1: its
        constraints w = g(x̂, y_g) of the model that answered, D(w) = B Σ_g Bᵀ + A Σ_x̂x̂ Aᵀ
        (first order, A in the report coordinates of ``result``)."""
        C = correspondences(self.points1, self.points2, self.affinities, self.common["K1"],
                            self.common["K2"])
        Y = C.Y[int(g):int(g) + 1]
        one = Correspondences(Y, C.T, C.t)
        general = result.extras.get("accepted_model") == "general"
        block = (_general_block if general else _rotation_block)(one, self.cov)
        space = _general_space() if general else ParameterSpace([Rotation3()])
        x = np.asarray(result.extras["ambient_parameters"], dtype=float)
        return self._point_test(result, g, space, x, block.constraint(x, Y)[0],
                                block.jacobian_y(x, Y)[0], block.jacobian_x(x, Y)[0])

    def _set_observations(self, values):
        V = values.reshape(-1, 8)          # [x1, y1, x2, y2, a11, a21, a12, a22]
        self.points1 = list(V[:, 0:2].copy())
        self.points2 = list(V[:, 2:4].copy())
        self.affinities = [v[4:8].reshape(2, 2).T.copy() for v in V]

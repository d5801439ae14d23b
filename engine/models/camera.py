"""DLT camera calibration from 3D–2D correspondences (Horn 6.1–6.2, corrected
notes), refined rigorously, and decomposed into calibration, rotation and projection centre.

Model: x_i = π(P X̃_i), π(q) = (q1/q3, q2/q3), with P a general 3×4 projection matrix
(11 degrees of freedom). Horn fixes the scale by a34 = 1, which fails when the object origin
lies near the camera's principal plane (a34 ≈ 0, notes 6.1); here P is a unit 12-vector
(manifold UnitVector(12), tangent-space updates), and both point sets are conditioned first
(Hartley: x̄ = T x, X̄ = U X, centred, RMS distance √2 and √3), P̄ = T P U⁻¹.

1. Direct solution: the homogeneous DLT in conditioned coordinates, p̄ = the right singular
   vector of the 2n×12 design of the rows [X̄ᵀ, 0, −ū X̄ᵀ], [0, X̄ᵀ, −v̄ X̄ᵀ].
2. Rigorous estimate: a Gauss–Helmert model with the conditioned p̄ ∈ UnitVector(12) as
   parameters and, per point, the observations y_i = (X_i, Y_i, Z_i, u_i, v_i) in the original
   units and the two constraints g_i = π(T⁻¹ P̄ U X̃_i) − x_i = 0. Without a 3D covariance the
   3D points are fixed (zero variance) and this is the Gauss–Markov model of the reprojection
   errors (pixels); with it they are observed too. Each point is one group of two constraints.
3. Reported: p = s·N(vec(T⁻¹ P̄ U)) (row-major), s = ±1 such that the points lie in front
   (positive third coordinate of P X̃ for most of them), with the propagated (singular, null
   space p) covariance; and the decomposition P ∝ K [R | −R C] (Horn 6.2: P_real = K·[A | t])
   computed in closed form — K upper triangular with K33 = 1 and K11 > 0, R ∈ SO(3), the
   points in front; K22 < 0 when the image frame is mirrored (det M < 0: Horn 6.5's typical
   arm-eye transform has det A = −1, notes 6.5). Its Jacobian is exact, by complex-step
   differentiation of the closed form."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from scipy import stats
from scipy.spatial.transform import Rotation

from ..covariance import ObservationCovariance
from ..errors import (
    DegenerateConfiguration,
    InvalidCovariance,
    InvalidInput,
    NotEnoughObservations,
)
from ..gauss_helmert import fit_gauss_helmert
from ..geometry import Block, ModelGeometry
from ..groups import Groups
from ..manifolds import ParameterSpace, UnitVector
from ..observation_block import ObservationBlock
from ..problem import _PointRows, group_test
from ..result import EstimationResult, TestOptions
from .base import GeometryBlock, as_points, point_weights, present


@dataclass(frozen=True)
class CameraGeometry(ModelGeometry):
    """A calibrated camera: ``camera`` (K, R, C with their joint covariance), ``projection``
    (P scaled to a metric third row) and ``predicted`` (image points of requested 3-D
    points); ``start``: the DLT start; ``conditioning``: the conditioning matrices T, U and
    the DLT's singular values."""

    model = "camera"
    block_names = ("camera", "projection", "predicted")
    start: np.ndarray
    conditioning: dict

PARAMETER_NAMES = tuple(f"p{r}{c}" for r in (1, 2, 3) for c in (1, 2, 3, 4))
REPRESENTATION = ("projection matrix P (3×4) row-major [p11, p12, p13, p14, p21, …, p34] as a "
                  "unit vector (|p| = 1, in the units of the given points), with the sign for "
                  "which the calibration points lie in front (positive third coordinate of "
                  "P·[X, Y, Z, 1]); its covariance is singular with null space p. "
                  "Observations (fitted, residuals) per correspondence [X, Y, Z, u, v]; the "
                  "diagnostics test its two reprojection constraints π(P X̃) − x (pixels)")
MIN_POINTS = 6
COMPLEX_STEP = 1e-30


# -- conditioning and the direct solution ------------------------------------------------------
def conditioning(points: np.ndarray) -> np.ndarray:
    """Hartley's similarity (d+1)×(d+1): centre at the centroid, scale the RMS distance from it
    to √d. Raises ``DegenerateConfiguration`` if all points coincide."""
    d = points.shape[1]
    m = points.mean(axis=0)
    rms = float(np.sqrt(np.mean(np.sum((points - m) ** 2, axis=1))))
    if not rms > 1e-300 or rms <= 1e-13 * max(np.max(np.abs(points)), 1e-300):
        raise DegenerateConfiguration(f"all {'image' if d == 2 else '3D'} points coincide",
                                      path=("points_2d" if d == 2 else "points_3d",))
    s = np.sqrt(d) / rms
    T = np.eye(d + 1)
    T[:d, :d] *= s
    T[:d, d] = -s * m
    return T


def _homogeneous(X: np.ndarray) -> np.ndarray:
    return np.c_[X, np.ones(len(X))]


def dlt_design(Xb: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """2n×12 design of the homogeneous DLT (Horn 6.1 without a34 = 1): rows
    [X̃ᵀ, 0, −u X̃ᵀ] and [0, X̃ᵀ, −v X̃ᵀ] for the row-major vec of P."""
    n = len(Xb)
    Xh = _homogeneous(Xb)
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = Xh
    A[0::2, 8:12] = -xb[:, :1] * Xh
    A[1::2, 4:8] = Xh
    A[1::2, 8:12] = -xb[:, 1:2] * Xh
    return A


def _check_configuration(X: np.ndarray) -> None:
    c = X - X.mean(axis=0)
    t = np.linalg.svd(c, compute_uv=False)
    if not t[0] > 1e-13 * max(np.max(np.abs(X)), 1e-300):
        raise DegenerateConfiguration("all 3D points coincide", path=("points_3d",))
    if t[1] <= 1e-9 * t[0]:
        raise DegenerateConfiguration(
            "all 3D points lie on a line: the DLT is degenerate (a line determines neither "
            "the camera's rotation about it nor its distance)", path=("points_3d",))
    if t[2] <= 1e-9 * t[0]:
        raise DegenerateConfiguration(
            "the 3D points are coplanar: the DLT is degenerate (rank 8 of 11: a plane "
            "determines only the homography to the image); use points off the plane",
            path=("points_3d",))


def dlt(points_3d, points_2d, weights: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Normalised homogeneous DLT: P (3×4, |P|_F = 1, in the original units) and the conditioned
    solution (``info``: T, U, P̄, singular values of the conditioned design)."""
    X = as_points(points_3d, 3, ("points_3d",))
    x = as_points(points_2d, 2, ("points_2d",))
    if len(X) != len(x):
        raise InvalidInput(f"{len(X)} 3D points but {len(x)} image points",
                           path=("points_2d",))
    if len(X) < MIN_POINTS:
        raise NotEnoughObservations(f"a DLT camera calibration needs at least {MIN_POINTS} "
                                    f"points (11 parameters, 2 equations per point), got "
                                    f"{len(X)}", path=("points_3d",))
    _check_configuration(X)
    T, U = conditioning(x), conditioning(X)
    xb = (x - x.mean(axis=0)) * T[0, 0]
    Xb = (X - X.mean(axis=0)) * U[0, 0]
    A = dlt_design(Xb, xb)
    if weights is not None:
        A = A * np.repeat(np.sqrt(weights), 2)[:, None]
    _, s, Vt = np.linalg.svd(A)
    if s[-2] <= 1e-9 * s[0]:
        raise DegenerateConfiguration(
            "critical configuration: the DLT equations leave more than the scale of P "
            "undetermined (e.g. the points and the projection centre on a twisted cubic)",
            path=("points_3d",))
    Pb = Vt[-1].reshape(3, 4)
    P = np.linalg.solve(T, Pb) @ U
    return P / np.linalg.norm(P), {"T": T, "U": U, "P_conditioned": Pb, "singular_values": s}


# -- decomposition ------------------------------------------------------------------------------
def _decompose(p, fy_sign: float):
    """Closed-form P/|m3| = K [R | −R C] (complex-step safe: no abs, no conjugation).
    Returns (k = [fx, skew, u0, v0, fy], R, C, P/|m3|)."""
    P = p.reshape(3, 4)
    m3 = P[2, :3]
    Pn = P / np.sqrt(m3 @ m3)
    M, p4 = Pn[:, :3], Pn[:, 3]
    r3 = M[2]
    u0, v0 = M[0] @ r3, M[1] @ r3
    t2 = M[1] - v0 * r3
    fy = fy_sign * np.sqrt(t2 @ t2)
    r2 = t2 / fy
    skew = M[0] @ r2
    t1 = M[0] - skew * r2 - u0 * r3
    fx = np.sqrt(t1 @ t1)
    r1 = t1 / fx
    R = np.array([r1, r2, r3])
    C = -np.linalg.solve(M, p4)
    return np.array([fx, skew, u0, v0, fy]), R, C, Pn


def decompose(P) -> dict:
    """P ≅ K [R | −R C] with K upper triangular, K33 = 1, K11 > 0, R ∈ SO(3) and the sign of
    P kept (the points with positive third coordinate of P X̃ are in front); K22 < 0 iff
    det(P[:, :3]) < 0 (mirrored image frame). Raises ``DegenerateConfiguration`` for a
    singular left 3×3 block (centre at infinity)."""
    P = np.asarray(P, dtype=float).reshape(3, 4)
    M = P[:, :3]
    sv = np.linalg.svd(M, compute_uv=False)
    if not sv[-1] > 1e-12 * sv[0]:
        raise DegenerateConfiguration("the left 3×3 block of P is singular: the projection "
                                      "centre is at infinity (an affine camera)",
                                      path=("points_3d",))
    fy_sign = float(np.sign(np.linalg.det(M)))
    k, R, C, Pn = _decompose(P.ravel(), fy_sign)
    K = np.array([[k[0], k[1], k[2]], [0.0, k[4], k[3]], [0.0, 0.0, 1.0]])
    return {"K": K, "R": R, "C": C, "P_metric": Pn, "mirrored": fy_sign < 0,
            "fy_sign": fy_sign}


def decomposition_jacobian(p: np.ndarray, fy_sign: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact Jacobians (complex step) w.r.t. the 12 entries of p of
    q = [fx, skew, u0, v0, fy, δr (left small rotation of R), C] (11×12) and of P/|m3|
    (12×12)."""
    p = np.asarray(p, dtype=float).ravel()
    R0 = _decompose(p, fy_sign)[1]
    Jq = np.zeros((11, 12))
    Jp = np.zeros((12, 12))
    for j in range(12):
        pj = p.astype(complex)
        pj[j] += 1j * COMPLEX_STEP
        k, R, C, Pn = _decompose(pj, fy_sign)
        S = (R.imag / COMPLEX_STEP) @ R0.T
        S = 0.5 * (S - S.T)
        Jq[:5, j] = k.imag / COMPLEX_STEP
        Jq[5:8, j] = [S[2, 1], S[0, 2], S[1, 0]]
        Jq[8:, j] = C.imag / COMPLEX_STEP
        Jp[:, j] = Pn.ravel().imag / COMPLEX_STEP
    return Jq, Jp


def project(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    q = _homogeneous(np.atleast_2d(X)) @ np.asarray(P).reshape(3, 4).T
    return q[:, :2] / q[:, 2:3]


def projection_jacobian(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """∂π(P X̃_i)/∂p (n×2×12) for the row-major vec p of P."""
    Xh = _homogeneous(np.atleast_2d(X))
    q = Xh @ P.T
    Jpi = np.zeros((len(Xh), 2, 3))
    Jpi[:, 0, 0] = Jpi[:, 1, 1] = 1.0 / q[:, 2]
    Jpi[:, :, 2] = -q[:, :2] / q[:, 2:3] ** 2
    dq = np.einsum("ar,nc->narc", np.eye(3), Xh).reshape(len(Xh), 3, 12)
    return Jpi @ dq


# -- the rigorous estimate ----------------------------------------------------------------------
def _blocks(cov: ObservationCovariance | None, n: int, d: int) -> np.ndarray:
    if cov is None:
        return np.zeros((n, d, d))
    if cov.n_obs != n * d:
        raise InvalidInput(f"the covariance is for {cov.n_obs} coordinates, the points have "
                           f"{n * d}", path=("covariance" if d == 2 else "covariance_3d",))
    return cov.group_blocks(Groups.uniform(n, d))[d]


def _planarity(X: np.ndarray, S3: np.ndarray, alpha: float) -> None:
    """With observed 3D points: coplanarity within their precision makes the DLT degenerate.
    Ω = Σ d_i²/(nᵀ Σ_i n) of the distances to the best plane against χ²(n − 3)."""
    c = X - X.mean(axis=0)
    normal = np.linalg.svd(c)[2][-1]
    dist = c @ normal
    var = np.einsum("i,nij,j->n", normal, S3, normal)
    if np.any((var <= 0) & (np.abs(dist) > 0)):
        return
    omega = float(np.sum(dist**2 / np.where(var > 0, var, 1.0)))
    crit = float(stats.chi2.isf(alpha, len(X) - 3))
    if omega < crit:
        raise DegenerateConfiguration(
            f"the 3D points are coplanar within their precision (planarity test: Ω = "
            f"{omega:.4g} < χ²({len(X) - 3}) critical value {crit:.4g}): the DLT is degenerate",
            path=("points_3d",), planarity_statistic=omega)



def camera_block(X: np.ndarray, x: np.ndarray, S2: np.ndarray, S3: np.ndarray, T: np.ndarray,
                 U: np.ndarray, path: tuple = ("points_2d",)) -> ObservationBlock:
    """The Gauss–Helmert block of the calibration: parameters the conditioned p̄ (P̄ = T P U⁻¹,
    ambient 12-vector), per point the observations y_i = [X, Y, Z, u, v] with the 5×5 covariance
    diag(S3_i, S2_i) (S3 = 0: fixed 3D points) and the two constraints
    g_i = π(T⁻¹ P̄ U X̃_i) − x_i."""
    n = len(X)
    Tinv = np.linalg.inv(T)
    Y = np.c_[X, x]
    Sigma = np.zeros((n, 5, 5))
    Sigma[:, :3, :3] = S3
    Sigma[:, 3:, 3:] = S2
    cov = ObservationCovariance("blocks", 5 * n, blocks={5: Sigma}, groups=Groups.uniform(n, 5),
                                allow_singular=True)
    minus_i = np.broadcast_to(-np.eye(2), (n, 2, 2))

    def parts(pb, Yc):
        P = Tinv @ pb.reshape(3, 4) @ U
        Xh = _homogeneous(Yc[:, :3])
        q = Xh @ P.T
        return P, Xh, q

    def g(pb, Yc):
        _, _, q = parts(pb, Yc)
        return q[:, :2] / q[:, 2:3] - Yc[:, 3:]

    def jpi(q):
        J = np.zeros((len(q), 2, 3))
        J[:, 0, 0] = J[:, 1, 1] = 1.0 / q[:, 2]
        J[:, :, 2] = -q[:, :2] / q[:, 2:3] ** 2
        return J

    def gx(pb, Yc):
        _, Xh, q = parts(pb, Yc)
        dq = np.einsum("ar,nc->narc", Tinv, Xh @ U.T).reshape(n, 3, 12)
        return jpi(q) @ dq

    def gy(pb, Yc):
        P, _, q = parts(pb, Yc)
        return np.concatenate([jpi(q) @ P[:, :3], minus_i], axis=2)

    return ObservationBlock(g, gx, gy, Y, cov, path)


def original_units_map(pb: np.ndarray, T: np.ndarray, U: np.ndarray,
                       X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """p = s N(vec(T⁻¹ P̄ U)) with s = ±1 putting most points ``X`` in front, and its Jacobian
    ∂p/∂p̄ (12×12) mapping covariances Σ_p = J Σ_p̄ Jᵀ."""
    Tinv = np.linalg.inv(T)
    Praw = Tinv @ np.asarray(pb, dtype=float).reshape(3, 4) @ U
    w3 = _homogeneous(X) @ Praw[2]
    sign = 1.0 if np.sum(np.sign(w3)) >= 0 else -1.0
    norm = np.linalg.norm(Praw)
    p = sign * Praw.ravel() / norm
    return p, sign * (np.eye(12) - np.outer(p, p)) / norm @ np.kron(Tinv, U.T)


def camera_geometry(p: np.ndarray, X: np.ndarray, predict,
                    covariance: np.ndarray) -> dict[str, Block]:
    """The geometry blocks of P = p (camera K, R, C; projection; predicted) with the
    theoretical covariances propagated from ``covariance`` (12×12 of p; no empirical one)."""
    return present(_geometry(p, X, predict),
                   SimpleNamespace(covariance_theoretical=covariance, covariance_empirical=None))


def calibrate_camera(points_3d, points_2d, covariance_2d: ObservationCovariance | None = None,
                     covariance_3d: ObservationCovariance | None = None, *,
                     predict: Sequence[Sequence[float]] | None = None,
                     start: np.ndarray | None = None, options: TestOptions | None = None,
                     max_iterations: int = 100, tolerance: float = 1e-8,
                     covariance: ObservationCovariance | None = None) -> EstimationResult:
    """Projection matrix from ≥ 6 correspondences (image points with their 2×2 covariances,
    default σ = 1; 3D points fixed, or observed with ``covariance_3d``), with full
    self-diagnosis per point and ``extras["geometry"]``: ``camera`` (K, R, C with their joint
    covariance), ``projection`` (P/|m3|) and, for ``predict`` points, their projections.
    ``covariance``: the 5×5 blocks of [X, Y, Z, u, v] per point instead of the two covariances
    (a strategy's rescaled ones; the 3D points count as observed where their block is not
    zero)."""
    X = as_points(points_3d, 3, ("points_3d",))
    x = as_points(points_2d, 2, ("points_2d",))
    n = len(X)
    if len(x) != n:
        raise InvalidInput(f"{n} 3D points but {len(x)} image points", path=("points_2d",))
    if n < MIN_POINTS:
        raise NotEnoughObservations(f"a DLT camera calibration needs at least {MIN_POINTS} "
                                    f"points (11 parameters, 2 equations per point), got {n}",
                                    path=("points_3d",))
    if covariance is not None:
        B5 = _blocks(covariance, n, 5)
        S2, S3 = B5[:, 3:, 3:].copy(), B5[:, :3, :3].copy()
        observed_3d = bool(np.any(S3))
    else:
        S2 = _blocks(covariance_2d, n, 2) if covariance_2d is not None else \
            np.broadcast_to(np.eye(2), (n, 2, 2)).copy()
        S3 = _blocks(covariance_3d, n, 3)
        observed_3d = covariance_3d is not None
    bad = np.flatnonzero(np.linalg.eigvalsh(S2)[:, 0] <= 0)
    if bad.size:
        raise InvalidCovariance(f"the covariance of image point {int(bad[0])} is not positive "
                                "definite (image points cannot be held fixed)",
                                path=("covariance",))
    w = point_weights(ObservationCovariance("blocks", 2 * n, blocks={2: S2},
                                            groups=Groups.uniform(n, 2), allow_singular=True),
                      n, 2)
    P0, info = dlt(X, x, w)
    opts = options or TestOptions()
    if observed_3d:
        _planarity(X, S3, opts.alpha)
    T, U = info["T"], info["U"]
    if start is not None:
        Ps = np.asarray(start, dtype=float).reshape(3, 4)
        pb0 = (T @ Ps @ np.linalg.inv(U)).ravel()
    else:
        pb0 = info["P_conditioned"].ravel()
    block = camera_block(X, x, S2, S3, T, U)
    result = fit_gauss_helmert(block.constraint, block.jacobian_x, block.jacobian_y, pb0,
                               block.observations, covariance=block.covariance,
                               space=ParameterSpace([UnitVector(12)]),
                               parameter_names=list(PARAMETER_NAMES), options=options,
                               max_iterations=max_iterations, tolerance=tolerance)
    # back to the original units: p = s N(vec(T⁻¹ P̄ U)), Σ_p = J Σ_p̄ Jᵀ
    Xfit = result.fitted.reshape(n, 5)[:, :3]
    p, Jmap = original_units_map(result.extras["ambient_parameters"], T, U, Xfit)
    for attr in ("covariance_theoretical", "covariance_empirical"):
        C = getattr(result, attr)
        if C is not None:
            C = Jmap @ C @ Jmap.T
            setattr(result, attr, 0.5 * (C + C.T))
    result.values = p
    result.extras["ambient_parameters"] = p
    result.geometry = CameraGeometry(
        blocks=present(_geometry(p, Xfit, predict), result),
        parameter_representation=REPRESENTATION,
        start=P0.ravel() * (1.0 if P0.ravel() @ p >= 0 else -1.0),
        conditioning={"T": T, "U": U, "dlt_singular_values": info["singular_values"]})
    return result


def _geometry(p: np.ndarray, Xfit: np.ndarray, predict) -> list[GeometryBlock]:
    P = p.reshape(3, 4)
    dec = decompose(P)
    Jq, Jp = decomposition_jacobian(p, dec["fy_sign"])
    K, R, C = dec["K"], dec["R"], dec["C"]
    depth = _homogeneous(Xfit) @ dec["P_metric"][2]
    behind = np.flatnonzero(depth <= 0).tolist()
    values = np.r_[K[0, 0], K[0, 1], K[0, 2], K[1, 2], K[1, 1],
                   Rotation.from_matrix(R).as_rotvec(), C]
    camera = GeometryBlock(
        "camera", [("focal_u", 1), ("skew", 1), ("principal_point", 2), ("focal_v", 1),
                   ("rotation", 3), ("center", 3)], values, Jq,
        "P ≅ K [R | −R C]: calibration K = [[focal_u, skew, u0], [0, focal_v, v0], [0, 0, 1]] "
        "(pixels; focal_u > 0, focal_v < 0 iff the image frame is mirrored), rotation R ∈ "
        "SO(3) from the object frame to the camera frame (third row = viewing direction) as "
        "the rotation vector (axis·angle, radians) with the covariance of the left small "
        "rotation δr (R̂ = exp(S(δr)) R), projection centre C (object units); covariance "
        "order [focal_u, skew, u0, v0, focal_v, δr1, δr2, δr3, Cx, Cy, Cz]",
        extra={"K": K, "R": R, "mirrored": bool(dec["mirrored"]),
               "aspect_ratio": float(abs(K[1, 1]) / K[0, 0]),
               "depths": depth, "points_behind": behind})
    projection = GeometryBlock(
        "projection", [("P", 12)], dec["P_metric"].ravel(), Jp,
        "P scaled to |[p31, p32, p33]| = 1 with the sign of the reported parameters, so that "
        "the third coordinate of P·[X, Y, Z, 1] is the depth along the viewing direction; "
        "row-major [p11 … p34]")
    blocks = [camera, projection]
    if predict is not None:
        Q = as_points(predict, 3, ("predict",))
        w = _homogeneous(Q) @ dec["P_metric"][2]
        scale = np.max(np.linalg.norm(Q - C, axis=1))
        if np.any(np.abs(w) <= 1e-12 * scale):
            i = int(np.argmin(np.abs(w)))
            raise InvalidInput(f"predict point {i} lies in the principal plane of the camera "
                               "(depth 0): its image is at infinity", path=("predict", i))
        xs = project(P, Q)
        Jx = projection_jacobian(P, Q).reshape(-1, 12)
        blocks.append(GeometryBlock(
            "predicted", [(f"point_{i}", 2) for i in range(len(Q))], xs.ravel(), Jx,
            "image points [u, v] of the requested 3D points (taken as exact) projected with "
            "the estimated P; covariance over all of them, order [u_0, v_0, u_1, …]"))
    return blocks


class CameraProblem(_PointRows):
    """The calibration as an ``engine.problem.Problem``: one group per correspondence (its
    [X, Y, Z, u, v], the 3D part zero when the 3D points are fixed), so that data snooping,
    robust estimation, variance components and the Monte Carlo check of the dispatcher apply.
    Every re-estimate starts from the DLT of its points (or ``start``)."""

    def __init__(self, points_3d, points_2d, covariance_2d: ObservationCovariance | None = None,
                 covariance_3d: ObservationCovariance | None = None, *,
                 predict: Sequence[Sequence[float]] | None = None,
                 start: np.ndarray | None = None, options: TestOptions | None = None,
                 max_iterations: int = 100) -> None:
        self.X = as_points(points_3d, 3, ("points_3d",))
        self.x = as_points(points_2d, 2, ("points_2d",))
        n = len(self.X)
        if len(self.x) != n:
            raise InvalidInput(f"{n} 3D points but {len(self.x)} image points",
                               path=("points_2d",))
        S2 = _blocks(covariance_2d, n, 2) if covariance_2d is not None else \
            np.broadcast_to(np.eye(2), (n, 2, 2)).copy()
        Sigma = np.zeros((n, 5, 5))
        Sigma[:, :3, :3] = _blocks(covariance_3d, n, 3)
        Sigma[:, 3:, 3:] = S2
        self.groups = Groups.uniform(n, 5)
        self.cov = ObservationCovariance("blocks", 5 * n, blocks={5: Sigma},
                                         groups=self.groups, allow_singular=True)
        self.args = (covariance_2d, covariance_3d)
        self.common = {"predict": predict, "start": start, "options": options,
                       "max_iterations": max_iterations}

    def _estimate(self, cov, groups, obs):
        if obs is None and cov is self.cov:          # as asked: the request's own covariances
            return self._remember(calibrate_camera(self.X, self.x, *self.args, **self.common),
                                  len(self.X))
        rows = slice(None) if obs is None else obs[::5] // 5
        X, x = self.X[rows], self.x[rows]
        return self._remember(calibrate_camera(X, x, covariance=cov, **self.common), len(X))

    def predict(self, result, g):
        """Correspondence g (not used in ``result``) against the camera: w = π(P̂ X̃_g) − x_g,
        D(w) = B Σ_g Bᵀ + A Σ_p̂p̂ Aᵀ with B = [∂π/∂X, −I], A = ∂π/∂p (Förstner 6.5.1, first
        order; Σ_p̂p̂ of the unit p in the original units)."""
        P = np.asarray(result.values, dtype=float).reshape(3, 4)
        Xg, xg = self.X[int(g)], self.x[int(g)]
        q = P @ np.r_[Xg, 1.0]
        w = q[:2] / q[2] - xg
        Jpi = np.array([[1 / q[2], 0, -q[0] / q[2] ** 2], [0, 1 / q[2], -q[1] / q[2] ** 2]])
        B = np.c_[Jpi @ P[:, :3], -np.eye(2)]
        A = projection_jacobian(P, Xg)[0]
        one, sub = self.cov.subset(self.groups, [int(g)])
        S = one.group_blocks(sub)[5][0]
        return group_test(w, B @ S @ B.T + A @ result.covariance_theoretical @ A.T)

    def _set_observations(self, values):
        V = values.reshape(-1, 5)
        self.X, self.x = V[:, :3].copy(), V[:, 3:].copy()

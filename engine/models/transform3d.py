"""Spatial transformations from point pairs — absolute orientation (Horn 6.6, corrected; Förstner
ch. 18.6.1): rigid t = R s + τ, similarity t = λ R s + τ, affine t = A s + τ.

Each pair is one group with the three constraints T(x; s_i) − t_i = 0 (``transforms_common``);
with the source fixed this is Förstner (18.121) E(t_i) = M s_i. The rotation lives on SO(3)
(``Rotation3``): it is updated by a left-multiplied small rotation R ← exp(S(δr)) R, and the
translation additively — the partially exponential representation ζ = (ρ, τ) of Förstner (18.4),
(18.142)–(18.143). The covariance of the rotation is that of δr in R̂ = exp(S(δr)) R̃ (left,
in the target frame, radians), the parameters report the rotation vector of R̂ beside it.

Start: weighted Kabsch / Umeyama (SVD of the cross-covariance with the determinant
correction; LS-optimal, any n ≥ 3 non-collinear points) instead of Horn's 1972 four-point
method, whose printed orthogonalisation R − ½(RᵀR − I) lacks the factor R
(corrected: R − ½R(RᵀR − I)) and whose three-point claim fails without a cross
product; a reflection needed to fit is reported, not returned (``procrustes``). Affine: linear
least squares."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import stats
from scipy.spatial.transform import Rotation

from ..covariance import ObservationCovariance
from ..errors import DegenerateConfiguration, InvalidInput, NotEnoughObservations
from ..gauss_helmert import fit_gauss_helmert_blocks
from ..groups import Groups
from ..manifolds import Euclidean, ParameterSpace, Rotation3, skew
from ..observation_block import ObservationBlock
from ..priors import ParameterPrior, attach_prior, prior_group, prior_prediction, split_prior
from ..problem import _PointRows
from ..result import EstimationResult, TestOptions
from .base import GeometryBlock, as_points, present
from .transforms_common import (
    DEGENERATE_RTOL,
    TransformModel,
    check_spread,
    covariance_blocks,
    direct_weights,
    fit_transform,
    pair_block,
    pair_covariance,
    procrustes,
    rms_scale,
    transfer_block,
    weighted_linear,
)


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


def rotation_blocks(R: np.ndarray, lam: float, t: np.ndarray, n_report: int,
                    scale: bool) -> list[GeometryBlock]:
    """Quaternion, rotation vector and the 3×4 matrix [λR | τ] with Jacobians w.r.t. the report
    coordinates [δr, τ(, λ)]."""
    rot = Rotation.from_matrix(R)
    q = rot.as_quat(scalar_first=True)
    if q[0] < 0:
        q = -q
    Jq = np.zeros((4, n_report))
    Jq[:, :3] = quaternion_jacobian(q)
    r = rot.as_rotvec()
    Jr = np.zeros((3, n_report))
    Jr[:, :3] = np.linalg.inv(left_jacobian(r))
    M = np.c_[lam * R, t]
    Jm = np.zeros((12, n_report))
    for k in range(3):
        Jm[:, k] = np.c_[lam * skew(np.eye(3)[k]) @ R, np.zeros(3)].ravel()
    for k in range(3):
        E = np.zeros((3, 4))
        E[k, 3] = 1.0
        Jm[:, 3 + k] = E.ravel()
    if scale:
        Jm[:, 6] = np.c_[R, np.zeros(3)].ravel()
    return [
        GeometryBlock("quaternion", [("quaternion", 4)], q, Jq,
                      "unit quaternion [w, x, y, z] of the rotation (Hamilton convention, "
                      "scalar first, w ≥ 0); covariance 4×4 of rank 3 propagated from the "
                      "small rotation: ∂q/∂δr = ½[−vᵀ; wI − S(v)]"),
        GeometryBlock("rotation_vector", [("rotation_vector", 3)], r, Jr,
                      "rotation vector r = θ·axis (radians) of R = exp(S(r)), with its own "
                      "covariance J_l(r)⁻¹ Σ_δrδr J_l(r)⁻ᵀ (J_l the left Jacobian of SO(3))"),
        GeometryBlock("matrix", [("matrix", 12)], M.ravel(), Jm,
                      "the 3×4 matrix [" + ("λR" if scale else "R") + " | τ] row-major "
                      "(t = " + ("λ" if scale else "") + "R s + τ)"),
    ]


class _Orientation3D(TransformModel):
    dim = 3
    min_pairs = 3
    scale = False

    def inner_space(self):
        blocks = [Rotation3(), Euclidean(3)] + ([Euclidean(1)] if self.scale else [])
        return ParameterSpace(blocks)

    def initial(self, source, target, weights, alpha):
        check_spread(source, weights, 2, "source", self.kind,
                     "the rotation about their line is undetermined", ("source",))
        if self.scale:
            check_spread(target, weights, 1, "target", self.kind,
                         "the scale is zero and the rotation undetermined", ("target",))
        R, lam, t = procrustes(source, target, weights, scale=self.scale, alpha=alpha)
        return np.concatenate([R.ravel(), t] + ([[lam]] if self.scale else []))

    def _parts(self, x):
        R = x[:9].reshape(3, 3)
        lam = x[12] if self.scale else 1.0
        return R, x[9:12], lam

    def apply(self, x, P):
        R, t, lam = self._parts(x)
        return lam * P @ R.T + t

    def jacobian_x(self, x, P):
        R, _, lam = self._parts(x)
        J = np.zeros((len(P), 3, x.size))
        for j in range(3):
            J[:, j, 3 * j:3 * j + 3] = lam * P
            J[:, j, 9 + j] = 1.0
        if self.scale:
            J[:, :, 12] = P @ R.T
        return J

    def jacobian_p(self, x, P):
        R, _, lam = self._parts(x)
        return np.broadcast_to(lam * R, (len(P), 3, 3))

    def report(self, x):
        """[rotation vector of R, τ = τ' + m_t − λ R m_s (, λ)]."""
        R, t, lam = self._parts(x)
        return np.concatenate([Rotation.from_matrix(R).as_rotvec(),
                               t + self.m_t - lam * R @ self.m_s]
                              + ([[lam]] if self.scale else []))

    def report_jacobian(self, x):
        """Tangent [δr, δτ', δλ] → report [δr (the rotation's covariance is that of δr), τ, λ]:
        ∂τ/∂δr = λ S(R m_s) (exp(S(δr)) R m_s ≈ R m_s − S(R m_s) δr), ∂τ/∂λ = −R m_s."""
        R, _, lam = self._parts(x)
        size = len(self.parameter_names)
        J = np.eye(size)
        J[3:6, :3] = lam * skew(R @ self.m_s)
        if self.scale:
            J[3:6, 6] = -R @ self.m_s
        return J

    def geometry(self, x, result):
        R, _, lam = self._parts(x)
        t = self.report(x)[3:6]
        size = len(self.parameter_names)
        parts = [("small_rotation", 3), ("translation", 3)] + ([("scale", 1)] if self.scale
                                                                else [])
        values = np.concatenate([np.zeros(3), t] + ([[lam]] if self.scale else []))
        main = GeometryBlock(
            self.kind, parts, values, np.eye(size),
            "small rotation δr (radians, left-multiplied: R̂ = exp(S(δr)) R, so its value at "
            "the estimate is 0 and its covariance is the uncertainty of R̂ in the target frame)"
            ", translation τ" + (" and scale λ" if self.scale else "") + " of t = "
            + ("λ" if self.scale else "") + "R s + τ (partially exponential representation ζ "
            "of Förstner ch. 18); covariance order [δr1, δr2, δr3, tx, ty, tz"
            + (", scale]" if self.scale else "]"),
            extra={"rotation_matrix": R})
        return [main, *rotation_blocks(R, lam, t, size, self.scale)]


class Rigid3D(_Orientation3D):
    kind = "rigid"
    parameter_names = ("rx", "ry", "rz", "tx", "ty", "tz")
    representation = ("rigid motion t = R s + τ: rotation vector (rx, ry, rz) of R (radians) "
                      "and translation τ = (tx, ty, tz); the covariance of the rotation part is "
                      "that of the left-multiplied small rotation δr, R̂ = exp(S(δr)) R "
                      "(not that of the rotation vector); order [rx, ry, rz, tx, ty, tz]")


class Similarity3D(_Orientation3D):
    kind = "similarity"
    scale = True
    parameter_names = ("rx", "ry", "rz", "tx", "ty", "tz", "scale")
    representation = ("similarity t = λ R s + τ: rotation vector (rx, ry, rz) of R (radians), "
                      "translation τ = (tx, ty, tz) and scale λ; the covariance of the rotation"
                      " part is that of the left-multiplied small rotation δr, R̂ = exp(S(δr)) R"
                      " (not that of the rotation vector); order [rx, ry, rz, tx, ty, tz, "
                      "scale]")


class Affine3D(TransformModel):
    kind = "affine"
    dim = 3
    min_pairs = 4
    parameter_names = ("a11", "a12", "a13", "a21", "a22", "a23", "a31", "a32", "a33",
                       "tx", "ty", "tz")
    representation = ("affinity t = A s + τ, A = [a11 a12 a13; a21 a22 a23; a31 a32 a33] "
                      "row-major, τ = (tx, ty, tz); order [a11 … a33, tx, ty, tz]")

    def initial(self, source, target, weights, alpha):
        check_spread(source, weights, 3, "source", self.kind,
                     "the affinity across the plane is undetermined", ("source",))
        return weighted_linear(self.jacobian_x(None, source), target, weights)

    def apply(self, x, P):
        return P @ x[:9].reshape(3, 3).T + x[9:12]

    def jacobian_x(self, x, P):
        J = np.zeros((len(P), 3, 12))
        for j in range(3):
            J[:, j, 3 * j:3 * j + 3] = P
            J[:, j, 9 + j] = 1.0
        return J

    def jacobian_p(self, x, P):
        return np.broadcast_to(x[:9].reshape(3, 3), (len(P), 3, 3))

    def report_jacobian(self, x):
        J = np.eye(12)
        J[9:, :9] = -np.kron(np.eye(3), self.m_s)
        return J

    def report(self, x):
        """τ = τ' + m_t − A m_s: linear."""
        return self.report_jacobian(x) @ x + np.r_[np.zeros(9), self.m_t]

    def geometry(self, x, result):
        x = self.report(x)
        M = np.zeros((12, 12))
        for row, col in enumerate((0, 1, 2, 9, 3, 4, 5, 10, 6, 7, 8, 11)):
            M[row, col] = 1.0
        A = x[:9].reshape(3, 3)
        sv = np.linalg.svd(A, compute_uv=False)
        return [GeometryBlock(
            "matrix", [("matrix", 12)], M @ x, M,
            "the 3×4 matrix [A | τ] row-major: [a11, a12, a13, tx, a21, …, tz]",
            extra={"singular_values": sv, "determinant": float(np.linalg.det(A)),
                   "orthogonality_error": float(np.linalg.norm(A.T @ A / np.mean(sv ** 2)
                                                               - np.eye(3)))})]


MODELS = {"rigid": Rigid3D, "similarity": Similarity3D, "affine": Affine3D}


def model_for(kind: str) -> TransformModel:
    return MODELS[kind]()


# -- plane pairs (Förstner ch. 19.5 / 21) ----------------------------------------------------------
PLANE_REPRESENTATION = (
    "plane pairs in Hessian form n·x = d with unit normal n: one observation group of 8 values "
    "[nsx, nsy, nsz, ds, ntx, nty, ntz, dt] per pair (source plane, then target plane), with "
    "n_t = R n_s and d_t = λ d_s + n_t·τ for t = λ R s + τ (λ = 1 for rigid). The normals "
    "must be oriented consistently (the plane (−n, −d) is the same plane, but not the same "
    "observation). A plane's 4×4 covariance is taken in its minimal representation: it is "
    "projected onto the tangent space of the unit normal plus d, P Σ P with P = diag(I − n nᵀ, "
    "1), so it has rank ≤ 3 (the variance along n is meaningless for a unit normal); "
    "residuals of the normals lie in that tangent plane (a fitted normal n + v is normalised "
    "to n̂ = (n + v)/|n + v| in the constraints). Three constraints per pair: the two "
    "components of R n̂_s − n̂_t across the observed target normal, and the distance relation")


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


class PlaneConstraints:
    """The three constraints of a plane pair in centred coordinates (s' = s − m_s,
    t' = t − m_t, t' = λ R s' + τ'), observations y = [n_s, d_s, n_t, d_t] (8):

        g₁,₂ = Qᵀ (R n̂_s − n̂_t)                       (Q: fixed basis ⟂ observed n_t)
        g₃   = λ (d_s − n̂_s·m_s) + (R n̂_s)·τ' − (d_t − n̂_t·m_t)

    (Förstner (19.154)/(19.155) with a similarity; rotating only n_s, erratum of (21.28)). With n̂ =
    n/|n| the constraints hold on the whole observation space, and B Σ Bᵀ is regular when the
    tangent covariances of the normals and the variance of d are (Förstner 6.5.2)."""

    def __init__(self, model: _Orientation3D, L: np.ndarray) -> None:
        self.model = model
        self.Q = _tangent_basis(L[:, 4:7] / np.linalg.norm(L[:, 4:7], axis=1, keepdims=True))

    def constraint(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        R, t, lam = self.model._parts(x)
        ns, _ = _unit(Y[:, :3])
        nt, _ = _unit(Y[:, 4:7])
        m = ns @ R.T
        g12 = np.einsum("ija,ij->ia", self.Q, m - nt)
        g3 = (lam * (Y[:, 3] - ns @ self.model.m_s) + m @ t
              - (Y[:, 7] - nt @ self.model.m_t))
        return np.c_[g12, g3]

    def jacobian_x(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        R, t, _ = self.model._parts(x)
        ns, _ = _unit(Y[:, :3])
        m = ns @ R.T
        n = len(Y)
        J = np.zeros((n, 3, x.size))
        J[:, :2, :9] = np.einsum("ija,ik->iajk", self.Q, ns).reshape(n, 2, 9)
        J[:, 2, :9] = np.einsum("j,ik->ijk", t, ns).reshape(n, 9)
        J[:, 2, 9:12] = m
        if self.model.scale:
            J[:, 2, 12] = Y[:, 3] - ns @ self.model.m_s
        return J

    def jacobian_y(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        R, t, lam = self.model._parts(x)
        _, Ps = _unit(Y[:, :3])
        _, Pt = _unit(Y[:, 4:7])
        QT = np.swapaxes(self.Q, 1, 2)
        J = np.zeros((len(Y), 3, 8))
        J[:, :2, :3] = QT @ R @ Ps
        J[:, :2, 4:7] = -QT @ Pt
        J[:, 2, :3] = np.einsum("j,ijk->ik", R.T @ t - lam * self.model.m_s, Ps)
        J[:, 2, 3] = lam
        J[:, 2, 4:7] = np.einsum("j,ijk->ik", self.model.m_t, Pt)
        J[:, 2, 7] = -1.0
        return J


def _rank(M: np.ndarray) -> int:
    if M.size == 0:
        return 0
    sv = np.linalg.svd(M, compute_uv=False)
    return int(np.sum(sv > DEGENERATE_RTOL * max(sv[0], 1e-300) * 1e3)) if sv[0] > 0 else 0


def plane_start(model: _Orientation3D, P: np.ndarray, Q: np.ndarray, w: np.ndarray,
                As: np.ndarray, At: np.ndarray, wn: np.ndarray, wd: np.ndarray,
                alpha: float, length: float = 1.0) -> np.ndarray:
    """Direct solution from centred point pairs (P, Q) and centred plane pairs: R by weighted
    Kabsch on C = Σ w_i q_i p_iᵀ + Σ w_n,j n'_j n_jᵀ (Förstner (19.156)–(19.158), corrected:
    H = Σ n'ᵢnᵢᵀ, R = U diag(1, 1, det) Vᵀ), then τ' (and λ) by weighted linear least squares
    on q_i = λ R p_i + τ' and d'_j = λ d_j + (R n_j)·τ' (Förstner (21.29)–(21.33) corrected:
    d' = λ d + n'·τ). ``length``: the magnitude of the given (uncentred) source coordinates,
    the reference for the rank of the scale. Raises ``DegenerateConfiguration`` naming what
    is undetermined."""
    kind = model.kind
    # the rotation: vector correspondences must span two directions
    scale_p = float(np.max(np.linalg.norm(P, axis=1))) if len(P) else 0.0
    dirs = np.vstack([P / scale_p if scale_p > 0 else np.zeros((0, 3)), As[:, :3]])
    if _rank(dirs) < 2:
        raise DegenerateConfiguration(
            "the rotation is undetermined: all plane normals are parallel (and the source "
            "points, if any, lie on one line along them or coincide) — a rotation about that "
            "direction changes nothing; give planes with at least two non-parallel normals or "
            "points off that line", path=("planes",))
    C = (Q * w[:, None]).T @ P + (At[:, :3] * wn[:, None]).T @ As[:, :3]
    U, sv, Vt = np.linalg.svd(C)
    sign = 1.0 if np.linalg.det(U @ Vt) >= 0 else -1.0
    R = (U * np.array([1.0, 1.0, sign])) @ Vt
    if sign < 0 and 4 * sv[-1] > stats.chi2.isf(alpha, 1):
        raise DegenerateConfiguration(
            "a reflection is needed: the target points and plane normals are (nearly) a mirror "
            f"image of the source (ΔΩ = {4 * sv[-1]:.4g} for the best rotation); a {kind} "
            "transformation cannot mirror — check the orientation of the normals",
            path=("planes",))
    # translation (and scale) by linear least squares
    nR = As[:, :3] @ R.T
    rows_t = [np.broadcast_to(np.eye(3), (len(P), 3, 3)).reshape(-1, 3), nR]
    cols_s = [(P @ R.T).ravel(), As[:, 3]]
    sw = np.sqrt(np.concatenate([np.repeat(w, 3), wd]))
    At_ = np.vstack(rows_t)
    if _rank(At_) < 3:
        raise DegenerateConfiguration(
            "the translation is undetermined: there is no point pair and the plane normals "
            "are coplanar (all planes parallel to one line), so a shift along that line "
            "changes nothing; give a point pair or a plane whose normal leaves that plane",
            path=("planes",))
    if model.scale:
        D = np.c_[At_, np.concatenate(cols_s)]
        # the scale column holds lengths: compare it with the magnitude of the given source
        # coordinates (centred values at rounding level of far-off input are zero)
        if _rank(np.c_[At_, D[:, 3] / length]) < 4:
            raise DegenerateConfiguration(
                "the scale is undetermined: all planes (and the single point, if any) pass "
                "through one common point, so a similarity about that point changes nothing; "
                "a similarity needs two distinct points, or planes not through one point",
                path=("planes",))
        rhs = np.concatenate([Q.ravel(), At[:, 3]])
        sol = np.linalg.lstsq(D * sw[:, None], rhs * sw, rcond=None)[0]
        t, lam = sol[:3], float(sol[3])
        if lam <= 0:
            raise DegenerateConfiguration(
                f"the direct solution has scale {lam:.4g} ≤ 0: the data do not fit a "
                "similarity (check the orientation of the normals)", path=("planes",))
    else:
        rhs = np.concatenate([(Q - P @ R.T).ravel(), At[:, 3] - As[:, 3]])
        t = np.linalg.lstsq(At_ * sw[:, None], rhs * sw, rcond=None)[0]
        lam = 1.0
    return np.concatenate([R.ravel(), t] + ([[lam]] if model.scale else []))


# -- plane pairs under an affinity ---------------------------------------------------------------
AFFINE_PLANE_REPRESENTATION = (
    "plane pairs in Hessian form n·x = d with unit normal n: one observation group of 8 values "
    "[nsx, nsy, nsz, ds, ntx, nty, ntz, dt] per pair (source plane, then target plane). Under "
    "t = A s + τ the plane n·s = d maps to m·t = d + m·τ with m = A⁻ᵀ n, in Hessian form "
    "n_t = m/|m|, d_t = (d + m·τ)/|m|. The normals must be oriented consistently (n_t a "
    "positive multiple of A⁻ᵀ n_s). A plane's 4×4 covariance is taken in its minimal "
    "representation: projected onto the tangent space of the unit normal plus d, P Σ P with "
    "P = diag(I − n nᵀ, 1), rank ≤ 3; a fitted normal n + v is normalised in the constraints. "
    "Three constraints per pair: the two components of m̂ − n̂_t across the observed target "
    "normal, and the distance relation")


class AffinePlaneConstraints:
    """The three constraints of a plane pair under the affinity t' = A s' + τ' in centred
    coordinates, observations y = [n_s, d_s, n_t, d_t] (8), with n̂ = n/|n|, m = A⁻ᵀ n̂_s,
    r = |m|, u = m/r, d_s' = d_s − n̂_s·m_s, d_t' = d_t − n̂_t·m_t:

        g₁,₂ = Qᵀ (u − n̂_t)                 (Q: fixed basis ⟂ observed n_t)
        g₃   = (d_s' + m·τ')/r − d_t'

    (x = A⁻¹(x' − τ): n·x = d ⇔ (A⁻ᵀn)·x' = d + (A⁻ᵀn)·τ). Jacobians: ∂m/∂a_jk = −m_j
    A⁻ᵀe_k (d(A⁻ᵀ) = −A⁻ᵀ dAᵀ A⁻ᵀ), ∂u/∂m = (I − u uᵀ)/r, ∂g₃/∂m = −d_s' u/r² + (I − u uᵀ)τ'/r
    (the last with the 1/r of ∂u/∂m), ∂g₃/∂τ' = u."""

    def __init__(self, model: Affine3D, L: np.ndarray) -> None:
        self.model = model
        self.Q = _tangent_basis(L[:, 4:7] / np.linalg.norm(L[:, 4:7], axis=1, keepdims=True))

    def _parts(self, x: np.ndarray, Y: np.ndarray):
        B = np.linalg.inv(x[:9].reshape(3, 3)).T          # A⁻ᵀ
        ns, Ps = _unit(Y[:, :3])
        nt, Pt = _unit(Y[:, 4:7])
        m = ns @ B.T
        r = np.linalg.norm(m, axis=1)
        u = m / r[:, None]
        Pu = (np.eye(3) - u[:, :, None] * u[:, None, :]) / r[:, None, None]
        ds = Y[:, 3] - ns @ self.model.m_s
        return B, ns, Ps, nt, Pt, m, r, u, Pu, ds

    def constraint(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        _, _, _, nt, _, m, r, u, _, ds = self._parts(x, Y)
        g12 = np.einsum("ija,ij->ia", self.Q, u - nt)
        g3 = (ds + m @ x[9:12]) / r - (Y[:, 7] - nt @ self.model.m_t)
        return np.c_[g12, g3]

    def _dg_dm(self, x, u, r, Pu, ds):
        """(I, 3, 3): ∂[g₁, g₂, g₃]/∂m."""
        D = np.zeros((len(u), 3, 3))
        D[:, :2, :] = np.swapaxes(self.Q, 1, 2) @ Pu
        D[:, 2, :] = -(ds / r ** 2)[:, None] * u + Pu @ x[9:12]
        return D

    def jacobian_x(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        B, _, _, _, _, m, r, u, Pu, ds = self._parts(x, Y)
        D = self._dg_dm(x, u, r, Pu, ds)
        n = len(Y)
        J = np.zeros((n, 3, 12))
        # ∂m/∂a_jk = −m_j B[:, k]:  ∂g/∂a_jk = −m_j (D B)[:, :, k]
        J[:, :, :9] = -np.einsum("icb,bk,ij->icjk", D, B, m).reshape(n, 3, 9)
        J[:, 2, 9:12] = u
        return J

    def jacobian_y(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        B, _, Ps, _, Pt, _, r, u, Pu, ds = self._parts(x, Y)
        D = self._dg_dm(x, u, r, Pu, ds)
        J = np.zeros((len(Y), 3, 8))
        J[:, :, :3] = D @ B @ Ps
        J[:, 2, :3] -= np.einsum("j,ijk->ik", self.model.m_s, Ps) / r[:, None]
        J[:, 2, 3] = 1.0 / r
        J[:, :2, 4:7] = -np.swapaxes(self.Q, 1, 2) @ Pt
        J[:, 2, 4:7] = np.einsum("j,ijk->ik", self.model.m_t, Pt)
        J[:, 2, 7] = -1.0
        return J


def affine_plane_start(P: np.ndarray, Q: np.ndarray, w: np.ndarray, As: np.ndarray,
                       At: np.ndarray, wn: np.ndarray, wd: np.ndarray,
                       length: float = 1.0) -> np.ndarray:
    """Direct linear solution of t' = A s' + τ' from centred point pairs (P, Q) and centred
    plane pairs (A_s, A_t): the target plane pulled back, Aᵀn_t·s' = d_t' − n_t·τ', is the
    source plane times an unknown μ_j > 0 (μ_j = 1/|A⁻ᵀ n_s|), which is linear in
    z = [A (row-major), τ', μ_1 … μ_J]:

        A p_i + τ' = q_i (3 per point),   Aᵀn_t,j − μ_j n_s,j = 0 (3),
        n_t,j·τ' + μ_j d_s,j = d_t,j (1 per plane)

    — 3 net equations per pair for the 12 parameters. The rank of this design (lengths scaled
    to O(1)) decides whether the combination determines the affinity; otherwise
    ``DegenerateConfiguration`` names what is undetermined. Weighted least squares (points w,
    normals w_n, distances w_d); μ_j ≤ 0 means inconsistently oriented normals. ``length``:
    the magnitude of the given (uncentred) coordinates; centred lengths below 10⁻⁶ of it are
    rounding noise (e.g. planes through one point, centred at it) and do not set the scale."""
    n, J = len(P), len(As)
    L = max(float(np.max(np.abs(P), initial=0.0)), float(np.max(np.abs(Q), initial=0.0)),
            float(np.max(np.abs(As[:, 3]))), float(np.max(np.abs(At[:, 3]))),
            1e-6 * length, 1e-300)
    size = 12 + J
    rows, rhs, sw = [], [], []
    if n:
        Dp = np.zeros((n, 3, size))
        for j in range(3):
            Dp[:, j, 3 * j:3 * j + 3] = P / L
            Dp[:, j, 9 + j] = 1.0
        rows.append(Dp.reshape(-1, size))
        rhs.append((Q / L).ravel())
        sw.append(np.repeat(np.sqrt(w) * L, 3))
    Dn = np.zeros((J, 3, size))
    for k in range(3):
        for i in range(3):
            Dn[:, k, 3 * i + k] = At[:, i]
        Dn[np.arange(J), k, 12 + np.arange(J)] = -As[:, k]
    Dd = np.zeros((J, size))
    Dd[:, 9:12] = At[:, :3]
    Dd[np.arange(J), 12 + np.arange(J)] = As[:, 3] / L
    rows += [Dn.reshape(-1, size), Dd]
    rhs += [np.zeros(3 * J), At[:, 3] / L]
    sw += [np.repeat(np.sqrt(wn), 3), np.sqrt(wd) * L]
    D, b, sw = np.vstack(rows), np.concatenate(rhs), np.concatenate(sw)
    rank = _rank(D)
    if rank < size:
        _, _, Vt = np.linalg.svd(D)
        null = Vt[rank:, :12]
        what = [name for name, sl in (("the matrix A", slice(0, 9)),
                                      ("the translation", slice(9, 12)))
                if np.linalg.norm(null[:, sl]) > 1e-6]
        causes = []
        if 3 * (n + J) < 12:
            causes.append(f"too few correspondences: {n} point pair(s) and {J} plane pair(s) "
                          f"give {3 * (n + J)} equations for the 12 parameters")
        if n == 0 and _rank(np.c_[As[:, :3], As[:, 3] / L]) < 4:
            causes.append("all planes pass through one common point, or are all parallel "
                          "to one line (coplanar normals: a common point at infinity), so an "
                          "affinity fixing that point changes nothing")
        if n and _rank(np.c_[P / L, np.ones(n)]) < 4:
            causes.append("the source points are coplanar and the planes do not fix the "
                          "affinity across their plane (each plane pair adds only one "
                          "equation there: three planes with independent target normals are "
                          "needed)")
        if not causes:
            causes.append("the correspondences do not fix all 12 parameters")
        raise DegenerateConfiguration(
            f"the affinity is undetermined ({' and '.join(what) or 'A'}; the direct linear "
            f"solution has rank {rank - J} of 12): " + "; ".join(causes) + " — an affine "
            "transformation needs e.g. 4 non-coplanar points, 4 planes in general position "
            "(not through one point, no three normals dependent), or 3 non-collinear points "
            "and 3 planes with independent normals", path=("planes",))
    z = np.linalg.lstsq(D * sw[:, None], b * sw, rcond=None)[0]
    mu = z[12:]
    if np.any(mu <= 0):
        j = int(np.argmin(mu))
        raise DegenerateConfiguration(
            f"plane pair {j} is inconsistently oriented: its target normal is opposite to the "
            "source normal mapped by the affinity (A⁻ᵀ n_s); orient the normals consistently",
            path=("planes", j))
    A = z[:9].reshape(3, 3)
    sv = np.linalg.svd(A, compute_uv=False)
    if sv[-1] <= 1e-9 * sv[0]:
        raise DegenerateConfiguration(
            "the direct solution has a singular matrix A: planes cannot be mapped (the target "
            "points are coplanar although the source points are not?)", path=("planes",))
    return np.r_[z[:9], z[9:12] * L]


def _tangent_covariance(model, x: np.ndarray, blocks, Ys) -> np.ndarray:
    """N⁻¹ of the tangent corrections of the centred parameters at the estimate, summed over the
    observation blocks: N = Σ X_iᵀ (B_i Σ_i B_iᵀ)⁻¹ X_i."""
    amb = model.inner_space().ambient_jacobian(x)
    N = 0.0
    for b, Y in zip(blocks, Ys, strict=True):
        X = b.jacobian_x(x, Y) @ amb
        B = b.jacobian_y(x, Y)
        S = b.covariance.group_blocks(Groups.uniform(*Y.shape))[Y.shape[1]]
        N = N + np.einsum("iau,iab,ibv->uv", X, np.linalg.inv(B @ S @ np.swapaxes(B, 1, 2)), X)
    C = np.linalg.inv(N)
    return 0.5 * (C + C.T)


def plane_pair_block(model: TransformModel, As: np.ndarray, At: np.ndarray, Cs: np.ndarray,
                     Ct: np.ndarray) -> ObservationBlock:
    """The Gauss–Helmert block of the plane pairs (``as_planes`` I×4 each, covariances from
    ``plane_covariance_blocks``): observations [n_s, d_s, n_t, d_t] (I×8) with the 8×8 blocks
    diag(Cs_i, Ct_i) and three constraints per pair (``PlaneConstraints``, for an affinity
    ``AffinePlaneConstraints``) in the centred coordinates ``model.m_s``, ``model.m_t``."""
    Lp = np.c_[As, At]
    Bp = np.zeros((len(As), 8, 8))
    Bp[:, :4, :4] = Cs
    Bp[:, 4:, 4:] = Ct
    affine = isinstance(model, Affine3D)
    pc = AffinePlaneConstraints(model, Lp) if affine else PlaneConstraints(model, Lp)
    return ObservationBlock(
        pc.constraint, pc.jacobian_x, pc.jacobian_y, Lp,
        ObservationCovariance("blocks", Lp.size, blocks={8: Bp},
                              groups=Groups.uniform(len(Lp), 8), allow_singular=True,
                              path=("planes",)), ("planes",))


def fit_transform3d(model: TransformModel, source, target,
                    source_covariance: ObservationCovariance | None = None,
                    target_covariance: ObservationCovariance | None = None, *,
                    planes_source=None, planes_target=None, planes_source_covariance=None,
                    planes_target_covariance=None, transfer=None,
                    transfer_covariance: ObservationCovariance | None = None,
                    options: TestOptions | None = None,
                    parameters_of_interest: Sequence[str | int] | None = None,
                    max_iterations: int = 100, tolerance: float = 1e-8) -> EstimationResult:
    """``fit_transform`` with plane pairs beside (or instead of) point pairs. Without planes it
    is ``fit_transform``. With planes (rigid, similarity, affine): one Gauss–Helmert estimate
    over two observation blocks (``fit_gauss_helmert_blocks``): the point pairs [s_i, t_i] (3
    constraints, as in ``fit_transform``) and the plane pairs [n_s, d_s, n_t, d_t]
    (``PlaneConstraints``, for an affinity ``AffinePlaneConstraints``); groups, fitted values
    and residuals list the points first, then the planes. ``planes_source_covariance``
    (I, 4, 4) with zero blocks for fixed source planes (``None``: all fixed);
    ``planes_target_covariance`` (I, 4, 4) is required."""
    if planes_source is None:
        return fit_transform(model, source, target, source_covariance, target_covariance,
                             transfer=transfer, transfer_covariance=transfer_covariance,
                             options=options, parameters_of_interest=parameters_of_interest,
                             max_iterations=max_iterations, tolerance=tolerance)
    inputs = plane_pair_inputs(model, source, target, source_covariance, target_covariance,
                               planes_source, planes_target, planes_source_covariance,
                               planes_target_covariance, transfer, transfer_covariance)
    return fit_plane_pairs(model, *inputs, source_observed=source_covariance is not None,
                           transfer=transfer, transfer_covariance=transfer_covariance,
                           options=options, parameters_of_interest=parameters_of_interest,
                           max_iterations=max_iterations, tolerance=tolerance)


def plane_pair_inputs(model: TransformModel, source, target, source_covariance,
                      target_covariance, planes_source, planes_target,
                      planes_source_covariance, planes_target_covariance, transfer,
                      transfer_covariance) -> tuple[np.ndarray, ...]:
    """The checked inputs of ``fit_plane_pairs``: points S, T (n×3) with their 3×3 blocks Ss
    (zero: fixed), St, and planes As, At (m×4) with their projected 4×4 blocks Cs, Ct."""
    affine = isinstance(model, Affine3D)
    if not affine and not isinstance(model, _Orientation3D):
        raise InvalidInput(f"plane pairs are supported for rigid, similarity and affine "
                           f"transformations, not {model.kind}", path=("planes",))
    As = as_planes(planes_source, ("planes", "source"))
    At = as_planes(planes_target, ("planes", "target"))
    if len(As) != len(At) or len(As) == 0:
        raise InvalidInput("planes need a source and a target plane each", path=("planes",))
    if planes_target_covariance is None:
        raise InvalidInput("plane pairs need target_covariance", path=("planes",))
    Cs = plane_covariance_blocks(planes_source_covariance, As, ("planes", "source_covariance"))
    Ct = plane_covariance_blocks(planes_target_covariance, At, ("planes", "target_covariance"))
    if transfer is None and transfer_covariance is not None:
        raise InvalidInput("transfer_covariance needs transfer points",
                           path=("transfer_covariance",))
    empty = np.zeros((0, 3))
    S = empty if source is None or len(source) == 0 else as_points(source, 3, ("source",))
    T = empty if target is None or len(target) == 0 else as_points(target, 3, ("target",))
    if len(S) != len(T):
        raise InvalidInput(f"source and target must have the same number of points (got "
                           f"{len(S)} and {len(T)})", path=("target",))
    n = len(S)
    Ss = covariance_blocks(source_covariance, n, 3, 0.0, ("source_covariance",))
    St = covariance_blocks(target_covariance, n, 3, 1.0, ("target_covariance",))
    return S, T, Ss, St, As, At, Cs, Ct


def fit_plane_pairs(model: TransformModel, S: np.ndarray, T: np.ndarray, Ss: np.ndarray,
                    St: np.ndarray, As: np.ndarray, At: np.ndarray, Cs: np.ndarray,
                    Ct: np.ndarray, *, source_observed: bool, transfer=None,
                    transfer_covariance: ObservationCovariance | None = None,
                    options: TestOptions | None = None,
                    parameters_of_interest: Sequence[str | int] | None = None,
                    max_iterations: int = 100, tolerance: float = 1e-8,
                    priors: ParameterPrior | None = None) -> EstimationResult:
    """The estimate of ``fit_transform3d`` with planes from the checked inputs of
    ``plane_pair_inputs`` (a strategy's subsets and rescaled blocks); ``priors``: a prior on
    some parameters, one more group after the planes (``engine.priors``)."""
    affine = isinstance(model, Affine3D)
    n = len(S)
    alpha = (options or TestOptions()).alpha
    # centring: the points' centroids, or for planes alone the least-squares point of the planes
    if n:
        model.m_s, model.m_t = S.mean(axis=0), T.mean(axis=0)
    else:
        model.m_s = np.linalg.lstsq(As[:, :3], As[:, 3], rcond=None)[0]
        model.m_t = np.linalg.lstsq(At[:, :3], At[:, 3], rcond=None)[0]
    ms, mt = model.m_s, model.m_t
    lam0 = rms_scale(S, T) if n > 1 else 1.0
    w = direct_weights(Ss, St, lam0) if n else np.zeros(0)
    var_n = (np.einsum("ijj->i", Cs[:, :3, :3]) + np.einsum("ijj->i", Ct[:, :3, :3])) / 2
    var_d = Ct[:, 3, 3] + lam0 ** 2 * Cs[:, 3, 3]

    def inverse(v):
        out = np.zeros(len(v))
        out[v > 0] = 1.0 / v[v > 0]
        out[v <= 0] = out.max() if (v > 0).any() else 1.0
        return out

    Asc = np.c_[As[:, :3], As[:, 3] - As[:, :3] @ ms]
    Atc = np.c_[At[:, :3], At[:, 3] - At[:, :3] @ mt]
    length = max(float(np.max(np.abs(S), initial=0.0)), float(np.max(np.abs(As[:, 3]))),
                 float(np.max(np.abs(ms))), 1e-300)
    if affine:
        x0 = affine_plane_start(S - ms, T - mt, w, Asc, Atc, inverse(var_n), inverse(var_d),
                                max(length, float(np.max(np.abs(T), initial=0.0)),
                                    float(np.max(np.abs(At[:, 3]))), float(np.max(np.abs(mt)))))
    else:
        x0 = plane_start(model, S - ms, T - mt, w, Asc, Atc, inverse(var_n), inverse(var_d),
                         alpha, length)

    blocks = []
    if n:
        blocks.append(pair_block(model, S, T, pair_covariance(Ss, St), ("source",)))
    blocks.append(plane_pair_block(model, As, At, Cs, Ct))
    result = fit_gauss_helmert_blocks(
        blocks, x0, space=model.space(), parameter_names=list(model.parameter_names),
        parameters_of_interest=parameters_of_interest, options=options,
        max_iterations=max_iterations, tolerance=tolerance, priors=priors)
    x = result.extras["ambient_parameters"]
    geometry = present(model.geometry(x, result), result)
    Ys = ([result.fitted[:6 * n].reshape(n, 6)] if n else []) + [
        result.fitted[6 * n:].reshape(-1, 8)]
    if transfer is not None:
        Pq = as_points(transfer, 3, ("transfer",))
        Cp = None if transfer_covariance is None else covariance_blocks(
            transfer_covariance, len(Pq), 3, 0.0, ("transfer_covariance",))
        geometry["transfer"] = transfer_block(model, x, result,
                                               _tangent_covariance(model, x, blocks, Ys), Pq, Cp)
    result.extras["geometry"] = geometry
    result.extras["initial"] = model.report(model.inner_space().normalise(x0))
    result.extras["model"] = model.name
    result.extras["source_observed"] = source_observed
    result.extras["observation_blocks"] = [
        {"name": "point pairs", "groups": n, "values": ["sx", "sy", "sz", "tx", "ty", "tz"],
         "constraints": 3},
        {"name": "plane pairs", "groups": len(As),
         "values": ["nsx", "nsy", "nsz", "ds", "ntx", "nty", "ntz", "dt"], "constraints": 3,
         "representation": AFFINE_PLANE_REPRESENTATION if affine else PLANE_REPRESENTATION}]
    result.extras["parameter_representation"] = model.representation
    return result


class PlanePairsProblem(_PointRows):
    """``fit_transform3d`` with planes as an ``engine.problem.Problem``: one group per point
    pair ([s, t], 6 values) and per plane pair ([n_s, d_s, n_t, d_t], 8 values), the points
    first, three constraints each; so data snooping, robust estimation, priors, variance
    components and the Monte Carlo check of the dispatcher apply. The estimate with every
    group and the stated covariances is ``fit_transform3d`` itself; re-estimates take the
    kept pairs and planes with their (rescaled) blocks and keep at least one plane pair."""

    def __init__(self, model: TransformModel, source, target,
                 source_covariance: ObservationCovariance | None = None,
                 target_covariance: ObservationCovariance | None = None, *,
                 planes_source, planes_target, planes_source_covariance=None,
                 planes_target_covariance=None, transfer=None,
                 transfer_covariance: ObservationCovariance | None = None,
                 options: TestOptions | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 max_iterations: int = 100, priors: ParameterPrior | None = None) -> None:
        self.model = model
        self.inputs = plane_pair_inputs(model, source, target, source_covariance,
                                        target_covariance, planes_source, planes_target,
                                        planes_source_covariance, planes_target_covariance,
                                        transfer, transfer_covariance)
        S, _, Ss, St, As, _, Cs, Ct = self.inputs
        n, m = len(S), len(As)
        self.n_points = n
        B6 = np.zeros((n, 6, 6))
        B6[:, :3, :3], B6[:, 3:, 3:] = Ss, St
        B8 = np.zeros((m, 8, 8))
        B8[:, :4, :4], B8[:, 4:, 4:] = Cs, Ct
        self.groups = Groups(6 * n + 8 * m, [list(range(6 * i, 6 * i + 6)) for i in range(n)]
                             + [list(range(6 * n + 8 * j, 6 * n + 8 * j + 8))
                                for j in range(m)])
        blocks = {8: B8} if n == 0 else {6: B6, 8: B8}
        self.cov = ObservationCovariance("blocks", 6 * n + 8 * m, blocks=blocks,
                                         groups=self.groups, allow_singular=True,
                                         path=("planes",))
        self.first = {"source_covariance": source_covariance,
                      "target_covariance": target_covariance,
                      "planes_source": planes_source, "planes_target": planes_target,
                      "planes_source_covariance": planes_source_covariance,
                      "planes_target_covariance": planes_target_covariance}
        self.common = {"transfer": transfer, "transfer_covariance": transfer_covariance,
                       "options": options, "parameters_of_interest": parameters_of_interest,
                       "max_iterations": max_iterations}
        self.source_observed = source_covariance is not None
        attach_prior(self, priors, list(model.parameter_names), options)

    def _estimate(self, cov, groups, obs):
        cov, groups, obs, prior = split_prior(self, cov, groups, obs)
        S, T, _, _, As, At, _, _ = self.inputs
        n = self.n_points
        if obs is None and prior is None and cov is self.cov:
            f = self.first
            return self._remember(fit_transform3d(
                self.model, S, T, f["source_covariance"], f["target_covariance"],
                planes_source=f["planes_source"], planes_target=f["planes_target"],
                planes_source_covariance=f["planes_source_covariance"],
                planes_target_covariance=f["planes_target_covariance"], **self.common),
                groups.n_groups)
        obs = np.arange(groups.n_obs) if obs is None else obs
        pts = obs[obs < 6 * n][::6] // 6
        pls = (obs[obs >= 6 * n] - 6 * n)[::8] // 8
        if pls.size == 0:
            raise NotEnoughObservations("the estimate with planes keeps at least one plane "
                                        "pair", path=("planes",))
        blocks = cov.group_blocks(groups)
        B6 = blocks.get(6, np.zeros((0, 6, 6)))
        B8 = blocks[8]
        result = fit_plane_pairs(
            self.model, S[pts], T[pts], B6[:, :3, :3], B6[:, 3:, 3:], As[pls], At[pls],
            B8[:, :4, :4], B8[:, 4:, 4:], source_observed=self.source_observed, priors=prior,
            **self.common)
        return self._remember(result, pts.size + pls.size, prior)

    def predict(self, result, g):
        """The prior's test against an estimate without it; None for a point or plane pair
        (their tests need the model's centring of that estimate)."""
        if g == prior_group(self):
            return prior_prediction(self.prior, self.prior_names, result)
        return None

    def _set_observations(self, values):
        _, _, Ss, St, _, _, Cs, Ct = self.inputs
        n = self.n_points
        P = values[:6 * n].reshape(n, 6)
        L = values[6 * n:].reshape(-1, 8)
        self.inputs = (P[:, :3].copy(), P[:, 3:].copy(), Ss, St, L[:, :4].copy(),
                       L[:, 4:].copy(), Cs, Ct)
        f = self.first
        self.first = {**f, "planes_source": self.inputs[4], "planes_target": self.inputs[5]}

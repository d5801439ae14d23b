"""The spatial transformations of ``fit_transform3d``: rigid t = R s + τ, similarity
t = λ R s + τ (rotation on SO(3), partially exponential representation, Förstner (18.4)) and
affine t = A s + τ, with their direct solutions and the geometry blocks they report."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ...manifolds import Euclidean, ParameterSpace, Rotation3, skew
from ..base import GeometryBlock
from ..rotation3d import left_jacobian, quaternion_jacobian
from ..transforms_common import (
    TransformModel,
    check_spread,
    procrustes,
    weighted_linear,
)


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

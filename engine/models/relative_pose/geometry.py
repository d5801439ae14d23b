"""The geometry blocks of a relative pose: rotation vector, matrix and quaternion of R;
for the general model the 5-dof pose, the baseline and its tangent, E and OpenCV's t."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ...manifolds import skew, tangent_basis
from ..base import GeometryBlock
from ..rotation3d import left_jacobian, quaternion_jacobian
from .affine_epipolar import _pose
from .cheirality import depths
from .correspondences import Correspondences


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

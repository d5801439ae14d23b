"""Surface slope from an affine match (Förstner ch. 30, corrected per the notes).

The plane is Z = A0 + A1 X + A2 Y in the frame of camera 1 (camera 1 at the origin looking
along +Z, image coordinates x = c·[X/Z, Y/Z], c the principal distance).

Rectified pair (30.1)–(30.9): camera 2 at [B_X, 0, 0] with the same orientation. The plane
induces the 1D affinity x'' = a0 + a1 x' + a2 y' (y'' = y') with a0 = −c B_X/A0,
a1 = (A0 + B_X A1)/A0, a2 = B_X A2/A0 (30.7) — the direction left → right, for which (30.7)
holds (the printed (30.2) states the opposite direction; an affinity given right → left,
x' = b0 + b1 x'' + b2 y'', is inverted first: a = [−b0, 1, −b2]/b1). Inversely A0 = −c B_X/a0,
A1 = −c (a1 − 1)/a0, A2 = −c a2/a0 (30.8), Jacobian (30.9).

General pair (30.4)–(30.21): camera 2 sees Z'' = R (Z − B). With the point Z triangulated from
x', x'' and J_c(Z) = [Z3 I2 | −Z_{1:2}]/Z3² (30.10) evaluated at the un-normalised
camera-frame vectors Z and Z'' = R(Z − B) (the notes' hidden requirement), the local affinity
dx'' = A dx' (corrected (30.16)) satisfies A J_c(Z) J_Z = J_c(Z'') R J_Z with
J_Z = [I2; nᵀ], n = [A1, A2] — the corrected order of (30.17). It is linear in n:
u nᵀ = M_{:,1:2} − A J_c(Z)_{:,1:2} with u = A J_c(Z)_{:,3} − M_{:,3}, M = J_c(Z'') R, i.e.
(I2 ⊗ u) n = vec(…) (the rederived (30.21)), four equations for two unknowns, solved by least
squares: n = (…)ᵀ u / |u|². The two residual dimensions test the consistency of A with the
geometry (A has three degrees of freedom for a known point, (30.5))."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import stats

from engine.errors import DegenerateConfiguration, InvalidInput, Path
from engine.propagation.common import covariance_matrix, finite_array

PLANE = ("plane: [A0, A1, A2] of Z = A0 + A1·X + A2·Y in the frame of camera 1 (origin at its "
         "projection centre, Z along the viewing direction); A1, A2 are the slopes ∂Z/∂X, "
         "∂Z/∂Y, A0 the depth on the optical axis. normal: the unit vector ∝ [A1, A2, −1] "
         "(pointing towards camera 1). slope: the angle between the plane and the image plane "
         "of camera 1, atan |[A1, A2]| (radians); aspect: atan2(A2, A1), the direction of "
         "steepest depth increase. covariance: of [A0, A1, A2], first order.")


def _plane_summary(plane: np.ndarray, C: np.ndarray | None) -> dict[str, Any]:
    g = plane[1:]
    norm = float(np.hypot(g[0], g[1]))
    normal = np.array([g[0], g[1], -1.0]) / np.sqrt(1.0 + norm * norm)
    out: dict[str, Any] = {"plane": plane, "normal": normal,
                           "slope": float(np.arctan(norm)), "aspect": float(np.arctan2(
                               g[1], g[0])) if norm > 0 else None}
    if C is not None:
        out["covariance"] = C
        out["std"] = np.sqrt(np.clip(np.diag(C), 0.0, None))
        Cg = C[1:, 1:]
        # normal = f(g): ∂/∂g of [g, −1]/√(1 + |g|²)
        s = np.sqrt(1.0 + norm * norm)
        Jn = np.vstack([np.eye(2), np.zeros((1, 2))]) / s - np.outer(
            [g[0], g[1], -1.0], g) / s**3
        out["normal_covariance"] = Jn @ Cg @ Jn.T
        # slopes are dimensionless: the depth A0 (a length) does not enter the threshold
        if norm > 1e-12:
            js = g / norm / (1.0 + norm * norm)
            ja = np.array([-g[1], g[0]]) / (norm * norm)
            out["slope_std"] = float(np.sqrt(max(js @ Cg @ js, 0.0)))
            out["aspect_std"] = float(np.sqrt(max(ja @ Cg @ ja, 0.0)))
        else:
            out["slope_std"] = None        # not differentiable at a fronto-parallel plane
            out["aspect_std"] = None
    return out


def slope_rectified(affinity: Any, *, principal_distance: float, base: float,
                    maps: str = "left_to_right", covariance: Any = None) -> dict[str, Any]:
    """Plane from the 1D affinity of a rectified pair, (30.8) with Σ from (30.9)."""
    a = finite_array(affinity, ("affinity",), "affinity [a0, a1, a2]", (3,))
    c, B = float(principal_distance), float(base)
    if not (np.isfinite(c) and c != 0):
        raise InvalidInput("the principal distance must be finite and non-zero",
                           path=("principal_distance",))
    if not (np.isfinite(B) and B != 0):
        raise InvalidInput("the base B_X must be finite and non-zero", path=("base",))
    S = None if covariance is None else covariance_matrix(covariance, 3, ("covariance",),
                                                          "covariance of the affinity")
    if maps == "right_to_left":
        b0, b1, b2 = a
        if b1 == 0:
            raise DegenerateConfiguration("a1 = 0: the 1D affinity is not invertible",
                                          path=("affinity", 1))
        a = np.array([-b0, 1.0, -b2]) / b1
        Ji = np.array([[-1.0 / b1, b0 / b1**2, 0.0], [0.0, -1.0 / b1**2, 0.0],
                       [0.0, b2 / b1**2, -1.0 / b1]])
    elif maps == "left_to_right":
        Ji = np.eye(3)
    else:
        raise InvalidInput("maps must be left_to_right (x'' = a0 + a1 x' + a2 y') or "
                           "right_to_left (x' = a0 + a1 x'' + a2 y'')", path=("maps",))
    a0, a1, a2 = a
    if not abs(a0) > 1e-15 * abs(c):          # |a0/c| = B_X/A0: the base-to-depth ratio
        raise DegenerateConfiguration("a0 = 0: no parallax at the principal point, the plane "
                                      "is at infinity (A0 = −c B_X/a0)", path=("affinity", 0))
    with np.errstate(all="ignore"):
        plane = -c / a0 * np.array([B, a1 - 1.0, a2])
        J = c / a0**2 * np.array([[B, 0.0, 0.0], [a1 - 1.0, -a0, 0.0], [a2, 0.0, -a0]]) @ Ji
    if not (np.all(np.isfinite(plane)) and np.all(np.isfinite(J))):
        raise DegenerateConfiguration("the plane is not finite for this affinity",
                                      path=("affinity",))
    C = None if S is None else J @ S @ J.T
    if C is not None and not np.all(np.isfinite(C)):
        raise DegenerateConfiguration("the covariance of the plane is not finite for this "
                                      "affinity", path=("covariance",))
    out = _plane_summary(plane, C)
    out.update(mode="rectified", affinity_left_to_right=a, jacobian=J,
               representation=PLANE + " jacobian: ∂[A0, A1, A2]/∂[a0, a1, a2] as given "
                                      "(Förstner (30.9), with the inversion when right_to_left).")
    return out


def _jc(Z: np.ndarray) -> np.ndarray:
    """(30.10): ∂(Z_{1:2}/Z3)/∂Z."""
    return np.c_[Z[2] * np.eye(2), -Z[:2]] / Z[2] ** 2


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def triangulate(x1: np.ndarray, x2: np.ndarray, R: np.ndarray, B: np.ndarray,
                path: Path = ("points",)) -> tuple[np.ndarray, float]:
    """Z = λ [x1; 1] with λ from S([x2; 1]) R (λ [x1; 1] − B) = 0 (least squares); returns Z
    and the residual angle between the ray of camera 2 and the direction to Z (radians)."""
    u1, u2 = np.r_[x1, 1.0], np.r_[x2, 1.0]
    S2 = _skew(u2)
    a, b = S2 @ R @ u1, S2 @ R @ B
    if not float(a @ a) > 1e-24 * float(u1 @ u1) * float(u2 @ u2):
        raise DegenerateConfiguration("the two rays are parallel (no parallax): the point "
                                      "cannot be triangulated", path=path)
    lam = float(a @ b / (a @ a))
    Z = lam * u1
    Z2 = R @ (Z - B)
    if not (lam > 0 and Z2[2] > 0):
        raise DegenerateConfiguration("the triangulated point lies behind a camera: check R, "
                                      "B and the point pair", path=path)
    cosang = float(Z2 @ u2 / (np.linalg.norm(Z2) * np.linalg.norm(u2)))
    return Z, float(np.arccos(np.clip(cosang, -1.0, 1.0)))


def slope_general(affinity: Any, *, rotation: Any, base: Any, point1: Any, point2: Any,
                  principal_distance: float = 1.0, covariance: Any = None) -> dict[str, Any]:
    """Plane slope from the local affinity A (dx'' = A dx') of a general pair with known pose,
    the corrected (30.17)–(30.21); Σ of [A0, A1, A2] from the covariance of vec(A)
    (column-wise, 4×4)."""
    A = finite_array(affinity, ("affinity",), "affinity", (2, 2))
    R = finite_array(rotation, ("rotation",), "rotation", (3, 3))
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise InvalidInput("rotation must be a rotation matrix (RᵀR = I, det R = +1)",
                           path=("rotation",))
    B = finite_array(base, ("base",), "base", (3,))
    c = float(principal_distance)
    if not (np.isfinite(c) and c != 0):
        raise InvalidInput("the principal distance must be finite and non-zero",
                           path=("principal_distance",))
    x1 = finite_array(point1, ("point1",), "point1", (2,)) / c
    x2 = finite_array(point2, ("point2",), "point2", (2,)) / c
    S = None if covariance is None else covariance_matrix(covariance, 4, ("covariance",),
                                                          "covariance of vec(A)")
    with np.errstate(all="ignore"):
        Z, ray_angle = triangulate(x1, x2, R, B)
        J1 = _jc(Z)
        M = _jc(R @ (Z - B)) @ R
        u = A @ J1[:, 2] - M[:, 2]
        rhs = M[:, :2] - A @ J1[:, :2]
        uu = float(u @ u)
    scale = float(np.abs(M).max())
    if not uu > 1e-24 * scale * scale:
        raise DegenerateConfiguration("the affinity does not determine the slope here (the "
                                      "system (30.21) is singular: u = 0)", path=("affinity",))
    with np.errstate(all="ignore"):
        n = rhs.T @ u / uu
        residual = np.outer(u, n) - rhs
        plane = np.array([Z[2] - n @ Z[:2], n[0], n[1]])
    if not (np.all(np.isfinite(plane)) and np.all(np.isfinite(residual))):
        raise DegenerateConfiguration("the plane is not finite for this configuration",
                                      path=("affinity",))
    out: dict[str, Any] = {}
    if S is not None:
        Jn = np.zeros((2, 4))
        Je = np.zeros((4, 4))
        for k in range(4):
            dA = np.zeros(4)
            dA[k] = 1.0
            dA = dA.reshape(2, 2, order="F")
            du, drhs = dA @ J1[:, 2], -dA @ J1[:, :2]
            dn = (drhs.T @ u + rhs.T @ du) / uu - n * (2.0 * (u @ du) / uu)
            Jn[:, k] = dn
            Je[:, k] = (np.outer(du, n) + np.outer(u, dn) - drhs).ravel(order="F")
        J = np.vstack([-Z[:2] @ Jn, Jn])
        with np.errstate(all="ignore"):
            C = J @ S @ J.T
            Ce = Je @ S @ Je.T
        if not (np.all(np.isfinite(C)) and np.all(np.isfinite(Ce))):
            raise DegenerateConfiguration("the covariance of the plane is not finite for this "
                                          "configuration", path=("covariance",))
        out["jacobian"] = J
        w, V = np.linalg.eigh(0.5 * (Ce + Ce.T))
        keep = w > 1e-10 * max(w[-1], 1e-300)
        dof = int(keep.sum())
        if dof:
            z = V[:, keep].T @ residual.ravel(order="F")
            X = float(np.sum(z * z / w[keep]))
            out["consistency_test"] = {"statistic": X, "degrees_of_freedom": dof,
                                       "distribution": f"chi2({dof})",
                                       "p_value": float(stats.chi2.sf(X, dof))}
    else:
        C = None
    if not (np.all(np.isfinite(plane)) and (C is None or np.all(np.isfinite(C)))):
        raise DegenerateConfiguration("the plane is not finite for this configuration",
                                      path=("affinity",))
    out.update(_plane_summary(plane, C))
    out.update(mode="general", point=Z, ray_angle=ray_angle, residual=residual.ravel(order="F"),
               representation=PLANE + " point: the triangulated [X, Y, Z] (camera 1); "
               "ray_angle: angle between the ray of camera 2 and the direction to it; "
               "residual: vec(u nᵀ − (M_{:,1:2} − A J_c(Z)_{:,1:2})) of the corrected "
               "(30.21) (column-wise); consistency_test: its χ² under the covariance of A "
               "(2 degrees of freedom). jacobian: ∂[A0, A1, A2]/∂vec(A) (column-wise, point "
               "fixed).")
    return out

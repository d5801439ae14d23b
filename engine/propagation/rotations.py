"""Conversions between rotation parametrisations with the covariance (Förstner ch. 35, 40, 41).

Every parametrisation p is linked to the small left rotation δr of the rotation it describes,
R̲ = exp(S(δr)) R (the global-frame perturbation of engine.manifolds.Rotation3 and of the
fitting endpoints), by analytic Jacobians dδr = J_rp dp and dp = J_pr dδr; a conversion
p → q has the Jacobian J_qr J_rp and Σ_qq = J_qr J_rp Σ_pp J_rpᵀ J_qrᵀ. The values are
converted by scipy.spatial.transform.Rotation.

- ``matrix``: vec(R) row-major; δr = vee(skew(dR Rᵀ)), dvec(R) = [vec(S(e_k) R)]_k.
- ``rotation_vector`` r = θ·axis: dδr = V(r) dr, V the left Jacobian of SO(3) ((18.58)
  corrected).
- ``quaternion`` q = (w, v) (Hamilton, as scipy): R̲ ⇔ q̲ = [1, δr/2] ⊗ q, so
  δr = 2[−v | wI + S(v)] dq (after normalising q) and dq = ½ [−vᵀ; wI − S(v)] δr.
- ``cayley`` u = tan(θ/2)·axis = v/w: R = ((1 − |u|²)I + 2uuᵀ + 2S(u))/(1 + |u|²)
  ((41.13), (41.18)); dδr = 2/(1 + |u|²)(I + S(u)) du (derived in the notes, FD-checked),
  du = ½(I − S(u) + uuᵀ) dδr. Undefined at θ = π (w = 0).
- ``euler`` angles a of an intrinsic sequence (i₁, i₂, i₃), R = R_i₁(a₁)R_i₂(a₂)R_i₃(a₃):
  dδr = [e_i₁ | R_i₁(a₁) e_i₂ | R_i₁(a₁)R_i₂(a₂) e_i₃] da ((35.30), with (35.29) read as
  the differential relation dr = J dθ); |det J| = |cos a₂| (Tait–Bryan) or |sin a₂|
  (proper Euler): the gimbal lock (35.31). An extrinsic sequence is the intrinsic one
  reversed, angles reversed."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from engine.errors import DegenerateConfiguration, InvalidInput, Path

from .common import Propagation, covariance_matrix, finite_array, std_of
from .motions import left_jacobian, rotation_matrix, skew, vee

KINDS = ("matrix", "rotation_vector", "quaternion", "cayley", "euler")
SIZES = {"matrix": 9, "rotation_vector": 3, "quaternion": 4, "cayley": 3, "euler": 3}
GIMBAL_LOCK_LIMIT = 1e-9     # |det J_rθ| below which Euler angles have no covariance
NEAR_GIMBAL_LOCK = 1e-2      # |det J_rθ| below which the flag near_gimbal_lock is set
CAYLEY_LIMIT = 1e-9          # |cos(θ/2)| below which the Cayley vector is undefined
LEFT = ("δr = [δr_x, δr_y, δr_z] (radians, global frame): the uncertain rotation is "
        "exp(S(δr)) R, a small rotation applied on the left (as engine.manifolds.Rotation3 and "
        "the fitting endpoints report rotations)")


@dataclass(frozen=True)
class Parametrisation:
    """A rotation parametrisation: ``kind`` and, for quaternions, the component ``order``
    ("wxyz" or "xyzw"); for Euler angles the axis ``sequence`` (e.g. "zyx") and ``frame``
    ("intrinsic": about the moving axes, or "extrinsic": about the fixed axes)."""

    kind: str
    order: str | None = None
    sequence: str | None = None
    frame: str | None = None

    @property
    def size(self) -> int:
        return SIZES[self.kind]

    def validate(self, path: Path) -> Parametrisation:
        if self.kind not in KINDS:
            raise InvalidInput(f"unknown rotation parametrisation {self.kind!r}; use one of "
                               f"{', '.join(KINDS)}", path=(*path, "kind"))
        if self.kind == "quaternion" and self.order not in ("wxyz", "xyzw"):
            raise InvalidInput("a quaternion needs its component order: \"wxyz\" (scalar "
                               "first) or \"xyzw\" (scalar last)", path=(*path, "order"))
        if self.kind == "euler":
            seq = self.sequence
            if (not isinstance(seq, str) or len(seq) != 3 or set(seq) - set("xyz")
                    or seq[0] == seq[1] or seq[1] == seq[2]):
                raise InvalidInput("Euler angles need a sequence of three axes from x, y, z "
                                   "with no axis repeated next to itself, e.g. \"zyx\" or "
                                   "\"zxz\" (lower case; the frame is given separately)",
                                   path=(*path, "sequence"))
            if self.frame not in ("intrinsic", "extrinsic"):
                raise InvalidInput("Euler angles need frame \"intrinsic\" (rotations about the "
                                   "moving axes) or \"extrinsic\" (about the fixed axes)",
                                   path=(*path, "frame"))
        return self

    def describe(self) -> str:
        if self.kind == "matrix":
            return ("rotation matrix R (active: v ↦ R v), components vec(R) row-major [R11, "
                    "R12, R13, R21, R22, R23, R31, R32, R33]; its covariance has rank ≤ 3")
        if self.kind == "rotation_vector":
            return ("rotation vector r = θ·axis (radians, right-handed), R = exp(S(r)); as an "
                    "output θ ∈ [0, π] (near θ = π the vector may flip to the other side)")
        if self.kind == "quaternion":
            comps = "[w, x, y, z] (scalar first)" if self.order == "wxyz" else \
                "[x, y, z, w] (scalar last)"
            return (f"unit quaternion (Hamilton convention, R(q) as scipy), components {comps}; "
                    "as an output its sign makes w ≥ 0; its covariance has rank 3 (null space "
                    "q); an input quaternion is normalised (the Jacobian includes that)")
        if self.kind == "cayley":
            return ("Cayley (Gibbs) vector u = tan(θ/2)·axis = q_vec/q_w, [u_x, u_y, u_z], R = "
                    "((1 − |u|²) I + 2 u uᵀ + 2 S(u)) / (1 + |u|²) (Förstner (41.13), (41.18)); "
                    "undefined at θ = π")
        seq = self.sequence.upper() if self.sequence else "???"
        if self.frame == "intrinsic":
            formula = f"R = R_{seq[0]}(a1) R_{seq[1]}(a2) R_{seq[2]}(a3)"
            how = "about the moving axes"
        else:
            formula = f"R = R_{seq[2]}(a3) R_{seq[1]}(a2) R_{seq[0]}(a1)"
            how = "about the fixed axes"
        tait = len(set(seq)) == 3
        middle = "[−π/2, π/2]" if tait else "[0, π]"
        return (f"Euler angles [a1, a2, a3] (radians) of the {self.frame} sequence "
                f"{self.sequence!r}: a1 about {seq[0]}, then a2 about {seq[1]}, then a3 about "
                f"{seq[2]}, {how}, so {formula}; as an output a1, a3 ∈ [−π, π] and a2 ∈ "
                f"{middle}")

    # -- intrinsic form of an Euler sequence --------------------------------------------------
    def _intrinsic(self, angles: np.ndarray) -> tuple[str, np.ndarray]:
        if self.frame == "intrinsic":
            return self.sequence, angles
        return self.sequence[::-1], angles[::-1]

    def _scipy_sequence(self) -> str:
        return self.sequence.upper() if self.frame == "intrinsic" else self.sequence


_AXIS = {"x": 0, "y": 1, "z": 2}


def euler_jacobian(p: Parametrisation, angles: np.ndarray) -> np.ndarray:
    """J_rθ = ∂δr/∂a for Euler angles ((35.30), generalised to every sequence and frame)."""
    seq, a = p._intrinsic(np.asarray(angles, dtype=float))
    E = np.eye(3)
    R1 = Rotation.from_rotvec(a[0] * E[_AXIS[seq[0]]]).as_matrix()
    R2 = Rotation.from_rotvec(a[1] * E[_AXIS[seq[1]]]).as_matrix()
    J = np.column_stack([E[_AXIS[seq[0]]], R1 @ E[_AXIS[seq[1]]], R1 @ R2 @ E[_AXIS[seq[2]]]])
    return J if p.frame == "intrinsic" else J[:, ::-1]


def _quat_wxyz(values: np.ndarray, order: str) -> np.ndarray:
    return values if order == "wxyz" else values[[3, 0, 1, 2]]


def _quat_perm(order: str) -> np.ndarray:
    """P with q_order = P q_wxyz."""
    return np.eye(4) if order == "wxyz" else np.eye(4)[[1, 2, 3, 0]]


def to_rotation(p: Parametrisation, value: Any, path: Path) -> tuple[Rotation, np.ndarray,
                                                                    np.ndarray]:
    """The rotation described by ``value``, its parameter vector and J_rp = ∂δr/∂p (3×k)."""
    if p.kind == "matrix":
        R = rotation_matrix(value, path)
        J = np.column_stack([vee(np.outer(e, f) @ R.T) for e in np.eye(3) for f in np.eye(3)])
        return Rotation.from_matrix(R), finite_array(value, path, "value").ravel(), J
    if p.kind == "quaternion":
        q = finite_array(value, path, "quaternion", (4,))
        norm = float(np.linalg.norm(q))
        if norm < 1e-12:
            raise InvalidInput("the quaternion is zero", path=path)
        w, v = np.split(_quat_wxyz(q, p.order) / norm, [1])
        qn = np.concatenate([w, v])
        J_wxyz = 2.0 * np.column_stack([-v, w[0] * np.eye(3) + skew(v)]) @ (
            np.eye(4) - np.outer(qn, qn)) / norm
        return (Rotation.from_quat(qn, scalar_first=True), q,
                J_wxyz @ _quat_perm(p.order).T)
    a = finite_array(value, path, p.kind, (3,))
    if p.kind == "rotation_vector":
        theta = float(np.linalg.norm(a))
        if abs(np.sinc(theta / (2 * np.pi))) < 1e-6:
            raise DegenerateConfiguration(f"the rotation vector has length {theta:.6g} = 2πk: "
                                          "its derivative V(r) is singular there; give the "
                                          "equivalent vector with angle below 2π", path=path)
        return Rotation.from_rotvec(a), a, left_jacobian(a)
    if p.kind == "cayley":
        q = np.concatenate([[1.0], a]) / np.sqrt(1.0 + a @ a)
        return (Rotation.from_quat(q, scalar_first=True), a,
                2.0 / (1.0 + a @ a) * (np.eye(3) + skew(a)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        rotation = Rotation.from_euler(p._scipy_sequence(), a)
    return rotation, a, euler_jacobian(p, a)


def from_rotation(p: Parametrisation, rotation: Rotation, path: Path
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Parameter vector of ``rotation`` and J_pr = ∂p/∂δr (k×3)."""
    if p.kind == "matrix":
        R = rotation.as_matrix()
        return R.ravel(), np.column_stack([(skew(e) @ R).ravel() for e in np.eye(3)])
    if p.kind == "quaternion":
        q = rotation.as_quat(canonical=True, scalar_first=True)
        w, v = q[0], q[1:]
        J = 0.5 * np.vstack([-v[None, :], w * np.eye(3) - skew(v)])
        return _quat_perm(p.order) @ q, _quat_perm(p.order) @ J
    if p.kind == "rotation_vector":
        r = rotation.as_rotvec()
        return r, np.linalg.inv(left_jacobian(r))
    if p.kind == "cayley":
        q = rotation.as_quat(canonical=True, scalar_first=True)
        if abs(q[0]) < CAYLEY_LIMIT:
            raise DegenerateConfiguration(f"the rotation angle is π (cos(θ/2) = {q[0]:.3g}): "
                                          "the Cayley vector tan(θ/2)·axis is infinite",
                                          path=path)
        u = q[1:] / q[0]
        return u, 0.5 * (np.eye(3) - skew(u) + np.outer(u, u))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)     # scipy's gimbal-lock warning
        a = rotation.as_euler(p._scipy_sequence())
    J = euler_jacobian(p, a)
    det = float(np.linalg.det(J))
    if abs(det) < GIMBAL_LOCK_LIMIT:
        raise DegenerateConfiguration(f"gimbal lock: for the {p.frame} sequence "
                                      f"{p.sequence!r} the middle angle is {a[1]:.9g} rad and "
                                      f"det(∂δr/∂a) = {det:.3g}; the first and third angles "
                                      "are not separable and have no covariance", path=path)
    return a, np.linalg.inv(J)


def gimbal_lock(p: Parametrisation, angles: np.ndarray) -> dict[str, Any]:
    """The gimbal-lock measure of Euler angles: det J_rθ ((35.31): ±cos a₂ for Tait–Bryan,
    ±sin a₂ for proper Euler sequences) and the condition number of J_rθ."""
    J = euler_jacobian(p, angles)
    s = np.linalg.svd(J, compute_uv=False)
    det = float(np.linalg.det(J))
    return {"sequence": p.sequence, "frame": p.frame, "middle_angle": float(angles[1]),
            "det_jacobian": det, "reciprocal_condition": float(s[-1] / s[0]),
            "condition_number": float(s[0] / s[-1]) if s[-1] > 0 else None,
            "near_gimbal_lock": bool(abs(det) < NEAR_GIMBAL_LOCK),
            "description": "J = ∂δr/∂[a1, a2, a3] (Förstner (35.30)); |det J| = |cos a2| for "
                           "Tait–Bryan, |sin a2| for proper Euler sequences, 0 at the gimbal "
                           f"lock; near_gimbal_lock when |det J| < {NEAR_GIMBAL_LOCK:g}, and "
                           "first-order propagation needs the angles' standard deviations "
                           "well below |det J|"}


def convert_rotation(source: Parametrisation, value: Any, target: Parametrisation,
                     covariance: Any, *, covariance_of: str = "parameters") -> Propagation:
    """Convert a rotation from ``source`` to ``target`` parameters with the covariance.

    ``covariance_of``: "parameters" (the covariance of the source parameters, k×k) or
    "left_small_rotation" (3×3, of δr with R̲ = exp(S(δr)) R). The result's covariance is of
    the target parameters; ``left_small_rotation`` gives the one of δr as well."""
    source = source.validate(("source",))
    target = target.validate(("target",))
    if covariance_of not in ("parameters", "left_small_rotation"):
        raise InvalidInput("covariance_of must be \"parameters\" or \"left_small_rotation\"",
                           path=("covariance_of",))
    rotation, p_in, J_rp = to_rotation(source, value, ("value",))
    p_out, J_pr = from_rotation(target, rotation, ("target",))
    if covariance_of == "parameters":
        S = covariance_matrix(covariance, source.size, ("covariance",))
        J_in = J_rp
    else:
        S = covariance_matrix(covariance, 3, ("covariance",))
        J_in = np.eye(3)
    S_rr = J_in @ S @ J_in.T
    S_rr = 0.5 * (S_rr + S_rr.T)
    J = J_pr @ J_in
    C = J_pr @ S_rr @ J_pr.T
    C = 0.5 * (C + C.T)
    value_out = p_out.reshape(3, 3) if target.kind == "matrix" else p_out
    inputs = (f"the {source.kind} parameters" if covariance_of == "parameters"
              else "δr of the input")
    text = (f"value and covariance: {target.describe()}. jacobian: ∂(target parameters)/∂("
            f"{inputs}), first order. Input: {source.describe()}. left_small_rotation: "
            f"{LEFT}.")
    extras: dict[str, Any] = {
        "rotation_angle": float(rotation.magnitude()),
        "left_small_rotation": {"covariance": S_rr, "std": std_of(S_rr), "representation": LEFT},
        "jacobians": {"input_to_left_small_rotation": J_in,
                      "left_small_rotation_to_target": J_pr},
    }
    if "euler" in (source.kind, target.kind):
        extras["gimbal_lock"] = {}
        if source.kind == "euler":
            extras["gimbal_lock"]["source"] = gimbal_lock(source, p_in)
        if target.kind == "euler":
            extras["gimbal_lock"]["target"] = gimbal_lock(target, p_out)
    if "cayley" in (source.kind, target.kind):
        w = float(rotation.as_quat(canonical=True, scalar_first=True)[0])
        extras["cayley_singularity"] = {
            "cos_half_angle": w, "description": "the Cayley vector tan(θ/2)·axis grows without "
                                                "bound as cos(θ/2) → 0 (θ → π)"}
    return Propagation(value_out, C, J, text, extras)

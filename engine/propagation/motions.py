"""Uncertain motions (Förstner ch. 18, with the errata of the notes): inverse, concatenation,
relative motion and the conversion between the two representations of the uncertainty.

A motion is M = [[R, Z], [0ᵀ, 1]], x ↦ R x + Z. Its uncertainty is a 6-vector of small
deviations, rotation first, in one of two representations (both left = global-frame
perturbations):

- ``exponential`` s = [r; t]: M̲ = exp(A(s)) M, A(s) = [[S(r), t], [0ᵀ, 0]] (18.1)/(18.2),
  exp(A(s)) = [[R(r), V(r) t], [0ᵀ, 1]] (18.56), V(r) = I + (1 − cos θ)/θ² S(r)
  + (θ − sin θ)/θ³ S(r)² ((18.58) corrected: the printed (1 − sin θ)/θ³ is wrong);
- ``partially_exponential`` ζ = [ρ; τ]: R̲ = exp(S(ρ)) R, Z̲ = Z + τ (18.4).

They differ in the translation part only: dζ = J_ζs ds with J_ζs = [[I, 0], [−S(Z), I]]
(18.65)–(18.68); Σ_ζζ = J_ζs Σ_ss J_ζsᵀ ((18.69) corrected: the text swaps J_ζs and J_sζ).

The Jacobians (first order; the joint covariance of a pair may have cross-covariances):

=============  ==================================  ===========================================
operation      exponential s                       partially exponential ζ
=============  ==================================  ===========================================
M₂M₁           ds = Ad(M₂) ds₁ + ds₂ (18.6,        dρ = dρ₂ + R₂ dρ₁,
               (18.82) corrected: Ad, not M₂)      dτ = dτ₂ + R₂ dτ₁ − S(R₂Z₁) dρ₂ (18.102)
M⁻¹            ds' = −Ad(M)⁻¹ ds (18.78)           dρ' = −Rᵀ dρ, dτ' = −RᵀS(Z) dρ − Rᵀ dτ
                                                   (18.97)
M₁⁻¹M₂         ds₁₂ = Ad(M₁)⁻¹ (ds₂ − ds₁)         dρ₁₂ = R₁ᵀ(dρ₂ − dρ₁), dτ₁₂ = R₁ᵀS(Z₂ − Z₁)
               ((18.87) corrected: Ad(M₁)⁻¹, not   dρ₁ + R₁ᵀ(dτ₂ − dτ₁) (18.107)/(18.108)
               M₁ᵀ)
=============  ==================================  ===========================================

with the adjoint Ad(M) = [[R, 0], [S(Z)R, R]] (18.73), Ad(M)⁻¹ = Ad(M⁻¹)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from engine.errors import InvalidInput, Path

from .common import Propagation, covariance_matrix, finite_array

EXPONENTIAL = "exponential"
PARTIALLY_EXPONENTIAL = "partially_exponential"
REPRESENTATIONS = (EXPONENTIAL, PARTIALLY_EXPONENTIAL)
OPERATIONS = ("compose", "invert", "relative", "convert")
ORTHONORMALITY_TOLERANCE = 1e-6

MOTION = ("a motion M = [[R, Z], [0ᵀ, 1]] maps a point x to R x + Z (R the rotation matrix, Z "
          "the translation)")
DESCRIPTION = {
    EXPONENTIAL: "s = [r_x, r_y, r_z, t_x, t_y, t_z], the exponential representation: the "
                 "uncertain motion is exp(A(s)) M with A(s) = [[S(r), t], [0ᵀ, 0]] (a left, "
                 "global-frame perturbation, Förstner (18.1)/(18.2)); exp(A(s)) = [[exp(S(r)), "
                 "V(r) t], [0ᵀ, 1]]; r in radians, t in the units of the translation",
    PARTIALLY_EXPONENTIAL: "ζ = [ρ_x, ρ_y, ρ_z, τ_x, τ_y, τ_z], the partially exponential "
                           "representation: the uncertain motion has rotation exp(S(ρ)) R (a "
                           "left, global-frame small rotation) and translation Z + τ (Förstner "
                           "(18.4)); ρ in radians, τ in the units of the translation",
}


# -- SO(3) / SE(3) helpers (batched over leading axes) ------------------------------------------
def skew(a: np.ndarray) -> np.ndarray:
    """S(a), S(a) b = a × b; a may have leading batch axes."""
    a = np.asarray(a, dtype=float)
    z = np.zeros(a.shape[:-1])
    return np.stack([np.stack([z, -a[..., 2], a[..., 1]], -1),
                     np.stack([a[..., 2], z, -a[..., 0]], -1),
                     np.stack([-a[..., 1], a[..., 0], z], -1)], -2)


def vee(S: np.ndarray) -> np.ndarray:
    """The vector of the skew-symmetric part of S: [S₃₂, S₁₃, S₂₁] ((18.114) corrected)."""
    S = np.asarray(S, dtype=float)
    return 0.5 * np.stack([S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0],
                           S[..., 1, 0] - S[..., 0, 1]], -1)


def _coefficients(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(1 − cos θ)/θ² and (θ − sin θ)/θ³, with their series below θ = 1e-4."""
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    a = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(t)) / t**2)
    b = np.where(small, 1.0 / 6.0 - t2 / 120.0, (t - np.sin(t)) / t**3)
    return a, b


def left_jacobian(r: np.ndarray) -> np.ndarray:
    """V(r) = I + (1 − cos θ)/θ² S(r) + (θ − sin θ)/θ³ S(r)² ((18.58) corrected); it is also
    the left Jacobian of SO(3): d exp(S(r)) exp(S(r))ᵀ = S(V(r) dr)."""
    r = np.asarray(r, dtype=float)
    a, b = _coefficients(np.linalg.norm(r, axis=-1))
    S = skew(r)
    return np.eye(3) + a[..., None, None] * S + b[..., None, None] * (S @ S)


def exp_rotation(r: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(np.asarray(r, dtype=float).reshape(-1, 3)).as_matrix().reshape(
        (*np.shape(r)[:-1], 3, 3))


def log_rotation(R: np.ndarray) -> np.ndarray:
    R = np.asarray(R, dtype=float)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape((*R.shape[:-2], 3))


def exp_motion(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """exp(A(s)) as (R, Z) = (exp(S(r)), V(r) t) (18.56); batched."""
    s = np.asarray(s, dtype=float)
    r, t = s[..., :3], s[..., 3:]
    return exp_rotation(r), np.einsum("...ij,...j->...i", left_jacobian(r), t)


def log_motion(R: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """s with exp(A(s)) = [[R, Z], [0ᵀ, 1]] (rotation angle < π); batched."""
    r = log_rotation(R)
    t = np.linalg.solve(left_jacobian(r), np.asarray(Z, dtype=float)[..., None])[..., 0]
    return np.concatenate([r, t], -1)


# -- motions ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Motion:
    """x ↦ R x + Z."""

    R: np.ndarray
    Z: np.ndarray

    @property
    def matrix(self) -> np.ndarray:
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = self.R, self.Z
        return M

    def inverse(self) -> Motion:
        return Motion(self.R.T, -self.R.T @ self.Z)

    def __matmul__(self, other: Motion) -> Motion:
        """self ∘ other: first ``other``, then ``self``."""
        return Motion(self.R @ other.R, self.R @ other.Z + self.Z)

    def as_dict(self) -> dict[str, Any]:
        return {"rotation": self.R, "rotation_vector": log_rotation(self.R),
                "translation": self.Z, "matrix": self.matrix}


def rotation_matrix(value: Any, path: Path) -> np.ndarray:
    """A validated rotation matrix (orthonormal to 1e-6, det +1), made exactly orthonormal."""
    R = finite_array(value, path, "rotation", (3, 3))
    error = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if error > ORTHONORMALITY_TOLERANCE:
        raise InvalidInput(f"rotation is not orthonormal (max |RᵀR − I| = {error:.3g}, at most "
                           f"{ORTHONORMALITY_TOLERANCE:g} allowed)", path=path)
    if np.linalg.det(R) < 0:
        raise InvalidInput("rotation has determinant −1 (a reflection, not a rotation)",
                           path=path)
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def motion(*, rotation: Any = None, rotation_vector: Any = None, translation: Any,
           path: Path = ()) -> Motion:
    """A motion from its rotation (matrix or rotation vector, radians) and translation."""
    if (rotation is None) == (rotation_vector is None):
        raise InvalidInput("give exactly one of rotation (3×3 matrix) and rotation_vector",
                           path=path)
    if rotation is not None:
        R = rotation_matrix(rotation, (*path, "rotation"))
    else:
        R = exp_rotation(finite_array(rotation_vector, (*path, "rotation_vector"),
                                      "rotation_vector", (3,)))
    Z = finite_array(translation, (*path, "translation"), "translation", (3,))
    return Motion(R, Z)


def adjoint(M: Motion) -> np.ndarray:
    """Ad(M) = [[R, 0], [S(Z)R, R]] (18.73): exp(A(Ad(M) s)) = M exp(A(s)) M⁻¹."""
    A = np.zeros((6, 6))
    A[:3, :3] = A[3:, 3:] = M.R
    A[3:, :3] = skew(M.Z) @ M.R
    return A


def conversion_jacobian(M: Motion, source: str, target: str) -> np.ndarray:
    """∂(target deviation)/∂(source deviation) at M: J_ζs = [[I, 0], [−S(Z), I]],
    J_sζ = [[I, 0], [S(Z), I]] (18.65)–(18.68)."""
    J = np.eye(6)
    if source != target:
        J[3:, :3] = (-1.0 if target == PARTIALLY_EXPONENTIAL else 1.0) * skew(M.Z)
    return J


def perturb(M: Motion, d: np.ndarray, representation: str) -> Motion:
    """The motion with the (exact, not linearised) deviation d applied; batched d gives
    batched R, Z inside the returned Motion."""
    d = np.asarray(d, dtype=float)
    if representation == EXPONENTIAL:
        dR, dZ = exp_motion(d)
        return Motion(dR @ M.R, np.einsum("...ij,j->...i", dR, M.Z) + dZ)
    return Motion(exp_rotation(d[..., :3]) @ M.R, M.Z + d[..., 3:])


def deviation(estimate: Motion, M: Motion, representation: str) -> np.ndarray:
    """The deviation d of ``estimate`` from M with perturb(M, d) = estimate: the exact inverse
    of ``perturb`` (Förstner (18.115) for s, (18.117)/(18.118) for ζ)."""
    if representation == EXPONENTIAL:
        dR = estimate.R @ M.R.T
        return log_motion(dR, estimate.Z - np.einsum("...ij,j->...i", dR, M.Z))
    return np.concatenate([log_rotation(estimate.R @ M.R.T), estimate.Z - M.Z], -1)


def compose_jacobian(M1: Motion, M2: Motion, representation: str) -> np.ndarray:
    """∂d/∂[d₁; d₂] (6×12) of M = M₂M₁ ((18.6)/(18.102), corrected as in the notes)."""
    if representation == EXPONENTIAL:
        return np.hstack([adjoint(M2), np.eye(6)])
    J = np.zeros((6, 12))
    J[:3, :3] = J[3:, 3:6] = M2.R
    J[:3, 6:9] = J[3:, 9:] = np.eye(3)
    J[3:, 6:9] = -skew(M2.R @ M1.Z)
    return J


def invert_jacobian(M: Motion, representation: str) -> np.ndarray:
    """∂d'/∂d (6×6) of M⁻¹ ((18.78)/(18.97))."""
    if representation == EXPONENTIAL:
        return -adjoint(M.inverse())
    J = np.zeros((6, 6))
    J[:3, :3] = J[3:, 3:] = -M.R.T
    J[3:, :3] = -M.R.T @ skew(M.Z)
    return J


def relative_jacobian(M1: Motion, M2: Motion, representation: str) -> np.ndarray:
    """∂d₁₂/∂[d₁; d₂] (6×12) of M₁₂ = M₁⁻¹M₂ ((18.256), (18.107)/(18.108))."""
    if representation == EXPONENTIAL:
        A = adjoint(M1.inverse())
        return np.hstack([-A, A])
    J = np.zeros((6, 12))
    J[:3, :3] = J[3:, 3:6] = -M1.R.T
    J[:3, 6:9] = J[3:, 9:] = M1.R.T
    J[3:, :3] = M1.R.T @ skew(M2.Z - M1.Z)
    return J


def _check_representation(name: str, path: Path) -> None:
    if name not in REPRESENTATIONS:
        raise InvalidInput(f"unknown representation {name!r}; use one of "
                           f"{', '.join(REPRESENTATIONS)}", path=path)


def propagate_motion(operation: str, motions: list[Motion], covariance: Any, *,
                     representation: str = EXPONENTIAL, to: str | None = None,
                     covariance_path: Path = ("covariance",)) -> Propagation:
    """One operation on uncertain motions with the joint covariance of their deviations
    (6×6 for one motion, 12×12 for a pair, first motion's six components first).

    ``compose``: M = M₂M₁ (M₁ applied first); ``invert``: M⁻¹; ``relative``: M₁₂ = M₁⁻¹M₂
    (M₂ seen from M₁); ``convert``: the same motion, its covariance in the representation
    ``to``."""
    _check_representation(representation, ("representation",))
    if operation not in OPERATIONS:
        raise InvalidInput(f"unknown operation {operation!r}; use one of "
                           f"{', '.join(OPERATIONS)}", path=("operation",))
    needed = 2 if operation in ("compose", "relative") else 1
    if len(motions) != needed:
        raise InvalidInput(f"{operation} takes {needed} motion{'s' if needed > 1 else ''}, "
                           f"got {len(motions)}", path=("motions",))
    S = covariance_matrix(covariance, 6 * needed, covariance_path)
    target = representation
    if operation == "convert":
        if to is None:
            raise InvalidInput("convert needs the target representation `to`", path=("to",))
        _check_representation(to, ("to",))
        target = to
        result, J = motions[0], conversion_jacobian(motions[0], representation, to)
        what = f"the same motion, its covariance converted from the {representation} to the " \
               f"{to} representation"
    elif operation == "invert":
        result, J = motions[0].inverse(), invert_jacobian(motions[0], representation)
        what = "the inverse motion M⁻¹"
    elif operation == "compose":
        M1, M2 = motions
        result, J = M2 @ M1, compose_jacobian(M1, M2, representation)
        what = "the concatenation M = M₂·M₁ (M₁ = motions[0] applied first)"
    else:
        M1, M2 = motions
        result, J = M1.inverse() @ M2, relative_jacobian(M1, M2, representation)
        what = "the relative motion M₁₂ = M₁⁻¹·M₂ (motions[1] in the frame of motions[0])"
    C = J @ S @ J.T
    C = 0.5 * (C + C.T)
    other = EXPONENTIAL if target == PARTIALLY_EXPONENTIAL else PARTIALLY_EXPONENTIAL
    K = conversion_jacobian(result, target, other)
    inputs = "d₁ (6)" if needed == 1 else "[d₁ (6), d₂ (6)]"
    text = (f"value: {what}; {MOTION}; value.rotation_vector is axis·angle (radians) of R. "
            f"covariance: of {DESCRIPTION[target]}. jacobian: ∂(output deviation)/∂(input "
            f"deviations {inputs}, each in the {representation} representation), first order.")
    return Propagation(result.as_dict(), C, J, text, extras={
        "operation": operation, "representation_name": target,
        "alternative": {"representation_name": other, "covariance": K @ C @ K.T,
                        "representation": f"covariance of {DESCRIPTION[other]}"}})

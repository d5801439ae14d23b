"""The three constraints of a plane pair under a rigid motion or similarity
(``PlaneConstraints``, Förstner (19.154)/(19.155)) and under an affinity
(``AffinePlaneConstraints``), with their Jacobians and the stated representations."""

from __future__ import annotations

import numpy as np

from .models import Affine3D, _Orientation3D
from .planes import _tangent_basis, _unit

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

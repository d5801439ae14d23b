"""Parameter blocks and how they are updated (Förstner 7.5, (7.78)–(7.88)): additively in a vector
space, or through a tangent space for entities with fewer degrees of freedom than components.

A block reports ``report_values`` with a covariance in ``report`` coordinates:
- ``Euclidean(n)``: the n components themselves.
- ``UnitVector(n)``: unit (spherically normalised homogeneous) vector x, |x| = 1, updated by
  x ← N(x + J_⊥ δ) with J_⊥ an orthonormal basis of the tangent space x⊥ (n − 1 dims). Its
  covariance is reported for the n components (singular, null space x).
- ``Rotation3``: rotation matrix R (9 components, row-major), updated by left multiplication
  R ← exp(S(δr)) R (7.84). Reported as the rotation vector of R (axis·angle, radians) with the
  covariance of the left small rotation δr (R̂ = exp(S(δr)) R_true).

``minus(y, x)`` is the inverse of ``plus`` (Ceres' Manifold::Minus): the tangent vector δ at x
with ``plus(x, δ) = y``, defined where the update is one-to-one (a unit vector y in the open
hemisphere of x; a rotation Y with Y Xᵀ turning by less than π)."""

from __future__ import annotations

from functools import lru_cache
from itertools import accumulate

import numpy as np
from scipy.spatial.transform import Rotation


def skew(a: np.ndarray) -> np.ndarray:
    """S(a) with S(a) b = a × b."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def tangent_basis(x: np.ndarray) -> np.ndarray:
    """Orthonormal basis (n×(n−1)) of the orthogonal complement of the unit vector x, via a
    Householder reflection (well defined for every x)."""
    dim = x.size
    e = np.zeros(dim)
    k = int(np.argmax(np.abs(x)))
    e[k] = 1.0
    s = 1.0 if x[k] >= 0 else -1.0
    u = x + s * e
    H = np.eye(dim) - 2.0 * np.outer(u, u) / (u @ u)   # H x = −s e_k
    return H[:, _other_columns(dim, k)]


@lru_cache(maxsize=256)
def _other_columns(dim: int, k: int) -> np.ndarray:
    """The column indices 0…dim−1 without k (``np.delete``'s selection, cached)."""
    cols = np.delete(np.arange(dim), k)
    cols.flags.writeable = False
    return cols


class Euclidean:
    def __init__(self, size: int) -> None:
        self.size = self.tangent_size = self.report_size = size

    def plus(self, x: np.ndarray, delta: np.ndarray) -> np.ndarray:
        return x + delta

    def minus(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """δ with ``plus(x, δ) = y``."""
        return y - x

    def ambient_jacobian(self, x: np.ndarray) -> np.ndarray:
        return np.eye(self.size)

    def report_values(self, x: np.ndarray) -> np.ndarray:
        return x

    def report_jacobian(self, x: np.ndarray) -> np.ndarray:
        return np.eye(self.size)

    def normalise(self, x: np.ndarray) -> np.ndarray:
        return x


class UnitVector(Euclidean):
    def __init__(self, size: int) -> None:
        super().__init__(size)
        self.tangent_size = size - 1
        self._basis_at: tuple = ()

    def _basis(self, x: np.ndarray) -> np.ndarray:
        """``tangent_basis(x)``, kept for the last two x (an iteration asks for it many times,
        alternating between the estimate and a shifted point)."""
        key = x.tobytes()
        cached = self._basis_at
        for k, J in cached:
            if k == key:
                return J
        J = tangent_basis(x)
        J.flags.writeable = False                     # shared by the callers
        self._basis_at = ((key, J), *cached[:1])
        return J

    def normalise(self, x: np.ndarray) -> np.ndarray:
        n = np.linalg.norm(x)
        if not np.isfinite(n) or n == 0:
            raise ValueError("a unit vector parameter cannot start at zero")
        return x / n

    def plus(self, x: np.ndarray, delta: np.ndarray) -> np.ndarray:
        return self.normalise(x + self._basis(x) @ delta)

    def minus(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """δ with ``plus(x, δ) = y``: y = (x + J δ)/|x + J δ| with Jᵀx = 0, JᵀJ = I gives
        Jᵀy = δ/|x + J δ| and xᵀy = 1/|x + J δ|, so δ = Jᵀy / xᵀy (y in the hemisphere of x)."""
        c = float(x @ y)
        if not c > 0:
            raise ValueError("minus: y is not in the open hemisphere of x (x·y ≤ 0), which "
                             "plus(x, ·) never reaches")
        return self._basis(x).T @ y / c

    def ambient_jacobian(self, x: np.ndarray) -> np.ndarray:
        return self._basis(x)

    def report_jacobian(self, x: np.ndarray) -> np.ndarray:
        return self._basis(x)


class Rotation3(Euclidean):
    def __init__(self) -> None:
        self.size = 9
        self.tangent_size = 3
        self.report_size = 3

    def normalise(self, x: np.ndarray) -> np.ndarray:
        U, _, Vt = np.linalg.svd(x.reshape(3, 3))
        R = U @ Vt
        if np.linalg.det(R) < 0:
            U[:, -1] *= -1
            R = U @ Vt
        return R.ravel()

    def plus(self, x: np.ndarray, delta: np.ndarray) -> np.ndarray:
        return (Rotation.from_rotvec(delta).as_matrix() @ x.reshape(3, 3)).ravel()

    def minus(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """δr with exp(S(δr)) X = Y: the rotation vector of Y Xᵀ (|δr| < π)."""
        return Rotation.from_matrix(y.reshape(3, 3) @ x.reshape(3, 3).T).as_rotvec()

    def ambient_jacobian(self, x: np.ndarray) -> np.ndarray:
        R = x.reshape(3, 3)
        return np.stack([(skew(e) @ R).ravel() for e in np.eye(3)], axis=1)

    def report_values(self, x: np.ndarray) -> np.ndarray:
        return Rotation.from_matrix(x.reshape(3, 3)).as_rotvec()

    def report_jacobian(self, x: np.ndarray) -> np.ndarray:
        return np.eye(3)


class ParameterSpace:
    """Concatenated parameter blocks: ambient vector x, tangent corrections δ, reported values."""

    def __init__(self, blocks: list) -> None:
        self.blocks = blocks
        self.size = sum(b.size for b in blocks)
        self.tangent_size = sum(b.tangent_size for b in blocks)
        self.report_size = sum(b.report_size for b in blocks)
        self._amb = list(accumulate([b.size for b in blocks], initial=0))
        self._tan = list(accumulate([b.tangent_size for b in blocks], initial=0))
        self._rep = list(accumulate([b.report_size for b in blocks], initial=0))
        self.euclidean = all(type(b) is Euclidean for b in blocks)

    @classmethod
    def euclidean_space(cls, size: int) -> ParameterSpace:
        return cls([Euclidean(size)])

    def _split(self, v: np.ndarray, offsets: np.ndarray):
        return [v[offsets[k]:offsets[k + 1]] for k in range(len(self.blocks))]

    def normalise(self, x: np.ndarray) -> np.ndarray:
        if self.euclidean:               # (a new array, as from the blocks)
            return np.array(x, dtype=float)
        return np.concatenate([b.normalise(p) for b, p in zip(self.blocks, self._split(
            x, self._amb), strict=True)])

    def plus(self, x: np.ndarray, delta: np.ndarray) -> np.ndarray:
        if self.euclidean:
            return x + delta
        if len(self.blocks) == 1:        # one block: its own update (a new array)
            return self.blocks[0].plus(x[:self.size], delta[:self.tangent_size])
        return np.concatenate([b.plus(p, d) for b, p, d in zip(
            self.blocks, self._split(x, self._amb), self._split(delta, self._tan), strict=True)])

    def minus(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The tangent vector δ (``tangent_size``) with ``plus(x, δ) = y``, block by block."""
        return np.concatenate([b.minus(q, p) for b, q, p in zip(
            self.blocks, self._split(y, self._amb), self._split(x, self._amb), strict=True)])

    def _block_diag(self, x: np.ndarray, rows: list[int], attr: str) -> np.ndarray:
        if len(self.blocks) == 1:        # one block: a copy of its own matrix
            return np.array(getattr(self.blocks[0], attr)(x[:self.size]), dtype=float)
        out = np.zeros((rows[-1], self.tangent_size))
        for k, (b, p) in enumerate(zip(self.blocks, self._split(x, self._amb), strict=True)):
            out[rows[k]:rows[k + 1], self._tan[k]:self._tan[k + 1]] = getattr(b, attr)(p)
        return out

    def ambient_jacobian(self, x: np.ndarray) -> np.ndarray:
        """∂x/∂δ (ambient × tangent) at δ = 0."""
        return self._block_diag(x, self._amb, "ambient_jacobian")

    def report_jacobian(self, x: np.ndarray) -> np.ndarray:
        return self._block_diag(x, self._rep, "report_jacobian")

    def report_values(self, x: np.ndarray) -> np.ndarray:
        if self.euclidean:
            return np.array(x, dtype=float)
        return np.concatenate([b.report_values(p) for b, p in zip(
            self.blocks, self._split(x, self._amb), strict=True)])

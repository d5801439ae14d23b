"""The two solvers of a network adjustment: the dense QR ``LeastSquaresFactor`` for small
problems, the sparse ``SparseNormalFactor`` (sparse LDLᵀ, selected inverse) above
``DENSE_MAX_UNKNOWNS`` unknowns or ``DENSE_MAX_ENTRIES`` Jacobian entries."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp

from ..errors import InvalidInput
from ..linalg import LeastSquaresFactor
from ..sparse import SparseNormalFactor

DENSE_MAX_UNKNOWNS = 300
DENSE_MAX_ENTRIES = 2_000_000


class DenseSolver:
    path = "dense"

    def __init__(self, Jw: sp.csr_matrix, names: Sequence[str]) -> None:
        self.factor = LeastSquaresFactor(Jw.toarray(), names, path=("points",))
        self.nnz_normal = int((abs(Jw.T) @ abs(Jw)).nnz)
        self.nnz_factor = None

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        return self.factor.solve(rhs)

    def solve_normal(self, R: np.ndarray) -> np.ndarray:
        F = self.factor.F
        return F @ (F.T @ R)

    def blocks(self, idx: np.ndarray) -> np.ndarray:
        Fi = self.factor.F[idx]                             # B×m×U
        return Fi @ np.swapaxes(Fi, -1, -2)


class SparseSolver:
    path = "sparse"

    def __init__(self, Jw: sp.csr_matrix, names: Sequence[str]) -> None:
        self.factor = SparseNormalFactor(Jw, names, path=("points",))
        self.nnz_normal = self.factor.nnz_normal

    @property
    def nnz_factor(self) -> int:       # a property: a Gauss–Newton factor never exports its L
        return self.factor.nnz_factor

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        return self.factor.solve(rhs)

    def solve_normal(self, R: np.ndarray) -> np.ndarray:
        return self.factor.solve_normal(R)

    def blocks(self, idx: np.ndarray) -> np.ndarray:
        return self.factor.covariance_blocks(idx)


def choose_solver(choice: str, n_rows: int, n_unknowns: int):
    if choice not in ("auto", "dense", "sparse"):
        raise InvalidInput("solver must be 'auto', 'dense' or 'sparse'", path=("solver",))
    if choice == "auto":
        small = n_unknowns <= DENSE_MAX_UNKNOWNS and n_rows * n_unknowns <= DENSE_MAX_ENTRIES
        choice = "dense" if small else "sparse"
    return DenseSolver if choice == "dense" else SparseSolver


def masked_blocks(solver, idx: np.ndarray) -> np.ndarray:
    """Σ₀ blocks for reduced indices (−1: held parameter, zero rows and columns)."""
    mask = idx >= 0
    out = solver.blocks(np.where(mask, idx, 0))
    return out * (mask[:, :, None] & mask[:, None, :])

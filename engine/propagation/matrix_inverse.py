"""The inverse of an uncertain matrix (Förstner ch. 14).

B = A⁻¹, dB = −B dA B, so with column-major vec (stacking columns)
vec(dB) = −(Bᵀ ⊗ B) vec(dA) and Σ_bb = (Bᵀ ⊗ B) Σ_aa (B ⊗ Bᵀ); with row-major vec (stacking
rows, numpy's ravel) vec(dB) = −(B ⊗ Bᵀ) vec(dA). First order; Σ_aa may be singular (e.g.
a rotation with one uncertain angle)."""

from __future__ import annotations

from typing import Any

import numpy as np

from engine.errors import DegenerateConfiguration, InvalidInput, Path

from .common import Propagation, covariance_matrix, finite_array

ORDERS = ("row_major", "column_major")
MAX_SIZE = 60                  # n² × n² covariance: 3600 × 3600 at most
CONDITION_LIMIT = 1e12


def inverse_jacobian(B: np.ndarray, order: str) -> np.ndarray:
    """∂vec(A⁻¹)/∂vec(A) at A = B⁻¹ in the given vec order."""
    return -np.kron(B.T, B) if order == "column_major" else -np.kron(B, B.T)


def vec(A: np.ndarray, order: str) -> np.ndarray:
    return A.ravel(order="F" if order == "column_major" else "C")


def matrix_inverse(matrix: Any, covariance: Any, *, vec_order: str,
                   path: Path = ("matrix",)) -> Propagation:
    """A⁻¹ with the covariance of vec(A⁻¹), both in ``vec_order`` ("row_major" or
    "column_major": the order the covariance of vec(A) is given in)."""
    if vec_order not in ORDERS:
        raise InvalidInput("vec_order must be \"row_major\" (rows stacked: A11, A12, …) or "
                           "\"column_major\" (columns stacked: A11, A21, …)",
                           path=("vec_order",))
    A = finite_array(matrix, path, "matrix", (None, None))
    n = A.shape[0]
    if A.shape != (n, n) or n == 0:
        raise InvalidInput(f"the matrix must be square, got {A.shape[0]}×{A.shape[1]}",
                           path=path)
    if n > MAX_SIZE:
        raise InvalidInput(f"the matrix is {n}×{n}; at most {MAX_SIZE}×{MAX_SIZE} is accepted "
                           "(its covariance has n² rows)", path=path)
    S = covariance_matrix(covariance, n * n, ("covariance",))
    s = np.linalg.svd(A, compute_uv=False)
    condition = float(s[0] / s[-1]) if s[-1] > 0 else np.inf
    if not condition < CONDITION_LIMIT:
        raise DegenerateConfiguration(f"the matrix is singular or nearly so (condition number "
                                      f"{condition:.3g} ≥ {CONDITION_LIMIT:g}): its inverse is "
                                      "not determined", path=path)
    B = np.linalg.inv(A)
    J = inverse_jacobian(B, vec_order)
    C = J @ S @ J.T
    C = 0.5 * (C + C.T)
    what = ("rows stacked: [B11, B12, …, B1n, B21, …]" if vec_order == "row_major"
            else "columns stacked: [B11, B21, …, Bn1, B12, …]")
    text = (f"value: B = A⁻¹ (n×n). covariance: of vec(B), {vec_order.replace('_', '-')} "
            f"({what}), first order. jacobian: ∂vec(B)/∂vec(A), both in the same order "
            f"(= −(B ⊗ Bᵀ) row-major, −(Bᵀ ⊗ B) column-major; Förstner ch. 14).")
    std = np.sqrt(np.clip(np.diag(C), 0.0, None))
    return Propagation(B, C, J, text, extras={
        "vec_order": vec_order, "condition_number": condition,
        "std_matrix": std.reshape((n, n), order="F" if vec_order == "column_major" else "C"),
        "note": "first order only: when σ(A) is not small against the smallest singular value "
                "of A, the inverse is biased and its moments may not exist (Förstner ch. 13)",
        "smallest_singular_value": float(s[-1])})

"""Validation helpers and tolerances of the gauge computations: weights in [0, 1] (Förstner's
lecture notes, ch. 15, (15.5)), H, the datum's normal matrix HᵀWH and square covariances."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import InvalidCovariance, InvalidInput, Path, RankDeficient
from ..linalg import _describe_combinations, format_combination
from ..propagation.common import (
    MAX_DENSE,
    PSD_TOLERANCE,
    SYMMETRY_TOLERANCE,
    finite_array,
)

RANK_RTOL = 1e-9          # eigenvalue λ counts when λ > RANK_RTOL · λ_max
CONDITION_RTOL = 1e-10    # HᵀWH (or H₁) singular when λ_min < CONDITION_RTOL · λ_max
GAUGE_RTOL = 1e-8         # ‖HᵀW_in Σ‖ ≤ GAUGE_RTOL · ‖HᵀW_in‖ ‖Σ‖ for a stated input gauge


def _weights(weights: Any, U: int, path: Path) -> np.ndarray:
    if weights is None:
        return np.ones(U)
    w = finite_array(weights, path, "weights", (U,))
    if np.any((w < 0) | (w > 1)):
        raise InvalidInput("weights must lie in [0, 1] (Förstner (15.5))",
                           path=(*path, int(np.flatnonzero((w < 0) | (w > 1))[0])))
    return w


def _basis(H: Any, U: int | None, path: Path) -> np.ndarray:
    Hm = finite_array(H, path, "H")
    if Hm.ndim == 1:
        Hm = Hm[:, None]
    if Hm.ndim != 2 or (U is not None and Hm.shape[0] != U):
        raise InvalidInput(f"H must be U×k with U = {U} rows", path=path)
    return Hm


def _datum_normal(H: np.ndarray, w: np.ndarray, names: Sequence[str], path: Path
                  ) -> np.ndarray:
    """M = HᵀWH, refused (RankDeficient naming the unfixed freedoms) when singular."""
    M = H.T @ (w[:, None] * H)
    M = 0.5 * (M + M.T)
    lam, V = np.linalg.eigh(M)
    small = lam <= CONDITION_RTOL * max(lam[-1], 0.0)
    if lam[-1] <= 0 or small.any():
        combos = _describe_combinations(V[:, small] if lam[-1] > 0 else np.eye(len(lam)),
                                        list(names))
        raise RankDeficient("HᵀWH is singular: the datum (the parameters with weight > 0) "
                            "does not fix the gauge freedom"
                            f"{'s' if len(combos) > 1 else ''} "
                            + "; ".join(format_combination(c) for c in combos)
                            + " (e.g. a 2D similarity needs at least two datum points)",
                            path=path, null_space=combos)
    return M


def square_covariance(value: Any, path: Path, what: str = "covariance"
                      ) -> tuple[np.ndarray, np.ndarray]:
    """A U×U covariance, finite, symmetric and positive semi-definite (possibly singular), with
    its eigenvalues (ascending; one decomposition serves the check and the rank). Tolerances
    as ``engine.propagation.common.check_covariance``."""
    S = finite_array(value, path, what)
    if S.ndim != 2 or S.shape[0] != S.shape[1] or S.shape[0] == 0:
        got = "×".join(map(str, S.shape)) or "a scalar"
        raise InvalidInput(f"{what} must be a square U×U matrix, got {got}", path=path)
    if S.shape[0] > MAX_DENSE:
        raise InvalidInput(f"{what} is {S.shape[0]}×{S.shape[0]}; at most {MAX_DENSE}×"
                           f"{MAX_DENSE} is accepted", path=path)
    scale = float(np.max(np.abs(S)))
    if scale > 0:
        asym = np.abs(S - S.T) / scale
        if np.any(asym > SYMMETRY_TOLERANCE):
            i, j = (int(t) for t in np.argwhere(asym > SYMMETRY_TOLERANCE)[0])
            raise InvalidCovariance(f"{what} is not symmetric: entries ({i}, {j}) = "
                                    f"{S[i, j]:.6g} and ({j}, {i}) = {S[j, i]:.6g} differ",
                                    path=path)
    S = 0.5 * (S + S.T)
    lam = np.linalg.eigvalsh(S)
    if lam[0] < -PSD_TOLERANCE * max(abs(lam[-1]), abs(lam[0])):
        raise InvalidCovariance(f"{what} is not positive semi-definite (smallest eigenvalue "
                                f"{lam[0]:.3g}, largest {lam[-1]:.3g})", path=path)
    return S, lam


def _names(names: Sequence[str] | None, k: int) -> list[str]:
    return list(names) if names is not None else [f"freedom {j}" for j in range(k)]


def _eig_rank(S: np.ndarray, lam: np.ndarray | None = None) -> tuple[int, np.ndarray, float]:
    """Numerical rank: eigenvalues above RANK_RTOL × the largest."""
    if lam is None:
        lam = np.linalg.eigvalsh(0.5 * (S + S.T)) if S.size else np.zeros(0)
    top = float(max(lam[-1], 0.0)) if lam.size else 0.0
    tol = RANK_RTOL * top
    return int(np.sum(lam > tol)), lam, tol


def _rel(num: float, den: float) -> float:
    return float(num / den) if den > 0 else float(num)

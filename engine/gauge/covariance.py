"""The gauge change of a sparse solution's covariance through callables (k solves, no U×U matrix;
Förstner's lecture notes, ch. 15, (15.6))."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .validation import (
    _datum_normal,
    _names,
    _weights,
)


class GaugeCovariance:
    """Σ' = S Σ₀ Sᵀ for a gauge-fixed covariance Σ₀ known only through callables, never U×U.

    ``solve(R)`` returns Σ₀ R for R (U×m); ``blocks(index_blocks)`` returns the list of the
    diagonal blocks Σ₀[ia][:, ia] for the index arrays ia. With M = HᵀWH,
    B = Σ₀WH M⁻¹ (U×k, k solves) and C = M⁻¹(WH)ᵀB (k×k):
    Σ'_ab = Σ₀_ab − B_a H_bᵀ − H_a B_bᵀ + H_a C H_bᵀ (from S = I − H M⁻¹HᵀW).
    O(U·k) memory beyond what the callables use."""

    def __init__(self, solve: Callable[[np.ndarray], np.ndarray],
                 blocks: Callable[[Sequence[np.ndarray]], Sequence[np.ndarray]],
                 H: np.ndarray, weights: np.ndarray,
                 names: Sequence[str] | None = None) -> None:
        Hm = np.asarray(H, dtype=float)
        U, k = Hm.shape
        w = _weights(weights, U, ("weights",))
        self.H = Hm
        self.weights = w
        self._M = _datum_normal(Hm, w, _names(names, k), ("weights",))
        WH = w[:, None] * Hm
        SWH = np.asarray(solve(WH), dtype=float).reshape(U, k)
        self.B = np.linalg.solve(self._M, SWH.T).T                # Σ₀WH M⁻¹ (M symmetric)
        C = np.linalg.solve(self._M, WH.T @ self.B)
        self.C = 0.5 * (C + C.T)
        self._blocks = blocks

    def blocks(self, index_blocks: Sequence[Any]) -> list[np.ndarray]:
        """Σ'[ia, ia] for each index array ia (each m×m)."""
        idx = [np.asarray(ia, dtype=int).ravel() for ia in index_blocks]
        base = self._blocks(idx)
        if idx and len({ia.size for ia in idx}) == 1:             # equal sizes: vectorised
            I = np.stack(idx)
            Ha, Ba = self.H[I], self.B[I]                          # n×m×k
            X = (np.asarray(base, dtype=float) - Ba @ Ha.transpose(0, 2, 1)
                 - Ha @ Ba.transpose(0, 2, 1) + Ha @ self.C @ Ha.transpose(0, 2, 1))
            return list(0.5 * (X + X.transpose(0, 2, 1)))
        out = []
        for ia, S0 in zip(idx, base, strict=True):
            Ha, Ba = self.H[ia], self.B[ia]
            X = np.asarray(S0, dtype=float) - Ba @ Ha.T - Ha @ Ba.T + Ha @ self.C @ Ha.T
            out.append(0.5 * (X + X.T))
        return out

    def cross_block(self, S0_ab: np.ndarray, a: Any, b: Any) -> np.ndarray:
        """Σ'[a, b] from the caller's Σ₀[a, b] (e.g. a relative ellipse's cross block)."""
        a, b = np.asarray(a, dtype=int), np.asarray(b, dtype=int)
        Ha, Hb = self.H[a], self.H[b]
        return (np.asarray(S0_ab, dtype=float) - self.B[a] @ Hb.T - Ha @ self.B[b].T
                + Ha @ self.C @ Hb.T)

    def transform(self, dx: np.ndarray) -> np.ndarray:
        """S Δx = Δx − H M⁻¹HᵀW Δx (Förstner (15.8)), O(U·k)."""
        dx = np.asarray(dx, dtype=float)
        return dx - self.H @ np.linalg.solve(self._M, self.H.T @ (self.weights * dx))

"""S-transformations of dense covariances (Förstner's lecture notes, ch. 15, (15.6)–(15.11)):
the singular S-matrix, the regular (reduced) form and the reduced basis of the
gauge-invariant functions."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import linalg

from ..errors import InvalidInput, Path, RankDeficient
from ..propagation.common import (
    finite_array,
)
from .basis import check_basis
from .validation import (
    CONDITION_RTOL,
    GAUGE_RTOL,
    _basis,
    _datum_normal,
    _eig_rank,
    _names,
    _rel,
    _weights,
    square_covariance,
)


def s_matrix(H: np.ndarray, weights: np.ndarray | None = None,
             names: Sequence[str] | None = None) -> np.ndarray:
    """The singular S-matrix S = I − H (HᵀWH)⁻¹ HᵀW (U×U), Förstner (15.6): an oblique projector
    with S H = 0 (15.7), symmetric only for W ∝ I."""
    U, k = H.shape
    w = _weights(weights, U, ("weights",))
    M = _datum_normal(H, w, _names(names, k), ("weights",))
    return np.eye(U) - H @ np.linalg.solve(M, (w[:, None] * H).T)


def reduced_basis(H: np.ndarray) -> np.ndarray:
    """J_r = null(Hᵀ): U×(U−k) with orthonormal columns, J_rᵀJ_r = I_{U−k} (Förstner (15.23),
    corrected), spanning the gauge-invariant (estimable) functions."""
    return linalg.null_space(H.T, rcond=CONDITION_RTOL ** 0.5)


@dataclass
class STransform:
    """Result of ``s_transform``. ``covariance``: Σ' = SΣSᵀ (U×U, singular mode) or Σ_r
    ((U−k)×(U−k), regular mode) of the parameters ``parameters`` (row indices into x).
    ``transformed``: S Δx or S_r Δx when a correction vector was given. ``checks``: the
    relative norms ‖SH‖/‖H‖, ‖HᵀWΣ'‖/(‖HᵀW‖‖Σ'‖), rank(Σ') against U − k, and the input's
    rank and stated-gauge residual."""

    mode: str
    covariance: np.ndarray
    parameters: np.ndarray
    weights: np.ndarray
    datum_parameters: np.ndarray
    checks: dict[str, Any]
    transformed: np.ndarray | None = None


def _check_input(Sigma: np.ndarray, lam: np.ndarray, H: np.ndarray, input_weights: Any,
                 path: Path) -> dict[str, Any]:
    """Input rank must be U − k (a gauge-fixed covariance) or U (regular); fewer means H does
    not span Σ's null space (a partial H). With ``input_weights`` also HᵀW_inΣ = 0 (15.11):
    Σ is in the gauge it is said to be in (for a pseudo-inverse: all weights 1, ΣH = 0)."""
    U, k = H.shape
    rank, _lam, tol = _eig_rank(Sigma, lam)
    out: dict[str, Any] = {"input_rank": rank, "input_rank_tolerance": tol}
    if rank < U - k:
        raise RankDeficient(f"the covariance has rank {rank}, a defect of {U - rank} > k = {k}:"
                            " H does not span its null space (a partial H leaves the "
                            "transformed covariance singular; give all gauge freedoms), or "
                            "the adjustment held more than k parameters (a constrained "
                            "network: not a change of gauge)", path=path, rank=rank, k=k)
    if U - k < rank < U:
        raise InvalidInput(f"the covariance is singular with a defect of {U - rank} < k = {k}:"
                           " a covariance in a gauge of k freedoms has a defect of k (or none);"
                           " H has freedoms the covariance determines", path=path, rank=rank,
                           k=k)
    if input_weights is not None:
        w_in = _weights(input_weights, U, ("input_weights",))
        WH = w_in[:, None] * H
        res = _rel(np.linalg.norm(WH.T @ Sigma), np.linalg.norm(WH) * np.linalg.norm(Sigma))
        out["input_gauge_residual"] = res
        if res > GAUGE_RTOL:
            raise InvalidInput(f"the covariance is not in the stated input gauge: "
                               f"‖HᵀW_inΣ‖/(‖HᵀW_in‖‖Σ‖) = {res:.3g} > {GAUGE_RTOL:g} (Förstner "
                               "(15.11)); H does not span its null space or input_weights is "
                               "not its gauge", path=("input_weights",), residual=res)
    return out


def s_transform(covariance: Any, H: Any, weights: Any = None, *, mode: str = "singular",
                datum_parameters: Sequence[int] | None = None, x: Any = None,
                names: Sequence[str] | None = None, input_weights: Any = None,
                covariance_path: Path = ("covariance",), basis_path: Path = ("H",),
                weights_path: Path = ("weights",)) -> STransform:
    """Move a (possibly singular) covariance Σ (U×U) to the gauge of ``weights``.

    ``mode="singular"``: Σ' = S Σ Sᵀ (Förstner (15.9)), HᵀWΣ' = 0 (15.11), rank U − k.
    ``mode="regular"``: the datum is k parameters (``datum_parameters``, or 0/1 weights with k
    ones) with H₁ = H[datum] regular; S_r = [−H₂H₁⁻¹, I] over the others (15.18) and
    Σ_r = S_r Σ S_rᵀ (15.20), (U−k)×(U−k), which equals fixing the datum parameters.
    ``x``: a correction vector Δx (U,), returned as S Δx (15.8) or S_r Δx (15.19)."""
    Sigma, lam = square_covariance(covariance, covariance_path)
    U = Sigma.shape[0]
    Hm = _basis(H, U, basis_path)
    k = Hm.shape[1]
    nm = _names(names, k)
    check_basis(Hm, nm, basis_path)
    checks = _check_input(Sigma, lam, Hm, input_weights, covariance_path)
    dx = None if x is None else finite_array(x, ("x",), "x", (U,))
    if mode == "singular":
        if datum_parameters is not None:
            raise InvalidInput("datum_parameters are for mode regular; give weights",
                               path=("datum_parameters",))
        w = _weights(weights, U, weights_path)
        M = _datum_normal(Hm, w, nm, weights_path)
        WH = w[:, None] * Hm
        # S = I − H M⁻¹(WH)ᵀ: SΣSᵀ = Σ − BHᵀ − HBᵀ + HCHᵀ, B = ΣWH M⁻¹, C = M⁻¹(WH)ᵀB
        B = np.linalg.solve(M, (Sigma @ WH).T).T
        C = np.linalg.solve(M, WH.T @ B)
        HB = Hm @ B.T
        Sp = Sigma - HB - HB.T + Hm @ (0.5 * (C + C.T)) @ Hm.T
        Sp = 0.5 * (Sp + Sp.T)
        SH = Hm - Hm @ np.linalg.solve(M, WH.T @ Hm)
        rank, _lam, tol = _eig_rank(Sp)
        checks.update(
            SH=_rel(np.linalg.norm(SH), np.linalg.norm(Hm)),
            HtWSigma=_rel(np.linalg.norm(WH.T @ Sp), np.linalg.norm(WH) * np.linalg.norm(Sp)),
            rank=rank, expected_rank=U - k, rank_tolerance=tol)
        if rank < U - k:
            _refuse_rank(rank, U, k, covariance_path)
        moved = None if dx is None else dx - Hm @ np.linalg.solve(M, WH.T @ dx)
        return STransform("singular", Sp, np.arange(U), w, np.flatnonzero(w > 0), checks,
                          moved)
    if mode != "regular":
        raise InvalidInput("mode must be 'singular' or 'regular'", path=("mode",))
    datum = _regular_datum(datum_parameters, weights, U, k, weights_path)
    rest = np.setdiff1d(np.arange(U), datum)
    H1, H2 = Hm[datum], Hm[rest]
    sv = np.linalg.svd(H1, compute_uv=False)
    if sv[-1] <= CONDITION_RTOL ** 0.5 * sv[0]:
        raise RankDeficient("H₁ (the rows of H at the datum parameters) is singular: these "
                            "parameters cannot fix the gauge (e.g. only x-coordinates, or a "
                            "single point for a rotation)", path=("datum_parameters",)
                            if datum_parameters is not None else weights_path)
    T = np.linalg.solve(H1.T, H2.T).T                             # H₂H₁⁻¹, (U−k)×k
    Sigma_r = _regular_sandwich(Sigma, datum, rest, T)
    rank, _lam, tol = _eig_rank(Sigma_r)
    checks.update(SH=_rel(np.linalg.norm(H2 - T @ H1), np.linalg.norm(Hm)), rank=rank,
                  expected_rank=U - k, rank_tolerance=tol)
    if rank < U - k:
        _refuse_rank(rank, U, k, covariance_path)
    w = np.zeros(U)
    w[datum] = 1.0
    return STransform("regular", Sigma_r, rest, w, datum, checks,
                      None if dx is None else dx[rest] - T @ dx[datum])


def _refuse_rank(rank: int, U: int, k: int, path: Path) -> None:
    raise RankDeficient(f"the transformed covariance has rank {rank} < U − k = {U - k}: the "
                        "null space of the covariance contains gauge-invariant functions, so "
                        "H does not span it (H is not the gauge freedom of this covariance)",
                        path=path, rank=rank, expected_rank=U - k)


def _regular_datum(datum_parameters, weights, U: int, k: int, path: Path) -> np.ndarray:
    if datum_parameters is not None:
        if weights is not None:
            raise InvalidInput("give datum_parameters or weights, not both",
                               path=("datum_parameters",))
        d = np.asarray(datum_parameters)
        where: Path = ("datum_parameters",)
        if d.ndim != 1 or d.dtype.kind not in "iu":
            raise InvalidInput("datum_parameters must be parameter indices", path=where)
    elif weights is not None:
        w = _weights(weights, U, path)
        if not np.all((w == 0) | (w == 1)):
            raise InvalidInput("the regular S-transformation needs 0/1 weights (Förstner (15.13))",
                               path=path)
        d, where = np.flatnonzero(w == 1), path
    else:
        raise InvalidInput(f"mode regular needs the k = {k} datum parameters "
                           "(datum_parameters or 0/1 weights)", path=("datum_parameters",))
    if d.size != k or np.unique(d).size != k:
        raise InvalidInput(f"the regular S-transformation fixes exactly k = {k} distinct "
                           f"parameters, got {d.size}", path=where)
    if d.min() < 0 or d.max() >= U:
        raise InvalidInput(f"datum parameter indices must be in 0…{U - 1}", path=where)
    return np.sort(d)



def _regular_sandwich(S: np.ndarray, datum: np.ndarray, rest: np.ndarray, T: np.ndarray
                      ) -> np.ndarray:
    """S_r Σ S_rᵀ for S_r = [−T, I] (datum columns, then the rest), Förstner (15.20):
    Σ₂₂ − TΣ₁₂ − Σ₂₁Tᵀ + TΣ₁₁Tᵀ, O(U²k)."""
    TS12 = T @ S[np.ix_(rest, datum)].T
    out = S[np.ix_(rest, rest)] - TS12 - TS12.T + T @ S[np.ix_(datum, datum)] @ T.T
    return 0.5 * (out + out.T)

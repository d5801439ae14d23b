"""Gauge freedom: S-transformations of covariance matrices, reduced coordinates and the
comparison of a covariance with a criterion matrix (Förstner ch. 15, corrected per the notes'
errata), plus the gauge change of a sparse solution through callables (no U×U matrix).

Conventions. U parameters, k gauge freedoms. ``H`` (U×k) spans the gauge freedoms (the null
space of the normal matrix of a free network): translations, rotations about the centroid and
scale of the approximate coordinates, centred and scaled for conditioning. ``weights`` w (U,)
in [0, 1] choose the datum: W = Diag(w) (Förstner (15.5)). S-transformations act on covariances
and on corrections (differentials) Δx, not on coordinates themselves (footnote of ch. 15):
comparing the coordinates of two estimates needs a K-transformation (a similarity fitted
between them) first.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import linalg

from .errors import (
    InvalidCovariance,
    InvalidInput,
    Path,
    RankDeficient,
)
from .linalg import _describe_combinations, format_combination
from .propagation.common import (
    MAX_DENSE,
    PSD_TOLERANCE,
    SYMMETRY_TOLERANCE,
    check_covariance,
    finite_array,
)

FREEDOMS: dict[int, tuple[str, ...]] = {
    1: ("height", "scale"),
    2: ("translation x", "translation y", "rotation", "scale"),
    3: ("translation x", "translation y", "translation z", "rotation about x",
        "rotation about y", "rotation about z", "scale"),
}
"""The freedoms that can be named, per point dimension."""

GAUGE_TYPES: dict[str, dict[int, tuple[str, ...]]] = {
    "height": {1: FREEDOMS[1][:1]},
    "translation": {1: FREEDOMS[1][:1], 2: FREEDOMS[2][:2], 3: FREEDOMS[3][:3]},
    "rigid": {2: FREEDOMS[2][:3], 3: FREEDOMS[3][:6]},
    "similarity": {2: FREEDOMS[2], 3: FREEDOMS[3]},
}
"""Shorthands: 1D height 1; 2D translation 2, rigid 3, similarity 4;
3D translation 3, rigid 6, similarity 7."""

RANK_RTOL = 1e-9          # eigenvalue λ counts when λ > RANK_RTOL · λ_max
CONDITION_RTOL = 1e-10    # HᵀWH (or H₁) singular when λ_min < CONDITION_RTOL · λ_max
GAUGE_RTOL = 1e-8         # ‖HᵀW_in Σ‖ ≤ GAUGE_RTOL · ‖HᵀW_in‖ ‖Σ‖ for a stated input gauge


# -- the gauge basis H ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Gauge:
    """H (U×k) with named columns. ``index`` (P×D) maps point p's coordinate d to its row of
    H (−1: not a parameter); rows of other parameters are zero (the caller may fill them, e.g.
    +1 in the rotation column for the orientation unknowns of direction sets). Rotation and
    scale columns are in units of ``scale`` (the RMS distance of the points from
    ``centroid``): rotation about z is (−(y−ȳ), x−x̄)/scale per point."""

    H: np.ndarray
    freedoms: tuple[str, ...]
    dimension: int
    index: np.ndarray
    centroid: np.ndarray
    scale: float
    gauge_type: str | None = None

    @property
    def k(self) -> int:
        return self.H.shape[1]

    def describe(self) -> dict[str, Any]:
        return {"type": self.gauge_type, "freedoms": list(self.freedoms),
                "dimension": self.dimension, "k": self.k, "centroid": self.centroid,
                "scale": self.scale}


def freedoms_of(gauge_type: str, dimension: int, path: Path = ("gauge_type",)
                ) -> tuple[str, ...]:
    """The freedoms of a ``gauge_type`` shorthand for points of ``dimension``."""
    by_dim = GAUGE_TYPES.get(gauge_type)
    if by_dim is None:
        raise InvalidInput(f"unknown gauge_type {gauge_type!r}; one of "
                           f"{', '.join(GAUGE_TYPES)}", path=path)
    if dimension not in by_dim:
        dims = ", ".join(f"{d}D" for d in by_dim)
        raise InvalidInput(f"gauge_type {gauge_type!r} is for {dims} points, the coordinates "
                           f"are {dimension}D", path=path)
    return by_dim[dimension]


def gauge_basis(coordinates: Any, freedoms: Sequence[str] | None = None, *,
                gauge_type: str | None = None, index: Any = None,
                n_parameters: int | None = None, path: Path = ("coordinates",)) -> Gauge:
    """H (U×k) of the named ``freedoms`` (or a ``gauge_type``) for approximate
    ``coordinates`` (P×D, D = 1, 2, 3), Förstner (15.1)–(15.4) linearised: translations are 1 in
    their coordinate, rotations ω × (x − x̄)/s, scale (x − x̄)/s (x̄ centroid, s RMS radius).

    ``index`` (P×D ints, −1 for coordinates that are no parameters) places the rows; default
    point p's coordinate d at row p·D + d. ``n_parameters`` U (default: max index + 1) leaves
    the remaining rows zero. Raises ``RankDeficient`` when the columns are dependent (e.g. a
    rotation of coincident points)."""
    X = finite_array(coordinates, path, "coordinates")
    if X.ndim == 1 and X.size:
        X = X[:, None]
    if X.ndim != 2 or X.shape[0] == 0 or X.shape[1] not in FREEDOMS:
        raise InvalidInput("coordinates must be P×D with D = 1, 2 or 3 and P ≥ 1", path=path)
    P, D = X.shape
    if (freedoms is None) == (gauge_type is None):
        raise InvalidInput("give either freedoms or gauge_type", path=("gauge_type",))
    if gauge_type is not None:
        freedoms = freedoms_of(gauge_type, D)
    freedoms = tuple(freedoms)
    allowed = FREEDOMS[D]
    for j, f in enumerate(freedoms):
        if f not in allowed:
            raise InvalidInput(f"freedom {f!r} is not one of {D}D points' freedoms: "
                               f"{', '.join(allowed)}", path=("freedoms", j))
    if len(set(freedoms)) != len(freedoms) or not freedoms:
        raise InvalidInput("freedoms must be distinct and not empty", path=("freedoms",))
    if index is None:
        idx = np.arange(P * D).reshape(P, D)
    else:
        idx = np.asarray(index)
        if idx.shape != (P, D) or idx.dtype.kind not in "iu":
            raise InvalidInput(f"index must be {P}×{D} integers", path=("index",))
    used = idx[idx >= 0]
    if used.size != np.unique(used).size:
        raise InvalidInput("index maps two coordinates to the same parameter", path=("index",))
    U = int(used.max()) + 1 if used.size else 0
    if n_parameters is not None:
        if n_parameters < U:
            raise InvalidInput(f"n_parameters {n_parameters} < largest index + 1 = {U}",
                               path=("n_parameters",))
        U = int(n_parameters)
    centroid = X.mean(axis=0)
    Xc = X - centroid
    s = float(np.sqrt(np.mean(np.sum(Xc**2, axis=1))))
    Xs = Xc / s if s > 0 else Xc
    cols = []
    for f in freedoms:
        c = np.zeros((P, D))
        if f == "height":
            c[:, 0] = 1.0
        elif f.startswith("translation"):
            c[:, "xyz".index(f[-1])] = 1.0
        elif f == "scale":
            c = Xs.copy()
        elif D == 2:                              # rotation in the plane: (−y, x)
            c[:, 0], c[:, 1] = -Xs[:, 1], Xs[:, 0]
        else:                                     # ω × r for ω the unit axis
            c = np.cross(np.eye(3)["xyz".index(f[-1])], Xs)
        cols.append(c)
    H = np.zeros((U, len(freedoms)))
    mask = idx >= 0
    for j, c in enumerate(cols):
        H[idx[mask], j] = c[mask]
    gauge = Gauge(H, freedoms, D, idx, centroid, s, gauge_type)
    check_basis(H, freedoms, path=path)
    return gauge


def check_basis(H: np.ndarray, names: Sequence[str], path: Path = ("H",)) -> None:
    """H must have independent columns (RankDeficient naming the dependent freedoms)."""
    if H.shape[1] == 0:
        raise InvalidInput("H has no columns", path=path)
    if H.shape[1] > H.shape[0]:
        raise InvalidInput(f"H has {H.shape[1]} columns for {H.shape[0]} parameters",
                           path=path)
    norms = np.linalg.norm(H, axis=0)
    zero = norms == 0
    Hn = H / np.where(zero, 1.0, norms)
    s, Vt = np.linalg.svd(Hn, full_matrices=False)[1:]
    small = s <= CONDITION_RTOL ** 0.5 * s[0]
    if zero.any() or small.any():
        null = np.eye(H.shape[1])[:, zero] if zero.any() else Vt[small].T
        combos = _describe_combinations(null, list(names))
        raise RankDeficient("the gauge freedoms are not independent for these coordinates: "
                            + "; ".join(format_combination(c) for c in combos)
                            + " (e.g. a rotation or scale of coincident points)", path=path,
                            null_space=combos)


# -- validation helpers ------------------------------------------------------------------------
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


# -- S-transformations (dense) -----------------------------------------------------------------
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


# -- criterion matrices ------------------------------------------------------------------------
@dataclass
class Comparison:
    """λ of (J_rᵀCJ_r, J_rᵀQJ_r) = λ(S_rCS_rᵀ, S_rQS_rᵀ) (Förstner (15.28), S read as S_rᵀ).
    ``precise_enough``: λ_max ≤ 1 (+ tolerance), i.e. every gauge-invariant function is at
    least as precise under C as under Q. ``worst_function``: the U coefficients f (unit norm,
    largest entry positive) of the function with the largest ratio fᵀCf / fᵀQf = λ_max; with
    a repeated λ_max (``multiplicity`` > 1) a canonical member of its eigenspace."""

    eigenvalues: np.ndarray
    lambda_max: float
    lambda_min: float
    precise_enough: bool
    worst_function: np.ndarray
    worst_sigma: float
    worst_sigma_criterion: float
    n_functions: int
    multiplicity: int = 1


def compare_covariances(C: Any, Q: Any, H: Any, *, c_path: Path = ("covariance",),
                        q_path: Path = ("criterion",), basis_path: Path = ("H",),
                        names: Sequence[str] | None = None, tolerance: float = 1e-9
                        ) -> Comparison:
    """Compare a covariance C with a criterion Q (both U×U, any gauge or regular) on the
    gauge-invariant functions J_r = null(Hᵀ): generalised eigenvalues of J_rᵀCJ_r and
    J_rᵀQJ_r, Förstner (15.28)–(15.31), computed in the equivalent basis S_rᵀ (k datum
    parameters by pivoted QR of Hᵀ) in O(U²k) plus the (U−k)² eigenproblem. Independent of
    the gauges C and Q are given in, since J_rᵀS = J_rᵀ (and S_rS = S_r) for every
    S = I − H(HᵀWH)⁻¹HᵀW. Raises InvalidCovariance if Q is singular on those functions."""
    Cm, _ = square_covariance(C, c_path)
    U = Cm.shape[0]
    Qm, _ = square_covariance(Q, q_path, "criterion")
    if Qm.shape != Cm.shape:
        raise InvalidInput(f"criterion must be {U}×{U}, got {Qm.shape[0]}×{Qm.shape[1]}",
                           path=q_path)
    Hm = _basis(H, U, basis_path)
    check_basis(Hm, _names(names, Hm.shape[1]), basis_path)
    if Hm.shape[1] >= U:
        raise InvalidInput("H spans all parameters: no gauge-invariant function is left",
                           path=basis_path)
    # the basis S_rᵀ of the gauge-invariant functions (regular S-matrix, datum by pivoted QR):
    # the same λ as J_r (15.28), in O(U²k) instead of O(U³)
    datum = np.sort(linalg.qr(Hm.T, pivoting=True, mode="r")[1][:Hm.shape[1]])
    rest = np.setdiff1d(np.arange(U), datum)
    T = np.linalg.solve(Hm[datum].T, Hm[rest].T).T
    A = _regular_sandwich(Cm, datum, rest, T)
    B = _regular_sandwich(Qm, datum, rest, T)
    lb = np.linalg.eigvalsh(B)
    if lb[0] <= RANK_RTOL * max(lb[-1], 0.0):
        raise InvalidCovariance("the criterion matrix is singular on the gauge-invariant "
                                "functions (S_rQS_rᵀ not positive definite): it cannot bound "
                                "them; its own defect must be inside the span of H",
                                path=q_path, smallest_eigenvalue=float(lb[0]))
    lam, Y = linalg.eigh(A, B)
    lam = np.clip(lam, 0.0, None)   # C is PSD: negative values are round-off
    m = int(np.sum(lam >= lam[-1] * (1 - 1e-9)))
    # a canonical vector of λ_max's eigenspace (any basis of it gives the same): the
    # projection onto it of the first coordinate axis that projects longest
    Ym = Y[:, -m:]
    Fm = np.zeros((U, m))
    Fm[rest], Fm[datum] = Ym, -T.T @ Ym                          # S_rᵀ y
    F = np.linalg.qr(Fm)[0]
    norms = np.linalg.norm(F, axis=1)
    u = int(np.flatnonzero(norms >= norms.max() * (1 - 1e-9))[0])
    f = F @ F[u]
    f = f / np.linalg.norm(f)
    f = f * np.sign(f[np.argmax(np.abs(f) >= np.abs(f).max() * (1 - 1e-9))])
    return Comparison(lam, float(lam[-1]), float(lam[0]), bool(lam[-1] <= 1.0 + tolerance),
                      f, float(np.sqrt(max(f @ Cm @ f, 0.0))), float(np.sqrt(f @ Qm @ f)),
                      U - Hm.shape[1], m)


def _regular_sandwich(S: np.ndarray, datum: np.ndarray, rest: np.ndarray, T: np.ndarray
                      ) -> np.ndarray:
    """S_r Σ S_rᵀ for S_r = [−T, I] (datum columns, then the rest), Förstner (15.20):
    Σ₂₂ − TΣ₁₂ − Σ₂₁Tᵀ + TΣ₁₁Tᵀ, O(U²k)."""
    TS12 = T @ S[np.ix_(rest, datum)].T
    out = S[np.ix_(rest, rest)] - TS12 - TS12.T + T @ S[np.ix_(datum, datum)] @ T.T
    return 0.5 * (out + out.T)


def criterion_matrix(coordinates: Any, *, kind: str = "isotropic", sigma: float | None = None,
                     c: float | None = None, d0: float | None = None,
                     path: Path = ("criterion",)) -> np.ndarray:
    """A criterion matrix Q (U×U, U = P·D, point-major) for points ``coordinates`` (P×D).

    ``isotropic``: Q = σ² I. ``distance`` (Baarda's chaotic structure): every coordinate
    difference between points i, j has variance c·d_ij, coordinates independent:
    Q_ij = (d0² − ½ c d_ij) I_D. d0² (default c · max d_ij) only adds a translation term,
    invisible on gauge-invariant functions when the gauge contains the translations; Q must
    come out positive semi-definite (InvalidCovariance otherwise: raise d0)."""
    X = finite_array(coordinates, ("coordinates",), "coordinates")
    if X.ndim == 1:
        X = X[:, None]
    P, D = X.shape
    if kind == "isotropic":
        if sigma is None or not (np.isfinite(sigma) and sigma > 0):
            raise InvalidInput("the isotropic criterion needs sigma > 0", path=(*path, "sigma"))
        return sigma**2 * np.eye(P * D)
    if kind != "distance":
        raise InvalidInput("criterion kind must be 'isotropic' or 'distance'",
                           path=(*path, "kind"))
    if c is None or not (np.isfinite(c) and c > 0):
        raise InvalidInput("the distance criterion needs c > 0 (variance per unit distance)",
                           path=(*path, "c"))
    d = np.sqrt(np.sum((X[:, None, :] - X[None, :, :]) ** 2, axis=-1))
    q0 = c * d.max() if d0 is None else d0**2
    Q1 = q0 - 0.5 * c * d
    check_covariance(Q1, (*path, "d0"), "the distance criterion (per coordinate)")
    return np.kron(Q1, np.eye(D))


# -- sparse-friendly gauge change --------------------------------------------------------------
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

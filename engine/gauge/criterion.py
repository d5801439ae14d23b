"""Criterion matrices and the comparison of a covariance with one on the gauge-invariant functions
(Förstner's lecture notes, ch. 15)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import linalg

from ..errors import InvalidCovariance, InvalidInput, Path
from ..propagation.common import (
    check_covariance,
    finite_array,
)
from .basis import check_basis
from .transformation import _regular_sandwich
from .validation import (
    RANK_RTOL,
    _basis,
    _names,
    square_covariance,
)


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

"""What surveyors read in a network adjustment (as GNU Gama, JAG3D and Star*Net
print it): m0′/m0 per observation type, the largest decrease of m0 on eliminating one
observation, confidence scales for error ellipses, mean position errors, the connected
components of the network and the sets of a single direction.

m0 is the standard deviation of unit weight: a priori 1 (the stated covariances), a posteriori
σ̂0 = √(Ω/R). Per type k (Förstner's lecture notes, ch. 8, (8.3): the variance component
estimate of one iteration) m0′_k/m0 = √(Ω_k / r_k), Ω_k = Σ_{g∈k} v_gᵀ Σ_g⁻¹ v_g and r_k the sum
of the groups' redundancy numbers. Eliminating group g (d_g rows) lowers Ω by the group's test
quantity X_g = v_gᵀ (Σ_vv)_gg⁻¹ v_g (ch. 6, the test of a removed observation against the others)
and the redundancy by d_g: m0 after = √((Ω − X_g)/(R − d_g)), exact for the linearised model."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy import stats
from scipy.sparse.csgraph import connected_components

DEFAULT_CONFIDENCE = 0.95


def row_redundancy(factor, cov, groups) -> np.ndarray | None:
    """Per row of the groups with several rows (correlated entries, baselines, coordinates):
    r_i = 1 − h_ii of the rows decorrelated by the group's Cholesky factor (Σ_g = L Lᵀ, L
    lower, rows in the group's order; h the hat diagonal of L⁻¹A; Förstner's lecture notes,
    ch. 6, the redundancy numbers of whitened observations). They sum to the group's
    redundancy tr R_gg but depend on the order of its rows (the group's own numbers are the
    invariant ones); GNU Gama prints them per row. None when every group has one row."""
    if all(d == 1 for d in groups.by_dimension) or cov.kind == "dense":
        return None
    return 1.0 - factor.projector(cov).hat_diagonal()


def group_omega(vw: np.ndarray, order: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Ω_g = ‖ṽ_g‖² per group from the whitened residuals (whitening block-diagonal along
    the groups: ``order`` the rows group-major, ``offsets`` their bounds)."""
    sq = np.square(vw[order])
    out = np.zeros(offsets.size - 1)
    size = np.diff(offsets)
    nz = size > 0
    out[nz] = np.add.reduceat(sq, offsets[:-1][nz])
    return out


def m0_by_type(group_kind: list[str], group_count: np.ndarray, omega: np.ndarray,
               redundancy: np.ndarray) -> dict[str, dict]:
    """{type: {m0_prime_over_m0, count, redundancy, omega}}: √(Ω_k/r_k) (None when r_k ≈ 0),
    ``count`` the observations of the type, in order of first appearance."""
    out: dict[str, dict] = {}
    for g, kind in enumerate(group_kind):
        e = out.setdefault(kind, {"count": 0, "redundancy": 0.0, "omega": 0.0})
        e["count"] += int(group_count[g])
        e["redundancy"] += float(redundancy[g]) if np.isfinite(redundancy[g]) else 0.0
        e["omega"] += float(omega[g])
    for e in out.values():
        e["m0_prime_over_m0"] = (float(np.sqrt(e["omega"] / e["redundancy"]))
                                 if e["redundancy"] > 1e-9 else None)
    return out


def largest_m0_decrease(test_quantity: np.ndarray, dims: np.ndarray, available: np.ndarray,
                        omega: float, redundancy: int) -> dict | None:
    """The group whose elimination lowers σ̂0 most: {group, m0, m0_after, ratio}, None without
    a group that can be eliminated (available, and redundancy left)."""
    if redundancy <= 0:
        return None
    ok = available & (redundancy - dims > 0) & np.isfinite(test_quantity)
    if not ok.any():
        return None
    after = np.full(test_quantity.size, np.inf)
    after[ok] = np.sqrt(np.clip(omega - test_quantity[ok], 0.0, None)
                        / (redundancy - dims[ok]))
    g = int(np.argmin(after))
    m0 = float(np.sqrt(omega / redundancy))
    return {"group": g, "m0": m0, "m0_after": float(after[g]),
            "ratio": float(after[g] / m0) if m0 > 0 else None}


@dataclass
class Confidence:
    """Scale factors of the standard ellipses (d = 1, 2, 3) to confidence regions of
    probability p: theoretical √χ²_d(p) (σ0 known), empirical √(d·F_{d,R}(p)) (σ̂0 from R
    redundant observations; None without redundancy)."""

    probability: float
    scale: dict[int, float]
    scale_empirical: dict[int, float] | None


def confidence(probability: float, redundancy: int) -> Confidence:
    dims = (1, 2, 3)
    return Confidence(
        probability=float(probability),
        scale={d: float(np.sqrt(stats.chi2.ppf(probability, d))) for d in dims},
        scale_empirical=({d: float(np.sqrt(d * stats.f.ppf(probability, d, redundancy)))
                          for d in dims} if redundancy > 0 else None))


def mean_position_error(cov: np.ndarray) -> np.ndarray:
    """Helmert's mean position error √(tr Σ_pp) per point (2D: √(σx² + σy²); 1D: σh)."""
    return np.sqrt(np.clip(np.einsum("pii->p", cov), 0.0, None))


def components(incidence: sp.csr_matrix) -> list[np.ndarray]:
    """The connected components of the points (observations × points incidence: an
    observation connects every point it names), largest first."""
    P = incidence.shape[1]
    if P == 0:
        return []
    A = (incidence.T @ incidence).tocsr()
    n, label = connected_components(A, directed=False)
    out = [np.flatnonzero(label == c) for c in range(n)]
    return sorted(out, key=lambda c: (-c.size, int(c[0])))

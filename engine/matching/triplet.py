"""Closure test of three pairwise matching results in an image triplet (Förstner ch. 26, corrected).

Each pairwise result is an affine geometric transformation, optionally with an affine
radiometric one, written as the 5×5 block matrix M = Diag(G, R) of (26.7):
G = [[θ1, θ3, θ5], [θ2, θ4, θ6], [0, 0, 1]] (26.2, column-wise order) and R = [[θ7, θ8], [0, 1]]
(26.3, intensities g ↦ θ7·g + θ8). Models: ``shift`` θ = [p1, p2] (G = [[I, p], [0ᵀ, 1]]),
``affine`` θ = [a11, a21, a12, a22, p1, p2], ``affine_radiometric`` θ = [affine; s, t].

Direction (``maps``): ``first_to_second``: the result of pair (i, j) maps image i into image j,
x_j = G x_i; ``second_to_first``: x_i = G x_j — Förstner's convention ((27.34); G_i maps
image i+1 into image i, so that (26.6) reads G1 G2 G3 = I). Chain: ``cyclic`` pairs (1,2),
(2,3), (3,1), the closure M = T31 T23 T12 (first_to_second) or T12 T23 T31 (second_to_first)
must be the identity; ``open`` pairs (1,2), (2,3), (1,3), the composed T23 T12 (resp.
T12 T23) must equal T13. The misclosure c = θ(composed) − θ(expected): d = 2, 6 or 8
constraints ((26.11) and (26.14) with the −1 on the diagonal entries that (26.14) omits;
the identity is [1,0,0,1,0,0; 1,0], not the e1 of (26.8)).

Σ_cc = J Σ_θθ Jᵀ (26.26) with the Jacobian of the matrix product by the product rule
(instead of transcribing the garbled (26.12)–(26.17)), and X = cᵀ Σ_cc⁻¹ c ~ χ²_d (26.27).
Σ_θθ: independent results by default; or given cross-covariances, a joint matrix, or the
correlation model Σ_ij = ρ S_i S_j with S_i = Σ_i^½ ((26.25) is ρ = −½, which makes Σ_cc
nearly singular for near-identity transformations — the notes' warning — so it is not the
default)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from engine.errors import InvalidCovariance, InvalidInput, SingularConstraints
from engine.propagation.common import covariance_matrix, finite_array, joint_covariance

MODELS: dict[str, tuple[str, ...]] = {
    "shift": ("p1", "p2"),
    "affine": ("a11", "a21", "a12", "a22", "p1", "p2"),
    "affine_radiometric": ("a11", "a21", "a12", "a22", "p1", "p2", "s", "t"),
}
# position of each parameter in the 5×5 matrix Diag(G, R)
_ENTRY = {"a11": (0, 0), "a21": (1, 0), "a12": (0, 1), "a22": (1, 1), "p1": (0, 2),
          "p2": (1, 2), "s": (3, 3), "t": (3, 4)}
MAPS = ("first_to_second", "second_to_first")
CHAINS = ("cyclic", "open")
RANK_TOLERANCE = 1e-10           # eigenvalues of Σ_cc below this × the largest are dropped
PAIRS = {"cyclic": ("1→2", "2→3", "3→1"), "open": ("1→2", "2→3", "1→3")}


def transformation_matrix(theta: np.ndarray, model: str) -> np.ndarray:
    """The 5×5 Diag(G, R) of a parameter vector (identity where the model has no parameter)."""
    M = np.eye(5)
    for name, value in zip(MODELS[model], theta, strict=True):
        M[_ENTRY[name]] = value
    return M


def parameters_of(M: np.ndarray, model: str) -> np.ndarray:
    return np.array([M[_ENTRY[name]] for name in MODELS[model]])


def _order(maps: str, chain: str) -> tuple[list[int], int | None]:
    """Indices of the factors of the composed product (left to right) and the index of the
    transformation it must equal (None: the identity)."""
    if chain == "cyclic":
        return ([2, 1, 0] if maps == "first_to_second" else [0, 1, 2]), None
    return ([1, 0] if maps == "first_to_second" else [0, 1]), 2


def closure(thetas: np.ndarray, model: str, maps: str, chain: str
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Misclosure c (d), its Jacobian ∂c/∂[θ1; θ2; θ3] (d × 3d) and the composed 5×5 matrix."""
    d = len(MODELS[model])
    mats = [transformation_matrix(t, model) for t in thetas]
    factors, target = _order(maps, chain)
    prod = np.eye(5)
    for k in factors:
        prod = prod @ mats[k]
    expected = np.eye(5) if target is None else mats[target]
    c = parameters_of(prod, model) - parameters_of(expected, model)
    J = np.zeros((d, 3 * d))
    for pos, k in enumerate(factors):         # product rule: left · E_u · right
        left = np.eye(5)
        for j in factors[:pos]:
            left = left @ mats[j]
        right = np.eye(5)
        for j in factors[pos + 1:]:
            right = right @ mats[j]
        for u, name in enumerate(MODELS[model]):
            r, s = _ENTRY[name]
            J[:, k * d + u] = parameters_of(np.outer(left[:, r], right[s, :]), model)
    if target is not None:
        J[:, target * d:(target + 1) * d] -= np.eye(d)
    return c, J, prod


def _sqrt_psd(S: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(S)
    return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T


@dataclass
class TripletInput:
    """Validated inputs: parameters (3 × d) and the joint covariance (3d × 3d)."""

    thetas: np.ndarray
    covariance: np.ndarray


def triplet_input(parameters: list[Any], covariances: list[Any] | None, model: str, *,
                  cross: dict[tuple[int, int], Any] | None = None, joint: Any = None,
                  rho: float | None = None) -> TripletInput:
    """Check shapes and covariances (paths ``transformations.i.parameters`` / ``.covariance``,
    ``cross_covariances.ij``, ``joint_covariance``, ``correlation``)."""
    if model not in MODELS:
        raise InvalidInput(f"model must be one of {', '.join(MODELS)}", path=("model",))
    d = len(MODELS[model])
    if len(parameters) != 3:
        raise InvalidInput(f"a triplet has three transformations, got {len(parameters)}",
                           path=("transformations",))
    thetas = np.array([finite_array(p, ("transformations", i, "parameters"),
                                    f"parameters of transformation {i}", (d,))
                       for i, p in enumerate(parameters)])
    forms = [n for n, given in (("cross_covariances", bool(cross)),
                                ("joint_covariance", joint is not None),
                                ("correlation", rho is not None)) if given]
    if len(forms) > 1:
        raise InvalidInput(f"give at most one of cross_covariances, joint_covariance, "
                           f"correlation (got {', '.join(forms)})", path=(forms[1],))
    if joint is not None:
        if covariances is not None and any(c is not None for c in covariances):
            i = next(i for i, c in enumerate(covariances) if c is not None)
            raise InvalidInput("give either joint_covariance or the per-transformation "
                               "covariances, not both",
                               path=("transformations", i, "covariance"))
        return TripletInput(thetas, covariance_matrix(joint, 3 * d, ("joint_covariance",),
                                                      "joint covariance"))
    if covariances is None or any(c is None for c in covariances):
        i = 0 if covariances is None else next(i for i, c in enumerate(covariances)
                                               if c is None)
        raise InvalidInput("every transformation needs its covariance (or give "
                           "joint_covariance)", path=("transformations", i, "covariance"))
    paths = [("transformations", i, "covariance") for i in range(3)]
    if rho is not None:
        if not -0.5 <= rho < 1.0:
            raise InvalidCovariance(f"the correlation ρ must lie in [−0.5, 1) (the joint matrix "
                                    f"is positive semi-definite only there), got {rho}",
                                    path=("correlation",))
        blocks = [covariance_matrix(c, d, p) for c, p in zip(covariances, paths, strict=True)]
        roots = [_sqrt_psd(B) for B in blocks]
        S = np.zeros((3 * d, 3 * d))
        for i in range(3):
            for j in range(3):
                S[i * d:(i + 1) * d, j * d:(j + 1) * d] = (
                    blocks[i] if i == j else rho * roots[i] @ roots[j])
        return TripletInput(thetas, S)
    cross = cross or {}
    cross_paths = {k: ("cross_covariances", f"t{k[0] + 1}_t{k[1] + 1}") for k in cross}
    return TripletInput(thetas, joint_covariance(list(covariances), [d] * 3, cross, paths,
                                                 cross_paths))


def triplet_check(inp: TripletInput, model: str, *, maps: str, chain: str,
                  alpha: float = 0.001) -> dict[str, Any]:
    """The closure misclosure with covariance, the χ² test and the normalised misclosures."""
    if maps not in MAPS:
        raise InvalidInput(f"maps must be one of {', '.join(MAPS)}", path=("maps",))
    if chain not in CHAINS:
        raise InvalidInput(f"chain must be one of {', '.join(CHAINS)}", path=("chain",))
    if not 0.0 < alpha < 1.0:
        raise InvalidInput(f"alpha must lie in (0, 1), got {alpha}", path=("alpha",))
    names = MODELS[model]
    with np.errstate(all="ignore"):
        c, J, composed = closure(inp.thetas, model, maps, chain)
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(J))):
        raise InvalidInput("the composed transformation is not finite (parameters too large)",
                           path=("transformations",))
    with np.errstate(all="ignore"):
        C = J @ inp.covariance @ J.T
    C = 0.5 * (C + C.T)
    if not np.all(np.isfinite(C)):
        raise InvalidCovariance("the covariance of the misclosure overflows (covariances or "
                                "parameters too large)", path=("transformations",))
    w, V = np.linalg.eigh(C)
    scale = float(np.sum(J * J)) * float(np.max(np.abs(np.diag(inp.covariance))))
    if not np.all(np.isfinite(w)) or w[-1] <= 1e-12 * scale:
        raise SingularConstraints("the misclosure has zero covariance: give the covariances of "
                                  "the transformations", path=("transformations",))
    keep = w > RANK_TOLERANCE * w[-1]
    dof = int(keep.sum())
    z = V[:, keep].T @ c
    X = float(np.sum(z * z / w[keep]))
    warnings = []
    if dof < len(c):
        warnings.append(f"the covariance of the misclosure has rank {dof} < {len(c)}: the test "
                        f"uses the {dof} determined directions (χ²_{dof})")
    cond = float(w[-1] / w[0]) if w[0] > 0 else None
    if cond is not None and cond > 1e8 and dof == len(c):
        warnings.append(f"the covariance of the misclosure is ill-conditioned (condition "
                        f"number {cond:.3g}): the statistic is unreliable; with the ρ = −½ "
                        f"model of Förstner (26.25) this happens for near-identity transformations")
    std = np.sqrt(np.clip(np.diag(C), 0.0, None))
    normalised = np.where(std > 0, c / np.where(std > 0, std, 1.0), np.nan)
    p_value = float(stats.chi2.sf(X, dof))
    critical = float(stats.chi2.isf(alpha, dof))
    pairs = PAIRS[chain]
    direction = ("x_j = G x_i for the pair i→j" if maps == "first_to_second"
                 else "x_i = G x_j for the pair i→j (Förstner ch. 26)")
    if chain == "cyclic":
        order = "T31·T23·T12" if maps == "first_to_second" else "T12·T23·T31"
        meaning = f"θ({order}) − θ(identity)"
    else:
        order = "T23·T12" if maps == "first_to_second" else "T12·T23"
        meaning = f"θ({order}) − θ(T13)"
    return {
        "misclosure": c, "names": list(names), "covariance": C, "std": std,
        "normalised": normalised,
        "composed": {"geometric": composed[:3, :3],
                     **({"radiometric": composed[3:, 3:]}
                        if model == "affine_radiometric" else {})},
        "test": {"statistic": X, "degrees_of_freedom": dof, "distribution": f"chi2({dof})",
                 "p_value": p_value, "alpha": alpha, "critical_value": critical,
                 "accepted": bool(critical >= X)},
        "jacobian": J,
        "representation": (
            f"misclosure c = {meaning} in the parameter order [{', '.join(names)}] (geometric "
            f"part column-wise, Förstner (26.2); radiometric g ↦ s·g + t); transformations "
            f"{', '.join(pairs)}, {direction}. covariance: Σ_cc = J Σ_θθ Jᵀ (first order); "
            f"jacobian: ∂c/∂[θ(1→2); θ(2→3); θ({pairs[2]})]."),
        "warnings": warnings,
    }


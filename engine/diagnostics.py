"""The self-diagnosis of Förstner ch. 6, per observation group, in O(N·U²).

For group i (rows H_i) let w_i = (W v)_i, K_i = (W A)_i, W̄_i = (W)_ii and
M_i = W̄_i − K_i N⁻¹ K_iᵀ = D(w_i) (the covariance of the group's weighted residuals).
With the outlier model l + v = A x + H_i ∇ (Förstner (6.72)–(6.76), PCV 4.6):

- test:             X_i = w_iᵀ M_i⁻¹ w_i ~ χ²_d ; scalar z_i = −w_i/√M_i = −v_i/σ_v_i (6.48)
- estimated error:  ∇̂_i = −M_i⁻¹ w_i            (= −v/r for a scalar, (6.53))
- MDB:              δ0 √λmax(M_i⁻¹)             (= δ0 σ/√r (6.25), δ0 √λmax(R_ii⁻¹Σ_ii) (6.74))
- sensitivity:      √λmax(P_i, M_i), P_i = K_i N⁻¹ K_iᵀ   (= √((1−r)/r) (6.26), (6.75))
- of interest:      √λmax(P_i^k, M_i), P_i^k the part of P_i acting on parameters k with the
                    others as nuisance                 (= √(ū/r) (6.27), (6.76))
- influence:        δ0 μ: the largest shift of any function of the parameters, in its standard
                    deviations, by an error of MDB size (``GroupDiagnostics.influence``)
- redundancy:       tr R_ii (R = I − A N⁻¹Aᵀ W = Σ_vv W (6.73)), which sums to the total
                    redundancy (with correlations across groups R is not symmetric and a
                    share may exceed 1); redundancy_min: the smallest eigenvalue of the pencil
                    (M_i, W̄_i), in [0, 1] (for a scalar the decorrelated r̄ = M_i/W̄_i).

With a full Σ these are the general forms: w = Σ⁻¹v, M_i = D(w_i); a scalar reads as the
uncorrelated formulas with σ̄ = 1/√W̄_i (σ of l_i given the others) and r̄.

When Σ is block diagonal along the groups these are exactly the formulas of Förstner ch. 6
(R_ii = Σ_v_iv_i W_ii). Nothing N×N is formed: the factor supplies, through
``factor.projector(cov)``, the hat-matrix diagonal, the blocks P_i and the
sensitivity-of-interest factor S (P^k_i = S_i S_iᵀ); the statistics below are one code path for
the dense QR factor (``engine.linalg.DenseProjector``: K_i N⁻¹ K_iᵀ = Q'_i Q'_iᵀ, Q' = L⁻ᵀ Q)
and the sparse LDLᵀ factor (``engine.sparse.SparseProjector``: entries of the selected
inverse)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from scipy import special

from .covariance import ObservationCovariance
from .groups import Groups
from .linalg import LeastSquaresFactor
from .result import (
    Conditioning,
    Extreme,
    GroupDiagnostics,
    Summary,
    TestStatisticExtreme,
    VarianceFactor,
)
from .stats import TestLevels, binomial_tail, familywise_p_value, familywise_threshold

if TYPE_CHECKING:
    from .sparse import SparseNormalFactor

REDUNDANCY_TOL = 1e-9
MIN_REDUNDANCY = 0.1
MAX_SENSITIVITY = 10.0
COUNT_LEVEL_RATIO = 0.1  # rejection counts more frequent than chance at a tenth of
# alpha_familywise make a result suspect (the familywise test of the largest statistic
# spends the rest of the false-alarm budget)
DOUBLE_DIGITS = 53 * np.log10(2.0)  # significant decimal digits of a double (15.95)


def _lambda_max_pencil(P: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Largest eigenvalue of P u = λ M u for stacks, with C = chol(M)."""
    if P.shape[-1] == 2:
        return _eigvalsh2(_congruence2(C, P))[1]
    X = np.linalg.solve(C, P)
    X = np.linalg.solve(C, np.swapaxes(X, -1, -2))
    X = 0.5 * (X + np.swapaxes(X, -1, -2))
    return np.linalg.eigvalsh(X)[..., -1]


# -- 2×2 stacks in closed form (the usual group of a 2-D point: no LAPACK call per stack) ------
def _cholesky2(S: np.ndarray) -> np.ndarray:
    """Lower Cholesky factors of a stack of 2×2 symmetric positive definite matrices
    (``LinAlgError`` otherwise, like ``np.linalg.cholesky``)."""
    l00 = np.sqrt(S[:, 0, 0])
    l10 = S[:, 1, 0] / l00
    d = S[:, 1, 1] - l10 * l10
    if not (np.all(S[:, 0, 0] > 0) and np.all(d > 0)):
        raise np.linalg.LinAlgError("Matrix is not positive definite")
    L = np.zeros_like(S)
    L[:, 0, 0], L[:, 1, 0], L[:, 1, 1] = l00, l10, np.sqrt(d)
    return L


def _congruence2(C: np.ndarray, P: np.ndarray) -> np.ndarray:
    """C⁻¹ P C⁻ᵀ (symmetrised) for stacks of 2×2 lower triangular C and symmetric P, as
    (x00, x01, x11)."""
    c00, c10, c11 = C[:, 0, 0], C[:, 1, 0], C[:, 1, 1]
    y00, y01 = P[:, 0, 0] / c00, P[:, 0, 1] / c00              # Y = C⁻¹ P
    y10 = (P[:, 1, 0] - c10 * y00) / c11
    y11 = (P[:, 1, 1] - c10 * y01) / c11
    x00 = y00 / c00                                            # X = Y C⁻ᵀ = (C⁻¹ Yᵀ)ᵀ
    x01 = (y01 - c10 * x00) / c11
    x10 = y10 / c00
    x11 = (y11 - c10 * x10) / c11
    return x00, 0.5 * (x01 + x10), x11


def _eigvalsh2(X: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(smallest, largest) eigenvalues of symmetric 2×2 matrices (a, b, c) = [[a, b], [b, c]]
    as LAPACK's dlae2 finds them: the one larger in modulus from the half-sum and the
    hypotenuse, the other as det / it (no cancellation)."""
    a, b, c = X
    sm = a + c
    rt = np.hypot(a - c, 2.0 * b)
    rt1 = 0.5 * (sm + np.copysign(rt, sm))
    with np.errstate(divide="ignore", invalid="ignore"):
        rt2 = np.where(rt1 != 0, (a * c - b * b) / rt1, 0.0)
    return np.minimum(rt1, rt2), np.maximum(rt1, rt2)


def _solve2(S: np.ndarray, w: np.ndarray) -> np.ndarray:
    """S_g x_g = w_g for a stack of symmetric 2×2 S_g (Cramer's rule)."""
    s00, s01, s11 = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
    det = s00 * s11 - s01 * s01
    return np.stack([(s11 * w[:, 0] - s01 * w[:, 1]) / det,
                     (s00 * w[:, 1] - s01 * w[:, 0]) / det], axis=1)


def diagnose_groups(factor: LeastSquaresFactor | SparseNormalFactor, cov: ObservationCovariance,
                    groups: Groups, residual: np.ndarray, levels: TestLevels,
                    interest: Sequence[int] | None = None) -> GroupDiagnostics:
    """Per-group diagnostics of a (linearised) Gauss–Markov model whose whitened design was
    factorised in ``factor`` (dense ``LeastSquaresFactor`` or ``SparseNormalFactor``; the
    sparse one needs Σ block diagonal along the groups); ``residual`` is v = fitted −
    observed."""
    v = np.asarray(residual, dtype=float)
    n_groups = groups.n_groups
    w = cov.weight(v)
    Wbar = cov.weight_group_blocks(groups)
    proj = factor.projector(cov)
    h = proj.hat_diagonal()
    S = proj.interest_projection(interest) if interest else None

    nan = np.full(n_groups, np.nan)
    out = {k: nan.copy() for k in ("redundancy", "redundancy_min", "test_statistic", "chi2",
                                   "p_value", "mdb", "sensitivity")}
    sens_k = nan.copy() if S is not None else None
    outlier = np.zeros(n_groups, dtype=bool)
    available = np.zeros(n_groups, dtype=bool)
    est_err = np.full(groups.n_obs, np.nan)
    delta0 = levels.delta0
    crit = {}
    blocks = {}
    for d, (gids, idx) in groups.by_dimension.items():
        crit[d] = levels.chi2_critical(d)
        if d == 1:
            _scalar_groups(proj, w, Wbar[1][:, 0, 0], h, gids, idx, groups.offsets, delta0,
                           crit[1], S, out, sens_k, est_err, outlier, available,
                           plain=groups.scalar or (gids.size == n_groups == groups.n_obs
                                                   and bool(np.array_equal(idx[:, 0], gids))))
            continue
        out["redundancy"][gids] = d - h[idx].sum(axis=1)
        pos = groups.offsets[gids][:, None] + np.arange(d)   # positions in group-major arrays
        P = proj.projection_blocks(idx)
        Wb = Wbar[d]
        blocks[d] = (Wb, P)
        M = Wb - P
        M = 0.5 * (M + np.swapaxes(M, -1, -2))
        two = d == 2                                  # 2×2 stacks in closed form
        Cb = _cholesky2(Wb) if two else np.linalg.cholesky(Wb)
        if two:
            r_min = _eigvalsh2(_congruence2(Cb, M))[0]
        else:
            rel = np.linalg.solve(Cb, np.swapaxes(np.linalg.solve(Cb, M), -1, -2))
            r_min = np.linalg.eigvalsh(0.5 * (rel + np.swapaxes(rel, -1, -2)))[:, 0]
        out["redundancy_min"][gids] = np.minimum(np.maximum(r_min, 0.0), 1.0)
        ok = r_min > REDUNDANCY_TOL
        every = bool(ok.all())
        g, M, P, wi = (gids, M, P, w[idx]) if every else (gids[ok], M[ok], P[ok], w[idx[ok]])
        C = _cholesky2(M) if two else np.linalg.cholesky(M)
        Minv_w = _solve2(M, wi) if two else np.linalg.solve(M, wi[..., None])[..., 0]
        X = np.einsum("gi,gi->g", wi, Minv_w)
        out["chi2"][g] = X
        out["test_statistic"][g] = np.sqrt(X / d)
        out["p_value"][g] = special.chdtrc(d, X)
        est_err[pos[ok].ravel()] = (-Minv_w).ravel()
        m_min = _eigvalsh2((M[:, 0, 0], M[:, 0, 1], M[:, 1, 1]))[0] if two else \
            np.linalg.eigvalsh(M)[:, 0]
        out["mdb"][g] = delta0 / np.sqrt(m_min)
        out["sensitivity"][g] = np.sqrt(np.maximum(_lambda_max_pencil(P, C), 0.0))
        if S is not None:
            Sg = S[idx[ok]]
            Pk = Sg @ np.swapaxes(Sg, -1, -2)
            sens_k[g] = np.sqrt(np.maximum(_lambda_max_pencil(Pk, C), 0.0))
        available[g] = True
        outlier[g] = out["chi2"][g] > crit[d]

    reasons = {int(g): "the redundancy of this group is zero: it is not controlled by the other "
               "observations, so an error in it can be neither detected nor estimated"
               for g in np.flatnonzero(~available)} if not available.all() else {}
    return GroupDiagnostics(
        groups=groups, residual=v if groups.scalar else v[groups.order], estimated_error=est_err,
        redundancy=out["redundancy"], redundancy_min=out["redundancy_min"],
        test_statistic=out["test_statistic"], chi2=out["chi2"], p_value=out["p_value"],
        mdb=out["mdb"], sensitivity=out["sensitivity"], sensitivity_of_interest=sens_k,
        outlier=outlier, available=available, reasons=reasons, critical_values=crit,
        alpha_by_dimension={d: levels.alpha(d) for d in groups.by_dimension},
        delta0=delta0, alpha_familywise=levels.options.alpha_familywise,
        normal_condition=getattr(factor, "normal_condition", None), group_blocks=blocks)


SCALAR_CHUNK = 1 << 16  # scalar groups per block: the temporaries stay O(chunk), not O(N)


def _scalar_groups(proj, w, wbar, h, gids, idx, offsets, delta0, crit, S, out, sens_k,
                   est_err, outlier, available, plain: bool = False) -> None:
    """The scalar case of ``diagnose_groups`` (Förstner (6.48), (6.53), (6.25)–(6.27)), block by
    block of ``SCALAR_CHUNK`` groups, written into the output arrays; the projections P_jj
    too when the projector computes them per block (``blocks_by_chunk``). ``plain``: every
    group is scalar and group g is observation g, so blocks are slices, not gathers."""
    P = None if getattr(proj, "blocks_by_chunk", False) else proj.projection_blocks(idx)[:, 0, 0]
    for s in range(0, gids.size, SCALAR_CHUNK):
        sl = slice(s, s + SCALAR_CHUNK)
        gc, ic, wb = (sl, sl, wbar[sl]) if plain else (gids[sl], idx[sl, 0], wbar[sl])
        out["redundancy"][gc] = 1.0 - h[ic]
        m = wb - (proj.projection_blocks(idx[sl])[:, 0, 0] if P is None else P[sl])
        r = m / wb
        out["redundancy_min"][gc] = np.minimum(np.maximum(r, 0.0), 1.0)    # (np.clip, faster)
        ok = r > REDUNDANCY_TOL
        if ok.all():                   # the usual case: no compress of the block
            g, i, e = gc, ic, (sl if plain else offsets[gc])
        else:
            if plain:
                gc = ic = np.arange(s, s + r.size)
            g, i, m, wb = gc[ok], ic[ok], m[ok], wb[ok]
            e = offsets[g]
        wi = w[i]
        X = wi * wi / m
        out["chi2"][g] = X
        root_m = np.sqrt(m)
        out["test_statistic"][g] = -wi / root_m
        out["p_value"][g] = special.erfc(np.sqrt(0.5 * X))   # = chdtrc(1, X), 100× faster
        est_err[e] = -wi / m
        out["mdb"][g] = delta0 / root_m
        out["sensitivity"][g] = np.sqrt(np.maximum(wb - m, 0.0) / m)
        if S is not None:
            Si = S[i]
            sens_k[g] = np.sqrt(np.einsum("ij,ij->i", Si, Si) / m)
        available[g] = True
        outlier[g] = crit < X


TIE_RTOL = 1e-9  # extremes equal within this relative tolerance: the lowest group wins


def _extreme(values: np.ndarray, *, largest: bool, threshold: float | None,
             acceptable_if_below: bool = True, absolute: bool = False) -> Extreme:
    """The extreme of ``values`` with its group; ties (equal within ``TIE_RTOL``, relative) go
    to the lowest group, so that ``at`` does not depend on the last bits of a computation; a
    value equal to the threshold within ``TIE_RTOL`` is acceptable, for the same reason."""
    a = np.abs(values) if absolute else values
    if a.size:                           # the usual case, all finite: no masks
        first = int(a.argmax() if largest else a.argmin())      # (a NaN would be found)
        best = float(a[first])
        if math.isfinite(best):
            gap = (best - a) if largest else (a - best)      # = |a − best|, exactly
            at = int((gap <= TIE_RTOL * abs(best)).argmax())  # the first (lowest) group
            return _judged(float(a[at]), at, threshold, acceptable_if_below)
    finite = np.isfinite(a)
    every = bool(finite.all())
    if not every and not finite.any():
        return Extreme(value=None, at=None, acceptable=None, threshold=threshold)
    af = a if every else a[finite]
    best = float(af.max() if largest else af.min())
    close = np.abs(a - best) <= TIE_RTOL * abs(best)     # False where a is not finite
    at = int(close.argmax())                             # the first (lowest) group
    return _judged(float(a[at]), at, threshold, acceptable_if_below)


def _judged(value: float, at: int, threshold: float | None,
            acceptable_if_below: bool) -> Extreme:
    """The extreme ``value`` at group ``at``, acceptable against ``threshold`` (equal to it
    within ``TIE_RTOL``: acceptable, whatever the last bits of the value)."""
    acceptable = None
    if threshold is not None:
        slack = TIE_RTOL * abs(threshold)
        acceptable = value <= threshold + slack if acceptable_if_below else \
            value >= threshold - slack
    return Extreme(value=value, at=at, acceptable=acceptable, threshold=threshold)


def _descending(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``index`` ordered by decreasing ``values[index]``, near-ties (9 significant digits) by
    increasing index."""
    x = values[index]
    exponent = np.floor(np.log10(np.abs(x), out=np.zeros_like(x), where=x != 0))
    rounded = np.round(x / 10.0 ** exponent, 8) * 10.0 ** exponent
    return index[np.lexsort((index, -rounded))]


def group_residual_norms(diag: GroupDiagnostics) -> np.ndarray:
    """|v_i| per group (the residual itself for scalars, its length for groups)."""
    if diag.groups.scalar:
        return np.abs(diag.residual)
    sq = np.add.reduceat(diag.residual ** 2, diag.groups.offsets[:-1]) \
        if diag.groups.n_obs else np.zeros(0)
    return np.sqrt(sq)


def summarize(diag: GroupDiagnostics | None, vf: VarianceFactor,
              has_interest: bool, group_ids: np.ndarray | None = None) -> Summary:
    """Extremes with acceptability (redundancy ≥ 0.1, sensitivity ≤ 10, hence influence ≤
    10 δ0, no test rejected), the conditioning of the normal equations and a one-word
    verdict: ``ok``, ``weak`` (geometry), ``suspect`` or ``unchecked`` (no redundancy, nothing
    can be tested). ``suspect``: the variance factor test rejects; or the largest test
    statistic is more extreme than chance explains over all tested groups (familywise p-value,
    Šidák, below ``alpha_familywise``); or more groups fail their outlier test than chance
    explains (binomial tail below ``alpha_familywise``·``COUNT_LEVEL_RATIO``: with 10⁶ good
    observations about α·10⁶ fail by chance, while many moderate errors each stay below the
    familywise threshold).

    ``group_ids`` (optional) labels the groups of ``diag`` in ``at`` and in the messages, e.g.
    with their numbers in the original problem after data snooping removed some."""
    return _summarize(diag, vf, has_interest,
                      (lambda g: int(g)) if group_ids is None
                      else (lambda g: int(group_ids[int(g)])))


def tested_counts(diag: GroupDiagnostics) -> dict[int, int]:
    """Number of tested (available) groups per dimension."""
    by_dimension = diag.groups.by_dimension
    if len(by_dimension) == 1:                       # one dimension: no per-group indexing
        (d, _), = by_dimension.items()
        c = int(np.count_nonzero(diag.available))
        return {int(d): c} if c else {}
    counts = {int(d): int(np.count_nonzero(diag.available[by_dimension[d][0]]))
              for d in sorted(by_dimension)}
    return {d: c for d, c in counts.items() if c}


def _max_test_statistic(diag: GroupDiagnostics) -> TestStatisticExtreme:
    e = _extreme(diag.test_statistic, largest=True, threshold=None, absolute=True)
    out = TestStatisticExtreme(value=e.value, at=e.at, acceptable=e.acceptable,
                               threshold=e.threshold)
    counts = tested_counts(diag)
    if e.at is None or not counts:
        return out
    out.acceptable = not bool(diag.outlier[e.at])
    out.p_value_familywise = familywise_p_value(e.value, counts)
    out.threshold_familywise = familywise_threshold(diag.alpha_familywise, counts)
    return out


def _conditioning(kappa: float | None) -> Conditioning:
    if kappa is None or not math.isfinite(kappa):
        return Conditioning(value=None, digits_lost=None, acceptable=None)
    digits = math.log10(max(kappa, 1.0))
    return Conditioning(value=float(kappa), digits_lost=digits,
                        acceptable=bool(digits <= 0.5 * DOUBLE_DIGITS))


def conditioning_message(c: Conditioning) -> str:
    """What a condition number that costs more than half of the digits means."""
    lost = (f"all {DOUBLE_DIGITS:.0f} significant digits of double precision can be lost in "
            "the covariance" if c.digits_lost >= DOUBLE_DIGITS else
            f"up to {c.digits_lost:.1f} of the {DOUBLE_DIGITS:.0f} significant digits of double "
            "precision can be lost in the covariance")
    return (f"the normal equations (column-scaled) have condition number {c.value:.3g}: {lost}, "
            f"and about {min(0.5 * c.digits_lost, DOUBLE_DIGITS):.1f} in the parameters of a "
            "well-fitting model; centre or rescale the parameters, choose a better-conditioned "
            "representation (e.g. an orthogonal basis), or add observations that separate them")


def _summarize(diag: GroupDiagnostics | None, vf: VarianceFactor, has_interest: bool,
               label) -> Summary:
    messages: list[str] = []
    none = Extreme(value=None, at=None, acceptable=None)
    if diag is None:
        return Summary(none, none, TestStatisticExtreme(None, None, None), none, none,
                       none if has_interest else None, "unchecked", ["no diagnostics"])
    delta0 = diag.delta0
    max_res = _extreme(group_residual_norms(diag), largest=True, threshold=None)
    min_red = _extreme(diag.redundancy_min, largest=False, threshold=MIN_REDUNDANCY,
                       acceptable_if_below=False)
    max_test = _max_test_statistic(diag)
    max_mdb = _extreme(diag.mdb, largest=True, threshold=None)
    max_sens = _extreme(diag.sensitivity, largest=True, threshold=MAX_SENSITIVITY)
    max_infl = _extreme(diag.influence, largest=True, threshold=delta0 * MAX_SENSITIVITY)
    max_sens_k = (_extreme(diag.sensitivity_of_interest, largest=True,
                           threshold=MAX_SENSITIVITY) if has_interest else None)
    conditioning = _conditioning(diag.normal_condition)

    def finish(verdict: str) -> Summary:
        return _relabel(Summary(max_res, min_red, max_test, max_mdb, max_sens, max_sens_k,
                                verdict, messages, max_infl, conditioning), label)

    unavailable = np.flatnonzero(~diag.available)
    if unavailable.size:
        # zero redundancy: the sensitivity is unbounded there, the geometry is not acceptable
        min_red = Extreme(value=float(np.nanmin(diag.redundancy_min)) if np.isfinite(
            diag.redundancy_min).any() else 0.0, at=int(unavailable[0]), acceptable=False,
            threshold=MIN_REDUNDANCY)
        max_sens = Extreme(value=None, at=int(unavailable[0]), acceptable=False,
                           threshold=MAX_SENSITIVITY)
        max_infl = Extreme(value=None, at=int(unavailable[0]), acceptable=False,
                           threshold=delta0 * MAX_SENSITIVITY)
        messages.append(f"{unavailable.size} group(s) have zero redundancy (first: group "
                        f"{label(unavailable[0])}): errors there are undetectable and their "
                        "influence on the parameters is unbounded")
    if conditioning.acceptable is False:
        messages.append(conditioning_message(conditioning))
    if vf.estimate is None:
        messages.append(vf.reason or "no redundancy: the variance factor cannot be estimated")
        return finish("unchecked")
    suspect = False
    if vf.test is not None and not vf.test.accepted:
        suspect = True
        side = "larger" if vf.estimate > vf.test.upper else "smaller"
        messages.append(f"the estimated variance factor {vf.estimate:.4g} is significantly "
                        f"{side} than 1 (accepted range [{vf.test.lower:.4g}, "
                        f"{vf.test.upper:.4g}]): model and stated uncertainty do not fit the data")
    p_fw = max_test.p_value_familywise
    if p_fw is not None and p_fw < diag.alpha_familywise:
        suspect = True
        g = max_test.at
        n_tested = int(diag.available.sum())
        messages.append(
            f"the largest test statistic {max_test.value:.3g} at group {label(g)} (p = "
            f"{diag.p_value[g]:.2g}) is more extreme than chance explains over the "
            f"{n_tested} tested group(s): familywise p = {p_fw:.2g} < alpha_familywise = "
            f"{diag.alpha_familywise:g} (threshold {max_test.threshold_familywise:.3g}); "
            f"group {label(g)} probably holds an outlier: check it, or let data snooping find "
            "and remove it (options.outliers: snooping)")
    n_out = int(diag.outlier.sum())
    if n_out:
        worst = np.flatnonzero(diag.outlier)
        order = [label(g) for g in _descending(diag.chi2, worst)[:10]]
        counts = tested_counts(diag)
        expected = float(sum(c * diag.alpha_by_dimension[d] for d, c in counts.items()))
        # more rejections than chance explains? (Poisson-binomial tail ≈ binomial at mean α)
        n_tested = int(diag.available.sum())
        p_chance = binomial_tail(n_out - 1, n_tested, expected / max(n_tested, 1))
        text = (f"{n_out} group(s) fail the outlier test; largest test statistics at groups "
                f"{order}; {expected:.3g} expected by chance")
        if p_chance < COUNT_LEVEL_RATIO * diag.alpha_familywise:
            suspect = True
            messages.append(text + f" (probability {p_chance:.2g}): more than chance explains")
        elif not suspect:
            messages.append(text + f" (probability {p_chance:.2g}; familywise p of the "
                            f"largest = {p_fw:.2g}): consistent with good data")
        else:
            messages.append(text)
    weak = False
    if min_red.acceptable is False:
        weak = True
        if not unavailable.size:
            messages.append(f"redundancy number {min_red.value:.3g} at group "
                            f"{label(min_red.at)} is below {MIN_REDUNDANCY}: an error there is "
                            "hardly visible in its residual")
    if max_sens.acceptable is False and not unavailable.size:
        weak = True
        messages.append(f"sensitivity factor {max_sens.value:.3g} at group "
                        f"{label(max_sens.at)} exceeds {MAX_SENSITIVITY:g}: an undetectable "
                        "error there (as large as its MDB) can move a function of the "
                        f"parameters by {max_infl.value:.3g} times its standard deviation "
                        f"(influence δ0·μ, δ0 = {delta0:.3g})")
    if max_sens_k is not None and max_sens_k.acceptable is False:
        weak = True
        messages.append(f"sensitivity factor of the parameters of interest {max_sens_k.value:.3g}"
                        f" at group {label(max_sens_k.at)} exceeds {MAX_SENSITIVITY:g}: an "
                        "undetectable error there can move a function of them by "
                        f"{delta0 * max_sens_k.value:.3g} times its standard deviation")
    verdict = "suspect" if suspect else ("weak" if weak else "ok")
    if verdict == "ok":
        messages.append("no reason to doubt the model, the data or the configuration")
    return finish(verdict)


def _relabel(s: Summary, label) -> Summary:
    """``at`` of every extreme as labelled group numbers."""
    for e in (s.max_residual, s.min_redundancy_number, s.max_test_statistic, s.max_mdb,
              s.max_sensitivity, s.max_sensitivity_of_interest, s.max_influence):
        if e is not None and e.at is not None:
            e.at = label(e.at)
    return s

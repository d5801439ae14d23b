"""Robust M-estimation by iteratively reweighted least squares (IRLS) over any
``engine.problem.Problem``, and the rigorous least-squares estimate from the inliers it finds.

Norms (ρ, ψ = ρ', weight w = ψ(u)/u, written once in ``Norm``), with the tuning constant c in
units of the argument u:

- ``huber``:     ρ = u²/2 (|u| ≤ c), c|u| − c²/2 otherwise; default c = 1.345 (95 % efficiency
                 at the normal distribution, Huber 1981; statsmodels ``HuberT``);
- ``biweight``:  Tukey's ρ = c²/6 (1 − (1 − (u/c)²)³) (|u| ≤ c), c²/6 otherwise; default
                 c = 4.685 (95 % efficiency; statsmodels ``TukeyBiweight``);
- ``truncated``: the truncated quadratic of Förstner (1.52), ρ = min(u², c²)/2, weights 1 or 0
                 (statsmodels ``TrimmedMean``). Default c: the critical value of the
                 one-dimensional outlier test at the request's α (3.29 at α = 0.001), so that
                 the norm keeps exactly what the test accepts; or derived from an outlier
                 fraction by description length (``mdl_cutoff``, Förstner ch. 1.7).

The argument u of group i:

- ``normalised`` (default): the test statistic of the group against the estimate from all the
  *other* groups at their current weights, with the group's own original covariance Σ_ii —
  z = −v/σ_v for a scalar test, sqrt(X/d) for a test of dimension d (Förstner ch. 6), so that one
  tuning constant means the same for every dimension (E(X/d) ≈ 1). At the least-squares
  estimate it is exactly the self-diagnosis' test statistic (Baarda's normalised residual).
  A group's own weight does not enter it: the test statistic of the reweighted problem (Σ_ii/w)
  would shrink with the weight and let an outlier mask itself. It is computed exactly from the
  reweighted diagnostics (``_Arguments.normalised``, ``reweighted_chi2`` for d > 1), and for
  groups of weight below ``PREDICT_BELOW`` = 1e-6 by ``problem.predict`` (the same test of the
  group left out) where the problem can; weight-0 groups then leave the estimate (``keep``).
- ``whitened``: u_i = sqrt(v_iᵀ Σ_ii⁻¹ v_i), for a scalar −v/σ: what statsmodels RLM uses with
  a fixed scale (``update_scale=False, start_scale=1``) on the whitened model.

A weight w scales the group's covariance by 1/w (``problem.estimate(variance_scale=1/w)``). A
weight 0 cannot be an infinite variance: such a group leaves the estimate (``keep``) where the
problem can still test it (``predict``: normalised argument, no full covariance matrix);
otherwise (whitened argument, a full covariance matrix) it stays with weight
``ZERO_WEIGHT`` = 1e-12, i.e. with an influence on the parameters below 10⁻¹² of a full group,
so that its residual — needed to let it come back — exists. The final estimate drops it.

Redescending norms (biweight, truncated) are not convex: they start from the converged Huber
estimate (the history says so), never from least squares alone, which an outlier can pull
arbitrarily far.

The answer (``RobustResult.result``) is the rigorous least-squares estimate from the final
inlier set, with its honest covariances and diagnostics: a group is *excluded* when its final
weight is 0, or when the outlier test rejects it against the robust fit (X̃_i = d_i u_i²,
the normalised argument, against the χ²_d critical value of the B-method at the request's α,
d_i the dimension of the group's diagnostic test). At the robust fit outliers do not pull the
residuals towards them (no masking), so the test finds them; good groups see about the
residuals of a least-squares fit of the good groups, so they are rejected at about α. The
robust (IRLS) values, the weights, the history and each excluded group's tests (at the robust
fit, and where the problem can predict it, against the final estimate) are reported beside.

A prior (``engine.priors``) is the problem's last group and is treated like any other: a prior
that contradicts the data is downweighted and excluded (the final estimate is then the
data-only one); where its exclusion leaves the problem undetermined the engine's error says
so. A prior the data cannot check (redundancy 0) keeps weight 1."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import special, stats

from . import linearity
from .deadline import check_deadline
from .diagnostics import summarize
from .errors import (
    DegenerateConfiguration,
    EngineError,
    InvalidInput,
    NotConverged,
    NotEnoughObservations,
    RankDeficient,
    SingularConstraints,
)
from .problem import Problem
from .result import EstimationResult, GroupDiagnostics
from .stats import alpha_for_dimension

NORMS = ("huber", "biweight", "truncated")
ARGUMENTS = ("normalised", "whitened")
DEFAULT_TUNING = {"huber": 1.345, "biweight": 4.685}
ZERO_WEIGHT = 1e-12
PREDICT_BELOW = 1e-6
REDUNDANCY_TOL = 1e-9
_UNDETERMINED = (RankDeficient, NotEnoughObservations, DegenerateConfiguration,
                 SingularConstraints)
_PATH = ("options", "robust")


@dataclass(frozen=True)
class Norm:
    """An M-estimator's ρ, ψ = ρ' and weight w = ψ(u)/u (w(0) = 1), tuning constant ``c``."""

    name: str
    c: float

    def rho(self, u) -> np.ndarray:
        u, c = np.abs(np.asarray(u, dtype=float)), self.c
        if self.name == "huber":
            return np.where(u <= c, 0.5 * u * u, c * u - 0.5 * c * c)
        if self.name == "biweight":
            t = np.minimum(u / c, 1.0)
            return c * c / 6.0 * (1.0 - (1.0 - t * t) ** 3)
        return 0.5 * np.minimum(u, c) ** 2

    def psi(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        return u * self.weight(u)

    def weight(self, u) -> np.ndarray:
        a, c = np.abs(np.asarray(u, dtype=float)), self.c
        if self.name == "huber":
            return np.where(a <= c, 1.0, c / np.maximum(a, c))
        if self.name == "biweight":
            return np.where(a <= c, (1.0 - (a / c) ** 2) ** 2, 0.0)
        return np.where(a <= c, 1.0, 0.0)


def mdl_cutoff(outlier_fraction: float, outlier_range: float) -> float:
    """Cut-off k of the truncated quadratic from description length, Förstner (1.50)–(1.52) (the
    notes leave k to Exercise 4; derived here and checked against Förstner's Table 1.1):
    an observation is coded as an inlier (label −lb(1−ε), Gaussian residual) rather than as an
    outlier (label −lb ε, uniform over the range R) iff (u/σ)² < k² with
    k² = 2 ln((1−ε)/ε) + 2 ln(R/(√(2π) σ)). ``outlier_range`` is R/σ, the width of the
    outliers' uniform distribution in units of the argument's standard deviation; Förstner's model A
    (ε = 8/18, R = 256 px, σ = 5.8 px) gives k = 2.487."""
    eps, rng = float(outlier_fraction), float(outlier_range)
    if not 0.0 < eps < 1.0:
        raise InvalidInput("outlier_fraction must lie strictly between 0 and 1",
                           path=(*_PATH, "outlier_fraction"))
    if not rng > 0.0 or not np.isfinite(rng):
        raise InvalidInput("outlier_range must be positive", path=(*_PATH, "outlier_range"))
    k2 = 2.0 * np.log((1.0 - eps) / eps) + 2.0 * np.log(rng / np.sqrt(2.0 * np.pi))
    if not k2 > 0.0:
        raise InvalidInput(f"outlier_fraction {eps:g} with outlier_range {rng:g}: description "
                           "length would code every observation as an outlier (k² = "
                           f"{k2:.3g} ≤ 0); give a smaller fraction or a wider range",
                           path=(*_PATH, "outlier_fraction"))
    return float(np.sqrt(k2))


@dataclass
class IrlsStep:
    """One reweighting: the weights from the previous estimate's arguments, the estimate with
    them, and how much both moved (parameters in units of their least-squares std)."""

    iteration: int
    norm: str
    objective: float
    max_weight_change: float
    max_parameter_change: float
    zero_weights: int


@dataclass
class Exclusion:
    """A group left out of the final estimate: its argument, weight and test at the robust fit
    and, where the problem can predict it, its test against the final estimate."""

    group: int
    indices: list[int]
    argument: float
    weight: float
    test_statistic: float
    chi2: float
    p_value: float
    reason: str
    final_test_statistic: float | None = None
    final_p_value: float | None = None


@dataclass
class RobustResult:
    """``result``: least squares from the groups ``inliers`` (original ids ascending); its
    diagnostics are numbered over them, its fitted values over ``kept_observations``; its
    summary already names original groups. The robust (IRLS) estimate is ``robust_values``
    with ``weights`` and ``arguments`` per original group."""

    result: EstimationResult
    norm: str
    tuning: float
    tuning_source: str
    argument: str
    parameter_names: list[str]
    robust_values: np.ndarray
    weights: np.ndarray
    arguments: np.ndarray
    inliers: np.ndarray
    excluded: list[Exclusion]
    history: list[IrlsStep]
    iterations: int
    start: str
    kept_observations: np.ndarray
    diagnostic_indices: np.ndarray | None = None
    outlier_fraction: float | None = None
    outlier_range: float | None = None
    messages: list[str] = field(default_factory=list)


def reweighted_chi2(diag: GroupDiagnostics, w: np.ndarray) -> np.ndarray:
    """X_i of each group of dimension d > 1 (NaN otherwise) against the estimate from the
    others, with its own covariance Σ_ii, from the diagnostics of an estimate in which it had
    the covariance Σ_ii/w_i. The estimated error ∇̂_i and its covariance M_i⁻¹ there
    (Förstner (6.72)–(6.76)) differ from those without the group only by the group's own
    covariance, M_i⁻¹ = Σ_ii/w_i + A_i Σ_x̂x̂⁽ⁱ⁾ A_iᵀ, so the test with Σ_ii reads
    X_i = ∇̂ᵀ (M⁻¹ − (1 − w) W̄⁻¹)⁻¹ ∇̂ = (W̄∇̂)ᵀ (w W̄ + (1 − w) P)⁻¹ (M∇̂), W̄ = W̄_i = (Σ_ii/w)⁻¹
    (Σ block diagonal along the groups; otherwise the conditional W̄_ii⁻¹ takes Σ_ii/w's place),
    P = W̄ − M, the positive definite w W̄ + (1 − w) P without cancellation. At w = 1 it is
    the group's test X_i^w; for every dimension it is what ``problem.predict`` computes for
    the group left out (w → 0), so weights near 0 and groups dropped at weight 0 are tested
    alike. A scalar group: X^w/(1 − (1 − w) r^w)."""
    X = np.full(diag.n_groups, np.nan)
    err = np.asarray(diag.estimated_error, dtype=float)
    for d, (gids, _) in diag.groups.by_dimension.items():
        if d == 1 or d not in diag.group_blocks:
            continue
        Wb, P = diag.group_blocks[d]
        nabla = err[diag.groups.offsets[gids][:, None] + np.arange(d)]
        ok = np.isfinite(nabla).all(axis=1)
        wg = w[gids][ok][:, None, None]
        Wn = np.einsum("gij,gj->gi", Wb[ok], nabla[ok])
        Mn = Wn - np.einsum("gij,gj->gi", P[ok], nabla[ok])
        D = wg * Wb[ok] + (1.0 - wg) * P[ok]
        X[gids[ok]] = np.einsum("gi,gi->g", Wn, np.linalg.solve(D, Mn[..., None])[..., 0])
    return X


class _Arguments:
    """The arguments u per original group of an estimate ``result`` from the groups ``kept``
    (ascending) made with the weights ``w`` (module docstring)."""

    def __init__(self, problem: Problem, ls: EstimationResult, kind: str) -> None:
        self.problem = problem
        self.kind = kind
        groups = problem.groups
        self.blocks = problem.cov.group_blocks(groups)
        self.by_dim = groups.by_dimension
        n = problem.n_groups
        diag = ls.diagnostics
        if diag is None or diag.n_groups != n:
            raise InvalidInput("robust estimation needs the self-diagnosis of every observation "
                               "group", path=_PATH)
        red = np.asarray(diag.redundancy, dtype=float)
        self.testable = np.isfinite(red) & (red > REDUNDANCY_TOL)
        self.test_dim = np.diff(diag.groups.offsets).astype(int)
        self.critical = {int(d): float(c) for d, c in diag.critical_values.items()}
        # groups of weight 0 leave the estimate where the problem can test them against it
        self.can_drop = kind == "normalised" and n > 0 and problem.predict(ls, 0) is not None

    def whitened(self, result: EstimationResult) -> np.ndarray:
        """sqrt(Ω_i), Ω_i = v_iᵀΣ_ii⁻¹v_i (original Σ; an estimate from all groups), signed
        as −v for scalar groups."""
        v = np.asarray(result.residuals, dtype=float)
        u = np.zeros(self.problem.n_groups)
        for d, (gids, idx) in self.by_dim.items():
            vi = v[idx]
            om = np.einsum("gi,gi->g", vi, np.linalg.solve(self.blocks[d], vi[:, :, None])[..., 0])
            u[gids] = np.sqrt(om) * (np.where(vi[:, 0] > 0, -1.0, 1.0) if d == 1 else 1.0)
        return u

    def normalised(self, result: EstimationResult, kept: np.ndarray,
                   w: np.ndarray) -> np.ndarray:
        """Each group's test against the others at their weights, with its own Σ_ii, from
        the weighted diagnostics (Σ_ii/w): for a scalar u = z^w/sqrt(r^w (s^w² + w)), s^w
        the sensitivity; for d > 1 ``reweighted_chi2`` (both exact, no cancellation).
        Groups below ``PREDICT_BELOW`` (and those not in the estimate) are tested by
        ``problem.predict`` where it can."""
        diag = result.diagnostics
        u = np.zeros(self.problem.n_groups)
        if diag is None:
            return u
        wk = np.maximum(w[kept], ZERO_WEIGHT)      # the weights the estimate used
        d = self.test_dim[kept].astype(float)
        T = np.asarray(diag.redundancy, dtype=float)
        z = np.asarray(diag.test_statistic, dtype=float)
        s = np.asarray(diag.sensitivity, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            scalar = z / np.sqrt(T * (s * s + wk))
            group = np.sqrt(reweighted_chi2(diag, wk) / d)
        uk = np.where(d == 1, scalar, group)
        ok = np.asarray(diag.available, dtype=bool) & np.isfinite(uk)
        u[kept[ok]] = uk[ok]
        if self.can_drop:
            for g in np.flatnonzero(w < PREDICT_BELOW).tolist():
                pred = self.problem.predict(result, g)
                if pred is not None and np.isfinite(pred[0]):
                    u[g] = pred[0]
        u[~self.testable] = 0.0
        return u

    def values(self, result: EstimationResult, kept: np.ndarray, w: np.ndarray,
               kind: str | None = None) -> np.ndarray:
        if (kind or self.kind) == "whitened":
            out = self.whitened(result)
            out[~self.testable] = 0.0
            return out
        return self.normalised(result, kept, w)


class _Estimator:
    """The estimate with weights w: groups of weight 0 leave it (``keep``) where the problem
    can test them without them, otherwise they stay with weight ``ZERO_WEIGHT``."""

    def __init__(self, problem: Problem, can_drop: bool) -> None:
        self.problem, self.can_drop = problem, can_drop

    def __call__(self, w: np.ndarray) -> tuple[EstimationResult, np.ndarray]:
        scale = 1.0 / np.maximum(w, ZERO_WEIGHT)
        n = self.problem.n_groups
        if self.can_drop and np.any(w <= 0.0):
            kept = np.flatnonzero(w > 0.0)
            return self.problem.estimate(keep=kept, variance_scale=scale), kept
        return self.problem.estimate(variance_scale=scale), np.arange(n)


def _irls(estimate: _Estimator, args: _Arguments, norm: Norm,
          state: tuple[EstimationResult, np.ndarray, np.ndarray], scale: np.ndarray,
          history: list[IrlsStep], max_iterations: int, tolerance: float,
          ) -> tuple[tuple[EstimationResult, np.ndarray, np.ndarray], bool]:
    """Reweight until weights and parameters move less than ``tolerance``; ``state`` is
    (estimate, its kept groups, its weights)."""
    result, kept, weights = state
    for _ in range(max_iterations):
        check_deadline()
        u = args.values(result, kept, weights)
        w = norm.weight(u)
        try:
            new, new_kept = estimate(w)
        except _UNDETERMINED as exc:
            zero = np.flatnonzero(w <= 0.0).tolist()
            raise _undetermined(exc, f"the {norm.name} norm gives weight 0 to groups {zero}: "
                                     "estimating without them") from exc
        dx = float(np.max(np.abs(new.values - result.values) / scale, initial=0.0))
        dw = float(np.max(np.abs(w - weights), initial=0.0))
        history.append(IrlsStep(iteration=len(history) + 1, norm=norm.name,
                                objective=float(np.sum(norm.rho(u))), max_weight_change=dw,
                                max_parameter_change=dx, zero_weights=int(np.sum(w <= 0.0))))
        result, kept, weights = new, new_kept, w
        if dx <= tolerance and dw <= tolerance:
            return (result, kept, weights), True
    return (result, kept, weights), False


def _undetermined(exc: EngineError, prefix: str) -> EngineError:
    """The engine's error for an undetermined problem, saying which groups it lacks."""
    return type(exc)(f"{prefix} leaves the problem undetermined: {exc.detail}", path=_PATH,
                     **exc.extra)


def _critical_1d(ls: EstimationResult) -> float:
    """|z| critical value of the one-dimensional outlier test of this estimate's test levels
    (B-method: α1 from δ0 and the power β0 recovered from any dimension's critical value)."""
    diag = ls.diagnostics
    if diag is None or not diag.critical_values:
        return float(np.sqrt(special.chdtri(1, 0.001)))
    if 1 in diag.critical_values:
        return float(np.sqrt(diag.critical_values[1]))
    d, k = next(iter(diag.critical_values.items()))
    beta0 = float(stats.ncx2.sf(k, d, diag.delta0 ** 2))
    return float(np.sqrt(special.chdtri(1, alpha_for_dimension(diag.delta0, beta0, 1))))


def resolve_tuning(norm: str, tuning: float | None, outlier_fraction: float | None,
                   outlier_range: float | None, alpha1_critical: float) -> tuple[float, str]:
    """The tuning constant and where it comes from (``given``, ``default``, ``mdl``,
    ``test``)."""
    if norm not in NORMS:
        raise InvalidInput(f"unknown norm {norm!r}: choose one of {', '.join(NORMS)}",
                           path=(*_PATH, "norm"))
    if outlier_fraction is not None or outlier_range is not None:
        if norm != "truncated":
            raise InvalidInput("outlier_fraction / outlier_range derive the cut-off of the "
                               "truncated quadratic only", path=(*_PATH, "outlier_fraction"))
        if tuning is not None:
            raise InvalidInput("give tuning or outlier_fraction (the cut-off is derived from "
                               "it), not both", path=(*_PATH, "tuning"))
        if outlier_fraction is None or outlier_range is None:
            missing = "outlier_range" if outlier_range is None else "outlier_fraction"
            raise InvalidInput("the description-length cut-off needs both outlier_fraction "
                               "and outlier_range", path=(*_PATH, missing))
        return mdl_cutoff(outlier_fraction, outlier_range), "mdl"
    if tuning is not None:
        if not (np.isfinite(tuning) and tuning > 0.0):
            raise InvalidInput("tuning must be positive", path=(*_PATH, "tuning"))
        return float(tuning), "given"
    if norm == "truncated":
        return float(alpha1_critical), "test"
    return DEFAULT_TUNING[norm], "default"


def m_estimate(problem: Problem, norm: str = "huber", *, tuning: float | None = None,
               argument: str = "normalised", outlier_fraction: float | None = None,
               outlier_range: float | None = None, max_iterations: int = 100,
               tolerance: float = 1e-8) -> RobustResult:
    """Robust M-estimate of ``problem`` (module docstring) and the least-squares estimate from
    its inliers. ``tolerance`` bounds the last change of every weight and of every parameter
    (in units of its least-squares std); ``max_iterations`` bounds the reweightings (per
    phase). Raises NotConverged with the history, or the engine's error for an undetermined
    problem when the excluded groups are needed to determine it."""
    if argument not in ARGUMENTS:
        raise InvalidInput(f"unknown argument {argument!r}: choose one of "
                           f"{', '.join(ARGUMENTS)}", path=(*_PATH, "argument"))
    if not (isinstance(max_iterations, int) and max_iterations >= 1):
        raise InvalidInput("max_iterations must be a positive integer",
                           path=(*_PATH, "max_iterations"))
    ls = problem.estimate()
    args = _Arguments(problem, ls, argument)
    c, source = resolve_tuning(norm, tuning, outlier_fraction, outlier_range,
                               _critical_1d(ls))
    n = problem.n_groups
    scale = np.where(ls.std > 0, ls.std, 1.0)
    estimate = _Estimator(problem, args.can_drop)
    history: list[IrlsStep] = []
    state = (ls, np.arange(n), np.ones(n))
    start = "least squares"
    phases = [Norm(norm, c)]
    if norm != "huber":
        phases.insert(0, Norm("huber", DEFAULT_TUNING["huber"]))
        start = f"huber (c = {DEFAULT_TUNING['huber']}) from least squares"
    for phase in phases:
        state, ok = _irls(estimate, args, phase, state, scale, history, max_iterations,
                          tolerance)
        if not ok:
            raise NotConverged(
                f"robust {phase.name} reweighting did not converge in {max_iterations} "
                f"iterations (tolerance {tolerance:g})", path=(*_PATH, "max_iterations"),
                history=[vars(h) for h in history])
    robust, kept, w_used = state
    u = args.values(robust, kept, w_used)
    w = Norm(norm, c).weight(u)
    # the outlier test against the robust fit, always with the normalised argument
    un = u if argument == "normalised" else args.values(robust, kept, w_used, "normalised")
    d_test = args.test_dim
    chi2 = d_test * un * un
    crit = np.array([args.critical.get(int(d), special.chdtri(int(d), 0.001))
                     for d in d_test])
    rejected = args.testable & (chi2 > crit)
    excluded_mask = (w <= 0.0) | rejected
    inliers = np.flatnonzero(~excluded_mask)
    out_ids = np.flatnonzero(excluded_mask).tolist()
    if out_ids:
        try:
            final = problem.estimate(keep=inliers)
        except _UNDETERMINED as exc:
            raise _undetermined(exc, "removing the groups that the robust estimate rejects "
                                     f"({out_ids})") from exc
    else:
        final = ls
    excluded = []
    for g in out_ids:
        d = int(d_test[g])
        reason = ("weight 0" if w[g] <= 0.0 else "") + \
            (" and " if w[g] <= 0.0 and rejected[g] else "") + \
            ("rejected by the outlier test against the robust fit" if rejected[g] else "")
        stat = float(un[g]) if d == 1 else float(np.sqrt(chi2[g] / d))
        ex = Exclusion(group=int(g), indices=problem.removed_indices(g), argument=float(u[g]),
                       weight=float(w[g]), test_statistic=stat, chi2=float(chi2[g]),
                       p_value=float(special.chdtrc(d, chi2[g])), reason=reason)
        pred = problem.predict(final, g)
        if pred is not None:
            ex.final_test_statistic, ex.final_p_value = pred
        excluded.append(ex)
    messages = []
    if out_ids and final.diagnostics is not None:
        final.summary = linearity.carried(final.summary, summarize(
            final.diagnostics, final.variance_factor,
            final.parameters_of_interest is not None, group_ids=inliers))
        messages.append(f"robust {norm} estimate: {len(out_ids)} group(s) excluded ("
                        f"{', '.join(map(str, out_ids[:10]))}{', …' if len(out_ids) > 10 else ''}"
                        "); the estimate and its diagnostics are least squares from the others")
        final.summary.messages.append(messages[-1])
    return RobustResult(
        result=final, norm=norm, tuning=c, tuning_source=source, argument=argument,
        parameter_names=list(robust.parameter_names), robust_values=np.array(robust.values),
        weights=w, arguments=u, inliers=inliers, excluded=excluded, history=history,
        iterations=len(history), start=start,
        kept_observations=problem.kept_observations(inliers),
        diagnostic_indices=problem.diagnostic_indices(inliers),
        outlier_fraction=outlier_fraction, outlier_range=outlier_range, messages=messages)

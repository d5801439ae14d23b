"""Monte Carlo self-check of an estimation (Förstner 6.3.3; App. 28.8.3 = PCV 4.6.8).

Simulate K observation vectors from the model, l_k = l̃ + e_k with e_k ~ N(0, c²Σ_ll) (Förstner
(28.142), with v = −e), estimate each one through the same ``engine.problem.Problem`` the
endpoints use, and test the three things an implementation must get right:

1. the mean variance factor s² = mean σ̂0²_k: K·R·s² ~ χ²(K·R), i.e. s² ~ F(K·R, ∞)
   (28.143)–(28.144);
2. the empirical covariance of the K estimates against the theoretical Σ_x̂x̂ (28.145)–(28.147):
   the likelihood-ratio test of Koch / PCV (4.358) with Box's small-sample correction, and the
   exact trace (scatter) test;
3. the bias of the mean estimate: K (m − x̃)ᵀ Σ_x̂x̂⁻¹ (m − x̃) ~ χ²(U) (28.148)–(28.149);

plus, as a bonus, the false-alarm rate of the outlier tests (fraction of groups flagged against
the configured α_d). The test functions take plain arrays and are shared with the test-suite.

The truth is the problem's own estimate — its fitted observations ŷ = f(x̂) (Gauss–Markov) or
adjusted observations (Gauss–Helmert), which satisfy the model — or, where the problem can
evaluate its model (linear, explicit formula), l̃ = f(x̃) for given true parameters x̃. The
theoretical covariance Σ_x̂x̂ is the one reported for the noise-free observations l̃ (the
Cramér–Rao bound at the truth); the reported ones vary with the sample only to second order
(Förstner 28.8.3.2) and their mean is reported as well."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from .covariance import ObservationCovariance
from .errors import ComputeLimitExceeded, EngineError, InvalidInput, NonFiniteResult
from .problem import Problem
from .result import EstimationResult
from .stats import variance_factor_test

ALPHA = 0.001
"""Default significance of every check."""
MAX_SAMPLES = 2000
MAX_SAMPLE_OBSERVATIONS = 2_000_000
"""Default bounds: K ≤ MAX_SAMPLES and K·N ≤ MAX_SAMPLE_OBSERVATIONS."""


# # -- tests -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Check:
    """One statistical test: accepted iff p_value ≥ alpha; [lower, upper] is the acceptance
    region of the statistic at alpha."""

    name: str
    statistic: float
    lower: float
    upper: float
    p_value: float
    alpha: float = ALPHA
    detail: str = ""
    distribution: str = ""

    @property
    def accepted(self) -> bool:
        return bool(self.p_value >= self.alpha)

    def __str__(self) -> str:
        verdict = "accepted" if self.accepted else "REJECTED"
        extra = f"; {self.detail}" if self.detail else ""
        return (f"{self.name}: {self.statistic:.6g} in [{self.lower:.6g}, {self.upper:.6g}]? "
                f"p = {self.p_value:.3g} -> {verdict}{extra}")


def _two_sided(name: str, statistic: float, dist, alpha: float, detail: str = "",
               distribution: str = "") -> Check:
    p = float(min(1.0, 2.0 * min(dist.cdf(statistic), dist.sf(statistic))))
    return Check(name, float(statistic), float(dist.ppf(alpha / 2)), float(dist.isf(alpha / 2)),
                 p, alpha, detail, distribution)


def _upper(name: str, statistic: float, dist, alpha: float, detail: str = "",
           distribution: str = "") -> Check:
    return Check(name, float(statistic), 0.0, float(dist.isf(alpha)), float(dist.sf(statistic)),
                 alpha, detail, distribution)


def mean_variance_factor_test(vf: np.ndarray, redundancy: int, alpha: float = ALPHA) -> Check:
    """Förstner's lecture notes, ch. 28, (28.143)–(28.144): s² = mean of the K σ̂0²;
    K·R·s² = Σ_k Ω_k ~ χ²(K·R) (the Ω_k are independent χ²_R), i.e. s² ~ F(K·R, ∞): the
    variance factor test of one estimate (``stats.variance_factor_test``) with redundancy K·R.
    Two-sided."""
    vf = np.asarray(vf, dtype=float)
    kr = int(vf.size * redundancy)
    t = variance_factor_test(float(vf.mean()), kr, alpha)
    return Check("K·R·mean(σ̂0²) ~ χ²(K·R)", kr * t.statistic, kr * t.lower, kr * t.upper,
                 t.p_value, alpha, detail=f"mean σ̂0² = {vf.mean():.5f}, K·R = {kr}",
                 distribution=f"chi2({kr})")


def whitener(Sigma: np.ndarray, rtol: float = 1e-10) -> np.ndarray:
    """T (r × U) with T Σ Tᵀ = I_r on the range of Σ: the eigen-decomposition of the
    correlation matrix, dropping directions with eigenvalue < rtol (a singular Σ_x̂x̂, e.g.
    along a unit vector) and parameters of zero variance. Every test below is invariant to
    the choice of T for a regular Σ."""
    Sigma = np.asarray(Sigma, dtype=float)
    d = np.sqrt(np.clip(np.diag(Sigma), 0.0, None))
    live = d > 0
    s = np.where(live, d, 1.0)
    C = Sigma / np.outer(s, s)
    C[~live, :] = 0.0
    C[:, ~live] = 0.0
    w, V = np.linalg.eigh(C)
    keep = w > rtol * max(float(w.max(initial=0.0)), 1e-300)
    return (V[:, keep] / np.sqrt(w[keep])).T / s[None, :]


def _whiten(X: np.ndarray, Sigma: np.ndarray) -> np.ndarray:
    return np.atleast_2d(X) @ whitener(Sigma).T


def whitened_scatter_test(X: np.ndarray, Sigma: np.ndarray, alpha: float = ALPHA) -> Check:
    """z_k = T x̂_k with T Σ Tᵀ = I. Under H0 (D(x̂) = Σ, Gaussian) the z_k are i.i.d.
    N(μ, I_U), so Σ_k |z_k − z̄|² ~ χ²((K−1)·U) exactly, whatever the mean (so this does not
    mix the covariance check with the bias check). Two-sided: too small a scatter (Σ
    pessimistic) fails as well as too large a one. It is the trace part of the comparison;
    the tests below also look at the shape."""
    K = X.shape[0]
    Z = _whiten(X - X.mean(axis=0), Sigma)
    dof = (K - 1) * Z.shape[1]
    ratio = np.var(X, axis=0, ddof=1) / np.where(np.diag(Sigma) > 0, np.diag(Sigma), np.nan)
    return _two_sided("Σ|z_k − z̄|² ~ χ²((K−1)·U)", float(np.sum(Z * Z)), stats.chi2(dof),
                      alpha, detail=f"empirical/theoretical variances: {np.round(ratio, 3)}",
                      distribution=f"chi2({dof})")


def _relative_sample_covariance(X: np.ndarray, Sigma: np.ndarray) -> tuple[np.ndarray, int]:
    """T Σ̂ Tᵀ and its degrees of freedom n = K − 1; Σ̂ is the sample covariance (28.145)
    about the sample mean (28.146)."""
    K = X.shape[0]
    Z = _whiten(X - X.mean(axis=0), Sigma)
    n = K - 1
    return Z.T @ Z / n, n


def covariance_lr_test(X: np.ndarray, Sigma: np.ndarray, alpha: float = ALPHA) -> Check:
    """PCV (4.358) = Förstner (28.147) (Koch 1999, (2.205)): the likelihood-ratio statistic for
    H0: E(Σ̂) = Σ,

        X² = (K−1) [ln(det Σ / det Σ̂) − U + tr(Σ̂ Σ⁻¹)]  ~ χ²(U(U+1)/2)   (approximately),

    computed from the eigenvalues of the relative matrix M = T Σ̂ Tᵀ (X² = n Σ (μ − ln μ − 1)).
    The χ² law holds for K → ∞; we apply Box's (1949) correction factor
    ρ = 1 − (2U² + 3U − 1) / (6 n (U+1)) (Anderson, Multivariate Analysis, 10.8), after which
    ρX² follows χ² with an error O(n⁻²). Two-sided, as in Förstner's example (6.33). Needs
    K − 1 ≥ U (a regular Σ̂)."""
    M, n = _relative_sample_covariance(X, Sigma)
    U = M.shape[0]
    mu = np.clip(np.linalg.eigvalsh(M), 1e-300, None)
    raw = n * float(np.sum(mu - np.log(mu) - 1.0))
    rho = 1.0 - (2 * U * U + 3 * U - 1) / (6.0 * n * (U + 1))
    dof = U * (U + 1) // 2
    return _two_sided("Box-corrected LR (PCV 4.358) ~ χ²(U(U+1)/2)", rho * raw,
                      stats.chi2(dof), alpha,
                      detail=f"uncorrected X² = {raw:.4g}, eigenvalues of Σ⁻¹Σ̂ "
                             f"{np.round(mu, 3).tolist()}", distribution=f"chi2({dof})")


def nagao_test(X: np.ndarray, Sigma: np.ndarray, alpha: float = ALPHA) -> Check:
    """Nagao (1973): W = (n/2) tr((Σ⁻¹Σ̂ − I)²) ~ χ²(U(U+1)/2) asymptotically under H0: Σ̂
    estimates Σ (the score-type counterpart of the LR test, sensitive to every element of
    Σ̂ − Σ, variances and correlations alike). Upper-tailed."""
    M, n = _relative_sample_covariance(X, Sigma)
    U = M.shape[0]
    D = M - np.eye(U)
    dof = U * (U + 1) // 2
    return _upper("Nagao W ~ χ²(U(U+1)/2)", 0.5 * n * float(np.sum(D * D)), stats.chi2(dof),
                  alpha, distribution=f"chi2({dof})")


def bias_test(X: np.ndarray, truth: np.ndarray, Sigma: np.ndarray,
              alpha: float = ALPHA) -> Check:
    """Förstner's lecture notes, ch. 28, (28.148)–(28.149): the mean m of the K estimates is
    N(x̃, Σ/K) under H0, so its Mahalanobis distance K (m − x̃)ᵀ Σ⁻¹ (m − x̃) ~ χ²(U).
    Two-sided as Förstner's (6.34): an implausibly small distance means the estimates know the
    truth (e.g. start values returned)."""
    K = X.shape[0]
    dm = X.mean(axis=0) - truth
    z = _whiten(dm[None, :], Sigma)[0]
    sd = np.sqrt(np.clip(np.diag(Sigma), 0.0, None) / K)
    with np.errstate(divide="ignore", invalid="ignore"):
        normalised = np.round(np.where(sd > 0, dm / np.where(sd > 0, sd, 1.0), 0.0), 2)
    return _two_sided("K (m − x̃)ᵀ Σ⁻¹ (m − x̃) ~ χ²(U)", K * float(z @ z), stats.chi2(z.size),
                      alpha, detail=f"(m − x̃)/σ_m = {normalised.tolist()}",
                      distribution=f"chi2({z.size})")


def binomial_test(name: str, flags: np.ndarray, p: float, alpha: float = ALPHA) -> Check:
    """Exact two-sided binomial test of the rate of ``flags`` (independent Bernoulli) against p;
    the region shown is the central 1 − alpha interval of the count."""
    flags = np.asarray(flags, dtype=bool).ravel()
    return binomial_count_test(name, int(flags.sum()), int(flags.size), p, alpha)


def binomial_count_test(name: str, k: int, n: int, p: float, alpha: float = ALPHA) -> Check:
    """``binomial_test`` from the count k of n."""
    res = stats.binomtest(k, n, p)
    dist = stats.binom(n, p)
    return Check(name, k, float(dist.ppf(alpha / 2)), float(dist.isf(alpha / 2)),
                 float(res.pvalue), alpha, detail=f"rate {k / n:.4f} of {n} vs {p:.4f}",
                 distribution=f"binomial({n}, {p:.6g})")


def uniformity_test(p_values: np.ndarray, alpha: float = ALPHA) -> Check:
    """Kolmogorov–Smirnov test of independent p-values against U(0, 1)."""
    p = np.asarray(p_values, dtype=float).ravel()
    res = stats.kstest(p, "uniform")
    crit = float(stats.kstwo.isf(alpha, p.size))
    return Check("KS distance of p-values from U(0,1)", float(res.statistic), 0.0, crit,
                 float(res.pvalue), alpha, detail=f"{p.size} p-values, mean {p.mean():.4f}",
                 distribution=f"kstwo({p.size})")


# -- confidence intervals ----------------------------------------------------------------------
def variance_factor_interval(mean_vf: float, dof: int, alpha: float) -> tuple[float, float]:
    """1 − α confidence interval of σ0² from s² = mean σ̂0² with K·R·s²/σ0² ~ χ²(K·R)."""
    q = dof * mean_vf
    return float(q / stats.chi2.isf(alpha / 2, dof)), float(q / stats.chi2.ppf(alpha / 2, dof))


def std_ratio_intervals(X: np.ndarray, Sigma: np.ndarray,
                        alpha: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per parameter: s_i/σ_i (empirical over theoretical standard deviation) with its 1 − α
    confidence interval ((K−1) s_i²/ρ²σ_i² ~ χ²(K−1)); NaN where σ_i = 0."""
    n = X.shape[0] - 1
    var = np.diag(Sigma)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.sqrt(np.var(X, axis=0, ddof=1) / np.where(var > 0, var, np.nan))
    lo = ratio * np.sqrt(n / stats.chi2.isf(alpha / 2, n))
    hi = ratio * np.sqrt(n / stats.chi2.ppf(alpha / 2, n))
    return ratio, lo, hi


def bias_intervals(X: np.ndarray, truth: np.ndarray, Sigma: np.ndarray,
                   alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Per parameter: the 1 − α confidence interval of the bias, (m_i − x̃_i) ± z σ_i/√K."""
    dm = X.mean(axis=0) - truth
    half = stats.norm.isf(alpha / 2) * np.sqrt(np.clip(np.diag(Sigma), 0.0, None) / X.shape[0])
    return dm - half, dm + half


# -- the self-check ----------------------------------------------------------------------------
def noise_generator(cov: ObservationCovariance) -> Callable[[np.ndarray], np.ndarray]:
    """z ~ N(0, I_N) ↦ e ~ N(0, Σ) for every covariance form; singular Σ (zero variances, a
    semi-definite block or matrix) through its eigen-decomposition, so that observations of
    zero variance stay fixed."""
    if not cov.singular:
        return cov.color
    if cov.kind == "diagonal":
        return lambda z: cov.sigmas * z

    def root(S: np.ndarray) -> np.ndarray:
        w, V = np.linalg.eigh(S)
        F = V * np.sqrt(np.clip(w, 0.0, None))[..., None, :]
        fixed = np.diagonal(S, axis1=-2, axis2=-1) == 0       # exactly, not to rounding
        F[fixed] = 0.0
        return F

    if cov.kind == "dense":
        F = root(cov.dense)
        return lambda z: F @ z
    roots = {d: root(S) for d, S in cov.blocks.items()}

    def blocks(z: np.ndarray) -> np.ndarray:
        e = np.empty_like(z)
        for d, F in roots.items():
            idx = cov.groups.by_dimension[d][1]
            e[idx] = np.einsum("gij,gj->gi", F, z[idx])
        return e

    return blocks


@dataclass
class ParameterSummary:
    """The K estimates against the truth, per parameter and as matrices."""

    names: list[str]
    truth: np.ndarray
    mean: np.ndarray
    bias: np.ndarray
    bias_lower: np.ndarray
    bias_upper: np.ndarray
    std_theoretical: np.ndarray
    std_empirical: np.ndarray
    std_ratio: np.ndarray
    std_ratio_lower: np.ndarray
    std_ratio_upper: np.ndarray
    covariance_theoretical: np.ndarray
    covariance_empirical: np.ndarray
    covariance_reported_mean: np.ndarray


@dataclass
class FalseAlarms:
    """Outlier tests of the simulated (outlier-free) samples: ``flagged`` of ``tests`` group
    tests rejected, against the configured α_d (``expected_rate`` = mean α over the tests).
    The tests within one sample are weakly correlated; the binomial test treats them as
    independent (and, with unequal α_d, is conservative)."""

    flagged: int
    tests: int
    rate: float
    expected_rate: float
    alpha_by_dimension: dict[int, float]
    check: Check | None


@dataclass
class MonteCarloReport:
    """Result of ``monte_carlo_check``. ``samples_done`` samples were simulated (fewer than
    ``samples_requested`` when the time budget ran out: ``stopped = "time_limit"``), of which
    ``samples_used`` were estimated and ``failed`` (code → count; ``failure_examples``: code →
    the first detail) were not. The checks are None when fewer than U + 2 samples succeeded
    (``reasons`` says why)."""

    samples_requested: int
    samples_done: int
    samples_used: int
    seed: int
    noise_scale: float
    alpha: float
    stopped: str
    elapsed_seconds: float
    redundancy: int
    truth_source: str
    failed: dict[str, int]
    failure_examples: dict[str, str]
    parameters: ParameterSummary | None
    variance_factor: Check | None
    variance_factor_mean: float | None
    variance_factor_interval: tuple[float, float] | None
    covariance: Check | None
    covariance_scatter: Check | None
    bias: Check | None
    false_alarms: FalseAlarms | None
    verdict: str
    messages: list[str] = field(default_factory=list)
    reasons: dict[str, str] = field(default_factory=dict)


def _truth_vector(truth, names: list[str]) -> np.ndarray:
    if isinstance(truth, Mapping):
        unknown = [k for k in truth if k not in names]
        if unknown:
            raise InvalidInput(f"unknown parameter '{unknown[0]}' (parameters: "
                               f"{', '.join(names)})", path=("truth", unknown[0]))
        missing = [k for k in names if k not in truth]
        if missing:
            raise InvalidInput(f"true values needed for every parameter; missing: "
                               f"{', '.join(missing)}", path=("truth",))
        x = np.array([truth[k] for k in names], dtype=float)
    else:
        x = np.asarray(truth, dtype=float).reshape(-1)
        if x.size != len(names):
            raise InvalidInput(f"truth must have one value per parameter ({len(names)}), got "
                               f"{x.size}", path=("truth",))
    if not np.all(np.isfinite(x)):
        raise InvalidInput("true parameter values must be finite", path=("truth",))
    return x


def _check_bounds(samples: int, n_obs: int, n_params: int, max_samples: int,
                  max_sample_observations: int) -> None:
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)):
        raise InvalidInput("samples must be an integer", path=("samples",))
    if samples < n_params + 2:
        raise InvalidInput(f"samples must be at least U + 2 = {n_params + 2} (U = {n_params} "
                           "parameters) for the covariance test; Förstner recommends K > 25 "
                           "and more than U(U+1)/2", path=("samples",))
    if samples > max_samples:
        raise ComputeLimitExceeded(f"samples must not exceed {max_samples} (got {samples})",
                                   path=("samples",), limit=max_samples)
    if samples * n_obs > max_sample_observations:
        raise ComputeLimitExceeded(
            f"samples × observations = {samples} × {n_obs} exceeds the limit of "
            f"{max_sample_observations}; use at most {max_sample_observations // n_obs} samples",
            path=("samples",), limit=max_sample_observations)


def monte_carlo_check(problem: Problem, samples: int, seed: int | None = None, *,
                      truth: Mapping[str, float] | Sequence[float] | None = None,
                      noise_scale: float = 1.0, alpha: float = ALPHA,
                      deadline: float | None = None,
                      progress: Callable[[int, int], None] | None = None,
                      max_samples: int = MAX_SAMPLES,
                      max_sample_observations: int = MAX_SAMPLE_OBSERVATIONS,
                      ) -> MonteCarloReport:
    """Simulate ``samples`` (K) observation vectors l_k = l̃ + c·e_k, e_k ~ N(0, Σ) of
    ``problem`` (c = ``noise_scale``: c ≠ 1 simulates observations whose true σ is c times the
    one the estimator is told), estimate each and check variance factor, covariance and bias
    at significance ``alpha`` (Förstner 28.8.3). ``truth``: true parameter values (by name or in
    order) for problems that can evaluate their model (``Problem.model_observations``); default
    the problem's own estimate. ``seed``: of numpy's default generator (drawn when None;
    reported). ``deadline``: a ``time.monotonic()`` value; the simulation stops early (and
    reports how far it got) when the next sample would pass it. ``progress(k, K)`` is called
    after each sample. Errors of single samples (not converged, degenerate, …) are counted,
    not raised; errors of the problem itself are raised."""
    start_time = time.monotonic()
    if not (np.isfinite(alpha) and 0.0 < alpha < 0.5):
        raise InvalidInput(f"alpha must lie strictly between 0 and 0.5, got {alpha}",
                           path=("alpha",))
    if not (np.isfinite(noise_scale) and noise_scale > 0):
        raise InvalidInput(f"noise_scale must be positive, got {noise_scale}",
                           path=("noise_scale",))
    if seed is None:
        seed = int(np.random.SeedSequence().generate_state(1)[0])
    elif isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInput("seed must be a non-negative integer", path=("seed",))
    n_obs = problem.groups.n_obs

    base = problem.estimate()
    names = list(base.parameter_names)
    _check_bounds(samples, n_obs, len(names), max_samples, max_sample_observations)
    if truth is None:
        x_true, l_true, source = base.values.copy(), base.fitted.copy(), "estimate"
    else:
        x_true = _truth_vector(truth, names)
        l_true, source = problem.model_observations(x_true, names), "given"
    truth_problem = problem.with_observations(l_true)
    reference = truth_problem.estimate()
    Sigma = reference.covariance_theoretical
    draw = noise_generator(problem.cov)
    rng = np.random.default_rng(seed)

    values, covs, vfs = [], [], []
    failed: dict[str, int] = {}
    examples: dict[str, str] = {}
    flagged = tests = 0
    alpha_sum = 0.0
    alpha_by_dim: dict[int, float] = {}
    redundancy = base.variance_factor.redundancy
    stopped, done = "completed", 0
    for k in range(samples):
        now = time.monotonic()
        if deadline is not None and done:
            per_sample = (now - start_time) / (done + 2)     # the two set-up estimates count
            if now + 1.5 * per_sample > deadline:
                stopped = "time_limit"
                break
        lk = l_true + noise_scale * draw(rng.standard_normal(n_obs))
        done += 1
        try:
            r = truth_problem.with_observations(lk).estimate()
            _usable(r)
        except (EngineError, np.linalg.LinAlgError) as exc:
            code = getattr(exc, "code", "linalg_error")
            failed[code] = failed.get(code, 0) + 1
            examples.setdefault(code, getattr(exc, "detail", str(exc)))
        else:
            values.append(r.values)
            covs.append(r.covariance_theoretical)
            vfs.append(r.variance_factor.estimate)
            f, t, a = _false_alarms(r, alpha_by_dim)
            flagged, tests, alpha_sum = flagged + f, tests + t, alpha_sum + a
        if progress is not None:
            progress(k + 1, samples)

    report = MonteCarloReport(
        samples_requested=samples, samples_done=done, samples_used=len(values), seed=seed,
        noise_scale=float(noise_scale), alpha=alpha, stopped=stopped, elapsed_seconds=0.0,
        redundancy=int(redundancy), truth_source=source, failed=failed,
        failure_examples=examples, parameters=None, variance_factor=None,
        variance_factor_mean=None, variance_factor_interval=None, covariance=None,
        covariance_scatter=None, bias=None, false_alarms=None, verdict="inconclusive")
    _evaluate(report, np.array(values).reshape(-1, len(names)), covs, vfs, names, x_true, Sigma)
    if tests:
        p = alpha_sum / tests
        report.false_alarms = FalseAlarms(
            flagged, tests, flagged / tests, p, dict(sorted(alpha_by_dim.items())),
            binomial_count_test("outlier tests flagged ~ binomial(tests, α)", flagged, tests, p,
                                alpha))
    _conclude(report)
    report.elapsed_seconds = time.monotonic() - start_time
    return report


def _usable(r: EstimationResult) -> None:
    """A sample's estimate must be finite to enter the statistics."""
    if not (np.all(np.isfinite(r.values)) and np.all(np.isfinite(r.covariance_theoretical))):
        raise NonFiniteResult("the estimate or its covariance is not finite")


def _false_alarms(r: EstimationResult, alpha_by_dim: dict[int, float]) -> tuple[int, int, float]:
    """Flagged groups, tested groups and the sum of their α of one sample."""
    diag = r.diagnostics
    if diag is None:
        return 0, 0, 0.0
    ok = np.asarray(diag.available, dtype=bool)
    dims = np.asarray(diag.groups.dimension)[ok]
    alpha_by_dim.update({int(d): float(a) for d, a in diag.alpha_by_dimension.items()})
    a = np.array([diag.alpha_by_dimension[int(d)] for d in dims]) if dims.size else np.zeros(0)
    return int(np.asarray(diag.outlier, dtype=bool)[ok].sum()), int(ok.sum()), float(a.sum())


def _evaluate(rep: MonteCarloReport, X: np.ndarray, covs: list, vfs: list, names: list[str],
              x_true: np.ndarray, Sigma: np.ndarray) -> None:
    K, U = X.shape
    if K < U + 2:
        reason = (f"only {K} sample(s) were estimated; the checks need at least U + 2 = "
                  f"{U + 2}")
        rep.reasons.update(variance_factor=reason, covariance=reason, bias=reason)
        return
    a = rep.alpha
    ratio, r_lo, r_hi = std_ratio_intervals(X, Sigma, a)
    b_lo, b_hi = bias_intervals(X, x_true, Sigma, a)
    mean = X.mean(axis=0)
    rep.parameters = ParameterSummary(
        names=names, truth=x_true, mean=mean, bias=mean - x_true, bias_lower=b_lo,
        bias_upper=b_hi, std_theoretical=np.sqrt(np.clip(np.diag(Sigma), 0.0, None)),
        std_empirical=X.std(axis=0, ddof=1), std_ratio=ratio, std_ratio_lower=r_lo,
        std_ratio_upper=r_hi, covariance_theoretical=Sigma,
        covariance_empirical=np.cov(X, rowvar=False, ddof=1).reshape(U, U),
        covariance_reported_mean=np.mean(covs, axis=0))
    if rep.redundancy > 0 and all(v is not None for v in vfs):
        vf = np.asarray(vfs, dtype=float)
        rep.variance_factor = mean_variance_factor_test(vf, rep.redundancy, a)
        rep.variance_factor_mean = float(vf.mean())
        rep.variance_factor_interval = variance_factor_interval(float(vf.mean()),
                                                                K * rep.redundancy, a)
    else:
        rep.reasons["variance_factor"] = "the problem has no redundancy"
    rep.covariance = covariance_lr_test(X, Sigma, a)
    rep.covariance_scatter = whitened_scatter_test(X, Sigma, a)
    rep.bias = bias_test(X, x_true, Sigma, a)


def _conclude(rep: MonteCarloReport) -> None:
    checks = {"variance factor": rep.variance_factor, "covariance": rep.covariance,
              "bias": rep.bias}
    done = {k: c for k, c in checks.items() if c is not None}
    rejected = [k for k, c in done.items() if not c.accepted]
    m = rep.messages
    if rejected:
        rep.verdict = "failed"
        m.append(f"rejected at α = {rep.alpha:g}: {', '.join(rejected)}")
    elif len(done) == len(checks):
        rep.verdict = "passed"
    if rep.stopped == "time_limit":
        m.append(f"stopped at the time limit after {rep.samples_done} of "
                 f"{rep.samples_requested} samples")
    n_failed = sum(rep.failed.values())
    if n_failed:
        m.append(f"{n_failed} of {rep.samples_done} samples could not be estimated ("
                 + ", ".join(f"{c}: {n}" for c, n in rep.failed.items())
                 + "); the checks use the others and are conditional on success")
    U = 0 if rep.parameters is None else len(rep.parameters.names)
    if rep.parameters is not None and rep.samples_used <= U * (U + 1) // 2:
        m.append(f"K = {rep.samples_used} samples do not exceed the U(U+1)/2 = "
                 f"{U * (U + 1) // 2} elements of the covariance matrix (Förstner 28.8.3): the "
                 "covariance test is weak")
    fa = rep.false_alarms
    if fa is not None and fa.check is not None and not fa.check.accepted:
        m.append(f"the outlier tests flagged {fa.rate:.4f} of the groups against α = "
                 f"{fa.expected_rate:.4g}")
    if rep.noise_scale != 1.0:
        m.append(f"the samples were simulated with σ {rep.noise_scale:g} times the given one")

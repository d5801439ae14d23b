"""Critical values, non-centrality δ0 and p-values, all from scipy (never from tables): the
root finding through scipy.stats, the per-estimation values through the scipy.special functions
that scipy.stats.chi2 itself calls (same numbers, without the generic distribution machinery),
critical values cached per level and dimension.

Baarda's B-method (Förstner ch. 6): one-dimensional tests use significance α0 and power β0, which
fix the non-centrality δ0 (δ0(0.001, 0.8) = 4.13). A group of dimension d is tested with the
significance α_d for which a χ²_d test has the same power β0 at the same δ0 — Förstner 6.4.2:
d = 2 gives α ≈ 0.3 %."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import special

from .errors import InvalidInput
from .result import StatisticalTest, TestOptions


def _check_probability(value: float, name: str) -> None:
    if not (np.isfinite(value) and 0.0 < value < 1.0):
        raise InvalidInput(f"{name} must lie strictly between 0 and 1, got {value}",
                           path=("options", name))


@lru_cache(maxsize=256)
def delta0_for(alpha: float, beta0: float, dimension: int = 1) -> float:
    """δ0 with P(χ'²_d(δ0²) > χ²_{d,1−α}) = β0: the outlier (in σ of its estimate) found with
    power β0 by a test of size α."""
    _check_probability(alpha, "alpha")
    _check_probability(beta0, "beta0")
    if beta0 <= alpha:
        raise InvalidInput("beta0 (power) must exceed alpha (significance)", path=("options",))
    from scipy import optimize, stats  # lazily: 0.5–1 s of import, once per level

    critical = stats.chi2.isf(alpha, dimension)
    return float(optimize.brentq(lambda d: stats.ncx2.sf(critical, dimension, d * d) - beta0,
                                 1e-6, 1e3, xtol=1e-12))


@lru_cache(maxsize=256)
def alpha_for_dimension(delta0: float, beta0: float, dimension: int) -> float:
    """B-method: the significance of a χ²_d test with power β0 at non-centrality δ0²."""
    _check_probability(beta0, "beta0")
    if not (np.isfinite(delta0) and delta0 > 0):
        raise InvalidInput(f"delta0 must be positive, got {delta0}", path=("options", "delta0"))
    from scipy import optimize, stats  # lazily: 0.5–1 s of import, once per level

    def power_minus_beta(log_alpha: float) -> float:
        critical = stats.chi2.isf(np.exp(log_alpha), dimension)
        return stats.ncx2.sf(critical, dimension, delta0 * delta0) - beta0

    lo, hi = np.log(1e-300), np.log(1.0 - 1e-12)
    if power_minus_beta(lo) > 0:  # δ0 so large that any α works: take the smallest
        return 1e-300
    if power_minus_beta(hi) < 0:
        raise InvalidInput(f"delta0 = {delta0} cannot reach power beta0 = {beta0}",
                           path=("options", "delta0"))
    return float(np.exp(optimize.brentq(power_minus_beta, lo, hi, xtol=1e-12)))


@lru_cache(maxsize=1024)
def chi2_isf(alpha: float, dimension: int) -> float:
    """χ²_{d,1−α}: ``scipy.stats.chi2.isf(alpha, d)`` (which is ``special.chdtri``), cached."""
    return float(special.chdtri(dimension, alpha))


@lru_cache(maxsize=1024)
def _variance_factor_bounds(alpha: float, redundancy: float) -> tuple[float, float]:
    """The two-sided acceptance region of σ̂0² ~ χ²_R / R: chi2.ppf(α/2) and chi2.isf(α/2)
    over R, through the special functions scipy.stats.chi2 uses."""
    lower = 2.0 * special.gammaincinv(redundancy / 2.0, alpha / 2.0) / redundancy
    return float(lower), chi2_isf(alpha / 2.0, redundancy) / redundancy


class TestLevels:
    """The resolved test levels of one estimation: δ0, and α and the χ² critical value per
    group dimension."""

    __test__ = False  # not a pytest test class

    def __init__(self, options: TestOptions | None = None) -> None:
        self.options = options or TestOptions()
        o = self.options
        _check_probability(o.alpha, "alpha")
        _check_probability(o.beta0, "beta0")
        _check_probability(o.alpha_variance_factor, "alpha_variance_factor")
        _check_probability(o.alpha_familywise, "alpha_familywise")
        if o.delta0 is not None:
            self.delta0 = float(o.delta0)
            self.alpha1 = alpha_for_dimension(self.delta0, o.beta0, 1)
        else:
            self.delta0 = delta0_for(o.alpha, o.beta0, 1)
            self.alpha1 = o.alpha
        self._alpha: dict[int, float] = {1: self.alpha1}

    def alpha(self, dimension: int) -> float:
        if dimension not in self._alpha:
            self._alpha[dimension] = alpha_for_dimension(self.delta0, self.options.beta0,
                                                         dimension)
        return self._alpha[dimension]

    def chi2_critical(self, dimension: int) -> float:
        return chi2_isf(self.alpha(dimension), dimension)


def _exceedance(statistic: float, dimension: int) -> float:
    """P(T ≥ t) for one group's statistic under H0: T = |z| (d = 1) or sqrt(X/d), X ~ χ²_d."""
    return float(special.chdtrc(dimension, dimension * statistic * statistic))


def binomial_tail(k: int, n: int, p: float) -> float:
    """P(K > k) for K ~ binomial(n, p): the regularised incomplete beta I_p(k + 1, n − k)
    (scipy.special.bdtrc; scipy.stats.binom.sf to ~1e-10 relative, without its generic
    machinery)."""
    if k < 0:
        return 1.0
    if k >= n:
        return 0.0
    return float(special.bdtrc(k, n, p))


def familywise_p_value(statistic: float, counts: dict[int, int]) -> float:
    """P(max_g T_g ≥ t) under H0 over ``counts[d]`` tested groups of dimension d, each
    through its own distribution (Šidák: 1 − Π_g (1 − P(T_g ≥ t)); for the |z| of correlated
    residuals Šidák's inequality makes it an upper bound)."""
    each = [(n, _exceedance(statistic, d)) for d, n in counts.items() if n]
    if any(p >= 1.0 for _, p in each):
        return 1.0
    return float(-np.expm1(sum(n * np.log1p(-p) for n, p in each)))


def familywise_threshold(alpha: float, counts: dict[int, int]) -> float:
    """The statistic t* with ``familywise_p_value(t*, counts) = alpha``: the critical value of
    the largest test statistic (a z value for scalars, sqrt(X/d) for groups)."""
    _check_probability(alpha, "alpha_familywise")
    if len(counts) == 1:        # closed form: P(T ≥ t*) = 1 − (1 − α)^(1/n)
        (d, n), = counts.items()
        each = -np.expm1(np.log1p(-alpha) / n)
        return float(np.sqrt(chi2_isf(float(each), d) / d))
    from scipy import optimize

    hi = 1.0
    while familywise_p_value(hi, counts) > alpha:
        hi *= 2.0
    return float(optimize.brentq(lambda t: familywise_p_value(t, counts) - alpha, 0.0, hi,
                                 xtol=1e-12, rtol=1e-12))


def variance_factor_test(estimate: float, redundancy: int, alpha: float) -> StatisticalTest:
    """Two-sided test of σ̂0² against σ0² = 1: under H0, σ̂0² ~ F(R, ∞) = χ²_R / R (Förstner 6.77)."""
    lower, upper = _variance_factor_bounds(float(alpha), float(redundancy))
    omega = estimate * redundancy
    p_two_sided = float(min(1.0, 2 * min(special.chdtr(redundancy, omega),
                                         special.chdtrc(redundancy, omega))))
    return StatisticalTest(
        statistic=float(estimate),
        distribution=f"F({redundancy}, inf)",
        p_value=p_two_sided,
        lower=lower,
        upper=upper,
        accepted=bool(lower <= estimate <= upper),
        alpha=alpha,
    )

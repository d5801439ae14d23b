"""The cached scipy.special path of engine.stats gives scipy.stats' own numbers, for integer
and effective (non-integer) redundancies and for every group dimension."""

import pytest
from scipy import stats as ss

from engine.result import TestOptions
from engine.stats import TestLevels, binomial_tail, chi2_isf, variance_factor_test


@pytest.mark.parametrize("redundancy", [1, 7, 7.6, 250.25, 10**6])
@pytest.mark.parametrize("estimate", [0.2, 1.0, 3.0])
def test_variance_factor_test_equals_scipy_stats(redundancy, estimate):
    t = variance_factor_test(estimate, redundancy, 0.001)
    assert t.lower == pytest.approx(ss.chi2.ppf(0.0005, redundancy) / redundancy, rel=1e-12)
    assert t.upper == pytest.approx(ss.chi2.isf(0.0005, redundancy) / redundancy, rel=1e-12)
    omega = estimate * redundancy
    p = min(1.0, 2 * min(ss.chi2.cdf(omega, redundancy), ss.chi2.sf(omega, redundancy)))
    assert t.p_value == pytest.approx(p, rel=1e-12, abs=1e-300)


@pytest.mark.parametrize("d", [1, 2, 3, 6])
def test_critical_values_equal_scipy_stats(d):
    levels = TestLevels(TestOptions())
    assert levels.chi2_critical(d) == pytest.approx(ss.chi2.isf(levels.alpha(d), d), rel=1e-13)
    assert chi2_isf(0.01, d) == pytest.approx(ss.chi2.isf(0.01, d), rel=1e-13)


@pytest.mark.parametrize(("k", "n", "p"), [(-1, 5, 0.1), (0, 10, 0.05), (3, 1000, 0.01),
                                           (9, 10, 0.3), (10, 10, 0.3), (50, 10**5, 5e-4),
                                           (2, 3, 0.999)])
def test_binomial_tail_equals_scipy_stats(k, n, p):
    assert binomial_tail(k, n, p) == pytest.approx(ss.binom.sf(k, n, p), rel=1e-8, abs=1e-300)

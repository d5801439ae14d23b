"""``EstimationResult.summary_text()`` (and ``print(result)``): the content of the HTML report
as text, every number checked against an independent dense computation (Förstner's lecture
notes, ch. 6.3's line fit: x̂ = N⁻¹AᵀWl, Σ_vv = Σ − A N⁻¹Aᵀ, z = −v/σ_v)."""

import re

import numpy as np
import pytest
from scipy.stats import chi2, norm

from engine import Groups, adjust_linear, build_covariance

T = np.array([-1.0, 1.0, 2.0, 14.0])
Y = np.array([0.1271, 1.8932, 3.0604, 10.9139])
NUMBER = r"(-?[\d.]+(?:e[-+]?\d+)?)"


def oracle(A, l, sigma):
    W = np.eye(len(l)) / sigma**2
    Ninv = np.linalg.inv(A.T @ W @ A)
    x = Ninv @ A.T @ W @ l
    v = A @ x - l
    R = len(l) - A.shape[1]
    s2 = v @ W @ v / R
    Qvv = sigma**2 * np.eye(len(l)) - A @ Ninv @ A.T
    return x, np.sqrt(np.diag(Ninv)), s2, R, -v / np.sqrt(np.diag(Qvv)), np.diag(Qvv @ W)


def numbers(line: str) -> list[float]:
    return [float(m) for m in re.findall(NUMBER, line)]


def test_summary_text_holds_the_reports_numbers():
    A = np.c_[np.ones(4), T]
    r = adjust_linear(A, Y, covariance=build_covariance(4, Groups(4), sigma=0.5),
                      parameter_names=["intercept", "slope"])
    text = r.summary_text()
    assert str(r) == text
    x, std, s2, _, z, red = oracle(A, Y, 0.5)
    assert "observations N = 4 in G = 4 groups, unknowns U = 2, redundancy R = 2" in text
    assert re.search(r"σ̂0 = " + NUMBER, text).group(1) == f"{np.sqrt(s2):.4g}"
    assert "verdict: weak" in text                              # r = 0.025 < 0.1 at group 3
    # the variance factor test: F(2, ∞) = χ²₂/2, two-sided α = 0.001
    line = next(s for s in text.splitlines() if s.startswith("test of σ0² = 1"))
    lo, hi = chi2.ppf([0.0005, 0.9995], 2) / 2
    assert numbers(line.split("region")[1])[:2] == pytest.approx([lo, hi], rel=1e-4)
    assert line.endswith("accepted")
    # parameters: value, std, std·σ̂0, x ± 1.96σ, x ± t₂σ̂ with t₂(0.975) in closed form
    k_t = 0.95 / np.sqrt(2 * 0.975 * 0.025)
    for i, name in enumerate(("intercept", "slope")):
        row = numbers(next(s for s in text.splitlines() if s.startswith(name)))
        e = std[i] * np.sqrt(s2)
        assert row == pytest.approx([x[i], std[i], e, x[i] - norm.ppf(0.975) * std[i],
                                     x[i] + norm.ppf(0.975) * std[i], x[i] - k_t * e,
                                     x[i] + k_t * e], rel=2e-5)
    # extremes with their thresholds; the test statistic's in its own unit (3.29, not 10.8)
    ext = {s[:33].strip(): numbers(s[33:]) for s in text.splitlines() if s.startswith("large")
           or s.startswith("small")}
    assert ext["smallest redundancy number"] == pytest.approx([red.min(), 3, 0.1], rel=1e-5)
    assert ext["largest test statistic"] == pytest.approx(
        [np.abs(z).max(), int(np.abs(z).argmax()), norm.ppf(1 - 0.0005)], rel=1e-5)
    assert "smallest redundancy number" in text and " NO" in text
    assert "flagged groups (the outlier test rejects): none of 4" in text


def test_flagged_groups_are_listed_largest_first_with_their_numbers():
    xs = np.linspace(0, 10, 12)
    l = 1 + 0.5 * xs + np.array([0.01, -0.02, 0.0, 0.03, -0.01, 0.02, 0.0, -0.03, 0.01, 0.0,
                                 -0.01, 0.02])
    l[5] += 1.0                                             # 10 σ
    A = np.c_[np.ones(12), xs]
    r = adjust_linear(A, l, covariance=build_covariance(12, Groups(12), sigma=0.1))
    _, _, _, _, z, _ = oracle(A, l, 0.1)
    rejected = np.flatnonzero(np.abs(z) > norm.ppf(1 - 0.0005))
    assert 5 in rejected
    text = r.summary_text(max_rows=1)
    lines = text.splitlines()
    head = next(i for i, s in enumerate(lines) if s.startswith("flagged groups"))
    assert lines[head].startswith(f"flagged groups (the outlier test rejects): {rejected.size}"
                                  " of 12")
    row = lines[head + 2].split()
    assert row[:2] == ["5", "5"]
    assert float(row[3]) == pytest.approx(z[5], rel=1e-4)
    if rejected.size > 1:
        assert lines[head + 3] == f"… and {rejected.size - 1} more"
    with pytest.raises(ValueError, match="confidence"):
        r.summary_text(confidence=1.5)
    with pytest.raises(TypeError, match="summary_text"):
        r.summary()                      # the statsmodels habit is pointed to the text

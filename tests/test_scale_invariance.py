"""A common factor k on every observation's σ (σ → kσ, k = 1e-20 … 1e20) changes only what it
must: the theoretical covariance by k², σ̂0 by 1/k, the variance-factor statistic σ̂0² by 1/k²
and the outlier statistics by 1/k. The estimate, the empirical (σ̂0²-scaled) covariance, the
redundancy numbers, the influences and the linearity check (the second-order bias in empirical
standard deviations) are those of k = 1 — the stopping rule of the Gauss–Helmert iteration and
the difference steps of the linearity check once compared steps with σ × clamp(σ̂0), and at
k = 1e±20 stopped early or reported a linearity value of 0 or none.

Independent of the code's own numbers: every k is compared with k = 1 through the exact
scaling laws above, which follow from Ω(x; kσ) = Ω(x; σ)/k²."""

import json
from pathlib import Path

import numpy as np
import pytest

from engine.covariance import build_covariance
from engine.expression_fit import fit_explicit
from engine.gauss_markov import adjust_linear
from engine.groups import Groups
from engine.models.base import fit_point_model
from engine.models.circle2d import Circle2D
from engine.models.ellipse2d import fit_ellipse
from engine.models.sphere3d import fit_sphere3d

SCALES = (1e-20, 1e-10, 1.0, 1e10, 1e20)
NIST = Path(__file__).parent / "data" / "nist"


def _points(kind: str) -> np.ndarray:
    rng = np.random.default_rng(17)
    if kind == "circle":               # an arc of 70°: a visible but acceptable bias
        t = np.linspace(0.2, 1.4, 20)
        P = np.c_[2.0 + 5.0 * np.cos(t), -1.0 + 5.0 * np.sin(t)]
        return P + 0.05 * rng.normal(size=P.shape)
    if kind == "ellipse":
        t = np.linspace(0.0, 4.0, 24)
        P = np.c_[5.0 * np.cos(t), 2.0 * np.sin(t)] @ np.array([[np.cos(0.4), np.sin(0.4)],
                                                                 [-np.sin(0.4), np.cos(0.4)]])
        return P + np.array([1.0, -2.0]) + 0.05 * rng.normal(size=P.shape)
    th = 1.0 * np.sqrt(rng.uniform(0, 1, 25))           # a sphere cap around +x
    ph = rng.uniform(0, 2 * np.pi, 25)
    u = np.c_[np.cos(th), np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph)]
    P = np.array([1.0, -2.0, 0.5]) + 4.0 * u
    return P + 0.02 * rng.normal(size=P.shape)


def _nist(name: str):
    d = json.loads((NIST / f"{name}.json").read_text())
    return d, {v: d[v] for v in d["variables"]}, np.asarray(d["y"], dtype=float)


def _fit(case: str, k: float):
    """The fit of ``case`` with every σ multiplied by k."""
    if case in ("circle", "ellipse", "sphere"):
        P = _points(case)
        n, d = P.shape
        sigma = k * {"circle": 0.05, "ellipse": 0.05, "sphere": 0.02}[case]
        if case == "circle":
            cov = build_covariance(n * d, Groups.uniform(n, d), sigma=sigma)
            return fit_point_model(Circle2D(), P, cov)
        return (fit_ellipse if case == "ellipse" else fit_sphere3d)(P, sigma=sigma)
    if case == "linear":
        rng = np.random.default_rng(5)
        t = np.linspace(0.0, 10.0, 15)
        A = np.c_[np.ones_like(t), t, t * t]
        return adjust_linear(A, A @ [1.0, -0.5, 0.02] + 0.1 * rng.normal(size=t.size),
                             sigma=0.1 * k)
    d, variables, y = _nist(case)
    return fit_explicit(d["model"], variables, y, d["start1"], sigma=k)


@pytest.fixture(scope="module")
def fits():
    return {}


def _cached(fits, case, k):
    if (case, k) not in fits:
        fits[case, k] = _fit(case, k)
    return fits[case, k]


@pytest.mark.parametrize("case, within", [
    ("circle", 1e-6), ("ellipse", 1e-6), ("sphere", 1e-6),     # Gauss–Helmert
    ("Misra1a", 1e-6), ("Thurber", 2e-6),                       # Levenberg–Marquardt
    ("linear", 1e-9),
])
@pytest.mark.parametrize("k", [k for k in SCALES if k != 1.0])
def test_a_common_scale_of_the_sigmas_changes_only_what_it_must(fits, case, within, k):
    ref, r = _cached(fits, case, 1.0), _cached(fits, case, k)
    assert r.convergence is None if case == "linear" else r.convergence.converged
    # the estimate: the same within a small fraction of its empirical standard deviation
    assert np.all(np.abs(r.values - ref.values) <= within * ref.std_empirical)
    # σ̂0 ∝ 1/k, the global test's statistic σ̂0² ∝ 1/k², the theoretical covariance ∝ k²
    vf, vf1 = r.variance_factor, ref.variance_factor
    assert np.sqrt(vf.estimate) * k == pytest.approx(np.sqrt(vf1.estimate), rel=1e-9)
    assert vf.test.statistic * k * k == pytest.approx(vf1.test.statistic, rel=1e-9)
    rtol = max(1e-6, 10 * within)        # the covariances move with the estimate
    np.testing.assert_allclose(r.covariance_theoretical / (k * k), ref.covariance_theoretical,
                               rtol=rtol, atol=1e-12 * np.abs(ref.covariance_theoretical).max())
    cov_e, cov_e1 = r.covariance_empirical, ref.covariance_empirical
    np.testing.assert_allclose(cov_e, cov_e1, rtol=rtol, atol=1e-12 * np.abs(cov_e1).max())
    # the self-diagnosis: redundancy numbers and influences as they are, statistics ∝ 1/k
    g, g1 = r.diagnostics, ref.diagnostics
    np.testing.assert_allclose(g.redundancy, g1.redundancy, rtol=rtol, atol=1e-12)
    np.testing.assert_allclose(g.sensitivity, g1.sensitivity, rtol=rtol, atol=1e-12)
    np.testing.assert_allclose(g.test_statistic * k, g1.test_statistic, rtol=rtol,
                               atol=10 * within)
    # the linearity check: the bias in empirical standard deviations, and its verdict
    lin, lin1 = r.summary.linearity, ref.summary.linearity
    assert lin1.value is not None
    assert lin.value == pytest.approx(lin1.value, rel=1e-6, abs=1e-12)
    assert lin.acceptable == lin1.acceptable


def test_the_cases_are_not_trivial(fits):
    """The comparisons above mean something: the non-linear cases have a linearity value
    well above rounding (the circle's arc one near the threshold) and noise (σ̂0 ≠ 0)."""
    for case in ("circle", "ellipse", "sphere", "Misra1a", "Thurber"):
        r = _cached(fits, case, 1.0)
        assert r.summary.linearity.value > 1e-3, case
        assert r.variance_factor.estimate > 1e-3, case
    assert _cached(fits, "linear", 1.0).summary.linearity.value == 0.0


@pytest.mark.parametrize("points", [slice(None), [0, 9, 19]], ids=["20 points", "3 points"])
def test_exact_data_end_at_rounding_for_every_scale_of_the_sigmas(points):
    """Noise-free points on a circle from a start off by ~0.5: σ̂0 is rounding, so the steps
    are measured against Ω's rounding level; the iteration ends at the true circle after the
    same number of steps for every k (also without redundancy, 3 points)."""
    t = np.linspace(0.2, 1.4, 20)
    P = np.c_[2.0 + 5.0 * np.cos(t), -1.0 + 5.0 * np.sin(t)][points]
    n = len(P)
    iterations = set()
    for k in SCALES:
        cov = build_covariance(2 * n, Groups.uniform(n, 2), sigma=0.01 * k)
        r = fit_point_model(Circle2D(), P, cov, start=[2.3, -0.6, 5.5])
        np.testing.assert_allclose(r.values, [2.0, -1.0, 5.0], rtol=0, atol=1e-12)
        iterations.add(r.convergence.iterations)
    assert len(iterations) == 1

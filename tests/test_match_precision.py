"""Monte Carlo calibration of least squares matching (seed 28.8.3: mean variance factor, the
empirical against the reported covariance, bias) and the precision potential (ch. 28.6)
against the achieved precision; a comparison with OpenCV's ECC on the same patches.

Setup: 21×21 patches of a band-limited texture (σ_f = 40 grey, 0.03–0.07 cycles/px) rendered
analytically, A = [[1.03, 0.02], [−0.03, 0.98]], t = (0.35, −0.45), contrast 1.1, brightness 5,
white noise σ_n = 1 in both patches (the seed's experiments: σ_f = 40, σ_n = 1), K = 150."""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np
import pytest
from scipy import stats

from engine.matching import patches as pt
from engine.matching.lsm import match
from engine.matching.precision import precision_potential
from engine.monte_carlo import bias_test, covariance_lr_test, mean_variance_factor_test
from tests.test_lsm import A_TRUE, T_TRUE, pair, render, texture

K = 150
SIGMA = 1.0
TRUTH = np.r_[A_TRUE.T.ravel(), T_TRUE, 1.1, 5.0]


@cache
def monte_carlo(mode: str, parameters: str = "affine", aware: bool = True,
                interpolation: str = "bicubic", sigma: float = SIGMA, samples: int = K):
    g1, g2 = pair()
    rng = np.random.default_rng(11)
    vals, covs, vfs, reds = [], [], [], []
    A0 = A_TRUE if parameters == "shift" else None
    for _ in range(samples):
        r = match(g1 + rng.normal(0, sigma, g1.shape), g2 + rng.normal(0, sigma, g2.shape),
                  mode=mode, parameters=parameters, sigma_n=(sigma, sigma),
                  interpolation=interpolation, interpolation_aware=aware, approximate_A=A0)
        vals.append(r.values)
        covs.append(r.covariance_theoretical)
        vfs.append(r.variance_factor)
        reds.append(r.redundancy_effective)
    return np.array(vals), np.array(covs), np.array(vfs), np.array(reds)


def _ratio_bounds(alpha=0.001):
    """Two-sided bounds of s²/σ² for K samples: χ²_{K−1}/(K−1)."""
    return (stats.chi2.ppf(alpha / 2, K - 1) / (K - 1), stats.chi2.isf(alpha / 2, K - 1) / (K - 1))


@pytest.mark.parametrize("mode, sigma", [("asymmetric", 1.0), ("symmetric", 1.0),
                                         ("symmetric", 2.0)])
def test_monte_carlo_covariance_variance_factor_and_bias(mode, sigma):
    X, C, vf, red = monte_carlo(mode, sigma=sigma)
    Sigma = C.mean(axis=0)
    lo, hi = _ratio_bounds()
    ratio = np.var(X, axis=0, ddof=1) / np.diag(Sigma)
    assert np.all((lo < ratio) & (ratio < hi)), ratio            # per parameter, χ² bounds
    assert covariance_lr_test(X, Sigma).p_value > 0.001          # whole matrix (28.147)
    mv = mean_variance_factor_test(vf, round(red.mean()))  # (28.143)
    assert mv.p_value > 0.001, mv.detail
    assert abs(vf.mean() - 1) < 0.02
    # bias: below a quarter of a standard deviation for every parameter (the cubic
    # interpolation error of the texture alone gives up to 0.1 σ)
    z = (X.mean(axis=0) - TRUTH) / np.sqrt(np.diag(Sigma))
    assert np.all(np.abs(z) < 0.25), z
    assert bias_test(X, TRUTH, Sigma).statistic < stats.chi2.isf(1e-6, TRUTH.size)


def test_without_interpolation_aware_variances_the_variance_factor_is_biased_low():
    """Plain σ² weights: E(σ̂0²) ≈ mean over pixels of (σ₂² q²_i + σ₁²)/(σ₁² + σ₂²) with the
    corrected q² of (28.102), here evaluated independently at the true positions T(x_i); with
    the interpolation-aware weights the mean is 1."""
    _, _, vf_aware, _ = monte_carlo("asymmetric", "shift", samples=40)
    _, _, vf_naive, _ = monte_carlo("asymmetric", "shift", aware=False, samples=40)
    g1, _ = pair()
    X = pt.grid(g1.shape)
    P2 = X @ A_TRUE.T + T_TRUE + (np.array(g1.shape[::-1]) - 1) / 2
    inside = pt.inside(g1.shape, X @ A_TRUE.T + T_TRUE, "bicubic")
    r = P2[inside] - np.floor(P2[inside])
    q2c = lambda r: 0.5 * (2 - 9 * r**2 + 8 * r**3 + 21 * r**4 - 30 * r**5 + 10 * r**6)  # noqa: E731
    q2 = q2c(r[:, 0]) * q2c(r[:, 1])
    expected = np.mean((q2 + 1.0) / 2.0)
    assert vf_naive.mean() == pytest.approx(expected, abs=0.02)
    assert vf_naive.mean() < 0.9 < 0.98 < vf_aware.mean()


def test_bilinear_and_symmetric_naive_variance_factor():
    """Symmetric matching interpolates both patches: without the q² weights σ̂0² ≈ E(q²)."""
    _, _, vf, _ = monte_carlo("symmetric", "shift", aware=False, interpolation="bilinear",
                              samples=40)
    _, _, vf_aware, _ = monte_carlo("symmetric", "shift", aware=True, interpolation="bilinear",
                                    samples=40)
    assert vf.mean() < 0.75
    assert abs(vf_aware.mean() - 1) < 0.03


@pytest.mark.parametrize("mode", ["asymmetric", "symmetric"])
def test_precision_potential_predicts_the_achieved_precision(mode):
    """The prediction from patch 1 alone (noisy, σ_n given) against the Monte Carlo standard
    deviations of the estimates (K = 150: a ratio of standard deviations scatters by ≈ 6 %):
    within 20 % for the geometric parameters, 30 % for contrast and brightness (the window of
    a real match depends on the sign of the sub-pixel shift)."""
    X, _, _, _ = monte_carlo(mode, sigma=SIGMA)   # (the same cached run as above)
    g1, _ = pair()
    rng = np.random.default_rng(3)
    pred = precision_potential(g1 + rng.normal(0, SIGMA, g1.shape), parameters="affine",
                               sigma_n=SIGMA, mode=mode)
    achieved = X.std(axis=0, ddof=1)
    ratio = achieved / pred.std
    assert np.all(np.abs(ratio[:6] - 1) < 0.20), ratio
    assert np.all(np.abs(ratio[6:] - 1) < 0.30), ratio


def test_precision_potential_dense_oracle_and_closed_form():
    """Σ = (σ₁² + σ₂²)(AᵀA − E_noise)⁻¹ against an explicit loop; the closed form (28.79) for
    K = 21, κ = 0.2 gives the seed's 0.009524 px and 0.001573 (exact K²−1 form)."""
    g = render(texture(2), (15, 15))
    r = precision_potential(g, parameters="affine", radiometric=False, sigma_n=0.5,
                            second_patch_noise=0.0, bias_corrected=False, whole_patch=True)
    gy, gx = np.gradient(g)
    rows = []
    for i in range(15):
        for j in range(15):
            x, y = j - 7.0, i - 7.0
            rows.append([x * gx[i, j], x * gy[i, j], y * gx[i, j], y * gy[i, j], gx[i, j],
                         gy[i, j]])
    A = np.array(rows)
    np.testing.assert_allclose(r.covariance, 0.25 * np.linalg.inv(A.T @ A), rtol=1e-10)
    # closed form from a patch whose gradient std is known: a ramp-free random field is not
    # needed — the formula is checked with its own inputs
    kappa, kk = 0.2, 21.0
    assert kappa / kk == pytest.approx(0.009524, abs=5e-7)
    assert np.sqrt(12 / (kk**2 * (kk**2 - 1))) * kappa == pytest.approx(0.001573, abs=5e-7)
    c = r.closed_form
    assert c["std_shift"] == pytest.approx(c["kappa"] / 15.0)


def test_monte_carlo_of_the_precision_shift_only_template_noise_free():
    """Template matching (patch 1 exact, patch 2 noisy): σ = σ_n (Σ∇g∇gᵀ)^{-1/2}."""
    f = texture(1)
    g1 = render(f, (21, 21))
    g2 = render(f, (21, 21), np.eye(2), np.array([0.5, -0.5]))
    rng = np.random.default_rng(4)
    est = np.array([match(g1, g2 + rng.normal(0, 2.0, g2.shape), mode="asymmetric",
                          parameters="shift", radiometric=False, sigma_n=(0.0, 2.0)).values
                    for _ in range(K)])
    pred = precision_potential(g1, parameters="shift", radiometric=False, sigma_n=0.0,
                               second_patch_noise=2.0, mode="asymmetric")
    np.testing.assert_allclose(est.std(axis=0, ddof=1) / pred.std, 1.0, atol=0.15)


def _ecc(template, image):
    """cv2.findTransformECC (affine): image(W(x)) ≈ template(x) in array coordinates
    (col, row) from pixel [0][0]; converted to our centred T(x) = A x + t."""
    warp = np.eye(2, 3, dtype=np.float32)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 500, 1e-10)
    rho, warp = cv2.findTransformECC(template.astype(np.float32), image.astype(np.float32),
                                     warp, cv2.MOTION_AFFINE, crit, None, 1)
    c = (np.array(template.shape[::-1]) - 1) / 2
    A = warp[:, :2].astype(float)
    return A, warp[:, 2].astype(float) + A @ c - c, rho


def test_opencv_ecc_agrees_but_gives_no_covariance():
    """ECC (photometrically invariant, bilinear) on the same 41×41 patches: the estimates agree
    to ≈ 0.1 px and 0.003 in A; noise-free, ours is at the truth (< 1e-3 px) while ECC is off by
    up to ≈ 0.1 px; ECC returns only the warp and a correlation, no covariance."""
    g1, g2 = pair(shape=(41, 41))
    A, t, rho = _ecc(g1, g2)
    ours = match(g1, g2, mode="asymmetric", parameters="affine", sigma_n=(1e-3, 1e-3))
    assert np.abs(ours.t - T_TRUE).max() < 1e-3
    assert np.abs(t - T_TRUE).max() < 0.15 and np.abs(A - A_TRUE).max() < 0.005
    rng = np.random.default_rng(8)
    n1 = g1 + rng.normal(0, SIGMA, g1.shape)
    n2 = g2 + rng.normal(0, SIGMA, g2.shape)
    A, t, rho = _ecc(n1, n2)
    ours = match(n1, n2, mode="asymmetric", parameters="affine", sigma_n=(SIGMA, SIGMA))
    assert np.abs(t - ours.t).max() < 0.15 and np.abs(A - ours.A).max() < 0.005
    assert rho > 0.95

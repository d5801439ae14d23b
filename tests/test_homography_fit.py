"""The fixed-source homography fit (engine/models/homography_fit.py): the same result as the
general Gauss–Helmert fit it replaces (estimate, both covariances, fitted values, every
diagnostic, the iteration history; the second-order bias to its finite-difference rounding),
its covariance against a first-order propagation computed here by differentiating the whole
estimator, its compiled kernels against independent computations, and the hand-over to the
general fit where the fast path does not apply."""

import numpy as np
import pytest

from engine.covariance import build_covariance
from engine.groups import Groups
from engine.manifolds import tangent_basis
from engine.models import homography_kernels as kernels
from engine.models.transform2d import Homography2D
from engine.models.transforms_common import fit_transform
from engine.result import TestOptions

H = np.array([[0.9, 0.05, 12.0], [-0.04, 1.1, -7.0], [2e-4, -1e-4, 1.0]])


def pairs(n, seed, sigma=0.5, outlier=False):
    rng = np.random.default_rng(seed)
    P = rng.uniform(0, 600, (n, 2))
    W = np.c_[P, np.ones(n)] @ H.T
    Q = W[:, :2] / W[:, 2:] + rng.normal(0, sigma, (n, 2))
    if outlier:
        Q[3] += 8 * sigma
    return P, Q


def iso(n, sigma):
    return build_covariance(2 * n, Groups.uniform(n, 2), sigma=sigma)


def anisotropic(n, seed):
    B = np.random.default_rng(seed).normal(size=(n, 2, 2)) * 0.3
    return build_covariance(2 * n, Groups.uniform(n, 2),
                            blocks=list(B @ np.swapaxes(B, 1, 2) + 0.1 * np.eye(2)))


class General(Homography2D):
    """The homography without its fixed-source path: the general Gauss–Helmert fit."""

    def fit_fixed_source(self, *args, **kwargs):
        return None


def close(a, b, rtol=1e-12):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    assert np.array_equal(np.isfinite(a), np.isfinite(b))
    f = np.isfinite(a)
    if f.any():
        scale = max(float(np.max(np.abs(a[f]))), 1e-300)
        assert np.max(np.abs(a[f] - b[f])) <= rtol * scale


CASES = {
    "isotropic, 50 pairs": (pairs(50, 24), lambda n: iso(n, 0.5), {}),
    "anisotropic blocks, 25 pairs": (pairs(25, 9), lambda n: anisotropic(n, 9), {}),
    "parameters of interest, 10 pairs": (pairs(10, 3), lambda n: iso(n, 0.5),
                                         {"parameters_of_interest": ["h13", "h23"]}),
    "an outlier and other levels, 30 pairs": (
        pairs(30, 5, outlier=True), lambda n: iso(n, 0.5),
        {"options": TestOptions(alpha=0.01, beta0=0.9)}),
    "large noise, 60 pairs": (pairs(60, 8, sigma=5.0), lambda n: iso(n, 5.0), {}),
}


@pytest.mark.parametrize("case", CASES)
def test_the_fixed_source_fit_is_the_general_gauss_helmert_fit(case):
    (P, Q), cov, kw = CASES[case]
    n = len(P)
    fast = fit_transform(Homography2D(), P, Q, None, cov(n), transfer=P[:3], **kw)
    ref = fit_transform(General(), P, Q, None, cov(n), transfer=P[:3], **kw)
    assert fast.convergence.method == ref.convergence.method == "gauss-helmert"
    assert [h["step_length"] for h in fast.convergence.history] == \
        [h["step_length"] for h in ref.convergence.history]
    for key in ("omega", "max_step_over_sigma"):
        close([h[key] for h in fast.convergence.history[:-1]],
              [h[key] for h in ref.convergence.history[:-1]], 1e-9)
    for name in ("values", "covariance_theoretical", "covariance_empirical", "fitted",
                 "residuals"):
        close(getattr(fast, name), getattr(ref, name))
    for name in ("residual", "redundancy", "redundancy_min", "test_statistic", "chi2",
                 "p_value", "estimated_error", "mdb", "sensitivity", "outlier", "available",
                 "influence"):
        close(getattr(fast.diagnostics, name), getattr(ref.diagnostics, name))
    if "parameters_of_interest" in kw:
        close(fast.diagnostics.sensitivity_of_interest, ref.diagnostics.sensitivity_of_interest)
    vf, vr = fast.variance_factor, ref.variance_factor
    close([vf.estimate, vf.omega, vf.test.p_value], [vr.estimate, vr.omega, vr.test.p_value])
    assert vf.redundancy == vr.redundancy == 2 * n - 8
    assert fast.summary.verdict == ref.summary.verdict
    assert fast.summary.messages == ref.summary.messages
    assert fast.summary.max_test_statistic.at == ref.summary.max_test_statistic.at
    # the second-order bias: central differences of the same Jacobians, whose rounding
    # (ε / step, steps of 1e-3 σ) limits both to about 1e-9
    assert fast.summary.linearity.value == pytest.approx(ref.summary.linearity.value, rel=1e-7)
    geo, geo_ref = fast.geometry.blocks, ref.geometry.blocks
    close(geo["transfer"].covariance, geo_ref["transfer"].covariance)
    close(geo["homography_h33"]["matrix"].value, geo_ref["homography_h33"]["matrix"].value)


def test_few_pairs_and_zero_redundancy_agree_with_the_general_fit():
    for n, seed in ((5, 2), (4, 1)):
        P, Q = pairs(n, seed)
        fast = fit_transform(Homography2D(), P, Q, None, iso(n, 0.5))
        ref = fit_transform(General(), P, Q, None, iso(n, 0.5))
        close(fast.values, ref.values)
        close(fast.covariance_theoretical, ref.covariance_theoretical, 1e-11)
        assert fast.convergence.iterations == ref.convergence.iterations
        assert fast.summary.verdict == ref.summary.verdict
        if n == 5:       # redundancy 2, a group of redundancy ~2e-4: conditioning-limited
            close(fast.diagnostics.redundancy_min, ref.diagnostics.redundancy_min, 1e-13)
            close(fast.diagnostics.mdb, ref.diagnostics.mdb, 1e-10)
        else:
            assert fast.variance_factor.estimate is None
            assert not fast.diagnostics.available.any()


def _reported_h(P, Q, cov):
    return fit_transform(Homography2D(), P, Q, None, cov).values


def test_the_covariance_is_the_first_order_propagation_of_the_target_noise():
    """At noise-free targets ĥ(t) is differentiable with ∂ĥ/∂t = N⁻¹Aᵀ W; its derivative by
    central differences of the whole fit, propagated as J Σ_t Jᵀ, is the reported Σ_ĥĥ."""
    rng = np.random.default_rng(11)
    n = 12
    P = rng.uniform(0, 600, (n, 2))
    W = np.c_[P, np.ones(n)] @ H.T
    Q = W[:, :2] / W[:, 2:]
    sig = rng.uniform(0.3, 1.0, 2 * n)
    cov = build_covariance(2 * n, Groups.uniform(n, 2), sigmas=sig)
    r = fit_transform(Homography2D(), P, Q, None, cov)
    J = np.empty((9, 2 * n))
    for k in range(2 * n):
        step = 1e-4 * sig[k]
        hi, lo = Q.copy(), Q.copy()
        hi.flat[k] += step
        lo.flat[k] -= step
        J[:, k] = (_reported_h(P, hi, cov) - _reported_h(P, lo, cov)) / (2 * step)
    C = J @ np.diag(sig ** 2) @ J.T
    np.testing.assert_allclose(r.covariance_theoretical, C, rtol=1e-6,
                               atol=1e-7 * np.abs(C).max())
    np.testing.assert_allclose(C @ r.values, 0.0, atol=1e-7 * np.abs(C).max())


def test_the_kernels_against_independent_computations():
    rng = np.random.default_rng(5)
    x = rng.normal(size=9)
    x /= np.linalg.norm(x)
    np.testing.assert_allclose(kernels.tangent_basis(x), tangent_basis(x), atol=1e-15)
    n, s2 = 7, 0.8
    Ph = np.c_[rng.normal(size=(n, 2)), np.ones(n)]
    Tc = rng.normal(size=(n, 2))
    a, b = rng.uniform(0.5, 2, n), rng.uniform(-0.3, 0.3, n)
    L = np.zeros((n, 2, 2))
    L[:, 0, 0], L[:, 1, 0], L[:, 1, 1] = a, b, rng.uniform(0.5, 2, n)
    J = tangent_basis(x)
    c, A = np.empty((n, 2)), np.empty((n, 2, 8))
    Xw, cw = np.empty((2 * n, 8)), np.empty(2 * n)
    l00, l10, l11 = (L[:, i, j].copy() for i, j in ((0, 0), (1, 0), (1, 1)))   # contiguous
    kernels.linearise(Ph, Tc, x, J, s2, l00, l10, l11, c, A, Xw, cw)

    def T(h):                                       # π(H p̃)/s₂, written out here
        Wv = Ph @ h.reshape(3, 3).T
        return Wv[:, :2] / Wv[:, 2:] / s2

    np.testing.assert_allclose(c, Tc - T(x), rtol=1e-14)
    for m in range(8):                              # A = ∂T/∂δ along the tangent basis
        e = 1e-6 * J[:, m]
        fd = (T((x + e) / np.linalg.norm(x + e)) - T((x - e) / np.linalg.norm(x - e))) / 2e-6
        np.testing.assert_allclose(A[:, :, m], fd, rtol=1e-6, atol=1e-8 * np.abs(A).max())
    np.testing.assert_allclose(Xw.reshape(n, 2, 8), np.linalg.solve(L, A), rtol=1e-13)
    np.testing.assert_allclose(cw.reshape(n, 2), np.linalg.solve(L, c[..., None])[..., 0],
                               rtol=1e-13)
    # the Gauss–Newton step: least squares and diag N⁻¹
    dx, var = np.empty(8), np.empty(8)
    assert kernels.gauss_newton_step(Xw, cw, dx, var) < 1e8
    np.testing.assert_allclose(dx, np.linalg.lstsq(Xw, cw, rcond=None)[0], rtol=1e-10)
    np.testing.assert_allclose(var, np.diag(np.linalg.inv(Xw.T @ Xw)), rtol=1e-10)
    Xw[:, 3] = 0.0
    assert kernels.gauss_newton_step(Xw, cw, dx, var) == np.inf
    # Ω* at x
    w = np.linalg.inv(L @ np.swapaxes(L, 1, 2))
    out = np.empty((n, 2))
    omega = kernels.merit(Ph, Tc, x, s2, *(w[:, i, j].copy() for i, j in ((0, 0), (0, 1), (1, 1))),
                          out)
    assert omega == pytest.approx(float(np.einsum("ia,iab,ib->", c, w, c)), rel=1e-13)


def test_the_general_fit_takes_over_where_the_fast_path_leaves(monkeypatch):
    P, Q = pairs(20, 4)
    ref = fit_transform(General(), P, Q, None, iso(20, 0.5))
    monkeypatch.setattr(kernels, "gauss_newton_step", lambda *a: np.inf)   # "rank defect"
    r = fit_transform(Homography2D(), P, Q, None, iso(20, 0.5))
    np.testing.assert_array_equal(r.values, ref.values)
    np.testing.assert_array_equal(r.diagnostics.mdb, ref.diagnostics.mdb)
    assert r.summary.linearity.value == ref.summary.linearity.value


@pytest.mark.parametrize("k", [1e-20, 1e-10, 1e10, 1e20])
def test_a_common_scale_of_the_sigmas_changes_only_what_it_must(k, monkeypatch):
    """The fixed-source path keeps the general iteration's invariance to a common scale k of
    the σs (empirical σ in the stopping rule and the linearity steps): the same estimate and
    iterations, empirical covariance and linearity value; theoretical covariance × k²; and it
    is still the general fit at every k."""
    from engine.models import homography_fit
    taken = []
    monkeypatch.setattr(homography_fit, "_result",
                        lambda *a, _r=homography_fit._result: taken.append(1) or _r(*a))
    P, Q = pairs(40, 11)
    one = fit_transform(Homography2D(), P, Q, None, iso(40, 0.5))
    fast = fit_transform(Homography2D(), P, Q, None, iso(40, 0.5 * k))
    ref = fit_transform(General(), P, Q, None, iso(40, 0.5 * k))
    std = np.sqrt(np.diag(one.covariance_empirical))
    assert np.max(np.abs(fast.values - one.values) / std) < 1e-9
    assert fast.convergence.iterations == one.convergence.iterations
    close(fast.covariance_empirical, one.covariance_empirical, 1e-8)
    close(fast.covariance_theoretical, one.covariance_theoretical * k * k, 1e-8)
    assert fast.summary.linearity.value == pytest.approx(one.summary.linearity.value, rel=1e-6)
    assert np.max(np.abs(fast.values - ref.values) / std) < 1e-9
    assert [h["step_length"] for h in fast.convergence.history] == \
        [h["step_length"] for h in ref.convergence.history]
    assert len(taken) == 2                # both fits of Homography2D took the fixed-source path

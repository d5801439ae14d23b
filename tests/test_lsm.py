"""Least squares matching (engine.matching): interpolation and its noise (seed ch. 27.7 with
the errata), parameter recovery, symmetry, the noise estimate, refusals.

Synthetic patches are rendered analytically from a band-limited texture (a sum of sinusoids)
at the transformed coordinates — never by resampling a grid with the code under test."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate, ndimage

from engine.errors import DegenerateConfiguration, InvalidInput, NotConverged, RankDeficient
from engine.matching import patches as pt
from engine.matching.lsm import affine_from_keypoints, full_parameters, match

A_TRUE = np.array([[1.03, 0.02], [-0.03, 0.98]])
T_TRUE = np.array([0.35, -0.45])


def texture(seed: int = 1, n: int = 30, fmin: float = 0.03, fmax: float = 0.07,
            mean: float = 128.0, sd: float = 40.0):
    """f(x, y) = mean + Σ a cos(2π(u x + v y) + φ), |(u, v)| ∈ [fmin, fmax] cycles/px."""
    rng = np.random.default_rng(seed)
    r, a = rng.uniform(fmin, fmax, n), rng.uniform(0, np.pi, n)
    freq = np.column_stack([r * np.cos(a), r * np.sin(a)])
    phase = rng.uniform(0, 2 * np.pi, n)
    amp = sd * np.sqrt(2.0 / n)

    def f(x, y):
        x, y = np.asarray(x, float)[..., None], np.asarray(y, float)[..., None]
        return mean + amp * np.cos(2 * np.pi * (x * freq[:, 0] + y * freq[:, 1])
                                   + phase).sum(-1)
    return f


def render(f, shape, A=None, t=None, contrast=1.0, brightness=0.0):
    """The patch whose pixel at patch coordinates z shows contrast·f(T⁻¹ z) + brightness,
    T(x) = A x + t (x = col − (W−1)/2, y = row − (H−1)/2); default identity."""
    A = np.eye(2) if A is None else A
    t = np.zeros(2) if t is None else t
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    Z = np.stack([xx - (w - 1) / 2, yy - (h - 1) / 2], -1)
    X = (Z - t) @ np.linalg.inv(A).T
    return contrast * f(X[..., 0], X[..., 1]) + brightness


def pair(shape=(21, 21), A=A_TRUE, t=T_TRUE, contrast=1.1, brightness=5.0, seed=1):
    f = texture(seed)
    return render(f, shape), render(f, shape, A, t, contrast, brightness)


# -- interpolation ----------------------------------------------------------------------------

def test_bicubic_weights_are_the_seed_weights_and_reproduce_quadratics():
    r = np.array([0.0, 0.25, 0.5, 0.8])
    off, w, dw = pt.kernel_1d(r, "bicubic")
    # seed l.15021–15028 (= (28.97)–(28.100))
    ref = 0.5 * np.column_stack([-r + 2 * r**2 - r**3, 2 - 5 * r**2 + 3 * r**3,
                                 r + 4 * r**2 - 3 * r**3, -r**2 + r**3])
    np.testing.assert_allclose(w, ref, atol=1e-15)
    for p in (lambda x: 1 + 0 * x, lambda x: x, lambda x: x * x):   # Keys: exact to degree 2
        np.testing.assert_allclose(w @ p(off.astype(float)), p(r), atol=1e-12)
    # derivative weights = d/dr of the weights (finite differences)
    h = 1e-6
    _, wp, _ = pt.kernel_1d(r + h, "bicubic")
    _, wm, _ = pt.kernel_1d(r - h, "bicubic")
    np.testing.assert_allclose(dw, (wp - wm) / (2 * h), atol=1e-8)


def test_bilinear_sampling_equals_scipy_and_gradient_is_its_derivative():
    g = texture(3)(*np.meshgrid(np.arange(12) - 5.5, np.arange(10) - 4.5))
    pts = np.array([[0.3, -1.7], [2.25, 0.5], [-3.9, 3.1]])
    cx, cy = pt.centre(g.shape)
    for kind, order in (("bilinear", 1),):
        s = pt.sample(g, pts, kind)
        ref = ndimage.map_coordinates(g, [pts[:, 1] + cy, pts[:, 0] + cx], order=order)
        np.testing.assert_allclose(s.value, ref, atol=1e-10)
    s = pt.sample(g, pts, "bicubic")
    h = 1e-6
    for a in (0, 1):
        e = np.zeros(2)
        e[a] = h
        fd = (pt.sample(g, pts + e, "bicubic").value
              - pt.sample(g, pts - e, "bicubic").value) / (2 * h)
        np.testing.assert_allclose(s.gradient[:, a], fd, atol=1e-5)
        fdq = (pt.sample(g, pts + e, "bicubic").q2 - pt.sample(g, pts - e, "bicubic").q2) / (2 * h)
        np.testing.assert_allclose(s.q2_gradient[:, a], fdq, atol=1e-6)


def test_noise_factor_q2_corrected_errata():
    """q²_cubic(r) = ½[2 − 9r² + 8r³ + 21r⁴ − 30r⁵ + 10r⁶] (28.102; (27.248) prints 1 for the
    constant): q²(½) = 41/64, mean 57/70, range [41/64, 1] (not [9/64, ½]); bilinear mean 2/3,
    2-D 4/9; bicubic 2-D mean (57/70)² (printed 57²/70)."""
    def q2_1d(r, kind):
        _, w, _ = pt.kernel_1d(np.atleast_1d(r), kind)
        return float((w * w).sum())

    q2c = lambda r: 0.5 * (2 - 9 * r**2 + 8 * r**3 + 21 * r**4 - 30 * r**5 + 10 * r**6)  # noqa: E731
    for r in (0.0, 0.1, 0.37, 0.5, 0.9):
        assert q2_1d(r, "bicubic") == pytest.approx(q2c(r), abs=1e-14)
    assert q2_1d(0.5, "bicubic") == pytest.approx(41 / 64, abs=1e-15)
    mean_c = integrate.quad(lambda r: q2_1d(r, "bicubic"), 0, 1)[0]
    mean_l = integrate.quad(lambda r: q2_1d(r, "bilinear"), 0, 1)[0]
    assert mean_c == pytest.approx(57 / 70, abs=1e-10)
    assert mean_l == pytest.approx(2 / 3, abs=1e-10)
    grid = np.linspace(0, 1, 201)[:-1]
    assert min(q2_1d(r, "bicubic") for r in grid) == pytest.approx(41 / 64, abs=1e-12)
    # 2-D: the product of the 1-D factors
    # odd size: the origin is on a pixel
    s = pt.sample(np.zeros((9, 9)), np.array([[0.5, 0.5], [0.25, 0.0]]), "bicubic")
    np.testing.assert_allclose(s.q2, [(41 / 64) ** 2, q2c(0.25)], atol=1e-14)


def test_interpolated_noise_variance_and_correlation_monte_carlo():
    """White noise interpolated at r: variance q²σ² and, for bilinear, neighbour correlation
    ρ = r(1−r)/(1−2r+2r²) (27.223) — the correlations the covariance keeps."""
    rng = np.random.default_rng(5)
    n = rng.normal(0, 2.0, (4000, 6, 6))
    for kind, r in (("bilinear", 0.3), ("bicubic", 0.5), ("bicubic", 0.2)):
        pts = np.array([[r - 0.5, 0.0 - 0.5], [r + 0.5, 0.0 - 0.5]])  # neighbours along x
        s = pt.sample(np.zeros((6, 6)), pts, kind)
        vals = np.einsum("ks,nks->nk", s.weights, n.reshape(4000, -1)[:, s.index])
        var = vals.var(axis=0) / 4.0
        np.testing.assert_allclose(var, s.q2, rtol=0.08)
        if kind == "bilinear":
            rho = np.corrcoef(vals.T)[0, 1]
            assert rho == pytest.approx(r * (1 - r) / (1 - 2 * r + 2 * r * r), abs=0.05)


# -- transformations --------------------------------------------------------------------------

def test_affine_from_keypoints():
    A = affine_from_keypoints(2.0, 0.1, 3.0, 0.6)
    c, s = np.cos(0.5), np.sin(0.5)
    np.testing.assert_allclose(A, 1.5 * np.array([[c, -s], [s, c]]), atol=1e-15)
    with pytest.raises(InvalidInput):
        affine_from_keypoints(0.0, 0.0, 1.0, 0.0)


@pytest.mark.parametrize("kind", ["shift", "shift_scale", "affine"])
def test_full_parameters_jacobian_finite_differences(kind):
    """Seed (28.26)–(28.28): ψ(θ) for A = M², t = (M + I)c, scale = σ², a = s², b = τ(1+s)."""
    M0 = np.array([[1.01, 0.03], [-0.02, 0.97]])
    theta = {"shift": [0.3, -0.2], "shift_scale": [0.3, -0.2, 1.04],
             "affine": [1.05, 0.03, -0.04, 0.97, 0.3, -0.2]}[kind] + [1.1, 5.0]
    theta = np.array(theta)
    psi, J = full_parameters(kind, True, theta, M0)
    h = 1e-6
    for k in range(theta.size):
        e = np.zeros(theta.size)
        e[k] = h
        fd = (full_parameters(kind, True, theta + e, M0)[0]
              - full_parameters(kind, True, theta - e, M0)[0]) / (2 * h)
        np.testing.assert_allclose(J[:, k], fd, atol=1e-8)
    if kind == "affine":   # seed §10 test vector 8 (28.26)
        np.testing.assert_allclose(psi, [1.1013, 0.0606, -0.0808, 0.9397, 0.623, -0.385, 1.21,
                                         10.5], atol=1e-12)


# -- recovery ---------------------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["asymmetric", "symmetric"])
def test_noise_free_recovery(mode):
    """Exact data (σ stated tiny): shift to 1/100 px, affine entries to 1e-3 (the residual
    error is the cubic interpolation error of the texture)."""
    g1, g2 = pair()
    r = match(g1, g2, mode=mode, parameters="affine", sigma_n=(1e-3, 1e-3))
    np.testing.assert_allclose(r.A, A_TRUE, atol=1e-3)
    np.testing.assert_allclose(r.t, T_TRUE, atol=0.01)
    assert r.contrast == pytest.approx(1.1, abs=2e-3)
    assert r.brightness == pytest.approx(5.0, abs=0.3)
    # shift only (A known) and shift + scale
    g1, g2 = pair(A=1.04 * np.eye(2))
    r = match(g1, g2, mode=mode, parameters="shift_scale", sigma_n=(1e-3, 1e-3))
    np.testing.assert_allclose(r.t, T_TRUE, atol=0.01)
    assert r.values[2] == pytest.approx(1.04, abs=1e-3)
    g1, g2 = pair(A=np.eye(2), t=np.array([1.7, -2.2]), contrast=1.0, brightness=0.0)
    r = match(g1, g2, mode=mode, parameters="shift", radiometric=False,
              sigma_n=(1e-3, 1e-3), approximate_t=[1.0, -1.0])
    np.testing.assert_allclose(r.t, [1.7, -2.2], atol=0.005)
    assert r.history[0]["values"][:2] != pytest.approx(r.values[:2])  # it did iterate


def test_patches_of_different_size_in_asymmetric_mode():
    f = texture(1)
    g1 = render(f, (15, 15))
    g2 = render(f, (25, 27), A_TRUE, T_TRUE, 1.1, 5.0)
    r = match(g1, g2, mode="asymmetric", parameters="affine", sigma_n=(1e-3, 1e-3))
    np.testing.assert_allclose(r.t, T_TRUE, atol=0.01)
    with pytest.raises(InvalidInput) as e:
        match(g1, g2, mode="symmetric", sigma_n=(1.0, 1.0))
    assert e.value.path == ("patch2",)


def test_swapping_the_patches_inverts_the_symmetric_result():
    rng = np.random.default_rng(2)
    g1, g2 = pair()
    g1 = g1 + rng.normal(0, 2, g1.shape)
    g2 = g2 + rng.normal(0, 2, g2.shape)
    kw = dict(mode="symmetric", parameters="affine", sigma_n=(2.0, 2.0), stop_ratio=1e-7)
    r12 = match(g1, g2, **kw)
    r21 = match(g2, g1, **kw)
    Ai = np.linalg.inv(r12.A)
    np.testing.assert_allclose(r21.A, Ai, atol=1e-6)
    np.testing.assert_allclose(r21.t, -Ai @ r12.t, atol=1e-6)
    assert r21.contrast == pytest.approx(1 / r12.contrast, abs=1e-6)
    assert r21.brightness == pytest.approx(-r12.brightness / r12.contrast, abs=1e-5)
    assert r21.variance_factor == pytest.approx(r12.variance_factor, rel=1e-6)
    assert r21.n_observations == r12.n_observations
    # and the asymmetric result is close (same data), but not the exact inverse
    a12 = match(g1, g2, **{**kw, "mode": "asymmetric"})
    np.testing.assert_allclose(a12.t, r12.t, atol=4 * np.sqrt(np.diag(
        r12.point_covariance_theoretical)).max())


# -- noise estimate ---------------------------------------------------------------------------

@pytest.mark.parametrize("sigma", [0.5, 2.0, 5.0])
def test_noise_estimate_within_ten_percent(sigma):
    """Textured patches (σ_f = 40): 61×61 within 10 % every time (20 draws), 41×41 within 3 %
    on average (single 41×41 estimates scatter by ≈ 4 %: the high-pass responses overlap)."""
    f = texture(4)
    rng = np.random.default_rng(int(sigma * 10))
    for shape, each, mean in (((61, 61), 0.10, 0.03), ((41, 41), 0.15, 0.03)):
        clean = render(f, shape)
        est = np.array([pt.estimate_noise(clean + rng.normal(0, sigma, shape)).sigma
                        for _ in range(20)]) / sigma
        assert np.max(np.abs(est - 1)) < each
        assert abs(np.mean(est) - 1) < mean


def test_noise_estimate_in_match_is_reported():
    rng = np.random.default_rng(9)
    g1, g2 = pair(shape=(31, 31))
    r = match(g1 + rng.normal(0, 2, g1.shape), g2 + rng.normal(0, 2, g2.shape),
              mode="symmetric", parameters="affine")
    for info in r.noise:
        assert info["estimated"] and "residuals" in info["method"]
        assert info["sigma"] == pytest.approx(2.0, rel=0.15)
        assert info["relative_std"] == pytest.approx(1 / np.sqrt(2 * r.redundancy_effective))
        single = info["single_patch_estimate"]
        assert "Immerkaer" in single["method"] and single["start"] > 0
    assert r.variance_factor == pytest.approx(1.0, abs=0.02)     # by construction


# -- refusals ---------------------------------------------------------------------------------

def test_constant_patch_is_rank_deficient():
    g = np.full((15, 15), 100.0)
    with pytest.raises(RankDeficient) as e:
        match(g, g, sigma_n=(1.0, 1.0))
    assert "constant" in e.value.detail and e.value.path == ("patch1",)
    with pytest.raises(InvalidInput) as e:    # nothing to estimate the noise from
        match(g, g)
    assert e.value.path == ("sigma_n", 0)


def test_one_dimensional_texture_names_the_shift_along_the_edge():
    """Stripes along the direction (cos 30°, sin 30°): that shift cannot be determined."""
    d = np.array([np.cos(np.pi / 6), np.sin(np.pi / 6)])
    nrm = np.array([-d[1], d[0]])
    f = lambda x, y: 128 + 40 * np.sin(2 * np.pi * 0.08 * (x * nrm[0] + y * nrm[1]))  # noqa: E731
    rng = np.random.default_rng(1)
    g1 = render(f, (21, 21)) + rng.normal(0, 1, (21, 21))
    g2 = render(f, (21, 21), t=np.array([0.3, 0.1])) + rng.normal(0, 1, (21, 21))
    with pytest.raises(RankDeficient) as e:
        match(g1, g2, parameters="shift", sigma_n=(1.0, 1.0))
    combo = e.value.extra["null_space"][0]
    np.testing.assert_allclose([combo["tx"], combo["ty"]], d, atol=0.02)
    assert "along the edge" in e.value.detail


def test_non_convergence_carries_the_history():
    g1, g2 = pair()
    with pytest.raises(NotConverged) as e:
        match(g1, g2, sigma_n=(1.0, 1.0), max_iterations=1)
    h = e.value.extra["history"]
    fine = [x for x in h if x["level"] == 0]        # the coarse levels come first
    assert len(fine) == 2
    assert [x["level"] for x in h[:len(h) - 2]] == sorted(
        (x["level"] for x in h[:len(h) - 2]), reverse=True)
    assert {"iteration", "values", "omega", "max_step_parameter"} <= set(h[0])


def test_patches_that_do_not_overlap_are_refused():
    g1, g2 = pair(shape=(15, 15))
    with pytest.raises(DegenerateConfiguration) as e:
        match(g1, g2, sigma_n=(1.0, 1.0), approximate_t=[14.0, 0.0], search_start=False)
    assert "overlap" in e.value.detail
    # the NCC scan replaces the hopeless approximation by the best correlating position
    r = match(g1, g2, sigma_n=(1.0, 1.0), approximate_t=[14.0, 0.0])
    assert r.start["ncc_search"] and np.hypot(*(r.t - T_TRUE)) < 0.1


@pytest.mark.parametrize("bad, path", [
    (np.ones((4, 9)), ("patch1",)),
    (np.array([[1.0, np.nan] + [0.0] * 5] * 7), ("patch1", 0, 1)),
    ([[1, 2, 3], [1, 2]], ("patch1",)),
])
def test_bad_patches(bad, path):
    with pytest.raises(InvalidInput) as e:
        match(bad, np.ones((9, 9)), sigma_n=(1.0, 1.0))
    assert e.value.path == path


def test_sandwich_covariance_against_a_dense_oracle():
    """Asymmetric shift matching, bilinear: the estimating equation J_sᵀ W e = 0 with J_s the
    template's Gaussian-derivative gradient (σ = 1 px), its derivative B = J_sᵀ W J_n (J_n the
    gradient of patch 2's bilinear interpolant), Σ = B⁻¹ J_sᵀ W (σ₂² Φ Φᵀ + σ₁² I) W J_s B⁻ᵀ,
    W = diag(1/(σ₂² Σ_j Φ_ij² + σ₁²)) — with Φ built densely from scipy's map_coordinates of
    unit impulses and J_n by finite differences of map_coordinates."""
    f = texture(1)
    shape = (13, 13)
    t = np.array([0.3, -0.6])
    g1 = render(f, shape)
    g2 = render(f, shape, np.eye(2), t)
    s1, s2 = 0.7, 1.3
    r = match(g1, g2, mode="asymmetric", parameters="shift", radiometric=False,
              interpolation="bilinear", sigma_n=(s1, s2), stop_ratio=1e-9)
    np.testing.assert_allclose(r.t, t, atol=0.05)   # bilinear: the texture's interpolation error
    h, w = shape
    rows, cols = np.mgrid[0:h, 0:w]
    u, v = cols.ravel() + r.t[0], rows.ravel() + r.t[1]
    keep = (u >= 0) & (u < w - 1) & (v >= 0) & (v < h - 1)
    assert keep.sum() == r.n_observations
    Phi = np.zeros((keep.sum(), h * w))
    for p in range(h * w):
        impulse = np.zeros(h * w)
        impulse[p] = 1.0
        Phi[:, p] = ndimage.map_coordinates(impulse.reshape(shape), [v[keep], u[keep]], order=1)
    gx = ndimage.gaussian_filter(g1, 1.0, order=(0, 1), mode="mirror", truncate=3.0)
    gy = ndimage.gaussian_filter(g1, 1.0, order=(1, 0), mode="mirror", truncate=3.0)
    Js = np.column_stack([gx.ravel(), gy.ravel()])[keep]
    d = 1e-6
    Jn = np.column_stack([
        (ndimage.map_coordinates(g2, [v[keep], u[keep] + d], order=1)
         - ndimage.map_coordinates(g2, [v[keep], u[keep] - d], order=1)) / (2 * d),
        (ndimage.map_coordinates(g2, [v[keep] + d, u[keep]], order=1)
         - ndimage.map_coordinates(g2, [v[keep] - d, u[keep]], order=1)) / (2 * d)])
    W = 1 / (s2**2 * (Phi**2).sum(axis=1) + s1**2)
    B = Js.T @ (W[:, None] * Jn)
    See = s2**2 * Phi @ Phi.T + s1**2 * np.eye(len(W))
    M = (Js * W[:, None]).T @ See @ (Js * W[:, None])
    Bi = np.linalg.inv(B)
    cov = Bi @ M @ Bi.T
    np.testing.assert_allclose(r.covariance_theoretical, cov, rtol=1e-6)
    # E(Ω) = tr(Pᵀ W P Σ_ee), P = I − J_n B⁻¹ J_sᵀ W, formed densely
    P = np.eye(len(W)) - Jn @ Bi @ (Js * W[:, None]).T
    assert r.redundancy_effective == pytest.approx(np.trace(P.T @ np.diag(W) @ P @ See),
                                                   rel=1e-6)
    # q² weights without the correlations would be too optimistic
    Ns = np.linalg.inv(Js.T @ (W[:, None] * Js))
    assert np.all(np.diag(Ns) < 0.8 * np.diag(cov))


def test_residual_summary_finds_an_occlusion():
    """A bright 3×3 blob in patch 2 only: the largest normalised residual sits on it; the
    redundancy numbers sum to K − U (trace of the hat matrix)."""
    rng = np.random.default_rng(6)
    g1, g2 = pair()
    g1 = g1 + rng.normal(0, 1, g1.shape)
    g2 = g2 + rng.normal(0, 1, g2.shape)
    g2[5:8, 12:15] += 60
    r = match(g1, g2, mode="asymmetric", parameters="affine", sigma_n=(1.0, 1.0))
    s = r.residuals
    row, col = s["at"]
    assert 4 <= row <= 8 and 11 <= col <= 15
    assert s["max_abs_normalised"] > 10
    assert s["mean_redundancy_number"] * r.n_observations == pytest.approx(
        r.n_observations - 8, rel=1e-9)

"""Noise suppression factors (seed ch. 32): the exact binomial and box values of Table 32.1 and
(32.10)–(32.13), the constants of Table 32.2 and (32.25)–(32.31) against quadrature, the
corrected Laplacian of Gaussian (32.37), the discrete Gaussian kernels against scipy.ndimage's
impulse responses, the exact factor against the variance of filtered simulated white noise
(Monte Carlo, with the sampling error computed from the kernel's autocorrelation), and the
approximations' agreement for large kernels."""

from fractions import Fraction

import numpy as np
import pytest
from scipy import integrate, ndimage, signal

from engine.errors import InvalidInput
from engine.matching.filters import noise_suppression


def gauss(x, s):
    return np.exp(-0.5 * (x / s) ** 2) / (np.sqrt(2 * np.pi) * s)


def test_binomial_and_box_exact_values():
    seed = [Fraction(1, 2), Fraction(3, 8), Fraction(5, 16), Fraction(35, 128),
            Fraction(63, 256), Fraction(231, 1024)]                   # (32.10)–(32.13)
    for m, value in enumerate(seed, start=1):
        r1 = noise_suppression("binomial", dimension=1, size=m)
        assert r1["c2"] == pytest.approx(float(value), rel=1e-14)
        assert r1["closed_form_c2_1d"] == pytest.approx(float(value), rel=1e-12)
        r2 = noise_suppression("binomial", dimension=2, size=m)
        assert r2["c"] == pytest.approx(float(value), rel=1e-14)     # Table 32.1: c(2D) = c²(1D)
    # (32.13) with (1/16)², not the printed (1/10)²
    squares = 1 + 16 + 36 + 16 + 1
    assert squares / 16**2 == pytest.approx(35 / 128)
    assert squares / 10**2 != pytest.approx(35 / 128)
    for m in (1, 3, 8, 25):
        assert noise_suppression("box", dimension=1, size=m)["c"] == pytest.approx(1 / np.sqrt(m))
        assert noise_suppression("box", dimension=2, size=m)["c"] == pytest.approx(1 / m)


def test_table_32_2_constants_and_small_sizes():
    def c_times_width(filter, dim, m):
        r = noise_suppression(filter, dimension=dim, size=m)
        return r["approximation"]["c"] * (np.sqrt(r["width"]) if dim == 1 else r["width"])
    assert c_times_width("box", 1, 9) == pytest.approx(12 ** -0.25)
    fourth_root = 12 ** -0.25
    assert fourth_root == pytest.approx(0.5373, abs=1e-4)
    assert c_times_width("box", 2, 9) == pytest.approx(0.2887, abs=1e-4)
    assert c_times_width("binomial", 1, 9) == pytest.approx(0.5311, abs=1e-4)
    assert c_times_width("binomial", 2, 9) == pytest.approx(0.2821, abs=1e-4)
    # the notes: for small m the approximations are off
    b1 = noise_suppression("binomial", dimension=1, size=1)
    assert (b1["c2"], b1["approximation"]["c2"]) == pytest.approx((0.5, 0.5642), abs=1e-4)
    r3 = noise_suppression("box", dimension=1, size=3)
    assert (r3["c"], r3["approximation"]["c"]) == pytest.approx((0.5774, 0.5946), abs=1e-4)
    assert "approximation" not in noise_suppression("box", dimension=1, size=1)


@pytest.mark.parametrize("sigma", [1.7, 3.0])
def test_gaussian_constants_against_quadrature(sigma):
    s = sigma
    q = {}
    for name, f in (("none", lambda x: gauss(x, s)), ("x", lambda x: -x / s**2 * gauss(x, s)),
                    ("xx", lambda x: (x * x / s**4 - 1 / s**2) * gauss(x, s))):
        q[name] = integrate.quad(lambda x, f=f: f(x) ** 2, -np.inf, np.inf, epsabs=1e-14)[0]
    printed = {"none": 0.2820947918 / s, "x": 0.1410473959 / s**3, "xx": 0.2115710938 / s**5}
    for name in q:
        a = noise_suppression("gaussian", dimension=1, sigma=s, derivative=name)
        assert a["approximation"]["c2"] == pytest.approx(q[name], rel=1e-9)
        assert q[name] == pytest.approx(printed[name], rel=1e-9)
    printed2 = {"none": 0.07957747152 / s**2, "x": 0.03978873576 / s**4,
                "xx": 0.05968310364 / s**6, "xy": 0.01989436788 / s**6}
    for name, value in printed2.items():
        a = noise_suppression("gaussian", dimension=2, sigma=s, derivative=name)
        assert a["approximation"]["c2"] == pytest.approx(value, rel=1e-9)
    # Laplacian of Gaussian: a 2D Riemann sum of (G_xx + G_yy)², independent of separability
    h = s / 40
    g = np.arange(-10 * s, 10 * s + h / 2, h)
    X, Y = np.meshgrid(g, g)
    r2 = X * X + Y * Y
    log = (r2 / s**4 - 2 / s**2) * np.exp(-0.5 * r2 / s**2) / (2 * np.pi * s * s)
    riemann = float(np.sum(log * log) * h * h)
    lap = noise_suppression("gaussian", dimension=2, sigma=s, derivative="laplacian")
    assert lap["approximation"]["c2"] == pytest.approx(riemann, rel=1e-8)
    assert lap["approximation"]["c2"] == pytest.approx(1 / (2 * np.pi * s**6), rel=1e-12)
    assert 3 / (8 * np.pi * s**6) < 0.8 * riemann            # the printed (32.37) is wrong
    if s == 1.7:
        assert riemann == pytest.approx(0.00659366, abs=1e-8)


@pytest.mark.parametrize("sigma", [0.5, 1.0, 2.3])
def test_discrete_gaussian_kernels_are_scipys(sigma):
    n = 2 * int(4 * sigma + 0.5) + 21
    d = np.zeros(n)
    d[n // 2] = 1.0
    for name, order in (("none", 0), ("x", 1), ("xx", 2)):
        h = ndimage.gaussian_filter1d(d, sigma, order=order, mode="constant")
        r = noise_suppression("gaussian", dimension=1, sigma=sigma, derivative=name)
        assert r["c2"] == pytest.approx(float(h @ h), rel=1e-12)
    D = np.zeros((n, n))
    D[n // 2, n // 2] = 1.0
    for name, order in (("none", (0, 0)), ("x", (0, 1)), ("xx", (0, 2)), ("xy", (1, 1))):
        h = ndimage.gaussian_filter(D, sigma, order=order, mode="constant")
        r = noise_suppression("gaussian", dimension=2, sigma=sigma, derivative=name)
        assert r["c2"] == pytest.approx(float(np.sum(h * h)), rel=1e-12)
    h = ndimage.gaussian_laplace(D, sigma, mode="constant")
    r = noise_suppression("gaussian", dimension=2, sigma=sigma, derivative="laplacian")
    assert r["c2"] == pytest.approx(float(np.sum(h * h)), rel=1e-12)
    if sigma == 0.5:      # the notes: sampled Gaussians match the continuous c² only for σ ≳ 0.8
        assert (r1 := noise_suppression("gaussian", dimension=1, sigma=0.5))["c2"] == \
            pytest.approx(0.641, abs=1e-3)
        assert r1["approximation"]["c2"] == pytest.approx(0.564, abs=1e-3)


def _kernel2d(r):
    f = [np.asarray(k) for k in r["kernel_1d"]]
    if len(f) == 1:
        return np.outer(f[0], f[0])
    d, g = f
    if r["derivative"] == "xy":
        return np.outer(d, d)
    if r["derivative"] == "laplacian":
        return np.outer(d, g) + np.outer(g, d)
    return np.outer(g, d)


@pytest.mark.parametrize(("request_kw", "dim"), [
    ({"filter": "box", "size": 5}, 2), ({"filter": "binomial", "size": 6}, 2),
    ({"filter": "gaussian", "sigma": 1.5, "derivative": "x"}, 2),
    ({"filter": "gaussian", "sigma": 1.2, "derivative": "laplacian"}, 2),
    ({"filter": "gaussian", "sigma": 2.0, "derivative": "xx"}, 1),
    ({"filter": "binomial", "size": 4}, 1)])
def test_exact_factor_against_filtered_white_noise(request_kw, dim):
    rng = np.random.default_rng(32)
    sigma_n = 2.0
    r = noise_suppression(dimension=dim, sigma_n=sigma_n, **request_kw)
    K = _kernel2d(r) if dim == 2 else np.asarray(r["kernel_1d"][0])
    noise = rng.normal(0, sigma_n, (400, 400) if dim == 2 else 200_000)
    out = signal.fftconvolve(noise, K, mode="valid")
    var = float(np.var(out))
    # sampling error of the variance of a Gaussian process: Var(s²) ≈ (2/N) Σ_lags γ(lag)²,
    # γ = σ_n² × the kernel's autocorrelation
    gamma = sigma_n**2 * signal.correlate(K, K, mode="full")
    sd = np.sqrt(2.0 * np.sum(gamma**2) / out.size)
    assert abs(var - r["sigma_filtered"] ** 2) < 5 * sd, (var, r["sigma_filtered"] ** 2, sd)
    assert r["sigma_filtered"] ** 2 == pytest.approx(r["c2"] * sigma_n**2, rel=1e-12)


def test_approximations_agree_for_large_kernels():
    for filter, size, tol in (("box", 301, 2e-5), ("binomial", 400, 1e-3)):
        for dim in (1, 2):
            r = noise_suppression(filter, dimension=dim, size=size)
            assert abs(r["approximation"]["relative_difference"]) < tol
    for name, dim in (("none", 1), ("x", 1), ("xx", 1), ("none", 2), ("x", 2), ("xx", 2),
                      ("xy", 2), ("laplacian", 2)):
        r = noise_suppression("gaussian", dimension=dim, sigma=8.0, derivative=name)
        assert abs(r["approximation"]["relative_difference"]) < 3e-4   # normalised at ±4σ
        r = noise_suppression("gaussian", dimension=dim, sigma=8.0, derivative=name,
                              truncate=8.0)
        assert abs(r["approximation"]["relative_difference"]) < 1e-8
        small = noise_suppression("gaussian", dimension=dim, sigma=0.6, derivative=name)
        assert abs(small["approximation"]["relative_difference"]) > 1e-3


def test_explicit_kernel_scharr():
    k = np.outer([1, 0, -1], [3, 10, 3]) / 32
    r = noise_suppression("kernel", dimension=2, kernel=k.tolist())
    assert r["c2"] == pytest.approx((9 + 100 + 9) * 2 / 1024)
    assert r["c2"] == pytest.approx(0.2305, abs=1e-4)


def test_errors():
    cases = [
        (dict(filter="box", dimension=1, size=3, derivative="x"), ("derivative",)),
        (dict(filter="gaussian", dimension=1, sigma=1.0, derivative="xy"), ("derivative",)),
        (dict(filter="gaussian", dimension=1), ("sigma",)),
        (dict(filter="gaussian", dimension=1, sigma=1.0, size=3), ("size",)),
        (dict(filter="gaussian", dimension=1, sigma=-1.0), ("sigma",)),
        (dict(filter="box", dimension=1, size=0), ("size",)),
        (dict(filter="kernel", dimension=2, kernel=[1.0, 2.0]), ("kernel",)),
        (dict(filter="gaussian", dimension=1, sigma=1.0, truncate=0.1), ("truncate",)),
        (dict(filter="box", dimension=1, size=3, sigma_n=-1.0), ("sigma_n",)),
    ]
    for kw, path in cases:
        with pytest.raises(InvalidInput) as info:
            noise_suppression(**kw)
        assert info.value.path == path, (kw, info.value.path)

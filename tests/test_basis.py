"""Linear combinations of basis functions (Horn 2.2, 2.4–2.6): a degree-6 polynomial on badly
scaled x where raw normal equations fail, agreement with numpy's polynomial fits, Monte Carlo
coverage of the confidence and prediction bands, non-harmonic frequencies (with Horn's
closed-form normal matrix of 2.6 as an independent check), exponentials with known rates,
rank-deficient bases, invariances, and the API."""

import json
import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.polynomial import Polynomial, chebyshev
from numpy.polynomial import polynomial as npoly

from app.main import app
from app.routers.basis import EXPONENTIAL_EXAMPLE, FOURIER_EXAMPLE, POLYNOMIAL_EXAMPLE
from engine.covariance import build_covariance
from engine.errors import InvalidInput, RankDeficient
from engine.groups import Groups
from engine.models.basis import ExponentialBasis, FourierBasis, PolynomialBasis, fit_basis
from tests.montecarlo import binomial_test, mean_variance_factor_test, whitened_scatter_test


def sig(n, sigma=None, sigmas=None):
    return build_covariance(n, Groups(n), sigma=sigma, sigmas=sigmas)


def test_degree_6_on_badly_scaled_x_where_raw_normal_equations_fail():
    x = np.linspace(1000.0, 1010.0, 25)
    truth = Polynomial([0.4, -1.2, 0.5, 0.9, -0.3, 0.2, 0.1])      # in s = x − 1005
    y = truth(x - 1005.0)
    r = fit_basis(x, y, PolynomialBasis(6), covariance=sig(25, 1e-3), predict_at=[1003.3])
    np.testing.assert_allclose(r.fitted, y, atol=1e-12)
    assert r.variance_factor.omega < 1e-15          # Σ (v/σ)² at the rounding level
    # independent: the Chebyshev coefficients of the same polynomial in t = (x − 1005)/5
    c_true = chebyshev.poly2cheb(truth.coef * 5.0 ** np.arange(7))
    np.testing.assert_allclose(r.values, c_true, atol=1e-12)
    assert r.geometry.prediction["value"][0] == pytest.approx(truth(1003.3 - 1005), abs=1e-12)
    coef = r.geometry["coefficients"]
    # Horn 2.4 with raw powers: normal equations VᵀV p = Vᵀy
    V = np.vander(x, 7, increasing=True)
    with np.errstate(all="ignore"):
        try:
            p = np.linalg.solve(V.T @ V, V.T @ y)
            raw_error = np.max(np.abs(V @ p - y))
        except np.linalg.LinAlgError:
            raw_error = np.inf
    assert raw_error > 1e-3                    # the raw normal equations miss the exact data
    Vs = V / np.linalg.norm(V, axis=0)
    raw_cond = np.linalg.cond(Vs)
    assert raw_cond > 1e15 and coef["raw_power_condition_number"] > 1e15
    assert coef["condition_number"] < 3.0      # nearly orthogonal Chebyshev design
    # the raw-power coefficients themselves are accurate (no cancellation in the conversion):
    # exact expansion of truth(x − 1005) in rational arithmetic
    exact = np.array([float(sum(Fraction(truth.coef[k]) * math.comb(k, j) * (-1005) ** (k - j)
                                for k in range(j, 7))) for j in range(7)])
    mono = r.geometry["monomial"]
    assert "monomial" not in coef
    err = np.abs(np.array(mono["coefficients"].value) - exact)
    assert np.all(err <= np.array(mono["error_bound"])) and mono["correct_digits"] >= 8
    assert np.all(err <= 1e-13 * np.abs(exact))
    # … but evaluating them in double precision cancels ~15.5 digits: Σ|m_j| x^j / max|y|
    lost = np.log10(np.max(np.abs(V) @ np.abs(exact)) / np.max(np.abs(y)))
    assert mono["evaluation_digits_lost"] == pytest.approx(lost, abs=0.01) and lost > 15
    # the scaled-power form is exact and well conditioned: p_j = truth_j · 5^j
    sp = r.geometry["scaled_power"]["coefficients"].value
    np.testing.assert_allclose(sp, truth.coef * 5.0 ** np.arange(7), atol=1e-11)


def test_agrees_with_numpy_polyfit_and_the_dense_formulas():
    rng = np.random.default_rng(3)
    x = np.sort(rng.uniform(-2.0, 3.0, 30))
    s = rng.uniform(0.01, 0.05, 30)
    y = 0.5 - x + 0.3 * x ** 2 + 0.05 * x ** 3 + rng.normal(0, s)
    xp = np.array([-2.5, 0.1, 3.5])
    r = fit_basis(x, y, PolynomialBasis(3), covariance=sig(30, sigmas=s), predict_at=xp,
                  new_observation_sigma=0.02)
    mono = r.geometry["monomial"]
    ref = npoly.polyfit(x, y, 3, w=1 / s)               # minimises Σ (w_i (y_i − p(x_i)))²
    np.testing.assert_allclose(mono["coefficients"].value, ref, rtol=1e-9, atol=1e-12)
    V = np.vander(x, 4, increasing=True)
    Cm = np.linalg.inv(V.T @ (V / s[:, None] ** 2))
    np.testing.assert_allclose(mono.covariance, Cm, rtol=1e-8)
    cheb = chebyshev.chebfit((2 * x - (x.min() + x.max())) / (x.max() - x.min()), y, 3, w=1 / s)
    np.testing.assert_allclose(r.values, cheb, rtol=1e-9, atol=1e-12)
    # predictions: value and standard deviations from the dense monomial formulas
    Vp = np.vander(xp, 4, increasing=True)
    pred = r.geometry.prediction
    np.testing.assert_allclose(pred["value"], Vp @ ref, rtol=1e-9)
    sd = np.sqrt(np.einsum("ij,jk,ik->i", Vp, Cm, Vp))
    np.testing.assert_allclose(pred["function"]["std"], sd, rtol=1e-7)
    np.testing.assert_allclose(pred["function"]["std_empirical"],
                               sd * np.sqrt(r.variance_factor.estimate), rtol=1e-7)
    np.testing.assert_allclose(pred["new_observation"]["std"], np.hypot(sd, 0.02), rtol=1e-7)
    # a full covariance matrix (AR(1) correlation): generalised least squares, dense
    idx = np.arange(30)
    S = 0.6 ** np.abs(idx[:, None] - idx[None, :]) * np.outer(s, s)
    rg = fit_basis(x, y, PolynomialBasis(3), covariance=build_covariance(30, Groups(30),
                                                                         matrix=S))
    Wi = np.linalg.inv(S)
    Cg = np.linalg.inv(V.T @ Wi @ V)
    np.testing.assert_allclose(rg.geometry["monomial"]["coefficients"].value,
                               Cg @ V.T @ Wi @ y, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(rg.geometry["monomial"].covariance,
                               Cg, rtol=1e-7)
    # badly scaled x: numpy's Polynomial.fit (domain scaling) gives the same fitted values
    xb = 1000 + 10 * (x + 2) / 5
    rb = fit_basis(xb, y, PolynomialBasis(6), covariance=sig(30, sigmas=s))
    fit = Polynomial.fit(xb, y, 6, w=1 / s)
    np.testing.assert_allclose(rb.fitted, fit(xb), atol=1e-10)


def test_monte_carlo_coverage_of_the_confidence_and_prediction_bands():
    rng = np.random.default_rng(2024)
    x = np.linspace(0.0, 4.0, 12)
    s = 0.02 * (1 + x / 4)
    truth = Polynomial([1.0, -0.5, 0.2, -0.03])
    f = truth(x)
    xp = np.array([0.3, 2.1, 4.0, 5.0])         # inside, at the end, extrapolated
    cov = sig(12, sigmas=s)
    basis = PolynomialBasis(3)
    sigma_new = 0.03
    K = 1200
    hit_f, hit_fe, hit_n, hit_ne, vf, zf = [], [], [], [], [], []
    for k in range(K):
        r = fit_basis(x, f + rng.normal(0, s), basis, covariance=cov, predict_at=xp,
                      new_observation_sigma=sigma_new)
        p = r.geometry.prediction
        j = k % xp.size                          # one abscissa per sample: independent trials
        fj = truth(xp[j])
        ynew = fj + rng.normal(0, sigma_new)
        F, N = p["function"], p["new_observation"]
        hit_f.append(F["lower"][j] <= fj <= F["upper"][j])
        hit_fe.append(F["lower_empirical"][j] <= fj <= F["upper_empirical"][j])
        hit_n.append(N["lower"][j] <= ynew <= N["upper"][j])
        hit_ne.append(N["lower_empirical"][j] <= ynew <= N["upper_empirical"][j])
        vf.append(r.variance_factor.estimate)
        zf.append((p["value"] - truth(xp)) / F["std"])
    for name, hits in (("function, theoretical", hit_f), ("function, empirical", hit_fe),
                       ("new observation, theoretical", hit_n),
                       ("new observation, empirical", hit_ne)):
        c = binomial_test(name, np.array(hits), 0.95)
        assert c.accepted, str(c)
    assert mean_variance_factor_test(np.array(vf), 8).accepted
    # the standardised prediction errors at all four abscissae are N(0, 1) jointly
    zf = np.array(zf)
    Cz = np.corrcoef(zf.T)     # their correlation comes from the shared coefficients
    r0 = fit_basis(x, f, basis, covariance=cov, predict_at=xp)
    Ap = basis.design(xp)
    C = Ap @ r0.covariance_theoretical @ Ap.T
    Cs = C / np.sqrt(np.outer(np.diag(C), np.diag(C)))
    assert whitened_scatter_test(zf, Cs).accepted
    assert np.max(np.abs(Cz - Cs)) < 0.1


def horn_26_normal_matrix(s, n):
    """Horn 2.6 for x_k = k, k = 0…n−1, with the outer brackets restored (notes): D(w) =
    sin((2n−1)w/2)/sin(w/2) (limit 2n−1), E(w) = (cos(w/2) − cos((2n−1)w/2))/sin(w/2)
    (limit 0); order [cos s_1, sin s_1, cos s_2, …]."""
    def D(w):
        return 2 * n - 1 if abs(np.sin(w / 2)) < 1e-14 else np.sin((2 * n - 1) * w / 2) / np.sin(
            w / 2)

    def E(w):
        return 0.0 if abs(np.sin(w / 2)) < 1e-14 else (np.cos(w / 2) - np.cos(
            (2 * n - 1) * w / 2)) / np.sin(w / 2)

    m = len(s)
    N = np.zeros((2 * m, 2 * m))
    for i in range(m):
        for j in range(m):
            N[2 * i, 2 * j] = 0.25 * (2 + D(s[i] + s[j]) + D(s[i] - s[j]))
            N[2 * i, 2 * j + 1] = 0.25 * (E(s[i] + s[j]) + E(s[j] - s[i]))
            N[2 * i + 1, 2 * j + 1] = 0.25 * (D(s[j] - s[i]) - D(s[i] + s[j]))
            N[2 * j + 1, 2 * i] = N[2 * i, 2 * j + 1]
    return N


def test_non_harmonic_frequencies():
    n = 40
    k = np.arange(n, dtype=float)
    s = np.array([0.31, 0.37, 1.9])           # rad per sample, closer than 2π/n = 0.157 apart
    A = FourierBasis(angular_frequencies=s, constant=False).design(k)
    np.testing.assert_allclose(A.T @ A, horn_26_normal_matrix(s, n), atol=1e-9)
    # exact recovery on irregular samples, amplitude and phase
    rng = np.random.default_rng(12)
    x = np.sort(rng.uniform(0, 60, 50))
    f = np.array([0.080515, 0.083333])        # cycles per unit x: two tidal-like periods
    amp, ph = np.array([1.2, 0.5]), np.array([0.7, -2.0])
    y = 0.3 + sum(a * np.cos(2 * np.pi * fj * x - p) for a, fj, p in zip(amp, f, ph,
                                                                          strict=True))
    r = fit_basis(x, y, FourierBasis(f), covariance=sig(50, 0.01))
    np.testing.assert_allclose(r.fitted, y, atol=1e-11)
    ap = r.geometry["amplitude_phase"]
    np.testing.assert_allclose(ap["amplitude"].value, amp, atol=1e-10)
    np.testing.assert_allclose(ap["phase"].value, ph, atol=1e-10)
    # the amplitude/phase Jacobian by finite differences
    c = r.values
    h = 1e-7

    def aph(c):
        a, b = c[1::2], c[2::2]
        return np.r_[np.hypot(a, b), np.arctan2(b, a)]

    J = np.stack([(aph(c + h * e) - aph(c - h * e)) / (2 * h) for e in np.eye(5)], 1)
    C = r.covariance_theoretical
    np.testing.assert_allclose(ap.covariance, J @ C @ J.T, rtol=1e-6,
                               atol=1e-14)
    # an independent least-squares solution of the noisy problem
    yn = y + rng.normal(0, 0.01, 50)
    rn = fit_basis(x, yn, FourierBasis(f), covariance=sig(50, 0.01))
    X = np.c_[np.ones(50), *[g(2 * np.pi * fj * x) for fj in f for g in (np.cos, np.sin)]]
    np.testing.assert_allclose(rn.values, np.linalg.lstsq(X, yn, rcond=None)[0], atol=1e-10)
    np.testing.assert_allclose(rn.covariance_theoretical, 1e-4 * np.linalg.inv(X.T @ X),
                               rtol=1e-8)


def test_exponentials_with_known_rates_and_their_origin():
    x = np.array([0, 0.5, 1, 1.5, 2, 3, 4, 5, 6, 8.0])
    y = 2 * np.exp(-x) + np.exp(-0.2 * x) + 0.1
    r = fit_basis(x, y, ExponentialBasis([-1.0, -0.2], constant=True),
                  covariance=sig(10, 0.005))
    np.testing.assert_allclose(r.values, [0.1, 2.0, 1.0], atol=1e-10)
    # a shifted origin rescales the coefficients by exp(r x_o), nothing else
    ro = fit_basis(x, y, ExponentialBasis([-1.0, -0.2], constant=True, origin=3.0),
                   covariance=sig(10, 0.005))
    J = np.diag([1.0, np.exp(-3.0), np.exp(-0.6)])
    np.testing.assert_allclose(ro.values, J @ r.values, atol=1e-10)
    np.testing.assert_allclose(ro.covariance_theoretical, J @ r.covariance_theoretical @ J,
                               rtol=1e-8)
    # Horn 2.5: the DFT is least squares with bases e^{2πi a/n}: real form = cos/sin at the
    # harmonic angular frequencies; the coefficients are numpy.fft's
    n = 16
    k = np.arange(n, dtype=float)
    yy = np.random.default_rng(1).normal(size=n)
    harm = 2 * np.pi * np.arange(1, 4) / n
    rf = fit_basis(k, yy, FourierBasis(angular_frequencies=harm))
    F = np.fft.rfft(yy) / n
    np.testing.assert_allclose(rf.values[0], F[0].real, atol=1e-12)
    np.testing.assert_allclose(rf.values[1::2], 2 * F[1:4].real, atol=1e-12)
    np.testing.assert_allclose(rf.values[2::2], -2 * F[1:4].imag, atol=1e-12)
    with pytest.raises(InvalidInput, match="overflows"):
        fit_basis(x + 1000, y, ExponentialBasis([1.0]))


def test_rank_deficient_bases_are_named():
    x = np.linspace(0, 10, 30)
    y = np.sin(x)
    with pytest.raises(RankDeficient, match=r"0\.5 repeats entry 0") as exc:
        fit_basis(x, y, FourierBasis([0.5, 0.2, 0.5]))
    assert exc.value.extra["null_space"] == [{"a1": 1.0, "a3": -1.0}, {"b1": 1.0, "b3": -1.0}]
    with pytest.raises(RankDeficient, match="repeats"):
        fit_basis(x, y, ExponentialBasis([-1.0, -1.0]))
    with pytest.raises(RankDeficient, match="repeats the constant"):
        fit_basis(x, y, ExponentialBasis([0.0, -1.0], constant=True))
    with pytest.raises(RankDeficient, match="is 0"):
        fit_basis(x, y, FourierBasis([0.0, 0.3]))
    k = np.arange(20.0)
    with pytest.raises(RankDeficient, match="Nyquist"):
        fit_basis(k, np.cos(np.pi * k), FourierBasis([0.5]))
    with pytest.raises(RankDeficient, match="cos at ω"):          # aliases on integer x
        fit_basis(k, np.cos(k), FourierBasis([0.1, 1.1]))
    with pytest.raises(RankDeficient, match="distinct"):
        fit_basis([1.0, 1.0, 2.0, 2.0], [1.0, 2.0, 3.0, 4.0], PolynomialBasis(2))


@settings(max_examples=20, deadline=None)
@given(a=st.floats(0.01, 100.0), b=st.floats(-1000, 1000), sign=st.sampled_from([1, -1]),
       scale=st.floats(0.1, 10.0), seed=st.integers(0, 999))
def test_invariances(a, b, sign, scale, seed):
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(-1, 1, 15))
    s = rng.uniform(0.01, 0.03, 15)
    y = np.cos(2 * x) + rng.normal(0, s)
    r = fit_basis(x, y, PolynomialBasis(4), covariance=sig(15, sigmas=s))
    # an affine map of x leaves the fit unchanged (coefficients ±, by the symmetry of T_k)
    q = fit_basis(sign * a * x + b, y, PolynomialBasis(4), covariance=sig(15, sigmas=s))
    flip = float(sign) ** np.arange(5)
    np.testing.assert_allclose(q.values, flip * r.values, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(q.fitted, r.fitted, atol=1e-8)
    # scaling σ (and y) scales the covariance, not the tests
    u = fit_basis(x, scale * y, PolynomialBasis(4), covariance=sig(15, sigmas=scale * s))
    np.testing.assert_allclose(u.covariance_theoretical,
                               scale ** 2 * r.covariance_theoretical, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(u.diagnostics.test_statistic, r.diagnostics.test_statistic,
                               rtol=1e-7, atol=1e-9)
    # permuting the observations permutes the diagnostics
    p = rng.permutation(15)
    v = fit_basis(x[p], y[p], PolynomialBasis(4), covariance=sig(15, sigmas=s[p]))
    np.testing.assert_allclose(v.values, r.values, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(v.diagnostics.redundancy, r.diagnostics.redundancy[p],
                               rtol=1e-8)


def test_api_basis():
    client = TestClient(app)
    doc = client.post("/v1/fit/basis", json=POLYNOMIAL_EXAMPLE).json()
    x, y = np.array(POLYNOMIAL_EXAMPLE["x"]), np.array(POLYNOMIAL_EXAMPLE["y"])
    fit = Polynomial.fit(x, y, 6)
    np.testing.assert_allclose(doc["fitted"], fit(x), atol=1e-9)
    np.testing.assert_allclose(doc["prediction"]["value"], fit(POLYNOMIAL_EXAMPLE[
        "predict_at"]), atol=1e-9)
    assert doc["parameters"]["names"] == [f"c{k}" for k in range(7)]
    assert set(doc["geometry"]) == {"model", "basis", "coefficients", "scaled_power", "monomial"}
    mono = doc["geometry"]["monomial"]
    np.testing.assert_allclose(mono["coefficients"]["value"], fit.convert().coef, rtol=1e-6)
    assert mono["correct_digits"] >= 8 and mono["evaluation_digits_lost"] > 14
    assert len(mono["error_bound"]) == 7 and "correct significant digits" in mono["note"]
    assert doc["geometry"]["coefficients"]["raw_power_condition_number"] > 1e15
    assert doc["prediction"]["new_observation"]["observation_std"] == 0.01
    assert len(doc["diagnostics"]) == 11
    assert "prediction" in doc["representation"]
    assert "prediction" not in doc["geometry"]
    for ex in (FOURIER_EXAMPLE, EXPONENTIAL_EXAMPLE):
        res = client.post("/v1/fit/basis", json=ex)
        assert res.status_code == 200
        assert res.json()["variance_factor"]["test"]["accepted"]
    assert "amplitude_phase" in client.post("/v1/fit/basis", json=FOURIER_EXAMPLE).json()[
        "geometry"]
    one = {**EXPONENTIAL_EXAMPLE, "covariance": {"sigmas": [0.005] * 10}}
    assert client.post("/v1/fit/basis", json=one).json()["prediction"]["new_observation"] \
        is None
    bad = client.post("/v1/fit/basis", json={**FOURIER_EXAMPLE, "basis": {
        "kind": "fourier", "frequencies": [0.08, 0.05, 0.08]}})
    assert bad.status_code == 422 and bad.json()["code"] == "rank_deficient"
    assert "0.08 repeats entry 0" in bad.json()["detail"]
    assert bad.json()["errors"][0]["path"] == "basis.frequencies[2]"
    bad = client.post("/v1/fit/basis", json={**FOURIER_EXAMPLE, "basis": {
        "kind": "fourier", "frequencies": [0.08], "angular_frequencies": [0.5]}})
    assert bad.json()["code"] == "validation_error"
    bad = client.post("/v1/fit/basis", json={**POLYNOMIAL_EXAMPLE, "y": [1.0, 2.0]})
    assert bad.json()["code"] == "invalid_input"
    bad = client.post("/v1/fit/basis", json={**POLYNOMIAL_EXAMPLE, "basis": {
        "kind": "spline"}})
    assert bad.json()["code"] == "validation_error"


FILIP = json.loads((Path(__file__).parent / "data" / "nist_linear" / "Filip.json").read_text())


def exact_least_squares(x: np.ndarray, y: np.ndarray, degree: int) -> list[Fraction]:
    """The monomial least-squares coefficients of the float data, in rational arithmetic
    (normal equations solved by Gaussian elimination on Fractions: no rounding at all)."""
    xs, ys = [Fraction(v) for v in x], [Fraction(v) for v in y]
    K = degree + 1
    powers = [[xi ** j for j in range(2 * K - 1)] for xi in xs]
    N = [[sum(p[i + j] for p in powers) for j in range(K)] for i in range(K)]
    b = [sum(p[i] * yi for p, yi in zip(powers, ys, strict=True)) for i in range(K)]
    for col in range(K):
        piv = N[col][col]
        for row in range(col + 1, K):
            f = N[row][col] / piv
            N[row] = [a - f * c for a, c in zip(N[row], N[col], strict=True)]
            b[row] -= f * b[col]
    out = [Fraction(0)] * K
    for i in reversed(range(K)):
        out[i] = (b[i] - sum(N[i][j] * out[j] for j in range(i + 1, K))) / N[i][i]
    return out


def test_filip_monomial_coefficients_against_nist_certified_values():
    """NIST StRD Filip (degree 10, raw-power condition 5.2e9): the monomial coefficients
    converted from the Chebyshev fit carry ≥ 12 digits, within the reported error bound of
    the exact least-squares solution; the standard errors are NIST's."""
    x, y = np.array(FILIP["x"]), np.array(FILIP["y"])
    cert = np.array(FILIP["certified_values"])
    exact = np.array([float(v) for v in exact_least_squares(x, y, 10)])
    # the transcribed data reproduce the certified values (to the 15 digits printed)
    np.testing.assert_allclose(exact, cert, rtol=1e-14)
    r = fit_basis(x, y, PolynomialBasis(10))
    coef = r.geometry["coefficients"]
    assert coef["raw_power_condition_number"] == pytest.approx(5.2e9, rel=0.01)
    mono = r.geometry["monomial"]
    value = np.array(mono["coefficients"].value)
    bound = np.array(mono["error_bound"])
    assert np.all(np.abs(value - exact) <= bound)
    lre = -np.log10(np.abs(value - cert) / np.abs(cert))
    assert lre.min() >= 12.5 and mono["correct_digits"] >= 12
    assert lre.min() >= mono["correct_digits"] - 0.3        # the bound is not far off
    assert "5.21e+09" in mono["note"] and "correct significant digits" in mono["note"]
    np.testing.assert_allclose(mono["coefficients"].std_empirical,
                               FILIP["certified_std_errors"], rtol=1e-10)
    assert r.variance_factor.omega == pytest.approx(FILIP["residual_sum_of_squares"],
                                                    rel=1e-12)
    assert r.variance_factor.redundancy == FILIP["degrees_of_freedom"]


def test_monomials_withheld_when_the_bound_says_the_digits_are_gone():
    """exp(x) on [−1, 1] at degree 12: the Chebyshev coefficients carry absolute errors
    ≈ u‖c‖, and T_12 = 2048 t^12 + … turns that into 1e-12 in m12 ≈ 1/12! = 2e-9: only ~3
    digits survive (the withheld message says so with the bound)."""
    x = np.linspace(-1.0, 1.0, 200)
    r = fit_basis(x, np.exp(x), PolynomialBasis(12))
    assert "monomial" not in r.geometry
    msg = r.geometry["coefficients"]["monomial"]
    assert "not reported" in msg and "can err by up to" in msg and "m12" in msg
    # the digits are really gone: the high Chebyshev coefficient's rounding alone
    c = r.values
    floor = np.finfo(float).eps / 2 * np.linalg.norm(c) * 2.0 ** 11 / (1 / math.factorial(12))
    assert floor > 1e-8
    # at degree 6 the same data keep ≥ 8 digits in every monomial coefficient
    r6 = fit_basis(x, np.exp(x), PolynomialBasis(6))
    assert r6.geometry["monomial"]["correct_digits"] >= 8

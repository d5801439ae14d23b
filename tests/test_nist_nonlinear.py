"""NIST StRD nonlinear regression (all 27 datasets, both starting points) through
``fit_explicit`` — the formula path of ``POST /v1/fit/expression``: parsed model, symbolic
Jacobian, trust-region Levenberg–Marquardt, covariance at convergence.

Accuracy asserted: every estimate within 1e-5 of its certified standard error of the certified
value (and at least 6 significant digits unless the value is small against its standard error),
every standard error (std_empirical: σ̂0² = RSS/dof scaled) to 6 significant digits, and the
residual sum of squares to 1e-8 relative. Exception, Lanczos1: its certified RSS (1.4e-25) is
below what double precision can evaluate for these residuals, so the standard errors — which
scale with √RSS — are only asserted to 1 %. The data files are verified in test_nist_data.py."""

import json
from pathlib import Path

import numpy as np
import pytest

from engine.expression_fit import fit_explicit

DATA = Path(__file__).parent / "data" / "nist"
CASES = [(p.stem, start) for p in sorted(DATA.glob("*.json")) for start in ("start1", "start2")]


def load(name):
    d = json.loads((DATA / f"{name}.json").read_text())
    y = np.asarray(d["y"], dtype=float)
    if d.get("response") == "log(y)":
        y = np.log(y)
    return d, {v: d[v] for v in d["variables"]}, y


def test_all_27_datasets_are_there():
    assert len(CASES) == 54


@pytest.mark.parametrize("name, start", CASES)
def test_certified_values_from_the_nist_start(name, start):
    d, variables, y = load(name)
    r = fit_explicit(d["model"], variables, y, d[start])        # the default 500 iterations
    names = d["parameters"]
    assert r.parameter_names == names
    cert = np.array([d["certified_values"][p] for p in names])
    cert_se = np.array([d["certified_std_errors"][p] for p in names])
    assert r.convergence.converged
    assert r.variance_factor.redundancy == d["degrees_of_freedom"]
    rss = r.variance_factor.omega
    if name == "Lanczos1":
        assert rss == pytest.approx(d["residual_sum_of_squares"], rel=0.05, abs=1e-26)
        np.testing.assert_allclose(r.std_empirical, cert_se, rtol=1e-2)
    else:
        assert rss == pytest.approx(d["residual_sum_of_squares"], rel=1e-8)
        np.testing.assert_allclose(r.std_empirical, cert_se, rtol=1e-6)
    err = np.abs(r.values - cert)
    lre = -np.log10(err / np.abs(cert) + 1e-16)
    if name == "Lanczos1":        # standard errors ~1e-13: judge the digits instead
        assert lre.min() >= 9, lre.min()
    else:
        assert np.all(err <= 1e-5 * cert_se), (err / cert_se).max()
        assert np.all((lre >= 6) | (np.abs(cert) < 10 * cert_se)), lre.min()
    # σ̂0 equals NIST's residual standard deviation
    assert np.sqrt(r.variance_factor.estimate) == pytest.approx(
        d["residual_standard_deviation"], rel=1e-6 if name != "Lanczos1" else 5e-2)


@pytest.mark.parametrize("name, start", [("Bennett5", "start1"), ("Bennett5", "start2"),
                                         ("MGH09", "start1")])
def test_hardest_starts_through_the_api_with_its_defaults(name, start):
    """The problem-starts on which plain Levenberg–Marquardt (MINPACK's lmder needs 750
    Jacobians for Bennett5 from start 1) exhausts the endpoint's default 500 iterations."""
    from fastapi.testclient import TestClient

    from app.main import create_app
    from tests.api import ok

    d, variables, y = load(name)
    doc = ok(TestClient(create_app()).post("/v1/fit/expression", json={
        "model": d["model"], "variables": variables, "observations": y.tolist(),
        "parameters": d[start]}))
    assert doc["convergence"]["converged"] and doc["convergence"]["iterations"] <= 500
    cert = [d["certified_values"][p] for p in d["parameters"]]
    cert_se = [d["certified_std_errors"][p] for p in d["parameters"]]
    assert doc["parameters"]["names"] == d["parameters"]
    np.testing.assert_allclose(doc["parameters"]["values"], cert, rtol=1e-6)
    np.testing.assert_allclose(doc["parameters"]["std_empirical"], cert_se, rtol=1e-4)


def test_householder_sweep_equals_explicit_qr():
    """Levenberg–Marquardt's one Householder sweep of [J̃D⁻¹ | r]: R, Qᵀr and Qᵀb equal those
    of numpy's explicit QR of J̃D⁻¹ (up to the signs of R's rows, here the same LAPACK)."""
    import numpy as np

    from engine.levenberg_marquardt import _Householder
    rng = np.random.default_rng(5)
    J = rng.normal(size=(40, 4)) * [1.0, 10.0, 1e-3, 1e3]
    r, b = rng.normal(size=40), rng.normal(size=40)
    scale = np.array([2.0, 0.5, 4.0, 1.0])
    buffer = np.full((40, 5), np.nan, order="F")      # reused across iterations
    h = _Householder(J * scale, scale, r, buffer)
    Q, R = np.linalg.qr(J)
    sign = np.sign(np.diag(h.R)) * np.sign(np.diag(R))
    np.testing.assert_allclose(h.R, R * sign[:, None], rtol=1e-12, atol=1e-12 * np.abs(R).max())
    np.testing.assert_allclose(h.qtr, sign * (Q.T @ r), rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(h.qt(b), sign * (Q.T @ b), rtol=1e-10, atol=1e-13)


SCALES = [10.0 ** k for k in range(-20, 21, 5)]


@pytest.mark.parametrize("name, start, within", [
    ("Misra1a", "start1", 1e-7),    # converges quadratically: the same estimate
    ("Thurber", "start1", 2e-6),    # linear convergence to Ω's rounding floor (~5e-7 σ)
])
def test_estimate_does_not_depend_on_a_common_scale_of_the_sigmas(name, start, within):
    """σ → kσ for all observations (k = 1e-20 … 1e20) scales the theoretical covariance by k²
    and leaves the estimate and the empirical covariance as they are: so must the stopping
    rule (it once compared the step with a σ floored at 1e-4 of the theoretical one, and at
    k = 1e20 stopped at the start values)."""
    d, variables, y = load(name)
    names = d["parameters"]
    cert = np.array([d["certified_values"][p] for p in names])
    cert_se = np.array([d["certified_std_errors"][p] for p in names])
    fits = {k: fit_explicit(d["model"], variables, y, d[start], sigma=k) for k in SCALES}
    ref = fits[1.0]
    for k, r in fits.items():
        assert r.convergence.converged
        assert np.all(np.abs(r.values - ref.values) <= within * ref.std_empirical), k
        assert np.all(np.abs(r.values - cert) <= 1e-5 * cert_se), k       # NIST's digits
        np.testing.assert_allclose(r.std_empirical, ref.std_empirical, rtol=1e-6)
        np.testing.assert_allclose(r.std, k * ref.std, rtol=1e-6)
        assert r.variance_factor.estimate == pytest.approx(ref.variance_factor.estimate / k**2,
                                                           rel=1e-8)


def test_exact_data_stop_at_rounding_for_every_scale_of_the_sigmas():
    """Noise-free Misra1a-type data: σ̂0 is rounding, the Gauss–Newton step's reduction of Ω
    falls below rounding and ends the iteration at the true values, whatever the σs' scale."""
    x = np.array(load("Misra1a")[1]["x"], dtype=float)
    truth = np.array([240.0, 5.5e-4])
    y = truth[0] * (1 - np.exp(-truth[1] * x))
    for k in SCALES:
        r = fit_explicit("b1*(1-exp(-b2*x))", {"x": x}, y, {"b1": 500, "b2": 1e-4}, sigma=k)
        assert r.convergence.converged
        np.testing.assert_allclose(r.values, truth, rtol=1e-12)


def test_damping_on_the_trust_region_boundary_is_the_root_of_the_secular_equation():
    """Newton's iteration on 1/‖p(λ)‖ (p(λ) = V diag(s/(s² + λ)) c) against brentq on the same
    equation: ‖p(λ)‖ equals the radius, from well- and ill-conditioned singular values; 0 when
    the Gauss–Newton step fits."""
    from scipy.optimize import brentq

    from engine.levenberg_marquardt import _lambda_for_radius
    rng = np.random.default_rng(3)
    for k in range(300):
        u = int(rng.integers(1, 8))
        s = np.sort(10.0 ** rng.uniform(-10 if k % 2 else -3, 3, u))[::-1]
        c = rng.normal(size=u) * 10.0 ** rng.uniform(-5, 5)

        def norm(lam, s=s, c=c):
            return float(np.linalg.norm(s * c / (s * s + lam)))
        radius = norm(0.0) * 10.0 ** rng.uniform(-6, -0.05)
        lam = _lambda_for_radius(s, c, radius)
        assert norm(lam) == pytest.approx(radius, rel=1e-9)
        ref = brentq(lambda t, radius=radius, norm=norm: np.log(norm(np.exp(t)) / radius),
                     np.log(1e-300), np.log(s[0] ** 2 * 1e20), xtol=1e-12)
        assert lam == pytest.approx(np.exp(ref), rel=1e-6)
    s, c = np.array([2.0, 1.0]), np.array([1.0, 1.0])
    assert _lambda_for_radius(s, c, 1.2) == 0.0          # ‖p(0)‖ = √(1/4 + 1) ≈ 1.118
    assert _lambda_for_radius(s, c, 1.1) > 0.0


@pytest.mark.parametrize("model, start", [("a*exp(-b*x)", {"a": 0.0, "b": 0.0}),
                                          ("a*sin(b*x)", {"a": 0.0, "b": 1.0})])
def test_start_at_zero_takes_the_same_path_for_every_scale_of_the_sigmas(model, start):
    """At a = 0 the Jacobian has a zero column and ‖D x‖ may be 0: the column scale and the
    first trust radius come from the Jacobian and the step (not from constants, which would
    make the path depend on the σs' scale: 10 iterations at σ = 1, none converging at
    1e±30)."""
    x = np.linspace(0.0, 1.0, 8)
    truth = {"a": 3.0, "b": 2.0}
    exact = truth["a"] * (np.exp(-2 * x) if model.startswith("a*exp") else np.sin(2 * x))
    y = exact + 1e-2 * np.sin(40 * x)
    fits = [fit_explicit(model, {"x": x}, y, start, sigma=k) for k in (1e-30, 1.0, 1e30)]
    assert len({r.convergence.iterations for r in fits}) == 1
    for r in fits:
        np.testing.assert_allclose(r.values, fits[1].values, rtol=1e-10)
        np.testing.assert_allclose(r.values, [3.0, 2.0], rtol=1e-2)

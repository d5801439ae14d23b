"""summary.linearity: the second-order bias of iterative estimates in standard deviations
(engine.linearity). Checked against a closed form (y = x/b), against Monte Carlo bias on
three models (Michaelis–Menten in the Gauss–Markov model, an ellipse on a 90° arc and a
circle on a 60° arc in the Gauss–Helmert model), and on the cases the threshold must
separate: short arcs flagged, full circles and well-spread ellipses at the same σ not."""

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import stats

from app.main import app
from engine.covariance import ObservationCovariance, build_covariance
from engine.expression_fit import fit_explicit
from engine.gauss_markov import adjust_linear
from engine.groups import Groups
from engine.linearity import THRESHOLD
from engine.models.base import fit_point_model
from engine.models.circle2d import Circle2D
from engine.models.ellipse2d import fit_ellipse
from tests.api import ok


def iso(n, sigma):
    return build_covariance(2 * n, Groups.uniform(n, 2), sigma=sigma)


def ellipse_arc(t, c=(1.0, -2.0), a=5.0, b=2.0, th=0.4):
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    return np.c_[a * np.cos(t), b * np.sin(t)] @ R.T + np.asarray(c)


def fit_circle(P, cov):
    return fit_point_model(Circle2D(), P, cov)


def sigmas(n, s):
    return ObservationCovariance("diagonal", n, sigmas=np.full(n, float(s)))


def test_reciprocal_parameter_closed_form():
    """y = x/b is linear in θ = 1/b: b̂ = 1/θ̂ has the second-order bias b³σ_θ² and the
    standard deviation b²σ_θ, so value = bσ_θ, σ_θ = σ/√Σx² (Box's formula must give it)."""
    x = np.array([1.0, 2, 3, 4, 5])
    b, sigma = 2.0, 0.3
    r = fit_explicit("x/b", {"x": x}, x / b, {"b": b}, covariance=sigmas(5, sigma))
    lin = r.summary.linearity
    s_theta = sigma / np.sqrt(np.sum(x * x))
    assert lin.value_theoretical == pytest.approx(b * s_theta, rel=1e-5)
    assert lin.bias_theoretical[0] == pytest.approx(b ** 3 * s_theta ** 2, rel=1e-5)
    assert lin.value == 0.0            # exact data: σ̂0 = 0, no noise, no bias


def test_linear_models_answer_zero():
    A = np.c_[np.ones(6), np.arange(6.0)]
    r = adjust_linear(A, np.array([0.1, 1.2, 1.9, 3.1, 4.0, 5.1]))
    lin = r.summary.linearity
    assert lin.value == 0 and lin.acceptable and "linear model" in lin.measure


def monte_carlo_bias(fit, truth_data, noise, K, seed):
    """Mean and covariance-normalised statistics of K noisy re-fits around the exact data."""
    rng = np.random.default_rng(seed)
    r0 = fit(truth_data)
    xs = np.array([fit(truth_data + noise(rng)).values for _ in range(K)])
    C = r0.covariance_theoretical
    d = xs - r0.values
    bias = d.mean(axis=0)
    maha = np.einsum("ij,ij->i", d, np.linalg.solve(C, d.T).T)
    return r0, bias, C, maha


@pytest.mark.parametrize("case", ["michaelis_menten", "ellipse_90deg", "circle_60deg"])
def test_the_measure_tracks_the_monte_carlo_bias(case):
    """The predicted bias vector b (σ0 = 1, from the exact data) equals the Monte Carlo mean
    of the estimates minus the truth within the Monte Carlo error (K (b̄ − b)ᵀ Σ⁻¹ (b̄ − b) is
    ~χ²_U), while b itself is clearly detected (K bᵀ Σ⁻¹ b far beyond χ²_U)."""
    if case == "michaelis_menten":
        x = np.array([0.01, 0.02, 0.03, 0.04, 0.05, 0.06])
        y0 = 212.7 * x / (0.0641 + x)
        cov, K = sigmas(6, 5.0), 400

        def fit(y):
            return fit_explicit("b1*x/(b2+x)", {"x": x}, y, {"b1": 212.7, "b2": 0.0641},
                                covariance=cov)

        def noise(rng):
            return rng.normal(0, 5.0, 6)
        data = y0
    elif case == "ellipse_90deg":
        data = ellipse_arc(np.linspace(0, np.pi / 2, 20))
        cov, K = iso(20, 0.005), 100

        def fit(P):
            return fit_ellipse(P, cov)

        def noise(rng):
            return rng.normal(0, 0.005, (20, 2))
    else:
        t = np.linspace(0, np.pi / 3, 10)
        data = np.c_[3 * np.cos(t), 3 * np.sin(t)]
        cov, K = iso(10, 0.08), 250

        def fit(P):
            return fit_circle(P, cov)

        def noise(rng):
            return rng.normal(0, 0.08, (10, 2))
    r0, bias, C, _ = monte_carlo_bias(fit, data, noise, K, seed=7)
    b = r0.summary.linearity.bias_theoretical
    U = b.size
    crit = stats.chi2.ppf(0.999, U)
    assert K * (bias - b) @ np.linalg.solve(C, bias - b) < crit
    assert K * b @ np.linalg.solve(C, b) > crit
    measured = np.sqrt(bias @ np.linalg.solve(C, bias))
    assert measured == pytest.approx(r0.summary.linearity.value_theoretical,
                                     abs=4 * np.sqrt(U / K))


def test_below_the_threshold_the_first_order_covariance_holds():
    """What justifies the default threshold: an ellipse on a 90° arc whose bias is 0.17 σ
    (below 0.3) has estimates whose squared Mahalanobis distances from the truth behave like
    χ²_5 (mean within 10 % of U, 95 % region covers ≥ 93 %); at 2.3 σ (σ = 0.02) the mean is
    more than ten times U."""
    P0 = ellipse_arc(np.linspace(0, np.pi / 2, 20))
    results = {}
    for sigma, K in ((0.0015, 100), (0.02, 15)):
        cov = iso(20, sigma)
        r0, _, _, maha = monte_carlo_bias(lambda P, cov=cov: fit_ellipse(P, cov), P0,
                                          lambda rng, s=sigma: rng.normal(0, s, (20, 2)),
                                          K, seed=3)
        results[sigma] = (r0.summary.linearity.value_theoretical, maha)
    value, maha = results[0.0015]
    assert value < THRESHOLD
    assert abs(maha.mean() / 5 - 1) < 0.1 + 3 * np.sqrt(2 * 5 / 100) / 5
    assert np.mean(maha <= stats.chi2.ppf(0.95, 5)) >= 0.93 - 0.04
    value, maha = results[0.02]
    assert value > THRESHOLD and maha.mean() > 50


@pytest.mark.parametrize("sigma", [0.02, 0.05])
def test_short_arc_flagged_full_ellipse_and_circle_not(sigma):
    rng = np.random.default_rng(21)
    arc = ellipse_arc(np.linspace(0, np.pi / 2, 20)) + rng.normal(0, sigma, (20, 2))
    r = fit_ellipse(arc, iso(20, sigma))
    lin = r.summary.linearity
    assert lin.acceptable is False and lin.value > THRESHOLD
    assert r.summary.verdict in ("weak", "suspect")
    assert any("second-order bias" in m and "monte-carlo" in m for m in r.summary.messages)
    full = ellipse_arc(np.linspace(0, 2 * np.pi, 20, endpoint=False)) + rng.normal(
        0, sigma, (20, 2))
    t = np.linspace(0, 2 * np.pi, 20, endpoint=False)
    circle = np.c_[3 * np.cos(t), 3 * np.sin(t)] + rng.normal(0, sigma, (20, 2))
    for res in (fit_ellipse(full, iso(20, sigma)), fit_circle(circle, iso(20, sigma))):
        assert res.summary.linearity.acceptable is True
        assert res.summary.linearity.value < THRESHOLD / 2


def test_api_reports_linearity_and_the_weak_verdict():
    client = TestClient(app)
    rng = np.random.default_rng(21)
    arc = ellipse_arc(np.linspace(0, np.pi / 2, 20)) + rng.normal(0, 0.02, (20, 2))
    doc = ok(client.post("/v1/fit/ellipse2d", json={"points": arc.tolist(),
                                                    "covariance": {"sigma": 0.02}}))
    lin = doc["summary"]["linearity"]
    assert lin["acceptable"] is False and lin["threshold"] == THRESHOLD
    assert doc["summary"]["verdict"] == "weak"
    assert len(lin["bias"]) == 5
    lin_doc = ok(client.post("/v1/adjust/linear", json={
        "design_matrix": [[1, 0], [1, 1], [1, 2], [1, 3]],
        "observations": [0.1, 1.1, 1.9, 3.2]}))["summary"]["linearity"]
    assert lin_doc["value"] == 0 and lin_doc["acceptable"] is True



def test_network_bias_equals_the_same_model_as_a_formula_fit():
    """A point from three distances (/v1/adjust/network's engine, its own observation
    equations and Jacobians) and the same model written as a formula (symbolic Jacobians):
    the same second-order bias; and it grows with σ as it should (b ∝ σ², value ∝ σ)."""
    from engine.network.adjust import adjust_network

    known = {"A": [0.0, 0.0], "B": [10.0, 0.0], "D": [-10.0, 0.5]}
    P = np.array([5.0, 0.7])
    d0 = np.array([np.linalg.norm(P - np.array(v)) for v in known.values()])
    d = d0 + np.array([0.02, -0.03, 0.01])
    values = {}
    for sigma in (0.01, 0.02):
        net = adjust_network({
            "dimension": 2, "angle_unit": "gon",
            "points": [{"name": k, "coordinates": v, "fixed": True} for k, v in known.items()]
            + [{"name": "P", "coordinates": P.tolist()}],
            "observations": [{"type": "distance", "from": k, "to": "P", "value": float(di)}
                             for k, di in zip(known, d, strict=True)],
            "std_models": {"distance": {"a": sigma, "b": 0.0}}})
        xa = np.array([v[0] for v in known.values()])
        ya = np.array([v[1] for v in known.values()])
        fit = fit_explicit("sqrt((px - xa)**2 + (py - ya)**2)", {"xa": xa, "ya": ya}, d,
                           {"px": P[0], "py": P[1]}, covariance=sigmas(3, sigma))
        np.testing.assert_allclose(net.values, fit.values, atol=1e-9)
        ln, lf = net.summary.linearity, fit.summary.linearity
        np.testing.assert_allclose(ln.bias_theoretical, lf.bias_theoretical, rtol=1e-4,
                                   atol=1e-12)
        assert ln.value == pytest.approx(lf.value, rel=1e-4)
        values[sigma] = ln.value_theoretical
    assert values[0.02] == pytest.approx(2 * values[0.01], rel=1e-3)

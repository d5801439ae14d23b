"""Ellipse fit (seed ch. 23, Horn 3.5 corrected): the conversions and their Jacobians, the
direct solutions, exact recovery with the reference precision from true orthogonal distances,
an independent orthogonal-distance fit (scipy least_squares, foot points by Eberly's robust
bisection), Monte Carlo calibration, the nearly circular case, the bias of a short arc
(geometric vs algebraic), invariance, degeneracies and the API."""

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize, stats

from app.catalog_examples import ELLIPSE2D_EXAMPLE as EXAMPLE
from app.documents.catalog import geometry_document as response
from app.main import app
from engine.covariance import build_covariance
from engine.errors import DegenerateConfiguration, NotEnoughObservations
from engine.groups import Groups
from engine.models import ellipse2d as E  # noqa: N812
from engine.models.ellipse2d import Ellipse2D, GeneralConic, fit_ellipse

ALPHA = 0.001


def rot(th):
    return np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])


def ellipse_points(c=(1.0, -2.0), a=5.0, b=2.0, th=0.4, t=None, n=24):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False) + 0.1 if t is None else t
    return np.c_[a * np.cos(t), b * np.sin(t)] @ rot(th).T + np.asarray(c)


def iso(n, sigma):
    return build_covariance(2 * n, Groups.uniform(n, 2), sigma=sigma)


def polynomial(c, a, b, th):
    """A..F of the ellipse by expanding ((R(−θ)(p − c))₁/a)² + ((R(−θ)(p − c))₂/b)² − 1 —
    written out independently of the engine's conversions."""
    co, si = np.cos(th), np.sin(th)
    A = co * co / a ** 2 + si * si / b ** 2
    C = si * si / a ** 2 + co * co / b ** 2
    B = 2 * co * si * (1 / a ** 2 - 1 / b ** 2)
    x0, y0 = c
    D = -2 * A * x0 - B * y0
    Ee = -2 * C * y0 - B * x0
    F = A * x0 * x0 + B * x0 * y0 + C * y0 * y0 - 1
    return np.array([A, B, C, D, Ee, F])


# -- independent reference: true orthogonal distances -----------------------------------------
def foot_points(P, cx, cy, a, b, th):
    """Nearest ellipse points (Eberly, "Distance from a point to an ellipse": bisection on the
    root of (r0 z0/(s + r0))² + (z1/(s + 1))² = 1 in the first quadrant), vectorised; returns
    the parameter t of each foot point X = c + R(θ)(a cos t, b sin t). Needs a ≥ b."""
    Q = (P - [cx, cy]) @ rot(th)
    sx, sy = np.where(Q[:, 0] < 0, -1.0, 1.0), np.where(Q[:, 1] < 0, -1.0, 1.0)
    y0, y1 = np.abs(Q[:, 0]), np.abs(Q[:, 1])
    z0, z1 = y0 / a, y1 / b
    g = z0 * z0 + z1 * z1 - 1
    r0 = (a / b) ** 2
    n0 = r0 * z0
    s0 = z1 - 1
    s1 = np.where(g < 0, 0.0, np.hypot(n0, z1) - 1)
    for _ in range(200):
        s = 0.5 * (s0 + s1)
        gs = (n0 / (s + r0)) ** 2 + (z1 / (s + 1)) ** 2 - 1
        s0, s1 = np.where(gs > 0, s, s0), np.where(gs > 0, s1, s)
    s = 0.5 * (s0 + s1)
    x0 = r0 * y0 / (s + r0)
    x1 = y1 / (s + 1)
    # y1 = 0 (on the major axis): Eberly's special case
    axis = y1 == 0
    num, den = a * y0, a * a - b * b
    inner = axis & (num < den)
    x0 = np.where(inner, a * np.clip(num / np.where(den > 0, den, 1), 0, 1), np.where(
        axis, a, x0))
    x1 = np.where(inner, b * np.sqrt(np.clip(1 - (x0 / a) ** 2, 0, 1)), np.where(axis, 0.0, x1))
    return np.arctan2(sy * x1 / b, sx * x0 / a)


def orthogonal_residuals(q, P, jac=False):
    """Signed orthogonal distances (positive outside) and, by the envelope theorem, their
    Jacobian w.r.t. q = (cx, cy, a, b, θ): −nᵀ ∂X(t; q)/∂q at the fixed foot parameter t."""
    cx, cy, a, b, th = q
    if b > a:
        a, b, th = b, a, th + np.pi / 2
        swap = True
    else:
        swap = False
    t = foot_points(P, cx, cy, a, b, th)
    R = rot(th)
    X = np.c_[a * np.cos(t), b * np.sin(t)] @ R.T + [cx, cy]
    n = np.c_[np.cos(t) / a, np.sin(t) / b] @ R.T
    n /= np.linalg.norm(n, axis=1)[:, None]
    d = np.einsum("ij,ij->i", n, P - X)
    if not jac:
        return d
    dR = np.array([[-np.sin(th), -np.cos(th)], [np.cos(th), -np.sin(th)]])
    dX = np.stack([np.c_[np.ones_like(t), 0 * t], np.c_[0 * t, np.ones_like(t)],
                   np.c_[np.cos(t), 0 * t] @ R.T, np.c_[0 * t, np.sin(t)] @ R.T,
                   np.c_[a * np.cos(t), b * np.sin(t)] @ dR.T], axis=2)
    J = -np.einsum("ij,ijk->ik", n, dX)
    if swap:
        J[:, [2, 3]] = J[:, [3, 2]]
    return J


def test_the_reference_orthogonal_distance_is_right():
    rng = np.random.default_rng(0)
    q = np.array([1.0, -2.0, 5.0, 2.0, 0.4])
    P = ellipse_points() + rng.normal(0, 0.7, (24, 2))
    d = orthogonal_residuals(q, P)
    # brute force over a dense parametrisation of the ellipse
    tt = np.linspace(0, 2 * np.pi, 200001)
    X = ellipse_points(t=tt)
    brute = np.array([np.min(np.hypot(*(X - p).T)) for p in P])
    np.testing.assert_allclose(np.abs(d), brute, atol=1e-6)
    J = orthogonal_residuals(q, P, jac=True)
    h = 1e-6
    Jn = np.stack([(orthogonal_residuals(q + h * e, P) - orthogonal_residuals(q - h * e, P))
                   / (2 * h) for e in np.eye(5)], axis=1)
    np.testing.assert_allclose(J, Jn, atol=1e-6)


# -- conversions ------------------------------------------------------------------------------
def test_horn_conversion_with_its_errata():
    rng = np.random.default_rng(35)
    for _ in range(20):
        c = rng.uniform(-50, 50, 2)
        a, b = np.sort(rng.uniform(0.5, 20, 2))[::-1]
        th = rng.uniform(-np.pi / 2, np.pi / 2)
        coef = polynomial(c, a, b, th) * rng.uniform(0.1, 10)
        for sign in (1, -1):                           # the conversion is sign invariant
            got = E.ellipse_from_conic(*(sign * coef))
            np.testing.assert_allclose(got[:4], [*c, a, b], rtol=1e-9, atol=1e-9)
            assert np.cos(2 * (got[4] - th)) == pytest.approx(1, abs=1e-12)
            assert -np.pi / 2 < got[4] <= np.pi / 2
        A, B, C, D, Ee, _ = coef
        printed_x0 = (B * Ee - 2 * C * D) / (B * B - 4 * A * C)     # Horn l.716 as printed
        assert printed_x0 == pytest.approx(-c[0], rel=1e-9)          # the erratum: sign
    with pytest.raises(DegenerateConfiguration, match="hyperbola"):
        E.ellipse_from_conic(1, 0, -1, 0, 0, -1)
    with pytest.raises(DegenerateConfiguration, match="imaginary"):
        E.ellipse_from_conic(1, 0, 1, 0, 0, 1)                        # x² + y² + 1 = 0
    with pytest.raises(DegenerateConfiguration, match="parabola"):
        E.ellipse_from_conic(1, 0, 0, 0, -1, 0)


def test_representations_and_their_jacobians():
    rng = np.random.default_rng(23)
    shapes = [(5.0, 2.0, 0.4), (3.0, 3.0, 0.0), (3.0, 2.999, -1.2), (10.0, 0.5, 1.5)]
    for a, b, th in shapes:
        c = rng.uniform(-5, 5, 2)
        x = E.from_centroid_form(*c, a, b, th)
        cf, J = E.centroid_form(x)
        np.testing.assert_allclose(cf[:4], [*c, a, b], rtol=1e-12, atol=1e-12)
        if a != b:
            assert cf[4] == pytest.approx(th, abs=1e-9)
        # T maps the unit circle onto the ellipse: T = R diag(a, b) Rᵀ
        np.testing.assert_allclose(E.radius_matrix(x), rot(th) @ np.diag([a, b]) @ rot(th).T,
                                   atol=1e-12)
        k, Jk = E.spectral_conic(x)
        assert k[0] * k[2] - k[1] ** 2 == pytest.approx(1, abs=1e-12)        # (23.8)
        assert k[0] + k[2] > 0
        pol = polynomial(c, a, b, th)                                        # same conic
        sym = E.polynomial_to_symmetric(*pol)
        np.testing.assert_allclose(k, sym * k[0] / sym[0], rtol=1e-10, atol=1e-10)
        P = ellipse_points(c, a, b, th)
        Z = np.c_[P[:, 0] ** 2, 2 * P.prod(axis=1), P[:, 1] ** 2, 2 * P[:, 0], 2 * P[:, 1],
                  np.ones(len(P))]
        np.testing.assert_allclose(Z @ k, 0, atol=1e-10)
        inside = np.r_[c[0] ** 2, 2 * c[0] * c[1], c[1] ** 2, 2 * c[0], 2 * c[1], 1] @ k
        assert inside < 0
        # (23.39)/(23.40 corrected, 1×5): the constraint gradient annihilates J_σ
        grad = np.array([k[2], -2 * k[1], k[0], 0, 0, 0])
        np.testing.assert_allclose(grad @ Jk, np.zeros(5), atol=1e-10)
        # (23.10)/(23.11): minimal parameters and back
        cm, Jm = E.minimal_conic(x)
        assert cm[1] == pytest.approx((1 - k[0] ** 2 + k[1] ** 2) / (2 * k[0]), abs=1e-10)
        root = np.sqrt(1 + cm[0] ** 2 + cm[1] ** 2)
        np.testing.assert_allclose([root - cm[1], root + cm[1]], [k[0], k[2]], rtol=1e-12)
        sm, Js = E.shape_matrix(x)
        Mtrue = rot(th) @ np.diag([a ** -2, b ** -2]) @ rot(th).T
        np.testing.assert_allclose(sm[2:], [Mtrue[0, 0], Mtrue[0, 1], Mtrue[1, 1]],
                                   rtol=1e-10, atol=1e-12)
        # every analytic Jacobian against central differences
        h = 1e-6 * max(1.0, a) if a == b else min(1e-6 * a, 1e-4 * (a - b))
        for f, Ja, idx in ((E.centroid_form, J, slice(0, 4) if a - b < 1e-2 else slice(None)),
                           (E.spectral_conic, Jk, slice(None)),
                           (E.minimal_conic, Jm, slice(None)),
                           (E.shape_matrix, Js, slice(None))):
            Jn = np.stack([(f(x + h * e)[0] - f(x - h * e)[0]) / (2 * h) for e in np.eye(5)],
                          axis=1)
            np.testing.assert_allclose(Ja[idx], Jn[idx], rtol=1e-6, atol=1e-7)


def test_constraint_jacobians_by_finite_differences():
    rng = np.random.default_rng(7)
    model = Ellipse2D()
    Y = ellipse_points() + rng.normal(0, 0.8, (24, 2))
    for x in (np.array([1.0, -2.0, 3.5, 1.2, -0.7]), np.array([0.3, 0.1, 4.0, 0.0, 0.0])):
        h = 1e-6
        Jx = model.jacobian_x(x, Y)[:, 0, :]
        Jy = model.jacobian_y(x, Y)[:, 0, :]
        Jxn = np.stack([(model.constraint(x + h * e, Y) - model.constraint(x - h * e, Y))[:, 0]
                        / (2 * h) for e in np.eye(5)], axis=1)
        Jyn = np.stack([(model.constraint(x, Y + h * e) - model.constraint(x, Y - h * e))[:, 0]
                        / (2 * h) for e in np.eye(2)], axis=1)
        np.testing.assert_allclose(Jx, Jxn, atol=1e-7)
        np.testing.assert_allclose(Jy, Jyn, atol=1e-7)
    # for a circle the constraint is the orthogonal distance |p − c| − r
    x = np.array([0.3, 0.1, 4.0, 0.0, 0.0])
    np.testing.assert_allclose(model.constraint(x, Y)[:, 0], np.hypot(*(Y - x[:2]).T) - 4,
                               atol=1e-12)
    # and at the ellipse ∂g/∂p is the unit normal, g ≈ the orthogonal distance nearby
    x = E.from_centroid_form(1.0, -2.0, 5.0, 2.0, 0.4)
    P = ellipse_points()
    assert np.allclose(np.linalg.norm(model.jacobian_y(x, P)[:, 0, :], axis=1), 1)
    Pn = P + 1e-4 * rng.normal(size=P.shape)
    np.testing.assert_allclose(model.constraint(x, Pn)[:, 0],
                               orthogonal_residuals([1.0, -2.0, 5.0, 2.0, 0.4], Pn),
                               atol=1e-7)
    # the general conic's constraint (first-order orthogonal distance)
    con = GeneralConic(np.array([0.5, -1.0]), 3.0)
    k = rng.normal(size=6)
    h = 1e-6
    Jk = con.jacobian_x(k, Y)[:, 0, :]
    Jy = con.jacobian_y(k, Y)[:, 0, :]
    Jkn = np.stack([(con.constraint(k + h * e, Y) - con.constraint(k - h * e, Y))[:, 0]
                    / (2 * h) for e in np.eye(6)], axis=1)
    Jyn = np.stack([(con.constraint(k, Y + h * e) - con.constraint(k, Y - h * e))[:, 0]
                    / (2 * h) for e in np.eye(2)], axis=1)
    np.testing.assert_allclose(Jk, Jkn, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(Jy, Jyn, rtol=1e-6, atol=1e-6)


def test_direct_solutions_on_exact_data():
    for c, a, b, th in (((1.0, -2.0), 5.0, 2.0, 0.4), ((3e4, -1e4), 300.0, 299.0, -1.0),
                        ((0.0, 0.0), 1.0, 1.0, 0.0), ((5.0, 5.0), 10.0, 0.3, 1.4)):
        P = ellipse_points(c, a, b, th, n=9)
        x0 = E.direct_ellipse(P, np.ones(9))
        cf = E.centroid_form(x0)[0]
        np.testing.assert_allclose(cf[:4], [*c, a, b], rtol=1e-9, atol=1e-8 * max(a, 1e4))
        if a - b > 1e-3 * a:
            assert np.cos(2 * (cf[4] - th)) == pytest.approx(1, abs=1e-12)
        m, s = E.conditioning(P, np.ones(9))
        assert E.conic_type(E.taubin((P - m) / s, np.ones(9))) == "ellipse"
    u = np.linspace(-1, 1, 9)
    H = np.c_[2 * np.cosh(u), np.sinh(u)]
    m, s = E.conditioning(H, np.ones(9))
    assert E.conic_type(E.taubin((H - m) / s, np.ones(9))) == "hyperbola"
    assert E.conic_type([1, 0, 0, 0, 0, -1]) == "parallel lines"          # x² = 1
    assert E.conic_type([0, 1, 0, 0, 0, 0]) == "pair of lines"            # xy = 0
    assert E.conic_type([1, 0, 1, 0, 0, 0]) == "point"


# -- the fit ----------------------------------------------------------------------------------
@pytest.mark.parametrize("c,a,b,th", [((1.0, -2.0), 5.0, 2.0, 0.4), ((3e4, -1e4), 80.0, 30.0,
                                                                        -2.0),
                                      ((0.0, 0.0), 10.0, 0.5, 1.5), ((2.0, 1.0), 3.0, 2.99, 0.7)])
def test_exact_recovery_and_the_reference_precision(c, a, b, th):
    P = ellipse_points(c, a, b, th, t=np.linspace(0, 2 * np.pi, 16, endpoint=False) + 0.3)
    r = fit_ellipse(P, iso(16, 0.01))
    ell = r.geometry["ellipse"]
    np.testing.assert_allclose(ell["center"].value, c, rtol=1e-10, atol=1e-9 * a)
    np.testing.assert_allclose(ell["semi_axes"].value, [a, b], rtol=1e-10)
    th_n = (th + np.pi / 2) % np.pi - np.pi / 2
    assert ell["angle"].value == pytest.approx(th_n, abs=1e-9)
    # independent: Σ = σ² (JᵀJ)⁻¹ with J = ∂(orthogonal distance)/∂(cx, cy, a, b, θ)
    J = orthogonal_residuals([*c, a, b, th_n], P, jac=True)
    S = 1e-4 * np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(ell.covariance, S, rtol=1e-6,
                               atol=1e-9 * np.abs(S).max())
    assert ell["angle_determined"] is (a - b > 0.1)


def test_agrees_with_an_independent_orthogonal_distance_fit():
    rng = np.random.default_rng(4)
    for c, a, b, th, t in (((1.0, -2.0), 5.0, 2.0, 0.4, np.linspace(0, 2 * np.pi, 20)),
                           ((0.0, 0.0), 4.0, 3.0, -0.3, np.linspace(0.5, 3.5, 15))):
        P = ellipse_points(c, a, b, th, t=t) + rng.normal(0, 0.03, (len(t), 2))
        r = fit_ellipse(P, iso(len(t), 0.03))
        q0 = [*np.mean(P, axis=0), 1.5 * a, 0.6 * b, th + 0.1]
        ind = optimize.least_squares(orthogonal_residuals, q0, args=(P,),
                                     jac=lambda q, P: orthogonal_residuals(q, P, jac=True),
                                     xtol=1e-15, ftol=1e-15, gtol=1e-15)
        q = ind.x
        if q[3] > q[2]:
            q[2], q[3], q[4] = q[3], q[2], q[4] + np.pi / 2
        q[4] = (q[4] + np.pi / 2) % np.pi - np.pi / 2
        ell = r.geometry["ellipse"]
        got = np.r_[ell["center"].value, ell["semi_axes"].value, ell["angle"].value]
        np.testing.assert_allclose(got, q, atol=1e-8)
        assert r.variance_factor.omega == pytest.approx(2 * ind.cost / 0.03 ** 2, rel=1e-8)
        # the fitted points are the foot points
        np.testing.assert_allclose(orthogonal_residuals(q, r.fitted.reshape(-1, 2)), 0,
                                   atol=1e-9)


def test_monte_carlo_calibration_with_correlated_point_covariances():
    rng = np.random.default_rng(23)
    truth = np.array([1.0, -2.0, 5.0, 2.0, 0.4])
    P0 = ellipse_points()
    n = len(P0)
    # a different correlated 2×2 covariance per point
    blocks = []
    for _ in range(n):
        Rm = rot(rng.uniform(0, np.pi))
        blocks.append(Rm @ np.diag(rng.uniform(0.005, 0.02, 2) ** 2) @ Rm.T)
    blocks = np.array(blocks)
    cov = build_covariance(2 * n, Groups.uniform(n, 2), blocks=list(blocks))
    Lb = np.linalg.cholesky(blocks)
    ref = fit_ellipse(P0, cov)
    C_ell = ref.geometry["ellipse"].covariance
    C_min = ref.geometry["conic_minimal"].covariance
    m_true = ref.geometry["conic_minimal"]["coefficients"].value
    K = 300
    est, mins, vf = [], [], []
    for _ in range(K):
        P = P0 + np.einsum("nij,nj->ni", Lb, rng.normal(size=(n, 2)))
        r = fit_ellipse(P, cov)
        g = r.geometry
        ell = g["ellipse"]
        est.append(np.r_[ell["center"].value, ell["semi_axes"].value,
                         ell["angle"].value])
        mins.append(g["conic_minimal"]["coefficients"].value)
        vf.append(r.variance_factor.estimate)
    est, mins = np.array(est), np.array(mins)
    R = 2 * n - n - 5
    lo, hi = stats.chi2.ppf([ALPHA / 2, 1 - ALPHA / 2], K * R) / (K * R)
    assert lo < np.mean(vf) < hi
    for X, C, mean in ((est, C_ell, truth), (mins, C_min, m_true)):
        L = np.linalg.cholesky(C)
        z = np.linalg.solve(L, (X - mean).T)
        lo, hi = stats.chi2.ppf([ALPHA / 2, 1 - ALPHA / 2], K * 5)
        assert lo < np.sum(z * z) < hi
        bias = X.mean(axis=0) - mean
        assert K * bias @ np.linalg.solve(C, bias) < stats.chi2.ppf(1 - ALPHA, 5)


def test_nearly_circular_no_crash_no_nan_and_calibrated_invariants():
    rng = np.random.default_rng(5)
    n, sigma = 20, 0.01
    for a, b in ((3.0, 3.0), (3.0, 2.998)):
        P0 = ellipse_points((2.0, 1.0), a, b, 0.7, n=n)
        ref = fit_ellipse(P0, iso(n, sigma))
        truth = np.array([2.0, 1.0, (a + b) / 2])
        C = ref.covariance_theoretical[:3, :3]                 # (cx, cy, ρ): regular
        Ce = ref.covariance_theoretical[3:, 3:]
        K = 150
        est, X, determined = [], [], []
        for k in range(K):
            r = fit_ellipse(P0 + rng.normal(0, sigma, P0.shape), iso(n, sigma))
            ell = r.geometry["ellipse"]
            est.append(r.values[:3])
            X.append(ell["circularity_test"]["statistic"])
            determined.append(ell["angle_determined"])
            if k < 5:                   # the whole response: finite, JSON without null
                doc = response(r)
                text = json.dumps(doc["geometry"])
                assert "NaN" not in text and "Infinity" not in text
                assert ell["angle"].std <= E.ANGLE_STD_CAP + 1e-12
                assert any("circle" in m for m in doc["summary"]["messages"])
        est = np.array(est)
        z = np.linalg.solve(np.linalg.cholesky(C), (est - truth).T)
        lo, hi = stats.chi2.ppf([ALPHA / 2, 1 - ALPHA / 2], 3 * K)
        assert lo < np.sum(z * z) < hi
        # circularity statistic: χ²₂ with the non-centrality of the true ellipticity
        lam = K * float(ref.values[3:] @ np.linalg.solve(Ce, ref.values[3:]))
        lo, hi = stats.ncx2.ppf([ALPHA / 2, 1 - ALPHA / 2], 2 * K, max(lam, 1e-12))
        assert lo < np.sum(X) < hi
        assert np.mean(determined) < 0.05
    # the exact circle: the angle is capped, not NaN, and the flag says so
    ell = ref.geometry["ellipse"]
    r = fit_ellipse(ellipse_points((2.0, 1.0), 3.0, 3.0, 0.0, n=n), iso(n, sigma))
    ell = r.geometry["ellipse"]
    assert ell["angle_determined"] is False
    assert ell["angle"].std == pytest.approx(E.ANGLE_STD_CAP)
    assert np.isfinite(ell.covariance).all()


def test_short_arc_geometric_fit_unbiased_where_the_algebraic_one_is_not():
    rng = np.random.default_rng(11)
    t = np.pi / 2 + np.linspace(-1.2, 1.2, 20)              # 137° of the flat side
    P0 = ellipse_points((0.0, 0.0), 5.0, 2.0, 0.0, t=t)
    sigma = 0.02
    truth = np.array([0.0, 0.0, 5.0, 2.0])
    C = fit_ellipse(P0, iso(20, sigma)).geometry["ellipse"].covariance[:4, :4]
    K = 150
    geo, alg = [], []
    for _ in range(K):
        P = P0 + rng.normal(0, sigma, P0.shape)
        ell = fit_ellipse(P, iso(20, sigma)).geometry["ellipse"]
        geo.append(np.r_[ell["center"].value, ell["semi_axes"].value])
        alg.append(E.centroid_form(E.direct_ellipse(P, np.ones(20)))[0][:4])
    geo, alg = np.array(geo), np.array(alg)
    bias = geo.mean(axis=0) - truth
    assert K * bias @ np.linalg.solve(C, bias) < stats.chi2.ppf(1 - ALPHA, 4)
    # the algebraic (Halíř–Flusser) fit shrinks the ellipse: a and b biased by > 5 s.e.
    z_alg = (alg.mean(axis=0) - truth) / (alg.std(axis=0, ddof=1) / np.sqrt(K))
    assert z_alg[2] < -5 and z_alg[3] < -5
    z_geo = bias / (geo.std(axis=0, ddof=1) / np.sqrt(K))
    assert np.all(np.abs(z_geo) < 3.5)


@settings(max_examples=20, deadline=None)
@given(angle=st.floats(-np.pi, np.pi), scale=st.floats(0.1, 10.0),
       shift=st.tuples(st.floats(-100, 100), st.floats(-100, 100)), seed=st.integers(0, 999))
def test_a_similarity_of_the_points_moves_the_ellipse_alike(angle, scale, shift, seed):
    rng = np.random.default_rng(seed)
    P = ellipse_points(n=14) + rng.normal(0, 0.01, (14, 2))
    Rm = rot(angle)
    Q = scale * P @ Rm.T + np.array(shift)
    a, b = fit_ellipse(P, iso(14, 0.01)), fit_ellipse(Q, iso(14, 0.01 * scale))
    ea, eb = a.geometry["ellipse"], b.geometry["ellipse"]
    np.testing.assert_allclose(eb["center"].value, scale * Rm @ ea["center"].value + shift,
                               atol=1e-7 * (1 + scale * 10))
    np.testing.assert_allclose(eb["semi_axes"].value, scale * ea["semi_axes"].value,
                               rtol=1e-8)
    assert np.cos(2 * (eb["angle"].value - ea["angle"].value - angle)) == pytest.approx(
        1, abs=1e-10)
    np.testing.assert_allclose(eb["semi_axes"].std, scale * ea["semi_axes"].std,
                               rtol=1e-6)
    assert eb["angle"].std == pytest.approx(ea["angle"].std, rel=1e-6)
    # the ellipticity vector turns by 2φ, ρ scales
    e2 = np.array([[np.cos(2 * angle), -np.sin(2 * angle)], [np.sin(2 * angle),
                                                             np.cos(2 * angle)]])
    np.testing.assert_allclose(b.values[3:], scale * e2 @ a.values[3:], atol=1e-8 * scale)
    assert b.variance_factor.estimate == pytest.approx(a.variance_factor.estimate, rel=1e-6)
    np.testing.assert_allclose(b.diagnostics.test_statistic, a.diagnostics.test_statistic,
                               rtol=1e-5, atol=1e-8)
    p = rng.permutation(14)
    c = fit_ellipse(P[p], iso(14, 0.01))
    np.testing.assert_allclose(c.diagnostics.redundancy, a.diagnostics.redundancy[p], rtol=1e-7)
    np.testing.assert_allclose(c.diagnostics.test_statistic, a.diagnostics.test_statistic[p],
                               rtol=1e-6, atol=1e-9)


def test_degenerate_inputs_are_named():
    rng = np.random.default_rng(3)
    t = np.linspace(-3, 3, 25)
    line = np.c_[t, 2 * t + 1]
    with pytest.raises(DegenerateConfiguration, match="collinear"):
        fit_ellipse(line, iso(25, 0.01))
    with pytest.raises(DegenerateConfiguration, match="nearly collinear") as info:
        fit_ellipse(line + rng.normal(0, 0.01, line.shape), iso(25, 0.01))
    assert "line" in info.value.extra["conic_type"]
    u = np.linspace(-1.2, 1.2, 20)
    branch = np.c_[2 * np.cosh(u), np.sinh(u)]                      # x²/4 − y² = 1
    for P in (branch, branch + rng.normal(0, 0.01, branch.shape),
              np.r_[branch, -branch[::2]] + rng.normal(0, 0.01, (30, 2))):
        with pytest.raises(DegenerateConfiguration, match="hyperbola") as info:
            fit_ellipse(P, iso(len(P), 0.01))
        assert info.value.extra["conic_type"] == "hyperbola"
    with pytest.raises(DegenerateConfiguration, match="parabola"):
        fit_ellipse(np.c_[t, 0.3 * t ** 2], iso(25, 0.01))
    with pytest.raises(DegenerateConfiguration, match="coincide"):
        fit_ellipse(np.ones((6, 2)), iso(6, 0.01))
    with pytest.raises(NotEnoughObservations):
        fit_ellipse(ellipse_points(n=4), iso(4, 0.01))
    # an "ellipse" whose minor axis is at the noise level wraps noisy, nearly collinear points
    P = ellipse_points((0, 0), 5.0, 0.01, 0.3, n=30) + rng.normal(0, 0.01, (30, 2))
    with pytest.raises(DegenerateConfiguration, match="not resolved") as info:
        fit_ellipse(P, iso(30, 0.01))
    assert info.value.extra["conic_type"] == "line"
    # a thin ellipse well above the noise is an ellipse, not a line
    P = ellipse_points((0, 0), 10.0, 0.2, 0.3, n=30) + rng.normal(0, 0.005, (30, 2))
    r = fit_ellipse(P, iso(30, 0.005))
    assert r.geometry["ellipse"]["semi_axes"].value[1] == pytest.approx(0.2,
                                                                                      abs=0.01)


def test_api_ellipse2d():
    client = TestClient(app)
    res = client.post("/v1/fit/ellipse2d", json=EXAMPLE)
    assert res.status_code == 200
    doc = res.json()
    P = np.array(EXAMPLE["points"])
    ind = optimize.least_squares(orthogonal_residuals, [410, 300, 80, 50, 0.5], args=(P,),
                                 jac=lambda q, P: orthogonal_residuals(q, P, jac=True),
                                 xtol=1e-15, ftol=1e-15, gtol=1e-15)
    ell = doc["geometry"]["ellipse"]
    got = np.r_[ell["center"]["value"], ell["semi_axes"]["value"], ell["angle"]["value"]]
    np.testing.assert_allclose(got, ind.x, atol=1e-7)
    assert ell["order"] == ["center[0]", "center[1]", "semi_axes[0]", "semi_axes[1]", "angle"]
    assert doc["parameters"]["names"] == ["cx", "cy", "rho", "e1", "e2"]
    assert set(doc["representation"]) == {"parameters", "ellipse", "conic", "conic_minimal",
                                          "shape_matrix"}
    k = np.array(doc["geometry"]["conic"]["coefficients"]["value"])
    assert k[0] * k[2] - k[1] ** 2 == pytest.approx(1)
    assert np.linalg.matrix_rank(doc["geometry"]["conic"]["covariance"]["theoretical"],
                                 tol=1e-10) == 5
    assert len(doc["diagnostics"]) == len(P)
    assert doc["summary"]["verdict"] == "ok"
    circle = {"points": ellipse_points((0, 0), 2.0, 2.0, 0.0, n=12).tolist(),
              "covariance": {"sigma": 0.01}}
    doc = client.post("/v1/fit/ellipse2d", json=circle).json()
    assert doc["geometry"]["ellipse"]["angle_determined"] is False
    assert doc["geometry"]["ellipse"]["angle"]["std"] == pytest.approx(E.ANGLE_STD_CAP)
    start = dict(zip(["cx", "cy", "rho", "e1", "e2"], [0.1, -0.1, 1.8, 0.1, 0.0], strict=True))
    doc2 = client.post("/v1/fit/ellipse2d", json={**circle, "start": start}).json()
    np.testing.assert_allclose(doc2["parameters"]["values"], doc["parameters"]["values"],
                               atol=1e-9)
    # a start that runs away is restarted from the maximum-likelihood general conic
    doc3 = client.post("/v1/fit/ellipse2d", json={**EXAMPLE, "start": {
        "cx": 0.0, "cy": 0.0, "rho": 1.0, "e1": 0.0, "e2": 0.0}}).json()
    np.testing.assert_allclose(doc3["parameters"]["values"], res.json()["parameters"]["values"],
                               atol=1e-7)
    assert any("restarted" in m for m in doc3["summary"]["messages"])
    t = np.linspace(-3, 3, 10)
    bad = client.post("/v1/fit/ellipse2d", json={"points": np.c_[t, t].tolist()})
    assert bad.status_code == 422 and bad.json()["code"] == "degenerate_configuration"
    u = np.linspace(-1, 1, 10)
    bad = client.post("/v1/fit/ellipse2d", json={"points": np.c_[2 * np.cosh(u),
                                                                 np.sinh(u)].tolist()})
    assert bad.status_code == 422 and bad.json()["conic_type"] == "hyperbola"
    bad = client.post("/v1/fit/ellipse2d", json={"points": [[0, 0], [1, 0], [0, 1], [1, 1]]})
    assert bad.json()["code"] == "not_enough_observations"
    bad = client.post("/v1/fit/ellipse2d", json={**EXAMPLE, "covariance": {"sigmas": [0.1]}})
    assert bad.json()["code"] == "invalid_input"

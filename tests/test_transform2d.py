"""Plane transformations from point pairs (seed ch. 6.4–6.5, ch. 24): exact recovery of every
kind, the seed's five-point similarity, agreement with independent linear and non-linear
solutions, Monte Carlo calibration (source fixed and observed), composition with a rigid
motion of the target, the homography's transferred-point covariance, degeneracies, the API."""

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize, stats

from app.main import app
from app.routers.transform2d import EXAMPLE, EXAMPLE_HOMOGRAPHY
from engine.covariance import build_covariance
from engine.errors import DegenerateConfiguration
from engine.gauss_markov import adjust_linear
from engine.groups import Groups
from engine.models.transform2d import Homography2D, hartley, model_for
from engine.models.transforms_common import fit_transform

KINDS = ("rigid", "similarity", "affine", "homography")
TRUTH = {"rigid": [0.7, 3.0, -2.0], "similarity": [2.0, 0.5, 3.0, -2.0],
         "affine": [1.2, 0.3, -0.2, 0.8, 3.0, -2.0]}
H_TRUE = np.array([[1.1, 0.1, 3.0], [-0.2, 0.9, 1.0], [0.01, 0.02, 1.0]])
SRC = np.array([[-7.0, 7.0], [1.0, 1.0], [2.0, 2.0], [-1.0, -2.0], [-2.0, -1.0], [5.0, -6.0],
                [6.0, 4.0], [-4.0, -6.0]])


def iso(n, sigma, d=2):
    return build_covariance(n * d, Groups.uniform(n, d), sigma=sigma)


def blocks(B):
    n, d, _ = B.shape
    return build_covariance(n * d, Groups.uniform(n, d), blocks=list(B))


def truth(kind):
    if kind == "homography":
        return H_TRUE.ravel()
    return np.array(TRUTH[kind], dtype=float)


def mapped(kind, P):
    """Independent forward maps (not the models' apply)."""
    x = truth(kind)
    if kind == "rigid":
        c, s = np.cos(x[0]), np.sin(x[0])
        return P @ np.array([[c, -s], [s, c]]).T + x[1:]
    if kind == "similarity":
        a, b, c, d = x
        return np.c_[a * P[:, 0] - b * P[:, 1] + c, b * P[:, 0] + a * P[:, 1] + d]
    if kind == "affine":
        return P @ x[:4].reshape(2, 2).T + x[4:]
    W = np.c_[P, np.ones(len(P))] @ H_TRUE.T
    return W[:, :2] / W[:, 2:]


def unit_h(H):
    h = np.ravel(H) / np.linalg.norm(H)
    return h if np.linalg.det(H) > 0 else -h


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("observed", [False, True])
def test_exact_recovery(kind, observed):
    T = mapped(kind, SRC)
    n = len(SRC)
    r = fit_transform(model_for(kind), SRC, T, iso(n, 0.01) if observed else None, iso(n, 0.01))
    expected = unit_h(H_TRUE) if kind == "homography" else truth(kind)
    np.testing.assert_allclose(r.values, expected, atol=1e-10)
    assert r.variance_factor.omega < 1e-12
    assert r.variance_factor.redundancy == 2 * n - (8 if kind == "homography" else
                                                    len(truth(kind)))
    assert np.abs(r.residuals).max() < 1e-9
    if not observed:                                  # the fixed source is never corrected
        np.testing.assert_array_equal(r.residuals.reshape(n, 4)[:, :2], 0.0)


def test_the_seed_five_point_similarity_through_the_api():
    doc = TestClient(app).post("/v1/fit/transform2d", json=EXAMPLE).json()
    # seed Example 6.4.24; σ̂0² from the printed data (the seed prints 0.7863, see
    # tests/test_seed_similarity.py)
    np.testing.assert_allclose(doc["parameters"]["values"], [1.9986, 0.4996, 3.0023, -1.9899],
                               atol=5e-5)
    assert doc["variance_factor"]["estimate"] == pytest.approx(0.6190, abs=5e-5)
    assert doc["variance_factor"]["redundancy"] == 6
    np.testing.assert_allclose(doc["parameters"]["std"], [0.0010, 0.0010, 0.0049, 0.0049],
                               atol=5e-5)                                           # (6.81)
    # the residuals of the target points (6.69); source points untouched
    res = np.array([g["residual"] for g in doc["diagnostics"]])
    np.testing.assert_allclose(res, [[-0.0008, 0.0030], [-0.0019, -0.0038], [-0.0022, 0.0027],
                                     [-0.0079, 0.0061], [0.0129, -0.0080]], atol=6e-5)
    assert doc["summary"]["max_sensitivity"]["value"] == pytest.approx(2.26936, abs=1e-5)
    assert doc["summary"]["max_sensitivity_of_interest"]["value"] == pytest.approx(0.63752,
                                                                                  abs=1e-5)
    sim = doc["geometry"]["similarity"]
    a, b = doc["parameters"]["values"][:2]
    assert sim["scale"]["value"] == pytest.approx(np.hypot(a, b), rel=1e-12)
    assert sim["angle"]["value"] == pytest.approx(np.arctan2(b, a), rel=1e-12)
    # with a = λ cos φ, b = λ sin φ and Σ_ab = σ_a² I (6.80): σ_λ = σ_a, σ_φ = σ_a / λ
    sa = doc["parameters"]["std"][0]
    assert sim["scale"]["std"] == pytest.approx(sa, rel=1e-9)
    assert sim["angle"]["std"] == pytest.approx(sa / np.hypot(a, b), rel=1e-9)
    assert doc["representation"]["similarity"]["order"] == ["scale", "angle", "translation[0]",
                                                            "translation[1]"]


def _linear_design(kind, P):
    X, Y = P[:, 0], P[:, 1]
    o, z = np.ones_like(X), np.zeros_like(X)
    if kind == "similarity":
        return np.stack([np.c_[X, -Y, o, z], np.c_[Y, X, z, o]], axis=1)
    return np.stack([np.c_[X, Y, z, z, o, z], np.c_[z, z, X, Y, z, o]], axis=1)


@pytest.mark.parametrize("kind", ["similarity", "affine"])
def test_fixed_source_agrees_with_an_independent_linear_solve(kind):
    rng = np.random.default_rng(11)
    n = len(SRC)
    G = rng.normal(size=(n, 2, 2)) * 0.01
    B = G @ np.swapaxes(G, 1, 2) + 1e-5 * np.eye(2)            # correlated, anisotropic
    T = mapped(kind, SRC) + np.einsum("nij,nj->ni", np.linalg.cholesky(B), rng.normal(
        size=(n, 2)))
    r = fit_transform(model_for(kind), SRC, T, None, blocks(B))
    A = _linear_design(kind, SRC)
    W = np.linalg.inv(B)
    N = np.einsum("nau,nab,nbv->uv", A, W, A)
    x = np.linalg.solve(N, np.einsum("nau,nab,nb->u", A, W, T))
    v = np.einsum("nau,u->na", A, x) - T
    np.testing.assert_allclose(r.values, x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(r.covariance_theoretical, np.linalg.inv(N), rtol=1e-8,
                               atol=1e-16)
    omega = np.einsum("na,nab,nb->", v, W, v)
    assert r.variance_factor.omega == pytest.approx(omega, rel=1e-8)
    np.testing.assert_allclose(r.residuals.reshape(n, 4)[:, 2:], v, atol=1e-12)
    # the self-diagnosis equals the Gauss–Markov model's, with the same signs
    g = Groups.uniform(n, 2)
    lin = adjust_linear(A.reshape(-1, A.shape[-1]), T.ravel(),
                        covariance=build_covariance(2 * n, g, blocks=list(B)), groups=g)
    for name in ("redundancy", "test_statistic", "mdb", "sensitivity", "estimated_error"):
        np.testing.assert_allclose(getattr(r.diagnostics, name), getattr(lin.diagnostics, name),
                                   rtol=1e-7, atol=1e-12, err_msg=name)


def _reprojection(h8, P):
    H = np.append(h8, 1.0).reshape(3, 3)
    W = np.c_[P, np.ones(len(P))] @ H.T
    return W[:, :2] / W[:, 2:]


def test_homography_agrees_with_independent_least_squares_fits():
    rng = np.random.default_rng(24)
    n = len(SRC)
    P = SRC * 40 + 300                                   # pixel-like coordinates
    Hp = np.array([[0.9, 0.05, 12.0], [-0.04, 1.1, -7.0], [2e-4, -1e-4, 1.0]])
    W = np.c_[P, np.ones(n)] @ Hp.T
    Q = W[:, :2] / W[:, 2:] + rng.normal(0, 0.5, (n, 2))
    # source fixed: reprojection error in the target, H with h33 = 1
    r = fit_transform(Homography2D(), P, Q, None, iso(n, 0.5))
    ind = optimize.least_squares(lambda h: ((_reprojection(h, P) - Q) / 0.5).ravel(),
                                 (Hp / Hp[2, 2]).ravel()[:8], x_scale="jac", xtol=1e-15,
                                 ftol=1e-15, gtol=1e-15)
    h33 = r.geometry["homography_h33"]
    # agreement far below the precision (least_squares stops ~1e-6 σ short: our Ω is lower)
    assert np.max(np.abs(h33["matrix"].value[:8] - ind.x) / h33["matrix"].std[:8]) < 1e-4
    assert r.variance_factor.omega == pytest.approx(2 * ind.cost, rel=1e-9)
    assert r.variance_factor.omega <= 2 * ind.cost * (1 + 1e-12)
    C = np.linalg.inv(ind.jac.T @ ind.jac)
    np.testing.assert_allclose(h33.covariance[:8, :8], C, rtol=1e-5,
                               atol=1e-6 * np.abs(C).max())
    # both observed: the gold-standard bundle over H and the fitted source points
    r2 = fit_transform(Homography2D(), P, Q, iso(n, 0.3), iso(n, 0.5))

    def res(z):
        Pf = z[8:].reshape(n, 2)
        return np.r_[((Pf - P) / 0.3).ravel(), ((_reprojection(z[:8], Pf) - Q) / 0.5).ravel()]

    ind2 = optimize.least_squares(res, np.r_[ind.x, P.ravel()], x_scale="jac", xtol=1e-15,
                                  ftol=1e-15, gtol=1e-15)
    h33 = r2.geometry["homography_h33"]
    assert np.max(np.abs(h33["matrix"].value[:8] - ind2.x[:8]) / h33["matrix"].std[:8]) \
        < 1e-4
    assert r2.variance_factor.omega == pytest.approx(2 * ind2.cost, rel=1e-8)
    assert r2.variance_factor.omega <= 2 * ind2.cost * (1 + 1e-12)
    C2 = np.linalg.inv(ind2.jac.T @ ind2.jac)[:8, :8]
    np.testing.assert_allclose(h33.covariance[:8, :8], C2, rtol=1e-4,
                               atol=1e-5 * np.abs(C2).max())
    np.testing.assert_allclose(r2.fitted.reshape(n, 4)[:, :2], ind2.x[8:].reshape(n, 2),
                               atol=1e-6)


def test_homography_conditioning():
    rng = np.random.default_rng(3)
    P, Q = rng.uniform(0, 500, (6, 2)), rng.uniform(-50, 900, (6, 2))
    M1 = hartley(P)
    Pc = np.c_[P, np.ones(6)] @ M1.T
    assert np.allclose(Pc[:, :2].mean(axis=0), 0, atol=1e-12)
    assert np.mean(np.hypot(*Pc[:, :2].T)) == pytest.approx(np.sqrt(2))
    m = Homography2D()
    r = fit_transform(m, P, Q)
    M1, M2 = m.conditioning()
    np.testing.assert_allclose(M1, hartley(P), rtol=1e-12)
    np.testing.assert_allclose(M2, hartley(Q), rtol=1e-12)
    # the reported H is M₂⁻¹ H̄ M₁ (the row-major Kronecker form of Algorithm 4, step 5)
    hb = r.extras["ambient_parameters"]
    H = np.linalg.inv(M2) @ hb.reshape(3, 3) @ M1
    np.testing.assert_allclose(r.values, H.ravel() / np.linalg.norm(H), rtol=1e-12)
    # the homography maps the source points in the given coordinates like the model
    np.testing.assert_allclose(_apply_h(r.values, P), m.transform(hb, P), rtol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_report_jacobians_by_finite_differences(kind):
    """∂(parameters in the given coordinates)/∂(tangent corrections of the centred ones)."""
    rng = np.random.default_rng(9)
    m = model_for(kind)
    S = SRC * 30 + 1000.0
    fit_transform(m, S, mapped(kind, SRC) * 30 + 2000.0)
    inner = m.inner_space()
    x = inner.normalise(m.initial(S - m.m_s, mapped(kind, SRC) * 30 + 2000 - m.m_t,
                                  np.ones(len(S)), 0.001) + rng.normal(0, 1e-3, inner.size))
    Rj = m.report_jacobian(x)
    eps = 1e-6
    for k in range(inner.tangent_size):
        e = np.zeros(inner.tangent_size)
        e[k] = eps
        fd = (m.report(inner.plus(x, e)) - m.report(inner.plus(x, -e))) / (2 * eps)
        np.testing.assert_allclose(Rj[:, k], fd, rtol=1e-6, atol=1e-7 * np.abs(Rj).max())


@pytest.mark.parametrize("kind", KINDS)
def test_jacobians_by_finite_differences(kind):
    rng = np.random.default_rng(5)
    m = model_for(kind)
    S = SRC + rng.normal(0, 0.3, SRC.shape)
    x = m.initial(S, mapped(kind, SRC), np.ones(len(S)), 0.001)
    x = m.inner_space().normalise(x + rng.normal(0, 0.01, x.size))
    eps = 1e-6
    Jx, Jp = m.jacobian_x(x, S), m.jacobian_p(x, S)
    for k in range(x.size):
        e = np.zeros(x.size)
        e[k] = eps
        np.testing.assert_allclose(Jx[:, :, k], (m.apply(x + e, S) - m.apply(x - e, S)) / (
            2 * eps), rtol=1e-6, atol=1e-6)
    for k in range(2):
        E = np.zeros_like(S)
        E[:, k] = eps
        np.testing.assert_allclose(Jp[:, :, k], (m.apply(x, S + E) - m.apply(x, S - E)) / (
            2 * eps), rtol=1e-6, atol=1e-6)
    # geometry blocks: ∂q/∂(report coordinates) along the tangent corrections
    r = fit_transform(m, S, mapped(kind, SRC), None, iso(len(S), 0.01))
    xa = r.extras["ambient_parameters"]
    sp = m.inner_space()
    Rj = m.report_jacobian(xa)
    for b in m.geometry(xa, r):
        for k in range(sp.tangent_size):
            e = np.zeros(sp.tangent_size)
            e[k] = eps
            bp = {c.name: c.values for c in m.geometry(sp.plus(xa, e), r)}[b.name]
            bm = {c.name: c.values for c in m.geometry(sp.plus(xa, -e), r)}[b.name]
            d = (bp - bm) / (2 * eps)
            np.testing.assert_allclose(b.jacobian @ Rj[:, k], d, rtol=1e-5, atol=1e-6,
                                       err_msg=b.name)


def _whitened_sum(X, mean, C):
    L = np.linalg.cholesky(C)
    z = np.linalg.solve(L, (X - mean).T)
    return float(np.sum(z * z))


@pytest.mark.parametrize("observed", [False, True])
def test_monte_carlo_calibration_of_the_rigid_motion(observed):
    rng = np.random.default_rng(62 + observed)
    K, n, s_src, s_tgt = 300, len(SRC), 0.02, 0.01
    x0 = truth("rigid")
    T0 = mapped("rigid", SRC)
    cs = iso(n, s_src) if observed else None
    ct = iso(n, s_tgt)
    ref = fit_transform(model_for("rigid"), SRC, T0, cs, ct)
    C = ref.covariance_theoretical
    est, vf = [], []
    for _ in range(K):
        S = SRC + (rng.normal(0, s_src, SRC.shape) if observed else 0)
        r = fit_transform(model_for("rigid"), S, T0 + rng.normal(0, s_tgt, T0.shape), cs, ct)
        est.append(r.values)
        vf.append(r.variance_factor.estimate)
    est = np.array(est)
    R = 2 * n - 3
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], K * R) / (K * R)
    assert lo < np.mean(vf) < hi
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], 3 * K)
    assert lo < _whitened_sum(est, x0, C) < hi
    bias = est.mean(axis=0) - x0
    assert K * bias @ np.linalg.solve(C, bias) < stats.chi2.ppf(0.999, 3)


def test_monte_carlo_of_the_transferred_point_covariance_of_a_homography():
    """Both point sets observed (σ_s = 0.3, σ_t = 0.5 px) and the transfer point itself
    uncertain (σ = 0.2 px): the predicted 2×2 covariance against the scatter of K fits."""
    rng = np.random.default_rng(2024)
    n, K = 8, 250
    P = SRC * 40 + 300
    Hp = np.array([[0.9, 0.05, 12.0], [-0.04, 1.1, -7.0], [2e-4, -1e-4, 1.0]])
    W = np.c_[P, np.ones(n)] @ Hp.T
    Q = W[:, :2] / W[:, 2:]
    x_new = np.array([[650.0, 600.0]])                  # beyond the pairs: H dominates
    w_new = np.c_[x_new, 1.0] @ Hp.T
    q_true = w_new[0, :2] / w_new[0, 2]
    cs, ct, cp = iso(n, 0.3), iso(n, 0.5), iso(1, 0.1)
    ref = fit_transform(Homography2D(), P, Q, cs, ct, transfer=x_new, transfer_covariance=cp)
    C = ref.geometry["transfer"].covariance[0]
    np.testing.assert_allclose(ref.geometry["transfer"].points[0], q_true,
                               rtol=1e-10)
    out, vf = [], []
    for _ in range(K):
        r = fit_transform(Homography2D(), P + rng.normal(0, 0.3, P.shape),
                          Q + rng.normal(0, 0.5, Q.shape), cs, ct)
        pt = x_new + rng.normal(0, 0.1, (1, 2))
        out.append(_apply_h(r.values, pt)[0])
        vf.append(r.variance_factor.estimate)
    out = np.array(out)
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], 2 * K)
    assert lo < _whitened_sum(out, q_true, C) < hi
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], K * (2 * n - 8)) / (K * (2 * n - 8))
    assert lo < np.mean(vf) < hi
    # the transformation's part alone: J_h Σ_hh J_hᵀ from the reported covariance of h, and
    # the point's part J_p Σ_pp J_pᵀ (J by finite differences of the mapping)
    ref0 = fit_transform(Homography2D(), P, Q, cs, ct, transfer=x_new)
    C0 = ref0.geometry["transfer"].covariance[0]
    h, eps = ref0.values, 1e-7
    Jh = np.stack([(_apply_h(h + eps * e, x_new) - _apply_h(h - eps * e, x_new))[0] / (2 * eps)
                   for e in np.eye(9)], axis=1)
    np.testing.assert_allclose(C0, Jh @ ref0.covariance_theoretical @ Jh.T, rtol=1e-4)
    Jp = np.stack([(_apply_h(h, x_new + eps * e) - _apply_h(h, x_new - eps * e))[0] / (2 * eps)
                   for e in np.eye(2)], axis=1)
    np.testing.assert_allclose(C, C0 + 0.01 * Jp @ Jp.T, rtol=1e-6)


def _apply_h(h, P):
    W = np.c_[P, np.ones(len(P))] @ np.reshape(h, (3, 3)).T
    return W[:, :2] / W[:, 2:]


@settings(max_examples=12, deadline=None)
@given(kind=st.sampled_from(KINDS), observed=st.booleans(), angle=st.floats(-np.pi, np.pi),
       shift=st.tuples(st.floats(-100, 100), st.floats(-100, 100)), seed=st.integers(0, 999))
def test_a_rigid_motion_of_the_target_composes_with_the_estimate(kind, observed, angle, shift,
                                                                  seed):
    rng = np.random.default_rng(seed)
    n = len(SRC)
    S = SRC + rng.normal(0, 0.01, SRC.shape)
    T = mapped(kind, SRC) + rng.normal(0, 0.01, SRC.shape)
    Rm = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    T2 = T @ Rm.T + np.array(shift)
    cs = iso(n, 0.01) if observed else None
    probe = np.array([[0.5, 0.5], [3.0, -1.0]])
    a = fit_transform(model_for(kind), S, T, cs, iso(n, 0.01), transfer=probe)
    b = fit_transform(model_for(kind), S, T2, cs, iso(n, 0.01), transfer=probe)
    ta, tb = a.geometry["transfer"], b.geometry["transfer"]
    np.testing.assert_allclose(tb.points, ta.points @ Rm.T + shift, atol=1e-7)
    np.testing.assert_allclose(tb.covariance,
                               Rm @ ta.covariance @ Rm.T, rtol=1e-5,
                               atol=1e-12)
    assert b.variance_factor.omega == pytest.approx(a.variance_factor.omega, rel=1e-5, abs=1e-9)
    np.testing.assert_allclose(b.diagnostics.test_statistic, a.diagnostics.test_statistic,
                               rtol=1e-4, atol=1e-7)
    # permuting the pairs permutes the diagnostics
    p = rng.permutation(n)
    c = fit_transform(model_for(kind), S[p], T[p], None if cs is None else cs, iso(n, 0.01))
    np.testing.assert_allclose(c.diagnostics.redundancy, a.diagnostics.redundancy[p],
                               rtol=1e-6)


@pytest.mark.parametrize("kind", KINDS)
def test_far_off_coordinates(kind):
    """Coordinates of 5·10⁶ with σ = 5 mm (10⁻⁹ relative) converge; the mapping moves with
    the offsets of source and target."""
    rng = np.random.default_rng(6)
    n = len(SRC)
    S = SRC + rng.normal(0, 0.005, SRC.shape)
    T = mapped(kind, SRC) + rng.normal(0, 0.005, SRC.shape)
    o_s, o_t = np.array([4.5e5, 5.2e6]), np.array([-3.1e5, 4.9e6])
    c = iso(n, 0.005)
    probe = np.array([[0.5, 0.5], [3.0, -1.0]])
    a = fit_transform(model_for(kind), S, T, c, c, transfer=probe)
    b = fit_transform(model_for(kind), S + o_s, T + o_t, c, c, transfer=probe + o_s)
    np.testing.assert_allclose(b.geometry["transfer"].points,
                               a.geometry["transfer"].points + o_t, rtol=0,
                               atol=1e-7)
    np.testing.assert_allclose(b.geometry["transfer"].covariance,
                               a.geometry["transfer"].covariance,
                               rtol=1e-5, atol=1e-15)
    assert b.variance_factor.omega == pytest.approx(a.variance_factor.omega, rel=1e-6)


def test_degenerate_configurations_are_named():
    T = mapped("affine", SRC)
    for kind, need in (("rigid", 2), ("similarity", 2), ("affine", 3), ("homography", 4)):
        with pytest.raises(DegenerateConfiguration, match="too few point pairs"):
            fit_transform(model_for(kind), SRC[:need - 1], T[:need - 1])
    with pytest.raises(DegenerateConfiguration, match="coincide"):
        fit_transform(model_for("rigid"), np.ones((4, 2)), T[:4])
    line = np.c_[np.arange(5.0), 2 * np.arange(5.0) + 1]
    for kind in ("affine", "homography"):
        with pytest.raises(DegenerateConfiguration, match="collinear"):
            fit_transform(model_for(kind), line, mapped("affine", line))
    # three of four points collinear: the DLT has a two-dimensional null space
    four = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.0, 3.0]])
    with pytest.raises(DegenerateConfiguration, match="homography"):
        fit_transform(model_for("homography"), four, mapped("homography", four))
    # a mirror image: no rotation can fit it; an affinity can (det A < 0)
    mirror = mapped("similarity", SRC) * np.array([1.0, -1.0])
    for kind in ("rigid", "similarity"):
        with pytest.raises(DegenerateConfiguration, match="reflection"):
            fit_transform(model_for(kind), SRC, mirror, None, iso(len(SRC), 0.01))
    r = fit_transform(model_for("affine"), SRC, mirror, None, iso(len(SRC), 0.01))
    assert np.linalg.det(r.values[:4].reshape(2, 2)) < 0 and r.variance_factor.omega < 1e-12


def test_api_transform2d():
    client = TestClient(app)
    doc = client.post("/v1/fit/transform2d", json=EXAMPLE_HOMOGRAPHY).json()
    h = np.array(doc["parameters"]["values"])
    assert np.linalg.norm(h) == pytest.approx(1.0) and np.linalg.det(h.reshape(3, 3)) > 0
    C = np.array(doc["covariance"]["theoretical"])
    assert np.abs(C @ h).max() < 1e-9 * np.abs(C).max() * 10            # null space h
    Jr = np.linalg.svd(h[None, :])[2][1:].T                              # basis of h⊥
    assert np.all(np.linalg.eigvalsh(Jr.T @ C @ Jr) > 0)                 # rank 8
    tr = doc["geometry"]["transfer"]
    np.testing.assert_allclose(tr["points"][0], _apply_h(h, [[400, 250]])[0], rtol=1e-12)
    assert set(doc["representation"]) == {"parameters", "homography", "homography_h33",
                                          "transfer"}
    assert len(doc["diagnostics"]) == 6
    for kind in KINDS:
        body = {"kind": kind, "source": SRC.tolist(), "target": mapped(kind, SRC).tolist(),
                "target_covariance": {"sigmas": [0.01] * len(SRC)}}
        assert client.post("/v1/fit/transform2d", json=body).status_code == 200
    bad = client.post("/v1/fit/transform2d", json={**EXAMPLE, "source": EXAMPLE["source"][:4]})
    assert bad.status_code == 422 and bad.json()["code"] == "invalid_input"
    assert bad.json()["errors"][0]["path"] == "target"
    bad = client.post("/v1/fit/transform2d", json={**EXAMPLE, "model": "projective"})
    assert bad.status_code == 422 and bad.json()["code"] == "validation_error"
    bad = client.post("/v1/fit/transform2d", json={
        "kind": "affine", "source": [[0, 0], [1, 1], [2, 2], [3, 3]],
        "target": [[0, 0], [1, 2], [2, 4], [3, 6]]})
    assert bad.status_code == 422 and bad.json()["code"] == "degenerate_configuration"
    assert "collinear" in bad.json()["detail"]
    bad = client.post("/v1/fit/transform2d", json={**EXAMPLE, "model": "homography",
                                                   "source": EXAMPLE["source"][:3],
                                                   "target": EXAMPLE["target"][:3]})
    assert bad.json()["code"] == "degenerate_configuration"
    bad = client.post("/v1/fit/transform2d", json={**EXAMPLE,
                                                   "source_covariance": {"sigmas": [0.1]}})
    assert bad.json()["code"] == "invalid_input"
    assert bad.json()["errors"][0]["path"] == "source_covariance.sigmas"

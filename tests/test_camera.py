"""DLT camera calibration (Horn 6.1–6.2, corrected): Horn 6.5's arm-eye transform as a test
vector, exact recovery of P, K, R, C, the decomposition and its Jacobian against independent
computations, Monte Carlo calibration of the covariance of C, of the camera parameters and of
reprojected points, comparison with Horn's plain a34 = 1 DLT and with scipy least squares,
invariance under a similarity of the object frame, degeneracies, and the API."""

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import linalg, optimize
from scipy.spatial.transform import Rotation

from app.main import app
from app.routers.camera import EXAMPLE
from engine.covariance import build_covariance
from engine.errors import DegenerateConfiguration, InvalidInput, NotEnoughObservations
from engine.groups import Groups
from engine.models.camera import calibrate_camera, decompose, decomposition_jacobian
from tests.montecarlo import bias_test, mean_variance_factor_test, whitened_scatter_test

X0_ARM, ELL = 30.0, 50.0
CENTER_OF_VIEW = np.array([12.7, 0.0, -10.0])       # on the optical axis, depth ≈ 70"


COS30 = np.cos(np.pi / 6)


def horn_camera(cos=COS30, sin=0.5, alpha=2000.0, u0=512.0, v0=512.0):
    """Horn 6.5: x_v = A x_a + t and u' = αx_v/z_v + u0 (6.2: P_real = K [A | t])."""
    A = np.array([[0.0, 1.0, 0.0], [-sin, 0.0, cos], [-cos, 0.0, -sin]])
    t = np.array([0.0, sin * X0_ARM, cos * X0_ARM + ELL])
    K = np.array([[alpha, 0.0, u0], [0.0, alpha, v0], [0.0, 0.0, 1.0]])
    return K @ np.c_[A, t], K, A, t


def project(P, X):
    q = np.c_[X, np.ones(len(X))] @ P.T
    return q[:, :2] / q[:, 2:]


def scene(n=20, seed=0, half=8.0):
    return CENTER_OF_VIEW + np.random.default_rng(seed).uniform(-half, half, (n, 3))


def cov2(n, sigma=None, blocks=None):
    return build_covariance(2 * n, Groups.uniform(n, 2), sigma=sigma,
                            blocks=None if blocks is None else list(blocks))


def same_up_to_scale(p, q):
    p, q = np.ravel(p) / np.linalg.norm(p), np.ravel(q) / np.linalg.norm(q)
    return min(np.linalg.norm(p - q), np.linalg.norm(p + q))


def test_horn_6_5_matrices_as_corrected_in_the_notes():
    P86, *_ = horn_camera(cos=0.86)
    np.testing.assert_allclose(P86, [[-440.32, 2000, -256, 38809.6],
                                     [-1440.32, 0, 1464, 68809.6], [-0.86, 0, -0.5, 75.8]],
                               atol=1e-9)
    # the printed translations 39800, 69800 are slips; a14/a34 is u0 exactly
    assert P86[0, 3] != pytest.approx(39800, rel=0.01) and P86[0, 3] / P86[2, 3] == 512.0
    np.testing.assert_allclose(P86 / P86[2, 3], [
        [-5.80897, 26.38522, -3.37731, 512.000], [-19.00158, 0, 19.31398, 907.778],
        [-0.011346, 0, -0.006596, 1]], rtol=1e-6, atol=5e-6)
    P, *_ = horn_camera()
    np.testing.assert_allclose(P, [[-443.405, 2000, -256, 38902.15],
                                   [-1443.405, 0, 1476.051, 68902.15],
                                   [-0.866025, 0, -0.5, 75.98076]], atol=1e-3)
    np.testing.assert_allclose(P / P[2, 3], [
        [-5.835754, 26.322452, -3.369274, 512], [-18.99698, 0, 19.426639, 906.836787],
        [-0.011398, 0, -0.006581, 1]], atol=1e-5)


def test_exact_data_recover_horns_camera_and_its_decomposition():
    P, K, A, t = horn_camera()
    X = scene()
    r = calibrate_camera(X, project(P, X), cov2(20, sigma=0.5))
    assert same_up_to_scale(r.values, P) < 1e-12
    p = r.values.reshape(3, 4)
    np.testing.assert_allclose(p / p[2, 3], P / P[2, 3], rtol=1e-9, atol=1e-12)
    assert np.all(np.c_[X, np.ones(20)] @ p[2] > 0)            # sign: points in front
    cam = r.geometry["camera"]
    # det A = −1 (notes 6.5): with R ∈ SO(3) and the points in front the v axis is mirrored
    assert cam["mirrored"]
    F = np.diag([1.0, -1.0, 1.0])
    np.testing.assert_allclose(cam["K"], K @ F, atol=1e-8)
    np.testing.assert_allclose(cam["R"], F @ A, atol=1e-12)
    C = np.array([X0_ARM + np.cos(np.pi / 6) * ELL, 0.0, 0.5 * ELL])      # −Aᵀ t
    np.testing.assert_allclose(C, -A.T @ t, atol=1e-12)
    np.testing.assert_allclose(cam["center"].value, C, atol=1e-9)
    np.testing.assert_allclose(r.geometry.start / np.linalg.norm(r.geometry.start),
                               r.values, atol=1e-10)
    # the same camera with the v axis reversed (v' = 1024 − v) is right-handed
    Pr = np.array([[1.0, 0, 0], [0, -1, 1024], [0, 0, 1]]) @ P
    cam = calibrate_camera(X, project(Pr, X)).geometry["camera"]
    assert not cam["mirrored"]
    np.testing.assert_allclose(cam["K"], K, atol=1e-8)
    np.testing.assert_allclose(cam["R"], F @ A, atol=1e-12)


def plain_dlt(X, x):
    """Horn 6.1 as printed: a34 = 1, 2n equations in 11 unknowns, unnormalised."""
    rows, rhs = [], []
    for (a, b, c), (u, v) in zip(X, x, strict=True):
        rows.append([a, b, c, 1, 0, 0, 0, 0, -u * a, -u * b, -u * c])
        rows.append([0, 0, 0, 0, a, b, c, 1, -v * a, -v * b, -v * c])
        rhs += [u, v]
    p = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]
    return np.r_[p, 1.0].reshape(3, 4)


def test_object_origin_in_the_principal_plane_defeats_a34_equal_1():
    """Notes 6.1: a34 ≈ 0 when the object origin lies in the camera's z_v = 0 plane."""
    P, *_ = horn_camera()
    dec = decompose(P)
    origin = dec["C"] + 20.0 * dec["R"][0]                # depth 0, 20" beside the camera
    Pshift = P @ np.vstack([np.c_[np.eye(3), origin], [0, 0, 0, 1]])
    assert abs(Pshift[2, 3]) < 1e-9 * np.abs(Pshift).max()
    X = scene() - origin
    x = project(Pshift, X) + np.random.default_rng(1).normal(0, 0.5, (20, 2))
    r = calibrate_camera(X, x, cov2(20, sigma=0.5))
    ours = np.sqrt(np.mean((project(r.values.reshape(3, 4), X) - x) ** 2))
    horn = np.sqrt(np.mean((project(plain_dlt(X, x), X) - x) ** 2))
    assert ours < 0.6 and horn > 2 * ours
    cam = r.geometry["camera"]
    dC = cam["center"].value - (dec["C"] - origin)
    assert dC @ np.linalg.solve(cam.covariance[8:, 8:], dC) < 16.3
    exact = calibrate_camera(X, project(Pshift, X))
    assert same_up_to_scale(exact.values, Pshift) < 1e-12


def test_decomposition_agrees_with_scipy_rq_and_its_jacobian_with_central_differences():
    rng = np.random.default_rng(2)
    K = np.array([[1500.0, 3.0, 640.0], [0.0, 1480.0, 500.0], [0.0, 0.0, 1.0]])
    R = Rotation.from_rotvec([0.3, -1.2, 0.5]).as_matrix()
    C = np.array([1.0, -2.0, 3.0])
    P = 2.7 * K @ R @ np.c_[np.eye(3), -C]                    # any positive scale
    Kq, Rq = linalg.rq(P[:, :3])
    D = np.diag(np.sign(np.diag(Kq)))
    Kq, Rq = Kq @ D, D @ Rq
    if np.linalg.det(Rq) < 0:
        Rq = -Rq
    dec = decompose(P / np.linalg.norm(P))
    np.testing.assert_allclose(dec["K"], Kq / Kq[2, 2], rtol=1e-12)
    np.testing.assert_allclose(dec["R"], Rq, atol=1e-13)
    np.testing.assert_allclose(dec["K"], K, rtol=1e-12)
    np.testing.assert_allclose(dec["C"], C, atol=1e-12)
    # the opposite sign puts the points (positive third coordinate) behind the camera: the
    # decomposition that keeps them in front has a mirrored image frame, the same centre
    neg = decompose(-P)
    assert neg["mirrored"] and not dec["mirrored"]
    np.testing.assert_allclose(neg["C"], C, atol=1e-12)
    np.testing.assert_allclose(neg["K"] @ neg["R"], -(K @ R), rtol=1e-12, atol=1e-9)
    p = rng.normal(size=12)
    p[8:11] = R[2] * 3.0                                          # a well-conditioned M
    p /= np.linalg.norm(p)
    fy_sign = decompose(p)["fy_sign"]
    Jq, Jp = decomposition_jacobian(p, fy_sign)

    def q_of(pp):
        d = decompose(pp)
        Km = d["K"]
        return np.r_[Km[0, 0], Km[0, 1], Km[0, 2], Km[1, 2], Km[1, 1]], d["R"], d["C"], \
            d["P_metric"].ravel()

    _, R0, _, _ = q_of(p)
    h = 1e-6
    for j in range(12):
        e = np.zeros(12)
        e[j] = h
        kp, Rp, Cp, Pp = q_of(p + e)
        km, Rm, Cm, Pm = q_of(p - e)
        np.testing.assert_allclose(Jq[:5, j], (kp - km) / (2 * h), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(Jq[8:, j], (Cp - Cm) / (2 * h), rtol=1e-5, atol=1e-6)
        dr = (Rotation.from_matrix(Rp @ R0.T).as_rotvec()
              - Rotation.from_matrix(Rm @ R0.T).as_rotvec()) / (2 * h)
        np.testing.assert_allclose(Jq[5:8, j], dr, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(Jp[:, j], (Pp - Pm) / (2 * h), rtol=1e-5, atol=1e-6)


def camera_vector(result, R_true):
    cam = result.geometry["camera"]
    K = cam["K"]
    dr = Rotation.from_matrix(cam["R"] @ R_true.T).as_rotvec()
    return np.r_[K[0, 0], K[0, 1], K[0, 2], K[1, 2], K[1, 1], dr, cam["center"].value]


def correlated_blocks(rng, n, lo, hi):
    blocks = []
    for _ in range(n):
        s = rng.uniform(lo, hi, 2)
        rho = rng.uniform(-0.6, 0.6)
        blocks.append(np.array([[s[0] ** 2, rho * s[0] * s[1]],
                                [rho * s[0] * s[1], s[1] ** 2]]))
    return np.array(blocks)


def test_monte_carlo_calibration_of_the_centre_and_of_reprojected_points():
    rng = np.random.default_rng(61)
    P, *_ = horn_camera()
    n = 20
    X = scene(n, seed=3)
    x = project(P, X)
    blocks = correlated_blocks(rng, n, 0.3, 0.8)
    cov = cov2(n, blocks=blocks)
    predict = [CENTER_OF_VIEW, CENTER_OF_VIEW + np.array([6.0, 6.0, 4.0])]
    ref = calibrate_camera(X, x, cov, predict=predict)
    geo = ref.geometry
    S_C = geo["camera"].covariance[8:, 8:]
    C0 = geo["camera"]["center"].value
    S_pred = geo["predicted"].covariance
    pred0 = np.r_[geo["predicted"]["point_0"].value, geo["predicted"]["point_1"].value]
    L = np.linalg.cholesky(blocks)
    K = 200
    Cs, preds, vf, err_ours, err_plain = [], [], [], [], []
    for _ in range(K):
        xn = x + np.einsum("nij,nj->ni", L, rng.normal(size=(n, 2)))
        r = calibrate_camera(X, xn, cov, predict=predict)
        g = r.geometry
        Cs.append(g["camera"]["center"].value)
        preds.append(np.r_[g["predicted"]["point_0"].value,
                           g["predicted"]["point_1"].value])
        vf.append(r.variance_factor.estimate)
        dc = Cs[-1] - C0
        err_ours.append(dc @ np.linalg.solve(S_C, dc))
        dp = decompose(plain_dlt(X, xn))["C"] - C0
        err_plain.append(dp @ np.linalg.solve(S_C, dp))
    Cs, preds = np.array(Cs), np.array(preds)
    for check in (mean_variance_factor_test(np.array(vf), 2 * n - 11),
                  whitened_scatter_test(Cs, S_C), bias_test(Cs, C0, S_C),
                  whitened_scatter_test(preds, S_pred), bias_test(preds, pred0, S_pred)):
        assert check.accepted, str(check)
    # the rigorous fit is at least as accurate as Horn's plain DLT
    assert np.mean(err_ours) <= np.mean(err_plain)


def test_monte_carlo_calibration_of_the_joint_covariance_of_k_r_and_c():
    """All 11 camera quantities jointly. With Horn's narrow field of view (±0.2 rad) focal
    lengths and distance are correlated ±0.997 (smallest eigenvalue of the correlation matrix
    ≈ 1e-5): at 0.5 px the second-order terms exceed the tiny conditional variances (the
    whitened scatter of C_y, C_z given the rest is 15–20× too large, while C alone is
    calibrated, see above), so the first-order joint covariance is checked at 0.05 px."""
    rng = np.random.default_rng(63)
    P, *_ = horn_camera()
    n = 20
    X = scene(n, seed=3)
    x = project(P, X)
    blocks = correlated_blocks(rng, n, 0.03, 0.08)
    cov = cov2(n, blocks=blocks)
    ref = calibrate_camera(X, x, cov)
    R_true = ref.geometry["camera"]["R"]
    S_cam = ref.geometry["camera"].covariance
    truth = camera_vector(ref, R_true)
    L = np.linalg.cholesky(blocks)
    cams = np.array([camera_vector(calibrate_camera(
        X, x + np.einsum("nij,nj->ni", L, rng.normal(size=(n, 2))), cov), R_true)
        for _ in range(120)])
    for check in (whitened_scatter_test(cams, S_cam), bias_test(cams, truth, S_cam)):
        assert check.accepted, str(check)


def test_monte_carlo_with_observed_3d_points():
    rng = np.random.default_rng(62)
    P, *_ = horn_camera()
    n = 15
    X = scene(n, seed=4)
    x = project(P, X)
    S3 = np.diag([0.02, 0.01, 0.03]) ** 2
    cov3 = build_covariance(3 * n, Groups.uniform(n, 3), blocks=[S3] * n)
    cov = cov2(n, sigma=0.5)
    ref = calibrate_camera(X, x, cov, cov3)
    S_C = ref.geometry["camera"].covariance[8:, 8:]
    C0 = ref.geometry["camera"]["center"].value
    # the 3D uncertainty enlarges the covariance of C compared with fixed points
    S_fixed = calibrate_camera(X, x, cov).geometry["camera"].covariance[8:, 8:]
    assert np.all(np.linalg.eigvalsh(S_C - S_fixed) > -1e-12)
    assert np.trace(S_C) > 1.05 * np.trace(S_fixed)
    K = 120
    Cs, vf = [], []
    for _ in range(K):
        Xn = X + rng.normal(size=(n, 3)) * np.sqrt(np.diag(S3))
        r = calibrate_camera(Xn, x + rng.normal(0, 0.5, (n, 2)), cov, cov3)
        Cs.append(r.geometry["camera"]["center"].value)
        vf.append(r.variance_factor.estimate)
    Cs = np.array(Cs)
    for check in (mean_variance_factor_test(np.array(vf), 2 * n - 11),
                  whitened_scatter_test(Cs, S_C), bias_test(Cs, C0, S_C)):
        assert check.accepted, str(check)


def _independent_fit(X, x, blocks, P0, S3=None):
    """scipy least_squares on the whitened reprojection errors with p34 = 1 (11 parameters;
    fine here, p34 ≠ 0), and with the 3D points as parameters when they are observed."""
    n = len(X)
    Lw = [np.linalg.inv(np.linalg.cholesky(B)) for B in blocks]
    P0 = P0 / P0[2, 3]

    def res(z):
        P = np.r_[z[:11], 1.0].reshape(3, 4)
        Xc = X if S3 is None else z[11:].reshape(n, 3)
        e = [Li @ d for Li, d in zip(Lw, project(P, Xc) - x, strict=True)]
        if S3 is not None:
            e.append(((Xc - X) / np.sqrt(np.diag(S3))).ravel())
        return np.concatenate([np.ravel(a) for a in e])

    z0 = P0.ravel()[:11] if S3 is None else np.r_[P0.ravel()[:11], X.ravel()]
    return optimize.least_squares(res, z0, xtol=1e-15, ftol=1e-15, gtol=1e-15,
                                  x_scale="jac")


@pytest.mark.parametrize("observed_3d", [False, True])
def test_agrees_with_an_independent_least_squares_fit(observed_3d):
    rng = np.random.default_rng(7)
    P, *_ = horn_camera()
    n = 12
    X = scene(n, seed=5)
    blocks = [np.diag(rng.uniform(0.2, 1.0, 2)) for _ in range(n)]
    x = project(P, X) + rng.normal(0, 0.5, (n, 2))
    S3 = np.diag([0.05, 0.02, 0.04]) ** 2 if observed_3d else None
    Xo = X + rng.normal(0, 0.03, X.shape) if observed_3d else X
    cov3 = build_covariance(3 * n, Groups.uniform(n, 3), blocks=[S3] * n) if observed_3d \
        else None
    r = calibrate_camera(Xo, x, cov2(n, blocks=blocks), cov3)
    sol = _independent_fit(Xo, x, blocks, plain_dlt(Xo, x), S3)
    Pind = np.r_[sol.x[:11], 1.0]
    assert same_up_to_scale(r.values, Pind) < 1e-8
    assert r.variance_factor.omega == pytest.approx(2 * sol.cost, rel=1e-7)
    if observed_3d:
        np.testing.assert_allclose(r.fitted.reshape(n, 5)[:, :3], sol.x[11:].reshape(n, 3),
                                   atol=1e-7)
    # covariance of C: from the independent Jacobian (p34 = 1 chart) through the closed form
    # decomposition by central differences
    J = sol.jac
    Sz = np.linalg.inv(J.T @ J)[:11, :11]

    def centre(z):
        M = np.r_[z, 1.0].reshape(3, 4)
        return -np.linalg.solve(M[:, :3], M[:, 3])

    G = np.array([(centre(sol.x[:11] + h) - centre(sol.x[:11] - h)) / 2e-7
                  for h in 1e-7 * np.eye(11)]).T
    S_C = r.geometry["camera"].covariance[8:, 8:]
    np.testing.assert_allclose(S_C, G @ Sz @ G.T, rtol=1e-4)


@settings(max_examples=10, deadline=None)
@given(rotvec=st.tuples(*[st.floats(-3, 3)] * 3), scale=st.floats(0.05, 20.0),
       shift=st.tuples(*[st.floats(-100, 100)] * 3), seed=st.integers(0, 999))
def test_a_similarity_of_the_object_frame_acts_on_centre_and_rotation(rotvec, scale, shift,
                                                                      seed):
    rng = np.random.default_rng(seed)
    P, *_ = horn_camera()
    X = scene(10, seed=seed)
    x = project(P, X) + rng.normal(0, 0.5, (10, 2))
    Q = Rotation.from_rotvec(rotvec).as_matrix()
    t = np.array(shift)
    a = calibrate_camera(X, x, cov2(10, sigma=0.5))
    b = calibrate_camera(scale * X @ Q.T + t, x, cov2(10, sigma=0.5))
    ca, cb = a.geometry["camera"], b.geometry["camera"]
    np.testing.assert_allclose(cb["K"], ca["K"], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(cb["R"], ca["R"] @ Q.T, atol=1e-7)
    np.testing.assert_allclose(cb["center"].value, scale * Q @ ca["center"].value + t,
                               atol=1e-6 * (1 + scale * 100 + np.abs(t).max()))
    assert b.variance_factor.estimate == pytest.approx(a.variance_factor.estimate, rel=1e-6)
    np.testing.assert_allclose(b.diagnostics.test_statistic, a.diagnostics.test_statistic,
                               rtol=1e-5, atol=1e-8)
    p = rng.permutation(10)
    c = calibrate_camera(X[p], x[p], cov2(10, sigma=0.5))
    np.testing.assert_allclose(c.diagnostics.redundancy, a.diagnostics.redundancy[p],
                               rtol=1e-6)
    assert same_up_to_scale(c.values, a.values) < 1e-9


def camera_looking_at(center, target):
    z = (target - center) / np.linalg.norm(target - center)
    x = np.cross([0.0, 1.0, 0.3], z)
    x /= np.linalg.norm(x)
    R = np.array([x, np.cross(z, x), z])
    return np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]]) @ R @ np.c_[np.eye(3),
                                                                           -center]


def test_degenerate_configurations_are_named():
    P, *_ = horn_camera()
    X = scene(10)
    with pytest.raises(NotEnoughObservations):
        calibrate_camera(X[:5], project(P, X[:5]))
    flat = X.copy()
    flat[:, 2] = -10.0
    with pytest.raises(DegenerateConfiguration, match="coplanar"):
        calibrate_camera(flat, project(P, flat))
    line = CENTER_OF_VIEW + np.outer(np.linspace(-5, 5, 8), [1.0, 2.0, 0.5])
    with pytest.raises(DegenerateConfiguration, match="line"):
        calibrate_camera(line, project(P, line))
    with pytest.raises(DegenerateConfiguration, match="coincide"):
        calibrate_camera(np.ones((6, 3)), np.ones((6, 2)))
    # nearly coplanar (1 mm off the plane) with 3D points known to 1 cm: not significant
    rng = np.random.default_rng(9)
    near = flat + np.c_[np.zeros((10, 2)), rng.normal(0, 1e-3, 10)]
    cov3 = build_covariance(30, Groups.uniform(10, 3), sigma=0.01)
    with pytest.raises(DegenerateConfiguration, match="within their precision"):
        calibrate_camera(near, project(P, near), cov2(10, sigma=0.5), cov3)
    with pytest.raises(InvalidInput):
        calibrate_camera(X, project(P, X)[:9])
    # notes 6.1: points and projection centre on one twisted cubic (t, t², t³)
    t = np.linspace(-1, 1, 12)
    cubic = 5 * np.c_[t, t**2, t**3] + [0, 0, 20.0]
    Pc = camera_looking_at(5 * np.array([2.0, 4.0, 8.0]) + [0, 0, 20.0], cubic.mean(axis=0))
    with pytest.raises(DegenerateConfiguration, match="critical configuration"):
        calibrate_camera(cubic, project(Pc, cubic))


def test_api_camera():
    client = TestClient(app)
    doc = client.post("/v1/fit/camera", json=EXAMPLE).json()
    X, x = np.array(EXAMPLE["points_3d"]), np.array(EXAMPLE["points_2d"])
    sol = _independent_fit(X, x, [0.25 * np.eye(2)] * len(X), plain_dlt(X, x))
    assert same_up_to_scale(doc["parameters"]["values"], np.r_[sol.x, 1.0]) < 1e-8
    assert doc["variance_factor"]["redundancy"] == 2 * len(X) - 11
    cam = doc["geometry"]["camera"]
    assert cam["order"][:5] == ["focal_u", "skew", "principal_point[0]",
                                "principal_point[1]", "focal_v"]
    assert cam["mirrored"] is True
    assert set(doc["representation"]) == {"parameters", "camera", "projection", "predicted"}
    assert len(doc["diagnostics"]) == len(X)
    u, v = doc["geometry"]["predicted"]["point_0"]["value"]
    assert u == pytest.approx(512, abs=3) and v == pytest.approx(512, abs=3)
    flat = {**EXAMPLE, "points_3d": [[a, b, -10.0] for a, b, _ in EXAMPLE["points_3d"]]}
    bad = client.post("/v1/fit/camera", json=flat)
    assert bad.status_code == 422 and bad.json()["code"] == "degenerate_configuration"
    assert "coplanar" in bad.json()["detail"]
    few = {"points_3d": EXAMPLE["points_3d"][:5], "points_2d": EXAMPLE["points_2d"][:5]}
    assert client.post("/v1/fit/camera", json=few).json()["code"] == "not_enough_observations"
    bad = client.post("/v1/fit/camera", json={**EXAMPLE, "covariance": {"sigmas": [1.0]}})
    assert bad.json()["code"] == "invalid_input"
    assert bad.json()["errors"][0]["path"] == "covariance.sigmas"
    P, *_ = horn_camera()
    started = client.post("/v1/fit/camera", json={**EXAMPLE, "start": P.tolist()}).json()
    assert same_up_to_scale(started["parameters"]["values"], doc["parameters"]["values"]) < 1e-9
    bad = client.post("/v1/fit/camera", json={**EXAMPLE, "start": [[1, 2], [3, 4]]})
    assert bad.json()["code"] == "invalid_input"

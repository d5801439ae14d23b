"""Surface slope from affine matches (seed ch. 30): the notes' rectified test vector and the
direction erratum of (30.2), a synthetic plane seen by two cameras (the affinity from
projected plane points, independently of the engine), the general mode against the rectified
closed form, the Jacobians against finite differences, the covariances and the consistency
statistic by Monte Carlo, and the errors."""

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from engine.errors import DegenerateConfiguration, InvalidInput
from engine.matching.affinity import affinity_at
from engine.matching.slope import slope_general, slope_rectified
from engine.monte_carlo import bias_test, covariance_lr_test, uniformity_test, whitened_scatter_test


def plane_point(ray, plane):
    """Intersection of the ray λ·[x, y, 1] (camera 1) with Z = A0 + A1 X + A2 Y."""
    A0, A1, A2 = plane
    lam = A0 / (ray[2] - A1 * ray[0] - A2 * ray[1])
    return lam * ray


def transfer(x1, plane, R, B, c=1.0):
    """Image-2 point of the plane point seen at x1 in image 1 (x = c [X/Z, Y/Z])."""
    Z = plane_point(np.r_[np.asarray(x1) / c, 1.0], plane)
    Z2 = R @ (Z - B)
    return c * Z2[:2] / Z2[2]


def numeric_affinity(x1, plane, R, B, c=1.0, h=1e-5):
    return np.column_stack([(transfer(x1 + h * e, plane, R, B, c)
                             - transfer(x1 - h * e, plane, R, B, c)) / (2 * h)
                            for e in np.eye(2)])


def test_rectified_test_vector_and_the_direction_of_30_2():
    r = slope_rectified([-0.08, 1.024, -0.016], principal_distance=1.0, base=0.8)
    np.testing.assert_allclose(r["plane"], [10.0, 0.3, -0.2], atol=1e-12)
    # the same affinity stated right → left (x' = b0 + b1 x'' + b2 y''): invert by hand
    a0, a1, a2 = -0.08, 1.024, -0.016
    b = [-a0 / a1, 1 / a1, -a2 / a1]
    r2 = slope_rectified(b, principal_distance=1.0, base=0.8, maps="right_to_left")
    np.testing.assert_allclose(r2["plane"], [10.0, 0.3, -0.2], atol=1e-12)
    # reading the left → right coefficients in the direction printed in (30.2) is wrong: the
    # slopes happen to survive the inversion, the depth does not (−10.24: behind the camera)
    wrong = slope_rectified([-0.08, 1.024, -0.016], principal_distance=1.0, base=0.8,
                            maps="right_to_left")
    assert wrong["plane"][0] == pytest.approx(-10.24, rel=1e-12)


def test_rectified_from_projected_points_and_covariance():
    c, BX, plane = 1200.0, 0.5, (20.0, 0.4, -0.25)
    rng = np.random.default_rng(30)
    X1 = rng.uniform(-300, 300, (40, 2))
    X2 = np.array([transfer(x, plane, np.eye(3), np.array([BX, 0, 0]), c) for x in X1])
    np.testing.assert_allclose(X2[:, 1], X1[:, 1], atol=1e-9)      # rectified: y'' = y'
    a = np.linalg.lstsq(np.c_[np.ones(40), X1], X2[:, 0], rcond=None)[0]
    r = slope_rectified(a, principal_distance=c, base=BX, covariance=np.diag([0.04, 1e-6, 1e-6]))
    np.testing.assert_allclose(r["plane"], plane, rtol=1e-9)
    assert r["slope"] == pytest.approx(np.arctan(np.hypot(0.4, 0.25)), rel=1e-9)
    np.testing.assert_allclose(r["normal"], np.array([0.4, -0.25, -1]) / np.sqrt(1.2225),
                               atol=1e-9)
    h = 1e-7
    for maps, aa in (("left_to_right", a), ("right_to_left", np.array([-a[0], 1, -a[2]]) / a[1])):
        def f(v, maps=maps):
            return slope_rectified(v, principal_distance=c, base=BX, maps=maps)["plane"]
        fd = np.column_stack([(f(aa + h * e) - f(aa - h * e)) / (2 * h) for e in np.eye(3)])
        J = slope_rectified(aa, principal_distance=c, base=BX, maps=maps)["jacobian"]
        np.testing.assert_allclose(J, fd, rtol=1e-5, atol=1e-6)
    S = np.array([[0.01, 1e-5, 0], [1e-5, 1e-6, 2e-7], [0, 2e-7, 1e-6]])
    r = slope_rectified(a, principal_distance=c, base=BX, covariance=S)
    D = rng.multivariate_normal(a, S, size=2000)
    P = np.array([slope_rectified(v, principal_distance=c, base=BX)["plane"] for v in D])
    for check in (whitened_scatter_test(P, r["covariance"]), covariance_lr_test(P, r["covariance"]),
                  bias_test(P, r["plane"], r["covariance"])):
        assert check.accepted, str(check)
    ns = np.array([np.arctan(np.hypot(*p[1:])) for p in P])
    assert np.std(ns) == pytest.approx(r["slope_std"], rel=0.1)


def _scene(seed):
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(0, 0.1, 3)).as_matrix()
    B = np.array([1.0, 0.0, 0.0]) + rng.normal(0, 0.1, 3)
    plane = np.array([8.0, 0.0, 0.0]) + np.r_[0.0, rng.normal(0, 0.4, 2)]
    x1 = rng.uniform(-0.2, 0.2, 2)
    return R, B, plane, x1


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_general_recovers_the_plane(seed):
    R, B, plane, x1 = _scene(seed)
    x2 = transfer(x1, plane, R, B)
    A = numeric_affinity(x1, plane, R, B)
    # the same as the local affinity (ch. 31) of the plane-induced homography R (I − B mᵀ),
    # m = [A1, A2, −1]/(−A0)
    m = np.array([plane[1], plane[2], -1.0]) / -plane[0]
    _, A_h, _ = affinity_at(R @ (np.eye(3) - np.outer(B, m)), x1)
    np.testing.assert_allclose(A_h, A, atol=1e-8)
    r = slope_general(A_h, rotation=R, base=B, point1=x1, point2=x2)
    np.testing.assert_allclose(r["plane"], plane, atol=1e-10)
    np.testing.assert_allclose(r["point"], plane_point(np.r_[x1, 1.0], plane), rtol=1e-10)
    assert np.abs(r["residual"]).max() < 1e-8
    assert r["ray_angle"] < 1e-10
    # pixel coordinates with c = 800: the same affinity, the same plane
    rp = slope_general(A, rotation=R, base=B, point1=800 * x1, point2=800 * x2,
                       principal_distance=800.0)
    np.testing.assert_allclose(rp["plane"], r["plane"], atol=1e-9)


def test_general_equals_rectified_for_a_rectified_pair():
    c, BX, plane = 1.0, 0.8, (10.0, 0.3, -0.2)
    x1 = np.array([0.05, -0.1])
    a = np.array([-c * BX / plane[0], (plane[0] + BX * plane[1]) / plane[0],
                  BX * plane[2] / plane[0]])                       # (30.7)
    x2 = np.array([a[0] + a[1] * x1[0] + a[2] * x1[1], x1[1]])
    r = slope_general([[a[1], a[2]], [0, 1]], rotation=np.eye(3), base=[BX, 0, 0],
                      point1=x1, point2=x2)
    np.testing.assert_allclose(r["plane"], plane, atol=1e-12)
    np.testing.assert_allclose(r["plane"], slope_rectified(a, principal_distance=c, base=BX)[
        "plane"], atol=1e-12)


def test_general_jacobian_covariance_and_consistency_by_monte_carlo():
    R, B, plane, x1 = _scene(7)
    x2 = transfer(x1, plane, R, B)
    A = numeric_affinity(x1, plane, R, B)
    rng = np.random.default_rng(3030)
    L = rng.normal(size=(4, 4))
    S = (L @ L.T / 4 + 0.3 * np.eye(4)) * 1e-6
    r = slope_general(A, rotation=R, base=B, point1=x1, point2=x2, covariance=S)
    h = 1e-7

    def f(v):
        return slope_general(v.reshape(2, 2, order="F"), rotation=R, base=B, point1=x1,
                             point2=x2)["plane"]
    a = A.ravel(order="F")
    fd = np.column_stack([(f(a + h * e) - f(a - h * e)) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(r["jacobian"], fd, rtol=1e-5, atol=1e-5)
    K = 1000
    D = rng.multivariate_normal(a, S, size=K)
    out = [slope_general(v.reshape(2, 2, order="F"), rotation=R, base=B, point1=x1, point2=x2,
                         covariance=S) for v in D]
    P = np.array([o["plane"] for o in out])
    C = np.asarray(r["covariance"])
    for check in (whitened_scatter_test(P, C), covariance_lr_test(P[:, 1:], C[1:, 1:]),
                  bias_test(P, r["plane"], C)):
        assert check.accepted, str(check)
    X = np.array([o["consistency_test"]["statistic"] for o in out])
    assert all(o["consistency_test"]["degrees_of_freedom"] == 2 for o in out)
    assert uniformity_test(stats.chi2.sf(X, 2)).accepted


def test_errors():
    R, B, plane, x1 = _scene(1)
    x2 = transfer(x1, plane, R, B)
    A = numeric_affinity(x1, plane, R, B)
    with pytest.raises(DegenerateConfiguration) as info:
        slope_general(A, rotation=R, base=[0, 0, 0], point1=x1, point2=x1)
    assert info.value.path == ("points",)
    with pytest.raises(InvalidInput) as info:
        slope_general(A, rotation=2 * R, base=B, point1=x1, point2=x2)
    assert info.value.path == ("rotation",)
    with pytest.raises(InvalidInput) as info:
        slope_general(A[:1], rotation=R, base=B, point1=x1, point2=x2)
    assert info.value.path == ("affinity",)
    with pytest.raises(DegenerateConfiguration) as info:
        slope_rectified([0.0, 1.0, 0.0], principal_distance=1.0, base=1.0)
    assert info.value.path == ("affinity", 0)
    with pytest.raises(InvalidInput) as info:
        slope_rectified([-0.1, 1.0, 0.0], principal_distance=1.0, base=1.0,
                        covariance=np.eye(2))
    assert info.value.path == ("covariance",)

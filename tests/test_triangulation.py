"""Triangulation (seed ch. 39, corrected) with the rule-of-thumb precision of seed ch. 38:
exact recovery against closed forms, the notes' verified rule-of-thumb vectors, Monte Carlo
calibration for rays and for views, an independent DLT + scipy least-squares triangulation,
invariance under a similarity of the scene, outliers, degeneracies, and the API."""

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize, stats
from scipy.spatial.transform import Rotation

from app.main import app
from app.routers.triangulation import RAYS_EXAMPLE, VIEWS_EXAMPLE
from engine.errors import DegenerateConfiguration, InvalidCovariance, NotEnoughObservations
from engine.models.triangulation import RayObservation, ViewObservation, triangulate
from tests.montecarlo import bias_test, mean_variance_factor_test, whitened_scatter_test

POINT = np.array([1.0, 2.0, 3.0])
CENTERS = np.array([[10, 0, 20], [-10, 5, 20], [0, -10, 25], [5, 10, 18], [-3, -3, 22.0]])
KMAT = np.array([[800.0, 0.0, 320.0], [0.0, 780.0, 240.0], [0.0, 0.0, 1.0]])


def rays_to(X, centers, sigma=1e-3):
    return [RayObservation(Z, X - Z, sigma_angle=sigma) for Z in centers]


def camera(center, look_at, K=KMAT):
    """P = K R [I | −C] with the optical axis (third row of R) towards ``look_at``."""
    z = look_at - center
    z = z / np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.2], z)
    x /= np.linalg.norm(x)
    R = np.array([x, np.cross(z, x), z])
    return K @ np.c_[R, -R @ center]


def project(P, X):
    q = P @ np.r_[X, 1.0]
    return q[:2] / q[2]


def closed_form_ray_covariance(X, centers, sigmas):
    """(39.17) with σ_dk = s_k σ_δk (39.21) and Σ = σ0² N⁻¹ ((39.19) corrected: σ0²)."""
    N = np.zeros((3, 3))
    for Z, s in zip(centers, sigmas, strict=True):
        u = X - Z
        d = u / np.linalg.norm(u)
        N += (np.eye(3) - np.outer(d, d)) / (u @ u * s * s)
    return np.linalg.inv(N)


def test_exact_rays_recover_the_point_with_the_closed_form_covariance():
    sig = np.array([1e-3, 2e-3, 1e-3, 5e-4, 1.5e-3])
    rays = [RayObservation(Z, 3.7 * (POINT - Z), sigma_angle=s)
            for Z, s in zip(CENTERS, sig, strict=True)]
    r = triangulate(rays)
    np.testing.assert_allclose(r.values, POINT, atol=1e-10)
    ref = closed_form_ray_covariance(POINT, CENTERS, sig)
    np.testing.assert_allclose(r.covariance_theoretical, ref, rtol=1e-7)
    assert r.variance_factor.redundancy == 2 * 5 - 3
    # the same uncertainty as singular 3×3 covariances of non-unit direction vectors:
    # Σ_dd = (|d| σ)² (I − n nᵀ) (isotropic across the direction), plus any part along it
    rays3 = []
    for Z, s in zip(CENTERS, sig, strict=True):
        d = 2.5 * (POINT - Z)
        n = d / np.linalg.norm(d)
        S = (2.5 * np.linalg.norm(POINT - Z) * s) ** 2 * (np.eye(3) - np.outer(n, n))
        rays3.append(RayObservation(Z, d, direction_covariance=S + 0.3 * np.outer(n, n)))
    r3 = triangulate(rays3)
    np.testing.assert_allclose(r3.covariance_theoretical, ref, rtol=1e-7)
    geo = r.geometry["point"]
    for ray, Z in zip(geo["rays"], CENTERS, strict=True):
        assert ray["in_front"] and ray["range"] == pytest.approx(np.linalg.norm(POINT - Z))
        assert ray["distance_to_ray"] < 1e-9


def test_exact_views_recover_the_point_with_the_reprojection_covariance():
    centers = np.array([[-1.0, 0.0, -6.0], [1.5, 0.2, -5.5], [0.0, 1.0, -7.0]])
    Ps = [camera(c, POINT) for c in centers]
    blocks = [np.array([[0.25, 0.05], [0.05, 0.16]]), np.eye(2) * 0.09, np.eye(2)]
    views = [ViewObservation(P, project(P, POINT), covariance=B)
             for P, B in zip(Ps, blocks, strict=True)]
    r = triangulate(views=views)
    np.testing.assert_allclose(r.values, POINT, atol=1e-10)
    # independent: Σ = (Σ JᵀΣ⁻¹J)⁻¹ with J by central differences of the projection
    N = np.zeros((3, 3))
    for P, B in zip(Ps, blocks, strict=True):
        J = np.array([(project(P, POINT + h) - project(P, POINT - h)) / 2e-6
                      for h in 1e-6 * np.eye(3)]).T
        N += J.T @ np.linalg.solve(B, J)
    np.testing.assert_allclose(r.covariance_theoretical, np.linalg.inv(N), rtol=1e-6)
    geo = r.geometry["point"]
    np.testing.assert_allclose([g["center"] for g in geo["rays"]], centers, atol=1e-10)
    assert all(g["in_front"] for g in geo["rays"])


def nadir_views(xy, Z=100.0, c=1.0, sigma=1e-3):
    """Seed (38.4) with the cameras looking down (R = diag(1, −1, −1)) at the origin."""
    R = np.diag([1.0, -1.0, -1.0])
    views = []
    for x, y in xy:
        C = np.array([x, y, Z])
        P = np.diag([c, c, 1.0]) @ R @ np.c_[np.eye(3), -C]
        views.append(ViewObservation(P, project(P, np.zeros(3)), sigma=sigma))
    return views


@pytest.mark.parametrize(("layout", "sigma_w", "sigma_u"), [
    ("line2", 1.41421, 0.0707107), ("line5", 0.316228, None), ("line20", 0.0387780, None),
    ("grid3", 0.288675, None), ("grid10", 0.0246183, None)])
def test_rule_of_thumb_of_nadir_blocks_matches_the_notes_and_the_achieved_precision(
        layout, sigma_w, sigma_u):
    """The seed notes' verified vectors (ch. 38; Z = 100, c = 1, σ_x' = 1e-3, B = 10)."""
    B = 10.0
    if layout.startswith("line"):
        T = int(layout[4:])
        xy = [((t - (T + 1) / 2) * B, 0.0) for t in range(1, T + 1)]
    else:
        n = int(layout[4:])
        g = (np.arange(1, n + 1) - (n + 1) / 2) * B
        xy = [(a, b) for a in g for b in g]
        T = n * n
    r = triangulate(views=nadir_views(xy))
    np.testing.assert_allclose(r.values, 0.0, atol=1e-9)
    assert r.std[2] == pytest.approx(sigma_w, rel=1e-5)
    prec = r.geometry["point"]["precision"]
    np.testing.assert_allclose(np.abs(prec["depth_direction"]), [0, 0, 1], atol=1e-12)
    assert prec["planar"]["depth"] == pytest.approx(sigma_w, rel=1e-5)
    assert prec["achieved"]["depth"] == pytest.approx(sigma_w, rel=1e-5)
    assert prec["planar"]["lateral"] == pytest.approx(100 / np.sqrt(T) * 1e-3, rel=1e-9)
    assert prec["achieved"]["lateral"] == pytest.approx(100 / np.sqrt(T) * 1e-3, rel=1e-9)
    if sigma_u is not None:
        assert r.std[0] == pytest.approx(sigma_u, rel=1e-5)
    if layout == "grid10":
        # (38.30) as corrected in the notes, with D = √2 (N − 1) B; the printed form is wrong
        D = np.sqrt(2) * 9 * B
        fixed = np.sqrt(12) * (np.sqrt(T) - 1) / np.sqrt(T * (T - 1)) * 1e4 / D * 1e-3
        printed = np.sqrt(12 * (np.sqrt(T) - 1) / (T - 1)) * 1e4 / D * 1e-3
        assert fixed == pytest.approx(r.std[2], rel=1e-5)
        assert printed == pytest.approx(0.082061, rel=1e-4)


def cap_rays(rings, per_ring, delta, Z=100.0, sigma=1e-3):
    """rings × per_ring centres evenly on a spherical cap of angular diameter δ and radius Z
    around the origin (equal-area rings: cos φ at the midpoints of equal steps, λ uniform on
    each ring, staggered), all looking at it (seed 38.5.3)."""
    k = np.arange(rings)
    cosphi = 1 - (k + 0.5) / rings * (1 - np.cos(delta / 2))
    centers = []
    for i, c in enumerate(cosphi):
        lam = 2 * np.pi * (np.arange(per_ring) + 0.5 * (i % 2)) / per_ring
        sp = np.sqrt(1 - c * c)
        centers += [Z * np.array([np.cos(a) * sp, np.sin(a) * sp, c]) for a in lam]
    return rays_to(np.zeros(3), np.array(centers), sigma)


@pytest.mark.parametrize(("delta", "expected"), [(1.0, 0.029180), (0.2, 0.14164)])
def test_rule_of_thumb_on_a_spherical_cap_needs_the_square_root(delta, expected):
    r = triangulate(cap_rays(10, 10, delta))
    c = np.cos(delta / 2)
    corrected = np.sqrt(3 / 100) * 100 / np.sqrt(2 - c - c * c) * 1e-3     # (38.37) fixed
    printed = np.sqrt(3 / 100) * 100 / (2 - c - c * c) * 1e-3               # as printed
    # the notes' values are numerical sums; they agree with the closed form to 3e-4
    assert corrected == pytest.approx(expected, rel=5e-4)
    assert r.std[2] == pytest.approx(corrected, rel=1e-3)      # achieved (sum vs integral)
    assert abs(printed / corrected - 1) > 0.5
    prec = r.geometry["point"]["precision"]
    assert prec["cap"]["depth"] == pytest.approx(corrected, rel=1e-3)
    assert prec["cap"]["angular_diameter"] == pytest.approx(delta, rel=1e-3)
    assert prec["achieved"]["depth"] == pytest.approx(r.std[2], rel=1e-6)
    lateral = np.sqrt(6 / (100 * (4 + c + c * c))) * 100 * 1e-3              # (38.35)
    assert prec["cap"]["lateral"] == pytest.approx(lateral, rel=2e-3)
    assert prec["achieved"]["lateral"] == pytest.approx(lateral, rel=5e-3)


def _tangent_noise(rng, d, C3):
    """d_obs = N(d + e), e ~ N(0, C3) with C3 a covariance across d."""
    return d + rng.multivariate_normal(np.zeros(3), C3)


def test_monte_carlo_calibration_of_rays():
    rng = np.random.default_rng(39)
    sig = np.array([1e-3, 2e-3, 1e-3, 5e-4, 1.5e-3])
    dirs = [(POINT - Z) / np.linalg.norm(POINT - Z) for Z in CENTERS]
    # rays 1 and 3 get anisotropic covariances across the direction, given as 3×3 matrices
    C3 = []
    for k, (d, s) in enumerate(zip(dirs, sig, strict=True)):
        P = np.eye(3) - np.outer(d, d)
        if k in (1, 3):
            a = np.cross(d, [0.0, 0.0, 1.0])
            a /= np.linalg.norm(a)
            C3.append(s * s * (P + 3.0 * np.outer(a, a)))
        else:
            C3.append(s * s * P)
    ref = triangulate([RayObservation(Z, d, direction_covariance=C)
                       for Z, d, C in zip(CENTERS, dirs, C3, strict=True)])
    Sigma = ref.covariance_theoretical
    K = 150
    est, vf = [], []
    for _ in range(K):
        rays = [RayObservation(Z, _tangent_noise(rng, d, C), direction_covariance=C)
                for Z, d, C in zip(CENTERS, dirs, C3, strict=True)]
        r = triangulate(rays)
        est.append(r.values)
        vf.append(r.variance_factor.estimate)
    est = np.array(est)
    for check in (mean_variance_factor_test(np.array(vf), 7),
                  whitened_scatter_test(est, Sigma), bias_test(est, POINT, Sigma)):
        assert check.accepted, str(check)


def test_monte_carlo_calibration_of_views_and_of_the_per_view_tests():
    rng = np.random.default_rng(38)
    centers = np.array([[-1.0, 0.0, -6.0], [1.5, 0.2, -5.5], [0.0, 1.0, -7.0],
                        [0.5, -1.2, -6.5]])
    Ps = [camera(c, POINT) for c in centers]
    blocks = [np.array([[0.25, 0.1], [0.1, 0.16]]), np.eye(2) * 0.09,
              np.array([[1.0, -0.3], [-0.3, 0.5]]), np.eye(2) * 0.3]
    x0 = [project(P, POINT) for P in Ps]
    Sigma = triangulate(views=[ViewObservation(P, x, covariance=B) for P, x, B in zip(
        Ps, x0, blocks, strict=True)]).covariance_theoretical
    K = 150
    est, vf, stat = [], [], []
    for _ in range(K):
        views = [ViewObservation(P, x + rng.multivariate_normal(np.zeros(2), B), covariance=B)
                 for P, x, B in zip(Ps, x0, blocks, strict=True)]
        r = triangulate(views=views)
        est.append(r.values)
        vf.append(r.variance_factor.estimate)
        stat.append(r.diagnostics.chi2)
    est = np.array(est)
    for check in (mean_variance_factor_test(np.array(vf), 5),
                  whitened_scatter_test(est, Sigma), bias_test(est, POINT, Sigma)):
        assert check.accepted, str(check)
    # each view's test statistic X_i = v_iᵀ Σ_vivi⁻¹ v_i ~ χ²(2): Σ_k X_ik ~ χ²(2K) per view
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], 2 * K)
    for total in np.array(stat).sum(axis=0):
        assert lo < total < hi


def dlt_triangulation(Ps, xs, blocks):
    """Independent reference: linear (DLT) triangulation, then scipy least_squares on the
    whitened reprojection errors."""
    A = []
    for P, x, B in zip(Ps, xs, blocks, strict=True):
        w = 1 / np.sqrt(np.trace(B) / 2)
        A += [w * (x[0] * P[2] - P[0]), w * (x[1] * P[2] - P[1])]
    Xh = np.linalg.svd(np.array(A))[2][-1]
    X0 = Xh[:3] / Xh[3]
    Ls = [np.linalg.cholesky(B) for B in blocks]

    def res(X):
        return np.concatenate([np.linalg.solve(L, project(P, X) - x)
                               for P, x, L in zip(Ps, xs, Ls, strict=True)])

    sol = optimize.least_squares(res, X0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return X0, sol


def test_views_agree_with_linear_dlt_and_scipy_least_squares():
    rng = np.random.default_rng(5)
    centers = np.array([[-1.0, 0.0, -6.0], [1.5, 0.2, -5.5], [0.0, 1.0, -7.0],
                        [0.5, -1.2, -6.5], [-0.8, 0.9, -5.0]])
    Ps = [camera(c, POINT) for c in centers]
    blocks = [np.diag([s, 2 * s]) for s in (0.5, 1.0, 0.3, 2.0, 0.8)]
    xs = [project(P, POINT) + rng.multivariate_normal(np.zeros(2), B)
          for P, B in zip(Ps, blocks, strict=True)]
    X_lin, sol = dlt_triangulation(Ps, xs, blocks)
    r = triangulate(views=[ViewObservation(P, x, covariance=B)
                           for P, x, B in zip(Ps, xs, blocks, strict=True)])
    np.testing.assert_allclose(r.values, sol.x, atol=1e-10)
    assert r.variance_factor.omega == pytest.approx(2 * sol.cost, rel=1e-8)
    Jw = sol.jac
    np.testing.assert_allclose(r.covariance_theoretical, np.linalg.inv(Jw.T @ Jw), rtol=1e-5)
    # the linear solution is not the optimum: its Ω is larger
    Ls = [np.linalg.cholesky(B) for B in blocks]
    om_lin = sum(np.sum(np.linalg.solve(L, project(P, X_lin) - x) ** 2)
                 for P, x, L in zip(Ps, xs, Ls, strict=True))
    assert om_lin >= r.variance_factor.omega - 1e-9


def test_a_blunder_in_one_ray_is_found_by_its_test():
    centers = np.vstack([CENTERS, [[8.0, -6.0, 19.0], [-7.0, 8.0, 24.0]]])
    rng = np.random.default_rng(3)
    rays = []
    for k, Z in enumerate(centers):
        d = (POINT - Z) / np.linalg.norm(POINT - Z)
        e = rng.normal(0, 1e-3, 3)
        d = d + e - (e @ d) * d
        if k == 2:
            d = Rotation.from_rotvec(np.cross(d, [1.0, 0, 0]) / np.linalg.norm(
                np.cross(d, [1.0, 0, 0])) * 0.01).apply(d)            # 10 mrad blunder
        rays.append(RayObservation(Z, d, sigma_angle=1e-3))
    r = triangulate(rays)
    stat = r.diagnostics.test_statistic
    assert int(np.argmax(stat)) == 2 and bool(r.diagnostics.outlier[2])
    assert r.summary.max_test_statistic.at == 2


@settings(max_examples=15, deadline=None)
@given(rotvec=st.tuples(*[st.floats(-3, 3)] * 3), scale=st.floats(0.05, 20.0),
       shift=st.tuples(*[st.floats(-100, 100)] * 3), seed=st.integers(0, 999))
def test_a_similarity_of_the_scene_moves_the_point_alike(rotvec, scale, shift, seed):
    rng = np.random.default_rng(seed)
    Q = Rotation.from_rotvec(rotvec).as_matrix()
    t = np.array(shift)
    T4 = np.eye(4)
    T4[:3, :3], T4[:3, 3] = scale * Q, t
    centers = CENTERS[:3]
    dirs = [(POINT - Z) / np.linalg.norm(POINT - Z) + rng.normal(0, 1e-3, 3) for Z in centers]
    S3 = np.diag([1e-6, 2e-6, 3e-6])
    cams = np.array([[-1.0, 0.0, -6.0], [1.5, 0.2, -5.5]])
    Ps = [camera(c, POINT) for c in cams]
    xs = [project(P, POINT) + rng.normal(0, 0.5, 2) for P in Ps]
    a = triangulate([RayObservation(Z, d, direction_covariance=S3)
                     for Z, d in zip(centers, dirs, strict=True)],
                    [ViewObservation(P, x, sigma=0.5) for P, x in zip(Ps, xs, strict=True)])
    b = triangulate([RayObservation(scale * Q @ Z + t, Q @ d,
                                    direction_covariance=Q @ S3 @ Q.T)
                     for Z, d in zip(centers, dirs, strict=True)],
                    [ViewObservation(P @ np.linalg.inv(T4), x, sigma=0.5)
                     for P, x in zip(Ps, xs, strict=True)])
    np.testing.assert_allclose(b.values, scale * Q @ a.values + t,
                               atol=1e-8 * (1 + scale * 10 + np.abs(t).max()))
    np.testing.assert_allclose(b.covariance_theoretical,
                               scale**2 * Q @ a.covariance_theoretical @ Q.T,
                               rtol=1e-5, atol=1e-9 * scale**2)
    assert b.variance_factor.estimate == pytest.approx(a.variance_factor.estimate, rel=1e-6)
    np.testing.assert_allclose(b.diagnostics.test_statistic, a.diagnostics.test_statistic,
                               rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(b.diagnostics.redundancy, a.diagnostics.redundancy, rtol=1e-7)


def test_permuting_rays_permutes_the_diagnostics():
    rng = np.random.default_rng(8)
    rays = [RayObservation(Z, (POINT - Z) / np.linalg.norm(POINT - Z) + rng.normal(0, 1e-3, 3),
                           sigma_angle=s) for Z, s in zip(CENTERS, [1e-3, 2e-3, 1e-3, 5e-4,
                                                                    1e-3], strict=True)]
    p = np.array([3, 0, 4, 1, 2])
    a, b = triangulate(rays), triangulate([rays[i] for i in p])
    np.testing.assert_allclose(b.values, a.values, atol=1e-12)
    for name in ("redundancy", "test_statistic", "mdb", "sensitivity"):
        np.testing.assert_allclose(getattr(b.diagnostics, name), getattr(a.diagnostics, name)[p],
                                   rtol=1e-7)


def test_degenerate_configurations_are_named():
    with pytest.raises(NotEnoughObservations):
        triangulate(rays_to(POINT, CENTERS[:1]))
    # parallel rays (the point at infinity): the parallax is reported
    far = np.array([0.0, 0.0, 1e7])
    with pytest.raises(DegenerateConfiguration, match="parallel") as exc:
        triangulate(rays_to(far, CENTERS[:3]))
    assert exc.value.extra["parallax_angle"] < 3e-6
    assert exc.value.extra["parallax_angle"] == pytest.approx(
        np.arccos(np.clip((far - CENTERS[1]) @ (far - CENTERS[0]) / np.linalg.norm(
            far - CENTERS[1]) / np.linalg.norm(far - CENTERS[0]), -1, 1)), rel=0.2, abs=1e-7)
    # zero baseline: every centre at the same place
    with pytest.raises(DegenerateConfiguration, match="zero baseline"):
        triangulate([RayObservation(CENTERS[0], d, sigma_angle=1e-3)
                     for d in ([0, 0, 1.0], [0.1, 0, 1.0], [0, 0.1, 1.0])])
    # diverging rays: the nearest point is behind the centres
    with pytest.raises(DegenerateConfiguration, match="behind") as exc:
        triangulate([RayObservation(Z, Z - POINT, sigma_angle=1e-3) for Z in CENTERS[:3]])
    assert exc.value.path[0] == "rays"
    # a view whose point is behind the camera
    P = camera(np.array([0.0, 0, -6]), POINT)
    P_back = camera(np.array([0.0, 0, 12]), np.array([0.0, 0, 30.0]))
    with pytest.raises(DegenerateConfiguration, match="behind"):
        triangulate(views=[ViewObservation(P, project(P, POINT)),
                           ViewObservation(P_back, project(P_back, POINT))])
    with pytest.raises(DegenerateConfiguration, match="centre at infinity"):
        triangulate(views=[ViewObservation(P, project(P, POINT)),
                           ViewObservation(np.c_[np.eye(3)[:, :2], np.zeros(3), [0, 0, 1.0]],
                                           [0.1, 0.2])])
    with pytest.raises(InvalidCovariance):
        d = np.array([0.0, 0, 1])
        triangulate([RayObservation(CENTERS[0], d, direction_covariance=np.outer(d, d)),
                     RayObservation(CENTERS[1], d, sigma_angle=1e-3)])


def test_mirrored_cameras_look_the_other_way():
    """Horn 6.5's camera (det A = −1, K positive): P X̃ has a positive third coordinate for
    the points in front, but det H < 0, so by the right-handed convention they are behind."""
    c, s = np.cos(np.pi / 6), 0.5
    A = np.array([[0.0, 1.0, 0.0], [-s, 0.0, c], [-c, 0.0, -s]])
    K = np.array([[2000.0, 0, 512], [0, 2000, 512], [0, 0, 1]])
    t = np.array([0.0, 15.0, 30 * c + 50])
    X = np.array([12.7, 0.0, -10.0])
    Ps = [K @ np.c_[A, t + A @ [0.0, dy, 0.0]] for dy in (-10.0, 10.0)]
    assert all(np.linalg.det(P[:, :3]) < 0 and (P @ np.r_[X, 1])[2] > 0 for P in Ps)
    with pytest.raises(DegenerateConfiguration, match="behind"):
        triangulate(views=[ViewObservation(P, project(P, X)) for P in Ps])
    r = triangulate(views=[ViewObservation(P, project(P, X), mirrored=True) for P in Ps])
    np.testing.assert_allclose(r.values, X, atol=1e-9)
    assert all(g["in_front"] for g in r.geometry["point"]["rays"])


def test_api_triangulation():
    client = TestClient(app)
    doc = client.post("/v1/fit/triangulation", json=VIEWS_EXAMPLE).json()
    Ps = [np.array(v["P"]) for v in VIEWS_EXAMPLE["views"]]
    xs = [np.array(v["point"]) for v in VIEWS_EXAMPLE["views"]]
    blocks = [np.eye(2) * 0.09, np.eye(2) * 0.09, np.array(VIEWS_EXAMPLE["views"][2][
        "covariance"])]
    _, sol = dlt_triangulation(Ps, xs, blocks)
    np.testing.assert_allclose(doc["parameters"]["values"], sol.x, atol=1e-8)
    point = doc["geometry"]["point"]
    assert point["order"] == ["position[0]", "position[1]", "position[2]"]
    assert set(point["precision"]) >= {"planar", "cap", "achieved", "depth_direction"}
    assert len(doc["diagnostics"]) == 3 and doc["variance_factor"]["redundancy"] == 3
    assert set(doc["representation"]) == {"parameters", "point"}
    rays = client.post("/v1/fit/triangulation", json=RAYS_EXAMPLE).json()
    np.testing.assert_allclose(rays["parameters"]["values"], [12.0, 7.5, 3.2], atol=0.01)
    parallel = {"rays": [{"center": [0, 0, 0], "direction": [0, 0, 1], "sigma_angle": 1e-3},
                         {"center": [1, 0, 0], "direction": [0, 0, 1], "sigma_angle": 1e-3}]}
    bad = client.post("/v1/fit/triangulation", json=parallel)
    assert bad.status_code == 422 and bad.json()["code"] == "degenerate_configuration"
    assert bad.json()["parallax_angle"] == pytest.approx(0.0, abs=1e-12)
    one = client.post("/v1/fit/triangulation", json={"rays": parallel["rays"][:1]})
    assert one.json()["code"] == "not_enough_observations"
    both_forms = {"rays": [{**parallel["rays"][0], "direction_covariance": np.eye(3).tolist()},
                           parallel["rays"][1]]}
    assert client.post("/v1/fit/triangulation", json=both_forms).json()["code"] == \
        "validation_error"
    assert client.post("/v1/fit/triangulation", json={}).json()["code"] == "validation_error"
    start = client.post("/v1/fit/triangulation", json={**RAYS_EXAMPLE, "start": {"X": 1}})
    assert start.json()["code"] == "invalid_input"

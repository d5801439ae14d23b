"""RANSAC / MSAC starts for the catalog (issue 4, item 3): ``engine.ransac`` and
``options.ransac`` of the point-model endpoints.

Oracles: independent geometric fits of the inliers (scipy ``least_squares`` for the circle,
total least squares by SVD for the line and the plane), dense first-order propagation for the
test of every rejected point against the final estimate, scikit-image's ``ransac`` on the same
data for the inlier set, and Monte Carlo (fixed seeds, exact tests at a lenient level) for the
calibration of ``PointProblem.predict``."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import optimize, stats
from skimage.measure import CircleModel, LineModelND
from skimage.measure import ransac as sk_ransac

from app.main import create_app
from app.settings import Settings
from engine.covariance import ObservationCovariance
from engine.models.base import fit_point_model
from engine.models.circle2d import Circle2D
from engine.models.plane3d import Plane3D, fit_plane3d
from engine.problem import PointProblem
from engine.ransac import ransac, required_iterations
from schemas.catalog import CatalogResponse

SIGMA = 0.01
Z_DEFAULT = stats.norm.isf(0.0005)          # sqrt of the χ²₁ critical value at α0 = 0.001


@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings()))


def _noise(rng, shape, clip=2.5):
    return SIGMA * np.clip(rng.standard_normal(shape), -clip, clip)


def circle_data(n=40, n_out=16, seed=3):
    """Points of the circle (2, −1), r = 5 with σ = 0.01 (|noise| ≤ 2.5σ) and ``n_out`` gross
    outliers at least 0.5 from the circle."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, n)
    P = np.c_[2 + 5 * np.cos(th), -1 + 5 * np.sin(th)] + _noise(rng, (n, 2))
    out = np.sort(rng.choice(n, n_out, replace=False))
    for i in out:
        while True:
            q = rng.uniform(-8, 12, 2)
            if abs(np.hypot(*(q - [2, -1])) - 5) > 0.5:
                P[i] = q
                break
    return P, out


def line_data(n=30, n_out=15, seed=5):
    rng = np.random.default_rng(seed)
    t = rng.uniform(-10, 10, n)
    n_vec = np.array([np.cos(0.7), np.sin(0.7)])
    P = 3.0 * n_vec + t[:, None] * np.array([n_vec[1], -n_vec[0]]) + _noise(rng, (n, 2))
    out = np.sort(rng.choice(n, n_out, replace=False))
    for i in out:
        while True:
            q = rng.uniform(-12, 12, 2)
            if abs(q @ n_vec - 3.0) > 0.5:
                P[i] = q
                break
    return P, out


def plane_data(n=40, n_out=12, seed=7):
    rng = np.random.default_rng(seed)
    normal = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0])
    T = np.linalg.svd(normal[None, :])[2][1:]
    P = 100 * normal + rng.uniform(-5, 5, (n, 2)) @ T + _noise(rng, (n, 3))
    out = np.sort(rng.choice(n, n_out, replace=False))
    P[out] += normal * rng.choice([-1, 1], n_out)[:, None] * rng.uniform(0.5, 3, n_out)[:, None]
    return P, out


def post(client, endpoint, P, ransac_options, sigma=SIGMA, **options):
    body = {"points": P.tolist(), "covariance": {"sigma": sigma},
            "options": {"ransac": ransac_options, **options}}
    return client.post(f"/v1/fit/{endpoint}", json=body)


def outliers_of(doc, n):
    return sorted(set(range(n)) - set(doc["ransac"]["inliers"]))


# -- independent oracles ----------------------------------------------------------------------
def circle_oracle(P):
    """Geometric circle fit (scipy least_squares on the orthogonal distances), Σ = σ²(JᵀJ)⁻¹."""
    def res(x):
        return np.hypot(P[:, 0] - x[0], P[:, 1] - x[1]) - x[2]

    def jac(x):
        d = P - x[:2]
        e = d / np.hypot(d[:, 0], d[:, 1])[:, None]
        return np.c_[-e, -np.ones(len(P))]

    m = P.mean(axis=0)
    sol = optimize.least_squares(res, [*m, np.mean(np.hypot(*(P - m).T))], jac=jac,
                                 xtol=1e-15, ftol=1e-15, gtol=1e-15)
    J = jac(sol.x)
    return sol.x, SIGMA ** 2 * np.linalg.inv(J.T @ J)


def tls(P):
    """Total least squares hyperplane n·p = d (d ≥ 0) of equally weighted points."""
    m = P.mean(axis=0)
    n = np.linalg.svd(P - m)[2][-1]
    d = n @ m
    return (n, d) if d >= 0 else (-n, -d)


def normal_angles(n):
    return np.arccos(n[2]), np.arctan2(n[1], n[0])


def sph(theta, phi):
    s, c = np.sin(theta), np.cos(theta)
    return (np.array([s * np.cos(phi), s * np.sin(phi), c]),
            np.array([c * np.cos(phi), c * np.sin(phi), -s]),
            np.array([-s * np.sin(phi), s * np.cos(phi), 0.0]))


def plane_rejection_oracle(P_in, P_out):
    """z = −w/σ_w of points against the TLS plane of ``P_in``, with σ_w² = σ² + a Σ aᵀ and Σ
    the covariance of (θ, φ, d) (spherical angles of n) from the Gauss–Newton matrix."""
    n, d = tls(P_in)
    th, ph = normal_angles(n)
    n0, nt, nph = sph(th, ph)
    J = np.c_[P_in @ nt, P_in @ nph, -np.ones(len(P_in))]
    C = SIGMA ** 2 * np.linalg.inv(J.T @ J)
    a = np.c_[P_out @ nt, P_out @ nph, -np.ones(len(P_out))]
    w = P_out @ n0 - d
    return -w / np.sqrt(SIGMA ** 2 + np.einsum("ij,jk,ik->i", a, C, a))


# -- inliers, reproducibility, final estimate ---------------------------------------------------
def test_circle_msac_recovers_inliers_and_final_estimate_is_the_inlier_fit(client) -> None:
    P, out = circle_data()
    r = post(client, "circle2d", P, {"seed": 11})
    assert r.status_code == 200, r.text
    doc = r.json()
    CatalogResponse.model_validate(doc)
    rep = doc["ransac"]
    assert outliers_of(doc, len(P)) == out.tolist()
    assert rep["seed"] == 11 and rep["seed_given"] is True and rep["method"] == "msac"
    assert rep["threshold"] == pytest.approx(Z_DEFAULT, rel=1e-12) and rep["threshold_default"]
    assert rep["inlier_ratio"] == pytest.approx(24 / 40)
    assert rep["consensus_stable"] and rep["iterations"] <= rep["max_iterations"]
    # the final estimate is the geometric fit of the inliers
    inl = np.array(rep["inliers"])
    x, C = circle_oracle(P[inl])
    assert np.allclose(doc["parameters"]["values"], x, rtol=0, atol=1e-9)
    assert np.allclose(doc["covariance"]["theoretical"], C, rtol=1e-6, atol=1e-14)
    # its diagnostics and fitted values name the original points
    assert [e["group"] for e in doc["diagnostics"]] == inl.tolist()
    assert [e["indices"] for e in doc["diagnostics"]] == [[int(i)] for i in inl]
    assert rep["kept_indices"] == np.c_[2 * inl, 2 * inl + 1].ravel().tolist()
    fitted = np.array(doc["fitted"]).reshape(-1, 2)
    foot = x[:2] + x[2] * (P[inl] - x[:2]) / np.hypot(*(P[inl] - x[:2]).T)[:, None]
    assert np.allclose(fitted, foot, atol=1e-9)
    assert doc["summary"]["max_test_statistic"]["at"] in inl.tolist()
    # every rejected point against the final estimate: w = |p − c| − r, σ_w² = σ² + aΣaᵀ
    Q = P[out]
    e = (Q - x[:2]) / np.hypot(*(Q - x[:2]).T)[:, None]
    a = np.c_[-e, -np.ones(len(Q))]
    w = np.hypot(*(Q - x[:2]).T) - x[2]
    z = -w / np.sqrt(SIGMA ** 2 + np.einsum("ij,jk,ik->i", a, C, a))
    got = rep["rejected"]
    assert [g["point"] for g in got] == out.tolist()
    assert np.allclose([g["test_statistic"] for g in got], z, rtol=1e-6)
    assert np.allclose([g["distance"] for g in got], np.abs(w) / SIGMA, rtol=1e-9)
    assert np.allclose([g["p_value"] for g in got], 2 * stats.norm.sf(np.abs(z)), rtol=1e-6,
                       atol=1e-300)
    assert all(g["rejected"] for g in got)


def test_same_seed_same_response_and_drawn_seed_is_echoed(client) -> None:
    P, _ = circle_data(seed=4)
    a = post(client, "circle2d", P, {"seed": 2024, "scoring": "ransac"})
    b = post(client, "circle2d", P, {"seed": 2024, "scoring": "ransac"})
    assert a.status_code == b.status_code == 200
    assert a.content == b.content
    drawn = post(client, "circle2d", P, {"scoring": "ransac"}).json()["ransac"]
    assert drawn["seed_given"] is False and 0 <= drawn["seed"] < 2 ** 53
    again = post(client, "circle2d", P, {"scoring": "ransac", "seed": drawn["seed"]}).json()
    assert again["ransac"]["iterations"] == drawn["iterations"]
    assert again["ransac"]["best_sample"] == drawn["best_sample"]


def test_line_half_outliers_and_skimage_agrees(client) -> None:
    P, out = line_data()
    doc = post(client, "line2d", P, {"seed": 1, "confidence": 0.9999}).json()
    assert outliers_of(doc, len(P)) == out.tolist()
    inl = np.array(doc["ransac"]["inliers"])
    n, d = tls(P[inl])
    phi = np.arctan2(n[1], n[0])
    assert doc["parameters"]["values"] == pytest.approx([phi, d], abs=1e-9)
    # scikit-image's RANSAC with the same threshold in coordinate units
    _, mask = sk_ransac(P, LineModelND, 2, Z_DEFAULT * SIGMA, max_trials=2000, rng=0)
    assert np.flatnonzero(mask).tolist() == inl.tolist()


def test_circle_skimage_agrees() -> None:
    P, out = circle_data(n=30, n_out=12, seed=9)
    cov = ObservationCovariance("diagonal", P.size, sigmas=np.full(P.size, SIGMA))
    problem = PointProblem(lambda *a, **k: fit_point_model(Circle2D(), *a, **k), P, cov,
                           model=Circle2D())
    r = ransac(problem, seed=3)
    _, mask = sk_ransac(P, CircleModel, 3, Z_DEFAULT * SIGMA, max_trials=2000, rng=0)
    assert np.flatnonzero(mask).tolist() == r.inliers.tolist()
    assert sorted(q.point for q in r.rejected) == out.tolist()


def test_plane_with_30_percent_outliers_rejected_points_against_dense_oracle(client) -> None:
    P, out = plane_data()
    doc = post(client, "plane3d", P, {"seed": 8}).json()
    assert outliers_of(doc, len(P)) == out.tolist()
    inl = np.array(doc["ransac"]["inliers"])
    n, d = tls(P[inl])
    assert doc["parameters"]["values"] == pytest.approx([*n, d], abs=1e-9)
    z = plane_rejection_oracle(P[inl], P[out])
    got = doc["ransac"]["rejected"]
    assert np.allclose([g["test_statistic"] for g in got], z, rtol=1e-6)


@pytest.mark.parametrize("scoring", ["ransac", "msac"])
def test_best_sample_is_the_best_scored_hypothesis(client, scoring) -> None:
    """Replay the documented sampling (``default_rng(seed).choice(n, m, replace=False)`` per
    sample), solve every sample by TLS and score it independently: the reported best sample
    is the one with the most inliers (RANSAC) / the least truncated cost (MSAC)."""
    P, _ = plane_data(seed=17)
    doc = post(client, "plane3d", P, {"seed": 5, "scoring": scoring, "max_iterations": 8}
               ).json()
    rep = doc["ransac"]
    assert rep["method"] == scoring and rep["iterations"] == 8 and rep["sample_size"] == 3
    rng = np.random.default_rng(5)
    scores = []
    for _ in range(8):
        sample = np.sort(rng.choice(len(P), 3, replace=False))
        n, d = tls(P[sample])
        chi2 = ((P @ n - d) / SIGMA) ** 2
        t2 = Z_DEFAULT ** 2
        cost = float(np.minimum(chi2, t2).sum())
        scores.append(((cost,) if scoring == "msac" else (-int((chi2 <= t2).sum()), cost),
                       sample.tolist()))
    assert rep["best_sample"] == min(scores)[1]
    assert rep["stopped"] == "max_iterations (8) reached"


def test_sphere_and_ellipse_endpoints_take_ransac(client) -> None:
    rng = np.random.default_rng(2)
    u = rng.normal(size=(30, 3))
    P = np.array([1.0, 2.0, 3.0]) + 4 * u / np.linalg.norm(u, axis=1)[:, None] + _noise(
        rng, (30, 3))
    P[:8] += 2.0 * u[:8] / np.linalg.norm(u[:8], axis=1)[:, None]
    doc = post(client, "sphere3d", P, {"seed": 1}).json()
    assert outliers_of(doc, 30) == list(range(8))
    assert doc["parameters"]["values"] == pytest.approx([1, 2, 3, 4], abs=0.01)
    th = np.linspace(0, 2 * np.pi, 30, endpoint=False)
    E = np.c_[1 + 3 * np.cos(th), -2 + 1.5 * np.sin(th)] + _noise(rng, (30, 2))
    E[[3, 11, 20, 27]] = [[6.0, 4.0], [-4.0, 3.0], [0.5, -5.5], [1.0, -2.0]]
    doc = post(client, "ellipse2d", E, {"seed": 4}).json()
    assert outliers_of(doc, 30) == [3, 11, 20, 27]


# -- adaptive number of samples --------------------------------------------------------------
def test_required_iterations() -> None:
    assert required_iterations(0.5, 3, 0.99) == np.ceil(np.log(0.01) / np.log(1 - 0.125))
    assert required_iterations(1.0, 4, 0.99) == 1.0
    assert required_iterations(0.0, 2, 0.99) == np.inf


# -- calibration of the prediction of a new point ---------------------------------------------
def test_predict_is_calibrated_monte_carlo() -> None:
    """The test statistic of a fresh point against an estimate it did not enter is N(0, 1):
    a short circle arc (where A Σ_x̂x̂ Aᵀ matters) and a far-off plane with correlated point
    covariances (manifold parameters)."""
    rng = np.random.default_rng(20261213)
    K = 120
    zc, zp = [], []
    L = np.linalg.cholesky(np.array([[2.0, 0.6, 0.2], [0.6, 1.0, -0.3], [0.2, -0.3, 1.5]]))
    blocks = np.broadcast_to(SIGMA ** 2 * L @ L.T, (8, 3, 3))
    cov_p = ObservationCovariance("blocks", 24, blocks={3: np.array(blocks)},
                                  groups=__import__("engine.groups", fromlist=["Groups"])
                                  .Groups.uniform(8, 3))
    normal = np.array([0.3, 0.1, 1.0]) / np.linalg.norm([0.3, 0.1, 1.0])
    T = np.linalg.svd(normal[None, :])[2][1:]
    for _ in range(K):
        th = rng.uniform(0.0, 1.2, 9)
        P = np.c_[2 + 5 * np.cos(th), -1 + 5 * np.sin(th)] + SIGMA * rng.standard_normal((9, 2))
        cov = ObservationCovariance("diagonal", 18, sigmas=np.full(18, SIGMA))
        pr = PointProblem(lambda *a, **k: fit_point_model(Circle2D(), *a, **k), P, cov,
                          model=Circle2D())
        zc.append(pr.predict(pr.estimate(keep=np.arange(8)), 8)[0])
        Q = np.array([500.0, -300.0, 80.0]) + rng.uniform(-1, 1, (8, 2)) @ T \
            + rng.standard_normal((8, 3)) @ (SIGMA * L).T
        pp = PointProblem(fit_plane3d, Q, cov_p, model=Plane3D())
        zp.append(pp.predict(pp.estimate(keep=np.arange(7)), 7)[0])
    for z in (np.array(zc), np.array(zp)):
        assert stats.kstest(z, "norm").pvalue > 0.001
        X = float(z @ z)                          # Σ z² ~ χ²_K
        assert stats.chi2.ppf(0.0005, K) < X < stats.chi2.isf(0.0005, K)


def test_catalog_snooping_now_reports_the_final_test(client) -> None:
    P, _ = circle_data(n=12, n_out=0, seed=6)
    P[4] += [0.08, 0.05]
    body = {"points": P.tolist(), "covariance": {"sigma": SIGMA},
            "options": {"outliers": "snooping"}}
    doc = client.post("/v1/fit/circle2d", json=body).json()
    removed = doc["outliers"]["removed"]
    assert [r["group"] for r in removed] == [4]
    keep = np.delete(np.arange(12), 4)
    x, C = circle_oracle(P[keep])
    e = (P[4] - x[:2]) / np.hypot(*(P[4] - x[:2]))
    a = np.r_[-e, -1.0]
    w = np.hypot(*(P[4] - x[:2])) - x[2]
    assert removed[0]["final_test_statistic"] == pytest.approx(
        -w / np.sqrt(SIGMA ** 2 + a @ C @ a), rel=1e-6)


# -- refusals ---------------------------------------------------------------------------------
def test_degenerate_and_impossible_requests(client) -> None:
    t = np.linspace(0, 1, 10)
    collinear = np.c_[t, 2 * t + 1]
    r = post(client, "circle2d", collinear, {"seed": 1, "max_iterations": 50})
    assert r.status_code == 422 and r.json()["code"] == "degenerate_configuration"
    r = post(client, "circle2d", np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), {"seed": 1})
    assert r.status_code == 422 and r.json()["code"] == "not_enough_observations"
    P, _ = circle_data(n=12, n_out=0, seed=1)
    P += 0.05 * np.random.default_rng(0).standard_normal(P.shape)
    r = post(client, "circle2d", P, {"seed": 1, "threshold": 1e-9})
    assert r.status_code == 422 and r.json()["code"] == "not_enough_observations"
    r = post(client, "circle2d", P, {"seed": 1}, outliers="snooping")
    assert r.status_code == 422 and r.json()["code"] == "validation_error"
    for bad in ({"seed": -1}, {"confidence": 1.0}, {"threshold": 0}, {"scoring": "lmeds"},
                {"max_iterations": 0}, {"seed": 2 ** 53}, {"threshold": "3"}):
        r = post(client, "circle2d", P, bad)
        assert r.status_code == 422, bad
        assert r.json()["code"] == "validation_error"
    r = client.post("/v1/adjust/linear", json={"design_matrix": [[1.0], [1.0]],
                                                "observations": [1.0, 2.0],
                                                "options": {"ransac": {}}})
    assert r.status_code == 422


# -- transformations from point pairs -----------------------------------------------------------
def similarity_pairs(n=25, n_out=10, seed=12):
    """Source fixed, target σ = 0.01: t = [a −b; b a] s + (c, d), gross errors ≥ 0.5."""
    rng = np.random.default_rng(seed)
    S = rng.uniform(-20, 20, (n, 2))
    a, b, c, d = 1.2, 0.4, 30.0, -7.0
    T = S @ np.array([[a, -b], [b, a]]).T + [c, d] + _noise(rng, (n, 2))
    out = np.sort(rng.choice(n, n_out, replace=False))
    T[out] += rng.uniform(0.5, 5, (n_out, 2)) * rng.choice([-1, 1], (n_out, 2))
    return S, T, out


def similarity_oracle(S, T):
    """Linear least squares of seed (6.62) (the Gauss–Markov model with the source fixed)."""
    X, Y = S[:, 0], S[:, 1]
    one, zero = np.ones_like(X), np.zeros_like(X)
    A = np.r_[np.c_[X, -Y, one, zero], np.c_[Y, X, zero, one]]
    x = np.linalg.lstsq(A, np.r_[T[:, 0], T[:, 1]], rcond=None)[0]
    return x, SIGMA ** 2 * np.linalg.inv(A.T @ A)


def test_similarity2d_pairs_inliers_final_fit_and_rejected_tests(client) -> None:
    S, T, out = similarity_pairs()
    body = {"kind": "similarity", "source": S.tolist(), "target": T.tolist(),
            "target_covariance": {"sigma": SIGMA}, "options": {"ransac": {"seed": 3}}}
    r = client.post("/v1/fit/transform2d", json=body)
    assert r.status_code == 200, r.text
    doc = r.json()
    CatalogResponse.model_validate(doc)
    rep = doc["ransac"]
    assert outliers_of(doc, len(S)) == out.tolist() and rep["sample_size"] == 2
    inl = np.array(rep["inliers"])
    x, C = similarity_oracle(S[inl], T[inl])
    assert np.allclose(doc["parameters"]["values"], x, rtol=0, atol=1e-9)
    assert np.allclose(doc["covariance"]["theoretical"], C, rtol=1e-6, atol=1e-16)
    assert [e["indices"] for e in doc["diagnostics"]] == [[2 * i, 2 * i + 1] for i in inl]
    # the rejected pairs: w = T(x̂; s) − t, D(w) = σ²I + J C Jᵀ, sqrt(wᵀD⁻¹w/2) and χ²₂ p
    for g in rep["rejected"]:
        s, t = S[g["point"]], T[g["point"]]
        J = np.array([[s[0], -s[1], 1, 0], [s[1], s[0], 0, 1]])
        w = J @ x - t
        X2 = w @ np.linalg.solve(SIGMA ** 2 * np.eye(2) + J @ C @ J.T, w)
        assert g["test_statistic"] == pytest.approx(np.sqrt(X2 / 2), rel=1e-6)
        assert g["p_value"] == pytest.approx(stats.chi2.sf(X2, 2), rel=1e-6, abs=1e-300)
        assert g["indices"] == [2 * g["point"], 2 * g["point"] + 1]


def test_homography_pairs_agree_with_opencv(client) -> None:
    import cv2

    rng = np.random.default_rng(21)
    n = 40
    S = rng.uniform(0, 640, (n, 2))
    H = np.array([[0.9, 0.05, 20.0], [-0.03, 1.1, 10.0], [1e-4, 2e-4, 1.0]])
    W = np.c_[S, np.ones(n)] @ H.T
    sig = 0.5
    T = W[:, :2] / W[:, 2:] + sig * np.clip(rng.standard_normal((n, 2)), -2.5, 2.5)
    out = np.sort(rng.choice(n, 14, replace=False))
    T[out] += rng.uniform(10, 60, (14, 2)) * rng.choice([-1, 1], (14, 2))
    body = {"kind": "homography", "source": S.tolist(), "target": T.tolist(),
            "target_covariance": {"sigma": sig}, "options": {"ransac": {"seed": 9}}}
    doc = client.post("/v1/fit/transform2d", json=body).json()
    assert outliers_of(doc, n) == out.tolist()
    # OpenCV's RANSAC with the same threshold in pixels (source fixed: the Sampson distance
    # of a pair is its reprojection error over σ)
    _, mask = cv2.findHomography(S, T, cv2.RANSAC, doc["ransac"]["threshold"] * sig,
                                 maxIters=2000, confidence=0.999)
    assert np.flatnonzero(mask.ravel()).tolist() == doc["ransac"]["inliers"]


def test_rigid3d_pairs_final_estimate_is_kabsch_of_the_inliers(client) -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(31)
    n = 30
    S = rng.uniform(-10, 10, (n, 3))
    R = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    T = S @ R.T + [100.0, 50.0, 20.0] + _noise(rng, (n, 3))
    out = np.sort(rng.choice(n, 9, replace=False))
    T[out] += rng.uniform(0.5, 3, (9, 3)) * rng.choice([-1, 1], (9, 3))
    body = {"kind": "rigid", "source": S.tolist(), "target": T.tolist(),
            "target_covariance": {"sigma": SIGMA}, "options": {"ransac": {"seed": 2}}}
    doc = client.post("/v1/fit/transform3d", json=body).json()
    assert outliers_of(doc, n) == out.tolist()
    inl = np.array(doc["ransac"]["inliers"])
    P, Q = S[inl] - S[inl].mean(axis=0), T[inl] - T[inl].mean(axis=0)
    U, _, Vt = np.linalg.svd(Q.T @ P)
    Rk = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    tk = T[inl].mean(axis=0) - Rk @ S[inl].mean(axis=0)
    got = doc["parameters"]["values"]
    assert np.allclose(got[:3], Rotation.from_matrix(Rk).as_rotvec(), atol=1e-9)
    assert np.allclose(got[3:], tk, atol=1e-8)
    # with planes RANSAC is refused (no minimal solver for plane pairs)
    from app.routers.transform3d import EXAMPLE_PLANES

    r = client.post("/v1/fit/transform3d", json={**EXAMPLE_PLANES, "options": {"ransac": {}}})
    assert r.status_code == 422 and r.json()["code"] == "invalid_input"
    assert r.json()["errors"][0]["loc"] == ["options", "ransac"]


def test_pair_predict_is_calibrated_monte_carlo() -> None:
    """A fresh pair against an estimate it did not enter: X ~ χ²_d, both point sets observed
    (similarity 2-D; rigid 3-D on SO(3))."""
    from scipy.spatial.transform import Rotation

    from engine.models import transform2d, transform3d
    from engine.models.pairs import PairProblem

    rng = np.random.default_rng(7)
    K = 80
    results = {2: [], 3: []}
    R3 = Rotation.from_rotvec([0.4, 0.1, -0.3]).as_matrix()
    for _ in range(K):
        for d, model, M, t in ((2, transform2d.model_for("similarity"),
                                np.array([[1.1, -0.5], [0.5, 1.1]]), [40.0, -20.0]),
                               (3, transform3d.model_for("rigid"), R3, [1e3, 2e3, 50.0])):
            n = 6
            S0 = rng.uniform(-5, 5, (n, d))
            S = S0 + SIGMA * rng.standard_normal((n, d))
            T = S0 @ M.T + t + SIGMA * rng.standard_normal((n, d))
            cov = ObservationCovariance("diagonal", n * d, sigmas=np.full(n * d, SIGMA))
            pr = PairProblem(model, S, T, cov, cov)
            stat, _ = pr.predict(pr.estimate(keep=np.arange(n - 1)), n - 1)
            results[d].append(d * stat ** 2)
    for d, X in results.items():
        X = np.array(X)
        assert stats.kstest(X, "chi2", args=(d,)).pvalue > 0.001
        assert stats.chi2.ppf(0.0005, K * d) < X.sum() < stats.chi2.isf(0.0005, K * d)


def test_transform_snooping_reports_the_final_test(client) -> None:
    S, T, _ = similarity_pairs(n=12, n_out=0, seed=13)
    T[5] += [0.1, -0.08]
    body = {"kind": "similarity", "source": S.tolist(), "target": T.tolist(),
            "target_covariance": {"sigma": SIGMA}, "options": {"outliers": "snooping"}}
    doc = client.post("/v1/fit/transform2d", json=body).json()
    removed = doc["outliers"]["removed"]
    assert [r["group"] for r in removed] == [5] and removed[0]["indices"] == [10, 11]
    keep = np.delete(np.arange(12), 5)
    x, C = similarity_oracle(S[keep], T[keep])
    J = np.array([[S[5, 0], -S[5, 1], 1, 0], [S[5, 1], S[5, 0], 0, 1]])
    w = J @ x - T[5]
    X2 = w @ np.linalg.solve(SIGMA ** 2 * np.eye(2) + J @ C @ J.T, w)
    assert removed[0]["final_test_statistic"] == pytest.approx(np.sqrt(X2 / 2), rel=1e-6)

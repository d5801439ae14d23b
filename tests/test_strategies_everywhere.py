"""Every estimation endpoint goes through the one dispatcher (``app.estimation.run``): data
snooping finds a planted blunder, robust estimation downweights it, priors and variance
components apply, and a strategy that does not make sense is a 422 naming its field. The
expected values come from independent computations (closed forms, numpy least squares
without the blunder)."""

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import app

client = TestClient(app)

# ---------------------------------------------------------------- intersection2d

X_TRUE = np.array([3.0, -2.0])
SIGMA_Q = 0.01


def _lines(blunder: float = 8.0, at: int = 3):
    """Seven lines through X_TRUE, only their offsets uncertain (σ_q = 0.01, σ_α = 0: the
    rigorous point is then the least-squares point of Horn 1.1(f), a closed form); line ``at``
    moved by ``blunder`` σ across itself."""
    rng = np.random.default_rng(11)
    angles = np.linspace(0.0, np.pi, 7, endpoint=False) + 0.05
    along = rng.uniform(-4, 4, 7)
    e = rng.normal(0, SIGMA_Q, 7)
    e[at] += blunder * SIGMA_Q
    t = np.c_[np.cos(angles), np.sin(angles)]
    nu = np.c_[-np.sin(angles), np.cos(angles)]
    points = X_TRUE + along[:, None] * t + e[:, None] * nu
    body = {"lines": [{"point": p.tolist(), "direction": d.tolist(), "sigma_offset": SIGMA_Q}
                      for p, d in zip(points, t, strict=True)]}
    return body, nu, points


def _horn_point(nu, points, keep, prior=None):
    """The least-squares point ν_i·X = ν_i·p_i over the lines ``keep`` (equal σ), with a
    prior (index, mean, σ) as one more row."""
    A, b = nu[keep] / SIGMA_Q, np.einsum("ij,ij->i", nu, points)[keep] / SIGMA_Q
    if prior is not None:
        j, mean, s = prior
        A = np.vstack([A, np.eye(2)[j] / s])
        b = np.append(b, mean / s)
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    return x, np.linalg.inv(A.T @ A)


def test_intersection2d_snooping_finds_an_8_sigma_line():
    body, nu, points = _lines()
    plain = client.post("/v1/fit/intersection2d", json=body).json()
    x_all, _ = _horn_point(nu, points, np.arange(7))
    np.testing.assert_allclose(plain["parameters"]["values"], x_all, atol=1e-9)
    res = client.post("/v1/fit/intersection2d", json={**body, "options": {
        "outliers": "snooping"}})
    assert res.status_code == 200, res.text
    doc = res.json()
    assert [r["group"] for r in doc["outliers"]["removed"]] == [3]
    keep = np.array([0, 1, 2, 4, 5, 6])
    x, C = _horn_point(nu, points, keep)
    np.testing.assert_allclose(doc["parameters"]["values"], x, atol=1e-9)
    np.testing.assert_allclose(doc["covariance"]["theoretical"], C, rtol=1e-6, atol=1e-14)
    assert doc["outliers"]["kept_indices"] == [i for g in keep for i in (2 * g, 2 * g + 1)]
    # the removed line's test against the estimate without it: w = ν·(x̂ − p), σ_w² = σ_q² +
    # ν C νᵀ (Förstner 6.5.1)
    w = nu[3] @ (x - points[3])
    z = -w / np.sqrt(SIGMA_Q ** 2 + nu[3] @ C @ nu[3])
    assert doc["outliers"]["removed"][0]["final_test_statistic"] == pytest.approx(z, rel=1e-6)
    assert abs(z) > 6


def test_intersection2d_robust_downweights_the_line():
    body, nu, points = _lines()
    res = client.post("/v1/fit/intersection2d", json={**body, "options": {
        "robust": {"norm": "biweight"}}})
    assert res.status_code == 200, res.text
    doc = res.json()
    weights = doc["robust"]["weights"]
    assert weights[3] < 0.05 and min(w for i, w in enumerate(weights) if i != 3) > 0.5
    assert [e["group"] for e in doc["robust"]["excluded"]] == [3]
    x, _ = _horn_point(nu, points, np.array([0, 1, 2, 4, 5, 6]))
    np.testing.assert_allclose(doc["parameters"]["values"], x, atol=1e-9)


def test_intersection2d_prior_and_variance_components():
    body, nu, points = _lines(blunder=0.0)
    res = client.post("/v1/fit/intersection2d", json={**body, "priors": {
        "parameters": ["x"], "mean": [3.01], "covariance": {"sigmas": [0.002]}}})
    assert res.status_code == 200, res.text
    doc = res.json()
    x, C = _horn_point(nu, points, np.arange(7), prior=(0, 3.01, 0.002))
    np.testing.assert_allclose(doc["parameters"]["values"], x, atol=1e-9)
    np.testing.assert_allclose(doc["covariance"]["theoretical"], C, rtol=1e-6, atol=1e-14)
    assert "priors" in doc
    # one component for all lines: its factor is the variance factor of the plain estimate
    res = client.post("/v1/fit/intersection2d", json={**body, "options": {
        "variance_components": {"components": {"all": list(range(7))}}}})
    assert res.status_code == 200, res.text
    x0, _ = _horn_point(nu, points, np.arange(7))
    r = np.einsum("ij,ij->i", nu, points) - nu @ x0
    s0 = float(r @ r) / SIGMA_Q ** 2 / 5
    comp = res.json()["variance_components"]["components"]
    assert comp[0]["variance"] == pytest.approx(s0, rel=1e-4)


def test_intersection2d_refuses_ransac_naming_the_field():
    body, _, _ = _lines()
    res = client.post("/v1/fit/intersection2d", json={**body, "options": {
        "ransac": {"seed": 1}}})
    assert res.status_code == 422
    assert any("ransac" in e["path"] for e in res.json()["errors"])


# ---------------------------------------------------------------- basis

def _quadratic(blunder: float = 8.0, at: int = 5):
    """y = 1 + 0.5 x − 0.2 x² at 12 abscissae, σ = 0.01, observation ``at`` off by
    ``blunder`` σ."""
    rng = np.random.default_rng(5)
    x = np.linspace(-3.0, 4.0, 12)
    y = 1 + 0.5 * x - 0.2 * x ** 2 + rng.normal(0, 0.01, 12)
    y[at] += blunder * 0.01
    return x, y, {"x": x.tolist(), "y": y.tolist(), "basis": {"kind": "polynomial",
                                                             "degree": 2},
                  "covariance": {"sigma": 0.01}, "predict_at": [-2.5, 0.0, 3.5]}


def test_basis_snooping_finds_an_8_sigma_observation():
    x, y, body = _quadratic()
    res = client.post("/v1/fit/basis", json={**body, "options": {"outliers": "snooping"}})
    assert res.status_code == 200, res.text
    doc = res.json()
    assert [r["group"] for r in doc["outliers"]["removed"]] == [5]
    keep = np.delete(np.arange(12), 5)
    p = np.polyfit(x[keep], y[keep], 2)                # numpy's own least squares
    np.testing.assert_allclose(doc["prediction"]["value"], np.polyval(p, [-2.5, 0.0, 3.5]),
                               atol=1e-10)
    # the removed observation against the estimate without it: w = f(x5) − y5, σ_w² = σ² +
    # a Σ aᵀ (Förstner 6.5.1), with Σ from the raw-power design of the kept points
    V = np.vander(x[keep], 3)
    C = 0.01 ** 2 * np.linalg.inv(V.T @ V)
    a = np.vander(x[5:6], 3)[0]
    z = -(a @ p - y[5]) / np.sqrt(0.01 ** 2 + a @ C @ a)
    assert doc["outliers"]["removed"][0]["final_test_statistic"] == pytest.approx(z, rel=1e-6)


def test_basis_robust_downweights_the_observation():
    x, y, body = _quadratic()
    res = client.post("/v1/fit/basis", json={**body, "options": {"robust": {
        "norm": "biweight"}}})
    assert res.status_code == 200, res.text
    doc = res.json()
    w = np.array(doc["robust"]["weights"])
    assert w[5] < 0.05 and np.delete(w, 5).min() > 0.5
    keep = np.delete(np.arange(12), 5)
    p = np.polyfit(x[keep], y[keep], 2)
    np.testing.assert_allclose(doc["prediction"]["value"], np.polyval(p, [-2.5, 0.0, 3.5]),
                               atol=1e-10)


def test_basis_prior_on_a_coefficient():
    x = np.array([0, 0.5, 1, 1.5, 2, 3, 4, 5, 6, 8])
    y = np.array([2.9946, 2.1137, 1.5564, 1.1842, 0.9473, 0.6548, 0.495, 0.3812, 0.3131, 0.198])
    body = {"x": x.tolist(), "y": y.tolist(), "basis": {"kind": "exponential",
                                                        "rates": [-1.0, -0.2]},
            "covariance": {"sigma": 0.005},
            "priors": {"parameters": ["a1"], "mean": [1.95], "covariance": {"sigmas": [0.01]}}}
    res = client.post("/v1/fit/basis", json=body)
    assert res.status_code == 200, res.text
    A = np.c_[np.exp(-x), np.exp(-0.2 * x), ] / 0.005
    A = np.vstack([A, [1 / 0.01, 0]])
    b = np.append(y / 0.005, 1.95 / 0.01)
    np.testing.assert_allclose(res.json()["parameters"]["values"],
                               np.linalg.lstsq(A, b, rcond=None)[0], atol=1e-9)
    np.testing.assert_allclose(res.json()["covariance"]["theoretical"],
                               np.linalg.inv(A.T @ A), rtol=1e-8)
    assert "priors" in res.json()
    res = client.post("/v1/fit/basis", json={**body, "options": {"ransac": {"seed": 1}}})
    assert res.status_code == 422
    assert any("ransac" in e["path"] for e in res.json()["errors"])


# ---------------------------------------------------------------- triangulation

def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])


def _views(blunder: float = 8.0, at: int = 2):
    """Six cameras (f = 800 px) on an arc 5 m from X = (0.3, −0.2, 5), each looking at it;
    image points with σ = 0.5 px noise, view ``at`` off by ``blunder`` σ in u."""
    rng = np.random.default_rng(7)
    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    X = np.array([0.3, -0.2, 5.0])
    Ps, pts = [], []
    for k, a in enumerate(np.linspace(-0.5, 0.5, 6)):
        R = _rot_y(a)
        C = X - 5.0 * R.T @ np.array([0, 0, 1.0]) + np.array([0, 0.1 * k, 0])
        P = K @ R @ np.c_[np.eye(3), -C]
        q = P @ np.r_[X, 1]
        x = q[:2] / q[2] + rng.normal(0, 0.5, 2)
        if k == at:
            x[0] += blunder * 0.5
        Ps.append(P)
        pts.append(x)
    body = {"views": [{"P": P.tolist(), "point": x.tolist(), "sigma": 0.5}
                      for P, x in zip(Ps, pts, strict=True)]}
    return body, Ps, pts


def _reprojection_fit(Ps, pts, keep):
    """Maximum likelihood by scipy: min Σ |π(P_k X) − x_k|² over the views ``keep``."""
    from scipy import optimize

    def res(X):
        out = []
        for k in keep:
            q = Ps[k] @ np.r_[X, 1]
            out.append((q[:2] / q[2] - pts[k]) / 0.5)
        return np.concatenate(out)

    sol = optimize.least_squares(res, np.array([0.0, 0.0, 4.0]), xtol=1e-15, ftol=1e-15,
                                 gtol=1e-15)
    return sol.x, np.linalg.inv(sol.jac.T @ sol.jac)


def test_triangulation_snooping_finds_an_8_sigma_view():
    body, Ps, pts = _views()
    res = client.post("/v1/fit/triangulation", json={**body, "options": {
        "outliers": "snooping"}})
    assert res.status_code == 200, res.text
    doc = res.json()
    assert [r["group"] for r in doc["outliers"]["removed"]] == [2]
    X, C = _reprojection_fit(Ps, pts, [0, 1, 3, 4, 5])
    np.testing.assert_allclose(doc["parameters"]["values"], X, atol=1e-8)
    np.testing.assert_allclose(doc["covariance"]["theoretical"], C, rtol=1e-5)
    # the removed view against the point without it (Förstner 6.5.1): d = π(P X̂) − x,
    # D(d) = σ² I + J C Jᵀ, test statistic √(dᵀ D⁻¹ d / 2)
    q = Ps[2] @ np.r_[X, 1]
    d = q[:2] / q[2] - pts[2]
    J = (Ps[2][:2, :3] - np.outer(q[:2] / q[2], Ps[2][2, :3])) / q[2]
    S = 0.25 * np.eye(2) + J @ C @ J.T
    t = np.sqrt(d @ np.linalg.solve(S, d) / 2)
    assert doc["outliers"]["removed"][0]["final_test_statistic"] == pytest.approx(t, rel=1e-5)


def test_triangulation_robust_downweights_the_view_and_a_prior_applies():
    body, Ps, pts = _views()
    res = client.post("/v1/fit/triangulation", json={**body, "options": {
        "robust": {"norm": "biweight"}}})
    assert res.status_code == 200, res.text
    doc = res.json()
    w = np.array(doc["robust"]["weights"])
    assert w[2] < 0.05 and np.delete(w, 2).min() > 0.5
    X, _ = _reprojection_fit(Ps, pts, [0, 1, 3, 4, 5])
    np.testing.assert_allclose(doc["parameters"]["values"], X, atol=1e-8)
    # a prior on Z: the ML point of the clean views with the prior as one more residual
    body, Ps, pts = _views(blunder=0.0)
    res = client.post("/v1/fit/triangulation", json={**body, "priors": {
        "parameters": ["Z"], "mean": [5.01], "covariance": {"sigmas": [0.002]}}})
    assert res.status_code == 200, res.text
    from scipy import optimize

    def r(X):
        out = [(Ps[k] @ np.r_[X, 1])[:2] / (Ps[k] @ np.r_[X, 1])[2] - pts[k] for k in range(6)]
        return np.r_[np.concatenate(out) / 0.5, (X[2] - 5.01) / 0.002]

    sol = optimize.least_squares(r, np.array([0.0, 0.0, 4.0]), xtol=1e-15, ftol=1e-15,
                                 gtol=1e-15)
    np.testing.assert_allclose(res.json()["parameters"]["values"], sol.x, atol=1e-8)
    bad = client.post("/v1/fit/triangulation", json={**body, "options": {"ransac": {}}})
    assert bad.status_code == 422
    assert any("ransac" in e["path"] for e in bad.json()["errors"])


# ---------------------------------------------------------------- camera

def _camera(blunder: float = 8.0, at: int = 4):
    """A camera (f = 900 px, principal point (330, 250)) 6 m from twelve points in a 2 m
    box, image points with σ = 0.5 px, point ``at`` off by ``blunder`` σ in v."""
    rng = np.random.default_rng(9)
    K = np.array([[900.0, 0, 330], [0, 900, 250], [0, 0, 1]])
    R = _rot_y(0.2)
    C = np.array([0.5, -0.3, -6.0])
    P = K @ R @ np.c_[np.eye(3), -C]
    X = rng.uniform(-1, 1, (12, 3))
    q = np.c_[X, np.ones(12)] @ P.T
    x = q[:, :2] / q[:, 2:] + rng.normal(0, 0.5, (12, 2))
    x[at, 1] += blunder * 0.5
    return X, x, {"points_3d": X.tolist(), "points_2d": x.tolist(),
                  "covariance": {"sigma": 0.5}}


def _dlt_by_scipy(X, x, keep):
    """Maximum likelihood by scipy with p34 = 1 (11 unknowns): the unit p with the points in
    front, and the covariance of the projection of each point (gauge-free)."""
    from scipy import optimize

    def proj(theta, pts):
        P = np.append(theta, 1.0).reshape(3, 4)
        q = np.c_[pts, np.ones(len(pts))] @ P.T
        return q[:, :2] / q[:, 2:]

    A = []
    for Xi, xi in zip(X[keep], x[keep], strict=True):
        h = np.r_[Xi, 1]
        A += [np.r_[h, 0 * h, -xi[0] * h], np.r_[0 * h, h, -xi[1] * h]]
    p0 = np.linalg.svd(np.array(A))[2][-1]
    sol = optimize.least_squares(lambda t: ((proj(t, X[keep]) - x[keep]) / 0.5).ravel(),
                                 p0[:11] / p0[11], xtol=1e-15, ftol=1e-15, gtol=1e-15)
    p = np.append(sol.x, 1.0)
    p = p / np.linalg.norm(p)
    if (np.c_[X, np.ones(len(X))] @ p.reshape(3, 4)[2]).sum() < 0:
        p = -p
    Ct = np.linalg.inv(sol.jac.T @ sol.jac)

    def proj_cov(Xi):
        J = np.array([(proj(sol.x + e, Xi[None])[0] - proj(sol.x - e, Xi[None])[0]) / 2e-7
                      for e in np.eye(11) * 1e-7]).T          # central differences
        return J @ Ct @ J.T, proj(sol.x, Xi[None])[0]

    return p, proj_cov


def test_camera_snooping_finds_an_8_sigma_point_and_robust_downweights_it():
    X, x, body = _camera()
    res = client.post("/v1/fit/camera", json={**body, "options": {"outliers": "snooping"}})
    assert res.status_code == 200, res.text
    doc = res.json()
    assert [r["group"] for r in doc["outliers"]["removed"]] == [4]
    keep = np.delete(np.arange(12), 4)
    p, proj_cov = _dlt_by_scipy(X, x, keep)
    np.testing.assert_allclose(doc["parameters"]["values"], p, atol=1e-9)
    S, u = proj_cov(X[4])
    d = u - x[4]
    t = np.sqrt(d @ np.linalg.solve(0.25 * np.eye(2) + S, d) / 2)
    assert doc["outliers"]["removed"][0]["final_test_statistic"] == pytest.approx(t, rel=1e-4)
    res = client.post("/v1/fit/camera", json={**body, "options": {"robust": {
        "norm": "biweight"}}})
    assert res.status_code == 200, res.text
    doc = res.json()
    # 11 parameters from 12 points: redundancy numbers near 1/2 take the blunder's argument
    # down to ≈ 8σ·√r / √2 per component; it gets the least weight and the outlier test
    # against the robust fit excludes it
    w = np.array(doc["robust"]["weights"])
    assert int(np.argmin(w)) == 4 and w[4] < 0.4
    assert [e["group"] for e in doc["robust"]["excluded"]] == [4]
    np.testing.assert_allclose(doc["parameters"]["values"], p, atol=1e-9)


def test_camera_refuses_priors_and_ransac_naming_the_field():
    _, _, body = _camera()
    for extra, field in (({"priors": {"parameters": ["p11"], "mean": [0.1],
                                      "covariance": {"sigmas": [1.0]}}}, "priors"),
                         ({"options": {"ransac": {}}}, "ransac")):
        res = client.post("/v1/fit/camera", json={**body, **extra})
        assert res.status_code == 422
        assert any(field in e["path"] for e in res.json()["errors"])


def test_camera_one_variance_component_is_the_variance_factor():
    # with one component REML's fixed point is σ̂0² = Ω/R of the plain estimate (Förstner ch. 8)
    X, x, body = _camera(blunder=0.0)
    plain = client.post("/v1/fit/camera", json=body).json()
    res = client.post("/v1/fit/camera", json={**body, "options": {"variance_components": {
        "components": {"all": list(range(12))}}}})
    assert res.status_code == 200, res.text
    _, proj_cov = _dlt_by_scipy(X, x, np.arange(12))
    omega = sum(float(np.sum((proj_cov(X[i])[1] - x[i]) ** 2)) for i in range(12)) / 0.25
    assert plain["variance_factor"]["estimate"] == pytest.approx(omega / 13, rel=1e-6)
    comp = res.json()["variance_components"]["components"][0]
    assert comp["variance"] == pytest.approx(omega / 13, rel=1e-4)


# ---------------------------------------------------------------- transform3d with planes

_PLANE_SIGMA = [[2.5e-7, 0, 0, 0], [0, 2.5e-7, 0, 0], [0, 0, 2.5e-7, 0], [0, 0, 0, 4e-6]]


def _planes_body(blunder: float = 12.0, at: int = 2):
    """A rigid motion (rotation 0.6435 rad about z, translation (512.3, 1043.8, 97.2)) from
    four point pairs (target σ = 3 mm) and four plane pairs (target normals σ = 0.5 mrad,
    distances σ = 2 mm); plane ``at``'s distance off by ``blunder`` σ (12 σ: one of the
    pair's three constraints, its redundancy well below 1, carries it, so that 8 σ is not
    reliably detectable here; Baarda's δ0 = 4.13 applies to the normalised residual)."""
    rng = np.random.default_rng(15)
    c, s = 0.8, 0.6
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    t = np.array([512.3, 1043.8, 97.2])
    src = np.array([[0, 0, 0], [10, 0, 0.5], [10, 8, 1.2], [0, 8, 0.3]])
    tgt = src @ R.T + t + rng.normal(0, 0.003, (4, 3))
    ns = np.array([[0, 0, 1.0], [1, 0, 0], [0, 1, 0], [0, 0.6, 0.8]])
    ds = np.array([0.0, 10.0, 8.0, 4.0])
    planes = []
    for k, (n, d) in enumerate(zip(ns, ds, strict=True)):
        nt = R @ n + rng.normal(0, 0.0005, 3)
        nt /= np.linalg.norm(nt)
        dt = d + (R @ n) @ t + rng.normal(0, 0.002) + (blunder * 0.002 if k == at else 0)
        planes.append({"source": [*n.tolist(), d], "target": [*nt.tolist(), dt],
                       "target_covariance": _PLANE_SIGMA})
    return {"kind": "rigid", "source": src.tolist(), "target": tgt.tolist(),
            "target_covariance": {"sigma": 0.003}, "planes": planes}


def test_transform3d_planes_snooping_finds_an_8_sigma_plane():
    body = _planes_body()
    res = client.post("/v1/fit/transform3d", json={**body, "options": {
        "outliers": "snooping"}})
    assert res.status_code == 200, res.text
    doc = res.json()
    assert [r["group"] for r in doc["outliers"]["removed"]] == [4 + 2]   # points first
    # re-fit without the blundered plane: the same endpoint on the other request
    without = {**body, "planes": [p for k, p in enumerate(body["planes"]) if k != 2]}
    ref = client.post("/v1/fit/transform3d", json=without).json()
    np.testing.assert_allclose(doc["parameters"]["values"], ref["parameters"]["values"],
                               atol=1e-9)
    np.testing.assert_allclose(doc["covariance"]["theoretical"],
                               ref["covariance"]["theoretical"], rtol=1e-6, atol=1e-15)
    assert doc["variance_factor"]["redundancy"] == ref["variance_factor"]["redundancy"]
    # the removed plane pair's test against the final estimate: an independent computation
    stat, _ = _plane_pair_test(np.array(ref["parameters"]["values"]),
                               np.array(ref["covariance"]["theoretical"]),
                               body["planes"][2]["source"], body["planes"][2]["target"],
                               np.array(_PLANE_SIGMA))
    assert doc["outliers"]["removed"][0]["final_test_statistic"] == pytest.approx(stat, rel=1e-6)


def test_transform3d_planes_robust_downweights_the_plane():
    body = _planes_body()
    res = client.post("/v1/fit/transform3d", json={**body, "options": {"robust": {
        "norm": "biweight"}}})
    assert res.status_code == 200, res.text
    doc = res.json()
    w = np.array(doc["robust"]["weights"])
    assert w[6] < 0.05 and np.delete(w, 6).min() > 0.3
    assert [e["group"] for e in doc["robust"]["excluded"]] == [6]
    without = {**body, "planes": [p for k, p in enumerate(body["planes"]) if k != 2]}
    ref = client.post("/v1/fit/transform3d", json=without).json()
    np.testing.assert_allclose(doc["parameters"]["values"], ref["parameters"]["values"],
                               atol=1e-9)
    bad = client.post("/v1/fit/transform3d", json={**body, "options": {"ransac": {}}})
    assert bad.status_code == 422 and bad.json()["errors"][0]["path"] == "options.ransac"
    bad = client.post("/v1/fit/transform3d", json={**body, "priors": {
        "parameters": ["tx"], "mean": [1.0], "covariance": {"sigmas": [1.0]}}})
    assert bad.status_code == 422 and bad.json()["errors"][0]["path"].startswith("priors")


def test_transform3d_planes_variance_components_of_points_and_planes():
    # one factor for the point pairs and one for the plane pairs: with one component each
    # converged, the final estimate's variance factor is 1 (Förstner ch. 8, REML fixed point)
    body = _planes_body(blunder=0.0)
    res = client.post("/v1/fit/transform3d", json={**body, "options": {"variance_components": {
        "components": {"points": [0, 1, 2, 3], "planes": [4, 5, 6, 7]}}}})
    assert res.status_code == 200, res.text
    doc = res.json()
    assert doc["variance_components"]["converged"]
    assert [c["name"] for c in doc["variance_components"]["components"]] == ["points",
                                                                             "planes"]
    assert doc["variance_factor"]["estimate"] == pytest.approx(1.0, abs=1e-4)


# ---------------------------------------------------------------- relative pose

def _pose_body(blunder: float = 8.0, at: int = 3):
    """Eight affine correspondences of a general pose (points σ = 2e-4, affinities σ = 1e-3,
    normalised coordinates; the scene of tests/test_relative_pose.py), correspondence ``at``'s
    x₂ off by ``blunder`` σ across its epipolar line (along it a point error only shows in
    the affinity constraints)."""
    from engine.manifolds import skew
    from tests.test_relative_pose import B_TRUE, R_TRUE, scene

    rng = np.random.default_rng(21)
    x1, x2, A = scene(8, rng)
    x1 = x1 + rng.normal(0, 2e-4, x1.shape)
    x2 = x2 + rng.normal(0, 2e-4, x2.shape)
    A = A + rng.normal(0, 1e-3, A.shape)
    line = (skew(B_TRUE) @ R_TRUE.T).T @ np.r_[x1[at], 1.0]      # l₂ = Eᵀ x̃₁
    x2[at] += blunder * 2e-4 * line[:2] / np.linalg.norm(line[:2])
    return {"correspondences": [{"point1": p.tolist(), "point2": q.tolist(),
                                 "affinity": a.tolist()} for p, q, a in zip(x1, x2, A,
                                                                            strict=True)],
            "std_model": {"sigma_point": 2e-4, "sigma_affinity": 1e-3}}


def test_relative_pose_snooping_finds_an_8_sigma_correspondence_and_robust_downweights_it():
    body = _pose_body()
    without = {**body, "correspondences": [c for k, c in enumerate(body["correspondences"])
                                           if k != 3]}
    ref = client.post("/v1/fit/relative-pose", json=without).json()
    assert ref["geometry"]["accepted_model"] == "general"
    res = client.post("/v1/fit/relative-pose", json={**body, "options": {
        "outliers": "snooping"}})
    assert res.status_code == 200, res.text
    doc = res.json()
    assert [r["group"] for r in doc["outliers"]["removed"]] == [3]
    np.testing.assert_allclose(doc["parameters"]["values"], ref["parameters"]["values"],
                               atol=1e-9)
    np.testing.assert_allclose(doc["covariance"]["theoretical"],
                               ref["covariance"]["theoretical"], rtol=1e-6, atol=1e-15)
    # the removed group's test against the estimate without it equals, to first order, its
    # test in the estimate with it (Baarda: w_gᵀ D(w_g)⁻¹ w_g = v_gᵀ Σ_vv,g⁻¹ v_g), which the
    # diagnostics compute from the redundancy matrix, not from a prediction
    removed = doc["outliers"]["removed"][0]
    assert removed["final_test_statistic"] == pytest.approx(removed["test_statistic"],
                                                            rel=0.02)
    res = client.post("/v1/fit/relative-pose", json={**body, "options": {"robust": {
        "norm": "biweight"}}})
    assert res.status_code == 200, res.text
    doc = res.json()
    w = np.array(doc["robust"]["weights"])
    # the blunder is in one of the group's three constraints, its argument √(Ω/r) diluted:
    # the least weight by far, and the test against the robust fit excludes it
    assert w[3] < 0.4 and np.delete(w, 3).min() > 0.8
    assert [e["group"] for e in doc["robust"]["excluded"]] == [3]
    np.testing.assert_allclose(doc["parameters"]["values"], ref["parameters"]["values"],
                               atol=1e-9)
    for extra, field in (({"priors": {"parameters": ["r1"], "mean": [0.0],
                                      "covariance": {"sigmas": [1.0]}}}, "priors"),
                         ({"options": {"ransac": {}}}, "options.ransac")):
        bad = client.post("/v1/fit/relative-pose", json={**body, **extra})
        assert bad.status_code == 422
        assert bad.json()["errors"][0]["path"].startswith(field)


# ---------------------------------------------------------------- transform2d (point pairs)

def _similarity_rows(S):
    """Design of t = [[a, −b], [b, a]] s + [c, d] (Förstner (6.62)), rows x then y per pair."""
    A = np.zeros((2 * len(S), 4))
    A[0::2] = np.c_[S[:, 0], -S[:, 1], np.ones(len(S)), np.zeros(len(S))]
    A[1::2] = np.c_[S[:, 1], S[:, 0], np.zeros(len(S)), np.ones(len(S))]
    return A


def test_transform2d_rescaled_variances_reach_the_estimate():
    # robust estimation and variance components rescale the pairs' covariance: the estimate
    # with pair 0's variance ×100 is weighted least squares with that weight (closed form)
    from engine.models import transform2d
    from engine.models.pairs import PairProblem

    rng = np.random.default_rng(1)
    S = rng.uniform(0, 10, (8, 2))
    T = S @ np.array([[0.9, -0.2], [0.2, 0.9]]).T + [100, 50] + rng.normal(0, 0.01, (8, 2))
    p = PairProblem(transform2d.model_for("similarity"), S, T, None, None)
    scale = np.r_[100.0, np.ones(7)]
    got = p.estimate(variance_scale=scale)
    w = np.repeat(1 / np.sqrt(scale), 2)
    A = _similarity_rows(S)
    x = np.linalg.lstsq(A * w[:, None], T.ravel() * w, rcond=None)[0]
    np.testing.assert_allclose(got.values, x, atol=1e-9)
    np.testing.assert_allclose(got.covariance_theoretical,
                               np.linalg.inv((A * w[:, None]).T @ (A * w[:, None])), rtol=1e-8,
                               atol=1e-14)


def test_transform2d_robust_downweights_an_8_sigma_pair():
    rng = np.random.default_rng(2)
    S = rng.uniform(0, 10, (8, 2))
    T = S @ np.array([[0.9, -0.2], [0.2, 0.9]]).T + [100, 50] + rng.normal(0, 0.01, (8, 2))
    T[5, 1] += 0.08
    body = {"kind": "similarity", "source": S.tolist(), "target": T.tolist(),
            "target_covariance": {"sigma": 0.01}, "options": {"robust": {"norm": "biweight"}}}
    res = client.post("/v1/fit/transform2d", json=body)
    assert res.status_code == 200, res.text
    doc = res.json()
    w = np.array(doc["robust"]["weights"])
    assert w[5] < 0.05 and np.delete(w, 5).min() > 0.5
    keep = np.delete(np.arange(8), 5)
    x = np.linalg.lstsq(_similarity_rows(S[keep]), T[keep].ravel(), rcond=None)[0]
    np.testing.assert_allclose(doc["parameters"]["values"], x, atol=1e-9)


# ---------------------------------------------------------------- Monte Carlo samples

def _problems():
    """Each converted endpoint's problem from its adapter, and its observations in the
    problem's order (what ``with_observations`` takes)."""
    from app.adapters.basis import basis_problem
    from app.adapters.camera import camera_problem
    from app.adapters.intersection import intersection_problem
    from app.adapters.relative_pose import relative_pose_problem
    from app.adapters.transforms import plane_pairs_problem
    from app.adapters.triangulation import triangulation_problem
    from engine.models import transform3d
    from schemas.basis import BasisRequest
    from schemas.camera import CameraRequest
    from schemas.intersection2d import IntersectionRequest
    from schemas.relative_pose import RelativePoseRequest
    from schemas.transforms import Transform3DRequest
    from schemas.triangulation import TriangulationRequest

    body, _, _ = _lines()
    p = intersection_problem(IntersectionRequest(**body))
    yield p, np.concatenate([[ln.offset, ln.angle] for ln in p.lines])
    x, y, body = _quadratic()
    yield basis_problem(BasisRequest(**body)), y
    body, _, pts = _views()
    yield triangulation_problem(TriangulationRequest(**body)), np.concatenate(pts)
    X, x, body = _camera()
    yield camera_problem(CameraRequest(**body)), np.c_[X, x].ravel()
    body = _planes_body()
    req = Transform3DRequest(**body)
    yield plane_pairs_problem(transform3d.model_for("rigid"), req), np.r_[
        np.c_[req.source, req.target].ravel(),
        np.concatenate([p.source + p.target for p in req.planes])]
    body = _pose_body()
    yield relative_pose_problem(RelativePoseRequest(**body))[0], np.concatenate([
        [*c["point1"], *c["point2"], *np.asarray(c["affinity"]).T.ravel()]
        for c in body["correspondences"]])


@pytest.mark.parametrize("k", range(6))
def test_with_observations_of_the_own_observations_gives_the_same_estimate(k):
    # the Monte Carlo check's samples: the problem with its own observations re-estimates to
    # the same values; shifted observations of the first group move the estimate
    problem, values = list(_problems())[k]
    ref = problem.estimate()
    again = problem.with_observations(values).estimate()
    np.testing.assert_allclose(again.values, ref.values, rtol=1e-9, atol=1e-12)
    shifted = values.copy()
    shifted[:2] += 1e-3 * (np.abs(values[:2]) + 1e-2)     # the first group's first values
    moved = problem.with_observations(shifted).estimate()
    assert np.max(np.abs(moved.values - ref.values)) > 1e-9


def _plane_pair_test(values, cov, source, target, target_cov):
    """The test of a plane pair against a rigid motion estimated without it, written out
    independently: constraints [Uᵀ(R n_s − n̂_t), d_s + (R n_s)·τ − d_t] (U: any orthonormal
    basis ⟂ the observed target normal; the test is invariant to that choice), R = exp(S(δr))
    R̂, Jacobians by central differences, D(w) = B Σ_t Bᵀ + A Σ_x̂x̂ Aᵀ with the target plane's
    covariance projected onto the tangent of its unit normal (the source plane fixed)."""
    from scipy.linalg import null_space
    from scipy.spatial.transform import Rotation

    R0 = Rotation.from_rotvec(values[:3]).as_matrix()
    ns, ds = np.asarray(source[:3]), source[3]
    y0 = np.asarray(target, dtype=float)
    U = null_space(y0[None, :3])

    def f(p, y):
        m = Rotation.from_rotvec(p[:3]).as_matrix() @ R0 @ ns
        nt = y[:3] / np.linalg.norm(y[:3])
        return np.r_[U.T @ (m - nt), ds + m @ p[3:] - y[3]]

    def jac(fun, z, h=1e-6):
        return np.column_stack([(fun(z + h * e) - fun(z - h * e)) / (2 * h)
                                for e in np.eye(z.size)])

    p0 = np.r_[np.zeros(3), values[3:6]]
    A = jac(lambda p: f(p, y0), p0)
    B = jac(lambda y: f(p0, y), y0)
    P = np.eye(4)
    P[:3, :3] -= np.outer(y0[:3], y0[:3])
    w = f(p0, y0)
    X = w @ np.linalg.solve(B @ P @ target_cov @ P @ B.T + A @ cov @ A.T, w)
    return np.sqrt(X / 3), X


@pytest.mark.parametrize(("blunder", "at"), [(12.0, 2), (20.0, 1)])
def test_transform3d_planes_biweight_converges_and_tests_the_removed_plane(blunder, at):
    """The biweight on plane pairs (three constraints per group) converges although weight-0
    groups leave the estimate: their test (``predict``) and that of down-weighted groups
    (``reweighted_chi2``) are the same exact leave-out test. The removed plane pair gets its
    final test statistic, that of an independent re-fit without it."""
    from scipy import stats

    body = _planes_body(blunder, at)
    res = client.post("/v1/fit/transform3d", json={**body, "options": {"robust": {
        "norm": "biweight"}}})
    assert res.status_code == 200, res.text
    doc = res.json()
    g = 4 + at
    assert [e["group"] for e in doc["robust"]["excluded"]] == [g]
    without = {**body, "planes": [p for k, p in enumerate(body["planes"]) if k != at]}
    ref = client.post("/v1/fit/transform3d", json=without).json()
    np.testing.assert_allclose(doc["parameters"]["values"], ref["parameters"]["values"],
                               atol=1e-9)
    plane = body["planes"][at]
    stat, X = _plane_pair_test(np.array(ref["parameters"]["values"]),
                               np.array(ref["covariance"]["theoretical"]), plane["source"],
                               plane["target"], np.array(_PLANE_SIGMA))
    ex = doc["robust"]["excluded"][0]
    assert ex["final_test_statistic"] == pytest.approx(stat, rel=1e-6)
    assert ex["final_p_value"] == pytest.approx(stats.chi2.sf(X, 3), rel=1e-5)
    assert stat > 4.0            # a 12 σ / 20 σ distance error, seen through redundancy < 1

"""Against the libraries our users would otherwise pick (scikit-image, OpenCV), on the same
data: where they solve the same least-squares problem we agree with them; where they fit
algebraically, our geometric fits are at least as accurate (Monte Carlo against the truth)."""

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from skimage.measure import CircleModel, EllipseModel, LineModelND
from skimage.transform import ProjectiveTransform, SimilarityTransform

from app.main import app
from engine.covariance import build_covariance
from engine.groups import Groups
from engine.models.base import fit_point_model
from engine.models.circle2d import Circle2D
from engine.models.ellipse2d import fit_ellipse


def iso(n, sigma):
    return build_covariance(2 * n, Groups.uniform(n, 2), sigma=sigma)


def test_circle_on_a_short_arc_is_unbiased_where_scikit_image_is_not():
    # seed notes ch. 33: 0.6 rad of r = 5, σ = 0.02: algebraic fits shrink the radius
    rng = np.random.default_rng(1)
    t = np.linspace(0.2, 0.8, 20)
    P0 = np.c_[2 + 5 * np.cos(t), -1 + 5 * np.sin(t)]
    ours, theirs = [], []
    for _ in range(150):
        P = P0 + rng.normal(0, 0.02, P0.shape)
        ours.append(fit_point_model(Circle2D(), P, iso(20, 0.02)).values[2])
        theirs.append(CircleModel.from_estimate(P).radius)
    ours, theirs = np.array(ours), np.array(theirs)
    se = ours.std() / np.sqrt(len(ours))
    assert abs(ours.mean() - 5.0) < 3.5 * se                       # no significant bias
    assert theirs.mean() < 5.0 - 0.15                              # skimage: ~4.72
    assert np.sqrt(np.mean((ours - 5) ** 2)) < np.sqrt(np.mean((theirs - 5) ** 2))


def test_circle_agrees_with_scikit_image_on_a_full_circle():
    rng = np.random.default_rng(2)
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    P = np.c_[1 + 3 * np.cos(t), 2 + 3 * np.sin(t)] + rng.normal(0, 1e-3, (40, 2))
    ours = fit_point_model(Circle2D(), P, iso(40, 1e-3)).values
    m = CircleModel.from_estimate(P)
    np.testing.assert_allclose(ours, [*m.center, m.radius], atol=2e-5)   # σ/√N level


@pytest.mark.parametrize("arc", [np.pi / 1.2, 2 * np.pi])
def test_ellipse_at_least_as_accurate_as_scikit_image_and_opencv(arc):
    rng = np.random.default_rng(3)
    truth = np.array([1.0, -2.0, 5.0, 2.0, 0.4])              # cx, cy, a, b, θ
    s = np.linspace(0, arc, 30, endpoint=arc < 2 * np.pi)
    R = np.array([[np.cos(0.4), -np.sin(0.4)], [np.sin(0.4), np.cos(0.4)]])
    P0 = np.c_[5 * np.cos(s), 2 * np.sin(s)] @ R.T + truth[:2]
    err = {"ours": [], "skimage": [], "opencv": []}
    for _ in range(60):
        P = P0 + rng.normal(0, 0.03, P0.shape)
        g = fit_ellipse(P, iso(30, 0.03)).geometry["ellipse"]
        err["ours"].append(np.r_[g["center"].value, g["semi_axes"].value] - truth[:4])
        m = EllipseModel.from_estimate(P)
        ax = sorted(m.axis_lengths, reverse=True)
        err["skimage"].append(np.r_[m.center, ax] - truth[:4])
        (cx, cy), (w, h), _ = cv2.fitEllipse(P.astype(np.float32))
        err["opencv"].append(np.r_[cx, cy, max(w, h) / 2, min(w, h) / 2] - truth[:4])
    rms = {k: np.sqrt(np.mean(np.square(v))) for k, v in err.items()}
    assert rms["ours"] <= 1.02 * rms["skimage"], rms
    assert rms["ours"] <= 1.02 * rms["opencv"], rms


def test_line_equals_scikit_image_total_least_squares():
    rng = np.random.default_rng(4)
    x = np.linspace(0, 10, 25)
    P = np.c_[x, 0.3 * x + 1] + rng.normal(0, 0.05, (25, 2))
    doc = TestClient(app).post("/v1/fit/line2d", json={"points": P.tolist(),
                                                       "covariance": {"sigma": 0.05}}).json()
    phi, d = doc["parameters"]["values"]
    n = np.array([np.cos(phi), np.sin(phi)])
    m = LineModelND.from_estimate(P)
    assert abs(n @ m.direction) < 1e-9                             # same direction
    assert n @ m.origin == pytest.approx(d, abs=1e-9)              # same offset


def test_similarity_equals_scikit_image_and_homography_fits_no_worse_than_opencv():
    rng = np.random.default_rng(5)
    src = rng.uniform(-10, 10, (12, 2))
    tf = SimilarityTransform(scale=1.3, rotation=0.4, translation=(2, -1))
    dst = tf(src) + rng.normal(0, 0.01, src.shape)
    client = TestClient(app)
    doc = client.post("/v1/fit/transform2d", json={
        "kind": "similarity", "source": src.tolist(), "target": dst.tolist(),
        "target_covariance": {"sigma": 0.01}}).json()
    est = SimilarityTransform.from_estimate(src, dst)
    a, b, c, d = doc["parameters"]["values"]
    np.testing.assert_allclose(np.array([[a, -b, c], [b, a, d]]), est.params[:2], atol=1e-9)
    H = np.array([[1.1, 0.1, 3], [-0.05, 0.9, 1], [1e-3, 2e-3, 1]])
    dst = ProjectiveTransform(H)(src) + rng.normal(0, 0.01, src.shape)
    doc = client.post("/v1/fit/transform2d", json={
        "kind": "homography", "source": src.tolist(), "target": dst.tolist(),
        "target_covariance": {"sigma": 0.01}}).json()
    Hcv, _ = cv2.findHomography(src, dst, 0)
    cv_rss = np.sum((ProjectiveTransform(Hcv)(src) - dst) ** 2) / 0.01**2
    sk_rss = np.sum((ProjectiveTransform.from_estimate(src, dst)(src) - dst) ** 2) / 0.01**2
    omega = doc["variance_factor"]["omega"]
    assert omega <= cv_rss * (1 + 1e-9) and omega <= sk_rss * (1 + 1e-9)

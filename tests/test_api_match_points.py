"""HTTP: /v1/match/points — each keypoint's answer is the /v1/match/lsm answer of its two
patches, the keypoint's image in OpenCV pixel coordinates is right on a real image under a
known shift and affinity, one bad keypoint is its own error, PNG and arrays agree."""

from __future__ import annotations

import numpy as np
from fastapi.testclient import TestClient

from app.images import encode_png
from app.main import app
from tests.api import strict_json
from tests.textures import crop, image, warp

client = TestClient(app)


def _images(A=None, t=(1.3, -0.7), seed=0):
    """Image 1: 96×96 of skimage's camera around (300, 200) with noise 2; image 2 its view
    under x₂ = c + A (x₁ − c) + t about the image centre c, same noise. OpenCV pixel
    convention: pixel (r, c) at (x, y) = (c, r)."""
    A = np.eye(2) if A is None else A
    rng = np.random.default_rng(seed)
    centre = (300, 200)
    g1 = crop("camera", centre, (97, 97)) + rng.normal(0, 2, (97, 97))
    g2 = warp("camera", centre, (97, 97), A, np.asarray(t)) + rng.normal(0, 2, (97, 97))
    return g1, g2


def _truth(A, t, x, y):
    c = np.array([48.0, 48.0])
    return c + A @ (np.array([x, y]) - c) + np.asarray(t)


def test_keypoints_land_on_their_true_images_and_equal_single_lsm_answers():
    A = np.array([[1.02, 0.03], [-0.04, 0.99]])
    g1, g2 = _images(A)
    kps = [{"x": 25.3, "y": 40.7}, {"x": 55.2, "y": 55.4}, {"x": 70.8, "y": 25.1},
           {"x": 3, "y": 50}]                                   # the last: off the border
    body = {"image1": g1.tolist(), "image2": g2.tolist(), "keypoints": kps,
            "sigma_n": 2.0}
    r = client.post("/v1/match/points", json=body)
    assert r.status_code == 200, r.text
    doc = strict_json(r)
    assert doc["n_matched"] == 3 and doc["n_failed"] == 1
    bad = doc["points"][3]["error"]
    assert bad["code"] == "invalid_input" and "leaves image 1" in bad["detail"]
    for p, kp in zip(doc["points"][:3], kps[:3], strict=True):
        truth = _truth(A, (1.3, -0.7), kp["x"], kp["y"])
        err = np.array([p["x2"], p["y2"]]) - truth
        assert np.hypot(*err) < 0.1, (err, p["std"])
        assert p["verdict"] == "ok"
        # the same two patches through /v1/match/lsm give the same answer
        x1, y1 = p["patch1_centre"]
        x2, y2 = p["patch2_centre"]
        p1 = g1[y1 - 10:y1 + 11, x1 - 10:x1 + 11]
        p2 = g2[y2 - 15:y2 + 16, x2 - 15:x2 + 16]
        xy = np.array([kp["x"], kp["y"]])
        shift = xy + np.zeros(2) - np.eye(2) @ (xy - [x1, y1]) - [x2, y2]
        single = strict_json(client.post("/v1/match/lsm", json={
            "patch1": p1.tolist(), "patch2": p2.tolist(), "mode": "asymmetric",
            "sigma_n": 2.0, "approximate": {"shift": shift.tolist()}}))
        # (the keypoints are matched together, vectorised: equal to rounding)
        np.testing.assert_allclose(p["match"]["values"], single["values"], rtol=1e-8)
        for kind in ("theoretical", "empirical"):
            np.testing.assert_allclose(p["match"]["covariance"][kind],
                                       single["covariance"][kind], rtol=1e-8,
                                       atol=1e-8 * np.max(np.abs(single["covariance"][kind])))
        assert single["verdict"] == p["verdict"]


def test_compact_output_png_and_approximate_shift():
    g1, g2 = _images(t=(6.0, -5.0))
    kps = [{"x": 40, "y": 40, "shift": [6, -5]}, {"x": 55, "y": 45, "shift": [5.5, -4.5]}]
    body = {"image1": {"png_base64": encode_png(g1 + 20, 16)},
            "image2": {"png_base64": encode_png(g2 + 20, 16)}, "keypoints": kps,
            "sigma_n": 2.0, "compact": True, "mode": "symmetric"}
    doc = strict_json(client.post("/v1/match/points", json=body))
    for p, kp in zip(doc["points"], kps, strict=True):
        assert set(p) == {"index", "x", "y", "x2", "y2", "std", "verdict"}
        truth = _truth(np.eye(2), (6.0, -5.0), kp["x"], kp["y"])
        assert np.hypot(p["x2"] - truth[0], p["y2"] - truth[1]) < 0.1


def test_even_patch_size_is_a_validation_error():
    g1, g2 = _images()
    r = client.post("/v1/match/points", json={"image1": g1.tolist(), "image2": g2.tolist(),
                                              "keypoints": [{"x": 40, "y": 40}],
                                              "patch_size": 20})
    assert r.status_code == 422 and r.json()["code"] == "validation_error"


def test_image_helper_is_the_sample_image():
    assert image("camera").shape == (512, 512)

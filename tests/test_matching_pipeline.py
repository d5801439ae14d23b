"""The issue-8 endpoints piped into each other over HTTP: LSM answers fed unchanged into
``/v1/fit/relative-pose`` and ``/v1/match/triplet-check``.

Scene: piecewise-planar, one local plane per point (a single plane would leave the two-fold
ambiguity of the plane-induced homography's decomposition), textured with an analytic sum of
sinusoids in plane coordinates; three calibrated cameras (K with skew) with known R, b and
known radiometric differences. Every grey value of every patch is the texture evaluated at
the point where the pixel's ray meets the plane (through the plane-induced homography, no
resampling of one grid), plus white noise of known σ. The truth of A and t is the derivative
of the exact image-to-image map of the plane, by central differences."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import stats
from scipy.spatial.transform import Rotation

from app.main import app
from engine.errors import InvalidInput
from engine.matching.lsm import match
from engine.matching.pipeline import pose_correspondence, triplet_parameters
from engine.matching.triplet import MODELS as TRIPLET_MODELS
from engine.matching.triplet import triplet_check, triplet_input
from tests.api import ok, strict_json

client = TestClient(app)
K = np.array([[800.0, 0.4, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
K_INV = np.linalg.inv(K)
R2 = Rotation.from_rotvec([0.02, -0.15, 0.01]).as_matrix()
C2 = np.array([1.0, 0.05, 0.1])
# camera i: X_i = R_i (X − C_i); grey values contrast·texture + brightness
VIEWS = [(np.eye(3), np.zeros(3), 1.0, 0.0),
         (R2, C2, 1.1, 4.0),
         (Rotation.from_rotvec([-0.08, 0.05, -0.03]).as_matrix(), np.array([0.3, -0.8, 0.05]),
          0.9, -3.0)]
SIGMA_N = 1.0
SIZE = 21
_rng = np.random.default_rng(5)
_r, _a = _rng.uniform(0.03, 0.07, 30), _rng.uniform(0, np.pi, 30)
FREQ = np.column_stack([_r * np.cos(_a), _r * np.sin(_a)])        # cycles per texture unit
PHASE = _rng.uniform(0, 2 * np.pi, 30)
UNIT = 160.0                       # texture units per scene unit (≈ pixels at depth 5)
# (pixel in image 1, depth, plane normal): the points of the relative pose
POINTS = [((420.0, 150.0), 5.0, (0.2, -0.3, -1.0)), ((600.0, 110.0), 6.0, (-0.3, 0.1, -1.0)),
          ((480.0, 300.0), 4.5, (0.1, 0.4, -1.0)), ((540.0, 400.0), 7.0, (0.4, 0.2, -1.0)),
          ((610.0, 330.0), 5.5, (-0.2, -0.4, -1.0)), ((500.0, 220.0), 8.0, (0.0, 0.2, -1.0))]
# (all inside the 640×480 images of cameras 1 and 2, the first also of camera 3)


def texture(s: np.ndarray) -> np.ndarray:
    return 128 + 40 * np.sqrt(2 / 30) * np.cos(2 * np.pi * (UNIT * s) @ FREQ.T + PHASE).sum(-1)


def local_plane(u1, depth, normal):
    """Point X on the ray of pixel u1 of camera 1, unit normal n, in-plane basis E (3×2)."""
    X = depth * K_INV @ np.r_[u1, 1.0]
    n = np.asarray(normal) / np.linalg.norm(normal)
    e1 = np.cross(n, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return X, n, np.column_stack([e1, np.cross(n, e1)])


def to_plane(u: np.ndarray, view: int, plane) -> np.ndarray:
    """Plane coordinates of the points where the rays of pixels u (N×2) of ``view`` meet it."""
    R, C = VIEWS[view][:2]
    X0, n, E = plane
    d = (np.c_[u, np.ones(len(u))] @ K_INV.T) @ R        # ray directions Rᵀ K⁻¹ ũ
    X = C + (((X0 - C) @ n) / (d @ n))[:, None] * d
    return (X - X0) @ E


def plane_map(u, i: int, j: int, plane) -> np.ndarray:
    """The exact map pixel of image i → pixel of image j induced by the plane."""
    X = plane[0] + to_plane(np.atleast_2d(u), i, plane) @ plane[2].T
    R, C = VIEWS[j][:2]
    x = (X - C) @ R.T @ K.T
    return x[:, :2] / x[:, 2:]


def plane_affinity(u, i: int, j: int, plane, h: float = 1e-3) -> np.ndarray:
    """∂(plane_map)/∂u at u by central differences (the truth of LSM's A)."""
    cols = [(plane_map(u + d, i, j, plane) - plane_map(u - d, i, j, plane))[0] / (2 * h)
            for d in (np.array([h, 0.0]), np.array([0.0, h]))]
    return np.column_stack(cols)


def render(centre, view: int, plane, rng) -> list:
    """The SIZE×SIZE patch of ``view`` centred at pixel ``centre`` (x = col − (W−1)/2)."""
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    u = np.column_stack([xx.ravel(), yy.ravel()]) - (SIZE - 1) / 2 + np.asarray(centre)
    a, b = VIEWS[view][2:]
    g = a * texture(to_plane(u, view, plane)) + b
    return (g.reshape(SIZE, SIZE) + rng.normal(0, SIGMA_N, (SIZE, SIZE))).tolist()


def lsm(patch1, patch2, A0) -> dict:
    r = client.post("/v1/match/lsm", json={
        "patch1": patch1, "patch2": patch2, "mode": "symmetric", "parameters": "affine",
        "radiometric": True, "sigma_n": SIGMA_N,
        "approximate": {"affine": np.c_[np.round(A0, 2), np.zeros(2)].tolist()}})
    assert r.status_code == 200, r.text
    return strict_json(r)


@pytest.fixture(scope="module")
def scene():
    """For every point: the plane, the patch centres in the three images (the projections
    rounded to pixels), one noisy patch per image (shared by the pairs of that image), and the
    LSM answers 1→2 (all points) and 2→3, 3→1 (the first point)."""
    rng = np.random.default_rng(11)
    out = []
    for k, (u1, depth, normal) in enumerate(POINTS):
        plane = local_plane(u1, depth, normal)
        c = [np.asarray(u1)] + [np.round(plane_map(u1, 0, j, plane)[0]) for j in (1, 2)]
        patches = [render(c[v], v, plane, rng) for v in range(3 if k == 0 else 2)]
        item = {"plane": plane, "centres": c, "patches": patches,
                "lsm12": lsm(patches[0], patches[1], plane_affinity(c[0], 0, 1, plane))}
        if k == 0:
            item["lsm23"] = lsm(patches[1], patches[2], plane_affinity(c[1], 1, 2, plane))
            item["lsm31"] = lsm(patches[2], patches[0], plane_affinity(c[2], 2, 0, plane))
        out.append(item)
    return out


def test_lsm_answers_match_the_plane_induced_truth(scene):
    """The LSM estimates agree with the exact map of each plane (the patch-centre convention
    and the direction of T): normalised errors of tx, ty, A within 4σ, contrast and
    brightness within 4σ of the views' radiometric difference."""
    z = []
    for item in scene:
        doc, c, plane = item["lsm12"], item["centres"], item["plane"]
        A = plane_affinity(c[0], 0, 1, plane)
        t = plane_map(c[0], 0, 1, plane)[0] - c[1]
        a2, b2 = VIEWS[1][2:]
        truth = [A[0, 0], A[1, 0], A[0, 1], A[1, 1], t[0], t[1], a2, b2]
        assert doc["parameter_names"] == ["a11", "a21", "a12", "a22", "tx", "ty", "contrast",
                                          "brightness"]
        z.append((np.array(doc["values"]) - truth) / np.array(doc["std"]))
    z = np.array(z)
    assert np.max(np.abs(z)) < 4.0, z
    assert 0.3 < np.sqrt(np.mean(z ** 2)) < 1.6


def pose_request(scene, covariance: str = "theoretical") -> dict:
    return {"K1": K.tolist(), "model": "general", "lsm_covariance": covariance,
            "correspondences": [{"lsm": item["lsm12"],
                                 "patch1_centre": item["centres"][0].tolist(),
                                 "patch2_centre": item["centres"][1].tolist()}
                                for item in scene]}


def test_lsm_into_relative_pose_recovers_rotation_and_baseline(scene):
    """Six LSM answers (pixels, K with skew) → R and b: the rotation error and the baseline
    error against the truth within the reported 5×5 pose covariance (χ²(5) at α = 0.001 and
    each of δr within 4σ); the variance factor of the pose is accepted."""
    doc = ok(client.post("/v1/fit/relative-pose", json=pose_request(scene)))
    assert doc["geometry"]["accepted_model"] == "general"
    assert doc["geometry"]["lsm_inputs"]["correspondences"] == list(range(len(POINTS)))
    values = np.array(doc["parameters"]["values"])
    R_hat = Rotation.from_rotvec(values[:3]).as_matrix()
    b_hat = values[3:]
    pose = doc["geometry"]["pose"]
    Jb = np.array(pose["baseline_tangent_basis"])
    # errors in the representation of the covariance: R̂ = exp(S(δr)) R, b̂ = N(b + J δb)
    dr = Rotation.from_matrix(R_hat @ R2.T).as_rotvec()
    b_true = C2 / np.linalg.norm(C2)
    db = Jb.T @ (b_hat - b_true)
    err = np.r_[dr, db]
    S = np.array(pose["covariance"]["theoretical"])
    chi2_pose = float(err @ np.linalg.solve(S, err))
    assert chi2_pose < stats.chi2.isf(0.001, 5), (chi2_pose, err, np.sqrt(np.diag(S)))
    assert np.all(np.abs(dr) < 4 * np.sqrt(np.diag(S)[:3]))
    angle = float(np.linalg.norm(dr))
    assert angle < 1e-3                   # the accuracy achieved: well below a milliradian
    assert doc["variance_factor"]["test"]["accepted"]
    assert doc["variance_factor"]["redundancy"] == 3 * len(POINTS) - 5


def _normalise(y: np.ndarray) -> np.ndarray:
    """[x1, y1, x2, y2, vec A] in pixels → normalised coordinates, from the definitions: the
    points through K⁻¹, the affinity as the derivative (central differences) of the local
    affine map u₂ = x₂ + A (u₁ − x₁) written in normalised coordinates."""
    def norm(u):
        x = K_INV @ np.r_[u, 1.0]
        return x[:2] / x[2]

    def pix(x):
        u = K @ np.r_[x, 1.0]
        return u[:2] / u[2]

    x1, x2, A = y[:2], y[2:4], y[4:].reshape(2, 2, order="F")
    n1 = norm(x1)
    h = 1e-6
    cols = [(norm(x2 + A @ (pix(n1 + d) - x1)) - norm(x2 + A @ (pix(n1 - d) - x1))) / (2 * h)
            for d in (np.array([h, 0.0]), np.array([0.0, h]))]
    return np.r_[n1, norm(x2), np.column_stack(cols).ravel(order="F")]


def test_pixels_with_K_equal_normalised_coordinates_converted_by_hand(scene):
    """The same LSM answers posted (a) as lsm correspondences in pixels with K and (b) as
    explicit normalised correspondences, converted in the test from the definitions (points
    through K⁻¹, the affinity by differentiating the normalised local map, Σ by the central-
    difference Jacobian of that conversion): the same pose and covariance. Checks
    A_normalised = K₂⁻¹-part · A · K₁-part and the 8×8 covariance built from LSM's."""
    pix = ok(client.post("/v1/fit/relative-pose", json=pose_request(scene)))
    corr = []
    for item in scene:
        doc = item["lsm12"]
        x1, x2, A, S = pose_correspondence(doc["parameter_names"], doc["values"],
                                           doc["covariance"]["theoretical"],
                                           item["centres"][0], item["centres"][1], ("lsm",))
        y = np.r_[x1, x2, A.ravel(order="F")]
        G = np.column_stack([(_normalise(y + e) - _normalise(y - e)) / 2e-5
                             for e in 1e-5 * np.eye(8)])
        yn = _normalise(y)
        corr.append({"point1": yn[:2].tolist(), "point2": yn[2:4].tolist(),
                     "affinity": yn[4:].reshape(2, 2, order="F").tolist(),
                     "covariance": (G @ S @ G.T).tolist()})
    nrm = ok(client.post("/v1/fit/relative-pose", json={"model": "general",
                                                         "correspondences": corr}))
    p, q = np.array(pix["parameters"]["values"]), np.array(nrm["parameters"]["values"])
    assert np.allclose(p, q, rtol=0, atol=1e-7)
    Sp, Sq = np.array(pix["geometry"]["pose"]["covariance"]["theoretical"]), \
        np.array(nrm["geometry"]["pose"]["covariance"]["theoretical"])
    assert np.allclose(Sp, Sq, rtol=1e-4, atol=1e-14)
    assert pix["variance_factor"]["estimate"] == pytest.approx(
        nrm["variance_factor"]["estimate"], rel=1e-5)


def test_the_pose_correspondence_of_an_lsm_result():
    """point1 = c₁, point2 = c₂ + t, A = [[a11, a12], [a21, a22]] and Σ = G Σ_θ Gᵀ with G the
    central-difference Jacobian of that definition (an LSM order with the radiometric
    parameters in between would be caught)."""
    names = ["a11", "a21", "a12", "a22", "tx", "ty", "contrast", "brightness"]
    rng = np.random.default_rng(3)
    theta = np.array([1.03, -0.02, 0.05, 0.97, 0.31, -0.44, 1.1, 4.0])
    L = rng.normal(size=(8, 8)) * 0.01
    C = L @ L.T
    c1, c2 = np.array([200.0, 150.0]), np.array([177.0, 151.0])

    def definition(th):
        A = np.array([[th[0], th[2]], [th[1], th[3]]])
        return np.r_[c1, c2 + th[4:6], A[0, 0], A[1, 0], A[0, 1], A[1, 1]]

    x1, x2, A, S = pose_correspondence(names, theta, C, c1, c2, ("lsm",))
    y = definition(theta)
    assert np.allclose(np.r_[x1, x2, A[0, 0], A[1, 0], A[0, 1], A[1, 1]], y)
    G = np.column_stack([(definition(theta + e) - definition(theta - e)) / 2e-6
                         for e in 1e-6 * np.eye(8)])
    assert np.allclose(S, G @ C @ G.T, rtol=1e-8, atol=1e-14)
    assert np.all(S[:2] == 0) and np.all(S[:, :2] == 0)


@pytest.mark.parametrize("model", ["shift", "affine", "affine_radiometric"])
def test_triplet_parameters_of_an_lsm_result(model):
    """θ in the triplet's order from the entries of the affine/radiometric maps themselves:
    p = t, s = contrast, t = brightness; Σ the matching rows and columns."""
    names = ["a11", "a21", "a12", "a22", "tx", "ty", "contrast", "brightness"]
    theta = np.array([1.03, -0.02, 0.05, 0.97, 0.31, -0.44, 1.1, 4.0])
    C = np.diag(np.arange(1.0, 9.0)) + 0.1
    A = np.array([[theta[0], theta[2]], [theta[1], theta[3]]])
    entries = {"a11": A[0, 0], "a21": A[1, 0], "a12": A[0, 1], "a22": A[1, 1], "p1": theta[4],
               "p2": theta[5], "s": theta[6], "t": theta[7]}
    where = {"a11": 0, "a21": 1, "a12": 2, "a22": 3, "p1": 4, "p2": 5, "s": 6, "t": 7}
    if model == "shift":            # an LSM result of the shift set: tx, ty, contrast, brightness
        with pytest.raises(InvalidInput):
            triplet_parameters(names, theta, C, model, ("lsm",))
        names, theta, C = names[4:], theta[4:], C[4:, 4:]
        where = {"p1": 0, "p2": 1}
    th, S = triplet_parameters(names, theta, C, model, ("lsm",))
    order = TRIPLET_MODELS[model]
    assert np.array_equal(th, [entries[n] for n in order])
    idx = [where[n] for n in order]
    assert np.array_equal(S, C[np.ix_(idx, idx)])


def _triplet(item, model: str, **extra) -> dict:
    body = {"model": model, "chain": "cyclic",
            "transformations": [{"lsm": item["lsm12"]}, {"lsm": item["lsm23"]},
                                {"lsm": item["lsm31"]}], **extra}
    r = client.post("/v1/match/triplet-check", json=body)
    assert r.status_code == 200, r.text
    return strict_json(r)


def _composed(item) -> tuple[np.ndarray, np.ndarray]:
    """G31·G23·G12 (3×3) and s31·s23·s12, s·b + t composition, from the LSM answers'
    `transformation` blocks (not from `values`)."""
    G, R = np.eye(3), np.eye(2)
    for key in ("lsm12", "lsm23", "lsm31"):
        tr = item[key]["transformation"]
        G = np.block([[np.array(tr["A"]), np.array(tr["t"])[:, None]],
                      [np.zeros((1, 2)), np.ones((1, 1))]]) @ G
        R = np.array([[tr["contrast"], tr["brightness"]], [0.0, 1.0]]) @ R
    return G, R


def test_lsm_triplet_closes_for_consistent_data(scene):
    """LSM 1→2, 2→3, 3→1 (one patch per image) → triplet-check without restating direction or
    order: the misclosure equals the composed maps (computed here from the answers'
    `transformation` blocks) minus the identity, and the closure is accepted."""
    item = scene[0]
    G, R = _composed(item)
    expected = [G[0, 0] - 1, G[1, 0], G[0, 1], G[1, 1] - 1, G[0, 2], G[1, 2], R[0, 0] - 1,
                R[0, 1]]
    for model, d in (("affine", 6), ("affine_radiometric", 8)):
        doc = _triplet(item, model)
        test = doc["test"]
        assert test["degrees_of_freedom"] == d and test["accepted"], (model, test)
        assert doc["lsm_inputs"]["transformations"] == [0, 1, 2]
        assert np.allclose(doc["misclosure"], expected[:d], rtol=0, atol=1e-9)
    assert np.max(np.abs(doc["normalised"])) < 3


@pytest.mark.parametrize("k", [0, 1, 2])
def test_lsm_triplet_rejects_one_result_perturbed_by_ten_sigma(scene, k):
    """tx of one LSM answer moved by 10 of its σ: the closure test rejects (each model)."""
    item = copy.deepcopy(scene[0])
    key = ("lsm12", "lsm23", "lsm31")[k]
    doc = item[key]
    doc["values"][4] += 10 * doc["std"][4]
    for model in ("affine", "affine_radiometric"):
        out = _triplet(item, model)
        assert not out["test"]["accepted"], (model, out["test"])
        assert out["test"]["statistic"] > 3 * out["test"]["critical_value"]


def test_lsm_inputs_refused_where_they_do_not_fit(scene):
    item = scene[0]
    body = {"model": "affine", "maps": "second_to_first",
            "transformations": [{"lsm": item["lsm12"]}, {"lsm": item["lsm23"]},
                                {"lsm": item["lsm31"]}]}
    r = client.post("/v1/match/triplet-check", json=body)
    assert r.status_code == 422 and "first_to_second" in r.text
    body = {"model": "shift", "transformations": body["transformations"]}
    r = client.post("/v1/match/triplet-check", json=body)
    assert r.status_code == 422 and "use model affine" in r.text
    shift_only = {k: v for k, v in item["lsm12"].items()}
    shift_only.update(parameter_names=["tx", "ty"], values=item["lsm12"]["values"][4:6],
                      covariance={"theoretical": [[1e-4, 0], [0, 1e-4]],
                                  "empirical": [[1e-4, 0], [0, 1e-4]]})
    body = {"model": "affine", "transformations": [{"lsm": shift_only}, {"lsm": item["lsm23"]},
                                                   {"lsm": item["lsm31"]}]}
    r = client.post("/v1/match/triplet-check", json=body)
    assert r.status_code == 422
    assert strict_json(r)["errors"][0]["loc"] == ["transformations", 0, "lsm", "parameter_names"]
    req = pose_request(scene)
    req.pop("K1")
    r = client.post("/v1/fit/relative-pose", json=req)
    assert r.status_code == 422 and strict_json(r)["errors"][0]["loc"] == ["K1"]
    req = pose_request(scene)
    req["correspondences"][0]["point1"] = [1.0, 2.0]
    r = client.post("/v1/fit/relative-pose", json=req)
    assert r.status_code == 422 and "lsm replaces point1" in r.text
    req = pose_request(scene)
    req["correspondences"][1]["lsm"] = shift_only
    r = client.post("/v1/fit/relative-pose", json=req)
    assert r.status_code == 422
    assert strict_json(r)["errors"][0]["loc"] == ["correspondences", 1, "lsm", "parameter_names"]


def test_empirical_lsm_covariance_scales_the_pose_covariance(scene):
    """lsm_covariance = empirical uses σ̂0²-scaled LSM covariances: the pose differs only by
    the weights, its reported covariance by about the mean LSM σ̂0² (0.9–1.1 here)."""
    th = ok(client.post("/v1/fit/relative-pose", json=pose_request(scene)))
    em = ok(client.post("/v1/fit/relative-pose", json=pose_request(scene, "empirical")))
    assert em["geometry"]["lsm_inputs"]["covariance"] == "empirical"
    vf = [item["lsm12"]["variance_factor"]["estimate"] for item in scene]
    ratio = np.array(em["parameters"]["std"]) / np.array(th["parameters"]["std"])
    assert np.all((ratio > np.sqrt(min(vf)) * 0.9) & (ratio < np.sqrt(max(vf)) * 1.1))


def test_lsm_triplet_closure_is_calibrated_for_independent_patches():
    """Monte Carlo (30 noise realisations, engine calls): with its own patches per pair the
    closure statistic of the LSM covariances has the mean of χ²(d) (d = 6, 8: 6.0 ± 0.63,
    8.0 ± 0.73 expected; measured offline over 100: 6.7, 8.5, the rest is the perspective
    bias of the affine fit); sharing one patch per image makes it conservative (the noise of a
    shared patch cancels in the closure; offline: 0.43 and 0.54)."""
    u1, depth, normal = POINTS[0]
    plane = local_plane(u1, depth, normal)
    c = [np.asarray(u1)] + [np.round(plane_map(u1, 0, j, plane)[0]) for j in (1, 2)]
    pairs = ((0, 1), (1, 2), (2, 0))
    A0 = [np.round(plane_affinity(c[i], i, j, plane), 2) for i, j in pairs]
    rng = np.random.default_rng(2024)
    stat = {("own", "affine"): [], ("own", "affine_radiometric"): [],
            ("shared", "affine"): []}
    for _ in range(30):
        own = [(render(c[i], i, plane, rng), render(c[j], j, plane, rng)) for i, j in pairs]
        one = [render(c[v], v, plane, rng) for v in range(3)]
        for kind, pats in (("own", own), ("shared", [(one[i], one[j]) for i, j in pairs])):
            rs = [match(p, q, approximate_A=a, sigma_n=(SIGMA_N, SIGMA_N))
                  for (p, q), a in zip(pats, A0, strict=True)]
            for model in ("affine", "affine_radiometric"):
                if (kind, model) not in stat:
                    continue
                th = [triplet_parameters(r.names, r.values, r.covariance_theoretical, model,
                                         ("lsm",)) for r in rs]
                inp = triplet_input([a for a, _ in th], [b for _, b in th], model)
                stat[kind, model].append(triplet_check(inp, model, maps="first_to_second",
                                                       chain="cyclic")["test"]["statistic"])
    mean = {k: float(np.mean(v)) for k, v in stat.items()}
    assert 4.5 < mean["own", "affine"] < 8.5, mean
    assert 6.3 < mean["own", "affine_radiometric"] < 10.7, mean
    assert mean["shared", "affine"] < 2.0, mean

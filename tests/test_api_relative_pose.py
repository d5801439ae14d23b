"""``POST /v1/fit/relative-pose`` over HTTP: the OpenAPI examples against the scene that generated
them, pixel coordinates with calibration matrices, and bad input as problem+json with paths."""

import copy

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import stats
from scipy.spatial.transform import Rotation

from app.main import app
from app.routers.relative_pose import GENERAL_EXAMPLE, ROTATION_EXAMPLE
from tests.api import ok, strict_json

URL = "/v1/fit/relative-pose"
# the scene of the examples: X₂ = R (X − b)
R_EX = Rotation.from_rotvec([0.02, -0.15, 0.01]).as_matrix()
B_EX = np.array([1.0, 0.05, 0.1]) / np.linalg.norm([1.0, 0.05, 0.1])

client = TestClient(app)


def post(body):
    return client.post(URL, json=body)


def problem(body, status=422):
    r = post(body)
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    return strict_json(r)


def test_general_example_recovers_the_scene_within_its_covariance():
    doc = ok(post(GENERAL_EXAMPLE))
    ex = doc["geometry"]
    assert ex["accepted_model"] == "general" and ex["baseline_status"]["determinable"]
    assert not ex["zero_baseline_test"]["accepted"]
    assert ex["zero_baseline_test"]["degrees_of_freedom"] == 6 * 4 - 3
    assert doc["variance_factor"]["redundancy"] == 3 * 4 - 5
    assert [len(g["indices"]) for g in doc["diagnostics"]] == [3, 3, 3, 3]
    assert sum(g["redundancy_number"] for g in doc["diagnostics"]) == pytest.approx(7, abs=1e-8)
    pose = doc["geometry"]["pose"]
    C5 = np.array(pose["covariance"]["theoretical"])
    R = np.array(doc["geometry"]["rotation_matrix"]["matrix"]["value"]).reshape(3, 3)
    b = np.array(doc["geometry"]["baseline"]["direction"]["value"])
    J = np.array(pose["baseline_tangent_basis"])
    # error of the estimate in its tangent coordinates: within χ²₅(0.999)
    e = np.r_[Rotation.from_matrix(R @ R_EX.T).as_rotvec(), J.T @ (b - B_EX)]
    assert e @ np.linalg.solve(C5, e) < stats.chi2.isf(0.001, 5)
    assert pose["order"] == ["small_rotation[0]", "small_rotation[1]", "small_rotation[2]",
                             "baseline_tangent[0]", "baseline_tangent[1]"]
    assert set(doc["representation"]) >= {"parameters", "pose", "baseline", "essential_matrix",
                                          "rotation_vector", "translation"}
    E = np.array(doc["geometry"]["essential_matrix"]["matrix"]["value"]).reshape(3, 3)
    bx = np.array([[0, -b[2], b[1]], [b[2], 0, -b[0]], [-b[1], b[0], 0]])
    np.testing.assert_allclose(E, bx @ R.T, atol=1e-12)


def test_rotation_example_is_answered_by_the_rotation_only_model():
    doc = ok(post(ROTATION_EXAMPLE))
    ex = doc["geometry"]
    assert ex["accepted_model"] == "rotation_only" and not ex["baseline_status"]["determinable"]
    assert ex["zero_baseline_test"]["accepted"]
    assert doc["parameters"]["names"] == ["rx", "ry", "rz"]
    assert doc["variance_factor"]["redundancy"] == 6 * 3 - 3
    R = np.array(doc["geometry"]["rotation_matrix"]["matrix"]["value"]).reshape(3, 3)
    e = Rotation.from_matrix(R @ R_EX.T).as_rotvec()
    C = np.array(doc["covariance"]["theoretical"])
    assert e @ np.linalg.solve(C, e) < stats.chi2.isf(0.001, 3)
    assert "essential_matrix" not in doc["geometry"]
    general = ok(post({**ROTATION_EXAMPLE, "model": "general"}))
    assert general["geometry"]["accepted_model"] == "general"


def test_pixel_coordinates_with_calibration_matrices_give_the_same_pose():
    K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
    body = copy.deepcopy(GENERAL_EXAMPLE)
    for c in body["correspondences"]:
        c["point1"] = (800 * np.array(c["point1"]) + [320, 240]).tolist()
        c["point2"] = (800 * np.array(c["point2"]) + [320, 240]).tolist()
    body["std_model"] = {"sigma_point": 800 * 0.0002, "sigma_affinity": 0.002}
    pix = ok(post({**body, "K1": K.tolist()}))             # K2 defaults to K1
    ref = ok(post(GENERAL_EXAMPLE))
    np.testing.assert_allclose(pix["parameters"]["values"], ref["parameters"]["values"],
                               atol=1e-9)
    np.testing.assert_allclose(pix["parameters"]["std"], ref["parameters"]["std"], rtol=1e-6)
    # residuals in pixels: 800 × the normalised ones
    np.testing.assert_allclose(np.array(pix["residuals"])[:2],
                               800 * np.array(ref["residuals"])[:2], rtol=1e-5, atol=1e-9)


def test_start_and_per_correspondence_covariances():
    body = copy.deepcopy(GENERAL_EXAMPLE)
    body.pop("std_model")
    for c in body["correspondences"]:
        c["point1_covariance"] = (4e-8 * np.eye(2)).tolist()
        c["point2_covariance"] = (4e-8 * np.eye(2)).tolist()
        c["affinity_covariance"] = (4e-6 * np.eye(4)).tolist()
    body["correspondences"][0].pop("affinity_covariance")
    body["correspondences"][0]["covariance"] = (np.diag([4e-8] * 4 + [4e-6] * 4)).tolist()
    body["correspondences"][0].pop("point1_covariance")
    body["correspondences"][0].pop("point2_covariance")
    ref = ok(post(GENERAL_EXAMPLE))
    doc = ok(post({**body, "start": {"rotation_vector": [0.0, -0.1, 0.0],
                                     "baseline": [2.0, 0.0, 0.0]}}))
    np.testing.assert_allclose(doc["parameters"]["values"], ref["parameters"]["values"],
                               atol=1e-9)
    assert doc["geometry"]["start"]["method"] == "given"


@pytest.mark.parametrize(("change", "code", "path"), [
    (lambda b: b.update(correspondences=b["correspondences"][:1]), "not_enough_observations",
     "correspondences"),
    (lambda b: b["correspondences"][1].update(affinity=[[1.0, 2.0], [0.5, 1.0]]),
     "invalid_input", "correspondences[1].affinity"),
    (lambda b: b["correspondences"][0].update(point1=[0.1, 0.2, 1.0]), "invalid_input",
     "correspondences[0].point1"),
    (lambda b: b["correspondences"][2].update(affinity=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
     "invalid_input", "correspondences[2].affinity"),
    (lambda b: b["correspondences"][0].update(covariance=np.eye(7).tolist()), "invalid_input",
     "correspondences[0].covariance"),
    (lambda b: b["correspondences"][0].update(covariance=(-np.eye(8)).tolist()),
     "invalid_covariance", "correspondences[0].covariance"),
    (lambda b: b["correspondences"][3].update(affinity_covariance=[[1, 2, 0, 0], [2, 1, 0, 0],
                                                                  [0, 0, 1, 0], [0, 0, 0, 1]]),
     "invalid_covariance", "correspondences[3].affinity_covariance"),
    (lambda b: b.pop("std_model"), "invalid_input", "correspondences[0].point1_covariance"),
    (lambda b: b.update(K1=[[800, 0, 320], [0, 800, 240], [0, 1, 1]]), "invalid_input", "K1"),
    (lambda b: b.update(start={"rotation_vector": [0, 0, 0], "baseline": [0, 0, 0]}),
     "invalid_input", "start.baseline"),
])
def test_bad_input_is_a_problem_with_its_path(change, code, path):
    body = copy.deepcopy(GENERAL_EXAMPLE)
    change(body)
    doc = problem(body)
    assert doc["code"] == code, doc
    assert doc["errors"][0]["path"] == path, doc


def test_schema_errors():
    assert problem({**GENERAL_EXAMPLE, "model": "planar"})["code"] == "validation_error"
    assert problem({"correspondences": [{"point1": [0, 0]}]})["code"] == "validation_error"
    bad = {**GENERAL_EXAMPLE, "std_model": {"sigma_point": -1.0, "sigma_affinity": 0.1}}
    assert problem(bad)["code"] == "validation_error"

"""HTTP: /v1/match/lsm and /v1/match/precision — JSON arrays and PNG give the same answer, the
answer equals the engine's, bad input is problem+json 422 with paths."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.images import encode_png
from app.main import app
from engine.matching.lsm import match
from engine.matching.precision import precision_potential
from tests.api import strict_json
from tests.test_lsm import A_TRUE, T_TRUE, pair, render, texture

client = TestClient(app)


def _patches(seed=0, shape=(21, 21)):
    """Integer grey values (8-bit range) so that the PNG carries exactly the same data."""
    g1, g2 = pair(shape=shape)
    rng = np.random.default_rng(seed)
    return (np.rint(g1 + rng.normal(0, 1.5, shape)), np.rint(g2 + rng.normal(0, 1.5, shape)))


def _ok(r):
    assert r.status_code == 200, r.text
    return strict_json(r)


def _problem(r, code=None):
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    doc = strict_json(r)
    if code is not None:
        assert doc["code"] == code, doc
    return doc


def test_json_and_png_give_the_same_answer_and_the_engine_s():
    g1, g2 = _patches()
    body = {"patch1": g1.astype(int).tolist(), "patch2": g2.astype(int).tolist(),
            "mode": "symmetric", "parameters": "affine"}
    a = _ok(client.post("/v1/match/lsm", json=body))
    for bits in (8, 16):
        png = {**body, "patch1": {"png_base64": encode_png(g1, bits)},
               "patch2": {"png_base64": encode_png(g2, bits)}}
        b = _ok(client.post("/v1/match/lsm", json=png))
        np.testing.assert_allclose(b["values"], a["values"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(b["covariance"]["theoretical"],
                                   a["covariance"]["theoretical"], atol=1e-15)
    e = match(g1, g2, mode="symmetric", parameters="affine")
    np.testing.assert_allclose(a["values"], e.values, atol=1e-12)
    np.testing.assert_allclose(a["transformation"]["A"], A_TRUE, atol=0.01)
    np.testing.assert_allclose(a["point_pair"]["patch2"], T_TRUE, atol=0.1)
    np.testing.assert_allclose(a["point_pair"]["covariance"]["theoretical"],
                               np.array(a["covariance"]["theoretical"])[4:6, 4:6], atol=1e-15)
    assert a["point_pair"]["patch2_array"] == pytest.approx(list(T_TRUE + 10.0), abs=0.1)
    assert a["noise"][0]["estimated"] is True
    assert a["stopping"]["max_step_ratio"] < 0.1
    assert a["history"][-1]["iteration"] == a["stopping"]["iterations"]
    vf = a["variance_factor"]
    assert vf["test"]["distribution"].startswith("F(") and vf["redundancy"] == (
        a["n_observations"] - 8)
    np.testing.assert_allclose(np.array(a["covariance"]["empirical"]),
                               vf["estimate"] * np.array(a["covariance"]["theoretical"]),
                               rtol=1e-12)
    assert a["half"]["names"] == a["parameter_names"]
    np.testing.assert_allclose(a["half"]["std"], np.sqrt(np.diag(
        a["half"]["covariance"]["theoretical"])), rtol=1e-12)


def test_asymmetric_keypoints_and_shift_only():
    f = texture(1)
    ang = 0.2
    A = 1.05 * np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    g1 = render(f, (21, 21))
    g2 = render(f, (25, 25), A, np.array([0.3, 0.2]))
    body = {"patch1": g1.tolist(), "patch2": g2.tolist(), "mode": "asymmetric",
            "parameters": "affine", "radiometric": False, "sigma_n": [0.01, 0.01],
            "approximate": {"keypoints": {"scale1": 2.0, "orientation1_rad": 0.1,
                                          "scale2": 2.1, "orientation2_rad": 0.3}}}
    a = _ok(client.post("/v1/match/lsm", json=body))
    np.testing.assert_allclose(a["transformation"]["A"], A, atol=1e-3)
    np.testing.assert_allclose(a["transformation"]["t"], [0.3, 0.2], atol=0.01)
    assert a["half"] is None
    s = _ok(client.post("/v1/match/lsm", json={**body, "parameters": "shift",
                                               "approximate": {"affine": [[*A[0], 0.0],
                                                                          [*A[1], 0.0]]}}))
    assert s["parameter_names"] == ["tx", "ty"]
    np.testing.assert_allclose(s["values"], [0.3, 0.2], atol=0.01)


def test_precision_endpoint_equals_the_engine():
    g1, _ = _patches()
    body = {"patch": g1.tolist(), "parameters": "affine", "sigma_n": 1.5}
    a = _ok(client.post("/v1/match/precision", json=body))
    e = precision_potential(g1, parameters="affine", sigma_n=1.5)
    np.testing.assert_allclose(a["std"], e.std, rtol=1e-12)
    assert a["parameter_names"][:6] == ["a11", "a21", "a12", "a22", "tx", "ty"]
    assert a["n_pixels"] == 17 * 17          # symmetric bicubic window of a 21×21 patch
    png = _ok(client.post("/v1/match/precision",
                          json={**body, "patch": {"png_base64": encode_png(g1)}}))
    assert png["std"] == a["std"]


def _body(**over):
    g1, g2 = _patches()
    return {"patch1": g1.tolist(), "patch2": g2.tolist(), "sigma_n": 1.5, **over}


@pytest.mark.parametrize("over, code, path", [
    ({"patch1": [[1, 2, 3, 4, 5]] * 4 + [[1, 2, 3]]}, "invalid_input", "patch1"),
    ({"patch1": [[1.0] * 3] * 3}, "invalid_input", "patch1"),
    ({"patch1": [[100.0] * 15] * 15, "patch2": [[100.0] * 15] * 15}, "rank_deficient",
     "patch1"),
    ({"patch2": [[1.0] * 25] * 25}, "invalid_input", "patch2"),       # symmetric: sizes
    ({"patch1": {"png_base64": "not base64!"}}, "invalid_input", "patch1.png_base64"),
    ({"patch1": {"png_base64": "aGVsbG8="}}, "invalid_input", "patch1.png_base64"),
    ({"approximate": {"affine": [[1, 0], [0, 1]]}}, "invalid_input", "approximate.affine"),
    ({"approximate": {"shift": [0.0, 0.0], "affine": [[1, 0, 0], [0, 1, 0]]}},
     "validation_error", "approximate"),
    ({"sigma_n": [1.0, 2.0, 3.0]}, "validation_error", None),
    ({"mode": "sideways"}, "validation_error", "mode"),
    ({"max_iterations": 1}, "not_converged", "max_iterations"),
    ({"approximate": {"shift": [19.0, 0.0]}, "ncc_start": False}, "degenerate_configuration",
     "approximate"),
])
def test_bad_input_is_problem_json_with_path(over, code, path):
    doc = _problem(client.post("/v1/match/lsm", json=_body(**over)), code)
    if path is not None:
        assert doc["errors"][0]["path"].startswith(path), doc
    if code == "not_converged":
        assert len([h for h in doc["history"] if h["level"] == 0]) == 2
    if code == "rank_deficient":
        assert "constant" in doc["detail"]


@pytest.mark.parametrize("bad, path", [("NaN", "patch1[1][1]"), ("true", "patch1[1][1]"),
                                       ('"x"', "patch1[1][1]")])
def test_non_numbers_in_a_patch_are_refused_with_their_path(bad, path):
    rows = ["[1, 2, 3, 4, 5]"] * 5
    rows[1] = f"[1, {bad}, 3, 4, 5]"
    text = '{"patch1": [' + ", ".join(rows) + '], "patch2": [[1, 2, 3, 4, 5]]}'
    r = client.post("/v1/match/lsm", content=text, headers={"content-type": "application/json"})
    doc = _problem(r, "invalid_input")
    assert doc["errors"][0]["path"] == path


def test_ragged_patch_names_the_row():
    doc = _problem(client.post("/v1/match/lsm", json=_body(
        patch1=[[1.0] * 6] * 3 + [[1.0] * 5] + [[1.0] * 6] * 2)), "invalid_input")
    assert doc["errors"][0]["path"] == "patch1[3]"


def test_edge_patch_names_the_shift_along_the_edge():
    xx = np.mgrid[0:21, 0:21][1]
    g = 128 + 40 * np.sin(2 * np.pi * 0.08 * xx)      # stripes along y: ty undetermined
    rng = np.random.default_rng(2)
    body = {"patch1": (g + rng.normal(0, 1, g.shape)).tolist(),
            "patch2": (g + rng.normal(0, 1, g.shape)).tolist(), "sigma_n": 1.0,
            "parameters": "shift"}
    doc = _problem(client.post("/v1/match/lsm", json=body), "rank_deficient")
    combo = doc["null_space"][0]
    assert abs(combo["ty"]) == pytest.approx(1.0, abs=1e-3) and abs(combo["tx"]) < 0.01
    doc = _problem(client.post("/v1/match/precision",
                               json={"patch": body["patch1"], "sigma_n": 1.0}),
                   "rank_deficient")
    assert "along the edge" in doc["detail"]


def test_answer_has_the_shared_summary_verdict_and_ambiguity():
    g1, g2 = _patches()
    a = _ok(client.post("/v1/match/lsm", json={"patch1": g1.tolist(), "patch2": g2.tolist(),
                                               "sigma_n": 1.5}))
    sm = a["summary"]
    assert a["verdict"] == sm["verdict"] == "ok"
    assert {"max_residual", "min_redundancy_number", "max_test_statistic",
            "messages"} <= set(sm)
    amb = sm["ambiguity"]
    assert amb["acceptable"] is True and {"value", "threshold", "method"} <= set(amb)
    # the pixel redundancy numbers sum to the redundancy of the linearised model
    assert 0 < sm["min_redundancy_number"]["value"] < 1


def _camera(shift_x: int):
    from tests.textures import image
    g = image("camera")
    rng = np.random.default_rng(1)
    x, y = 300, 200
    g1 = g[y - 10:y + 11, x - 10:x + 11] + rng.normal(0, 2, (21, 21))
    g2 = g[y - 10:y + 11, x - 10 + shift_x:x + 11 + shift_x] + rng.normal(0, 2, (21, 21))
    return g1, g2


def test_self_contradictory_matches_are_422_that_say_which():
    """The patch-1 centre lies 11 px left of patch 2's centre (outside it, though 10 columns
    overlap): `outside_search_window`; a negative image: `non_positive_contrast`."""
    g1, g2 = _camera(11)
    body = {"patch1": g1.tolist(), "patch2": g2.tolist(), "sigma_n": 2.0,
            "mode": "asymmetric", "parameters": "shift", "ncc_start": False,
            "approximate": {"shift": [-11.0, 0.0]}}
    doc = _problem(client.post("/v1/match/lsm", json=body), "degenerate_configuration")
    assert doc["failed_check"] == "outside_search_window" and "outside" in doc["detail"]
    assert doc["history"]
    g1, g2 = _camera(0)
    body = {"patch1": g1.tolist(), "patch2": (255 - g2).tolist(), "sigma_n": 2.0,
            "mode": "asymmetric"}
    doc = _problem(client.post("/v1/match/lsm", json=body), "degenerate_configuration")
    assert doc["failed_check"] == "non_positive_contrast"

"""Hostile requests by class (issue 15), in-process: each answers a 4xx problem document with
its field path, or computes correctly; never a 500, never a null where a number is promised.

Classes: lone UTF-16 surrogates and NUL characters in echoed strings; extreme finite numbers
(1e±300 in covariances, designs, options, start values, points, motions, gauges); overflow in
a 200; PNG decompression bombs; batch item paths and ids; strings where numbers belong in
/v1/report; schemathesis finds; duplicate keys; long strings; gzip bodies; integers with
thousands of digits; refused CORS preflights; unbounded error lists. Expected values come from
the contract (app/strict_json.py, app/problems.py) or from a scaling law (an adjustment of
data scaled by k gives the same estimates, its standard deviations scaled by k)."""

from __future__ import annotations

import base64
import copy
import gzip
import json
import struct
import zlib
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from tests.api import strict_json

CLIENT = TestClient(create_app(Settings(max_seconds=10.0)), raise_server_exceptions=False)
SPEC = CLIENT.get("/openapi.json").json()


def example(path: str) -> dict:
    """The first OpenAPI request example of ``path`` (a deep copy)."""
    content = SPEC["paths"][path]["post"]["requestBody"]["content"]["application/json"]
    return copy.deepcopy(next(iter(content["examples"].values()))["value"])


def post(path: str, body: Any = None, *, raw: bytes | None = None,
         headers: dict[str, str] | None = None):
    content = raw if raw is not None else json.dumps(body).encode()   # \\ud800 kept escaped
    return CLIENT.post(path, content=content,
                       headers={"content-type": "application/json", **(headers or {})})


def refused(r, status: int, code: str, path: str | None = None) -> dict:
    assert r.status_code == status, r.text[:400]
    assert r.headers["content-type"].startswith("application/problem+json")
    r.content.decode("utf-8")                          # valid UTF-8: nothing unpaired echoed
    doc = strict_json(r)
    assert doc["code"] == code, doc
    if path is not None:
        assert path in [e["path"] for e in doc.get("errors") or []], doc
    return doc


LIN = "/v1/adjust/linear"


# -- strings ------------------------------------------------------------------------------------
@pytest.mark.parametrize(("path", "change", "where"), [
    (LIN, lambda b: b.update(parameter_names=["\ud800", "b"]), "parameter_names[0]"),
    (LIN, lambda b: b.update(parameter_names=["a", "x\udfffy"]), "parameter_names[1]"),
    ("/v1/gauge/s-transform", lambda b: b.update(point_names=["1", "\ud83d", "3"]),
     "point_names[1]"),
    (LIN, lambda b: b.update(parameter_names=["a\x00", "b"]), "parameter_names[0]"),
    (LIN, lambda b: b.update(parameter_names=["a" * 3_000_000, "b"]), "parameter_names[0]"),
])
def test_strings_that_cannot_or_should_not_be_echoed_are_422(path, change, where):
    body = example(path)
    change(body)
    refused(post(path, body), 422, "validation_error", where)


def test_a_lone_surrogate_in_a_key_and_a_paired_one_in_a_value():
    body = example(LIN)
    body["\udc00"] = 1
    doc = refused(post(LIN, body), 422, "validation_error")
    assert "surrogate" in doc["detail"]
    body = example(LIN)
    body["parameter_names"] = ["\U0001f600", "β"]          # a proper pair is fine
    assert post(LIN, body).status_code == 200


# -- extreme finite numbers ---------------------------------------------------------------------
def _scale_points(key: str, k: float):
    return lambda b: b.update({key: [[v * k for v in p] for p in b[key]]})


EXTREME = [
    ("sigma-1e-300", LIN, lambda b: b.update(covariance={"sigma": 1e-300}), "covariance.sigma"),
    ("sigma-1e-170", LIN, lambda b: b.update(covariance={"sigma": 1e-170}), "covariance.sigma"),
    ("design-column-1e300", LIN,
     lambda b: [row.__setitem__(1, 1e300) for row in b["design_matrix"]], "design_matrix[0][1]"),
    ("observations-1e308", LIN, lambda b: b.update(observations=[1e308, -1e308, 1e308, 1e307]),
     "observations[0]"),
    ("delta0-1e300", LIN, lambda b: b.update(options={"delta0": 1e300}), "options.delta0"),
    ("delta0-1e50", LIN, lambda b: b.update(options={"delta0": 1e50}), "options.delta0"),
    ("alpha-1e-300", LIN, lambda b: b.update(options={"alpha": 1e-300}), "options.alpha"),
    ("start-1e300", "/v1/fit/expression", lambda b: b["start"].update(b1=1e300),
     "start.b1"),
    ("line2d-1e300", "/v1/fit/line2d", _scale_points("points", 1e300), "points[0][0]"),
    ("transform2d-1e300", "/v1/fit/transform2d", _scale_points("source", 1e300),
     "source[0][0]"),
    ("circle-1e150", "/v1/fit/circle2d", _scale_points("points", 1e150), "points[0][0]"),
    ("area-1e160", "/v1/propagate/area", _scale_points("vertices", 1e160), None),
    ("gauge-1e300", "/v1/gauge/s-transform",
     lambda b: b.update(covariance=[[v * 1e300 for v in r] for r in b["covariance"]]),
     "covariance[0][0]"),
    ("rotation-1e300", "/v1/propagate/rotation", lambda b: b.update(value=[1e300, 0.1, -0.2]),
     "value[0]"),
]


@pytest.mark.parametrize(("name", "path", "change", "where"), EXTREME,
                         ids=[c[0] for c in EXTREME])
def test_extreme_finite_numbers_are_422_with_their_path(name, path, change, where):
    body = example(path)
    change(body)
    doc = refused(post(path, body), 422, "validation_error", where)
    assert "rescale" in doc["detail"] or "less than or equal" in doc["detail"] \
        or "greater than or equal" in doc["detail"]


def test_extreme_motions_are_422():
    body = example("/v1/propagate/motion/{operation}")
    for m in body["motions"]:
        m["translation"] = [1e300, 1e300, 1e300]
    refused(post("/v1/propagate/motion/compose", body), 422, "validation_error",
            "motions[0].translation[0]")


@pytest.mark.parametrize("k", [1e-40, 1e40])
def test_data_scaled_within_the_range_are_computed_correctly(k):
    """A linear adjustment of l and σ scaled by k (10⁻⁴⁰, 10⁴⁰): the estimates and their
    standard deviations scaled by k; the variance factor, redundancies and test statistics
    are scale-free."""
    base = example(LIN)
    scaled = copy.deepcopy(base)
    scaled["design_matrix"] = [[r[0], r[1]] for r in base["design_matrix"]]
    scaled["observations"] = [v * k for v in base["observations"]]
    scaled["covariance"] = {"sigma": base["covariance"]["sigma"] * k}
    a, b = strict_json(post(LIN, base)), strict_json(post(LIN, scaled))
    np.testing.assert_allclose(b["parameters"]["values"],
                               np.array(a["parameters"]["values"]) * k, rtol=1e-9)
    np.testing.assert_allclose(b["parameters"]["std"], np.array(a["parameters"]["std"]) * k,
                               rtol=1e-9)
    assert b["variance_factor"]["estimate"] == pytest.approx(
        a["variance_factor"]["estimate"], rel=1e-9)
    for key in ("redundancy_number", "test_statistic"):
        assert [d[key] for d in b["diagnostics"]] == pytest.approx(
            [d[key] for d in a["diagnostics"]], rel=1e-9)


def _nulls(node: Any, loc: str = "") -> list[str]:
    """Paths of the nulls in a decoded answer."""
    if node is None:
        return [loc]
    if isinstance(node, dict):
        return [p for k, v in node.items() for p in _nulls(v, f"{loc}.{k}")]
    if isinstance(node, list):
        return [p for i, v in enumerate(node) for p in _nulls(v, f"{loc}[{i}]")]
    return []


def test_a_basis_fit_on_tiny_abscissae_leaves_out_the_overflowing_raw_powers():
    """x scaled by 10⁻⁴⁰ (y kept): the Chebyshev basis lives on the data's own interval, so
    its coefficients and their standard deviations are those of the unscaled fit; the raw
    powers x^j get coefficients ~10¹⁸² whose variances overflow — that block is left out with
    a note (it was a 200 with null standard deviations)."""
    base = example("/v1/fit/basis")
    tiny = copy.deepcopy(base)
    tiny["x"] = [v * 1e-40 for v in base["x"]]
    tiny["predict_at"] = [v * 1e-40 for v in base["predict_at"]]
    a, b = strict_json(post("/v1/fit/basis", base)), strict_json(post("/v1/fit/basis", tiny))
    ca, cb = (d["geometry"]["coefficients"]["coefficients"] for d in (a, b))
    np.testing.assert_allclose(cb["value"], ca["value"], rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(cb["std"], ca["std"], rtol=1e-7)
    assert "monomial" in a["geometry"] and "monomial" not in b["geometry"]
    assert "overflow" in b["geometry"]["coefficients"]["monomial"]
    assert not [p for p in _nulls(b["geometry"]) if "raw_power_condition_number" not in p]
    np.testing.assert_allclose(b["prediction"]["value"], a["prediction"]["value"], rtol=1e-7)


@pytest.mark.parametrize("far", [1e50, -1e50, 1e30])
def test_a_prediction_that_overflows_is_422_at_its_abscissa(far):
    """A degree-6 polynomial at |x| ≥ 10³⁰ (its variance grows as |x|¹²): 422 at
    predict_at[i], not a 200 with null standard deviations; nearer abscissae still answer."""
    body = example("/v1/fit/basis")
    body["predict_at"] = [1005.0, far]
    doc = refused(post("/v1/fit/basis", body), 422, "invalid_input", "predict_at[1]")
    assert "overflows" in doc["detail"]
    body["predict_at"] = [1005.0, 1e6]
    r = post("/v1/fit/basis", body)
    assert r.status_code == 200 and not _nulls(strict_json(r)["prediction"]["function"])


@pytest.mark.parametrize("k", [1.0, 1e13, 1e40])
def test_surface_slope_does_not_depend_on_the_length_unit_of_the_base(k):
    """Rectified pair (30.8): A0 = −c B_X/a0, A1 = −c (a1 − 1)/a0, A2 = −c a2/a0. A base
    scaled by k scales the depth A0 by k and leaves the slopes and their standard deviations
    alone (the thresholds compared the dimensionless slope, and the parallax a0, with
    lengths: a null slope_std at k = 10¹³ and a 'plane at infinity' 422 at k = 10⁴⁰)."""
    body = example("/v1/match/surface-slope")
    rect = body["rectified"]
    (a0, a1, a2), c = rect["affinity"], rect["principal_distance"]
    unit = strict_json(post("/v1/match/surface-slope", body))
    rect["base"] *= k
    r = post("/v1/match/surface-slope", body)
    assert r.status_code == 200, r.text[:300]
    doc = strict_json(r)
    np.testing.assert_allclose(doc["plane"], [-c * rect["base"] / a0, -c * (a1 - 1) / a0,
                                              -c * a2 / a0], rtol=1e-12)
    for key in ("slope", "aspect", "slope_std", "aspect_std"):
        assert doc[key] == pytest.approx(unit[key], rel=1e-12), key


RAGGED = [
    ("/v1/fit/relative-pose", lambda b: b["correspondences"][1].update(
        affinity=[[1.0, 0.0], []]), "correspondences[1].affinity"),
    ("/v1/fit/relative-pose", lambda b: b["correspondences"][0].update(point2=[0.1]),
     "correspondences[0].point2"),
    ("/v1/fit/intersection2d", lambda b: b["lines"][0]["covariance"].__setitem__(1, []),
     "lines[0].covariance"),
    ("/v1/fit/intersection2d", lambda b: b["lines"][2]["covariance"].__setitem__(1, [4e-4]),
     "lines[2].covariance"),
]


@pytest.mark.parametrize(("path", "change", "where"), RAGGED,
                         ids=[f"{c[0]}:{c[2]}" for c in RAGGED])
def test_ragged_matrices_are_422_at_their_path(path, change, where):
    """A matrix with rows of different lengths (the mutation probe's find: np.asarray raised
    inside the engine, a 500) is an invalid input at its field."""
    body = example(path)
    if path.endswith("intersection2d"):
        body = copy.deepcopy(next(
            ex["value"] for name, ex in SPEC["paths"][path]["post"]["requestBody"]["content"][
                "application/json"]["examples"].items() if name == "homogeneous"))
    change(body)
    refused(post(path, body), 422, "invalid_input", where)


# -- PNG bombs ----------------------------------------------------------------------------------
def _chunk(kind: bytes, data: bytes) -> bytes:
    return (struct.pack(">I", len(data)) + kind + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))


def _png(width: int, height: int, extra: bytes = b"") -> bytes:
    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    pixels = zlib.compress(b"\x00" * (width + 1) * min(height, 8), 9)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + extra + _chunk(b"IDAT", pixels)
            + _chunk(b"IEND", b""))


@pytest.mark.parametrize(("png", "status", "code"), [
    (_png(100_000, 100_000), 413, "limit_exceeded"),                  # 10¹⁰ pixels declared
    (_png(8, 8, _chunk(b"zTXt", b"k\x00\x00" + zlib.compress(b"a" * 20_000_000, 9))), 422,
     "invalid_input"),                                                # a text-chunk bomb
])
def test_png_bombs_are_refused_before_decoding(png, status, code):
    body = example("/v1/match/lsm")
    body["patch1"] = {"png_base64": base64.b64encode(png).decode()}
    refused(post("/v1/match/lsm", body), status, code, "patch1.png_base64")


# -- batches, reports ---------------------------------------------------------------------------
def test_batch_item_paths_are_matched_whole_and_ids_fit_64_bits():
    circle = example("/v1/fit/circle2d")
    refused(post("/v1/batch", {"items": [{"path": "/v1/fit/circle2d\n", "body": circle}]}),
            422, "validation_error", "items[0].path")
    refused(post("/v1/batch", {"items": [{"id": 2 ** 70, "path": "/v1/fit/circle2d",
                                          "body": circle}]}),
            422, "validation_error", "items[0].id")


@pytest.mark.parametrize("where", [("parameters", "values"), ("parameters", "std"),
                                   ("covariance", "theoretical"), ("variance_factor", "value")])
def test_report_with_strings_where_numbers_belong_is_never_a_500(where):
    body = example("/v1/report")
    section, key = where
    if section in body["result"] and isinstance(body["result"][section], dict):
        body["result"][section][key] = ["x", "y"]
    r = post("/v1/report", body)
    assert r.status_code in (200, 422), r.text[:300]


@pytest.mark.parametrize("change", [
    lambda r: r["parameters"].update(names=r["parameters"]["names"][:1]),
    lambda r: r["covariance"]["theoretical"].__setitem__(0, r["covariance"]["theoretical"][0][:1]),
    lambda r: r["covariance"]["theoretical"].__setitem__(1, []),
], ids=["fewer-names-than-rows", "ragged-covariance", "empty-covariance-row"])
def test_report_of_an_inconsistent_document_is_rendered_not_a_500(change):
    """/v1/report renders documents (the mutation probe's find: a covariance with ragged rows,
    or fewer names than rows, raised in the correlation heat map): the page is drawn with
    what can be drawn."""
    body = example("/v1/report")
    change(body["result"])
    r = post("/v1/report", body)
    assert r.status_code == 200, r.text[:300]
    assert r.headers["content-type"].startswith("text/html")


# -- schemathesis finds -------------------------------------------------------------------------
def test_schemathesis_finds_are_422():
    body = example("/v1/design/network")
    body["observations"][0]["type"] = {}
    refused(post("/v1/design/network", body), 422, "validation_error")
    body = example("/v1/fit/transform3d")
    body["transfer_covariance"] = {"blocks": []}
    assert post("/v1/fit/transform3d", body).status_code == 422
    plane = {"source": [0, 0, 1, 0], "target": [0, 0, 1, 1],
             "target_covariance": [[1e-4, 0, 0, 0], [0, 1e-4, 0], [0, 0, 1e-4, 0],
                                   [0, 0, 0, 1e-4]]}
    for path in ("/v1/design/transform3d", "/v1/fit/transform3d"):
        body = example(path)
        body["planes"] = [plane]
        refused(post(path, body), 422, "invalid_input", "planes[0].target_covariance")


def test_no_observations_with_an_empty_block_list_is_422_at_observations():
    """The long fuzz run's find: no observations and ``covariance.blocks: []`` (one block per
    group of nothing) reached an empty stack of blocks."""
    body = {"model": "x - a", "observations": [], "parameters": {"a": 0.0},
            "covariance": {"blocks": []}, "variables": {"x": []}}
    refused(post("/v1/fit/expression", body), 422, "invalid_input", "observations")


@pytest.mark.parametrize("body, path", [
    ({"dimension": 3, "points": [{"name": "A"}, {"name": "A"}],
      "observations": [{"type": "gnss_baseline", "from": "A", "to": "A", "value": [1, 2, 3],
                        "std": [0.01, 0.01, 0.01]}]}, "points[1].name"),
    ({"dimension": 3, "points": [{"name": "A", "coordinates": [0, 0, 0], "fixed": True},
                                 {"name": "B"}],
      "observations": [{"type": "gnss_baseline", "from": "A", "to": "B", "value": [],
                        "std": [0.01, 0.01, 0.01]}]}, "observations[0].value"),
    ({"dimension": 2, "points": [{"name": "A", "coordinates": [0, 0], "fixed": True},
                                 {"name": "B"}],
      "observations": [{"type": "distance", "from": "A", "to": "C", "value": 3.0,
                        "std": 0.01}]}, "observations[0].to"),
])
def test_networks_without_coordinates_are_checked_before_the_approximation(body, path):
    """The long fuzz run's find: points without coordinates sent the request to the
    approximation before the parser had checked names, references and shapes (500)."""
    refused(post("/v1/adjust/network", body), 422, "invalid_input", path)


# -- the body itself ----------------------------------------------------------------------------
def test_duplicate_keys_are_422_at_their_path():
    text = (b'{"design_matrix": [[1, 0], [1, 1], [1, 2]], "observations": [1, 2, 3],'
            b' "covariance": {"sigma": 1, "sigma": 2}}')
    doc = refused(post(LIN, raw=text), 422, "validation_error", "covariance.sigma")
    assert "duplicate key 'sigma'" in doc["errors"][0]["detail"]


def test_gzip_bodies_are_415_plainly():
    packed = gzip.compress(json.dumps(example(LIN)).encode())
    for headers in ({}, {"content-encoding": "gzip"}):
        doc = refused(post(LIN, raw=packed, headers=headers), 415, "unsupported_media_type")
        assert "uncompressed" in doc["detail"] and "nested" not in doc["detail"]


def test_an_integer_of_thousands_of_digits_is_named():
    text = b'{"design_matrix": [[1], [1]], "observations": [1, ' + b"7" * 5000 + b"]}"
    doc = refused(post(LIN, raw=text), 422, "validation_error", "observations[1]")
    assert "5000 digits" in doc["detail"] and "nested" not in doc["detail"]


def test_error_lists_are_capped_with_the_count_of_the_rest():
    body = {"design_matrix": [["x"]] * 1000, "observations": [1.0] * 1000}
    doc = refused(post(LIN, body), 422, "validation_error")
    assert len(doc["errors"]) == 50 and doc["errors_truncated"] == 950
    assert doc["detail"].startswith("1000 field(s)")
    dupes = "{" + ", ".join(['"a": 1'] * 300) + "}"
    doc = refused(post(LIN, raw=dupes.encode()), 422, "validation_error")
    assert len(doc["errors"]) == 50 and doc["errors_truncated"] == 249


def test_a_refused_cors_preflight_is_a_problem_document():
    client = TestClient(create_app(Settings(cors_origins=("https://ok.example",))))
    r = client.options(LIN, headers={"Origin": "https://evil.example",
                                     "Access-Control-Request-Method": "POST"})
    doc = refused(r, 400, "cors_refused")
    assert doc["refused"] == ["origin"] and "BAARDA_CORS_ORIGINS" in doc["detail"]
    ok = client.options(LIN, headers={"Origin": "https://ok.example",
                                      "Access-Control-Request-Method": "POST"})
    assert ok.status_code == 200
    assert ok.headers["access-control-allow-origin"] == "https://ok.example"

"""``options.diagnostics`` (all / flagged / none) and ``options.layout`` (rows / columns):
the same numbers in every shape, on the plain path, through data snooping and for a point
model; the client's summary and the HTML report read both layouts alike."""

from __future__ import annotations

import re

import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.report.render import render_report
from app.serialize import significant
from app.settings import Settings
from baarda.summary import estimation as summary_text
from schemas.network import (
    GNSS_EXAMPLE,
    LEVELLING_EXAMPLE,
    QUADRILATERAL_EXAMPLE,
    NetworkResponse,
    network_rows,
)
from schemas.result import EstimationResponse, diagnostic_rows, expand_columns
from tests.api import strict_json

T = np.linspace(0.0, 10.0, 12)
Y = 1.0 + 0.5 * T + np.random.default_rng(5).normal(0, 0.1, T.size)
Y[7] += 2.0                                        # 20 σ: flagged by the outlier test
LINEAR = {"design_matrix": [[1.0, t] for t in T], "observations": Y.tolist(),
          "covariance": {"sigma": 0.1}}
ANGLES = np.linspace(0, 2 * np.pi, 9)[:-1]
CIRCLE = {"points": np.c_[3 + 2 * np.cos(ANGLES), -1 + 2 * np.sin(ANGLES)].tolist(),
          "covariance": {"sigma": 0.01}}
CIRCLE["points"][2][1] += 0.3                  # radial: flagged


@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings()))


def answer(client, path, body, **options) -> dict:
    r = client.post(path, json={**body, "options": {**body.get("options", {}), **options}})
    assert r.status_code == 200, r.text
    doc = strict_json(r)
    EstimationResponse.model_validate(doc)
    return doc


@pytest.mark.parametrize("path,body,extra", [
    ("/v1/adjust/linear", LINEAR, {}),
    ("/v1/adjust/linear", LINEAR, {"outliers": "snooping"}),
    ("/v1/fit/circle2d", CIRCLE, {}),
])
def test_every_shape_gives_the_same_numbers(client, path, body, extra):
    rows = answer(client, path, body, **extra)["diagnostics"]
    assert isinstance(rows, list) and rows
    cols = answer(client, path, body, layout="columns", **extra)["diagnostics"]
    assert isinstance(cols, dict)
    assert cols["count"] == len(rows)
    assert all(len(v) == len(rows) for v in cols.values() if isinstance(v, list))
    same_rows(diagnostic_rows(cols), rows)
    flagged = [r for r in rows if r["outlier"]]
    assert bool(flagged) == (not extra)     # the planted error is found (snooping removes it)
    assert answer(client, path, body, diagnostics="flagged", **extra)["diagnostics"] == flagged
    fc = answer(client, path, body, diagnostics="flagged", layout="columns", **extra)
    same_rows(diagnostic_rows(fc["diagnostics"]), flagged)
    assert answer(client, path, body, diagnostics="none", **extra)["diagnostics"] == []
    none_cols = answer(client, path, body, diagnostics="none", layout="columns",
                       **extra)["diagnostics"]
    assert none_cols["count"] == 0 and diagnostic_rows(none_cols) == []


RTOL = {"p_value": 1e-4}     # p-values derived from the 7-digit test statistic: 4 digits


def same_rows(got: list[dict], want: list[dict]) -> None:
    """Rows restored from a compact columns object equal the full-precision rows: numbers to
    the 7 significant digits sent (1e-6 relative for the derived ones), the rest exactly."""
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert list(g) == list(w)
        for k, x in w.items():
            if isinstance(x, float) or isinstance(g[k], float):
                np.testing.assert_allclose(g[k], x, rtol=RTOL.get(k, 1e-6), atol=0, err_msg=k)
            elif isinstance(x, list) and x and isinstance(x[0], float):
                np.testing.assert_allclose(g[k], x, rtol=1e-6, atol=0, err_msg=k)
            else:
                assert g[k] == x, k


def test_columns_hold_the_textbook_redundancy_numbers(client):
    cols = answer(client, "/v1/adjust/linear", LINEAR, layout="columns")["diagnostics"]
    A = np.c_[np.ones_like(T), T]
    r = 1.0 - np.einsum("ij,ji->i", A, np.linalg.solve(A.T @ A, A.T))   # diag(I − H)
    np.testing.assert_allclose(cols["redundancy_number"], r, rtol=1e-6)        # 7 digits sent
    full = expand_columns(cols)
    assert full["group"] == list(range(T.size))
    assert 7 in [g for g, o in zip(full["group"], full["outlier"], strict=True) if o]
    assert int(np.argmax(np.abs(cols["test_statistic"]))) == 7


def test_columns_are_compact_and_self_describing(client):
    doc = answer(client, "/v1/adjust/linear", LINEAR, layout="columns")
    cols = doc["diagnostics"]
    # scalar uncorrelated groups: these follow from the others and are not sent
    assert set(cols["derived"]) >= {"group", "indices", "redundancy_number_min", "p_value",
                                    "estimated_error", "influence", "outlier"}
    assert not set(cols["derived"]) & set(k for k, v in cols.items() if isinstance(v, list))
    assert cols["equal"] == {"available": True, "reason": None}
    assert doc["fitted"] is None and doc["residuals"] is None     # residual column holds them
    rows = answer(client, "/v1/adjust/linear", LINEAR)
    np.testing.assert_allclose(cols["residual"], rows["residuals"], rtol=1e-6)
    np.testing.assert_allclose(np.array(rows["fitted"]) - Y, rows["residuals"], atol=1e-12)
    for v in (x for c in cols.values() if isinstance(c, list) for x in c):
        if isinstance(v, float):                                  # at most 7 digits written
            digits = repr(v).lower().split("e")[0].replace("-", "").replace(".", "").strip("0")
            assert len(digits) <= 7, v


def test_significant_digits_match_decimal_rounding():
    rng = np.random.default_rng(3)
    x = rng.normal(size=4000) * 10.0 ** rng.integers(-12, 6, 4000)
    got = significant(x, 7)
    want = np.array([float(f"{v:.7g}") for v in x])   # Python's correctly rounded decimal
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(significant(np.array([0.0, np.nan, 1e300]), 7),
                                  np.array([0.0, np.nan, 1e300]))


def test_expand_restores_the_scalar_formulas():
    cols = {"count": 2, "redundancy_number": [0.5, 0.25], "test_statistic": [-2.0, None],
            "mdb": [4.0, 8.0], "residual": [0.1, 0.2], "equal": {"available": True},
            "derived": {k: "" for k in ("group", "indices", "redundancy_number_min", "p_value",
                                        "estimated_error", "sensitivity", "influence",
                                        "outlier")},
            "delta0": 4.0, "chi2_critical": 3.0}
    full = expand_columns(cols)
    assert full["group"] == [0, 1] and full["indices"] == [[0], [1]]
    assert full["redundancy_number_min"] == [0.5, 0.25]
    np.testing.assert_allclose(full["p_value"][0], 0.04550026389635842, rtol=1e-14)  # 2σ
    assert full["p_value"][1] is None and full["estimated_error"][1] is None
    assert full["estimated_error"][0] == -2.0                  # z·mdb/δ0 = −w/m
    np.testing.assert_allclose(full["sensitivity"], [1.0, np.sqrt(3.0)], rtol=1e-15)
    np.testing.assert_allclose(full["influence"], [4.0, 4.0 * np.sqrt(3.0)], rtol=1e-15)
    assert full["outlier"] == [True, None] and full["available"] == [True, True]


def rounded(text: str) -> str:
    """Every decimal number in ``text`` to 5 significant digits."""
    return re.sub(r"\d+\.\d+", lambda m: f"{float(m.group()):.5g}", text)


@pytest.mark.slow  # a comparison of two layouts
def test_summary_and_report_read_both_layouts(client):
    rows = answer(client, "/v1/adjust/linear", LINEAR)
    cols = answer(client, "/v1/adjust/linear", LINEAR, layout="columns")
    assert summary_text(cols) == summary_text(rows)
    # columns send no `fitted` (observed + residuals): given back, the report is the same
    assert rounded(render_report({**cols, "fitted": rows["fitted"],
                                  "residuals": rows["residuals"]})) == rounded(
        render_report(rows))                # up to the 7 digits sent (SVG coordinates)
    assert render_report(cols).count("<svg") == render_report(rows).count("<svg")


# --- the network endpoint (POST /v1/adjust/network) ------------------------------------------

def network_answer(client, body, **options) -> dict:
    r = client.post("/v1/adjust/network",
                    json={**body, "options": {**(body.get("options") or {}), **options}})
    assert r.status_code == 200, r.text
    doc = strict_json(r)
    NetworkResponse.model_validate(doc)
    return doc


def with_outlier(body: dict, k: int, delta: float) -> dict:
    obs = [dict(o) for o in body["observations"]]
    obs[k]["value"] = obs[k]["value"] + delta
    return {**body, "observations": obs}


QUAD_OUTLIER = with_outlier(QUADRILATERAL_EXAMPLE, 15, 0.012)    # a distance 6 σ off
GNSS_OUTLIER = {**GNSS_EXAMPLE, "observations": [
    {**GNSS_EXAMPLE["observations"][0],
     "value": [v + (0.05 if i == 2 else 0.0)          # 5 cm up in the first baseline
               for i, v in enumerate(GNSS_EXAMPLE["observations"][0]["value"])]},
    *GNSS_EXAMPLE["observations"][1:]]}


QUAD_CORRELATED = {**QUADRILATERAL_EXAMPLE, "correlated": [      # station A's set: one group
    {"observations": [0, 1, 2], "covariance": [[2.5e-7, 1e-7, 1e-7], [1e-7, 2.5e-7, 1e-7],
                                                [1e-7, 1e-7, 2.5e-7]]}]}


def same_observations(got: list[dict], want: list[dict], residuals: list[float | None]) -> None:
    """Observations restored from columns equal the rows: names exactly, observed values
    exactly, stds to the 7 digits sent, a derived fitted value to 10⁻⁶ of its residual."""
    assert len(got) == len(want)
    for g, w, v in zip(got, want, residuals, strict=True):
        assert set(g) == set(w)
        for k, x in w.items():
            if k == "std":
                np.testing.assert_allclose(g[k], x, rtol=1e-6, atol=0)
            elif k == "fitted" and x is not None:
                tol = 1e-6 * np.max(np.abs(v)) if v is not None else 0.0
                np.testing.assert_allclose(g[k], x, rtol=0, atol=tol + 1e-9 * np.max(
                    np.abs(x)))
            else:
                assert g[k] == x, k


@pytest.mark.parametrize("body,extra", [
    (QUADRILATERAL_EXAMPLE, {}),
    (QUAD_OUTLIER, {}),
    (QUAD_OUTLIER, {"outliers": "snooping"}),
    (GNSS_EXAMPLE, {}),
    (GNSS_OUTLIER, {"outliers": "snooping"}),
    (LEVELLING_EXAMPLE, {}),
    (QUAD_OUTLIER, {"variance_components": {}}),
    (QUAD_CORRELATED, {}),
])
def test_network_columns_expand_to_the_rows(client, body, extra):
    rows = network_answer(client, body, **extra)
    cols = network_answer(client, body, layout="columns", **extra)
    for key in ("points", "observations", "diagnostics"):
        assert isinstance(cols[key], dict) and isinstance(rows[key], list), key
    back = network_rows(cols)
    assert back["points"] == rows["points"]              # estimates: full precision
    same_rows(back["diagnostics"], rows["diagnostics"])
    by_group = {d["group"]: d["residual"] for d in rows["diagnostics"]}
    same_observations(back["observations"], rows["observations"],
                      [by_group.get(k) for k in range(len(rows["observations"]))])
    rest = set(rows) - {"points", "observations", "diagnostics"}
    assert {k: cols[k] for k in rest} == {k: rows[k] for k in rest}
    if not extra and body not in (GNSS_EXAMPLE, QUAD_CORRELATED):
        # every observation a scalar group, its residual sent: fitted follows from it
        assert "fitted" in cols["observations"]["derived"]
        assert "fitted" not in cols["observations"]
    if body is QUAD_CORRELATED:       # a group of three: fitted sent, groups per observation
        assert "fitted" in cols["observations"]
        assert cols["observations"]["group"] == [0, 0, 0, *range(1, 16)]
    if body is QUAD_OUTLIER and not extra:
        assert [d["group"] for d in rows["diagnostics"] if d["outlier"]] == [15]


def test_network_flagged_and_none(client):
    rows = network_answer(client, QUAD_OUTLIER)["diagnostics"]
    flagged = [d for d in rows if d["outlier"]]
    assert [d["group"] for d in flagged] == [15]
    assert network_answer(client, QUAD_OUTLIER, diagnostics="flagged")["diagnostics"] == \
        flagged
    fc = network_answer(client, QUAD_OUTLIER, diagnostics="flagged", layout="columns")
    same_rows(diagnostic_rows(fc["diagnostics"]), flagged)
    # not every residual listed: fitted is sent, and the observations are all there
    assert "fitted" in fc["observations"] and fc["observations"]["count"] == 18
    none = network_answer(client, QUAD_OUTLIER, diagnostics="none", layout="columns")
    assert none["diagnostics"]["count"] == 0
    assert network_rows(none)["observations"] == network_answer(
        client, QUAD_OUTLIER)["observations"]
    assert network_answer(client, QUAD_OUTLIER, diagnostics="none")["diagnostics"] == []


@pytest.mark.slow  # a comparison of two layouts (150-point network)
def test_network_columns_are_smaller_and_read_alike(client):
    from bench.network_generator import generate_network

    body = generate_network(150, seed=3).request
    rows = network_answer(client, body)
    cols = network_answer(client, body, layout="columns")
    size = {k: len(orjson.dumps(d)) for k, d in (("rows", rows), ("columns", cols))}
    assert size["columns"] < 0.5 * size["rows"]
    assert summary_text(cols) == summary_text(rows)
    # the same report up to the digits sent (numbers at a 4-digit rounding boundary may
    # print differently, so the page is compared without its numbers, and the rows it lists)
    html = {k: render_report(d) for k, d in (("rows", rows), ("columns", cols))}
    assert re.findall(r'data-group="(\d+)"', html["columns"]) == \
        re.findall(r'data-group="(\d+)"', html["rows"])
    assert skeleton(html["columns"]) == skeleton(html["rows"])


def skeleton(text: str) -> str:
    return re.sub(r"-?\d+(\.\d+)?(e-?\d+)?", "#", text)


def test_network_gama_xml_is_the_same_in_either_layout(client):
    """`Accept: application/xml` (gama-local's adjustment XML) is written from the rows,
    whichever `options.layout` the JSON request asks for."""
    xml = {}
    for layout in ("rows", "columns"):
        r = client.post("/v1/adjust/network", headers={"Accept": "application/xml"},
                        json={**QUADRILATERAL_EXAMPLE, "options": {"layout": layout}})
        assert r.status_code == 200 and r.headers["content-type"].startswith(
            "application/xml"), r.text[:300]
        xml[layout] = r.text
    # the fitted values restored from 7-digit residuals may differ in the last digits
    assert skeleton(xml["columns"]) == skeleton(xml["rows"])
    assert xml["columns"].count("<") == xml["rows"].count("<") > 100

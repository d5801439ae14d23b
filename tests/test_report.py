"""The HTML quality report (``POST /v1/report`` and ``Accept: text/html`` on the estimation
endpoints): the page parses as HTML5 in html5lib's strict mode, loads nothing, carries the SVG
charts, the verdict, the variance factor test, both standard deviations and the flagged rows.
Expected numbers come from dense numpy / scipy oracles, not from the service."""

from __future__ import annotations

import re
import time

import html5lib
import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.optimize import least_squares
from scipy.stats import chi2, norm

from app.catalog_examples import CIRCLE2D_RANSAC_EXAMPLE as RANSAC_EXAMPLE
from app.main import app
from app.report import render_report
from app.report.negotiation import prefers_html
from app.routers.report import EXAMPLES
from schemas.expression import IMPLICIT_SNOOPING_EXAMPLE
from schemas.linear import (
    LINEAR_EXAMPLE,
    LINEAR_PRIOR_EXAMPLE,
    LINEAR_ROBUST_EXAMPLE,
    LINEAR_VARIANCE_COMPONENTS_EXAMPLE,
)

client = TestClient(app)          # the module-level app: its OpenAPI document is built once
HTML = {"Accept": "text/html"}
Z_CRIT = norm.ppf(1 - 0.001 / 2)          # 3.29: two-sided α0 = 0.001


def parse(page: str):
    """The page as an element tree; html5lib's strict mode raises on any parse error."""
    parser = html5lib.HTMLParser(strict=True, tree=html5lib.getTreeBuilder("etree"),
                                 namespaceHTMLElements=False)
    return parser.parse(page)


def text(el) -> str:
    return "".join(el.itertext()).strip()


def table(root, table_id: str) -> list[tuple[str, list[str]]]:
    """(class, cell texts) of every data row of the table with ``table_id``."""
    t = root.find(f".//table[@id='{table_id}']")
    assert t is not None, f"no table {table_id}"
    return [(tr.get("class") or "", [text(td) for td in tr.findall("td")])
            for tr in t.iter("tr") if tr.findall("td")]


def section_table(root, section_id: str) -> list[list[str]]:
    sec = root.find(f".//section[@id='{section_id}']")
    assert sec is not None, f"no section {section_id}"
    return [[text(c) for c in tr if c.tag in ("th", "td")] for tr in sec.iter("tr")]


def svgs(root) -> list:
    """The inline <svg> elements (html5lib puts them in the SVG namespace)."""
    return list(root.iter("{http://www.w3.org/2000/svg}svg"))


def assert_self_contained(page: str) -> None:
    """No external reference: every src/href is a fragment, no url(), no remote resource."""
    refs = re.findall(r"""\b(?:src|href|xlink:href)\s*=\s*["']([^"']*)["']""", page)
    assert all(r.startswith("#") for r in refs), [r for r in refs if not r.startswith("#")]
    assert not re.search(r"url\(\s*['\"]?\s*(?!#)", page)
    assert not re.search(r"<(?:script|link|img|iframe|object|embed)\b", page, re.I)
    assert not re.search(r"@import", page)


def linear_oracle(A, l, sigma):
    """Dense Gauss–Markov: x̂, both std, σ̂0², z = −v/σ_v and the redundancy numbers."""
    W = np.eye(len(l)) / sigma ** 2
    N = A.T @ W @ A
    Ninv = np.linalg.inv(N)
    x = Ninv @ A.T @ W @ l
    v = A @ x - l
    R = len(l) - A.shape[1]
    s0 = float(v @ W @ v / R)
    Qvv = sigma ** 2 * np.eye(len(l)) - A @ Ninv @ A.T
    z = -v / np.sqrt(np.diag(Qvv))
    r = np.diag(Qvv @ W)
    return x, np.sqrt(np.diag(Ninv)), np.sqrt(s0 * np.diag(Ninv)), s0, z, r


# -- the seed ch. 6.3 example through POST /v1/report ------------------------------------------
def test_seed_example_report_validates_and_shows_everything():
    body = EXAMPLES["seed_6_3"]["value"]
    r = client.post("/v1/report", json=body)
    assert r.status_code == 200, r.text[:300]
    assert r.headers["content-type"].startswith("text/html")
    page = r.text
    root = parse(page)
    assert_self_contained(page)
    assert len(svgs(root)) == 2                  # Fig. 6.2 panels and the correlation heat map
    A = np.array(LINEAR_EXAMPLE["design_matrix"], float)
    l = np.array(LINEAR_EXAMPLE["observations"])
    x, std, std_emp, s0, z, red = linear_oracle(A, l, 0.5)
    # verdict: the seed's 4th observation (x = 14) has r = 0.025 < 0.1 → weak geometry
    assert red.min() < 0.1
    assert text(root.find(".//*[@id='verdict']")) == "verdict: weak"
    vf = {row[0]: row[1] for row in section_table(root, "variance-factor") if len(row) == 2}
    assert float(vf["estimated variance factor σ̂0²"]) == pytest.approx(s0, rel=1e-5)
    lo, hi = chi2.ppf([0.0005, 0.9995], 2) / 2          # F(2, ∞) = χ²₂/2, two-sided α0
    region = vf["acceptance region (α = 0.001)"].strip("[]").split(",")
    assert [float(v) for v in region] == pytest.approx([lo, hi], rel=1e-5)
    assert vf["σ0² = 1 accepted"] == "yes"
    params = section_table(root, "parameters")
    assert params[0] == ["parameter", "value", "std (theoretical, σ0² = 1)",
                         "std (empirical, σ̂0²-scaled)", "95% interval (theoretical, normal)",
                         "95% interval (empirical, Student tR)"]
    # 95 % intervals: x ± 1.959964 σ (normal) and x ± t_2(0.975) σ̂, Student's t with two
    # degrees of freedom in closed form: t_p = (2p − 1)/√(2p(1 − p)) = 4.3027
    k_t = 0.95 / np.sqrt(2 * 0.975 * 0.025)
    for row, xi, si, ei in zip(params[1:], x, std, std_emp, strict=True):
        assert [float(v) for v in row[1:4]] == pytest.approx([xi, si, ei], rel=1e-5)
        interval = [float(v) for v in row[4].strip("[]").split(",")]
        assert interval == pytest.approx([xi - 1.959964 * si, xi + 1.959964 * si], rel=1e-6)
        interval = [float(v) for v in row[5].strip("[]").split(",")]
        assert interval == pytest.approx([xi - k_t * ei, xi + k_t * ei], rel=1e-6)
    # the key figures under the verdict: N, U, R, σ̂0 and the verdict
    figures = text(root.find(".//*[@id='key-figures']"))
    assert figures.startswith("4 observations in 4 groups · 2 unknowns · redundancy R = 2 · "
                              f"σ̂0 = {np.sqrt(s0):.4g}")
    assert figures.endswith("verdict weak")
    # the largest test statistic's threshold in its own unit: δ0 = 4, β0 = 0.8 give
    # z_crit = 4 − Φ⁻¹(0.8) = 3.1584 (not the χ² value 9.975)
    z_crit = 4 - norm.ppf(0.8)
    largest = {row[0]: row for row in section_table(root, "summary")}[
        "largest test statistic"]
    assert float(largest[3]) == pytest.approx(z_crit, rel=1e-5)
    assert largest[5] == "yes" and max(abs(z)) < z_crit
    assert f"rejected above {z_crit:.4g}" in text(root.find(".//section[@id='summary']"))
    rows = table(root, "observation-table")
    assert [float(c[3]) for _, c in rows] == pytest.approx(red, rel=1e-3)
    assert [float(c[4]) for _, c in rows] == pytest.approx(z, rel=1e-3)
    assert [cls for cls, _ in rows] == ["", "", "", "weak"]        # r = 0.025 at group 3
    summary = {row[0]: row for row in section_table(root, "summary")}
    assert summary["smallest redundancy number"][2:4] == ["3", "0.1"]
    assert summary["smallest redundancy number"][5] == "NO"


def test_bare_result_document_is_accepted():
    r = client.post("/v1/report", json=EXAMPLES["bare"]["value"])
    assert r.status_code == 200
    root = parse(r.text)
    assert text(root.find(".//title")) == "baarda quality report"
    assert text(root.find(".//*[@id='verdict']")) == "verdict: weak"


# -- planted outliers: the flagged rows and the flagged markers --------------------------------
def test_line_with_planted_blunder_is_flagged_in_table_and_plots():
    rng = np.random.default_rng(63)
    xs = np.linspace(-1, 14, 12)
    A = np.column_stack([np.ones_like(xs), xs])
    l = 0.9 + 0.72 * xs + rng.normal(0, 0.5, xs.size)
    l[5] += 4.0                                          # 8 σ blunder
    req = {"design_matrix": A.tolist(), "observations": l.tolist(),
           "covariance": {"sigma": 0.5}, "parameter_names": ["intercept", "slope"]}
    r = client.post("/v1/adjust/linear", json=req, headers=HTML)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert r.headers["vary"] == "Accept"
    root = parse(r.text)
    assert text(root.find(".//title")) == "Quality report: /v1/adjust/linear"
    assert_self_contained(r.text)
    *_, z, _ = linear_oracle(A, l, 0.5)
    expected = {i for i in range(len(l)) if abs(z[i]) > Z_CRIT}
    assert 5 in expected
    rows = table(root, "observation-table")
    assert {int(c[0]) for cls, c in rows if cls == "flagged"} == expected
    planted = next(c for _, c in rows if c[0] == "5")
    assert float(planted[4]) == pytest.approx(z[5], rel=1e-3)
    assert planted[9] == "outlier: test rejects"
    assert text(root.find(".//*[@id='verdict']")) == "verdict: suspect"
    # the Fig. 6.2 panels circle the flagged group in every panel that has a value for it
    page = r.text
    for key in ("observation", "residual", "test_statistic", "redundancy_number", "estimated_error",
                "mdb", "sensitivity"):
        assert f'id="flagged-{key}"' in page, key


def circle_oracle(P):
    """Orthogonal-distance circle fit (scipy) and the linearised normalised residuals."""
    def dist(p):
        return np.hypot(P[:, 0] - p[0], P[:, 1] - p[1]) - p[2]
    c0 = P.mean(axis=0)
    sol = least_squares(dist, [*c0, np.hypot(*(P - c0).T).mean()], xtol=1e-15, ftol=1e-15)
    J = sol.jac
    H = J @ np.linalg.solve(J.T @ J, J.T)
    return sol.x, dist(sol.x), 1 - np.diag(H)


def test_circle_with_planted_outlier_point_is_flagged_and_pictured():
    rng = np.random.default_rng(33)
    t = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    P = np.column_stack([3 + 5 * np.cos(t), -2 + 5 * np.sin(t)]) + rng.normal(0, 0.01, (12, 2))
    P[4] += 0.15 * np.array([np.cos(t[4]), np.sin(t[4])])      # 15 σ outward
    req = {"points": P.tolist(), "covariance": {"sigma": 0.01}}
    r = client.post("/v1/fit/circle2d", json=req, headers={
        "Accept": "text/html,application/xhtml+xml,application/xml;q=0.9,*/*;q=0.8"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    page = r.text
    root = parse(page)
    assert_self_contained(page)
    assert len(svgs(root)) == 3                  # panels, heat map, picture of the data
    (cx, cy, rad), d, red = circle_oracle(P)
    z = -d / (0.01 * np.sqrt(red))               # misclosure sign: v = fitted − observed
    expected = {i for i in range(12) if abs(z[i]) > Z_CRIT}
    assert 4 in expected
    rows = table(root, "observation-table")
    assert {int(c[0]) for cls, c in rows if cls == "flagged"} == expected
    assert float(next(c for _, c in rows if c[0] == "4")[3]) == pytest.approx(red[4], rel=1e-3)
    geometry = section_table(root, "geometry")
    centre = next(row for row in geometry if row[0] == "center")
    assert [float(v) for v in centre[1].strip("[]").split(",")] == pytest.approx(
        [cx, cy], abs=1e-7)
    radius = next(row for row in geometry if row[0] == "radius")
    assert float(radius[1]) == pytest.approx(rad, abs=1e-7)
    picture = root.find(".//section[@id='geometry-picture']")
    assert picture is not None and len(svgs(picture)) == 1
    assert 'id="flagged-points"' in page
    k = np.sqrt(chi2.ppf(0.95, 2))
    assert f"= {k:.3f} times" in text(picture.find(".//figcaption"))


# -- content negotiation ------------------------------------------------------------------------
@pytest.mark.parametrize("accept, html", [
    ("text/html", True), ("text/html,application/xhtml+xml,*/*;q=0.8", True),
    ("application/json", False), ("*/*", False), (None, False), ("", False),
    ("application/json, text/html", False), ("text/html;q=0.5, application/json", False),
    ("application/json;q=0.4, text/html", True), ("text/html;q=0", False),
    ("text/plain", False)])
def test_accept_header_preference(accept, html):
    assert prefers_html(accept) is html


def test_json_stays_json_and_errors_stay_problem_json():
    r = client.post("/v1/adjust/linear", json=LINEAR_EXAMPLE, headers={"Accept": "*/*"})
    assert r.headers["content-type"] == "application/json"
    assert r.json()["summary"]["verdict"] == "weak"
    bad = dict(LINEAR_EXAMPLE, observations=[1.0, 2.0])
    r = client.post("/v1/adjust/linear", json=bad, headers=HTML)
    assert r.status_code == 422
    assert r.headers["content-type"] == "application/problem+json"
    assert r.json()["errors"][0]["path"] == "observations"
    design = {k: v for k, v in LINEAR_EXAMPLE.items() if k != "observations"}
    r = client.post("/v1/design/linear", json=design, headers=HTML)   # not an estimation
    assert r.status_code == 200 and r.headers["content-type"] == "application/json"


def test_openapi_documents_html_on_estimation_endpoints_only():
    paths = client.get("/openapi.json").json()["paths"]
    for path in ("/v1/adjust/linear", "/v1/fit/expression", "/v1/fit/circle2d",
                 "/v1/fit/transform3d"):
        assert "text/html" in paths[path]["post"]["responses"]["200"]["content"], path
    for path in ("/v1/design/linear", "/v1/propagate/area", "/v1/check/monte-carlo"):
        assert "text/html" not in paths[path]["post"]["responses"]["200"]["content"], path
    assert list(paths["/v1/report"]["post"]["responses"]["200"]["content"]) == ["text/html"]


# -- escaping -----------------------------------------------------------------------------------
def test_hostile_names_are_escaped():
    hostile = "<script>alert(1)</script>"
    req = dict(LINEAR_EXAMPLE, parameter_names=[hostile, 'b"&<i>'])
    doc = client.post("/v1/adjust/linear", json=req).json()
    r = client.post("/v1/report", json={"result": doc, "request": req, "title": hostile})
    assert r.status_code == 200
    page = r.text
    root = parse(page)
    assert "<script" not in page and "<i>" not in page
    assert text(root.find(".//title")) == hostile
    assert page.count("&lt;script&gt;alert(1)&lt;/script&gt;") >= 3      # title, h1, table
    assert section_table(root, "parameters")[1][0] == hostile
    assert section_table(root, "parameters")[2][0] == 'b"&<i>'


# -- bad bodies of POST /v1/report --------------------------------------------------------------
@pytest.mark.parametrize("body, path", [
    ({"result": {"parameters": 3}}, "result.parameters"),
    ({"parameters": {"names": ["a"]}}, "parameters.values"),
    ({"result": EXAMPLES["bare"]["value"], "colour": "red"}, "colour"),
    ({"result": EXAMPLES["bare"]["value"], "request": [1]}, "request"),
    ([1, 2], ""),
])
def test_report_rejects_bad_bodies_with_paths(body, path):
    r = client.post("/v1/report", json=body)
    assert r.status_code == 422
    assert r.headers["content-type"] == "application/problem+json"
    doc = r.json()
    assert doc["code"] == "validation_error"
    assert path in [e["path"] for e in doc["errors"]], doc["errors"]


# -- strategy reports as their own sections -----------------------------------------------------
def _removed(doc: dict) -> set[int]:
    return ({g["group"] for g in (doc.get("outliers") or {}).get("removed", [])}
            | {g["group"] for g in (doc.get("robust") or {}).get("excluded", [])}
            | {p["point"] for p in (doc.get("ransac") or {}).get("rejected", [])})


@pytest.mark.parametrize("url, body, sections", [
    ("/v1/adjust/linear", LINEAR_ROBUST_EXAMPLE, ["robust"]),
    ("/v1/fit/expression", IMPLICIT_SNOOPING_EXAMPLE, ["outliers"]),
    ("/v1/fit/circle2d", RANSAC_EXAMPLE, ["ransac"]),
])
def test_strategy_reports_are_sections(url, body, sections):
    doc = client.post(url, json=body).json()
    if sections == ["robust"]:
        # one page for the linear strategies: the prior and variance-component reports of
        # their own examples join the robust one (each is its own section)
        for key, example in (("priors", LINEAR_PRIOR_EXAMPLE),
                             ("variance_components", LINEAR_VARIANCE_COMPONENTS_EXAMPLE)):
            doc[key] = client.post(url, json=example).json()[key]
        sections = [*sections, "priors", "variance-components"]
    page = render_report(doc, request=body)
    root = parse(page)
    assert_self_contained(page)
    for section in sections:
        assert root.find(f".//section[@id='{section}']") is not None, section
    rows = table(root, "observation-table")
    flagged = {int(c[0]) for cls, c in rows if cls == "flagged"}
    assert _removed(doc) and _removed(doc) <= flagged
    if "ransac" in sections:                     # the six planted outliers of the example
        assert _removed(doc) == {0, 1, 5, 6, 12, 17}
        assert 'id="flagged-points"' in page
    if "priors" in sections:
        prior = section_table(root, "priors")
        assert prior[1][0] == "slope" and float(prior[1][1]) == 0.7


def test_missing_request_still_renders_without_picture():
    doc = client.post("/v1/fit/circle2d", json=RANSAC_EXAMPLE).json()
    root = parse(render_report(doc))
    assert root.find(".//section[@id='geometry-picture']") is None
    assert root.find(".//section[@id='geometry']") is not None
    assert len(svgs(root)) == 2


# -- a large result -----------------------------------------------------------------------------
def test_ten_thousand_groups_render_with_a_capped_table():
    rng = np.random.default_rng(4)
    n = 10_000
    xs = np.linspace(0, 100, n)
    l = 1.0 + 0.5 * xs + rng.normal(0, 0.1, n)
    planted = [17, 4242, 9876]
    l[planted] += 2.0                                    # 20 σ
    req = {"design_matrix": np.column_stack([np.ones(n), xs]).tolist(),
           "observations": l.tolist(), "covariance": {"sigma": 0.1}}
    doc = client.post("/v1/adjust/linear", json=req).json()
    start = time.perf_counter()
    page = render_report(doc)
    seconds = time.perf_counter() - start
    print(f"\n10^4-group report: {seconds:.2f} s, {len(page) / 1e6:.2f} MB")
    root = parse(page)
    assert_self_contained(page)
    rows = table(root, "observation-table")
    assert len(rows) == 300
    flagged = {int(c[0]) for cls, c in rows if cls == "flagged"}
    assert set(planted) <= flagged
    note = text(root.find(".//section[@id='observations']/p"))
    assert f"showing 300 of {n} groups" in note
    assert len(svgs(root)) == 2
    assert len(page) < 3_000_000


def test_circle_with_a_30_sigma_outlier_points_at_it():
    """σ = 0.01 on a 10-unit circle: the residual vectors and ellipses are magnified by a
    stated factor (1, 2 or 5 × 10^k) so that they show; the flagged point's residual vector
    is drawn apart (red) and points from the blunder towards the circle."""
    from app.report.pictures import K2, magnification, point_residuals

    rng = np.random.default_rng(30)
    t = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    P = np.column_stack([5 * np.cos(t), 5 * np.sin(t)]) + rng.normal(0, 0.01, (16, 2))
    P[6] += 0.30 * np.array([np.cos(t[6]), np.sin(t[6])])      # 30 σ outward
    req = {"points": P.tolist(), "covariance": {"sigma": 0.01}}
    doc = client.post("/v1/fit/circle2d", json=req).json()
    (cx, cy, _), d, _ = circle_oracle(P)
    # the residual vectors v = fitted − observed: the blunder's points back to the circle
    V = point_residuals(doc, 16)
    radial = (P[6] - [cx, cy]) / np.hypot(*(P[6] - [cx, cy]))
    assert V[6] @ radial == pytest.approx(-d[6], rel=1e-6) and d[6] > 0.2
    # the factor: 6 % of the 10-unit extent over the typical size, capped so that the longest
    # residual stays within half the picture; ellipses k σ = 0.0245 → ×10
    flagged = np.array([g["outlier"] is True for g in doc["diagnostics"]])
    assert flagged[6]
    factor = magnification(P, V, [1e-4 * np.eye(2)] * 16, flagged)
    extent = np.ptp(P, axis=0).max()
    typical = max(np.percentile(np.hypot(*V[~flagged].T), 95), K2 * 0.01)
    bound = min(0.06 * extent / typical, 0.5 * extent / np.hypot(*V[6]))
    assert factor in {1, 2, 5, 10, 20, 50, 100} and bound / 2.5 <= factor <= bound
    assert factor >= 10                      # the ellipses (0.0245) become ≥ 0.245 long
    page = client.post("/v1/fit/circle2d", json=req, headers=HTML).text
    root = parse(page)
    caption = text(root.find(".//section[@id='geometry-picture']//figcaption"))
    assert f"magnified {factor:g}×" in caption and "residual vectors" in caption
    assert 'id="flagged-residuals"' in page and 'id="flagged-points"' in page
    figures = text(root.find(".//*[@id='key-figures']"))
    assert figures.startswith("32 observations in 16 groups · 3 unknowns · redundancy R = 13")


def test_several_rejections_from_one_blunder_suggest_snooping():
    """A blunder in a line fit with a leverage point: its residual spreads, two tests reject;
    the report says so and suggests data snooping; with snooping it does not."""
    from app.report.context import spread_note

    diagnostics = [{"group": 0, "outlier": True, "test_statistic": 4.1},
                   {"group": 1, "outlier": False, "test_statistic": 1.0},
                   {"group": 2, "outlier": True, "test_statistic": -6.3}]
    note = spread_note(diagnostics, {})
    assert note.startswith("2 groups are rejected") and "at group 2 (-6.3)" in note
    assert '"outliers": "snooping"' in note
    assert spread_note(diagnostics, {"outliers": {}}) is None
    assert spread_note(diagnostics[:2], {}) is None
    xs = np.array([0.0, 1, 2, 3, 4, 5, 6, 7])
    l = 1.0 + 0.5 * xs
    l[0] += 3.0                                          # 30 σ
    req = {"design_matrix": np.column_stack([np.ones(8), xs]).tolist(),
           "observations": l.tolist(), "covariance": {"sigma": 0.1}}
    *_, z, _ = linear_oracle(np.column_stack([np.ones(8), xs]), l, 0.1)
    rejected = int((abs(z) > Z_CRIT).sum())
    assert rejected >= 2                                 # the spread, independently
    root = parse(client.post("/v1/adjust/linear", json=req, headers=HTML).text)
    assert text(root.find(".//*[@id='spread']")).startswith(f"{rejected} groups are rejected")
    snooped = parse(client.post("/v1/adjust/linear", headers=HTML, json={
        **req, "options": {"outliers": "snooping"}}).text)
    assert snooped.find(".//*[@id='spread']") is None


# -- units: labels from options.units, next to the values; none invented -----------------------
def test_units_of_the_request_appear_next_to_the_values_and_none_without_them():
    xs = np.array([0.0, 1, 2, 3, 4, 5])
    l = np.array([10.02, 10.49, 11.03, 11.48, 12.01, 12.52])          # mm, over °C
    A = np.column_stack([np.ones(6), xs])
    req = {"design_matrix": A.tolist(), "observations": l.tolist(),
           "covariance": {"sigma": 0.02}, "parameter_names": ["length", "expansion"]}
    units = {"parameters": {"length": "mm", "expansion": "mm/°C"}, "observations": "mm"}
    x, std, std_emp, *_ = linear_oracle(A, l, 0.02)
    page = client.post("/v1/adjust/linear", headers=HTML,
                       json={**req, "options": {"units": units}}).text
    root = parse(page)
    params = section_table(root, "parameters")[1:]
    for row, xi, si, ei, unit in zip(params, x, std, std_emp, ("mm", "mm/°C"), strict=True):
        assert all(cell.endswith(f" {unit}") for cell in row[1:]), row
        cut = len(unit) + 1
        assert [float(c[:-cut]) for c in row[1:4]] == pytest.approx([xi, si, ei], rel=1e-5)
        lo, hi = (float(v) for v in row[4][:-cut].strip("[]").split(","))
        assert [lo, hi] == pytest.approx([xi - 1.959964 * si, xi + 1.959964 * si], rel=1e-6)
    # residuals, estimated errors and MDBs in the unit of the observations; tests have none
    head = [text(th) for th in root.find(".//table[@id='observation-table']").iter("th")]
    assert head[2:9] == ["residual v [mm]", "redundancy r", "test statistic", "p-value",
                         "estimated error [mm]", "MDB [mm]", "sensitivity"]
    summary = {row[0]: row for row in section_table(root, "summary")}
    assert summary["largest |residual|"][1].endswith(" mm")
    v_max = float(summary["largest |residual|"][1][:-3])
    assert v_max == pytest.approx(np.abs(A @ x - l).max(), rel=1e-5)
    assert summary["largest minimal detectable bias"][1].endswith(" mm")
    assert not summary["largest test statistic"][1].endswith("mm")
    assert text(root.find(".//*[@id='key-figures']")).startswith("6 observations [mm] in 6")
    # the same without units: bare numbers, no unit anywhere
    plain = client.post("/v1/adjust/linear", headers=HTML, json=req).text
    root = parse(plain)
    for row in section_table(root, "parameters")[1:]:
        float(row[1]), float(row[2])                     # bare numbers parse
    assert " mm" not in plain and "[mm]" not in plain
    head = [text(th) for th in root.find(".//table[@id='observation-table']").iter("th")]
    assert head[2] == "residual v"
    # a unit for a parameter the answer does not have is said, not silently dropped
    misspelt = parse(client.post("/v1/adjust/linear", headers=HTML, json={
        **req, "options": {"units": {"parameters": {"lenght": "mm"}}}}).text)
    note = text(misspelt.find(".//p[@class='note unit-note']"))
    assert "'lenght'" in note and "length, expansion" in note
    # the JSON answer is the same with and without units (labels only)
    a = client.post("/v1/adjust/linear", json={**req, "options": {"units": units}}).json()
    assert a["parameters"]["values"] == client.post("/v1/adjust/linear", json=req).json()[
        "parameters"]["values"]


@pytest.mark.parametrize("units, path", [
    ({"observations": ""}, ["options", "units", "observations"]),
    ({"observations": "m\n"}, ["options", "units", "observations"]),
    ({"length": "m"}, ["options", "units", "length"]),
])
def test_bad_units_are_problems_with_the_field_path(units, path):
    r = client.post("/v1/adjust/linear", json={
        "design_matrix": [[1.0], [1.0]], "observations": [1.0, 2.0],
        "options": {"units": units}})
    assert r.status_code == 422 and r.headers["content-type"] == "application/problem+json"
    locs = [e.get("loc") for e in r.json().get("errors", [])]
    assert any(loc[:len(path)] == path for loc in locs if loc), r.json()

"""The HTML quality report of a geodetic network (``Accept: text/html`` on
``/v1/adjust/network`` and ``POST /v1/report`` of a network answer): strict HTML5, the numbers of
the JSON answer in the tables (semi-axes and azimuths checked against numpy eigendecompositions
of the answer's covariances, σ̂0² against Σ(v/σ)²/R recomputed from the observations), one
ellipse per free point in the plan, the datum statement, a 10⁴-point network with capped
tables."""

from __future__ import annotations

import copy
import math
import time

import numpy as np
import orjson
import pytest

from app.report import render_report
from app.report.network import OBSERVATION_ROWS, PLAN_ELLIPSES, POINT_ROWS
from app.report.render import number
from app.responses import dumps
from app.routers.network import solve_network
from app.settings import Settings
from bench.network_generator import generate_network
from schemas.network import (
    FREE_NETWORK_EXAMPLE,
    GNSS_EXAMPLE,
    LEVELLING_EXAMPLE,
    QUADRILATERAL_EXAMPLE,
    NetworkRequest,
)
from tests.test_report import HTML, assert_self_contained, client, parse, svgs, table, text

URL = "/v1/adjust/network"
SVG = "{http://www.w3.org/2000/svg}"
GON = 200.0 / math.pi


def answer(request: dict) -> dict:
    r = client.post(URL, json=request)
    assert r.status_code == 200, r.text
    return r.json()


def rows_by_name(root, table_id: str) -> dict[str, list[str]]:
    return {cells[0]: cells for _, cells in table(root, table_id)}


def header(root, table_id: str) -> list[str]:
    t = root.find(f".//table[@id='{table_id}']")
    return [text(th) for th in t.find(".//tr").findall("th")]


def plan_ellipses(root) -> int:
    """Ellipses drawn in the plan: the children of the group ``error-ellipses``."""
    group = [g for g in root.iter(f"{SVG}g") if g.get("id") == "error-ellipses"]
    if not group:
        return 0
    return sum(1 for el in group[0] if el.tag in (f"{SVG}path", f"{SVG}use"))


def eig_ellipse(C: np.ndarray) -> tuple[float, float, float]:
    """Independent: semi-axes and azimuth (radians, clockwise from north) from numpy eigh."""
    w, V = np.linalg.eigh(np.asarray(C, float))
    vx, vy = V[:, 1]
    return math.sqrt(w[1]), math.sqrt(max(w[0], 0.0)), math.atan2(vx, vy) % math.pi


def wrapped(d: float, turn: float) -> float:
    return (d + turn / 2) % turn - turn / 2


# -- a small network: the numbers of the answer ------------------------------------------------
def test_quadrilateral_report_shows_the_answer():
    doc = answer(QUADRILATERAL_EXAMPLE)
    r = client.post(URL, json=QUADRILATERAL_EXAMPLE, headers=HTML)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    page = r.text
    root = parse(page)                           # strict HTML5
    assert_self_contained(page)
    assert text(root.find(".//*[@id='verdict']")) == f"verdict: {doc['summary']['verdict']}"

    # σ̂0² = Σ (v/σ)² / R, recomputed from observed, fitted and the a priori std
    obs = doc["observations"]
    v = np.array([wrapped(o["fitted"] - o["observed"], 400.0) if o["type"] == "direction"
                  else o["fitted"] - o["observed"] for o in obs])
    sigma = np.array([o["std"] for o in obs])
    free = [p for p in doc["points"] if not p["fixed"]]
    R = len(obs) - (2 * len(free) + len(doc["orientations"]))
    s02 = float(np.sum((v / sigma) ** 2) / R)
    vf = {cells[0]: cells[1] for cells in (
        [text(c) for c in tr if c.tag in ("th", "td")]
        for tr in root.find(".//section[@id='variance-factor']").iter("tr"))}
    assert vf["estimated variance factor σ̂0²"] == number(doc["variance_factor"]["estimate"])
    assert float(vf["estimated variance factor σ̂0²"]) == pytest.approx(s02, rel=1e-5)
    assert vf["redundancy R"] == str(R)

    # points: coordinates as the parameters of the other reports (10 digits), semi-axes
    # and azimuth (gon) from an eigendecomposition of the answer's covariance
    cols = header(root, "point-table")
    assert cols[:10] == ["point", "fixed", "x", "y", "σ_x", "σ_y", "a", "b",
                         "azimuth of a (gon)", "a (empirical)"]
    rows = rows_by_name(root, "point-table")
    assert set(rows) == {p["name"] for p in doc["points"]}
    for p in doc["points"]:
        cells = rows[p["name"]]
        assert cells[2:4] == [number(c, 10) for c in p["coordinates"]]
        assert [float(c) for c in cells[2:4]] == pytest.approx(p["coordinates"], rel=1e-9)
        if p["fixed"]:
            assert cells[1] == "yes" and float(cells[6]) == 0.0
            continue
        a, b, az = eig_ellipse(p["covariance"])
        assert float(cells[6]) == pytest.approx(a, rel=1e-5)
        assert float(cells[7]) == pytest.approx(b, rel=1e-5)
        assert float(cells[8]) == pytest.approx(az * GON, rel=1e-5)
        assert cells[6] == number(p["ellipse"]["semi_major"])
        s0 = math.sqrt(doc["variance_factor"]["estimate"])
        assert float(cells[9]) == pytest.approx(a * s0, rel=1e-5)

    # the relative ellipse C → D
    rel = doc["relative"][0]
    cells = table(root, "relative-table")[0][1]
    a, b, az = eig_ellipse(rel["covariance"])
    assert [float(c) for c in cells[3:6]] == pytest.approx([a, b, az * GON], rel=1e-5)

    # the plan: one ellipse per free point, fixed points marked; the datum by fixed points
    plan = root.find(".//section[@id='network-plan']")
    assert len(svgs(plan)) == 1 and plan_ellipses(plan) == len(free) == 2
    assert 'id="fixed-points"' in page
    caption = text(plan.find(".//figcaption"))
    factor = float(caption.split("magnified ")[1].split("×")[0])
    assert factor > 0 and f"ellipses of {len(free)} free points" in caption
    assert "fixed point(s): A, B" in text(root.find(".//section[@id='datum']"))
    solver = text(root.find(".//section[@id='solver']"))
    assert "dense" in solver and str(doc["solver"]["unknowns"]) in solver

    # worst observations, sorted by |test statistic|; angles labelled with the unit
    worst = table(root, "observation-table")
    z = [abs(d["test_statistic"]) for d in doc["diagnostics"]]
    order = np.argsort(z)[::-1]
    assert [int(c[0]) for _, c in worst] == order.tolist()
    top = doc["diagnostics"][order[0]]
    assert worst[0][1][8] == number(top["test_statistic"], 4)
    units = {c[1]: c[13] for _, c in worst}
    assert units == {"direction": "gon", "distance": ""}


def test_free_network_states_the_datum_and_flags_a_planted_outlier():
    req = copy.deepcopy(FREE_NETWORK_EXAMPLE)
    k = next(i for i, o in enumerate(req["observations"]) if o["type"] == "distance")
    req["observations"][k]["value"] += 0.05                 # ≈ 25 σ
    doc = answer(req)
    assert doc["diagnostics"][k]["outlier"] is True
    page = client.post(URL, json=req, headers=HTML).text
    root = parse(page)
    datum = text(root.find(".//section[@id='datum']"))
    g = doc["gauge"]
    assert f"datum defect of {g['defect']}" in datum
    assert all(f in datum for f in g["freedoms"])
    assert ", ".join(g["datum_points"]) in datum
    assert "redundancy numbers, test statistics" in datum and "do not depend" in datum
    plan = root.find(".//section[@id='network-plan']")
    assert plan_ellipses(plan) == len(doc["points"]) == 5        # all points are free
    assert 'id="plan-flagged"' in page and 'id="datum-points"' in page
    assert "another datum changes them" in text(plan.find(".//figcaption"))
    cls, cells = table(root, "observation-table")[0]
    assert cls == "flagged" and int(cells[0]) == k
    o = req["observations"][k]
    assert cells[2] == f"{o['from']} → {o['to']}"
    assert cells[3] == number(o["value"], 10)


def test_levelling_has_no_plan_and_heights_with_their_std():
    doc = answer(LEVELLING_EXAMPLE)
    root = parse(render_report(doc))
    plan = root.find(".//section[@id='network-plan']")
    assert not svgs(plan) and "levelling network" in text(plan)
    assert header(root, "point-table")[:4] == ["point", "fixed", "h", "σ_h"]
    rows = rows_by_name(root, "point-table")
    for p in doc["points"]:
        assert float(rows[p["name"]][2]) == pytest.approx(p["coordinates"][0], rel=1e-9)
        assert float(rows[p["name"]][3]) == pytest.approx(
            math.sqrt(p["covariance"][0][0]), rel=1e-5)


def test_3d_plan_uses_the_horizontal_block():
    doc = answer(GNSS_EXAMPLE)
    assert doc["angle_unit"] == "rad"
    root = parse(render_report(doc))
    rows = rows_by_name(root, "point-table")
    cols = header(root, "point-table")
    ia = cols.index("a")
    for p in doc["points"]:
        if p["fixed"]:
            continue
        C = np.asarray(p["covariance"])
        a, b, az = eig_ellipse(C[:2, :2])
        cells = rows[p["name"]]
        assert [float(c) for c in cells[ia:ia + 3]] == pytest.approx([a, b, az], rel=1e-5)
        w = np.sqrt(np.linalg.eigvalsh(C))[::-1]        # the ellipsoid of the answer
        assert np.allclose(p["ellipsoid"]["semi_axes"], w, rtol=1e-8)
    plan = root.find(".//section[@id='network-plan']")
    assert plan_ellipses(plan) == sum(not p["fixed"] for p in doc["points"])
    caption = text(plan.find(".//figcaption"))
    assert "x, y covariance block" in caption and 'id="plan-gnss"' in render_report(doc)


# -- negotiation, /v1/report, OpenAPI ----------------------------------------------------------
@pytest.mark.slow  # a comparison of two renderings
def test_report_round_trip_equals_negotiated_page_and_json_is_unchanged():
    plain = client.post(URL, json=QUADRILATERAL_EXAMPLE)
    as_json = client.post(URL, json=QUADRILATERAL_EXAMPLE,
                          headers={"Accept": "application/json"})
    assert as_json.headers["content-type"] == "application/json"
    assert as_json.content == plain.content and "points" in as_json.json()
    negotiated = client.post(URL, json=QUADRILATERAL_EXAMPLE, headers=HTML)
    assert negotiated.headers["vary"] == "Accept"
    wrapped = client.post("/v1/report", json={"result": plain.json(),
                                              "request": QUADRILATERAL_EXAMPLE,
                                              "title": f"Quality report: {URL}"})
    assert wrapped.status_code == 200 and wrapped.text == negotiated.text
    bare = client.post("/v1/report", json=plain.json())
    assert bare.status_code == 200 and "network quality report" in bare.text


def test_report_rejects_a_broken_network_document_with_its_path():
    doc = answer(QUADRILATERAL_EXAMPLE)
    doc["points"][1]["coordinates"] = "east"
    r = client.post("/v1/report", json=doc)
    assert r.status_code == 422 and r.json()["code"] == "validation_error"
    assert "points[1].coordinates" in [e["path"] for e in r.json()["errors"]]
    r = client.post("/v1/report", json={"result": {"points": [], "summary": {}}})
    assert {"result.observations", "result.diagnostics", "result.dimension"} <= {
        e["path"] for e in r.json()["errors"]}


def test_openapi_advertises_html_for_the_network_route():
    paths = client.get("/openapi.json").json()["paths"]
    content = paths[URL]["post"]["responses"]["200"]["content"]
    assert set(content) == {"application/json", "text/html", "application/xml"}   # + Gama XML


# -- a large network ---------------------------------------------------------------------------
def test_a_large_network_renders_with_capped_tables():
    net = generate_network(2_500)        # above every cap (10⁴ points: see docs/networks.md)
    t0 = time.perf_counter()
    doc = orjson.loads(dumps(solve_network(NetworkRequest.model_validate(net.request),
                                           Settings())))
    t1 = time.perf_counter()
    page = render_report(doc)
    t2 = time.perf_counter()
    print(f"\n2500 points, {len(doc['observations'])} observations: solve {t1 - t0:.1f} s, "
          f"report {t2 - t1:.2f} s, {len(page) / 1e6:.1f} MB")
    root = parse(page)
    worst = table(root, "observation-table")
    assert len(worst) == OBSERVATION_ROWS == 50
    n = len(doc["diagnostics"])
    note = text(root.find(".//section[@id='observations']/p"))
    assert f"of {n}; {n - OBSERVATION_ROWS} not shown" in note
    z = sorted((abs(d["test_statistic"]) for d in doc["diagnostics"]), reverse=True)
    assert [abs(float(c[8])) for _, c in worst] == pytest.approx(z[:OBSERVATION_ROWS],
                                                                  rel=1e-3)
    assert len(table(root, "point-table")) == POINT_ROWS
    plan = root.find(".//section[@id='network-plan']")
    assert plan_ellipses(plan) == PLAN_ELLIPSES
    caption = text(plan.find(".//figcaption"))
    assert "random selection" in caption and "Large network" in caption
    assert doc["solver"]["path"] == "sparse"
    assert "fill-in" in text(root.find(".//section[@id='solver']"))


def test_hostile_point_names_are_escaped():
    hostile = '<script>alert("C")</script>'
    req = orjson.loads(orjson.dumps(QUADRILATERAL_EXAMPLE).replace(b'"C"', orjson.dumps(hostile)))
    page = client.post(URL, json=req, headers=HTML).text
    root = parse(page)
    assert "<script" not in page
    assert hostile in rows_by_name(root, "point-table")
    assert any(hostile in c[2] for _, c in table(root, "observation-table"))


def test_extremes_name_their_observation():
    doc = answer(QUADRILATERAL_EXAMPLE)
    root = parse(render_report(doc))
    rows = {r[0]: r for r in ([text(c) for c in tr if c.tag in ("th", "td")]
                              for tr in root.find(".//section[@id='summary']").iter("tr"))}
    at = doc["summary"]["max_test_statistic"]["at"]
    o = doc["observations"][at]
    assert o["type"] == "distance"            # the largest |z| of this example
    assert rows["largest test statistic"][2] == f"{at}: distance {o['from']} → {o['to']}"


def test_snooped_network_rows_follow_the_observation_numbers():
    """After data snooping the diagnostics cover the kept observations only: the report's rows,
    labels and plan colours must still belong to the right observation."""
    req = copy.deepcopy(FREE_NETWORK_EXAMPLE)
    k = [i for i, o in enumerate(req["observations"]) if o["type"] == "distance"][-1]
    req["observations"][k]["value"] += 0.05                 # ≈ 25 σ
    req["options"] = {**req.get("options", {}), "outliers": "snooping"}
    doc = answer(req)
    assert [r["group"] for r in doc["outliers"]["removed"]] == [k]
    assert doc["observations"][k]["removed"] is True
    root = parse(client.post(URL, json=req, headers=HTML).text)
    rows = table(root, "observation-table")
    by_number = {int(c[0]): (cls, c) for cls, c in rows}
    for d in doc["diagnostics"][:5]:
        g = d["group"]
        if g in by_number:
            o = req["observations"][g]
            label = (f"{o['from']} → {o['to']}" if "from" in o else f"{o['station']} → {o['to']}")
            assert by_number[g][1][2] == label
    assert k not in by_number             # removed: not among the kept observations' tests
    section = root.find(".//section[@id='outliers']")          # the data snooping report
    removed = [(tr.get("class"), [text(td) for td in tr.findall("td")])
               for tr in section.iter("tr") if tr.findall("td")]
    assert [(cls, int(c[0])) for cls, c in removed] == [("flagged", k)]
    n_kept = len(doc["diagnostics"])
    note = text(root.find(".//section[@id='observations']/p"))
    assert str(n_kept + 1) in note or f"of {n_kept}" in note


def test_partly_fixed_points_show_their_fixed_axes():
    """A point with known plan and free height (["x", "y"]) and one with known height only
    (["z"]) are neither "yes" nor free in the point table: their fixed axes are shown, and the
    note counts them; the fully fixed point says "yes"."""
    X = {"A": [0.0, 0.0, 100.0], "B": [400.0, 30.0, 101.0], "C": [200.0, 300.0, 99.0],
         "D": [100.0, 200.0, 98.0]}
    fixed = {"A": True, "B": ["x", "y"], "C": ["z"], "D": False}
    obs = []
    for a, b in ((a, b) for i, a in enumerate(X) for b in list(X)[i + 1:]):
        d = np.subtract(X[b], X[a])
        obs += [{"type": "distance", "from": a, "to": b, "std": 0.002,
                 "value": float(np.hypot(d[0], d[1]))},
                {"type": "height_difference", "from": a, "to": b, "std": 0.002,
                 "value": float(d[2])}]
    spec = {"dimension": 3, "observations": obs,
            "points": [{"name": n, "coordinates": c, "fixed": fixed[n]} for n, c in X.items()]}
    r = client.post(URL, json=spec, headers=HTML)
    assert r.status_code == 200, r.text
    root = parse(r.text)
    shown = {cells[0]: (css, cells[1]) for css, cells in table(root, "point-table")}
    assert shown == {"A": ("fixed", "yes"), "B": ("", "x, y"), "C": ("", "z"), "D": ("", "")}
    assert "1 fixed, 2 with fixed axes: B (x, y), C (z)" in text(root)

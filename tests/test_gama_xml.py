"""GNU Gama's input and output formats on POST /v1/adjust/network (issue 19, part 6), on
networks of these tests' own: a braced quadrilateral written in Gama's eight axis frames with
both angle handednesses from its physical (east, north) coordinates — exact observations
adjust to the coordinates written, in Gama's frame, whatever the frame; Gama's units (mm, cc,
d-m-s, km of levelling lines); the adjustment XML's statistics against the JSON answer (qrr =
r/p, f = 100(1 − √(1 − r)), err-obs = −estimated error); refused documents."""

from __future__ import annotations

import itertools
import math
from xml.etree import ElementTree

import numpy as np
import pytest

URL = "/v1/adjust/network"
XML = {"Content-Type": "application/xml"}
BOTH = {"Content-Type": "application/xml", "Accept": "application/xml"}

# physical positions: east, north (metres)
EN = {"A": (1000.0, 1000.0), "B": (1412.345, 1021.678), "C": (1398.765, 1387.654),
      "D": (1015.432, 1402.211)}
# the unit vectors of Gama's x and y axes in (east, north) for each axes-xy
AXES = {"ne": ((0, 1), (1, 0)), "sw": ((0, -1), (-1, 0)), "es": ((1, 0), (0, -1)),
        "wn": ((-1, 0), (0, 1)), "en": ((1, 0), (0, 1)), "nw": ((0, 1), (-1, 0)),
        "se": ((0, -1), (1, 0)), "ws": ((-1, 0), (0, -1))}
GON = math.pi / 200


def _gama_xy(axes: str, p: str) -> tuple[float, float]:
    ux, uy = AXES[axes]
    e, n = EN[p]
    return e * ux[0] + n * ux[1], e * uy[0] + n * uy[1]


def _clockwise(a: str, b: str) -> float:
    (ea, na), (eb, nb) = EN[a], EN[b]
    return math.atan2(eb - ea, nb - na)


def _quadrilateral(axes: str, angles: str, orientation: float = 0.7) -> str:
    """A, B fixed, C, D free: directions at every station (readings in the frame's sense of
    rotation, minus an orientation), all six distances; exact."""
    sense = 1.0 if angles == "left-handed" else -1.0
    pts = []
    for p in EN:
        x, y = _gama_xy(axes, p)
        if p in "AB":
            pts.append(f'<point id="{p}" x="{x:.6f}" y="{y:.6f}" fix="xy"/>')
        else:
            approx_x, approx_y = x + 0.05, y - 0.04
            pts.append(f'<point id="{p}" x="{approx_x:.6f}" y="{approx_y:.6f}" adj="xy"/>')
    obs = []
    for s in EN:
        rows = []
        for t in EN:
            if t != s:
                g = (sense * _clockwise(s, t) - orientation) / GON % 400.0
                rows.append(f'<direction to="{t}" val="{g:.10f}"/>')
        for t in EN:
            if t > s:
                d = math.dist(EN[s], EN[t])
                rows.append(f'<distance to="{t}" val="{d:.6f}"/>')
        obs.append(f'<obs from="{s}">' + "".join(rows) + "</obs>")
    return (f'<?xml version="1.0"?><gama-local xmlns="http://www.gnu.org/software/gama/'
            f'gama-local"><network axes-xy="{axes}" angles="{angles}"><description>test'
            f'</description><parameters sigma-apr="10" sigma-act="apriori"/>'
            f'<points-observations distance-stdev="2.0" direction-stdev="5.0">'
            + "".join(pts) + "".join(obs) + "</points-observations></network></gama-local>")


def _adjusted(xml: bytes) -> dict[str, dict[str, float]]:
    root = ElementTree.fromstring(xml)
    ns = "{http://www.gnu.org/software/gama/gama-local-adjustment}"
    out = {}
    for p in root.find(f"{ns}coordinates").find(f"{ns}adjusted"):
        out[p.find(f"{ns}id").text] = {c.tag.replace(ns, "").lower(): float(c.text)
                                       for c in p if c.tag != f"{ns}id"}
    return out


@pytest.mark.parametrize("axes", sorted(AXES))
@pytest.mark.parametrize("angles", ["left-handed", "right-handed"])
def test_every_frame_adjusts_to_the_coordinates_written(client, axes, angles):
    r = client.post(URL, content=_quadrilateral(axes, angles).encode(), headers=BOTH)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/xml")
    got = _adjusted(r.content)
    for p in "CD":
        x, y = _gama_xy(axes, p)
        assert got[p]["x"] == pytest.approx(x, abs=1e-6)
        assert got[p]["y"] == pytest.approx(y, abs=1e-6)


def test_units_and_defaults_of_the_request(client):
    """direction-stdev 5 cc = 0.0005 gon, distance-stdev 2 mm; Gama (x, y) = baarda (y, x)
    in the consistent frame ne."""
    from app.gama_xml.reader import read_gama

    spec, ctx = read_gama(_quadrilateral("ne", "left-handed").encode())
    assert spec["dimension"] == 2 and spec["angle_unit"] == "gon"
    a = next(p for p in spec["points"] if p["name"] == "B")
    assert a["coordinates"] == pytest.approx(list(EN["B"]), abs=1e-6) and a["fixed"] is True
    d = next(o for o in spec["observations"] if o["type"] == "direction")
    assert d["std"] == pytest.approx(5e-4)
    s = next(o for o in spec["observations"] if o["type"] == "distance")
    assert s["std"] == pytest.approx(0.002)
    assert ctx.sigma_act == "apriori" and ctx.sigma_apr == 10.0


def test_statistics_of_the_xml_answer_against_the_json_answer(client):
    """qrr = r/p with p = sigma-apr²/σ² (σ in mm, cc), f = 100(1 − √(1 − r)), err-obs = v/r
    (adjusted − observed: −baarda's estimated error), stdev = σ√(1 − r) (a priori σ)."""
    body = _quadrilateral("ne", "left-handed").replace("val=\"556.", "val=\"556.01")
    js = client.post(URL, content=body.encode(), headers=XML).json()
    xml = client.post(URL, content=body.encode(), headers=BOTH).content
    root = ElementTree.fromstring(xml)
    ns = "{http://www.gnu.org/software/gama/gama-local-adjustment}"
    rows = list(root.find(f"{ns}observations"))
    assert len(rows) == len(js["observations"])
    dof = int(root.find(f"{ns}network-processing-summary").find(
        f"{ns}project-equations").find(f"{ns}degrees-of-freedom").text)
    assert dof == js["variance_factor"]["redundancy"] == 10
    for el, o, dg in zip(rows, js["observations"], js["diagnostics"], strict=True):
        angular = o["type"] == "direction"
        unit = 1e4 if angular else 1e3          # gon → cc, m → mm
        sigma = o["std"] * unit
        r = dg["redundancy_number"]
        assert float(el.find(f"{ns}qrr").text) == pytest.approx(r * sigma ** 2 / 100.0,
                                                                abs=6e-4)
        assert float(el.find(f"{ns}f").text) == pytest.approx(
            100 * (1 - math.sqrt(1 - r)), abs=6e-4)
        assert float(el.find(f"{ns}err-obs").text) == pytest.approx(
            -dg["estimated_error"] * unit, abs=6e-4)
        assert float(el.find(f"{ns}stdev").text) == pytest.approx(
            sigma * math.sqrt(1 - r), rel=1e-9)
        v = (float(el.find(f"{ns}adj").text) - float(el.find(f"{ns}obs").text))
        assert v == pytest.approx(dg["residual"], abs=1e-9)


def test_levelling_in_km_with_points_without_heights(client):
    """<height-differences> with dist in km: σ = sigma-apr·√dist mm; B and C have no height
    (computed along the line, reported as computed)."""
    doc = ('<gama-local><network><parameters sigma-apr="2"/><points-observations>'
           '<point id="A" z="100" fix="z"/><point id="B" adj="z"/><point id="C" adj="z"/>'
           '<height-differences><dh from="A" to="B" val="1.2" dist="0.25"/>'
           '<dh from="B" to="C" val="-0.7" dist="1.0"/><dh from="A" to="C" val="0.503" '
           'dist="1.0"/></height-differences></points-observations></network></gama-local>')
    from app.gama_xml.reader import read_gama

    spec, _ctx = read_gama(doc.encode())
    assert spec["dimension"] == 1
    assert [o["std"] for o in spec["observations"]] == pytest.approx([1e-3, 2e-3, 2e-3])
    r = client.post(URL, content=doc.encode(), headers=XML)
    assert r.status_code == 200, r.text
    pts = {p["name"]: p for p in r.json()["points"]}
    assert pts["B"]["approximate"] == "computed"
    assert pts["B"]["approximate_coordinates"] == pytest.approx([101.2])
    # weighted closure of the loop (−0.003 m) spread by weights 1 : 4 : 4 over the lines
    w = np.array([1.0, 4.0, 4.0])
    misclosure = 1.2 - 0.7 - 0.503
    v = -misclosure * w[:2] / w.sum() * np.array([1, 1])
    assert pts["B"]["coordinates"][0] == pytest.approx(100 + 1.2 + v[0], abs=1e-9)


def test_sexagesimal_values_and_their_seconds(client):
    """An angle "d-m-s" and its stdev in sexagesimal seconds (1 cc = 0.324″)."""
    from app.gama_xml.reader import read_gama

    doc = ('<gama-local><network><points-observations>'
           '<point id="S" x="0" y="0" fix="xy"/><point id="B" x="100" y="0" fix="xy"/>'
           '<point id="F" x="0" y="100" adj="xy"/>'
           '<obs from="S"><angle bs="B" fs="F" val="90-00-00" stdev="3.24"/>'
           '<distance to="F" val="100" stdev="1"/></obs></points-observations></network>'
           '</gama-local>')
    spec, _ctx = read_gama(doc.encode())
    a = spec["observations"][0]
    assert a["value"] == pytest.approx(100.0) and a["std"] == pytest.approx(1e-3)
    assert a["from"] == "B" and a["to"] == "F" and a["station"] == "S"


@pytest.mark.parametrize("doc, code, named", [
    ('<gama-local><network><points-observations><point id="A" x="1" y="2" fix="xy"/>'
     '<levelling/></points-observations></network></gama-local>',
     "unsupported_gama_element", "<levelling>"),
    ('<gama-local><network><points-observations><point id="A" x="1" y="2" fix="xy" '
     'colour="red"/></points-observations></network></gama-local>',
     "unsupported_gama_element", "'colour'"),
    ('<?xml version="1.0"?><!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 '
     '"&lol;&lol;&lol;">]><gama-local>&lol2;</gama-local>', "xml_forbidden", "DTD"),
    ('<?xml version="1.0"?><!DOCTYPE x [<!ENTITY e SYSTEM "file:///etc/passwd">]>'
     '<gama-local>&e;</gama-local>', "xml_forbidden", "external"),
    ("<gama-local><network>", "invalid_xml", "line 1"),
    ("<network/>", "invalid_gama_xml", "<gama-local>"),
    ("<gama-local><network><description>" + "<b>" * 5000 + "</b>" * 5000
     + "</description></network></gama-local>", "unsupported_gama_element",
     "<description>: element <b>"),
])
def test_refused_documents(client, doc, code, named):
    r = client.post(URL, content=doc.encode(), headers=XML)
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["code"] == code and named in body["detail"]


def test_json_request_answered_in_gama_xml(client):
    """A JSON request with Accept: application/xml: Gama's ne frame, Gama x = baarda y."""
    from schemas.network import QUADRILATERAL_EXAMPLE

    r = client.post(URL, json=QUADRILATERAL_EXAMPLE, headers={"Accept": "application/xml"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/xml")
    js = client.post(URL, json=QUADRILATERAL_EXAMPLE).json()
    got = _adjusted(r.content)
    for p in js["points"]:
        if not p["fixed"]:
            assert got[p["name"]]["x"] == pytest.approx(p["coordinates"][1], abs=1e-9)
            assert got[p["name"]]["y"] == pytest.approx(p["coordinates"][0], abs=1e-9)


def _doc(axes: str, angles: str, body: str, params: str = 'sigma-act="apriori"',
         po: str = "") -> bytes:
    return (f'<?xml version="1.0"?><gama-local xmlns="http://www.gnu.org/software/gama/'
            f'gama-local"><network axes-xy="{axes}" angles="{angles}"><description>t'
            f'</description><parameters {params}/><points-observations {po}>{body}'
            "</points-observations></network></gama-local>").encode()


@pytest.mark.parametrize("axes", sorted(AXES))
@pytest.mark.parametrize("angles", ["left-handed", "right-handed"])
def test_azimuths_are_from_north_in_every_frame(client, axes, angles):
    """Gama's azimuth is measured from north (clockwise with left-handed angles, counter-
    clockwise with right-handed ones) whatever the axes (GNU Gama manual, "Azimuths"): C and
    D from azimuths and distances from A and B, exact, no approximate coordinates given;
    they adjust to their written position and the azimuths are answered as observed."""
    sense = 1.0 if angles == "left-handed" else -1.0
    pts, obs, given = [], [], {}
    for p in "AB":
        x, y = _gama_xy(axes, p)
        pts.append(f'<point id="{p}" x="{x:.6f}" y="{y:.6f}" fix="xy"/>')
    for p in "CD":
        pts.append(f'<point id="{p}" adj="xy"/>')
    for s in "AB":
        rows = []
        for t in "CD":
            az = (sense * _clockwise(s, t)) / GON % 400.0
            given[(s, t)] = az
            rows.append(f'<azimuth to="{t}" val="{az:.10f}"/>'
                        f'<distance to="{t}" val="{math.dist(EN[s], EN[t]):.6f}"/>')
        obs.append(f'<obs from="{s}">' + "".join(rows) + "</obs>")
    body = _doc(axes, angles, "".join(pts) + "".join(obs),
                po='distance-stdev="2.0" azimuth-stdev="5.0"')
    r = client.post(URL, content=body, headers=BOTH)
    assert r.status_code == 200, r.text
    got = _adjusted(r.content)
    for p in "CD":
        x, y = _gama_xy(axes, p)
        assert got[p]["x"] == pytest.approx(x, abs=1e-6)
        assert got[p]["y"] == pytest.approx(y, abs=1e-6)
    ns = "{http://www.gnu.org/software/gama/gama-local-adjustment}"
    rows = ElementTree.fromstring(r.content).find(f"{ns}observations")
    az = [el for el in rows if el.tag == f"{ns}azimuth"]
    assert len(az) == 4
    for el in az:
        key = (el.find(f"{ns}from").text, el.find(f"{ns}to").text)
        for tag in ("obs", "adj"):
            d = (float(el.find(f"{ns}{tag}").text) - given[key] + 200.0) % 400.0 - 200.0
            assert abs(d) < (1e-9 if tag == "obs" else 1e-5)    # distances to 1 µm


def _reference_coordinates(spec: dict) -> dict[str, np.ndarray]:
    from tests.network_reference import Reference

    ref = Reference(spec).adjust()
    return {p["name"]: ref["coordinates"][k] for k, p in enumerate(spec["points"])}


def test_constrained_coordinates_beside_a_fixed_point(client):
    """One fixed point and angles with distances leave the rotation about it free: Gama's
    constrained point (adj="XY") is the minimum-norm datum of that rotation, though another
    point is fixed; checked against the independent dense reference with that datum."""
    from app.gama_xml.reader import read_gama

    rng = np.random.default_rng(19)
    pts = []
    for p in EN:
        x, y = _gama_xy("ne", p)
        attr = 'fix="xy"' if p == "A" else ('adj="XY"' if p == "C" else 'adj="xy"')
        pts.append(f'<point id="{p}" x="{x + 0.03 * (p != "A"):.6f}" y="{y:.6f}" {attr}/>')
    obs = []
    for s in EN:
        rows = []
        others = [t for t in EN if t != s]
        for b, f in itertools.pairwise(others):
            ang = (_clockwise(s, f) - _clockwise(s, b)) / GON % 400.0
            rows.append(f'<angle bs="{b}" fs="{f}" val="{ang + rng.normal(0, 2e-4):.8f}"/>')
        for t in EN:
            if t > s:
                d = math.dist(EN[s], EN[t]) + rng.normal(0, 0.002)
                rows.append(f'<distance to="{t}" val="{d:.6f}"/>')
        obs.append(f'<obs from="{s}">' + "".join(rows) + "</obs>")
    body = _doc("ne", "left-handed", "".join(pts) + "".join(obs),
                po='distance-stdev="2.0" angle-stdev="7.0"')
    spec, _ctx = read_gama(body)
    assert spec["datum"] == {"points": ["C"]}
    want = _reference_coordinates(spec)
    r = client.post(URL, content=body, headers=BOTH)
    assert r.status_code == 200, r.text
    got = _adjusted(r.content)
    assert b"<X>" in r.content                    # capitals: constrained
    for p in "BCD":
        assert (got[p]["y"], got[p]["x"]) == pytest.approx(tuple(want[p]), abs=1e-7)


def test_constrained_coordinates_without_a_defect_are_unknowns(client):
    """A levelling line from a fixed height: no defect, so Gama's constrained heights
    (adj="Z") are ordinary unknowns (not a refused datum): the heights are those of the
    independent reference adjustment without a datum."""
    from app.gama_xml.reader import read_gama

    body = _doc("ne", "left-handed",
                '<point id="1" z="100.0" fix="z"/><point id="2" z="101.0" adj="Z"/>'
                '<point id="3" z="100.8" adj="z"/><height-differences>'
                '<dh from="1" to="2" val="1.234" stdev="1.0"/>'
                '<dh from="2" to="3" val="-0.456" stdev="1.0"/>'
                '<dh from="3" to="1" val="-0.775" stdev="1.0"/></height-differences>')
    spec, _ctx = read_gama(body)
    assert spec["datum"] == {"points": ["2"]}
    spec.pop("datum")
    want = _reference_coordinates(spec)
    r = client.post(URL, content=body, headers=BOTH)
    assert r.status_code == 200, r.text
    got = _adjusted(r.content)
    for p in "23":
        assert got[p]["z"] == pytest.approx(float(want[p][0]), abs=1e-9)
    # the misclosure 3 mm spread equally: independent closed form
    assert got["2"]["z"] == pytest.approx(100.0 + 1.234 - 0.001, abs=1e-9)


def test_a_height_neither_given_nor_observed_is_no_unknown(client):
    """3D: point P with fix="xy" adj="z", no z and only directions to it (horizontal): Gama
    adjusts no height there; P is answered among the fixed points with its plan position."""
    pts = ['<point id="A" x="0" y="0" z="10" fix="xyz"/>',
           '<point id="B" x="0" y="500" z="12" fix="xyz"/>',
           '<point id="P" x="400" y="300" fix="xy" adj="z"/>',
           '<point id="N" x="300" y="100" z="11" adj="xyz"/>']
    truth = {"A": (0, 0, 10), "B": (500, 0, 12), "P": (300, 400, 0), "N": (100, 300, 11.5)}

    def bearing(s, t):       # baarda (x east = Gama y, y north = Gama x), clockwise
        return math.atan2(truth[t][0] - truth[s][0], truth[t][1] - truth[s][1]) / GON % 400.0

    obs = []
    for s in "AB":
        rows = [f'<direction to="{t}" val="{bearing(s, t):.10f}"/>' for t in "PN"]
        hd = math.dist(truth[s][:2], truth["N"][:2])
        dz = truth["N"][2] - truth[s][2]
        rows.append(f'<s-distance to="N" val="{math.hypot(hd, dz):.6f}"/>'
                    f'<z-angle to="N" val="{math.atan2(hd, dz) / GON:.10f}"/>')
        obs.append(f'<obs from="{s}">' + "".join(rows) + "</obs>")
    body = _doc("ne", "left-handed", "".join(pts) + "".join(obs),
                po='distance-stdev="2.0" direction-stdev="5.0" zenith-angle-stdev="5.0"')
    r = client.post(URL, content=body, headers=BOTH)
    assert r.status_code == 200, r.text
    ns = "{http://www.gnu.org/software/gama/gama-local-adjustment}"
    fixed = ElementTree.fromstring(r.content).find(f"{ns}coordinates").find(f"{ns}fixed")
    p = next(el for el in fixed if el.find(f"{ns}id").text == "P")
    assert p.find(f"{ns}z") is None and float(p.find(f"{ns}x").text) == pytest.approx(400.0)
    got = _adjusted(r.content)
    assert got["N"]["x"] == pytest.approx(300.0, abs=1e-6)
    assert got["N"]["z"] == pytest.approx(11.5, abs=1e-6)


def test_partly_fixed_points_are_listed_as_gama_lists_them(client):
    """fix="xy" adj="z": B's plan among the fixed coordinates, its height among the adjusted
    (no ellipse, no plan variances); fix="z" adj="xy": C the other way round; the variances
    in <cov-mat> are those of the free coordinates only (1 + 2 + 3 here)."""
    pts = ['<point id="A" x="0" y="0" z="10" fix="xyz"/>',
           '<point id="B" x="0" y="500" z="12" fix="xy" adj="z"/>',
           '<point id="C" x="400" y="300" z="9" fix="z" adj="xy"/>',
           '<point id="N" x="300" y="100" z="11" adj="xyz"/>']
    g = {"A": (0.0, 0.0, 10.0), "B": (0.0, 500.0, 12.0), "C": (400.0, 300.0, 9.0),
         "N": (300.0, 100.0, 11.0)}                 # Gama (x north, y east), z

    def bearing(s_, t):
        return math.atan2(g[t][1] - g[s_][1], g[t][0] - g[s_][0]) / GON % 400.0

    obs = []
    for s_ in "AB":
        rows = [f'<direction to="{t}" val="{bearing(s_, t):.10f}"/>' for t in "ABCN" if t != s_]
        rows += [f'<distance to="{t}" val="{math.dist(g[s_][:2], g[t][:2]):.6f}"/>'
                 for t in "CN"]
        obs.append(f'<obs from="{s_}">' + "".join(rows) + "</obs>")
    obs.append("<height-differences>" + "".join(
        f'<dh from="{a_}" to="{b_}" val="{g[b_][2] - g[a_][2] + e:.4f}" stdev="1"/>'
        for a_, b_, e in (("A", "B", 0.001), ("B", "N", -0.001), ("A", "N", 0.0005),
                          ("C", "N", 0.0))) + "</height-differences>")
    body = _doc("ne", "left-handed", "".join(pts) + "".join(obs),
                po='distance-stdev="2.0" direction-stdev="5.0"')
    r = client.post(URL, content=body, headers=BOTH)
    assert r.status_code == 200, r.text
    js = client.post(URL, content=body, headers=XML).json()
    ns = "{http://www.gnu.org/software/gama/gama-local-adjustment}"
    coords = ElementTree.fromstring(r.content).find(f"{ns}coordinates")

    def listed(section: str) -> dict[str, list[str]]:
        return {el.find(f"{ns}id").text: [c.tag.replace(ns, "") for c in el
                                          if c.tag != f"{ns}id"]
                for el in coords.find(f"{ns}{section}")}

    assert listed("fixed") == {"A": ["x", "y", "z"], "B": ["x", "y"], "C": ["z"]}
    assert listed("adjusted") == {"B": ["z"], "C": ["x", "y"], "N": ["x", "y", "z"]}
    ellipses = coords.find(f"{ns}std-error-ellipses")
    assert sorted(e.find(f"{ns}id").text for e in ellipses) == ["C", "N"]
    flt = [float(f.text) for f in coords.find(f"{ns}cov-mat") if f.tag == f"{ns}flt"]
    n_orient = len(js["orientations"])
    assert len(flt) == 6 + n_orient
    by = {p["name"]: p for p in js["points"]}
    zb = next(el for el in coords.find(f"{ns}adjusted") if el.find(f"{ns}id").text == "B")
    assert float(zb.find(f"{ns}z").text) == pytest.approx(by["B"]["coordinates"][2], abs=1e-9)
    assert flt[0] == pytest.approx(by["B"]["covariance"][2][2] * 1e6, rel=1e-6)   # apriori


def _levelling_with_a_blunder(params: str = "", blunder: bool = True) -> bytes:
    dh = [("A", "B", 1.2, 0.25), ("B", "C", -0.7, 1.0), ("A", "C", 0.503, 1.0),
          ("C", "D", 2.1, 0.5), ("D", "A", -2.6, 0.5)]
    if blunder:
        dh.insert(2, ("B", "D", 1.4 + 1.5, 0.5))          # 1.5 m off at the start
    rows = "".join(f'<dh from="{a}" to="{b}" val="{v}" dist="{d}"/>' for a, b, v, d in dh)
    return ('<gama-local><network><parameters sigma-apr="2" ' + params + '/>'
            '<points-observations><point id="A" z="100" fix="z"/><point id="B" z="101.2" '
            'adj="z"/><point id="C" z="100.5" adj="z"/><point id="D" z="102.6" adj="z"/>'
            f'<height-differences>{rows}</height-differences></points-observations>'
            '</network></gama-local>').encode()


def test_tol_abs_drops_the_observation_and_adjusts_the_rest(client):
    """Gama's tol-abs (mm, default 1000 mm applied always): the height difference B→D 1.5 m
    off at the approximate heights is dropped and listed; the heights are those of the same
    document without it (independent request); tol-abs = 2000 mm keeps it."""
    from app.gama_xml.reader import read_gama

    spec, _ctx = read_gama(_levelling_with_a_blunder())
    assert spec["options"] == {"tolerance_absolute": 1.0,
                               "tolerance_angular_reference": pytest.approx(2e-4)}
    r = client.post(URL, content=_levelling_with_a_blunder(), headers=XML)
    assert r.status_code == 200, r.text
    doc = r.json()
    [ign] = doc["ignored_observations"]
    assert (ign["observation"], ign["type"], ign["points"], ign["reason"]) == \
        (2, "height_difference", ["B", "D"], "tolerance_absolute")
    assert ign["misclosure"] == pytest.approx(abs(2.9 - (102.6 - 101.2)), abs=1e-9)
    ref = client.post(URL, content=_levelling_with_a_blunder(blunder=False), headers=XML)
    assert ref.status_code == 200 and "ignored_observations" not in ref.json()
    got = {p["name"]: p["coordinates"] for p in doc["points"]}
    want = {p["name"]: p["coordinates"] for p in ref.json()["points"]}
    assert got.keys() == want.keys()
    for k in want:
        np.testing.assert_allclose(got[k], want[k], atol=1e-9)
    xml = client.post(URL, content=_levelling_with_a_blunder(),
                      headers={**XML, "Accept": "application/xml"})
    assert xml.status_code == 200 and xml.text.count("<height-diff>") == 5
    kept = client.post(URL, content=_levelling_with_a_blunder('tol-abs="2000"'), headers=XML)
    assert kept.status_code == 200 and "ignored_observations" not in kept.json()
    assert len(kept.json()["observations"]) == 6


def test_openapi_lists_the_xml_content_types(client):
    op = client.get("/openapi.json").json()["paths"][URL]["post"]
    body = op["requestBody"]["content"]
    assert "application/json" in body and body["application/xml"]["schema"]["type"] == "string"
    assert body["application/xml"]["example"].startswith("<?xml")
    ok = op["responses"]["200"]["content"]
    assert "application/json" in ok and ok["application/xml"]["schema"]["type"] == "string"
    r = client.post(URL, content=body["application/xml"]["example"].encode(), headers=XML)
    assert r.status_code == 200, r.text

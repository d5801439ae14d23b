"""Approximate coordinates computed from the observations (issue 19, part 5): each
construction (polar point, traverse, forward intersection, resection, arcs, levelling, zenith
angle with slope distance and instrument heights, local frame onto control) reproduces the
coordinates the exact observations were computed from; generated networks with dropped
coordinates adjust to the answer of the network with the given ones; unreachable points named."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from bench.network_generator import generate_network
from engine.errors import InvalidInput
from engine.network import adjust_network
from engine.network.approximate import ApproximationUnreachable, approximate_coordinates

GON = np.pi / 200.0


def _az(a, b) -> float:
    return float(np.mod(np.arctan2(b[0] - a[0], b[1] - a[1]), 2 * np.pi))


def _gon(rad: float) -> float:
    return float(np.mod(rad, 2 * np.pi) / GON)


TRUTH2 = {"A": (1000.0, 1000.0), "B": (1500.0, 1100.0), "C": (1300.0, 1600.0),
          "D": (800.0, 1500.0), "N": (1180.0, 1290.0), "M": (1650.0, 1450.0)}


def _points(truth: dict, known: set[str], fixed: set[str]) -> list[dict]:
    return [{"name": n, "coordinates": list(c) if n in known else None,
             "fixed": n in fixed} for n, c in truth.items()]


def _direction(truth, s, t, orientation=0.3) -> dict:
    return {"type": "direction", "station": s, "to": t,
            "value": _gon(_az(truth[s], truth[t]) - orientation)}


def _distance(truth, a, b, kind="distance") -> dict:
    d = np.subtract(truth[b], truth[a])
    value = np.hypot(d[0], d[1]) if kind == "distance" else np.linalg.norm(d)
    return {"type": kind, "from": a, "to": b, "value": float(value)}


def _computed(spec: dict) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in approximate_coordinates(spec)[1].items()}


def _request(points, observations, dimension=2) -> dict:
    return {"dimension": dimension, "angle_unit": "gon", "points": points,
            "observations": observations,
            "std_models": {"direction": {"a": 0.0005}, "distance": {"a": 0.002},
                           "angle": {"a": 0.0007}, "slope_distance": {"a": 0.002},
                           "zenith_angle": {"a": 0.001}, "height_difference": {"a": 0.001}}}


def test_polar_point_from_an_oriented_set():
    obs = [_direction(TRUTH2, "A", "B"), _direction(TRUTH2, "A", "N"),
           _distance(TRUTH2, "A", "N")]
    pts = [*_points(TRUTH2, {"A", "B"}, {"A", "B"})[:2], {"name": "N"}]
    got = _computed(_request(pts, obs))
    assert np.allclose(got["N"], TRUTH2["N"], atol=1e-8)


def test_traverse_of_angles_and_distances():
    """A → N → M → C: angles at each new station from its backsight, distances: repeated
    polar points (the orientation comes from the control line A → B)."""
    route = [("A", "B", "N"), ("N", "A", "M"), ("M", "N", "C")]
    obs = []
    for s, back, fore in route:
        obs.append({"type": "angle", "station": s, "from": back, "to": fore,
                    "value": _gon(_az(TRUTH2[s], TRUTH2[fore]) - _az(TRUTH2[s], TRUTH2[back]))})
        obs.append(_distance(TRUTH2, s, fore))
    pts = [{"name": n, "coordinates": list(TRUTH2[n]) if n in "AB" else None,
            "fixed": n in "AB"} for n in ("A", "B", "N", "M", "C")]
    got = _computed(_request(pts, obs))
    for n in ("N", "M", "C"):
        assert np.allclose(got[n], TRUTH2[n], atol=1e-7), n


def test_forward_intersection_and_resection():
    """N: directions from A and B only (sets oriented on each other); M: a set of its own
    to A, B, C (and nothing else)."""
    obs = [_direction(TRUTH2, "A", "B", 0.1), _direction(TRUTH2, "A", "N", 0.1),
           _direction(TRUTH2, "B", "A", 1.2), _direction(TRUTH2, "B", "N", 1.2),
           _direction(TRUTH2, "M", "A", 2.5), _direction(TRUTH2, "M", "B", 2.5),
           _direction(TRUTH2, "M", "C", 2.5)]
    pts = _points({k: TRUTH2[k] for k in ("A", "B", "C", "N", "M")}, {"A", "B", "C"},
                  {"A", "B", "C"})
    got = _computed(_request(pts, obs))
    assert np.allclose(got["N"], TRUTH2["N"], atol=1e-7)
    assert np.allclose(got["M"], TRUTH2["M"], atol=1e-7)


def test_arcs_only():
    """Trilateration: N from distances to A, B, C."""
    obs = [_distance(TRUTH2, k, "N") for k in ("A", "B", "C")]
    pts = _points({k: TRUTH2[k] for k in ("A", "B", "C", "N")}, {"A", "B", "C"},
                  {"A", "B", "C"})
    assert np.allclose(_computed(_request(pts, obs))["N"], TRUTH2["N"], atol=1e-7)


def test_control_not_observed_from_each_other_local_frame():
    """The stations with directions and distances see only new points: the network is built
    in a local frame and moved onto the two control points it reaches."""
    names = ["A", "N", "M", "C"]                 # A and C fixed, never sighted together
    obs = []
    for s, t in [("A", "N"), ("N", "A"), ("N", "M"), ("M", "N"), ("M", "C"), ("C", "M")]:
        obs += [_direction(TRUTH2, s, t, 0.7 * len(s + t)), _distance(TRUTH2, s, t)]
    pts = _points({k: TRUTH2[k] for k in names}, {"A", "C"}, {"A", "C"})
    got = _computed(_request(pts, obs))
    for n in ("N", "M"):
        assert np.allclose(got[n], TRUTH2[n], atol=1e-6), n


TRUTH3 = {"A": (0.0, 0.0, 100.0), "B": (400.0, 50.0, 110.0), "N": (150.0, 300.0, 125.0),
          "H": (520.0, 380.0, 95.0)}


def test_heights_by_zenith_and_slope_distance_with_instrument_heights():
    """N: direction, slope distance and zenith angle from A (instrument 1.5 m, target 1.8 m)
    give plan and height; H: only a levelled height difference from N with the plan given."""
    ih, th = 1.5, 1.8
    a, n = np.array(TRUTH3["A"]), np.array(TRUTH3["N"])
    up = np.array([0.0, 0.0, 1.0])
    d = (n + th * up) - (a + ih * up)
    obs = [_direction(TRUTH3, "A", "B"), _direction(TRUTH3, "A", "N"),
           {"type": "slope_distance", "from": "A", "to": "N", "value": float(np.linalg.norm(d)),
            "from_dh": ih, "to_dh": th},
           {"type": "zenith_angle", "from": "A", "to": "N",
            "value": _gon(np.arctan2(np.hypot(d[0], d[1]), d[2])), "from_dh": ih, "to_dh": th},
           {"type": "height_difference", "from": "N", "to": "H",
            "value": TRUTH3["H"][2] - TRUTH3["N"][2]}]
    pts = [{"name": "A", "coordinates": list(TRUTH3["A"]), "fixed": True},
           {"name": "B", "coordinates": list(TRUTH3["B"]), "fixed": True},
           {"name": "N"}, {"name": "H", "coordinates": [520.0, 380.0, None]}]
    got = _computed(_request(pts, obs, dimension=3))
    assert np.allclose(got["N"], TRUTH3["N"], atol=1e-7)
    assert np.allclose(got["H"], TRUTH3["H"], atol=1e-9)


def test_levelling_line_1d():
    h = {"BM": 100.0, "P1": 101.234, "P2": 99.871, "P3": 102.005}
    obs = [{"type": "height_difference", "from": a, "to": b, "value": h[b] - h[a]}
           for a, b in [("BM", "P1"), ("P2", "P1"), ("P2", "P3")]]
    pts = [{"name": "BM", "coordinates": [100.0], "fixed": True}] + [
        {"name": n} for n in ("P1", "P2", "P3")]
    got = _computed(_request(pts, obs, dimension=1))
    for n in ("P1", "P2", "P3"):
        assert got[n][0] == pytest.approx(h[n], abs=1e-9)


@pytest.mark.parametrize("dimension", [1, 2, 3])
def test_generated_network_without_approximate_coordinates(dimension):
    """Every free point's coordinates dropped (control points far apart: a local frame is
    needed in 2D/3D): the approximations are close to the truth and the adjustment converges to
    the answer of the network with the generator's approximate coordinates."""
    net = generate_network(40, dimension=dimension, layout="random", seed=2)
    given = adjust_network(copy.deepcopy(net.request))
    spec = copy.deepcopy(net.request)
    free = [i for i, p in enumerate(spec["points"]) if not p.get("fixed")]
    for i in free:
        del spec["points"][i]["coordinates"]
    _spec, computed = approximate_coordinates(spec)
    start = np.array([computed[spec["points"][i]["name"]] for i in free])
    assert np.abs(start - net.truth[free]).max() < 0.5          # spacing 400 m, σ mm
    got = adjust_network(spec)
    assert set(got.approximate) == {spec["points"][i]["name"] for i in free}
    # the std models' centring part b/d takes d from the approximate coordinates, so the
    # weights (and with them the estimate) differ at the order of the start's error / d
    tol = 1e-3 * float(given.std.max())
    assert np.abs(got.coordinates - given.coordinates).max() < tol
    assert got.variance_factor.estimate == pytest.approx(given.variance_factor.estimate,
                                                         rel=1e-3)


def test_unreachable_points_are_named():
    obs = [_direction(TRUTH2, "A", "B"), _direction(TRUTH2, "A", "N"),
           _distance(TRUTH2, "A", "N"), _distance(TRUTH2, "B", "M")]
    pts = _points(TRUTH2, {"A", "B", "C", "D"}, {"A", "B", "C", "D"})
    with pytest.raises(ApproximationUnreachable) as e:
        approximate_coordinates(_request(pts, obs))
    assert e.value.extra["points"] == ["M"]
    assert e.value.code == "approximate_coordinates_unreachable"


def test_a_fixed_coordinate_without_value_is_refused():
    pts = [{"name": "A", "coordinates": [1.0, None], "fixed": True}, {"name": "B"}]
    with pytest.raises(InvalidInput) as e:
        approximate_coordinates(_request(pts, [_distance(TRUTH2, "A", "B")]))
    assert e.value.path == ("points", 0, "coordinates", 1)


def test_api_reports_computed_start_values_and_unreachable_points(client):
    obs = [_direction(TRUTH2, "A", "B"), _direction(TRUTH2, "A", "N"),
           _direction(TRUTH2, "B", "A"), _direction(TRUTH2, "B", "N"),
           _distance(TRUTH2, "A", "N"), _distance(TRUTH2, "B", "N")]
    pts = _points({k: TRUTH2[k] for k in ("A", "B", "N")}, {"A", "B"}, {"A", "B"})
    r = client.post("/v1/adjust/network", json=_request(pts, obs))
    assert r.status_code == 200, r.text
    by_name = {p["name"]: p for p in r.json()["points"]}
    assert by_name["A"]["approximate"] == "given"
    assert by_name["N"]["approximate"] == "computed"
    assert np.allclose(by_name["N"]["approximate_coordinates"], TRUTH2["N"], atol=1e-6)
    assert np.allclose(by_name["N"]["coordinates"], TRUTH2["N"], atol=1e-6)
    r = client.post("/v1/adjust/network", json=_request([*pts, {"name": "Q"}], [
        *obs, {"type": "distance", "from": "A", "to": "Q", "value": 100.0}]))
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["code"] == "approximate_coordinates_unreachable"
    assert body["points"] == ["Q"] and "'Q'" in body["detail"]


def test_angles_only_between_control_that_is_not_intervisible():
    """Triangles A-N-M and N-M-C of angles only: A and C (fixed) never sight each other, no
    distance gives the scale; the local frame of a point pair is moved onto A and C by the
    similarity with scale."""
    def angle(s, b, f):
        return {"type": "angle", "station": s, "from": b, "to": f,
                "value": _gon(_az(TRUTH2[s], TRUTH2[f]) - _az(TRUTH2[s], TRUTH2[b]))}

    obs = [angle("A", "N", "M"), angle("N", "M", "A"), angle("M", "A", "N"),
           angle("N", "C", "M"), angle("M", "N", "C"), angle("C", "M", "N")]
    pts = _points({k: TRUTH2[k] for k in ("A", "N", "M", "C")}, {"A", "C"}, {"A", "C"})
    got = _computed(_request(pts, obs))
    for n in ("N", "M"):
        assert np.allclose(got[n], TRUTH2[n], atol=1e-6), n


def test_data_snooping_with_computed_coordinates(client):
    """A removed observation's std from its std model needs the (computed) coordinates."""
    net = generate_network(30, dimension=2, seed=4)
    spec = copy.deepcopy(net.request)
    k = next(i for i, o in enumerate(spec["observations"]) if o["type"] == "distance")
    spec["observations"][k]["value"] += 0.25                 # 125 σ
    for p in spec["points"]:
        if not p.get("fixed"):
            p["coordinates"] = None
    spec["options"] = {"outliers": "snooping"}
    r = client.post("/v1/adjust/network", json=spec)
    assert r.status_code == 200, r.text
    removed = [o for o in r.json()["observations"] if o.get("removed")]
    assert [o["observed"] for o in removed] == [spec["observations"][k]["value"]]
    assert removed[0]["std"] == pytest.approx(0.002 + 2e-6 * removed[0]["observed"], rel=1e-9)
    kinds = {p["approximate"] for p in r.json()["points"] if not p["fixed"]}
    assert kinds == {"computed"}


def test_azimuth_to_a_new_point_and_an_angle_there():
    """N: an azimuth from A and N's own set to A and B, nothing else (no distance): the azimuth
    orients N's set (N sees A at az + π), B's reading gives the ray B → N; intersection.
    The computed point is the truth and the adjustment (no redundancy) stays there."""
    obs = [{"type": "azimuth", "from": "A", "to": "N",
            "value": _gon(_az(TRUTH2["A"], TRUTH2["N"]))},
           _direction(TRUTH2, "N", "A", 1.9), _direction(TRUTH2, "N", "B", 1.9)]
    for o in obs:
        o["std"] = 0.0005
    pts = [*_points(TRUTH2, {"A", "B"}, {"A", "B"})[:2], {"name": "N"}]
    spec = _request(pts, obs)
    got = _computed(spec)
    assert np.allclose(got["N"], TRUTH2["N"], atol=1e-7)
    res = adjust_network(approximate_coordinates(spec)[0])
    n = list(res.point_names).index("N")
    assert np.allclose(res.coordinates[n], TRUTH2["N"], atol=1e-7)

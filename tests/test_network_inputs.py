"""The typed inputs of the network engine (engine/network/inputs.py): the one dict →
``NetworkInput`` converter (columns per observation type, request units, the request's error
paths), ``NetworkInput.subset`` against converting the smaller request, and the adjustment of
the typed input against the adjustment of the plain request."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from engine.errors import InvalidCovariance, InvalidInput
from engine.network.adjust import adjust_network
from engine.network.inputs import DatumChoice, DatumPoint, NetworkInput, RelativePair
from engine.network.problem import NetworkProblem
from engine.network.request_input import network_input
from schemas.network import (
    FREE_NETWORK_EXAMPLE,
    GNSS_EXAMPLE,
    LEVELLING_EXAMPLE,
    QUADRILATERAL_EXAMPLE,
    NetworkRequest,
)

GON = np.pi / 200.0

NET = {
    "dimension": 2, "angle_unit": "gon",
    "points": [{"name": "A", "coordinates": [0.0, 0.0], "fixed": True},
               {"name": "B", "coordinates": [100.0, 0.0], "fixed": ["y"]},
               {"name": "C", "coordinates": [100.0, 100.0]},
               {"name": "D", "coordinates": [0.0, 100.0]}],
    "observations": [
        {"type": "direction", "station": "A", "to": "B", "value": 0.0, "std": 0.001},
        {"type": "distance", "from": "A", "to": "C", "value": 141.43},
        {"type": "direction", "station": "A", "to": "D", "value": 100.001, "std": 0.001},
        {"type": "direction", "station": "C", "to": "D", "value": 300.0, "set": "C2",
         "std": 0.001},
        {"type": "distance", "from": "B", "to": "C", "value": 99.99, "std": 0.002},
        {"type": "direction", "station": "C", "to": "B", "value": 0.002, "set": "C2",
         "std": 0.001},
        {"type": "distance", "from": "C", "to": "D", "value": 100.01},
        {"type": "distance", "from": "D", "to": "A", "value": 100.0},
        {"type": "angle", "station": "B", "from": "A", "to": "D", "value": 50.0,
         "std": 0.002},
        {"type": "distance", "from": "B", "to": "D", "value": 141.42}],
    "correlated": [{"observations": [6, 7], "covariance": [[4e-6, 1e-6], [1e-6, 4e-6]]}],
    "std_models": {"distance": {"a": 0.001, "b": 2e-6}},
    "relative": [["C", "D"]],
}


def test_the_converter_gathers_the_observations_per_type_in_request_units():
    inp = network_input(NET)
    assert inp.dimension == 2 and inp.angle_unit == "gon"
    assert inp.points.names == ("A", "B", "C", "D")
    assert inp.points.fixed.tolist() == [[True, True], [False, True], [False, False],
                                         [False, False]]
    assert inp.observation_type == tuple(o["type"] for o in NET["observations"])
    by_type = {o.type: o for o in inp.observations}
    assert [o.type for o in inp.observations] == ["direction", "distance", "angle"]
    d = by_type["direction"]
    assert d.observation.tolist() == [0, 2, 3, 5]
    assert d.points.tolist() == [[0, 1], [0, 3], [2, 3], [2, 1]]
    assert d.value[:, 0].tolist() == [0.0, 100.001, 300.0, 0.002]       # gon, as sent
    # sets in order of first appearance: station A (its own name), then "C2" at C
    assert inp.set_names == ("A", "C2") and d.set.tolist() == [0, 0, 1, 1]
    assert inp.set_station.tolist() == [0, 2]
    s = by_type["distance"]
    assert s.observation.tolist() == [1, 4, 6, 7, 9]
    assert np.isnan(s.std[[0, 2, 3, 4]]).all() and s.std[1] == 0.002
    assert by_type["angle"].points.tolist() == [[1, 0, 3]]
    assert inp.correlated[0].observations.tolist() == [6, 7]
    assert inp.std_models["distance"].a == 0.001 and inp.std_models["distance"].b == 2e-6
    assert inp.relative == (RelativePair(from_="C", to="D"),) and inp.solver == "auto"
    assert inp.datum is None
    assert network_input(inp) is inp


@pytest.mark.parametrize(("edit", "error", "path"), [
    (lambda s: s["observations"][4].update(to="E"), InvalidInput, ("observations", 4, "to")),
    (lambda s: s["observations"][5].update(set="C2", station="B", to="D"), InvalidInput,
     ("observations", 5, "set")),
    (lambda s: s["std_models"].update(distance={"a": -1.0}), InvalidInput,
     ("std_models", "distance")),
    (lambda s: s["std_models"].pop("distance"), InvalidInput, ("observations", 1, "std")),
    (lambda s: s["correlated"][0].update(covariance=[[4e-6, 1e-6], [2e-6, 4e-6]]),
     InvalidCovariance, ("correlated", 0, "covariance")),
    (lambda s: s["correlated"][0].update(observations=[6, 10]), InvalidInput,
     ("correlated", 0, "observations", 1)),
    (lambda s: s["observations"][8].update(std=-0.002), InvalidCovariance,
     ("observations", 8, "std")),
    (lambda s: s["observations"][2].update(value="north"), InvalidInput,
     ("observations", 2, "value")),
    (lambda s: s["points"][2].update(coordinates=[1.0]), InvalidInput,
     ("points", 2, "coordinates")),
])
def test_the_converter_names_the_request_field(edit, error, path):
    spec = copy.deepcopy(NET)
    edit(spec)
    with pytest.raises(error) as exc:
        network_input(spec)
    assert type(exc.value) is error and tuple(exc.value.path) == path


def _plain(a) -> list | None:
    """An array as a list, NaN as the string "nan" (so that lists of NaNs compare equal)."""
    if a is None:
        return None
    a = np.asarray(a)
    return np.where(np.isnan(a), "nan", a.astype(str)).tolist() if a.dtype.kind == "f" \
        else a.tolist()


def _fields(inp: NetworkInput) -> dict:
    out = {"type": inp.observation_type, "sets": inp.set_names,
           "station": inp.set_station.tolist(),
           "correlated": [(g.observations.tolist(), g.covariance.tolist())
                          for g in inp.correlated]}
    for o in inp.observations:
        out[o.type] = {f: _plain(getattr(o, f))
                       for f in ("observation", "points", "value", "std", "covariance", "set",
                                 "distance", "from_dh", "to_dh")}
    out["order"] = [o.type for o in inp.observations]
    return out


@pytest.mark.parametrize("keep", [
    [1, 2, 3, 4, 5, 6, 7, 8, 9],      # the first direction (set A's first) dropped
    [1, 3, 4, 5, 8, 9],               # set A gone, the correlated pair gone whole
    [2, 3, 4, 6, 7, 8],               # distances first seen later: the type order changes
    [0, 1, 2, 3, 4, 5, 7, 8, 9],      # one of the correlated pair: its row and column kept
])
def test_the_subset_is_the_converted_smaller_request(keep):
    sub = copy.deepcopy(NET)
    sub["observations"] = [NET["observations"][k] for k in keep]
    C = np.array(NET["correlated"][0]["covariance"])
    members = [i for i, k in enumerate([6, 7]) if k in keep]
    sub["correlated"] = ([{"observations": [keep.index([6, 7][i]) for i in members],
                           "covariance": C[np.ix_(members, members)].tolist()}]
                         if members else [])
    assert _fields(network_input(NET).subset(np.array(keep))) == _fields(network_input(sub))


def test_the_typed_input_adjusts_as_the_plain_request():
    spec = {**copy.deepcopy(QUADRILATERAL_EXAMPLE), "relative": [["C", "D"]]}
    plain = adjust_network(copy.deepcopy(spec))
    typed = adjust_network(network_input(spec))
    assert np.array_equal(plain.coordinates, typed.coordinates)
    assert plain.variance_factor.redundancy == typed.variance_factor.redundancy
    assert plain.variance_factor.omega == typed.variance_factor.omega
    assert plain.relative_pairs == typed.relative_pairs == [("C", "D")]
    keep = np.delete(np.arange(len(spec["observations"])), 3)      # a re-adjustment
    a = NetworkProblem(copy.deepcopy(spec)).estimate(keep)
    b = NetworkProblem(network_input(spec)).estimate(keep)
    assert np.array_equal(a.coordinates, b.coordinates)
    assert a.variance_factor.redundancy == b.variance_factor.redundancy \
        == plain.variance_factor.redundancy - 1


def _typed(inp: NetworkInput) -> dict:
    """Every field of a NetworkInput (arrays as lists)."""
    return {**_fields(inp), "dimension": inp.dimension, "unit": inp.angle_unit,
            "names": inp.points.names, "coordinates": _plain(inp.points.coordinates),
            "fixed": inp.points.fixed.tolist(), "std_models": dict(inp.std_models),
            "datum": inp.datum, "relative": inp.relative, "solver": inp.solver,
            "confidence": inp.confidence}


@pytest.mark.parametrize("spec", [
    NET, {**NET, "datum": {"points": ["C", {"point": "D", "axes": ["x"]}]}},
    QUADRILATERAL_EXAMPLE, FREE_NETWORK_EXAMPLE, GNSS_EXAMPLE, LEVELLING_EXAMPLE,
    {**LEVELLING_EXAMPLE, "points": [{**p, "coordinates": None} if not p.get("fixed") else p
                                     for p in LEVELLING_EXAMPLE["points"]]}])
def test_the_request_objects_convert_as_their_plain_data(spec):
    """The converter reads the request model's objects (``from_`` for ``from``) as it reads
    the same request as plain data (the HTTP road takes no dict)."""
    req = NetworkRequest.model_validate(spec)
    assert _typed(network_input(req)) == _typed(network_input(req.model_dump(by_alias=True)))


def test_datum_and_relative_are_typed_and_checked_with_their_paths():
    inp = network_input({**NET, "datum": {"points": ["C", {"point": "D", "axes": ["x"]}]}})
    assert inp.datum == DatumChoice(points=(DatumPoint("C"),
                                            DatumPoint("D", ("x",), as_object=True)))
    assert network_input({**NET, "datum": {"points": None}}).datum is None
    free = copy.deepcopy(FREE_NETWORK_EXAMPLE)
    for datum, path in [({"points": ["Q"]}, ("datum", "points", 0)),
                        ({"points": [{"point": "Q", "axes": ["x"]}]},
                         ("datum", "points", 0, "point")),
                        ({"points": ["P1", "P1"]}, ("datum", "points")),
                        ({"points": [{"point": "P1", "axes": ["x", "x"]}]},
                         ("datum", "points", 0, "axes", 1))]:
        with pytest.raises(InvalidInput) as e:
            adjust_network({**free, "datum": datum})
        assert e.value.path == path, datum
    for relative, path in [([["C", "Q"]], ("relative", 0, 1)), ([["C", "C"]], ("relative", 0, 1)),
                           ([["C", "D", "A"]], ("relative", 0))]:
        with pytest.raises(InvalidInput) as e:
            adjust_network({**NET, "relative": relative})
        assert e.value.path == path, relative


def test_missing_coordinates_are_nan_and_a_fixed_one_is_refused_first():
    spec = copy.deepcopy(NET)
    spec["points"][2]["coordinates"] = None
    spec["points"][3]["coordinates"] = [None, 100.0]
    inp = network_input(spec)
    assert inp.missing and inp.points.missing.tolist() == [[False, False], [False, False],
                                                           [True, True], [True, False]]
    assert inp.points.coordinates[3, 1] == 100.0
    spec["points"][1]["coordinates"] = [100.0, None]          # B's y is fixed
    spec["angle_unit"] = "grad"                               # named after the fixed one
    with pytest.raises(InvalidInput) as e:
        network_input(spec)
    assert e.value.path == ("points", 1, "coordinates", 1)


def test_the_http_road_takes_no_dict(monkeypatch):
    """POST /v1/adjust/network (with the request edits and a strategy) and /v1/design/network
    hand the request objects to the engine: ``NetworkRequest.spec`` (the dict dump) is never
    called; the answer is the library's answer to the plain request."""
    from fastapi.testclient import TestClient

    from app.main import app
    from schemas.design_network import QUADRILATERAL_DESIGN_EXAMPLE

    def refuse(self):
        raise AssertionError("the request was dumped to a dict")

    monkeypatch.setattr(NetworkRequest, "spec", refuse)
    client = TestClient(app)
    body = copy.deepcopy(QUADRILATERAL_EXAMPLE)
    body["observations"].insert(1, {"type": "distance", "from": "A", "to": "Z", "value": 1.0,
                                    "std": 0.01})
    body["options"] = {"ignore_undeclared_points": True, "tolerance_absolute": 1.0,
                       "outliers": "snooping"}
    r = client.post("/v1/adjust/network", json=body)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert [(i["observation"], i["points"]) for i in doc["ignored_observations"]] == [(1, ["Z"])]
    plain = adjust_network(copy.deepcopy(QUADRILATERAL_EXAMPLE))
    assert doc["outliers"]["removed"] == []
    np.testing.assert_array_equal([p["coordinates"] for p in doc["points"]], plain.coordinates)
    r = client.post("/v1/design/network", json=QUADRILATERAL_DESIGN_EXAMPLE)
    assert r.status_code == 200, r.text


@pytest.mark.parametrize(("coordinates", "path"), [
    (None, ("points", 2, "coordinates")), ([None, None], ("points", 2, "coordinates", 0)),
    ([None, 5.0], ("points", 2, "coordinates", 0))])
def test_design_mode_needs_every_coordinate_named_as_the_converter_names_it(coordinates, path):
    """Design mode computes no approximate coordinates: a point without them is refused
    with the path the converter gives an omitted (none) or null (the component) coordinate."""
    from engine.network.design import design_network

    spec = copy.deepcopy(NET)
    spec["points"][2]["coordinates"] = coordinates
    with pytest.raises(InvalidInput) as e:
        design_network(spec)
    assert e.value.path == path

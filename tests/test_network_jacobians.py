"""Jacobian rows of every network observation type against central finite differences of the
predicted values (1D, 2D, 3D; orientation unknowns; fixed points drop their columns)."""

from __future__ import annotations

import numpy as np
import pytest

from engine.network.equations import wrap
from engine.network.parser import parse

RNG = np.random.default_rng(7)


def _points(dim, n, fixed=()):
    X = RNG.uniform(-50, 50, (n, dim))
    if dim == 3:
        X[:, 2] = RNG.uniform(-5, 5, n)
    return [{"name": f"P{i}", "coordinates": X[i].tolist(), "fixed": i in fixed}
            for i in range(n)]


def _spec(dim, observations, fixed=()):
    return {"dimension": dim, "angle_unit": "rad", "points": _points(dim, 4, fixed),
            "observations": observations}


def _scalar(kind, **roles):
    return {"type": kind, "value": 0.3, "std": 0.01, **roles}


OBS = {
    1: [_scalar("height_difference", **{"from": "P0", "to": "P1"}),
        _scalar("height_difference", **{"from": "P2", "to": "P3"}),
        {"type": "coordinates", "point": "P2", "value": [0.1], "std": [0.01]}],
    2: [_scalar("distance", **{"from": "P0", "to": "P1"}),
        _scalar("direction", station="P1", to="P2"),
        _scalar("direction", station="P1", to="P3"),
        {**_scalar("direction", station="P2", to="P0"), "set": "second"},
        _scalar("angle", station="P3", **{"from": "P0", "to": "P2"}),
        {"type": "coordinates", "point": "P3", "value": [0.0, 0.0], "std": [0.01, 0.01]},
        _scalar("azimuth", **{"from": "P2", "to": "P3"}),
        {"type": "coordinates", "points": ["P1", "P2"], "value": [0.0, 0.0, 1.0, 1.0],
         "std": [0.01] * 4}],
    3: [_scalar("height_difference", **{"from": "P0", "to": "P1"}),
        _scalar("distance", **{"from": "P0", "to": "P2"}),
        _scalar("slope_distance", **{"from": "P1", "to": "P3"}),
        _scalar("direction", station="P1", to="P2"),
        _scalar("direction", station="P3", to="P0"),
        _scalar("angle", station="P2", **{"from": "P0", "to": "P3"}),
        _scalar("zenith_angle", **{"from": "P3", "to": "P1"}),
        {"type": "coordinates", "point": "P2", "value": [0, 0, 0], "std": [0.01] * 3},
        {"type": "gnss_baseline", "from": "P1", "to": "P0", "value": [1, 2, 3],
         "covariance": np.diag([1e-4, 2e-4, 3e-4]).tolist()},
        # instrument and target heights (issue 19)
        {**_scalar("slope_distance", **{"from": "P0", "to": "P2"}), "from_dh": 1.6,
         "to_dh": 1.3},
        {**_scalar("zenith_angle", **{"from": "P2", "to": "P1"}), "from_dh": 1.5,
         "to_dh": 2.1},
        {**_scalar("height_difference", **{"from": "P3", "to": "P2"}), "from_dh": 1.4},
        _scalar("azimuth", **{"from": "P0", "to": "P3"})],
}


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("fixed", [(), (0,)])
def test_jacobian_matches_central_differences(dim, fixed):
    model = parse(_spec(dim, OBS[dim], fixed))
    x = model.start() + RNG.normal(0, 0.5, model.n_params)
    _, J = model.evaluate(x)
    J = J.toarray()
    assert J.shape == (model.n_rows, model.n_params)
    num = np.zeros_like(J)
    for j in range(model.n_params):
        h = 1e-5 * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        d = model.evaluate(xp, jacobian=False)[0] - model.evaluate(xm, jacobian=False)[0]
        d[model.row_angular] = wrap(d[model.row_angular])
        num[:, j] = d / (2 * h)
    scale = np.abs(num).max(axis=1, keepdims=True)
    assert np.all(np.abs(J - num) <= 1e-7 * scale + 1e-12)
    # every type has a non-zero row, orientation columns carry −1 for their directions
    assert np.all(np.abs(J).sum(axis=1) > 0)
    n_sets = len(model.set_names)
    if n_sets:
        O = J[:, model.n_point_params:]
        assert set(np.unique(O)) <= {-1.0, 0.0}
        assert np.all((O == -1).sum(axis=1) <= 1)


def test_predicted_values_by_hand_2d():
    """Distance, azimuth (clockwise from north) and angle of a right triangle."""
    spec = {"dimension": 2, "angle_unit": "gon",
            "points": [{"name": "A", "coordinates": [0, 0]},
                       {"name": "B", "coordinates": [3, 4]},
                       {"name": "C", "coordinates": [4, -3]}],
            "observations": [
                {"type": "distance", "from": "A", "to": "B", "value": 5, "std": 1},
                {"type": "direction", "station": "A", "to": "C", "value": 0, "std": 1},
                {"type": "angle", "station": "A", "from": "B", "to": "C", "value": 0,
                 "std": 1}]}
    model = parse(spec)
    x = model.start()
    x[model.n_point_params:] = 0.0
    f, _ = model.evaluate(x)
    assert f[0] == pytest.approx(5.0, abs=1e-14)
    assert f[1] == pytest.approx(np.arctan2(4, -3), abs=1e-14)         # azimuth of (4, −3)
    assert f[2] == pytest.approx(np.pi / 2, abs=1e-14)                 # B → C clockwise 90°


def test_predicted_values_by_hand_3d():
    spec = {"dimension": 3, "angle_unit": "deg",
            "points": [{"name": "A", "coordinates": [0, 0, 0]},
                       {"name": "B", "coordinates": [3, 4, 12]}],
            "observations": [
                {"type": "slope_distance", "from": "A", "to": "B", "value": 13, "std": 1},
                {"type": "zenith_angle", "from": "A", "to": "B", "value": 0, "std": 1},
                {"type": "height_difference", "from": "A", "to": "B", "value": 0, "std": 1},
                {"type": "distance", "from": "A", "to": "B", "value": 0, "std": 1}]}
    f, _ = parse(spec).evaluate(parse(spec).start())
    np.testing.assert_allclose(f, [13.0, np.arctan2(5, 12), 12.0, 5.0], atol=1e-14)


def test_instrument_and_target_heights_by_hand():
    """The line from A + 1.5 up to B + 2.0 up: Δ = (3, 4, 12.5)."""
    spec = {"dimension": 3, "angle_unit": "rad",
            "points": [{"name": "A", "coordinates": [0, 0, 0]},
                       {"name": "B", "coordinates": [3, 4, 12]}],
            "observations": [
                {"type": t, "from": "A", "to": "B", "value": 0, "std": 1, "from_dh": 1.5,
                 "to_dh": 2.0} for t in ("slope_distance", "zenith_angle",
                                         "height_difference")]}
    f, _ = parse(spec).evaluate(parse(spec).start())
    np.testing.assert_allclose(f, [np.sqrt(25 + 12.5 ** 2), np.arctan2(5, 12.5), 12.5],
                               atol=1e-14)

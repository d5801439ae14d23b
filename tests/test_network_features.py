"""Issue 19: networks as they come from the field — partially fixed points with per-axis
datum membership, instrument and target heights, azimuths, correlated observations and what
surveyors read. Each feature on small networks generated here (true coordinates, simulated
observations) and checked against the independent dense reference of
``tests/network_reference.py`` (``compare``) and against closed forms where there are."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from engine.errors import EngineError, InvalidInput
from engine.network import adjust_network
from tests.network_reference import Reference, azimuth
from tests.test_network_crosscheck import compare

RNG = np.random.default_rng(19)
TRUE3 = {"A": [0.0, 0.0, 100.0], "B": [420.0, 35.0, 112.5], "C": [380.0, 410.0, 95.2],
         "D": [-30.0, 350.0, 104.8], "E": [190.0, 180.0, 101.1]}


def _plan_and_levelling(fixed: dict, sd=0.003, sh=0.002, sr=1e-5, seed=1) -> dict:
    """3D: distances and directions between every pair, height differences along a loop."""
    rng = np.random.default_rng(seed)
    X = {n: np.array(c) for n, c in TRUE3.items()}
    obs = []
    for a, b in itertools.combinations(X, 2):
        D = X[b] - X[a]
        obs.append({"type": "distance", "from": a, "to": b, "std": sd,
                    "value": float(np.hypot(D[0], D[1]) + rng.normal(0, sd))})
    for a, b in itertools.permutations(X, 2):
        obs.append({"type": "direction", "station": a, "to": b, "std": sr,
                    "value": float(np.mod(azimuth(X[b] - X[a]) + 0.3 + rng.normal(0, sr),
                                          2 * np.pi))})
    for a, b in [("A", "B"), ("B", "C"), ("C", "D"), ("D", "A"), ("A", "E"), ("E", "C")]:
        obs.append({"type": "height_difference", "from": a, "to": b, "std": sh,
                    "value": float(X[b][2] - X[a][2] + rng.normal(0, sh))})
    pts = [{"name": n, "coordinates": (np.array(c) + np.where(
        [fixed.get(n) is True or a in (fixed.get(n) or []) for a in "xyz"], 0.0,
        rng.normal(0, 0.05, 3))).tolist(), "fixed": fixed.get(n, False)}
        for n, c in TRUE3.items()]
    return {"dimension": 3, "points": pts, "observations": obs}


# -- 1. partially fixed points -----------------------------------------------------------------
@pytest.mark.parametrize("solver", ["dense", "sparse"])
def test_known_heights_with_free_plan_leave_the_plan_datum(solver):
    """Every height known (`fixed: ["z"]`), the plan free: the datum defect is that of the
    plan alone (translations x, y and the rotation about z; the distances give the scale)."""
    spec = {**_plan_and_levelling({n: ["z"] for n in TRUE3}), "solver": solver}
    res = adjust_network(spec)
    assert sorted(res.gauge.freedoms) == ["rotation about z", "translation x", "translation y"]
    assert not any(n.endswith(".z") for n in res.parameter_names)
    np.testing.assert_array_equal(res.coordinates[:, 2], [c[2] for c in TRUE3.values()])
    np.testing.assert_array_equal(res.std[:, 2], 0.0)
    assert compare(spec) == "adjusted"


@pytest.mark.parametrize("solver", ["dense", "sparse"])
def test_known_plan_with_free_heights_is_the_levelling_adjustment(solver):
    """Plan positions known (`fixed: ["x", "y"]`), A's height known too: the heights are
    those of the 1D levelling adjustment of the same height differences (the plan
    observations carry no height information), by the independent reference in 1D."""
    fixed = {n: ["x", "y"] for n in TRUE3}
    fixed["A"] = True
    spec = {**_plan_and_levelling(fixed), "solver": solver}
    res = adjust_network(spec)
    assert res.gauge is None
    lev = {"dimension": 1, "points": [{"name": p["name"], "coordinates": [p["coordinates"][2]],
                                       "fixed": p["name"] == "A"} for p in spec["points"]],
           "observations": [o for o in spec["observations"]
                            if o["type"] == "height_difference"]}
    ref = Reference(lev).adjust()
    np.testing.assert_allclose(res.coordinates[:, 2], ref["coordinates"][:, 0], atol=1e-9)
    np.testing.assert_allclose(res.covariance[:, 2, 2], ref["covariance"][:, 0, 0],
                               rtol=1e-8, atol=1e-14)
    np.testing.assert_array_equal(res.coordinates[:, :2], [c[:2] for c in TRUE3.values()])
    assert compare(spec) == "adjusted"


def test_datum_on_some_axes_of_some_points():
    """A free 3D network with a datum on the plan of A, C, E and the height of B only:
    the minimum-norm condition on exactly those coordinates (the reference's W)."""
    spec = _plan_and_levelling({})
    spec["datum"] = {"points": [{"point": "A", "axes": ["x", "y"]}, {"point": "C",
                                                                     "axes": ["x", "y"]},
                                {"point": "E", "axes": ["x", "y"]},
                                {"point": "B", "axes": ["z"]}]}
    res = adjust_network(spec)
    assert sorted(res.gauge.freedoms) == ["rotation about z", "translation x", "translation y",
                                          "translation z"]
    assert compare(spec) == "adjusted"
    approx = np.array([p["coordinates"] for p in spec["points"]])
    assert res.coordinates[1, 2] == pytest.approx(approx[1, 2], abs=1e-9)   # B's height
    d = res.coordinates[[0, 2, 4], :2] - approx[[0, 2, 4], :2]
    np.testing.assert_allclose(d.sum(axis=0), 0.0, atol=1e-8)              # plan translation


def test_a_fixed_axis_cannot_be_a_datum_axis_and_axes_are_checked():
    spec = _plan_and_levelling({"A": ["z"]})
    spec["datum"] = {"points": [{"point": "A", "axes": ["z"]}]}
    with pytest.raises(InvalidInput, match="fixed axis") as info:
        adjust_network(spec)
    assert info.value.path == ("datum", "points", 0, "axes")
    spec = _plan_and_levelling({"A": ["w"]})
    with pytest.raises(InvalidInput, match="unknown axis") as info:
        adjust_network(spec)
    assert info.value.path == ("points", 0, "fixed", 0)


# -- 2. instrument and target heights ----------------------------------------------------------
def _station_heights(with_dh: bool, solver: str = "dense") -> dict:
    """3D: A fixed, B, C, D free; slope distances, zenith angles and height differences
    between instruments and targets above the marks (one height h_p per point, used as
    instrument and target). ``with_dh`` False: the same network of the raised marks
    X_p + h_p·up with the observations reduced to them — the same adjustment, shifted."""
    h = {"A": 1.55, "B": 1.62, "C": 1.48, "D": 2.05}
    X = {n: np.array(TRUE3[n]) for n in h}
    rng = np.random.default_rng(5)
    obs = []
    for a, b in itertools.permutations(h, 2):
        D = X[b] + h[b] * np.eye(3)[2] - X[a] - h[a] * np.eye(3)[2]
        vals = {"slope_distance": (np.linalg.norm(D), 0.002),
                "zenith_angle": (np.arccos(D[2] / np.linalg.norm(D)), 1.5e-5),
                "height_difference": (D[2], 0.003)}
        for kind, (v, sd) in vals.items():
            o = {"type": kind, "from": a, "to": b, "std": sd, "value": float(v + rng.normal(0, sd))}
            if with_dh:
                o.update(from_dh=h[a], to_dh=h[b])
            obs.append(o)
    for a, b in itertools.permutations(h, 2):
        obs.append({"type": "direction", "station": a, "to": b, "std": 1e-5,
                    "value": float(np.mod(azimuth(X[b] - X[a]) + rng.normal(0, 1e-5),
                                          2 * np.pi))})
    lift = {n: 0.0 if with_dh else h[n] for n in h}
    pts = [{"name": n, "fixed": n == "A", "coordinates": (X[n] + [0, 0, lift[n]] + (
        0 if n == "A" else rng.normal(0, 0.05, 3))).tolist()} for n in h]
    return {"dimension": 3, "points": pts, "observations": obs, "solver": solver}


@pytest.mark.parametrize("solver", ["dense", "sparse"])
def test_instrument_and_target_heights_are_the_network_of_the_raised_marks(solver):
    """Reducing the observations to the marks by hand: with one height per point the
    adjustment with from_dh / to_dh is the adjustment of the raised marks, moved down by
    the heights — same σ̂0², covariances and redundancy numbers."""
    res = adjust_network(_station_heights(True, solver))
    raised = adjust_network(_station_heights(False, solver))
    h = np.array([1.55, 1.62, 1.48, 2.05])
    np.testing.assert_allclose(res.coordinates[:, 2], raised.coordinates[:, 2] - h, atol=1e-6)
    np.testing.assert_allclose(res.coordinates[:, :2], raised.coordinates[:, :2], atol=1e-6)
    assert res.variance_factor.estimate == pytest.approx(raised.variance_factor.estimate,
                                                         rel=1e-6)
    np.testing.assert_allclose(res.covariance, raised.covariance, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(res.diagnostics.redundancy, raised.diagnostics.redundancy,
                               atol=1e-6)
    assert compare(_station_heights(True, solver)) == "adjusted"


def test_heights_only_on_the_types_that_take_them():
    spec = _plan_and_levelling({"A": True})
    spec["observations"][0]["to_dh"] = 1.5                # a horizontal distance
    with pytest.raises(InvalidInput, match="to_dh") as info:
        adjust_network(spec)
    assert info.value.path == ("observations", 0, "to_dh")


# -- 3. azimuths -------------------------------------------------------------------------------
def test_polar_point_from_an_azimuth_and_a_distance_in_closed_form():
    """A fixed, B from an azimuth t (gon, clockwise from north) and a distance s: no
    redundancy, B = A + s (sin t, cos t); σ of B across the line = s σ_t, along = σ_s."""
    t, s = 63.2517, 412.338
    tr = t * np.pi / 200
    spec = {"dimension": 2, "angle_unit": "gon",
            "points": [{"name": "A", "coordinates": [1000.0, 2000.0], "fixed": True},
                       {"name": "B", "coordinates": [1340.0, 2230.0]}],
            "observations": [{"type": "azimuth", "from": "A", "to": "B", "value": t,
                              "std": 0.001},
                             {"type": "distance", "from": "A", "to": "B", "value": s,
                              "std": 0.002}]}
    res = adjust_network(spec)
    np.testing.assert_allclose(res.coordinates[1], [1000 + s * np.sin(tr), 2000 + s * np.cos(tr)],
                               atol=1e-9)
    e = res.ellipses
    assert sorted(e.semi_axes[1]) == pytest.approx(sorted([0.002, s * 0.001 * np.pi / 200]),
                                                   rel=1e-9)
    assert res.variance_factor.redundancy == 0


@pytest.mark.parametrize("solver", ["dense", "sparse"])
def test_an_azimuth_removes_the_rotation_of_a_free_network(solver):
    """A free 2D network of directions and distances has the defect translations and
    rotation; one observed azimuth fixes the rotation, mixed with the direction sets."""
    spec = _plan_and_levelling({})
    obs = [o for o in spec["observations"] if o["type"] in ("distance", "direction")]
    pts = [{"name": p["name"], "coordinates": p["coordinates"][:2]} for p in spec["points"]]
    plane = {"dimension": 2, "points": pts, "observations": obs, "solver": solver}
    assert sorted(adjust_network(plane).gauge.freedoms) == ["rotation", "translation x",
                                                             "translation y"]
    X = {n: np.array(c) for n, c in TRUE3.items()}
    plane["observations"] = [*obs, {"type": "azimuth", "from": "B", "to": "D", "std": 1e-5,
                                    "value": float(np.mod(azimuth(X["D"] - X["B"]) + 4e-6,
                                                          2 * np.pi))}]
    res = adjust_network(plane)
    assert sorted(res.gauge.freedoms) == ["translation x", "translation y"]
    assert compare(plane) == "adjusted"


# -- 4. correlated observations ----------------------------------------------------------------
def _three_lines(correlated: list | None, solver="dense") -> dict:
    spec = {"dimension": 1, "solver": solver,
            "points": [{"name": "A", "coordinates": [10.0], "fixed": True},
                       {"name": "B", "coordinates": [12.0]}],
            "observations": [{"type": "height_difference", "from": "A", "to": "B",
                              "value": v, "std": 0.002} for v in (2.0031, 1.9987, 2.0012)]}
    if correlated is not None:
        spec["correlated"] = correlated
    return spec


@pytest.mark.parametrize("solver", ["dense", "sparse"])
def test_correlated_height_differences_are_the_generalised_least_squares_mean(solver):
    """Three height differences A → B, the first two correlated (ρ = 0.6, σ 2 and 3 mm):
    x̂ = (1ᵀΣ⁻¹l)/(1ᵀΣ⁻¹1), σ² = 1/(1ᵀΣ⁻¹1), Ω = vᵀΣ⁻¹v; the correlated pair is one group,
    its redundancy tr(R_gg) with R = I − 1(1ᵀΣ⁻¹1)⁻¹1ᵀΣ⁻¹, its test √(X/2) with
    X = v_gᵀ (Σ_vv)_gg⁻¹ v_g (Σ_vv = Σ − 1σ²1ᵀ)."""
    C2 = np.array([[0.002 ** 2, 0.6 * 0.002 * 0.003], [0.6 * 0.002 * 0.003, 0.003 ** 2]])
    spec = _three_lines([{"observations": [1, 0], "covariance": C2[::-1, ::-1].tolist()}],
                        solver)
    del spec["observations"][0]["std"]                 # the matrix replaces the std
    res = adjust_network(spec)
    Sigma = np.zeros((3, 3))
    Sigma[:2, :2] = C2
    Sigma[2, 2] = 0.002 ** 2
    W = np.linalg.inv(Sigma)
    one = np.ones(3)
    l = np.array([2.0031, 1.9987, 2.0012])
    var = 1 / (one @ W @ one)
    x = var * (one @ W @ l)
    assert res.coordinates[1, 0] == pytest.approx(10 + x, abs=1e-10)
    assert res.covariance[1, 0, 0] == pytest.approx(var, rel=1e-9)
    v = x - l
    assert res.variance_factor.omega == pytest.approx(v @ W @ v, rel=1e-8)
    diag = res.diagnostics
    assert diag.n_groups == 2
    R = np.eye(3) - np.outer(one, one @ W) * var
    assert diag.redundancy[0] == pytest.approx(np.trace(R[:2, :2]), abs=1e-9)
    assert diag.redundancy[1] == pytest.approx(R[2, 2], abs=1e-9)
    Qvv = Sigma - var * np.outer(one, one)
    X = v[:2] @ np.linalg.solve(Qvv[:2, :2], v[:2])
    assert diag.test_statistic[0] == pytest.approx(np.sqrt(X / 2), rel=1e-7)
    np.testing.assert_allclose(res.observation_std, [0.002, 0.003, 0.002], rtol=1e-12)
    assert compare(spec) == "adjusted"


@pytest.mark.parametrize("solver", ["dense", "sparse"])
def test_per_row_redundancy_of_a_correlated_entry_and_of_a_baseline(client, solver):
    """Rows of a group with several rows get r_i = 1 − h_ii of the rows decorrelated by the
    group's lower Cholesky factor (GNU Gama's per-row numbers): three height differences
    A → B, the first two correlated; independently Jw = L⁻¹·1 (Σ = L Lᵀ), h = diag(Jw
    (JwᵀJw)⁻¹ Jwᵀ); the rows sum to the group's redundancy; a one-row observation has none.
    And a GNSS baseline's three rows: 1 − diag of the whitened hat matrix of the dense
    reference's design."""
    C2 = np.array([[0.002 ** 2, 0.6 * 0.002 * 0.003], [0.6 * 0.002 * 0.003, 0.003 ** 2]])
    spec = _three_lines([{"observations": [0, 1], "covariance": C2.tolist()}], solver)
    del spec["observations"][0]["std"], spec["observations"][1]["std"]
    Sigma = np.zeros((3, 3))
    Sigma[:2, :2] = C2
    Sigma[2, 2] = 0.002 ** 2
    Jw = np.linalg.solve(np.linalg.cholesky(Sigma), np.ones(3))
    h = Jw * Jw / (Jw @ Jw)
    got = client.post("/v1/adjust/network", json=spec).json()
    rows = [o.get("row_redundancy_number") for o in got["observations"]]
    assert rows[2] is None
    assert rows[:2] == pytest.approx(list(1 - h[:2]), abs=1e-12)
    assert sum(rows[:2]) == pytest.approx(got["diagnostics"][0]["redundancy_number"], abs=1e-12)

    X = {"A": np.array([0.0, 0.0, 100.0]), "B": np.array([420.0, 35.0, 112.5]),
         "C": np.array([380.0, 410.0, 95.2])}
    cov = (np.array([[4.0, 1.2, -0.8], [1.2, 3.0, 0.5], [-0.8, 0.5, 6.0]]) * 1e-6).tolist()
    obs = [{"type": "gnss_baseline", "from": a, "to": b, "covariance": cov,
            "value": (X[b] - X[a] + RNG.normal(0, 0.002, 3)).tolist()}
           for a, b in [("A", "B"), ("B", "C"), ("A", "C")]]
    net = {"dimension": 3, "solver": solver, "observations": obs,
           "points": [{"name": "A", "coordinates": X["A"].tolist(), "fixed": True},
                      *({"name": n, "coordinates": (X[n] + 0.01).tolist()} for n in "BC")]}
    got = client.post("/v1/adjust/network", json=net).json()
    ref = Reference(net)
    x = ref._gn(ref.start(), 0)
    _v, _J, Jw, _s = ref._linear(x)
    H = Jw @ np.linalg.solve(Jw.T @ Jw, Jw.T)
    want = 1 - np.diag(H)
    for k, o in enumerate(got["observations"]):
        assert o["row_redundancy_number"] == pytest.approx(list(want[3 * k:3 * k + 3]), abs=1e-9)
        assert sum(o["row_redundancy_number"]) == pytest.approx(
            got["diagnostics"][k]["redundancy_number"], abs=1e-9)


def test_an_uncorrelated_entry_changes_only_the_grouping():
    """A diagonal covariance in a correlated entry: the same estimate and residuals as the
    observations on their own; the two are now one group with the sum of their redundancy
    numbers."""
    alone = adjust_network(_three_lines(None))
    grouped = adjust_network(_three_lines([{"observations": [0, 2],
                                            "covariance": [[4e-6, 0.0], [0.0, 4e-6]]}]))
    np.testing.assert_allclose(grouped.coordinates, alone.coordinates, atol=1e-12)
    np.testing.assert_allclose(grouped.residual, alone.residual, atol=1e-12)
    r = alone.diagnostics.redundancy
    np.testing.assert_allclose(grouped.diagnostics.redundancy, [r[0] + r[2], r[1]], atol=1e-12)


@pytest.mark.parametrize("solver", ["dense", "sparse"])
def test_coordinates_of_several_points_in_one_observation(solver):
    """A free 2D distance network held by the coordinates of two points, given once as two
    coordinate observations and once as one observation of both points with the
    block-diagonal covariance: the same adjustment; with a correlation between the points
    the reference agrees."""
    spec = _plan_and_levelling({})
    obs = [o for o in spec["observations"] if o["type"] == "distance"]
    pts = [{"name": p["name"], "coordinates": p["coordinates"][:2]} for p in spec["points"]]
    Ca = np.array([[4e-4, 1e-4], [1e-4, 3e-4]])
    Cb = np.array([[2e-4, -5e-5], [-5e-5, 5e-4]])
    a, b = [1.3e-3, -0.8e-3], [-0.4e-3, 1.1e-3]
    va, vb = (np.array(TRUE3["A"][:2]) + a).tolist(), (np.array(TRUE3["C"][:2]) + b).tolist()
    two = {"dimension": 2, "solver": solver, "points": pts, "observations": [
        *obs, {"type": "coordinates", "point": "A", "value": va, "covariance": Ca.tolist()},
        {"type": "coordinates", "point": "C", "value": vb, "covariance": Cb.tolist()}]}
    C = np.zeros((4, 4))
    C[:2, :2], C[2:, 2:] = Ca, Cb
    one = {**two, "observations": [*obs, {"type": "coordinates", "points": ["A", "C"],
                                          "value": va + vb, "covariance": C.tolist()}]}
    r2, r1 = adjust_network(two), adjust_network(one)
    assert r1.gauge is None and r2.gauge is None
    np.testing.assert_allclose(r1.coordinates, r2.coordinates, atol=1e-9)
    np.testing.assert_allclose(r1.covariance, r2.covariance, rtol=1e-7, atol=1e-14)
    assert r1.diagnostics.redundancy[-1] == pytest.approx(
        r2.diagnostics.redundancy[-2:].sum(), abs=1e-9)
    C[:2, 2:] = C[2:, :2] = [[1e-4, 0.0], [0.0, 1e-4]]
    one["observations"][-1]["covariance"] = C.tolist()
    assert compare(one) == "adjusted"


def test_correlated_entries_are_checked():
    spec = _three_lines([{"observations": [0, 3], "covariance": np.eye(2).tolist()}])
    with pytest.raises(InvalidInput, match="not an observation index") as info:
        adjust_network(spec)
    assert info.value.path == ("correlated", 0, "observations", 1)
    spec = _three_lines([{"observations": [0, 1], "covariance": [[1.0, 2.0], [2.0, 1.0]]}])
    with pytest.raises(EngineError, match="positive definite"):
        adjust_network(spec)
    spec = _three_lines([{"observations": [0, 1], "covariance": np.eye(2).tolist()},
                         {"observations": [1, 2], "covariance": np.eye(2).tolist()}])
    with pytest.raises(InvalidInput, match="at most one") as info:
        adjust_network(spec)
    assert info.value.path == ("correlated", 1, "observations", 0)


def _client():
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings
    return TestClient(create_app(Settings()))


def test_http_partial_fixes_correlated_groups_and_several_points():
    """Through HTTP: `fixed` as a list of axes echoed, the correlated entry one diagnostics
    group (`observations[].group`), a coordinates observation of several points, and
    variance components refused for a correlated group split over two components."""
    from tests.api import strict_json

    client = _client()
    spec = _three_lines([{"observations": [0, 2], "covariance": [[4e-6, 1e-6], [1e-6, 4e-6]]}])
    r = client.post("/v1/adjust/network", json=spec)
    assert r.status_code == 200, r.text
    doc = strict_json(r)
    assert [o["group"] for o in doc["observations"]] == [0, 1, 0]
    assert len(doc["diagnostics"]) == 2
    assert doc["diagnostics"][0]["indices"] == [0, 2]
    mixed = {**spec, "observations": [*spec["observations"], {
        "type": "coordinates", "point": "B", "value": [12.001], "std": [0.003]}],
        "options": {"variance_components": {"components": {"a": [0, 1], "b": [2, 3]}}}}
    r = client.post("/v1/adjust/network", json=mixed)
    assert r.status_code == 422            # a correlated group split over two components
    assert strict_json(r)["errors"][0]["path"] == "options.variance_components.components"
    spec3 = _plan_and_levelling({"A": True, "B": ["x", "y"], "C": ["z"]})
    spec3["observations"].append({"type": "coordinates", "points": ["D", "E"],
                                  "value": TRUE3["D"] + TRUE3["E"], "std": [0.01] * 6})
    r = client.post("/v1/adjust/network", json=spec3)
    assert r.status_code == 200, r.text
    doc = strict_json(r)
    assert [p["fixed"] for p in doc["points"]] == [True, ["x", "y"], ["z"], False, False]
    assert doc["points"][1]["std"][:2] == [0.0, 0.0] and doc["points"][1]["std"][2] > 0
    assert doc["observations"][-1]["points"] == ["D", "E"]
    assert len(doc["observations"][-1]["observed"]) == 6
    assert "group" not in doc["observations"][0]


# -- 7. what surveyors read --------------------------------------------------------------------
def _plane2d(extra=(), solver="dense") -> dict:
    spec = _plan_and_levelling({"A": True, "B": True})
    obs = [o for o in spec["observations"] if o["type"] in ("distance", "direction")]
    pts = [{"name": p["name"], "coordinates": p["coordinates"][:2], "fixed": p["fixed"]}
           for p in spec["points"]]
    return {"dimension": 2, "points": pts, "observations": [*obs, *extra], "solver": solver}


def test_m0_per_type_is_the_types_share_of_omega_over_its_redundancy():
    """m0′/m0 = √(Ω_k / r_k) per type, from the reference's residuals, Σ and redundancy
    numbers; the counts per type."""
    spec = _plane2d()
    res = adjust_network(spec)
    ref = Reference(spec)
    out = ref.adjust()
    w = ref.Lw @ out["residual"]
    kinds = [o["type"] for o in spec["observations"]]
    for kind in ("distance", "direction"):
        sel = np.array([k == kind for k in kinds])
        omega, r = float(np.sum(w[sel] ** 2)), float(out["redundancy_numbers"][sel].sum())
        got = res.reading["m0_by_type"][kind]
        assert got["count"] == sel.sum()
        assert got["redundancy"] == pytest.approx(r, abs=1e-6)
        assert got["m0_prime_over_m0"] == pytest.approx(np.sqrt(omega / r), rel=1e-6)


def test_largest_decrease_of_m0_is_that_of_the_reduced_adjustment():
    """A levelling network (linear): eliminating each observation in turn and adjusting
    again (the reference) — the largest decrease of σ̂0 is the one reported, to rounding."""
    rng = np.random.default_rng(4)
    H = {"A": 10.0, "B": 11.3, "C": 9.2, "D": 12.8, "E": 10.5}
    lines = [("A", "B"), ("B", "C"), ("C", "D"), ("D", "A"), ("A", "C"), ("B", "E"),
             ("E", "D"), ("C", "E")]
    obs = [{"type": "height_difference", "from": a, "to": b, "std": 0.002,
            "value": H[b] - H[a] + rng.normal(0, 0.002) + (0.012 if (a, b) == ("E", "D")
                                                             else 0.0)} for a, b in lines]
    spec = {"dimension": 1, "observations": obs,
            "points": [{"name": n, "coordinates": [h], "fixed": n == "A"} for n, h in H.items()]}
    res = adjust_network(spec)
    after = []
    for k in range(len(obs)):
        sub = Reference({**spec, "observations": obs[:k] + obs[k + 1:]}).adjust()
        after.append(np.sqrt(sub["sigma0_squared"]))
    got = res.reading["largest_m0_decrease"]
    assert got["observation"] == int(np.argmin(after)) == 6
    assert got["m0_after"] == pytest.approx(min(after), rel=1e-9)
    assert got["m0"] == pytest.approx(np.sqrt(res.variance_factor.estimate), rel=1e-12)


def test_confidence_ellipses_horizontal_ellipse_and_mean_position_error():
    """2D: the 95 % ellipse is the standard one × √(−2 ln 0.05) (χ²₂ in closed form), its
    empirical one × √(2 F₂,R(p)) with F₂,R(p) = (R/2)((1 − p)^(−2/R) − 1). 3D: the horizontal
    ellipse is that of the x, y block of the reference covariance; the mean position error
    is √(tr Σ)."""
    from app.documents.network import network_document
    from schemas.network import NetworkRequest

    spec = {**_plane2d(), "options": {"confidence": 0.95}}
    res = adjust_network(spec)
    doc = network_document(NetworkRequest.model_validate(spec), res)
    R = res.variance_factor.redundancy
    k, ke = np.sqrt(-2 * np.log(0.05)), np.sqrt(2 * (R / 2) * (0.05 ** (-2 / R) - 1))
    e = doc["points"][3]["ellipse"]
    assert e["confidence"]["semi_major"] == pytest.approx(e["semi_major"] * k, rel=1e-12)
    assert e["confidence"]["semi_minor_empirical"] == pytest.approx(
        e["semi_minor_empirical"] * ke, rel=1e-9)
    ref = Reference(spec).adjust()
    np.testing.assert_allclose(res.mean_position_error,
                               np.sqrt(np.einsum("pii->p", ref["covariance"])), rtol=1e-6)
    mpe = doc["summary"]["mean_position_error"]
    assert mpe["max"] == pytest.approx(res.mean_position_error[2:].max(), rel=1e-12)
    assert mpe["mean"] == pytest.approx(res.mean_position_error[2:].mean(), rel=1e-12)
    spec3 = _plan_and_levelling({"A": True, "B": ["x", "y"]})
    res3 = adjust_network(spec3)
    ref3 = Reference(spec3).adjust()
    for p in range(1, 5):
        lam = np.linalg.eigvalsh(ref3["covariance"][p][:2, :2])[::-1]
        np.testing.assert_allclose(res3.horizontal_ellipses.semi_axes[p], np.sqrt(lam),
                                   rtol=1e-6)


def _two_islands(fixed=()) -> dict:
    """Two 2D distance-and-direction networks, A–B–C and P–Q–R, 2 km apart, no observation
    between them."""
    rng = np.random.default_rng(8)
    X = {"A": [0, 0], "B": [300, 40], "C": [120, 280], "P": [2000, 0], "Q": [2310, 60],
         "R": [2100, 330]}
    X = {n: np.array(c, dtype=float) for n, c in X.items()}
    obs = []
    for part in ("ABC", "PQR"):
        for a, b in itertools.permutations(part, 2):
            obs.append({"type": "direction", "station": a, "to": b, "std": 1e-5,
                        "value": float(np.mod(azimuth(X[b] - X[a]) + rng.normal(0, 1e-5),
                                              2 * np.pi))})
        for a, b in itertools.combinations(part, 2):
            obs.append({"type": "distance", "from": a, "to": b, "std": 0.002,
                        "value": float(np.linalg.norm(X[b] - X[a]) + rng.normal(0, 0.002))})
    pts = [{"name": n, "coordinates": (c + (0 if n in fixed else rng.normal(0, 0.02, 2))
                                       ).tolist(), "fixed": n in fixed} for n, c in X.items()]
    return {"dimension": 2, "points": pts, "observations": obs}


def test_a_disconnected_network_is_refused_with_its_parts_and_advice_that_works():
    """Two free parts: a 422 `disconnected_network` naming them; the advice — one request per
    part — is accepted. With fixed points in both parts the network is adjusted as it is."""
    client = _client()
    spec = _two_islands()
    r = client.post("/v1/adjust/network", json=spec)
    assert r.status_code == 422
    doc = r.json()
    assert doc["code"] == "disconnected_network"
    assert doc["components"] == [["A", "B", "C"], ["P", "Q", "R"]]
    assert "own datum" in doc["detail"] and "request of its own" in doc["detail"]
    for part in doc["components"]:
        sub = {**spec, "points": [p for p in spec["points"] if p["name"] in part],
               "observations": [o for o in spec["observations"]
                                if (o.get("station") or o.get("from")) in part]}
        r = client.post("/v1/adjust/network", json=sub)
        assert r.status_code == 200, r.text
        assert r.json()["gauge"]["defect"] == 3
    r = client.post("/v1/adjust/network", json={**spec, "datum": {"points": ["A", "B"]}})
    assert r.status_code == 422 and r.json()["code"] == "disconnected_network"
    fixed = _two_islands(fixed=("A", "B", "P", "Q"))
    r = client.post("/v1/adjust/network", json=fixed)
    assert r.status_code == 200, r.text
    assert compare(fixed) == "adjusted"


def test_observations_to_undeclared_points_are_listed_and_ignored_on_request():
    client = _client()
    spec = _plane2d()
    spec["observations"].insert(2, {"type": "distance", "from": "C", "to": "Z9",
                                    "value": 100.0, "std": 0.002})
    r = client.post("/v1/adjust/network", json=spec)
    assert r.status_code == 422 and r.json()["errors"][0]["path"] == "observations[2].to"
    r = client.post("/v1/adjust/network",
                    json={**spec, "options": {"ignore_undeclared_points": True}})
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["ignored_observations"] == [{"observation": 2, "type": "distance",
                                            "points": ["Z9"], "reason": "undeclared_point"}]
    plain = adjust_network(_plane2d())
    np.testing.assert_allclose([p["coordinates"] for p in doc["points"]], plain.coordinates,
                               atol=1e-9)
    assert len(doc["observations"]) == len(spec["observations"]) - 1


def _gross_misclosures() -> dict:
    """The plane network with a distance 2.5 m long and a direction 0.004 rad off at the
    start (extra observations 0 and 1 after the plane's)."""
    X = {n: np.array(c[:2]) for n, c in TRUE3.items()}
    D = X["C"] - X["A"]
    extra = [{"type": "distance", "from": "A", "to": "C", "std": 0.003,
              "value": float(np.hypot(*D) + 2.5)},
             {"type": "direction", "station": "B", "to": "D", "std": 1e-5,
              "value": float(np.mod(azimuth(X["D"] - X["B"]) + 0.3 + 0.004, 2 * np.pi))}]
    return _plane2d(extra)


def test_misclosures_at_the_start_are_lengths_angles_times_distance():
    """Independent: |observed − computed| at the given coordinates for distances; for
    directions the angle (orientation = circular mean of azimuth − direction of the set) times
    the horizontal distance, as GNU Gama's tol-abs test."""
    from engine.network.misclosure import misclosures
    spec = _gross_misclosures()
    X = {p["name"]: np.array(p["coordinates"]) for p in spec["points"]}
    obs = spec["observations"]
    sets: dict[str, list[float]] = {}
    for o in obs:
        if o["type"] == "direction":
            sets.setdefault(o["station"], []).append(
                azimuth(X[o["to"]] - X[o["station"]]) - o["value"])
    orient = {k: np.arctan2(np.sin(v).sum(), np.cos(v).sum()) for k, v in sets.items()}
    expected = []
    for o in obs:
        if o["type"] == "distance":
            expected.append(abs(np.hypot(*(X[o["to"]] - X[o["from"]])) - o["value"]))
        else:
            D = X[o["to"]] - X[o["station"]]
            a = azimuth(D) - orient[o["station"]] - o["value"]
            expected.append(abs(np.angle(np.exp(1j * a))) * np.hypot(*D))
    got = misclosures(spec)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)
    assert got[-2] > 2.4 and got[-1] > 1.0 and np.sort(got)[-3] < 0.5
    # gama-local's weighting of angular terms: × reference / σ (σ of directions 1e-5 rad)
    weighted = misclosures(spec, angular_reference=3e-5)
    scale = np.array([3.0 if o["type"] == "direction" else 1.0 for o in obs])
    np.testing.assert_allclose(weighted, np.array(expected) * scale, rtol=1e-9, atol=1e-9)


def test_tolerance_absolute_drops_the_gross_ones_and_adjusts_the_rest():
    """options.tolerance_absolute = 1 m: the two gross observations are listed with their
    misclosure, the coordinates are those of the same request without them."""
    from engine.network.misclosure import misclosures
    client = _client()
    spec = _gross_misclosures()
    n = len(spec["observations"])
    w = misclosures(spec)
    r = client.post("/v1/adjust/network", json={**spec, "options": {"tolerance_absolute": 1.0}})
    assert r.status_code == 200, r.text
    doc = r.json()
    got = doc["ignored_observations"]
    assert [(i["observation"], i["type"], i["points"], i["reason"]) for i in got] == [
        (n - 2, "distance", ["A", "C"], "tolerance_absolute"),
        (n - 1, "direction", ["B", "D"], "tolerance_absolute")]
    assert [i["misclosure"] for i in got] == pytest.approx(w[-2:], rel=1e-9)
    plain = adjust_network(_plane2d())
    np.testing.assert_allclose([p["coordinates"] for p in doc["points"]], plain.coordinates,
                               atol=1e-9)
    assert len(doc["observations"]) == n - 2
    r = client.post("/v1/adjust/network", json={**spec, "options": {"tolerance_absolute": 3.0}})
    assert r.status_code == 200 and "ignored_observations" not in r.json()
    r = client.post("/v1/adjust/network", json={**spec, "options": {"tolerance_absolute": -1}})
    assert r.status_code == 422 and "tolerance_absolute" in r.text


@pytest.mark.parametrize("solver", ["dense", "sparse"])
def test_single_direction_sets_determine_their_orientation_only(solver):
    """Directions alone in their set (Gama's single-direction clusters): the coordinates are
    those of the network without them (the reference), no zero-redundancy alarm, each
    diagnosed as determining only its orientation."""
    X = {n: np.array(c[:2]) for n, c in TRUE3.items()}
    extra = [{"type": "direction", "station": a, "to": b, "set": f"{a}-single", "std": 1e-5,
              "value": float(np.mod(azimuth(X[b] - X[a]) + 1.0 + 3e-5, 2 * np.pi))}
             for a, b in (("C", "A"), ("D", "E"))]
    res = adjust_network(_plane2d(extra, solver))
    ref = Reference(_plane2d((), solver)).adjust()
    np.testing.assert_allclose(res.coordinates, ref["coordinates"], atol=1e-7)
    text = " ".join(res.summary.messages)
    assert "unbounded" not in text and "single direction" in text
    g = len(res.diagnostics.redundancy) - 1
    assert res.diagnostics.reasons[g].startswith("the only direction of its set")
    assert res.summary.verdict == adjust_network(_plane2d((), solver)).summary.verdict
    assert compare(_plane2d(extra, solver)) == "adjusted"


def test_free_network_with_correlated_directions_keeps_its_rotation():
    """Found by the cross-check: a free triangle whose directions of different sets are
    correlated. The orientation part of the rotation field was projected column by column
    (exact only when each row touches one set), so the rotation was missed and the answer
    was 'rank deficient'."""
    from tests.test_network_crosscheck import simulate

    spec, _ = simulate(2, 3, 0, ["distance", "direction"], 1.0, 1, "all", "dense", "rad", 0,
                       correlated=True)
    sets = {spec["observations"][g]["station"] for c in spec["correlated"]
            for g in c["observations"] if spec["observations"][g]["type"] == "direction"}
    assert len(sets) >= 2
    assert sorted(adjust_network(spec).gauge.freedoms) == ["rotation", "translation x",
                                                            "translation y"]
    for solver in ("dense", "sparse"):
        assert compare({**spec, "solver": solver}) == "adjusted"


@pytest.mark.parametrize("solver", ["dense", "sparse"])
def test_data_snooping_removes_a_correlated_group_as_one(solver):
    """A levelling network whose two correlated sections E–D, D–A (one line) carry a 15 mm
    blunder: snooping removes the pair as one group; the final estimate is the reference's
    adjustment without both, and the answer marks both observations removed."""
    rng = np.random.default_rng(11)
    H = {"A": 10.0, "B": 11.3, "C": 9.2, "D": 12.8, "E": 10.5}
    lines = [("A", "B"), ("B", "C"), ("C", "D"), ("E", "D"), ("D", "A"), ("A", "C"),
             ("B", "E"), ("C", "E"), ("B", "D")]
    obs = [{"type": "height_difference", "from": a, "to": b, "std": 0.002,
            "value": H[b] - H[a] + rng.normal(0, 0.002) + (0.015 if (a, b) == ("E", "D")
                                                             else 0.0)} for a, b in lines]
    spec = {"dimension": 1, "solver": solver, "observations": obs,
            "points": [{"name": n, "coordinates": [h], "fixed": n == "A"} for n, h in H.items()],
            "correlated": [{"observations": [3, 4],
                            "covariance": [[4e-6, 1.2e-6], [1.2e-6, 4e-6]]}]}
    from engine.network.strategies import snoop_network

    out = snoop_network(spec)
    assert [r.group for r in out.snooping.removed] == [3]
    np.testing.assert_array_equal(out.kept_observations, [0, 1, 2, 5, 6, 7, 8])
    ref = Reference({**spec, "observations": [o for k, o in enumerate(obs) if k not in (3, 4)],
                     "correlated": None}).adjust()
    np.testing.assert_allclose(out.result.coordinates[:, 0], ref["coordinates"][:, 0],
                               atol=1e-9)
    assert set(out.misclosures) == {3, 4}
    r = _client().post("/v1/adjust/network",
                       json={**spec, "options": {"outliers": "snooping"}})
    assert r.status_code == 200, r.text
    doc = r.json()
    assert [o["removed"] for o in doc["observations"]] == [k in (3, 4) for k in range(9)]
    assert [o["group"] for o in doc["observations"]][3:5] == [3, 3]


def test_variance_components_with_a_correlated_set_reach_the_fixed_point_of_the_reference():
    """Variance components per type with the directions of one set correlated (one group):
    at the answer, the reference adjustment with every covariance scaled by its component
    gives Ω_k / r_k = 1 per type (Förstner (8.3)'s fixed point), the correlated group's
    Ω = v_gᵀ(σ_k² C)⁻¹v_g counted once."""
    from engine.network.strategies import network_variance_components

    spec = _plane2d()
    obs = spec["observations"]
    sets = [k for k, o in enumerate(obs) if o["type"] == "direction" and o["station"] == "C"]
    sd = np.array([obs[k]["std"] for k in sets])
    R = 0.3 * np.ones((len(sets), len(sets))) + 0.7 * np.eye(len(sets))
    spec["correlated"] = [{"observations": sets, "covariance": (R * np.outer(sd, sd)).tolist()}]
    out = network_variance_components(spec, tolerance=1e-9)
    var = {c.name: c.variance for c in out.components}
    scaled = {**spec, "observations": [
        {**o, "std": o["std"] * np.sqrt(var[o["type"]])} for o in obs],
        "correlated": [{"observations": sets,
                        "covariance": (R * np.outer(sd, sd) * var["direction"]).tolist()}]}
    ref = Reference(scaled)
    got = ref.adjust()
    w2 = (ref.Lw @ got["residual"]) ** 2
    for kind in ("direction", "distance"):
        omega = r = 0.0
        for rows, ids, rg in zip(ref.group_rows, ref.groups, got["redundancy_numbers"],
                                 strict=True):
            if obs[ids[0]]["type"] == kind:
                omega += float(w2[rows].sum())
                r += float(rg)
        assert omega / r == pytest.approx(1.0, abs=1e-6), kind


def test_dropping_undeclared_points_renumbers_the_correlated_entries():
    from app.adapters.network import without_ignored
    from engine.network.request_input import network_input
    from schemas.network import NetworkRequest

    spec = _three_lines([{"observations": [2, 0], "covariance": [[4e-6, 1e-6], [1e-6, 9e-6]]}])
    spec["observations"].insert(1, {"type": "height_difference", "from": "A", "to": "X",
                                    "value": 1.0, "std": 0.002})
    spec["correlated"][0]["observations"] = [3, 0]
    spec["correlated"].append({"observations": [1, 2], "covariance": [[1.0, 0.5], [0.5, 2.0]]})
    req = NetworkRequest.model_validate({**spec, "options": {"ignore_undeclared_points": True}})
    kept, _typed, ignored = without_ignored(req)
    assert ignored == [{"observation": 1, "type": "height_difference", "points": ["X"],
                        "reason": "undeclared_point"}]
    assert len(kept.observations) == 3
    assert [c.model_dump() for c in kept.correlated] == [
        {"observations": [2, 0], "covariance": [[4e-6, 1e-6], [1e-6, 9e-6]]},
        {"observations": [1], "covariance": [[2.0]]}]
    assert req.observations[1].to == "X"                   # the request is not changed
    # the typed input of the rest: NetworkInput.subset of the same request without them
    spec["observations"][1]["to"] = "B"
    sub = network_input(spec).subset(np.array([0, 2, 3]))
    typed = network_input(kept)
    assert [(g.observations.tolist(), g.covariance.tolist()) for g in sub.correlated] == \
        [(g.observations.tolist(), g.covariance.tolist()) for g in typed.correlated]


def test_monte_carlo_of_a_correlated_levelling_line():
    """Levelling (linear) with one line of three correlated sections: 300 samples of
    N(0, Σ) with the full Σ. Exact under H0: K·R·mean(σ̂0²) ~ χ²(K·R); the correlated group's
    X = d·T² (full-rank R_gg) summed ~ χ²(K·d); K·s²(h_C)/σ²(h_C) ~ χ²(K − 1) with the
    reported σ(h_C). Two-sided at 0.001 (seed fixed)."""
    from scipy import stats

    H = {"A": 10.0, "B": 11.3, "C": 9.2, "D": 12.8}
    lines = [("A", "B"), ("B", "C"), ("C", "D"), ("D", "A"), ("A", "C"), ("B", "D")]
    C = np.array([[4.0, 1.5, 0.8], [1.5, 5.0, 2.0], [0.8, 2.0, 3.0]]) * 1e-6
    Sigma = np.diag([4e-6] * 6)
    Sigma[:3, :3] = C
    L = np.linalg.cholesky(Sigma)
    truth = np.array([H[b] - H[a] for a, b in lines])
    rng = np.random.default_rng(1919)
    K = 300
    s2, X, hc = [], [], []
    for _ in range(K):
        val = truth + L @ rng.normal(size=6)
        spec = {"dimension": 1, "solver": "dense",
                "points": [{"name": n, "coordinates": [h], "fixed": n == "A"}
                           for n, h in H.items()],
                "observations": [{"type": "height_difference", "from": a, "to": b,
                                  "value": float(v), **({} if k < 3 else {"std": 0.002})}
                                 for k, ((a, b), v) in enumerate(zip(lines, val, strict=True))],
                "correlated": [{"observations": [0, 1, 2], "covariance": C.tolist()}]}
        res = adjust_network(spec)
        s2.append(res.variance_factor.estimate)
        X.append(3 * res.diagnostics.test_statistic[0] ** 2)
        hc.append(res.coordinates[2, 0])
        sigma_c = res.std[2, 0]
    R = res.variance_factor.redundancy
    assert R == 3 and res.diagnostics.redundancy_min[0] > 0.05

    def accepted(total, dof):
        return stats.chi2.ppf(0.0005, dof) < total < stats.chi2.ppf(0.9995, dof)

    assert accepted(K * R * np.mean(s2), K * R)
    assert accepted(float(np.sum(X)), K * 3)
    assert accepted((K - 1) * np.var(hc, ddof=1) / sigma_c ** 2, K - 1)

"""Design mode for networks (POST /v1/design/network, engine.network.design): a braced
quadrilateral planned without values against an independent dense computation (its own
observation equations, Jacobian by finite differences at the approximate coordinates, dense
hat matrix, MDB = δ0 σ/√r with δ0 from scipy.stats.ncx2), against the adjustment of
noise-free observations generated at the planned coordinates (independently, with arbitrary
orientations), the free network's gauge, sparse = dense, and the 422 of an undetermined
point."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import optimize, stats

from app.main import create_app
from app.settings import Settings
from schemas.design_network import (
    FREE_NETWORK_DESIGN_EXAMPLE,
    QUADRILATERAL_DESIGN_EXAMPLE,
    DesignNetworkResponse,
)
from schemas.network import GNSS_EXAMPLE, NetworkResponse
from tests.api import strict_json

CLIENT = TestClient(create_app(Settings()))
URL = "/v1/design/network"
GON = np.pi / 200


def _design(body: dict) -> dict:
    r = CLIENT.post(URL, json=body)
    assert r.status_code == 200, r.text
    doc = strict_json(r)
    DesignNetworkResponse.model_validate(doc)
    return doc


# -- the independent oracle: 2D distances and directions (one set per station) --------------
def _oracle(spec: dict) -> dict:
    names = [p["name"] for p in spec["points"]]
    X0 = np.array([p["coordinates"] for p in spec["points"]], float)
    free = [i for i, p in enumerate(spec["points"]) if not p.get("fixed")]
    obs = spec["observations"]
    stations = list(dict.fromkeys(o["station"] for o in obs if o["type"] == "direction"))
    m = spec["std_models"]
    sigma = np.array([m["direction"]["a"] * GON if o["type"] == "direction"
                      else m["distance"]["a"] for o in obs])

    def f(x):
        X = X0.copy()
        X[free] = x[: 2 * len(free)].reshape(-1, 2)
        ori = x[2 * len(free):]
        out = []
        for o in obs:
            if o["type"] == "distance":
                a, b = X[names.index(o["from"])], X[names.index(o["to"])]
                out.append(np.hypot(*(b - a)))
            else:
                a, b = X[names.index(o["station"])], X[names.index(o["to"])]
                out.append(np.arctan2(b[0] - a[0], b[1] - a[1])
                           - ori[stations.index(o["station"])])
        return np.array(out)

    x0 = np.concatenate([X0[free].ravel(), np.zeros(len(stations))])
    h = 1e-5
    J = np.column_stack([(f(x0 + h * e) - f(x0 - h * e)) / (2 * h) for e in np.eye(x0.size)])
    Aw = J / sigma[:, None]
    Qx = np.linalg.inv(Aw.T @ Aw)
    H = Aw @ Qx @ Aw.T
    r = 1.0 - np.diag(H)
    alpha0, beta0 = 0.001, 0.8
    crit = stats.chi2.isf(alpha0, 1)
    lam = optimize.brentq(lambda nc: stats.ncx2.sf(crit, 1, nc) - beta0, 1e-6, 100.0)
    delta0 = np.sqrt(lam)
    unit = np.array([1 / GON if o["type"] == "direction" else 1.0 for o in obs])
    return {"r": r, "mdb": delta0 * sigma * unit / np.sqrt(r), "delta0": delta0,
            "Qx": Qx, "free": [names[i] for i in free], "f": f, "x0": x0, "unit": unit}


def test_quadrilateral_design_matches_the_independent_dense_computation():
    spec = QUADRILATERAL_DESIGN_EXAMPLE
    assert all("value" not in o for o in spec["observations"])
    doc = _design(spec)
    orc = _oracle(spec)
    assert orc["delta0"] == pytest.approx(4.13, abs=5e-3)          # Baarda: λ0 = 17.07
    r = np.array([o["redundancy_number"] for o in doc["observations"]])
    mdb = np.array([o["mdb"] for o in doc["observations"]])
    np.testing.assert_allclose(r, orc["r"], atol=1e-7)
    np.testing.assert_allclose(mdb, orc["mdb"], rtol=1e-6)
    assert r.sum() == pytest.approx(doc["redundancy"], abs=1e-9)
    assert doc["redundancy"] == 18 - 8
    # the A→B distance between the two control points is pure redundancy: MDB = δ0 σ
    assert r[12] == pytest.approx(1.0, abs=1e-12)
    assert mdb[12] == pytest.approx(orc["delta0"] * 0.002, rel=1e-9)
    # point covariances (σ0² = 1) and the relative C–D covariance
    pts = {p["name"]: p for p in doc["points"]}
    for k, name in enumerate(orc["free"]):
        np.testing.assert_allclose(pts[name]["covariance"],
                                   orc["Qx"][2 * k:2 * k + 2, 2 * k:2 * k + 2],
                                   rtol=1e-6, atol=1e-14)
        lam = np.linalg.eigvalsh(orc["Qx"][2 * k:2 * k + 2, 2 * k:2 * k + 2])
        assert pts[name]["ellipse"]["semi_major"] == pytest.approx(np.sqrt(lam[1]), rel=1e-6)
        assert pts[name]["ellipse"]["semi_minor"] == pytest.approx(np.sqrt(lam[0]), rel=1e-6)
    Dm = np.hstack([-np.eye(2), np.eye(2)])
    np.testing.assert_allclose(doc["relative"][0]["covariance"],
                               Dm @ orc["Qx"][:4, :4] @ Dm.T, rtol=1e-6, atol=1e-14)
    assert pts["A"]["covariance"] == [[0.0, 0.0], [0.0, 0.0]]
    # planned observations: the oracle's equations at the plan (orientations 0), in gon
    planned = np.array([o["planned"] for o in doc["observations"]])
    expect = orc["f"](orc["x0"]) * orc["unit"]
    expect[:12] = np.mod(expect[:12], 400.0)
    np.testing.assert_allclose(planned, expect, rtol=0, atol=1e-9)
    # summary: the weakest observations and the verdict; no variance factor
    s = doc["summary"]
    assert s["min_redundancy_number"]["at"] == int(np.argmin(orc["r"]))
    assert s["min_redundancy_number"]["value"] == pytest.approx(orc["r"].min(), abs=1e-7)
    assert s["max_mdb"]["at"] == int(np.argmax(orc["mdb"]))
    assert s["verdict"] == "ok"
    assert doc["variance_factor"] is None and "no variance factor" in doc["variance_factor_reason"]
    assert doc["gauge"] is None and doc["solver"]["path"] == "dense"
    # sensitivity, the engine's convention for a scalar with uncorrelated observations:
    # max_c |cᵀ ∇x̂| / σ(cᵀx̂) for an error of MDB/δ0 = σ/√r: √((1 − r)/r) (0 for r = 1)
    np.testing.assert_allclose([o["sensitivity"] for o in doc["observations"]],
                               np.sqrt((1 - orc["r"]) / orc["r"]), rtol=1e-6, atol=1e-7)


def _with_values(spec: dict, orientation_gon: float) -> dict:
    """Noise-free observations at the planned coordinates from the oracle's own equations,
    each direction set with an arbitrary orientation."""
    orc = _oracle(spec)
    values = orc["f"](orc["x0"]) * orc["unit"]
    out = copy.deepcopy(spec)
    for o, v in zip(out["observations"], values, strict=True):
        o["value"] = float(np.mod(v - orientation_gon, 400.0)) if o["type"] == "direction" \
            else float(v)
    return out


@pytest.mark.parametrize("example", [QUADRILATERAL_DESIGN_EXAMPLE, FREE_NETWORK_DESIGN_EXAMPLE])
def test_design_equals_the_adjustment_of_noise_free_observations(example):
    doc = _design(example)
    measured = _with_values(example, 123.4567)
    r = CLIENT.post("/v1/adjust/network", json=measured)
    assert r.status_code == 200, r.text
    adj = strict_json(r)
    NetworkResponse.model_validate(adj)
    for p, q in zip(doc["points"], adj["points"], strict=True):
        np.testing.assert_allclose(p["covariance"], q["covariance"], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose([o["redundancy_number"] for o in doc["observations"]],
                               [g["redundancy_number"] for g in adj["diagnostics"]], atol=1e-9)
    np.testing.assert_allclose([o["mdb"] for o in doc["observations"]],
                               [g["mdb"] for g in adj["diagnostics"]], rtol=1e-9)
    # given values are ignored: the design of the measured request is the same
    again = _design(measured)
    assert again["observations"] == doc["observations"]


def test_free_network_design_reports_the_gauge_and_sparse_equals_dense():
    doc = _design(FREE_NETWORK_DESIGN_EXAMPLE)
    g = doc["gauge"]
    assert g["defect"] == 3
    assert g["freedoms"] == ["translation x", "translation y", "rotation"]
    assert g["datum_points"] == ["P1", "P2", "P3", "P4"]
    # 20 directions + 10 distances, 10 coordinates + 5 orientations − 3 datum freedoms
    assert doc["redundancy"] == 30 - (15 - 3)
    assert sum(o["redundancy_number"] for o in doc["observations"]) == pytest.approx(18, abs=1e-9)
    sparse = _design({**FREE_NETWORK_DESIGN_EXAMPLE, "solver": "sparse"})
    assert sparse["solver"]["path"] == "sparse"
    for p, q in zip(doc["points"], sparse["points"], strict=True):
        np.testing.assert_allclose(p["covariance"], q["covariance"], rtol=1e-8, atol=1e-15)
    np.testing.assert_allclose([o["redundancy_number"] for o in doc["observations"]],
                               [o["redundancy_number"] for o in sparse["observations"]], atol=1e-9)


def test_gnss_design_in_3d():
    spec = copy.deepcopy(GNSS_EXAMPLE)
    for o in spec["observations"]:
        o.pop("value")
    doc = _design(spec)
    n_free = sum(not p.get("fixed") for p in spec["points"])
    assert doc["redundancy"] == 3 * len(spec["observations"]) - 3 * n_free
    assert sum(o["redundancy_number"] for o in doc["observations"]) == pytest.approx(
        doc["redundancy"], abs=1e-9)
    assert all(len(o["planned"]) == 3 for o in doc["observations"])
    assert all("ellipsoid" in p for p in doc["points"])


def test_a_point_observed_by_one_distance_only_is_named():
    spec = copy.deepcopy(QUADRILATERAL_DESIGN_EXAMPLE)
    spec["points"].append({"name": "E", "coordinates": [1200.0, 1600.0]})
    spec["observations"].append({"type": "distance", "from": "C", "to": "E"})
    r = CLIENT.post(URL, json=spec)
    assert r.status_code == 422, r.text
    body = strict_json(r)
    assert body["code"] == "rank_deficient"
    assert "E.x" in body["detail"] and "E.y" in body["detail"]


def test_snooping_has_no_meaning_in_design_mode():
    r = CLIENT.post(URL, json={**QUADRILATERAL_DESIGN_EXAMPLE,
                               "options": {"outliers": "snooping"}})
    assert r.status_code == 422
    assert strict_json(r)["errors"][0]["loc"] == ["options", "outliers"]


def test_levelling_loop_design_is_the_closed_form():
    """A single loop of four legs, one benchmark fixed: r_i = σ_i² / Σσ_j² (the loop's one
    condition), MDB_i = δ0 σ_i/√r_i = δ0 √(Σσ_j²)."""
    sig = np.array([0.001, 0.001, 0.002, 0.002])
    legs = [("A", "B"), ("B", "C"), ("C", "D"), ("D", "A")]
    spec = {"dimension": 1,
            "points": [{"name": "A", "coordinates": [10.0], "fixed": True},
                       {"name": "B", "coordinates": [11.2]}, {"name": "C", "coordinates": [12.9]},
                       {"name": "D", "coordinates": [9.8]}],
            "observations": [{"type": "height_difference", "from": a, "to": b, "std": float(s)}
                             for (a, b), s in zip(legs, sig, strict=True)]}
    doc = _design(spec)
    r = np.array([o["redundancy_number"] for o in doc["observations"]])
    np.testing.assert_allclose(r, sig**2 / np.sum(sig**2), atol=1e-12)
    delta0 = _oracle(QUADRILATERAL_DESIGN_EXAMPLE)["delta0"]
    np.testing.assert_allclose([o["mdb"] for o in doc["observations"]],
                               delta0 * np.sqrt(np.sum(sig**2)), rtol=1e-6)
    np.testing.assert_allclose([o["planned"] for o in doc["observations"]],
                               [1.2, 1.7, -3.1, 0.2], atol=1e-12)
    assert doc["summary"]["verdict"] == "ok" and doc["redundancy"] == 1
    assert "ellipse" not in doc["points"][1] or doc["points"][1]["ellipse"] is None

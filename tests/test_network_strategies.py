"""Data snooping and variance components per observation type for networks
(engine.network.strategies, POST /v1/adjust/network options): against the adjustment of the
reduced request, an independent dense computation (the finite-difference oracle of
tests/test_network_engine.py: its own observation equations, Jacobian and lstsq), the REML
fixed point Ω_k = r_k from the oracle's dense hat matrix, a generated network whose distance
stds are stated 3× too small, sparse = dense, and HTTP."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from fastapi.testclient import TestClient
from threadpoolctl import threadpool_limits

from app.main import create_app
from app.settings import Settings
from bench.network_generator import generate_network
from engine.errors import InvalidInput, RankDeficient
from engine.network import adjust_network
from engine.network.strategies import (
    NetworkProblem,
    network_variance_components,
    snoop_network,
)
from schemas.network import QUADRILATERAL_EXAMPLE
from tests.api import strict_json
from tests.test_api_network import post
from tests.test_network_engine import GON, Oracle

CLIENT = TestClient(create_app(Settings()))
URL = "/v1/adjust/network"
BLUNDER = 14                                    # distance A–D, σ = 2 mm
SIGMA_D = QUADRILATERAL_EXAMPLE["std_models"]["distance"]["a"]


@pytest.fixture(scope="module", autouse=True)
def _single_threaded_blas():
    """Many small adjustments: BLAS threads only add synchronisation cost here (a 360×102 QR
    takes seconds instead of milliseconds on a loaded machine)."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def quad_with_blunder() -> dict:
    spec = copy.deepcopy(QUADRILATERAL_EXAMPLE)
    spec["observations"][BLUNDER]["value"] += 10 * SIGMA_D
    return spec


def without(spec: dict, drop: list[int]) -> dict:
    out = copy.deepcopy(spec)
    out["observations"] = [o for k, o in enumerate(spec["observations"]) if k not in drop]
    return out


def oracle_test(spec: dict, removed: int) -> tuple[np.ndarray, float, float, float]:
    """Independent dense computation: Gauss–Newton (lstsq) on the reduced network, Σ_x̂ =
    (AᵀWA)⁻¹ with the finite-difference Jacobian, and the removed observation's misclosure
    w = f(x̂) − l, D(w) = σ² + a Σ_x̂ aᵀ, z = −w / sqrt(D). Returns (free coordinates, z, w,
    D)."""
    red = Oracle(without(spec, [removed]))
    x = red.solve()
    A = red.jacobian(x) / red.sigma[:, None]
    cov = np.linalg.inv(A.T @ A)
    full = Oracle(spec)                       # same parameters (the same stations remain)
    assert full.stations == red.stations
    w = full.v(x)[removed]
    a = full.jacobian(x)[removed]
    D = float(full.sigma[removed] ** 2 + a @ cov @ a)
    return x[: 2 * len(red.free)], float(-w / np.sqrt(D)), float(w), D


# -- data snooping ----------------------------------------------------------------------------
def test_snooping_removes_the_planted_blunder_and_equals_the_reduced_adjustment():
    spec = quad_with_blunder()
    s = snoop_network(spec)
    sn = s.snooping
    assert [r.group for r in sn.removed] == [BLUNDER]
    assert sn.refused == [] and sn.stopped == "no group is rejected"
    assert sn.kept_groups.tolist() == [k for k in range(18) if k != BLUNDER]
    reduced = adjust_network(without(spec, [BLUNDER]))
    final = s.result
    np.testing.assert_allclose(final.coordinates, reduced.coordinates, rtol=0, atol=1e-12)
    np.testing.assert_allclose(final.covariance, reduced.covariance, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(final.diagnostics.test_statistic,
                               reduced.diagnostics.test_statistic, rtol=1e-10)
    assert not final.diagnostics.outlier.any()
    # the independent dense computation: coordinates and the removed observation's test
    xy, z, w, D = oracle_test(spec, BLUNDER)
    free = ~final.point_fixed
    np.testing.assert_allclose(final.coordinates[free].ravel(), xy, rtol=0, atol=1e-7)
    rem = sn.removed[0]
    assert rem.final_test_statistic == pytest.approx(z, rel=1e-6)
    assert abs(z) > 6 and rem.final_p_value < 1e-8
    # misclosure (metres): the oracle's, and the planted −10 σ within 3 sqrt(D(w))
    assert s.misclosures[BLUNDER][0] == pytest.approx(w, abs=1e-9)
    assert abs(w + 10 * SIGMA_D) < 3 * np.sqrt(D)
    assert abs(rem.estimated_error[0] - 10 * SIGMA_D) < 3 * np.sqrt(D)


def test_refusals_when_removal_would_leave_no_redundancy_or_a_point_undetermined():
    # a levelling triangle with one fixed point: redundancy 1, a blunder rejects all three,
    # each removal would leave no redundancy -> refused, the adjustment is kept whole
    spec = {"dimension": 1,
            "points": [{"name": "A", "coordinates": [10.0], "fixed": True},
                       {"name": "B", "coordinates": [11.0]}, {"name": "C", "coordinates": [12.5]}],
            "observations": [
                {"type": "height_difference", "from": "A", "to": "B", "value": 1.0, "std": 0.001},
                {"type": "height_difference", "from": "B", "to": "C", "value": 1.5, "std": 0.001},
                {"type": "height_difference", "from": "C", "to": "A", "value": -2.45,
                 "std": 0.001}]}
    sn = snoop_network(spec).snooping
    assert sn.removed == []
    assert sorted(f.group for f in sn.refused) == [0, 1, 2]      # equal |z|: any order
    assert all("no redundancy" in f.reason for f in sn.refused)
    assert sn.stopped == "every rejected group is needed to determine the problem"
    # the problem's own checks: a free point without observations, a new datum defect
    p = NetworkProblem(quad_with_blunder())
    p.estimate()
    keep = [k for k in range(18) if QUADRILATERAL_EXAMPLE["observations"][k].get("to") != "D"
            and QUADRILATERAL_EXAMPLE["observations"][k].get("from") != "D"
            and QUADRILATERAL_EXAMPLE["observations"][k].get("station") != "D"]
    with pytest.raises(RankDeficient, match="point 'D' would have no observation left"):
        p.estimate(np.array(keep))
    free = copy.deepcopy(quad_with_blunder())
    for pt in free["points"]:
        pt["fixed"] = False
    q = NetworkProblem(free)
    assert len(q.estimate().gauge.freedoms) == 3
    no_distances = [k for k, o in enumerate(free["observations"]) if o["type"] == "direction"]
    with pytest.raises(RankDeficient, match="lose its scale"):
        q.estimate(np.array(no_distances))


@pytest.mark.slow  # a comparison of two solvers
def test_sparse_and_dense_paths_give_the_same_snooping_and_variance_components():
    spec = generate_network(25, seed=11).request
    k = next(i for i, o in enumerate(spec["observations"]) if o["type"] == "distance")
    spec["observations"][k]["value"] += 0.05                      # ≈ 17 σ
    vspec = generate_network(25, std_models={"distance": (0.004, 4e-6)}, seed=11).request
    vspec["std_models"]["distance"] = {"a": 0.002, "b": 2e-6}      # stated 2× too small
    runs = {s: (snoop_network({**spec, "solver": s}),
                network_variance_components({**vspec, "solver": s}, tolerance=1e-8))
            for s in ("dense", "sparse")}
    (sd, vd), (ss, vs) = runs["dense"], runs["sparse"]
    assert sd.result.solver["path"] == "dense" and ss.result.solver["path"] == "sparse"
    assert [r.group for r in sd.snooping.removed] == [r.group for r in ss.snooping.removed]
    assert [r.group for r in sd.snooping.removed][:1] == [k]
    for a, b in zip(sd.snooping.removed, ss.snooping.removed, strict=True):
        assert b.final_test_statistic == pytest.approx(a.final_test_statistic, rel=1e-8)
        assert b.test_statistic == pytest.approx(a.test_statistic, rel=1e-8)
    np.testing.assert_allclose(ss.result.coordinates, sd.result.coordinates, rtol=0,
                               atol=1e-9)
    for a, b in zip(vd.components, vs.components, strict=True):
        assert (a.name, a.groups) == (b.name, b.groups)
        assert b.variance == pytest.approx(a.variance, rel=1e-8)
        assert b.redundancy == pytest.approx(a.redundancy, rel=1e-8)
    assert vd.iterations == vs.iterations


# -- variance components ----------------------------------------------------------------------
@pytest.mark.slow  # a comparison with a dense oracle
def test_variance_components_satisfy_the_reml_equations_of_a_dense_oracle():
    """At convergence Ω_k = r_k per component; checked with the oracle's own adjustment with
    the rescaled stds: dense hat matrix H = A (AᵀA)⁻¹ Aᵀ, r_n = 1 − H_nn, Ω_n = (v_n/σ_n)²."""
    spec = copy.deepcopy(QUADRILATERAL_EXAMPLE)
    v = network_variance_components(spec, tolerance=1e-10)
    assert [c.name for c in v.components] == ["direction", "distance"]
    theta = {c.name: c.variance for c in v.components}
    scaled = copy.deepcopy(spec)
    for kind in theta:
        scaled["std_models"][kind]["a"] *= np.sqrt(theta[kind])
    orc = Oracle(scaled)
    x = orc.solve()
    A = orc.jacobian(x) / orc.sigma[:, None]
    H = A @ np.linalg.solve(A.T @ A, A.T)
    r = 1 - np.diag(H)
    omega = (orc.v(x) / orc.sigma) ** 2
    for kind, mask in (("direction", orc.angular), ("distance", ~orc.angular)):
        assert omega[mask].sum() == pytest.approx(r[mask].sum(), rel=1e-6), kind
        comp = next(c for c in v.components if c.name == kind)
        assert comp.redundancy == pytest.approx(r[mask].sum(), rel=1e-6)
        assert comp.std == pytest.approx(comp.variance * np.sqrt(2 / r[mask].sum()), rel=1e-6)
    # the final adjustment uses the rescaled stds
    np.testing.assert_allclose(v.result.observation_std, orc.sigma / np.where(
        orc.angular, GON, 1.0), rtol=1e-9)
    assert v.result.variance_factor.estimate == pytest.approx(1.0, abs=1e-8)
    # user-named components: the same split given explicitly, and a finer one
    named = network_variance_components(spec, components={
        "dirs": [k for k in range(12)], "dist": list(range(12, 18))}, tolerance=1e-10)
    assert [c.variance for c in named.components] == pytest.approx(
        [theta["direction"], theta["distance"]], rel=1e-8)


@pytest.mark.slow  # a 400-point network
def test_distance_stds_stated_three_times_too_small_give_sigma2_about_9():
    net = generate_network(400, std_models={"distance": (0.006, 6e-6)}, seed=3)
    spec = net.request
    spec["std_models"]["distance"] = {"a": 0.002, "b": 2e-6}      # stated 3× too small
    v = network_variance_components(spec, tolerance=1e-4)
    comp = {c.name: c for c in v.components}
    assert v.result.solver["path"] == "sparse"
    d, r = comp["distance"], comp["direction"]
    assert abs(d.variance - 9.0) < 3 * d.std and 0.2 < d.std < 0.4
    assert abs(r.variance - 1.0) < 3 * r.std and 0.03 < r.std < 0.06
    assert d.redundancy + r.redundancy == pytest.approx(v.result.variance_factor.redundancy,
                                                        rel=1e-9)
    assert v.iterations < 30 and v.converged


def test_monte_carlo_variance_components_and_their_approximate_precision():
    """K = 20 generated networks (25 stations, about 250 observations, new layout and noise per
    seed), distances 3× too optimistic: the mean σ̂² is 9 resp. 1 within 3 standard errors, and
    the reported 2σ̂⁴/r standard deviation matches the spread of the estimates (an F-ratio of
    the variances within the 99.8 % band for K − 1 degrees of freedom)."""
    from scipy import stats

    K = 20
    est, std = np.empty((K, 2)), np.empty((K, 2))
    for k in range(K):
        spec = generate_network(25, std_models={"distance": (0.006, 6e-6)},
                                seed=200 + k).request
        spec["std_models"]["distance"] = {"a": 0.002, "b": 2e-6}
        v = network_variance_components({**spec, "solver": "sparse"}, tolerance=1e-5)
        est[k] = [c.variance for c in v.components]
        std[k] = [c.std for c in v.components]
    for j, truth in enumerate((1.0, 9.0)):                      # direction, distance
        spread = est[:, j].std(ddof=1)
        assert abs(est[:, j].mean() - truth) < 3 * spread / np.sqrt(K)
        ratio = spread ** 2 / np.mean(std[:, j] ** 2)
        lo, hi = stats.chi2.ppf([0.001, 0.999], K - 1) / (K - 1)
        assert lo < ratio < hi, (j, ratio)


def test_variance_component_refusals():
    spec = copy.deepcopy(QUADRILATERAL_EXAMPLE)
    with pytest.raises(InvalidInput, match="scoring") as e:
        network_variance_components(spec, method="scoring")
    assert e.value.path == ("options", "variance_components", "method")
    with pytest.raises(InvalidInput, match="belong to no component"):
        network_variance_components(spec, components={"a": [0, 1]})
    with pytest.raises(InvalidInput, match="again in"):
        network_variance_components(spec, components={"a": list(range(18)), "b": [0]})


# -- HTTP -------------------------------------------------------------------------------------


def test_http_snooping_and_variance_components_blocks():
    spec = quad_with_blunder()
    doc = post({**spec, "options": {"outliers": "snooping"}})
    out = doc["outliers"]
    assert out["method"] == "snooping" and [r["group"] for r in out["removed"]] == [BLUNDER]
    assert out["removed"][0]["indices"] == [BLUNDER]
    _, z, _, _ = oracle_test(spec, BLUNDER)
    assert out["removed"][0]["final_test_statistic"] == pytest.approx(z, rel=1e-6)
    assert out["kept_indices"] == [k for k in range(18) if k != BLUNDER]
    assert [d["group"] for d in doc["diagnostics"]] == out["kept_indices"]
    obs = doc["observations"]
    assert len(obs) == 18 and [o["removed"] for o in obs].count(True) == 1
    removed = obs[BLUNDER]
    assert removed["removed"] and removed["std"] == pytest.approx(SIGMA_D)
    assert removed["observed"] == spec["observations"][BLUNDER]["value"]
    reduced = adjust_network(without(spec, [BLUNDER]))
    np.testing.assert_allclose([p["coordinates"] for p in doc["points"]],
                               reduced.coordinates, rtol=0, atol=1e-9)
    # fitted of the removed distance = the distance A–D of the final coordinates
    P = {p["name"]: np.array(p["coordinates"]) for p in doc["points"]}
    assert removed["fitted"] == pytest.approx(np.linalg.norm(P["D"] - P["A"]), abs=1e-9)

    vc = post({**QUADRILATERAL_EXAMPLE, "options": {"variance_components": {}}})
    block = vc["variance_components"]
    assert block["model"] == "per_type" and block["method"] == "multiplicative"
    assert [c["name"] for c in block["components"]] == ["direction", "distance"]
    assert block["components"][1]["groups"] == list(range(12, 18))
    assert len(block["group_factors"]) == 18 and block["converged"]
    theta = block["components"][0]["variance"]
    assert vc["observations"][0]["std"] == pytest.approx(0.0005 * np.sqrt(theta), rel=1e-9)


@pytest.mark.parametrize("options, path", [
    ({"variance_components": {"method": "scoring"}}, "options.variance_components.method"),
    ({"outliers": "snooping", "variance_components": {}}, None),
    ({"robust": {"norm": "huber"}}, None),
])
def test_http_refused_options_are_422(options, path):
    r = CLIENT.post(URL, json={**QUADRILATERAL_EXAMPLE, "options": options})
    assert r.status_code == 422, r.text[:300]
    doc = strict_json(r)
    if path is not None:
        assert doc["code"] == "invalid_input"
        assert path in [e["path"] for e in doc["errors"]] or doc.get("path") == path, doc


def test_http_snooping_with_a_correlated_entry_reports_a_removed_observation_by_its_std_model():
    """A correlated entry (directions 0 and 1) and a blunder on a distance whose std comes
    from the std model σ = a + b·d: the removed distance is listed with that σ (its
    one-observation parse must not carry the request's correlated entries along: it was a
    422 naming correlated[0].observations[1])."""
    spec = quad_with_blunder()
    spec["std_models"] = {**spec["std_models"], "distance": {"a": 0.002, "b": 2e-6}}
    sd = 0.0005                                             # gon (angle_unit)
    spec["correlated"] = [{"observations": [0, 1],
                           "covariance": [[sd ** 2, 0.3 * sd ** 2], [0.3 * sd ** 2, sd ** 2]]}]
    r = CLIENT.post(URL, json={**spec, "options": {"outliers": "snooping"}})
    assert r.status_code == 200, r.text[:400]
    doc = strict_json(r)
    # groups: the entry is group 0, observation k > 1 is group k − 1
    assert [x["group"] for x in doc["outliers"]["removed"]] == [BLUNDER - 1]
    removed = doc["observations"][BLUNDER]
    value = spec["observations"][BLUNDER]["value"]
    assert removed["removed"] and removed["std"] == pytest.approx(0.002 + 2e-6 * value,
                                                                 rel=1e-12)
    assert [o["group"] for o in doc["observations"]][:3] == [0, 0, 1]

"""Circle fit (seed ch. 33): exact recovery, the reference precision of a short arc, Monte
Carlo calibration of both representations, invariance under similarity, degeneracies, and
the API."""

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize, stats

from app.catalog_examples import CIRCLE2D_EXAMPLE as EXAMPLE
from app.main import app
from engine.covariance import build_covariance
from engine.errors import DegenerateConfiguration, NotEnoughObservations
from engine.groups import Groups
from engine.models.base import fit_point_model
from engine.models.circle2d import Circle2D

ARC = np.linspace(0.2, 0.8, 20)


def arc_points(c=(2.0, -1.0), r=5.0, t=ARC):
    return np.c_[c[0] + r * np.cos(t), c[1] + r * np.sin(t)]


def fit(P, sigma=0.01, **kw):
    n = len(P)
    return fit_point_model(Circle2D(), P, build_covariance(2 * n, Groups.uniform(n, 2),
                                                           sigma=sigma), **kw)


def test_exact_data_and_the_reference_precision_of_a_short_arc():
    r = fit(arc_points())
    np.testing.assert_allclose(r.values, [2.0, -1.0, 5.0], atol=1e-10)
    # independent: Σ = σ² (JᵀJ)⁻¹ with rows ∂(|p − c| − r)/∂(c, r) = [−e, −1]
    e = np.c_[np.cos(ARC), np.sin(ARC)]
    J = np.c_[-e, -np.ones(len(ARC))]
    S = 1e-4 * np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(r.covariance_theoretical, S, rtol=1e-8)
    # the seed notes' regression vector (ch. 33, derived): std and corr(x0, r)
    std = np.sqrt(np.diag(S))
    np.testing.assert_allclose(r.std, [0.133906, 0.073887, 0.149937], atol=1e-6)
    assert S[0, 2] / std[0] / std[2] == pytest.approx(-0.99890, abs=1e-5)
    seg = r.geometry["segment"]
    C = seg.covariance
    corr = C / np.sqrt(np.outer(np.diag(C), np.diag(C)))
    assert np.max(np.abs(corr - np.eye(3))) < 0.75          # well conditioned, unlike (c, r)
    assert seg["curvature"].value == pytest.approx(0.2)


def test_monte_carlo_calibration_of_circle_and_segment():
    rng = np.random.default_rng(33)
    truth = np.array([2.0, -1.0, 5.0])
    P0 = arc_points()
    ref = fit(P0)
    C_circle = ref.covariance_theoretical
    seg0 = ref.geometry["segment"]
    t0, n0 = seg0["tangent_point"], seg0["normal"]
    C_seg = seg0.covariance
    K = 300
    est, segs, vf = [], [], []
    for _ in range(K):
        r = fit(P0 + rng.normal(0, 0.01, P0.shape))
        c, rad = r.values[:2], r.values[2]
        u = t0 - c                                       # the segment at the fixed reference
        T = c + rad * u / np.linalg.norm(u)
        n = -u / np.linalg.norm(u)
        est.append(r.values)
        segs.append([n0 @ (T - t0), np.arctan2(-n[0], n[1]), 1 / rad])
        vf.append(r.variance_factor.estimate)
    est, segs = np.array(est), np.array(segs)
    R = len(P0) - 3
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], K * R) / (K * R)
    assert lo < np.mean(vf) < hi
    for X, C, mean in ((est, C_circle, truth), (segs, C_seg, segs.mean(axis=0))):
        L = np.linalg.cholesky(C)
        z = np.linalg.solve(L, (X - mean).T)
        dof = K * 3 - (0 if mean is truth else 3)
        lo, hi = stats.chi2.ppf([0.0005, 0.9995], dof)
        assert lo < np.sum(z * z) < hi
    bias = est.mean(axis=0) - truth
    assert K * bias @ np.linalg.solve(C_circle, bias) < stats.chi2.ppf(0.999, 3)


def test_geometric_fit_agrees_with_an_independent_orthogonal_distance_fit():
    rng = np.random.default_rng(4)
    P = arc_points(t=np.linspace(0.0, 1.2, 15)) + rng.normal(0, 0.02, (15, 2))
    r = fit(P, sigma=0.02)
    ind = optimize.least_squares(lambda q: np.hypot(*(P - q[:2]).T) - q[2],
                                 [0, 0, 1], xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(r.values, ind.x, atol=1e-8)
    assert r.variance_factor.omega == pytest.approx(2 * ind.cost / 0.02**2, rel=1e-8)


@settings(max_examples=20, deadline=None)
@given(angle=st.floats(-np.pi, np.pi), scale=st.floats(0.1, 10.0),
       shift=st.tuples(st.floats(-100, 100), st.floats(-100, 100)), seed=st.integers(0, 999))
def test_a_similarity_of_the_points_moves_the_circle_alike(angle, scale, shift, seed):
    rng = np.random.default_rng(seed)
    P = arc_points(t=np.linspace(0, 2.0, 12)) + rng.normal(0, 0.01, (12, 2))
    Rm = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    Q = scale * P @ Rm.T + np.array(shift)
    a, b = fit(P), fit(Q, sigma=0.01 * scale)
    np.testing.assert_allclose(b.values[:2], scale * Rm @ a.values[:2] + shift, atol=1e-7 * (
        1 + scale * 10))
    assert b.values[2] == pytest.approx(scale * a.values[2], rel=1e-8)
    assert b.variance_factor.estimate == pytest.approx(a.variance_factor.estimate, rel=1e-6)
    np.testing.assert_allclose(b.diagnostics.test_statistic, a.diagnostics.test_statistic,
                               rtol=1e-5, atol=1e-8)
    p = rng.permutation(12)
    c = fit(P[p])
    np.testing.assert_allclose(c.diagnostics.redundancy, a.diagnostics.redundancy[p], rtol=1e-8)


def test_degenerate_inputs_are_named():
    with pytest.raises(DegenerateConfiguration, match="collinear"):
        fit(np.c_[np.arange(5.0), 2 * np.arange(5.0) + 1])
    with pytest.raises(DegenerateConfiguration, match="coincide"):
        fit(np.ones((4, 2)))
    with pytest.raises(NotEnoughObservations):
        fit(arc_points()[:2])


def test_api_circle2d():
    client = TestClient(app)
    doc = client.post("/v1/fit/circle2d", json=EXAMPLE).json()
    P = np.array(EXAMPLE["points"])
    ind = optimize.least_squares(lambda q: np.hypot(*(P - q[:2]).T) - q[2], [0, 0, 1],
                                 xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(doc["parameters"]["values"], ind.x, atol=1e-7)
    circle = doc["geometry"]["circle"]
    assert circle["radius"]["value"] == pytest.approx(ind.x[2], abs=1e-7)
    assert circle["order"] == ["center[0]", "center[1]", "radius"]
    np.testing.assert_allclose(circle["covariance"]["theoretical"],
                               doc["covariance"]["theoretical"], rtol=1e-12)
    assert set(doc["representation"]) == {"parameters", "circle", "segment"}
    assert len(doc["diagnostics"]) == len(P)
    bad = client.post("/v1/fit/circle2d", json={"points": [[0, 0], [1, 1], [2, 2], [3, 3]]})
    assert bad.status_code == 422 and bad.json()["code"] == "degenerate_configuration"
    bad = client.post("/v1/fit/circle2d", json={"points": [[0, 0], [1, 1]]})
    assert bad.json()["code"] == "not_enough_observations"
    bad = client.post("/v1/fit/circle2d", json={**EXAMPLE, "covariance": {"sigmas": [0.1]}})
    assert bad.json()["code"] == "invalid_input"
    assert bad.json()["errors"][0]["path"] == "covariance.sigmas"

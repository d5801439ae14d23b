"""Cylinder through 3-D points (engine/models/cylinder3d.py): the axis as a line in space with
four degrees of freedom (point closest to the origin and unit direction), Jacobians by finite
differences, an independent orthogonal-distance fit, Monte Carlo calibration, degeneracies and
the three generated routes (fit, design, check)."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import optimize, stats

from app.main import app
from engine.errors import DegenerateConfiguration, NotEnoughObservations
from engine.manifolds import skew, tangent_basis
from engine.models.cylinder3d import AxisLine, Cylinder3D, direct_cylinder, fit_cylinder3d
from tests.test_plane3d import cov_blocks, cov_sigma, random_blocks, whitened_sum

H = 1e-6
D_TRUE = np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9])
C_TRUE = np.array([2.0, 1.0, -0.5])            # a point of the axis (not the closest one)
Z_TRUE = C_TRUE - (C_TRUE @ D_TRUE) * D_TRUE   # the axis point closest to the origin
R_TRUE = 0.8
X_TRUE = np.r_[Z_TRUE, D_TRUE, R_TRUE]


def surface_points(I=20, arc=2.5, length=2.0, seed=0, d=D_TRUE, c=C_TRUE, r=R_TRUE):
    """Points on the cylinder: ``arc`` radians of the section, ``length`` along the axis."""
    rng = np.random.default_rng(seed)
    e1, e2 = tangent_basis(d).T
    t = rng.uniform(-length / 2, length / 2, I)
    th = rng.uniform(0, arc, I)
    return c + np.outer(t, d) + r * (np.outer(np.cos(th), e1) + np.outer(np.sin(th), e2))


def noisy(P, S, rng):
    return P + np.einsum("iab,ib->ia", np.linalg.cholesky(S), rng.normal(size=P.shape))


def reduced(x, truth=X_TRUE):
    """The estimate's deviation from the truth in five minimal coordinates (first order):
    [Tᵀ(Ẑ − Z), Tᵀ(d̂ − d), r̂ − r] with T a basis of d⊥ at the truth."""
    T = tangent_basis(truth[3:6])
    return np.r_[T.T @ (x[:3] - truth[:3]), T.T @ (x[3:6] - truth[3:6]), x[6] - truth[6]]


def reduction(truth=X_TRUE):
    T = tangent_basis(truth[3:6])
    J = np.zeros((5, 7))
    J[:2, :3] = T.T
    J[2:4, 3:6] = T.T
    J[4, 6] = 1.0
    return J


def test_axis_line_update_keeps_the_gauge_and_its_jacobian_by_finite_differences():
    block = AxisLine()
    x = block.normalise(np.r_[C_TRUE, 2 * D_TRUE])      # not yet on the manifold
    np.testing.assert_allclose(x, X_TRUE[:6], atol=1e-15)
    delta = np.array([0.1, -0.2, 0.3, 0.05])
    y = block.plus(x, delta)
    assert np.linalg.norm(y[3:]) == pytest.approx(1.0, abs=1e-15)
    assert abs(y[:3] @ y[3:]) < 1e-14
    fd = np.stack([(block.plus(x, H * e) - block.plus(x, -H * e)) / (2 * H)
                   for e in np.eye(4)], axis=1)
    np.testing.assert_allclose(block.ambient_jacobian(x), fd, atol=1e-8)
    assert np.linalg.matrix_rank(block.ambient_jacobian(x)) == 4


def test_constraint_jacobians_by_finite_differences_along_the_manifold():
    rng = np.random.default_rng(3)
    model = Cylinder3D()
    space = model.space()
    x = X_TRUE
    Y = rng.normal(size=(6, 3)) * 3
    fd = np.stack([(model.constraint(space.plus(x, H * e), Y)
                    - model.constraint(space.plus(x, -H * e), Y)) / (2 * H)
                   for e in np.eye(space.tangent_size)], axis=-1)
    np.testing.assert_allclose(model.jacobian_x(x, Y) @ space.ambient_jacobian(x), fd,
                               atol=1e-8)
    fy = np.stack([(model.constraint(x, Y + H * E) - model.constraint(x, Y - H * E)) / (2 * H)
                   for E in [np.outer(np.ones(6), e) for e in np.eye(3)]], axis=-1)
    np.testing.assert_allclose(model.jacobian_y(x, Y), fy, atol=1e-8)
    # the constraint is the distance to the surface: independent formula |(p − C) × d| − r
    np.testing.assert_allclose(model.constraint(x, Y)[:, 0],
                               np.linalg.norm(np.cross(Y - C_TRUE, D_TRUE), axis=1) - R_TRUE,
                               atol=1e-12)


def test_exact_data_the_direct_solution_and_the_fit():
    P = surface_points()
    np.testing.assert_allclose(direct_cylinder(P), X_TRUE, atol=1e-5)   # a start: grid-limited
    r = fit_cylinder3d(P, cov_blocks(random_blocks(len(P))))
    np.testing.assert_allclose(r.values, X_TRUE, atol=1e-10)
    assert r.variance_factor.redundancy == len(P) - 5
    assert r.variance_factor.omega < 1e-16
    C = r.covariance_theoretical
    # rank 5: null space [d; 0; 0] and [0; d; 0] (the gauge Zᵀd = 0 and |d| = 1)
    assert np.linalg.matrix_rank(C, tol=1e-9 * np.abs(C).max()) == 5
    np.testing.assert_allclose(C[:, 3:6] @ D_TRUE, 0, atol=1e-14)
    # short arc, long axis, other direction: the direct search still finds it
    d2 = np.array([1.0, 0.2, -0.1]) / np.linalg.norm([1.0, 0.2, -0.1])
    P2 = surface_points(15, arc=1.2, length=6.0, seed=2, d=d2, c=np.array([0.0, 5.0, 1.0]),
                        r=3.0)
    x2 = fit_cylinder3d(P2, cov_sigma(15, 0.001)).values
    np.testing.assert_allclose(x2[3:6], d2, atol=1e-9)
    assert x2[6] == pytest.approx(3.0, abs=1e-9)


def _independent_fit(P, x0):
    """Orthogonal-distance fit in another parameterisation: d(θ, φ) in spherical angles,
    Z = a e_θ + b e_φ in the plane across d, radius r (scipy's least squares)."""
    def line(q):
        th, ph, a, b = q[:4]
        d = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
        e1 = np.array([np.cos(th) * np.cos(ph), np.cos(th) * np.sin(ph), -np.sin(th)])
        return a * e1 + b * np.cross(d, e1), d

    def res(q):
        z, d = line(q)
        return np.linalg.norm(np.cross(P - z, d), axis=1) - q[4]

    def full(q):
        z, d = line(q)
        return np.r_[z, d, q[4]]

    d0 = x0[3:6]
    th, ph = np.arccos(d0[2]), np.arctan2(d0[1], d0[0])
    e1 = np.array([np.cos(th) * np.cos(ph), np.cos(th) * np.sin(ph), -np.sin(th)])
    q0 = np.r_[th, ph, x0[:3] @ e1, x0[:3] @ np.cross(d0, e1), x0[6]]
    sol = optimize.least_squares(res, q0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    F = np.stack([(full(sol.x + H * e) - full(sol.x - H * e)) / (2 * H) for e in np.eye(5)],
                 axis=1)
    return full(sol.x), sol, F


def test_isotropic_fit_agrees_with_an_independent_orthogonal_distance_fit():
    sigma = 0.01
    P = surface_points(seed=6) + np.random.default_rng(6).normal(0, sigma, (20, 3))
    r = fit_cylinder3d(P, cov_sigma(20, sigma))
    x, sol, F = _independent_fit(P, X_TRUE)
    np.testing.assert_allclose(r.values, x, atol=1e-8)
    assert r.variance_factor.omega == pytest.approx(2 * sol.cost / sigma ** 2, rel=1e-7)
    # covariance: σ²(JᵀJ)⁻¹ of the five independent parameters, mapped to [Z, d, r]
    C = F @ (sigma ** 2 * np.linalg.inv(sol.jac.T @ sol.jac)) @ F.T
    np.testing.assert_allclose(r.covariance_theoretical, C, rtol=2e-4, atol=1e-12)
    dist = np.linalg.norm(np.cross(P - x[:3], x[3:6]), axis=1) - x[6]
    cyl = r.geometry.cylindricity
    assert cyl["rms_distance"] == pytest.approx(np.sqrt(np.mean(dist ** 2)), rel=1e-7)
    assert cyl["redundancy"] == 15


def axis_quantities(x, ref):
    z, d, r = x[:3], x[3:6] / np.linalg.norm(x[3:6]), x[6]
    z = z - (z @ d) * d
    return np.r_[z + ((ref - z) @ d) * d, d, r]


def plucker_quantities(x):
    z, d = x[:3], x[3:6]
    return np.r_[d, np.cross(z, d)]


def test_geometry_blocks_by_finite_differences():
    S = random_blocks(20, seed=4)
    P = noisy(surface_points(seed=4), S, np.random.default_rng(4))
    r = fit_cylinder3d(P, cov_blocks(S))
    g = r.geometry
    x, C = r.values, r.covariance_theoretical
    ref = g["axis"]["reference"]
    np.testing.assert_allclose(ref, r.fitted.reshape(-1, 3).mean(axis=0), atol=1e-12)
    for name, f in (("axis", lambda v: axis_quantities(v, ref)),
                    ("plucker", plucker_quantities)):
        fd = np.stack([(f(x + H * e) - f(x - H * e)) / (2 * H) for e in np.eye(7)], axis=1)
        # along the manifold only: C's range lies in the tangent space
        np.testing.assert_allclose(g[name].covariance, fd @ C @ fd.T,
                                   rtol=1e-5, atol=1e-13)
    np.testing.assert_allclose(g["plucker"]["moment"].value, np.cross(x[:3], x[3:6]), atol=1e-14)
    np.testing.assert_allclose(skew(x[3:6]) @ x[:3], -g["plucker"]["moment"].value, atol=1e-14)


@pytest.mark.slow      # ~9 s on a loaded 2-core machine
def test_monte_carlo_calibration_of_the_cylinder_and_its_axis():
    rng = np.random.default_rng(23)
    I, K = 20, 250
    S = random_blocks(I, seed=24, sigma=0.005)
    cov = cov_blocks(S)
    P0 = surface_points(I, seed=25)
    ref = fit_cylinder3d(P0, cov)
    J = reduction()
    C5 = J @ ref.covariance_theoretical @ J.T
    est, vf = [], []
    for _ in range(K):
        r = fit_cylinder3d(noisy(P0, S, rng), cov, start=X_TRUE)
        est.append(reduced(r.values))
        vf.append(r.variance_factor.estimate)
    est = np.array(est)
    R = I - 5
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], K * R) / (K * R)
    assert lo < np.mean(vf) < hi
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], 5 * K)
    assert lo < whitened_sum(est, C5) < hi
    bias = est.mean(axis=0)
    assert K * bias @ np.linalg.solve(C5, bias) < stats.chi2.ppf(0.999, 5)


def test_degenerate_inputs_are_named():
    P = surface_points()
    with pytest.raises(NotEnoughObservations):
        fit_cylinder3d(P[:4])
    flat = np.c_[P[:, :2], np.zeros(len(P))]
    with pytest.raises(DegenerateConfiguration, match="coplanar"):
        fit_cylinder3d(flat)
    line = np.outer(np.arange(8.0), D_TRUE)
    with pytest.raises(DegenerateConfiguration, match="collinear"):
        fit_cylinder3d(line)


client = TestClient(app)


def test_api_fit_design_and_check_of_cylinder3d():
    from app.catalog import POINT_MODELS

    example = POINT_MODELS["cylinder3d"].examples[0].value
    resp = client.post("/v1/fit/cylinder3d", json=example)
    assert resp.status_code == 200, resp.text
    doc = resp.json()
    assert doc["parameters"]["names"] == list(Cylinder3D.parameter_names)
    assert set(doc["geometry"]) == {"model", "cylinder", "axis", "plucker", "start", "cylindricity"}
    assert doc["geometry"]["cylindricity"]["redundancy"] == len(example["points"]) - 5
    design = client.post("/v1/design/cylinder3d",
                         json=POINT_MODELS["cylinder3d"].design_example.value)
    assert design.status_code == 200, design.text
    assert design.json()["redundancy"] == len(POINT_MODELS["cylinder3d"]
                                              .design_example.value["points"]) - 5
    check = client.post("/v1/check/monte-carlo", json={
        "catalog": {"model": "cylinder3d", **example}, "samples": 20, "seed": 1})
    assert check.status_code == 200, check.text
    assert check.json()["samples"]["used"] == 20
    flat = {"points": [[x, y, 0.0] for x in range(3) for y in range(3)]}
    bad = client.post("/v1/fit/cylinder3d", json=flat)
    assert bad.status_code == 422 and bad.json()["code"] == "degenerate_configuration"

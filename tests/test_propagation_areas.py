"""Areas and volumes (seed ch. 25): the notes' reference values, gradients against finite
differences of independent formulas, Monte Carlo of σ_A with correlated x/y (where the printed
(25.8) fails), the exact second-order variance on the notes' circle (where first order is
rejected), the UV-sphere volume, mesh degeneracies and the API."""

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from app.main import app
from engine.errors import DegenerateConfiguration, InvalidInput
from engine.propagation.areas import polygon_area, polyhedron_volume
from engine.propagation.common import point_covariance
from schemas.propagation import BOX, BOX_FACES, POLYGON_EXAMPLE, VOLUME_EXAMPLE

client = TestClient(app)
PENTAGON = np.array([(0, 0), (4, 0), (5, 3), (2, 5), (-1, 2)], dtype=float)
ALPHA = 0.001


def shoelace(P):
    """Independent area: sum of the signed triangles (p0, pi, pi+1)."""
    d = P[1:] - P[0]
    return 0.5 * float(np.sum(d[:-1, 0] * d[1:, 1] - d[:-1, 1] * d[1:, 0]))


def tetra_volume(V, F):
    """Independent volume: signed tetrahedra (origin, face) via determinants."""
    return float(sum(np.linalg.det(V[f]) for f in F)) / 6.0


def variance_test(x, variance, alpha=ALPHA):
    """Two-sided test of the sample variance of (nearly Gaussian) x: (K−1)s²/σ² ~ χ²(K−1)."""
    K = len(x)
    q = (K - 1) * np.var(x, ddof=1) / variance
    p = 2 * min(stats.chi2.cdf(q, K - 1), stats.chi2.sf(q, K - 1))
    return p >= alpha, p


def uv_sphere(n_lon=40, n_lat=20, R=1.0):
    """n_lon·(n_lat − 1) + 2 vertices (762 for 40 × 20, the notes' mesh), outward faces."""
    V = [[0.0, 0.0, R]]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * np.pi * j / n_lon
            V.append([R * np.sin(th) * np.cos(ph), R * np.sin(th) * np.sin(ph), R * np.cos(th)])
    V.append([0.0, 0.0, -R])
    south = len(V) - 1

    def idx(i, j):
        return 1 + (i - 1) * n_lon + j % n_lon

    F = [[0, idx(1, j), idx(1, j + 1)] for j in range(n_lon)]
    for i in range(1, n_lat - 1):
        for j in range(n_lon):
            a, b, c, d = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
            F += [[a, b, c], [a, c, d]]
    F += [[south, idx(n_lat - 1, j + 1), idx(n_lat - 1, j)] for j in range(n_lon)]
    return np.array(V), np.array(F)


# -- polygons -----------------------------------------------------------------------------------
def test_reference_values_of_the_notes():
    # rectangle 3 × 4, σ = 0.1: σ_A = d σ with the diagonal d = 5 (25.15)
    r = polygon_area([(0, 0), (3, 0), (3, 4), (0, 4)], point_covariance(4, 2, sigma=0.1))
    assert r.value == pytest.approx(12.0)
    assert r.std[0] == pytest.approx(0.5, rel=1e-12)
    # pentagon: A = 20, σ_A = 0.628490 (25.11)
    r = polygon_area(PENTAGON, point_covariance(5, 2, sigma=0.1))
    assert r.value == pytest.approx(20.0)
    assert r.std[0] == pytest.approx(0.628490, abs=5e-7)
    assert r.extras["approximations"]["chords_25_11"] == pytest.approx(r.std[0], rel=1e-12)
    # clockwise order: the sign flips, σ does not
    cw = polygon_area(PENTAGON[::-1], point_covariance(5, 2, sigma=0.1))
    assert cw.value == pytest.approx(-20.0) and cw.extras["orientation"] == "clockwise"
    assert cw.std[0] == pytest.approx(r.std[0])


def test_gradient_against_finite_differences_of_an_independent_area():
    rng = np.random.default_rng(25)
    P = rng.normal(size=(9, 2)) * 3
    r = polygon_area(P, point_covariance(9, 2, sigma=1.0))
    assert r.value == pytest.approx(shoelace(P), rel=1e-12)
    h = 1e-6
    g = np.empty(18)
    for k in range(18):
        d = np.zeros(18)
        d[k] = h
        g[k] = (shoelace(P + d.reshape(9, 2)) - shoelace(P - d.reshape(9, 2))) / (2 * h)
    np.testing.assert_allclose(r.jacobian[0], g, atol=1e-8)


def test_correlated_x_y_monte_carlo_and_the_printed_25_8_fails():
    """With x–y correlation the sign of ∂A/∂y matters: corrected (25.8) matches the Monte
    Carlo variance, the printed ½(x_{i+1} − x_{i−1}) does not."""
    rng = np.random.default_rng(258)
    n = 5
    B = np.array([[1.0, 0.9], [0.9, 1.0]]) * 0.01**2
    cov = point_covariance(n, 2, blocks=[B] * n)
    r = polygon_area(PENTAGON, cov)
    X = PENTAGON + rng.multivariate_normal(np.zeros(2), B, size=(20000, n))
    A = 0.5 * np.sum(X[..., 0] * (np.roll(X[..., 1], -1, 1) - np.roll(X[..., 1], 1, 1)), 1)
    ok, p = variance_test(A, r.covariance[0, 0])
    assert ok, p
    printed = r.jacobian[0].copy()
    printed[1::2] *= -1
    wrong = float(printed @ cov.matrix() @ printed)
    assert abs(wrong / r.covariance[0, 0] - 1) > 0.1
    assert not variance_test(A, wrong)[0]


@pytest.mark.slow  # a Monte Carlo run
def test_second_order_variance_on_the_notes_circle():
    """Circle r = 10, n = 200, σ = 0.1: first order 0.444215 (25.11), exact Gaussian
    √(0.444215² + nσ⁴/2) = 0.4553 (the notes: MC 0.4567). Monte Carlo rejects the first-order
    value and accepts the second-order one."""
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    P = np.c_[10 * np.cos(t), 10 * np.sin(t)]
    r = polygon_area(P, point_covariance(200, 2, sigma=0.1))
    assert r.std[0] == pytest.approx(0.444215, abs=1e-6)
    second = r.extras["second_order"]
    assert second["std"] == pytest.approx(np.sqrt(0.444215**2 + 200 * 0.1**4 / 2), abs=1e-6)
    assert second["bias"] == pytest.approx(0.0, abs=1e-15)
    assert r.extras["approximations"]["perimeter_25_14"] == pytest.approx(
        2 * 200 * 10 * np.sin(np.pi / 200) * 0.1 / np.sqrt(200))
    rng = np.random.default_rng(2514)
    A = np.empty(40000)
    for k in range(0, 40000, 10000):
        X = P + rng.normal(0, 0.1, size=(10000, 200, 2))
        A[k:k + 10000] = 0.5 * np.sum(X[..., 0] * (np.roll(X[..., 1], -1, 1)
                                                   - np.roll(X[..., 1], 1, 1)), 1)
    assert variance_test(A, second["variance"])[0]
    assert not variance_test(A, r.covariance[0, 0])[0]


def test_second_order_bias_with_correlations_between_vertices():
    """Cov(x_i, y_{i+1}) ≠ 0 gives E(A) − A = ½ tr(HΣ) = ½ Σ (σ_{x_i y_{i+1}} − σ_{x_{i+1} y_i})."""
    rng = np.random.default_rng(2510)
    P = np.array([(0.0, 0.0), (2.0, 0.0), (1.0, 1.5)])
    S = np.diag(np.full(6, 0.04))
    S[0, 3] = S[3, 0] = 0.03                                   # x0 with y1
    S[2, 5] = S[5, 2] = 0.03                                   # x1 with y2
    r = polygon_area(P, point_covariance(3, 2, matrix=S))
    assert r.extras["second_order"]["bias"] == pytest.approx(0.5 * (0.03 + 0.03))
    X = (P.ravel() + rng.multivariate_normal(np.zeros(6), S, size=200000)).reshape(-1, 3, 2)
    A = 0.5 * np.sum(X[..., 0] * (np.roll(X[..., 1], -1, 1) - np.roll(X[..., 1], 1, 1)), 1)
    sd = np.sqrt(r.extras["second_order"]["variance"] / len(A))
    z2 = (A.mean() - r.extras["second_order"]["mean"]) / sd
    z1 = (A.mean() - r.value) / sd
    assert abs(z2) < stats.norm.isf(ALPHA / 2) < abs(z1)
    assert variance_test(A, r.extras["second_order"]["variance"])[0]


@settings(max_examples=25, deadline=None)
@given(st.floats(-np.pi, np.pi), st.floats(-50, 50), st.floats(-50, 50),
       st.floats(0.2, 5.0))
def test_similarity_invariance(angle, tx, ty, scale):
    """A similarity x ↦ sQx + t multiplies A by s² and σ_A by s² when σ scales by s too."""
    Q = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    r = polygon_area(PENTAGON, point_covariance(5, 2, sigma=0.1))
    moved = polygon_area(scale * PENTAGON @ Q.T + [tx, ty],
                         point_covariance(5, 2, sigma=0.1 * scale))
    assert moved.value == pytest.approx(scale**2 * r.value, rel=1e-9)
    assert moved.std[0] == pytest.approx(scale**2 * r.std[0], rel=1e-9)
    assert moved.extras["second_order"]["std"] == pytest.approx(
        scale**2 * r.extras["second_order"]["std"], rel=1e-9)


# -- volumes -------------------------------------------------------------------------------------
def test_box_and_the_notes_uv_sphere():
    V, F = np.array(BOX, dtype=float), np.array(BOX_FACES)
    r = polyhedron_volume(V, F, point_covariance(8, 3, sigma=0.005))
    assert r.value == pytest.approx(3.0) and r.extras["orientation"] == "outward"
    assert r.extras["surface_area"] == pytest.approx(2 * (3 + 2 + 1.5))
    # translation invariance of a closed surface: the gradients add up to 0
    assert np.abs(r.jacobian[0].reshape(8, 3).sum(0)).max() < 1e-14
    inward = polyhedron_volume(V, F[:, ::-1], point_covariance(8, 3, sigma=0.005))
    assert inward.value == pytest.approx(-3.0) and inward.extras["orientation"] == "inward"
    # the notes: R = 1, 762 vertices, S = 12.50, σ = 0.01: (25.21) 0.004529, exact 0.004888
    V, F = uv_sphere()
    r = polyhedron_volume(V, F, point_covariance(len(V), 3, sigma=0.01))
    assert len(V) == 762
    assert r.extras["surface_area"] == pytest.approx(12.50, abs=0.005)
    assert r.extras["approximations"]["surface_25_21"] == pytest.approx(0.004529, abs=5e-7)
    assert r.std[0] == pytest.approx(0.004888, abs=5e-7)
    assert r.value == pytest.approx(tetra_volume(V, F), rel=1e-12)


def test_volume_gradient_and_monte_carlo_with_anisotropic_vertices():
    rng = np.random.default_rng(2516)
    V, F = uv_sphere(8, 5, R=2.0)
    V = V * [1.0, 0.7, 1.3] + rng.normal(0, 0.05, V.shape)       # an irregular closed mesh
    n = len(V)
    h = 1e-6
    r = polyhedron_volume(V, F, point_covariance(n, 3, sigma=1.0))
    g = np.empty(3 * n)
    for k in range(3 * n):
        d = np.zeros(3 * n)
        d[k] = h
        g[k] = (tetra_volume(V + d.reshape(n, 3), F) - tetra_volume(V - d.reshape(n, 3), F)) / (
            2 * h)
    np.testing.assert_allclose(r.jacobian[0], g, atol=1e-8)
    L = rng.normal(size=(n, 3, 3)) * 0.003
    blocks = L @ np.swapaxes(L, 1, 2)
    r = polyhedron_volume(V, F, point_covariance(n, 3, blocks=blocks))
    E = np.einsum("nij,knj->kni", np.linalg.cholesky(blocks + 1e-15 * np.eye(3)),
                  rng.normal(size=(5000, n, 3)))
    X = V + E
    a, b, c = X[:, F[:, 0]], X[:, F[:, 1]], X[:, F[:, 2]]
    vols = np.einsum("kfi,kfi->k", a, np.cross(b, c)) / 6
    assert variance_test(vols, r.covariance[0, 0])[0]


def test_mesh_degeneracies():
    V, F = np.array(BOX, dtype=float), np.array(BOX_FACES)
    cov = point_covariance(8, 3, sigma=0.01)
    with pytest.raises(DegenerateConfiguration, match="not closed") as e:
        polyhedron_volume(V, F[:-1], cov)
    assert e.value.path[0] == "faces"
    flipped = F.copy()
    flipped[3] = flipped[3, ::-1]
    with pytest.raises(DegenerateConfiguration, match="same direction"):
        polyhedron_volume(V, flipped, cov)
    bad = F.copy()
    bad[5, 1] = 8
    with pytest.raises(InvalidInput) as e:
        polyhedron_volume(V, bad, cov)
    assert e.value.path == ("faces", 5)
    bad[5, 1] = bad[5, 0]
    with pytest.raises(DegenerateConfiguration, match="repeats"):
        polyhedron_volume(V, bad, cov)
    with pytest.raises(DegenerateConfiguration, match="at least 3"):
        polygon_area([(0, 0), (1, 1)], point_covariance(2, 2, sigma=0.1))


# -- API -----------------------------------------------------------------------------------------
def test_api_examples_and_errors():
    r = client.post("/v1/propagate/area", json=POLYGON_EXAMPLE)
    assert r.status_code == 200
    doc = r.json()
    assert doc["value"] == pytest.approx(20.0) and doc["std"][0] == pytest.approx(0.628490,
                                                                                  abs=5e-7)
    assert "second_order" in doc and "point-major" in doc["representation"]
    r = client.post("/v1/propagate/area", json=VOLUME_EXAMPLE)
    assert r.status_code == 200 and r.json()["value"] == pytest.approx(3.0)
    blocks = [[[1e-4, 0], [0, 1e-4]]] * 5
    blocks[3] = [[1e-4, 2e-4], [2e-4, 1e-4]]
    cases = [
        ({"vertices": POLYGON_EXAMPLE["vertices"], "covariance": {"blocks": blocks}},
         "invalid_covariance", "covariance.blocks[3]"),
        ({"vertices": POLYGON_EXAMPLE["vertices"], "covariance": {"blocks": blocks[:4]}},
         "invalid_input", "covariance.blocks"),
        ({"vertices": POLYGON_EXAMPLE["vertices"], "covariance": {"matrix": np.eye(9).tolist()}},
         "invalid_input", "covariance.matrix"),
        ({"vertices": POLYGON_EXAMPLE["vertices"], "covariance": {"sigma": -1}},
         "invalid_covariance", "covariance.sigma"),
        ({"vertices": BOX, "faces": BOX_FACES[:-1], "covariance": {"sigma": 0.01}},
         "degenerate_configuration", "faces[2]"),
        ({"vertices": BOX, "covariance": {"sigma": 0.01}}, "invalid_input", "vertices[0]"),
        ({"vertices": POLYGON_EXAMPLE["vertices"], "covariance": {"sigma": 0.1, "sigmas": [1]}},
         "validation_error", "covariance"),
    ]
    for body, code, path in cases:
        r = client.post("/v1/propagate/area", json=body)
        assert r.status_code == 422, r.text
        doc = r.json()
        assert doc["code"] == code, r.text
        assert path in [e["path"] for e in doc.get("errors", [])], r.text

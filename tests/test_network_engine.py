"""Geodetic network model (issue 7): closed-form levelling, seed ch. 15 / 17 reference values,
an independent dense computation of a braced quadrilateral, free networks against the dense
pseudo-inverse and S-transformation, sparse = dense, datum invariance, Monte Carlo, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import linalg

from engine import monte_carlo
from engine.errors import DegenerateConfiguration, InvalidInput, RankDeficient
from engine.network import adjust_network
from engine.stats import TestLevels
from tests.oracle import naive_diagnostics

GON = np.pi / 200


# -- helpers ----------------------------------------------------------------------------------
def _levelling(points, edges, fixed=(), std=None, datum=None, coords=(), relative=None):
    """edges: (from, to, value[, std]); coords: (point, value, std)."""
    obs = []
    for e in edges:
        o = {"type": "height_difference", "from": e[0], "to": e[1], "value": e[2]}
        if len(e) > 3:
            o["std"] = e[3]
        obs.append(o)
    for p, val, s in coords:
        obs.append({"type": "coordinates", "point": p, "value": [val], "std": [s]})
    spec = {"dimension": 1, "points": [{"name": n, "coordinates": [h], "fixed": n in fixed}
                                       for n, h in points],
            "observations": obs}
    if std is not None:
        spec["std_models"] = {"height_difference": std}
    if datum is not None:
        spec["datum"] = {"points": datum}
    if relative is not None:
        spec["relative"] = relative
    return spec


def _azimuth(a, b):
    return np.arctan2(b[0] - a[0], b[1] - a[1])


def _plane(true, approx, fixed=(), distances=(), directions=(), sigma_d=0.002,
           sigma_r=0.0005, datum=None, solver=None, rng=None, noise=True):
    """2D network spec; directions (station, to) with one set per station, values in gon
    with an orientation of 10 gon per station index."""
    rng = rng or np.random.default_rng(0)
    names = list(true)
    obs = []
    for a, b in distances:
        d = np.hypot(*(np.subtract(true[b], true[a])))
        obs.append({"type": "distance", "from": a, "to": b,
                    "value": float(d + (rng.normal(0, sigma_d) if noise else 0.0))})
    for s, b in directions:
        r = (_azimuth(true[s], true[b]) - 10 * GON * names.index(s)) / GON
        obs.append({"type": "direction", "station": s, "to": b,
                    "value": float(np.mod(r, 400) + (rng.normal(0, sigma_r) if noise else 0))})
    spec = {"dimension": 2, "angle_unit": "gon",
            "points": [{"name": n, "coordinates": list(approx[n]), "fixed": n in fixed}
                       for n in names],
            "observations": obs,
            "std_models": {"distance": {"a": sigma_d, "b": 0.0},
                           "direction": {"a": sigma_r, "b": 0.0}}}
    if datum is not None:
        spec["datum"] = {"points": datum}
    if solver is not None:
        spec["solver"] = solver
    return spec


QUAD = {"A": (0.0, 0.0), "B": (120.0, 8.0), "C": (130.0, 110.0), "D": (-6.0, 95.0)}
QUAD_APPROX = {"A": (0.0, 0.0), "B": (120.0, 8.0), "C": (130.04, 109.97), "D": (-6.03, 95.02)}
ALL_PAIRS = [("A", "B"), ("A", "C"), ("A", "D"), ("B", "C"), ("B", "D"), ("C", "D")]
ALL_DIRS = [(s, t) for s in QUAD for t in QUAD if s != t]


# -- independent dense oracle (its own observation equations, finite differences, lstsq) -----
class Oracle:
    """Distances and directions (one set per station) in 2D, parameters: free coordinates in
    point order, then the orientations in station order of first appearance."""

    def __init__(self, spec):
        self.names = [p["name"] for p in spec["points"]]
        self.X0 = np.array([p["coordinates"] for p in spec["points"]], float)
        self.free = [i for i, p in enumerate(spec["points"]) if not p.get("fixed")]
        self.obs = spec["observations"]
        self.stations = []
        for o in self.obs:
            if o["type"] == "direction" and o["station"] not in self.stations:
                self.stations.append(o["station"])
        self.l = np.array([o["value"] * (GON if o["type"] == "direction" else 1.0)
                           for o in self.obs])
        m = spec["std_models"]
        self.sigma = np.array([m["direction"]["a"] * GON if o["type"] == "direction"
                               else m["distance"]["a"] for o in self.obs])
        self.angular = np.array([o["type"] == "direction" for o in self.obs])

    def f(self, x):
        X = self.X0.copy()
        X[self.free] = x[: 2 * len(self.free)].reshape(-1, 2)
        ori = x[2 * len(self.free):]
        out = []
        for o in self.obs:
            if o["type"] == "distance":
                a, b = X[self.names.index(o["from"])], X[self.names.index(o["to"])]
                out.append(np.sqrt((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2))
            else:
                a, b = X[self.names.index(o["station"])], X[self.names.index(o["to"])]
                out.append(np.arctan2(b[0] - a[0], b[1] - a[1])
                           - ori[self.stations.index(o["station"])])
        return np.array(out)

    def v(self, x):
        v = self.f(x) - self.l
        v[self.angular] = (v[self.angular] + np.pi) % (2 * np.pi) - np.pi
        return v

    def jacobian(self, x):
        J = np.zeros((self.l.size, x.size))
        for j in range(x.size):
            h = 1e-6
            xp, xm = x.copy(), x.copy()
            xp[j] += h
            xm[j] -= h
            d = self.f(xp) - self.f(xm)
            J[:, j] = d / (2 * h)
        return J

    def start(self):
        x = np.concatenate([self.X0[self.free].ravel(), np.zeros(len(self.stations))])
        for k, s in enumerate(self.stations):
            rows = [i for i, o in enumerate(self.obs) if o["type"] == "direction"
                    and o["station"] == s]
            x[2 * len(self.free) + k] = np.mean(self.f(x)[rows] - self.l[rows])
        return x

    def solve(self):
        x = self.start()
        for _ in range(20):
            A = self.jacobian(x) / self.sigma[:, None]
            dx = np.linalg.lstsq(A, -self.v(x) / self.sigma, rcond=None)[0]
            x = x + dx
        return x


def _engine_points(res):
    return {n: res.coordinates[i] for i, n in enumerate(res.point_names)}


# -- levelling: closed forms ------------------------------------------------------------------
def test_levelling_loop_distributes_misclosure_in_proportion_to_the_variances():
    """A single loop with one fixed benchmark: one condition v1 + v2 + v3 = −w, so
    v_i = −w σ_i²/Σσ², r_i = σ_i²/Σσ², σ̂0² = w²/Σσ² (R = 1), every z_i = w/√Σσ², and
    var(h_B) = σ1²(σ2²+σ3²)/Σσ² (two independent paths)."""
    s = np.array([0.001, 0.0015, 0.002])
    l = np.array([1.234, -0.567, -0.6655])          # misclosure w = Σl = 0.0015
    w = l.sum()
    S = (s ** 2).sum()
    spec = _levelling([("A", 100.0), ("B", 101.2), ("C", 100.7)],
                      [("A", "B", l[0], s[0]), ("B", "C", l[1], s[1]), ("C", "A", l[2], s[2])],
                      fixed=("A",))
    r = adjust_network(spec)
    v = -w * s ** 2 / S
    np.testing.assert_allclose(r.residual, v, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(r.diagnostics.redundancy, s ** 2 / S, rtol=1e-9)
    assert r.variance_factor.redundancy == 1
    assert r.variance_factor.estimate == pytest.approx(w * w / S, rel=1e-9)
    np.testing.assert_allclose(r.diagnostics.test_statistic, w / np.sqrt(S), rtol=1e-9)
    hB = 100 + l[0] + v[0]
    np.testing.assert_allclose(r.coordinates[:, 0], [100.0, hB, hB + l[1] + v[1]], rtol=1e-12)
    assert r.covariance[1, 0, 0] == pytest.approx(s[0] ** 2 * (s[1] ** 2 + s[2] ** 2) / S,
                                                  rel=1e-9)
    assert r.covariance[0, 0, 0] == 0.0
    assert r.gauge is None


def test_levelling_quad_with_the_std_model_of_the_line_lengths():
    """σ = b·d (std model, d the levelling line's length): the misclosure goes in
    proportion to d²; var(h_C) = (σ1²+σ2²)(σ3²+σ4²)/Σσ²."""
    d = np.array([800.0, 1200.0, 500.0, 1500.0])
    b = 1e-6
    s = b * d
    l = np.array([0.512, 0.333, -0.401, -0.441])
    w = l.sum()
    S = (s ** 2).sum()
    spec = _levelling([("A", 10.0), ("B", 10.5), ("C", 10.8), ("D", 10.4)],
                      [("A", "B", l[0]), ("B", "C", l[1]), ("C", "D", l[2]), ("D", "A", l[3])],
                      fixed=("A",), std={"a": 0.0, "b": b})
    for o, di in zip(spec["observations"], d, strict=True):
        o["distance"] = di
    r = adjust_network(spec)
    np.testing.assert_allclose(r.residual, -w * s ** 2 / S, rtol=1e-9)
    np.testing.assert_allclose(r.observation_std, s, rtol=1e-12)
    np.testing.assert_allclose(r.diagnostics.redundancy, s ** 2 / S, rtol=1e-9)
    assert r.covariance[2, 0, 0] == pytest.approx(
        (s[0] ** 2 + s[1] ** 2) * (s[2] ** 2 + s[3] ** 2) / S, rel=1e-9)
    assert r.variance_factor.estimate == pytest.approx(w * w / S, rel=1e-9)


def test_seed_ch17_levelling_normal_equations():
    """Seed ch. 17 (notes): unit weights, d_ij = x_i − x_j on five edges, absolute heights of
    points 1 and 3; N⁻¹ = (1/24)[[16,12,8,12],[12,21,12,15],[8,12,16,12],[12,15,12,21]],
    x = (10, 12, 11, 13); redundancy numbers 1 − a N⁻¹ aᵀ from that N⁻¹."""
    Ninv = np.array([[16, 12, 8, 12], [12, 21, 12, 15], [8, 12, 16, 12],
                     [12, 15, 12, 21]]) / 24
    truth = np.array([10.0, 12, 11, 13])
    edges = [(1, 2), (1, 4), (2, 3), (2, 4), (3, 4)]
    spec = _levelling([(str(i + 1), truth[i] + 0.3 * (-1) ** i) for i in range(4)],
                      [(str(j), str(i), truth[i - 1] - truth[j - 1], 1.0) for i, j in edges],
                      coords=[("1", 10.0, 1.0), ("3", 11.0, 1.0)],
                      relative=[["1", "3"], ["2", "4"]])
    r = adjust_network(spec)
    assert r.gauge is None
    np.testing.assert_allclose(r.coordinates[:, 0], truth, atol=1e-12)
    np.testing.assert_allclose(r.covariance[:, 0, 0], np.diag(Ninv), rtol=1e-12)
    rel = [Ninv[0, 0] + Ninv[2, 2] - 2 * Ninv[0, 2], Ninv[1, 1] + Ninv[3, 3] - 2 * Ninv[1, 3]]
    np.testing.assert_allclose(r.relative_covariance[:, 0, 0], rel, rtol=1e-12)
    red = []
    for i, j in edges:
        a = np.zeros(4)
        a[i - 1], a[j - 1] = 1, -1
        red.append(1 - a @ Ninv @ a)
    red += [1 - Ninv[0, 0], 1 - Ninv[2, 2]]
    np.testing.assert_allclose(r.diagnostics.redundancy, red, rtol=1e-12)
    assert sum(red) == pytest.approx(3.0)


@pytest.mark.parametrize("datum, expected", [
    (None, np.array([[2, -1, -1], [-1, 2, -1], [-1, -1, 2]]) / 9),
    (["1"], np.array([[0, 0, 0], [0, 2, 1], [0, 1, 2]]) / 3),
    (["2", "3"], np.array([[9, 0, 0], [0, 3, -3], [0, -3, 3]]) / 18)])
def test_seed_ch15_K3_levelling_s_transformations(datum, expected):
    """Seed ch. 15 reference (notes): the free levelling triangle (N = K3 Laplacian) has
    pinv(N) as its minimum-norm covariance on all points, and the S-transforms to point 1 and
    to points 2, 3 given there; cross covariances checked through relative variances."""
    h0 = [5.0, 6.0, 7.0]
    spec = _levelling([("1", h0[0]), ("2", h0[1]), ("3", h0[2])],
                      [("1", "2", 1.01, 1.0), ("2", "3", 0.98, 1.0), ("3", "1", -2.02, 1.0)],
                      datum=datum, relative=[["1", "2"], ["2", "3"], ["1", "3"]])
    r = adjust_network(spec)
    assert r.gauge.defect == 1 and r.gauge.freedoms == ["height"]
    np.testing.assert_allclose(r.covariance[:, 0, 0], np.diag(expected), atol=1e-12)
    E = expected
    rel = [E[0, 0] + E[1, 1] - 2 * E[0, 1], E[1, 1] + E[2, 2] - 2 * E[1, 2],
           E[0, 0] + E[2, 2] - 2 * E[0, 2]]
    np.testing.assert_allclose(r.relative_covariance[:, 0, 0], rel, atol=1e-12)
    # minimum norm: the datum points' heights keep their mean
    dp = [0, 1, 2] if datum is None else [int(p) - 1 for p in datum]
    assert np.mean(r.coordinates[dp, 0] - np.array(h0)[dp]) == pytest.approx(0, abs=1e-12)
    # residuals: misclosure −0.03 shared equally (unit weights)
    np.testing.assert_allclose(r.residual, [0.01, 0.01, 0.01], atol=1e-12)


def test_levelling_fixed_benchmark_and_free_datum_give_the_same_residuals():
    pts = [("A", 0.0), ("B", 1.0), ("C", 2.1), ("D", 0.4)]
    edges = [("A", "B", 1.003, 0.002), ("B", "C", 1.1, 0.001), ("C", "D", -1.695, 0.003),
             ("D", "A", -0.401, 0.002), ("B", "D", -0.598, 0.002)]
    free = adjust_network(_levelling(pts, edges))
    fixed = adjust_network(_levelling(pts, edges, fixed=("C",)))
    for name in ("residual", "redundancy", "test_statistic", "mdb", "sensitivity"):
        a = getattr(free.diagnostics, name)
        b = getattr(fixed.diagnostics, name)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-14)
    assert free.variance_factor.estimate == pytest.approx(fixed.variance_factor.estimate,
                                                          rel=1e-9)


# -- braced quadrilateral against the independent dense computation --------------------------
def test_braced_quadrilateral_matches_an_independent_dense_computation():
    spec = _plane(QUAD, QUAD_APPROX, fixed=("A", "B"), distances=ALL_PAIRS,
                  directions=ALL_DIRS)
    res = adjust_network({**spec, "relative": [["A", "C"], ["C", "D"], ["A", "B"]]})
    orc = Oracle(spec)
    x = orc.solve()
    # coordinates and orientations
    got = np.concatenate([res.coordinates[2:].ravel(), res.orientation * GON])
    np.testing.assert_allclose(got[:4], x[:4], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.mod(got[4:] - x[4:] + np.pi, 2 * np.pi) - np.pi, 0,
                               atol=1e-11)
    # the linearised problem at the solution: dense N⁻¹, hat matrix, tests
    A = orc.jacobian(x)
    v = orc.v(x)
    Sigma = np.diag(orc.sigma ** 2)
    ref = naive_diagnostics(A, -v, Sigma, [[i] for i in range(v.size)], TestLevels().delta0)
    np.testing.assert_allclose(ref["v"], v, atol=1e-12)
    scale = np.where(orc.angular, GON, 1.0)
    np.testing.assert_allclose(res.residual * scale, v, atol=1e-10)
    np.testing.assert_allclose(res.diagnostics.redundancy, ref["redundancy"], atol=1e-7)
    z = -np.sign(v) * np.sqrt(ref["X"])
    np.testing.assert_allclose(res.diagnostics.test_statistic, z, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(res.diagnostics.mdb * scale, ref["mdb"], rtol=1e-6)
    Ninv = ref["Ninv"]
    np.testing.assert_allclose(res.covariance[2], Ninv[:2, :2], rtol=1e-6,
                               atol=1e-6 * np.abs(Ninv[:4, :4]).max())
    np.testing.assert_allclose(res.covariance[3], Ninv[2:4, 2:4], rtol=1e-6,
                               atol=1e-6 * np.abs(Ninv[:4, :4]).max())
    np.testing.assert_allclose(res.orientation_std * GON, np.sqrt(np.diag(Ninv)[4:]),
                               rtol=1e-6)
    D = np.hstack([np.eye(2), -np.eye(2)])
    tol = 1e-6 * np.abs(Ninv[:4, :4]).max()
    np.testing.assert_allclose(res.relative_covariance[0], Ninv[:2, :2], rtol=1e-6, atol=tol)
    np.testing.assert_allclose(res.relative_covariance[1], D @ Ninv[:4, :4] @ D.T, rtol=1e-6,
                               atol=tol)
    assert np.all(res.relative_covariance[2] == 0)               # two fixed points
    np.testing.assert_allclose(res.relative_difference[1], res.coordinates[3]
                               - res.coordinates[2], rtol=1e-15)
    R = v.size - x.size
    assert res.variance_factor.redundancy == R
    W = np.diag(1 / orc.sigma ** 2)
    assert res.variance_factor.estimate == pytest.approx(v @ W @ v / R, rel=1e-9)
    # standard ellipse of C from the dense block
    lam, V = np.linalg.eigh(Ninv[:2, :2])
    np.testing.assert_allclose(res.ellipses.semi_axes[2], np.sqrt(lam[::-1]), rtol=1e-6)
    az = np.mod(np.arctan2(V[0, 1], V[1, 1]), np.pi) / GON
    assert res.ellipses.azimuth[2] == pytest.approx(az, rel=1e-6)
    assert res.convergence.converged and res.solver["path"] == "dense"
    # per-observation output in request units (gon for directions)
    np.testing.assert_allclose(res.observed, [o["value"] for o in spec["observations"]],
                               rtol=1e-15)
    np.testing.assert_allclose(res.fitted - res.observed, res.residual, atol=1e-12)
    np.testing.assert_allclose(res.observation_std, np.where(orc.angular, 0.0005, 0.002),
                               rtol=1e-14)


# -- free networks: minimum norm against the dense pseudo-inverse / S-transformation ---------
FIVE = {"A": (0.0, 0.0), "B": (150.0, 20.0), "C": (170.0, 160.0), "D": (10.0, 140.0),
        "E": (80.0, 75.0)}
FIVE_APPROX = {k: (v[0] + 0.02 * i, v[1] - 0.03 * i) for i, (k, v) in enumerate(FIVE.items())}
FIVE_PAIRS = [("A", "B"), ("B", "C"), ("C", "D"), ("D", "A"), ("A", "E"), ("B", "E"),
              ("C", "E"), ("D", "E"), ("A", "C")]


def _dense_min_norm(orc, x, weights):
    """Σ' = S N⁺ Sᵀ, S = I − G(GᵀWG)⁻¹GᵀW with G the numerical null space of the dense
    Jacobian (no candidate freedoms), W = diag(weights)."""
    A = orc.jacobian(x) / orc.sigma[:, None]
    N = A.T @ A
    G = linalg.null_space(A, rcond=1e-6)       # finite differences: null to ~1e-9
    W = np.diag(weights)
    S = np.eye(x.size) - G @ np.linalg.solve(G.T @ W @ G, G.T @ W)
    return S @ np.linalg.pinv(N, rcond=1e-10) @ S.T, G, A


def test_free_distance_network_is_the_pseudo_inverse():
    spec = _plane(FIVE, FIVE_APPROX, distances=FIVE_PAIRS)
    res = adjust_network(spec)
    assert res.gauge.defect == 3
    assert res.gauge.freedoms == ["translation x", "translation y", "rotation"]
    orc = Oracle(spec)
    x = res.coordinates.ravel()
    A = orc.jacobian(x) / orc.sigma[:, None]
    Nplus = np.linalg.pinv(A.T @ A, rcond=1e-10)
    for i in range(5):
        np.testing.assert_allclose(res.covariance[i], Nplus[2 * i:2 * i + 2, 2 * i:2 * i + 2],
                                   rtol=1e-6, atol=1e-12)
    assert np.einsum("pii->", res.covariance) == pytest.approx(np.trace(Nplus), rel=1e-6)
    # the minimum-norm condition on the coordinates: Gᵀ(x̂ − x⁰) = 0 with G = null(A)
    G = linalg.null_space(A, rcond=1e-6)       # finite differences: null to ~1e-9
    assert G.shape[1] == 3
    x0 = np.array([FIVE_APPROX[n] for n in FIVE]).ravel()
    assert np.abs(G.T @ (x - x0)).max() < 1e-7 * np.abs(x - x0).max()
    # gauge-invariant: redundancy numbers from the pseudo-inverse
    h = np.einsum("ij,jk,ik->i", A, Nplus, A)
    np.testing.assert_allclose(res.diagnostics.redundancy, 1 - h, atol=1e-7)


@pytest.mark.parametrize("datum", [None, ["A", "C", "E"]])
def test_free_direction_network_is_the_dense_s_transform(datum):
    spec = _plane(FIVE, FIVE_APPROX, distances=FIVE_PAIRS,
                  directions=[(a, b) for a, b in FIVE_PAIRS] + [(b, a) for a, b in FIVE_PAIRS],
                  datum=datum)
    spec["relative"] = [["A", "C"], ["B", "E"]]
    res = adjust_network(spec)
    assert res.gauge.defect == 3 and "rotation" in res.gauge.freedoms
    orc = Oracle(spec)
    x = np.concatenate([res.coordinates.ravel(), res.orientation * GON])
    names = list(FIVE)
    dp = names if datum is None else datum
    w = np.zeros(x.size)
    for n in dp:
        i = names.index(n)
        w[2 * i:2 * i + 2] = 1.0
    Sig, G, _ = _dense_min_norm(orc, x, w)
    assert G.shape[1] == 3
    for i in range(5):
        np.testing.assert_allclose(res.covariance[i], Sig[2 * i:2 * i + 2, 2 * i:2 * i + 2],
                                   rtol=1e-6, atol=1e-13)
    np.testing.assert_allclose(res.orientation_std * GON, np.sqrt(np.diag(Sig)[10:]),
                               rtol=1e-6)
    for k, (a, b) in enumerate([("A", "C"), ("B", "E")]):
        ia, ib = names.index(a), names.index(b)
        D = np.zeros((2, x.size))
        D[:, 2 * ib:2 * ib + 2] = np.eye(2)
        D[:, 2 * ia:2 * ia + 2] -= np.eye(2)
        np.testing.assert_allclose(res.relative_covariance[k], D @ Sig @ D.T, rtol=1e-6)
    x0 = np.concatenate([np.array([FIVE_APPROX[n] for n in FIVE]).ravel(), np.zeros(5)])
    cond = G.T @ (w * (x - x0))
    assert np.abs(cond).max() < 1e-7 * np.abs(x[:10] - x0[:10]).max()
    # orientations follow the rotation: direction residuals as in the oracle's own equations
    np.testing.assert_allclose(res.residual * np.where(orc.angular, GON, 1.0), orc.v(x),
                               atol=1e-10)


def test_datum_invariance_of_residuals_and_diagnostics():
    dirs = [(a, b) for a, b in FIVE_PAIRS] + [(b, a) for a, b in FIVE_PAIRS]
    runs = [adjust_network(_plane(FIVE, FIVE_APPROX, distances=FIVE_PAIRS, directions=dirs,
                                  datum=d)) for d in (None, ["A", "C", "E"], ["B", "D"])]
    # a fixed point fixes the translations; the rotation keeps a minimum-norm datum
    runs.append(adjust_network(_plane(FIVE, FIVE_APPROX, fixed=("E",), distances=FIVE_PAIRS,
                                      directions=dirs)))
    assert runs[-1].gauge.defect == 1 and runs[-1].gauge.freedoms == ["rotation"]
    base = runs[0]
    for other in runs[1:]:
        for name in ("residual", "redundancy", "redundancy_min", "test_statistic", "mdb",
                     "sensitivity", "estimated_error"):
            ref = getattr(base.diagnostics, name)
            np.testing.assert_allclose(getattr(other.diagnostics, name), ref, rtol=0,
                                       atol=1e-9 * np.abs(ref).max(), err_msg=name)
        assert other.variance_factor.estimate == pytest.approx(base.variance_factor.estimate,
                                                               rel=1e-9)
    # gauge-dependent: the point covariances differ between the datums
    assert not np.allclose(runs[1].covariance, base.covariance, rtol=1e-3)


# -- sparse = dense on a medium network -------------------------------------------------------
def _grid_network(n_side, seed, solver):
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(n_side), np.arange(n_side)), -1).reshape(-1, 2) * 100.0
    P = g + rng.normal(0, 15, g.shape)
    true = {f"P{i}": tuple(p) for i, p in enumerate(P)}
    approx = {k: (v[0] + rng.normal(0, 0.05), v[1] + rng.normal(0, 0.05))
              for k, v in true.items()}
    names = list(true)
    pairs = [(names[i], names[j]) for i in range(len(P)) for j in range(i + 1, len(P))
             if np.hypot(*(P[j] - P[i])) < 160]
    dirs = pairs + [(b, a) for a, b in pairs]
    return _plane(true, approx, distances=pairs, directions=dirs, solver=solver, rng=rng)


def test_sparse_and_dense_paths_agree_on_a_medium_network():
    runs = {s: adjust_network({**_grid_network(9, 3, s), "relative": [["P0", "P80"]]})
            for s in ("dense", "sparse")}
    d, s = runs["dense"], runs["sparse"]
    assert d.solver["path"] == "dense" and s.solver["path"] == "sparse"
    assert 200 <= d.solver["unknowns"] <= 400
    np.testing.assert_allclose(s.coordinates, d.coordinates, rtol=0,
                               atol=1e-9 * d.std.max())
    np.testing.assert_allclose(s.covariance, d.covariance, rtol=1e-9,
                               atol=1e-9 * np.abs(d.covariance).max())
    np.testing.assert_allclose(s.relative_covariance, d.relative_covariance, rtol=1e-9)
    np.testing.assert_allclose(s.orientation_std, d.orientation_std, rtol=1e-9)
    for name in ("residual", "redundancy", "test_statistic", "mdb", "sensitivity"):
        ref = getattr(d.diagnostics, name)
        np.testing.assert_allclose(getattr(s.diagnostics, name), ref, rtol=0,
                                   atol=1e-9 * np.abs(ref).max(), err_msg=name)
    assert s.variance_factor.estimate == pytest.approx(d.variance_factor.estimate, rel=1e-9)


# -- Monte Carlo ------------------------------------------------------------------------------
def test_monte_carlo_free_network_variance_factor_and_point_covariances():
    """K = 200 simulated observation sets of a free 2D network (minimum-norm datum on all
    points, approximate coordinates fixed): the mean σ̂0² is 1 (F(K·R, ∞)) and the scatter of
    each point's coordinates matches its reported (S-transformed) 2×2 block."""
    rng = np.random.default_rng(11)
    dirs = [(a, b) for a, b in FIVE_PAIRS] + [(b, a) for a, b in FIVE_PAIRS]
    K = 200
    coords, vf = [], []
    res = None
    for _ in range(K):
        res = adjust_network(_plane(FIVE, FIVE, distances=FIVE_PAIRS, directions=dirs,
                                    rng=rng))
        coords.append(res.coordinates.copy())
        vf.append(res.variance_factor.estimate)
    coords = np.array(coords)
    check = monte_carlo.mean_variance_factor_test(np.array(vf), res.variance_factor.redundancy)
    assert check.accepted, str(check)
    assert abs(np.mean(vf) - 1) < 0.1
    for i in range(5):
        c = monte_carlo.whitened_scatter_test(coords[:, i], res.covariance[i])
        assert c.accepted, f"point {i}: {c}"
        ratio = np.var(coords[:, i], axis=0, ddof=1) / np.diag(res.covariance[i])
        assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio


# -- bad input --------------------------------------------------------------------------------
def _raises(exc, spec, path):
    with pytest.raises(exc) as info:
        adjust_network(spec)
    assert info.value.path == path, info.value.path
    return info.value


def test_bad_input_unknown_point_self_direction_coincident_points_wrong_dimension():
    spec = _plane(QUAD, QUAD_APPROX, fixed=("A", "B"), distances=ALL_PAIRS,
                  directions=ALL_DIRS)
    bad = {**spec, "observations": spec["observations"] + [
        {"type": "distance", "from": "A", "to": "Z", "value": 1.0}]}
    _raises(InvalidInput, bad, ("observations", len(spec["observations"]), "to"))
    bad = {**spec, "observations": spec["observations"] + [
        {"type": "direction", "station": "C", "to": "C", "value": 1.0}]}
    _raises(InvalidInput, bad, ("observations", len(spec["observations"]), "to"))
    pts = [dict(p) for p in spec["points"]]
    pts[3]["coordinates"] = list(pts[2]["coordinates"])           # D on top of C
    e = _raises(DegenerateConfiguration, {**spec, "points": pts},
                ("observations", spec["observations"].index(
                    next(o for o in spec["observations"] if o.get("from") == "C"
                         and o.get("to") == "D"))))
    assert "coincide" in e.detail or "same horizontal position" in e.detail
    bad = {**spec, "observations": spec["observations"] + [
        {"type": "zenith_angle", "from": "A", "to": "C", "value": 100.0, "std": 0.001}]}
    _raises(InvalidInput, bad, ("observations", len(spec["observations"]), "type"))
    bad = {**spec, "datum": {"points": ["A", "C"]}}
    _raises(InvalidInput, bad, ("datum",))
    no_model = {**spec, "std_models": {"distance": {"a": 0.002, "b": 0}}}
    _raises(InvalidInput, no_model, ("observations", len(ALL_PAIRS), "std"))


def test_nothing_to_estimate_and_an_unobserved_point():
    pts = [{"name": "A", "coordinates": [0, 0], "fixed": True},
           {"name": "B", "coordinates": [10, 0], "fixed": True}]
    obs = [{"type": "distance", "from": "A", "to": "B", "value": 10.001, "std": 0.001}]
    _raises(InvalidInput, {"dimension": 2, "points": pts, "observations": obs}, ("points",))
    spec = _levelling([("A", 0.0), ("B", 1.0), ("C", 2.0)],
                      [("A", "B", 1.0, 0.001), ("A", "B", 1.001, 0.001)], fixed=("A",))
    e = _raises(RankDeficient, spec, ("points",))
    assert e.extra["null_space"] == [{"C.h": 1.0}]


def test_a_defect_that_is_not_a_datum_defect_names_the_parameters():
    """F hangs on one distance: besides the datum (3 freedoms) F can turn about B."""
    true = {**FIVE, "F": (260.0, 30.0)}
    approx = {**FIVE_APPROX, "F": (260.0, 30.0)}
    dirs = [(a, b) for a, b in FIVE_PAIRS] + [(b, a) for a, b in FIVE_PAIRS]
    spec = _plane(true, approx, distances=[*FIVE_PAIRS, ("B", "F")], directions=dirs)
    with pytest.raises(RankDeficient) as info:
        adjust_network(spec)
    combos = info.value.extra["null_space"]
    assert len(combos) == 1 and set(combos[0]) <= {"F.x", "F.y"}
    assert "F." in info.value.detail
    with pytest.raises(RankDeficient):
        adjust_network({**spec, "solver": "sparse"})


def test_datum_points_that_cannot_fix_the_rotation_are_refused():
    dirs = [(a, b) for a, b in FIVE_PAIRS] + [(b, a) for a, b in FIVE_PAIRS]
    spec = _plane(FIVE, FIVE_APPROX, distances=FIVE_PAIRS, directions=dirs, datum=["A"])
    _raises(InvalidInput, spec, ("datum", "points"))


# -- 3D: which freedoms the observation types leave ---------------------------------------------
SPACE = {"A": (0.0, 0.0, 0.0), "B": (140.0, 10.0, 4.0), "C": (150.0, 130.0, -3.0),
         "D": (5.0, 120.0, 8.0), "E": (70.0, 60.0, 20.0)}
SPACE_PAIRS = [("A", "B"), ("B", "C"), ("C", "D"), ("D", "A"), ("A", "E"), ("B", "E"),
               ("C", "E"), ("D", "E"), ("A", "C"), ("B", "D")]


def _space(kinds, datum=None, solver=None, fixed=(), seed=5):
    rng = np.random.default_rng(seed)
    X = {k: np.array(v) for k, v in SPACE.items()}
    obs = []
    for a, b in SPACE_PAIRS:
        D = X[b] - X[a]
        s = np.hypot(D[0], D[1])
        if "slope_distance" in kinds:
            obs.append({"type": "slope_distance", "from": a, "to": b,
                        "value": float(np.linalg.norm(D) + rng.normal(0, 0.002))})
        if "distance" in kinds:
            obs.append({"type": "distance", "from": a, "to": b,
                        "value": float(s + rng.normal(0, 0.002))})
        if "height_difference" in kinds:
            obs.append({"type": "height_difference", "from": a, "to": b,
                        "value": float(D[2] + rng.normal(0, 0.001))})
        if "zenith_angle" in kinds:
            obs.append({"type": "zenith_angle", "from": a, "to": b,
                        "value": float(np.arctan2(s, D[2]) / GON + rng.normal(0, 0.0005))})
        if "direction" in kinds:
            for p, q in ((a, b), (b, a)):
                az = _azimuth(X[p], X[q])
                obs.append({"type": "direction", "station": p, "to": q,
                            "value": float(np.mod(az / GON - 7.0, 400)
                                           + rng.normal(0, 0.0005))})
        if "gnss_baseline" in kinds:
            C = np.diag([4e-6, 4e-6, 9e-6]) + 1e-6
            obs.append({"type": "gnss_baseline", "from": a, "to": b,
                        "value": (D + rng.multivariate_normal(np.zeros(3), C)).tolist(),
                        "covariance": C.tolist()})
    spec = {"dimension": 3, "angle_unit": "gon",
            "points": [{"name": k, "coordinates": (np.array(v) + 0.01 * i).tolist(),
                        "fixed": k in fixed} for i, (k, v) in enumerate(SPACE.items())],
            "observations": obs,
            "std_models": {"slope_distance": {"a": 0.002, "b": 0}, "distance": {"a": 0.002},
                           "height_difference": {"a": 0.001}, "zenith_angle": {"a": 0.0005},
                           "direction": {"a": 0.0005}}}
    if datum:
        spec["datum"] = {"points": datum}
    if solver:
        spec["solver"] = solver
    return spec


T3 = ["translation x", "translation y", "translation z"]


@pytest.mark.parametrize("kinds, freedoms", [
    (("slope_distance",), [*T3, "rotation about z", "rotation about x", "rotation about y"]),
    (("slope_distance", "zenith_angle"), [*T3, "rotation about z"]),
    (("direction", "zenith_angle"), [*T3, "rotation about z", "scale"]),
    (("distance", "height_difference", "direction"), [*T3, "rotation about z"]),
    (("gnss_baseline",), T3),
    (("gnss_baseline", "direction", "slope_distance"), T3)])
def test_3d_datum_defect_depends_on_the_observation_types(kinds, freedoms):
    r = adjust_network(_space(kinds))
    assert r.gauge.defect == len(freedoms)
    assert r.gauge.freedoms == freedoms
    n_unknowns = 15 + len(r.set_names) - len(freedoms)
    assert r.solver["unknowns"] == n_unknowns
    assert r.variance_factor.redundancy == r.solver["observations"] - n_unknowns
    assert r.diagnostics.redundancy.sum() == pytest.approx(r.variance_factor.redundancy)
    assert r.ellipses.semi_axes.shape == (5, 3)


def test_3d_datum_invariance_and_sparse_dense_equality():
    kinds = ("slope_distance", "zenith_angle", "direction", "gnss_baseline")
    base = adjust_network(_space(kinds))
    others = [adjust_network(_space(kinds, datum=["A", "C", "E"])),
              adjust_network(_space(kinds, solver="sparse")),
              adjust_network(_space(kinds, fixed=("D",)))]
    assert base.gauge.freedoms == T3 and others[2].gauge is None
    for other in others:
        for name in ("residual", "redundancy", "test_statistic", "mdb", "sensitivity"):
            ref = getattr(base.diagnostics, name)
            np.testing.assert_allclose(getattr(other.diagnostics, name), ref, rtol=0,
                                       atol=1e-9 * np.abs(ref).max(), err_msg=name)
    np.testing.assert_allclose(others[1].covariance, base.covariance, rtol=1e-9,
                               atol=1e-9 * np.abs(base.covariance).max())
    # translations only: the minimum-norm datum keeps the datum points' centroid
    shift = base.coordinates - np.array([p["coordinates"] for p in _space(kinds)["points"]])
    np.testing.assert_allclose(shift.mean(axis=0), 0, atol=1e-12)
    # and its covariance sums to zero over the datum points (Hᵀ W Σ' = 0, seed (15.11))
    dp = _space(kinds, datum=["A", "C", "E"])
    r = others[0]
    assert r.gauge.datum_points == ["A", "C", "E"]
    # Σ over datum points of cov(X_p) + cross terms = 0 ⇔ var(mean of datum points) = 0
    rel = adjust_network({**dp, "relative": [["A", "C"], ["A", "E"], ["C", "E"]]})
    S = np.einsum("pii->p", r.covariance[[0, 2, 4]]).sum()
    cross = 0.5 * (np.einsum("pii->p", r.covariance[[0, 0, 2]]).sum()
                   + np.einsum("pii->p", r.covariance[[2, 4, 4]]).sum()
                   - np.einsum("pii->", rel.relative_covariance))
    assert S + 2 * cross == pytest.approx(0, abs=1e-9 * S)


def test_not_converged_reports_the_history(monkeypatch):
    import engine.network.gauss_newton as adjust_module
    from engine.errors import NotConverged

    monkeypatch.setattr(adjust_module, "MAX_ITERATIONS", 2)
    spec = _plane(FIVE, {k: (v[0] + 3.0, v[1] - 2.0) for k, v in FIVE.items()},
                  distances=FIVE_PAIRS)
    with pytest.raises(NotConverged) as info:
        adjust_network(spec)
    history = info.value.extra["history"]
    assert len(history) == 3 and history[0]["iteration"] == 0
    assert history[-1]["max_step_over_sigma"] > 1e-8
    # with the normal limit the same network converges
    monkeypatch.undo()
    res = adjust_network(spec)
    assert res.convergence.converged and res.convergence.method == "gauss-newton"
    assert res.convergence.iterations > 2


def test_exact_observations_converge_at_the_rounding_floor():
    """Noise-free distances: σ̂0 ≈ 0, so steps in σ̂0-scaled units stall above 1e-8 at the
    rounding floor; the iteration must stop there (not report non-convergence) with the
    true coordinates."""
    ctrl = {"A": (0.0, 0.0), "B": (50.0, 0.0), "C": (20.0, 40.0)}
    new = {"P": (1000.0, 300.0), "Q": (1100.0, -200.0)}
    true = {**ctrl, **new}
    points = [{"name": n, "coordinates": list(c), "fixed": True} for n, c in ctrl.items()] + \
             [{"name": n, "coordinates": [c[0] + 0.3, c[1] - 0.2]} for n, c in new.items()]
    pairs = [("A", "P"), ("B", "P"), ("C", "P"), ("A", "Q"), ("B", "Q"), ("C", "Q"),
             ("P", "Q")]
    obs = [{"type": "distance", "from": a, "to": b, "std": 0.002,
            "value": float(np.hypot(*np.subtract(true[b], true[a])))} for a, b in pairs]
    spec = {"dimension": 2, "angle_unit": "rad", "points": points, "observations": obs}
    for solver in ("dense", "sparse"):
        r = adjust_network({**spec, "solver": solver})
        got = dict(zip(r.point_names, r.coordinates, strict=True))
        for n, c in new.items():
            np.testing.assert_allclose(got[n], c, atol=1e-9)
        assert r.convergence.converged and "rounding" in r.convergence.criterion

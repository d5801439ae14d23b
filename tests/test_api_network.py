"""``POST /v1/adjust/network`` through HTTP against an independent dense computation written
here: the observation equations (scalar formulas per observation), the Jacobian by central
finite differences, Gauss–Newton with numpy's lstsq, the dense hat matrix for redundancy
numbers and test statistics, the bordered normal equations for the minimum-norm datum, and
the eigenvalues of the 2×2 blocks for the ellipses. Plus: gon vs rad, the generator's network
against its truth, the sparse against the dense path, bad input, limits."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy import optimize, stats

from app.main import create_app
from app.settings import Settings
from bench.network_generator import generate_network
from schemas.network import FREE_NETWORK_EXAMPLE, LEVELLING_EXAMPLE, NetworkResponse
from tests.api import strict_json

CLIENT = TestClient(create_app(Settings()))
URL = "/v1/adjust/network"
UNIT = {"rad": 1.0, "gon": np.pi / 200.0, "deg": np.pi / 180.0}
ANGULAR = ("direction", "angle", "zenith_angle")


def post(body: dict) -> dict:
    r = CLIENT.post(URL, json=body)
    assert r.status_code == 200, r.text[:500]
    doc = strict_json(r)
    NetworkResponse.model_validate(doc)
    return doc


def delta0(alpha: float = 0.001, beta0: float = 0.8) -> float:
    crit = stats.chi2.isf(alpha, 1)
    return optimize.brentq(lambda d: stats.ncx2.sf(crit, 1, d * d) - beta0, 0.1, 20.0)


# --- the oracle ------------------------------------------------------------------------------


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


class Oracle:
    """The network of a request, written independently of the engine."""

    def __init__(self, req: dict) -> None:
        self.req = req
        self.d = req["dimension"]
        self.unit = UNIT[req.get("angle_unit", "rad")]
        self.names = [p["name"] for p in req["points"]]
        self.index = {n: i for i, n in enumerate(self.names)}
        self.X0 = np.array([p["coordinates"] for p in req["points"]], dtype=float)
        self.fixed = np.array([bool(p.get("fixed")) for p in req["points"]])
        self.free = np.flatnonzero(~self.fixed)
        self.sets: list[str] = []
        for o in req["observations"]:
            if o["type"] == "direction":
                s = o.get("set") or o["station"]
                if s not in self.sets:
                    self.sets.append(s)
        self.U = self.d * self.free.size + len(self.sets)
        self.obs = req["observations"]
        self.l, self.angular, self.group_rows = [], [], []
        for o in self.obs:
            v = np.atleast_1d(np.asarray(o["value"], dtype=float))
            scale = self.unit if o["type"] in ANGULAR else 1.0
            self.group_rows.append(list(range(len(self.l), len(self.l) + v.size)))
            self.l.extend((v * scale).tolist())
            self.angular.extend([o["type"] in ANGULAR] * v.size)
        self.l = np.array(self.l)
        self.angular = np.array(self.angular)
        self.N = self.l.size
        self.cov = [self._cov(o) for o in self.obs]

    def coords(self, x):
        X = self.X0.copy()
        X[self.free] = x[: self.d * self.free.size].reshape(-1, self.d)
        return X, x[self.d * self.free.size:]

    def start(self):
        x = np.zeros(self.U)
        x[: self.d * self.free.size] = self.X0[self.free].ravel()
        X = self.X0
        for k, s in enumerate(self.sets):     # orientation from the first direction of the set
            o = next(o for o in self.obs if o["type"] == "direction"
                     and (o.get("set") or o["station"]) == s)
            t = X[self.index[o["to"]]] - X[self.index[o["station"]]]
            x[self.d * self.free.size + k] = np.arctan2(t[0], t[1]) - o["value"] * self.unit
        return x

    def _azimuth(self, X, a, b):
        t = X[self.index[b]] - X[self.index[a]]
        return np.arctan2(t[0], t[1])

    def f(self, x):
        X, ori = self.coords(x)
        out = []
        for o in self.obs:
            kind = o["type"]
            if kind == "coordinates":
                out.extend(X[self.index[o["point"]]])
                continue
            if kind == "direction":
                k = self.sets.index(o.get("set") or o["station"])
                out.append(self._azimuth(X, o["station"], o["to"]) - ori[k])
                continue
            if kind == "angle":
                out.append(self._azimuth(X, o["station"], o["to"])
                           - self._azimuth(X, o["station"], o["from"]))
                continue
            t = X[self.index[o["to"]]] - X[self.index[o["from"]]]
            if kind == "gnss_baseline":
                out.extend(t)
            elif kind == "height_difference":
                out.append(t[-1])
            elif kind == "distance":
                out.append(np.sqrt(t[0] ** 2 + t[1] ** 2))
            elif kind == "slope_distance":
                out.append(np.sqrt(t @ t))
            elif kind == "zenith_angle":
                out.append(np.arccos(t[2] / np.sqrt(t @ t)))
        return np.array(out)

    def misclosure(self, x):
        """l − f(x), angles wrapped."""
        w = self.l - self.f(x)
        w[self.angular] = wrap(w[self.angular])
        return w

    def jacobian(self, x):
        J = np.empty((self.N, self.U))
        for j in range(self.U):
            h = 1e-4 if j < self.d * self.free.size else 1e-7
            e = np.zeros(self.U)
            e[j] = h
            df = self.f(x + e) - self.f(x - e)
            df[self.angular] = wrap(df[self.angular])
            J[:, j] = df / (2 * h)
        return J

    def _cov(self, o) -> np.ndarray:
        """Σ of one observation from its std or the std model (approximate coordinates)."""
        kind = o["type"]
        if kind in ("coordinates", "gnss_baseline"):
            if o.get("covariance") is not None:
                return np.array(o["covariance"], dtype=float)
            return np.diag(np.square(o["std"]))
        scale = self.unit if kind in ANGULAR else 1.0
        if o.get("std") is not None:
            return np.array([[(o["std"] * scale) ** 2]])
        m = self.req["std_models"][kind]
        X = self.X0
        if kind in ("distance", "slope_distance"):
            sigma = m["a"] + m["b"] * abs(o["value"])
        elif kind == "height_difference":
            t = X[self.index[o["to"]]] - X[self.index[o["from"]]]
            sigma = m["a"] + m["b"] * (np.hypot(t[0], t[1]) if self.d == 3 else 0.0)
        elif kind == "direction":
            t = X[self.index[o["to"]]] - X[self.index[o["station"]]]
            sigma = m["a"] * self.unit + m["b"] / np.hypot(t[0], t[1])
        elif kind == "zenith_angle":
            t = X[self.index[o["to"]]] - X[self.index[o["from"]]]
            sigma = m["a"] * self.unit + m["b"] / np.sqrt(t @ t)
        else:
            raise AssertionError(kind)
        return np.array([[sigma ** 2]])

    def whitening(self):
        W = np.zeros((self.N, self.N))      # block-diagonal L⁻¹ (test-size only)
        for rows, C in zip(self.group_rows, self.cov, strict=True):
            W[np.ix_(rows, rows)] = np.linalg.inv(np.linalg.cholesky(C))
        return W

    def solve(self, datum: list[str] | None = None):
        """Gauss–Newton (minimum-norm lstsq steps), then for a free network the rigid motion
        that brings the datum points closest to their approximate coordinates; covariance
        from the bordered normal equations with the null space of the design at the
        solution, restricted to the datum points' coordinates."""
        Lw = self.whitening()
        x = self.start()
        for _ in range(30):
            A = Lw @ self.jacobian(x)
            dx = np.linalg.lstsq(A, Lw @ self.misclosure(x), rcond=1e-10)[0]
            x = x + dx
            if np.max(np.abs(dx)) < 1e-11:
                break
        A = Lw @ self.jacobian(x)
        s = np.linalg.svd(A, compute_uv=False)
        defect = int(np.sum(s < 1e-9 * s[0]))
        if defect:
            x = self._align(x, datum)
            A = Lw @ self.jacobian(x)
        self.x, self.A, self.defect = x, A, defect
        Nm = A.T @ A
        if defect:
            G = np.linalg.svd(A)[2][-defect:].T                 # null space, U×k
            mask = np.zeros(self.U)
            pts = self.names if datum is None else datum
            for p in pts:
                i = self.index[p]
                if not self.fixed[i]:
                    c = np.searchsorted(self.free, i) * self.d
                    mask[c:c + self.d] = 1.0
            B = mask[:, None] * G
            K = np.block([[Nm, B], [B.T, np.zeros((defect, defect))]])
            self.Q = np.linalg.inv(K)[: self.U, : self.U]
            H = A @ np.linalg.pinv(A, rcond=1e-9)
        else:
            self.Q = np.linalg.inv(Nm)
            H = A @ self.Q @ A.T
        self.v = -self.misclosure(x)                          # fitted − observed
        self.vw = Lw @ self.v
        self.R = np.eye(self.N) - H
        self.redundancy = self.N - (self.U - defect)
        self.s02 = float(self.vw @ self.vw) / self.redundancy
        return self

    def _align(self, x, datum):
        X, ori = self.coords(x)
        idx = [self.index[p] for p in (datum or self.names)]
        P, Q = X[idx], self.X0[idx]
        pc, qc = P.mean(axis=0), Q.mean(axis=0)
        M = (P - pc).T @ (Q - qc)
        U_, _, Vt = np.linalg.svd(M)
        Rm = (U_ @ Vt).T                                    # rotation P → Q (Kabsch)
        if np.linalg.det(Rm) < 0:
            raise AssertionError("reflection")
        Xn = (X - pc) @ Rm.T + qc
        turn = np.arctan2(Rm[0, 1], Rm[0, 0])               # azimuths turn by this
        xn = x.copy()
        xn[: self.d * self.free.size] = Xn[self.free].ravel()
        xn[self.d * self.free.size:] = ori + turn
        a0 = self._azimuth(X, self.names[0], self.names[1])
        a1 = self._azimuth(Xn, self.names[0], self.names[1])
        assert abs(wrap(a1 - a0 - turn)) < 1e-12
        return xn

    # -- derived quantities ------------------------------------------------------------------
    def point_cov(self, name):
        i = self.index[name]
        c = np.searchsorted(self.free, i) * self.d
        return self.Q[c:c + self.d, c:c + self.d]

    def group(self, g):
        rows = self.group_rows[g]
        Rg = self.R[np.ix_(rows, rows)]
        vw = self.vw[rows]
        if len(rows) == 1:
            r = Rg[0, 0]
            return {"redundancy": r, "test_statistic": -vw[0] / np.sqrt(r),
                    "estimated_error": -self.v[rows[0]] / r,
                    "mdb": delta0() * np.sqrt(self.cov[g][0, 0]) / np.sqrt(r)}
        X2 = vw @ np.linalg.solve(Rg, vw)
        return {"redundancy": np.trace(Rg), "redundancy_min": np.linalg.eigvalsh(Rg)[0],
                "test_statistic": np.sqrt(X2 / len(rows))}


def ellipse(cov, unit):
    lam, V = np.linalg.eigh(cov)
    major = V[:, 1]
    return np.sqrt(lam[1]), np.sqrt(lam[0]), (np.arctan2(major[0], major[1]) % np.pi) / unit


# --- the small 2D network --------------------------------------------------------------------


def small_2d(angle_unit: str = "gon") -> dict:
    """A generated 12-point network with two fixed points, plus an angle, a second direction
    set at one station and a coordinate observation with a full covariance."""
    net = generate_network(12, fixed=2, seed=3, angle_unit=angle_unit, spacing=300.0,
                           std_models={"direction": (0.0005 * UNIT["gon"], 0.003),
                                       "distance": (0.002, 3e-6)})
    req = net.request
    u = UNIT[angle_unit]
    X = net.truth
    rng = np.random.default_rng(11)
    az = lambda a, b: np.arctan2(*(X[b] - X[a]))            # noqa: E731
    n = net.names
    req["observations"].append({"type": "angle", "station": n[5], "from": n[1], "to": n[9],
                                "value": float(((az(5, 9) - az(5, 1)) % (2 * np.pi)
                                                + rng.normal(0, 5e-6)) / u),
                                "std": 1e-5 / u})
    for t in (2, 8):
        req["observations"].append({"type": "direction", "station": n[6], "to": n[t],
                                    "set": "second", "value": float(
                                        ((az(6, t) - 1.0) % (2 * np.pi)
                                         + rng.normal(0, 8e-6)) / u), "std": 8e-6 / u})
    cov = [[4e-6, 1e-6], [1e-6, 9e-6]]
    req["observations"].append({"type": "coordinates", "point": n[7],
                                "value": (X[7] + rng.multivariate_normal([0, 0], cov)).tolist(),
                                "covariance": cov})
    req["relative"] = [[n[7], n[10]]]
    return req


@pytest.fixture(scope="module")
def quad():
    req = small_2d("gon")
    return req, post(req), Oracle(req).solve()


def test_coordinates_and_covariances_match_the_dense_oracle(quad):
    req, doc, o = quad
    assert doc["gauge"] is None and doc["solver"]["path"] == "dense"
    for p in doc["points"]:
        i = o.index[p["name"]]
        if p["fixed"]:
            np.testing.assert_allclose(p["coordinates"], req["points"][i]["coordinates"],
                                       rtol=1e-15, atol=0)
            assert p["std"] == [0.0, 0.0]
            continue
        X, _ = o.coords(o.x)
        np.testing.assert_allclose(p["coordinates"], X[i], rtol=0, atol=1e-7)
        C = o.point_cov(p["name"])
        np.testing.assert_allclose(p["covariance"], C, rtol=1e-6, atol=1e-14)
        np.testing.assert_allclose(p["std"], np.sqrt(np.diag(C)), rtol=1e-6)
        np.testing.assert_allclose(p["covariance_empirical"], o.s02 * C, rtol=1e-6, atol=1e-14)
        a, b, az = ellipse(C, UNIT["gon"])
        e = p["ellipse"]
        np.testing.assert_allclose([e["semi_major"], e["semi_minor"]], [a, b], rtol=1e-6)
        assert abs((e["azimuth"] - az + 100) % 200 - 100) < 1e-4        # gon, mod a half turn
        np.testing.assert_allclose(e["semi_major_empirical"], a * np.sqrt(o.s02), rtol=1e-6)
    _, ori = o.coords(o.x)
    for r in doc["orientations"]:
        k = o.sets.index(r["set"])
        assert abs(wrap(r["value"] * UNIT["gon"] - ori[k])) < 1e-9
        c = o.d * o.free.size + k
        np.testing.assert_allclose(r["std"] * UNIT["gon"], np.sqrt(o.Q[c, c]), rtol=1e-6)
    assert {r["set"] for r in doc["orientations"]} == set(o.sets)
    assert next(r for r in doc["orientations"] if r["set"] == "second")["station"] == \
        req["observations"][-2]["station"]


def test_relative_ellipse_matches_the_oracle(quad):
    _, doc, o = quad
    (rel,) = doc["relative"]
    a, b = rel["from"], rel["to"]
    ia, ib = o.index[a], o.index[b]
    ca = np.searchsorted(o.free, ia) * 2
    cb = np.searchsorted(o.free, ib) * 2
    D = np.zeros((2, o.U))
    D[:, cb:cb + 2] = np.eye(2)
    D[:, ca:ca + 2] -= np.eye(2)
    C = D @ o.Q @ D.T
    X, _ = o.coords(o.x)
    np.testing.assert_allclose(rel["difference"], X[ib] - X[ia], atol=1e-7)
    np.testing.assert_allclose(rel["covariance"], C, rtol=1e-6, atol=1e-14)
    major, minor, _ = ellipse(C, UNIT["gon"])
    np.testing.assert_allclose([rel["ellipse"]["semi_major"], rel["ellipse"]["semi_minor"]],
                               [major, minor], rtol=1e-6)


def test_self_diagnosis_matches_the_dense_hat_matrix(quad):
    req, doc, o = quad
    assert len(doc["diagnostics"]) == len(req["observations"])
    vf = doc["variance_factor"]
    assert vf["redundancy"] == o.redundancy
    np.testing.assert_allclose(vf["estimate"], o.s02, rtol=1e-7)
    total = 0.0
    for g, (entry, ob) in enumerate(zip(doc["diagnostics"], doc["observations"], strict=True)):
        ref = o.group(g)
        rows = o.group_rows[g]
        scale = UNIT["gon"] if req["observations"][g]["type"] in ANGULAR else 1.0
        v = o.v[rows] / scale                                     # in request units
        np.testing.assert_allclose(entry["residual"], v if len(rows) > 1 else v[0],
                                   rtol=1e-6, atol=1e-10)
        np.testing.assert_allclose(np.subtract(ob["fitted"], ob["observed"]),
                                   entry["residual"], rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(entry["redundancy_number"], ref["redundancy"], atol=1e-9)
        np.testing.assert_allclose(entry["test_statistic"], ref["test_statistic"], rtol=1e-6,
                                   atol=1e-8)
        if len(rows) == 1:
            np.testing.assert_allclose(entry["estimated_error"], ref["estimated_error"] / scale,
                                       rtol=1e-6, atol=1e-10)
            np.testing.assert_allclose(entry["mdb"], ref["mdb"] / scale, rtol=1e-6)
            np.testing.assert_allclose(ob["std"], np.sqrt(o.cov[g][0, 0]) / scale, rtol=1e-12)
        else:
            np.testing.assert_allclose(entry["redundancy_number_min"], ref["redundancy_min"],
                                       atol=1e-9)
        total += entry["redundancy_number"]
    np.testing.assert_allclose(total, o.redundancy, atol=1e-8)


def test_gon_and_rad_give_the_same_network(quad):
    _, gon, _ = quad
    rad = post(small_2d("rad"))
    for a, b in zip(gon["points"], rad["points"], strict=True):
        np.testing.assert_allclose(a["coordinates"], b["coordinates"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(a["std"], b["std"], rtol=1e-9)
        if not a["fixed"]:
            np.testing.assert_allclose(a["ellipse"]["azimuth"] * UNIT["gon"],
                                       b["ellipse"]["azimuth"], rtol=1e-9)
    for a, b, ob in zip(gon["diagnostics"], rad["diagnostics"], gon["observations"],
                        strict=True):
        s = UNIT["gon"] if ob["type"] in ANGULAR else 1.0
        np.testing.assert_allclose(np.multiply(a["residual"], s), b["residual"], rtol=1e-7,
                                   atol=1e-13)
        np.testing.assert_allclose(np.multiply(a["mdb"], s), b["mdb"], rtol=1e-9)
        np.testing.assert_allclose(a["test_statistic"], b["test_statistic"], rtol=1e-6,
                                   atol=1e-8)


# --- 1D, 3D and free networks -----------------------------------------------------------------


def test_levelling_loop_is_the_weighted_least_squares_solution():
    doc = post(LEVELLING_EXAMPLE)
    obs = LEVELLING_EXAMPLE["observations"]
    names = ["B", "C", "D"]                                      # A fixed at 100
    A = np.zeros((len(obs), 3))
    y = np.array([o["value"] for o in obs])
    for k, o in enumerate(obs):
        for name, sign in ((o["to"], 1.0), (o["from"], -1.0)):
            if name == "A":
                y[k] -= sign * 100.0
            else:
                A[k, names.index(name)] = sign
    w = 1 / np.array([o["std"] for o in obs])
    h, *_ = np.linalg.lstsq(A * w[:, None], y * w, rcond=None)
    Q = np.linalg.inv((A * w[:, None]).T @ (A * w[:, None]))
    got = {p["name"]: p for p in doc["points"]}
    for j, n in enumerate(names):
        np.testing.assert_allclose(got[n]["coordinates"], [h[j]], atol=1e-10)
        np.testing.assert_allclose(got[n]["std"], [np.sqrt(Q[j, j])], rtol=1e-9)
        assert "ellipse" not in got[n]
    v = A @ h - y
    np.testing.assert_allclose([d["residual"] for d in doc["diagnostics"]], v, atol=1e-10)
    assert doc["variance_factor"]["redundancy"] == 2


def test_3d_network_with_gnss_baselines_matches_the_oracle():
    net = generate_network(8, dimension=3, fixed=1, gnss=1.0, seed=5, spacing=300.0,
                           angle_unit="deg", neighbours=3)
    req = net.request
    req["std_models"]["height_difference"] = {"a": 0.001, "b": 1e-5}
    X = net.truth
    req["observations"].append({"type": "height_difference", "from": net.names[2],
                                "to": net.names[4], "value": float(X[4, 2] - X[2, 2] + 0.0007)})
    doc = post(req)
    o = Oracle(req).solve()
    assert o.defect == 0 and doc["gauge"] is None
    Xo, _ = o.coords(o.x)
    for p in doc["points"]:
        i = o.index[p["name"]]
        np.testing.assert_allclose(p["coordinates"], Xo[i], atol=1e-7)
        if not p["fixed"]:
            C = o.point_cov(p["name"])
            np.testing.assert_allclose(p["covariance"], C, rtol=1e-6, atol=1e-14)
            lam, V = np.linalg.eigh(C)
            e = p["ellipsoid"]
            np.testing.assert_allclose(e["semi_axes"], np.sqrt(lam[::-1]), rtol=1e-6)
            major = np.asarray(e["axes"][0])
            assert abs(abs(major @ V[:, -1]) - 1) < 1e-6
    for g, entry in enumerate(doc["diagnostics"]):
        ref = o.group(g)
        np.testing.assert_allclose(entry["redundancy_number"], ref["redundancy"], atol=1e-9)
        np.testing.assert_allclose(entry["test_statistic"], ref["test_statistic"], rtol=1e-6,
                                   atol=1e-8)
    types = {ob["type"] for ob in doc["observations"]}
    assert {"gnss_baseline", "zenith_angle", "slope_distance", "direction",
            "height_difference"} <= types


@pytest.mark.parametrize("datum", [["P1", "P2", "P3", "P4"], None])
def test_free_network_minimum_norm_datum_matches_the_bordered_normal_equations(datum):
    req = copy.deepcopy(FREE_NETWORK_EXAMPLE)
    if datum is None:
        del req["datum"]
    doc = post(req)
    o = Oracle(req).solve(datum)
    assert o.defect == 3
    g = doc["gauge"]
    assert g["defect"] == 3 and set(g["freedoms"]) == {"translation x", "translation y",
                                                        "rotation"}
    assert g["datum_points"] == (datum or o.names)
    Xo, _ = o.coords(o.x)
    shift = []
    for p in doc["points"]:
        i = o.index[p["name"]]
        np.testing.assert_allclose(p["coordinates"], Xo[i], atol=1e-7)
        np.testing.assert_allclose(p["covariance"], o.point_cov(p["name"]), rtol=1e-6,
                                   atol=1e-13)
        if p["name"] in (datum or o.names):
            shift.append(np.subtract(p["coordinates"], o.X0[i]))
    np.testing.assert_allclose(np.mean(shift, axis=0), 0.0, atol=1e-9)   # no net translation
    for entry, k in zip(doc["diagnostics"], range(o.N), strict=True):
        np.testing.assert_allclose(entry["redundancy_number"], o.R[k, k], atol=1e-9)
    assert doc["variance_factor"]["redundancy"] == o.N - (o.U - 3)


def test_residuals_do_not_depend_on_the_datum():
    req = copy.deepcopy(FREE_NETWORK_EXAMPLE)
    a = post(req)
    req["datum"] = {"points": ["P2", "P5"]}
    b = post(req)
    for x, y in zip(a["diagnostics"], b["diagnostics"], strict=True):
        np.testing.assert_allclose(x["residual"], y["residual"], atol=1e-9)
        np.testing.assert_allclose(x["redundancy_number"], y["redundancy_number"], atol=1e-10)
    assert a["points"][0]["coordinates"] != b["points"][0]["coordinates"]


# --- the generator, sparse and dense ----------------------------------------------------------


def test_generator_network_estimates_the_truth_within_4_sigma():
    net = generate_network(60, layout="random", fixed=3, seed=2)
    req = {**net.request, "solver": "sparse"}
    doc = post(req)
    assert doc["solver"]["path"] == "sparse" and doc["solver"]["ordering"] == "MMD"
    assert doc["convergence"]["converged"]
    coords = np.array([p["coordinates"] for p in doc["points"]])
    std = np.array([p["std"] for p in doc["points"]])
    free = ~np.array([p["fixed"] for p in doc["points"]])
    z = (coords - net.truth)[free] / std[free]
    assert np.max(np.abs(z)) < 4.0, np.max(np.abs(z))
    assert 0.5 < np.mean(z ** 2) < 1.5                     # the stated σ is the right σ
    f = doc["variance_factor"]
    assert f["test"]["accepted"] and 0.8 < f["estimate"] < 1.2
    dense = post({**req, "solver": "dense"})
    assert dense["solver"]["path"] == "dense"
    np.testing.assert_allclose(coords, [p["coordinates"] for p in dense["points"]], atol=1e-9)
    np.testing.assert_allclose(std, [p["std"] for p in dense["points"]], rtol=1e-9)
    np.testing.assert_allclose([d["redundancy_number"] for d in doc["diagnostics"]],
                               [d["redundancy_number"] for d in dense["diagnostics"]], atol=1e-9)


# --- bad input --------------------------------------------------------------------------------


def _quad() -> dict:
    return copy.deepcopy(FREE_NETWORK_EXAMPLE)


def _case(edit):
    req = _quad()
    edit(req)
    return req


BAD = [
    ("unknown point", lambda r: r["observations"][3].update(to="P9"), "invalid_input",
     "observations[3].to"),
    ("3D type in 2D", lambda r: r["observations"].append(
        {"type": "zenith_angle", "from": "P1", "to": "P2", "value": 100.0, "std": 0.001}),
     "invalid_input", "observations[30].type"),
    ("covariance shape", lambda r: r["observations"].append(
        {"type": "coordinates", "point": "P1", "value": [500, 500],
         "covariance": [[1e-4, 0, 0], [0, 1e-4, 0]]}), "invalid_input",
     "observations[30].covariance"),
    ("duplicated name", lambda r: r["points"].append({"name": "P2", "coordinates": [1, 2]}),
     "invalid_input", "points[5].name"),
    ("coordinate length", lambda r: r["points"][0].update(coordinates=[1.0, 2.0, 3.0]),
     "invalid_input", "points[0].coordinates"),
    ("empty observations", lambda r: r.update(observations=[]), "validation_error",
     "observations"),
    ("covariance and std", lambda r: r["observations"].append(
        {"type": "coordinates", "point": "P1", "value": [500, 500], "std": [0.01, 0.01],
         "covariance": [[1e-4, 0], [0, 1e-4]]}), "validation_error",
     "observations[30].coordinates"),
    ("no std", lambda r: r.update(std_models=None), "invalid_input", "observations[0].std"),
    ("datum unknown", lambda r: r.update(datum={"points": ["P1", "Q"]}), "invalid_input",
     "datum.points[1]"),
    ("datum with fixed points", lambda r: (r["points"][0].update(fixed=True),
                                           r["points"][1].update(fixed=True)),
     "invalid_input", "datum"),
    ("NaN-like value", lambda r: r["observations"][0].update(value="NaN"), "validation_error",
     "observations[0].direction.value"),
]


@pytest.mark.parametrize("edit, code, path", [pytest.param(e, c, p, id=n)
                                              for n, e, c, p in BAD])
def test_bad_input_is_a_problem_document_with_the_field_path(edit, code, path):
    r = CLIENT.post(URL, json=_case(edit))
    assert r.status_code == 422, r.text[:300]
    assert r.headers["content-type"].startswith("application/problem+json")
    doc = strict_json(r)
    assert doc["code"] == code, doc
    assert path in [e["path"] for e in doc["errors"]], doc["errors"]


def test_size_limits_are_a_413():
    small = TestClient(create_app(Settings(max_observations=29)))
    r = small.post(URL, json=FREE_NETWORK_EXAMPLE)                # 30 observation rows
    assert r.status_code == 413
    assert strict_json(r)["code"] == "limit_exceeded"
    many = _case(lambda r: r["points"].extend({"name": f"Q{k}", "coordinates": [k, 0.0]}
                                              for k in range(30)))  # 35 points
    r = TestClient(create_app(Settings(max_observations=30))).post(URL, json=many)
    assert r.status_code == 413 and "35 points" in strict_json(r)["detail"]


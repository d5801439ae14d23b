"""An independent dense reference adjustment of a geodetic network, for the cross-checks of
``tests/test_network_crosscheck.py``. It shares no code with ``engine/``: its own observation
functions and analytic partials (checked against central differences in the tests), its own
Gauss–Newton with pseudo-inverse steps, the datum defect by an SVD of its own column-scaled
whitened Jacobian, the minimum-norm datum on the datum points by alternating projections,
and the covariance S N⁺ Sᵀ (S = I − G (GᵀWG)⁻¹ GᵀW, G the Jacobian's null space).

It reads the request of POST /v1/adjust/network (plain data) with explicit ``std`` or
``covariance`` per observation (no std models)."""

from __future__ import annotations

import numpy as np

UNITS = {"rad": 1.0, "gon": np.pi / 200.0, "deg": np.pi / 180.0}
ANGULAR = ("direction", "angle", "zenith_angle", "azimuth")
RANK_RTOL = 1e-9          # singular values of the column-scaled design below this: null


class ReferenceRefusal(Exception):
    """What the reference says cannot be adjusted: ``kind`` is "rank" (a null space that is
    not a datum freedom), "datum" (the datum points cannot fix the defect), "datum_given"
    (a datum is given but there is no defect) or "diverged" (its Gauss–Newton got nowhere)."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(detail)
        self.kind = kind


def wrap(a):
    """Angle to [−π, π)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def azimuth(d):
    return np.arctan2(d[0], d[1])


class Reference:
    """The network of ``spec`` (see module docstring)."""

    def __init__(self, spec: dict) -> None:
        self.dim = d = int(spec.get("dimension", 2))
        self.unit = UNITS[spec.get("angle_unit", "rad")]
        pts = spec["points"]
        self.names = [str(p["name"]) for p in pts]
        index = {n: i for i, n in enumerate(self.names)}
        self.X_approx = np.array([p["coordinates"] for p in pts], dtype=float).reshape(-1, d)
        axes = ["z"] if d == 1 else ["x", "y", "z"][:d]
        # per coordinate: fixed true / false, or the list of fixed axes
        self.fixed = np.array([[p.get("fixed") is True or (isinstance(p.get("fixed"), list)
                                                           and a in p["fixed"]) for a in axes]
                               for p in pts]).reshape(len(pts), d)
        self.col = -np.ones((len(pts), d), dtype=int)
        self.col[~self.fixed] = np.arange(int((~self.fixed).sum()))
        self.n_coord = int((~self.fixed).sum())
        self.sets: dict[str, int] = {}
        self.obs = []
        correlated = {g for c in spec.get("correlated") or [] for g in c["observations"]}
        for k, o in enumerate(spec["observations"]):
            kind = o["type"]
            rec = {"kind": kind}
            for role in ("station", "from", "to", "point"):
                if role in o:
                    rec[role] = index[o[role]]
            if o.get("points") is not None:           # coordinates of several points
                rec["points"] = [index[n] for n in o["points"]]
            if kind in ("coordinates", "gnss_baseline"):
                m = d * len(rec.get("points", [0])) if kind == "coordinates" else 3
                val = np.asarray(o["value"], dtype=float)
                if "covariance" in o:
                    cov = np.asarray(o["covariance"], dtype=float)
                else:
                    cov = np.diag(np.asarray(o["std"], dtype=float) ** 2)
            else:
                m = 1
                s = self.unit if kind in ANGULAR else 1.0
                val = np.array([float(o["value"]) * s])
                cov = None if k in correlated else np.array([[(float(o["std"]) * s) ** 2]])
            if kind == "direction":
                key = str(o.get("set") or o["station"])
                rec["set"] = self.sets.setdefault(key, len(self.sets))
            rec["value"], rec["cov"], rec["m"] = val, cov, m
            # instrument height at from, target height at to: the line's height offset
            rec["dh"] = float(o.get("to_dh") or 0.0) - float(o.get("from_dh") or 0.0)
            self.obs.append(rec)
        self.U = self.n_coord + len(self.sets)
        self.N = sum(r["m"] for r in self.obs)
        self.angular = np.concatenate([np.full(r["m"], r["kind"] in ANGULAR)
                                       for r in self.obs])
        self.observed = np.concatenate([r["value"] for r in self.obs])
        first = np.concatenate([[0], np.cumsum([r["m"] for r in self.obs])])
        self.Sigma = np.zeros((self.N, self.N))
        for k, r in enumerate(self.obs):
            if r["cov"] is not None:
                self.Sigma[first[k]:first[k + 1], first[k]:first[k + 1]] = r["cov"]
        # test groups: one per observation, a correlated entry one group at its first member
        self.groups = {k: [k] for k in range(len(self.obs)) if k not in correlated}
        for c in spec.get("correlated") or []:
            ids = list(c["observations"])
            s = np.array([self.unit if self.obs[g]["kind"] in ANGULAR else 1.0 for g in ids])
            C = np.asarray(c["covariance"], dtype=float) * np.outer(s, s)
            rows = first[ids]
            self.Sigma[np.ix_(rows, rows)] = C
            self.groups[min(ids)] = ids
        self.groups = [self.groups[k] for k in sorted(self.groups)]
        self.group_rows = [np.concatenate([np.arange(first[g], first[g + 1]) for g in ids])
                           for ids in self.groups]
        self.Lw = np.linalg.inv(np.linalg.cholesky(self.Sigma))   # Σ = L Lᵀ, whitening L⁻¹
        self.pairs = [tuple(p) for p in spec.get("relative") or []]
        dp = (spec.get("datum") or {}).get("points")
        self.datum_given = dp is not None
        self.datum_mask = ~self.fixed if dp is None else np.zeros((len(pts), d), dtype=bool)
        for item in dp or []:                          # a name, or {"point", "axes"}
            if isinstance(item, dict):
                self.datum_mask[index[item["point"]]] = [a in item["axes"] for a in axes]
            else:
                self.datum_mask[index[item]] = True
        self.datum_mask &= ~self.fixed
        self.datum_points = list(np.flatnonzero(self.datum_mask.any(axis=1)))

    # -- model ----------------------------------------------------------------------------------
    def unpack(self, x):
        X = self.X_approx.copy()
        free = self.col >= 0
        X[free] = x[self.col[free]]
        return X, x[self.n_coord:]

    def start(self) -> np.ndarray:
        x = np.zeros(self.U)
        free = self.col >= 0
        x[self.col[free]] = self.X_approx[free]
        c = np.zeros(len(self.sets), dtype=complex)
        for r in self.obs:
            if r["kind"] == "direction":
                dv = self.X_approx[r["to"]] - self.X_approx[r["station"]]
                c[r["set"]] += np.exp(1j * (azimuth(dv) - r["value"][0]))
        x[self.n_coord:] = np.angle(c)
        return x

    def model(self, x):
        """Predicted values f (N) and the Jacobian (N×U), analytic."""
        X, o = self.unpack(x)
        f = np.zeros(self.N)
        J = np.zeros((self.N, self.U))
        row = 0
        d = self.dim

        def put(p, g, rows):
            for a in range(d):
                c = self.col[p, a]
                if c >= 0:
                    J[rows, c] += g[..., a]

        for r in self.obs:
            kind, m = r["kind"], r["m"]
            rows = slice(row, row + m)
            if kind == "coordinates":
                for i, p in enumerate(r.get("points", [r.get("point")])):
                    f[row + i * d: row + (i + 1) * d] = X[p]
                    put(p, np.eye(d), slice(row + i * d, row + (i + 1) * d))
            elif kind == "gnss_baseline":
                f[rows] = X[r["to"]] - X[r["from"]]
                put(r["to"], np.eye(3), rows)
                put(r["from"], -np.eye(3), rows)
            else:
                a = r.get("station", r.get("from"))
                b = r["to"]
                D = X[b] - X[a]
                if kind in ("height_difference", "slope_distance", "zenith_angle"):
                    D[-1] += r["dh"]
                g = np.zeros(d)
                if kind == "height_difference":
                    f[row] = D[-1]
                    g[-1] = 1.0
                elif kind == "distance":
                    s = np.hypot(D[0], D[1])
                    f[row] = s
                    g[:2] = D[:2] / s
                elif kind == "slope_distance":
                    S = np.linalg.norm(D)
                    f[row] = S
                    g[:] = D / S
                elif kind == "zenith_angle":
                    S = np.linalg.norm(D)
                    s = np.hypot(D[0], D[1])
                    f[row] = np.arccos(D[2] / S)
                    g[:] = [D[0] * D[2] / (s * S * S), D[1] * D[2] / (s * S * S), -s / (S * S)]
                elif kind == "direction":
                    s2 = D[0] ** 2 + D[1] ** 2
                    f[row] = azimuth(D) - o[r["set"]]
                    g[:2] = [D[1] / s2, -D[0] / s2]
                    J[row, self.n_coord + r["set"]] = -1.0
                elif kind == "azimuth":                  # no orientation unknown
                    s2 = D[0] ** 2 + D[1] ** 2
                    f[row] = azimuth(D)
                    g[:2] = [D[1] / s2, -D[0] / s2]
                elif kind == "angle":
                    Df = X[r["from"]] - X[a]
                    f[row] = azimuth(D) - azimuth(Df)
                    s2 = D[0] ** 2 + D[1] ** 2
                    t2 = Df[0] ** 2 + Df[1] ** 2
                    gf = np.zeros(d)
                    gf[:2] = [Df[1] / t2, -Df[0] / t2]
                    g[:2] = [D[1] / s2, -D[0] / s2]
                    put(r["from"], -gf, row)
                    put(a, gf, row)                         # the station's part of −t(from)
                else:  # pragma: no cover
                    raise ValueError(kind)
                put(b, g, row)
                put(a, -g, row)
            row += m
        return f, J

    def residual(self, f):
        v = f - self.observed
        v[self.angular] = wrap(v[self.angular])
        return v

    # -- candidate fields ------------------------------------------------------------------------
    def fields(self, x):
        """Translations, rotations (about z, x, y) and scale about the datum points'
        centroid: their values at the free points' coordinates (n_coord × 7) and at the
        fixed points (·× 7), and their names, in the order of naming preference (rotations
        and scale, then translations)."""
        d = self.dim
        X, _ = self.unpack(x)
        c = X[self.datum_points].mean(axis=0)
        disp = []
        names = []
        if d == 1:
            disp.append(lambda r: np.ones(1))
            names.append("height")
        else:
            disp.append(lambda r: np.array([r[1], -r[0], 0.0][:d]))
            names.append("rotation" if d == 2 else "rotation about z")
            if d == 3:
                disp += [lambda r: np.array([0.0, r[2], -r[1]]),
                         lambda r: np.array([-r[2], 0.0, r[0]])]
                names += ["rotation about x", "rotation about y"]
            disp.append(lambda r: r.copy())
            names.append("scale")
            for a, ax in enumerate("xyz"[:d]):
                disp.append(lambda r, a=a: np.eye(d)[a])
                names.append(f"translation {ax}")
        values = np.array([np.concatenate([f(X[p] - c) for p in range(len(X))])
                           for f in disp]).T                   # P·d × fields
        free = ~self.fixed.ravel()
        return values[free], values[~free], names

    def classify(self, x, G):
        """Is the null space G (U×k) a datum freedom — on the free points the values of
        similarity fields that leave the fixed points in place — and which (names)?"""
        Hf, Fx, names = self.fields(x)
        k = G.shape[1]
        Gc = G[: self.n_coord]
        Gc = Gc / np.linalg.norm(Gc, axis=0)
        A = np.block([[Hf, -Gc], [Fx, np.zeros((Fx.shape[0], k))]])
        A = A / np.maximum(np.linalg.norm(A, axis=0), 1e-300)
        _, s, Vt = np.linalg.svd(A)
        s_all = np.zeros(A.shape[1])
        s_all[: s.size] = s
        N = Vt[s_all <= 1e-8 * s_all[0]].T
        N = N / np.concatenate([np.linalg.norm(np.block([[Hf], [Fx]]), axis=0),
                                np.ones(k)])[:, None]
        Y = N[len(names):]                                    # the part in span(G)
        ky = np.linalg.matrix_rank(Y, tol=1e-8) if Y.size else 0
        if ky < k:
            return None
        C = N[: len(names)]
        C = C @ np.linalg.pinv(Y)                             # one combination per G column
        piv: list[int] = []
        for i in range(len(names)):
            if np.linalg.matrix_rank(C[[*piv, i]], tol=1e-6 * np.abs(C).max()) == len(piv) + 1:
                piv.append(i)
            if len(piv) == k:
                break
        return sorted(names[i] for i in piv)

    # -- the adjustment -------------------------------------------------------------------------
    def _linear(self, x):
        f, J = self.model(x)
        v = self.residual(f)
        Jw = self.Lw @ J
        scale = np.linalg.norm(Jw, axis=0)
        scale[scale == 0] = 1.0
        return v, J, Jw, scale

    def _null(self, Jw, scale):
        _, s, Vt = np.linalg.svd(Jw / scale, full_matrices=True)
        s_all = np.zeros(self.U)
        s_all[: s.size] = s
        null = s_all <= RANK_RTOL * s_all[0]
        return (Vt[null].T / scale[:, None]), s_all

    def _gn(self, x, k, max_iterations=60):
        """Gauss–Newton with minimum-norm (pseudo-inverse) steps and step halving, to the
        rounding floor: a column-scaled step below 1e-8, or below 1e-6 and no longer
        shrinking. ReferenceRefusal("diverged") if it gets nowhere."""
        previous = np.inf
        for _ in range(max_iterations):
            v, _, Jw, scale = self._linear(x)
            U_, s, Vt = np.linalg.svd(Jw / scale, full_matrices=False)
            r = self.U - k
            if not (np.all(np.isfinite(s)) and s[r - 1] > 1e-12 * s[0]):
                raise ReferenceRefusal("diverged", "the Jacobian lost rank on the way")
            dx = -(Vt[:r].T @ ((U_[:, :r].T @ (self.Lw @ v)) / s[:r])) / scale
            omega = float(np.sum((self.Lw @ v) ** 2))
            t = 1.0
            for _ in range(40):
                vt = self.residual(self.model(x + t * dx)[0])
                if float(np.sum((self.Lw @ vt) ** 2)) <= omega * (1 + 1e-8) + 1e-20:
                    break
                t *= 0.5
            x = x + t * dx
            step = np.max(np.abs(dx * scale))
            if step < 1e-8 or (step < 1e-6 and step > 0.5 * previous):
                return x
            previous = step
        raise ReferenceRefusal("diverged", "the reference Gauss–Newton did not converge")

    def stationarity(self, coordinates, orientations) -> tuple[float, float]:
        """Ω and the largest column-scaled gradient ‖(Ã S⁻¹)ᵀ ṽ‖∞ / ‖ṽ‖ at the given
        coordinates (P×d) and orientations (radians, in the order of the sets)."""
        x = np.zeros(self.U)
        free = self.col >= 0
        x[self.col[free]] = np.asarray(coordinates)[free]
        x[self.n_coord:] = orientations
        v, _, Jw, scale = self._linear(x)
        vw = self.Lw @ v
        g = (Jw / scale).T @ vw
        return float(vw @ vw), float(np.max(np.abs(g)) / max(np.linalg.norm(vw), 1e-300))

    def weights(self):
        w = np.zeros(self.U)
        w[self.col[self.datum_mask]] = 1.0
        return w

    def adjust(self) -> dict:
        x = self.start()
        v, J, Jw, scale = self._linear(x)
        G, s_all = self._null(Jw, scale)
        k = G.shape[1]
        if k:
            freedoms = self.classify(x, G)
            if freedoms is None:
                raise ReferenceRefusal("rank", f"the null space of dimension {k} is not a "
                                       "datum freedom")
        else:
            freedoms = []
        if self.datum_given and k == 0:
            raise ReferenceRefusal("datum_given", "a datum is given but there is no defect")
        w = self.weights()
        if k:
            Gs = G * scale[:, None]
            sv = np.linalg.svd(Gs[w > 0], compute_uv=False)
            if sv.size < k or sv[-1] <= 1e-8 * sv[0]:
                raise ReferenceRefusal("datum", "the datum points cannot fix the defect")
        x = self._gn(x, k)
        x_approx = self.start()
        for _ in range(30):
            if not k:
                break
            _, _, Jw, scale = self._linear(x)
            G, _ = self._null(Jw, scale)
            G = G[:, :k]
            move = np.linalg.solve(G.T @ (w[:, None] * G), G.T @ (w * (x - x_approx)))
            x = self._gn(x - G @ move, k)
            if np.max(np.abs((G @ move)[w > 0])) < 1e-12 * max(1.0, np.abs(x).max()):
                break
        v, J, Jw, scale = self._linear(x)
        _, s, Vt = np.linalg.svd(Jw / scale, full_matrices=False)
        r = self.U - k
        Npinv = (Vt[:r].T / s[:r] ** 2) @ Vt[:r] / np.outer(scale, scale)
        if k:
            G, _ = self._null(Jw, scale)
            G = G[:, :k]
            S = np.eye(self.U) - G @ np.linalg.solve(G.T @ (w[:, None] * G), G.T * w)
            Cov = S @ Npinv @ S.T
        else:
            Cov = Npinv
        Cov = 0.5 * (Cov + Cov.T)
        redundancy = self.N - r
        vw = self.Lw @ v
        s2 = float(vw @ vw) / redundancy if redundancy > 0 else None
        Qvv = self.Sigma - J @ Npinv @ J.T
        red, test = [], []
        for blk in self.group_rows:
            m = blk.size
            row = blk[0]
            Rw = np.eye(m) - (Jw[blk] @ Npinv @ Jw[blk].T)
            red.append(float(np.trace(Rw)))
            rmin = np.linalg.eigvalsh(0.5 * (Rw + Rw.T))[0]
            if rmin <= 1e-7:
                test.append(np.nan if rmin < 1e-11 else None)
            elif m == 1:
                test.append(float(-v[row] / np.sqrt(Qvv[row, row])))
            else:
                X2 = float(v[blk] @ np.linalg.solve(Qvv[np.ix_(blk, blk)], v[blk]))
                test.append(np.sqrt(X2 / m))
        X, o = self.unpack(x)
        P, d = len(self.names), self.dim
        pcov = np.zeros((P, d, d))
        for p in range(P):
            live = np.flatnonzero(self.col[p] >= 0)
            pcov[p][np.ix_(live, live)] = Cov[np.ix_(self.col[p][live], self.col[p][live])]
        ovar = np.diag(Cov)[self.n_coord:]
        return {"k": k, "freedoms": freedoms, "redundancy": redundancy, "coordinates": X,
                "orientation": o, "covariance": pcov, "orientation_var": ovar,
                "sigma0_squared": s2, "residual": v, "redundancy_numbers": np.array(red),
                "tests": test, "singular_values": s_all, "relative": self._relative(Cov)}

    def _relative(self, Cov):
        """Covariances of the coordinate differences (to − from) of the requested pairs."""
        out = []
        index = {n: i for i, n in enumerate(self.names)}
        d = self.dim
        for a, b in self.pairs:
            T = np.zeros((d, self.U))
            for p, sign in ((index[b], 1.0), (index[a], -1.0)):
                for ax in range(d):
                    if self.col[p, ax] >= 0:
                        T[ax, self.col[p, ax]] += sign
            out.append(T @ Cov @ T.T)
        return np.array(out).reshape(len(self.pairs), d, d)

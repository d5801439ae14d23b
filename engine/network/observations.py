"""Observation types of a geodetic network: parsing, predicted values and Jacobian rows,
vectorised per type (one numpy pass per type, no loop over observations in the iteration).

Frame: local Cartesian, x east, y north, z up (no earth curvature or refraction). Azimuth
t = atan2(Δx, Δy), clockwise from +y. Angles in radians. Instrument and target heights
(``from_dh``, ``to_dh``) on slope distances, zenith angles and height differences: the observed
line runs from X_i + from_dh·e_up to X_j + to_dh·e_up, i.e. Δ_up += to_dh − from_dh (the
partials keep their form, evaluated at that Δ).

Observation equations (i = from / station, j = to, Δ = X_j − X_i, s = √(Δx²+Δy²),
S = √(s²+Δz²)):

- height_difference  Δh (1D) / Δz (3D)                ∂/∂X_j = e_h
- distance           s                                 ∂/∂(Δx, Δy) = (Δx, Δy)/s
- slope_distance     S                                 ∂/∂Δ = Δ/S
- direction          t(i→j) − o_set                    ∂t/∂(Δx, Δy) = (Δy, −Δx)/s², ∂/∂o = −1
- azimuth            t(i→j) (no orientation unknown)   ∂t/∂(Δx, Δy) = (Δy, −Δx)/s²
- angle              t(i→to) − t(i→from)
- zenith_angle       atan2(s, Δz)                      ∂/∂(Δx, Δy, Δz) = (Δx Δz/s, Δy Δz/s, −s)/S²
- coordinates        X_p                                (d rows)
- gnss_baseline      X_j − X_i                          (3 rows)

Every ∂ with respect to X_i is the negative of that with respect to X_j (for the angle the
station takes minus the sum of both legs)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import DegenerateConfiguration, InvalidCovariance, InvalidInput
from ..propagation.common import finite_array

ANGLE_UNITS = {"rad": 1.0, "gon": np.pi / 200.0, "deg": np.pi / 180.0}
ANGULAR = {"direction", "angle", "zenith_angle", "azimuth"}
TYPES = ("height_difference", "distance", "slope_distance", "direction", "angle",
         "zenith_angle", "coordinates", "gnss_baseline", "azimuth")
ALLOWED = {1: {"height_difference", "coordinates"},
           2: {"distance", "direction", "angle", "coordinates", "azimuth"},
           3: set(TYPES)}
HEIGHTS = ("slope_distance", "zenith_angle", "height_difference")   # take from_dh / to_dh
ROLES = {"height_difference": ("from", "to"), "distance": ("from", "to"),
         "slope_distance": ("from", "to"), "direction": ("station", "to"),
         "angle": ("station", "from", "to"), "zenith_angle": ("from", "to"),
         "coordinates": ("point",), "gnss_baseline": ("from", "to"), "azimuth": ("from", "to")}


def wrap(a: np.ndarray) -> np.ndarray:
    """Angle in (−π, π]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


@dataclass
class Block:
    """All observations of one type: ``obs`` their positions in the request, ``row`` their
    first row, ``m`` rows each, ``pts[role]`` point indices, ``sets`` orientation set index
    (directions), ``value`` (n×m, internal units), ``cov`` (n×m×m)."""

    kind: str
    obs: np.ndarray
    row: np.ndarray
    m: int
    pts: dict[str, np.ndarray]
    value: np.ndarray
    cov: np.ndarray
    sets: np.ndarray | None = None
    dh: np.ndarray | None = None         # to_dh − from_dh (lengths; HEIGHTS types)

    @property
    def angular(self) -> bool:
        return self.kind in ANGULAR


def _leg(X: np.ndarray, i: np.ndarray, j: np.ndarray):
    D = X[j] - X[i]
    s2 = D[:, 0] ** 2 + D[:, 1] ** 2
    return D, s2


def _azimuth_partials(D: np.ndarray, s2: np.ndarray, dim: int) -> np.ndarray:
    """∂t/∂Δ (n×dim)."""
    g = np.zeros((D.shape[0], dim))
    g[:, 0] = D[:, 1] / s2
    g[:, 1] = -D[:, 0] / s2
    return g


def evaluate_block(b: Block, X: np.ndarray, o: np.ndarray, dim: int
                   ) -> tuple[np.ndarray, list[tuple[str, np.ndarray]], np.ndarray | None]:
    """Predicted values f (n×m) at coordinates X (P×dim) and orientations o, the partials
    per role (n×m×dim) and the partial by the orientation unknown (n×m, directions)."""
    n = b.obs.size
    kind = b.kind
    if kind == "coordinates":                # one point, or several points concatenated
        roles = list(b.pts)
        f = np.concatenate([X[b.pts[r]] for r in roles], axis=1)
        parts = []
        for c, r in enumerate(roles):
            g = np.zeros((n, b.m, dim))
            g[:, c * dim:(c + 1) * dim, :] = np.eye(dim)
            parts.append((r, g))
        return f, parts, None
    i, j = b.pts.get("from", b.pts.get("station")), b.pts["to"]
    if kind == "gnss_baseline":
        f = X[j] - X[i]
        eye = np.broadcast_to(np.eye(3), (n, 3, 3))
        return f, [("to", eye), ("from", -eye)], None
    if kind == "height_difference":
        h = dim - 1
        f = (X[j, h] - X[i, h] + b.dh)[:, None]
        g = np.zeros((n, 1, dim))
        g[:, 0, h] = 1.0
        return f, [("to", g), ("from", -g)], None
    if kind == "angle":
        s = b.pts["station"]
        Db, sb2 = _leg(X, s, b.pts["from"])
        Dc, sc2 = _leg(X, s, j)
        f = wrap(np.arctan2(Dc[:, 0], Dc[:, 1]) - np.arctan2(Db[:, 0], Db[:, 1]))[:, None]
        gb = _azimuth_partials(Db, sb2, dim)[:, None, :]
        gc = _azimuth_partials(Dc, sc2, dim)[:, None, :]
        return f, [("to", gc), ("from", -gb), ("station", gb - gc)], None
    D, s2 = _leg(X, i, j)
    if b.dh is not None:                 # the line from (from + from_dh·up) to (to + to_dh·up)
        D[:, -1] += b.dh
    src = "station" if kind == "direction" else "from"
    if kind == "direction":
        f = (np.arctan2(D[:, 0], D[:, 1]) - o[b.sets])[:, None]
        g = _azimuth_partials(D, s2, dim)[:, None, :]
        return f, [("to", g), (src, -g)], -np.ones((n, 1))
    if kind == "azimuth":
        g = _azimuth_partials(D, s2, dim)[:, None, :]
        return np.arctan2(D[:, 0], D[:, 1])[:, None], [("to", g), (src, -g)], None
    if kind == "distance":
        s = np.sqrt(s2)
        g = np.zeros((n, 1, dim))
        g[:, 0, 0] = D[:, 0] / s
        g[:, 0, 1] = D[:, 1] / s
        return s[:, None], [("to", g), (src, -g)], None
    S2 = s2 + D[:, 2] ** 2
    if kind == "slope_distance":
        S = np.sqrt(S2)
        g = (D / S[:, None])[:, None, :]
        return S[:, None], [("to", g), (src, -g)], None
    if kind == "zenith_angle":
        s = np.sqrt(s2)
        g = np.empty((n, 1, 3))
        g[:, 0, 0] = D[:, 0] * D[:, 2] / (s * S2)
        g[:, 0, 1] = D[:, 1] * D[:, 2] / (s * S2)
        g[:, 0, 2] = -s / S2
        return np.arctan2(s, D[:, 2])[:, None], [("to", g), (src, -g)], None
    raise ValueError(kind)  # pragma: no cover


@dataclass
class NetworkModel:
    """The parsed network: points, parameters, observation blocks, stochastic model.

    Coordinates are held relative to ``origin`` (the centroid of the approximate
    coordinates) for conditioning; ``fixed[p, k]`` whether coordinate k of point p is fixed
    (per axis: a plan position known and its height free, or the reverse), ``pcol[p, k]`` the
    parameter of a free coordinate (−1 for fixed ones); orientation set s is parameter
    ``n_point_params + s``."""

    dim: int
    angle_unit: str
    unit: float
    names: list[str]
    fixed: np.ndarray
    origin: np.ndarray
    X0: np.ndarray
    pcol: np.ndarray
    n_point_params: int
    set_names: list[str]
    set_station: np.ndarray
    blocks: list[Block]
    n_rows: int
    n_obs: int
    obs_rows: np.ndarray            # first row of each observation (request order), + end
    obs_kind: list[str]
    parameter_names: list[str] = field(default_factory=list)
    row_angular: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    # correlated scalar observations: (observation indices, covariance, internal units)
    correlated: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)

    @property
    def n_params(self) -> int:
        return self.n_point_params + len(self.set_names)

    # -- evaluation -----------------------------------------------------------------------------
    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Coordinates (P×dim, relative to origin) and orientations from the parameters."""
        X = self.X0.copy()
        free = self.pcol >= 0
        X[free] = x[self.pcol[free]]
        return X, x[self.n_point_params:]

    def start(self) -> np.ndarray:
        """Approximate values: the given coordinates, orientations from the directions
        (circular mean of azimuth − direction per set)."""
        x = np.zeros(self.n_params)
        free = self.pcol >= 0
        x[self.pcol[free]] = self.X0[free]
        n_sets = len(self.set_names)
        if n_sets:
            c = np.zeros(n_sets)
            s = np.zeros(n_sets)
            for b in self.blocks:
                if b.kind == "direction":
                    D = self.X0[b.pts["to"]] - self.X0[b.pts["station"]]
                    d = np.arctan2(D[:, 0], D[:, 1]) - b.value[:, 0]
                    c += np.bincount(b.sets, np.cos(d), n_sets)
                    s += np.bincount(b.sets, np.sin(d), n_sets)
            x[self.n_point_params:] = np.arctan2(s, c)
        return x

    def observed(self) -> np.ndarray:
        out = np.empty(self.n_rows)
        for b in self.blocks:
            out[(b.row[:, None] + np.arange(b.m)).ravel()] = b.value.ravel()
        return out

    def evaluate(self, x: np.ndarray, jacobian: bool = True,
                 columns: np.ndarray | None = None) -> tuple[np.ndarray, sp.csr_matrix | None]:
        """Predicted values f (rows) and the sparse Jacobian ∂f/∂x (rows × U); with
        ``columns`` (U: new column of each parameter, −1 = drop) the Jacobian of the
        remaining parameters only."""
        X, o = self.split(x)
        cmap = np.append(np.arange(self.n_params) if columns is None else columns, -1)
        n_cols = self.n_params if columns is None else int(columns.max(initial=-1)) + 1
        f = np.empty(self.n_rows)
        rows_all, cols_all, vals_all = [], [], []
        for b in self.blocks:
            fb, parts, go = evaluate_block(b, X, o, self.dim)
            rows = b.row[:, None] + np.arange(b.m)          # n×m
            f[rows.ravel()] = fb.ravel()
            if not jacobian:
                continue
            for role, g in parts:
                cols = cmap[self.pcol[b.pts[role]]]        # n×dim (−1: not a parameter)
                R = np.broadcast_to(rows[:, :, None], g.shape)
                C = np.broadcast_to(cols[:, None, :], g.shape)
                keep = C >= 0
                rows_all.append(R[keep])
                cols_all.append(C[keep])
                vals_all.append(np.asarray(g)[keep])
            if go is not None:
                oc = np.repeat(cmap[self.n_point_params + b.sets], b.m)
                keep = oc >= 0
                rows_all.append(rows.ravel()[keep])
                cols_all.append(oc[keep])
                vals_all.append(go.ravel()[keep])
        if not jacobian:
            return f, None
        r = np.concatenate(rows_all) if rows_all else np.zeros(0, np.int64)
        c = np.concatenate(cols_all) if cols_all else np.zeros(0, np.int64)
        v = np.concatenate(vals_all) if vals_all else np.zeros(0)
        J = sp.csr_matrix((v, (r, c)), shape=(self.n_rows, n_cols))
        return f, J

    def residual(self, f: np.ndarray, observed: np.ndarray) -> np.ndarray:
        """v = f − l with angles wrapped to (−π, π]."""
        v = f - observed
        a = self.row_angular
        v[a] = wrap(v[a])
        return v


def observation_points(o: dict[str, Any], kind: str) -> list:
    """The point names an observation gives, in role order (None where one is missing)."""
    _, where = _roles(o, kind)
    return [o.get(at[0]) if len(at) == 1 else o.get(at[0])[at[1]] for at in where]


def drop_undeclared(spec: dict[str, Any]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """``options.ignore_undeclared_points``: the request without the observations that name
    points not in ``points`` (``drop_observations``), and the dropped ones: {observation
    (request index), type, points (the undeclared names), reason}."""
    declared = {str(p.get("name")) for p in spec.get("points") or [] if isinstance(p, dict)}
    drop: dict[int, dict[str, Any]] = {}
    for k, o in enumerate(spec.get("observations") or []):
        kind = o.get("type") if isinstance(o, dict) else None
        if kind not in TYPES:
            continue
        named = observation_points(o, kind)
        missing = [str(n) for n in named if n is not None and str(n) not in declared]
        if missing:
            drop[k] = {"observation": k, "type": kind, "points": missing,
                       "reason": "undeclared_point"}
    if not drop:
        return spec, []
    return (drop_observations(spec, drop, "every observation names a point that is not in "
                                          "points"), list(drop.values()))


def drop_observations(spec: dict[str, Any], drop, empty: str) -> dict[str, Any]:
    """The request without the observations indexed by ``drop`` (``correlated`` entries
    renumbered, their dropped members' rows and columns removed); ``empty``: the message
    when none is left."""
    kept, new = [], {}
    for k, o in enumerate(spec.get("observations") or []):
        if k not in drop:
            new[k] = len(kept)
            kept.append(o)
    if not kept:
        raise InvalidInput(empty, path=("observations",))
    entries = []
    for entry in spec.get("correlated") or []:
        ids = list(entry.get("observations") or [])
        keep = [i for i, g in enumerate(ids) if g in new]
        if keep:
            C = np.asarray(entry.get("covariance"), dtype=float)
            if C.shape == (len(ids), len(ids)):
                C = C[np.ix_(keep, keep)]
            entries.append({"observations": [new[ids[i]] for i in keep],
                            "covariance": C.tolist()})
    out = {**spec, "observations": kept}
    if spec.get("correlated") is not None:
        out["correlated"] = entries
    return out


def incidence(model: NetworkModel) -> sp.csr_matrix:
    """Observations × points: 1 where an observation involves a point."""
    rows, cols = [], []
    for b in model.blocks:
        for pts in b.pts.values():
            rows.append(b.obs)
            cols.append(pts)
    r = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    c = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    return sp.csr_matrix((np.ones(r.size), (r, c)), shape=(model.n_obs, len(model.names)))


# -- parsing ----------------------------------------------------------------------------------
def _number(value, path: tuple, what: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{what} must be a number", path=path) from exc
    if not np.isfinite(x):
        raise InvalidInput(f"{what} must be finite", path=path)
    return x


def _covariance(o: dict, m: int, path: tuple, scale: float) -> np.ndarray:
    cov = o.get("covariance")
    std = o.get("std")
    if cov is not None:
        try:
            C = np.asarray(cov, dtype=float) * scale ** 2
        except (TypeError, ValueError) as exc:
            raise InvalidInput("covariance must be a matrix of numbers",
                               path=(*path, "covariance")) from exc
        if C.shape != (m, m) or not np.all(np.isfinite(C)):
            raise InvalidInput(f"covariance must be a finite {m}×{m} matrix",
                               path=(*path, "covariance"))
        return C
    if std is not None:
        s = finite_array(np.atleast_1d(std), (*path, "std"), "std", (m,)) * scale
        if not np.all(s > 0):
            raise InvalidCovariance("std must be positive", path=(*path, "std"))
        return np.diag(s ** 2)
    raise InvalidInput(f"a {o.get('type')} observation needs a covariance (or std)",
                       path=(*path, "covariance"))


def axis_names(dim: int) -> list[str]:
    """The axis names of the request ("x", "y", "z"; in 1D the only axis is "z")."""
    return ["z"] if dim == 1 else ["x", "y", "z"][:dim]


def fixed_axes(value: Any, dim: int, path: tuple) -> np.ndarray:
    """Which axes of a point are fixed (d bools): ``true`` every axis, ``false`` / ``[]``
    none, or a list of axis names (``axis_names``; 1D also accepts "h")."""
    if value is None or isinstance(value, bool):
        return np.full(dim, bool(value))
    if not isinstance(value, (list, tuple)):
        raise InvalidInput("fixed must be true, false or a list of axes", path=path)
    names = axis_names(dim)
    out = np.zeros(dim, dtype=bool)
    for k, a in enumerate(value):
        a = "z" if dim == 1 and a == "h" else a
        if a not in names:
            raise InvalidInput(f"unknown axis {a!r} for a {dim}D point (axes: "
                               f"{', '.join(names)})", path=(*path, k))
        if out[names.index(a)]:
            raise InvalidInput(f"axis {a!r} is named twice", path=(*path, k))
        out[names.index(a)] = True
    return out


def parse(spec: dict[str, Any]) -> NetworkModel:
    """Check the request and build the model (paths of errors as in the request)."""
    dim = spec.get("dimension", 2)
    if dim not in (1, 2, 3):
        raise InvalidInput("dimension must be 1, 2 or 3", path=("dimension",))
    unit_name = spec.get("angle_unit", "rad")
    if unit_name not in ANGLE_UNITS:
        raise InvalidInput(f"angle_unit must be one of {', '.join(ANGLE_UNITS)}",
                           path=("angle_unit",))
    unit = ANGLE_UNITS[unit_name]
    points = spec.get("points") or []
    if not points:
        raise InvalidInput("a network needs points", path=("points",))
    names: list[str] = []
    index: dict[str, int] = {}
    X = np.empty((len(points), dim))
    fixed = np.zeros((len(points), dim), dtype=bool)
    for p, pt in enumerate(points):
        name = str(pt.get("name", ""))
        if not name:
            raise InvalidInput("a point needs a name", path=("points", p, "name"))
        if name in index:
            raise InvalidInput(f"point '{name}' is defined twice (points {index[name]} and {p})",
                               path=("points", p, "name"))
        index[name] = p
        names.append(name)
        X[p] = finite_array(pt.get("coordinates"), ("points", p, "coordinates"),
                            f"coordinates of a {dim}D point", (dim,))
        fixed[p] = fixed_axes(pt.get("fixed", False), dim, ("points", p, "fixed"))
    origin = X.mean(axis=0)
    X0 = X - origin
    pcol = np.full((len(points), dim), -1, dtype=np.int64)
    free = ~fixed
    pcol[free] = np.arange(int(free.sum()))
    axes = ["h"] if dim == 1 else ["x", "y", "z"][:dim]
    pnames = [f"{names[p]}.{axes[a]}" for p, a in zip(*np.nonzero(free), strict=True)]

    models = spec.get("std_models") or {}
    observations = spec.get("observations") or []
    if not observations:
        raise InvalidInput("a network needs observations", path=("observations",))
    correlated = _correlated(spec, observations, unit)
    correlated_of = {int(g): (e, i) for e, (ids, _C) in enumerate(correlated)
                     for i, g in enumerate(ids)}
    per_type: dict[str, dict[str, list]] = {}
    set_index: dict[str, int] = {}
    set_station: list[int] = []
    kinds: list[str] = []
    n_rows_of = np.empty(len(observations), dtype=np.int64)
    for k, o in enumerate(observations):
        path = ("observations", k)
        kind = o.get("type")
        if kind not in TYPES:
            raise InvalidInput(f"unknown observation type {kind!r}", path=(*path, "type"))
        if kind not in ALLOWED[dim]:
            raise InvalidInput(f"a {kind} observation is not possible in a {dim}D network",
                               path=(*path, "type"))
        roles, where = _roles(o, kind)
        rec = per_type.setdefault((kind, tuple(roles)), {"obs": [], "pts": [], "value": [],
                                                       "cov": [], "sets": [], "roles": roles})
        idx = []
        for role, at in zip(roles, where, strict=True):
            nm = o.get(at[0]) if len(at) == 1 else o.get(at[0])[at[1]]
            if nm is None or str(nm) not in index:
                raise InvalidInput(f"unknown point {nm!r}" if nm is not None else
                                   f"a {kind} observation needs '{role}'",
                                   path=(*path, *at))
            idx.append(index[str(nm)])
        if len(set(idx)) != len(idx):
            raise InvalidInput(f"a {kind} observation needs distinct points (got "
                               f"{', '.join(names[i] for i in idx)})",
                               path=(*path, *where[-1]))
        m = dim * len(roles) if kind == "coordinates" else (3 if kind == "gnss_baseline" else 1)
        n_rows_of[k] = m
        scale = unit if kind in ANGULAR else 1.0
        if kind not in ("coordinates", "gnss_baseline"):
            value = np.array([_number(o.get("value"), (*path, "value"), "value") * scale])
            std = o.get("std")
            if std is not None:
                if isinstance(std, (list, tuple)):
                    std = finite_array(std, (*path, "std"), "std", (1,))[0]
                s = _number(std, (*path, "std"), "std") * scale
                if not s > 0:
                    raise InvalidCovariance(f"std must be positive, got {std}",
                                            path=(*path, "std"))
                rec["cov"].append(np.array([[s * s]]))
            elif k in correlated_of:
                rec["cov"].append(np.zeros((1, 1)))          # set from the group's matrix
            else:
                if kind not in models or models[kind] is None:
                    raise InvalidInput(f"a {kind} observation needs 'std' or a std model in "
                                       f"std_models.{kind}", path=(*path, "std"))
                rec["cov"].append(None)
        else:
            value = finite_array(o.get("value"), (*path, "value"), "value", (m,))
            if kind == "coordinates":
                value = value - np.tile(origin, m // dim)
            C = _covariance(o, m, path, 1.0)
            rec["cov"].append(C)
        if kind == "direction":
            key = str(o.get("set") or o.get("station"))
            if key not in set_index:
                set_index[key] = len(set_index)
                set_station.append(idx[0])
            elif set_station[set_index[key]] != idx[0]:
                raise InvalidInput(f"orientation set '{key}' belongs to station "
                                   f"{names[set_station[set_index[key]]]}, not {names[idx[0]]}",
                                   path=(*path, "set"))
            rec["sets"].append(set_index[key])
        rec["obs"].append(k)
        rec["pts"].append(idx)
        rec["value"].append(value)
        rec.setdefault("dist", []).append(o.get("distance"))
        rec.setdefault("dh", []).append(_heights(o, kind, path))
        kinds.append(kind)
    obs_rows = np.concatenate([[0], np.cumsum(n_rows_of)])
    n_rows = int(obs_rows[-1])
    blocks = []
    for (kind, _n), rec in per_type.items():
        obs = np.asarray(rec["obs"], dtype=np.int64)
        P = np.asarray(rec["pts"], dtype=np.int64)
        m = len(rec["value"][0])
        b = Block(kind=kind, obs=obs, row=obs_rows[obs], m=m,
                  pts={r: P[:, c] for c, r in enumerate(rec["roles"])},
                  value=np.asarray(rec["value"], dtype=float).reshape(-1, m),
                  cov=np.zeros((obs.size, m, m)),
                  sets=np.asarray(rec["sets"], dtype=np.int64) if kind == "direction" else None,
                  dh=np.asarray(rec["dh"], dtype=float) if kind in HEIGHTS else None)
        _check_geometry(b, X0, dim, names)
        _stochastic_model(b, rec, X0, dim, unit, models)
        for n, g in enumerate(b.obs):                    # correlated: the matrix's diagonal
            if int(g) in correlated_of:
                e, i = correlated_of[int(g)]
                b.cov[n, 0, 0] = correlated[e][1][i, i]
        blocks.append(b)
    set_names = list(set_index)
    model = NetworkModel(dim=dim, angle_unit=unit_name, unit=unit, names=names, fixed=fixed,
                         origin=origin, X0=X0, pcol=pcol, n_point_params=int(free.sum()),
                         set_names=set_names, set_station=np.asarray(set_station, np.int64),
                         blocks=blocks, n_rows=n_rows, n_obs=len(observations),
                         obs_rows=obs_rows, obs_kind=kinds,
                         parameter_names=pnames + [f"o[{s}]" for s in set_names],
                         correlated=correlated)
    ang = np.zeros(n_rows, dtype=bool)
    for b in blocks:
        if b.angular:
            ang[b.row] = True
    model.row_angular = ang
    return model


def _roles(o: dict, kind: str) -> tuple[list[str], list[tuple]]:
    """The point roles of an observation and where each is named in it: a coordinate
    observation of several points (``points``) has roles p0, p1, … (``("points", i)``)."""
    if kind == "coordinates" and o.get("points") is not None:
        pts = o.get("points")
        if o.get("point") is not None:
            raise InvalidInput("give 'point' or 'points', not both", path=("points",))
        if not isinstance(pts, (list, tuple)) or not pts:
            raise InvalidInput("'points' must list at least one point name", path=("points",))
        return [f"p{i}" for i in range(len(pts))], [("points", i) for i in range(len(pts))]
    return list(ROLES[kind]), [(r,) for r in ROLES[kind]]


def _correlated(spec: dict, observations: list, unit: float) -> list[tuple[np.ndarray,
                                                                           np.ndarray]]:
    """``correlated`` entries: (observation indices, covariance in internal units). Scalar
    observations only, each in at most one entry; the matrix (angles in angle_unit, so
    variances in angle_unit²) replaces their individual std."""
    out = []
    seen: dict[int, int] = {}
    for e, entry in enumerate(spec.get("correlated") or []):
        path = ("correlated", e)
        ids = entry.get("observations") if isinstance(entry, dict) else None
        if not isinstance(ids, (list, tuple)) or not ids:
            raise InvalidInput("a correlated entry lists its observations (0-based indices)",
                               path=(*path, "observations"))
        for i, g in enumerate(ids):
            gpath = (*path, "observations", i)
            if isinstance(g, bool) or not isinstance(g, (int, np.integer)) or not (
                    0 <= g < len(observations)):
                raise InvalidInput(f"{g!r} is not an observation index 0..{len(observations) - 1}",
                                   path=gpath)
            if int(g) in seen:
                raise InvalidInput(f"observation {g} is in correlated entry {seen[int(g)]} "
                                   f"and again in {e}: each observation in at most one",
                                   path=gpath)
            kind = observations[g].get("type")
            if kind in ("coordinates", "gnss_baseline"):
                raise InvalidInput(f"observation {g} is a {kind} (a vector with its own "
                                   "covariance); correlated entries take scalar observations",
                                   path=gpath)
            seen[int(g)] = e
        k = len(ids)
        try:
            C = np.asarray(entry.get("covariance"), dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInput("covariance must be a matrix of numbers",
                               path=(*path, "covariance")) from exc
        if C.shape != (k, k) or not np.all(np.isfinite(C)):
            raise InvalidInput(f"covariance must be a finite {k}×{k} matrix (one row per "
                               "listed observation)", path=(*path, "covariance"))
        if not np.allclose(C, C.T, rtol=1e-10, atol=0.0):
            raise InvalidCovariance("the covariance must be symmetric",
                                    path=(*path, "covariance"))
        s = np.array([unit if observations[g].get("type") in ANGULAR else 1.0 for g in ids])
        C = 0.5 * (C + C.T) * np.outer(s, s)
        try:
            np.linalg.cholesky(C)
        except np.linalg.LinAlgError as exc:
            raise InvalidCovariance("the covariance must be positive definite",
                                    path=(*path, "covariance")) from exc
        out.append((np.asarray(ids, dtype=np.int64), C))
    return out


def _heights(o: dict, kind: str, path: tuple) -> float:
    """to_dh − from_dh: the target height at ``to`` minus the instrument height at ``from``
    (lengths, default 0), on the types of ``HEIGHTS`` only."""
    out = 0.0
    for key, sign in (("from_dh", -1.0), ("to_dh", 1.0)):
        v = o.get(key)
        if v is None:
            continue
        if kind not in HEIGHTS:
            raise InvalidInput(f"{key} (instrument / target height) applies to "
                               f"{', '.join(HEIGHTS)} only, not to a {kind}",
                               path=(*path, key))
        out += sign * _number(v, (*path, key), key)
    return out


def _check_geometry(b: Block, X0: np.ndarray, dim: int, names: list[str]) -> None:
    """Coincident points (in the approximate coordinates) where the observation needs a
    direction: DegenerateConfiguration naming the observation."""
    if b.kind in ("coordinates", "gnss_baseline", "height_difference", "slope_distance"):
        if b.kind == "slope_distance":
            D = X0[b.pts["to"]] - X0[b.pts["from"]]
            D[:, -1] += b.dh
            bad = np.sqrt((D ** 2).sum(axis=1)) <= 1e-12 * (np.abs(X0).max() + 1.0)
            _raise_degenerate(b, bad, "the two points coincide in the approximate coordinates")
        return
    scale = 1e-12 * (np.abs(X0).max() + 1.0)
    legs = [("station", "from"), ("station", "to")] if b.kind == "angle" else \
        [(ROLES[b.kind][0], "to")]
    for a, c in legs:
        D = X0[b.pts[c]] - X0[b.pts[a]]
        bad = np.hypot(D[:, 0], D[:, 1]) <= scale
        _raise_degenerate(b, bad, "the points have the same horizontal position in the "
                          f"approximate coordinates, so the {b.kind.replace('_', ' ')} has "
                          "no defined direction")


def _raise_degenerate(b: Block, bad: np.ndarray, why: str) -> None:
    if bad.any():
        k = int(np.argmax(bad))
        raise DegenerateConfiguration(f"observation {int(b.obs[k])} ({b.kind}): {why}",
                                      path=("observations", int(b.obs[k])))


def _stochastic_model(b: Block, rec: dict, X0: np.ndarray, dim: int, unit: float,
                      models: dict) -> None:
    """Covariances (internal units). Std models: lengths σ = a + b·d, angles σ = a + b/d (a in
    angle_unit, b a length, b/d in radians); d is the observed distance (distances), the
    horizontal distance of the approximate coordinates (height differences in 3D; in 1D the
    observation's optional 'distance', else 0), the horizontal distance (directions,
    azimuths), the slope distance (zenith angles); for an angle 1/d = √(1/d₁² + 1/d₂²) of
    its two legs."""
    for n, C in enumerate(rec["cov"]):
        if C is not None:
            b.cov[n] = C
    need = np.array([C is None for C in rec["cov"]])
    if not need.any():
        return
    mdl = models[b.kind]
    a = _number(mdl.get("a", 0.0), ("std_models", b.kind, "a"), "a")
    bb = _number(mdl.get("b", 0.0), ("std_models", b.kind, "b"), "b")
    if a < 0 or bb < 0:
        raise InvalidInput("std model coefficients must not be negative",
                           path=("std_models", b.kind))

    def hz(c1, c2):
        D = X0[b.pts[c2]] - X0[b.pts[c1]]
        return np.hypot(D[:, 0], D[:, 1])

    if b.kind in ("distance", "slope_distance"):
        sig = a + bb * np.abs(b.value[:, 0])
    elif b.kind == "height_difference":
        if dim == 3:
            d = hz("from", "to")
        else:
            d = np.array([0.0 if x is None else float(x) for x in rec["dist"]])
        sig = a + bb * np.abs(d)
    elif b.kind == "direction":
        sig = a * unit + bb / hz("station", "to")
    elif b.kind == "azimuth":
        sig = a * unit + bb / hz("from", "to")
    elif b.kind == "angle":
        sig = a * unit + bb * np.sqrt(1 / hz("station", "from") ** 2 + 1 / hz("station", "to")
                                      ** 2)
    else:  # zenith_angle
        D = X0[b.pts["to"]] - X0[b.pts["from"]]
        D[:, -1] += b.dh
        sig = a * unit + bb / np.sqrt((D ** 2).sum(axis=1))
    bad = need & ~(sig > 0)
    if bad.any():
        k = int(np.argmax(bad))
        raise InvalidCovariance(f"the std model of {b.kind} gives σ = {sig[k]:.3g} for "
                                f"observation {int(b.obs[k])}; it must be positive",
                                path=("observations", int(b.obs[k]), "std"))
    b.cov[need, 0, 0] = sig[need] ** 2

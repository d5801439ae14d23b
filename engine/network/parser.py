"""The network request (plain data, the schema of ``POST /v1/adjust/network``) → the
``NetworkModel``: points, observation blocks per type, the stated covariances (own ``std`` /
``covariance``, else the std models, ``engine.network.std_models``), correlated entries and
the geometric checks of the approximate coordinates."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import DegenerateConfiguration, InvalidCovariance, InvalidInput
from ..propagation.common import finite_array
from .equations import Block
from .observation_types import ALLOWED, ANGLE_UNITS, ANGULAR, HEIGHTS, ROLES, TYPES
from .observations import NetworkModel, fixed_axes
from .request_fields import number, observation_roles
from .std_models import block_covariance

# -- parsing ----------------------------------------------------------------------------------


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
    names, index, X, fixed = _points(spec.get("points") or [], dim)
    origin = X.mean(axis=0)
    X0 = X - origin
    pcol = np.full((len(names), dim), -1, dtype=np.int64)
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
    per_type, set_index, set_station, kinds, n_rows_of = _records(
        observations, dim, unit, index, names, origin, models, correlated_of)
    obs_rows = np.concatenate([[0], np.cumsum(n_rows_of)])
    n_rows = int(obs_rows[-1])
    blocks = _blocks(per_type, obs_rows, X0, dim, unit, names, models, correlated,
                     correlated_of)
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


def _points(points: list, dim: int) -> tuple[list[str], dict[str, int], np.ndarray,
                                              np.ndarray]:
    """The points' names, their index, approximate coordinates (P×d) and fixed axes."""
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
    return names, index, X, fixed


def _records(observations: list, dim: int, unit: float, index: dict[str, int],
             names: list[str], origin: np.ndarray, models: dict, correlated_of: dict):
    """The observations gathered per (type, roles): their points, values and stated
    covariances (None: from the std model; zeros: from a correlated entry), direction sets;
    with the orientation sets, their stations, the types and the rows of every observation."""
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
        roles, where = observation_roles(o, kind)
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
            value = np.array([number(o.get("value"), (*path, "value"), "value") * scale])
            std = o.get("std")
            if std is not None:
                if isinstance(std, (list, tuple)):
                    std = finite_array(std, (*path, "std"), "std", (1,))[0]
                s = number(std, (*path, "std"), "std") * scale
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
    return per_type, set_index, set_station, kinds, n_rows_of


def _blocks(per_type: dict, obs_rows: np.ndarray, X0: np.ndarray, dim: int, unit: float,
            names: list[str], models: dict, correlated: list, correlated_of: dict
            ) -> list[Block]:
    """One ``Block`` per (type, roles), its geometry checked and its covariance stated."""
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
        block_covariance(b, rec, X0, dim, unit, models)
        for n, g in enumerate(b.obs):                    # correlated: the matrix's diagonal
            if int(g) in correlated_of:
                e, i = correlated_of[int(g)]
                b.cov[n, 0, 0] = correlated[e][1][i, i]
        blocks.append(b)
    return blocks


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
        out += sign * number(v, (*path, key), key)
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

"""The request of ``POST /v1/adjust/network`` → ``NetworkInput``: the one place that checks
the request's shapes and types, names and references, each error with the request's field
path (in the order the fields are read: dimension, the fixed coordinates without a value,
angle_unit, points, observations, correlated, then each observation, then the std models it
needs, datum and relative). The request is plain data (dicts, for library callers) or objects
with the same attribute names (the request models of ``schemas.network``, read as they are:
``engine.network.request_fields.field``). Missing coordinates (omitted, null, or a null
component) become NaN, for ``engine.network.approximate``; the geometry of the approximate
coordinates is checked by the parser (``engine.network.parser``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import InvalidCovariance, InvalidInput
from ..propagation.common import finite_array
from .inputs import (
    CorrelatedGroup,
    DatumChoice,
    DatumPoint,
    NetworkInput,
    NetworkPoints,
    ObservationsOfType,
    RelativePair,
    StdModel,
)
from .observation_types import ALLOWED, ANGLE_UNITS, ANGULAR, HEIGHTS, TYPES
from .observations import fixed_axes
from .request_fields import field, number, observation_roles, record

VECTORS = ("coordinates", "gnss_baseline")


def network_input(spec: Any, *, planned: bool = False) -> NetworkInput:
    """Check the request ``spec`` (module doc) and return it typed (a ``NetworkInput``
    passes through). ``planned`` (design mode): observations without a value get 0 (the
    planned values are computed, ``engine.network.design``)."""
    if isinstance(spec, NetworkInput):
        return spec
    dim = field(spec, "dimension", 2)
    if dim not in (1, 2, 3):
        raise InvalidInput("dimension must be 1, 2 or 3", path=("dimension",))
    raw_points = field(spec, "points") or []
    _fixed_without_value(raw_points, dim)
    unit_name = field(spec, "angle_unit", "rad")
    if unit_name not in ANGLE_UNITS:
        raise InvalidInput(f"angle_unit must be one of {', '.join(ANGLE_UNITS)}",
                           path=("angle_unit",))
    points = _points(raw_points, dim)
    observations = field(spec, "observations") or []
    if not observations:
        raise InvalidInput("a network needs observations", path=("observations",))
    correlated = _correlated(field(spec, "correlated") or [], observations,
                             ANGLE_UNITS[unit_name])
    in_group = {int(g) for c in correlated for g in c.observations}
    models = field(spec, "std_models") or {}
    per_type, kinds, set_names, set_station = _records(observations, dim,
                                                       ANGLE_UNITS[unit_name], points,
                                                       models, in_group, planned)
    options = field(spec, "options")
    return NetworkInput(
        dimension=dim, angle_unit=unit_name, points=points, observations=per_type,
        observation_type=tuple(kinds), set_names=tuple(set_names),
        set_station=np.asarray(set_station, dtype=np.int64), correlated=correlated,
        std_models=_std_models(models, per_type, in_group), datum=_datum(field(spec, "datum")),
        relative=_relative(field(spec, "relative")), solver=field(spec, "solver") or "auto",
        confidence=None if options is None else field(options, "confidence"))


def _axes_fixed(f: Any, dim: int) -> list[bool]:
    """Per coordinate: is it fixed (``fixed`` true, or its axis listed; unchecked)."""
    axes = ["z"] if dim == 1 else ["x", "y", "z"][:dim]
    if isinstance(f, list | tuple):
        return [a in f for a in axes]
    return [bool(f)] * dim


def _fixed_without_value(points: list, dim: int) -> None:
    """A fixed coordinate that the request leaves to the approximation (null): refused
    first, naming the coordinate (the checks of the points follow in ``_points``)."""
    for p, pt in enumerate(points):
        pt = record(pt)
        c = pt.get("coordinates")
        if c is None:
            c = [None] * dim
        if not isinstance(c, list | tuple) or len(c) != dim:
            return                                  # ``_points`` names the wrong length
        fixed = _axes_fixed(pt.get("fixed", False), dim)
        for k, v in enumerate(c):
            if v is None and fixed[k]:
                name = str(pt.get("name", ""))
                raise InvalidInput(f"point {name!r}: a fixed coordinate needs its value",
                                   path=("points", p, "coordinates", k))


def _coordinates(c: Any, dim: int, path: tuple) -> np.ndarray:
    """A point's d coordinates, NaN where the request gives none (omitted or null)."""
    what = f"coordinates of a {dim}D point"
    if c is None:
        return np.full(dim, np.nan)
    if isinstance(c, list | tuple) and any(v is None for v in c):
        x = finite_array([0.0 if v is None else v for v in c], path, what, (dim,))
        x[[v is None for v in c]] = np.nan
        return x
    return finite_array(c, path, what, (dim,))


def _points(points: list, dim: int) -> NetworkPoints:
    """The points' names, their index, approximate coordinates (P×d) and fixed axes."""
    if not points:
        raise InvalidInput("a network needs points", path=("points",))
    names: list[str] = []
    index: dict[str, int] = {}
    X = np.empty((len(points), dim))
    fixed = np.zeros((len(points), dim), dtype=bool)
    for p, pt in enumerate(points):
        pt = record(pt)
        name = str(pt.get("name", ""))
        if not name:
            raise InvalidInput("a point needs a name", path=("points", p, "name"))
        if name in index:
            raise InvalidInput(f"point '{name}' is defined twice (points {index[name]} and {p})",
                               path=("points", p, "name"))
        index[name] = p
        names.append(name)
        X[p] = _coordinates(pt.get("coordinates"), dim, ("points", p, "coordinates"))
        fixed[p] = fixed_axes(pt.get("fixed", False), dim, ("points", p, "fixed"))
    omitted = frozenset(int(p) for p in np.flatnonzero(np.isnan(X).all(axis=1))
                        if record(points[p]).get("coordinates") is None)
    return NetworkPoints(names=tuple(names), coordinates=X, fixed=fixed, index=index,
                         omitted=omitted)


def _datum(given: Any) -> DatumChoice | None:
    """``datum``: None (every free coordinate) when it names no points; items a point name
    or {"point", "axes"} (the names are checked against the points by
    ``engine.network.datum_choice``)."""
    items = None if not given else field(given, "points")
    if items is None:
        return None
    out = []
    for item in items:
        if isinstance(item, str) or not (isinstance(item, dict) or hasattr(item, "point")):
            out.append(DatumPoint(point=item))
        else:
            axes = field(item, "axes")
            out.append(DatumPoint(point=field(item, "point"),
                                  axes=None if axes is None else tuple(axes), as_object=True))
    return DatumChoice(points=tuple(out))


def _relative(pairs: Any) -> tuple[RelativePair, ...]:
    """``relative``: pairs of two point names (checked against the points by
    ``engine.network.datum_choice``)."""
    out = []
    for k, pair in enumerate(pairs or []):
        if len(pair) != 2:
            raise InvalidInput("a relative pair names two points", path=("relative", k))
        out.append(RelativePair(from_=pair[0], to=pair[1]))
    return tuple(out)


def _vector_covariance(o: Mapping, kind: str, m: int, path: tuple) -> np.ndarray:
    """A vector observation's m×m covariance: its ``covariance``, else diag(``std``²)."""
    cov = o.get("covariance")
    std = o.get("std")
    if cov is not None:
        try:
            C = np.asarray(cov, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInput("covariance must be a matrix of numbers",
                               path=(*path, "covariance")) from exc
        if C.shape != (m, m) or not np.all(np.isfinite(C)):
            raise InvalidInput(f"covariance must be a finite {m}×{m} matrix",
                               path=(*path, "covariance"))
        return C
    if std is not None:
        s = finite_array(np.atleast_1d(std), (*path, "std"), "std", (m,))
        if not np.all(s > 0):
            raise InvalidCovariance("std must be positive", path=(*path, "std"))
        return np.diag(s ** 2)
    raise InvalidInput(f"a {kind} observation needs a covariance (or std)",
                       path=(*path, "covariance"))


def _records(observations: list, dim: int, unit: float, points: NetworkPoints,
             models: Any, in_group: set[int], planned: bool = False):
    """The observations gathered per (type, roles) (``ObservationsOfType``), the type of
    every observation, and the orientation sets with their stations."""
    index, names = points.index, points.names
    per_type: dict[tuple, dict[str, Any]] = {}
    set_index: dict[str, int] = {}
    set_station: list[int] = []
    kinds: list[str] = []
    for k, o in enumerate(observations):
        path = ("observations", k)
        o = record(o)
        kind = o.get("type")
        if kind not in TYPES:
            raise InvalidInput(f"unknown observation type {kind!r}", path=(*path, "type"))
        if kind not in ALLOWED[dim]:
            raise InvalidInput(f"a {kind} observation is not possible in a {dim}D network",
                               path=(*path, "type"))
        roles, where = observation_roles(o, kind)
        rec = per_type.get((kind, tuple(roles)))
        if rec is None:
            rec = per_type[(kind, tuple(roles))] = {
                "obs": [], "pts": [], "value": [], "std": [], "cov": [], "sets": [],
                "dist": [], "from_dh": [], "to_dh": [], "roles": tuple(roles)}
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
        value = o.get("value")
        if kind not in VECTORS:
            rec["value"].append(0.0 if planned and value is None else
                                number(value, (*path, "value"), "value"))
            std = o.get("std")
            if std is not None:
                if isinstance(std, (list, tuple)):
                    std = finite_array(std, (*path, "std"), "std", (1,))[0]
                s = number(std, (*path, "std"), "std")
                if not s * (unit if kind in ANGULAR else 1.0) > 0:
                    raise InvalidCovariance(f"std must be positive, got {std}",
                                            path=(*path, "std"))
                rec["std"].append(s)
            else:
                if k not in in_group and field(models, kind) is None:
                    raise InvalidInput(f"a {kind} observation needs 'std' or a std model in "
                                       f"std_models.{kind}", path=(*path, "std"))
                rec["std"].append(np.nan)
        else:
            m = dim * len(roles) if kind == "coordinates" else 3
            rec["value"].append(np.zeros(m) if planned and value is None else
                                finite_array(value, (*path, "value"), "value", (m,)))
            rec["cov"].append(_vector_covariance(o, kind, m, path))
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
        if kind == "height_difference":
            d = o.get("distance")
            rec["dist"].append(np.nan if d is None else number(d, (*path, "distance"),
                                                               "distance"))
        fdh, tdh = _heights(o, kind, path)
        rec["from_dh"].append(fdh)
        rec["to_dh"].append(tdh)
        kinds.append(kind)
    return tuple(_columns(kind, rec) for (kind, _r), rec in per_type.items()), kinds, \
        list(set_index), set_station


def _columns(kind: str, rec: dict[str, Any]) -> ObservationsOfType:
    n = len(rec["obs"])
    vector = kind in VECTORS
    value = np.asarray(rec["value"], dtype=float).reshape(n, -1)
    return ObservationsOfType(
        type=kind, roles=rec["roles"], observation=np.asarray(rec["obs"], dtype=np.int64),
        points=np.asarray(rec["pts"], dtype=np.int64).reshape(n, len(rec["roles"])),
        value=value,
        std=None if vector else np.asarray(rec["std"], dtype=float),
        covariance=np.asarray(rec["cov"], dtype=float).reshape(n, value.shape[1],
                                                               value.shape[1])
        if vector else None,
        set=np.asarray(rec["sets"], dtype=np.int64) if kind == "direction" else None,
        distance=np.asarray(rec["dist"], dtype=float) if kind == "height_difference" else None,
        from_dh=np.asarray(rec["from_dh"], dtype=float),
        to_dh=np.asarray(rec["to_dh"], dtype=float))


def _heights(o: Mapping, kind: str, path: tuple) -> tuple[float, float]:
    """(from_dh, to_dh): the instrument height at ``from`` and the target height at ``to``
    (lengths, default 0), on the types of ``HEIGHTS`` only."""
    out = [0.0, 0.0]
    for c, key in enumerate(("from_dh", "to_dh")):
        v = o.get(key)
        if v is None:
            continue
        if kind not in HEIGHTS:
            raise InvalidInput(f"{key} (instrument / target height) applies to "
                               f"{', '.join(HEIGHTS)} only, not to a {kind}",
                               path=(*path, key))
        out[c] = number(v, (*path, key), key)
    return out[0], out[1]


def _correlated(entries: list, observations: list, unit: float
                ) -> tuple[CorrelatedGroup, ...]:
    """``correlated`` entries: scalar observations only, each in at most one entry; the
    matrix (angles in angle_unit, so variances in angle_unit²) replaces their individual
    std; symmetric and positive definite (checked in internal units)."""
    out = []
    seen: dict[int, int] = {}
    for e, entry in enumerate(entries):
        path = ("correlated", e)
        ids = field(entry, "observations")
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
            kind = field(observations[g], "type")
            if kind in VECTORS:
                raise InvalidInput(f"observation {g} is a {kind} (a vector with its own "
                                   "covariance); correlated entries take scalar observations",
                                   path=gpath)
            seen[int(g)] = e
        k = len(ids)
        try:
            C = np.asarray(field(entry, "covariance"), dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInput("covariance must be a matrix of numbers",
                               path=(*path, "covariance")) from exc
        if C.shape != (k, k) or not np.all(np.isfinite(C)):
            raise InvalidInput(f"covariance must be a finite {k}×{k} matrix (one row per "
                               "listed observation)", path=(*path, "covariance"))
        if not np.allclose(C, C.T, rtol=1e-10, atol=0.0):
            raise InvalidCovariance("the covariance must be symmetric",
                                    path=(*path, "covariance"))
        group = CorrelatedGroup(observations=np.asarray(ids, dtype=np.int64), covariance=C)
        try:
            np.linalg.cholesky(group_covariance(group, observations_types(observations, ids),
                                                unit))
        except np.linalg.LinAlgError as exc:
            raise InvalidCovariance("the covariance must be positive definite",
                                    path=(*path, "covariance")) from exc
        out.append(group)
    return tuple(out)


def observations_types(observations: list, ids) -> list:
    return [field(observations[g], "type") for g in ids]


def group_covariance(group: CorrelatedGroup, kinds, unit: float) -> np.ndarray:
    """A correlated group's covariance in internal units (angles in radians), symmetrised;
    ``kinds`` the types of its observations."""
    C = group.covariance
    s = np.array([unit if k in ANGULAR else 1.0 for k in kinds])
    return 0.5 * (C + C.T) * np.outer(s, s)


def _std_models(models: Any, per_type: tuple[ObservationsOfType, ...], in_group: set[int]
                ) -> dict[str, StdModel]:
    """The std models of the types with observations that need one (no std, in no
    correlated entry: NaN std), checked: coefficients finite numbers, not negative."""
    out: dict[str, StdModel] = {}
    for obs in per_type:
        kind = obs.type
        if kind in out or obs.std is None:
            continue
        need = np.isnan(obs.std) & ~np.isin(obs.observation, list(in_group))
        if not need.any():
            continue
        mdl = field(models, kind)
        if not (isinstance(mdl, dict) or hasattr(mdl, "a")):
            raise InvalidInput("a std model is {a, b}", path=("std_models", kind))
        a = number(field(mdl, "a", 0.0), ("std_models", kind, "a"), "a")
        b = number(field(mdl, "b", 0.0), ("std_models", kind, "b"), "b")
        if a < 0 or b < 0:
            raise InvalidInput("std model coefficients must not be negative",
                               path=("std_models", kind))
        out[kind] = StdModel(a=a, b=b)
    return out

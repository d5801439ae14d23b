"""The network's typed inputs (``NetworkInput``; the request of ``POST /v1/adjust/network``
is checked and typed by ``engine.network.request_input``) → the
``NetworkModel``: points, observation blocks per type in internal units, the stated
covariances (own ``std`` / ``covariance``, else the std models, ``engine.network.std_models``),
correlated entries and the geometric checks of the approximate coordinates."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import DegenerateConfiguration, InvalidInput
from .equations import Block
from .inputs import NetworkInput
from .observation_types import ANGLE_UNITS, ANGULAR, HEIGHTS, ROLES
from .observations import NetworkModel
from .request_input import group_covariance, network_input
from .std_models import block_covariance

# -- parsing ----------------------------------------------------------------------------------


def parse(spec: dict[str, Any] | NetworkInput) -> NetworkModel:
    """Build the model of a ``NetworkInput`` (or of the request, checked first by
    ``network_input``, errors with the request's paths); every coordinate needed (missing
    ones are computed first, ``engine.network.approximate``)."""
    inp = network_input(spec)
    if inp.missing:
        _refuse_missing(inp)
    dim, unit = inp.dimension, ANGLE_UNITS[inp.angle_unit]
    names = list(inp.points.names)
    X, fixed = inp.points.coordinates, inp.points.fixed
    origin = X.mean(axis=0)
    X0 = X - origin
    pcol = np.full((len(names), dim), -1, dtype=np.int64)
    free = ~fixed
    pcol[free] = np.arange(int(free.sum()))
    axes = ["h"] if dim == 1 else ["x", "y", "z"][:dim]
    pnames = [f"{names[p]}.{axes[a]}" for p, a in zip(*np.nonzero(free), strict=True)]

    kinds = list(inp.observation_type)
    correlated = [(g.observations, group_covariance(g, [kinds[i] for i in g.observations],
                                                    unit)) for g in inp.correlated]
    correlated_of = {int(g): (e, i) for e, (ids, _C) in enumerate(correlated)
                     for i, g in enumerate(ids)}
    n_rows_of = np.ones(inp.n_observations, dtype=np.int64)
    for obs in inp.observations:
        n_rows_of[obs.observation] = obs.value.shape[1]
    obs_rows = np.concatenate([[0], np.cumsum(n_rows_of)])
    n_rows = int(obs_rows[-1])
    blocks = _blocks(inp, obs_rows, X0, origin, unit, correlated, correlated_of)
    set_names = list(inp.set_names)
    model = NetworkModel(dim=dim, angle_unit=inp.angle_unit, unit=unit, names=names,
                         fixed=fixed, origin=origin, X0=X0, pcol=pcol,
                         n_point_params=int(free.sum()), set_names=set_names,
                         set_station=inp.set_station, blocks=blocks, n_rows=n_rows,
                         n_obs=inp.n_observations, obs_rows=obs_rows, obs_kind=kinds,
                         parameter_names=pnames + [f"o[{s}]" for s in set_names],
                         correlated=correlated)
    ang = np.zeros(n_rows, dtype=bool)
    for b in blocks:
        if b.angular:
            ang[b.row] = True
    model.row_angular = ang
    return model


def _refuse_missing(inp: NetworkInput) -> None:
    """The first point without (some of) its coordinates, named as the converter names a
    point without coordinates (omitted or null) or with a non-finite one (null components)."""
    p, k = (int(i) for i in np.argwhere(inp.points.missing)[0])
    what = f"coordinates of a {inp.dimension}D point"
    if p in inp.points.omitted:
        raise InvalidInput(f"{what} must be {inp.dimension}, got a scalar",
                           path=("points", p, "coordinates"))
    raise InvalidInput(f"{what} contains a non-finite number",
                       path=("points", p, "coordinates", k))


def _blocks(inp: NetworkInput, obs_rows: np.ndarray, X0: np.ndarray, origin: np.ndarray,
            unit: float, correlated: list, correlated_of: dict) -> list[Block]:
    """One ``Block`` per (type, roles) in internal units (angles in radians, coordinates
    about ``origin``), its geometry checked and its covariance stated."""
    dim, names = inp.dimension, list(inp.points.names)
    in_group = np.zeros(inp.n_observations, dtype=bool)
    in_group[list(correlated_of)] = True
    blocks = []
    for o in inp.observations:
        kind, n, m = o.type, o.observation.size, o.value.shape[1]
        scale = unit if kind in ANGULAR else 1.0
        if kind == "coordinates":
            value = o.value - np.tile(origin, m // dim)
        elif o.std is None:
            value = o.value
        else:
            value = o.value * scale
        b = Block(kind=kind, obs=o.observation, row=obs_rows[o.observation], m=m,
                  pts={r: o.points[:, c] for c, r in enumerate(o.roles)},
                  value=value, cov=np.zeros((n, m, m)), sets=o.set,
                  dh=o.to_dh - o.from_dh if kind in HEIGHTS else None)
        _check_geometry(b, X0, dim, names)
        if o.std is None:
            b.cov[:] = o.covariance
        else:
            s = o.std * scale
            b.cov[:, 0, 0] = np.where(np.isnan(s), 0.0, s * s)
            grouped = in_group[o.observation]
            need = np.isnan(s) & ~grouped
            if need.any():
                block_covariance(b, need, o.distance, X0, dim, unit, inp.std_models[kind])
            for k in np.flatnonzero(grouped):            # correlated: the matrix's diagonal
                e, i = correlated_of[int(o.observation[k])]
                b.cov[k, 0, 0] = correlated[e][1][i, i]
        blocks.append(b)
    return blocks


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

"""The parsed network (``NetworkModel``): points, parameters, observation blocks and their
stochastic model, evaluated at a parameter vector (``engine.network.equations``); the
incidence of observations and points, and the axes of points."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import InvalidInput
from .equations import Block, evaluate_block, wrap

__all__ = ["Block", "NetworkModel", "axis_names", "fixed_axes", "incidence", "wrap"]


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

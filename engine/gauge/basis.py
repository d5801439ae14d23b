"""The gauge basis H (U×k) of named freedoms: translations, rotations and scale of the approximate
coordinates (Förstner's lecture notes, ch. 15, (15.1)–(15.4))."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InvalidInput, Path, RankDeficient
from ..linalg import _describe_combinations, format_combination
from ..propagation.common import (
    finite_array,
)
from .validation import (
    CONDITION_RTOL,
)

FREEDOMS: dict[int, tuple[str, ...]] = {
    1: ("height", "scale"),
    2: ("translation x", "translation y", "rotation", "scale"),
    3: ("translation x", "translation y", "translation z", "rotation about x",
        "rotation about y", "rotation about z", "scale"),
}
"""The freedoms that can be named, per point dimension."""

GAUGE_TYPES: dict[str, dict[int, tuple[str, ...]]] = {
    "height": {1: FREEDOMS[1][:1]},
    "translation": {1: FREEDOMS[1][:1], 2: FREEDOMS[2][:2], 3: FREEDOMS[3][:3]},
    "rigid": {2: FREEDOMS[2][:3], 3: FREEDOMS[3][:6]},
    "similarity": {2: FREEDOMS[2], 3: FREEDOMS[3]},
}
"""Shorthands: 1D height 1; 2D translation 2, rigid 3, similarity 4;
3D translation 3, rigid 6, similarity 7."""


@dataclass(frozen=True)
class Gauge:
    """H (U×k) with named columns. ``index`` (P×D) maps point p's coordinate d to its row of
    H (−1: not a parameter); rows of other parameters are zero (the caller may fill them, e.g.
    +1 in the rotation column for the orientation unknowns of direction sets). Rotation and
    scale columns are in units of ``scale`` (the RMS distance of the points from
    ``centroid``): rotation about z is (−(y−ȳ), x−x̄)/scale per point."""

    H: np.ndarray
    freedoms: tuple[str, ...]
    dimension: int
    index: np.ndarray
    centroid: np.ndarray
    scale: float
    gauge_type: str | None = None

    @property
    def k(self) -> int:
        return self.H.shape[1]

    def describe(self) -> dict[str, Any]:
        return {"type": self.gauge_type, "freedoms": list(self.freedoms),
                "dimension": self.dimension, "k": self.k, "centroid": self.centroid,
                "scale": self.scale}


def freedoms_of(gauge_type: str, dimension: int, path: Path = ("gauge_type",)
                ) -> tuple[str, ...]:
    """The freedoms of a ``gauge_type`` shorthand for points of ``dimension``."""
    by_dim = GAUGE_TYPES.get(gauge_type)
    if by_dim is None:
        raise InvalidInput(f"unknown gauge_type {gauge_type!r}; one of "
                           f"{', '.join(GAUGE_TYPES)}", path=path)
    if dimension not in by_dim:
        dims = ", ".join(f"{d}D" for d in by_dim)
        raise InvalidInput(f"gauge_type {gauge_type!r} is for {dims} points, the coordinates "
                           f"are {dimension}D", path=path)
    return by_dim[dimension]


def gauge_basis(coordinates: Any, freedoms: Sequence[str] | None = None, *,
                gauge_type: str | None = None, index: Any = None,
                n_parameters: int | None = None, path: Path = ("coordinates",)) -> Gauge:
    """H (U×k) of the named ``freedoms`` (or a ``gauge_type``) for approximate
    ``coordinates`` (P×D, D = 1, 2, 3), Förstner (15.1)–(15.4) linearised: translations are 1 in
    their coordinate, rotations ω × (x − x̄)/s, scale (x − x̄)/s (x̄ centroid, s RMS radius).

    ``index`` (P×D ints, −1 for coordinates that are no parameters) places the rows; default
    point p's coordinate d at row p·D + d. ``n_parameters`` U (default: max index + 1) leaves
    the remaining rows zero. Raises ``RankDeficient`` when the columns are dependent (e.g. a
    rotation of coincident points)."""
    X = finite_array(coordinates, path, "coordinates")
    if X.ndim == 1 and X.size:
        X = X[:, None]
    if X.ndim != 2 or X.shape[0] == 0 or X.shape[1] not in FREEDOMS:
        raise InvalidInput("coordinates must be P×D with D = 1, 2 or 3 and P ≥ 1", path=path)
    P, D = X.shape
    if (freedoms is None) == (gauge_type is None):
        raise InvalidInput("give either freedoms or gauge_type", path=("gauge_type",))
    if gauge_type is not None:
        freedoms = freedoms_of(gauge_type, D)
    freedoms = tuple(freedoms)
    allowed = FREEDOMS[D]
    for j, f in enumerate(freedoms):
        if f not in allowed:
            raise InvalidInput(f"freedom {f!r} is not one of {D}D points' freedoms: "
                               f"{', '.join(allowed)}", path=("freedoms", j))
    if len(set(freedoms)) != len(freedoms) or not freedoms:
        raise InvalidInput("freedoms must be distinct and not empty", path=("freedoms",))
    if index is None:
        idx = np.arange(P * D).reshape(P, D)
    else:
        idx = np.asarray(index)
        if idx.shape != (P, D) or idx.dtype.kind not in "iu":
            raise InvalidInput(f"index must be {P}×{D} integers", path=("index",))
    used = idx[idx >= 0]
    if used.size != np.unique(used).size:
        raise InvalidInput("index maps two coordinates to the same parameter", path=("index",))
    U = int(used.max()) + 1 if used.size else 0
    if n_parameters is not None:
        if n_parameters < U:
            raise InvalidInput(f"n_parameters {n_parameters} < largest index + 1 = {U}",
                               path=("n_parameters",))
        U = int(n_parameters)
    centroid = X.mean(axis=0)
    Xc = X - centroid
    s = float(np.sqrt(np.mean(np.sum(Xc**2, axis=1))))
    Xs = Xc / s if s > 0 else Xc
    cols = []
    for f in freedoms:
        c = np.zeros((P, D))
        if f == "height":
            c[:, 0] = 1.0
        elif f.startswith("translation"):
            c[:, "xyz".index(f[-1])] = 1.0
        elif f == "scale":
            c = Xs.copy()
        elif D == 2:                              # rotation in the plane: (−y, x)
            c[:, 0], c[:, 1] = -Xs[:, 1], Xs[:, 0]
        else:                                     # ω × r for ω the unit axis
            c = np.cross(np.eye(3)["xyz".index(f[-1])], Xs)
        cols.append(c)
    H = np.zeros((U, len(freedoms)))
    mask = idx >= 0
    for j, c in enumerate(cols):
        H[idx[mask], j] = c[mask]
    gauge = Gauge(H, freedoms, D, idx, centroid, s, gauge_type)
    check_basis(H, freedoms, path=path)
    return gauge


def check_basis(H: np.ndarray, names: Sequence[str], path: Path = ("H",)) -> None:
    """H must have independent columns (RankDeficient naming the dependent freedoms)."""
    if H.shape[1] == 0:
        raise InvalidInput("H has no columns", path=path)
    if H.shape[1] > H.shape[0]:
        raise InvalidInput(f"H has {H.shape[1]} columns for {H.shape[0]} parameters",
                           path=path)
    norms = np.linalg.norm(H, axis=0)
    zero = norms == 0
    Hn = H / np.where(zero, 1.0, norms)
    s, Vt = np.linalg.svd(Hn, full_matrices=False)[1:]
    small = s <= CONDITION_RTOL ** 0.5 * s[0]
    if zero.any() or small.any():
        null = np.eye(H.shape[1])[:, zero] if zero.any() else Vt[small].T
        combos = _describe_combinations(null, list(names))
        raise RankDeficient("the gauge freedoms are not independent for these coordinates: "
                            + "; ".join(format_combination(c) for c in combos)
                            + " (e.g. a rotation or scale of coincident points)", path=path,
                            null_space=combos)

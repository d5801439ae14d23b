"""The observation equations of a geodetic network: predicted values and Jacobian rows,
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

from dataclasses import dataclass

import numpy as np

from .observation_types import ANGULAR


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

"""Realistic geodetic networks for ``POST /v1/adjust/network`` (issue 7): P stations on a
jittered grid or a Poisson-disc-like random layout; each station observes one direction set and
distances to its k nearest neighbours within a range (3D: directions, slope distances and
zenith angles; optional GNSS baselines with full 3×3 covariances; 1D: levelling lines). True
coordinates and orientations, observations with noise from the stated precision (fixed seed),
approximate coordinates perturbed from the truth, a few fixed points or a free datum.

    from bench.network_generator import generate_network
    net = generate_network(1000)              # net.request: JSON-ready; net.truth: P×d
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

UNIT = {"rad": 1.0, "gon": np.pi / 200.0, "deg": np.pi / 180.0}
"""Radians per angle unit."""
TURN = 2.0 * np.pi

DEFAULT_STD = {   # angles: a in radians here, converted to the request's angle_unit
    "distance": (0.002, 2e-6),
    "slope_distance": (0.002, 2e-6),
    "direction": (0.0003 * UNIT["gon"], 0.002),
    "zenith_angle": (0.0005 * UNIT["gon"], 0.002),
}
ANGULAR = frozenset({"direction", "angle", "zenith_angle"})
LEVELLING_MM_PER_SQRT_KM = 1.0
"""1D: σ of a levelling line = 1 mm·√(length in km) (given per observation)."""
GNSS_CORRELATION = np.array([[1.0, 0.1, 0.2], [0.1, 1.0, 0.2], [0.2, 0.2, 1.0]])


@dataclass
class GeneratedNetwork:
    """``request``: the JSON-ready request; ``truth``: the true coordinates (P×d, in the order
    of ``request["points"]``); ``names``; ``fixed``: indices of the fixed points;
    ``orientation``: the true orientation of each station's set (radians)."""

    request: dict[str, Any]
    truth: np.ndarray
    names: list[str]
    fixed: np.ndarray
    orientation: np.ndarray

    @property
    def n_observations(self) -> int:
        """Scalar observation rows (a baseline counts 3)."""
        return sum(3 if o["type"] == "gnss_baseline" else
                   len(o["value"]) if o["type"] == "coordinates" else 1
                   for o in self.request["observations"])


def jittered_grid(points: int, spacing: float, rng: np.random.Generator,
                  jitter: float = 0.3) -> np.ndarray:
    """P positions on a square grid of ``spacing``, each moved by up to ±jitter·spacing."""
    side = int(np.ceil(np.sqrt(points)))
    i, j = np.divmod(np.arange(points), side)
    xy = np.c_[j, i].astype(float) + rng.uniform(-jitter, jitter, (points, 2))
    return xy * spacing


def poisson_disc(points: int, spacing: float, rng: np.random.Generator,
                 min_distance: float = 0.6) -> np.ndarray:
    """P random positions in a square of area P·spacing², no two closer than
    min_distance·spacing (dart throwing on a background grid; a Poisson-disc-like layout)."""
    side = spacing * np.sqrt(points)
    r = min_distance * spacing
    cell = r / np.sqrt(2.0)
    n_cells = int(np.ceil(side / cell))
    grid = -np.ones((n_cells, n_cells), dtype=np.int64)
    out = np.empty((points, 2))
    count = 0
    for _ in range(60):                     # batches of candidates until P are accepted
        for c in rng.uniform(0.0, side, (4 * points, 2)):
            gx, gy = int(c[0] // cell), int(c[1] // cell)
            block = grid[max(gx - 2, 0):gx + 3, max(gy - 2, 0):gy + 3]
            near = block[block >= 0]
            if near.size and np.min(np.sum((out[near] - c) ** 2, axis=1)) < r * r:
                continue
            grid[gx, gy] = count
            out[count] = c
            count += 1
            if count == points:
                return out
    raise ValueError(f"could not place {points} points {r:g} apart")


def _spread(xy: np.ndarray, k: int) -> np.ndarray:
    """k well-spread point indices (farthest-point sampling from the point nearest the
    centroid's farthest corner): the fixed points."""
    chosen = [int(np.argmax(np.sum((xy - xy.mean(axis=0)) ** 2, axis=1)))]
    dist = np.sum((xy - xy[chosen[0]]) ** 2, axis=1)
    while len(chosen) < k:
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.sum((xy - xy[nxt]) ** 2, axis=1))
    return np.array(sorted(chosen), dtype=np.int64)


def _std_models(angle_unit: str, overrides: dict[str, tuple[float, float]] | None
                ) -> dict[str, dict[str, float]]:
    """The request's ``std_models`` (angles: a in angle_unit) from radians-based (a, b)."""
    models = {**DEFAULT_STD, **(overrides or {})}
    return {kind: {"a": (a / UNIT[angle_unit]) if kind in ANGULAR else a, "b": b}
            for kind, (a, b) in models.items()}


def _sigma(kind: str, model: dict[str, float], d: np.ndarray, angle_unit: str) -> np.ndarray:
    """σ in radians (angles) or length units: a + b·d (lengths), a + b/d (angles)."""
    if kind in ANGULAR:
        return model["a"] * UNIT[angle_unit] + model["b"] / d
    return model["a"] + model["b"] * d


def generate_network(points: int, *, dimension: int = 2, layout: str = "grid",
                     spacing: float = 400.0, neighbours: int = 5, max_range: float | None = None,
                     fixed: int = 3, datum: list[str] | None = None, angle_unit: str = "gon",
                     gnss: float = 0.0, perturbation: float = 0.05, noise: bool = True,
                     std_models: dict[str, tuple[float, float]] | None = None,
                     seed: int = 0) -> GeneratedNetwork:
    """A network of ``points`` stations (``dimension`` 1, 2 or 3) on a ``layout`` ("grid":
    jittered grid; "random": Poisson-disc-like) of mean ``spacing``. Each station observes its
    ``neighbours`` nearest stations within ``max_range`` (default 2.5·spacing): 2D directions
    (one set per station) and horizontal distances; 3D directions, slope distances and zenith
    angles, plus with probability ``gnss`` per station a GNSS baseline to its nearest
    neighbour; 1D a levelling line to each neighbour (each pair once). ``fixed`` well-spread
    points are fixed (0: a free network, with ``datum`` the datum points or all). ``std_models``
    overrides DEFAULT_STD (angles: a in radians). Noise is drawn from the stated σ with
    ``seed`` (``noise=False``: exact observations); free points start at the truth plus
    N(0, ``perturbation``²) per coordinate."""
    if dimension not in (1, 2, 3):
        raise ValueError("dimension must be 1, 2 or 3")
    if not 0 <= fixed <= points:
        raise ValueError("fixed must lie between 0 and points")
    rng = np.random.default_rng(seed)
    xy = (jittered_grid if layout == "grid" else poisson_disc)(points, spacing, rng)
    z = (300.0 + 40.0 * np.sin(xy[:, 0] / 3000.0) * np.cos(xy[:, 1] / 2500.0)
         + rng.normal(0.0, 5.0, points))
    truth = {1: z[:, None], 2: xy, 3: np.c_[xy, z]}[dimension]
    width = len(str(points - 1))
    names = [f"P{i:0{width}d}" for i in range(points)]
    fixed_idx = _spread(xy, fixed) if fixed else np.empty(0, dtype=np.int64)
    is_fixed = np.zeros(points, dtype=bool)
    is_fixed[fixed_idx] = True

    reach = 2.5 * spacing if max_range is None else max_range
    k = min(neighbours, points - 1)
    dist, nbr = cKDTree(xy).query(xy, k=k + 1)
    dist, nbr = dist[:, 1:], nbr[:, 1:]
    keep = dist <= reach
    s = np.repeat(np.arange(points), k)[keep.ravel()]
    t = nbr.ravel()[keep.ravel()]
    orientation = rng.uniform(0.0, TURN, points)
    models = _std_models(angle_unit, std_models)
    unit = UNIT[angle_unit]
    observations: list[dict[str, Any]] = []

    def noisy(true: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        return true + (rng.normal(0.0, 1.0, true.shape) * sigma if noise else 0.0)

    def scalar(kind: str, key: str, values: np.ndarray, std: np.ndarray | None = None,
               a: np.ndarray = s, b: np.ndarray = t) -> None:
        stds = [None] * len(a) if std is None else std.tolist()
        for i, j, v, sd in zip(a.tolist(), b.tolist(), values.tolist(), stds, strict=True):
            o = {"type": kind, key: names[i], "to": names[j], "value": v}
            if sd is not None:
                o["std"] = sd
            observations.append(o)

    if dimension == 1:
        pairs = np.unique(np.sort(np.c_[s, t], axis=1), axis=0)
        a, b = pairs[:, 0], pairs[:, 1]
        length = np.linalg.norm(xy[b] - xy[a], axis=1)
        sigma = LEVELLING_MM_PER_SQRT_KM * 1e-3 * np.sqrt(length / 1000.0)
        scalar("height_difference", "from", noisy(z[b] - z[a], sigma), sigma, a, b)
    else:
        dx, dy = (xy[t] - xy[s]).T
        hd = np.hypot(dx, dy)
        azimuth = np.arctan2(dx, dy)
        direction = noisy(azimuth - orientation[s],
                          _sigma("direction", models["direction"], hd, angle_unit)) % TURN
        scalar("direction", "station", direction / unit)
        if dimension == 2:
            scalar("distance", "from", noisy(hd, _sigma("distance", models["distance"], hd,
                                                         angle_unit)))
        else:
            dz = z[t] - z[s]
            sd = np.sqrt(hd ** 2 + dz ** 2)
            scalar("slope_distance", "from",
                   noisy(sd, _sigma("slope_distance", models["slope_distance"], sd,
                                    angle_unit)))
            zenith = noisy(np.arctan2(hd, dz),
                           _sigma("zenith_angle", models["zenith_angle"], sd, angle_unit))
            scalar("zenith_angle", "from", zenith / unit)
            if gnss > 0:
                _baselines(observations, names, truth, nbr[:, 0], rng, gnss, noise)

    coords = truth.copy()
    free = ~is_fixed
    coords[free] += rng.normal(0.0, perturbation, (int(free.sum()), dimension))
    request: dict[str, Any] = {
        "dimension": dimension,
        "angle_unit": angle_unit,
        "points": [{"name": n, "coordinates": c, **({"fixed": True} if f else {})}
                   for n, c, f in zip(names, coords.tolist(), is_fixed.tolist(), strict=True)],
        "observations": observations,
    }
    if dimension > 1:
        used = {o["type"] for o in observations}
        request["std_models"] = {kind: m for kind, m in models.items() if kind in used}
    if fixed == 0 and datum is not None:
        request["datum"] = {"points": list(datum)}
    return GeneratedNetwork(request=request, truth=truth, names=names, fixed=fixed_idx,
                            orientation=orientation)


def _baselines(observations: list[dict[str, Any]], names: list[str], truth: np.ndarray,
               nearest: np.ndarray, rng: np.random.Generator, fraction: float,
               noise: bool) -> None:
    """GNSS baselines station → nearest neighbour for a random ``fraction`` of the stations:
    σ_horizontal = 3 mm + 0.5 ppm, σ_z twice that, correlations GNSS_CORRELATION."""
    for i in np.flatnonzero(rng.uniform(size=len(names)) < fraction).tolist():
        j = int(nearest[i])
        delta = truth[j] - truth[i]
        sh = 0.003 + 0.5e-6 * float(np.linalg.norm(delta))
        sig = np.array([sh, sh, 2.0 * sh])
        cov = GNSS_CORRELATION * np.outer(sig, sig)
        value = delta + (np.linalg.cholesky(cov) @ rng.normal(size=3) if noise else 0.0)
        observations.append({"type": "gnss_baseline", "from": names[i], "to": names[j],
                             "value": value.tolist(), "covariance": cov.tolist()})

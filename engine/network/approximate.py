"""Approximate coordinates computed from the observations, as a surveyor computes
them by hand and gama-local's ``acord`` does: for points without coordinates (or with ``null``
components) in a network request, repeated until no further point can be reached:

- **orientation** of a direction set from its known targets (circular mean of t − r);
- **polar points**: a ray (oriented direction, azimuth, or angle from a known backsight /
  to a known foresight) and a horizontal distance from the same known station — traverses are
  repeated polar points;
- **forward intersection** of two rays from different known stations;
- **resection**: three or more directions of one set to known points, solved linearly: with
  points as complex numbers Z = y + i·x (north real, east imaginary) an azimuth is the argument
  of Z, so (T_k − P)·e^{−i r_k}·V is real for the unknown V = e^{−i o}; Im[T_k e^{−i r_k} V −
  e^{−i r_k} U] = 0 is linear in (V, U = P·V), its null vector gives P = U/V;
- **arcs**: three or more horizontal distances to known points (linearised circle
  differences);
- **heights**: height differences (levelling lines), zenith angle with slope or horizontal
  distance, GNSS baselines, coordinate observations, with instrument / target heights
  ``from_dh`` / ``to_dh`` (the observed line runs from X_from + from_dh·up to X_to + to_dh·up).

Of several candidate positions the one with the smallest misfit of all constraints to known
points is taken. Horizontal distances come from ``distance``, from ``slope_distance`` with a
zenith angle of the same line (s = S sin z) or with both heights known (s² = S² − Δz²).

Points that stay undetermined are named in an ``ApproximationUnreachable`` error. Frame: x
east, y north, z up; azimuth atan2(Δx, Δy) clockwise from north (as ``observations``)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import DegenerateConfiguration
from .inputs import NetworkInput, ObservationsOfType
from .observation_types import ANGLE_UNITS
from .parser import parse
from .request_input import network_input

MIN_CROSSING = np.radians(2.0)     # rays crossing at a smaller angle do not intersect well


class ApproximationUnreachable(DegenerateConfiguration):
    """Points whose approximate coordinates cannot be computed from the observations."""

    code = "approximate_coordinates_unreachable"


@dataclass
class _State:
    dim: int
    unit: float
    names: list[str]
    xy: np.ndarray                      # P×2 (NaN unknown); unused in 1D
    z: np.ndarray                       # P (NaN unknown); the height (1D: h)
    orient: dict[str, float] = field(default_factory=dict)
    distances: bool = True              # False: a local frame of arbitrary scale
    strict: bool = True                 # refuse positions their observations contradict

    def plan(self, p: int) -> bool:
        x, y = self.xy[p]
        return self.dim > 1 and not (math.isnan(x) or math.isnan(y))

    def height(self, p: int) -> bool:
        return self.dim != 2 and not math.isnan(self.z[p])


def _azimuth(a: np.ndarray, b: np.ndarray) -> float:
    d = b - a
    return float(np.arctan2(d[0], d[1]))


def _ray_point(origin: np.ndarray, t: float, s: float) -> np.ndarray:
    return origin + s * np.array([np.sin(t), np.cos(t)])


def _intersect(o1: np.ndarray, t1: float, o2: np.ndarray, t2: float) -> np.ndarray | None:
    """Forward intersection of two rays (None when nearly parallel or behind a station)."""
    u1 = np.array([np.sin(t1), np.cos(t1)])
    u2 = np.array([np.sin(t2), np.cos(t2)])
    cross = u1[0] * u2[1] - u1[1] * u2[0]
    if abs(cross) < np.sin(MIN_CROSSING):
        return None
    lam = np.linalg.solve(np.column_stack([u1, -u2]), o2 - o1)
    if lam[0] <= 0 or lam[1] <= 0:
        return None
    return o1 + lam[0] * u1


def _resection(targets: np.ndarray, readings: np.ndarray) -> np.ndarray | None:
    """P from ≥ 3 directions r_k to known targets T_k (module docstring); None if degenerate
    (points on the danger circle, collinear targets)."""
    c = targets.mean(axis=0)
    Z = (targets[:, 1] - c[1]) + 1j * (targets[:, 0] - c[0])
    e = np.exp(-1j * readings)
    a, b = Z * e, -e                    # Im[a V + b U] = 0, V = v1 + i v2, U = u1 + i u2
    A = np.column_stack([a.imag, a.real, b.imag, b.real])
    scale = float(np.abs(Z).max()) or 1.0
    A[:, :2] /= scale
    _u, sv, vt = np.linalg.svd(A)
    if sv.size < 3 or sv[2] < 1e-9 * sv[0]:
        return None                     # a null space of dimension > 1
    null = vt[-1]
    V = (null[0] + 1j * null[1]) / scale
    U = null[2] + 1j * null[3]
    if abs(V) <= 1e-12 * abs(U):
        return None
    P = U / V
    return np.array([P.imag + c[0], P.real + c[1]])


def _trilaterate(centres: np.ndarray, radii: np.ndarray) -> np.ndarray | None:
    """P from ≥ 3 distances to known points: differences of the circle equations (linear)."""
    c0, r0 = centres[0], radii[0]
    A = 2.0 * (centres[1:] - c0)
    rhs = (r0 ** 2 - radii[1:] ** 2 + np.sum(centres[1:] ** 2, axis=1) - np.sum(c0 ** 2))
    if np.linalg.matrix_rank(A, tol=1e-9 * max(float(np.abs(A).max()), 1.0)) < 2:
        return None
    return np.linalg.lstsq(A, rhs, rcond=None)[0]


class _Observations:
    """The observations of a request grouped for the approximation (angles in radians), with
    per point the entries that can locate it (``at``) and its neighbours (``near``)."""

    def __init__(self, inp: NetworkInput, unit: float) -> None:
        P = len(inp.points.names)
        self.sets: dict[str, tuple[int, list[tuple[int, float]]]] = {}
        self.zeniths: dict[tuple[int, int], tuple[float, float, float]] = {}
        self.dhs: list[tuple[int, int, float, float, float]] = []
        self.slopes: list[tuple[int, int, float, float, float]] = []
        self.baselines: list[tuple[int, int, np.ndarray]] = []
        self.coordinates: list[tuple[int, np.ndarray]] = []
        self.at: list[list[tuple]] = [[] for _ in range(P)]
        self.near: list[set[int]] = [set() for _ in range(P)]
        rows = sorted(((int(k), o, r) for o in inp.observations
                       for r, k in enumerate(o.observation)), key=lambda t: t[0])
        for _k, o, r in rows:                       # in request order
            self._add(o, r, inp.set_names, unit)
        for name, (s, rows_) in self.sets.items():
            members = {s} | {t for t, _r in rows_}
            self.at[s].append(("own", name))
            for t, r in rows_:
                self.at[t].append(("set", name, s, r))
            for m in members:
                self.near[m] |= members
        for a, b, S, fdh, tdh in self.slopes:
            self.at[a].append(("slope", b, S, a, b, fdh, tdh))
            self.at[b].append(("slope", a, S, a, b, fdh, tdh))

    def _link(self, *pts: int) -> None:
        for p in pts:
            self.near[p].update(pts)

    def _add(self, o: ObservationsOfType, r: int, set_names: tuple[str, ...],
             unit: float) -> None:
        """Row ``r`` of the observations ``o``."""
        kind = o.type
        pt = dict(zip(o.roles, (int(i) for i in o.points[r]), strict=True))
        v = float(o.value[r, 0])
        dh = (float(o.from_dh[r]), float(o.to_dh[r]))
        if kind == "direction":
            rows = self.sets.setdefault(set_names[int(o.set[r])], (pt["station"], []))[1]
            rows.append((pt["to"], v * unit))
        elif kind == "angle":
            s, f, t, v = pt["station"], pt["from"], pt["to"], v * unit
            self.at[t].append(("ang_to", s, f, v))
            self.at[f].append(("ang_from", s, t, v))
            self._link(s, f, t)
        elif kind == "azimuth":
            a, b, v = pt["from"], pt["to"], v * unit
            self.at[b].append(("az_to", a, v))
            self.at[a].append(("az_from", b, v))
            self._link(a, b)
        elif kind == "distance":
            a, b = pt["from"], pt["to"]
            self.at[b].append(("dist", a, v))
            self.at[a].append(("dist", b, v))
            self._link(a, b)
        elif kind == "slope_distance":
            a, b = pt["from"], pt["to"]
            self.slopes.append((a, b, v, *dh))
            self._link(a, b)
        elif kind == "zenith_angle":
            a, b = pt["from"], pt["to"]
            self.zeniths.setdefault((a, b), (v * unit, *dh))
            self._link(a, b)
        elif kind == "height_difference":
            self.dhs.append((pt["from"], pt["to"], v, *dh))
        elif kind == "gnss_baseline":
            a, b = pt["from"], pt["to"]
            self.baselines.append((a, b, o.value[r].copy()))
            self._link(a, b)
        elif kind == "coordinates":
            value = o.value[r]
            d = value.size // len(o.roles)
            for k, p in enumerate(o.points[r]):
                self.coordinates.append((int(p), value[k * d:(k + 1) * d].copy()))

    def zenith(self, a: int, b: int) -> tuple[float, float, float, bool] | None:
        """The zenith angle of the line a → b (or b → a, flagged reversed)."""
        if (a, b) in self.zeniths:
            return (*self.zeniths[(a, b)], False)
        if (b, a) in self.zeniths:
            return (*self.zeniths[(b, a)], True)
        return None


def _heights(st: _State, obs: _Observations) -> bool:
    """Height transfers (breadth first along levelling lines, baselines, zenith angles with
    slope distances; zenith angles with the horizontal distance of known plan positions);
    True if a height was computed. ``(z_to + to_dh) − (z_from + from_dh)`` = the observed
    height difference of the line."""
    z = st.z
    edges: list[list[tuple[int, float]]] = [[] for _ in range(len(z))]

    def edge(a: int, b: int, dz_line: float, fdh: float, tdh: float) -> None:
        dz = fdh + dz_line - tdh                 # z_b − z_a
        edges[a].append((b, dz))
        edges[b].append((a, -dz))

    for a, b, v, fdh, tdh in obs.dhs:
        edge(a, b, v, fdh, tdh)
    if st.dim == 3:
        for a, b, vec in obs.baselines:
            edge(a, b, float(vec[2]), 0.0, 0.0)
        for a, b, S, fdh, tdh in obs.slopes:
            zen = obs.zenith(a, b)
            if zen is not None:
                edge(a, b, S * np.cos(zen[0]) * (-1.0 if zen[3] else 1.0), fdh, tdh)
        for (a, b), (zen, fdh, tdh) in obs.zeniths.items():
            if st.plan(a) and st.plan(b) and abs(np.sin(zen)) > 1e-12:
                s = float(np.hypot(*(st.xy[b] - st.xy[a])))
                edge(a, b, s * np.cos(zen) / np.sin(zen), fdh, tdh)
    queue = deque(int(p) for p in np.flatnonzero(np.isfinite(z)))
    progress = False
    while queue:
        a = queue.popleft()
        for b, dz in edges[a]:
            if not np.isfinite(z[b]):
                z[b] = z[a] + dz
                progress = True
                queue.append(b)
    return progress


def _circle(st: _State, obs: _Observations, e: tuple) -> float | None:
    """The horizontal distance of a slope-distance entry, if available now."""
    _kind, _q, S, a, b, fdh, tdh = e
    zen = obs.zenith(a, b)
    if zen is not None:
        return abs(S * np.sin(zen[0]))
    if st.height(a) and st.height(b):
        dz = (st.z[b] + tdh) - (st.z[a] + fdh)
        if dz * dz < S * S:
            return float(np.sqrt(S * S - dz * dz))
    return None


def _orient_set(st: _State, obs: _Observations, name: str) -> bool:
    """The orientation of set ``name`` from its known targets (circular mean of t − r)."""
    if name in st.orient:
        return True
    s, rows = obs.sets[name]
    if not st.plan(s):
        return False
    d = [_azimuth(st.xy[s], st.xy[t]) - r for t, r in rows if t != s and st.plan(t)]
    if not d:
        return False
    st.orient[name] = float(np.angle(np.mean(np.exp(1j * np.asarray(d)))))
    return True


def _constraints(st: _State, obs: _Observations, p: int):
    """Rays (station, azimuth) and circles (centre, radius) on the unknown point p from
    known points, and the directions of p's own sets to known points."""
    rays: list[tuple[int, float]] = []
    circles: list[tuple[int, float]] = []
    sets: list[tuple[list[int], list[float]]] = []
    for e in obs.at[p]:
        kind = e[0]
        if kind == "own":
            known = [(t, r) for t, r in obs.sets[e[1]][1] if t != p and st.plan(t)]
            if known:
                sets.append(([t for t, _ in known], [r for _, r in known]))
        elif kind == "set":
            if e[2] != p and _orient_set(st, obs, e[1]):
                rays.append((e[2], e[3] + st.orient[e[1]]))
        elif kind == "az_to" and st.plan(e[1]):
            rays.append((e[1], e[2]))
        elif kind == "az_from" and st.plan(e[1]):
            rays.append((e[1], e[2] + np.pi))
        elif kind in ("ang_to", "ang_from"):
            s, other, v = e[1], e[2], e[3]
            if s != p and other != p and st.plan(s) and st.plan(other):
                t0 = _azimuth(st.xy[s], st.xy[other])
                rays.append((s, t0 + v if kind == "ang_to" else t0 - v))
        elif kind == "dist" and st.distances and e[1] != p and st.plan(e[1]) and e[2] > 0:
            circles.append((e[1], e[2]))
        elif kind == "slope" and st.distances and e[1] != p and st.plan(e[1]):
            r = _circle(st, obs, e)
            if r is not None and r > 0:
                circles.append((e[1], r))
    return rays + _back_rays(rays, sets), circles, sets


def _back_rays(rays: list[tuple[int, float]], sets: list[tuple[list[int], list[float]]]
               ) -> list[tuple[int, float]]:
    """Rays towards p from the known targets of p's own sets, when a ray from one of those
    targets orients the set: the ray (s, t) points from s to p, so p sees s at azimuth
    t + π and the set's orientation is o = t + π − r_s; a target T read at r_T sees p at
    r_T + o + π (an azimuth or oriented direction to p and an angle at p: an intersection)."""
    out: list[tuple[int, float]] = []
    for targets, readings in sets:
        for s, t in rays:
            if s in targets:
                o = t + np.pi - readings[targets.index(s)]
                out += [(q, r + o + np.pi) for q, r in zip(targets, readings, strict=True)
                        if q != s]
                break
    return out


def _locate(st: _State, obs: _Observations, p: int, ambiguous: bool) -> bool:
    """Locate p from the known points (of several candidates the one with the smallest
    misfit); with ``ambiguous`` by two-root constructions too when a third constraint decides
    between the roots."""
    rays, circles, sets = _constraints(st, obs, p)
    n_constraints = len(rays) + len(circles) + sum(len(t) for t, _r in sets)
    if n_constraints < (3 if ambiguous else 2):
        return False
    cands = [c for c in _candidates(st, rays, circles, sets, ambiguous)
             if np.all(np.isfinite(c))]
    if not cands:
        return False
    fits = [_misfit(st, c, rays, circles, sets) for c in cands]
    best = int(np.argmin(fits))
    if st.strict and n_constraints > 2:
        # a position its own observations contradict (rms misfit above 1e-3 of the sight
        # lengths) waits for better-placed neighbours rather than seed a chain of errors
        sights = [float(np.hypot(*(cands[best] - st.xy[s]))) for s, _t in rays] + [
            r for _q, r in circles]
        scale = float(np.mean(sights)) if sights else 1.0
        if math.sqrt(fits[best] / n_constraints) > 1e-3 * scale + 1e-3:
            return False
    st.xy[p] = cands[best]
    return True


def _propagate(st: _State, obs: _Observations) -> bool:
    """Locate points until none more can be: determined constructions along a frontier of
    the points next to newly located ones, a two-root construction only when none is left.
    True on progress."""
    P = len(st.names)
    progress = False
    frontier = {p for p in range(P) if not st.plan(p)}
    while True:
        located = [p for p in sorted(frontier) if not st.plan(p) and _locate(st, obs, p, False)]
        if not located:
            unknown = [p for p in range(P) if not st.plan(p)]
            one = next((p for p in unknown if _locate(st, obs, p, True)), None)
            if one is None:
                return progress
            located = [one]
        progress = True
        frontier = {q for p in located for q in obs.near[p] if not st.plan(q)}


def _seeds(st: _State, obs: _Observations):
    """Local frames to try: a set's station at the origin with the set oriented 0; a known
    point at the origin and a neighbour due north at their horizontal distance (1 without
    one: angles only, the scale comes from the control)."""
    tried: set[int] = set()
    for name, (s, _rows) in obs.sets.items():
        if s not in tried:
            tried.add(s)
            yield s, name, None
    for p in range(len(st.names)):
        if st.plan(p):
            for q in sorted(obs.near[p] - {p}):
                if not st.plan(q):
                    yield p, None, q
                    break


def _local_frames(st: _State, obs: _Observations, max_seeds: int = 50) -> bool:
    """Points reached only through stations whose orientation no known point gives (control
    points not observed from each other, angles without distances): the network is built in a
    local frame (``_seeds``) and moved onto two or more known points by the least-squares
    similarity transformation Z ↦ a·Z + b in complex numbers (Förstner's lecture notes,
    ch. 10: rotation, scale, translation). Without any point of known plan position the
    local frame is the frame. True on progress."""
    unknown = [p for p in range(len(st.names)) if not st.plan(p)]
    if not unknown:
        return False
    none_known = len(unknown) == len(st.names)
    seen: set[int] = set()              # points of local frames tried in vain: same cluster
    tries = 0
    for seed, set_name, other in _seeds(st, obs):
        if seed in seen:
            continue
        tries += 1
        if tries > max_seeds:
            break
        loc = _State(st.dim, st.unit, st.names, np.full_like(st.xy, np.nan), st.z.copy())
        loc.xy[seed] = 0.0
        if set_name is not None:
            loc.orient[set_name] = 0.0
        else:
            d = [e[2] for e in obs.at[seed] if e[0] == "dist" and e[1] == other]
            loc.xy[other] = (0.0, d[0] if d else 1.0)
            loc.distances = bool(d)
        _propagate(loc, obs)
        cluster = np.flatnonzero(np.all(np.isfinite(loc.xy), axis=1))
        new = [p for p in cluster if not st.plan(p)]
        seen.update(int(p) for p in cluster)
        if not new:
            continue
        if none_known:
            st.xy[new] = loc.xy[new]
            return True
        known = [p for p in cluster if st.plan(p)]
        if len(known) < 2:
            continue
        za = loc.xy[known, 0] + 1j * loc.xy[known, 1]
        zb = st.xy[known, 0] + 1j * st.xy[known, 1]
        ca, cb = za.mean(), zb.mean()
        den = float(np.sum(np.abs(za - ca) ** 2))
        if den <= 0:
            continue
        a = complex(np.sum(np.conj(za - ca) * (zb - cb)) / den)
        zn = a * (loc.xy[new, 0] + 1j * loc.xy[new, 1] - ca) + cb
        st.xy[new] = np.column_stack([zn.real, zn.imag])
        return True
    return False


def _misfit(st: _State, P: np.ndarray, rays, circles, sets) -> float:
    """Sum of squared misfits (length units) of a candidate position."""
    total = 0.0
    for s, t in rays:
        d = P - st.xy[s]
        total += (d[0] * np.cos(t) - d[1] * np.sin(t)) ** 2 + (
            min(0.0, d[0] * np.sin(t) + d[1] * np.cos(t))) ** 2
    for q, r in circles:
        total += (float(np.hypot(*(P - st.xy[q]))) - r) ** 2
    for targets, readings in sets:
        T = st.xy[targets]
        az = np.arctan2(T[:, 0] - P[0], T[:, 1] - P[1])
        w = az - np.asarray(readings)
        o = np.angle(np.mean(np.exp(1j * w)))
        dist = np.hypot(T[:, 0] - P[0], T[:, 1] - P[1])
        total += float(np.sum((np.angle(np.exp(1j * (w - o))) * dist) ** 2))
    return total


def _candidates(st: _State, rays, circles, sets, ambiguous: bool) -> list[np.ndarray]:
    """Positions determined by construction (polar, intersection, resection, ≥ 3 arcs); with
    ``ambiguous`` also both roots of a ray and an arc from different stations and of two
    arcs (to be decided by the misfit of further constraints)."""
    out: list[np.ndarray] = []
    for s, t in rays:                       # polar
        for q, r in circles:
            if q == s:
                out.append(_ray_point(st.xy[s], t, r))
    for i in range(len(rays)):              # forward intersection
        for j in range(i + 1, len(rays)):
            if rays[i][0] != rays[j][0]:
                P = _intersect(st.xy[rays[i][0]], rays[i][1], st.xy[rays[j][0]], rays[j][1])
                if P is not None:
                    out.append(P)
    for targets, readings in sets:          # resection
        if len(set(targets)) >= 3:
            P = _resection(st.xy[targets], np.asarray(readings))
            if P is not None:
                out.append(P)
    centres = {q: r for q, r in circles}
    if len(centres) >= 3:                   # arcs
        q = list(centres)
        P = _trilaterate(st.xy[q], np.array([centres[k] for k in q]))
        if P is not None:
            out.append(P)
    if not ambiguous:
        return out
    for q, r in centres.items():            # ray and arc from different stations
        for s, t in rays:
            if s == q:
                continue
            u = np.array([np.sin(t), np.cos(t)])
            d = st.xy[s] - st.xy[q]
            bq, cq = float(d @ u), float(d @ d) - r * r
            disc = bq * bq - cq
            if disc >= 0:
                out.extend(st.xy[s] + lam * u for lam in (-bq + np.sqrt(disc),
                                                          -bq - np.sqrt(disc)) if lam > 0)
    q = list(centres)
    for i in range(len(q)):                 # two arcs
        for j in range(i + 1, len(q)):
            a, b = st.xy[q[i]], st.xy[q[j]]
            d = float(np.hypot(*(b - a)))
            ra, rb = centres[q[i]], centres[q[j]]
            if d <= 0 or d > ra + rb or d < abs(ra - rb):
                continue
            m = (d * d + ra * ra - rb * rb) / (2 * d)
            h = np.sqrt(max(ra * ra - m * m, 0.0))
            e = (b - a) / d
            n = np.array([-e[1], e[0]])
            out.extend([a + m * e + h * n, a + m * e - h * n])
    return out


def _placeholders(inp: NetworkInput) -> NetworkInput:
    """``inp`` with every missing coordinate replaced by a distinct placeholder (point p on
    the curve (p+1, (p+1)², (p+1)³): no two coincide), for the parser's checks of everything
    but the coordinates."""
    X = inp.points.coordinates.copy()
    for p, k in np.argwhere(inp.points.missing):
        X[p, k] = float(p + 1) ** (k + 1)
    return inp.with_coordinates(X)


def approximate_coordinates(spec: Any) -> tuple[NetworkInput, dict[str, list]]:
    """The request ``spec`` (a ``NetworkInput``, or the request ``network_input`` checks)
    with every missing coordinate computed from the observations, and {point name: computed
    coordinates} for the points that had a missing one. Raises ``ApproximationUnreachable``
    naming the points that cannot be reached (a fixed coordinate without its value is
    refused by ``network_input``)."""
    inp = network_input(spec)
    if not inp.missing:
        return inp, {}
    dim = inp.dimension
    unit = ANGLE_UNITS[inp.angle_unit]
    names = list(inp.points.names)
    P = len(names)
    X = inp.points.coordinates
    todo = [int(p) for p in np.flatnonzero(inp.points.missing.any(axis=1))]
    xy = np.full((P, 2), np.nan)
    z = np.full(P, np.nan)
    if dim == 1:
        z[:] = X[:, 0]
    else:
        xy[:] = X[:, :2]
        if dim == 3:
            z[:] = X[:, 2]
    parse(_placeholders(inp))       # names, references and shapes checked first, with paths
    obs = _Observations(inp, unit)
    st = _State(dim, unit, names, xy, z)
    given_xy, given_z = xy.copy(), z.copy()
    for p, value in obs.coordinates:                 # observed coordinates: taken as they are
        if value.size != dim:
            continue
        if dim == 1:
            z[p] = value[0] if not np.isfinite(z[p]) else z[p]
        else:
            if not st.plan(p):
                xy[p] = value[:2]
            if dim == 3 and not np.isfinite(z[p]):
                z[p] = value[2]
    if dim == 3:                                    # baselines carry plan positions
        for _ in range(P):
            grew = False
            for a, b, vec in obs.baselines:
                if st.plan(a) != st.plan(b):
                    src, dst, sign = (a, b, 1.0) if st.plan(a) else (b, a, -1.0)
                    xy[dst] = xy[src] + sign * vec[:2]
                    grew = True
            if not grew:
                break
    while True:
        progress = _heights(st, obs) if dim != 2 else False
        if dim > 1:
            progress = _propagate(st, obs) or progress
            if not progress:
                progress = _local_frames(st, obs)
            if not progress and st.strict:       # what is left: the best positions there are
                st.strict = False
                progress = True
        if not progress:
            break
    # partially given plan coordinates keep their given component
    xy = np.where(np.isfinite(given_xy), given_xy, xy)
    z = np.where(np.isfinite(given_z), given_z, z)
    full = np.column_stack([xy, z])[:, {1: [2], 2: [0, 1], 3: [0, 1, 2]}[dim]]
    unreachable = [p for p in todo if not np.all(np.isfinite(full[p]))]
    if unreachable:
        shown = ", ".join(repr(names[p]) for p in unreachable[:20])
        more = f" and {len(unreachable) - 20} more" if len(unreachable) > 20 else ""
        raise ApproximationUnreachable(
            f"approximate coordinates cannot be computed for {len(unreachable)} point(s): "
            f"{shown}{more} — no chain of observations (polar point, intersection, resection, "
            "arcs, levelling, zenith angle with distance) reaches them from points with "
            "coordinates; give their approximate coordinates or observe them",
            path=("points", unreachable[0], "coordinates"),
            points=[names[p] for p in unreachable])
    out = X.copy()
    computed: dict[str, list] = {}
    for p in todo:
        out[p] = full[p]
        computed[names[p]] = [float(v) for v in full[p]]
    return inp.with_coordinates(out), computed

"""The typed inputs of the network engine: ``NetworkInput``, the checked request of ``POST
/v1/adjust/network`` (same field names, request units: lengths as given, angles in
``angle_unit``). Columns, not one object per observation: the observations are gathered per
type and point roles (``ObservationsOfType``, arrays in request order), so a network of 10⁶
observations costs a few arrays, not 10⁶ objects. Built from plain data by
``engine.network.request_input.network_input`` (the one place that checks shapes and types,
with the request's field paths); ``engine.network.parser`` turns it into the ``NetworkModel``."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True)
class NetworkPoints:
    """``points``: names, approximate coordinates (P×d, request frame; NaN where the request
    gives none: computed by ``engine.network.approximate``) and fixed axes (P×d)."""

    names: tuple[str, ...]
    coordinates: np.ndarray
    fixed: np.ndarray
    index: Mapping[str, int] = field(repr=False, compare=False)
    omitted: frozenset[int] = frozenset()       # points given without any coordinates

    @property
    def missing(self) -> np.ndarray:
        """P×d: which coordinates the request leaves to the approximation."""
        return np.isnan(self.coordinates)


@dataclass(frozen=True)
class ObservationsOfType:
    """The observations of one ``type`` naming points in the roles ``roles`` (``ROLES``;
    coordinates of several points: p0, p1, …), in request order. ``observation`` their
    indices in ``observations``; ``points`` (n×roles) point indices; ``value`` (n×m, m = 1
    for scalars, 3 for baselines, d·points for coordinates); ``std`` (scalars: n, NaN where
    the observation gives none); ``covariance`` (vectors: n×m×m, from ``covariance`` or
    ``std``; None for scalars); ``set`` (directions: index into ``NetworkInput.set_names``);
    ``distance`` (height differences: the optional length, NaN without); ``from_dh`` /
    ``to_dh`` (instrument / target heights, 0 without)."""

    type: str
    roles: tuple[str, ...]
    observation: np.ndarray
    points: np.ndarray
    value: np.ndarray
    std: np.ndarray | None
    covariance: np.ndarray | None
    set: np.ndarray | None
    distance: np.ndarray | None
    from_dh: np.ndarray
    to_dh: np.ndarray


@dataclass(frozen=True)
class CorrelatedGroup:
    """A ``correlated`` entry: scalar observations (indices) and their joint covariance
    (request units: angles in angle_unit², checked symmetric positive definite)."""

    observations: np.ndarray
    covariance: np.ndarray


@dataclass(frozen=True)
class StdModel:
    """``std_models.<type>``: σ = a + b·d (lengths) or a + b/d (angles; a in angle_unit)."""

    a: float = 0.0
    b: float = 0.0


@dataclass(frozen=True)
class DatumPoint:
    """A ``datum.points`` item: the point's name and the axes in the datum (None: every free
    axis); ``as_object`` when the request gave it as {"point", "axes"} (its error paths end
    in ``point``)."""

    point: str
    axes: tuple[str, ...] | None = None
    as_object: bool = False


@dataclass(frozen=True)
class DatumChoice:
    """``datum``: the points of the minimum-norm condition (checked against the points by
    ``engine.network.datum_choice``)."""

    points: tuple[DatumPoint, ...]


@dataclass(frozen=True)
class RelativePair:
    """A ``relative`` pair: the covariance of ``to`` − ``from`` is reported."""

    from_: str
    to: str


@dataclass(frozen=True)
class NetworkInput:
    """The network request, checked (module doc). ``observation_type`` is the type of every
    observation in request order; ``set_names`` the orientation sets of the directions (in
    order of first appearance) and ``set_station`` their stations (point indices).
    ``datum`` (None: every free coordinate) and ``relative`` are checked against the points
    by ``engine.network.datum_choice``; ``confidence`` is ``options.confidence``."""

    dimension: int
    angle_unit: str
    points: NetworkPoints
    observations: tuple[ObservationsOfType, ...]
    observation_type: tuple[str, ...]
    set_names: tuple[str, ...]
    set_station: np.ndarray
    correlated: tuple[CorrelatedGroup, ...] = ()
    std_models: Mapping[str, StdModel] = field(default_factory=dict)
    datum: DatumChoice | None = None
    relative: tuple[RelativePair, ...] = ()
    solver: str = "auto"
    confidence: float | None = None

    @property
    def n_observations(self) -> int:
        return len(self.observation_type)

    @property
    def missing(self) -> bool:
        """Whether some point lacks a coordinate (``NetworkPoints.missing``)."""
        return bool(self.points.missing.any())

    def with_coordinates(self, coordinates: np.ndarray) -> NetworkInput:
        """The input with the points' coordinates ``coordinates`` (P×d)."""
        return replace(self, points=replace(self.points, coordinates=coordinates))

    def subset(self, keep: np.ndarray) -> NetworkInput:
        """The input with the observations ``keep`` only (request indices, ascending),
        renumbered 0…; as checking the request without the others would give it: the
        types and the orientation sets in order of their first kept observation, the
        correlated entries renumbered, with the rows and columns of their kept observations
        (an entry without any is dropped)."""
        keep = np.asarray(keep, dtype=np.int64)
        new = np.full(self.n_observations, -1, dtype=np.int64)
        new[keep] = np.arange(keep.size)
        parts = []
        for o in self.observations:
            rows = np.flatnonzero(new[o.observation] >= 0)
            if rows.size:
                parts.append((int(new[o.observation[rows[0]]]), o, rows))
        parts.sort(key=lambda t: t[0])
        first: dict[int, int] = {}                      # old set → first kept observation
        for _f, o, rows in parts:
            if o.set is not None:
                for s, k in zip(o.set[rows], new[o.observation[rows]], strict=True):
                    first[int(s)] = min(first.get(int(s), k), int(k))
        sets = sorted(first, key=first.__getitem__)
        set_of = np.full(len(self.set_names), -1, dtype=np.int64)
        set_of[sets] = np.arange(len(sets))

        def cut(a: np.ndarray | None, rows: np.ndarray) -> np.ndarray | None:
            return None if a is None else a[rows]

        observations = tuple(ObservationsOfType(
            type=o.type, roles=o.roles, observation=new[o.observation[rows]],
            points=o.points[rows], value=o.value[rows], std=cut(o.std, rows),
            covariance=cut(o.covariance, rows),
            set=None if o.set is None else set_of[o.set[rows]],
            distance=cut(o.distance, rows), from_dh=o.from_dh[rows], to_dh=o.to_dh[rows])
            for _f, o, rows in parts)
        correlated = []
        for g in self.correlated:
            kept = np.flatnonzero(new[g.observations] >= 0)
            if kept.size == g.observations.size:
                correlated.append(CorrelatedGroup(observations=new[g.observations],
                                                  covariance=g.covariance))
            elif kept.size:
                correlated.append(CorrelatedGroup(observations=new[g.observations[kept]],
                                                  covariance=g.covariance[np.ix_(kept, kept)]))
        return replace(self, observations=observations,
                       observation_type=tuple(self.observation_type[int(k)] for k in keep),
                       set_names=tuple(self.set_names[s] for s in sets),
                       set_station=self.set_station[np.asarray(sets, dtype=np.int64)],
                       correlated=tuple(correlated))

"""``POST /v1/adjust/network``: the request (``schemas.network.NetworkRequest``) → a
``NetworkProblem`` (``engine.network.problem``) for the one dispatcher (``app.estimation.run``):
the size limits, the observations the options drop before the adjustment (undeclared points,
misclosures beyond a tolerance), and the start coordinates that every re-adjustment of a
strategy shares."""

from __future__ import annotations

from typing import Any

from engine.errors import ComputeLimitExceeded
from engine.network.approximate import approximate_coordinates, missing
from engine.network.misclosure import drop_misclosed
from engine.network.problem import NetworkProblem
from engine.network.request_edits import drop_undeclared
from engine.network.request_input import network_input
from schemas.network import CoordinateObservation, GnssBaseline, NetworkRequest

from .. import convert
from ..settings import Settings

# which request keys name the points of each observation type, in the order of the answer
POINT_KEYS = {"height_difference": ("from_", "to"), "distance": ("from_", "to"),
               "slope_distance": ("from_", "to"), "zenith_angle": ("from_", "to"),
               "gnss_baseline": ("from_", "to"), "direction": ("station", "to", "set"),
               "angle": ("station", "from_", "to"), "coordinates": ("point",),
               "azimuth": ("from_", "to")}


def check_size(req: NetworkRequest, settings: Settings) -> None:
    """413 ``limit_exceeded`` beyond ``settings.max_observations`` observation rows (a
    baseline counts 3, coordinates d) or points."""
    rows = sum(len(o.value) if isinstance(o, CoordinateObservation | GnssBaseline) else 1
               for o in req.observations)
    limit = settings.max_observations
    if rows > limit:
        raise ComputeLimitExceeded(f"the network has {rows} observations (scalar rows); at "
                                   f"most {limit} are accepted (BAARDA_MAX_OBSERVATIONS)",
                                   path=("observations",), limit=limit)
    if len(req.points) > limit:
        raise ComputeLimitExceeded(f"the network has {len(req.points)} points; at most {limit}"
                                   " are accepted (BAARDA_MAX_OBSERVATIONS)",
                                   path=("points",), limit=limit)


def group_of_observations(req: NetworkRequest) -> list[int] | None:
    """With ``correlated`` entries: the diagnostics group of every observation (groups in the
    order of their first observation), else None (group g = observation g)."""
    if not req.correlated:
        return None
    entry_of = {g: e for e, c in enumerate(req.correlated) for g in c.observations}
    out, first = [], {}
    n = 0
    for g in range(len(req.observations)):
        e = entry_of.get(g)
        if e is None:
            out.append(n)
            n += 1
        else:
            if e not in first:
                first[e] = n
                n += 1
            out.append(first[e])
    return out


def without_ignored(req: NetworkRequest) -> tuple[NetworkRequest, list[dict[str, Any]]]:
    """The request without the observations ``options`` asks to ignore
    (``ignore_undeclared_points``, ``tolerance_absolute``), and those (indices in the request
    as sent)."""
    ignored: list[dict[str, Any]] = []
    if req.options is not None and req.options.ignore_undeclared_points:
        kept, ignored = drop_undeclared(req.spec())
        if ignored:
            req = NetworkRequest.model_validate(kept)
    if req.options is not None and req.options.tolerance_absolute is not None:
        kept, far = drop_misclosed(req.spec(), req.options.tolerance_absolute,
                                   req.options.tolerance_angular_reference)
        if far:                 # indices in the request as sent
            sent = [k for k in range(len(req.observations) + len(ignored))
                    if k not in {i["observation"] for i in ignored}]
            ignored += [{**i, "observation": sent[i["observation"]]} for i in far]
            req = NetworkRequest.model_validate(kept)
    return req, ignored


def network_problem(req: NetworkRequest) -> NetworkProblem:
    """The network as a ``Problem`` on its typed inputs (``NetworkInput``, checked once
    here by the engine's converter: the request model mirrors its fields); with a strategy
    (``outliers`` = snooping, ``variance_components``) the missing coordinates are computed
    once here, so that every re-adjustment starts from the same approximate coordinates.
    Without a strategy a request that lacks coordinates goes as plain data: the adjustment
    computes them (and knows that they were not given)."""
    spec, o = req.spec(), req.options
    computed = None
    if o is not None and (o.variance_components is not None or o.outliers == "snooping"):
        computed = {}
        if missing(spec):
            spec, computed = approximate_coordinates(spec)
    typed = spec if missing(spec) else network_input(spec)
    return NetworkProblem(typed, convert.options(req.options), approximate=computed)

"""``POST /v1/adjust/network``: the request (``schemas.network.NetworkRequest``) → a
``NetworkProblem`` (``engine.network.problem``) for the one dispatcher (``app.estimation.run``):
the size limits, the observations the options drop before the adjustment (undeclared points,
misclosures beyond a tolerance), and the start coordinates that every re-adjustment of a
strategy shares. The engine's typed input (``NetworkInput``) is read from the request model's
objects as they are (``engine.network.request_input.network_input``), never from a dict."""

from __future__ import annotations

from typing import Any

import numpy as np

from engine.errors import ComputeLimitExceeded, InvalidInput
from engine.network.approximate import approximate_coordinates
from engine.network.inputs import NetworkInput
from engine.network.misclosure import drop_misclosed
from engine.network.problem import NetworkProblem
from engine.network.request_edits import undeclared_observations
from engine.network.request_input import network_input
from schemas.network import (
    CoordinateObservation,
    CorrelatedObservations,
    GnssBaseline,
    NetworkRequest,
)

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


def without_observations(req: NetworkRequest, drop: set[int]) -> NetworkRequest:
    """The request without the observations ``drop`` (request indices): the ``correlated``
    entries renumbered, the rows and columns of their dropped observations removed (an entry
    left without any is dropped), as ``NetworkInput.subset`` leaves them out."""
    new: dict[int, int] = {}
    kept = []
    for k, o in enumerate(req.observations):
        if k not in drop:
            new[k] = len(kept)
            kept.append(o)
    correlated = None
    if req.correlated is not None:
        correlated = []
        for entry in req.correlated:
            ids = entry.observations
            keep = [i for i, g in enumerate(ids) if g in new]
            if keep:
                C = np.asarray(entry.covariance, dtype=float)
                if C.shape == (len(ids), len(ids)):
                    C = C[np.ix_(keep, keep)]
                correlated.append(CorrelatedObservations(
                    observations=[new[ids[i]] for i in keep], covariance=C.tolist()))
    return req.model_copy(update={"observations": kept, "correlated": correlated})


def without_ignored(req: NetworkRequest
                    ) -> tuple[NetworkRequest, NetworkInput | None, list[dict[str, Any]]]:
    """The request without the observations ``options`` asks to ignore
    (``ignore_undeclared_points``, ``tolerance_absolute``), its typed input when the
    tolerance needed it (else None), and the ignored observations (indices in the request
    as sent)."""
    ignored: list[dict[str, Any]] = []
    o = req.options
    if o is not None and o.ignore_undeclared_points:
        ignored = undeclared_observations(req)
        if len(ignored) == len(req.observations):
            raise InvalidInput("every observation names a point that is not in points",
                               path=("observations",))
        if ignored:
            req = without_observations(req, {i["observation"] for i in ignored})
    typed = None
    if o is not None and o.tolerance_absolute is not None:
        typed, far = drop_misclosed(req, o.tolerance_absolute, o.tolerance_angular_reference)
        if far:                 # indices in the request as sent
            sent = [k for k in range(len(req.observations) + len(ignored))
                    if k not in {i["observation"] for i in ignored}]
            ignored += [{**i, "observation": sent[i["observation"]]} for i in far]
            req = without_observations(req, {i["observation"] for i in far})
    return req, typed, ignored


def network_problem(req: NetworkRequest, typed: NetworkInput | None = None) -> NetworkProblem:
    """The network as a ``Problem`` on its typed inputs (``typed``, else read from ``req``
    by the engine's converter: the request model mirrors its fields); with a strategy
    (``outliers`` = snooping, ``variance_components``) the missing coordinates are computed
    once here, so that every re-adjustment starts from the same approximate coordinates.
    Without a strategy the adjustment computes them (and reports that they were not
    given)."""
    inp = network_input(req) if typed is None else typed
    o = req.options
    computed = None
    if o is not None and (o.variance_components is not None or o.outliers == "snooping"):
        inp, computed = approximate_coordinates(inp)
    return NetworkProblem(inp, convert.options(o), approximate=computed)

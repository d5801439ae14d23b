"""The observations a request leaves out before it is adjusted: the points an observation
names, and those that name undeclared points (``options.ignore_undeclared_points``; the
misclosures beyond a tolerance are ``engine.network.misclosure``). The request is read, never
changed: the caller leaves the observations out of its own request, the typed input of the
rest is ``NetworkInput.subset``."""

from __future__ import annotations

from typing import Any

from .observation_types import TYPES
from .request_fields import field, named_point, observation_roles


def observation_points(o: Any, kind: str) -> list:
    """The point names an observation gives, in role order (None where one is missing)."""
    _, where = observation_roles(o, kind)
    return [named_point(o, at) for at in where]


def undeclared_observations(spec: Any) -> list[dict[str, Any]]:
    """The observations of the request ``spec`` (plain data or request objects,
    ``engine.network.request_fields``) that name points not in ``points``: {observation
    (request index), type, points (the undeclared names), reason}, in request order."""
    declared = {str(field(p, "name")) for p in field(spec, "points") or []}
    out = []
    for k, o in enumerate(field(spec, "observations") or []):
        kind = field(o, "type")
        if kind not in TYPES:
            continue
        named = observation_points(o, kind)
        missing = [str(n) for n in named if n is not None and str(n) not in declared]
        if missing:
            out.append({"observation": k, "type": kind, "points": missing,
                        "reason": "undeclared_point"})
    return out

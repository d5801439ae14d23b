"""Edits of a network request before it is adjusted: the points an observation names, and
requests without some observations (undeclared points, ``engine.network.misclosure``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InvalidInput
from .observation_types import TYPES
from .request_fields import observation_roles


def observation_points(o: dict[str, Any], kind: str) -> list:
    """The point names an observation gives, in role order (None where one is missing)."""
    _, where = observation_roles(o, kind)
    return [o.get(at[0]) if len(at) == 1 else o.get(at[0])[at[1]] for at in where]


def drop_undeclared(spec: dict[str, Any]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """``options.ignore_undeclared_points``: the request without the observations that name
    points not in ``points`` (``drop_observations``), and the dropped ones: {observation
    (request index), type, points (the undeclared names), reason}."""
    declared = {str(p.get("name")) for p in spec.get("points") or [] if isinstance(p, dict)}
    drop: dict[int, dict[str, Any]] = {}
    for k, o in enumerate(spec.get("observations") or []):
        kind = o.get("type") if isinstance(o, dict) else None
        if kind not in TYPES:
            continue
        named = observation_points(o, kind)
        missing = [str(n) for n in named if n is not None and str(n) not in declared]
        if missing:
            drop[k] = {"observation": k, "type": kind, "points": missing,
                       "reason": "undeclared_point"}
    if not drop:
        return spec, []
    return (drop_observations(spec, drop, "every observation names a point that is not in "
                                          "points"), list(drop.values()))


def drop_observations(spec: dict[str, Any], drop, empty: str) -> dict[str, Any]:
    """The request without the observations indexed by ``drop`` (``correlated`` entries
    renumbered, their dropped members' rows and columns removed); ``empty``: the message
    when none is left."""
    kept, new = [], {}
    for k, o in enumerate(spec.get("observations") or []):
        if k not in drop:
            new[k] = len(kept)
            kept.append(o)
    if not kept:
        raise InvalidInput(empty, path=("observations",))
    entries = []
    for entry in spec.get("correlated") or []:
        ids = list(entry.get("observations") or [])
        keep = [i for i, g in enumerate(ids) if g in new]
        if keep:
            C = np.asarray(entry.get("covariance"), dtype=float)
            if C.shape == (len(ids), len(ids)):
                C = C[np.ix_(keep, keep)]
            entries.append({"observations": [new[ids[i]] for i in keep],
                            "covariance": C.tolist()})
    out = {**spec, "observations": kept}
    if spec.get("correlated") is not None:
        out["correlated"] = entries
    return out

"""The fields of a request observation: a finite number, and the points it names in
role order (``ROLES``; ``coordinates`` take ``point`` or ``points``)."""

from __future__ import annotations

import numpy as np

from ..errors import InvalidInput
from .observation_types import ROLES


def number(value, path: tuple, what: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{what} must be a number", path=path) from exc
    if not np.isfinite(x):
        raise InvalidInput(f"{what} must be finite", path=path)
    return x


def observation_roles(o: dict, kind: str) -> tuple[list[str], list[tuple]]:
    """The point roles of an observation and where each is named in it: a coordinate
    observation of several points (``points``) has roles p0, p1, … (``("points", i)``)."""
    if kind == "coordinates" and o.get("points") is not None:
        pts = o.get("points")
        if o.get("point") is not None:
            raise InvalidInput("give 'point' or 'points', not both", path=("points",))
        if not isinstance(pts, (list, tuple)) or not pts:
            raise InvalidInput("'points' must list at least one point name", path=("points",))
        return [f"p{i}" for i in range(len(pts))], [("points", i) for i in range(len(pts))]
    return list(ROLES[kind]), [(r,) for r in ROLES[kind]]

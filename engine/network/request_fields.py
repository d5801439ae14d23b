"""The fields of a network request: read from plain data (dicts) or from objects with the
same attribute names (``from_`` for ``from``, as the request models of ``schemas.network``),
a finite number, and the points an observation names in role order (``ROLES``;
``coordinates`` take ``point`` or ``points``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import InvalidInput
from .observation_types import ROLES

ATTRIBUTES = {"from": "from_"}       # request keys that are Python keywords


class _Attributes(Mapping):
    """The attributes of an object without ``__dict__`` as a read-only mapping."""

    def __init__(self, o: Any) -> None:
        self._o = o

    def __getitem__(self, key: str) -> Any:
        try:
            return getattr(self._o, ATTRIBUTES.get(key, key))
        except AttributeError:
            raise KeyError(key) from None

    def __iter__(self):
        return iter(())

    def __len__(self) -> int:
        return 0


def record(o: Any) -> Mapping:
    """``o`` as a mapping of its request keys: a mapping itself, else the instance's
    ``__dict__`` (where the request models keep their fields; ``from_`` also as ``from``),
    else its attributes."""
    if isinstance(o, dict | Mapping):
        return o
    values = getattr(o, "__dict__", None)
    if values is None:
        return _Attributes(o)
    if "from_" in values:
        return {**values, "from": values["from_"]}
    return values


def field(o: Any, key: str, default: Any = None) -> Any:
    """The request field ``key`` of ``o`` (``record``; ``default`` when absent)."""
    return record(o).get(key, default)


def number(value, path: tuple, what: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{what} must be a number", path=path) from exc
    if not np.isfinite(x):
        raise InvalidInput(f"{what} must be finite", path=path)
    return x


def observation_roles(o: Any, kind: str) -> tuple[list[str], list[tuple]]:
    """The point roles of an observation and where each is named in it: a coordinate
    observation of several points (``points``) has roles p0, p1, … (``("points", i)``)."""
    if kind == "coordinates" and field(o, "points") is not None:
        pts = field(o, "points")
        if field(o, "point") is not None:
            raise InvalidInput("give 'point' or 'points', not both", path=("points",))
        if not isinstance(pts, (list, tuple)) or not pts:
            raise InvalidInput("'points' must list at least one point name", path=("points",))
        return [f"p{i}" for i in range(len(pts))], [("points", i) for i in range(len(pts))]
    return list(ROLES[kind]), [(r,) for r in ROLES[kind]]


def named_point(o: Any, at: tuple) -> Any:
    """The point name at ``at`` (``observation_roles``) of observation ``o`` (None if absent)."""
    v = field(o, at[0])
    return v if len(at) == 1 or v is None else v[at[1]]

"""Thin re-export of the network request helpers that live in ``app.routers.network``
(another change reworks networks; until then ``design_network`` takes them from here, not
from the router)."""

from ..routers.network import POINT_KEYS, check_size, group_of_observations

__all__ = ["POINT_KEYS", "check_size", "group_of_observations"]

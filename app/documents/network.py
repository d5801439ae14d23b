"""Thin re-export of the network serialisers that live in ``app.routers.network`` (another
change reworks networks; until then ``design_network`` takes them from here, not from the
router)."""

from ..routers.network import points_json, relative_json

__all__ = ["points_json", "relative_json"]

"""The observation types of a geodetic network: their names, which dimension takes which,
their roles (which points they name), the angle units and the angular types."""

from __future__ import annotations

import numpy as np

ANGLE_UNITS = {"rad": 1.0, "gon": np.pi / 200.0, "deg": np.pi / 180.0}
ANGULAR = {"direction", "angle", "zenith_angle", "azimuth"}
TYPES = ("height_difference", "distance", "slope_distance", "direction", "angle",
         "zenith_angle", "coordinates", "gnss_baseline", "azimuth")
ALLOWED = {1: {"height_difference", "coordinates"},
           2: {"distance", "direction", "angle", "coordinates", "azimuth"},
           3: set(TYPES)}
HEIGHTS = ("slope_distance", "zenith_angle", "height_difference")   # take from_dh / to_dh
ROLES = {"height_difference": ("from", "to"), "distance": ("from", "to"),
         "slope_distance": ("from", "to"), "direction": ("station", "to"),
         "angle": ("station", "from", "to"), "zenith_angle": ("from", "to"),
         "coordinates": ("point",), "gnss_baseline": ("from", "to"), "azimuth": ("from", "to")}

"""Misclosures at the approximate coordinates, and the observations beyond a tolerance
(GNU Gama's ``tol-abs``: gama-local sets observations whose absolute term exceeds it passive
before adjusting; lengths compare directly, angular terms as the length they subtend at the
observation's distance, the horizontal one for directions, angles (station to the first
target) and azimuths, the slope one for zenith angles — Gama's ``LocalNetwork::
test_abs_term``, lib/gnu_gama/local/network.cpp)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .approximate import approximate_coordinates, missing
from .observation_types import ROLES
from .parser import parse
from .request_edits import drop_observations, observation_points


def misclosures(spec: dict[str, Any], angular_reference: float | None = None) -> np.ndarray:
    """Per observation (request order): the largest |observed − computed| over its rows at
    the approximate coordinates (computed when points lack them) and the approximate
    orientations, in the request's length unit (angles × distance, see the module; with
    ``angular_reference`` (angle unit) angles first × reference/σ)."""
    if missing(spec):
        spec, _ = approximate_coordinates(spec)
    model = parse(spec)
    x = model.start()
    f, _ = model.evaluate(x, jacobian=False)
    w = np.abs(model.residual(f, model.observed()))
    X, _ = model.split(x)
    for b in model.blocks:
        if not b.angular:
            continue
        first = "station" if b.kind == "angle" else ROLES[b.kind][0]
        target = "from" if b.kind == "angle" else "to"
        D = X[b.pts[target]] - X[b.pts[first]]
        d = np.linalg.norm(D if b.kind == "zenith_angle" else D[:, :2], axis=1)
        w[b.row] *= d
        if angular_reference is not None:
            w[b.row] *= angular_reference * model.unit / np.sqrt(b.cov[:, 0, 0])
    row_obs = np.repeat(np.arange(model.n_obs), np.diff(model.obs_rows))
    out = np.zeros(model.n_obs)
    np.maximum.at(out, row_obs, w)
    return out


def drop_misclosed(spec: dict[str, Any], tolerance: float,
                   angular_reference: float | None = None
                   ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The request without the observations whose misclosure (``misclosures``) exceeds
    ``tolerance``, and the dropped ones: {observation (request index), type, points, reason,
    misclosure}."""
    w = misclosures(spec, angular_reference)
    obs = spec.get("observations") or []
    drop = {}
    for k in np.flatnonzero(w > tolerance):
        o = obs[k]
        names = [str(n) for n in observation_points(o, o["type"]) if n is not None]
        drop[int(k)] = {"observation": int(k), "type": o["type"], "points": names,
                        "reason": "tolerance_absolute", "misclosure": float(w[k])}
    if not drop:
        return spec, []
    return drop_observations(spec, drop, "every observation exceeds tolerance_absolute"), \
        list(drop.values())

"""Misclosures at the approximate coordinates, and the observations beyond a tolerance
(GNU Gama's ``tol-abs``: gama-local sets observations whose absolute term exceeds it passive
before adjusting; lengths compare directly, angular terms as the length they subtend at the
observation's distance, the horizontal one for directions, angles (station to the first
target) and azimuths, the slope one for zenith angles — Gama's ``LocalNetwork::
test_abs_term``, lib/gnu_gama/local/network.cpp)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InvalidInput
from .approximate import approximate_coordinates
from .inputs import NetworkInput
from .observation_types import ROLES
from .parser import parse
from .request_input import network_input


def misclosures(spec: Any, angular_reference: float | None = None) -> np.ndarray:
    """Per observation (request order) of ``spec`` (a ``NetworkInput``, or the request
    ``network_input`` checks): the largest |observed − computed| over its rows at the
    approximate coordinates (computed when points lack them) and the approximate
    orientations, in the request's length unit (angles × distance, see the module; with
    ``angular_reference`` (angle unit) angles first × reference/σ)."""
    inp, _ = approximate_coordinates(spec)
    model = parse(inp)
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


def drop_misclosed(spec: Any, tolerance: float, angular_reference: float | None = None
                   ) -> tuple[NetworkInput, list[dict[str, Any]]]:
    """The typed request (``NetworkInput.subset``, coordinates as the request gives them)
    without the observations whose misclosure (``misclosures``) exceeds ``tolerance``, and
    the dropped ones: {observation (request index), type, points, reason, misclosure}."""
    inp = network_input(spec)
    w = misclosures(inp, angular_reference)
    far = np.flatnonzero(w > tolerance)
    if not far.size:
        return inp, []
    if far.size == inp.n_observations:
        raise InvalidInput("every observation exceeds tolerance_absolute",
                           path=("observations",))
    names = inp.points.names
    where = {int(k): (o, r) for o in inp.observations
             for r in np.flatnonzero(np.isin(o.observation, far))
             for k in (o.observation[r],)}
    dropped = []
    for k in far.tolist():
        o, r = where[k]
        dropped.append({"observation": k, "type": o.type,
                        "points": [names[int(p)] for p in o.points[r]],
                        "reason": "tolerance_absolute", "misclosure": float(w[k])})
    return inp.subset(np.setdiff1d(np.arange(inp.n_observations), far)), dropped

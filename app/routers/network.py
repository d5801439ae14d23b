"""``POST /v1/adjust/network``: geodetic network adjustment (levelling, distances, directions,
angles, zenith angles, coordinates, GNSS baselines) with error ellipses, the datum of free
networks and the full self-diagnosis per observation (issue 7)."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Body, Depends

from engine.errors import ComputeLimitExceeded
from engine.network import ErrorEllipses, NetworkResult, adjust_network
from engine.result import EstimationResult
from schemas.network import (
    FREE_NETWORK_EXAMPLE,
    GNSS_EXAMPLE,
    LEVELLING_EXAMPLE,
    QUADRILATERAL_EXAMPLE,
    CoordinateObservation,
    GnssBaseline,
    NetworkRequest,
    NetworkResponse,
)

from .. import convert, serialize
from ..problems import json_safe
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/adjust", tags=["adjustment"])

# which request keys name the points of each observation type, in the order of the answer
_POINT_KEYS = {"height_difference": ("from_", "to"), "distance": ("from_", "to"),
               "slope_distance": ("from_", "to"), "zenith_angle": ("from_", "to"),
               "gnss_baseline": ("from_", "to"), "direction": ("station", "to", "set"),
               "angle": ("station", "from_", "to"), "coordinates": ("point",)}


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


def _ellipses(e: ErrorEllipses | None, dimension: int) -> list[dict[str, Any] | None]:
    """Per entry: the 2D ``ellipse`` or the 3D ``ellipsoid`` object (None in 1D)."""
    if e is None:
        return []
    semi = serialize.column(e.semi_axes)
    semi_emp = (serialize.column(e.semi_axes_empirical) if e.semi_axes_empirical is not None
                else [None] * len(semi))
    if dimension == 2:
        azimuth = serialize.column(e.azimuth)
        return [{"semi_major": s[0], "semi_minor": s[1], "azimuth": a,
                 "semi_major_empirical": None if se is None else se[0],
                 "semi_minor_empirical": None if se is None else se[1]}
                for s, a, se in zip(semi, azimuth, semi_emp, strict=True)]
    axes = serialize.column(np.swapaxes(np.asarray(e.axes), 1, 2))    # columns → rows
    return [{"semi_axes": s, "axes": ax, "semi_axes_empirical": se}
            for s, ax, se in zip(semi, axes, semi_emp, strict=True)]


def _shape_key(dimension: int) -> str | None:
    return {2: "ellipse", 3: "ellipsoid"}.get(dimension)


def _points(r: NetworkResult) -> list[dict[str, Any]]:
    n = len(r.point_names)
    cov_emp = (serialize.column(r.covariance_empirical) if r.covariance_empirical is not None
               else [None] * n)
    std_emp = (serialize.column(r.std_empirical) if r.std_empirical is not None
               else [None] * n)
    out = [{"name": name, "fixed": bool(f), "coordinates": c, "std": s, "std_empirical": se,
            "covariance": cv, "covariance_empirical": ce}
           for name, f, c, s, se, cv, ce in zip(
               r.point_names, np.asarray(r.point_fixed).tolist(),
               serialize.column(r.coordinates), serialize.column(r.std), std_emp,
               serialize.column(r.covariance), cov_emp, strict=True)]
    key = _shape_key(r.dimension)
    if key is not None:
        for entry, shape in zip(out, _ellipses(r.ellipses, r.dimension), strict=True):
            entry[key] = shape
    return out


def _orientations(r: NetworkResult) -> list[dict[str, Any]]:
    n = len(r.set_names)
    emp = (serialize.column(r.orientation_std_empirical)
           if r.orientation_std_empirical is not None else [None] * n)
    return [{"set": s, "station": st, "value": v, "std": sd, "std_empirical": se}
            for s, st, v, sd, se in zip(r.set_names, r.set_stations,
                                        serialize.column(r.orientation),
                                        serialize.column(r.orientation_std), emp, strict=True)]


def _relative(r: NetworkResult) -> list[dict[str, Any]]:
    n = len(r.relative_pairs)
    if n == 0:
        return []
    emp = (serialize.column(r.relative_covariance_empirical)
           if r.relative_covariance_empirical is not None else [None] * n)
    out = [{"from": a, "to": b, "difference": d, "covariance": c, "covariance_empirical": ce}
           for (a, b), d, c, ce in zip(r.relative_pairs,
                                       serialize.column(r.relative_difference),
                                       serialize.column(r.relative_covariance), emp,
                                       strict=True)]
    key = _shape_key(r.dimension)
    if key is not None:
        for entry, shape in zip(out, _ellipses(r.relative_ellipses, r.dimension), strict=True):
            entry[key] = shape
    return out


def _per_observation(values: np.ndarray, offsets: np.ndarray, scalar: bool) -> list:
    flat = serialize.column(values)
    if scalar:
        return flat
    return [flat[a] if b - a == 1 else flat[a:b]
            for a, b in zip(offsets[:-1].tolist(), offsets[1:].tolist(), strict=True)]


def _observations(req: NetworkRequest, r: NetworkResult) -> list[dict[str, Any]]:
    offsets = np.asarray(r.observation_offsets)
    scalar = bool(np.array_equal(offsets, np.arange(len(offsets))))
    observed = _per_observation(r.observed, offsets, scalar)
    fitted = _per_observation(r.fitted, offsets, scalar)
    std = _per_observation(r.observation_std, offsets, scalar)
    out = []
    for o, ob, f, s in zip(req.observations, observed, fitted, std, strict=True):
        entry: dict[str, Any] = {"type": o.type}
        for key in _POINT_KEYS[o.type]:
            entry["from" if key == "from_" else key] = getattr(o, key)
        if o.type == "direction" and o.set is None:
            entry["set"] = o.station
        entry.update(observed=ob, fitted=f, std=s)
        out.append(entry)
    return out


def _gauge(r: NetworkResult) -> dict[str, Any] | None:
    g = r.gauge
    if g is None:
        return None
    return {"defect": int(g.defect), "freedoms": list(g.freedoms), "method": g.method,
            "datum_points": list(g.datum_points)}


def _self_diagnosis(r: NetworkResult) -> dict[str, Any]:
    """Diagnostics, variance factor, summary, convergence and test levels, serialised by
    ``app.serialize.estimation`` as for every estimation endpoint (the network's unknowns and
    coordinates are reported per point instead of as a parameter vector)."""
    empty = np.empty(0)
    shell = EstimationResult(parameter_names=[], values=empty,
                             covariance_theoretical=np.empty((0, 0)), covariance_empirical=None,
                             fitted=empty, residuals=empty, variance_factor=r.variance_factor,
                             diagnostics=r.diagnostics, summary=r.summary,
                             convergence=r.convergence)
    doc = serialize.estimation(shell)
    return {k: doc[k] for k in ("diagnostics", "variance_factor", "summary", "test_levels",
                                "convergence")}


def network_document(req: NetworkRequest, r: NetworkResult) -> dict[str, Any]:
    """The response document of ``POST /v1/adjust/network`` (schemas.network.NetworkResponse).
    Built with the cyclic GC paused (10⁵ small containers, as ``serialize.diagnostics``)."""
    with serialize._gc_paused():
        return {"dimension": r.dimension, "angle_unit": r.angle_unit, "points": _points(r),
                "orientations": _orientations(r), "relative": _relative(r),
                "gauge": _gauge(r), "observations": _observations(req, r),
                **_self_diagnosis(r), "solver": json_safe(r.solver)}


def solve_network(req: NetworkRequest, settings: Settings) -> dict[str, Any]:
    """Request → engine → response document (runs in a worker thread)."""
    check_size(req, settings)
    result = adjust_network(req.spec(), convert.options(req.options))
    return network_document(req, result)


@router.post("/network", response_model=NetworkResponse, responses=ESTIMATION_ERRORS,
             summary="Geodetic network adjustment (1D, 2D, 3D) with error ellipses, datum and "
                     "self-diagnosis")
async def network(
    req: Annotated[NetworkRequest, Body(openapi_examples={
        "levelling": {"summary": "A levelling loop of four benchmarks with a diagonal, one "
                                 "height fixed", "value": LEVELLING_EXAMPLE},
        "quadrilateral": {"summary": "A braced quadrilateral: directions (gon) and distances, "
                                     "two fixed points, a relative ellipse",
                          "value": QUADRILATERAL_EXAMPLE},
        "free": {"summary": "A free 2D network (no control points): minimum-norm datum on "
                            "four of its five points", "value": FREE_NETWORK_EXAMPLE},
        "gnss": {"summary": "A small 3D GNSS network: six baselines with full 3×3 "
                            "covariances, one point fixed", "value": GNSS_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Least-squares adjustment of a network of points in a local Cartesian frame (x east,
    y north, z up; azimuth = atan2(Δx, Δy), clockwise from north; no earth curvature,
    refraction or instrument heights). Gauss–Newton from the given (approximate) coordinates;
    one orientation unknown per direction set. Free networks: the datum defect is detected and
    fixed by the minimum-norm condition on the datum points (`gauge` in the answer).
    Per point: coordinates, both covariances, standard (1σ) error ellipse (2D) or ellipsoid
    (3D); per observation: observed, fitted and a priori std, and in `diagnostics` the full
    self-diagnosis (one group per observation, in request order; angular quantities in
    `angle_unit`). Large networks use the sparse solver (`solver`): sparse normal equations,
    AMD ordering, sparse LDLᵀ and the selected inverse."""
    return await estimate(lambda: solve_network(req, settings), settings)

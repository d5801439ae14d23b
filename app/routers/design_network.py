"""``POST /v1/design/network``: design mode for geodetic networks — planned points
(approximate coordinates) and planned observations without values: the theoretical precision
(point and relative ellipses) and the reliability (redundancy numbers, MDBs, sensitivity)
the network will have (engine.network.design)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from engine.errors import InvalidInput
from engine.network.design import NO_TEST_REASON, NetworkDesign, design_network
from schemas.design_network import (
    FREE_NETWORK_DESIGN_EXAMPLE,
    QUADRILATERAL_DESIGN_EXAMPLE,
    DesignNetworkRequest,
    DesignNetworkResponse,
)

from .. import convert, serialize
from ..adapters.network import check_size, group_of_observations
from ..documents.network import observation_identity, points_json, relative_json
from ..problems import json_safe
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/design", tags=["design"])


def _theoretical(shape: dict[str, Any]) -> dict[str, Any]:
    """An ellipse object with its empirical parts (and its confidence region's) null."""
    return {k: (_theoretical(v) if isinstance(v, dict) else
                None if k.endswith("_empirical") else v) for k, v in shape.items()}


def design_document(req: DesignNetworkRequest, d: NetworkDesign) -> dict[str, Any]:
    """The answer of ``POST /v1/design/network`` (DesignNetworkResponse)."""
    r = d.result
    points = points_json(r)
    for p in points:
        p.pop("std_empirical", None)
        p.pop("covariance_empirical", None)
        p.pop("mean_position_error_empirical", None)
        for key in ("ellipse", "ellipsoid", "horizontal_ellipse"):
            if p.get(key) is not None:
                p[key] = _theoretical(p[key])
    relative = relative_json(r)
    for p in relative:
        p.pop("covariance_empirical", None)
        for key in ("ellipse", "ellipsoid"):
            if p.get(key) is not None:
                p[key] = _theoretical(p[key])
    diag = r.diagnostics
    offsets = [int(a) for a in r.observation_offsets]
    flat_obs = serialize.column(r.observed)
    flat_std = serialize.column(r.observation_std)
    red, red_min = serialize.column(diag.redundancy), serialize.column(diag.redundancy_min)
    mdb, sens = serialize.column(diag.mdb), serialize.column(diag.sensitivity)
    infl = serialize.column(diag.influence)
    obs = []
    group_of = group_of_observations(req) or range(len(req.observations))
    for g, o in enumerate(req.observations):
        a, b = offsets[g], offsets[g + 1]
        gi = group_of[g]
        entry = observation_identity(o)
        one = b - a == 1
        entry.update(planned=flat_obs[a] if one else flat_obs[a:b],
                     std=flat_std[a] if one else flat_std[a:b],
                     redundancy_number=red[gi], redundancy_number_min=red_min[gi], mdb=mdb[gi],
                     sensitivity=sens[gi], influence=infl[gi], available=bool(diag.available[gi]),
                     reason=diag.reasons.get(gi))
        obs.append(entry)
    s = r.summary
    gauge = r.gauge
    return {"dimension": r.dimension, "angle_unit": r.angle_unit, "points": points,
            "relative": relative,
            "gauge": None if gauge is None else {
                "defect": int(gauge.defect), "freedoms": list(gauge.freedoms),
                "method": gauge.method, "datum_points": list(gauge.datum_points)},
            "redundancy": d.redundancy, "observations": obs,
            "summary": {"min_redundancy_number": serialize.extreme(s.min_redundancy_number),
                        "max_mdb": serialize.extreme(s.max_mdb),
                        "max_sensitivity": serialize.extreme(s.max_sensitivity),
                        "max_sensitivity_of_interest": None,
                        "max_influence": serialize.extreme(s.max_influence),
                        "conditioning": serialize.conditioning(s.conditioning),
                        "verdict": d.verdict, "messages": list(d.messages)},
            "variance_factor": None, "variance_factor_reason": NO_TEST_REASON,
            "test_levels": serialize.test_levels(diag), "solver": json_safe(r.solver),
            "mode": "design"}


def plan_network(req: DesignNetworkRequest, settings: Settings) -> dict[str, Any]:
    check_size(req, settings)
    o = req.options
    if o is not None and o.outliers == "snooping":
        raise InvalidInput("design mode has no observations to snoop", path=("options",
                                                                             "outliers"))
    if o is not None and o.variance_components is not None:
        raise InvalidInput("design mode has no observations to estimate variance components "
                           "from", path=("options", "variance_components"))
    return design_document(req, design_network(req, convert.options(o)))


@router.post("/network", response_model=DesignNetworkResponse, responses=ESTIMATION_ERRORS,
             summary="Design of a geodetic network: planned precision and reliability")
async def design_network_endpoint(
    req: Annotated[DesignNetworkRequest, Body(openapi_examples={
        "quadrilateral": {"summary": "A braced quadrilateral planned: directions (0.5 mgon) "
                                     "and distances (2 mm), two control points",
                          "value": QUADRILATERAL_DESIGN_EXAMPLE},
        "free": {"summary": "A free network of five points planned: minimum-norm datum on "
                            "four of them", "value": FREE_NETWORK_DESIGN_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """The request of `POST /v1/adjust/network` without observation values (given values are
    ignored): the observations are computed at the approximate coordinates (directions with
    orientation 0), so the network is linearised at the plan, and adjusted by the same
    machinery (dense or sparse solver, minimum-norm datum of free networks: `gauge`). Per
    point: theoretical (σ0² = 1) covariance and standard ellipse (2D) / ellipsoid (3D);
    relative ellipses of `relative`; per observation: redundancy number, MDB (in its unit,
    angles in `angle_unit`) and sensitivity; the weakest observations in `summary` with the
    verdict on the geometry (ok / weak / undetermined). No variance factor test
    (`variance_factor` null: nothing is observed). An undetermined point (e.g. observed by
    one distance only) is a 422 `rank_deficient` naming its coordinates."""
    return await estimate(lambda: plan_network(req, settings), settings)

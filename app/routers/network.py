"""``POST /v1/adjust/network``: geodetic network adjustment (levelling, distances, directions,
angles, zenith angles, coordinates, GNSS baselines) with error ellipses, the datum of free
networks and the full self-diagnosis per observation: the operation, its examples and its
docs (the request → ``app.adapters.network`` → ``app.estimation.run`` →
``app.documents.network``)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from schemas.network import (
    FREE_NETWORK_EXAMPLE,
    GNSS_EXAMPLE,
    LEVELLING_EXAMPLE,
    QUADRILATERAL_EXAMPLE,
    NetworkRequest,
    NetworkResponse,
)

from ..adapters.network import check_size, network_problem, without_ignored
from ..documents.network import document_for, shape_diagnostics
from ..estimation import run
from ..gama_xml.route import OPENAPI_EXTRA as GAMA_OPENAPI
from ..gama_xml.route import GamaXMLRoute
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

# GNU Gama's input (Content-Type: application/xml) and output (Accept: application/xml)
router = APIRouter(prefix="/v1/adjust", tags=["adjustment"], route_class=GamaXMLRoute)


def solve_network(req: NetworkRequest, settings: Settings) -> dict[str, Any]:
    """Request → ``NetworkProblem`` → the one dispatcher (``app.estimation.run``: a plain
    adjustment, data snooping or variance components) → response document; runs in a worker
    thread."""
    check_size(req, settings)
    req, typed, ignored = without_ignored(req)
    problem = network_problem(req, typed)
    doc = run(problem, req.options, document_for(req, problem), check=None,
              shape=shape_diagnostics)
    if ignored:
        doc["ignored_observations"] = ignored
    return doc


@router.post("/network", response_model=NetworkResponse, responses=ESTIMATION_ERRORS,
             summary="Geodetic network adjustment (1D, 2D, 3D) with error ellipses, datum and "
                     "self-diagnosis", openapi_extra=GAMA_OPENAPI)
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
    y north, z up; azimuth = atan2(Δx, Δy), clockwise from north; no earth curvature or
    refraction; instrument and target heights `from_dh`, `to_dh`). Gauss–Newton from the
    given (approximate) coordinates; one orientation unknown per direction set. Free
    networks: the datum defect is detected and fixed by the minimum-norm condition on the
    datum points (`gauge` in the answer).
    Per point: coordinates, both covariances, standard (1σ) error ellipse (2D) or ellipsoid
    (3D); per observation: observed, fitted and a priori std, and in `diagnostics` the full
    self-diagnosis (one group per observation, in request order; angular quantities in
    `angle_unit`). Large networks use the sparse solver (`solver`): sparse normal equations,
    minimum-degree ordering, sparse LDLᵀ and the selected inverse. Points without coordinates get
    approximate values computed from the observations (`points[].approximate`). Large
    networks: `options.layout` = `columns` answers `points`, `observations` and `diagnostics`
    as one array per field (`options.diagnostics`: all | flagged | none). GNU Gama:
    `Content-Type: application/xml` takes a gama-local input document, `Accept:
    application/xml` answers in gama-local's adjustment XML (docs/networks.md)."""
    return await estimate(lambda: solve_network(req, settings), settings)

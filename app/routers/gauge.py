"""``POST /v1/gauge/s-transform`` and ``POST /v1/gauge/compare``: a covariance with a gauge
freedom moved to another datum (singular or regular S-transformation), and compared with a
criterion matrix on the gauge-invariant functions (Förstner ch. 15, engine.gauge)."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Body, Depends

from engine.errors import ComputeLimitExceeded, InvalidInput
from engine.gauge import (
    Gauge,
    check_basis,
    compare_covariances,
    criterion_matrix,
    gauge_basis,
    s_transform,
)
from schemas.gauge import (
    COMPARE_DISTANCE_EXAMPLE,
    COMPARE_EXAMPLE,
    LEVELLING_EXAMPLE,
    NETWORK_EXAMPLE,
    REGULAR_EXAMPLE,
    GaugeCompareRequest,
    GaugeCompareResponse,
    GaugeCriterion,
    GaugeSpec,
    STransformRequest,
    STransformResponse,
)

from ..problems import json_safe
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/gauge", tags=["gauge"])

NOTE = ("An S-transformation acts on covariances and on corrections (differentials) Δx, Förstner "
        "ch. 15 footnote: it changes the datum the uncertainty refers to, not the mean "
        "coordinates. To compare the coordinates of two estimates, first bring them into one "
        "frame by a K-transformation (a similarity fitted between them, Molenaar 1981); then "
        "S-transform their covariances to the same datum.")
COMPARE_NOTE = ("λ are the generalised eigenvalues of J_rᵀCJ_r and J_rᵀQJ_r, J_r = null(Hᵀ) "
                "orthonormal (Förstner (15.28), S read as S_rᵀ): the ratios of variances "
                "fᵀCf / fᵀQf over the gauge-invariant functions f (fᵀH = 0). They do not depend "
                "on the gauge C and Q are given in, nor on datum weights.")


def _check_size(n_parameters: int, settings: Settings) -> None:
    if n_parameters > settings.max_parameters:
        raise ComputeLimitExceeded(f"the covariance has {n_parameters} parameters; at most "
                                   f"{settings.max_parameters} are accepted "
                                   "(BAARDA_MAX_PARAMETERS)", path=("covariance",),
                                   limit=settings.max_parameters)


def _basis(req: GaugeSpec, U: int) -> tuple[np.ndarray, list[str], Gauge | None]:
    """H (U×k), its column names and, when built from coordinates, the Gauge."""
    if req.H is not None:
        ragged = not req.H or any(len(r) != len(req.H[0]) for r in req.H)
        H = None if ragged else np.asarray(req.H, dtype=float)
        if H is None or H.ndim != 2 or H.shape[0] != U or H.shape[1] == 0:
            raise InvalidInput(f"H must be U×k with U = {U} rows (one per parameter) and "
                               "equal row lengths", path=("H",))
        k = H.shape[1]
        names = req.freedom_names or [f"freedom {j}" for j in range(k)]
        if len(names) != k:
            raise InvalidInput(f"freedom_names must name the {k} columns of H",
                               path=("freedom_names",))
        check_basis(H, names, ("H",))
        if req.coordinates is not None:
            _layout(req, U)
        return H, names, None
    _layout(req, U)
    g = gauge_basis(req.coordinates, req.freedoms, gauge_type=req.gauge_type)
    return g.H, list(g.freedoms), g


def _layout(req: GaugeSpec, U: int) -> tuple[int, int]:
    coords = req.coordinates
    if not coords or any(len(c) != len(coords[0]) for c in coords) or \
            len(coords[0]) not in (1, 2, 3):
        raise InvalidInput("coordinates must be P points × D (1, 2 or 3), all of one "
                           "dimension", path=("coordinates",))
    P, D = len(coords), len(coords[0])
    if P * D != U:
        raise InvalidInput(f"{P} points × {D} coordinates = {P * D} parameters, but the "
                           f"covariance is {U}×{U} (parameters are the points' coordinates, "
                           "point-major)", path=("coordinates",))
    if req.point_names is not None:
        if len(req.point_names) != P:
            raise InvalidInput(f"point_names must name the {P} points",
                               path=("point_names",))
        if len(set(req.point_names)) != P:
            raise InvalidInput("point_names must be distinct", path=("point_names",))
    return P, D


def _point_parameters(req: STransformRequest, U: int) -> tuple[np.ndarray, list[str]]:
    """The parameter indices of the datum points, and their names."""
    if req.coordinates is None:
        raise InvalidInput("datum_points need coordinates (the point layout); with H alone "
                           "give weights", path=("datum_points",))
    P, D = _layout(req, U)
    names = req.point_names or [str(i) for i in range(P)]
    index = {n: i for i, n in enumerate(names)}
    params, chosen = [], []
    for j, ref in enumerate(req.datum_points or []):
        if isinstance(ref, int) and not isinstance(ref, bool):
            if not 0 <= ref < P:
                raise InvalidInput(f"point index {ref} is not in 0…{P - 1}",
                                   path=("datum_points", j))
            p = ref
        elif ref in index:
            p = index[ref]
        else:
            raise InvalidInput(f"unknown point {ref!r}" + ("" if req.point_names else
                               " (no point_names given: use indices)"),
                               path=("datum_points", j))
        if p not in chosen:
            chosen.append(p)
            params.extend(range(D * p, D * p + D))
    if not chosen:
        raise InvalidInput("datum_points is empty", path=("datum_points",))
    return np.array(params), [names[p] for p in chosen]


def _description(H: np.ndarray, names: list[str], g: Gauge | None, req: GaugeSpec,
                 weights: np.ndarray | None = None, datum: np.ndarray | None = None
                 ) -> dict[str, Any]:
    out: dict[str, Any] = {"gauge_type": req.gauge_type, "freedoms": names, "k": H.shape[1],
                           "dimension": g.dimension if g else None,
                           "centroid": g.centroid if g else None,
                           "scale": g.scale if g else None, "H": H}
    if weights is not None:
        out["weights"] = weights
        out["datum_parameters"] = datum
        if req.coordinates is not None:
            D = len(req.coordinates[0])
            pts = sorted({int(u) // D for u in datum})
            pn = req.point_names or [str(i) for i in range(len(req.coordinates))]
            out["datum_points"] = [pn[p] for p in pts]
    return out


def solve_s_transform(req: STransformRequest, settings: Settings) -> dict[str, Any]:
    U = len(req.covariance)
    _check_size(U, settings)
    H, names, g = _basis(req, U)
    weights, datum, wpath = req.weights, req.datum_parameters, ("weights",)
    if req.datum_points is not None:
        params, _pn = _point_parameters(req, U)
        wpath = ("datum_points",)
        if req.mode == "regular":
            if params.size != H.shape[1]:
                raise InvalidInput(f"the regular S-transformation fixes exactly k = "
                                   f"{H.shape[1]} parameters; the datum points have "
                                   f"{params.size} coordinates: give datum_parameters",
                                   path=("datum_points",))
            datum = params.tolist()
        else:
            weights = np.zeros(U)
            weights[params] = 1.0
    r = s_transform(req.covariance, H, weights, mode=req.mode, datum_parameters=datum,
                    x=req.x, names=names, input_weights=req.input_weights,
                    weights_path=wpath)
    checks = {"HtWSigma": None, **r.checks}
    return json_safe({
        "mode": r.mode, "covariance": r.covariance,
        "std": np.sqrt(np.clip(np.diag(r.covariance), 0.0, None)),
        "parameters": r.parameters,
        "gauge": _description(H, names, g, req, r.weights, r.datum_parameters),
        "checks": checks, "transformed": r.transformed, "note": NOTE})


def solve_compare(req: GaugeCompareRequest, settings: Settings) -> dict[str, Any]:
    U = len(req.covariance)
    _check_size(U, settings)
    H, names, g = _basis(req, U)
    if isinstance(req.criterion, GaugeCriterion):
        if req.coordinates is None:
            raise InvalidInput("a generated criterion needs coordinates", path=("criterion",))
        _layout(req, U)
        c = req.criterion
        Q = criterion_matrix(req.coordinates, kind=c.kind, sigma=c.sigma, c=c.c, d0=c.d0)
    else:
        Q = req.criterion
    res = compare_covariances(req.covariance, Q, H, names=names)
    verdict = ("C is at least as precise as the criterion for every gauge-invariant function"
               if res.precise_enough else
               f"C is less precise than the criterion: the worst function's variance is "
               f"{res.lambda_max:.4g} times the criterion's")
    return json_safe({
        "lambda_max": res.lambda_max, "lambda_min": res.lambda_min,
        "eigenvalues": res.eigenvalues, "precise_enough": res.precise_enough,
        "verdict": verdict,
        "worst_function": {"coefficients": res.worst_function, "std": res.worst_sigma,
                           "std_criterion": res.worst_sigma_criterion,
                           "multiplicity": res.multiplicity},
        "n_functions": res.n_functions, "gauge": _description(H, names, g, req),
        "note": COMPARE_NOTE})


@router.post("/s-transform", response_model=STransformResponse, responses=ESTIMATION_ERRORS,
             summary="Move a covariance to another datum (singular or regular "
                     "S-transformation, Förstner ch. 15)")
async def s_transform_endpoint(
    req: Annotated[STransformRequest, Body(openapi_examples={
        "levelling_triangle": {"summary": "Förstner ch. 15: levelling triangle, pseudo-inverse "
                                          "moved to point 1", "value": LEVELLING_EXAMPLE},
        "distance_network": {"summary": "Braced square with A and the direction A→B held, "
                                        "moved to the minimum-norm gauge of all points",
                             "value": NETWORK_EXAMPLE},
        "regular": {"summary": "The same square, regular S-transformation fixing C and y_D",
                    "value": REGULAR_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """The covariance Σ (U×U) of parameters with a gauge freedom H (U×k), e.g. a free
    network's coordinates, moved to the datum W = Diag(w): singular mode
    Σ' = SΣSᵀ, S = I − H(HᵀWH)⁻¹HᵀW (Förstner (15.6), (15.9)), with HᵀWΣ' = 0 and rank U − k;
    all weights 1 gives the minimum-trace (pseudo-inverse) gauge. Regular mode: Σ_r of the
    non-datum parameters, equal to fixing the k datum parameters. H comes as a matrix or
    from `gauge_type` / `freedoms` with approximate `coordinates` (translations, rotations
    about the centroid, scale). Refused (422): HᵀWH singular (`rank_deficient`, naming the
    freedoms the datum leaves free, e.g. one datum point for a similarity), an input Σ with
    a defect larger than k (H does not span its null space), smaller than k (H has freedoms
    Σ determines), or whose null space contains gauge-invariant functions; with
    `input_weights`, Σ not in that gauge (HᵀW_inΣ ≠ 0)."""
    return await estimate(lambda: solve_s_transform(req, settings), settings)


@router.post("/compare", response_model=GaugeCompareResponse,
             responses=ESTIMATION_ERRORS,
             summary="Compare a covariance with a criterion matrix on the gauge-invariant "
                     "functions (Förstner (15.28))")
async def compare_endpoint(
    req: Annotated[GaugeCompareRequest, Body(openapi_examples={
        "isotropic": {"summary": "Braced square against σ = 1 mm per coordinate",
                      "value": COMPARE_EXAMPLE},
        "distance": {"summary": "Braced square against Baarda's chaotic criterion, variance "
                                "of coordinate differences c·d",
                     "value": COMPARE_DISTANCE_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """C and the criterion Q (explicit, or generated: isotropic σ² I, or the distance-
    dependent structure Q_ij = (d0² − ½ c d_ij) I) are compared in a common gauge: the
    generalised eigenvalues λ(J_rᵀCJ_r, J_rᵀQJ_r) with J_r = null(Hᵀ). λ_max ≤ 1 means C is
    at least as precise as Q for every gauge-invariant function; `worst_function` is the
    eigenvector of λ_max. The result does not depend on the gauges C and Q are in. Q must be
    positive definite on the gauge-invariant functions (`invalid_covariance` otherwise)."""
    return await estimate(lambda: solve_compare(req, settings), settings)

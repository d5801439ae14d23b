"""``POST /v1/fit/basis``: linear combinations of basis functions of one variable
(polynomials in a Chebyshev basis, sines and cosines at given frequencies, exponentials at
given rates; Horn 2.2–2.6), with predictions and their confidence and prediction bands."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from schemas.basis import BasisRequest, BasisResponse

from ..adapters.basis import basis_problem
from ..documents.catalog import geometry_document
from ..estimation import run
from ..problems import json_safe
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["catalog"])

# a degree-6 calibration curve on x in [1000, 1010]: raw powers have condition 4e16 here
POLYNOMIAL_EXAMPLE = {
    "x": [1000.0, 1001.0, 1002.0, 1003.0, 1004.0, 1005.0, 1006.0, 1007.0, 1008.0, 1009.0,
          1010.0],
    "y": [2.6305, 0.7975, 0.0609, -0.2513, -0.4108, -0.3565, -0.0327, 0.5015, 0.9424, 0.9371,
          0.1218],
    "basis": {"kind": "polynomial", "degree": 6},
    "covariance": {"sigma": 0.01},
    "predict_at": [1000.5, 1005.0, 1009.5, 1011.0]}

# a tide-like signal: two non-harmonic periods (12.42 h and 12.0 h) sampled every 3 h
FOURIER_EXAMPLE = {
    "x": [0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30, 33, 36, 39, 42, 45, 48, 51, 54, 57],
    "y": [1.52, 0.73, -1.16, -0.41, 1.44, 0.92, -1.04, -0.66, 1.3, 1.07, -0.84, -0.86, 1.08,
          1.2, -0.61, -1.03, 0.82, 1.24, -0.33, -1.13],
    "basis": {"kind": "fourier", "frequencies": [0.080515, 0.083333]},
    "covariance": {"sigma": 0.05},
    "predict_at": [60.0, 61.5]}

EXPONENTIAL_EXAMPLE = {
    "x": [0, 0.5, 1, 1.5, 2, 3, 4, 5, 6, 8],
    "y": [2.9946, 2.1137, 1.5564, 1.1842, 0.9473, 0.6548, 0.495, 0.3812, 0.3131, 0.198],
    "basis": {"kind": "exponential", "rates": [-1.0, -0.2]},
    "covariance": {"sigma": 0.005},
    "predict_at": [10.0]}


def basis_document(result) -> dict[str, Any]:
    """The catalog answer plus the predictions."""
    prediction = result.geometry.prediction
    doc = geometry_document(result)
    doc["geometry"].pop("prediction", None)
    if prediction is not None:
        doc["prediction"] = json_safe(prediction)
        doc["representation"]["prediction"] = {
            "order": ["x[k]"],
            "description": (
                "per abscissa x[k]: value ŷ = a(x)ᵀĉ; `function`: std = √(a(x)ᵀ Σ_ĉĉ a(x)) "
                "(theoretical) with the band ŷ ± z·std (normal quantile z at `confidence`), "
                "std_empirical = σ̂0·std with ŷ ± t·std_empirical (Student's t with the "
                "redundancy as degrees of freedom); `new_observation`: the same with the new "
                "observation's variance σ² added (null when no σ is known)")}
    return doc


def solve(req: BasisRequest) -> dict[str, Any]:
    return run(basis_problem(req), req.options, basis_document)


@router.post("/basis", response_model=BasisResponse, responses=ESTIMATION_ERRORS,
             summary="Linear combination of basis functions of one variable, with predictions")
async def basis(
    req: Annotated[BasisRequest, Body(openapi_examples={
        "polynomial": {"summary": "Degree-6 polynomial on x in [1000, 1010] (raw normal "
                                  "equations would fail here)", "value": POLYNOMIAL_EXAMPLE},
        "fourier": {"summary": "Two non-harmonic periods (Horn 2.6)", "value": FOURIER_EXAMPLE},
        "exponential": {"summary": "Two exponentials with known rates (Horn 2.5)",
                        "value": EXPONENTIAL_EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Estimate the coefficients of y(x) = Σ_j c_j f_j(x) from observations y_i with their
    covariance (each y_i one observation group with the full self-diagnosis). `basis.kind`:
    `polynomial` (Chebyshev basis on the scaled data range; `geometry` also gives the
    coefficients of the scaled powers and of the raw powers x^j — these with a bound on their
    rounding error, withheld when it leaves fewer than 8 digits — and the condition numbers of
    both designs), `fourier` (sines and cosines at given frequencies,
    with amplitudes and phases), `exponential` (given rates). `prediction` gives the function
    at `predict_at` with theoretical and empirical standard deviations and bands, and the
    prediction band of a new observation. A rank-deficient basis (a duplicate frequency or
    rate, too few distinct x) is a 422 `rank_deficient` naming the coefficients. Through the
    one dispatcher: `options.outliers = "snooping"`, `options.robust`,
    `options.variance_components` (groups = observation indices) and `priors` on
    coefficients (`options.ransac` is refused: see the schema)."""
    return await estimate(lambda: solve(req), settings)

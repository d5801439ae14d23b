"""Request and response of ``POST /v1/fit/basis``: observations y(x) of a linear combination
of basis functions of one variable (polynomial, Fourier at given frequencies, exponentials at
given rates), with predictions and their bands."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import ConfigDict, Field, model_validator

from .catalog import CatalogResponse
from .common import (
    Covariance,
    EstimationOptions,
    FiniteFloat,
    ParametersOfInterest,
    StrictModel,
    Vector,
    exactly_one,
    one_of,
    schema_rules,
)
from .geometry import BasisGeometry
from .priors import Priors
from .result import Typed


class PolynomialBasisSpec(StrictModel):
    """Polynomial of the given degree, estimated in the Chebyshev basis on the data range
    scaled to [−1, 1] (coefficients also reported for powers of the scaled variable and, when
    a rounding-error bound of the conversion leaves at least 8 digits, of x)."""

    kind: Literal["polynomial"]
    degree: Annotated[int, Field(strict=True, ge=0, le=100)]


class FourierBasisSpec(StrictModel):
    """Cosines and sines at given (not necessarily harmonic) frequencies, plus a constant:
    a0 + Σ a_j cos(ω_j (x − origin)) + b_j sin(ω_j (x − origin))."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        one_of("frequencies", "angular_frequencies")))

    kind: Literal["fourier"]
    frequencies: Vector | None = Field(None, min_length=1, description="Frequencies f_j in "
                                       "cycles per unit of x (ω_j = 2π f_j).")
    angular_frequencies: Vector | None = Field(None, min_length=1, description="Angular "
                                               "frequencies ω_j in radians per unit of x.")
    constant: bool = Field(True, description="Include the constant a0.")
    origin: FiniteFloat = Field(0.0, description="x_o, where the phases are counted from.")

    @model_validator(mode="after")
    def _one_form(self) -> FourierBasisSpec:
        exactly_one(self, ("frequencies", "angular_frequencies"), "basis")
        return self


class ExponentialBasisSpec(StrictModel):
    """Exponentials with given rates: [c +] Σ a_j exp(r_j (x − origin)) (Horn 2.5)."""

    kind: Literal["exponential"]
    rates: Vector = Field(min_length=1, description="Rates r_j (per unit of x).")
    constant: bool = Field(False, description="Include a constant c.")
    origin: FiniteFloat = Field(0.0, description="x_o: a_j is the value of term j at x_o.")


BasisSpec = Annotated[PolynomialBasisSpec | FourierBasisSpec | ExponentialBasisSpec,
                      Field(discriminator="kind")]


ObservationCovarianceSpec = Covariance
"""Deprecated name (until 0.4.0) of ``Covariance`` (one group per y_i: `blocks` are 1×1)."""


class BasisRequest(StrictModel):
    """Observations y_i at abscissae x_i (each y_i one observation group)."""

    x: Vector = Field(min_length=1, description="Abscissae x_i (exact).")
    y: Vector = Field(min_length=1, description="Observations y_i.")
    basis: BasisSpec
    covariance: Covariance | None = None
    predict_at: list[FiniteFloat] | None = Field(None, max_length=10000, description="Abscissae"
                                                 " at which to predict the function.")
    new_observation_sigma: FiniteFloat | None = Field(
        None, ge=0, description="σ of a new observation at a prediction abscissa, for the "
                                "prediction band (default: covariance.sigma, or 1 without a "
                                "covariance; none for sigmas/matrix).")
    confidence: FiniteFloat = Field(0.95, gt=0, lt=1, description="Level of the bands.")
    parameters_of_interest: ParametersOfInterest = None
    priors: Priors | None = Field(None, description="Prior information (mean and covariance) "
                                                   "on some coefficients (by name, e.g. `c0`, "
                                                   "`a1`), one more observation group after "
                                                   "the data; see `Priors`.")
    options: EstimationOptions | None = Field(
        None, description="Test options and the strategy: `outliers` (data snooping over the "
                          "y_i), `robust` or `variance_components` (groups = observation "
                          "indices). `ransac` is not offered (a 422 naming `options.ransac`): "
                          "the model is linear, so least squares needs no start to find, and "
                          "the dispatcher draws minimal samples only for point models; use "
                          "`robust` or `outliers`.")


Numbers = list[float | None]


class PredictionBand(Typed):
    """Standard deviation and confidence band at each prediction abscissa: theoretical (the
    normal quantile) and empirical (σ̂0 and Student's t; null without redundancy)."""

    std: Numbers
    lower: Numbers
    upper: Numbers
    std_empirical: Numbers | None = None
    lower_empirical: Numbers | None = None
    upper_empirical: Numbers | None = None
    observation_std: float | None = Field(None, description="`new_observation`: its σ "
                                                            "(the request's "
                                                            "`new_observation_sigma`), added "
                                                            "in quadrature.")


class Prediction(Typed):
    x: Numbers
    value: Numbers = Field(description="The fitted function at `x`.")
    confidence: float
    function: PredictionBand = Field(description="Of the function value.")
    normal_quantile: float
    t_quantile: float | None = None
    degrees_of_freedom: int
    new_observation: PredictionBand | None = Field(
        None, description="Of a new observation at `x` (the function's band with σ added).")


class BasisResponse(CatalogResponse):
    """The catalog response plus the predictions."""

    geometry: BasisGeometry = Field(description="The basis fit's representations: "
                                                "`coefficients` and, by basis, "
                                                "`scaled_power`, `monomial` or "
                                                "`amplitude_phase`.")

    prediction: Prediction | None = Field(
        None, description="At `predict_at`: `x`, `value`, `function` (std, lower, upper; "
                          "theoretical with the normal quantile, empirical with σ̂0 and "
                          "Student's t) and `new_observation` (the same with the new "
                          "observation's σ added).")

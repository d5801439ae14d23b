"""Requests and responses of ``/v1/gauge/s-transform`` and ``/v1/gauge/compare``: a covariance
matrix of U parameters with a gauge freedom (a free network's coordinates), the freedom as H
(U×k) or as a gauge type with approximate coordinates, and the datum (Förstner ch. 15). The schema
checks types and structure; shapes, symmetry, ranks and the regularity of HᵀWH are checked by
the engine (engine.gauge), which names the offending field."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .common import (
    Matrix,
    StrictModel,
    Vector,
    absent,
    at_most_one,
    exactly_one,
    given,
    one_of,
    schema_rules,
)

Index = Annotated[int, Field(strict=True, ge=0)]
PointRef = Annotated[str | int, Field(union_mode="left_to_right")]
GaugeType = Literal["height", "translation", "rigid", "similarity"]
Freedom = Literal["height", "translation x", "translation y", "translation z", "rotation",
                  "rotation about x", "rotation about y", "rotation about z", "scale"]
Positive = Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)]

# Förstner ch. 15: levelling triangle, three unit-weight height differences; N = K3
# Laplacian, Σ = pinv(N) = (1/9)[[2, −1, −1], [−1, 2, −1], [−1, −1, 2]], moved to point 1.
LEVELLING_EXAMPLE: dict[str, Any] = {
    "covariance": [[2 / 9, -1 / 9, -1 / 9], [-1 / 9, 2 / 9, -1 / 9], [-1 / 9, -1 / 9, 2 / 9]],
    "gauge_type": "height",
    "coordinates": [[0.0], [0.0], [0.0]],
    "point_names": ["1", "2", "3"],
    "datum_points": ["1"],
    "input_weights": [1, 1, 1],
}

# A braced square (100 m sides, six distances, σ = 1 mm; covariance in mm²), adjusted with
# A held and y_B held (the direction A→B); moved to the minimum-norm gauge of all four points.
SQUARE = [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]]
SQUARE_COVARIANCE = [
    [0, 0, 0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0, 0],
    [0, 0, 0.875, 0, 0.375, -0.125, 0.5, -0.125], [0, 0, 0, 0, 0, 0, 0, 0],
    [0, 0, 0.375, 0, 1.875, -0.625, 1.5, 0.375], [0, 0, -0.125, 0, -0.625, 0.875, -0.5, -0.125],
    [0, 0, 0.5, 0, 1.5, -0.5, 2.0, 0.5], [0, 0, -0.125, 0, 0.375, -0.125, 0.5, 0.875]]
NETWORK_EXAMPLE: dict[str, Any] = {
    "covariance": SQUARE_COVARIANCE,
    "gauge_type": "rigid",
    "coordinates": SQUARE,
    "point_names": ["A", "B", "C", "D"],
    "x": [0.0, 0.0, 1.2, 0.0, 0.8, -0.6, -0.4, 0.9],
}
REGULAR_EXAMPLE: dict[str, Any] = {
    "covariance": SQUARE_COVARIANCE,
    "gauge_type": "rigid",
    "coordinates": SQUARE,
    "point_names": ["A", "B", "C", "D"],
    "mode": "regular",
    "datum_parameters": [4, 5, 7],
}
COMPARE_EXAMPLE: dict[str, Any] = {
    "covariance": SQUARE_COVARIANCE,
    "criterion": {"kind": "isotropic", "sigma": 1.0},
    "gauge_type": "rigid",
    "coordinates": SQUARE,
}
COMPARE_DISTANCE_EXAMPLE: dict[str, Any] = {
    "covariance": SQUARE_COVARIANCE,
    "criterion": {"kind": "distance", "c": 0.02},
    "gauge_type": "rigid",
    "coordinates": SQUARE,
}


GAUGE_RULE = {"allOf": [one_of("H", "gauge_type", "freedoms"),
                        {"anyOf": [given("H"), given("coordinates")]},
                        {"anyOf": [given("H"), absent("freedom_names")]}]}
"""The gauge is given one way (the subclasses repeat it with their examples)."""


class GaugeSpec(StrictModel):
    """The gauge freedom: exactly one of `H`, `gauge_type`, `freedoms`. With `gauge_type` or
    `freedoms` the parameters are the coordinates of `coordinates`, point-major
    ([x0, y0, x1, y1, …]), U = P·D."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        GAUGE_RULE))

    H: Matrix | None = Field(None, description="U×k basis of the gauge freedoms (the null "
                                               "space of the normal matrix), one column per "
                                               "freedom.")
    freedom_names: list[Annotated[str, Field(max_length=100)]] | None = Field(
        None, description="Names of the columns of `H` (default `freedom 0`, …).")
    gauge_type: GaugeType | None = Field(
        None, description="Shorthand: 1D `height` (1 freedom); 2D `translation` 2, `rigid` 3, "
                          "`similarity` 4; 3D `translation` 3, `rigid` 6, `similarity` 7.")
    freedoms: list[Freedom] | None = Field(
        None, description="Named freedoms instead of a type, e.g. [\"translation x\", "
                          "\"translation y\", \"rotation\"].")
    coordinates: list[Vector] | None = Field(
        None, description="Approximate coordinates, P points × D (1, 2 or 3), for the rotation "
                          "and scale columns (centred at the centroid, scaled by the RMS "
                          "radius). Needed with `gauge_type` / `freedoms`; with `H` it only "
                          "gives the point layout for `datum_points`.")
    point_names: list[Annotated[str, Field(max_length=100)]] | None = Field(
        None, description="Names of the points (for `datum_points`); default: indices.")

    @model_validator(mode="after")
    def _one_gauge(self) -> GaugeSpec:
        exactly_one(self, ("H", "gauge_type", "freedoms"), "gauge")
        if self.H is None and self.coordinates is None:
            raise ValueError("gauge_type and freedoms need the approximate coordinates")
        if self.freedom_names is not None and self.H is None:
            raise ValueError("freedom_names name the columns of H; give H")
        return self


class GaugeCriterion(StrictModel):
    """A generated criterion matrix for the points of `coordinates` (point-major)."""

    kind: Literal["isotropic", "distance"] = Field(
        description="`isotropic`: Q = σ² I. `distance` (Baarda's chaotic structure): every "
                    "coordinate difference between two points has variance c·d, coordinates "
                    "independent: Q_ij = (d0² − ½ c d_ij) I_D.")
    sigma: Positive | None = Field(None, description="isotropic: σ per coordinate.")
    c: Positive | None = Field(None, description="distance: variance of a coordinate "
                                                 "difference per unit distance.")
    d0: Positive | None = Field(None, description="distance: σ of a single coordinate "
                                                  "(default √(c·max d)); only adds a "
                                                  "translation term.")


class STransformRequest(GaugeSpec):
    """A covariance moved to another gauge (datum) by an S-transformation."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        GAUGE_RULE, at_most_one("weights", "datum_points", "datum_parameters"),
        {"anyOf": [absent("datum_parameters"),
                   {"required": ["mode"], "properties": {"mode": {"const": "regular"}}}]},
        examples=[LEVELLING_EXAMPLE, NETWORK_EXAMPLE, REGULAR_EXAMPLE]))

    covariance: Matrix = Field(description="Σ (U×U) of the parameters, possibly singular (a "
                                           "free network's pseudo-inverse, or a network "
                                           "adjusted with held coordinates: zero rows there).")
    mode: Literal["singular", "regular"] = Field(
        "singular", description="`singular`: Σ' = SΣSᵀ with S = I − H(HᵀWH)⁻¹HᵀW, U×U of "
                                "rank U − k (Förstner (15.6), (15.9)). `regular`: Σ_r = S_rΣS_rᵀ "
                                "of the U − k non-datum parameters with S_r = [−H₂H₁⁻¹, I], "
                                "equal to fixing the k datum parameters (15.18)–(15.20).")
    weights: Vector | None = Field(None, description="Datum weight per parameter, in [0, 1] "
                                                     "(default: all 1, the minimum-trace "
                                                     "gauge). Regular mode: 0/1 with k ones.")
    datum_points: list[PointRef] | None = Field(
        None, description="Datum points by name or index: weight 1 on their coordinates, 0 "
                          "elsewhere (needs `coordinates`). Regular mode: their coordinates "
                          "must number k (a 2D similarity: two points).")
    datum_parameters: list[Index] | None = Field(
        None, description="Regular mode: the k parameters (indices) that fix the gauge.")
    x: Vector | None = Field(None, description="A correction vector Δx (U): returned as SΔx "
                                               "(Förstner (15.8)) or S_rΔx (15.19).")
    input_weights: Vector | None = Field(
        None, description="Optional check: the gauge Σ is in (weights per parameter; all 1 "
                          "for a pseudo-inverse). Then HᵀW_inΣ = 0 must hold (15.11), which "
                          "confirms that H spans Σ's null space.")

    @model_validator(mode="after")
    def _one_datum(self) -> STransformRequest:
        given = [n for n in ("weights", "datum_points", "datum_parameters")
                 if getattr(self, n) is not None]
        if len(given) > 1:
            raise ValueError(f"datum: give at most one of weights, datum_points, "
                             f"datum_parameters (got {', '.join(given)})")
        if self.datum_parameters is not None and self.mode != "regular":
            raise ValueError("datum_parameters are for mode regular; use weights or "
                             "datum_points")
        return self


class GaugeCompareRequest(GaugeSpec):
    """A covariance compared with a criterion matrix on the gauge-invariant functions."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        GAUGE_RULE, examples=[COMPARE_EXAMPLE, COMPARE_DISTANCE_EXAMPLE]))

    covariance: Matrix = Field(description="C (U×U), in any gauge (possibly singular).")
    criterion: Matrix | GaugeCriterion = Field(
        description="Q: an explicit U×U matrix (any gauge) or a generated criterion for the "
                    "points of `coordinates`.")


class GaugeDescription(BaseModel):
    gauge_type: str | None = Field(description="The request's `gauge_type`, or null for "
                                              "freedoms / H.")
    freedoms: list[str] = Field(description="Names of the columns of H.")
    k: int = Field(description="Number of gauge freedoms.")
    dimension: int | None = Field(description="Point dimension D (null for a bare H).")
    centroid: list[float] | None = Field(description="Centroid the rotations and scale refer "
                                                     "to.")
    scale: float | None = Field(description="RMS distance from the centroid: the unit of the "
                                            "rotation and scale columns.")
    H: list[list[float]] = Field(description="The U×k basis used.")
    weights: list[float] | None = Field(None, description="Datum weight per parameter.")
    datum_parameters: list[int] | None = Field(None, description="Parameters with weight > 0.")
    datum_points: list[str] | None = Field(None, description="Points with weight > 0 on a "
                                                             "coordinate.")


class STransformChecks(BaseModel):
    SH: float = Field(description="‖SH‖/‖H‖ (Frobenius; S_rH in regular mode): 0 up to "
                                  "round-off (15.7).")
    HtWSigma: float | None = Field(description="‖HᵀWΣ'‖/(‖HᵀW‖‖Σ'‖): 0 up to round-off "
                                               "(15.11); null in regular mode.")
    rank: int = Field(description="Numerical rank of the result (eigenvalues > "
                                  "rank_tolerance).")
    expected_rank: int = Field(description="U − k.")
    rank_tolerance: float = Field(description="1e-9 × the largest eigenvalue.")
    input_rank: int = Field(description="Rank of the input Σ: U − k (a gauge) or U.")
    input_rank_tolerance: float
    input_gauge_residual: float | None = Field(
        None, description="With input_weights: ‖HᵀW_inΣ‖/(‖HᵀW_in‖‖Σ‖) (must be ≤ 1e-8).")


class STransformResponse(BaseModel):
    mode: Literal["singular", "regular"]
    covariance: list[list[float]] = Field(description="Σ' (U×U) or Σ_r ((U−k)×(U−k)).")
    std: list[float] = Field(description="Square roots of the diagonal of `covariance`.")
    parameters: list[int] = Field(description="The parameter (index) of each row.")
    gauge: GaugeDescription
    checks: STransformChecks
    transformed: list[float] | None = Field(description="SΔx (or S_rΔx) of the given x.")
    note: str = Field(description="What an S-transformation does and does not do.")


class WorstFunction(BaseModel):
    coefficients: list[float] = Field(description="f (U, unit norm) of the gauge-invariant "
                                                  "function fᵀx with the largest variance "
                                                  "ratio (the eigenvector of λ_max).")
    std: float = Field(description="√(fᵀCf).")
    std_criterion: float = Field(description="√(fᵀQf).")
    multiplicity: int = Field(description="How many eigenvalues equal λ_max (to 1e-9): above "
                                          "1, any combination of their eigenvectors is as bad "
                                          "and `coefficients` is one of them.")


class GaugeCompareResponse(BaseModel):
    lambda_max: float
    lambda_min: float
    eigenvalues: list[float] = Field(description="All U − k generalised eigenvalues "
                                                 "λ(J_rᵀCJ_r, J_rᵀQJ_r), ascending.")
    precise_enough: bool = Field(description="λ_max ≤ 1: every gauge-invariant function is "
                                             "at least as precise under C as under Q.")
    verdict: str
    worst_function: WorstFunction
    n_functions: int = Field(description="U − k independent gauge-invariant functions.")
    gauge: GaugeDescription
    note: str


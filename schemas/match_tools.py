"""Requests and responses of the small matching tools (Förstner ch. 26, 30, 31, 32): the closure
test of an image triplet, the local affinity of a homography, the surface slope from an affine
match and the noise suppression factors of smoothing and derivative filters. The schema checks
types and structure; shapes, covariances and degenerate configurations are checked by the
engine, which names the offending field."""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .common import (
    FiniteFloat,
    Matrix,
    PositiveFloat,
    Probability,
    Renamed,
    StrictModel,
    Vector,
    at_most_one,
    exactly_one,
    given,
    one_of,
    schema_rules,
)
from .matching import LSM_COVARIANCE_DESCRIPTION, LsmCovarianceChoice, LsmResult
from .result import Typed


class _Response(Typed):
    """A matching tool's answer (its members declared)."""


class ChiSquareTest(BaseModel):
    """A χ² test: statistic, degrees of freedom, p-value (and, where a level is set, the
    critical value and the decision)."""

    statistic: float | None
    degrees_of_freedom: int
    distribution: str | None = None
    p_value: float | None
    alpha: float | None = None
    critical_value: float | None = None
    accepted: bool | None = None


# -- triplet closure (ch. 26) -------------------------------------------------------------------
class TripletTransformation(StrictModel):
    """One pairwise matching result: `parameters` (with `covariance`), or `lsm`."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        one_of("parameters", "lsm"), at_most_one("lsm", "covariance")))

    parameters: Vector | None = Field(None, description="shift: [p1, p2]; affine: [a11, a21, "
                                      "a12, a22, p1, p2] (column-wise, Förstner (26.2)); "
                                      "affine_radiometric: the affine six and [s, t] of the "
                                      "intensity map g ↦ s·g + t (26.3).")
    covariance: Matrix | None = Field(None, description="Covariance of `parameters` (d×d). "
                                                        "Required unless `joint_covariance` "
                                                        "is given.")
    lsm: LsmResult | None = Field(None, description="Instead of `parameters` and `covariance`:"
                                  " the answer of `POST /v1/match/lsm` for this pair i→j with "
                                  "patch 1 from image i, patch 2 from image j (its tx, ty, "
                                  "contrast, brightness are p1, p2, s, t; maps first_to_second)."
                                  " Use the same patch of an image in both of its pairs.")

    @model_validator(mode="after")
    def _parameters_or_lsm(self) -> TripletTransformation:
        exactly_one(self, ("parameters", "lsm"), "transformation")
        if self.lsm is not None and self.covariance is not None:
            raise ValueError("transformation: an lsm result brings its covariance; do not "
                             "give covariance as well")
        return self


class TripletCrossCovariances(StrictModel):
    """Cross-covariances between the results (rows: the first named transformation, in the
    order of `transformations`)."""

    t1_t2: Matrix | None = Field(None, description="Cov(θ₁, θ₂), d×d.")
    t1_t3: Matrix | None = Field(None, description="Cov(θ₁, θ₃), d×d.")
    t2_t3: Matrix | None = Field(None, description="Cov(θ₂, θ₃), d×d.")


class TripletCheckRequest(StrictModel):
    """Three pairwise matching results of an image triplet that must compose to the identity
    (Förstner ch. 26)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        {"anyOf": [given("maps"), {"properties": {"transformations": {"items": given("lsm")}}}]},
        {"not": {"required": ["maps", "transformations"], "properties": {
            "maps": {"const": "second_to_first"},
            "transformations": {"contains": given("lsm")}}}}))

    model: Literal["shift", "affine", "affine_radiometric"] = Field(
        description="Parameters per result: 2 (shift), 6 (affine) or 8 (affine + radiometric).")
    maps: Literal["first_to_second", "second_to_first"] | None = Field(
        None, description="Direction of each result of the pair i→j: first_to_second: x_j = "
                          "A x_i + p (and g_j = s g_i + t), LSM's direction; second_to_first: "
                          "x_i = A x_j + p, Förstner's convention in ch. 26/27 (then G₁G₂G₃ = "
                          "I). Required unless every transformation is an `lsm` result "
                          "(then first_to_second).")
    chain: Literal["cyclic", "open"] = Field(
        "cyclic", description="cyclic: the results are for the pairs 1→2, 2→3, 3→1 and "
                              "their composition must be the identity; open: 1→2, 2→3, 1→3 "
                              "and the composition of the first two must equal the third.")
    transformations: list[TripletTransformation] = Field(min_length=3, max_length=3)
    cross_covariances: TripletCrossCovariances | None = Field(
        None, description="Correlation between the results (e.g. from common pixels); missing "
                          "pairs are uncorrelated. Default: all three independent.")
    joint_covariance: Matrix | None = Field(
        None, description="Instead of the per-result covariances: the joint 3d×3d covariance "
                          "of [θ₁; θ₂; θ₃].")
    correlation: FiniteFloat | None = Field(
        None, description="Correlation model Cov(θᵢ, θⱼ) = ρ Σᵢ^½ Σⱼ^½ with this ρ ∈ [−0.5, "
                          "1). ρ = −0.5 is Förstner (26.25); it makes the misclosure covariance "
                          "nearly singular for near-identity transformations (the statistic "
                          "explodes), so use it with care.")
    alpha: Probability = Field(0.001, description="Significance level of the χ² test.")
    lsm_covariance: LsmCovarianceChoice = Field("theoretical",
                                                description=LSM_COVARIANCE_DESCRIPTION)

    @model_validator(mode="after")
    def _direction(self) -> TripletCheckRequest:
        lsm = [t.lsm is not None for t in self.transformations]
        if self.maps is None and not all(lsm):
            raise ValueError("maps is required unless every transformation is an lsm result")
        if self.maps == "second_to_first" and any(lsm):
            raise ValueError("lsm results map patch 1 (image i) into patch 2 (image j): use "
                             "maps first_to_second (or omit it)")
        return self


class LsmInputs(Typed):
    transformations: list[int] = Field(description="The transformations given as `lsm`.")
    covariance: str = Field(description="The LSM covariance used (`lsm_covariance`).")
    mapping: str


class TripletCheckResponse(_Response):
    """The misclosure with its covariance and the χ² closure test."""

    misclosure: list[float] = Field(description="c = θ(composed) − θ(expected), in `names` "
                                                "order.")
    names: list[str]
    covariance: list[list[float]] = Field(description="Σ_cc = J Σ_θθ Jᵀ (first order).")
    std: list[float]
    normalised: list[float | None] = Field(description="c_k/σ_ck per constraint (null where "
                                                       "σ_ck = 0).")
    composed: dict[str, list[list[float]]] = Field(description="The composed transformation: "
                                                   "geometric 3×3 (and radiometric 2×2).")
    test: ChiSquareTest = Field(description="X = cᵀ Σ_cc⁻¹ c ~ χ²(degrees_of_freedom) "
                                            "(26.27); accepted when X ≤ the critical value "
                                            "at alpha.")
    jacobian: list[list[float]]
    representation: str
    warnings: list[str]
    lsm_inputs: LsmInputs | None = Field(None, description="With `lsm` transformations: which "
                                         "they were and how they were converted.")


# -- local affinity of a homography (ch. 31) ----------------------------------------------------
class LocalAffinityRequest(StrictModel):
    """A homography y = H x and the points at which to linearise it."""

    homography: Matrix = Field(description="H (3×3, rows), homogeneous: y ∝ H [x; 1].")
    points: list[Vector] = Field(min_length=1, description="Points x = [x1, x2] (1 to 1000) "
                                                           "at which A = ∂y/∂x is wanted.")
    covariance: Matrix | None = Field(None, description="Covariance of vec(H): 9×9 row-major "
                                                        "[H11, H12, H13, H21, …], or 8×8 of "
                                                        "the first eight entries (H33 fixed).")
    decompose: bool = Field(True, description="Decompose A into scale, rotations and shears "
                                              "(needs det A > 0).")
    window_half_width: PositiveFloat | None = Field(
        None, description="Report the exact largest deviation of H from its local affinity over "
                          "the square window |dᵢ| ≤ w around each point (in the units of x).")
    similarity_threshold: Annotated[float, Field(strict=True, ge=1, allow_inf_nan=False)] = \
        Field(1.5, description="A counts as a scaled rotation when cond(A) ≤ this (Förstner "
                               "ch. 31.6: 1.5).")


class AffinityDecomposition(_Response):
    """Decomposition of A (radians)."""

    scale: float = Field(description="√det A (= e^{p1}).")
    rotation_svd: float = Field(description="Angle of U Vᵀ from the SVD (31.21).")
    rotation_qr: float = Field(description="Rotation R of A = R S, S upper triangular with "
                                           "positive diagonal (31.16).")
    rotation_qr_transposed: float = Field(description="Rotation R of A = S R, S lower "
                                                      "triangular (QR of Aᵀ, (31.19)).")
    p1: float
    p2: float = Field(description="Rotation of the exponential form (31.32).")
    p3: float
    p4: float
    singular_values: list[float]
    condition_number: float
    d_s: float = Field(description="|[p3, p4]|; cond(A) ≈ e^{2 d_s} (the corrected (31.34)).")
    is_similarity: bool


class AffinityWindow(_Response):
    half_width: float
    max_error: float = Field(description="max |y(x + d) − y(x) − A d| over the window.")
    at_offset: list[float]
    relative_perspective: float = Field(description="ρ = w (|h31| + |h32|)/|y_h|: the "
                                                    "largest relative perspective term.")
    bound: float = Field(description="‖A‖₂ √2 w ρ/(1 − ρ) ≥ max_error.")
    corner_offsets: list[list[float]]
    corner_errors: list[list[float]]


class LocalAffinityPoint(_Response):
    point: list[float]
    image: list[float] = Field(description="y = H(x), Euclidean.")
    A: list[list[float]] = Field(description="∂y/∂x (2×2).")
    affine: list[list[float]] = Field(description="[A | a] with a = y − A x (2×3).")
    determinant: float
    affine_covariance: list[list[float]] | None = None
    affine_std: list[float] | None = None
    affine_jacobian: list[list[float]] | None = None
    decomposition: AffinityDecomposition | None = None
    decomposition_covariance: list[list[float]] | None = Field(
        None, description="Of [scale, rotation_svd, rotation_qr, rotation_qr_transposed, p1, "
                          "p2, p3, p4].")
    decomposition_std: list[float] | None = None
    shear_test: ChiSquareTest | None = None
    window: AffinityWindow | None = None


class LocalAffinityResponse(_Response):
    points: list[LocalAffinityPoint]
    representation: str


# -- surface slope (ch. 30) ---------------------------------------------------------------------
class RectifiedSlope(StrictModel):
    """Rectified pair (30.1): camera 2 displaced by [B_X, 0, 0], same orientation."""

    affinity: Vector = Field(description="[a0, a1, a2] of the 1D affinity along the rows.")
    maps: Literal["left_to_right", "right_to_left"] = Field(
        description="left_to_right: x'' = a0 + a1 x' + a2 y' (the direction (30.7) holds for); "
                    "right_to_left: x' = a0 + a1 x'' + a2 y'' (as printed in (30.2)), inverted "
                    "first.")
    principal_distance: FiniteFloat = Field(description="c, in the units of the image "
                                                        "coordinates (x = c X/Z).")
    base: FiniteFloat = Field(description="B_X (the scene unit of the plane's depth).")
    covariance: Matrix | None = Field(None, description="Covariance of `affinity` (3×3).")


class GeneralSlope(StrictModel):
    """General pair (30.4): camera 2 sees Z'' = R (Z − B) (Z in the frame of camera 1)."""

    affinity: Matrix = Field(description="Local affinity A (2×2, rows) with dx'' = A dx'.")
    rotation: Matrix = Field(description="R (3×3).")
    base: Vector = Field(description="B: projection centre of camera 2 in the frame of "
                                     "camera 1.")
    point1: Vector = Field(description="x' (image 1), x' = c [X/Z, Y/Z].")
    point2: Vector = Field(description="x'' (image 2).")
    principal_distance: FiniteFloat = Field(1.0, description="c of both cameras (principal "
                                                             "points at the origin); 1: "
                                                             "normalised coordinates.")
    covariance: Matrix | None = Field(None, description="Covariance of vec(A) column-wise "
                                                        "[a11, a21, a12, a22] (4×4).")


class SurfaceSlopeRequest(StrictModel):
    """Exactly one of `rectified` or `general`."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        one_of("rectified", "general")))

    rectified: RectifiedSlope | None = None
    general: GeneralSlope | None = None

    @model_validator(mode="after")
    def _one_mode(self) -> SurfaceSlopeRequest:
        exactly_one(self, ("rectified", "general"), "surface slope")
        return self


class SurfaceSlopeResponse(_Response):
    mode: str
    plane: list[float] = Field(description="[A0, A1, A2] of Z = A0 + A1 X + A2 Y (camera 1).")
    normal: list[float]
    slope: float = Field(description="Radians between the plane and image plane 1.")
    aspect: float | None
    covariance: list[list[float]] | None = None
    std: list[float] | None = None
    normal_covariance: list[list[float]] | None = None
    slope_std: float | None = None
    aspect_std: float | None = None
    jacobian: list[list[float]] | None = None
    consistency_test: ChiSquareTest | None = None
    representation: str
    affinity_left_to_right: list[float] | None = Field(None, description="Rectified: the "
                                                       "affinity as x'' = a0 + a1 x' + a2 y' "
                                                       "(inverted when given right to left).")
    point: list[float] | None = Field(None, description="General: the triangulated "
                                                        "[X, Y, Z] (camera 1).")
    ray_angle: float | None = Field(None, description="General: the angle between the ray "
                                                      "of camera 2 and the direction to the "
                                                      "point (radians).")
    residual: list[float] | None = Field(None, description="General: the affinity's "
                                                           "inconsistency with the pose, "
                                                           "column-wise 2×2.")


# -- noise suppression (ch. 32) -----------------------------------------------------------------
class NoiseSuppressionRequest(Renamed):
    """A smoothing or derivative filter applied to white noise."""

    RENAMED: ClassVar[dict[str, str]] = {"sigma_noise": "sigma_n"}

    filter: Literal["box", "binomial", "gaussian", "kernel"] = Field(
        description="box R_m (m taps), binomial B_m (order m: m + 1 taps), gaussian (sampled, "
                    "normalised, with optional derivative) or an explicit kernel.")
    dimension: Literal[1, 2] = Field(description="1D signal or 2D image (separable kernels).")
    size: Annotated[int, Field(strict=True)] | None = Field(
        None, description="box: the width m (1…10001); binomial: the order m (1…10000).")
    sigma: FiniteFloat | None = Field(None, description="gaussian: σ in pixels (0.1 … 1000).")
    derivative: Literal["none", "x", "xx", "xy", "laplacian"] = Field(
        "none", description="gaussian only: G, G_x, G_xx, and in 2D G_xy and the Laplacian "
                            "G_xx + G_yy (y-derivatives have the factors of x).")
    truncate: FiniteFloat = Field(4.0, description="gaussian: kernel radius round(truncate·σ) "
                                                   "(as scipy.ndimage).")
    kernel: Vector | Matrix | None = Field(None, description="filter = kernel: the kernel "
                                                             "(vector for 1D, matrix for 2D).")
    sigma_n: FiniteFloat | None = Field(None, description="σ_n of the white noise; the "
                                                              "answer adds σ_n̄ = c σ_n.")


class NoiseApproximation(BaseModel):
    c2: float
    c: float
    formula: str
    relative_difference: float | None = Field(description="approximation / exact − 1 (null "
                                                          "when the exact factor is 0).")


class NoiseSuppressionResponse(_Response):
    filter: str
    dimension: int
    derivative: str
    c2: float = Field(description="σ_n̄²/σ_n² = Σ H² (exact for the discrete kernel).")
    c: float
    width: float | None = Field(description="Spatial standard deviation of the kernel (σ_R, "
                                            "σ_B or σ).")
    approximation: NoiseApproximation | None = None
    sigma_n: float | None = Field(None, description="σ_n of the request (given there).")
    sigma_noise: float | None = Field(None, deprecated=True,
                                      description="Deprecated name of `sigma_n` (until 0.4.0).")
    sigma_filtered: float | None = None
    kernel_1d: list[list[float]] | None = Field(None, description="The 1D kernel factor(s) "
                                                                  "(up to 1001 taps).")
    kernel_shape: list[int] | None = Field(None, description="An explicit kernel: its shape.")
    closed_form_c2_1d: float | None = Field(None, description="Binomial: the closed form "
                                            "of c² of the 1D kernel.")
    radius: int | None = Field(None, description="Gaussian filters: the truncation radius "
                                                 "(pixels).")
    representation: str


# -- OpenAPI examples -----------------------------------------------------------------------------
def _diag(values: list[float]) -> list[list[float]]:
    return [[v if i == j else 0.0 for j, v in enumerate(values)] for i in range(len(values))]


_C_AFF = _diag([4e-6, 4e-6, 4e-6, 4e-6, 2.5e-3, 2.5e-3])
TRIPLET_EXAMPLE: dict[str, Any] = {
    "model": "affine", "maps": "first_to_second", "chain": "cyclic",
    "transformations": [
        {"parameters": [1.02, -0.015, 0.01, 0.98, 3.2, -1.5], "covariance": _C_AFF},
        {"parameters": [0.99, 0.02, -0.01, 1.01, -2.0, 0.7], "covariance": _C_AFF},
        {"parameters": [0.9901, -0.0053, -0.0001, 1.0101, -1.1714, 0.7648],
         "covariance": _C_AFF}],
    "alpha": 0.001}
TRIPLET_SHIFT_EXAMPLE: dict[str, Any] = {
    "model": "shift", "maps": "first_to_second", "chain": "open",
    "transformations": [
        {"parameters": [4.21, -1.03], "covariance": [[0.0004, 0.0001], [0.0001, 0.0009]]},
        {"parameters": [-2.50, 0.77], "covariance": [[0.0004, 0.0], [0.0, 0.0004]]},
        {"parameters": [1.66, -0.31], "covariance": [[0.0009, 0.0], [0.0, 0.0009]]}],
    "cross_covariances": {"t1_t2": [[-0.0001, 0.0], [0.0, -0.0001]]}}
LOCAL_AFFINITY_EXAMPLE: dict[str, Any] = {
    "homography": [[1.1, 0.05, 3.0], [0.02, 0.95, -2.0], [0.001, -0.0005, 1.0]],
    "points": [[30.0, 10.0]],
    "covariance": _diag([1e-6, 1e-6, 1e-2, 1e-6, 1e-6, 1e-2, 1e-10, 1e-10]),
    "window_half_width": 10.0}
SLOPE_RECTIFIED_EXAMPLE: dict[str, Any] = {"rectified": {
    "affinity": [-0.08, 1.024, -0.016], "maps": "left_to_right", "principal_distance": 1.0,
    "base": 0.8, "covariance": _diag([1e-6, 1e-6, 1e-6])}}
SLOPE_GENERAL_EXAMPLE: dict[str, Any] = {"general": {
    "affinity": [[1.04517, -0.03050], [0.02474, 1.00895]],
    "rotation": [[0.99480451, -0.01996535, -0.09982676], [0.01996535, 0.99980017, -0.00099913],
                 [0.09982676, -0.00099913, 0.99500433]],
    "base": [1.0, 0.05, 0.0], "point1": [0.05, -0.02], "point2": [-0.149091, -0.027158],
    "covariance": _diag([1e-6, 1e-6, 1e-6, 1e-6])}}
NOISE_GAUSS_EXAMPLE: dict[str, Any] = {"filter": "gaussian", "dimension": 2, "sigma": 1.7,
                                       "derivative": "laplacian", "sigma_n": 2.0}
NOISE_BINOMIAL_EXAMPLE: dict[str, Any] = {"filter": "binomial", "dimension": 1, "size": 4}
NOISE_KERNEL_EXAMPLE: dict[str, Any] = {"filter": "kernel", "dimension": 2, "kernel": [
    [3 / 32, 10 / 32, 3 / 32], [0.0, 0.0, 0.0], [-3 / 32, -10 / 32, -3 / 32]]}

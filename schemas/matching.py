"""Requests and responses of image matching (``/v1/match/lsm``, ``/v1/match/precision``).

Axis convention: a patch is ``array[row][col]`` (row-major JSON, or a PNG); patch coordinates
are x = col − (W−1)/2, y = row − (H−1)/2: the origin is the patch centre (the centre of the
middle pixel for odd sizes), x to the right, y downwards. The transformation T maps patch-1
coordinates into patch 2: T(x) = A x + t; grey values g₂(T(x)) = contrast·g₁(x) + brightness."""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, WithJsonSchema, model_validator

from .common import (
    FiniteFloat,
    Matrix,
    NonNegativeFloat,
    PositiveFloat,
    Probability,
    Renamed,
    StrictModel,
    Vector,
    at_most_one,
    schema_rules,
)
from .result import Estimate, ParameterCovariance, StatisticalTest, Summary, Typed


class PngPatch(StrictModel):
    """A grey-value patch as a base64-encoded PNG, 8-bit (0…255) or 16-bit (0…65535) grey;
    colour images are averaged over their channels (Förstner Part IV). Grey values are used as
    stored (no scaling)."""

    png_base64: str = Field(min_length=1, description="The PNG file, base64-encoded.")


PATCH_JSON_SCHEMA = {"anyOf": [
    {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
    {"type": "object", "properties": {"png_base64": {"type": "string", "minLength": 1}},
     "required": ["png_base64"], "additionalProperties": False}]}

Patch = Annotated[
    Any,
    WithJsonSchema(PATCH_JSON_SCHEMA),
    Field(description="The patch: a JSON 2-D array `array[row][col]` of grey values (at least "
                      "5×5), or `{\"png_base64\": …}`. x = column, y = row, origin at the "
                      "patch centre ((W−1)/2, (H−1)/2). Checked by the service (so that "
                      "errors point at the offending element: `patch1[3][7]`).")]


SigmaPair = Annotated[list[NonNegativeFloat | None], Field(min_length=2, max_length=2)]
"""[σ1, σ2]: the grey-value noise of patch (image) 1 and 2 (null: estimated)."""
OddPatchSize = Annotated[int, Field(strict=True, ge=5, le=201,
                                    json_schema_extra={"not": {"multipleOf": 2}})]
"""An odd patch size in pixels (the keypoint's pixel is the centre)."""


class Keypoints(StrictModel):
    """Scale and orientation of the two keypoints the patches are centred on: A ≈ (s₂/s₁)
    R(φ₂ − φ₁) (Förstner Part IV), t = 0. Angles in radians, measured in the patch coordinates
    (from x towards y, i.e. clockwise on screen since y points down)."""

    scale1: PositiveFloat
    orientation1_rad: FiniteFloat
    scale2: PositiveFloat
    orientation2_rad: FiniteFloat


class Approximation(StrictModel):
    """Approximate transformation (default: identity). Give at most one of `shift`, `affine`,
    `keypoints`; `contrast`/`brightness` start the radiometric parameters."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        at_most_one("shift", "affine", "keypoints")))

    shift: Vector | None = Field(None, description="[tx, ty]: A = I.")
    affine: Matrix | None = Field(None, description="2×3 [[a11, a12, tx], [a21, a22, ty]].")
    keypoints: Keypoints | None = None
    contrast: PositiveFloat = 1.0
    brightness: FiniteFloat = 0.0

    @model_validator(mode="after")
    def _at_most_one(self) -> Approximation:
        given = [n for n in ("shift", "affine", "keypoints") if getattr(self, n) is not None]
        if len(given) > 1:
            raise ValueError(f"approximate: give at most one of shift, affine, keypoints (got "
                             f"{', '.join(given)})")
        return self


class LsmRequest(Renamed):
    RENAMED: ClassVar[dict[str, str]] = {"parameters": "model"}

    patch1: Patch
    patch2: Patch
    mode: Literal["asymmetric", "symmetric"] = Field(
        "symmetric", description="`asymmetric`: patch 1 is the template on its own grid, "
                                 "patch 2 is resampled (ALSM, Förstner ch. 27); the patches may "
                                 "differ in size. `symmetric`: both patches move half-way "
                                 "(Sym-LSM, Förstner ch. 28); equal sizes; swapping the patches "
                                 "gives the inverse transformation.")
    model: Literal["shift", "shift_scale", "affine"] = Field(
        "affine", description="`shift`: tx, ty (A fixed at the approximation); `shift_scale`:"
                              " tx, ty, scale (A = scale·A_approx); `affine`: a11, a21, a12, "
                              "a22, tx, ty (column-wise).")
    radiometric: bool = Field(True, description="Estimate contrast and brightness (else 1, "
                                                "0).")
    approximate: Approximation | None = None
    sigma_n: NonNegativeFloat | SigmaPair | None = Field(
        None, description="Noise σ of the grey values: one number for both patches or "
                          "[σ₁, σ₂] (0 = noise-free template). Omitted (or one of the pair "
                          "null): estimated from the residuals of the match (Ω/R_eff = 1; one "
                          "common σ when both are omitted), started from a single-patch "
                          "estimate (robust high-pass, ch. 28.8.2) that texture inflates; "
                          "`noise` reports it with its std and whether it is reliable, and "
                          "the variance factor test is then not applicable.")
    interpolation: Literal["bilinear", "bicubic"] = Field(
        "bicubic", description="Resampling: bilinear or cubic convolution (Keys a = −½).")
    interpolation_aware: bool = Field(
        True, description="Weights with the reduced variance of interpolated noise (q², Förstner "
                          "ch. 27.7 corrected) and covariance with their correlations "
                          "(sandwich). `false`: plain σ² weights and N⁻¹ (σ̂0² biased low).")
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=200)] = 50
    stop_ratio: Annotated[float, Field(strict=True, gt=0, le=1)] = Field(
        0.1, description="Stop when every |Δθ_u| < stop_ratio·σ_θu (Förstner ch. 28).")
    alpha_variance_factor: Probability = Field(
        0.001, description="Two-sided significance of the variance factor test.")
    coarse_to_fine: bool = Field(
        True, description="Refine the shift on Gaussian-smoothed copies of both patches "
                          "(σ = 4, 2, 1 px while σ ≤ size/5) before the full model: widens "
                          "the basin of convergence from about a pixel to several. Skipped "
                          "when the NCC scan's best position (correlation > 0.5) lies within "
                          "1 px of the start (`start.coarse_to_fine`).")
    ncc_start: bool = Field(
        True, description="Start from the best position of a dense normalised "
                          "cross-correlation scan of patch 1 over patch 2 when it correlates "
                          "clearly better (by 0.05) than the approximation and lies more "
                          "than 1.5 px from it (only when the approximate A is within 0.25 "
                          "of the identity).")
    ambiguity: bool = Field(
        True, description="Check whether another position in patch 2 fits about as well "
                          "(`summary.ambiguity`; about doubles the time when a competitor "
                          "is restarted).")
    alpha_ambiguity: Probability = Field(
        0.05, description="Significance of the ambiguity F-test.")

    @model_validator(mode="after")
    def _sigma_pair(self) -> LsmRequest:
        if isinstance(self.sigma_n, list) and len(self.sigma_n) != 2:
            raise ValueError("sigma_n: one number or a list [sigma1, sigma2]")
        return self


class PrecisionRequest(Renamed):
    RENAMED: ClassVar[dict[str, str]] = {"parameters": "model"}

    patch: Patch
    model: Literal["shift", "shift_scale", "affine"] = "shift"
    radiometric: bool = True
    sigma_n: NonNegativeFloat | None = Field(
        None, description="Noise σ of this patch (omitted: estimated from it).")
    second_patch_noise: NonNegativeFloat | None = Field(
        None, description="Noise σ of the patch it will be matched with (omitted: the same as "
                          "this one; 0: the other patch is a noise-free template).")
    bias_corrected: bool = Field(
        True, description="Remove the noise's contribution to the squared gradients.")
    mode: Literal["asymmetric", "symmetric"] = Field(
        "symmetric", description="The matching planned: fixes the window it will use (the "
                                 "patch less the interpolation support, one pixel more for "
                                 "symmetric matching).")
    interpolation: Literal["bilinear", "bicubic"] = "bicubic"
    whole_patch: bool = Field(False, description="Use every pixel of the patch instead.")


Covariances = ParameterCovariance
"""The theoretical (from the stated or estimated noise, σ0² = 1) and empirical (× σ̂0²)
covariance: the one pair of every answer (docs/api-conventions.md)."""


class CompetingSolution(Typed):
    """The best other position the matching restarted at (Förstner ch. 27.4)."""

    t: list[float] = Field(description="Its shift.")
    A: list[list[float]] = Field(description="Its affinity (2×2).")
    variance_factor: float
    redundancy_effective: float


class AmbiguityCandidate(Typed):
    """An NCC peak away from the match, and what the restart of the matching there gave."""

    position: list[float] = Field(description="Its position (shift) in patch 2.")
    ncc: float = Field(description="Normalised cross-correlation ρ at the peak.")
    ncc_match: float = Field(description="ρ at the match.")
    proxy: float = Field(description="(1 − ρ²)/(1 − ρ²_match): the variance factor ratio the "
                                     "peak predicts.")
    restarted: bool = Field(description="Close enough to compete: the matching was restarted "
                                        "there.")
    outcome: str | None = Field(None, description="`converged`, `same solution` or the "
                                                  "engine error code of the restart.")
    t: list[float] | None = Field(None, description="The restart's shift.")
    variance_factor: float | None = None


class NoiseEstimate(Typed):
    """The grey-value noise σ_n of one patch: given, estimated from the patch, or estimated
    from the residuals of the match."""

    sigma_n: float
    estimated: bool
    method: str
    start: float | None = Field(None, description="Estimated from the patch: the iteration's "
                                                  "start value.")
    iterations: int | None = None
    n_values: int | None = Field(None, description="Grey values the estimate used.")
    std: float | None = Field(None, description="From the residuals: std of the estimate.")
    relative_std: float | None = None
    reliable: bool | None = None
    why_unreliable: list[str] | None = None
    single_patch_estimate: NoiseEstimate | None = Field(
        None, description="From the residuals: the estimate from the patch alone.")


class LsmTransformation(Typed):
    """T(x) = A x + t maps patch 1 into patch 2; g₂(T x) = contrast·g₁(x) + brightness."""

    A: list[list[float]]
    t: list[float]
    contrast: float
    brightness: float
    maps: str


class PointPair(Typed):
    """The patch-1 centre and its image in patch 2, with the 2×2 covariance of the latter."""

    patch1: list[float]
    patch2: list[float]
    patch1_array: list[float]
    patch2_array: list[float]
    array_order: str
    covariance: Covariances


class LsmVarianceFactor(Typed):
    estimate: float
    omega: float
    redundancy: int
    redundancy_effective: float = Field(description="Redundancy corrected for the "
                                                    "correlation the interpolation makes.")
    test: StatisticalTest


class LsmStopping(Typed):
    criterion: str
    rule: str
    threshold: float
    max_step_ratio: float
    parameter: str
    iterations: int


class LsmStep(Typed):
    """One iteration of the matching."""

    iteration: int
    level: float = Field(description="Pyramid level (0: full resolution).")
    step_kind: str = Field(description="`gauss_newton`, or `estimating_equation` when the "
                                       "Gauss–Newton step failed its checks.")
    values: list[float | None]
    omega: float | None
    variance_factor: float | None
    n_observations: int
    max_step_ratio: float | None = None
    max_step_parameter: str | None = None
    overlap_frozen: bool


class HalfTransformation(Estimate):
    """The half transformation of symmetric matching, an `Estimate` with its `description`."""

    description: str


class PrecisionClosedForm(Typed):
    """Förstner's lecture notes (29.46)–(29.51): the closed-form precision of a square
    window."""

    window: float
    gradient_std: float
    kappa: float | None = None
    std_shift: float | None = None
    std_affine: float | None = None


class Ambiguity(BaseModel):
    value: float | None = Field(description="σ̂0²(second-best position) / σ̂0²(match): how "
                                            "much worse the best other position within the "
                                            "search window fits; null when none competes.")
    threshold: float | None = Field(description="F_(1−α)(R₂, R₁): the other position fits "
                                                "significantly worse above it.")
    acceptable: bool = Field(description="Not ambiguous (value > threshold, or no competitor)."
                             " false makes the verdict `suspect`.")
    alpha: float
    method: str
    second: CompetingSolution | None = Field(None, description="The second-best solution.")
    candidates: list[AmbiguityCandidate] = Field(default_factory=list, description="NCC "
                                                 "peaks examined and what their restart "
                                                 "gave.")
    message: str


class MatchSummary(Summary):
    """The shared self-diagnosis over the pixels (each a scalar observation of the linearised
    model), plus the matching's `ambiguity`; `verdict` is `suspect` when the variance factor
    test rejects, more pixels fail their outlier test than chance explains, or the match is
    ambiguous."""

    ambiguity: Ambiguity | None = None


class LsmStart(Typed):
    """Where the iteration started: the approximation, and what the NCC scan decided."""

    approximate_t: list[float]
    ncc_search: bool = Field(description="The NCC scan's best position replaced the "
                                         "approximation.")
    ncc_best: float | None = None
    ncc_best_at: list[float] | None = None
    ncc_at_approximation: float | None = None
    coarse_to_fine: bool | None = None


class LsmResiduals(Typed):
    """The residuals of the match in brief (pixel [row, col] of the largest)."""

    rms_whitened: float
    max_abs_normalised: float
    at: list[int]
    min_redundancy_number: float
    mean_redundancy_number: float


class LsmResponse(BaseModel):
    summary: MatchSummary
    verdict: str = Field(description="= summary.verdict: ok, weak, suspect.")

    parameter_names: list[str]
    values: list[float]
    std: list[float] = Field(description="From the theoretical covariance.")
    covariance: Covariances
    transformation: LsmTransformation
    point_pair: PointPair
    variance_factor: LsmVarianceFactor
    redundancy: int
    n_observations: int
    noise: list[NoiseEstimate]
    stopping: LsmStopping
    history: list[LsmStep]
    half: HalfTransformation | None = None
    residuals: LsmResiduals
    start: LsmStart
    mode: Literal["asymmetric", "symmetric"]
    model: Literal["shift", "shift_scale", "affine"] = Field(description="The parameter set "
                                                                          "matched (the "
                                                                          "request's `model`).")
    interpolation: Literal["bilinear", "bicubic"]
    interpolation_aware: bool
    convention: str


class PrecisionResponse(BaseModel):
    parameter_names: list[str]
    std: list[float]
    covariance: list[list[float]]
    sigma_n: float
    second_patch_noise: float
    noise: NoiseEstimate
    closed_form: PrecisionClosedForm
    n_pixels: int
    gradient_std: float
    convention: str


class LsmResult(BaseModel):
    """An answer of `POST /v1/match/lsm` used as the input of another endpoint: paste the
    whole response (other fields are ignored) or just these three. Its conventions: T(x) =
    A x + t maps patch-1 coordinates into patch 2, g₂(T x) = contrast·g₁(x) + brightness;
    the parameters in the order of `parameter_names`."""

    model_config = ConfigDict(extra="ignore")

    parameter_names: list[str] = Field(description="As answered, e.g. [a11, a21, a12, a22, "
                                                   "tx, ty, contrast, brightness].")
    values: Vector
    covariance: LsmCovariances = Field(description="Both covariances as answered; the "
                                                   "request's `lsm_covariance` says which one "
                                                   "is used.")


class LsmCovariances(BaseModel):
    model_config = ConfigDict(extra="ignore")

    theoretical: Matrix
    empirical: Matrix


LsmCovarianceChoice = Literal["theoretical", "empirical"]
LSM_COVARIANCE_DESCRIPTION = (
    "Which covariance of the LSM results (`lsm` inputs) is used: `theoretical` (from the "
    "stated or estimated grey-value noise, σ0² = 1: the tests downstream then also test that "
    "noise model) or `empirical` (× each match's σ̂0²).")


class Keypoint(StrictModel):
    """A point of image 1 to be matched, in OpenCV's pixel coordinates: the origin at the
    centre of the top-left pixel, x to the right (column), y down (row); pixel (row r,
    column c) has its centre at (x, y) = (c, r)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        at_most_one("shift", "affine")))

    x: FiniteFloat
    y: FiniteFloat
    shift: Vector | None = Field(None, description="Approximate [dx, dy]: the point lies near "
                                                   "(x + dx, y + dy) in image 2 (default 0).")
    affine: Matrix | None = Field(
        None, description="Approximate local affinity 2×3 [[a11, a12, dx], [a21, a22, dy]]: "
                          "a point u pixels from the keypoint in image 1 lies A·u from "
                          "(x + dx, y + dy) in image 2. At most one of shift, affine.")
    patch_size: OddPatchSize | None = Field(
        None, description="Odd patch size in pixels (default: the request's).")

    @model_validator(mode="after")
    def _one_approximation(self) -> Keypoint:
        if self.shift is not None and self.affine is not None:
            raise ValueError("a keypoint takes at most one of shift, affine")
        return self


class MatchPointsRequest(Renamed):
    """Least squares matching of many keypoints of an image pair, each exactly as
    `POST /v1/match/lsm` would match the two patches cut around it."""

    RENAMED: ClassVar[dict[str, str]] = {"parameters": "model"}

    image1: Patch
    image2: Patch
    keypoints: Annotated[list[Keypoint], Field(min_length=1, max_length=5000)]
    patch_size: OddPatchSize = Field(
        21, description="Odd size of patch 1 (the template) around each keypoint.")
    search_margin: Annotated[int, Field(strict=True, ge=0, le=100)] = Field(
        5, description="Asymmetric mode: patch 2 is larger by this many pixels on each side "
                       "(the search window). Symmetric mode: patch 2 has the size of patch 1.")
    mode: Literal["asymmetric", "symmetric"] = "asymmetric"
    model: Literal["shift", "shift_scale", "affine"] = "affine"
    radiometric: bool = True
    sigma_n: NonNegativeFloat | SigmaPair | None = Field(
        None, description="As in `/v1/match/lsm`: the grey-value noise of image 1 and 2.")
    interpolation: Literal["bilinear", "bicubic"] = "bicubic"
    coarse_to_fine: bool = True
    ncc_start: bool = True
    ambiguity: bool = True
    compact: bool = Field(False, description="Per keypoint only the matched point, its std "
                                             "and the verdict (or the error).")

    @model_validator(mode="after")
    def _odd(self) -> MatchPointsRequest:
        sizes = [self.patch_size] + [k.patch_size for k in self.keypoints if k.patch_size]
        if any(s % 2 == 0 for s in sizes):
            raise ValueError("patch sizes must be odd (the keypoint's pixel is the centre)")
        if isinstance(self.sigma_n, list) and len(self.sigma_n) != 2:
            raise ValueError("sigma_n: one number or a list [sigma1, sigma2]")
        return self


class KeypointError(Typed):
    code: str
    detail: str
    path: str
    failed_check: str | None = None


class MatchedPoint(Typed):
    """One keypoint's answer: its image (x2, y2) in image 2, or the `error` of its match."""

    index: int
    x: float
    y: float
    x2: float | None = None
    y2: float | None = None
    std: list[float] | None = None
    verdict: str | None = None
    covariance: Covariances | None = Field(None, description="Not compact: 2×2 of (x2, y2).")
    patch1_centre: list[float] | None = None
    patch2_centre: list[float] | None = None
    match: LsmResponse | None = Field(None, description="Not compact: the whole "
                                                        "`/v1/match/lsm` answer.")
    error: KeypointError | None = None


class MatchPointsResponse(BaseModel):
    points: list[MatchedPoint] = Field(
        description="One entry per keypoint, in order: `x2, y2` (the keypoint's image in "
                    "image 2, OpenCV pixel coordinates) with its 2×2 `covariance` and `std`, "
                    "`verdict`, and unless compact the whole `/v1/match/lsm` answer of its "
                    "patches (`match`); or `error` (code, detail, failed_check) for this "
                    "keypoint alone.")
    n_matched: int
    n_failed: int
    verdicts: dict[str, int]
    convention: str

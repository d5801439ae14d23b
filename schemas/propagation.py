"""Requests and the response of the uncertainty utilities (``/v1/propagate/...``): each takes
quantities with their covariance and returns the result with its covariance, the Jacobian
used and a sentence stating the representation and the component order. The schema checks
types and structure; sizes, symmetry and positive semi-definiteness of the covariances are
checked by the engine, which names the offending field."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .catalog import PointCovariance
from .common import (
    FiniteFloat,
    Matrix,
    StrictModel,
    Vector,
    exactly_one,
    one_of,
    schema_rules,
)
from .result import Typed

Index = Annotated[int, Field(strict=True, ge=0)]


class MotionValue(Typed):
    rotation: list[list[float]]
    rotation_vector: list[float]
    translation: list[float]
    matrix: list[list[float]] = Field(description="[R | Z] (3×4).")


class PropagationResponse(BaseModel):
    """Value with covariance; each endpoint answers a subclass with its own fields."""

    value: float | list[float] | list[list[float]] | MotionValue = Field(
        description="The result (number, vector, matrix or, for motions, an object with "
                    "rotation, rotation_vector, translation and matrix).")
    covariance: list[list[float]] = Field(description="Covariance of the result in the "
                                                      "coordinates stated in "
                                                      "`representation`.")
    std: list[float] = Field(description="Square roots of the diagonal of `covariance`.")
    jacobian: list[list[float]] = Field(description="∂(result coordinates)/∂(input "
                                                    "coordinates) used for the propagation.")
    representation: str = Field(description="What the value and the covariance mean: "
                                            "components and their order, perturbation "
                                            "model, units.")


class MotionAlternative(Typed):
    representation_name: str
    covariance: list[list[float]]
    representation: str


class MotionResponse(PropagationResponse):
    value: MotionValue
    operation: Literal["compose", "invert", "relative", "convert"]
    representation_name: MotionRepresentation = Field(description="The representation of "
                                                                  "`covariance`.")
    alternative: MotionAlternative = Field(description="The same covariance in the other "
                                                       "representation.")


class SmallRotation(Typed):
    covariance: list[list[float]]
    std: list[float]
    representation: str


class RotationJacobians(Typed):
    input_to_left_small_rotation: list[list[float]]
    left_small_rotation_to_target: list[list[float]]


class GimbalLock(Typed):
    """The gimbal-lock measure of Euler angles (Förstner's lecture notes, (35.31))."""

    sequence: str
    frame: str
    middle_angle: float
    det_jacobian: float
    reciprocal_condition: float
    condition_number: float | None
    near_gimbal_lock: bool
    description: str


class GimbalLocks(Typed):
    source: GimbalLock | None = None
    target: GimbalLock | None = None


class CayleySingularity(Typed):
    cos_half_angle: float
    description: str


class RotationResponse(PropagationResponse):
    value: list[float] | list[list[float]]
    rotation_angle: float
    left_small_rotation: SmallRotation
    jacobians: RotationJacobians
    gimbal_lock: GimbalLocks | None = Field(None, description="Euler angles only.")
    cayley_singularity: CayleySingularity | None = Field(None, description="Cayley "
                                                                           "vectors only.")


class SecondOrder(Typed):
    mean: float
    bias: float
    variance: float
    std: float


class AreaResponse(PropagationResponse):
    """A polygon's area (with `area`, `perimeter`, `second_order`) or a closed surface's
    volume (with `volume`, `surface_area`, `closed`, `vertices_used`)."""

    value: float
    orientation: str
    area: float | None = None
    perimeter: float | None = None
    second_order: SecondOrder | None = None
    volume: float | None = None
    surface_area: float | None = None
    closed: bool | None = None
    vertices_used: int | None = None
    approximations: dict[str, float | str] | None = Field(
        None, description="Isotropic σ only: σ of the closed-form approximations by equation "
                          "number, and their `description`.")


class CrossRatio(Typed):
    re: float
    im: float


class CircularityTest(Typed):
    statistic: float
    distribution: str
    p_value: float
    alpha: float
    critical_value: float
    rejected: bool
    decision: str


class CircularityResponse(PropagationResponse):
    value: float
    cross_ratio: CrossRatio
    test: CircularityTest
    collinear: bool
    collinearity: float
    note: str


class MatrixInverseResponse(PropagationResponse):
    value: list[list[float]]
    vec_order: Literal["row_major", "column_major"]
    condition_number: float | None
    std_matrix: list[list[float]]
    note: str
    smallest_singular_value: float


class FirstOrder(Typed):
    covariance: list[list[float]]
    std: list[float]
    mean: list[float] | None = None


class Linearization(Typed):
    relative_bias: list[float | None]
    relative_variance_term: list[float | None]
    adequate: bool
    description: str


class ExpressionPropagationResponse(PropagationResponse):
    value: list[float]
    order: Literal[1, 2]
    names: list[str]
    mean: list[float]
    first_order: FirstOrder
    bias: list[float] | None = Field(None, description="Second order only: ½ tr(HᵢΣ).")
    hessians: list[list[list[float]]] | None = None
    hessian_method: str | None = None
    hessian_steps: list[float] | None = None
    linearization: Linearization | None = None


VertexCovariance = PointCovariance
"""Deprecated name (until 0.4.0) of ``PointCovariance``, which took over ``matrix``."""


# -- motions ------------------------------------------------------------------------------------
MotionRepresentation = Literal["exponential", "partially_exponential"]


class MotionInput(StrictModel):
    """A motion x ↦ R x + Z: its rotation (matrix or rotation vector) and translation."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        one_of("rotation", "rotation_vector")))

    rotation: Matrix | None = Field(None, description="Rotation matrix R (3×3, rows).")
    rotation_vector: Vector | None = Field(None, description="Rotation vector (axis·angle, "
                                                             "radians) instead of `rotation`.")
    translation: Vector = Field(description="Translation Z (3).")
    covariance: Matrix | None = Field(None, description="6×6 covariance of this motion's "
                                                        "deviation [rotation (3), translation "
                                                        "(3)] in `representation`. Omitted: "
                                                        "the motion is exact (zero "
                                                        "covariance), unless "
                                                        "`joint_covariance` is given.")

    @model_validator(mode="after")
    def _one_rotation(self) -> MotionInput:
        exactly_one(self, ("rotation", "rotation_vector"), "motion")
        return self


class MotionRequest(StrictModel):
    """One or two uncertain motions (two for compose and relative)."""

    motions: list[MotionInput] = Field(min_length=1, max_length=2, description="invert, "
                                       "convert: one motion; compose (M₂·M₁), relative "
                                       "(M₁⁻¹·M₂): [M₁, M₂].")
    representation: MotionRepresentation = Field(description="How the input covariances are "
                                                 "meant: `exponential` s = [r; t] with "
                                                 "exp(A(s))·M, or `partially_exponential` "
                                                 "ζ = [ρ; τ] with rotation exp(S(ρ))·R and "
                                                 "translation Z + τ (Förstner ch. 18). The "
                                                 "result is given in the same one (for "
                                                 "convert: in `to`).")
    cross_covariance: Matrix | None = Field(None, description="6×6 Cov(d₁, d₂) between the "
                                            "two motions' deviations (rows: first motion).")
    joint_covariance: Matrix | None = Field(None, description="Instead of the per-motion "
                                            "covariances: the joint 12×12 covariance of "
                                            "[d₁; d₂] (or 6×6 for one motion).")
    to: MotionRepresentation | None = Field(None, description="convert: the target "
                                                              "representation.")


# -- rotations ----------------------------------------------------------------------------------
class RotationParametrisation(StrictModel):
    """How a rotation is given: `kind`, and for quaternions the component `order`, for Euler
    angles the axis `sequence` and the `frame`."""

    kind: Literal["matrix", "rotation_vector", "quaternion", "cayley", "euler"]
    order: Literal["wxyz", "xyzw"] | None = Field(None, description="Quaternion component "
                                                  "order: wxyz (scalar first) or xyzw "
                                                  "(scalar last, as scipy). Required for "
                                                  "quaternions.")
    sequence: str | None = Field(None, description="Euler angles: three axes, e.g. \"zyx\" "
                                 "(yaw, pitch, roll), \"xyz\", \"zxz\" (lower case).",
                                 examples=["zyx"])
    frame: Literal["intrinsic", "extrinsic"] | None = Field(None, description="Euler "
                                                            "angles: intrinsic (about the "
                                                            "moving axes) or extrinsic "
                                                            "(about the fixed axes).")


class RotationRequest(StrictModel):
    """A rotation in one parametrisation with its covariance, to be converted to another."""

    source: RotationParametrisation
    value: Vector | Matrix = Field(description="The rotation in `source` parameters (3×3 for "
                                               "a matrix; angles in radians).")
    covariance: Matrix = Field(description="Covariance of the source parameters (k×k, k = 9 "
                                           "for a matrix in row-major vec, 4 for a "
                                           "quaternion, else 3), or of the left small "
                                           "rotation δr (3×3) with covariance_of = "
                                           "left_small_rotation.")
    covariance_of: Literal["parameters", "left_small_rotation"] = Field(
        "parameters", description="parameters: `covariance` is of the source parameters; "
                                  "left_small_rotation: of δr with the uncertain rotation "
                                  "exp(S(δr))·R (as the fitting endpoints report it).")
    target: RotationParametrisation


# -- areas, circularity, matrix inverse ---------------------------------------------------------
class AreaRequest(StrictModel):
    """A polygon (2-D vertices, no faces) or a closed triangulated surface (3-D vertices and
    faces)."""

    vertices: list[Vector] = Field(min_length=1, description="Polygon: [[x, y], …] in order "
                                   "along the boundary (not repeating the first). Surface: "
                                   "[[x, y, z], …].")
    faces: list[list[Index]] | None = Field(None, description="Surface only: triangles as "
                                            "vertex index triples, counter-clockwise seen "
                                            "from outside; every edge shared by exactly two "
                                            "faces.")
    covariance: PointCovariance


class CircularityRequest(StrictModel):
    """Four points and their uncertainty."""

    points: list[Vector] = Field(min_length=4, max_length=4, description="[[x, y], …] × 4.")
    covariance: PointCovariance
    alpha: FiniteFloat = Field(0.001, description="Significance of the two-sided test.")


class MatrixInverseRequest(StrictModel):
    """A square matrix with the covariance of its vectorised entries."""

    matrix: Matrix = Field(description="A (n×n, rows).")
    covariance: Matrix = Field(description="Covariance of vec(A), n²×n², in `vec_order`; may "
                                           "be singular.")
    vec_order: Literal["row_major", "column_major"] = Field(
        description="row_major: vec stacks the rows [A11, A12, …] (numpy ravel); "
                    "column_major: the columns [A11, A21, …] (the textbook vec).")


class ExpressionRequest(StrictModel):
    """Formulas of uncertain inputs (the safe formula language of `/v1/fit/expression`)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        one_of("expression", "expressions"), one_of("covariance", "sigmas")))

    expression: str | None = Field(None, description="One formula, e.g. \"sqrt(x**2+y**2)\".")
    expressions: list[str] | None = Field(None, description="Several formulas: the result "
                                          "is the vector of their values with its full "
                                          "covariance.")
    names: list[str] = Field(min_length=1, description="The input names, in the order of "
                                                       "`mean` and `covariance`.")
    mean: Vector = Field(description="Means of the inputs.")
    covariance: Matrix | None = Field(None, description="Covariance of the inputs (n×n).")
    sigmas: Vector | None = Field(None, description="Instead of `covariance`: independent "
                                                    "inputs with these standard deviations.")
    order: Literal[1, 2] = Field(1, description="1: first order; 2: with the second-order "
                                                "bias ½tr(HΣ) and variance term "
                                                "½tr(HΣHΣ) (Gaussian inputs).")

    @model_validator(mode="after")
    def _forms(self) -> ExpressionRequest:
        exactly_one(self, ("expression", "expressions"), "formula")
        exactly_one(self, ("covariance", "sigmas"), "uncertainty of the inputs")
        return self


# -- OpenAPI examples -----------------------------------------------------------------------------
_C6 = [[1e-6 if i == j and i < 3 else (1e-4 if i == j else 0.0) for j in range(6)]
       for i in range(6)]
MOTION_EXAMPLES = {
    "compose": {"summary": "compose: camera-to-world = body-to-world · camera-to-body",
                "value": {"representation": "exponential", "motions": [
                    {"rotation_vector": [0.0, 0.0, 1.5708], "translation": [0.2, 0.0, 0.1],
                     "covariance": _C6},
                    {"rotation_vector": [0.0, 0.05, 0.3], "translation": [12.0, -3.0, 1.5],
                     "covariance": [[4e-6 if i == j and i < 3 else (1e-3 if i == j else 0.0)
                                     for j in range(6)] for i in range(6)]}]}},
    "invert": {"summary": "invert: world-to-camera from camera-to-world",
               "value": {"representation": "partially_exponential", "motions": [
                   {"rotation_vector": [0.1, -0.2, 0.3], "translation": [5.0, 1.0, 2.0],
                    "covariance": _C6}]}},
    "relative": {"summary": "relative: pose 2 in the frame of pose 1, correlated poses",
                 "value": {"representation": "partially_exponential", "motions": [
                     {"rotation_vector": [0.0, 0.0, 0.0], "translation": [0.0, 0.0, 0.0],
                      "covariance": _C6},
                     {"rotation_vector": [0.0, 0.02, 0.0], "translation": [1.0, 0.0, 0.0],
                      "covariance": _C6}],
                     "cross_covariance": [[0.9e-6 if i == j and i < 3 else (
                         0.9e-4 if i == j else 0.0) for j in range(6)] for i in range(6)]}},
    "convert": {"summary": "convert: exponential → partially exponential (|Z| = 11)",
                "value": {"representation": "exponential", "to": "partially_exponential",
                          "motions": [{"rotation_vector": [0.0, 0.0, 0.5],
                                       "translation": [10.0, 4.0, 2.0], "covariance": _C6}]}},
}

ROTATION_EXAMPLE = {"source": {"kind": "euler", "sequence": "zyx", "frame": "intrinsic"},
                    "value": [0.5, 0.1, -0.2],
                    "covariance": [[1e-4, 0, 0], [0, 2.5e-5, 0], [0, 0, 2.5e-5]],
                    "target": {"kind": "quaternion", "order": "wxyz"}}
ROTATION_TANGENT_EXAMPLE = {"source": {"kind": "rotation_vector"}, "value": [0.3, -0.2, 1.2],
                            "covariance": [[4e-6, 1e-6, 0], [1e-6, 4e-6, 0], [0, 0, 9e-6]],
                            "covariance_of": "left_small_rotation",
                            "target": {"kind": "euler", "sequence": "zyx",
                                       "frame": "intrinsic"}}

POLYGON_EXAMPLE = {"vertices": [[0, 0], [4, 0], [5, 3], [2, 5], [-1, 2]],
                   "covariance": {"sigma": 0.1}}
BOX = [[0, 0, 0], [2, 0, 0], [2, 1.5, 0], [0, 1.5, 0], [0, 0, 1], [2, 0, 1], [2, 1.5, 1],
       [0, 1.5, 1]]
BOX_FACES = [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [3, 7, 6],
             [3, 6, 2], [0, 4, 7], [0, 7, 3], [1, 2, 6], [1, 6, 5]]
VOLUME_EXAMPLE = {"vertices": BOX, "faces": BOX_FACES, "covariance": {"sigma": 0.005}}

CIRCULARITY_EXAMPLE = {"points": [[10.0, 0.01], [5.41, 8.41], [-8.01, 5.99], [-6.54, -7.57]],
                       "covariance": {"sigma": 0.01}, "alpha": 0.001}

# a camera calibration matrix with uncertain f (shared by K11 and K22), cx and cy
_K = [[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]]
_SK = [[0.0] * 9 for _ in range(9)]
for _i, _j, _v in ((0, 0, 4.0), (4, 4, 4.0), (0, 4, 4.0), (4, 0, 4.0), (2, 2, 2.25),
                   (5, 5, 2.25)):
    _SK[_i][_j] = _v
MATRIX_INVERSE_EXAMPLE = {"matrix": _K, "covariance": _SK, "vec_order": "row_major"}

EXPRESSION_EXAMPLE = {"expressions": ["sqrt(x**2 + y**2)", "atan2(y, x)"], "names": ["x", "y"],
                      "mean": [3.0, 4.0], "covariance": [[0.01, 0.002], [0.002, 0.04]],
                      "order": 2}
EXPRESSION_BIAS_EXAMPLE = {"expression": "x*y", "names": ["x", "y"], "mean": [2.0, -1.0],
                           "covariance": [[0.25, 0.2], [0.2, 0.64]], "order": 2}

"""The typed geometry of an answer (``geometry``): one class per model, chosen by ``model``
(the discriminator), each holding the model's representations (``GeometryBlock``: a circle's
centre and radius, a plane's normal and distance, … each quantity with `value`, `std`,
`std_empirical`, their joint `covariance` in `order`) and the model's own members (the start,
a surface test, the conditioning, …). Built by ``app.documents.catalog`` from the engine's
``engine.geometry.ModelGeometry``; replaces the untyped `extras` of 0.2 (see CHANGELOG.md)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from .result import ColumnValue, ParameterCovariance, Typed

Numbers = float | list[float | None] | None


class Quantity(Typed):
    """A derived quantity with its theoretical (σ0 = 1) and empirical (σ̂0) standard
    deviations; the covariance of its block's quantities is the block's `covariance`."""

    value: Numbers | list[list[float | None]]
    std: Numbers
    std_empirical: Numbers = None


class PointCovariances(Typed):
    """One covariance block per point (e.g. `geometry.transfer`)."""

    theoretical: list[list[list[float | None]]]
    empirical: list[list[list[float | None]]] | None = None


class GeometryBlock(Typed):
    """One representation of the result (e.g. `circle`, `segment`): its quantities (each a
    `Quantity`) with their joint `covariance` in `order`. Some blocks add model-specific
    entries (tests, conditioning) beside the quantities."""

    model_config = ConfigDict(extra="allow")
    __pydantic_extra__: dict[str, Quantity | ColumnValue | dict[str, Any] | list[Any]]

    order: list[str] | None = Field(None, description="Components of `covariance`.")
    covariance: ParameterCovariance | PointCovariances | None = Field(
        None, description="Of the quantities in `order` (a block per point for point lists).")
    representation: str | None = Field(None, description="What the quantities mean.")


class _Closed(Typed):
    """A geometry class: declared members only; readable as items until 0.4.0 (``Typed``)."""

    model_config = ConfigDict(extra="forbid")


Vector = list[float]


class ChiSquareTest(_Closed):
    statistic: float
    distribution: str
    p_value: float
    critical_value: float
    alpha: float
    accepted: bool


class SurfaceTest(_Closed):
    """How well the points fit the surface: RMS and largest orthogonal (radial) distance and
    where, the RMS point σ along the normal, Ω ~ χ²(R) against the stated point precision
    (one-sided; null without redundancy) and σ̂0."""

    rms_distance: float
    max_abs_distance: float
    max_at: int
    rms_sigma_normal: float
    redundancy: int
    omega: float | None = None
    sigma0: float | None = None
    test: ChiSquareTest | None = None
    reason: str | None = Field(None, description="Why there is no test (no redundancy).")


Block = Annotated[GeometryBlock, Field(description="A representation: each quantity with "
                                                   "`value`, `std`, `std_empirical`; `order`, "
                                                   "`covariance`, `representation`.")]
OptionalBlock = Annotated[GeometryBlock | None, Field(None, description="A representation "
                                                                        "(when the model has "
                                                                        "it).")]
Initial = Annotated[Vector, Field(description="The start (direct solution or the given start) "
                                              "in the order of `parameters`.")]


class Circle2dGeometry(_Closed):
    model: Literal["circle2d"]
    circle: Block
    segment: Block
    start: Initial


class Ellipse2dGeometry(_Closed):
    model: Literal["ellipse2d"]
    ellipse: Block
    conic: Block
    conic_minimal: Block
    shape_matrix: Block
    start: Initial
    algebraic_conic_type: str | None = Field(None, description="Type of the direct (algebraic)"
                                                               " conic fit.")


class Line2dGeometry(_Closed):
    model: Literal["line2d"]
    line: Block
    homogeneous: Block
    centroid: Block
    start: Initial


class Plane3dGeometry(_Closed):
    model: Literal["plane3d"]
    centroid: Block
    hessian: Block
    homogeneous: Block
    start: Initial
    planarity: SurfaceTest | None = Field(None, description="The planarity test, Ω ~ χ²(I − 3).")


class Sphere3dGeometry(_Closed):
    model: Literal["sphere3d"]
    sphere: Block
    cap: Block
    start: Initial
    sphericity: SurfaceTest | None = Field(None, description="The sphericity test, "
                                                             "Ω ~ χ²(I − 4).")


class Cylinder3dGeometry(_Closed):
    model: Literal["cylinder3d"]
    cylinder: Block
    axis: Block
    plucker: Block
    start: Initial
    cylindricity: SurfaceTest | None = Field(None, description="The cylindricity test, "
                                                               "Ω ~ χ²(I − 5).")


class ObservationBlockInfo(_Closed):
    """One kind of observation of the estimate (point pairs, plane pairs)."""

    name: str
    groups: int
    values: list[str]
    constraints: int
    representation: str | None = None


class _TransformGeometry(_Closed):
    rigid: OptionalBlock
    similarity: OptionalBlock
    matrix: OptionalBlock
    transfer: OptionalBlock
    start: Initial
    transformation: str = Field(description="Which transformation, e.g. \"similarity "
                                            "transformation (2-D)\".")
    source_observed: bool = Field(description="Whether the source points had a covariance.")
    observation_blocks: list[ObservationBlockInfo] | None = None


class Transform2dGeometry(_TransformGeometry):
    model: Literal["transform2d"]
    homography: OptionalBlock
    homography_h33: OptionalBlock


class Transform3dGeometry(_TransformGeometry):
    model: Literal["transform3d"]
    quaternion: OptionalBlock
    rotation_vector: OptionalBlock


class CameraConditioning(_Closed):
    T: list[list[float]] = Field(description="Conditioning of the 3-D points.")
    U: list[list[float]] = Field(description="Conditioning of the image points.")
    dlt_singular_values: list[float]


class CameraGeometry(_Closed):
    model: Literal["camera"]
    camera: Block
    projection: Block
    predicted: OptionalBlock
    start: Initial
    conditioning: CameraConditioning


class TriangulationGeometry(_Closed):
    model: Literal["triangulation"]
    point: Block
    start: Initial


class Intersection2dGeometry(_Closed):
    model: Literal["intersection2d"]
    point: Block
    start: Initial
    reference_points: list[Vector] = Field(description="Each line's reference point.")


class BaselineStatus(_Closed):
    determinable: bool
    reason: str | None = None
    in_front: int | None = None
    ambiguous: bool | None = None
    behind: list[int] | None = None


class ZeroBaselineTest(_Closed):
    accepted: bool
    statistic: float | None
    description: str
    hypothesis: str | None = None
    distribution: str | None = None
    degrees_of_freedom: int | None = None
    critical_value: float | None = None
    p_value: float | None = None
    alpha: float | None = None


class LinearConstraints(_Closed):
    singular_values: list[float]
    description: str


class PoseAlternative(_Closed):
    rotation_vector: Vector
    b: Vector
    first_order_chi2: float
    in_front: int


class PoseStart(_Closed):
    rotation_vector: Vector
    b: Vector
    method: str
    first_order_chi2: float | None = None
    starts_tried: int | None = None
    in_front: int | None = None
    alternatives: list[PoseAlternative] | None = None
    alternatives_description: str | None = None


class LsmInputs(_Closed):
    correspondences: list[int]
    covariance: str
    mapping: str


class RelativePoseGeometry(_Closed):
    model: Literal["relative_pose"]
    pose: OptionalBlock
    baseline: OptionalBlock
    baseline_tangent: OptionalBlock
    rotation_vector: OptionalBlock
    rotation_matrix: OptionalBlock
    quaternion: OptionalBlock
    essential_matrix: OptionalBlock
    translation: OptionalBlock
    homography: OptionalBlock
    accepted_model: Literal["general", "rotation_only"]
    baseline_status: BaselineStatus = Field(description="Whether the baseline direction is "
                                                        "determinable (and why not).")
    zero_baseline_test: ZeroBaselineTest | None
    linear_constraints: LinearConstraints
    observation_order: list[str]
    start: PoseStart | None = None
    lsm_inputs: LsmInputs | None = None


class BasisGeometry(_Closed):
    model: Literal["basis"]
    coefficients: Block
    scaled_power: OptionalBlock
    monomial: OptionalBlock
    amplitude_phase: OptionalBlock
    basis: str = Field(description="The kind of basis.")


class ExpressionGeometry(_Closed):
    model: Literal["expression"]
    formula: str = Field(description="The formula f of l + v = f(x).")


class ImplicitExpressionGeometry(_Closed):
    model: Literal["implicit"]
    constraint: list[str]
    observed: list[str]
    ambient_parameters: list[float]


CatalogGeometry = Annotated[
    Circle2dGeometry | Ellipse2dGeometry | Line2dGeometry | Plane3dGeometry | Sphere3dGeometry
    | Cylinder3dGeometry | Transform2dGeometry | Transform3dGeometry | CameraGeometry
    | TriangulationGeometry | Intersection2dGeometry | RelativePoseGeometry,
    Field(discriminator="model")]
"""The geometry of a catalog answer, by `model`."""

GEOMETRY_BY_MODEL: dict[str, type[BaseModel]] = {
    cls.model_fields["model"].annotation.__args__[0]: cls for cls in (
        Circle2dGeometry, Ellipse2dGeometry, Line2dGeometry, Plane3dGeometry, Sphere3dGeometry,
        Cylinder3dGeometry, Transform2dGeometry, Transform3dGeometry, CameraGeometry,
        TriangulationGeometry, Intersection2dGeometry, RelativePoseGeometry, BasisGeometry,
        ExpressionGeometry, ImplicitExpressionGeometry)}
"""Every geometry class by its `model`."""

EstimationGeometry = Annotated[
    ExpressionGeometry | ImplicitExpressionGeometry | BasisGeometry | Circle2dGeometry
    | Ellipse2dGeometry | Line2dGeometry | Plane3dGeometry | Sphere3dGeometry
    | Cylinder3dGeometry | Transform2dGeometry | Transform3dGeometry | CameraGeometry
    | TriangulationGeometry | Intersection2dGeometry | RelativePoseGeometry,
    Field(discriminator="model")]
"""The geometry of any estimation answer, by `model` (a formula fit: `expression` or
`implicit`; the catalog's answers narrow it to `CatalogGeometry` or their model's class)."""


class DesignGeometry(_Closed):
    """The planned model: its name, where the planned parameters come from and what they are,
    and the model's additions."""

    model: str | None = None
    parameters_from: str | None = Field(None, description="`given` or how the planned "
                                                          "parameters were found.")
    parameter_representation: str | None = None
    source_observed: bool | None = None
    observation_blocks: list[ObservationBlockInfo] | None = None
    points_3d_observed: bool | None = None
    planned_observations: list[float] | None = Field(None, description="f(x) of a formula at "
                                                                       "the planned x.")
    constraint: list[str] | None = None
    observed: list[str] | None = None
    camera: OptionalBlock
    projection: OptionalBlock
    predicted: OptionalBlock

"""``POST /v1/adjust/network``: geodetic networks of points in 1D (heights), 2D (plane) or 3D
with levelling, distances, directions, angles, zenith angles, coordinate observations and GNSS
baselines.

Conventions: a local Cartesian frame with x east, y north, z up; the azimuth of A→B is
atan2(Δx, Δy), counted clockwise from north (+y). No earth curvature or refraction; slope
distances, zenith angles and height differences may carry instrument and target heights
(`from_dh`, `to_dh`), the other observations are reduced to the marks.

The schema checks types; everything else is checked once, by the engine (engine/network,
a library in its own right), which names the JSON path of the offending field: coordinate
lengths for the dimension, observation types the dimension allows (1D: height_difference,
coordinates; 2D: distance, direction, angle, azimuth, coordinates; 3D: all), covariance
shapes, unique point names, unknown point names, degenerate geometry, the datum choice,
standard deviations that are not positive."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .common import (
    UNSET_STRATEGY,
    FiniteFloat,
    Index,
    Matrix,
    NonNegativeFloat,
    PositiveFloat,
    StrictModel,
    TestOptions,
    Vector,
    at_most_one,
    exactly_one,
    one_of,
    schema_rules,
)
from .result import (
    Convergence,
    DiagnosticColumns,
    GroupDiagnostic,
    Number,
    OutlierReport,
    RecordColumns,
    Summary,
    TestLevels,
    VarianceComponentsReport,
    VarianceFactor,
    diagnostic_rows,
    expand_records,
)

AngleUnit = Literal["rad", "gon", "deg"]
Axis = Literal["x", "y", "z"]
PointName = Annotated[str, Field(min_length=1, max_length=200,
                                 description="A point name (as in `points[].name`).")]

SCALAR_STD = ("Standard deviation of this observation (angles in `angle_unit`). Default: the "
              "model of its type in `std_models`.")


class _Observation(StrictModel):
    model_config = ConfigDict(extra="forbid", validate_by_name=True, validate_by_alias=True,
                              serialize_by_alias=True)


class _VectorObservation(_Observation):
    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        one_of("covariance", "std")))
    covariance: Matrix | None = None
    std: list[PositiveFloat] | None = None

    @model_validator(mode="after")
    def _one_form(self) -> _VectorObservation:
        exactly_one(self, ("covariance", "std"), f"a {self.type} observation")
        return self


class _FromTo(_Observation):
    """A scalar observation of the line from → to (subclasses fix `type` and describe
    `value`)."""

    type: str
    from_: PointName = Field(alias="from")
    to: PointName
    value: FiniteFloat
    std: PositiveFloat | None = Field(None, description=SCALAR_STD)


class _Heights(_FromTo):
    """A line observation between the instrument above `from` and the target above `to`."""

    from_dh: FiniteFloat | None = Field(None, description="Instrument height above the "
                                                          "`from` mark (length units, "
                                                          "default 0).")
    to_dh: FiniteFloat | None = Field(None, description="Target height above the `to` mark "
                                                        "(length units, default 0). The "
                                                        "observed line runs from (from + "
                                                        "from_dh·up) to (to + to_dh·up).")


class HeightDifference(_Heights):
    """h_to − h_from: levelling (1D), or the z difference in 3D."""

    type: Literal["height_difference"]
    value: FiniteFloat = Field(description="h_to − h_from (length units).")
    distance: PositiveFloat | None = Field(None, description="1D only: length of the "
                                                             "levelling line, the d of the "
                                                             "std model (default 0: σ = a). "
                                                             "3D uses the horizontal distance "
                                                             "of the approximate coordinates.")


class Distance(_FromTo):
    """Horizontal distance sqrt(Δx² + Δy²) (2D and 3D)."""

    type: Literal["distance"]
    value: FiniteFloat = Field(description="Horizontal distance (length units).")


class SlopeDistance(_Heights):
    """Spatial distance sqrt(Δx² + Δy² + Δz²) (3D only)."""

    type: Literal["slope_distance"]
    value: FiniteFloat = Field(description="Slope distance (length units).")


class Direction(_Observation):
    """Horizontal direction: azimuth(station → to) − orientation of its set (2D and 3D)."""

    type: Literal["direction"]
    station: PointName
    to: PointName
    value: FiniteFloat = Field(description="Circle reading in `angle_unit`.")
    set: str | None = Field(None, min_length=1, max_length=200,
                            description="The set (one instrument set-up with one unknown "
                                        "orientation, the circle reading of north) this "
                                        "direction belongs to. Default: the station name, "
                                        "i.e. one set per station. Sets are named freely; "
                                        "all directions of a set share its station.")
    std: PositiveFloat | None = Field(None, description=SCALAR_STD)


class Angle(_Observation):
    """Horizontal angle at the station: azimuth(station → to) − azimuth(station → from),
    clockwise (2D and 3D)."""

    type: Literal["angle"]
    station: PointName
    from_: PointName = Field(alias="from", description="The backsight (left) point.")
    to: PointName = Field(description="The foresight (right) point.")
    value: FiniteFloat = Field(description="Angle in `angle_unit`.")
    std: PositiveFloat | None = Field(None, description=SCALAR_STD)


class Azimuth(_FromTo):
    """Observed azimuth of from → to: atan2(Δx, Δy), clockwise from north (+y), with no
    orientation unknown (2D and 3D; e.g. gyro-theodolite or astronomic azimuths in the
    local frame)."""

    type: Literal["azimuth"]
    value: FiniteFloat = Field(description="Azimuth in `angle_unit`.")


class ZenithAngle(_Heights):
    """Zenith angle of from → to, counted from +z (up): atan2(horizontal distance, Δz)
    (3D only)."""

    type: Literal["zenith_angle"]
    value: FiniteFloat = Field(description="Zenith angle in `angle_unit` (0 up, a quarter "
                                           "turn horizontal).")


class CoordinateObservation(_VectorObservation):
    """Observed coordinates of one point (`point`), or of several points correlated with each
    other (`points`; e.g. the coordinates of an earlier adjustment with their full
    covariance), all dimensions: one group of d (k·d) values."""

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        one_of("covariance", "std"), one_of("point", "points")))
    type: Literal["coordinates"]
    point: PointName | None = Field(None, description="The point (or give `points`).")
    points: list[PointName] | None = Field(None, min_length=1,
                                           description="Several points: `value` holds their "
                                                       "coordinates concatenated (d per "
                                                       "point, in this order).")
    value: Vector = Field(description="The coordinates, as in `points[].coordinates` "
                                      "(d values; k·d for `points`).")
    covariance: Matrix | None = Field(None, description="d×d (k·d × k·d) covariance (length "
                                                        "units²); give this or `std`.")
    std: list[PositiveFloat] | None = Field(None, description="d (k·d) standard deviations "
                                                              "(diagonal covariance).")

    @model_validator(mode="after")
    def _one_point_form(self) -> CoordinateObservation:
        exactly_one(self, ("point", "points"), "a coordinates observation")
        return self


class GnssBaseline(_VectorObservation):
    """A GNSS baseline vector to − from = [Δx, Δy, Δz] in the local frame (3D only): one
    three-dimensional group."""

    type: Literal["gnss_baseline"]
    from_: PointName = Field(alias="from")
    to: PointName
    value: Vector = Field(description="[Δx, Δy, Δz] (length units).")
    covariance: Matrix | None = Field(None, description="3×3 covariance (length units²); "
                                                        "give this or `std`.")
    std: list[PositiveFloat] | None = Field(None, description="3 standard deviations "
                                                              "(diagonal covariance).")


Observation = Annotated[HeightDifference | Distance | SlopeDistance | Direction | Angle
                        | ZenithAngle | Azimuth | CoordinateObservation | GnssBaseline,
                        Field(discriminator="type")]

class NetworkPoint(StrictModel):
    name: PointName = Field(description="Unique name of the point.")
    coordinates: list[FiniteFloat | None] | None = Field(
        None, description="1D: [h]; 2D: [x, y]; 3D: [x, y, z] (x east, y north, z up). Fixed "
                          "points: the given values; free points: approximate values (the "
                          "start of the iteration). Omitted (or null), or a component null "
                          "(e.g. [x, y, null]): computed from the observations (polar points, "
                          "intersections, resections, traverses, levelling), reported in "
                          "`points[].approximate`.")
    fixed: bool | list[Axis] = Field(
        False, description="A fixed (control) point keeps its coordinates; a free one is "
                           "estimated. `true` every axis, `false` (or `[]`) none, or the list "
                           "of fixed axes: `[\"x\", \"y\"]` a known plan position with the "
                           "height estimated, `[\"z\"]` a known height with the plan "
                           "estimated (GNU Gama's `fix=\"xy\"` / `fix=\"z\"`). In 1D the "
                           "only axis is \"z\".")


class LengthStdModel(StrictModel):
    """σ = a + b·d: d the observed distance (distances, slope distances); for height
    differences the horizontal distance of the approximate coordinates (3D) or the
    observation's `distance` (1D)."""

    a: NonNegativeFloat = Field(description="Constant part (length units).")
    b: NonNegativeFloat = Field(0.0, description="Distance-proportional part "
                                                 "(dimensionless, e.g. 2e-6 = 2 ppm).")


class AngleStdModel(StrictModel):
    """σ = a + b/d: d the horizontal distance (directions, azimuths), the slope distance (zenith
    angles), both from the approximate coordinates; for an angle 1/d = √(1/d₁² + 1/d₂²) of
    its two sights. b/d is in radians, converted to `angle_unit`."""

    a: NonNegativeFloat = Field(description="Constant part in `angle_unit`.")
    b: NonNegativeFloat = Field(0.0, description="Centring part: a length (length units); "
                                                 "b/d radians, converted to `angle_unit`.")


class StdModels(StrictModel):
    """A priori standard deviations per observation type, for the scalar observations that
    give no `std` of their own."""

    distance: LengthStdModel | None = None
    slope_distance: LengthStdModel | None = None
    height_difference: LengthStdModel | None = None
    direction: AngleStdModel | None = None
    angle: AngleStdModel | None = None
    zenith_angle: AngleStdModel | None = None
    azimuth: AngleStdModel | None = None


class NetworkVarianceComponents(StrictModel):
    """Variance components of a network (Förstner ch. 8): one variance factor σ_k² per observation
    type (default) or per named set of observations, by Förstner's multiplicative iteration
    (Förstner (8.3)); the answer is the adjustment with every stated covariance multiplied by its
    component's σ̂_k² (the observations' `std` in the answer are the rescaled ones)."""

    components: dict[str, list[Index]] | None = Field(
        None, description="Component name → its observations (0-based indices into "
                          "`observations`, as `diagnostics[].group`); every observation in "
                          "exactly one component. Default: one component per observation "
                          "type (`distance`, `direction`, ...).",
        examples=[{"EDM 1": [0, 1, 2], "EDM 2": [3, 4], "directions": [5, 6, 7, 8]}])
    method: Literal["multiplicative", "scoring"] = Field(
        "multiplicative", description="`multiplicative` (Förstner (8.3)): σ_k² ← σ_k² Ω_k / r_k. "
                                      "`scoring` is refused for networks (422): its REML "
                                      "information needs dense U×U products of the normal "
                                      "matrix, which the sparse path never forms.")
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=10000)] = Field(
        100, description="Iterations allowed (each a full adjustment).")
    tolerance: Annotated[float, Field(strict=True, gt=0, lt=1)] = Field(
        1e-6, description="Converged when every relative change |Ω_k/r_k − 1| is below this.")


class NetworkOptions(TestOptions):
    """Test options, and what to do about outliers or the precision of the observation
    types (at most one of `outliers` = snooping and `variance_components`). Both run the
    strategies every estimation endpoint shares. Not offered for networks: `robust` and
    `ransac` (no minimal sample of a network determines its points; snooping removes
    observations one at a time instead) and `priors` (the unknowns are coordinates in a datum
    chosen after the fit; fixed or coordinate-observed points carry prior knowledge)."""

    outliers: Literal["none", "snooping"] = Field(
        "none", description="`snooping`: Baarda's iterated data snooping. Adjust, remove the "
                            "rejected observation with the smallest p-value, re-adjust and "
                            "re-test, until none is rejected or `max_removals` is reached. An "
                            "observation whose removal would leave a point undetermined, change"
                            " the datum defect or leave no redundancy is kept and reported in "
                            "`outliers.refused`.")
    max_removals: Annotated[int, Field(strict=True, ge=0, le=1000)] | None = Field(
        None, description="Snooping: at most this many observations are removed (default: a "
                          "quarter of them, at least 1, at most 10).")
    variance_components: NetworkVarianceComponents | None = Field(
        None, description="Variance components per observation type (Förstner ch. 8), reported "
                          "in `variance_components`.")
    confidence: Annotated[float, Field(strict=True, gt=0, lt=1)] = Field(
        0.95, description="Probability of the confidence ellipses (`ellipse.confidence`, "
                          "`ellipsoid.confidence`) given beside the standard ones: semi-axes "
                          "× √χ²_d(p) (theoretical), × √(d·F_{d,R}(p)) (empirical, σ̂0).")
    diagnostics: Literal["all", "flagged", "none"] = Field(
        "all", description="Which observations' diagnostics the answer lists: `all`, `flagged` "
                           "(only those the outlier test rejects) or `none`. The estimate, the "
                           "summary and the verdict always cover every observation.")
    layout: Literal["rows", "columns"] = Field(
        "rows", description="`rows`: `points`, `observations` and `diagnostics` are lists "
                            "with one object per entry; `columns`: each one object with one "
                            "array per field, compact for large networks (10⁵ points: a "
                            "fraction of the rows' size and time). `diagnostics` as for every "
                            "estimation endpoint (`DiagnosticColumns`: 7 significant digits, "
                            "derived fields named in `derived`); `points` and `observations` "
                            "as `RecordColumns` (estimates and observed values at full "
                            "precision, a priori stds to 7 digits, `fitted` left out as "
                            "observed + residual when the diagnostics hold every residual). "
                            "`schemas.network.network_rows` (the baarda client) restores the "
                            "rows.")
    ignore_undeclared_points: bool = Field(
        False, description="Observations naming points that are not in `points` are dropped "
                           "and listed in `ignored_observations` (default: a 422 naming the "
                           "point). The answer then covers the kept observations, renumbered "
                           "in request order.")
    tolerance_absolute: Annotated[float, Field(strict=True, gt=0, le=1e9)] | None = Field(
        None, description="Before adjusting, observations whose misclosure |observed − "
                          "computed| at the approximate coordinates exceeds this (request "
                          "length unit; angles as the length they subtend at the "
                          "observation's distance, as GNU Gama's `tol-abs`) are dropped and "
                          "listed in `ignored_observations` with their misclosure (default: "
                          "all kept).")
    tolerance_angular_reference: Annotated[float, Field(strict=True, gt=0, le=1e6)] | None = \
        Field(None, description="With `tolerance_absolute`: angular misclosures are first "
                                "multiplied by this (angle unit) over the observation's "
                                "standard deviation, as gama-local weights them with its "
                                "`sigma-apr` (the Gama reader sets it; default: unweighted).")

    model_config = ConfigDict(extra="forbid", json_schema_extra=schema_rules(
        at_most_one("alpha", "delta0"),
        at_most_one("outliers", "variance_components", unset=UNSET_STRATEGY)))

    @model_validator(mode="after")
    def _one_strategy(self) -> NetworkOptions:
        if self.outliers == "snooping" and self.variance_components is not None:
            raise ValueError("options: choose outliers = snooping or variance_components, "
                             "not both")
        return self


class DatumAxes(StrictModel):
    """Some axes of a point in the minimum-norm datum."""

    point: PointName
    axes: list[Axis] = Field(min_length=1, description="The point's free axes in the datum, "
                                                       "e.g. `[\"x\", \"y\"]`.")


class CorrelatedObservations(StrictModel):
    """A full covariance over several scalar observations; they form one observation group
    (w-test of the group, its redundancy, MDB and sensitivity as for every group)."""

    observations: list[Index] = Field(min_length=1, description="0-based indices into "
                                                                "`observations` (scalar "
                                                                "ones; each in at most one "
                                                                "entry).")
    covariance: Matrix = Field(description="k×k covariance in the order of `observations`; "
                                           "it replaces their `std` (angles in `angle_unit`, "
                                           "so variances in angle_unit²; mixed rows give "
                                           "mixed units).")


class Datum(StrictModel):
    """The gauge of a free network (Förstner ch. 15): the minimum-norm condition (the
    S-transformation) on the datum points — their coordinates change as little as possible,
    in the least-squares sense, from the approximate coordinates."""

    points: list[PointName | DatumAxes] | None = Field(
        None, min_length=1, description="Datum points (default: every free coordinate of every "
                                        "point): a name puts every free axis of the point in "
                                        "the datum, `{\"point\": \"B\", \"axes\": [\"x\", "
                                        "\"y\"]}` only those axes.")


class NetworkRequest(StrictModel):
    """A geodetic network: points, observations between them and their precision.

    Frame: local Cartesian, x east, y north, z up; azimuth = atan2(Δx, Δy), clockwise from
    north. No earth curvature or refraction; instrument and target heights on slope distances,
    zenith angles and height differences (`from_dh`, `to_dh`). Every observation
    is one observation group (coordinates and GNSS baselines: a d-dimensional group).
    A network without enough fixed points is free: its datum defect (translations, rotation,
    scale as the observations leave them open) is detected and fixed by `datum`."""

    dimension: Literal[1, 2, 3] = Field(description="1: heights; 2: plane; 3: space.")
    angle_unit: AngleUnit = Field("rad", description="Unit of every angle value and angle "
                                                     "std (and of the angles in the answer): "
                                                     "`rad`, `gon` (400 a turn) or `deg`.")
    points: list[NetworkPoint] = Field(min_length=1)
    observations: list[Observation] = Field(min_length=1, description="Each one group.")
    std_models: StdModels | None = Field(None, description="Default standard deviations "
                                                           "per observation type.")
    datum: Datum | None = Field(None, description="Free networks only: the minimum-norm "
                                                  "gauge. Omitted, a free network uses all "
                                                  "points; refused when fixed points already "
                                                  "fix the datum.")
    correlated: list[CorrelatedObservations] | None = Field(
        None, description="Scalar observations correlated with each other (the directions of "
                          "one set, the height differences of one line): each entry one "
                          "observation group of the self-diagnosis.")
    relative: list[Annotated[list[PointName], Field(min_length=2, max_length=2)]] | None = (
        Field(None, description="Point pairs [from, to] for relative error ellipses of "
                                "to − from."))
    solver: Literal["auto", "dense", "sparse"] = Field(
        "auto", description="`auto`: dense QR for small networks (up to 300 unknowns), else "
                            "sparse normal equations with minimum-degree ordering, sparse "
                            "LDLᵀ and the selected inverse. The answers agree to rounding.")
    options: NetworkOptions | None = None

    def spec(self) -> dict[str, Any]:
        """The request as plain data for ``engine.network.adjust_network`` (the JSON keys:
        ``from``, not ``from_``)."""
        return self.model_dump(by_alias=True)


# --- response (documentation of the contract; serialised in app/routers/network.py) ---------


class ConfidenceEllipse(BaseModel):
    """The confidence region of probability `options.confidence` (default 0.95) beside the
    standard ellipse: semi-axes × `scale` = √χ²_d(p) (σ0 known), the empirical ones ×
    `scale_empirical` = √(d·F_{d,R}(p)) (σ̂0 from the redundancy R; null without)."""

    probability: Number
    scale: Number
    scale_empirical: Number | None = None
    semi_major: Number | None = None
    semi_minor: Number | None = None
    semi_major_empirical: Number | None = None
    semi_minor_empirical: Number | None = None
    semi_axes: list[Number] | None = Field(None, description="3D: the ellipsoid's.")
    semi_axes_empirical: list[Number] | None = None


class Ellipse(BaseModel):
    """Standard (1σ) error ellipse of a 2D point (or of a 2D coordinate difference)."""

    semi_major: Number = Field(description="Theoretical (σ0² = 1), length units.")
    semi_minor: Number
    azimuth: Number = Field(description="Azimuth of the semi-major axis in `angle_unit`, "
                                        "clockwise from north, in [0, half turn).")
    semi_major_empirical: Number = Field(description="σ̂0-scaled; null when the redundancy "
                                                     "is 0.")
    semi_minor_empirical: Number
    confidence: ConfidenceEllipse | None = None


class Ellipsoid(BaseModel):
    """Standard (1σ) error ellipsoid of a 3D point."""

    semi_axes: list[Number] = Field(description="Theoretical semi-axes, descending.")
    axes: list[list[Number]] = Field(description="Unit axis vectors [x, y, z], one per "
                                                 "semi-axis, in the same order.")
    semi_axes_empirical: list[Number] | None = None
    confidence: ConfidenceEllipse | None = None


class PointResult(BaseModel):
    name: str
    fixed: bool | list[str] = Field(description="As in the request: `true`, `false` or the "
                                                "fixed axes.")
    coordinates: list[Number]
    std: list[Number] = Field(description="Theoretical standard deviations (σ0² = 1); zeros "
                                          "for fixed points.")
    std_empirical: list[Number] | None = Field(description="σ̂0-scaled; null when the "
                                                           "redundancy is 0.")
    covariance: list[list[Number]] = Field(description="d×d theoretical covariance.")
    covariance_empirical: list[list[Number]] | None
    ellipse: Ellipse | None = None
    ellipsoid: Ellipsoid | None = None
    approximate: Literal["given", "computed"] = Field(
        "given", description="Where the start of the iteration came from: the request "
                             "(`given`) or computed from the observations (`computed`, some "
                             "coordinate omitted or null).")
    approximate_coordinates: list[Number] | None = Field(
        None, description="With `approximate` = computed: the computed start values.")
    horizontal_ellipse: Ellipse | None = Field(None, description="3D: the standard ellipse "
                                                                 "of the plan (x, y) block.")
    mean_position_error: Number | None = Field(None, description="Helmert's √(tr Σ): 2D "
                                                                 "√(σx² + σy²), 3D with σz², "
                                                                 "1D σh (theoretical).")
    mean_position_error_empirical: Number | None = None


class OrientationResult(BaseModel):
    set: str
    station: str
    value: Number = Field(description="Orientation unknown (circle reading of north) in "
                                      "`angle_unit`.")
    std: Number
    std_empirical: Number


class RelativeResult(BaseModel):
    model_config = ConfigDict(validate_by_name=True, validate_by_alias=True,
                              serialize_by_alias=True)

    from_: str = Field(alias="from")
    to: str
    difference: list[Number] = Field(description="Coordinates of `to` − `from`.")
    covariance: list[list[Number]]
    covariance_empirical: list[list[Number]] | None = None
    ellipse: Ellipse | None = None
    ellipsoid: Ellipsoid | None = None


class Gauge(BaseModel):
    defect: int = Field(description="Datum defect: dimension of the null space.")
    freedoms: list[str] = Field(description="What the observations leave undetermined.")
    method: str
    datum_points: list[str]


class ObservationIdentity(BaseModel):
    """Which observation a row of the answer is: its type and point names as in the request
    (`points` for a coordinates observation of several points; a direction's `set` is its
    station when the request names none)."""

    model_config = ConfigDict(validate_by_name=True, validate_by_alias=True,
                              serialize_by_alias=True)

    type: str
    from_: str | None = Field(None, alias="from")
    to: str | None = None
    station: str | None = None
    set: str | None = None
    point: str | None = None
    points: list[str] | None = None


class ObservationResult(ObservationIdentity):
    observed: Number | list[Number]
    fitted: Number | list[Number] = Field(description="f(x̂). With data snooping, for a "
                                                      "removed observation: its value "
                                                      "predicted by the final estimate (null "
                                                      "when that needs an orientation the "
                                                      "final estimate no longer has).")
    std: Number | list[Number] = Field(description="A priori standard deviation (angles in "
                                                   "`angle_unit`; with variance components: "
                                                   "rescaled by the component's σ̂_k).")
    removed: bool | None = Field(None, description="With data snooping only: whether data "
                                                   "snooping removed this observation.")
    row_redundancy_number: Number | list[Number] | None = Field(
        None, description="Observations in a group of several rows (a `correlated` entry, a "
        "baseline, coordinates) only: per row r_i = 1 − h_ii of the rows decorrelated by the "
        "group's Cholesky factor (Σ_g = L Lᵀ, rows in the group's order), as GNU Gama prints "
        "them; they sum to the group's `redundancy_number` but depend on the order of its rows.")
    group: int | None = Field(None, description="With `correlated` entries only: the "
                                                "`diagnostics` group of this observation "
                                                "(without them, group g is observation g).")


class Solver(BaseModel):
    path: Literal["sparse", "dense"]
    unknowns: int
    observations: int
    nnz_normal: int | None = None
    nnz_factor: int | None = None
    ordering: str | None = None


class M0ByType(BaseModel):
    m0_prime_over_m0: Number | None = Field(description="√(Ω_k / r_k): the a posteriori "
                                                        "standard deviation of unit weight "
                                                        "of the type over the a priori one "
                                                        "(null without redundancy).")
    count: int
    redundancy: Number


class M0Decrease(BaseModel):
    observation: int = Field(description="The observation (its group's first) whose "
                                         "elimination lowers σ̂0 most.")
    group: int
    m0: Number = Field(description="σ̂0 = √(Ω/R).")
    m0_after: Number = Field(description="√((Ω − X_g)/(R − d_g)) without the group.")
    ratio: Number | None


class MeanPositionError(BaseModel):
    max: Number
    max_at: str
    mean: Number
    max_empirical: Number | None = None
    mean_empirical: Number | None = None


class NetworkSummary(Summary):
    """The summary of every estimation endpoint, and what surveyors read."""

    m0_by_type: dict[str, M0ByType] = Field(default_factory=dict, description="Per "
                                            "observation type (`correlated` for an entry "
                                            "of mixed types).")
    largest_m0_decrease: M0Decrease | None = None
    mean_position_error: MeanPositionError | None = Field(None, description="Over the points "
                                                          "with a free coordinate.")


class IgnoredObservation(BaseModel):
    observation: int = Field(description="Index in the request.")
    type: str
    points: list[str] = Field(description="The undeclared point names (`undeclared_point`) "
                                          "or the observation's points.")
    reason: Literal["undeclared_point", "tolerance_absolute"]
    misclosure: float | None = Field(
        None, description="`tolerance_absolute`: |observed − computed| at the approximate "
                          "coordinates (length unit).")


class NetworkResponse(BaseModel):
    """Coordinates with both covariances and ellipses, orientations, the gauge and, per
    observation, the full self-diagnosis (Förstner ch. 6). Angles and angular residuals in
    `angle_unit`."""

    dimension: int
    angle_unit: AngleUnit
    points: list[PointResult] | RecordColumns
    orientations: list[OrientationResult]
    relative: list[RelativeResult]
    gauge: Gauge | None
    observations: list[ObservationResult] | RecordColumns
    diagnostics: list[GroupDiagnostic] | DiagnosticColumns = Field(description="One per "
                                                           "observation (in request "
                                                           "order), as every estimation "
                                                           "endpoint — except that a "
                                                           "`correlated` entry is one group, "
                                                           "at its first observation "
                                                           "(`observations[].group`); angle "
                                                           "residuals, estimated errors and "
                                                           "MDBs in `angle_unit`.")
    variance_factor: VarianceFactor
    summary: NetworkSummary
    test_levels: TestLevels
    convergence: Convergence | None
    solver: Solver
    ignored_observations: list[IgnoredObservation] | None = Field(
        None, description="With `options.ignore_undeclared_points` or "
                    "`options.tolerance_absolute`: the dropped observations.")
    outliers: OutlierReport | None = Field(None, description="With `options.outliers` = "
                                           "snooping: what data snooping did. Groups are "
                                           "observations (request order; a `correlated` "
                                           "entry one group, removed whole), `indices` their "
                                           "rows; `diagnostics` cover the kept observations, "
                                           "with their original numbers.")
    variance_components: VarianceComponentsReport | None = Field(
        None, description="With `options.variance_components`: one component per "
                          "observation type (`model` per_type) or per named set "
                          "(`per_group`); `groups` are observation indices, `group_factors` "
                          "the factor of each observation's stated covariance.")


# --- request examples ---------------------------------------------------------------------

_GNSS_COVARIANCE = [[9e-6, 1e-6, 2e-6], [1e-6, 9e-6, 2e-6], [2e-6, 2e-6, 4e-5]]


def _directions(rows: list[tuple[str, str, float]]) -> list[dict[str, Any]]:
    return [{"type": "direction", "station": s, "to": t, "value": v} for s, t, v in rows]


def _lines(kind: str, rows: list[tuple[str, str, float]]) -> list[dict[str, Any]]:
    return [{"type": kind, "from": a, "to": b, "value": v} for a, b, v in rows]


# A levelling loop A-B-C-D with a diagonal; A is the benchmark (simulated, σ per line).
LEVELLING_EXAMPLE: dict[str, Any] = {
    "dimension": 1,
    "points": [{"name": "A", "coordinates": [100.0], "fixed": True},
               {"name": "B", "coordinates": [101.2]}, {"name": "C", "coordinates": [103.0]},
               {"name": "D", "coordinates": [99.9]}],
    "observations": [
        {"type": "height_difference", "from": "A", "to": "B", "value": 1.2351, "std": 0.001},
        {"type": "height_difference", "from": "B", "to": "C", "value": 1.7665, "std": 0.0012},
        {"type": "height_difference", "from": "C", "to": "D", "value": -3.1240, "std": 0.001},
        {"type": "height_difference", "from": "D", "to": "A", "value": 0.1234, "std": 0.0008},
        {"type": "height_difference", "from": "A", "to": "C", "value": 3.0022, "std": 0.0015}],
}

# A braced quadrilateral: A and B fixed, C and D new; directions (gon) at every station to the
# three others and all six distances (simulated: σ 0.5 mgon, 2 mm).
QUADRILATERAL_EXAMPLE: dict[str, Any] = {
    "dimension": 2,
    "angle_unit": "gon",
    "points": [{"name": "A", "coordinates": [1000.0, 1000.0], "fixed": True},
               {"name": "B", "coordinates": [1412.345, 1021.678], "fixed": True},
               {"name": "C", "coordinates": [1398.7, 1387.6]},
               {"name": "D", "coordinates": [1015.4, 1402.2]}],
    "observations": _directions([
        ("A", "B", 88.8003), ("A", "C", 43.0437), ("A", "D", 394.5860),
        ("B", "A", 175.6980), ("B", "C", 276.6808), ("B", "D", 227.6923),
        ("C", "A", 40.8149), ("C", "B", 387.5550), ("C", "D", 92.3150),
        ("D", "A", 277.7656), ("D", "B", 223.9747), ("D", "C", 177.7239)]) + _lines(
        "distance", [("A", "B", 412.9147), ("A", "C", 556.1358), ("A", "D", 402.4070),
                     ("B", "C", 366.2293), ("B", "D", 549.7875), ("C", "D", 383.6046)]),
    "std_models": {"direction": {"a": 0.0005, "b": 0.0},
                   "distance": {"a": 0.002, "b": 0.0}},
    "relative": [["C", "D"]],
}

# A free network of five points (no control): directions (gon) and distances; the datum is
# the minimum-norm condition on P1-P4 (simulated: σ 0.5 mgon, 2 mm).
FREE_NETWORK_EXAMPLE: dict[str, Any] = {
    "dimension": 2,
    "angle_unit": "gon",
    "points": [{"name": "P1", "coordinates": [500.0, 500.0]},
               {"name": "P2", "coordinates": [812.4, 531.9]},
               {"name": "P3", "coordinates": [905.2, 846.3]},
               {"name": "P4", "coordinates": [603.7, 1001.5]},
               {"name": "P5", "coordinates": [689.1, 742.8]}],
    "observations": _directions([
        ("P1", "P2", 244.6502), ("P1", "P3", 206.1078), ("P1", "P4", 164.1093),
        ("P1", "P5", 193.2521), ("P2", "P1", 297.9374), ("P2", "P3", 22.6879),
        ("P2", "P4", 377.7923), ("P2", "P5", 370.7350), ("P3", "P1", 168.8557),
        ("P3", "P2", 132.1480), ("P3", "P4", 244.1401), ("P3", "P5", 185.4417),
        ("P4", "P1", 148.8958), ("P4", "P2", 109.2914), ("P4", "P3", 66.1796),
        ("P4", "P5", 115.6164), ("P5", "P1", 397.1091), ("P5", "P2", 321.3040),
        ("P5", "P3", 226.5488), ("P5", "P4", 134.6850)]) + _lines(
        "distance", [("P1", "P2", 314.0246), ("P1", "P3", 533.0231), ("P1", "P4", 512.1062),
                     ("P1", "P5", 307.7527), ("P2", "P3", 327.8099), ("P2", "P4", 513.8857),
                     ("P2", "P5", 244.3024), ("P3", "P4", 339.1022), ("P3", "P5", 239.6045),
                     ("P4", "P5", 272.4315)]),
    "std_models": {"direction": {"a": 0.0005, "b": 0.0},
                   "distance": {"a": 0.002, "b": 0.0}},
    "datum": {"points": ["P1", "P2", "P3", "P4"]},
}

# A small GNSS network: G1 fixed, six baselines with full 3×3 covariances (simulated).
GNSS_EXAMPLE: dict[str, Any] = {
    "dimension": 3,
    "points": [{"name": "G1", "coordinates": [0.0, 0.0, 350.0], "fixed": True},
               {"name": "G2", "coordinates": [2345.7, 312.5, 362.8]},
               {"name": "G3", "coordinates": [1987.1, 2456.8, 401.2]},
               {"name": "G4", "coordinates": [-312.3, 2102.0, 377.5]}],
    "observations": [
        {"type": "gnss_baseline", "from": a, "to": b, "value": v,
         "covariance": _GNSS_COVARIANCE}
        for a, b, v in [("G1", "G2", [2345.6823, 312.4545, 12.7908]),
                        ("G1", "G3", [1987.1216, 2456.7892, 51.2263]),
                        ("G2", "G3", [-358.5567, 2144.3322, 38.4501]),
                        ("G2", "G4", [-2658.0196, 1789.5274, 14.7060]),
                        ("G3", "G4", [-2299.4661, -354.8077, -23.7377]),
                        ("G4", "G1", [312.3447, -2101.9833, -27.4950])]],
    "relative": [["G2", "G4"]],
}


def network_rows(doc: dict[str, Any]) -> dict[str, Any]:
    """A network answer in `options.layout` = `rows`, whichever layout it has: `points` and
    `observations` columns objects expanded (``expand_records``; `fitted` restored as observed
    + the diagnostics' residual), the diagnostics as rows (``diagnostic_rows``). Rows are
    returned as they are; the input is not changed."""
    points, observations = doc.get("points"), doc.get("observations")
    diagnostics = doc.get("diagnostics")
    if not any(isinstance(x, dict) for x in (points, observations, diagnostics)):
        return doc
    out = dict(doc)
    rows = diagnostic_rows(diagnostics)
    out["diagnostics"] = rows
    if isinstance(points, dict):
        out["points"] = expand_records(points)
    if isinstance(observations, dict):
        obs = expand_records(observations)
        if "fitted" in (observations.get("derived") or {}):
            for o, d in zip(obs, rows, strict=True):
                v = d.get("residual")
                o["fitted"] = None if v is None or o.get("observed") is None else (
                    o["observed"] + v)
        out["observations"] = obs
    return out

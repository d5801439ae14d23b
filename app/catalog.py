"""The one registry of the catalog's point models: per model its name, engine model and
fitter, the request and response schemas, the worked examples and the docs of its routes.
From it are generated ``/v1/fit/<name>`` (``app.routers.point_models``),
``/v1/design/<name>`` (``app.routers.design``), the ``catalog`` problem of
``/v1/check/monte-carlo`` and the candidates of ``/v1/compare/points``
(``schemas.catalog.CATALOG_POINT_MODEL_NAMES``, which the schemas need without importing the
app, must list the same names: checked here at import and by tests/test_catalog_registry.py).

A new point model is one engine module (a ``PointModel`` and, if it needs more than
``fit_point_model``, its fitter), one ``PointModelEntry`` here, its name in
``CATALOG_POINT_MODEL_NAMES`` and its tests."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

from engine.models.base import PointModel, fit_point_model
from engine.models.circle2d import Circle2D
from engine.models.cylinder3d import Cylinder3D, fit_cylinder3d
from engine.models.ellipse2d import Ellipse2D, fit_ellipse
from engine.models.line2d import Line2D, fit_line2d
from engine.models.plane3d import Plane3D, fit_plane3d
from engine.models.sphere3d import Sphere3D, fit_sphere3d
from engine.result import EstimationResult
from schemas import geometry as geo
from schemas.catalog import CATALOG_POINT_MODEL_NAMES, PointsRequest, point_model_response
from schemas.design import DesignPointsRequest, DesignResponse

from . import catalog_examples as ex

PointFitter = Callable[..., EstimationResult]


@dataclass(frozen=True)
class Example:
    """A worked request of the OpenAPI document: its key, one-line summary and body."""

    name: str
    summary: str
    value: dict[str, Any]


@dataclass(frozen=True)
class PointModelEntry:
    """One catalog point model: everything its routes are generated from."""

    name: str
    model: Callable[[], PointModel]
    fitter: PointFitter | None          # fit_point_model's keywords, no model (None: itself)
    summary: str                        # the summary of /v1/fit/<name>
    description: str                    # its docs
    examples: tuple[Example, ...]       # of /v1/fit/<name> (stored answers: schemas/examples)
    design_example: Example             # planned points of /v1/design/<name>
    geometry: type                      # its schemas.geometry class (engine: model's geometry_type)
    request: type = PointsRequest
    response: type = field(init=False)  # CatalogResponse with this model's geometry
    design_request: type = DesignPointsRequest
    design_response: type = DesignResponse

    def __post_init__(self) -> None:
        object.__setattr__(self, "response", point_model_response(self.name))


def _design(name: str) -> Example:
    summary, value = ex.DESIGN_EXAMPLES[name]
    return Example("planned", summary, value)


RANSAC_SUMMARY = ("20 points, 6 of them gross outliers: an MSAC start (fixed seed), then the "
                  "rigorous fit of the consensus")

POINT_MODELS: dict[str, PointModelEntry] = {e.name: e for e in (
    PointModelEntry(
        "circle2d", Circle2D, None, "Circle through 2-D points (geometric fit)",
        """Geometric (orthogonal-distance, maximum-likelihood) circle fit: every point is one
    observation group with its own covariance. Returns centre and radius (`geometry.circle`)
    and the circle segment at the tangent point nearest to the data (`geometry.segment`:
    offset across the tangent, direction, curvature), whose covariance stays well conditioned
    on short arcs. Collinear points are a 422 `degenerate_configuration`.""",
        (Example("short_arc", "A short arc (0.6 rad): centre and radius are correlated "
                              "−0.999, the segment representation is not", ex.CIRCLE2D_EXAMPLE),
         Example("ransac", RANSAC_SUMMARY, ex.CIRCLE2D_RANSAC_EXAMPLE)),
        _design("circle2d"), geo.Circle2dGeometry),
    PointModelEntry(
        "ellipse2d", Ellipse2D, fit_ellipse, "Ellipse through 2-D points (geometric fit)",
        """Geometric (maximum-likelihood: Mahalanobis distances of the points to the curve)
    ellipse fit; every point is one observation group with its own covariance. Parameters:
    centre and radius matrix (cx, cy, rho, e1, e2), regular also for circles. `geometry`:
    `ellipse` (centre, semi-axes a ≥ b, major-axis angle in (−π/2, π/2], with a circularity
    test and `angle_determined`), `conic` (spectrally normalised 6-vector, rank-5 covariance),
    `conic_minimal` (Förstner (23.10)) and `shape_matrix`. Coincident or collinear points, points
    whose best conic is a hyperbola, parabola or pair of lines, and ellipses whose minor axis
    is not resolved from the points' scatter are a 422 `degenerate_configuration` naming the
    degeneracy (`conic_type`).""",
        (Example("image_edge", "Edge points of an ellipse in an image (σ = 0.5 px)",
                 ex.ELLIPSE2D_EXAMPLE),),
        _design("ellipse2d"), geo.Ellipse2dGeometry),
    PointModelEntry(
        "line2d", Line2D, fit_line2d,
        "Straight line through 2-D points with errors in both coordinates",
        """Total-least-squares line (orthogonal, maximum-likelihood distances) through points that
    are each one observation group with their own (also anisotropic, correlated) covariance.
    Parameters: the Hessian normal form n·p = d, n = (cos φ, sin φ), order [phi, d]. Geometry:
    `line` (φ, d, with Horn's principal moments e1², e2² and form factor e1/e2),
    `homogeneous` (a, b, c) with its rank-2 covariance, and `centroid` (point of the line
    nearest to the weighted centroid, direction, and the uncorrelated covariance of the offset
    across the line and the direction angle — directly usable as a line of
    `/v1/fit/intersection2d`). Coincident points or an isotropic scatter (no direction) are
    a 422 `degenerate_configuration`.""",
        (Example("vertical_edge", "A vertical edge x ≈ 2 (φ = 0): the normal form has no "
                                  "singularity there, unlike y = m x + c", ex.LINE2D_EXAMPLE),
         Example("ransac", RANSAC_SUMMARY, ex.LINE2D_RANSAC_EXAMPLE)),
        _design("line2d"), geo.Line2dGeometry),
    PointModelEntry(
        "plane3d", Plane3D, fit_plane3d,
        "Plane through 3-D points (centroid form, planarity test)",
        """Maximum-likelihood plane through 3-D points, each with its own (also anisotropic,
    correlated) 3×3 covariance: the sum of the squared Mahalanobis distances
    (n·p − d)²/(nᵀΣn) is minimised (Gauss–Helmert model, Förstner ch. 19.3.2/20). The parameters
    are the Hessian form `nx, ny, nz, d` (plane n·X = d, covariance singular along [n; 0]);
    `start` takes them by name. `geometry.centroid` is the well-conditioned headline: the
    centroid (point of least cross-plane variance), the in-plane axes q1, q2 and the diagonal
    covariance of [offset, phi, psi]; `geometry.hessian` and `geometry.homogeneous` (the
    spherically normalised 4-vector with its rank-3 and reduced covariance) follow.
    `geometry.planarity`: the planarity test Ω ~ χ²(I − 3) against the stated point precision
    (one-sided), the RMS and largest orthogonal distance, and σ̂₀. Fewer than 3 points,
    coincident or collinear points are a 422.""",
        (Example("roof", "A roof patch, isotropic σ = 3 mm", ex.PLANE3D_EXAMPLE),
         Example("scanner", "The same points with laser-scanner covariances (5 mm along "
                            "the line of sight, 2 mm across: correlated coordinates)",
                 ex.PLANE3D_SCANNER_EXAMPLE)),
        _design("plane3d"), geo.Plane3dGeometry),
    PointModelEntry(
        "sphere3d", Sphere3D, fit_sphere3d,
        "Sphere through 3-D points (geometric fit, sphericity test)",
        """Geometric (orthogonal-distance, maximum-likelihood) sphere fit: constraint
    |p − c| − r = 0 per point, each point one observation group with its own 3×3 covariance.
    Returns centre and radius (`geometry.sphere`) and the cap at the sphere point nearest to
    the data (`geometry.cap`: offset along the normal, two tilts, curvature), well conditioned
    where centre and radius are almost perfectly correlated (small caps). `geometry.sphericity`:
    Ω ~ χ²(I − 4) against the stated point precision, RMS and largest radial distance, σ̂₀.
    Fewer than 4 points, coincident, collinear or coplanar points are a 422.""",
        (Example("reference_sphere", "A reference sphere scanned from one side (a 70° cap), "
                                     "σ = 0.5 mm", ex.SPHERE3D_EXAMPLE),),
        _design("sphere3d"), geo.Sphere3dGeometry),
    PointModelEntry(
        "cylinder3d", Cylinder3D, fit_cylinder3d,
        "Circular cylinder through 3-D points (geometric fit, cylindricity test)",
        """Geometric (orthogonal-distance, maximum-likelihood) cylinder fit: constraint
    |(p − Z) − ((p − Z)ᵀd) d| − r = 0 per point (the distance to the axis minus the radius),
    each point one observation group with its own 3×3 covariance. The axis is a line in space
    with four degrees of freedom: the point Z of the axis closest to the origin and the unit
    direction d, with Zᵀd = 0 (Förstner's lecture notes, ch. 34, Tab. 34.1: the Plücker line
    [d; Z × d]); parameters `px, py, pz, dx, dy, dz, r`, their 7×7 covariance of rank 5
    (`start` takes them by name and projects them onto |d| = 1, Zᵀd = 0). `geometry`:
    `cylinder` (Z, d, r), `axis` (the axis point nearest to the centroid of the data, well
    conditioned far from the origin, with d and r) and `plucker` ([d; Z × d], rank 4).
    `geometry.cylindricity`: Ω ~ χ²(I − 5) against the stated point precision, RMS and largest
    radial distance, σ̂₀. Fewer than 5 points, coincident, collinear or coplanar points are a
    422 `degenerate_configuration`.""",
        (Example("pipe", "A pipe (r = 0.15 m) scanned from above: sixteen points on its upper "
                         "half, σ = 1 mm", ex.CYLINDER3D_EXAMPLE),),
        _design("cylinder3d"), geo.Cylinder3dGeometry),
)}
"""Catalog name → entry: the one registry of ``/v1/fit/<name>``, ``/v1/design/<name>``,
``/v1/check/monte-carlo`` and ``/v1/compare/points``."""

if tuple(POINT_MODELS) != CATALOG_POINT_MODEL_NAMES:
    raise ImportError(f"schemas.catalog.CATALOG_POINT_MODEL_NAMES {CATALOG_POINT_MODEL_NAMES} "
                      f"must list the registered point models {tuple(POINT_MODELS)}")
for _e in POINT_MODELS.values():
    if _e.model.geometry_type.model != _e.name or geo.GEOMETRY_BY_MODEL.get(_e.name) \
            is not _e.geometry:
        raise ImportError(f"{_e.name}: the engine's geometry_type and the schema's geometry "
                          "class must carry the model's name")
if set(ex.DESIGN_EXAMPLES) != set(POINT_MODELS):
    raise ImportError("every registered point model needs its planned points in "
                      "app.catalog_examples.DESIGN_EXAMPLES, and only those")


def catalog_model(name: str) -> tuple[PointModel, PointFitter]:
    """A fresh model of the catalog's point model ``name`` and its fitter
    ``fit(points, covariance, *, start, options, …)``."""
    entry = POINT_MODELS[name]
    model = entry.model()
    return model, entry.fitter or partial(fit_point_model, model)

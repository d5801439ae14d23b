"""What a network adjustment returns: columnar per point / orientation set /
observation, so that 10⁴ points and 10⁵ observations stay cheap. Lengths in the units of the
request, angles in ``angle_unit`` (the engine computes in radians and converts at the end)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..result import Convergence, GroupDiagnostics, Summary, VarianceFactor


@dataclass
class ErrorEllipses:
    """Standard (1σ) error ellipses (2D) or ellipsoids (3D) of a stack of d×d covariances.

    ``semi_axes`` (K×d): square roots of the eigenvalues, largest first (theoretical, σ0² = 1);
    ``axes`` (K×d×d): the unit eigenvectors as columns, in the order of ``semi_axes``;
    ``azimuth`` (K, 2D only, else None): azimuth of the major axis in ``angle_unit``, clockwise
    from +y (north), in [0, π) expressed in the unit; ``semi_axes_empirical``: the same with the
    empirical covariance (σ̂0²-scaled; None without redundancy). Zero covariance (a fixed point)
    gives zero semi-axes, axes the identity and azimuth 0."""

    semi_axes: np.ndarray
    axes: np.ndarray
    azimuth: np.ndarray | None
    semi_axes_empirical: np.ndarray | None


@dataclass
class GaugeInfo:
    """The datum of a free network (Förstner's lecture notes, ch. 15). ``defect``: number of
    datum freedoms; ``freedoms``: their names ("translation x", "translation y", "translation z",
    "height" (1D translation), "rotation" (2D) / "rotation about z", "rotation about x",
    "rotation about y" (3D), "scale"); ``datum_points``: the points of the minimum-norm
    condition; ``method``: a sentence; ``held_parameters``: the parameters held at their
    approximate values in the gauge-fixed reduced problem (an implementation detail)."""

    defect: int
    freedoms: list[str]
    datum_points: list[str]
    method: str
    held_parameters: list[str] = field(default_factory=list)


@dataclass
class NetworkResult:
    """Result of ``adjust_network``.

    Points (P, in the order of ``spec["points"]``): ``point_names``, ``point_fixed``
    (bool P×d: per axis),
    ``coordinates`` (P×d: [x, y], [x, y, z] or [h]), ``covariance`` (P×d×d, theoretical
    σ0² = 1; zeros for fixed coordinates), ``covariance_empirical`` (σ̂0²-scaled or None), ``std`` /
    ``std_empirical`` (P×d), ``ellipses`` (ErrorEllipses for 2D/3D, None in 1D).

    Orientation unknowns (S sets, in order of first appearance): ``set_names``,
    ``set_stations``, ``orientation`` (S, angle_unit; azimuth of the set's zero direction),
    ``orientation_std``, ``orientation_std_empirical`` (or None).

    Relative pairs (R, in the order of ``spec["relative"]``): ``relative_pairs`` (list of
    (from, to)), ``relative_difference`` (R×d: to − from), ``relative_covariance`` (R×d×d,
    Σ_bb + Σ_aa − Σ_ab − Σ_ba), ``relative_covariance_empirical``, ``relative_ellipses``.

    Observations (M, in the order of ``spec["observations"]``; observation m owns the rows
    ``observation_offsets[m]:observation_offsets[m+1]`` of the flat arrays — 1 row for a
    scalar, d for coordinates, 3 for a baseline): ``observation_types``, ``observed``,
    ``fitted`` (observed + v, angles wrapped near the observed value), ``residual``
    (v = fitted − observed, angles in (−π, π] before conversion), ``observation_std`` (√ of
    the diagonal of the observation's covariance), ``observation_angular`` (bool per row: row
    is an angle in angle_unit). All in request units.

    ``diagnostics``: the per-group self-diagnosis, one group per observation (group m =
    observation m), residuals / estimated errors / MDBs in request units; ``variance_factor``,
    ``summary``, ``convergence`` as for every estimator; ``test_levels`` comes from the
    diagnostics (app.serialize.test_levels).

    ``parameter_names`` / ``values``: the unknowns ("B.x", "B.y", "B.z" or "B.h", "o[set]",
    orientations in angle_unit) in internal order. ``gauge``: None when fixed points (or
    coordinate observations) fix the datum, else GaugeInfo. ``solver``: {"path": "dense" |
    "sparse", "unknowns": U, "observations": N (rows), "nnz_normal", "nnz_factor",
    "ordering": "MMD" | "AMD" | None}.

    What surveyors read (``engine.network.reading``): ``horizontal_ellipses`` (3D: the
    ellipses of the x, y blocks, else None), ``mean_position_error`` (P: √tr Σ_pp, and
    ``_empirical``), ``reading`` {"m0_by_type", "largest_m0_decrease", "confidence"
    (reading.Confidence)}.

    ``covariance_blocks(index_arrays)``: theoretical Σ_x̂x̂ blocks (list of m×m) for index
    arrays into ``parameter_names``, internal units (coordinates, orientations in radians), in
    the reported datum — what ``engine.network.problem`` needs to test a removed observation
    against the final estimate. ``parameters_of_interest``: always None (the strategies of
    ``engine.robust`` read it). ``approximate``: {point name: computed start coordinates} for
    the points whose coordinates the request lacked (``engine.network.approximate``)."""

    dimension: int
    angle_unit: str
    point_names: list[str]
    point_fixed: np.ndarray
    coordinates: np.ndarray
    covariance: np.ndarray
    covariance_empirical: np.ndarray | None
    std: np.ndarray
    std_empirical: np.ndarray | None
    ellipses: ErrorEllipses | None
    set_names: list[str]
    set_stations: list[str]
    orientation: np.ndarray
    orientation_std: np.ndarray
    orientation_std_empirical: np.ndarray | None
    relative_pairs: list[tuple[str, str]]
    relative_difference: np.ndarray
    relative_covariance: np.ndarray
    relative_covariance_empirical: np.ndarray | None
    relative_ellipses: ErrorEllipses | None
    observation_types: list[str]
    observation_offsets: np.ndarray
    observed: np.ndarray
    fitted: np.ndarray
    residual: np.ndarray
    observation_std: np.ndarray
    observation_angular: np.ndarray
    diagnostics: GroupDiagnostics
    variance_factor: VarianceFactor
    summary: Summary
    convergence: Convergence
    parameter_names: list[str]
    values: np.ndarray
    gauge: GaugeInfo | None
    solver: dict[str, Any]
    covariance_blocks: Callable[[list[np.ndarray]], list[np.ndarray]] | None = field(
        default=None, repr=False, compare=False)
    horizontal_ellipses: ErrorEllipses | None = None
    mean_position_error: np.ndarray | None = None
    mean_position_error_empirical: np.ndarray | None = None
    reading: dict[str, Any] = field(default_factory=dict)
    parameters_of_interest: list[str] | None = None
    approximate: dict[str, list[float]] = field(default_factory=dict)
    row_redundancy: np.ndarray | None = None
    observation_ids: np.ndarray | None = None
    """The request ids of the observations this result adjusted (ascending), when a strategy
    re-adjusted a subset of them (``engine.network.problem``); None: all."""

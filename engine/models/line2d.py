"""Straight line in the plane with errors in both coordinates (total least squares as a
Gauss–Helmert model; Horn 1.1(e), corrected).

Parameters: the Hessian normal form n·p = d with n = (cos φ, sin φ): φ (radians) and d. This
works for every direction, vertical lines included (φ = 0). Constraint per point: the signed
orthogonal distance g = cos φ·x + sin φ·y − d = 0, so the Gauss–Helmert estimate minimises
Σ (n·p_i − d)² / (nᵀ Σ_i n), the Mahalanobis distances of the points to the line, for any
(anisotropic, correlated) point covariance Σ_i.

Direct start: weighted TLS, the eigenvector of the smallest eigenvalue of the weighted centred
scatter M = Σ w_i (p_i − m)(p_i − m)ᵀ. Horn's closed form θ = ½·atan2(a, b) is the same; as
printed (Horn 1.1(e)) it is wrong twice: b must use *centred* sums and weighting multiplies
the moment sums by w_i, not the coordinates (which would weight by w_i²). The eigenvalues
are Horn's principal moments e1² ≤ e2² (Horn 1.1(e)); their ratio gives the form factor e1/e2
(0: collinear, 1: isotropic scatter without a direction)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..covariance import ObservationCovariance
from ..errors import DegenerateConfiguration
from ..result import EstimationResult, TestOptions
from .base import (
    GeometryBlock,
    PointModel,
    PointModelGeometry,
    fit_point_model,
    prepare_points,
)

# c/d of Horn 1.1 (the anisotropy (e2² − e1²)/(e2² + e1²) of the weighted scatter) below which
# the direction of the line is undetermined
ISOTROPY_RTOL = 1e-9


def wrap_angle(a: float) -> float:
    """a in (−π, π]."""
    w = float(np.arctan2(np.sin(a), np.cos(a)))
    return np.pi if w == -np.pi else w


def principal_moments(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                         np.ndarray]:
    """Weighted centroid m, eigenvalues (e1², e2², ascending) and eigenvectors (columns) of the
    weighted centred scatter Σ w_i (p_i − m)(p_i − m)ᵀ (Horn 1.1(e), corrected)."""
    w = np.asarray(weights, dtype=float)
    m = w @ points / w.sum()
    Q = points - m
    M = (Q * w[:, None]).T @ Q
    e, V = np.linalg.eigh(0.5 * (M + M.T))
    return m, np.clip(e, 0.0, None), V


def check_configuration(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray,
                                                                           np.ndarray,
                                                                           np.ndarray]:
    """The principal moments, after refusing coincident points and an isotropic scatter."""
    m, e, V = principal_moments(points, weights)
    size = 1.0 + float(np.max(np.abs(points)))
    if e.sum() / weights.sum() <= (1e-13 * size) ** 2:
        raise DegenerateConfiguration("all points coincide (fewer than 2 distinct points): no "
                                      "line is determined", path=("points",))
    anisotropy = (e[1] - e[0]) / (e[1] + e[0])
    if anisotropy <= ISOTROPY_RTOL:
        raise DegenerateConfiguration(
            "the scatter of the points is isotropic (form factor e1/e2 = 1: equal principal "
            "moments e1² = e2² of the weighted centred scatter), so the direction of the line "
            "is undetermined", path=("points",))
    return m, e, V


@dataclass(frozen=True)
class Line2dGeometry(PointModelGeometry):
    """A line's estimate: ``line`` (normal angle φ and distance d, with the normal, direction,
    principal moments and form factor), ``homogeneous`` (a, b, c) and ``centroid`` (offset
    and direction angle at the point nearest to the weighted centroid)."""

    model = "line2d"
    block_names = ("line", "homogeneous", "centroid")


class Line2D(PointModel):
    name = "line"
    geometry_type = Line2dGeometry
    representation = ("Hessian normal form n·p = d of the line: φ (radians) is the direction "
                      "of the unit normal n = (cos φ, sin φ), d the signed distance of the line "
                      "from the origin along n; order [phi, d]. The direct solution is taken "
                      "with d ≥ 0 and φ in (−π, π]; the estimate stays on that branch (φ "
                      "wrapped to (−π, π]; d may come out slightly negative for a line through "
                      "the origin)")
    point_dim = 2
    min_points = 2
    parameter_names = ("phi", "d")

    def initial(self, points: np.ndarray, weights: np.ndarray) -> np.ndarray:
        m, _e, V = check_configuration(points, weights)
        n = V[:, 0]
        d = float(n @ m)
        if d < 0:
            n, d = -n, -d
        return np.array([float(np.arctan2(n[1], n[0])), d])

    def constraint(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return (np.cos(x[0]) * Y[:, 0] + np.sin(x[0]) * Y[:, 1] - x[1])[:, None]

    def jacobian_x(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        c, s = np.cos(x[0]), np.sin(x[0])
        out = np.empty((len(Y), 1, 2))
        out[:, 0, 0] = -s * Y[:, 0] + c * Y[:, 1]
        out[:, 0, 1] = -1.0
        return out

    def jacobian_y(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        row = np.array([np.cos(x[0]), np.sin(x[0])])
        return np.tile(row, (len(Y), 1))[:, None, :]

    def geometry(self, x: np.ndarray, result: EstimationResult) -> list[GeometryBlock]:
        phi, d = wrap_angle(x[0]), float(x[1])
        c, s = np.cos(phi), np.sin(phi)
        n = np.array([c, s])
        t = np.array([s, -c])                     # direction: n is its left normal
        line = GeometryBlock(
            "line", [("angle", 1), ("distance", 1)], np.array([phi, d]), np.eye(2),
            "Hessian normal form n·p = d: angle φ of the unit normal n = (cos φ, sin φ) "
            "(radians) and signed distance d of the line from the origin; covariance order "
            "[φ, d]", extra={"normal": n, "direction": t})
        homogeneous = GeometryBlock(
            "homogeneous", [("vector", 3)], np.array([c, s, -d]),
            np.array([[-s, 0.0], [c, 0.0], [0.0, -1.0]]),
            "Euclidean-normalised homogeneous vector l = (a, b, c) = (cos φ, sin φ, −d) of the "
            "line a·x + b·y + c = 0 (a² + b² = 1); its 3×3 covariance has rank 2 with null "
            "space (a, b, 0); covariance order [a, b, c]")
        # centroid form: the point of the line with the smallest lateral uncertainty, where
        # offset and direction are uncorrelated (first order: the foot of the centroid of the
        # fitted points weighted by 1/σ² across the line)
        C = result.covariance_theoretical
        u = -C[0, 1] / C[0, 0] if C[0, 0] > 0 else 0.0   # position along t from the foot d·n
        x0 = d * n + u * t
        alpha = wrap_angle(phi - np.pi / 2)
        # offset q = d − n(φ)·x0 (along n, the left normal of t), direction α = φ − π/2
        centroid = GeometryBlock(
            "centroid", [("offset", 1), ("direction", 1)], np.array([0.0, alpha]),
            np.array([[u, 1.0], [1.0, 0.0]]),
            "centroid form: the line through the fixed reference point `point` (the point of "
            "the line nearest to the weighted centroid of the points, where offset and "
            "direction are uncorrelated) with direction vector `direction_vector` = "
            "(cos α, sin α); offset q of the line across itself at `point`, along the left "
            "normal (−sin α, cos α) = n (0 at the estimate), and direction angle α (radians); "
            "covariance order [q, α]. Usable as a line of /v1/fit/intersection2d: point, "
            "direction, sigma_offset = std of q, sigma_angle = std of α",
            extra={"point": x0, "direction_vector": t})
        return [line, homogeneous, centroid]


def fit_line2d(points, covariance: ObservationCovariance | None = None, *,
               sigma: float | None = None,
               start: Sequence[float] | None = None, options: TestOptions | None = None,
               parameters_of_interest: Sequence[str | int] | None = None,
               max_iterations: int = 100, tolerance: float = 1e-8,
               priors=None) -> EstimationResult:
    """Rigorous straight-line fit to 2-D points with (per point, possibly correlated)
    covariance; adds Horn's principal moments and form factor e1/e2 to ``geometry.line``.
    Degenerate input (fewer than 2 distinct points, isotropic scatter) is refused even when
    ``start`` is given."""
    P, cov, w = prepare_points(Line2D(), points, covariance, sigma)
    _m, e, _V = check_configuration(P, w)
    result = fit_point_model(Line2D(), P, cov, start=start, options=options,
                             parameters_of_interest=parameters_of_interest,
                             max_iterations=max_iterations, tolerance=tolerance,
                             priors=priors)
    result.values = np.array([wrap_angle(result.values[0]), result.values[1]])
    result.geometry["line"].extra.update({
        "form_factor": float(np.sqrt(e[0] / e[1])),
        "principal_moments": e,
        "form_factor_definition": (
            "Horn 1.1: e1/e2 with e1² ≤ e2² the eigenvalues of the weighted centred scatter "
            "Σ w_i (p_i − m)(p_i − m)ᵀ of the observed points (w_i = 1/mean coordinate "
            "variance, normalised to mean 1; all 1 for equal σ): 0 for collinear points, 1 for "
            "an isotropic scatter without a direction"),
    })
    return result

"""The point nearest to several uncertain lines in the plane (Horn 1.1(f) and 5.6,
corrected), as a Gauss–Helmert model with one observation group per line.

Every line is observed in centroid form: a fixed reference point x0_i (no uncertainty), the
direction angle α_i of its direction t(α) = (cos α, sin α), and the offset q_i of the line
across itself at x0_i along the left normal ν(α) = (−sin α, cos α) (0 if the line passes
through x0_i), with the 2×2 covariance of (q_i, α_i). Constraint per line (one per group):

    g_i = ν(α_i)·(X − x0_i) − q_i = 0,

so the variance of g_i is [−1, −s_i] Σ_i [−1, −s_i]ᵀ with s_i = t(α_i)·(X − x0_i) the
distance along the line from its reference point: a line's lateral uncertainty grows with the
distance from where it was measured. A homogeneous line (a, b, c) with a 3×3 covariance is
converted to this form at its point of smallest lateral uncertainty.

Direct start: the (weighted) least-squares point of Horn 1.1(f). As printed there the
solution has the sign of every ρ·sinθ term wrong; the corrected form is
x = (−Σc²·Σρs + Σsc·Σρc)/Δ, y = (−Σsc·Σρs + Σs²·Σρc)/Δ, Δ = Σs²Σc² − (Σsc)²
= Σ_{i<j} sin²(θ_i − θ_j); here it is solved as a 2×2 least-squares problem. Δ = 0 (all lines
parallel) is the degeneracy; near-parallel lines are refused by the condition number of the
mean of ν_i ν_iᵀ."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..covariance import ObservationCovariance
from ..errors import (
    DegenerateConfiguration,
    InvalidCovariance,
    InvalidInput,
    NotEnoughObservations,
)
from ..gauss_helmert import fit_gauss_helmert
from ..geometry import ModelGeometry
from ..groups import Groups
from ..manifolds import ParameterSpace
from ..priors import ParameterPrior, attach_prior, prior_group, prior_prediction, split_prior
from ..problem import _PointRows
from ..propagation.common import finite_array
from ..result import EstimationResult, TestOptions
from .base import GeometryBlock, present


@dataclass(frozen=True)
class Intersection2dGeometry(ModelGeometry):
    """An intersection point: ``point`` (with its error ellipse, the distances from the lines and
    the conditioning); ``start``: the start; ``observation_representation``: what the
    observations of a line are; ``reference_points``: each line's reference point."""

    model = "intersection2d"
    block_names = ("point",)
    start: np.ndarray
    observation_representation: str
    reference_points: np.ndarray

# λmax/λmin of the mean of ν νᵀ above which the lines count as parallel: for two lines
# crossing at γ it is cot²(γ/2), so 1e8 means γ < 2e-4 rad (0.011°)
PARALLEL_CONDITION = 1e8


@dataclass
class LineObservation:
    """One observed line: reference point, direction angle α (radians), observed offset q at
    the reference point (along ν(α) = (−sin α, cos α)) and the 2×2 covariance of (q, α)."""

    point: np.ndarray
    angle: float
    covariance: np.ndarray
    offset: float = 0.0


def _psd(C: np.ndarray, path: tuple, what: str) -> np.ndarray:
    if not np.all(np.isfinite(C)):
        raise InvalidInput(f"{what} contains a non-finite number", path=path)
    scale = max(float(np.max(np.abs(C))), 1e-300)
    if np.max(np.abs(C - C.T)) > 1e-9 * scale:
        raise InvalidCovariance(f"{what} is not symmetric", path=path)
    C = 0.5 * (C + C.T)
    w = np.linalg.eigvalsh(C)
    if w.min() < -1e-12 * max(w.max(), 1e-300):
        raise InvalidCovariance(f"{what} is not positive semi-definite (smallest eigenvalue "
                                f"{w.min():.3g})", path=path)
    return C


def line_from_point_direction(point, direction, *, covariance=None,
                              sigma_offset: float | None = None,
                              sigma_angle: float | None = None,
                              path: tuple = ()) -> LineObservation:
    """A line through ``point`` with ``direction`` (any length) and the uncertainty of its
    offset across itself at ``point`` (along the left normal of the direction) and of its
    direction angle: ``covariance`` 2×2 of [offset, angle], or ``sigma_offset`` and
    ``sigma_angle`` (radians; a missing one is 0: known exactly)."""
    p = finite_array(point, (*path, "point"), "point", (2,))
    t = finite_array(direction, (*path, "direction"), "direction", (2,))
    if not np.hypot(*t) > 0:
        raise InvalidInput("the direction of a line must not be the zero vector",
                           path=(*path, "direction"))
    if covariance is not None:
        if sigma_offset is not None or sigma_angle is not None:
            raise InvalidInput("give covariance or sigma_offset/sigma_angle, not both",
                               path=path)
        C = finite_array(covariance, (*path, "covariance"), "the covariance of a line given "
                         "by point and direction (offset, angle)", (2, 2))
        C = _psd(C, (*path, "covariance"), "the line's covariance")
    else:
        if sigma_offset is None and sigma_angle is None:
            raise InvalidInput("every line needs its uncertainty: sigma_offset and/or "
                               "sigma_angle, or a covariance", path=path)
        so = 0.0 if sigma_offset is None else float(sigma_offset)
        sa = 0.0 if sigma_angle is None else float(sigma_angle)
        for name, s in (("sigma_offset", so), ("sigma_angle", sa)):
            if not np.isfinite(s) or s < 0:
                raise InvalidCovariance(f"{name} must be a non-negative number, got {s}",
                                        path=(*path, name))
        C = np.diag([so * so, sa * sa])
    if not C[0, 0] + C[1, 1] > 0:
        raise InvalidCovariance("the line's covariance is zero: a line without uncertainty "
                                "cannot be adjusted", path=path)
    return LineObservation(p, float(np.arctan2(t[1], t[0])), C)


def homogeneous_jacobian(line: np.ndarray, point: np.ndarray) -> np.ndarray:
    """∂(q, α)/∂(a, b, c) for the line a x + b y + c = 0 at a point on it: q is the offset
    at ``point`` along the left normal ν of the direction t = (b, −a)/|(a, b)|, α the angle
    of t."""
    a, b, _c = line
    h2 = a * a + b * b
    h = np.sqrt(h2)
    return np.array([[-point[0] / h, -point[1] / h, -1.0 / h],
                     [-b / h2, a / h2, 0.0]])


def line_from_homogeneous(line, covariance, *, path: tuple = ()) -> LineObservation:
    """A homogeneous line l = (a, b, c), a x + b y + c = 0 (any scale), with the 3×3
    covariance of l (may be singular, e.g. rank 2 for a normalised l). Its direction is
    t = (b, −a)/|(a, b)| (so n = (a, b)/|(a, b)| is the left normal); it is converted to the
    centroid form at the point of the line with the smallest lateral uncertainty."""
    lv = finite_array(line, (*path, "homogeneous"), "homogeneous", (3,))
    a, b, c = lv
    h = float(np.hypot(a, b))
    if not h > 1e-12 * max(abs(c), 1e-300):
        raise DegenerateConfiguration("the homogeneous line has a = b = 0: it is the line at "
                                      "infinity, with no position in the plane",
                                      path=(*path, "homogeneous"))
    if covariance is None:
        raise InvalidInput("a homogeneous line needs its 3×3 covariance", path=path)
    C3 = finite_array(covariance, (*path, "covariance"), "the covariance of a homogeneous line "
                      "(a, b, c)", (3, 3))
    C3 = _psd(C3, (*path, "covariance"), "the line's covariance")
    n = np.array([a, b]) / h
    foot = -c / h * n
    J = homogeneous_jacobian(lv, foot)
    C = J @ C3 @ J.T
    t = np.array([n[1], -n[0]])
    if C[1, 1] > 0:                      # move to where offset and angle are uncorrelated
        u = -C[0, 1] / C[1, 1]
        foot = foot + u * t
        C = np.array([[C[0, 0] - C[0, 1] ** 2 / C[1, 1], 0.0], [0.0, C[1, 1]]])
    if not C[0, 0] + C[1, 1] > 0:
        raise InvalidCovariance("the line's covariance has no component that moves the line "
                                "(it is zero or only rescales l)", path=(*path, "covariance"))
    return LineObservation(foot, float(np.arctan2(t[1], t[0])), 0.5 * (C + C.T))


def _normal(alpha: np.ndarray) -> np.ndarray:
    return np.c_[-np.sin(alpha), np.cos(alpha)]


def parallel_check(lines: Sequence[LineObservation],
                   threshold: float = PARALLEL_CONDITION) -> dict:
    """Condition of the directions: eigenvalues of the mean of ν_i ν_iᵀ (Horn's Δ for unit
    weights is m²·λmin·λmax), the effective crossing angle 2·asin√λmin (the crossing angle for
    two lines) and the largest acute angle between any two lines. Raises
    ``DegenerateConfiguration`` when λmax/λmin exceeds ``threshold``."""
    alpha = np.array([ln.angle for ln in lines])
    V = _normal(alpha)
    M = V.T @ V / len(alpha)
    lam = np.linalg.eigvalsh(0.5 * (M + M.T))
    lam_min = max(float(lam[0]), 0.0)
    diff = np.abs(np.sin(alpha[:, None] - alpha[None, :]))
    spread = float(np.arcsin(np.clip(diff.max(), 0.0, 1.0)))
    info = {"condition_number": float(lam[1] / lam_min) if lam_min > 0 else None,
            "effective_crossing_angle": float(2 * np.arcsin(np.sqrt(min(lam_min, 0.5)))),
            "max_crossing_angle": spread}
    if lam_min <= lam[1] / threshold:
        cond = "∞" if lam_min == 0 else f"{lam[1] / lam_min:.3g}"
        raise DegenerateConfiguration(
            f"the lines are (nearly) parallel: the largest angle between any two of them is "
            f"{spread:.3g} rad ({np.degrees(spread):.3g}°), the condition number of their "
            f"normal directions is {cond} (limit {threshold:.3g}); the intersection point is "
            "undetermined (at or near infinity)", path=("lines",),
            max_crossing_angle=spread, condition_number=info["condition_number"])
    return info


def direct_solution(lines: Sequence[LineObservation]) -> np.ndarray:
    """Least-squares point of the lines (Horn 1.1(f), corrected), weighted in a second pass by
    the inverse lateral variance of each line at the first-pass point."""
    alpha = np.array([ln.angle for ln in lines])
    V = _normal(alpha)
    x0 = np.array([ln.point for ln in lines])
    rhs = np.einsum("ij,ij->i", V, x0) + np.array([ln.offset for ln in lines])
    X = np.linalg.lstsq(V, rhs, rcond=None)[0]
    var = lateral_variance(lines, X)
    pos = var > 0
    w = np.where(pos, 1.0 / np.where(pos, var, 1.0), 0.0)
    w[~pos] = w[pos].max() if pos.any() else 1.0
    sw = np.sqrt(w / w.max())
    return np.linalg.lstsq(V * sw[:, None], rhs * sw, rcond=None)[0]


def lateral_variance(lines: Sequence[LineObservation], X: np.ndarray) -> np.ndarray:
    """Variance of each line's position across itself at its point nearest to X."""
    out = []
    for ln in lines:
        t = np.array([np.cos(ln.angle), np.sin(ln.angle)])
        b = np.array([-1.0, -t @ (X - ln.point)])
        out.append(b @ ln.covariance @ b)
    return np.array(out)


class Intersection2D:
    """The Gauss–Helmert model: observations Y_i = (q_i, α_i), reference points fixed."""

    parameter_names = ("x", "y")
    representation = "the intersection point (x, y); order [x, y]"

    def __init__(self, points: np.ndarray) -> None:
        self.points = points

    def constraint(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return (np.einsum("ij,ij->i", _normal(Y[:, 1]), x - self.points) - Y[:, 0])[:, None]

    def jacobian_x(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return _normal(Y[:, 1])[:, None, :]

    def jacobian_y(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        T = np.c_[np.cos(Y[:, 1]), np.sin(Y[:, 1])]
        s = np.einsum("ij,ij->i", T, x - self.points)
        out = np.empty((len(Y), 1, 2))
        out[:, 0, 0] = -1.0
        out[:, 0, 1] = -s
        return out


def line_covariance(lines: Sequence[LineObservation]) -> ObservationCovariance:
    """The 2×2 blocks of the lines' [q, α], one group per line."""
    n = len(lines)
    return ObservationCovariance("blocks", 2 * n, blocks={2: np.array([ln.covariance
                                                                     for ln in lines])},
                                 groups=Groups.uniform(n, 2), allow_singular=True,
                                 path=("lines",))


def fit_intersection2d(lines: Sequence[LineObservation], *,
                       start: Sequence[float] | None = None,
                       options: TestOptions | None = None,
                       parameters_of_interest: Sequence[str | int] | None = None,
                       max_iterations: int = 100, tolerance: float = 1e-8,
                       parallel_condition: float = PARALLEL_CONDITION,
                       covariance: ObservationCovariance | None = None,
                       priors: ParameterPrior | None = None) -> EstimationResult:
    """Rigorous point nearest to the ``lines`` (each one observation group) with its 2×2
    covariance, the self-diagnosis per line, and ``geometry.point`` (with the standard error
    ellipse, the distances of the point from the observed lines and the conditioning of the
    directions). ``covariance``: that of the 2·I observations [q, α] per line instead of the
    lines' own (a strategy's rescaled one); ``priors``: a prior on x and/or y, one more group
    after the lines (``engine.priors``)."""
    lines = list(lines)
    if len(lines) < 2:
        raise NotEnoughObservations(f"an intersection needs at least 2 lines, got {len(lines)}",
                                    path=("lines",))
    conditioning = parallel_check(lines, parallel_condition)
    P = np.array([ln.point for ln in lines])
    Y = np.c_[[ln.offset for ln in lines], [ln.angle for ln in lines]]
    cov = line_covariance(lines) if covariance is None else covariance
    x0 = direct_solution(lines) if start is None else np.asarray(start, dtype=float)
    model = Intersection2D(P)
    result = fit_gauss_helmert(model.constraint, model.jacobian_x, model.jacobian_y, x0, Y,
                               covariance=cov, parameter_names=list(model.parameter_names),
                               parameters_of_interest=parameters_of_interest, options=options,
                               max_iterations=max_iterations, tolerance=tolerance,
                               priors=priors)
    X = result.values
    C = result.covariance_theoretical
    ev, evec = np.linalg.eigh(C)
    major = evec[:, 1]
    distances = np.einsum("ij,ij->i", _normal(Y[:, 1]), X - P) - Y[:, 0]
    block = GeometryBlock(
        "point", [("point", 2)], X.copy(), np.eye(2),
        "the intersection point (x, y); covariance order [x, y]",
        extra={"error_ellipse": {
                   "semi_axes": np.sqrt(np.clip(ev[::-1], 0, None)),
                   "angle": float(np.arctan2(major[1], major[0]) % np.pi),
                   "description": "standard (1σ) ellipse of the theoretical covariance: "
                                  "semi-axes (major, minor) and the angle of the major axis "
                                  "from the x axis (radians, in [0, π))"},
               "distances": distances,
               "distances_description": "signed distance of the point from each observed line "
                                        "(along its left normal ν = (−sin α, cos α)), in the "
                                        "order of the lines",
               "conditioning": conditioning})
    result.geometry = Intersection2dGeometry(
        blocks=present([block], result), parameter_representation=model.representation,
        start=np.asarray(x0, dtype=float),
        observation_representation=(
            "observations per line (one group each): offset q of the line at its reference "
            "point along the left normal ν = (−sin α, cos α) and direction angle α (radians); "
            "`fitted` and `residuals` list [q, α] per line"),
        reference_points=P)
    return result


class Intersection2DProblem(_PointRows):
    """The intersection as an ``engine.problem.Problem``: one group per line (its [q, α]), so
    that data snooping, robust estimation, priors, variance components and the Monte Carlo
    check of the dispatcher apply. Re-estimates start from the direct solution of the kept
    lines (or ``start``)."""

    def __init__(self, lines: Sequence[LineObservation], *,
                 start: Sequence[float] | None = None, options: TestOptions | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 max_iterations: int = 100, priors: ParameterPrior | None = None) -> None:
        self.lines = list(lines)
        n = len(self.lines)
        if n < 2:
            raise NotEnoughObservations(f"an intersection needs at least 2 lines, got {n}",
                                        path=("lines",))
        self.groups = Groups.uniform(n, 2)
        self.cov = line_covariance(self.lines)
        self.common = {"start": start, "options": options,
                       "parameters_of_interest": parameters_of_interest,
                       "max_iterations": max_iterations}
        attach_prior(self, priors, list(Intersection2D.parameter_names), options)

    def _estimate(self, cov, groups, obs):
        cov, groups, obs, prior = split_prior(self, cov, groups, obs)
        rows = range(len(self.lines)) if obs is None else obs[::2] // 2
        lines = [self.lines[int(i)] for i in rows]
        return self._remember(fit_intersection2d(lines, covariance=cov, priors=prior,
                                                 **self.common), len(lines), prior)

    def predict(self, result, g):
        """Line g (not used in ``result``) against the point: w = ν(α_g)·(x̂ − x0_g) − q_g,
        D(w) = b Σ_g bᵀ + ν Σ_x̂x̂ νᵀ with b = [−1, −s_g] (Förstner 6.5.1, first order)."""
        if g == prior_group(self):
            return prior_prediction(self.prior, self.prior_names, result)
        ln = self.lines[int(g)]
        model = Intersection2D(ln.point[None, :])
        Y = np.array([[ln.offset, ln.angle]])
        x = np.asarray(result.values, dtype=float)
        return self._point_test(result, g, ParameterSpace.euclidean_space(2), x,
                                model.constraint(x, Y)[0], model.jacobian_y(x, Y)[0],
                                model.jacobian_x(x, Y)[0])

    def _set_observations(self, values):
        V = values.reshape(-1, 2)
        self.lines = [LineObservation(ln.point, float(a), ln.covariance, float(q))
                      for ln, (q, a) in zip(self.lines, V, strict=True)]

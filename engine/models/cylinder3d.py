"""Circular cylinder through 3-D points, fitted geometrically (Gauss–Helmert).

The axis is a line in space with its minimal four degrees of freedom (Förstner's lecture notes,
ch. 34, Tab. 34.1: the Plücker line L = [d; Z × d] with direction d and moment Z × d, |d| = 1,
dᵀ(Z × d) = 0): here as the point Z of the axis closest to the origin and the unit direction d,
with the two gauge conditions |d| = 1 and Zᵀd = 0 kept by the parameter block ``AxisLine`` (a
tangent-space update as ``UnitVector``, Förstner's lecture notes, ch. 7.5, (7.78)–(7.88)).
Parameters (report coordinates): [Z, d, r] — seven components, five degrees of freedom; their
7×7 covariance has rank 5 (null space [d; 0; 0] and [0; d; 0]).

Constraint per point: g = |(p − Z) − ((p − Z)ᵀd) d| − r = 0, the orthogonal distance to the
surface, so the estimate minimises the Mahalanobis distances of the points to the cylinder for
any 3×3 point covariance; R = I − 5. Start: for a dense set of axis directions the points are
projected onto the plane across the axis and a circle is fitted algebraically (Kåsa, linear);
the direction with the least algebraic residual is refined locally (Eberly's cylinder search,
"Least Squares Fitting of Data by Linear or Quadratic Structures", §7).

Presentation: ``cylinder`` ([Z, d, r] themselves), ``axis`` (the axis point nearest to the
centroid of the fitted points, a fixed reference: well conditioned far from the origin) and
``plucker`` (L = [d; Z × d], rank-4 covariance, for the constructions of ch. 34);
``cylindricity`` is the variance factor test against the stated point precision."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..covariance import ObservationCovariance
from ..errors import DegenerateConfiguration, InvalidInput
from ..groups import Groups
from ..manifolds import Euclidean, ParameterSpace, UnitVector, skew, tangent_basis
from ..result import EstimationResult, TestOptions
from .base import GeometryBlock, PointModel, PointModelGeometry, fit_point_model, prepare_points
from .plane3d import COLLINEAR, positive_sign, surface_test
from .sphere3d import COPLANAR

SEARCH_DIRECTIONS = 600     # axis directions of the start search on the half sphere
REFINE_STEP = 1e-10         # local 3×3 refinement of the best direction down to this step
REFINE_ROUNDS = 400         # (radians; halved whenever the centre is best), at most this often


class AxisLine:
    """Parameter block of a line in space: ambient [Z, d] (the line's point closest to the
    origin, unit direction; Zᵀd = 0), four tangent corrections [δd, δZ] (both in the basis T
    of d⊥), reported as the six ambient components (covariance of rank 4)."""

    size = 6
    tangent_size = 4
    report_size = 6

    def normalise(self, x: np.ndarray) -> np.ndarray:
        d = UnitVector(3).normalise(x[3:])
        z = x[:3] - (x[:3] @ d) * d
        return np.r_[z, d]

    def plus(self, x: np.ndarray, delta: np.ndarray) -> np.ndarray:
        T = tangent_basis(x[3:])
        return self.normalise(np.r_[x[:3] + T @ delta[2:], x[3:] + T @ delta[:2]])

    def ambient_jacobian(self, x: np.ndarray) -> np.ndarray:
        """∂[Z, d]/∂δ at δ = 0: d moves by T δd, Z by T δZ − d (Zᵀ T δd) (so that Zᵀd stays 0)."""
        z, d = x[:3], x[3:]
        T = tangent_basis(d)
        J = np.zeros((6, 4))
        J[3:, :2] = T
        J[:3, 2:] = T
        J[:3, :2] = -np.outer(d, z @ T)
        return J

    def report_values(self, x: np.ndarray) -> np.ndarray:
        return x

    def report_jacobian(self, x: np.ndarray) -> np.ndarray:
        return self.ambient_jacobian(x)


def _radial(x: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """w = p − Z, the component u of w across the axis and its length ρ, per point."""
    w = Y - x[:3]
    u = w - np.outer(w @ x[3:6], x[3:6])
    return w, u, np.linalg.norm(u, axis=1)


@dataclass(frozen=True)
class Cylinder3dGeometry(PointModelGeometry):
    """A cylinder's estimate: ``cylinder`` (axis point Z closest to the origin, unit direction d,
    radius r), ``axis`` (the axis point nearest to the centroid of the data, d, r) and
    ``plucker`` ([d; Z × d]); ``cylindricity``: the cylindricity test
    (Ω ~ χ²(I − 5) against the stated point precision, RMS and largest
    distance, σ̂₀)."""

    model = "cylinder3d"
    block_names = ("cylinder", "axis", "plucker")

    cylindricity: dict | None = None


class Cylinder3D(PointModel):
    name = "cylinder"
    geometry_type = Cylinder3dGeometry
    representation = ("axis point Z closest to the origin (px, py, pz), unit axis direction "
                      "d (dx, dy, dz; Zᵀd = 0) and radius r; the 7×7 covariance has rank 5")
    point_dim = 3
    min_points = 5
    parameter_names = ("px", "py", "pz", "dx", "dy", "dz", "r")

    def space(self) -> ParameterSpace:
        return ParameterSpace([AxisLine(), Euclidean(1)])

    def initial(self, points: np.ndarray, weights: np.ndarray) -> np.ndarray:
        return direct_cylinder(points, weights)

    def constraint(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return (_radial(x, Y)[2] - x[6])[:, None]

    def jacobian_x(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        w, u, rho = _radial(x, Y)
        e = u / np.where(rho > 0, rho, 1.0)[:, None]
        # ∂ρ/∂d = −(wᵀd) eᵀ (along d⊥, the only directions the update takes)
        return np.c_[-e, -(w @ x[3:6])[:, None] * e, -np.ones(len(Y))][:, None, :]

    def jacobian_y(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        _, u, rho = _radial(x, Y)
        return (u / np.where(rho > 0, rho, 1.0)[:, None])[:, None, :]

    def geometry(self, x: np.ndarray, result: EstimationResult) -> list[GeometryBlock]:
        z, d, r = x[:3], x[3:6], float(x[6])
        cylinder = GeometryBlock(
            "cylinder", [("point", 3), ("direction", 3), ("radius", 1)], x.copy(), np.eye(7),
            "axis point closest to the origin Z, unit axis direction d (Zᵀd = 0) and radius "
            "r; covariance order [px, py, pz, dx, dy, dz, r], rank 5")
        m = result.fitted.reshape(-1, 3).mean(axis=0)
        s = float((m - z) @ d)
        J = np.zeros((7, 7))
        J[:3, :3] = np.eye(3) - np.outer(d, d)        # q = Z + ((m − Z)ᵀd) d
        J[:3, 3:6] = s * np.eye(3) + np.outer(d, m - z)
        J[3:, 3:] = np.eye(4)
        axis = GeometryBlock(
            "axis", [("point", 3), ("direction", 3), ("radius", 1)],
            np.r_[z + s * d, d, r], J,
            "the axis point nearest to the centroid of the fitted points (a fixed reference "
            "without uncertainty), the unit axis direction and the radius; covariance order "
            "[x, y, z, dx, dy, dz, r], rank 5 (null space [d; 0; 0] and [0; d; 0])",
            extra={"reference": m})
        P = np.zeros((6, 7))
        P[:3, 3:6] = np.eye(3)
        P[3:, :3] = -skew(d)                           # ∂(Z × d)/∂Z = −S(d)
        P[3:, 3:6] = skew(z)                           # ∂(Z × d)/∂d = S(Z)
        plucker = GeometryBlock(
            "plucker", [("direction", 3), ("moment", 3)], np.r_[d, np.cross(z, d)], P,
            "Plücker coordinates of the axis L = [d; Z × d] (Förstner's lecture notes, ch. 34,"
            " Tab. 34.1: direction and moment), |d| = 1; covariance order "
            "[L1, …, L6], rank 4")
        return [cylinder, axis, plucker]


def _circle_residuals(P: np.ndarray, w: np.ndarray, dirs: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """For each direction (D×3): the weighted algebraic (Kåsa) circle of the points projected
    across it, [c1, c2, k] (|s|² = 2 cᵀs + k, r² = k + |c|²), and its residual sum of
    squares."""
    D = len(dirs)
    T = _across(dirs)                                           # D×3×2
    S = np.einsum("ni,dij->dnj", P, T)                          # D×N×2
    A = np.concatenate([2 * S, np.ones((D, len(P), 1))], axis=2)
    b = (S ** 2).sum(axis=2)
    Aw = A * w[None, :, None]
    N = np.einsum("dni,dnj->dij", Aw, A) + 1e-12 * np.eye(3)
    sol = np.linalg.solve(N, np.einsum("dni,dn->di", Aw, b)[..., None])[..., 0]
    res = b - np.einsum("dni,di->dn", A, sol)
    return sol, (w * res ** 2).sum(axis=1)


def _across(dirs: np.ndarray) -> np.ndarray:
    """An orthonormal basis (D×3×2) of the plane across each unit direction (D×3)."""
    helper = np.zeros_like(dirs)
    helper[np.arange(len(dirs)), np.argmin(np.abs(dirs), axis=1)] = 1.0
    e1 = np.cross(dirs, helper)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    return np.stack([e1, np.cross(dirs, e1)], axis=2)


def _hemisphere(n: int) -> np.ndarray:
    """n nearly uniform unit vectors with z ≥ 0 (a Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z = k / n
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    s = np.sqrt(1.0 - z ** 2)
    return np.c_[s * np.cos(phi), s * np.sin(phi), z]


def _scatter(P: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted centroid, singular values and axes of the centred points;
    ``DegenerateConfiguration`` for coincident, collinear or coplanar points."""
    m = w @ P / w.sum()
    _, s, Vt = np.linalg.svd(np.sqrt(w)[:, None] * (P - m), full_matrices=False)
    if not s[0] > 0:
        raise DegenerateConfiguration("all points coincide: no cylinder is determined",
                                      path=("points",))
    if len(s) < 2 or s[1] <= COLLINEAR * s[0]:
        raise DegenerateConfiguration(
            "the points are collinear: no cylinder is determined (fit a line instead)",
            path=("points",))
    if len(s) < 3 or s[2] <= COPLANAR * s[0]:
        raise DegenerateConfiguration(
            "the points are coplanar (plane through "
            f"{np.round(m, 6).tolist()} with normal {np.round(Vt[-1], 6).tolist()}): the "
            "cylinder is undetermined (a plane is a cylinder of infinite radius, and points "
            "on one circle do not fix the axis direction to first order); fit a plane or a "
            "circle instead", path=("points",))
    return m, s, Vt


def direct_cylinder(points: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Direct cylinder [Z, d, r] (search over axis directions with an algebraic circle across
    each); raises ``DegenerateConfiguration`` for coincident, collinear or coplanar points."""
    P = np.asarray(points, dtype=float)
    w = np.ones(len(P)) if weights is None else np.asarray(weights, dtype=float)
    m, s, Vt = _scatter(P, w)
    scale = s[0] / np.sqrt(w.sum())
    Q = (P - m) / scale
    dirs = np.r_[_hemisphere(SEARCH_DIRECTIONS), Vt]
    _, cost = _circle_residuals(Q, w, dirs)
    best = dirs[int(np.argmin(cost))]
    step = np.pi / np.sqrt(SEARCH_DIRECTIONS)
    grid = np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)], dtype=float)
    for _ in range(REFINE_ROUNDS):       # to the algebraic minimum, whatever the path
        if step < REFINE_STEP:
            break
        cand = best + step * grid @ _across(best[None, :])[0].T
        cand /= np.linalg.norm(cand, axis=1)[:, None]
        _, c = _circle_residuals(Q, w, cand)
        k = int(np.argmin(c))
        if k == 4:
            step /= 2
        best = cand[k]
    sol, _ = _circle_residuals(Q, w, best[None, :])
    c, k = sol[0, :2], sol[0, 2]
    r2 = k + c @ c
    if not r2 > 0 or not np.isfinite(r2):
        raise DegenerateConfiguration("no real cylinder fits these points", path=("points",))
    d = positive_sign(best)
    point = m + scale * (_across(best[None, :])[0] @ c)
    z = point - (point @ d) * d
    return np.r_[z, d, scale * np.sqrt(r2)]


def cylindricity(result: EstimationResult, points: np.ndarray,
                 covariance: ObservationCovariance, alpha: float) -> dict:
    """Ω ~ χ²_R (R = I − 5) with the radial distances ρ_i − r of the observed points and their
    standard deviations across the surface √(eᵢᵀΣ_i eᵢ) (e_i: the unit radial direction)."""
    x = result.values
    _, u, rho = _radial(x, points)
    e = u / np.where(rho > 0, rho, 1.0)[:, None]
    S = covariance.group_blocks(Groups.uniform(len(points), 3))[3]
    sig = np.sqrt(np.einsum("ia,iab,ib->i", e, S, e))
    return surface_test(result.variance_factor.omega, result.variance_factor.redundancy,
                        rho - x[6], sig, alpha, "a cylinder")


def fit_cylinder3d(points, covariance: ObservationCovariance | None = None, *,
                   start: Sequence[float] | None = None, options: TestOptions | None = None,
                   parameters_of_interest: Sequence[str | int] | None = None,
                   max_iterations: int = 100, tolerance: float = 1e-8,
                   priors=None) -> EstimationResult:
    """ML cylinder through ``points`` (I×3, I ≥ 5) with their covariance; ``start`` is
    [px, py, pz, dx, dy, dz, r] (normalised onto |d| = 1, Zᵀd = 0). The result adds
    ``geometry.cylindricity``."""
    model = Cylinder3D()
    P, cov, w = prepare_points(model, points, covariance)
    if start is None:
        start = direct_cylinder(P, w)
    else:
        _scatter(P, w)                      # the degeneracies, also with a start
        start = np.asarray(start, dtype=float)
        if start.shape != (7,) or not np.all(np.isfinite(start)) or not np.any(start[3:6]):
            raise InvalidInput("a cylinder start is [px, py, pz, dx, dy, dz, r] with a "
                               "non-zero direction", path=("start",))
    result = fit_point_model(model, P, cov, start=start, options=options,
                             parameters_of_interest=parameters_of_interest,
                             max_iterations=max_iterations, tolerance=tolerance,
                             priors=priors)
    alpha = (options or TestOptions()).alpha_variance_factor
    result.geometry = replace(result.geometry,
                              cylindricity=cylindricity(result, P, cov, alpha))
    return result

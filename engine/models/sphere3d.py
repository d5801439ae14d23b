"""Sphere through 3-D points, fitted geometrically (the 3-D analogue of ``circle2d``).

Constraint per point: g = |p − c| − r = 0 (the orthogonal distance), so the Gauss–Helmert
estimate minimises the Mahalanobis distances of the points to the sphere for any (also
anisotropic, correlated) 3×3 point covariance; R = I − 4. Start: the weighted algebraic (Kåsa)
solution |q|² = 2 a·q + k in centred, scaled coordinates q (linear in a, k; r² = k + |a|²).

Presentation: ``sphere`` (centre and radius) and ``cap``, the sphere near the data — at the
sphere point T0 nearest to the centroid of the fitted points: offset along the inward normal,
two tilts of the normal and the curvature. On a small cap centre and radius are almost
perfectly correlated; the cap quantities are not (as the circle segment of Förstner ch. 33).
``sphericity`` is the variance factor test against the stated point precision (Ω ~ χ²_R, one
sided) with the RMS radial distance."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..covariance import ObservationCovariance
from ..errors import DegenerateConfiguration, InvalidInput
from ..groups import Groups
from ..manifolds import tangent_basis
from ..result import EstimationResult, TestOptions
from .base import (
    GeometryBlock,
    PointModel,
    PointModelGeometry,
    fit_point_model,
    prepare_points,
)
from .plane3d import COLLINEAR, positive_sign, surface_test

COPLANAR = 1e-9            # σ₃/σ₁ of the weighted centred points below this: coplanar


@dataclass(frozen=True)
class Sphere3dGeometry(PointModelGeometry):
    """A sphere's estimate: ``sphere`` (centre, radius) and ``cap`` (offset, tilts, curvature at
    the sphere point nearest to the data); ``sphericity``: the sphericity test
    (Ω ~ χ²(I − 4) against the stated point precision, RMS and largest
    distance, σ̂₀)."""

    model = "sphere3d"
    block_names = ("sphere", "cap")

    sphericity: dict | None = None


class Sphere3D(PointModel):
    name = "sphere"
    geometry_type = Sphere3dGeometry
    representation = "centre (cx, cy, cz) and radius r"
    point_dim = 3
    min_points = 4
    parameter_names = ("cx", "cy", "cz", "r")

    def initial(self, points: np.ndarray, weights: np.ndarray) -> np.ndarray:
        return direct_sphere(points, weights)

    def _unit(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        u = Y - x[:3]
        rho = np.linalg.norm(u, axis=1)
        return u / np.where(rho > 0, rho, 1.0)[:, None]

    def constraint(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return (np.linalg.norm(Y - x[:3], axis=1) - x[3])[:, None]

    def jacobian_x(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        out = np.empty((len(Y), 1, 4))
        np.negative(self._unit(x, Y), out=out[:, 0, :3])
        out[:, 0, 3] = -1.0
        return out

    def jacobian_y(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return self._unit(x, Y)[:, None, :]

    def geometry(self, x: np.ndarray, result: EstimationResult) -> list[GeometryBlock]:
        c, r = x[:3], float(x[3])
        sphere = GeometryBlock(
            "sphere", [("center", 3), ("radius", 1)], x.copy(), np.eye(4),
            "centre (x, y, z) and radius r of the sphere; covariance order [cx, cy, cz, r]")
        # cap at the sphere point T0 nearest to the centroid of the fitted points
        ref = result.fitted.reshape(-1, 3).mean(axis=0)
        u = ref - c
        rho = float(np.linalg.norm(u))
        e = u / rho if rho > 0 else np.array([1.0, 0.0, 0.0])   # full sphere: any direction
        t0 = c + r * e
        n0 = -e                                          # inward unit normal at T0
        # tilt axes: principal axes of the covariance of the tilt of the normal
        T = tangent_basis(e)
        St = T.T @ result.covariance_theoretical[:3, :3] @ T / r ** 2
        _, U = np.linalg.eigh(St)
        a1 = positive_sign(T @ U[:, 0])
        a2 = np.cross(n0, a1)
        J = np.zeros((4, 4))
        J[0] = np.r_[-e, -1.0]                     # offset along n0 at T0: n0·(T − T0)
        J[1, :3] = a1 / r                          # tilt of the normal at T towards a1
        J[2, :3] = a2 / r
        J[3, 3] = -1.0 / r ** 2                    # κ = 1/r
        cap = GeometryBlock(
            "cap", [("offset", 1), ("phi", 1), ("psi", 1), ("curvature", 1)],
            np.array([0.0, 0.0, 0.0, 1.0 / r]), J,
            "sphere cap at the tangent point T0 (the sphere point nearest to the centroid of "
            "the fitted points, a fixed reference without uncertainty) with inward unit normal "
            "n0 = (centre − T0)/r and in-plane axes a1, a2 ([a1, a2, n0] right-handed, a1 the "
            "best determined tilt direction). offset: displacement of the sphere along n0 at "
            "T0 (0 at the estimate); phi, psi: tilt of the inward normal of the sphere point "
            "in the direction of T0 from the centre towards a1 and a2 (radians); curvature "
            "κ = 1/r. Covariance order [offset, phi, psi, curvature]",
            extra={"tangent_point": t0, "normal": n0, "a1": a1, "a2": a2})
        return [sphere, cap]


def direct_sphere(points: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted algebraic (Kåsa) sphere [cx, cy, cz, r]; raises ``DegenerateConfiguration``
    for coincident, collinear or coplanar points."""
    P = np.asarray(points, dtype=float)
    w = np.ones(len(P)) if weights is None else np.asarray(weights, dtype=float)
    m = w @ P / w.sum()
    _, s, Vt = np.linalg.svd(np.sqrt(w)[:, None] * (P - m), full_matrices=False)
    if not s[0] > 0:
        raise DegenerateConfiguration("all points coincide: no sphere is determined",
                                      path=("points",))
    if len(s) < 2 or s[1] <= COLLINEAR * s[0]:
        raise DegenerateConfiguration(
            "the points are collinear: no sphere is determined (fit a line instead)",
            path=("points",))
    if len(s) < 3 or s[2] <= COPLANAR * s[0]:
        raise DegenerateConfiguration(
            "the points are coplanar (plane through "
            f"{np.round(m, 6).tolist()} with normal {np.round(Vt[-1], 6).tolist()}): the "
            "sphere is undetermined — points on a circle lie on infinitely many spheres, "
            "others on none; fit a circle or a plane instead", path=("points",))
    scale = s[0] / np.sqrt(w.sum())
    q = (P - m) / scale
    sw = np.sqrt(w)
    A = np.c_[2 * q, np.ones(len(q))] * sw[:, None]
    b = (q ** 2).sum(axis=1) * sw
    sa = np.linalg.svd(A, compute_uv=False)
    if sa[-1] <= 1e-9 * sa[0]:
        raise DegenerateConfiguration("the points do not determine a sphere (the algebraic "
                                      "system is singular)", path=("points",))
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    r2 = sol[3] + sol[:3] @ sol[:3]
    if not r2 > 0:
        raise DegenerateConfiguration("no real sphere fits these points", path=("points",))
    return np.r_[m + scale * sol[:3], scale * np.sqrt(r2)]


def sphericity(result: EstimationResult, points: np.ndarray, covariance: ObservationCovariance,
               alpha: float) -> dict:
    """Ω ~ χ²_R (R = I − 4) with the radial distances |p_i − c| − r of the observed points and
    their standard deviations along the radius √(eᵢᵀΣ_i eᵢ)."""
    c, r = result.values[:3], result.values[3]
    u = points - c
    rho = np.linalg.norm(u, axis=1)
    e = u / np.where(rho > 0, rho, 1.0)[:, None]
    S = covariance.group_blocks(Groups.uniform(len(points), 3))[3]
    sig = np.sqrt(np.einsum("ia,iab,ib->i", e, S, e))
    return surface_test(result.variance_factor.omega, result.variance_factor.redundancy,
                        rho - r, sig, alpha, "a sphere")


def fit_sphere3d(points, covariance: ObservationCovariance | None = None, *,
                 sigma: float | None = None,
                 start: Sequence[float] | None = None, options: TestOptions | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 max_iterations: int = 100, tolerance: float = 1e-8,
                 priors=None) -> EstimationResult:
    """ML sphere through ``points`` (I×3, I ≥ 4) with their covariance; ``start`` is
    [cx, cy, cz, r]. The result adds ``geometry.sphericity``."""
    P, cov, w = prepare_points(Sphere3D(), points, covariance, sigma)
    direct = direct_sphere(P, w)    # degeneracies, also with start
    if start is not None:
        start = np.asarray(start, dtype=float)
        if start.shape != (4,) or not np.all(np.isfinite(start)):
            raise InvalidInput("a sphere start is [cx, cy, cz, r]", path=("start",))
    result = fit_point_model(Sphere3D(), P, cov, start=direct if start is None else start,
                             options=options, parameters_of_interest=parameters_of_interest,
                             max_iterations=max_iterations, tolerance=tolerance,
                             priors=priors)
    alpha = (options or TestOptions()).alpha_variance_factor
    result.geometry = replace(result.geometry, sphericity=sphericity(result, P, cov, alpha))
    return result

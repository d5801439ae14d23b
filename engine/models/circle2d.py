"""Circle in the plane, fitted geometrically (Förstner ch. 33, corrected).

Constraint per point: g = |p − c| − r = 0 (the orthogonal distance; equivalent to (33.2) but
well scaled), so the Gauss–Helmert estimate minimises the Mahalanobis distances of the points
to the circle for any (also anisotropic, correlated) point covariance. Start: the weighted
algebraic (Kåsa) solution in centred, scaled coordinates. The result is presented as centre and
radius, and as a circle segment (tangent point, direction, curvature) whose covariance stays
well conditioned on short arcs, where centre and radius are almost perfectly correlated."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DegenerateConfiguration
from ..observation_block import ConstraintKernel
from .base import GeometryBlock, PointModel, PointModelGeometry


@dataclass(frozen=True)
class Circle2dGeometry(PointModelGeometry):
    """A circle's estimate: ``circle`` (centre, radius) and ``segment`` (offset, direction,
    curvature at the tangent point nearest to the data)."""

    model = "circle2d"
    block_names = ("circle", "segment")


class Circle2D(PointModel):
    name = "circle"
    geometry_type = Circle2dGeometry
    representation = "centre (cx, cy) and radius r"
    point_dim = 2
    min_points = 3
    parameter_names = ("cx", "cy", "r")

    def initial(self, points: np.ndarray, weights: np.ndarray) -> np.ndarray:
        m = weights @ points / weights.sum()
        scale = np.sqrt(weights @ ((points - m) ** 2).sum(axis=1) / weights.sum())
        if not scale > 0:
            raise DegenerateConfiguration("all points coincide: no circle is determined",
                                          path=("points",))
        q = (points - m) / scale
        A = np.column_stack([2 * q, np.ones(len(q))]) * np.sqrt(weights)[:, None]
        b = (q ** 2).sum(axis=1) * np.sqrt(weights)
        (a, bb, c), _, _, s = np.linalg.lstsq(A, b, rcond=None)   # s: A's singular values
        if not s[-1] > 1e-9 * s[0]:
            raise DegenerateConfiguration(
                "the points are collinear: the best 'circle' through them is a straight line "
                "(infinite radius); fit a line instead", path=("points",))
        r2 = c + a * a + bb * bb
        if not r2 > 0:
            raise DegenerateConfiguration("no real circle fits these points", path=("points",))
        return np.array([m[0] + scale * a, m[1] + scale * bb, scale * np.sqrt(r2)])

    def __init__(self) -> None:
        self._cache: tuple = (None, None)

    def _radial(self, x: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ρ = |p − c| per point and the unit vectors (p − c)/ρ ((1, 0)·0 at ρ = 0), cached for
        the calls of one linearisation at the same (x, Y)."""
        key = (x.tobytes(), Y.tobytes())
        cached_key, value = self._cache
        if cached_key != key:
            d = Y - x[:2]
            rho = np.sqrt(np.einsum("ij,ij->i", d, d))
            unit = d / np.where(rho == 0, 1.0, rho)[:, None]
            rho.flags.writeable = unit.flags.writeable = False    # shared by the callers
            value = (rho, unit)
            self._cache = (key, value)
        return value

    def constraint(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return (self._radial(x, Y)[0] - x[2])[:, None]

    def kernel(self) -> ConstraintKernel:
        from .circle2d_kernels import radial_second, radial_values  # lazily: numba loads

        return ConstraintKernel(radial_values, radial_second)

    def _unit(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return self._radial(x, Y)[1]

    def jacobian_x(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        out = np.empty((len(Y), 1, 3))
        np.negative(self._unit(x, Y), out=out[:, 0, :2])
        out[:, 0, 2] = -1.0
        return out

    def jacobian_y(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return self._unit(x, Y)[:, None, :]

    def geometry(self, x: np.ndarray, result) -> list[GeometryBlock]:
        c, r = x[:2], x[2]
        circle = GeometryBlock(
            "circle", [("center", 2), ("radius", 1)], x.copy(), np.eye(3),
            "centre (x, y) and radius r of the circle; covariance order [cx, cy, r]")
        # segment at the circle point T0 nearest to the centroid of the fitted points
        fitted = result.fitted.reshape(-1, 2)
        ref = fitted.mean(axis=0)
        u = ref - c
        rho = float(np.hypot(*u))
        if rho == 0:            # centroid at the centre (full circle): any direction will do
            u, rho = np.array([r, 0.0]), float(r)
        e = u / rho
        e_perp = np.array([-e[1], e[0]])
        t0 = c + r * e
        n0 = -e                                   # unit normal at T0, towards the centre
        tangent = np.array([n0[1], -n0[0]])       # centre on the left of the direction
        phi = float(np.arctan2(tangent[1], tangent[0]))
        J = np.array([[-e[0], -e[1], -1.0],               # q = n0·(T(θ) − T0)
                      [-e_perp[0] / rho, -e_perp[1] / rho, 0.0],   # φ of the tangent at T(θ)
                      [0.0, 0.0, -1.0 / r ** 2]])            # κ = 1/r
        segment = GeometryBlock(
            "segment", [("offset", 1), ("direction", 1), ("curvature", 1)],
            np.array([0.0, phi, 1.0 / r]), J,
            "circle segment at the tangent point (x_t, y_t) — the circle point nearest to the "
            "centroid of the fitted points, a fixed reference without uncertainty: offset q of "
            "the circle along the normal n = (centre − tangent point)/r (0 at the estimate), "
            "direction φ of the tangent (radians, centre on its left), curvature κ = 1/r; "
            "covariance order [q, φ, κ] (Förstner ch. 33, corrected)",
            extra={"tangent_point": t0, "normal": n0})
        return [circle, segment]

"""The permutation-invariant test whether four points lie on one circle (Förstner ch. 22).

With zᵢ = xᵢ + j yᵢ (22.1) the cross ratio c = [(z₁ − z₄)/(z₂ − z₄)] / [(z₁ − z₃)/(z₂ − z₃)]
(22.2) is real iff the points are co-circular or collinear, so t = Im(c) = 0 (22.3). c is
holomorphic in each zᵢ, hence ∂t/∂xᵢ = Im(∂c/∂zᵢ) and ∂t/∂yᵢ = Re(∂c/∂zᵢ) (the gradient of t,
not of c as (22.8) is labelled; (22.8) also lacks a factor ¼). σ_t² = JΣJᵀ and
T = t/σ_t ~ N(0, 1) under H0 (22.4). |T| is the same for all 24 orders of the points when
each point's covariance is isotropic (σᵢ² I): a reordering maps c to 1/c or 1 − c (or their
compositions), and Im(1/c) = −Im(c)/|c|², |∂(1/c)/∂zᵢ| = |∂c/∂zᵢ|/|c|². With anisotropic or
correlated covariances the invariance holds only to first order near co-circularity (the
notes claim it for random points, which is true for isotropic covariances only)."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import stats

from engine.errors import DegenerateConfiguration, InvalidInput, Path

from .common import PointCovariance, Propagation, finite_array

COINCIDENCE = 1e-12    # relative distance below which two points are taken as coincident
COLLINEAR = 1e-9       # relative smallest singular value below which points are collinear

TEXT = ("value: t = Im(c) of the cross ratio c = [(z1 − z4)/(z2 − z4)] / [(z1 − z3)/(z2 − "
        "z3)], zᵢ = xᵢ + j·yᵢ (Förstner (22.2)); t = 0 iff the four points are co-circular or "
        "collinear. covariance [[σ_t²]] first order. jacobian: ∂t/∂(x1, y1, x2, y2, x3, y3, "
        "x4, y4) (point-major). test: T = t/σ_t ~ N(0, 1) under co-circularity (Förstner (22.4)), "
        "two-sided; |T| does not depend on the order of the points when each point's covariance "
        "is isotropic (with anisotropic covariances only near co-circularity).")


def cross_ratio_gradient(z: np.ndarray) -> tuple[complex, np.ndarray]:
    """c and ∂c/∂zᵢ (holomorphic derivatives) for four complex points."""
    z1, z2, z3, z4 = z
    c = (z1 - z4) * (z2 - z3) / ((z2 - z4) * (z1 - z3))
    dc = c * np.array([1 / (z1 - z4) - 1 / (z1 - z3), 1 / (z2 - z3) - 1 / (z2 - z4),
                       -1 / (z2 - z3) + 1 / (z1 - z3), -1 / (z1 - z4) + 1 / (z2 - z4)])
    return complex(c), dc


def circularity_test(points: Any, covariance: PointCovariance, *, alpha: float = 0.001,
                     path: Path = ("points",)) -> Propagation:
    """t, σ_t, the test statistic T, its two-sided p-value and the decision at ``alpha``."""
    P = finite_array(points, path, "points", (4, 2))
    if not 0.0 < alpha < 1.0:
        raise InvalidInput(f"alpha must lie in (0, 1), got {alpha}", path=("alpha",))
    scale = float(np.max(np.linalg.norm(P - P.mean(axis=0), axis=1)))
    for i in range(4):
        for j in range(i + 1, 4):
            if np.linalg.norm(P[i] - P[j]) <= COINCIDENCE * max(scale, 1e-300):
                raise DegenerateConfiguration(f"points {i} and {j} coincide: the cross ratio "
                                              "is undefined", path=(*path, j))
    z = P[:, 0] + 1j * P[:, 1]
    c, dc = cross_ratio_gradient(z)
    J = np.empty(8)
    J[0::2], J[1::2] = dc.imag, dc.real
    var = covariance.quadratic(J)
    if not var > 0.0:
        raise DegenerateConfiguration("σ_t = 0: the covariance of the points leaves t "
                                      "without uncertainty, so the test is undefined",
                                      path=("covariance",))
    t, sigma_t = c.imag, float(np.sqrt(var))
    T = t / sigma_t
    p_value = float(2.0 * stats.norm.sf(abs(T)))
    s = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    collinearity = float(s[1] / s[0])
    critical = float(stats.norm.isf(alpha / 2.0))
    rejected = bool(p_value < alpha)
    return Propagation(t, np.array([[var]]), J[None, :], TEXT, extras={
        "cross_ratio": {"re": c.real, "im": c.imag},
        "test": {"statistic": T, "distribution": "N(0, 1)", "p_value": p_value,
                 "alpha": alpha, "critical_value": critical, "rejected": rejected,
                 "decision": "not co-circular (H0 rejected)" if rejected else
                 "co-circular (H0 not rejected)"},
        "collinear": bool(collinearity < COLLINEAR),
        "collinearity": collinearity,
        "note": "collinear points also give t = 0 (a line is a circle through infinity); "
                "`collinearity` is the ratio of the singular values of the centred points "
                "(0 for collinear points)"})

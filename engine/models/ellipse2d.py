"""Ellipse in the plane, fitted geometrically (maximum likelihood), with its uncertainty in the
representations of Förstner ch. 23 (corrected) and the conic-to-geometry
conversion of Horn 3.5 (corrected).

Parameters x = (cx, cy, ρ, e1, e2): the centre c and the symmetric "radius matrix"

    T = [[ρ + e1, e2], [e2, ρ − e1]],   ellipse = {c + T u : |u| = 1},

i.e. T = R(θ) diag(a, b) R(θ)ᵀ with ρ = (a + b)/2 and (e1, e2) = ((a − b)/2)(cos 2θ, sin 2θ).
This parametrisation is regular everywhere, also for circles (e = 0) where θ is undefined; the
centroid form (cx, cy, a, b, θ) is derived from it by propagation.

Constraint per point p (w = T⁻¹(p − c), u = T⁻¹ w):

    g = |w| (|w| − 1) / |u|   = 0,

the "radial" implicit form |w| − 1 scaled by the inverse norm of its gradient, so that at the
ellipse ∂g/∂p is the unit normal and the constraint residuals are (first-order) signed
orthogonal distances; for a circle g = |p − c| − r exactly. The Gauss–Helmert estimate is the
maximum-likelihood estimate (Mahalanobis distances of the points to the curve) for any point
covariance.

Start: the Halíř–Flusser direct least-squares ellipse (4AC − B² = 1) on conditioned (centred,
scaled) points, converted by Horn 3.5 with its corrections. Degenerate data are answered with a
named ``DegenerateConfiguration``: coincident or collinear points, points whose best conic is a
hyperbola or parabola (decided by a maximum-likelihood fit of a general conic), and "ellipses"
whose minor axis is not resolved from the scatter of the points (nearly collinear points)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import linalg, special, stats

from ..covariance import ObservationCovariance
from ..errors import (
    DegenerateConfiguration,
    InvalidInput,
    NonFiniteResult,
    NotConverged,
    RankDeficient,
    SingularConstraints,
)
from ..gauss_helmert import fit_gauss_helmert
from ..groups import Groups
from ..manifolds import Euclidean, ParameterSpace, UnitVector
from ..observation_block import ConstraintKernel
from ..result import EstimationResult, TestOptions
from .base import (
    GeometryBlock,
    PointModel,
    PointModelGeometry,
    fit_point_model,
    prepare_points,
)

I_MAT = np.eye(2)
I_MAT.flags.writeable = False
P_MAT = np.array([[1.0, 0.0], [0.0, -1.0]])
Q_MAT = np.array([[0.0, 1.0], [1.0, 0.0]])
ANGLE_STD_CAP = np.pi / np.sqrt(12.0)      # std of an angle uniform over its range of π
# an ellipse whose minor semi-axis b is at the noise level "wraps" noisy collinear points (those
# on one side fitted by one long side, the others by the other): unresolved if b is below both
# 2.5 stated and 4 estimated standard deviations of the points across the major axis
RESOLUTION_STATED, RESOLUTION_ESTIMATED = 2.5, 4.0
DIVERGED = (NotConverged, NonFiniteResult, RankDeficient)     # how a fit running away fails
FAILURES = (*DIVERGED, SingularConstraints)


# -- conversions ----------------------------------------------------------------------------
def radius_matrix(x: np.ndarray) -> np.ndarray:
    """T = ρ I + e1 P + e2 Q of the parameters (cx, cy, ρ, e1, e2)."""
    return x[2] * I_MAT + x[3] * P_MAT + x[4] * Q_MAT


def canonical(x: np.ndarray) -> np.ndarray:
    """The same ellipse with ρ ≥ |e| (a ≥ b ≥ 0): T and −T, and T with the sign of its smaller
    eigenvalue flipped, map the unit circle onto the same ellipse."""
    x = np.asarray(x, dtype=float).copy()
    if x[2] < 0:
        x[2:] = -x[2:]
    m = float(np.hypot(x[3], x[4]))
    if x[2] < m:                                        # b = ρ − |e| < 0: use |b|
        x[2], x[3], x[4] = m, x[3] * x[2] / m, x[4] * x[2] / m
    return x


def from_centroid_form(cx: float, cy: float, a: float, b: float, theta: float) -> np.ndarray:
    """(cx, cy, ρ, e1, e2) of the ellipse with semi-axes a, b and major-axis angle θ."""
    h = 0.5 * (a - b)
    return np.array([cx, cy, 0.5 * (a + b), h * np.cos(2 * theta), h * np.sin(2 * theta)])


def centroid_form(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cx, cy, a, b, θ), a ≥ b, θ ∈ (−π/2, π/2] of the major axis, and its Jacobian w.r.t. x.
    Where e = 0 (a circle) the direction of e is undefined: ∂a/∂e = ∂b/∂e = ∂θ/∂e = 0 there
    (θ = 0); the caller caps the angle's uncertainty."""
    cx, cy, rho, e1, e2 = x
    m = float(np.hypot(e1, e2))
    theta = 0.5 * float(np.arctan2(e2, e1))
    if theta <= -np.pi / 2:
        theta += np.pi
    J = np.zeros((5, 5))
    J[0, 0] = J[1, 1] = 1.0
    J[2, 2] = J[3, 2] = 1.0
    if m > 0:
        J[2, 3:] = [e1 / m, e2 / m]
        J[3, 3:] = [-e1 / m, -e2 / m]
        J[4, 3:] = [-e2 / (2 * m * m), e1 / (2 * m * m)]
    return np.array([cx, cy, rho + m, rho - m, theta]), J


def _shape_parts(x: np.ndarray):
    """H = C_hh of the spectrally normalised conic, δ = det T = ab, and their derivatives
    w.r.t. (ρ, e1, e2): H = ((ρ² + |e|²) I − 2ρ(e1 P + e2 Q)) / δ, δ = ρ² − |e|²."""
    rho, e1, e2 = x[2:]
    s2 = rho * rho + e1 * e1 + e2 * e2
    delta = rho * rho - e1 * e1 - e2 * e2
    E = e1 * P_MAT + e2 * Q_MAT
    H = (s2 * I_MAT - 2 * rho * E) / delta
    ddelta = np.array([2 * rho, -2 * e1, -2 * e2])
    dH = np.stack([(2 * rho * I_MAT - 2 * E) / delta - H * ddelta[0] / delta,
                   (2 * e1 * I_MAT - 2 * rho * P_MAT) / delta - H * ddelta[1] / delta,
                   (2 * e2 * I_MAT - 2 * rho * Q_MAT) / delta - H * ddelta[2] / delta])
    return H, delta, dH, ddelta


def spectral_conic(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The conic vech C = [a, b, c, d, e, f] (a x² + 2b xy + c y² + 2d x + 2e y + f = 0),
    spectrally normalised (Förstner (23.7)/(23.8)): ac − b² = 1, a + c > 0, and inside the
    ellipse negative; with its 6×5 Jacobian w.r.t. x."""
    c0 = np.asarray(x[:2], dtype=float)
    H, delta, dH, ddelta = _shape_parts(x)
    h = -H @ c0
    f = c0 @ H @ c0 - delta
    k = np.array([H[0, 0], H[0, 1], H[1, 1], h[0], h[1], f])
    J = np.zeros((6, 5))
    J[3:5, 0:2] = -H
    J[5, 0:2] = 2 * H @ c0
    for j in range(3):
        D = dH[j]
        J[0:3, 2 + j] = [D[0, 0], D[0, 1], D[1, 1]]
        J[3:5, 2 + j] = -D @ c0
        J[5, 2 + j] = c0 @ D @ c0 - ddelta[j]
    return k, J


def minimal_conic(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Förstner (23.10): cᵐ = [bσ, cᵐ, dσ, eσ, fσ] with cᵐ = (1 − aσ² + bσ²)/(2aσ) = (cσ − aσ)/2
    (on ac − b² = 1), and its 5×5 Jacobian w.r.t. x."""
    k, J = spectral_conic(x)
    S = np.zeros((5, 6))
    S[0, 1] = 1.0
    S[1, 0], S[1, 2] = -0.5, 0.5
    S[2, 3] = S[3, 4] = S[4, 5] = 1.0
    return S @ k, S @ J


def shape_matrix(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[cx, cy, m11, m12, m22] of M = T⁻² = H/δ ((p − c)ᵀ M (p − c) = 1) and the Jacobian."""
    H, delta, dH, ddelta = _shape_parts(x)
    M = H / delta
    J = np.zeros((5, 5))
    J[0, 0] = J[1, 1] = 1.0
    for j in range(3):
        D = dH[j] / delta - H * ddelta[j] / delta ** 2
        J[2:, 2 + j] = [D[0, 0], D[0, 1], D[1, 1]]
    return np.array([x[0], x[1], M[0, 0], M[0, 1], M[1, 1]]), J


def polynomial_to_symmetric(A, B, C, D, E, F) -> np.ndarray:
    """Horn's A x² + B xy + C y² + D x + E y + F as vech C = [A, B/2, C, D/2, E/2, F]."""
    return np.array([A, B / 2, C, D / 2, E / 2, F], dtype=float)


def conic_type(k: np.ndarray, rtol: float = 1e-9) -> str:
    """Type of the conic vech C = k (coefficients of order-one-scaled coordinates):
    'ellipse', 'imaginary ellipse', 'point', 'hyperbola', 'parabola', 'pair of lines',
    'parallel lines' or 'line'."""
    k = np.asarray(k, dtype=float)
    k = k / np.linalg.norm(k)
    a, b, c, d, e, f = k
    C = np.array([[a, b, d], [b, c, e], [d, e, f]])
    quad = a * c - b * b
    det = float(np.linalg.det(C))
    degenerate = abs(det) <= rtol
    if quad > rtol:
        if degenerate:
            return "point"
        return "ellipse" if (a + c) * det < 0 else "imaginary ellipse"
    if quad < -rtol:
        return "pair of lines" if degenerate else "hyperbola"
    if not degenerate:
        return "parabola"
    return "line" if np.linalg.matrix_rank(C, tol=1e-6) <= 1 else "parallel lines"


def ellipse_from_conic(A: float, B: float, C: float, D: float, E: float, F: float
                       ) -> np.ndarray:
    """Horn 3.5, corrected: centre, semi-axes and angle (cx, cy, a, b, θ) of
    A x² + B xy + C y² + D x + E y + F = 0.

    Corrections: x0 = (2CD − BE)/(B² − 4AC) (printed with the wrong sign); the
    coefficients are first normalised to A + C > 0 (the axis formulas are not sign invariant);
    θ = ½ atan2(−B, C − A) fixes the major axis (tan 2θ alone only mod π/2); a² and b² need
    B² − 4AC < 0 and F' = F + (D x0 + E y0)/2 < 0, else there is no real ellipse."""
    coef = np.array([A, B, C, D, E, F], dtype=float)
    if coef[0] + coef[2] < 0:
        coef = -coef
    A, B, C, D, E, F = coef
    disc = B * B - 4 * A * C
    scale = max(A * A + B * B / 2 + C * C, np.finfo(float).tiny)
    if disc >= -1e-12 * scale:
        kind = conic_type(polynomial_to_symmetric(*coef))
        raise DegenerateConfiguration(f"the conic is not an ellipse but a {kind}",
                                      path=("points",))
    x0 = (2 * C * D - B * E) / disc
    y0 = (2 * A * E - B * D) / disc
    Fp = F + 0.5 * (D * x0 + E * y0)
    if not Fp < 0:
        kind = "point" if Fp == 0 else "imaginary ellipse"
        raise DegenerateConfiguration(f"the conic is not a real ellipse but a {kind}",
                                      path=("points",))
    root = np.hypot(B, A - C)
    a = np.sqrt(-2 * Fp / ((A + C) - root))
    b = np.sqrt(-2 * Fp / ((A + C) + root))
    theta = 0.5 * np.arctan2(-B, C - A)
    if theta <= -np.pi / 2:
        theta += np.pi
    return np.array([x0, y0, a, b, theta])


# -- direct solutions -------------------------------------------------------------------------
def conditioning(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, float]:
    """Weighted centroid m and RMS distance s; raises if all points coincide."""
    m = weights @ points / weights.sum()
    s = float(np.sqrt(weights @ ((points - m) ** 2).sum(axis=1) / weights.sum()))
    if not s > 0 or s <= 1e-12 * max(1.0, float(np.abs(m).max())):
        raise DegenerateConfiguration("all points coincide: no ellipse is determined",
                                      path=("points",))
    return m, s


def check_not_collinear(q: np.ndarray, weights: np.ndarray) -> None:
    sv = np.linalg.svd(q * np.sqrt(weights)[:, None], compute_uv=False)
    if sv[1] <= 1e-9 * sv[0]:
        raise DegenerateConfiguration(
            "the points are collinear: the best conic through them is a straight line; no "
            "ellipse is determined (fit a line instead)", path=("points",))


def halir_flusser(q: np.ndarray, weights: np.ndarray) -> np.ndarray | None:
    """Direct least-squares ellipse (Fitzgibbon 1999, numerically stable form of Halíř &
    Flusser 1998): min Σ w (kᵀz)² subject to 4AC − B² = 1, on conditioned points q. Returns
    the polynomial coefficients (A..F) or None when no ellipse solves it."""
    sw = np.sqrt(weights)[:, None]
    x, y = q[:, 0], q[:, 1]
    D1 = np.column_stack([x * x, x * y, y * y]) * sw
    D2 = np.column_stack([x, y, np.ones_like(x)]) * sw
    S1, S2, S3 = D1.T @ D1, D1.T @ D2, D2.T @ D2
    try:
        Tm = -np.linalg.solve(S3, S2.T)
    except np.linalg.LinAlgError:
        return None
    Mr = S1 + S2 @ Tm
    Mr = np.array([Mr[2] / 2, -Mr[1], Mr[0] / 2])       # C1⁻¹ M, C1 = [[0,0,2],[0,−1,0],[2,0,0]]
    w, V = np.linalg.eig(Mr)
    V = np.real(V[:, np.abs(np.imag(w)) < 1e-12]) if np.iscomplexobj(w) else V
    if V.shape[1] == 0:
        return None
    cond = 4 * V[0] * V[2] - V[1] ** 2
    ok = np.flatnonzero(cond > 0)
    if ok.size == 0:
        return None
    a1 = V[:, ok[np.argmax(cond[ok])]]
    return np.concatenate([a1, Tm @ a1])


def taubin(q: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Taubin's (1991) algebraic conic fit of any type on conditioned points: min Σ w F² /
    Σ w |∇F|², as vech C (unit norm). Used to classify the data and to start the ML conic."""
    x, y = q[:, 0], q[:, 1]
    w = weights / weights.sum()
    Z = np.column_stack([x * x, 2 * x * y, y * y, 2 * x, 2 * y])
    zbar = w @ Z
    Zc = Z - zbar
    Mz = (Zc * w[:, None]).T @ Zc
    one, zero = np.ones_like(x), np.zeros_like(x)
    Gx = np.column_stack([2 * x, 2 * y, zero, 2 * one, zero])
    Gy = np.column_stack([zero, 2 * x, 2 * y, zero, 2 * one])
    Nz = (Gx * w[:, None]).T @ Gx + (Gy * w[:, None]).T @ Gy
    k5 = linalg.eigh(Mz, Nz, check_finite=False)[1][:, 0]    # (finite: built from q)
    k = np.append(k5, -zbar @ k5)
    return k / np.linalg.norm(k)


def direct_ellipse(points: np.ndarray, weights: np.ndarray,
                   conditioned: tuple[np.ndarray, float, np.ndarray] | None = None
                   ) -> np.ndarray:
    """Start values (cx, cy, ρ, e1, e2) from the Halíř–Flusser ellipse on conditioned points,
    converted by Horn 3.5 (corrected) and unconditioned. ``conditioned``: (m, s, q) of
    ``conditioning`` already computed, q = (p − m)/s checked not collinear."""
    if conditioned is None:
        m, s = conditioning(points, weights)
        q = (points - m) / s
        check_not_collinear(q, weights)
    else:
        m, s, q = conditioned
    coef = halir_flusser(q, weights)
    if coef is None:
        kind = conic_type(taubin(q, weights))
        raise DegenerateConfiguration(
            f"no ellipse fits these points: the best algebraic conic is a {kind}",
            path=("points",))
    cx, cy, a, b, theta = ellipse_from_conic(*coef)
    return from_centroid_form(m[0] + s * cx, m[1] + s * cy, s * a, s * b, theta)


# -- the model --------------------------------------------------------------------------------
class _EllipseParameters(Euclidean):
    """(cx, cy, ρ, e1, e2), additive updates brought back to ρ ≥ |e| (same ellipse)."""

    def __init__(self) -> None:
        super().__init__(5)

    def normalise(self, x: np.ndarray) -> np.ndarray:
        return canonical(x)

    def plus(self, x: np.ndarray, delta: np.ndarray) -> np.ndarray:
        return canonical(x + delta)


@dataclass(frozen=True)
class Ellipse2dGeometry(PointModelGeometry):
    """An ellipse's estimate: ``ellipse`` (centre, semi-axes a ≥ b, major-axis angle), ``conic``,
    ``conic_minimal`` and ``shape_matrix``; ``algebraic_conic_type``: the type of the direct
    (algebraic) conic fit."""

    model = "ellipse2d"
    block_names = ("ellipse", "conic", "conic_minimal", "shape_matrix")

    algebraic_conic_type: str | None = None


class Ellipse2D(PointModel):
    name = "ellipse"
    geometry_type = Ellipse2dGeometry
    representation = (
        "centre (cx, cy) and the symmetric radius matrix T = [[ρ + e1, e2], [e2, ρ − e1]] that "
        "maps the unit circle onto the ellipse (p = c + T u, |u| = 1): ρ = (a + b)/2 is the "
        "mean semi-axis and (e1, e2) = ((a − b)/2)(cos 2θ, sin 2θ) the ellipticity vector; "
        "regular also for circles (e = 0), where θ is undefined")
    point_dim = 2
    min_points = 5
    parameter_names = ("cx", "cy", "rho", "e1", "e2")

    def space(self) -> ParameterSpace:
        return ParameterSpace([_EllipseParameters()])

    def initial(self, points: np.ndarray, weights: np.ndarray) -> np.ndarray:
        return direct_ellipse(points, weights)

    def __init__(self) -> None:
        self._cache: tuple = (None, None)

    def _evaluate(self, x: np.ndarray, Y: np.ndarray):
        """g (I), ∂g/∂p (I×2) and ∂g/∂(ρ, e1, e2) (I×3) with g = s (s − 1)/t, s = |T⁻¹ d|,
        t = |T⁻² d|, d = p − c, dg = (2s − 1)/t ds − g/t dt, one compiled pass per point
        (``ellipse2d_kernels``), cached for the calls of one linearisation at the same (x, Y)."""
        key = (x.tobytes(), Y.tobytes())
        cached_key, value = self._cache
        if cached_key != key:
            from .ellipse2d_kernels import constraint_and_gradients  # lazily: numba loads here

            value = constraint_and_gradients(np.require(x, float, ["C", "W"]),
                                             np.require(Y, float, ["C", "W"]))
            for a in value:
                a.flags.writeable = False                       # shared by the callers
            self._cache = (key, value)
        return value

    def constraint(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return self._evaluate(x, Y)[0][:, None]

    def kernel(self) -> ConstraintKernel:
        from .ellipse2d_kernels import ellipse_second, ellipse_values  # lazily: numba loads

        return ConstraintKernel(ellipse_values, ellipse_second)

    def jacobian_x(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        _, gp, gT = self._evaluate(x, Y)
        out = np.empty((len(Y), 1, 5))
        np.negative(gp, out=out[:, 0, :2])
        out[:, 0, 2:] = gT
        return out

    def jacobian_y(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return self._evaluate(x, Y)[1][:, None, :]

    def geometry(self, x: np.ndarray, result: EstimationResult) -> list[GeometryBlock]:
        Sxx = result.covariance_theoretical
        e_vals, J_e = centroid_form(x)
        var_theta = float(J_e[4] @ Sxx @ J_e[4])
        capped = not np.hypot(x[3], x[4]) > 0 or var_theta > ANGLE_STD_CAP ** 2
        if capped:                  # θ undetermined: cap its first-order uncertainty
            row = J_e[4] if var_theta > 0 else np.r_[0.0, 0.0, 0.0, 0.0, 1.0]
            J_e[4] = row * ANGLE_STD_CAP / np.sqrt(float(row @ Sxx @ row))
        ell = GeometryBlock(
            "ellipse", [("center", 2), ("semi_axes", 2), ("angle", 1)], e_vals, J_e,
            "centroid form (Förstner (23.1)): centre (x, y), semi-axes a ≥ b, angle θ of the major "
            "axis from the x axis, counter-clockwise, radians in (−π/2, π/2]; covariance order "
            "[cx, cy, a, b, θ]. First order; near a circle a, b and θ are not Gaussian and θ "
            "is undetermined (when its standard deviation would exceed π/√12, that of an angle "
            "uniform over its range, its row of the Jacobian is scaled to give exactly π/√12 "
            "and angle_determined is false)",
            extra={"angle_determined": not capped, "axis_ratio": float(e_vals[3] / e_vals[2])})
        k, J_k = spectral_conic(x)
        grad = np.array([k[2], -2 * k[1], k[0], 0.0, 0.0, 0.0])
        conic = GeometryBlock(
            "conic", [("coefficients", 6)], k, J_k,
            "conic vech C = [a, b, c, d, e, f] of a x² + 2b xy + c y² + 2d x + 2e y + f = 0 "
            "(C = [[a, b, d], [b, c, e], [d, e, f]], Förstner (23.2)/(23.4)), spectrally "
            "normalised (Förstner (23.7)/(23.8)): ac − b² = 1 with a + c > 0, negative inside "
            "the ellipse; covariance 6×6 of rank 5, its null space the constraint gradient "
            "[c, −2b, a, 0, 0, 0] (Förstner (23.39))",
            extra={"null_space": grad / np.linalg.norm(grad),
                   "polynomial": np.array([k[0], 2 * k[1], k[2], 2 * k[3], 2 * k[4], k[5]]),
                   "polynomial_order": ["A (x²)", "B (xy)", "C (y²)", "D (x)", "E (y)",
                                        "F (1)"]})
        cm, J_m = minimal_conic(x)
        minimal = GeometryBlock(
            "conic_minimal", [("coefficients", 5)], cm, J_m,
            "minimal ellipse parameters of Förstner (23.10): [bσ, cᵐ, dσ, eσ, fσ] of the "
            "spectrally normalised conic with cᵐ = (cσ − aσ)/2; aσ = √(1 + bσ² + cᵐ²) − cᵐ and "
            "cσ = √(1 + bσ² + cᵐ²) + cᵐ (Förstner (23.11)); full-rank 5×5 covariance")
        sm, J_s = shape_matrix(x)
        shape = GeometryBlock(
            "shape_matrix", [("center", 2), ("matrix", 3)], sm, J_s,
            "centre (x, y) and the symmetric shape matrix M = T⁻² = R diag(1/a², 1/b²) Rᵀ of "
            "(p − c)ᵀ M (p − c) = 1, components [m11, m12, m22]; covariance order "
            "[cx, cy, m11, m12, m22]; regular also for circles")
        return [ell, conic, minimal, shape]


# -- the general conic (maximum likelihood), to decide whether an ellipse is the best conic ----
class GeneralConic:
    """Conic of any type, vech C = k in conditioned coordinates q = (p − m)/s, with the
    constraint g = F(q)/|∇_p F| = s F/|∇_q F| (the first-order signed orthogonal distance in the
    original units; F = qᵀ H q + 2 hᵀ q + f, ∇_q F = G = 2(H q + h))."""

    def __init__(self, m: np.ndarray, s: float) -> None:
        self.m, self.s = np.asarray(m, dtype=float), float(s)

    def _parts(self, k: np.ndarray, Y: np.ndarray):
        a, b, c, d, e, f = k
        q = (Y - self.m) / self.s
        x, y = q[:, 0], q[:, 1]
        F = a * x * x + 2 * b * x * y + c * y * y + 2 * d * x + 2 * e * y + f
        G = 2 * np.c_[a * x + b * y + d, b * x + c * y + e]
        n = np.sqrt(np.einsum("ij,ij->i", G, G))
        return q, F, G, n

    def constraint(self, k: np.ndarray, Y: np.ndarray) -> np.ndarray:
        _, F, _, n = self._parts(k, Y)
        return (self.s * F / n)[:, None]

    def jacobian_y(self, k: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """∂g/∂p = G/|G| − F G ∂G/∂q /|G|³ with ∂G/∂q = 2H (the factor s cancels 1/s)."""
        _, F, G, n = self._parts(k, Y)
        Hm = 2 * np.array([[k[0], k[1]], [k[1], k[2]]])
        return (G / n[:, None] - (F / n ** 3)[:, None] * (G @ Hm))[:, None, :]

    def jacobian_x(self, k: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """∂g/∂k = s (z/|G| − F (Gᵀ ∂G/∂k)/|G|³), z = ∂F/∂k = [x², 2xy, y², 2x, 2y, 1]."""
        q, F, G, n = self._parts(k, Y)
        x, y = q[:, 0], q[:, 1]
        one, zero = np.ones_like(x), np.zeros_like(x)
        z = np.c_[x * x, 2 * x * y, y * y, 2 * x, 2 * y, one]
        dG1 = 2 * np.c_[x, y, zero, one, zero, zero]
        dG2 = 2 * np.c_[zero, x, y, zero, one, zero]
        dn = (G[:, :1] * dG1 + G[:, 1:] * dG2) / n[:, None]
        return (self.s * (z / n[:, None] - (F / n ** 2)[:, None] * dn))[:, None, :]

    def fit(self, points: np.ndarray, cov: ObservationCovariance, start: np.ndarray
            ) -> tuple[np.ndarray, float, int]:
        """ML conic (Gauss–Helmert, k a unit 6-vector): (k, Ω, redundancy)."""
        r = fit_gauss_helmert(self.constraint, self.jacobian_x, self.jacobian_y, start, points,
                              covariance=cov, space=ParameterSpace([UnitVector(6)]),
                              parameter_names=[f"k{j}" for j in range(6)], max_iterations=60)
        k = r.extras["ambient_parameters"]
        return k, float(r.variance_factor.omega), int(r.variance_factor.redundancy)


def _significantly_better(omega_e: float, omega_c: float, redundancy: int,
                          alpha: float = 0.001) -> bool:
    """Likelihood-ratio comparison Ω_ellipse − Ω_conic against χ²₁ (scaled by the conic's σ̂0²
    where that is larger than 1, so that mis-stated point covariances do not decide)."""
    if redundancy <= 0:
        return omega_e > 1e-9 * max(1.0, omega_c)
    scale = max(1.0, omega_c / redundancy)
    return (omega_e - omega_c) / scale > stats.chi2.ppf(1 - alpha, 1)


def _conic_diagnosis(P, cov, weights):
    """(type, Ω, redundancy, k, (m, s)) of the ML general conic in conditioned coordinates;
    if that fit fails, the Taubin conic's type and k with Ω = redundancy = None."""
    m, s = conditioning(P, weights)
    q = (P - m) / s
    k0 = taubin(q, weights)
    try:
        k, omega, red = GeneralConic(m, s).fit(P, cov, k0)
    except FAILURES:
        return conic_type(k0), None, None, k0, (m, s)
    return conic_type(k), omega, red, k, (m, s)


def _ellipse_of_conditioned(k: np.ndarray, m: np.ndarray, s: float) -> np.ndarray:
    cx, cy, a, b, theta = ellipse_from_conic(k[0], 2 * k[1], k[2], 2 * k[3], 2 * k[4], k[5])
    return from_centroid_form(m[0] + s * cx, m[1] + s * cy, s * a, s * b, theta)


def fit_ellipse(points, covariance: ObservationCovariance | None = None, *,
                sigma: float | None = None,
                start: Sequence[float] | None = None, options: TestOptions | None = None,
                parameters_of_interest: Sequence[str | int] | None = None,
                max_iterations: int = 100, tolerance: float = 1e-8,
                priors=None) -> EstimationResult:
    """Geometric (ML) ellipse fit with the degeneracy checks: raises
    ``DegenerateConfiguration`` naming the degeneracy when the points are coincident or
    collinear, when the best conic is not an ellipse (hyperbola, parabola, lines), or when the
    minor axis is not resolved from the points' scatter (nearly collinear)."""
    model = Ellipse2D()
    P, cov, weights = prepare_points(model, points, covariance, sigma)
    n = len(P)
    m, s = conditioning(P, weights)
    q = (P - m) / s
    check_not_collinear(q, weights)
    algebraic_type = conic_type(taubin(q, weights))
    messages: list[str] = []
    kw = dict(options=options, parameters_of_interest=parameters_of_interest,
              max_iterations=max_iterations, tolerance=tolerance, priors=priors)
    if start is not None:
        start = np.asarray(start, dtype=float)
        if start.shape != (5,) or not np.all(np.isfinite(start)):
            raise InvalidInput("start needs five finite values (cx, cy, rho, e1, e2)",
                               path=("start",))
    try:
        x0 = direct_ellipse(P, weights, (m, s, q)) if start is None else canonical(start)
        result = fit_point_model(model, P, cov, start=x0, **kw)
    except (*DIVERGED, DegenerateConfiguration) as failure:
        kind, omega_c, _, k, (mc, sc) = _conic_diagnosis(P, cov, weights)
        if kind != "ellipse":
            how = "maximum-likelihood" if omega_c is not None else "algebraic"
            lines = " (the points are nearly collinear)" if "line" in kind else ""
            raise DegenerateConfiguration(
                f"no ellipse fits these points: the best-fitting conic is a {kind}{lines} "
                f"({how} conic fit); an ellipse approaching it would grow without bound (or "
                "some points are gross errors)",
                path=("points",), conic_type=kind) from failure
        try:                                    # the ML conic is an ellipse: start from it
            x0 = _ellipse_of_conditioned(k, mc, sc)
            result = fit_point_model(model, P, cov, start=x0, **kw)
        except DIVERGED:
            raise failure from None
        which = "direct (Halíř–Flusser)" if start is None else "given"
        messages.append(f"the {which} start did not lead to the estimate; it was restarted "
                        "from the maximum-likelihood general conic")
    x = result.extras["ambient_parameters"]
    vf = result.variance_factor
    # is the ellipse the best conic?
    rejected = vf.test is not None and not vf.test.accepted and vf.estimate > 1
    if algebraic_type != "ellipse" or rejected:
        kind, omega_c, red_c, _, _ = _conic_diagnosis(P, cov, weights)
        if kind != "ellipse" and omega_c is not None and _significantly_better(
                vf.omega, omega_c, red_c):
            raise DegenerateConfiguration(
                f"the best-fitting conic is a {kind}, not an ellipse: its sum of squared "
                f"normalised distances Ω = {omega_c:.4g} is significantly smaller than the best"
                f" ellipse's Ω = {vf.omega:.4g}", path=("points",), conic_type=kind)
        if kind != "ellipse":
            messages.append(f"an unconstrained conic fit gives a {kind}, but not significantly "
                            "better than the ellipse: the conic type is weakly determined "
                            "(short arc or nearly degenerate conic)")
    # is the minor axis resolved from the scatter of the points across it?
    ell = result.geometry["ellipse"]
    a, b = ell["semi_axes"].value
    theta = ell["angle"].value
    nb = np.array([-np.sin(theta), np.cos(theta)])
    S = cov.group_blocks(Groups.uniform(n, 2))[2]
    spread = float(np.sqrt(np.mean(np.einsum("i,nij,j->n", nb, S, nb))))
    if vf.estimate is not None:
        estimated = spread * np.sqrt(vf.estimate)
        if b <= RESOLUTION_STATED * spread and b <= RESOLUTION_ESTIMATED * estimated:
            raise DegenerateConfiguration(
                f"the points are nearly collinear: the fitted ellipse's minor semi-axis b = "
                f"{b:.4g} is not resolved from the scatter of the points across it (standard "
                f"deviation {spread:.4g} stated, {estimated:.4g} estimated); the best conic is "
                "a (pair of) straight line(s)", path=("points",), conic_type="line")
    # circularity: e = 0 ⇔ a = b (χ²₂ test in the regular parameters)
    Se = result.covariance_theoretical[3:, 3:]
    X = float(x[3:] @ np.linalg.solve(Se, x[3:]))
    alpha = (options or TestOptions()).alpha
    p = float(special.chdtrc(2, X))           # = scipy.stats.chi2.sf(X, 2)
    ell.extra["circularity_test"] = {"statistic": X, "distribution": "chi2(2)", "p_value": p,
                               "alpha": alpha, "circle_accepted": p >= alpha,
                               "hypothesis": "a = b, i.e. e = (e1, e2) = 0; statistic eᵀ Σ_ee⁻¹ e "
                                             "with the theoretical covariance"}
    if p >= alpha:
        ell.extra["angle_determined"] = False
        messages.append(f"the ellipse is consistent with a circle (a − b = {a - b:.3g}, "
                        f"circularity test p = {p:.3g}): its orientation θ is undetermined "
                        f"(σ_θ = {ell['angle'].std:.3g} rad); use centre and ρ = (a + b)/2")
    if messages:
        ell.extra["messages"] = messages
        result.summary.messages.extend(messages)
    result.geometry = replace(result.geometry, algebraic_conic_type=algebraic_type)
    return result

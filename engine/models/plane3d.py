"""Plane through 3-D points with arbitrary (anisotropic, correlated) point covariances: the
Gauss–Helmert model of Förstner ch. 19.3.2 / ch. 20, presented in the centroid form of ch. 19.2.

Constraint per point: g = n·(p − m) − q = 0 with the unit normal n (tangent-space update,
``UnitVector(3)``) and the offset q of the plane along n at a fixed reference point m (the
weighted centroid of the observed points): the iteration is thereby conditioned as Förstner
(20.7)/(20.8) asks, without the contravariant back-transformation that (20.10) gets wrong. The
parameters are reported in Hessian form [n, d] (plane {X : n·X = d}, d = q + n·m; Förstner (19.51)
writes NᵀX − D = 0); their 4×4 covariance is singular along [n; 0].

The estimate minimises Σ (n·p_i − d)² / (nᵀ Σ_i n), the squared Mahalanobis distances of the
points from the plane (the constraint is linear in p_i, so the Gauss–Helmert weights
w_qi = 1/(nᵀ Σ_i n) of Förstner (19.61) are exact). Its redundancy is R = I − 3
(Förstner (20.21) prints I − 4: wrong). Direct start: weighted total least squares, the
eigenvector of the smallest eigenvalue of the weighted centred moment matrix (Förstner
(19.18)–(19.22), with N = Q e₃ and the weighted matrix, as the errata say).

Presentation (geometry blocks):
- ``centroid`` (headline, well conditioned): the centroid X₀ — the point of the plane where the
  offset across the plane has least variance, X₀ = d n + Σ_nn⁺ Σ_nd (Förstner (19.85)–(19.87)
  corrected: plus sign, D̂N̂, the rank-2 pseudo-inverse in the tangent space) — the in-plane axes
  q₁, q₂ (eigenvectors of Σ_nn, q₁ the best determined tilt direction = the major axis of the
  point cloud for isotropic points) and the covariance of [offset q, tilt φ = q₁·n, tilt
  ψ = q₂·n], diagonal by construction: diag(σ_q², σ_φ², σ_ψ²) (Förstner (19.1), (19.12)/(19.13)).
- ``hessian``: [n, d] with the singular 4×4 covariance (null space [n; 0]).
- ``homogeneous``: the spherically normalised 4-vector A = [n; −d]/√(1 + d²) (Förstner ch. 20,
  Aᵀ[X; 1] = 0), covariance of rank 3 with null space A, and the reduced 3×3 covariance
  J_rᵀ Σ_AA J_r with J_r = null(Aᵀ) for tests.

The planarity test (Förstner (19.94)–(19.99)) is the test of the variance factor against the stated
point precision: Ω = Σ (n·p_i − d)²/(nᵀΣ_i n) ~ χ²_R under H0, rejected when too large;
``planarity()`` adds the RMS orthogonal distance and the effect size σ̂₀ (with large R the test
rejects even tiny model errors)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from types import SimpleNamespace

import numpy as np
from scipy import stats

from ..covariance import ObservationCovariance
from ..errors import DegenerateConfiguration, InvalidInput
from ..groups import Groups
from ..manifolds import ParameterSpace, UnitVector, tangent_basis
from ..result import EstimationResult, TestOptions
from .base import (
    GeometryBlock,
    PointModel,
    PointModelGeometry,
    fit_point_model,
    prepare_points,
    present,
)

COLLINEAR = 1e-9           # σ₂/σ₁ of the weighted centred points below this: collinear


def positive_sign(v: np.ndarray) -> np.ndarray:
    """v with its component of largest magnitude made positive (a reproducible sign)."""
    return v if v[int(np.argmax(np.abs(v)))] >= 0 else -v


class CentredPlane:
    """Parameter block of a plane: ambient [n, q] (unit normal, offset at the fixed reference
    point m), tangent corrections [δn (2, in the basis of n⊥), δq], reported as the Hessian
    form [n, d] with d = q + n·m."""

    def __init__(self, reference: np.ndarray) -> None:
        self.reference = np.asarray(reference, dtype=float)
        self.size = 4
        self.tangent_size = 3
        self.report_size = 4
        self._normal = UnitVector(3)

    def normalise(self, x: np.ndarray) -> np.ndarray:
        k = np.linalg.norm(x[:3])
        if not np.isfinite(k) or k == 0:
            raise ValueError("the normal of a plane cannot start at zero")
        return x / k                     # n·(X − m) = q and its multiples are the same plane

    def plus(self, x: np.ndarray, delta: np.ndarray) -> np.ndarray:
        return np.r_[self._normal.plus(x[:3], delta[:2]), x[3] + delta[2]]

    def ambient_jacobian(self, x: np.ndarray) -> np.ndarray:
        J = np.zeros((4, 3))
        J[:3, :2] = tangent_basis(x[:3])
        J[3, 2] = 1.0
        return J

    def report_values(self, x: np.ndarray) -> np.ndarray:
        return np.r_[x[:3], x[3] + x[:3] @ self.reference]

    def report_jacobian(self, x: np.ndarray) -> np.ndarray:
        T = tangent_basis(x[:3])
        J = np.zeros((4, 3))
        J[:3, :2] = T
        J[3, :2] = self.reference @ T
        J[3, 2] = 1.0
        return J


@dataclass(frozen=True)
class Plane3dGeometry(PointModelGeometry):
    """A plane's estimate: ``centroid`` (offset, tilts φ, ψ at the centroid, with the in-plane
    axes), ``hessian`` (unit normal n and distance d) and ``homogeneous`` (the spherically
    normalised 4-vector); ``planarity``: the planarity test (Ω ~ χ²(I − 3) against the stated
    point precision, RMS and largest distance, σ̂₀)."""

    model = "plane3d"
    block_names = ("centroid", "hessian", "homogeneous")

    planarity: dict | None = None


class Plane3D(PointModel):
    """The plane model; ``reference`` is the point m of the offset parameter (default the
    origin, where the ambient parameters are the Hessian form itself; ``fit_plane3d`` uses the
    weighted centroid)."""

    name = "plane"
    geometry_type = Plane3dGeometry
    representation = ("Hessian normal form: unit normal n = (nx, ny, nz) and distance d of the "
                      "plane {X : n·X = d}; the covariance is singular along [n; 0] (n has two "
                      "degrees of freedom). Sign: n points from the origin towards the plane "
                      "(d ≥ 0) unless a start is given.")
    point_dim = 3
    min_points = 3
    parameter_names = ("nx", "ny", "nz", "d")

    def __init__(self, reference: Sequence[float] | None = None) -> None:
        self.reference = np.zeros(3) if reference is None else np.asarray(reference, float)

    def space(self) -> ParameterSpace:
        return ParameterSpace([CentredPlane(self.reference)])

    def ambient(self, hessian: Sequence[float]) -> np.ndarray:
        """Ambient [n, q] of a plane given in Hessian form [n, d] (n need not be unit)."""
        h = np.asarray(hessian, dtype=float)
        return np.r_[h[:3], h[3] - h[:3] @ self.reference]

    def initial(self, points: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """Weighted TLS: n = eigenvector of the smallest eigenvalue of the weighted centred
        moment matrix Σ w_i (p_i − p̄)(p_i − p̄)ᵀ (Förstner (19.18)–(19.22), corrected)."""
        return self.ambient(direct_plane(points, weights))

    def constraint(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return ((Y - self.reference) @ x[:3] - x[3])[:, None]

    def jacobian_x(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        out = np.empty((len(Y), 1, 4))
        np.subtract(Y, self.reference, out=out[:, 0, :3])
        out[:, 0, 3] = -1.0
        return out

    def jacobian_y(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return np.broadcast_to(x[:3], (len(Y), 3))[:, None, :].copy()

    def geometry(self, x: np.ndarray, result: EstimationResult) -> list[GeometryBlock]:
        n = x[:3]
        d = float(x[3] + n @ self.reference)
        S = result.covariance_theoretical
        Se = result.covariance_empirical
        hessian = GeometryBlock(
            "hessian", [("normal", 3), ("distance", 1)], np.r_[n, d], np.eye(4),
            "Hessian normal form: unit normal n and distance d, plane {X : n·X = d}; covariance "
            "order [nx, ny, nz, d], singular (rank 3) with null space [n; 0] (the normal varies "
            "in its tangent plane only)", extra={"null_space": np.r_[n, 0.0]})
        # centroid form from the report covariance ([δn, δd] at the origin); ``fit_plane3d``
        # replaces it by the same block computed in the conditioned (centred) coordinates
        T = tangent_basis(n)
        L = np.zeros((3, 4))
        L[:2, :3] = T.T
        L[2, 3] = 1.0
        centroid, J = centroid_block(n, d, T, L @ S @ L.T, np.zeros(3))
        centroid.jacobian = J @ L
        # spherically normalised homogeneous vector
        h = np.r_[n, -d]
        A = h / np.linalg.norm(h)
        JA = (np.eye(4) - np.outer(A, A)) / np.linalg.norm(h) @ np.diag([1.0, 1, 1, -1])
        Jr = tangent_basis(A)
        CA = JA @ S @ JA.T
        reduced = {"basis": Jr.T, "covariance": {
            "theoretical": Jr.T @ CA @ Jr,
            "empirical": None if Se is None else Jr.T @ (JA @ Se @ JA.T) @ Jr}}
        homogeneous = GeometryBlock(
            "homogeneous", [("vector", 4)], A, JA,
            "spherically normalised homogeneous plane A = [n; −d]/√(1 + d²) with Aᵀ[X; 1] = 0 "
            "for points X on the plane (Förstner ch. 20; in the units of the coordinates); "
            "covariance order [A1, A2, A3, A4], rank 3 with null space A. 'reduced': the 3×3 "
            "covariance of the reduced coordinates J_rᵀ ΔA, J_r = null(Aᵀ) (rows of 'basis' = "
            "columns of J_r), the form to use in tests",
            extra={"null_space": A, "reduced": reduced})
        return [centroid, hessian, homogeneous]


def centroid_block(n: np.ndarray, d: float, T: np.ndarray, St: np.ndarray,
                   r0: np.ndarray) -> tuple[GeometryBlock, np.ndarray]:
    """The centroid form from the covariance ``St`` of tangent coordinates [α, β] of the plane
    (n = N(n̂ + Tα), β: offset along n̂ at the point r0): the centroid X₀ = r0 + (d − n̂·r0) n̂ +
    T b with b = St_αα⁻¹ St_αβ (the point of least cross-plane variance; Förstner (19.87)
    corrected), q₁ = T u₁ with u₁ the eigenvector of the smallest eigenvalue of St_αα, and the
    Jacobian of [offset, φ, ψ] w.r.t. [α, β]: offset = β − bᵀα, φ = u₁ᵀα, ψ = u₂ᵀα."""
    Saa = St[:2, :2]
    b = np.linalg.solve(Saa, St[:2, 2])
    X0 = r0 + (d - n @ r0) * n + T @ b
    _, U = np.linalg.eigh(Saa)
    q1 = positive_sign(T @ U[:, 0])
    q2 = np.cross(n, q1)
    J = np.zeros((3, 3))
    J[0] = np.r_[-b, 1.0]
    J[1, :2] = T.T @ q1
    J[2, :2] = T.T @ q2
    block = GeometryBlock(
        "centroid", [("offset", 1), ("phi", 1), ("psi", 1)], np.zeros(3), J,
        "centroid form (Förstner ch. 19): the plane through the centroid X0 (the point of the "
        "plane with the least variance across it, a fixed reference without uncertainty) "
        "with normal n and in-plane axes q1, q2 ([q1, q2, n] right-handed; q1 the best "
        "determined tilt direction, for isotropic points the major axis of the point "
        "cloud). offset: displacement of the plane along n at X0 (0 at the estimate); "
        "phi = q1·n: tilt of the normal towards q1, i.e. a rotation by phi about q2 "
        "(radians); psi = q2·n: tilt towards q2, a rotation by psi about −q1 (radians). "
        "Covariance order [offset, phi, psi], diagonal: diag(σ_q², σ_φ², σ_ψ²), σ_φ ≤ σ_ψ",
        extra={"centroid": X0, "normal": n, "q1": q1, "q2": q2})
    return block, J


def direct_plane(points: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted total-least-squares plane [n, d] (Hessian form, d ≥ 0, or the largest normal
    component positive for a plane through the origin); raises ``DegenerateConfiguration``
    for coincident or collinear points."""
    P = np.asarray(points, dtype=float)
    w = np.ones(len(P)) if weights is None else np.asarray(weights, dtype=float)
    m = w @ P / w.sum()
    _, s, Vt = np.linalg.svd(np.sqrt(w)[:, None] * (P - m), full_matrices=False)
    if not s[0] > 0:
        raise DegenerateConfiguration("all points coincide: no plane is determined",
                                      path=("points",))
    if len(s) < 3 or s[1] <= COLLINEAR * s[0]:
        line = Vt[0]
        raise DegenerateConfiguration(
            "the points are collinear (on the line through "
            f"{np.round(m, 6).tolist()} with direction {np.round(line, 6).tolist()}): the "
            "orientation of the plane about this line is undetermined", path=("points",))
    n = Vt[2]
    d = float(n @ m)
    spread = s[0] / np.sqrt(w.sum())
    if abs(d) <= 1e-12 * (np.linalg.norm(m) + spread):
        n = positive_sign(n)
        d = float(n @ m)
    elif d < 0:
        n, d = -n, -d
    return np.r_[n, d]


def surface_test(omega: float, redundancy: int, distances: np.ndarray,
                 sigma_normal: np.ndarray, alpha: float, what: str) -> dict:
    """The test of a point set against a surface model (planarity, sphericity): Ω (the
    weighted sum of squared residuals of the Gauss–Helmert model) against χ²_R, one-sided at
    ``alpha`` (a wrong surface makes Ω large), with the RMS and the largest orthogonal distance
    of the observed points, the RMS of the points' standard deviations across the surface, and
    the effect size σ̂₀ = √(Ω/R) (the test rejects tiny model errors when R is large)."""
    k = int(np.argmax(np.abs(distances)))
    out = {"rms_distance": float(np.sqrt(np.mean(distances ** 2))),
           "max_abs_distance": float(abs(distances[k])), "max_at": k,
           "rms_sigma_normal": float(np.sqrt(np.mean(sigma_normal ** 2))),
           "redundancy": int(redundancy), "omega": float(omega)}
    if redundancy <= 0:
        return {**out, "sigma0": None, "test": None,
                "reason": f"the redundancy is zero: the points always fit {what}"}
    crit = float(stats.chi2.isf(alpha, redundancy))
    return {**out, "sigma0": float(np.sqrt(omega / redundancy)),
            "test": {"statistic": float(omega), "distribution": f"chi2({redundancy})",
                     "p_value": float(stats.chi2.sf(omega, redundancy)),
                     "critical_value": crit, "alpha": alpha, "accepted": bool(omega <= crit)}}


def planarity(result: EstimationResult, points: np.ndarray, covariance: ObservationCovariance,
              alpha: float) -> dict:
    """The planarity test (Förstner (19.94)–(19.99)): Ω = Σ (n·p_i − d)²/(nᵀΣ_i n) ~ χ²_R,
    R = I − 3, with the orthogonal distances n·p_i − d of the observed points."""
    n, d = result.values[:3], result.values[3]
    S = covariance.group_blocks(Groups.uniform(len(points), 3))[3]
    sig = np.sqrt(np.einsum("a,iab,b->i", n, S, n))
    return surface_test(result.variance_factor.omega, result.variance_factor.redundancy,
                        points @ n - d, sig, alpha, "a plane")


def fit_plane3d(points, covariance: ObservationCovariance | None = None, *,
                sigma: float | None = None,
                start: Sequence[float] | None = None, options: TestOptions | None = None,
                parameters_of_interest: Sequence[str | int] | None = None,
                max_iterations: int = 100, tolerance: float = 1e-8,
                priors=None) -> EstimationResult:
    """ML plane through ``points`` (I×3) with their covariance (point-major; σ, per-coordinate
    σ or 3×3 blocks per point). ``start`` is a Hessian form [nx, ny, nz, d]. The result adds
    ``geometry.planarity`` (see ``planarity``)."""
    P, cov, w = prepare_points(Plane3D(), points, covariance, sigma)
    n_pts = len(P)
    direct = direct_plane(P, w)                   # also when a start is given: degeneracies
    if start is not None:
        start = np.asarray(start, dtype=float)
        if start.shape != (4,) or not np.all(np.isfinite(start)) or not np.any(start[:3]):
            raise InvalidInput("a plane start is [nx, ny, nz, d] with a non-zero normal",
                               path=("start",))
    model = Plane3D(reference=w @ P / w.sum())
    x0 = model.ambient(direct if start is None else start)
    result = fit_point_model(model, P, cov, start=x0, options=options,
                             parameters_of_interest=parameters_of_interest,
                             max_iterations=max_iterations, tolerance=tolerance,
                             priors=priors)
    # the headline centroid form from the covariance of the centred tangent coordinates
    # (N⁻¹ of the final linearisation): the report covariance of [n, d] loses ~ε·(|m|/spread)²
    # of the offset variance for planes far from the origin
    n, d = result.values[:3], float(result.values[3])
    T = tangent_basis(n)
    S = cov.group_blocks(Groups.uniform(n_pts, 3))[3]
    Yf = result.fitted.reshape(-1, 3)
    A = np.c_[(Yf - model.reference) @ T, -np.ones(n_pts)] / np.sqrt(
        np.einsum("a,iab,b->i", n, S, n))[:, None]
    St = np.linalg.inv(A.T @ A)
    block, _ = centroid_block(n, d, T, St, model.reference)
    view = SimpleNamespace(covariance_theoretical=St, variance_factor=result.variance_factor,
                           covariance_empirical=None if result.covariance_empirical is None
                           else St * result.variance_factor.estimate)
    alpha = (options or TestOptions()).alpha_variance_factor
    result.geometry = replace(
        result.geometry, blocks={**result.geometry.blocks, **present([block], view)},
        start=direct if start is None else start,
        planarity=planarity(result, P, cov, alpha))
    return result

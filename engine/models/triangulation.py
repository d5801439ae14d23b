"""Multi-view triangulation of a 3D point (Förstner ch. 39, corrected), with the
precision predicted by the rule of thumb of Förstner ch. 38 beside the achieved one.

Observations (each one group of two, tested together):

- a ray: projection centre Z_k (fixed) and observed direction d_k with its uncertainty. The
  error is represented minimally, in the tangent plane of the observed unit direction
  (2 DOF): with an orthonormal basis J_k of d_k⊥ the true direction is N(d_k + J_k e_k),
  e_k ~ N(0, Σ_k) (radians). Observation l_k = 0, model (gnomonic coordinates)

      f_k(X) = J_kᵀ (X − Z_k) / d_kᵀ (X − Z_k),      v_k = f_k(X̂) − 0,

  which is exactly e_k when X lies on the true ray, and needs the point in front of the centre
  (d_kᵀ(X − Z_k) > 0: the cheirality the distance criterion of (39.5)–(39.12) ignores).
  Linearised at the truth its normal matrix is Σ_k (I − d dᵀ)/(s_k² σ_k²) for isotropic σ_k,
  i.e. (39.17) with σ_dk = s_k σ_δk (39.21) and Σ = σ0² N⁻¹ ((39.19) prints σ0).
- a view: a known 3×4 projection matrix P_k = [H_k | h_k] and an observed image point x_k
  (pixels, 2×2 covariance): model f_k(X) = π(P_k X̃) (reprojection), the point in front when
  sign(det H_k)·(P_k X̃)_3 > 0 (negated for a mirrored image frame, det K < 0). Its ray:
  Z_k = −H_k⁻¹h_k (39.1), d_k = sign(det H_k)·N(H_k⁻¹x̃_k) (39.3 with the sign that points
  into the viewing direction).

Both kinds may be mixed. The Gauss–Markov model l + v = f(X) is solved as a Gauss–Helmert
model g = f(X) − y = 0 (B = −I, so v_g = v), by Gauss–Newton from the weighted ray midpoint
(39.12), (39.17), iterated with s_k = |X − Z_k| (39.21). (The Gauss–Helmert solver is used
because its convergence test also ends on exact data; ``fit_nonlinear``'s rounding floor is
relative to |f|, which is ≈ 0 for the reduced ray observations.)"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import linalg, stats

from ..covariance import ObservationCovariance
from ..errors import (
    DegenerateConfiguration,
    InvalidCovariance,
    InvalidInput,
    NotEnoughObservations,
)
from ..gauss_helmert import fit_gauss_helmert_blocks
from ..geometry import ModelGeometry
from ..groups import Groups
from ..manifolds import ParameterSpace, tangent_basis
from ..observation_block import ObservationBlock
from ..priors import ParameterPrior, attach_prior, prior_group, prior_prediction, split_prior
from ..problem import _PointRows
from ..propagation.common import finite_array
from ..result import EstimationResult, TestOptions
from .base import GeometryBlock, present


@dataclass(frozen=True)
class TriangulationGeometry(ModelGeometry):
    """A triangulated point: ``point`` (position, per-ray depths and distances, the parallax,
    the rule-of-thumb precision beside the achieved one); ``start``: the start."""

    model = "triangulation"
    block_names = ("point",)
    start: np.ndarray

PARAMETER_NAMES = ("X", "Y", "Z")
REPRESENTATION = ("Cartesian coordinates (X, Y, Z) of the point in the frame of the projection "
                  "centres and projection matrices. Observations (fitted, residuals, "
                  "diagnostics) per ray or view, rays first: a ray's two tangent components "
                  "of its direction error (radians, observed 0) in residual_basis of its "
                  "observed direction, a view's image point [u, v] (pixels)")


@dataclass
class RayObservation:
    """A ray from ``center`` in ``direction`` (any length > 0) with either ``sigma_angle``
    (isotropic angular standard deviation, radians) or ``direction_covariance`` (3×3
    covariance of the given direction vector; only its part across the direction matters)."""

    center: Sequence[float]
    direction: Sequence[float]
    sigma_angle: float | None = None
    direction_covariance: Sequence[Sequence[float]] | None = None


@dataclass
class ViewObservation:
    """An image point ``point`` = [u, v] of a camera with projection matrix ``P`` (3×4), with
    ``covariance`` (2×2) or ``sigma`` (isotropic); neither means σ = 1. The camera looks along
    the third row of sign(det H)·P (P ≅ K [R | t] with R ∈ SO(3) and K's diagonal positive, P
    of any sign); ``mirrored``: the image frame is left-handed (det K < 0, as Horn 6.5's
    camera), the camera looks along −sign(det H)·P."""

    P: Sequence[Sequence[float]]
    point: Sequence[float]
    sigma: float | None = None
    covariance: Sequence[Sequence[float]] | None = None
    mirrored: bool = False


@dataclass
class _Obs:
    kind: str                   # "ray" or "view"
    index: int                  # position within its list
    center: np.ndarray
    direction: np.ndarray       # unit, pointing from the centre into the viewing direction
    basis: np.ndarray           # 3×2 tangent basis of the direction (rays: of the residual)
    cov: np.ndarray             # 2×2 covariance of the observation (rays: tangent; views: px)
    dir_var: float              # mean variance of the direction across itself (rad²)
    sigma_rule: float           # angular precision for the rule of thumb (rad)
    observed: np.ndarray        # l_k (rays: 0, views: the image point)
    P: np.ndarray | None = None
    sign: float = 1.0

    @property
    def path(self) -> tuple:
        return ("rays" if self.kind == "ray" else "views", self.index)


def _covariance_2x2(C: np.ndarray, path: tuple, what: str) -> np.ndarray:
    C = 0.5 * (C + C.T)
    w = np.linalg.eigvalsh(C)
    if not w[0] > 1e-12 * max(w[1], 1e-300) or not w[0] > 0:
        raise InvalidCovariance(f"{what} is not positive definite (eigenvalues "
                                f"{w[0]:.3g}, {w[1]:.3g})", path=path)
    return C


def _ray(k: int, r: RayObservation) -> _Obs:
    path = ("rays", k)
    Z = finite_array(r.center, (*path, "center"), "center", (3,))
    d = finite_array(r.direction, (*path, "direction"), "direction", (3,))
    nd = float(np.linalg.norm(d))
    if not nd > 0:
        raise InvalidInput("the direction of the ray is the zero vector",
                           path=(*path, "direction"))
    d = d / nd
    J = tangent_basis(d)
    if (r.sigma_angle is None) == (r.direction_covariance is None):
        raise InvalidInput("give exactly one of sigma_angle and direction_covariance", path=path)
    if r.sigma_angle is not None:
        s = float(r.sigma_angle)
        if not (np.isfinite(s) and s > 0):
            raise InvalidCovariance(f"sigma_angle must be positive, got {s}",
                                    path=(*path, "sigma_angle"))
        C = s * s * np.eye(2)
    else:
        S = finite_array(r.direction_covariance, (*path, "direction_covariance"),
                         "direction_covariance", (3, 3))
        if np.max(np.abs(S - S.T)) > 1e-9 * (np.max(np.abs(S)) + 1e-300):
            raise InvalidCovariance("direction_covariance is not symmetric",
                                    path=(*path, "direction_covariance"))
        if np.linalg.eigvalsh(0.5 * (S + S.T))[0] < -1e-12 * np.max(np.abs(S)):
            raise InvalidCovariance("direction_covariance is not positive semi-definite",
                                    path=(*path, "direction_covariance"))
        # covariance of N(d) across d: J_⊥ Σ J_⊥ᵀ / |d|², in the tangent basis
        C = _covariance_2x2(J.T @ S @ J / nd**2, (*path, "direction_covariance"),
                            "the direction covariance across the direction")
    var = float(np.trace(C) / 2)
    return _Obs("ray", k, Z, d, J, C, var, np.sqrt(var), np.zeros(2))


def _view(k: int, v: ViewObservation) -> _Obs:
    path = ("views", k)
    P = finite_array(v.P, (*path, "P"), "P", (3, 4))
    x = finite_array(v.point, (*path, "point"), "point", (2,))
    if v.sigma is not None and v.covariance is not None:
        raise InvalidInput("give at most one of sigma and covariance", path=path)
    if v.covariance is not None:
        C = _covariance_2x2(finite_array(v.covariance, (*path, "covariance"), "covariance", (2, 2)),
                            (*path, "covariance"), "the image point covariance")
    else:
        s = 1.0 if v.sigma is None else float(v.sigma)
        if not (np.isfinite(s) and s > 0):
            raise InvalidCovariance(f"sigma must be positive, got {s}", path=(*path, "sigma"))
        C = s * s * np.eye(2)
    H, h = P[:, :3], P[:, 3]
    sv = np.linalg.svd(H, compute_uv=False)
    if not sv[-1] > 1e-12 * sv[0]:
        raise DegenerateConfiguration(
            "the left 3×3 block of P is singular: a camera with its projection centre at "
            "infinity (affine camera) gives no ray from a finite centre", path=(*path, "P"))
    sign = float(np.sign(np.linalg.det(H))) * (-1.0 if v.mirrored else 1.0)
    Z = -np.linalg.solve(H, h)                                   # (39.1)
    y = np.linalg.solve(H, np.r_[x, 1.0])
    d = sign * y / np.linalg.norm(y)                              # (39.3), into the view
    # direction covariance from the image point: ∂N(y)/∂x = (I − ddᵀ)/|y| H⁻¹[:, :2]
    G = (np.eye(3) - np.outer(d, d)) / np.linalg.norm(y) @ np.linalg.inv(H)[:, :2]
    J = tangent_basis(d)
    Cd = J.T @ G @ C @ G.T @ J
    # rule of thumb: σ_α = σ_x'/c with c the principal distance of P (Förstner 38.5.3)
    K = linalg.rq(H)[0]
    K = K / K[2, 2]
    c = float(np.sqrt(abs(K[0, 0] * K[1, 1])))
    sigma_rule = float(np.sqrt(np.trace(C) / 2)) / c
    return _Obs("view", k, Z, d, J, C, float(np.trace(Cd) / 2), sigma_rule, x, P=P, sign=sign)


def _depths(obs: list[_Obs], X: np.ndarray) -> np.ndarray:
    """Signed depth of X along each ray (views: ±sign(det H)·(P X̃)_3 / |H_3|, i.e. the
    distance in front of the camera along its viewing direction)."""
    out = np.empty(len(obs))
    for i, o in enumerate(obs):
        if o.kind == "ray":
            out[i] = o.direction @ (X - o.center)
        else:
            out[i] = o.sign * (o.P[2] @ np.r_[X, 1.0]) / np.linalg.norm(o.P[2, :3])
    return out


def projection_model(obs: list[_Obs]):
    """f(X) (n×2) and ∂f/∂X (n×2×3). Finite on both sides of a centre (a point behind a ray
    is projected through the antipodal direction), so an iteration may pass there; the
    cheirality of the estimate is checked afterwards."""
    rays = [i for i, o in enumerate(obs) if o.kind == "ray"]
    views = [i for i, o in enumerate(obs) if o.kind == "view"]
    Zr = np.array([obs[i].center for i in rays]).reshape(-1, 3)
    Dr = np.array([obs[i].direction for i in rays]).reshape(-1, 3)
    Br = np.array([obs[i].basis for i in rays]).reshape(-1, 3, 2)
    Pv = np.array([obs[i].P for i in views]).reshape(-1, 3, 4)

    def parts(X: np.ndarray):
        u = X - Zr
        den = np.einsum("ki,ki->k", Dr, u)
        fr = np.einsum("kij,ki->kj", Br, u) / den[:, None]
        q = Pv @ np.r_[X, 1.0]
        fv = q[:, :2] / q[:, 2:3]
        return den, fr, q, fv

    def f(X: np.ndarray) -> np.ndarray:
        _, fr, _, fv = parts(X)
        out = np.empty((len(obs), 2))
        out[rays], out[views] = fr, fv
        return out

    def jac(X: np.ndarray) -> np.ndarray:
        den, fr, q, fv = parts(X)
        out = np.empty((len(obs), 2, 3))
        out[rays] = (np.swapaxes(Br, 1, 2) - fr[:, :, None] * Dr[:, None, :]) / den[:, None, None]
        out[views] = (Pv[:, :2, :3] - fv[:, :, None] * Pv[:, 2:3, :3]) / q[:, 2, None, None]
        return out

    return f, jac


def observation_covariance(obs: list[_Obs]) -> ObservationCovariance:
    """The 2×2 blocks of the rays' and views' observations, one group per ray or view."""
    n = len(obs)
    return ObservationCovariance("blocks", 2 * n, blocks={2: np.array([o.cov for o in obs])},
                                 groups=Groups.uniform(n, 2))


def triangulation_block(obs: list[_Obs], path: tuple = ("observed",),
                        covariance: ObservationCovariance | None = None) -> ObservationBlock:
    """g_k(X, y_k) = f_k(X) − y_k = 0: a Gauss–Markov model written as Gauss–Helmert (B = −I),
    so that v_g = v = fitted − observed and the constraint groups are the observations (one
    group of two per ray or view). ``covariance``: instead of the observations' own."""
    f, jac = projection_model(obs)
    n = len(obs)
    cov = observation_covariance(obs) if covariance is None else covariance
    minus_identity = np.broadcast_to(-np.eye(2), (n, 2, 2))
    return ObservationBlock(lambda x, Y: f(x) - Y, lambda x, Y: jac(x),
                            lambda x, Y: minus_identity, np.array([o.observed for o in obs]),
                            cov, path)


def ray_midpoint(centers: np.ndarray, directions: np.ndarray,
                 weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted point nearest to the rays (39.12) with W_k = w_k (I − d_k d_kᵀ) (39.17)."""
    w = np.ones(len(centers)) if weights is None else np.asarray(weights, dtype=float)
    W = w[:, None, None] * (np.eye(3) - np.einsum("ki,kj->kij", directions, directions))
    N = W.sum(axis=0)
    return np.linalg.solve(N, np.einsum("kij,kj->i", W, centers))


def _start(obs: list[_Obs]) -> np.ndarray:
    """(39.12) with W_k = (I − ddᵀ)/(s_k² σ_k²), s_k = 1 first, then s_k = |X − Z_k| twice
    (39.21: 'only a second iteration is necessary' for errors below 0.01 rad)."""
    Zc = np.array([o.center for o in obs])
    D = np.array([o.direction for o in obs])
    var = np.array([o.dir_var for o in obs])
    s2 = np.ones(len(obs))
    X = ray_midpoint(Zc, D, 1.0 / (s2 * var))
    for _ in range(2):
        s2 = np.maximum(np.sum((X - Zc) ** 2, axis=1), 1e-300)
        X = ray_midpoint(Zc, D, 1.0 / (s2 * var))
    return X


def _parallax(obs: list[_Obs], chunk: int = 64) -> dict:
    """Largest pairwise angle between the rays, and the pair whose angle is most significant,
    γ_ij/√(σ_i² + σ_j²). Angles from chords, γ = 2 asin(|d_i − d_j|/2) (accurate for tiny
    angles); rows in chunks, so memory stays O(chunk·n)."""
    D = np.array([o.direction for o in obs])
    var = np.array([o.dir_var for o in obs])
    n = len(obs)
    best_g, best_r = (-1.0, 0, 1), (-1.0, 0, 1)
    for i0 in range(0, n, chunk):
        rows = slice(i0, min(i0 + chunk, n))
        chord = np.linalg.norm(D[rows, None, :] - D[None, :, :], axis=2)
        gamma = 2.0 * np.arcsin(np.minimum(chord / 2.0, 1.0))
        ratio = gamma / np.sqrt(var[rows, None] + var[None, :])
        upper = np.arange(i0, rows.stop)[:, None] < np.arange(n)[None, :]
        gamma, ratio = np.where(upper, gamma, -1.0), np.where(upper, ratio, -1.0)
        k = np.unravel_index(int(np.argmax(gamma)), gamma.shape)
        if gamma[k] > best_g[0]:
            best_g = (float(gamma[k]), i0 + int(k[0]), int(k[1]))
        k = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        if ratio[k] > best_r[0]:
            best_r = (float(ratio[k]), i0 + int(k[0]), int(k[1]))
    _, i, j = best_r
    chord = np.linalg.norm(D[i] - D[j])
    g_ij = 2.0 * np.arcsin(min(chord / 2.0, 1.0))
    return {"max_angle": best_g[0],
            "max_angle_between": [_label(obs[best_g[1]]), _label(obs[best_g[2]])],
            "max_significance": best_r[0],
            "most_significant_between": [_label(obs[i]), _label(obs[j])],
            "angle_of_most_significant": float(g_ij),
            "std_of_most_significant": float(np.sqrt(var[i] + var[j]))}


def _label(o: _Obs) -> str:
    return f"{'rays' if o.kind == 'ray' else 'views'}[{o.index}]"


def _ratio(a: float, b: float | None) -> float | None:
    return float(a / b) if b else None


def rule_of_thumb(X: np.ndarray, centers: np.ndarray, sigma_angle: np.ndarray,
                  covariance: np.ndarray | None = None, empirical_factor: float | None = None
                  ) -> dict:
    """The precision predicted by the rules of thumb of Förstner ch. 38 for the actual
    configuration, in the frame of the viewing direction e = N(Z̄ − X) towards the weighted
    centroid Z̄ of the centres (weights w_k = 1/σ_α,k², (38.7)–(38.10); σ_α² = T/Σw):

    - ``planar`` (38.14), for centres spread across the viewing direction (nadir blocks):
      Z² = Σw ((Z_k − X)·e)²/Σw, S² = Σw |(I − eeᵀ)(Z_k − Z̄)|²/Σw (38.12),
      σ_lateral = Z σ_α/√T, σ_depth = (Z/S) σ_lateral. Exact for nadir views (R = I, common
      height, point near the principal points; (38.5)–(38.8) corrected as in the notes).
    - ``cap`` (38.32)–(38.37), for centres evenly on a spherical cap around the point:
      Z² = Σw s_k²/Σw (s_k = |Z_k − X|), c = cos(δ/2) of the equivalent cap, whose mean
      sin²φ = (2 − c − c²)/3 (38.35) equals the weighted mean over the rays' angles φ_k to e;
      σ_depth = √3/√T · Z σ_α / √(2 − c − c²) ((38.37) with the square root Förstner omits),
      σ_lateral = √(6/(T(4 + c + c²))) Z σ_α (38.35).

    With ``covariance`` the achieved standard deviations along e and across it (RMS of the two
    lateral directions) are given beside, with their ratio to each prediction."""
    w = 1.0 / np.asarray(sigma_angle, dtype=float) ** 2
    T = len(centers)
    Zbar = w @ centers / w.sum()
    e = Zbar - X
    D = centers - X
    s2 = np.sum(D * D, axis=1)
    if np.linalg.norm(e) <= 1e-9 * np.sqrt(s2.max()):
        # centres all around the point: take the weakest direction of N = Σ w(I − ddᵀ)/s²
        Dn = D / np.sqrt(s2)[:, None]
        N = np.einsum("k,kij->ij", w / s2, np.eye(3) - np.einsum("ki,kj->kij", Dn, Dn))
        e = np.linalg.eigh(N)[1][:, 0]
    e = e / np.linalg.norm(e)
    Pperp = np.eye(3) - np.outer(e, e)
    sig = float(np.sqrt(T / w.sum()))
    Zp = float(np.sqrt(w @ (D @ e) ** 2 / w.sum()))
    S = float(np.sqrt(w @ np.sum(((centers - Zbar) @ Pperp) ** 2, axis=1) / w.sum()))
    lat_p = Zp * sig / np.sqrt(T)
    planar = {"distance_Z": Zp, "spread_S": S, "lateral": float(lat_p),
              "depth": float(Zp / S * lat_p) if S > 0 else None,
              "formula": "Förstner (38.14): sigma_lateral = Z sigma_angle/sqrt(T), sigma_depth = "
                         "(Z/S) sigma_lateral; Z = RMS distance of the centres from the point "
                         "along depth_direction, S = RMS distance of the centres from their "
                         "centroid across it (38.12)"}
    Zc = float(np.sqrt(w @ s2 / w.sum()))
    sin2 = np.sum(np.cross(D, e) ** 2, axis=1) / s2
    m = float(w @ sin2 / w.sum())                     # mean sin²φ = (2 − c − c²)/3 (38.35)
    c = (-1.0 + np.sqrt(9.0 - 12.0 * m)) / 2.0 if m <= 0.75 else None
    cap = {"radius_Z": Zc,
           "angular_diameter": float(2 * np.arccos(np.clip(c, -1, 1))) if c is not None
           else None,
           "lateral": float(Zc * sig / np.sqrt(T * (1.0 - m / 2.0))),
           "depth": float(Zc * sig / np.sqrt(T * m)) if m > 0 else None,
           "formula": "Förstner (38.37) corrected (square root): sigma_depth = sqrt(3/T) Z "
                      "sigma_angle / sqrt(2 - cos(delta/2) - cos^2(delta/2)), and from (38.35)"
                      " sigma_lateral = sqrt(6/(T (4 + cos(delta/2) + cos^2(delta/2)))) Z "
                      "sigma_angle; Z = RMS range of the centres, delta = the angular diameter "
                      "of the equivalent evenly covered cap, whose mean sin^2 of the angle to "
                      "depth_direction, (2 - cos(delta/2) - cos^2(delta/2))/3, equals that of "
                      "the rays (null where no cap has it)"}
    out = {"depth_direction": e, "T": T, "sigma_angle": sig, "planar": planar, "cap": cap,
           "description": "rules of thumb of Förstner ch. 38 beside the achieved precision: planar "
                          "for centres spread across the viewing direction, cap for centres "
                          "evenly on a sphere around the point; sigma_angle = RMS angular "
                          "precision (for views sigma_image / principal distance); lateral = "
                          "RMS of the two directions across depth_direction"}
    if covariance is not None:
        C = np.asarray(covariance, dtype=float)
        a_depth = float(np.sqrt(max(e @ C @ e, 0.0)))
        a_lat = float(np.sqrt(max(np.trace(Pperp @ C @ Pperp) / 2, 0.0)))
        out["achieved"] = {"lateral": a_lat, "depth": a_depth}
        if empirical_factor is not None:
            f = float(np.sqrt(empirical_factor))
            out["achieved_empirical"] = {"lateral": a_lat * f, "depth": a_depth * f}
        for rule in (planar, cap):
            rule["ratio_achieved_to_predicted"] = {"lateral": _ratio(a_lat, rule["lateral"]),
                                                   "depth": _ratio(a_depth, rule["depth"])}
    return out


def ray_observations(rays, views) -> list[_Obs]:
    """The rays, then the views, as observations of the point (two direction components
    each)."""
    obs = [_ray(k, r) for k, r in enumerate(rays or [])]
    obs += [_view(k, v) for k, v in enumerate(views or [])]
    return obs


def triangulate(rays: Sequence[RayObservation] | None = None,
                views: Sequence[ViewObservation] | None = None, *,
                start: Sequence[float] | None = None, options: TestOptions | None = None,
                parameters_of_interest: Sequence[str | int] | None = None,
                max_iterations: int = 100, tolerance: float = 1e-8) -> EstimationResult:
    """The maximum-likelihood point from ``rays`` and/or ``views`` (each one group of two
    observations) with covariance, self-diagnosis per ray, and ``geometry``:
    the point, per-ray depths and distances, the parallax, and the rule-of-thumb precision
    (Förstner ch. 38) beside the achieved one. Degenerate configurations (parallel rays, zero
    baseline, a point behind a camera) raise ``DegenerateConfiguration``."""
    return triangulate_observations(ray_observations(rays, views),
                                    ("rays",) if rays else ("views",), start=start,
                                    options=options,
                                    parameters_of_interest=parameters_of_interest,
                                    max_iterations=max_iterations, tolerance=tolerance)


def triangulate_observations(obs: list[_Obs], path: tuple, *,
                             start: Sequence[float] | None = None,
                             options: TestOptions | None = None,
                             parameters_of_interest: Sequence[str | int] | None = None,
                             max_iterations: int = 100, tolerance: float = 1e-8,
                             covariance: ObservationCovariance | None = None,
                             priors: ParameterPrior | None = None) -> EstimationResult:
    """``triangulate`` of prepared observations (``ray_observations``); ``path`` names them in
    errors, ``covariance`` replaces theirs (a strategy's rescaled one), ``priors``: a prior on
    X, Y and/or Z, one more group after the observations (``engine.priors``)."""
    if len(obs) < 2:
        raise NotEnoughObservations(f"a triangulation needs at least 2 rays or views, got "
                                    f"{len(obs)}", path=path)
    opts = options or TestOptions()
    par = _parallax(obs)
    k_crit = float(stats.norm.isf(opts.alpha / 2))
    centers = np.array([o.center for o in obs])
    spread = float(np.max(np.linalg.norm(centers - centers.mean(axis=0), axis=1)))
    scale = float(max(np.max(np.abs(centers)), 1.0))
    if spread <= 1e-12 * scale:
        raise DegenerateConfiguration(
            f"zero baseline: all {len(obs)} projection centres coincide (at "
            f"{np.round(centers[0], 9).tolist()}), so only the direction of the point is "
            f"observed and its depth is undetermined (largest parallax angle "
            f"{par['max_angle']:.3g} rad)", path=path,
            parallax_angle=par["max_angle"])
    if par["max_significance"] < k_crit:
        a, b = par["most_significant_between"]
        raise DegenerateConfiguration(
            f"the rays are parallel within their precision: the point is at infinity or its "
            f"depth is undetermined. The largest parallax angle, {par['max_angle']:.3g} rad, "
            f"is not significant: the most significant one, "
            f"{par['angle_of_most_significant']:.3g} rad between {a} and {b}, is "
            f"{par['max_significance']:.3g} times its standard deviation "
            f"{par['std_of_most_significant']:.3g} rad (critical value {k_crit:.3g})",
            path=path, parallax_angle=par["max_angle"],
            parallax_significance=par["max_significance"])
    X0 = _start(obs) if start is None else finite_array(start, ("start",), "start", (3,))
    depth0 = _depths(obs, X0)
    if np.any(depth0 <= 0):
        i = int(np.argmin(depth0))
        raise DegenerateConfiguration(
            f"the point nearest to the rays, {np.round(X0, 6).tolist()}, lies behind "
            f"{_label(obs[i])} (depth {depth0[i]:.4g} along its viewing direction): the rays do "
            "not meet in front of their centres (diverging rays, or a direction pointing away "
            "from the point)", path=obs[i].path, depth=float(depth0[i]))
    result = fit_gauss_helmert_blocks([triangulation_block(obs, covariance=covariance)], X0,
                                      parameter_names=list(PARAMETER_NAMES),
                                      parameters_of_interest=parameters_of_interest,
                                      options=options, max_iterations=max_iterations,
                                      tolerance=tolerance, priors=priors)
    depth = _depths(obs, result.values)
    if np.any(depth <= 0):
        i = int(np.argmin(depth))
        raise DegenerateConfiguration(
            f"the estimated point {np.round(result.values, 6).tolist()} lies behind "
            f"{_label(obs[i])} (depth {depth[i]:.4g}): the rays do not meet in front of their "
            "centres", path=obs[i].path, depth=float(depth[i]))
    X = result.values
    result.geometry = TriangulationGeometry(
        blocks=present(_geometry(obs, X, result, par), result),
        parameter_representation=REPRESENTATION, start=np.asarray(X0, dtype=float))
    return result


def _geometry(obs: list[_Obs], X: np.ndarray, result: EstimationResult, par: dict
              ) -> list[GeometryBlock]:
    depth = _depths(obs, X)
    per_ray = []
    for o, dep in zip(obs, depth, strict=True):
        u = X - o.center
        s = float(np.linalg.norm(u))
        entry = {"observation": _label(o), "center": o.center, "direction": o.direction,
                 "range": s, "depth": float(dep), "in_front": bool(dep > 0),
                 "distance_to_ray": float(np.linalg.norm(np.cross(o.direction, u))),
                 "angle": float(np.arctan2(np.linalg.norm(np.cross(o.direction, u)),
                                           o.direction @ u))}
        if o.kind == "ray":
            entry["residual_basis"] = o.basis
        per_ray.append(entry)
    C = result.covariance_theoretical
    N = np.linalg.inv(C)
    ev = np.linalg.eigvalsh(0.5 * (N + N.T))
    vf = result.variance_factor.estimate
    precision = rule_of_thumb(X, np.array([o.center for o in obs]),
                              np.array([o.sigma_rule for o in obs]), C, vf)
    rep = (f"{REPRESENTATION}; covariance order [X, Y, Z]. Residuals of a ray are its tangent "
           "components (radians) in residual_basis of the observed direction, of a view the "
           "reprojection error (pixels)")
    point = GeometryBlock("point", [("position", 3)], X.copy(), np.eye(3), rep, extra={
        "rays": per_ray, "parallax": par, "normal_matrix_eigenvalues": ev,
        "condition": float(ev[-1] / ev[0]), "precision": precision,
        "all_in_front": bool(np.all(depth > 0))})
    return [point]


class TriangulationProblem(_PointRows):
    """The triangulation as an ``engine.problem.Problem``: one group of two per ray or view
    (rays first), so that data snooping, robust estimation, priors, variance components and
    the Monte Carlo check of the dispatcher apply. Re-estimates start from the weighted ray
    midpoint of the kept rays (or ``start``)."""

    def __init__(self, rays: Sequence[RayObservation] | None = None,
                 views: Sequence[ViewObservation] | None = None, *,
                 start: Sequence[float] | None = None, options: TestOptions | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 max_iterations: int = 100, priors: ParameterPrior | None = None) -> None:
        self.obs = ray_observations(rays, views)
        self.path = ("rays",) if rays else ("views",)
        n = len(self.obs)
        if n < 2:
            raise NotEnoughObservations(f"a triangulation needs at least 2 rays or views, got "
                                        f"{n}", path=self.path)
        self.groups = Groups.uniform(n, 2)
        self.cov = observation_covariance(self.obs)
        self.common = {"start": start, "options": options,
                       "parameters_of_interest": parameters_of_interest,
                       "max_iterations": max_iterations}
        attach_prior(self, priors, list(PARAMETER_NAMES), options)

    def _estimate(self, cov, groups, obs):
        cov, groups, obs, prior = split_prior(self, cov, groups, obs)
        rows = range(len(self.obs)) if obs is None else obs[::2] // 2
        kept = [self.obs[int(i)] for i in rows]
        return self._remember(triangulate_observations(kept, self.path, covariance=cov,
                                                       priors=prior, **self.common),
                              len(kept), prior)

    def predict(self, result, g):
        """Ray or view g (not used in ``result``) against the point: w = f_g(X̂) − y_g, D(w) =
        Σ_g + J Σ_X̂X̂ Jᵀ (Förstner 6.5.1, first order; J = ∂f_g/∂X)."""
        if g == prior_group(self):
            return prior_prediction(self.prior, self.prior_names, result)
        o = self.obs[int(g)]
        f, jac = projection_model([o])
        X = np.asarray(result.values, dtype=float)
        return self._point_test(result, g, ParameterSpace.euclidean_space(3), X,
                                f(X)[0] - o.observed, -np.eye(2), jac(X)[0])

    def _set_observations(self, values):
        V = values.reshape(-1, 2)
        self.obs = [replace(o, observed=v.copy()) for o, v in zip(self.obs, V, strict=True)]

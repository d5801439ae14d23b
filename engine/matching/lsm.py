"""Least squares matching of two image patches (Förstner ch. 27, 28) with an honest covariance.

Model, in the patch coordinates of ``engine.matching.patches`` (x = col, y = row, origin at
the patch centre), T maps patch-1 coordinates into patch 2: T(x) = A x + t.

* ``asymmetric`` (ALSM, Förstner (27.12)–(27.13), (27.53)–(27.74)): on the pixel grid x_i of
  patch 1, e_i = g₂(T(x_i)) − (a g₁(x_i) + b) = 0 + noise; patch 2 is interpolated.
* ``symmetric`` (Sym-LSM, Förstner ch. 28, (28.1)–(28.13)): both patches move half-way. The
  half transformation B(x) = M x + c with B∘B = T (A = M², t = (M + I) c, (28.26)) and the
  half radiometry f = s g + τ (a = s², b = τ(1 + s), (28.27)). On the pixel grid x_i of the
  middle frame, e_i = (g₂(B x_i) − τ)/s − (s g₁(B⁻¹ x_i) + τ): the unknown mean signal f of
  (28.9)–(28.13) eliminated, so the redundancy is K − U (≈ (28.24) K_g + K_h − (U + √(K_gK_h))).
  Swapping the patches gives exactly the negated residuals at the inverse parameters, hence
  exactly the inverse estimate.

Parameter sets: ``shift`` (tx, ty; A fixed at the approximation A₀), ``shift_scale``
(tx, ty, scale: A = scale·A₀), ``affine`` (a11, a21, a12, a22, tx, ty: column-wise vec, Förstner
(26.2)/(28.4)); plus ``contrast`` a and ``brightness`` b unless radiometry is off (a = 1, b = 0).
In symmetric mode the estimated parameters are the half ones; the result reports the full ones
with the covariance propagated through the squaring (28.28)–(28.29).

Estimating equation: Σ_i (J_s,i e_i − E[J_s,i e_i]) / D_i = 0, solved by Newton steps with
B = J_sᵀ W J_n (J_n = ∂e/∂θ from the interpolants' gradients). J_s takes the geometric columns
from Gaussian-derivative gradients (σ = 1 px) interpolated like the grey values — of the
template on its own grid (asymmetric: ∇g₂(T x) = a A⁻ᵀ∇g₁(x) at the solution), of the mean
signal of both warped patches (symmetric, (27.69)/(28.18)). Their noise is uncorrelated with
the residual's at the same point (antisymmetric kernel) and 12× smaller than that of the
interpolant's own gradient, whose product with the interpolated noise of e would otherwise
pull the shift towards half pixels and inflate the true variance beyond the reported one
(measured: +30 … 100 % at σ_n/σ_∇g ≈ 0.2). The radiometric columns are exact; their
errors-in-variables expectation (aσ₁² for the contrast) is removed. Noise-free data give the
exact solution whatever J_s is.

Interpolation-aware variances (ch. 27.7, with the errata): interpolating white noise of σ²
gives variance q² σ² (q² = Σ w², (27.140), (28.102)) and correlations between neighbouring
interpolated values (27.223). The weights use D(e_i) = α₂² σ₂² q²₂ᵢ + α₁² σ₁² q²₁ᵢ (27.74), so
that σ̂0² is unbiased; the correlations (≤ ½, neglected in the notes) are kept in the covariance
of the estimate by the sandwich Σ = B⁻¹ (J_sᵀ W Σ_ee W J_s) B⁻ᵀ with Σ_ee = Σ_k α_k² σ_k² Φ_k Φ_kᵀ
(Φ_k the sparse interpolation matrix, never formed densely; O(K·S·U)), and in the effective
redundancy R_eff = E(Ω) = K − 2 tr(B⁻¹ J_sᵀWΣ_eeWJ_n) + tr(J_nᵀWJ_n Σ) of σ̂0² = Ω / R_eff.
Without them (``interpolation_aware=False``: D(e_i) = α₂²σ₂² + α₁²σ₁², Σ = B⁻¹ J_sᵀWJ_s B⁻ᵀ,
R = K − U) σ̂0² is biased low.

A dedicated Gauss–Newton loop rather than ``engine.gauss_markov.fit_nonlinear``: the
observations themselves (the resampled grey values), their weights (q² depends on the
sub-pixel position, α on the contrast) and the set of pixels in the overlap all change with
the parameters at every iteration, and ch. 28 prescribes its own stopping rule
(max_u |Δθ_u|/σ_θu < 0.1) and freezing of the overlap (< 0.5 σ). The linear algebra is the
engine's (``LeastSquaresFactor``: QR, rank test naming the undetermined combinations), the
variance factor test is ``engine.stats.variance_factor_test``."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, NoReturn

import numpy as np
from scipy import linalg, ndimage, optimize, stats

from ..covariance import build_covariance
from ..deadline import check_deadline
from ..diagnostics import diagnose_groups, summarize
from ..errors import (
    ComputeLimitExceeded,
    DegenerateConfiguration,
    EngineError,
    InvalidInput,
    NotConverged,
    RankDeficient,
)
from ..groups import Groups
from ..linalg import LeastSquaresFactor
from ..propagation.common import finite_array
from ..result import StatisticalTest, Summary, VarianceFactor
from ..stats import TestLevels, variance_factor_test
from . import patches as pt

GEOMETRIC = {"shift": ["tx", "ty"], "shift_scale": ["tx", "ty", "scale"],
             "affine": ["a11", "a21", "a12", "a22", "tx", "ty"]}
RADIOMETRIC = ["contrast", "brightness"]
MODES = ("asymmetric", "symmetric")
MIN_SIZE = 5
MIN_OVERLAP = 25
MAX_GREY = 1e12
MAX_PIXELS = 512 * 512
TEXTURE_FACTOR = 2.0
MAX_REFREEZE = 3
UNFREEZE_RATIO = 3.0
COARSE_LEVELS = (4.0, 2.0, 1.0)
COARSE_ITERATIONS = 10
COARSE_STOP_SHIFT = 0.05     # a coarse level stops at steps below 0.05 σ_level px
COARSE_STOP = 0.5
SWITCH_RATIO = 1.0
COARSE_SKIP_RADIUS = 1.0    # px: no coarse levels when the NCC peak is this near the start
COARSE_SKIP_NCC = 0.5       # … and correlates better than this
SEARCH_MAX_DISTORTION = 0.25
SEARCH_RADIUS = 1.5
SEARCH_MARGIN = 0.05
MIN_NOISE_REDUNDANCY = 50
NOISE_EXCESS = 1.5
CONTRAST_Z = float(stats.norm.isf(0.001))   # one-sided test of contrast > 0
INDEFINITE_TOL = 0.02
MAX_CONDITION = 1e6


def affine_from_keypoints(scale1: float, orientation1: float, scale2: float,
                          orientation2: float) -> np.ndarray:
    """Approximate A = (s₂/s₁) R(φ₂ − φ₁) from two keypoints (Förstner ch. 29.7), R(φ) =
    [[cos φ, −sin φ], [sin φ, cos φ]] in the patch coordinates (x right, y down: a positive
    angle turns x towards y). The patches are centred on the keypoints, so t = 0."""
    for v, name in ((scale1, "scale1"), (scale2, "scale2")):
        if not (np.isfinite(v) and v > 0):
            raise InvalidInput(f"keypoint {name} must be positive", path=("approximate",
                                                                          "keypoints", name))
    d = orientation2 - orientation1
    return (scale2 / scale1) * np.array([[np.cos(d), -np.sin(d)], [np.sin(d), np.cos(d)]])


# -- geometric parameterisation ---------------------------------------------------------------

def _generators(kind: str, M0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dM/dp_k (U_g×2×2) and dc/dp_k (U_g×2); M and c are linear in p."""
    if kind == "shift":
        GM = np.zeros((2, 2, 2))
        Gc = np.eye(2)
    elif kind == "shift_scale":
        GM = np.stack([np.zeros((2, 2)), np.zeros((2, 2)), M0])
        Gc = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    else:
        GM = np.zeros((6, 2, 2))
        GM[0, 0, 0] = GM[1, 1, 0] = GM[2, 0, 1] = GM[3, 1, 1] = 1.0
        Gc = np.zeros((6, 2))
        Gc[4, 0] = Gc[5, 1] = 1.0
    return GM, Gc


def _transform(kind: str, p: np.ndarray, M0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if kind == "shift":
        return M0.copy(), p[:2].copy()
    if kind == "shift_scale":
        return p[2] * M0, p[:2].copy()
    return np.array([[p[0], p[2]], [p[1], p[3]]]), p[4:6].copy()


def _start_geometric(kind: str, M: np.ndarray, c: np.ndarray) -> np.ndarray:
    if kind == "shift":
        return c.copy()
    if kind == "shift_scale":
        return np.array([c[0], c[1], 1.0])
    return np.array([M[0, 0], M[1, 0], M[0, 1], M[1, 1], c[0], c[1]])


def smooth_gradient(images: tuple[np.ndarray, np.ndarray], smp: pt.Samples) -> np.ndarray:
    """The gradient images interpolated with the weights of ``smp`` (K×2)."""
    return np.column_stack([np.einsum("ks,ks->k", smp.weights, im.ravel()[smp.index])
                            for im in images])


def half_transformation(A: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """B with B∘B = T: M = A^{1/2} (principal root, real), c = (M + I)⁻¹ t (Förstner ch. 28,
    Algorithm 5, step 1; the requirement is det A > 0 and a real root, errata (28.6.5))."""
    if np.linalg.det(A) <= 0:
        raise DegenerateConfiguration("the approximate affinity has det(A) <= 0 (a mirror "
                                      "image): no symmetric half transformation",
                                      path=("approximate",))
    M = linalg.sqrtm(A)
    if np.iscomplexobj(M):
        if np.max(np.abs(M.imag)) > 1e-9 * max(1.0, np.max(np.abs(M.real))):
            raise DegenerateConfiguration("the approximate affinity has no real square root "
                                          "(rotation by about 180°)", path=("approximate",))
        M = M.real
    return M, np.linalg.solve(M + np.eye(2), t)


def full_parameters(kind: str, radiometric: bool, theta: np.ndarray, M0: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric mode: the full parameters ψ (same names as the half ones θ) and J = ∂ψ/∂θ,
    Förstner (28.26)–(28.28): A = M², t = (M + I) c, scale = σ², a = s², b = τ(1 + s)."""
    ug = len(GEOMETRIC[kind])
    M, c = _transform(kind, theta[:ug], M0)
    GM, Gc = _generators(kind, M0)
    A, t = M @ M, (M + np.eye(2)) @ c
    J = np.zeros((theta.size, theta.size))
    if kind == "affine":
        psi_g = np.array([A[0, 0], A[1, 0], A[0, 1], A[1, 1], t[0], t[1]])
        for k in range(ug):
            dA = GM[k] @ M + M @ GM[k]
            dt = GM[k] @ c + (M + np.eye(2)) @ Gc[k]
            J[:ug, k] = [dA[0, 0], dA[1, 0], dA[0, 1], dA[1, 1], dt[0], dt[1]]
    else:
        psi_g = np.r_[t, [theta[2] ** 2]] if kind == "shift_scale" else t
        for k in range(ug):
            J[:2, k] = GM[k] @ c + (M + np.eye(2)) @ Gc[k]
        if kind == "shift_scale":
            J[2, 2] = 2 * theta[2]
    if not radiometric:
        return psi_g, J
    s, tau = theta[ug], theta[ug + 1]
    J[ug, ug] = 2 * s
    J[ug + 1, ug] = tau
    J[ug + 1, ug + 1] = 1 + s
    return np.r_[psi_g, s * s, tau * (1 + s)], J


# -- evaluation -------------------------------------------------------------------------------

@dataclass
class _Evaluation:
    valid: np.ndarray
    e: np.ndarray
    J: np.ndarray
    Jn: np.ndarray
    var: np.ndarray
    bias: np.ndarray
    s1: pt.Samples | None
    s2: pt.Samples
    alpha1: float
    alpha2: float
    a1: np.ndarray | None = None      # δJ_s,iu = a1_iu·(∇_s n₁)(p1_i) + a2_iu·(∇_s n₂)(p2_i)
    a2: np.ndarray | None = None      # (K×U_g×2; the geometric columns' noise)
    dp1: np.ndarray | None = None     # ∂p1/∂θ_u, ∂p2/∂θ_u (K×U_g×2): δJ_n,iv = α₂ ∇n₂·dp2 −
    dp2: np.ndarray | None = None     # α₁ ∇n₁·dp1 (the interpolants' gradients)


@dataclass
class MatchResult:
    """Everything ``match`` returns. Covariances are labelled: ``covariance_theoretical``
    (σ0² = 1, the stated noise) and ``covariance_empirical`` (× σ̂0²)."""

    mode: str
    parameter_set: str
    radiometric: bool
    interpolation: str
    interpolation_aware: bool
    names: list[str]
    values: np.ndarray
    covariance_theoretical: np.ndarray
    covariance_empirical: np.ndarray
    A: np.ndarray
    t: np.ndarray
    contrast: float
    brightness: float
    variance_factor: float
    omega: float
    redundancy: int
    redundancy_effective: float
    variance_factor_test: StatisticalTest
    n_observations: int
    sigma_n: tuple[float, float]
    noise: list[dict[str, Any]]
    stopping: dict[str, Any]
    history: list[dict[str, Any]]
    half: dict[str, Any] | None = None
    point_covariance_theoretical: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))
    point_covariance_empirical: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))
    residuals: dict[str, Any] = field(default_factory=dict)
    summary: Summary | None = None
    ambiguity: Any = None
    start: dict[str, Any] = field(default_factory=dict)
    noise_from_residuals: bool = False

    @property
    def verdict(self) -> str | None:
        """The summary's verdict (None without a summary)."""
        return None if self.summary is None else self.summary.verdict


def as_patch(value: Any, path: tuple) -> np.ndarray:
    """A grey-value patch as a finite 2-D float array (rows × columns), size-checked."""
    g = finite_array(value, path, "a patch (rows of grey values)", (None, None))
    if g.size > MAX_PIXELS:
        raise ComputeLimitExceeded(f"a patch may have at most {MAX_PIXELS} pixels, got "
                                   f"{g.shape[0]}×{g.shape[1]}", path=path)
    if min(g.shape) < MIN_SIZE:
        raise InvalidInput(f"a patch needs at least {MIN_SIZE}×{MIN_SIZE} pixels, got "
                           f"{g.shape[0]}×{g.shape[1]}", path=path)
    big = np.abs(g) > MAX_GREY
    if big.any():
        i, j = map(int, np.argwhere(big)[0])
        raise InvalidInput(f"grey values must lie within ±{MAX_GREY:g}", path=(*path, i, j))
    return g


def texture_check(patch: np.ndarray, sigma: float, names: list[str], path: tuple) -> None:
    """Refuse a patch whose gradients cannot determine the shift: the eigenvalues λ of the
    structure tensor Σ∇g∇gᵀ must exceed TEXTURE_FACTOR × the pure-noise expectation
    K σ_n² Σd² (Σd² = ½ for central differences). A constant patch determines no geometric
    parameter (nor the contrast); a 1-D texture (an edge, stripes) not the shift along it."""
    G = pt.gradient_on_grid(patch)
    S = G.T @ G
    noise = TEXTURE_FACTOR * len(G) * sigma * sigma * pt.CENTRAL_DIFFERENCE_NOISE
    lam, vec = np.linalg.eigh(S)
    tiny = 1e-12 * max(1.0, float(np.max(np.abs(patch)))) ** 2 * len(G)
    if lam[1] <= max(noise, tiny):
        geometric = [n for n in names if n not in ("brightness",)]
        raise RankDeficient("too little texture: the patch is (nearly) constant or its "
                            f"gradients are not above the noise (≤ {TEXTURE_FACTOR:g}× the "
                            "gradient energy of the noise alone), so the matching cannot "
                            f"determine {', '.join(geometric)}",
                            path=path, null_space=[{n: 1.0} for n in geometric])
    if lam[0] <= max(noise, tiny):
        d = vec[:, 0] * np.sign(vec[np.argmax(np.abs(vec[:, 0])), 0])
        angle = float(np.degrees(np.arctan2(d[1], d[0])))
        raise RankDeficient(
            "too little texture: the patch has a one-dimensional texture (an edge or "
            f"stripes), so the shift along the edge, direction ({d[0]:.3f}, {d[1]:.3f}) = "
            f"{angle:.1f}° from the x axis, cannot be determined (gradient energy across it "
            f"is {lam[0] / (len(G) * max(sigma, 1e-300) ** 2 * 0.5):.2g} times that of the "
            "noise)", path=path,
            null_space=[{"tx": round(float(d[0]), 10), "ty": round(float(d[1]), 10)}])


def patch_noise(patch: np.ndarray, given: float | None, path: tuple) -> tuple[float, dict]:
    """The patch's noise σ_n (given, or estimated robustly, Förstner ch. 28.8.2) and how."""
    if given is not None:
        if not (np.isfinite(given) and given >= 0):
            raise InvalidInput("sigma_n must be finite and non-negative", path=path)
        return float(given), {"sigma": float(given), "estimated": False, "method": "given"}
    est = pt.estimate_noise(patch, path=path)
    return est.sigma, {"sigma": est.sigma, "estimated": True, "method": est.method,
                       "start": est.start, "iterations": est.iterations,
                       "n_values": est.n_values}


class _Problem:
    """One matching problem on fixed images: the residuals e(θ), the Jacobian J_s of the
    estimating equation, the derivative J_n of e and the variances D(e_i) at θ."""

    def __init__(self, g1: np.ndarray, g2: np.ndarray, *, mode: str, kind: str,
                 radiometric: bool, M0: np.ndarray, sigma: tuple[float, float],
                 interpolation: str, interpolation_aware: bool) -> None:
        self.g1, self.g2, self.mode, self.kind = g1, g2, mode, kind
        self.radiometric, self.M0, self.sigma = radiometric, M0, sigma
        self.interpolation, self.interpolation_aware = interpolation, interpolation_aware
        self.ug = len(GEOMETRIC[kind])
        self.GM, self.Gc = _generators(kind, M0)
        self.X = pt.grid(g1.shape)
        # ∂p2/∂p_k = G_M[k] x + G_c[k] on the whole reference grid (linear in x, not in θ)
        self.dp2_grid = np.einsum("kab,nb->nka", self.GM, self.X) + self.Gc[None, :, :]
        self.gradient_sigma = pt.GRADIENT_SMOOTHING
        self.smooth1 = pt.smoothed_gradient_images(g1, self.gradient_sigma)
        self.smooth1_grid = np.column_stack([self.smooth1[0].ravel(), self.smooth1[1].ravel()])
        self._smooth2: tuple[np.ndarray, np.ndarray] | None = None
        self._matrices: dict[int, tuple] = {}

    @property
    def smooth2(self) -> tuple[np.ndarray, np.ndarray]:
        """The Gaussian-derivative gradient images of patch 2 (symmetric mode only; lazy)."""
        if self._smooth2 is None:
            self._smooth2 = pt.smoothed_gradient_images(self.g2, self.gradient_sigma)
        return self._smooth2

    def overlap(self, th: np.ndarray) -> np.ndarray:
        """The pixels of the reference grid whose samples lie inside the patch(es) at θ (the
        ``valid`` of ``evaluate`` with the overlap not frozen, without the sampling)."""
        M, c = _transform(self.kind, th[:self.ug], self.M0)
        valid = pt.inside(self.g2.shape, self.X @ M.T + c, self.interpolation)
        if self.mode == "symmetric":
            valid &= pt.inside(self.g1.shape, (self.X - c) @ np.linalg.inv(M).T,
                               self.interpolation)
        return valid

    def gradient_matrices(self, which: int) -> tuple:
        """The sparse maps pixel noise → Gaussian-derivative gradient of patch ``which``."""
        if which not in self._matrices:
            g = self.g1 if which == 1 else self.g2
            self._matrices[which] = pt.smoothed_gradient_matrices(g.shape, self.gradient_sigma)
        return self._matrices[which]

    def evaluate(self, th: np.ndarray, frozen: np.ndarray | None) -> _Evaluation:
        g1, g2, X, ug = self.g1, self.g2, self.X, self.ug
        GM, Gc, interpolation, mode = self.GM, self.Gc, self.interpolation, self.mode
        s1, s2 = self.sigma
        M, c = _transform(self.kind, th[:ug], self.M0)
        if not np.all(np.isfinite(th)) or abs(np.linalg.det(M)) < 1e-9:
            raise DegenerateConfiguration("the estimated affinity became singular: the "
                                          "iteration diverged", path=("approximate",),
                                          failed_check="singular_affinity")
        p2 = X @ M.T + c
        Minv = np.linalg.inv(M)
        if mode == "symmetric":
            if np.linalg.det(M) <= 0:
                raise DegenerateConfiguration("the estimated affinity became a mirror image "
                                              "(det ≤ 0)", path=("patch2",),
                                              failed_check="singular_affinity")
            p1 = (X - c) @ Minv.T
            valid = pt.inside(g2.shape, p2, interpolation) & pt.inside(g1.shape, p1,
                                                                       interpolation)
        else:
            p1 = X
            valid = pt.inside(g2.shape, p2, interpolation)
        if frozen is not None:    # frozen overlap: it may lose pixels, never gain them
            valid = frozen & valid
        n = int(valid.sum())
        if n < max(MIN_OVERLAP, len(th) + 1):
            raise DegenerateConfiguration(f"the overlap is too small ({n} pixels) at the "
                                          "current parameters: the patches do not overlap "
                                          "enough or the iteration left the search window",
                                          path=("approximate",),
                                          failed_check="outside_search_window")
        p2v = p2[valid]
        smp2 = pt.sample(g2, p2v, interpolation)
        if self.radiometric:
            if mode == "symmetric":
                s, tau = th[ug], th[ug + 1]
                if not s > 0:
                    raise DegenerateConfiguration("the estimated contrast became ≤ 0",
                                                  path=("patch2",),
                                                  failed_check="non_positive_contrast")
                al2, al1, beta = 1 / s, s, tau * (1 + 1 / s)
            else:
                al2, al1, beta = 1.0, th[ug], th[ug + 1]
        else:
            al2, al1, beta = 1.0, 1.0, 0.0
        dp2 = self.dp2_grid[valid]                # ∂p2/∂p_k = G_M[k] x + G_c[k]
        # J_n: the derivative of e (from the interpolants' gradients, noisy but unbiased);
        # J_s: the Jacobian of the estimating equation, from Gaussian-derivative gradients
        # interpolated like the grey values (their noise is uncorrelated with that of the
        # residual at the same point: the derivative kernel is antisymmetric)
        Jn = al2 * np.einsum("na,nka->nk", smp2.gradient, dp2)
        if mode == "symmetric":
            p1v = p1[valid]
            smp1 = pt.sample(g1, p1v, interpolation)
            v1, q1 = smp1.value, smp1.q2
            # p1 = M⁻¹(x − c): ∂p1/∂p_k = −M⁻¹(G_M[k] p1 + G_c[k])
            dp1 = -(np.einsum("kab,nb->nka", GM, p1v) + Gc[None, :, :]) @ Minv.T
            Jn = Jn - al1 * np.einsum("na,nka->nk", smp1.gradient, dp1)
            # mean-signal gradient in the middle frame (Förstner (27.69), (28.18)):
            # ∇f̂ = ½(α₂ Mᵀ∇g₂(Bx) + α₁ M⁻ᵀ∇g₁(B⁻¹x)); ∂e/∂p_k ≈ (M⁻ᵀ∇f̂)·dp2_k − (Mᵀ∇f̂)·dp1_k
            fa = al2 * smooth_gradient(self.smooth2, smp2) @ M
            fb = al1 * smooth_gradient(self.smooth1, smp1) @ Minv
            fhat = 0.5 * (fa + fb)
            Jg = (np.einsum("na,nka->nk", fhat @ Minv, dp2)
                  - np.einsum("na,nka->nk", fhat @ M, dp1))
            h = dp2 @ Minv.T - dp1 @ M.T              # J_g,iu = f̂_i · h_iu
            a2, a1 = 0.5 * al2 * h @ M.T, 0.5 * al1 * h @ Minv.T
        else:
            smp1 = None
            v1, q1 = g1.ravel()[valid], np.ones(n)
            # template gradient (on its own grid, independent of the noise of patch 2):
            # ∇g₂(T x) = a A⁻ᵀ ∇g₁(x) at the solution
            grad1 = al1 * self.smooth1_grid[valid] @ Minv
            Jg = np.einsum("na,nka->nk", grad1, dp2)
            a1, a2 = al1 * dp2 @ Minv.T, None
        bias_g = np.zeros_like(Jg)
        e = al2 * smp2.value - al1 * v1 - beta
        if self.radiometric:
            if mode == "symmetric":
                Jr = np.column_stack([-(smp2.value - tau) / (s * s) - v1,
                                      np.full(n, -(1 + 1 / s))])
                bias_r = np.column_stack([-s2 ** 2 * smp2.q2 / s ** 3 + s * s1 ** 2 * q1,
                                          np.zeros(n)])
            else:       # errors in the template: E[−g₁ e] = a σ₁²
                Jr = np.column_stack([-v1, -np.ones(n)])
                bias_r = np.column_stack([np.full(n, al1 * s1 ** 2), np.zeros(n)])
            J = np.hstack([Jg, Jr])
            Jn = np.hstack([Jn, Jr])
            bias = np.hstack([bias_g, bias_r])
        else:
            J, bias = Jg, bias_g
        if self.interpolation_aware:
            var = al2 ** 2 * s2 ** 2 * smp2.q2 + al1 ** 2 * s1 ** 2 * q1
        else:
            var = np.full(n, al2 ** 2 * s2 ** 2 + al1 ** 2 * s1 ** 2)
        return _Evaluation(valid=valid, e=e, J=J, Jn=Jn, var=var, bias=bias, s1=smp1, s2=smp2,
                           alpha1=al1, alpha2=al2, a1=a1, a2=a2,
                           dp1=dp1 if mode == "symmetric" else None, dp2=dp2)


@dataclass
class _Run:
    theta: np.ndarray
    ev: _Evaluation
    Ninv: np.ndarray
    omega: float
    converged: bool
    history: list[dict[str, Any]]


def _iterate(prob: _Problem, theta: np.ndarray, names: list[str], *, max_iterations: int,
             stop_ratio: float, freeze_ratio: float, level: float = 0.0,
             refine: bool = True, stop_shift: float | None = None) -> _Run:
    """Two phases. (1) Gauss–Newton on Ω = eᵀWe: N = J_nᵀ W J_n is positive (semi)definite by
    construction, every step goes downhill in the linearisation, far from the solution too.
    (2) Once the steps are below ``SWITCH_RATIO`` σ (and if ``refine``): Newton steps on the
    estimating equation Σ (J_s,i e_i − E[J_s,i e_i]) / D_i = 0 (its fixed point is free of the
    noise-correlation bias), B = J_sᵀ W J_n — near the solution J_n ≈ J_s up to noise, so B
    is positive definite there; should its symmetric part not be, the step is the
    Gauss–Newton one. Stopping rule of ch. 28 in phase 2 (max_u |Δθ_u|/σ_θu < ``stop_ratio``,
    overlap unchanged; phase 1 alone with ``refine=False``); the overlap is frozen while the
    steps are below ``freeze_ratio`` σ (Förstner ch. 28, Algorithm 5)."""
    history: list[dict[str, Any]] = []
    frozen: np.ndarray | None = None
    converged = False
    refrozen = 0
    previous: np.ndarray | None = None
    phase = "gauss_newton"
    for it in range(max_iterations + 1):
        check_deadline()
        ev = prob.evaluate(theta, frozen)
        w = 1 / np.sqrt(ev.var)
        rw = ev.e * w
        step = phase
        if phase == "estimating_equation":
            # estimating equation Σ (J_i e_i − E[J_i e_i]) / D_i = 0: the expectation of the
            # product of the noise in the Jacobian and in the residual is removed (it would
            # pull the shift towards half-pixel positions and shrink the contrast)
            grad = ev.J.T @ (ev.e / ev.var) - ev.bias.T @ (1 / ev.var)
            bread = ev.J.T @ (ev.Jn / ev.var[:, None])
            if _positive_definite(bread, ev.Jn.T @ (ev.Jn / ev.var[:, None])):
                Binv = np.linalg.inv(bread)
                delta = -Binv @ grad
                cov1 = Binv @ (ev.J.T @ (ev.J / ev.var[:, None])) @ Binv.T
            else:
                step = "gauss_newton"
        if step == "gauss_newton":
            # (only here: in the estimating-equation phase a rank-deficient J_n makes J_nᵀWJ_n
            # singular, so the positive-definiteness test fails and this branch raises)
            Nn_inv = LeastSquaresFactor(ev.Jn * w[:, None], names,
                                        path=("patch1",)).covariance()
            delta = -Nn_inv @ (ev.Jn.T @ (ev.e / ev.var))
            cov1 = Nn_inv
        std = np.sqrt(np.clip(np.diag(cov1), 1e-300, None))
        ratios = np.abs(delta) / std
        k = int(np.argmax(ratios))
        omega = float(rw @ rw)
        n = int(ev.valid.sum())
        history.append({"iteration": it, "level": level, "step": step,
                        "values": theta.tolist(), "omega": omega,
                        "variance_factor": omega / max(n - len(theta), 1),
                        "n_observations": n, "max_step_ratio": float(ratios[k]),
                        "max_step_parameter": names[k], "overlap_frozen": frozen is not None})
        if not np.all(np.isfinite(delta)):
            break
        if phase == "gauss_newton" and refine and ratios[k] < SWITCH_RATIO:
            phase = "estimating_equation"
            continue
        small = (ratios[k] < stop_ratio if stop_shift is None
                 else float(np.max(np.abs(delta[:2]))) < stop_shift)
        if small and (phase == "estimating_equation" or not refine):
            now = prob.overlap(theta)
            if np.array_equal(now, ev.valid) or refrozen >= MAX_REFREEZE:
                converged = True     # (after MAX_REFREEZE: pixels exactly on the border
                break                # flip; the frozen overlap is inside both patches)
            frozen = now          # the overlap at the estimate differs: iterate on it
            refrozen += 1
            continue
        if it == max_iterations:
            break
        theta = theta + delta
        # the overlap is frozen once the steps are below freeze_ratio σ (Förstner ch. 28,
        # Algorithm 5), or when it flips between two sets near the estimate (then their
        # intersection); a large step releases it
        if ratios[k] >= UNFREEZE_RATIO:
            frozen = None
        elif ratios[k] < freeze_ratio:
            frozen = ev.valid
        elif previous is not None and not np.array_equal(previous, ev.valid):
            frozen = previous & ev.valid
        previous = ev.valid
    w = 1 / np.sqrt(ev.var)
    Ninv = LeastSquaresFactor(ev.J * w[:, None], names, path=("patch1",)).covariance()
    return _Run(theta=theta, ev=ev, Ninv=Ninv, omega=omega, converged=converged,
                history=history)


def _relative_eigenvalue(B: np.ndarray, N: np.ndarray) -> float:
    """The smallest eigenvalue of the symmetric part of B relative to the positive definite
    N (generalised eigenproblem); −inf if not computable."""
    try:
        lam = linalg.eigh(0.5 * (B + B.T), N, eigvals_only=True)
    except (linalg.LinAlgError, ValueError):
        return -np.inf
    return float(lam[0]) if np.all(np.isfinite(lam)) else -np.inf


def _positive_definite(B: np.ndarray, N: np.ndarray) -> bool:
    """Is the symmetric part of B positive definite, by at least INDEFINITE_TOL relative to
    N?"""
    return _relative_eigenvalue(B, N) > INDEFINITE_TOL


def pyramid_levels(shape: tuple[int, int]) -> list[float]:
    """The smoothing σ (px) of the coarse-to-fine levels: 4, 2, 1 while σ ≤ min(size)/5
    (of patch 1)."""
    return [s for s in COARSE_LEVELS if s <= min(shape) / 5]


def _smooth(g: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing of a patch or of each patch of a stack (P×H×W)."""
    s = (*(0,) * (g.ndim - 2), sigma, sigma)
    return ndimage.gaussian_filter(g, s, mode="mirror", truncate=3.0)


def _coarse_to_fine(g1: np.ndarray, g2: np.ndarray, *, mode: str, radiometric: bool,
                    M0: np.ndarray, c0: np.ndarray, rad0: np.ndarray,
                    sigma: tuple[float, float], interpolation: str,
                    history: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """The shift (and radiometry) refined on Gaussian-smoothed copies of both patches, coarse
    to fine (a Gaussian pyramid without subsampling, so that small patches keep their
    pixels): smoothing with σ widens the basin of convergence to about σ…2σ. A level that
    fails (overlap lost, no convergence) leaves the previous start."""
    names = GEOMETRIC["shift"] + (RADIOMETRIC if radiometric else [])
    c, rad = c0.copy(), rad0.copy()
    for level in pyramid_levels(g1.shape):
        f = 1 / (2 * np.sqrt(np.pi) * level)       # noise σ factor of the smoothing (32.28)
        prob = _Problem(_smooth(g1, level), _smooth(g2, level), mode=mode, kind="shift",
                        radiometric=radiometric, M0=M0, sigma=(sigma[0] * f, sigma[1] * f),
                        interpolation=interpolation, interpolation_aware=False)
        theta = np.r_[c, rad] if radiometric else c.copy()
        try:
            run = _iterate(prob, theta, names, max_iterations=COARSE_ITERATIONS,
                           stop_ratio=COARSE_STOP, freeze_ratio=0.5, level=level,
                           refine=False, stop_shift=COARSE_STOP_SHIFT * level)
        except EngineError:
            continue
        history.extend(run.history)
        if np.all(np.isfinite(run.theta)) and (not radiometric or run.theta[2] > 0 or
                                               mode == "asymmetric"):
            c = run.theta[:2]
            if radiometric:
                rad = run.theta[2:4]
    return c, rad


def not_converged(history: list[dict[str, Any]], max_iterations: int, stop_ratio: float
                  ) -> NotConverged:
    """The error of a match that did not converge, with its iteration history."""
    last = history[-1]
    return NotConverged(f"least squares matching did not converge in {max_iterations} "
                        f"iterations (last max |step|/sigma = {last['max_step_ratio']:.3g} "
                        f"for {last['max_step_parameter']}, stop below {stop_ratio})",
                        path=("max_iterations",), history=history)


def _fail(detail: str, check: str, history: list, path: tuple = ("patch2",)) -> NoReturn:
    raise DegenerateConfiguration(detail, path=path, failed_check=check, history=history)


def match(patch1: Any, patch2: Any, *, mode: str = "symmetric", parameters: str = "affine",
          radiometric: bool = True, approximate_A: Any = None, approximate_t: Any = None,
          approximate_radiometric: tuple[float, float] = (1.0, 0.0),
          sigma_n: tuple[float | None, float | None] = (None, None),
          interpolation: str = "bicubic", interpolation_aware: bool = True,
          max_iterations: int = 50, stop_ratio: float = 0.1, freeze_ratio: float = 0.5,
          alpha_variance_factor: float = 0.001, coarse_to_fine: bool = True,
          search_start: bool = True, ambiguity: bool = True,
          alpha_ambiguity: float = 0.05) -> MatchResult:
    """Match ``patch1`` (template / left) to ``patch2``: T and (a, b) with
    g₂(T(x)) = a g₁(x) + b. Start: the approximation, or — ``search_start``, when A_approx is
    near the identity — the best position of a dense NCC scan of patch 1 over patch 2 if it
    correlates better by SEARCH_MARGIN and lies > SEARCH_RADIUS px away. Coarse to fine
    (``coarse_to_fine``: the shift on smoothed copies first), then Gauss–Newton on the
    original patches until the stopping rule of Förstner ch. 28 (Algorithm 5, step 8):
    max_u |Δθ_u|/σ_θu < ``stop_ratio`` and the overlap at the estimate is the one used; the
    overlap is frozen while the steps are below ``freeze_ratio`` σ (Förstner ch. 28,
    Algorithm 5). ``ambiguity``: look for a second, different position that fits about as
    well (``engine.matching.ambiguity``).
    Raises NotConverged (with ``history``), RankDeficient (too little texture),
    DegenerateConfiguration (overlap too small, the match left the search window, mirroring,
    non-positive contrast, an indefinite normal matrix, a negative variance factor, a
    non-finite standard deviation: ``failed_check`` says which), InvalidInput."""
    _check_options(mode, parameters, interpolation)
    g1, g2 = _patches(patch1, patch2, mode)
    A0, t0 = _approximation(approximate_A, approximate_t)
    names = GEOMETRIC[parameters] + (RADIOMETRIC if radiometric else [])
    sigma, info, omitted = _noise(g1, g2, sigma_n, names, mode)
    st = _start(g1, g2, A0, t0, approximate_radiometric, mode=mode, radiometric=radiometric,
                search_start=search_start)
    history: list[dict[str, Any]] = []
    theta = _approach(g1, g2, st, mode=mode, parameters=parameters, radiometric=radiometric,
                      sigma=sigma, interpolation=interpolation,
                      coarse_to_fine=coarse_to_fine, history=history)
    prob = _Problem(g1, g2, mode=mode, kind=parameters, radiometric=radiometric, M0=st.M0,
                    sigma=sigma, interpolation=interpolation,
                    interpolation_aware=interpolation_aware)
    run = _fine(prob, theta, names, history, max_iterations=max_iterations,
                stop_ratio=stop_ratio, freeze_ratio=freeze_ratio)
    result = _statistics(prob, run, names, history, A0=A0, info=info,
                         alpha_variance_factor=alpha_variance_factor, stop_ratio=stop_ratio)
    if any(omitted):
        result = _noise_from_residuals(prob, run, result, names, history, omitted,
                                       homogeneous=info, A0=A0,
                                       alpha_variance_factor=alpha_variance_factor,
                                       max_iterations=max_iterations, stop_ratio=stop_ratio,
                                       freeze_ratio=freeze_ratio)
    result.start = st.record
    if ambiguity:
        assess_ambiguity(result, g1, g2, st.scanned, alpha=alpha_ambiguity, options=dict(
            mode=mode, parameters=parameters, radiometric=radiometric,
            interpolation=interpolation, interpolation_aware=interpolation_aware,
            max_iterations=max_iterations, stop_ratio=stop_ratio, freeze_ratio=freeze_ratio,
            alpha_variance_factor=alpha_variance_factor))
    return result


# -- the steps of ``match`` -------------------------------------------------------------------

def _check_options(mode: str, parameters: str, interpolation: str) -> None:
    """The matching mode, parameter set and interpolation are known ones."""
    if mode not in MODES:
        raise InvalidInput(f"mode must be one of {', '.join(MODES)}", path=("mode",))
    if parameters not in GEOMETRIC:
        raise InvalidInput(f"parameters must be one of {', '.join(GEOMETRIC)}",
                           path=("parameters",))
    if interpolation not in pt.INTERPOLATIONS:
        raise InvalidInput(f"interpolation must be one of {', '.join(pt.INTERPOLATIONS)}",
                           path=("interpolation",))


def _patches(patch1: Any, patch2: Any, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """Both patches as grey-value arrays (of equal size for symmetric matching)."""
    g1 = as_patch(patch1, ("patch1",))
    g2 = as_patch(patch2, ("patch2",))
    if mode == "symmetric" and g1.shape != g2.shape:
        raise InvalidInput(f"symmetric matching needs patches of equal size, got "
                           f"{g1.shape[0]}×{g1.shape[1]} and {g2.shape[0]}×{g2.shape[1]}",
                           path=("patch2",))
    return g1, g2


def _approximation(approximate_A: Any, approximate_t: Any) -> tuple[np.ndarray, np.ndarray]:
    """The approximate affinity A_approx (identity if None) and shift (zero if None): a
    finite, regular 2×2 matrix and a finite 2-vector."""
    try:
        A0 = np.eye(2) if approximate_A is None else np.asarray(approximate_A, dtype=float)
        t0 = np.zeros(2) if approximate_t is None else np.asarray(approximate_t, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput("the approximate transformation must be a 2×2 matrix and a "
                           "2-vector of numbers", path=("approximate",)) from exc
    if A0.shape != (2, 2) or t0.shape != (2,) or not (np.all(np.isfinite(A0))
                                                      and np.all(np.isfinite(t0))):
        raise InvalidInput("the approximate transformation must be a finite 2×2 matrix and "
                           "a 2-vector", path=("approximate",))
    if abs(np.linalg.det(A0)) < 1e-12:
        raise DegenerateConfiguration("the approximate affinity is singular",
                                      path=("approximate",))
    return A0, t0


def _noise(g1: np.ndarray, g2: np.ndarray, sigma_n: tuple[float | None, float | None],
           names: list[str], mode: str
           ) -> tuple[tuple[float, float], tuple[dict, dict], tuple[bool, bool]]:
    """σ_n of both patches (given, or the single-patch estimate; one common σ when both are
    omitted), their descriptions, which were omitted, and the texture check of the patches
    the parameters are estimated from."""
    s1, info1 = patch_noise(g1, sigma_n[0], ("sigma_n", 0))
    s2, info2 = patch_noise(g2, sigma_n[1], ("sigma_n", 1))
    omitted = (sigma_n[0] is None, sigma_n[1] is None)
    if all(omitted):        # one camera: a common σ, started from the less textured patch
        s1 = s2 = min(s1, s2)
    if s1 == 0 and s2 == 0:
        raise InvalidInput("the noise of at least one patch must be positive",
                           path=("sigma_n",))
    texture_check(g1, s1 if s1 > 0 else s2, names, ("patch1",))
    if mode == "symmetric":
        texture_check(g2, s2 if s2 > 0 else s1, names, ("patch2",))
    return (s1, s2), (info1, info2), omitted


@dataclass
class _Start:
    """The start of a match: the fixed affinity M0 of the parametrisation, the shift c0 and
    radiometry rad0 (in the mode's parameters), the NCC scan (if made) and the ``record``
    of the decisions (``MatchResult.start``)."""

    M0: np.ndarray
    c0: np.ndarray
    rad0: np.ndarray
    t0: np.ndarray
    scanned: tuple[np.ndarray, np.ndarray] | None
    record: dict[str, Any]


def _start(g1: np.ndarray, g2: np.ndarray, A0: np.ndarray, t0: np.ndarray,
           approximate_radiometric: tuple[float, float], *, mode: str, radiometric: bool,
           search_start: bool) -> _Start:
    """The start from the approximation (halved for symmetric matching), or — when A_approx
    is near the identity — from the NCC scan (``search_start_position``)."""
    a0, b0 = map(float, approximate_radiometric)
    if radiometric and not a0 > 0:
        raise InvalidInput("the approximate contrast must be positive",
                           path=("approximate", "contrast"))
    if mode == "symmetric":
        M0, c0 = half_transformation(A0, t0)
        sr = np.sqrt(a0)
        rad0 = np.array([sr, b0 / (1 + sr)])
    else:
        M0, c0 = A0, t0
        rad0 = np.array([a0, b0])
    record = {"approximate_t": t0.tolist(), "ncc_search": False}
    scanned = None
    if search_start and np.max(np.abs(A0 - np.eye(2))) < SEARCH_MAX_DISTORTION:
        from .ambiguity import scan
        scanned = scan(g1, g2)
        t0 = search_start_position(scanned, t0, record)
        if record["ncc_search"]:
            c0 = np.linalg.solve(M0 + np.eye(2), t0) if mode == "symmetric" else t0.copy()
    return _Start(M0, c0, rad0, t0, scanned, record)


def _approach(g1: np.ndarray, g2: np.ndarray, st: _Start, *, mode: str, parameters: str,
              radiometric: bool, sigma: tuple[float, float], interpolation: str,
              coarse_to_fine: bool, history: list[dict[str, Any]]) -> np.ndarray:
    """The approach phase: the shift (and radiometry) from the coarse levels when the start
    may be off by more than about a pixel (``coarse_needed``, ``_coarse_to_fine``), and the
    start parameters θ of the fine iteration."""
    c0, rad0 = st.c0, st.rad0
    if coarse_to_fine and coarse_needed(st.scanned, st.t0, st.record):
        c0, rad0 = _coarse_to_fine(g1, g2, mode=mode, radiometric=radiometric, M0=st.M0,
                                   c0=c0, rad0=rad0, sigma=sigma, interpolation=interpolation,
                                   history=history)
    theta = _start_geometric(parameters, st.M0, c0)
    if radiometric:
        theta = np.r_[theta, rad0]
    return theta


def _fine(prob: _Problem, theta: np.ndarray, names: list[str], history: list[dict[str, Any]],
          *, max_iterations: int, stop_ratio: float, freeze_ratio: float) -> _Run:
    """The iteration on the original patches (``_iterate``) until the stopping rule, its
    history appended to ``history``; NotConverged (with the history) otherwise."""
    try:
        run = _iterate(prob, theta, names, max_iterations=max_iterations,
                       stop_ratio=stop_ratio, freeze_ratio=freeze_ratio)
    except DegenerateConfiguration as exc:
        exc.extra.setdefault("history", history)
        raise
    history.extend(run.history)
    if not run.converged:
        raise not_converged(history, max_iterations, stop_ratio)
    return run


def search_start_position(scanned: tuple[np.ndarray, np.ndarray], t0: np.ndarray,
                          start: dict[str, Any]) -> np.ndarray:
    """The NCC start: the best position of the scan ``scanned`` (``ambiguity.scan``) if it
    correlates better than the approximation ``t0`` by SEARCH_MARGIN and lies more than
    SEARCH_RADIUS px away, else ``t0``; ``start`` records the decision."""
    rho, pos = scanned
    k = int(np.argmax(rho))
    best, at = float(rho.ravel()[k]), pos.reshape(-1, 2)[k]
    d = np.hypot(*(pos - t0).transpose(2, 0, 1))
    here = float(rho[d <= SEARCH_RADIUS].max()) if (d <= SEARCH_RADIUS).any() else -1.0
    start.update(ncc_best=best, ncc_best_at=at.tolist(), ncc_at_approximation=here)
    if best > here + SEARCH_MARGIN and np.hypot(*(at - t0)) > SEARCH_RADIUS:
        start["ncc_search"] = True
        return at.copy()
    return t0


def coarse_needed(scanned: tuple[np.ndarray, np.ndarray] | None, t0: np.ndarray,
                  start: dict[str, Any]) -> bool:
    """Coarse to fine only when the start may be off by more than about a pixel: not when
    the NCC scan's best position lies within COARSE_SKIP_RADIUS px of the start and
    correlates by more than COARSE_SKIP_NCC (then the coarse levels would move it by less
    than the scan's resolution); ``start`` records it."""
    if scanned is None:
        return True
    rho, pos = scanned
    k = int(np.argmax(rho))
    at = pos.reshape(-1, 2)[k]
    needed = bool(np.hypot(*(at - t0)) > COARSE_SKIP_RADIUS
                  or not rho.ravel()[k] > COARSE_SKIP_NCC)
    start["coarse_to_fine"] = needed
    return needed


def assess_ambiguity(result: MatchResult, g1: np.ndarray, g2: np.ndarray,
                     scanned: tuple[np.ndarray, np.ndarray] | None, *, alpha: float,
                     options: dict[str, Any]) -> None:
    """``result.ambiguity`` (``engine.matching.ambiguity.assess``, restarts by ``match``
    with ``restart_options``) and the verdict ``suspect`` when ambiguous."""
    from .ambiguity import assess
    apply_ambiguity(result, assess(result, g1, g2, alpha=alpha, scanned=scanned,
                                   rerun=lambda A, t: match(
        g1, g2, approximate_A=A, approximate_t=t,
        **restart_options(result, options))))


def restart_options(result: MatchResult, options: dict[str, Any]) -> dict[str, Any]:
    """The options of an ambiguity restart of ``result`` (matched with ``options``): from
    its radiometry and noise, no coarse levels, NCC start or ambiguity check."""
    return dict(approximate_radiometric=(result.contrast, result.brightness),
                sigma_n=result.sigma_n, coarse_to_fine=False, search_start=False,
                ambiguity=False, **options)


def apply_ambiguity(result: MatchResult, ambiguity: Any) -> None:
    """Store the ambiguity; an ambiguous match is ``suspect``, with the reason."""
    result.ambiguity = ambiguity
    if not ambiguity.acceptable and result.summary is not None:
        sm = result.summary
        sm.messages = [m for m in sm.messages if not m.startswith("no reason to doubt")]
        sm.messages.append(ambiguity.message)
        sm.verdict = "suspect"

def _statistics(prob: _Problem, run: _Run, names: list[str], history: list, *,
                A0: np.ndarray, info: tuple[dict, dict], alpha_variance_factor: float,
                stop_ratio: float) -> MatchResult:
    """Covariance (sandwich), effective redundancy, variance factor and the consistency
    checks of a converged match."""
    ev, theta, omega = run.ev, run.theta, run.omega
    mode, parameters, radiometric = prob.mode, prob.kind, prob.radiometric
    s1, s2 = prob.sigma
    g1, ug = prob.g1, prob.ug
    n, u = len(ev.e), len(theta)
    fallback = history[-1].get("step") == "gauss_newton"
    if fallback:
        # the estimating equation's derivative was not positive definite at the end: the
        # estimate is the Gauss–Newton one (least squares with J_n), its statistics too
        ev = replace(ev, J=ev.Jn, bias=np.zeros_like(ev.bias))
        w = 1 / np.sqrt(ev.var)
        run = replace(run, ev=ev, Ninv=LeastSquaresFactor(
            ev.J * w[:, None], names, path=("patch1",)).covariance())
    cov, r_eff = _sandwich(prob, ev, u, fallback, history)
    vf = _variance_factor(omega, r_eff, history)
    test = variance_factor_test(vf, r_eff, alpha_variance_factor)
    Ninv = run.Ninv
    residuals = _residual_summary(ev, Ninv, g1.shape)
    if mode == "symmetric":
        psi, Jpsi = full_parameters(parameters, radiometric, theta, prob.M0)
        half = {"names": names, "values": theta, "covariance_theoretical": cov,
                "covariance_empirical": vf * cov}
        values, cov_full = psi, Jpsi @ cov @ Jpsi.T
    else:
        half, values, cov_full = None, theta, cov
    cov_full = 0.5 * (cov_full + cov_full.T)
    A, t, it_t = _affinity(parameters, values, A0)
    a, b = (values[ug], values[ug + 1]) if radiometric else (1.0, 0.0)
    _check_match(prob, A, t, a, values, cov_full, vf, history)
    pc = cov_full[np.ix_(it_t, it_t)]
    return MatchResult(
        mode=mode, parameter_set=parameters, radiometric=radiometric,
        interpolation=prob.interpolation, interpolation_aware=prob.interpolation_aware,
        names=names,
        values=np.asarray(values, dtype=float), covariance_theoretical=cov_full,
        covariance_empirical=vf * cov_full, A=A, t=t, contrast=float(a), brightness=float(b),
        variance_factor=vf, omega=omega, redundancy=n - u, redundancy_effective=r_eff,
        variance_factor_test=test, n_observations=n, sigma_n=(s1, s2), noise=list(info),
        stopping={"criterion": "max_step_ratio", "rule": "max_u |delta_u|/sigma_u < "
                  f"{stop_ratio} (Förstner ch. 28, Algorithm 5, step 8) with the overlap "
                  "unchanged",
                  "threshold": stop_ratio, "max_step_ratio": history[-1]["max_step_ratio"],
                  "parameter": history[-1]["max_step_parameter"],
                  "iterations": len(run.history) - 1},
        history=history, half=half, point_covariance_theoretical=pc,
        point_covariance_empirical=vf * pc, residuals=residuals,
        summary=_summary(ev, Ninv, vf, r_eff, test))


def _sandwich(prob: _Problem, ev: _Evaluation, u: int, fallback: bool, history: list
              ) -> tuple[np.ndarray, float]:
    """The theoretical covariance of θ̂ (the sandwich B⁻¹ (J_sᵀ W Σ_ee W J_s) B⁻ᵀ, B =
    J_sᵀ W J_n less the noise's own contribution) of the u parameters and the effective
    redundancy R_eff; ``indefinite_normal_matrix`` when B is not positive definite."""
    s1, s2 = prob.sigma
    g1, g2, ug = prob.g1, prob.g2, prob.ug
    n = len(ev.e)
    WJs = ev.J / ev.var[:, None]
    WJn = ev.Jn / ev.var[:, None]
    bread = ev.J.T @ WJn                     # ∂(estimating equation)/∂θ = J_sᵀ W J_n
    if not fallback and ev.a1 is not None:
        bread = bread.copy()
        bread[:ug, :ug] -= _bread_noise(prob, ev)
    lam = _relative_eigenvalue(bread, ev.J.T @ WJs)
    if not lam > INDEFINITE_TOL:
        _fail("the derivative of the estimating equation at the match, J_sᵀ W J_n (less the "
              "noise's own contribution), is singular or indefinite (smallest eigenvalue "
              f"{lam:.3g} relative to J_sᵀ W J_s): the patches do not show the same texture "
              "there, or in one direction the texture is not above the noise (fewer "
              "parameters, e.g. `shift`, or a larger patch may do)",
              "indefinite_normal_matrix", history)
    Binv = np.linalg.inv(bread)
    if prob.interpolation_aware:
        # Σ = B⁻¹ (J_sᵀ W Σ_ee W J_s) B⁻ᵀ, Σ_ee = Σ_k α_k² σ_k² Φ_k Φ_kᵀ; E(Ω) = K − 2 tr(B⁻¹
        # J_sᵀWΣ_eeWJ_n) + tr(J_nᵀWJ_n B⁻¹ J_sᵀWΣ_eeWJ_s B⁻ᵀ)
        both = np.hstack([WJs, WJn])
        Mmat = np.zeros((2 * u, 2 * u))
        B2 = pt.scatter_transpose(ev.s2, both, g2.size)
        Mmat += (ev.alpha2 * s2) ** 2 * (B2.T @ B2)
        if ev.s1 is not None:
            B1 = pt.scatter_transpose(ev.s1, both, g1.size)
            Mmat += (ev.alpha1 * s1) ** 2 * (B1.T @ B1)
        else:      # template on its own grid: Φ₁ is a selection of distinct pixels
            Mmat += (ev.alpha1 * s1) ** 2 * (both.T @ both)
        Mss, Msn = Mmat[:u, :u], Mmat[:u, u:]
        cov = Binv @ Mss @ Binv.T
        cov = 0.5 * (cov + cov.T)
        Nn = ev.Jn.T @ WJn
        r_eff = float(n - 2 * np.trace(Binv @ Msn) + np.trace(Nn @ cov))
    else:
        cov = Binv @ (ev.J.T @ WJs) @ Binv.T
        cov = 0.5 * (cov + cov.T)
        r_eff = float(n - u)
    return cov, r_eff


def _variance_factor(omega: float, r_eff: float, history: list) -> float:
    """σ̂0² = Ω / R_eff; ``negative_variance_factor`` when R_eff or σ̂0² is not positive."""
    if not (np.isfinite(r_eff) and r_eff > 0):
        _fail(f"the effective redundancy {r_eff:.3g} is not positive: the overlap is too small "
              "for the parameters", "negative_variance_factor", history)
    vf = omega / r_eff
    if not (np.isfinite(vf) and vf >= 0):
        _fail(f"the variance factor {vf:.3g} is negative or not finite",
              "negative_variance_factor", history)
    return vf


def _affinity(parameters: str, values: np.ndarray, A0: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """A and t of the full transformation from its parameters, and the indices of t."""
    if parameters == "affine":
        A = np.array([[values[0], values[2]], [values[1], values[3]]])
        return A, values[4:6].copy(), [4, 5]
    A = (values[2] if parameters == "shift_scale" else 1.0) * A0
    return A, values[:2].copy(), [0, 1]


def _check_match(prob: _Problem, A: np.ndarray, t: np.ndarray, a: float, values: np.ndarray,
                 cov_full: np.ndarray, vf: float, history: list) -> None:
    """The consistency checks of a match (``DegenerateConfiguration`` with ``failed_check``):
    a regular, not mirrored affinity, a significantly positive contrast, the matched point
    inside the search window, finite standard deviations."""
    ug, radiometric, g2 = prob.ug, prob.radiometric, prob.g2
    if not (np.linalg.det(A) > 1e-6 and np.linalg.cond(A) < MAX_CONDITION):
        _fail(f"the estimated affinity is singular or a mirror image (det A = "
              f"{np.linalg.det(A):.3g}): not a match", "singular_affinity", history)
    if radiometric and not a > 0:
        _fail(f"the estimated contrast {a:.3g} is not positive: not a match",
              "non_positive_contrast", history)
    if radiometric:
        sa = float(np.sqrt(max(cov_full[ug, ug] * max(vf, 1.0), 0.0)))
        if not a > CONTRAST_Z * sa:
            _fail(f"the estimated contrast {a:.3g} is not significantly positive (σ = {sa:.3g},"
                  f" below {CONTRAST_Z:g} σ): patch 1 does not appear in patch 2",
                  "non_positive_contrast", history)
    if not pt.inside(g2.shape, t[None, :], prob.interpolation)[0]:
        _fail(f"the matched point ({t[0]:.3g}, {t[1]:.3g}) lies outside the search window "
              f"(patch 2, {g2.shape[1]}×{g2.shape[0]} pixels, less the interpolation border)",
              "outside_search_window", history)
    std = np.sqrt(np.diag(cov_full)) if np.all(np.diag(cov_full) >= 0) else None
    if std is None or not np.all(np.isfinite(std)) or not np.all(np.isfinite(values)):
        _fail("a standard deviation is not finite", "non_finite_std", history)


def _noise_from_residuals(prob: _Problem, run: _Run, result: MatchResult, names: list[str],
                          history: list, omitted: tuple[bool, bool], *,
                          homogeneous: tuple[dict, dict], A0: np.ndarray,
                          alpha_variance_factor: float, max_iterations: int,
                          stop_ratio: float, freeze_ratio: float) -> MatchResult:
    """σ_n of the patches whose noise was not given, from the residuals of the match (the
    difference of the two patches after matching, which texture does not inflate, unlike
    any single-patch estimate): the σ that makes Ω/R_eff = 1 under D(e_i) = α₂²σ₂²q₂ᵢ +
    α₁²σ₁²q₁ᵢ — one common σ when both are omitted (σ̂ = σ_start·√σ̂0²), else the omitted one
    with the other fixed (root of Σ e_i²/D_i(σ) = R_eff); then the weights and the
    statistics again (twice at most). Its precision: σ̂²·R_eff/σ² ~ χ²(R_eff), relative std
    1/√(2 R_eff). It absorbs model errors (interpolation of aliased texture, a non-affine
    distortion, a wrong match), so it is reported unreliable when R_eff < MIN_NOISE_REDUNDANCY
    or when it exceeds NOISE_EXCESS × the single-patch (Immerkær) estimate — itself an upper
    bound. With the noise estimated from the residuals, σ̂0² = 1 by construction: the
    variance factor test is not applicable (omitted from the verdict)."""
    sig = list(prob.sigma)
    for _ in range(2):
        ev = run.ev
        r_eff = result.redundancy_effective
        if all(omitted):
            k = np.sqrt(result.variance_factor)
            sig = [sig[0] * k, sig[1] * k]
        else:
            u = 0 if omitted[0] else 1
            q_u = ev.s1.q2 if u == 0 and ev.s1 is not None else (
                np.ones(len(ev.e)) if u == 0 else ev.s2.q2)
            alpha_u = ev.alpha1 if u == 0 else ev.alpha2
            known = ev.var - (alpha_u * sig[u]) ** 2 * q_u
            known = np.clip(known, 1e-300, None)
            def f(x: float, e2=ev.e ** 2, known=known, a=alpha_u, q=q_u, r=r_eff) -> float:
                return float(np.sum(e2 / (known + (a * x) ** 2 * q))) - r
            hi = max(sig[u], 1e-6)
            while f(hi) > 0 and hi < 1e12:
                hi *= 4
            sig[u] = float(optimize.brentq(f, 0.0, hi)) if f(0.0) > 0 else 0.0
            if sig[0] == 0 and sig[1] == 0:
                break
        prob = _Problem(prob.g1, prob.g2, mode=prob.mode, kind=prob.kind,
                        radiometric=prob.radiometric, M0=prob.M0, sigma=(sig[0], sig[1]),
                        interpolation=prob.interpolation,
                        interpolation_aware=prob.interpolation_aware)
        run = _iterate(prob, run.theta, names, max_iterations=max_iterations,
                       stop_ratio=stop_ratio, freeze_ratio=freeze_ratio)
        if not run.converged:
            break
        result = _statistics(prob, run, names, history + run.history, A0=A0,
                             info=homogeneous, alpha_variance_factor=alpha_variance_factor,
                             stop_ratio=stop_ratio)
    return noise_report(result, sig, omitted, homogeneous)


def noise_report(result: MatchResult, sig: list[float], omitted: tuple[bool, bool],
                 homogeneous: tuple[dict, dict] | list[dict]) -> MatchResult:
    """The end of ``_noise_from_residuals`` (also of the batch's): the noise σ̂ estimated from
    the residuals ``sig``, its precision (relative std 1/√(2 R_eff)) and reliability, in
    ``result.noise``, and the summary's messages and verdict."""
    r_eff = result.redundancy_effective
    rel = 1 / np.sqrt(2 * r_eff)
    noise = []
    for k in (0, 1):
        if not omitted[k]:
            noise.append(homogeneous[k])
            continue
        single = homogeneous[k]["sigma"]
        reasons = []
        if r_eff < MIN_NOISE_REDUNDANCY:
            reasons.append(f"only {r_eff:.0f} residual degrees of freedom")
        if sig[k] > NOISE_EXCESS * single:
            reasons.append(f"it exceeds {NOISE_EXCESS:g}× the single-patch estimate "
                           f"{single:.3g}: the residuals contain more than noise (model "
                           "error or a wrong match)")
        if sig[k] == 0:
            reasons.append("the given noise of the other patch already explains the residuals")
        noise.append({"sigma": sig[k], "estimated": True,
                      "method": "from the residuals of the match: Omega/R_eff = 1 under the "
                                "stated noise model" + (" (one common sigma for both patches)"
                                                        if all(omitted) else ""),
                      "std": sig[k] * rel, "relative_std": rel,
                      "reliable": not reasons, "why_unreliable": reasons or None,
                      "single_patch_estimate": homogeneous[k]})
    result.noise = noise
    result.noise_from_residuals = True
    if result.summary is not None:
        sm = result.summary
        sm.messages.append("the noise was estimated from these residuals (variance factor = 1 "
                           "by construction: no variance factor test)")
        excess = [k for k in (0, 1) if omitted[k]
                  and sig[k] > NOISE_EXCESS * homogeneous[k]["sigma"]]
        if excess:
            sm.messages = [m for m in sm.messages if not m.startswith("no reason to doubt")]
            k = excess[0]
            sm.messages.append(f"the residuals are larger than the noise of the patches "
                               f"({sig[k]:.3g} against {homogeneous[k]['sigma']:.3g} from the "
                               "patch alone): model error or a wrong match")
            sm.verdict = "suspect"
    return result


def _bread_noise(prob: _Problem, ev: _Evaluation) -> np.ndarray:
    """E[δ_sᵀ W δ_n] for the geometric columns: the expectation of the product of the noise
    of J_s (Gaussian-derivative gradients, δ_s,u = D_u n) and that of J_n (the interpolants'
    gradients, δ_n,v = E_v n) in B = J_sᵀ W J_n. In symmetric mode both contain the noise of
    both patches, positively correlated, so that B is too large in a weak texture direction
    and the covariance B⁻¹(…)B⁻ᵀ too small (measured 1.3–1.4× in σ); the unbiased bread is
    B − Σ_i w_i Σ_p D_u[i,p] S_p E_v[i,p]. Row-wise sparse products: O(K·S·U²). In
    asymmetric mode J_s holds the template's noise and J_n that of patch 2: zero."""
    if ev.a2 is None or ev.dp1 is None:
        return np.zeros((ev.a1.shape[1],) * 2)
    s1, s2 = prob.sigma
    ug = ev.a1.shape[1]
    w = 1 / ev.var
    out = np.zeros((ug, ug))
    for smp, a, dp, alpha, sig2, which in (
            (ev.s1, ev.a1, ev.dp1, -ev.alpha1, s1 * s1, 1),
            (ev.s2, ev.a2, ev.dp2, ev.alpha2, s2 * s2, 2)):
        idx, wts, gw = smp.index, smp.weights, smp.gradient_weights
        # D_u[i,p] E_v[i,p] is non-zero only on the interpolation support of sample i:
        # R_cd[i] = Σ_s (Φ G_c)_i[idx_s] · ∂_d φ_is, (Φ G_c)_i[idx_s] = Σ_t φ_it G_c[idx_t, idx_s]
        R = np.empty((len(idx), 2, 2))
        for c, G in enumerate(prob.gradient_matrices(which)):
            n_s = idx.shape[1]
            pairs = np.asarray(G[np.repeat(idx, n_s, axis=1).ravel(),
                                 np.tile(idx, (1, n_s)).ravel()]).reshape(len(idx), n_s, n_s)
            row = np.einsum("kt,kts->ks", wts, pairs)
            R[:, c, :] = np.einsum("ks,ksd->kd", row, gw)
        out += sig2 * alpha * np.einsum("k,kuc,kvd,kcd->uv", w, a, dp, R)
    return out


def _summary(ev: _Evaluation, Ninv: np.ndarray, vf: float, r_eff: float,
             test: StatisticalTest) -> Summary:
    """The shared self-diagnosis (``engine.diagnostics.summarize``) over the pixels as
    scalar observations of the linearised model (whitened J_s; the correlation of
    interpolated neighbours neglected: a screening) with the variance factor test on the
    effective redundancy."""
    n = len(ev.e)
    w = 1 / np.sqrt(ev.var)
    factor = LeastSquaresFactor(ev.J * w[:, None], [str(i) for i in range(ev.J.shape[1])])
    groups = Groups(n)
    cov = build_covariance(n, groups, sigmas=np.sqrt(ev.var))
    levels = TestLevels()
    diag = diagnose_groups(factor, cov, groups, ev.e, levels)
    vfac = VarianceFactor(estimate=vf, redundancy=round(r_eff), omega=vf * r_eff,
                          test=test)
    return summarize(diag, vfac, False)


def _residual_summary(ev: _Evaluation, Ninv: np.ndarray, shape: tuple[int, int]
                      ) -> dict[str, Any]:
    """The extremes of the pixel residuals (Förstner ch. 6, per pixel, O(K·U²)): redundancy
    numbers r_i = 1 − w_i J_i N⁻¹ J_iᵀ and normalised residuals z_i = e_i/(σ_e,i √r_i) (the
    correlation of interpolated neighbours neglected: a screening value), with the pixel
    ([row, col] of the reference grid: patch 1 (asymmetric) or the middle frame)."""
    w = 1 / np.sqrt(ev.var)
    Jw = ev.J * w[:, None]
    r = 1 - np.einsum("ij,jk,ik->i", Jw, Ninv, Jw)
    r = np.clip(r, 1e-12, None)
    z = ev.e * w / np.sqrt(r)
    k = int(np.argmax(np.abs(z)))
    flat = np.flatnonzero(ev.valid)
    row, col = divmod(int(flat[k]), shape[1])
    return {"rms_whitened": float(np.sqrt(np.mean((ev.e * w) ** 2))),
            "max_abs_normalised": float(abs(z[k])), "at": [row, col],
            "min_redundancy_number": float(r.min()),
            "mean_redundancy_number": float(r.mean())}

"""Is the first-order covariance to be trusted? The second-order bias of an iterative estimate
in units of its standard deviation.

The estimate x̂(l) of a non-linear model is biased at second order in the noise (Box 1971,
"Bias in nonlinear estimation"; Förstner's lecture notes on the second-order bias of
estimates): b = E(x̂) − x̃ = O(σ²), while its standard deviation is O(σ). The measure is the
Mahalanobis norm of that bias,

    value = √(bᵀ Σ_x̂x̂⁻¹ b),

the bias in standard deviations along the worst direction; it grows linearly with σ. A bias of
this size moves the estimates' distribution off its confidence region: the mean squared
Mahalanobis distance of the estimates from the truth is about U + value² (plus the
second-order change of the covariance, of the same origin), and first-order tests and
confidence regions are then too optimistic. Linear models have value 0.

- Gauss–Markov l + v = f(x) (Box 1971, (2.4)): with the whitened Jacobian J̃, N = J̃ᵀJ̃ and
  the second directional derivatives of the whitened model along the columns u_k of a
  factor of Σ_x̂x̂ = Σ_k u_k u_kᵀ, d = Σ_k f̃''[u_k, u_k],

      b = −½ N⁻¹ J̃ᵀ d,    value = ‖J̃ b‖ (σ0 = 1).

- Gauss–Helmert g(x, ỹ_i) = 0 per group: x̂, ỹ and the Lagrange multipliers λ solve
  F = [Σ⁻¹(ỹ − l) + Bᵀλ; Σ_i A_iᵀλ_i; g] = 0 (A = ∂g/∂x, B = ∂g/∂y), linear in l. Expanded
  at the noise-free solution (λ = 0): K z'' = −F''[z', z'], so b = −½ K⁻¹ E F''[z', z'] with
  K the Gauss–Newton KKT matrix and, per group, E F'' = (2 E[∂B/∂θ[δθ]ᵀ δλ],
  2 Σ_i E[∂A_i/∂θ[δθ]ᵀ δλ_i], E g''[δθ, δθ]) from the first-order joint covariance of
  (δx, δỹ_i, δλ_i) and the second derivatives of g. K⁻¹ is applied through the reduced normal
  equations, as in one Gauss–Helmert step.

Second derivatives come from central differences of the analytic Jacobians: U directions for
Gauss–Markov (O(N·U²)), U + d coordinate directions for Gauss–Helmert (O(N·(U + d)²)), or,
for Gauss–Helmert models that supply them (``ConstraintKernel.second``: circle, ellipse), in
closed form; no N×N matrix. The difference steps are 1e-3 empirical standard deviations (at
least ``STEP_FLOOR`` of the magnitudes): the value does not depend on a common scale of the
observations' σs. The covariance is the theoretical one scaled by σ̂0²
(empirical, when there is redundancy): the bias grows with the actual noise.

Default threshold 0.3 (tests/test_linearity.py): the predicted bias vector matches the Monte
Carlo mean on three models; an ellipse arc at value 0.17 has χ²_U-like squared Mahalanobis
distances of its estimates (mean within 10 % of U, 95 % coverage kept), one at 2.3 a mean
above ten times U. A bias of 0.3 σ alone costs a 95 % confidence region 1–2 points of
coverage; the covariance changes at the same order, so near the threshold it may already be
20–50 % too small in the worst direction — the threshold is a warning level, not a guarantee."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import EngineError

THRESHOLD = 0.3
STEP_FLOOR = 1e-8    # difference steps: at least this fraction of the parameters' magnitudes
MEASURE = ("second-order bias of the estimate (Box 1971) in standard deviations: its "
           "Mahalanobis norm √(bᵀ Σ⁻¹ b), empirical covariance (σ̂0²-scaled)")
LINEAR = "linear model: no second-order bias (value 0)"


@dataclass
class Linearity:
    """``value`` the bias in standard deviations (None: not computed), ``bias`` the bias
    vector of the parameters (report coordinates when they are the solver's), ``measure``
    what was computed, ``acceptable`` value ≤ threshold."""

    value: float | None
    threshold: float
    acceptable: bool | None
    measure: str
    bias: np.ndarray | None = field(default=None, repr=False)
    value_theoretical: float | None = None
    bias_theoretical: np.ndarray | None = field(default=None, repr=False)

    @property
    def message(self) -> str | None:
        if self.acceptable is not False:
            return None
        return (f"the estimate is not linear enough for its covariance: its second-order "
                f"bias is {self.value:.2g} standard deviations (threshold "
                f"{self.threshold:g}), so the stated standard deviations, tests and "
                "confidence regions are too optimistic; use more or better spread "
                "observations (e.g. a longer arc), a better-conditioned parametrisation, or "
                "check with POST /v1/check/monte-carlo")


def linear() -> Linearity:
    """A linear model: value 0."""
    return Linearity(0.0, THRESHOLD, True, LINEAR, None, 0.0)


def _verdict(bias: np.ndarray, normal: np.ndarray, s0: float,
             threshold: float = THRESHOLD) -> Linearity:
    """Linearity from the theoretical bias b (σ0 = 1) and normal matrix N: value
    = s0 √(bᵀ N b) (b scales with σ0², its standard deviation with σ0)."""
    if not np.all(np.isfinite(bias)):
        return _not_computable("non-finite derivatives")
    theo = float(np.sqrt(max(float(bias @ normal @ bias), 0.0)))
    value = s0 * theo
    return Linearity(value, threshold, bool(value <= threshold), MEASURE,
                     s0 * s0 * bias, theo, bias)


def _factor(C: np.ndarray) -> np.ndarray:
    """Columns u_k with Σ_k u_k u_kᵀ = C (C symmetric positive semi-definite)."""
    w, V = np.linalg.eigh(0.5 * (C + C.T))
    return V * np.sqrt(np.clip(w, 0.0, None))


def _not_computable(why: str) -> Linearity:
    return Linearity(None, THRESHOLD, None, f"{MEASURE}; not computable here ({why})")


def _direction_step(step: float, s0: float, x: np.ndarray, u: np.ndarray) -> float:
    """The difference step h along the direction u (a column of a factor of the theoretical
    covariance): ``step`` empirical standard deviations (h = step·σ̂0, invariant to a common
    scale of the σs), but h u at least ``STEP_FLOOR`` of |x_j| in the component it moves
    most relative to its size (above the parameters' rounding, e.g. for exact data)."""
    h = step * s0
    moved = x != 0
    if moved.any():
        relative = float(np.max(np.abs(u[moved]) / np.abs(x[moved])))
        if relative > 0:
            h = max(h, STEP_FLOOR / relative)
    return h if h > 0 and np.isfinite(h) else step


def gauss_markov(linearise: Callable[[np.ndarray], np.ndarray], x: np.ndarray,
                 J: np.ndarray, s0: float, *, step: float = 1e-3) -> Linearity:
    """Box's second-order bias of l + v = f(x): ``linearise(x) -> J̃`` the whitened Jacobian,
    ``J`` = J̃ at the estimate ``x``, ``s0`` = σ̂0 (1 when unknown); the second derivatives
    by central differences of J̃ along the factor's columns, steps ``_direction_step``."""
    N = J.T @ J
    try:
        C = np.linalg.inv(N)
        d = np.zeros(J.shape[0])
        for u in _factor(C).T:
            if np.any(u):
                h = _direction_step(step, s0, x, u)
                d += (linearise(x + h * u) - linearise(x - h * u)) @ u / (2 * h)
    except (EngineError, np.linalg.LinAlgError) as exc:
        return _not_computable(str(exc))
    bias = -0.5 * C @ (J.T @ d)
    return _verdict(bias, N, s0)


def gauss_helmert(jacobians: Callable[[np.ndarray, Sequence[np.ndarray]], list],
                  plus: Callable[[np.ndarray, np.ndarray], np.ndarray], x: np.ndarray,
                  Ys: Sequence[np.ndarray], sigmas: Sequence[np.ndarray], s0: float,
                  null_space: np.ndarray | None = None, *, step: float = 1e-3,
                  base: list | None = None, constraint_covariances: list | None = None,
                  jacobian_y: Callable | None = None,
                  second_derivatives: Callable | None = None,
                  magnitude: np.ndarray | None = None) -> Linearity:
    """Second-order bias of the Gauss–Helmert estimate (``_gauss_helmert``), or a value of
    None where the derivatives cannot be evaluated. ``magnitude``: |x| in the tangent
    coordinates (the floor of the difference steps; default |x| when they are x's)."""
    try:
        with np.errstate(all="ignore"):
            return _gauss_helmert(jacobians, plus, x, Ys, sigmas, s0, null_space, step=step,
                                  base=base, Sggs=constraint_covariances,
                                  jacobian_y=jacobian_y, second=second_derivatives,
                                  magnitude=magnitude)
    except (EngineError, np.linalg.LinAlgError) as exc:
        return _not_computable(str(exc))


def _inverse_blocks(S: np.ndarray) -> np.ndarray:
    """Inverses of a stack of small symmetric matrices (1×1: a division, 2×2: the adjugate
    over the determinant)."""
    if S.shape[-1] == 2:
        s00, s01, s11 = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
        adj = np.stack([np.stack([s11, -s01], axis=1), np.stack([-s01, s00], axis=1)], axis=1)
        return adj / (s00 * s11 - s01 * s01)[:, None, None]
    return 1.0 / S if S.shape[-1] == 1 else np.linalg.inv(S)


def _gauss_helmert(jacobians, plus, x, Ys, sigmas, s0, null_space, *, step, base=None,
                   Sggs=None, jacobian_y=None, second=None, magnitude=None):
    """Second-order bias of the Gauss–Helmert estimate. ``jacobians(x, Ys, with_x=True)``
    gives per block (A, B): ∂g/∂x in tangent coordinates (I×c×k; None unless ``with_x``) and
    ∂g/∂y (I×c×d) at the parameters x and
    fitted observations Ys (I×d per block); ``plus(x, δ)`` the tangent update; ``sigmas`` the
    d×d covariance per group (I×d×d per block); ``null_space`` E of the parameter
    constraints' Jacobian (the free directions), if any. Optional: ``base`` the (A, B) at
    the estimate and ``Sggs`` the B Σ Bᵀ per block (the final linearisation's, reused);
    ``jacobian_y(b, x, Y)`` ∂g/∂y of block b alone (else from ``jacobians``);
    ``second(x, Ys)`` per block the analytic (g_xx, g_xy, g_yy) (I×c×k×k, I×c×k×d,
    I×c×d×d) instead of the central differences (``_second_differences``, tangent
    magnitudes ``magnitude``)."""
    Ys = [np.asarray(Y, dtype=float) for Y in Ys]
    if base is None:
        base = jacobians(x, Ys)
    if jacobian_y is None:
        def jacobian_y(b, xv, Y):
            shifted = list(Ys)
            shifted[b] = Y
            return jacobians(xv, shifted, with_x=False)[b][1]
    k = base[0][0].shape[2]
    if Sggs is None:
        Sggs = [B @ S @ np.swapaxes(B, 1, 2) for (_, B), S in zip(base, sigmas, strict=True)]
    Ms = [_inverse_blocks(Sgg) for Sgg in Sggs]
    N = sum(np.einsum("icu,icd,idv->uv", A, M, A) for (A, _), M in zip(base, Ms, strict=True))
    if null_space is None:
        Cxx = np.linalg.inv(N)
    else:
        E = null_space
        Cxx = E @ np.linalg.inv(E.T @ N @ E) @ E.T
    if second is not None:
        dAx, dBx, dBy = zip(*second(x, Ys), strict=True)
    else:
        if magnitude is None:
            magnitude = np.abs(x) if x.size == k else np.zeros(k)
        dAx, dBx, dBy = _second_differences(jacobians, jacobian_y, plus, x, Ys, sigmas, base,
                                            Cxx, step * float(s0), magnitude)
    from .linearity_kernels import bias_rhs, bias_rhs_scalar  # lazily: numba loads here

    rhs_x = np.zeros(k)
    for (A, B), M, S, gxx, gxy, gyy in zip(base, Ms, sigmas, dAx, dBx, dBy, strict=True):
        # first-order responses to the noise e of the group: δx = P e + (rest), δλ, δỹ, as
        # linear maps of z = [δx; e] with the joint covariance Z = [[Cxx, Cxe], [Cex, Σ]],
        # and the expected second-order terms, per group in one compiled pass (c = 1: the
        # products written out)
        kernel = bias_rhs_scalar if A.shape[1] == 1 else bias_rhs
        rhs_x += kernel(*(a if a.flags.c_contiguous and a.flags.writeable
                            and a.dtype == np.float64 else np.require(a, float, ["C", "W"])
                            for a in (A, B, M, S, gxx, gxy, gyy, Cxx)))  # one signature
    bias = Cxx @ rhs_x
    return _verdict(bias, N, s0)


def _second_differences(jacobians, jacobian_y, plus, x, Ys, sigmas, base, Cxx, step,
                        magnitude):
    """Per block g_xx, g_xy, g_yy by central differences of the analytic Jacobians, steps
    ``step`` theoretical standard deviations of the parameters and the observations (``step``
    = 1e-3 σ̂0: 1e-3 empirical ones, invariant to a common scale of the σs), at least
    ``STEP_FLOOR`` of the coordinates' magnitudes (|x| in tangent coordinates, |y|)."""
    k = base[0][0].shape[2]
    hx = np.maximum(step * np.sqrt(np.maximum(Cxx.diagonal(), 0.0)), STEP_FLOOR * magnitude)
    hx = np.where(hx > 0, hx, STEP_FLOOR * max(float(np.max(magnitude, initial=0.0)), 1.0))
    # ∂A/∂x_m, ∂B/∂x_m by central differences along the tangent coordinates (shared by all
    # groups), ∂B/∂y_n along the observation coordinates (per group its own step)
    dAx = [np.zeros((*A.shape, k)) for A, _ in base]           # I×c×k×k: g_xx
    dBx = [np.zeros((*B.shape[:2], k, B.shape[2])) for _, B in base]   # I×c×k×d: g_xy
    for m in range(k):
        e = np.zeros(k)
        e[m] = hx[m]
        hi, lo = jacobians(plus(x, e), Ys), jacobians(plus(x, -e), Ys)
        for b, ((Ah, Bh), (Al, Bl)) in enumerate(zip(hi, lo, strict=True)):
            dAx[b][..., m] = (Ah - Al) / (2 * hx[m])
            dBx[b][:, :, m, :] = (Bh - Bl) / (2 * hx[m])
    dBy = []
    for b, ((_, B), S) in enumerate(zip(base, sigmas, strict=True)):
        d = B.shape[2]
        sd = np.sqrt(np.maximum(np.einsum("idd->id", S), 0.0))
        hy = np.maximum(step * sd, STEP_FLOOR * np.abs(Ys[b]))
        hy = np.where(hy > 0, hy, STEP_FLOOR * (np.abs(Ys[b]) + 1.0))
        G = np.empty((*B.shape, d))                             # I×c×d×d: g_yy
        for n in range(d):
            shifted_hi, shifted_lo = Ys[b].copy(), Ys[b].copy()
            shifted_hi[:, n] += hy[:, n]
            shifted_lo[:, n] -= hy[:, n]
            Bh, Bl = jacobian_y(b, x, shifted_hi), jacobian_y(b, x, shifted_lo)
            G[..., n] = (Bh - Bl) / (2 * hy[:, n, None, None])
        dBy.append(G)                                          # symmetrised in bias_rhs
    return dAx, dBx, dBy


def judged(summary, linearity: Linearity | None):
    """``summary`` with its ``linearity`` set: an unacceptable value makes an ``ok`` verdict
    ``weak`` and adds its message. Returns ``summary``."""
    summary.linearity = linearity
    message = None if linearity is None else linearity.message
    if message is not None:
        if summary.verdict == "ok":
            summary.verdict = "weak"
            summary.messages = [m for m in summary.messages
                                if not m.startswith("no reason to doubt")]
        summary.messages.append(message)
    return summary


def attach(result, linearity: Linearity):
    """``result`` with ``summary.linearity`` judged (``judged``)."""
    judged(result.summary, linearity)
    return result


def carried(old, new):
    """A rebuilt summary ``new`` (after removing groups) keeping the linearity of ``old``."""
    return judged(new, getattr(old, "linearity", None))

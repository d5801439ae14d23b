"""Levenberg–Marquardt as a trust-region method (Moré 1978, the algorithm of MINPACK's lmder):
the step minimises the linearised weighted sum of squares within ‖D h‖ ≤ Δ, D the running
maximum of the column norms of the whitened Jacobian (Marquardt's scaling; a column without
influence gets the largest norm), Δ first 100 ‖D x‖ (100 ‖D h_GN‖ at x = 0): no constant that
would tie the path to the scale of the σs. The damping λ that puts the step on the
trust-region boundary comes from the SVD of the scaled Jacobian's triangular factor by
Newton's iteration on the secular equation (MINPACK's lmpar), so each iteration costs one
Householder QR of N×U (Q not formed) and work in U×U; after a rejected step the factor is
reused. Each step gets the geodesic
acceleration of Transtrum & Sethna (2012) (one more evaluation of the model), which lets the
trust region grow in curved valleys
(NIST's Bennett5 and MGH09 converge in tens instead of hundreds of iterations).

Convergence (Förstner's lecture notes, Algorithm 2, line 13): the undamped Gauss–Newton step
is below ``tolerance`` times the empirical standard deviation of every parameter at the current
point (σ̂0 = √(Ω/R) times the theoretical one: a common scale of the observations' σs changes
neither it nor the estimate), or it would reduce Ω by less than rounding (exact data, where
σ̂0 is rounding). A run whose trust region collapses is converged only if even the full
Gauss–Newton step could not reduce Ω beyond rounding; otherwise ``NotConverged`` with the
iteration history."""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache

import numpy as np
from scipy.linalg import lapack

from .deadline import check_deadline
from .errors import NonFiniteResult, NotConverged

EPS = np.finfo(float).eps


def _norm(v: np.ndarray) -> float:
    """‖v‖₂ of a vector, as ``np.linalg.norm`` computes it (√(v·v)), without its overhead."""
    return math.sqrt(float(v @ v))


def _damped(s: np.ndarray, c: np.ndarray, V: np.ndarray, lam: float) -> np.ndarray:
    """Scaled step p(λ) = V diag(s/(s²+λ)) c."""
    return V @ (s * c / (s * s + lam))


def _lambda_for_radius(s: np.ndarray, c: np.ndarray, radius: float) -> float:
    """λ > 0 with ‖p(λ)‖ = radius (‖p‖ decreases in λ), by Newton's method on
    1/‖p(λ)‖ − 1/radius (Hebden's iteration, as in MINPACK's lmpar; Moré 1978, (5.5)): with
    the SVD the derivative is exact, d‖p‖²/dλ = −2 Σ p̂ⱼ²/(sⱼ² + λ) (p̂ⱼ = sⱼcⱼ/(sⱼ² + λ)), and
    from below the root the iteration increases monotonically to it (‖p(λ)‖ is convex)."""
    sc, s2 = (s * c).tolist(), (s * s).tolist()      # U is small: scalar arithmetic
    lo = max(1e-8 * s2[-1], 1e-300)
    hi = max(s2[0], 1e-300) * 1e20 + 1.0
    lam = lo
    for _ in range(100):
        pn2 = slope = 0.0
        for a, b in zip(sc, s2, strict=True):
            w2 = (a / (b + lam)) ** 2
            pn2 += w2
            slope += w2 / (b + lam)
        pn = math.sqrt(pn2)
        if lam == lo and pn <= radius:
            return 0.0
        gap = pn / radius - 1.0
        if abs(gap) <= 1e-10 or lam >= hi:
            break
        step = gap * pn2 / slope
        if not step > 1e-14 * lam:       # converged to rounding (or rounding made it ≤ 0)
            break
        lam = min(lam + step, hi)
    return lam


@lru_cache(maxsize=64)
def _upper(u: int) -> np.ndarray:
    """The U×U mask of the upper triangle (np.triu costs more than the QR of a small J)."""
    return np.triu(np.ones((u, u)))


def _svd(R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """U, s, Vᵀ of a small square matrix (LAPACK's dgesdd as ``np.linalg.svd`` calls it,
    without its per-call overhead)."""
    u, s, vt, info = lapack.dgesdd(R)
    if info != 0:
        return np.linalg.svd(R)      # raises LinAlgError as before
    return u, s, vt


class _Householder:
    """Householder QR of [J̃ D⁻¹ | r] (one LAPACK sweep, Q not formed): R, Qᵀr, and Qᵀb for
    further vectors b from the stored reflectors."""

    def __init__(self, J: np.ndarray, scale: np.ndarray, r: np.ndarray,
                 buffer: np.ndarray | None = None) -> None:
        """``J`` / ``scale`` and ``r`` are written into ``buffer`` (N×(U+1), Fortran order;
        default a new one), which the QR overwrites: one buffer serves every iteration."""
        n, u = J.shape
        aug = np.empty((n, u + 1), order="F") if buffer is None else buffer
        np.divide(J, scale, out=aug[:, :u])
        aug[:, u] = r
        qr, tau, _work, _info = lapack.dgeqrf(aug, overwrite_a=1)
        self.R = qr[:u, :u] * _upper(u)
        self.qtr = qr[:u, u].copy()
        self._qr, self._tau, self._u = qr, tau, u

    def qt(self, b: np.ndarray) -> np.ndarray:
        """The first U entries of Qᵀ b."""
        u = self._u
        out, _work, _info = lapack.dormqr("L", "T", self._qr[:, :u], self._tau[:u],
                                          np.asfortranarray(b[:, None]), 64)
        return out[:u, 0]


def _accelerated(evaluate: Callable, x, r, omega, J, Q, Ub, s, V, scale, p, lam, predicted,
                 h: float = 0.1, limit: float = 0.75):
    """The step p + q/2 with the geodesic acceleration q (Transtrum & Sethna 2012): the
    damped least-squares solution of J̃ q = −f̃_vv (``Q``: the ``_Householder`` factor of J̃),
    f̃_vv the second directional derivative of the whitened model along the velocity p, by a
    finite difference of r along p. Kept only where it is small against the velocity
    (2‖q‖ ≤ 0.75‖p‖) and the second-order model predicts a reduction; returns (step, its
    predicted reduction)."""
    dx = p / scale
    try:
        _f, r_h, _om = evaluate(x + h * dx)
    except NonFiniteResult:
        return p, predicted
    jv = J @ dx
    fvv = (2.0 / h) * ((r - r_h) / h - jv)        # r = l̃ − f̃: f̃(x+hv) − f̃(x) = r − r_h
    q = _damped(s, -(Ub.T @ Q.qt(fvv)), V, lam)
    if not 2.0 * _norm(q) <= limit * _norm(p):     # also when q is not finite
        return p, predicted
    step = p + 0.5 * q
    model = r - J @ (step / scale) - 0.5 * fvv      # second-order model of the residuals
    pred = omega - float(model @ model)
    if not pred > 0:
        return p, predicted
    return step, pred


def minimise(evaluate: Callable, linearise: Callable, x0: np.ndarray, redundancy: int, *,
             max_iterations: int, tolerance: float, whitened_observations: np.ndarray,
             acceleration: bool = True):
    """Minimise Ω(x) = ‖r(x)‖² with ``evaluate(x) -> (f, r, Ω)`` (r whitened l − f) and
    ``linearise(x) -> J̃`` (whitened ∂f/∂x); ``whitened_observations`` (l̃) sets the rounding
    level of Ω. ``acceleration``: add the geodesic acceleration to each step. Returns
    (x, f, r, Ω, history, criterion)."""
    l_norm = _norm(whitened_observations)

    def level() -> float:
        """The rounding level of Ω: that of the whitened observations and model values
        (l̃ − r, at the current r) and of the model's terms, which carry the rounding of x
        (Σⱼ ‖∂f̃/∂xⱼ‖ |xⱼ|: model values near zero can be differences of large terms);
        computed only where a test needs it."""
        return l_norm + _norm(whitened_observations - r) + terms

    x = np.array(x0, dtype=float)
    f, r, omega = evaluate(x)
    history: list[dict] = [{"iteration": 0, "omega": omega, "damping": None,
                            "max_step_over_sigma": None, "accepted": True}]
    scale = None
    buffer = None               # the Householder sweep's N×(U+1) array, reused
    radius = None
    ratio = float("inf")
    moved = True
    for it in range(1, max_iterations + 1):
        check_deadline()
        if moved:      # after a rejected step x, J and its factors are those of the last one
            J = linearise(x)
            norms = np.sqrt(np.einsum("ij,ij->j", J, J))
            terms = float(norms @ np.abs(x))
            scale = norms if scale is None else np.maximum(scale, norms)
            if not np.all(scale > 0):   # a column without influence (yet): the largest norm
                top = float(scale.max())    # (not 1, which depends on the scale of the σs)
                scale = np.where(scale > 0, scale, top if top > 0 else 1.0)
            if buffer is None:
                buffer = np.empty((J.shape[0], J.shape[1] + 1), order="F")
            Q = _Householder(J, scale, r, buffer)
            Ub, s, Vt = _svd(Q.R)
            V = Vt.T
            c = Ub.T @ Q.qtr
            full_rank = s[-1] > 1e-13 * s[0]
            if full_rank:
                p_gn = V @ (c / s)
                # the empirical σ (σ̂0 × the theoretical): invariant to a common scale of the
                # observations' σs, as the estimate is; for exact data Ω is floored at its
                # rounding level, where also the Gauss–Newton step's reduction ‖c‖² ends it
                gn_reduction = float(c @ c)
                floor = (1e3 * EPS * (2 * l_norm + math.sqrt(omega) + terms)) ** 2
                if gn_reduction <= floor or omega <= floor:   # a bound: the exact level
                    floor = (1e3 * EPS * level()) ** 2
                s0 = math.sqrt(max(omega, floor) / max(redundancy, 1))
                sigma = np.sqrt((V * V) @ (1 / (s * s)))                    # of the scaled x
                ratio = float((np.abs(p_gn) / sigma).max()) / s0 if s0 > 0 else float("inf")
                within_rounding = gn_reduction <= floor
                if ratio < tolerance or within_rounding:
                    x_try = x + p_gn / scale
                    f_try, r_try, om_try = evaluate(x_try)
                    if om_try <= omega * (1 + 1e-12) + 1e-300:
                        x, f, r, omega = x_try, f_try, r_try, om_try
                    history.append({"iteration": it, "omega": omega, "damping": 0.0,
                                    "max_step_over_sigma": ratio, "accepted": True})
                    return x, f, r, omega, history, "stationary within rounding" if \
                        within_rounding and not ratio < tolerance else \
                        f"undamped step below {tolerance:g} standard deviations"
            else:
                p_gn = None
                ratio = float("inf")
        if radius is None:      # MINPACK's 100 ‖D x‖; at x = 0 the step's own scale (not 100:
            xn = _norm(scale * x)   # that would depend on the scale of the σs)
            if not xn > 0:
                xn = _norm(p_gn) if p_gn is not None else _norm(c) / float(s[0]) \
                    if s[0] > 0 else 1.0
            radius = 100.0 * xn if xn > 0 else 100.0
        # step: Gauss–Newton if it fits in the trust region, else damped onto its boundary
        lam = 0.0
        if p_gn is None or _norm(p_gn) > 1.1 * radius:
            lam = _lambda_for_radius(s, c, radius)
        if lam > 0 or p_gn is None:
            y = s * c / (s * s + lam) if lam > 0 else \
                np.where(s > 1e-13 * s[0], c / np.where(s > 0, s, 1.0), 0.0)   # minimum norm
            p = V @ y
            a = s * y                                     # rotated J̃ h
        else:
            p, a = p_gn, c
        pnorm = _norm(p)
        if it == 1:
            radius = min(radius, pnorm)
        aa = float(a @ a)
        predicted = 2 * float(c @ a) - aa                 # ‖r‖² − ‖r − J̃h‖²
        dirder = -(aa + lam * pnorm ** 2)                 # MINPACK's directional derivative
        step = p
        if acceleration and lam > 0:     # damped: far from the solution, curvature matters
            step, predicted = _accelerated(evaluate, x, r, omega, J, Q, Ub, s, V, scale, p,
                                           lam, predicted)
        x_try = x + step / scale
        try:
            f_try, r_try, om_try = evaluate(x_try)
        except NonFiniteResult:
            om_try = np.inf
        rho = (omega - om_try) / predicted if predicted > 0 else -1.0
        accepted = bool(rho >= 1e-4)
        # radius update of MINPACK's lmder
        if rho <= 0.25:
            actual = 1.0 - om_try / omega if np.isfinite(om_try) and omega > 0 else -np.inf
            dd = dirder / omega if omega > 0 else 0.0
            temp = 0.5 if actual >= 0 else 0.5 * dd / (dd + 0.5 * actual)
            if not np.isfinite(om_try) or 0.01 * om_try >= omega or not (temp >= 0.1):
                temp = 0.1
            radius = temp * min(radius, 10.0 * pnorm)
        elif lam == 0.0 or rho >= 0.75:
            radius = 2.0 * pnorm
        moved = accepted
        if accepted:
            x, f, r, omega = x_try, f_try, r_try, om_try
        history.append({"iteration": it, "omega": omega, "damping": lam,
                        "max_step_over_sigma": ratio, "accepted": accepted})
        if not accepted and lam == 0.0 and full_rank and \
                float(c @ c) <= 1e3 * EPS * omega + (1e3 * EPS * level()) ** 2:
            # the full Gauss–Newton step failed although it promised less than rounding:
            # take it if Ω rose only by rounding (as on convergence)
            history[-1]["predicted_reduction"] = float(c @ c)
            if om_try <= omega * (1 + 1e-12) + 1e-300:
                x, f, r, omega = x_try, f_try, r_try, om_try
            return x, f, r, omega, history, "stationary within rounding"
        if radius <= 1e-14 * max(_norm(scale * x), 1e-300):
            # the trust region has collapsed: stationary to working precision?
            predicted_gn = float(c @ c) if full_rank else float(c[s > 1e-13 * s[0]] @ c[
                s > 1e-13 * s[0]])
            floor = 1e-10 * omega + (1e3 * EPS * level()) ** 2 + 1e-300
            history[-1]["predicted_reduction"] = predicted_gn
            if full_rank and predicted_gn <= floor:
                return x, f, r, omega, history, "stationary within rounding"
            raise NotConverged(
                "Levenberg–Marquardt cannot reduce the weighted sum of squared residuals any "
                f"further, but the Gauss–Newton step ({ratio:.3g} standard deviations) would "
                f"still reduce it by {predicted_gn:.3g}"
                + ("" if full_rank else "; the Jacobian is singular here (a parameter has no "
                   "influence on the model at this point)")
                + ": the start values are poor or the problem is ill-posed near them",
                path=("parameters",), history=history)
    raise NotConverged(f"no convergence within {max_iterations} iterations (last undamped "
                       f"step: {ratio:.3g} standard deviations)", path=("parameters",),
                       history=history)

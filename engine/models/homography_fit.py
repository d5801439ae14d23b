"""The homography from pairs whose source points are held fixed: the Gauss–Helmert iteration
of ``engine.gauss_helmert`` (Förstner ch. 7.5, Algorithm 2) written out for this case, with the
per-point blocks vectorised and one QR of the 2n×8 whitened design per iteration.

With Σ_s = 0 (the source fixed) every quantity of the general iteration reduces exactly
(Förstner 6.5.2): per pair B = ∂g/∂[s, t] = [∂T/∂s, −I], Σ_gg = B Σ Bᵀ = Σ_t, the
contradictions c_g = −(g + B(l − ỹ)) = (t − m_t) − T'(x; s − m_s) no longer depend on the
fitted observations ỹ, the fitted sources stay the sources, and the fitted targets of the
linearised step are t − u (u = c_g − X Δx). The iteration is therefore the Gauss–Newton
iteration of the Gauss–Markov model t + v = T(x; s), taken here with the same steps, the same
step-length control on Ω*(x) = Σ c_gᵀ Σ_t⁻¹ c_g, the same convergence test and history as the
general one, and the result is assembled from the same final linearisation
(``engine.assemble.assemble_result``). Of the second-order bias (``engine.linearity``) only the
g_xx terms remain (the g_xy, g_yy terms meet zero covariances and a constant −I): per pair
r_i = −½ tr(∂²g_i/∂δ² Σ_δδ), b = Σ_δδ Σ_i A_iᵀ Σ_t,i⁻¹ r_i (Box 1971, (2.4)), with ∂A/∂δ by the
same central differences (steps 1e-3 σ̂0 σ_δ) along the tangent coordinates.

Whatever leaves the usual path — a non-finite value, a singular covariance block, a rank
defect, the slow-convergence Newton step of the general iteration, no convergence — reruns the
general Gauss–Helmert fit, which reports it (``fit_fixed_source`` returns ``None``)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .. import linearity
from ..assemble import assemble_result, interest_indices
from ..covariance import ObservationCovariance
from ..deadline import check_deadline
from ..errors import EngineError
from ..gauss_helmert import EPS, constraint_covariance
from ..groups import Groups
from ..linalg import RANK_RTOL, LeastSquaresFactor
from ..result import Convergence, EstimationResult, TestOptions
from . import homography_kernels as kernels
from .homography_kernels import tangent_basis


class _Leave(Exception):
    """The fixed-source path does not apply here: the general iteration takes over."""


class FixedSourceHomography:
    """The pairs (s_i, t_i) with fixed s_i and target blocks Σ_t,i, for a ``Homography2D``
    whose centroids m_s, m_t and Hartley scales s₁, s₂ are set (``initial`` ran)."""

    def __init__(self, model, S: np.ndarray, T: np.ndarray, St: np.ndarray) -> None:
        self.model, self.S, self.T = model, S, np.ascontiguousarray(T)
        self.n = n = len(S)
        self.s2 = float(model.s2)
        Ph = np.empty((n, 3))
        Ph[:, :2] = model.s1 * (S - model.m_s)        # p̃ = [s₁ (s − m_s), 1], fixed
        Ph[:, 2] = 1.0
        self.Ph = Ph
        self.Tc = np.ascontiguousarray(T - model.m_t)          # (the kernels take C order)
        a, b, c = St[:, 0, 0], St[:, 0, 1], St[:, 1, 1]
        if not (np.all(a > 0) and np.array_equal(St[:, 1, 0], b)):
            raise _Leave
        self.St = St
        l00 = np.sqrt(a)                              # Cholesky factor of Σ_t per pair
        l10 = b / l00
        d = c - l10 * l10
        if not np.all(d > 0):
            raise _Leave
        self.l00, self.l10, self.l11 = l00, l10, np.sqrt(d)
        det = a * c - b * b
        self.w00, self.w01, self.w11 = c / det, -b / det, a / det      # Σ_t⁻¹
        self.sd = np.sqrt(np.stack([a, c], axis=1))
        self.diagonal = not b.any()

    # -- the model, per pair in compiled kernels ----------------------------------------------
    def merit(self, x: np.ndarray) -> tuple[np.ndarray | None, float]:
        """The fitted targets ỹ(x) = t − c_g and Ω*(x) = Σ c_gᵀ Σ_t⁻¹ c_g
        (``GaussHelmertIteration.project``); (None, ∞) where they are not finite."""
        c = np.empty((self.n, 2))
        omega = kernels.merit(self.Ph, self.Tc, x, self.s2, self.w00, self.w01, self.w11, c)
        if not np.isfinite(omega):
            return None, np.inf
        return self.T - c, omega

    def weight(self, c: np.ndarray) -> np.ndarray:
        """Σ_t⁻¹ c per pair."""
        out = np.empty_like(c)
        out[:, 0] = self.w00 * c[:, 0] + self.w01 * c[:, 1]
        out[:, 1] = self.w01 * c[:, 0] + self.w11 * c[:, 1]
        return out

    # -- one linearisation ---------------------------------------------------------------------
    def linearise(self, x: np.ndarray):
        """c_g, A, the whitened design and contradictions, and the tangent basis J at x."""
        n = self.n
        J = tangent_basis(x)
        c, A = np.empty((n, 2)), np.empty((n, 2, 8))
        Xw, cw = np.empty((2 * n, 8)), np.empty(2 * n)
        kernels.linearise(self.Ph, self.Tc, x, J, self.s2, self.l00, self.l10, self.l11, c, A,
                          Xw, cw)
        if not (np.isfinite(cw.sum()) and np.isfinite(Xw.sum())):
            raise _Leave
        return c, A, Xw, cw, J

    def step(self, x: np.ndarray):
        """Δx, the variances of the tangent corrections, Ω and the fitted targets of the
        linearised step, and J (``GaussHelmertIteration.solve`` and its factor's F)."""
        c, A, Xw, cw, J = self.linearise(x)
        dx, var = np.empty(8), np.empty(8)
        if not kernels.gauss_newton_step(Xw, cw, dx, var) < 1e-3 / RANK_RTOL:
            raise _Leave                  # (nearly) rank deficient: the general fit names it
        Y_lin = np.empty((self.n, 2))
        omega = kernels.linearised_update(c, A, dx, self.w00, self.w01, self.w11, self.T, Y_lin)
        return dx, var, omega, Y_lin, J

    def final(self, x: np.ndarray, names: Sequence[str]):
        """A, the factor (parameter map to the reported h), u = c_g − A Δx and Ω of the final
        linearisation (``GaussHelmertIteration.solve(final=True)``)."""
        c, A, Xw, cw, _ = self.linearise(x)
        factor = LeastSquaresFactor(Xw, names, path=("parameters",), rhs=cw,
                                    parameter_map=self.model.report_jacobian(x))
        u = c - A @ factor.solve(cw)
        return A, factor, u, float(np.vdot(u, self.weight(u)))


def fit_fixed_source(model, S: np.ndarray, T: np.ndarray, St: np.ndarray, x0: np.ndarray, *,
                     options: TestOptions | None,
                     parameters_of_interest: Sequence[str | int] | None,
                     max_iterations: int, tolerance: float) -> EstimationResult | None:
    """The result ``fit_gauss_helmert_blocks`` gives for the pairs with the source fixed
    (module docstring), or ``None`` where the general iteration has to run."""
    names = list(model.parameter_names)
    interest = interest_indices(names, parameters_of_interest)
    try:
        with np.errstate(all="ignore"):
            problem = FixedSourceHomography(model, S, T, St)
            x, Y, history = _iterate(problem, x0 / np.linalg.norm(x0), names, max_iterations,
                                     tolerance)
            return _result(problem, x, Y, history, names, options, interest)
    except (_Leave, EngineError, np.linalg.LinAlgError):
        return None


def _iterate(p: FixedSourceHomography, x: np.ndarray, names: list[str], max_iterations: int,
             tolerance: float) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """``GaussHelmertIteration.run`` for the fixed source: the estimate, the fitted targets and
    the history; ``_Leave`` where the general iteration would leave its Gauss–Newton steps."""
    Y = p.T.copy()
    redundancy = 2 * p.n - 8
    merit: float | None = None
    previous_ratio = np.inf
    history: list[dict] = []
    # Ω's rounding level, bounded from above (the general iteration's ``omega_level``: the
    # whitened terms 2 |t| and |A| |x| of the contradictions, here ≤ 2 (|t| + |T(x)|) ≈ 4 |t|):
    # where Ω comes within 100× of it (exact data), the general iteration decides, with its
    # own floor of σ̂0
    level = 4.0 * float(np.sqrt(np.sum(p.T * p.T / (p.sd * p.sd))))
    near_rounding = (1e5 * EPS * level) ** 2
    for it in range(1, max_iterations + 1):
        check_deadline()
        dx, var, omega, Y_lin, J = p.step(x)
        if omega <= near_rounding:
            raise _Leave
        ratio_x, rounding, ratio_y, y_rounding = kernels.step_measures(
            x, J, dx, var, omega, redundancy, Y_lin, Y, p.sd)
        # (the general iteration also ends when the step reduces Ω by less than Ω's rounding
        # level; away from exact data that is a step at rounding, which this path takes one
        # iteration later at most: the estimate agrees to rounding)
        converged = (ratio_x < tolerance or rounding) and (ratio_y < tolerance or y_rounding)
        if merit is None:
            merit = p.merit(x)[1]
        if it > 3 and ratio_x > 0.5 * previous_ratio:
            raise _Leave                  # the general iteration tries a profile Newton step
        previous_ratio = ratio_x
        x_try = _plus(x, dx, J)
        Y_proj, m_try = p.merit(x_try)
        alpha = 1.0
        # as the general iteration: 1e-12 of Ω* and its rounding (scale with Ω*); the floor
        # term there is below near_rounding here
        slack = 1e-12 * merit + 20 * EPS * level * float(np.sqrt(max(merit, 0.0)))
        while not m_try <= merit + slack and alpha > 1 / 64:
            alpha /= 2
            x_try = _plus(x, alpha * dx, J)
            Y_proj, m_try = p.merit(x_try)
        if np.isfinite(m_try):
            merit, Y = m_try, Y_proj
        x = x_try
        history.append({"iteration": it, "omega": omega, "max_step_over_sigma": ratio_x,
                        "max_observation_change_over_sigma": ratio_y, "step_length": alpha,
                        "step": "gauss-newton"})
        if converged:
            return x, Y, history
        if not np.isfinite(ratio_x):
            break
    raise _Leave                          # not converged: the general fit reports it


def _plus(x: np.ndarray, delta: np.ndarray, J: np.ndarray) -> np.ndarray:
    """The unit-vector update N(x + J δ) (``UnitVector.plus``)."""
    y = x + J @ delta
    n = np.sqrt(y @ y)                     # (what np.linalg.norm computes)
    if not np.isfinite(n) or n == 0:
        raise _Leave
    return y / n


def _result(p: FixedSourceHomography, x: np.ndarray, Y: np.ndarray, history: list[dict],
            names: list[str], options: TestOptions | None,
            interest: list[int] | None) -> EstimationResult:
    """``GaussHelmertIteration.result``: the diagnostics of the constraint groups from a final
    linearisation at the converged (x, ỹ), and the second-order bias."""
    n = p.n
    A, factor, u, omega = p.final(x, names)
    if p.diagonal:                        # Σ_gg = Σ_t: diagonal when every Σ_t,i is
        groups = Groups.uniform(n, 2)
        cov_g = ObservationCovariance("diagonal", 2 * n, sigmas=p.sd.ravel())
    else:
        cov_g, groups = constraint_covariance([2], [n], [p.St])
    fitted = np.empty((n, 4))
    fitted[:, :2], fitted[:, 2:] = p.S, Y
    residuals = np.zeros((n, 4))
    residuals[:, 2:] = Y - p.T
    result = assemble_result(
        names=names, values=p.model.report(x), factor=factor, cov=cov_g, groups=groups,
        residual=-u.ravel(), omega=omega, redundancy=2 * n - 8, options=options,
        interest=interest, fitted=fitted.ravel(), observation_residuals=residuals.ravel(),
        convergence=Convergence(converged=True, iterations=len(history), history=history,
                                method="gauss-helmert"),
        extras={"ambient_parameters": x})
    vf = result.variance_factor.estimate
    s0 = 1.0 if vf is None else float(np.sqrt(vf))
    try:
        lin = _second_order_bias(p, x, A, s0)
    except (EngineError, np.linalg.LinAlgError) as exc:
        lin = linearity._not_computable(str(exc))
    lin.bias = None                        # tangent coordinates: not the reported parameters
    return linearity.attach(result, lin)


def _second_order_bias(p: FixedSourceHomography, x: np.ndarray, A: np.ndarray,
                       s0: float, step: float = 1e-3) -> linearity.Linearity:
    """``linearity._gauss_helmert`` for the fixed source (module docstring): the central
    differences of A along the tangent coordinates m, steps h_m = 1e-3 σ̂0 σ_δm, in one
    compiled pass (``homography_kernels.bias_rhs``)."""
    MA = np.empty_like(A)                             # Σ_t⁻¹ A per pair
    MA[:, 0] = p.w00[:, None] * A[:, 0] + p.w01[:, None] * A[:, 1]
    MA[:, 1] = p.w01[:, None] * A[:, 0] + p.w11[:, None] * A[:, 1]
    N = np.einsum("icu,icv->uv", A, MA)
    Cxx = np.linalg.inv(N)
    # steps of 1e-3 empirical σ, at least 1e-8 of the tangent coordinate's magnitude
    # (``linearity.gauss_helmert``: invariant to a common scale of the σs)
    J = tangent_basis(x)
    magnitude = np.abs(x) @ np.abs(J)
    hx = np.maximum(step * s0 * np.sqrt(np.maximum(Cxx.diagonal(), 0.0)), 1e-8 * magnitude)
    hx = np.where(hx > 0, hx, 1e-8 * max(float(magnitude.max()), 1.0))
    rhs = kernels.bias_rhs(p.Ph, x, J, hx, Cxx, p.s2, MA)
    bias = Cxx @ rhs
    return linearity._verdict(bias, N, s0)

"""Gauss–Newton with step halving on the whitened sparse Jacobian of a network. Converged when
every step is below ``TOLERANCE`` standard deviations (σ_j ≥ 1/√N_jj bounds the step in σ
without a selected inverse per iteration, with the empirical σ̂0 clipped to [1e-4, 1] as in
``engine.levenberg_marquardt``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from ..deadline import check_deadline
from ..errors import NotConverged
from .observations import NetworkModel

TOLERANCE = 1e-8
ROUNDING_STEP = 1e-6
OMEGA_RESOLUTION = 1e-8   # relative: decreases of Ω below this are not resolved by rounding
MAX_ITERATIONS = 50


def gauss_newton(model: NetworkModel, Linv: sp.csr_matrix, observed: np.ndarray,
                  x: np.ndarray, keep: np.ndarray, solver_class, redundancy: int):
    """Gauss–Newton with step halving on the parameters ``keep`` (the others held). The normal
    equations are refactorised only when the iteration slows down: a step with the factor of
    an earlier iterate, N₀⁻¹ J(x)ᵀ r(x), has the same fixed point (the gradient vanishes) and
    converges linearly at the rate of the geometry's change, so good approximate coordinates
    cost two factorisations instead of one per iteration."""
    names = [model.parameter_names[j] for j in keep]
    cmap = np.full(model.n_params, -1, dtype=np.int64)
    cmap[keep] = np.arange(keep.size)
    f, J = model.evaluate(x, columns=cmap)
    r = -(Linv @ model.residual(f, observed))
    omega = float(r @ r)
    history: list[dict[str, Any]] = [{"iteration": 0, "omega": omega, "step": None,
                                      "max_step_over_sigma": None, "refactorised": None}]
    solver = None
    previous = np.inf
    for it in range(1, MAX_ITERATIONS + 1):
        check_deadline()
        Jw = (Linv @ J).tocsr()
        fresh = solver is None
        if fresh:
            solver = solver_class(Jw, names)
        dx = solver.solve_normal(Jw.T @ r)
        col = np.sqrt(np.asarray(Jw.multiply(Jw).sum(axis=0)).ravel())
        s0 = np.sqrt(omega / redundancy) if redundancy > 0 else 1.0
        bound = float(np.max(np.abs(dx) * col) / np.clip(s0, 1e-4, 1.0)) if dx.size else 0.0
        # a step whose predicted decrease ‖Ã dx‖² is below the resolution of Ω (rounding of
        # the residuals of large coordinates) is taken whole: comparing Ω's there is noise
        tiny = float(np.sum(np.square(Jw @ dx))) <= OMEGA_RESOLUTION * omega
        t = 1.0
        for _ in range(30):
            x_try = x.copy()
            x_try[keep] += t * dx
            f_try, J_try = model.evaluate(x_try, columns=cmap)
            r_try = -(Linv @ model.residual(f_try, observed))
            om_try = float(r_try @ r_try)
            if np.isfinite(om_try) and (om_try <= omega * (1 + 1e-10) + 1e-300 or (
                    tiny and t == 1.0 and om_try <= omega * (1 + 1e-6))):
                break
            t *= 0.5
        else:
            om_try = np.inf
        accepted = bool(np.isfinite(om_try))
        omega_before = omega
        history.append({"iteration": it, "omega": om_try if accepted else omega,
                        "step": t if accepted else 0.0, "max_step_over_sigma": bound,
                        "refactorised": fresh})
        if accepted:
            x, f, J, r, omega = x_try, f_try, J_try, r_try, om_try
        if bound < TOLERANCE:
            return x, history, f"step below {TOLERANCE:g} standard deviations"
        # the rounding floor: with (nearly) exact data σ̂0 is tiny and the step in its units
        # stalls above the tolerance; a step of a fresh factor that is below ROUNDING_STEP a
        # priori standard deviations and no longer reduces Ω is as converged as it gets
        theoretical = bound * float(np.clip(s0, 1e-4, 1.0))
        if fresh and theoretical < ROUNDING_STEP and om_try >= omega_before * (1 - 1e-12):
            return x, history, (f"stationary within rounding (step {theoretical:.2g} a priori "
                                "standard deviations, Ω no longer decreases)")
        if not accepted and fresh:
            if bound < 1e-4:
                return x, history, "stationary within rounding"
            raise NotConverged("Gauss–Newton cannot reduce the weighted sum of squared "
                               f"residuals although the step is {bound:.3g} standard "
                               "deviations: the approximate coordinates are too poor",
                               path=("points",), history=history)
        if t < 1.0 or bound > 0.1 * previous:
            solver = None                                   # slow: refactorise
        previous = bound
    raise NotConverged(f"no convergence within {MAX_ITERATIONS} iterations (last step "
                       f"{bound:.3g} standard deviations)", path=("points",), history=history)

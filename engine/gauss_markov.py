"""Gauss–Markov model l + v = f(x), D(l) = Σ (Förstner (6.4), (6.65)).

Linear: f(x) = A x + a, solved in one step. Non-linear: Gauss–Newton with Levenberg–Marquardt
safeguarding; convergence when the undamped step is below ``tolerance`` times the parameters'
standard deviations; the covariance is taken at convergence from the undamped normal equations."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from . import linearity
from .assemble import assemble_result, interest_indices, parameter_names_for
from .covariance import ObservationCovariance, covariance_or_sigma
from .errors import InvalidInput, NonFiniteResult, NotEnoughObservations
from .groups import Groups
from .levenberg_marquardt import minimise
from .linalg import LeastSquaresFactor
from .priors import ParameterPrior, augment_linear, augment_model, augment_observations
from .result import Convergence, EstimationResult, TestOptions


def _all_finite(value: np.ndarray) -> bool:
    """Whether every entry is finite: a finite sum says so without an N-sized mask (the mask
    only when the sum is not finite, e.g. by overflow)."""
    with np.errstate(over="ignore", invalid="ignore"):
        total = np.add.reduce(value, axis=None)
    return bool(np.isfinite(total)) or bool(np.all(np.isfinite(value)))


def as_matrix(value, path: tuple, name: str) -> np.ndarray:
    try:
        A = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be a rectangular array of numbers", path=path) from exc
    if A.ndim != 2 or A.shape[0] == 0 or A.shape[1] == 0:
        raise InvalidInput(f"{name} must be a non-empty 2-D array, got shape {A.shape}", path=path)
    if not _all_finite(A):
        i, j = map(int, np.argwhere(~np.isfinite(A))[0])
        raise InvalidInput(f"{name} contains a non-finite number", path=(*path, i, j))
    return A


def as_vector(value, n: int | None, path: tuple, name: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be a list of numbers", path=path) from exc
    if v.ndim != 1 or v.size == 0:
        raise InvalidInput(f"{name} must be a non-empty list of numbers", path=path)
    if n is not None and v.size != n:
        raise InvalidInput(f"{name} must have {n} entries, got {v.size}", path=path)
    if not _all_finite(v):
        raise InvalidInput(f"{name} contains a non-finite number",
                           path=(*path, int(np.argmax(~np.isfinite(v)))))
    return v


def setup_observations(n_obs: int, n_params: int, covariance, groups, names, interest
                       ) -> tuple[Groups, ObservationCovariance, list[str], list[int] | None]:
    """Checked groups (default: one per observation), covariance (default: identity; regular,
    following the groups), parameter names and indices of interest of a Gauss–Markov model
    with ``n_obs`` observations and ``n_params`` parameters."""
    if not isinstance(groups, Groups):
        groups = Groups(n_obs, groups)
    if groups.n_obs != n_obs:
        raise InvalidInput(f"groups cover {groups.n_obs} observations, there are {n_obs}",
                           path=("groups",))
    if covariance is None:
        covariance = ObservationCovariance.identity(n_obs)
    if covariance.n_obs != n_obs:
        raise InvalidInput(f"covariance is for {covariance.n_obs} observations, there are "
                           f"{n_obs}", path=("covariance",))
    if not covariance.follows(groups):
        raise InvalidInput("covariance blocks must follow the observation groups",
                           path=("covariance", "blocks"))
    covariance._require_regular()
    names = parameter_names_for(n_params, names)
    interest = interest_indices(names, interest)
    if n_obs < n_params:
        raise NotEnoughObservations(f"{n_obs} observations cannot determine {n_params} "
                                    "parameters", path=("observations",))
    return groups, covariance, names, interest


def adjust_linear(design_matrix, observations, *, constant=None,
                  covariance: ObservationCovariance | None = None, sigma: float | None = None,
                  groups: Groups | Sequence[Sequence[int]] | None = None,
                  parameter_names: Sequence[str] | None = None,
                  parameters_of_interest: Sequence[str | int] | None = None,
                  options: TestOptions | None = None,
                  priors: ParameterPrior | None = None) -> EstimationResult:
    """Linear Gauss–Markov model E(l) = A x + a, D(l) = Σ: estimate with full self-diagnosis.
    ``priors``: a Gaussian prior on some parameters, appended as one more observation group
    (``engine.priors``; the estimate is the MAP one, Förstner (5.39)). ``sigma``: the same
    standard deviation for every observation, instead of ``covariance``."""
    A = as_matrix(design_matrix, ("design_matrix",), "design_matrix")
    n, u = A.shape
    lvec = as_vector(observations, n, ("observations",), "observations")
    covariance = covariance_or_sigma(covariance, sigma, n)
    a = None if constant is None else as_vector(constant, n, ("constant",), "constant")
    if priors is not None:
        a = np.zeros(n) if a is None else a
        groups, covariance = setup_observations(n, 0, covariance, groups, None, None)[:2]
        A, lvec, a, covariance, groups = augment_linear(
            A, lvec, a, covariance, groups, priors, parameter_names_for(u, parameter_names))
        n = A.shape[0]
    groups, cov, names, interest = setup_observations(n, u, covariance, groups,
                                                      parameter_names, parameters_of_interest)
    bt = cov.whiten(lvec if a is None else lvec - a)
    At = cov.whiten(A)                    # a fresh N×U array unless Σ = I: scaled in place
    factor = LeastSquaresFactor(At, names, rhs=bt, overwrite_design=not np.shares_memory(At, A))
    x = factor.solve(bt)
    del At, bt                            # N-sized temporaries not kept through the diagnostics
    fitted = A @ x
    if a is not None:
        fitted += a
    v = fitted - lvec
    vt = cov.whiten(v)
    omega = float(vt @ vt)
    del vt
    return linearity.attach(assemble_result(
        names=names, values=x, factor=factor, cov=cov, groups=groups, residual=v,
        omega=omega, redundancy=n - u, options=options, interest=interest,
        fitted=fitted), linearity.linear())


def _check_finite(value: np.ndarray, what: str, x: np.ndarray, names: list[str]) -> None:
    if not _all_finite(value):
        at = ", ".join(f"{k}={v:.6g}" for k, v in zip(names, x, strict=True))
        raise NonFiniteResult(f"the {what} is not finite at the parameters {at}",
                              path=("parameters",))


def fit_nonlinear(model: Callable[[np.ndarray], np.ndarray],
                  jacobian: Callable[[np.ndarray], np.ndarray], start, observations, *,
                  covariance: ObservationCovariance | None = None, sigma: float | None = None,
                  groups: Groups | Sequence[Sequence[int]] | None = None,
                  parameter_names: Sequence[str] | None = None,
                  parameters_of_interest: Sequence[str | int] | None = None,
                  options: TestOptions | None = None, max_iterations: int = 500,
                  tolerance: float = 1e-8, extras: dict | None = None,
                  priors: ParameterPrior | None = None) -> EstimationResult:
    """Non-linear Gauss–Markov model l + v = f(x) by trust-region Levenberg–Marquardt
    (``engine.levenberg_marquardt``): converged when the undamped Gauss–Newton step is below
    ``tolerance`` σ for every parameter; otherwise ``NotConverged`` with the history. The
    covariance is taken at the estimate from the undamped normal equations. ``priors``: as for
    ``adjust_linear`` (its pseudo-observations follow the observations in ``fitted``)."""
    x = as_vector(start, None, ("parameters",), "start values").copy()
    lvec = as_vector(observations, None, ("observations",), "observations")
    n, u = lvec.size, x.size
    covariance = covariance_or_sigma(covariance, sigma, n)       # σ for all, if given
    if priors is not None:
        groups, covariance = setup_observations(n, 0, covariance, groups, None, None)[:2]
        model, jacobian, lvec = augment_model(model, jacobian, lvec, priors,
                                              parameter_names_for(u, parameter_names))
        covariance, groups = augment_observations(covariance, groups, priors.covariance)
        n = lvec.size
    groups, cov, names, interest = setup_observations(n, u, covariance, groups,
                                                      parameter_names, parameters_of_interest)
    redundancy = n - u
    # Σ = I (no covariance given): whitening divides by ones, so it is skipped (same numbers;
    # the model's and the Jacobian's arrays are fresh on every call)
    whiten = (lambda M: M) if cov.kind == "diagonal" and bool(np.all(cov.sigmas == 1.0)) \
        else cov.whiten

    def evaluate(xv):
        f = np.asarray(model(xv), dtype=float).reshape(-1)
        if f.size != n:
            raise InvalidInput(f"the model gives {f.size} values for {n} observations",
                               path=("model",))
        _check_finite(f, "model", xv, names)
        r = whiten(lvec - f)
        with np.errstate(over="ignore"):
            return f, r, float(r @ r)

    def linearise(xv):
        J = np.asarray(jacobian(xv), dtype=float).reshape(n, u)
        _check_finite(J, "Jacobian of the model", xv, names)
        return whiten(J)

    x, f, _r, omega, history, criterion = minimise(
        evaluate, linearise, x, redundancy, max_iterations=max_iterations, tolerance=tolerance,
        whitened_observations=whiten(lvec))
    Jt = linearise(x)
    factor = LeastSquaresFactor(Jt, names, path=("parameters",))
    v = f - lvec
    convergence = Convergence(converged=True, iterations=len(history) - 1, history=history,
                              method="levenberg-marquardt", criterion=criterion)
    result = assemble_result(names=names, values=x, factor=factor, cov=cov, groups=groups,
                             residual=v, omega=omega, redundancy=redundancy, options=options,
                             interest=interest, fitted=f, convergence=convergence,
                             extras=extras)
    s0 = 1.0 if result.variance_factor.estimate is None else \
        float(np.sqrt(result.variance_factor.estimate))
    return linearity.attach(result, linearity.gauss_markov(linearise, x, Jt, s0))

"""Turning a solved (linearised) Gauss–Markov problem into the result every estimator returns:
both covariances (σ0² = 1 and σ̂0²-scaled), the variance factor test and the self-diagnosis."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .covariance import ObservationCovariance
from .diagnostics import diagnose_groups, summarize
from .errors import InvalidInput
from .groups import Groups
from .linalg import LeastSquaresFactor
from .result import Convergence, EstimationResult, TestOptions, VarianceFactor
from .stats import TestLevels, variance_factor_test


def parameter_names_for(n_params: int, names: Sequence[str] | None,
                        path: tuple = ("parameter_names",)) -> list[str]:
    if names is None:
        return [f"x{j + 1}" for j in range(n_params)]
    names = [str(n) for n in names]
    if len(names) != n_params:
        raise InvalidInput(f"{len(names)} parameter names for {n_params} parameters", path=path)
    seen: dict[str, int] = {}
    for j, n in enumerate(names):
        if not n:
            raise InvalidInput("parameter names must not be empty", path=(*path, j))
        if n in seen:
            raise InvalidInput(f"parameter name '{n}' is used twice (positions {seen[n]} and {j})",
                               path=(*path, j))
        seen[n] = j
    return names


def interest_indices(names: Sequence[str], interest: Sequence[str | int] | None,
                     path: tuple = ("parameters_of_interest",)) -> list[int] | None:
    """Parameters of interest (names or indices) as sorted unique indices."""
    if interest is None:
        return None
    if len(interest) == 0:
        raise InvalidInput("parameters_of_interest must name at least one parameter", path=path)
    out = []
    for k, p in enumerate(interest):
        if isinstance(p, bool):
            raise InvalidInput("parameters of interest are names or indices", path=(*path, k))
        if isinstance(p, (int, np.integer)):
            if not 0 <= p < len(names):
                raise InvalidInput(f"parameter index {p} is outside 0..{len(names) - 1}",
                                   path=(*path, k))
            out.append(int(p))
        elif p in names:
            out.append(list(names).index(p))
        else:
            raise InvalidInput(f"unknown parameter '{p}' (parameters: {', '.join(names)})",
                               path=(*path, k))
    if len(set(out)) != len(out):
        raise InvalidInput("a parameter of interest is named twice", path=path)
    return sorted(out)


def variance_factor(omega: float, redundancy: int, levels: TestLevels) -> VarianceFactor:
    if redundancy <= 0:
        return VarianceFactor(estimate=None, redundancy=redundancy, omega=float(omega), test=None,
                              reason="the redundancy is zero: the data are fitted exactly and "
                              "cannot tell whether the model or the stated uncertainty is right")
    est = float(omega) / redundancy
    return VarianceFactor(estimate=est, redundancy=redundancy, omega=float(omega),
                          test=variance_factor_test(est, redundancy,
                                                    levels.options.alpha_variance_factor))


def assemble_result(*, names: list[str], values: np.ndarray, factor: LeastSquaresFactor,
                    cov: ObservationCovariance, groups: Groups, residual: np.ndarray,
                    omega: float, redundancy: int, options: TestOptions | None,
                    interest: list[int] | None, fitted: np.ndarray,
                    observation_residuals: np.ndarray | None = None,
                    convergence: Convergence | None = None,
                    extras: dict | None = None) -> EstimationResult:
    """``residual`` is what the diagnostics test (the observations' v in a Gauss–Markov model,
    the constraints' v_g in a Gauss–Helmert model); ``observation_residuals`` (default: the
    same) is reported as ``residuals``."""
    levels = TestLevels(options)
    vf = variance_factor(omega, redundancy, levels)
    diag = diagnose_groups(factor, cov, groups, residual, levels, interest)
    summary = summarize(diag, vf, interest is not None)
    cov_theo = factor.covariance()
    cov_emp = cov_theo * vf.estimate if vf.estimate is not None else None
    return EstimationResult(
        parameter_names=names, values=np.asarray(values, dtype=float),
        covariance_theoretical=cov_theo, covariance_empirical=cov_emp,
        fitted=np.asarray(fitted, dtype=float),
        residuals=np.asarray(residual if observation_residuals is None
                             else observation_residuals, dtype=float),
        variance_factor=vf, diagnostics=diag, summary=summary, convergence=convergence,
        parameters_of_interest=interest, extras=extras or {}, factor=factor)

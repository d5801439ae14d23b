"""Estimation problems that can be re-estimated: from a subset of their observation groups
and with the variances of their groups rescaled. What data snooping (remove groups), robust
M-estimation (rescale by 1/w), RANSAC's final estimate (keep the inliers), variance component
estimation (rescale by σ_k²) and the Monte Carlo self-check share.

Group ids are always those of the original problem (``problem.groups``); ``estimate(keep)``
takes them in ascending order. The estimate's diagnostics are numbered over the kept groups;
``kept_observations(keep)`` and ``diagnostic_indices(keep)`` map its fitted values and its
diagnostics' indices back to the original problem."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np
from scipy import special

from .covariance import ObservationCovariance
from .gauss_markov import adjust_linear, as_matrix, as_vector
from .groups import Groups
from .result import EstimationResult, TestOptions


def observations_of(groups: Groups, keep: np.ndarray) -> np.ndarray:
    """Original indices of the observations of the groups ``keep``, ascending (the order of
    the observations in ``groups.subset(keep)``)."""
    parts = [groups.members(int(g)) for g in keep]
    return np.sort(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int64)


def group_test(w: np.ndarray, S: np.ndarray) -> tuple[float, float]:
    """Test statistic (z = −w/σ_w, or sqrt(X/d)) and p-value of a misclosure w, D(w) = S."""
    d = w.size
    X = float(w @ np.linalg.solve(S, w))
    if d == 1:
        return float(-w[0] / np.sqrt(S[0, 0])), float(special.chdtrc(1, X))
    return float(np.sqrt(X / d)), float(special.chdtrc(d, X))


class Problem:
    """An estimation problem over ``groups`` (observation groups) with covariance ``cov``.
    Subclasses implement ``_estimate(cov, groups, obs)`` for the observations ``obs``
    (original indices, ascending; None = all) with their covariance and groups renumbered."""

    groups: Groups
    cov: ObservationCovariance

    @property
    def n_groups(self) -> int:
        return self.groups.n_groups

    def _all(self, keep) -> bool:
        return keep is None or np.asarray(keep).size == self.n_groups

    def estimate(self, keep: np.ndarray | None = None,
                 variance_scale: np.ndarray | None = None) -> EstimationResult:
        """The estimate from the groups ``keep`` (default all), with the covariance of every
        group g multiplied by ``variance_scale[g]`` (indexed by original group)."""
        cov = self.cov if variance_scale is None else \
            self.cov.scaled_groups(self.groups, variance_scale)
        if self._all(keep):
            return self._estimate(cov, self.groups, None)
        keep = np.asarray(keep, dtype=np.int64)
        sub_cov, sub = cov.subset(self.groups, keep)
        return self._estimate(sub_cov, sub, observations_of(self.groups, keep))

    def _estimate(self, cov: ObservationCovariance, groups: Groups,
                  obs: np.ndarray | None) -> EstimationResult:
        raise NotImplementedError

    def predict(self, result: EstimationResult, g: int) -> tuple[float, float] | None:
        """Test statistic and p-value of group ``g`` (not used in ``result``) against it, or
        None where this problem cannot compute it."""
        return None

    def kept_observations(self, keep: np.ndarray) -> np.ndarray:
        """Original indices of ``fitted`` / ``residuals`` of ``estimate(keep)``."""
        return observations_of(self.groups, np.asarray(keep, dtype=np.int64))

    def diagnostic_indices(self, keep: np.ndarray) -> np.ndarray | None:
        """Original indices of what the diagnostics' groups of ``estimate(keep)`` index
        (None: the kept observations)."""
        return None

    def removed_indices(self, g: int) -> list[int]:
        """What a removed group's ``indices`` name (its observations by default)."""
        return self.groups.members(int(g)).tolist()


class LinearProblem(Problem):
    """E(l) = A x + a, D(l) = Σ (``adjust_linear``)."""

    def __init__(self, design_matrix, observations, *, constant=None,
                 covariance: ObservationCovariance | None = None,
                 groups: Groups | Sequence[Sequence[int]] | None = None,
                 parameter_names: Sequence[str] | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 options: TestOptions | None = None) -> None:
        self.A = as_matrix(design_matrix, ("design_matrix",), "design_matrix")
        n = self.A.shape[0]
        self.l = as_vector(observations, n, ("observations",), "observations")
        self.a = np.zeros(n) if constant is None else \
            as_vector(constant, n, ("constant",), "constant")
        self.groups = groups if isinstance(groups, Groups) else Groups(n, groups)
        self.cov = ObservationCovariance.identity(n) if covariance is None else covariance
        self.common = {"parameter_names": parameter_names,
                       "parameters_of_interest": parameters_of_interest, "options": options}

    def _estimate(self, cov, groups, obs):
        sl = slice(None) if obs is None else obs
        return adjust_linear(self.A[sl], self.l[sl], constant=self.a[sl], covariance=cov,
                             groups=groups, **self.common)

    def predict(self, result, g):
        """w = A_g x̂ + a_g − l_g, D(w) = Σ_gg + A_g Σ_x̂x̂ A_gᵀ; not with a full covariance
        matrix (the group then correlates with the kept observations)."""
        if self.cov.kind == "dense":
            return None
        idx = self.groups.members(g)
        one, sub = self.cov.subset(self.groups, [g])
        S = one.group_blocks(sub)[idx.size][0]
        Ag = self.A[idx]
        w = Ag @ result.values + self.a[idx] - self.l[idx]
        return group_test(w, S + Ag @ result.covariance_theoretical @ Ag.T)


class ExplicitProblem(Problem):
    """l + v = f(x; variables) as a formula (``fit_explicit``). Re-estimates take the
    variables' rows of the kept observations and start from the estimate of all of them."""

    def __init__(self, model: str, variables: Mapping[str, Sequence[float]] | None,
                 observations: Sequence[float], parameters: Mapping[str, float], *,
                 covariance: ObservationCovariance | None = None,
                 groups: Groups | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 options: TestOptions | None = None, max_iterations: int = 500,
                 tolerance: float = 1e-8) -> None:
        self.model = model
        self.l = as_vector(observations, None, ("observations",), "observations")
        n = self.l.size
        self.variables = variables
        self.cols = {k: np.asarray(v, dtype=float) for k, v in (variables or {}).items()}
        self.groups = groups if isinstance(groups, Groups) else Groups(n, groups)
        self.cov = ObservationCovariance.identity(n) if covariance is None else covariance
        self.start = dict(parameters)
        self.common = {"parameters_of_interest": parameters_of_interest, "options": options,
                       "max_iterations": max_iterations, "tolerance": tolerance}
        self._first = True

    def _estimate(self, cov, groups, obs):
        from .expression_fit import fit_explicit

        if self._first and obs is None:
            r = fit_explicit(self.model, self.variables, self.l, self.start, covariance=cov,
                             groups=groups, **self.common)
            self.start.update(zip(r.parameter_names, r.values.tolist(), strict=True))
            self._first = False
            return r
        sl = slice(None) if obs is None else obs
        return fit_explicit(self.model, {k: v[sl] for k, v in self.cols.items()}, self.l[sl],
                            self.start, covariance=cov, groups=groups, **self.common)

    def predict(self, result, g):
        """w = f_g(x̂) − l_g, D(w) = Σ_gg + J_g Σ_x̂x̂ J_gᵀ (first order; J_g = ∂f_g/∂x at x̂);
        not with a full covariance matrix (see ``LinearProblem.predict``)."""
        from .expression_fit import compiled

        if self.cov.kind == "dense":
            return None
        names = list(result.parameter_names)
        idx = self.groups.members(g)
        env = {**{k: v[idx] for k, v in self.cols.items()},
               **dict(zip(names, result.values, strict=True))}
        expr = compiled(self.model, (*names, *self.cols), ("model",))
        f = np.broadcast_to(expr.evaluate(env), (idx.size,))
        J = np.broadcast_to(expr.gradient(names, env), (idx.size, len(names)))
        one, sub = self.cov.subset(self.groups, [g])
        S = one.group_blocks(sub)[idx.size][0]
        return group_test(f - self.l[idx], S + J @ result.covariance_theoretical @ J.T)


class _PointRows(Problem):
    """Problems whose observation groups are the rows (points) of an I×d array with c
    constraints each (Gauss–Helmert): the diagnostics' groups are constraint groups."""

    n_constraints_per_row: int | None = None

    def _remember(self, result: EstimationResult, n_rows: int) -> EstimationResult:
        if result.diagnostics is not None and n_rows:
            self.n_constraints_per_row = result.diagnostics.groups.n_obs // n_rows
        return result

    def diagnostic_indices(self, keep):
        c = self.n_constraints_per_row or 1
        keep = np.asarray(keep, dtype=np.int64)
        return (keep[:, None] * c + np.arange(c)).reshape(-1)

    def removed_indices(self, g):
        c = self.n_constraints_per_row or 1
        return list(range(int(g) * c, int(g) * c + c))


class ImplicitProblem(_PointRows):
    """g(x, y; variables) = 0 per point, as formulas (``fit_implicit``); one group per point
    (``groups``, if given, must be that: ``fit_implicit`` checks it). Re-estimates start from
    the estimate of all points."""

    def __init__(self, constraint: str | Sequence[str], observed: Mapping[str, Sequence[float]],
                 parameters: Mapping[str, float], *,
                 variables: Mapping[str, Sequence[float]] | None = None,
                 covariance: ObservationCovariance | None = None,
                 groups: Groups | None = None, **kwargs) -> None:
        self.constraint = constraint
        self.names = list(observed)
        self.observed = {k: np.asarray(v, dtype=float) for k, v in observed.items()}
        self.variables = {k: np.asarray(v, dtype=float) for k, v in (variables or {}).items()}
        n_pts = len(next(iter(self.observed.values()))) if self.observed else 0
        d = len(self.names)
        self.groups = Groups.uniform(n_pts, d) if groups is None else groups
        self.cov = ObservationCovariance.identity(n_pts * d) if covariance is None else \
            covariance
        self.start = dict(parameters)
        self.kwargs = kwargs
        self._first = True

    def _estimate(self, cov, groups, obs):
        from .expression_fit import fit_implicit

        d = max(len(self.names), 1)
        rows = None if obs is None else obs[::d] // d
        sl = slice(None) if rows is None else rows
        r = fit_implicit(self.constraint, {k: v[sl] for k, v in self.observed.items()},
                         self.start, variables={k: v[sl] for k, v in self.variables.items()}
                         or None, covariance=cov, groups=groups, **self.kwargs)
        if self._first and rows is None:
            self.start.update(zip(r.parameter_names, r.values.tolist(), strict=True))
            self._first = False
        return self._remember(r, groups.n_groups)


class PointProblem(_PointRows):
    """A point model ``fit(points, covariance, start=…, options=…, parameters_of_interest=…,
    max_iterations=…)`` (e.g. ``fit_point_model``); every point is one group."""

    def __init__(self, fit: Callable[..., EstimationResult], points: np.ndarray,
                 covariance: ObservationCovariance | None, *, start=None,
                 options: TestOptions | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 max_iterations: int = 100, model=None) -> None:
        self.fit = fit
        self.P = np.asarray(points, dtype=float)
        n, d = self.P.shape
        self.groups = Groups.uniform(n, d)
        self.cov = ObservationCovariance.identity(n * d) if covariance is None else covariance
        self.model = model
        self.common = {"start": start, "options": options,
                       "parameters_of_interest": parameters_of_interest,
                       "max_iterations": max_iterations}

    def _estimate(self, cov, groups, obs):
        d = self.P.shape[1]
        if obs is None:
            return self._remember(self.fit(self.P, cov, **self.common), self.P.shape[0])
        rows = obs[::d] // d
        return self._remember(self.fit(self.P[rows], cov, **self.common), rows.size)

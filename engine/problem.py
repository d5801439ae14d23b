"""Estimation problems that can be re-estimated: from a subset of their observation groups
and with the variances of their groups rescaled. What data snooping (remove groups), robust
M-estimation (rescale by 1/w), RANSAC's final estimate (keep the inliers), variance component
estimation (rescale by σ_k²) and the Monte Carlo self-check share.

Group ids are always those of the original problem (``problem.groups``); ``estimate(keep)``
takes them in ascending order. The estimate's diagnostics are numbered over the kept groups;
``kept_observations(keep)`` and ``diagnostic_indices(keep)`` map its fitted values and its
diagnostics' indices back to the original problem."""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from scipy import special

from .assemble import parameter_names_for
from .covariance import ObservationCovariance
from .errors import InvalidInput
from .gauss_markov import adjust_linear, as_matrix, as_vector
from .groups import Groups
from .priors import (
    ParameterPrior,
    attach_prior,
    prior_group,
    prior_prediction,
    prior_truth,
    split_prior,
    with_prior_mean,
)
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
    prior: ParameterPrior | None = None   # the last group, after the data's (engine.priors)
    name = "this problem"
    """What the problem is, for messages ("networks")."""
    reml_information = True
    """Whether its estimates carry the dense orthonormal factor (``result.factor.Q``, N×U)
    from which variance components get the REML information (Fisher scoring, precision,
    separability); a sparse factor (networks) does not."""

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

    def with_observations(self, values: np.ndarray) -> Problem:
        """The same problem with the N observations ``values`` (original order, point-major
        for point rows); iterative ones start from this problem's start values (after its
        first full estimate: that estimate). The Monte Carlo self-check's samples."""
        new = copy.copy(self)
        values = np.asarray(values, dtype=float).reshape(-1)
        if self.prior is not None:              # the prior's k pseudo-observations come last
            values, new.prior = with_prior_mean(self.prior, values)
        new._set_observations(values)
        return new

    def _set_observations(self, values: np.ndarray) -> None:
        raise NotImplementedError

    def stated_residuals(self, result: EstimationResult) -> np.ndarray:
        """The residuals of ``result`` (an estimate of all groups) in the units of ``cov``,
        in the original order of the observations."""
        return np.asarray(result.residuals, dtype=float)

    def variance_component_groups(self, model: str, components, path: tuple):
        """``(model, components)`` of a variance component request in group ids (the
        problem's own numbering of components, e.g. observations, translated; identity)."""
        return model, components

    def reported_components(self, vc):
        """The variance components ``vc`` (``engine.variance_components``) in the
        problem's own numbering (identity)."""
        return vc

    def model_observations(self, values: np.ndarray,
                           names: Sequence[str] | None = None) -> np.ndarray:
        """E(l) at the parameters ``values`` (in the order ``names``, default that of the
        estimate), where the model gives it explicitly."""
        raise InvalidInput("true parameter values cannot be given for this kind of problem: "
                           "its truth is its own estimate (the adjusted observations)",
                           path=("truth",))


class LinearProblem(Problem):
    """E(l) = A x + a, D(l) = Σ (``adjust_linear``)."""

    def __init__(self, design_matrix, observations, *, constant=None,
                 covariance: ObservationCovariance | None = None,
                 groups: Groups | Sequence[Sequence[int]] | None = None,
                 parameter_names: Sequence[str] | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 options: TestOptions | None = None,
                 priors: ParameterPrior | None = None) -> None:
        self.A = as_matrix(design_matrix, ("design_matrix",), "design_matrix")
        n = self.A.shape[0]
        self.l = as_vector(observations, n, ("observations",), "observations")
        self.a = np.zeros(n) if constant is None else \
            as_vector(constant, n, ("constant",), "constant")
        self.groups = groups if isinstance(groups, Groups) else Groups(n, groups)
        self.cov = ObservationCovariance.identity(n) if covariance is None else covariance
        self.common = {"parameter_names": parameter_names,
                       "parameters_of_interest": parameters_of_interest, "options": options}
        attach_prior(self, priors, parameter_names_for(self.A.shape[1], parameter_names),
                     options)

    def _estimate(self, cov, groups, obs):
        cov, groups, obs, prior = split_prior(self, cov, groups, obs)
        sl = slice(None) if obs is None else obs
        return adjust_linear(self.A[sl], self.l[sl], constant=self.a[sl], covariance=cov,
                             groups=groups, priors=prior, **self.common)

    def predict(self, result, g):
        """w = A_g x̂ + a_g − l_g, D(w) = Σ_gg + A_g Σ_x̂x̂ A_gᵀ; not with a full covariance
        matrix (the group then correlates with the kept observations)."""
        if g == prior_group(self):
            return prior_prediction(self.prior, self.prior_names, result)
        if self.cov.kind == "dense":
            return None
        idx = self.groups.members(g)
        one, sub = self.cov.subset(self.groups, [g])
        S = one.group_blocks(sub)[idx.size][0]
        Ag = self.A[idx]
        w = Ag @ result.values + self.a[idx] - self.l[idx]
        return group_test(w, S + Ag @ result.covariance_theoretical @ Ag.T)

    def _set_observations(self, values):
        self.l = as_vector(values, self.A.shape[0], ("observations",), "observations")

    def model_observations(self, values, names=None):
        """A x + a."""
        return prior_truth(self, self.A @ np.asarray(values, dtype=float) + self.a, values,
                           self.prior_names if self.prior is not None and names is None
                           else names)


class ExplicitProblem(Problem):
    """l + v = f(x; variables) as a formula (``fit_explicit``). Re-estimates take the
    variables' rows of the kept observations and start from the estimate of all of them."""

    def __init__(self, model: str, variables: Mapping[str, Sequence[float]] | None,
                 observations: Sequence[float], parameters: Mapping[str, float], *,
                 covariance: ObservationCovariance | None = None,
                 groups: Groups | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 options: TestOptions | None = None, max_iterations: int = 500,
                 tolerance: float = 1e-8, priors: ParameterPrior | None = None) -> None:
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
        attach_prior(self, priors, list(parameters), options)

    def _estimate(self, cov, groups, obs):
        from .expression_fit import fit_explicit

        cov, groups, obs, prior = split_prior(self, cov, groups, obs)
        if self._first and obs is None:
            r = fit_explicit(self.model, self.variables, self.l, self.start, covariance=cov,
                             groups=groups, priors=prior, **self.common)
            self.start.update(zip(r.parameter_names, r.values.tolist(), strict=True))
            self._first = False
            return r
        sl = slice(None) if obs is None else obs
        return fit_explicit(self.model, {k: v[sl] for k, v in self.cols.items()}, self.l[sl],
                            self.start, covariance=cov, groups=groups, priors=prior,
                            **self.common)

    def predict(self, result, g):
        """w = f_g(x̂) − l_g, D(w) = Σ_gg + J_g Σ_x̂x̂ J_gᵀ (first order; J_g = ∂f_g/∂x at x̂);
        not with a full covariance matrix (see ``LinearProblem.predict``)."""
        from .expression_fit import compiled

        if g == prior_group(self):
            return prior_prediction(self.prior, self.prior_names, result)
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

    def _set_observations(self, values):
        self.l = as_vector(values, self.l.size, ("observations",), "observations")
        self.start, self._first = dict(self.start), True

    def model_observations(self, values, names=None):
        """f(x; variables) for the parameters ``values`` in the order ``names``."""
        from .expression_fit import compiled

        names = list(self.start) if names is None else list(names)
        expr = compiled(self.model, (*names, *self.cols), ("model",))
        env = {**self.cols, **dict(zip(names, np.asarray(values, dtype=float), strict=True))}
        return prior_truth(self, np.array(np.broadcast_to(expr.evaluate(env), (self.l.size,)),
                                          dtype=float), values, names)


class _PointRows(Problem):
    """Problems whose observation groups are the rows (points) of an I×d array with c
    constraints each (Gauss–Helmert): the diagnostics' groups are constraint groups."""

    n_constraints_per_row: int | None = None

    def _point_test(self, result: EstimationResult, g: int, space, x: np.ndarray,
                    w: np.ndarray, B: np.ndarray, Jx: np.ndarray) -> tuple[float, float]:
        """The test of point g's misclosure w = g(x̂, p_g) against ``result``, Förstner 6.5.1 for a
        new point: D(w) = B Σ_g Bᵀ + A Σ_x̂x̂ Aᵀ (first order; B = ∂g/∂p at p_g, A = ∂g/∂x in
        the report coordinates of ``result.covariance_theoretical``: the ambient Jacobian
        ``Jx`` times ∂x/∂δ times (∂report/∂δ)⁺ at the ambient x̂ = ``x`` of ``space``)."""
        c = w.size
        B = B.reshape(c, -1)
        A = Jx.reshape(c, -1) @ space.ambient_jacobian(x) @ \
            np.linalg.pinv(space.report_jacobian(x))
        one, sub = self.cov.subset(self.groups, [int(g)])
        S = one.group_blocks(sub)[B.shape[1]][0]
        return group_test(w, B @ S @ B.T + A @ result.covariance_theoretical @ A.T)

    def _remember(self, result: EstimationResult, n_rows: int,
                  prior: ParameterPrior | None = None) -> EstimationResult:
        if result.diagnostics is not None and n_rows:
            extra = 0 if prior is None else prior.size
            self.n_constraints_per_row = (result.diagnostics.groups.n_obs - extra) // n_rows
        return result

    def diagnostic_indices(self, keep):
        c = self.n_constraints_per_row or 1
        keep = np.asarray(keep, dtype=np.int64)
        pg = prior_group(self)
        rows = keep if pg is None else keep[keep != pg]
        out = (rows[:, None] * c + np.arange(c)).reshape(-1)
        if pg is not None and np.any(keep == pg):      # the prior's k constraints come last
            out = np.concatenate([out, pg * c + np.arange(self.prior.size)])
        return out

    def removed_indices(self, g):
        c = self.n_constraints_per_row or 1
        size = self.prior.size if int(g) == prior_group(self) else c
        return list(range(int(g) * c, int(g) * c + size))


class ImplicitProblem(_PointRows):
    """g(x, y; variables) = 0 per point, as formulas (``fit_implicit``); one group per point
    (``groups``, if given, must be that: ``fit_implicit`` checks it). Re-estimates start from
    the estimate of all points."""

    def __init__(self, constraint: str | Sequence[str], observed: Mapping[str, Sequence[float]],
                 parameters: Mapping[str, float], *,
                 variables: Mapping[str, Sequence[float]] | None = None,
                 covariance: ObservationCovariance | None = None,
                 groups: Groups | None = None, priors: ParameterPrior | None = None,
                 **kwargs) -> None:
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
        attach_prior(self, priors, list(parameters), kwargs.get("options"))

    def _estimate(self, cov, groups, obs):
        from .expression_fit import fit_implicit

        cov, groups, obs, prior = split_prior(self, cov, groups, obs)
        d = max(len(self.names), 1)
        rows = None if obs is None else obs[::d] // d
        sl = slice(None) if rows is None else rows
        r = fit_implicit(self.constraint, {k: v[sl] for k, v in self.observed.items()},
                         self.start, variables={k: v[sl] for k, v in self.variables.items()}
                         or None, covariance=cov, groups=groups, priors=prior, **self.kwargs)
        if self._first and rows is None:
            self.start.update(zip(r.parameter_names, r.values.tolist(), strict=True))
            self._first = False
        return self._remember(r, groups.n_groups, prior)

    def predict(self, result, g):
        """The constraints of point g (not used in ``result``) against it, as
        ``PointProblem.predict``: w = g(x̂, p_g) from the compiled formulas, D(w) = B Σ_g Bᵀ +
        A Σ_x̂x̂ Aᵀ (unit vectors: A mapped to report coordinates)."""
        from .expression_fit import implicit_model
        from .manifolds import ParameterSpace

        if g == prior_group(self):
            return prior_prediction(self.prior, self.prior_names, result)
        i = int(g)
        names = list(result.parameter_names)
        m = implicit_model(self.constraint, {k: v[i:i + 1] for k, v in self.observed.items()},
                           dict(zip(names, result.values, strict=True)),
                           variables={k: v[i:i + 1] for k, v in self.variables.items()} or None,
                           unit_vectors=self.kwargs.get("unit_vectors"), priors=self.prior)
        space = m.space or ParameterSpace.euclidean_space(len(names))
        x = space.normalise(m.start)
        w = m.constraint(x, m.points)[0]
        B, Jx = m.jacobian_y(x, m.points)[0], m.jacobian_x(x, m.points)[0]
        return self._point_test(result, g, space, x, w, B, Jx)

    def _set_observations(self, values):
        V = values.reshape(-1, max(len(self.names), 1))
        self.observed = {k: V[:, j].copy() for j, k in enumerate(self.names)}
        self.start, self._first = dict(self.start), True


class PointProblem(_PointRows):
    """A point model ``fit(points, covariance, start=…, options=…, parameters_of_interest=…,
    max_iterations=…)`` (e.g. ``fit_point_model``); every point is one group."""

    def __init__(self, fit: Callable[..., EstimationResult], points: np.ndarray,
                 covariance: ObservationCovariance | None, *, start=None,
                 options: TestOptions | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 max_iterations: int = 100, model=None,
                 priors: ParameterPrior | None = None) -> None:
        self.fit = fit
        self.P = np.asarray(points, dtype=float)
        n, d = self.P.shape
        self.groups = Groups.uniform(n, d)
        self.cov = ObservationCovariance.identity(n * d) if covariance is None else covariance
        self.model = model
        self.common = {"start": start, "options": options,
                       "parameters_of_interest": parameters_of_interest,
                       "max_iterations": max_iterations}
        attach_prior(self, priors, [] if model is None else list(model.parameter_names),
                     options)

    def _estimate(self, cov, groups, obs):
        cov, groups, obs, prior = split_prior(self, cov, groups, obs)
        d = self.P.shape[1]
        kw = self.common if prior is None else {**self.common, "priors": prior}
        if obs is None:
            return self._remember(self.fit(self.P, cov, **kw), self.P.shape[0], prior)
        rows = obs[::d] // d
        return self._remember(self.fit(self.P[rows], cov, **kw), rows.size, prior)

    def _set_observations(self, values):
        self.P = values.reshape(self.P.shape)

    def predict(self, result, g):
        """The constraints of point g (not used in ``result``) against it, Förstner 6.5.1 for a
        new point: misclosure w = g(x̂, p_g), D(w) = B Σ_g Bᵀ + A Σ_x̂x̂ Aᵀ (first order; B =
        ∂g/∂p at p_g, A = ∂g/∂x in the report coordinates of ``result.covariance_theoretical``:
        the ambient Jacobian times ∂x/∂δ times (∂report/∂δ)⁺). None without a ``model``."""
        from .manifolds import ParameterSpace

        if g == prior_group(self):
            return prior_prediction(self.prior, self.prior_names, result)
        m = self.model
        if m is None:
            return None
        x = m.ambient(result.values)
        space = m.space() or ParameterSpace.euclidean_space(x.size)
        x = space.normalise(x)
        p = self.P[int(g)][None, :]
        w = np.asarray(m.constraint(x, p), dtype=float).reshape(-1)
        return self._point_test(result, g, space, x, w,
                                np.asarray(m.jacobian_y(x, p), dtype=float),
                                np.asarray(m.jacobian_x(x, p), dtype=float))

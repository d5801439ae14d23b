"""Data snooping (Baarda; Förstner ch. 6): estimate, test every observation group, remove the group
that the tests reject most clearly, re-estimate, re-test — until no group is rejected, a bound
on the removals is reached, or every rejected group is needed to determine the parameters.

``data_snooping`` is estimator-agnostic: it only needs ``estimate(keep)``, an estimate from the
groups ``keep`` (original group ids). ``snoop(problem)`` takes it from an
``engine.problem.Problem`` (linear, explicit and implicit formulas, point models).

Which group goes first: the smallest p-value among the rejected groups (groups of different
dimension are compared by p-value, the B-method's common currency); among groups of the same
dimension that is the largest χ², which also breaks ties when p-values underflow to 0."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import linearity
from .covariance import ObservationCovariance
from .deadline import check_deadline
from .diagnostics import summarize
from .errors import (
    DegenerateConfiguration,
    InvalidInput,
    NotConverged,
    NotEnoughObservations,
    RankDeficient,
    SingularConstraints,
)
from .groups import Groups
from .problem import (
    ExplicitProblem,
    ImplicitProblem,
    LinearProblem,
    PointProblem,
    Problem,
    observations_of,
)
from .result import EstimationResult

Estimate = Callable[[np.ndarray], EstimationResult]

_UNDETERMINED = (RankDeficient, NotEnoughObservations, DegenerateConfiguration,
                 SingularConstraints)


@dataclass
class Removal:
    """A group removed in round ``iteration`` (1-based), with its test values at removal; and,
    where it can be computed cheaply, its test against the final model (``final_*``)."""

    group: int
    indices: list[int]
    iteration: int
    test_statistic: float
    chi2: float
    p_value: float
    estimated_error: np.ndarray
    final_test_statistic: float | None = None
    final_p_value: float | None = None


@dataclass
class Refusal:
    group: int
    iteration: int
    reason: str


@dataclass
class SnoopingResult:
    """``result`` is the estimate from the kept groups: its diagnostics are numbered over the
    kept groups (``kept_groups[j]`` is the original id of group j) and its fitted values and
    residuals over the kept observations (``kept_observations[k]`` is the original index of
    observation k). Its summary already names original group numbers."""

    result: EstimationResult
    kept_groups: np.ndarray
    kept_observations: np.ndarray
    removed: list[Removal] = field(default_factory=list)
    refused: list[Refusal] = field(default_factory=list)
    iterations: int = 1
    max_removals: int = 0
    stopped: str = ""
    diagnostic_indices: np.ndarray | None = None
    """Original indices of what the diagnostics' groups index (default: ``kept_observations``;
    for point models the constraints of the kept points)."""


def default_max_removals(n_groups: int) -> int:
    """At most a quarter of the groups (at least one), and at most 10."""
    return int(min(10, max(1, n_groups // 4)))


def data_snooping(estimate: Estimate, n_groups: int, *, max_removals: int | None = None,
                  groups: Groups | None = None,
                  predict: Callable[[EstimationResult, int], tuple[float, float] | None]
                  | None = None) -> SnoopingResult:
    """Iterated data snooping. ``estimate(keep)`` estimates from the groups ``keep`` (original
    ids, ascending); its errors for the full problem propagate. A group whose removal makes the
    re-estimate fail as undeterminable (rank deficient, too few observations, degenerate
    configuration), leaves no redundancy, or does not converge, is kept and named in
    ``refused``; the next rejected group is tried instead. ``groups`` (optional) gives the
    observations of each group for the report; ``predict(final, g)`` (optional) the test
    statistic and p-value of the removed group g against the final estimate."""
    if max_removals is None:
        max_removals = default_max_removals(n_groups)
    if max_removals < 0:
        raise InvalidInput("max_removals must not be negative", path=("options", "max_removals"))
    kept = np.arange(n_groups)
    result = estimate(kept)
    if result.variance_factor.redundancy <= 0:
        raise NotEnoughObservations(
            "data snooping needs redundancy: the observations only just determine the "
            "parameters (redundancy 0), so no observation can be tested; add observations or "
            "drop options.outliers", path=("options", "outliers"))
    removed: list[Removal] = []
    refused: list[Refusal] = []
    refused_ids: set[int] = set()
    iteration = 1
    stopped = "no group is rejected"
    while True:
        check_deadline()
        diag = result.diagnostics
        if diag is None:
            stopped = "the estimate has no diagnostics"
            break
        flagged = [int(j) for j in np.flatnonzero(np.asarray(diag.available, bool) &
                                                  np.asarray(diag.outlier, bool))
                   if int(kept[j]) not in refused_ids]
        if not flagged:
            if refused_ids and np.any(np.asarray(diag.outlier, bool)):
                stopped = "every rejected group is needed to determine the problem"
            break
        if len(removed) >= max_removals:
            stopped = f"max_removals ({max_removals}) reached"
            break
        # near-ties (9 significant digits) go to the lowest group: the same on every machine
        flagged.sort(key=lambda j: (float(f"{diag.p_value[j]:.8e}"),
                                    -float(f"{diag.chi2[j]:.8e}"), j))
        accepted = None
        for j in flagged:
            g = int(kept[j])
            trial = np.delete(kept, j)
            reason = None
            try:
                candidate = estimate(trial)
            except _UNDETERMINED as exc:
                reason = (f"removing group {g} would leave the problem undetermined: "
                          f"{exc.detail}")
            except NotConverged as exc:
                reason = f"without group {g} the estimation does not converge: {exc.detail}"
            else:
                if candidate.variance_factor.redundancy <= 0:
                    reason = (f"removing group {g} would leave no redundancy: the remaining "
                              "observations could not be checked at all")
            if reason is not None:
                refused.append(Refusal(group=g, iteration=iteration, reason=reason))
                refused_ids.add(g)
                continue
            lo, hi = diag.groups.offsets[j], diag.groups.offsets[j + 1]
            removed.append(Removal(
                group=g, indices=[] if groups is None else groups.members(g).tolist(),
                iteration=iteration, test_statistic=float(diag.test_statistic[j]),
                chi2=float(diag.chi2[j]), p_value=float(diag.p_value[j]),
                estimated_error=np.array(diag.estimated_error[lo:hi], dtype=float)))
            accepted = (trial, candidate)
            break
        if accepted is None:
            stopped = "every rejected group is needed to determine the problem"
            break
        kept, result = accepted
        iteration += 1
    if predict is not None:
        for rem in removed:
            out = predict(result, rem.group)
            if out is not None:
                rem.final_test_statistic, rem.final_p_value = out
    if removed and result.diagnostics is not None:
        result.summary = linearity.carried(result.summary, summarize(
            result.diagnostics, result.variance_factor,
            result.parameters_of_interest is not None, group_ids=kept))
    kept_obs = (observations_of(groups, kept) if groups is not None
                else np.arange(result.fitted.size))
    return SnoopingResult(result=result, kept_groups=kept, kept_observations=kept_obs,
                          removed=removed, refused=refused, iterations=iteration,
                          max_removals=int(max_removals), stopped=stopped)


def snoop(problem: Problem, *, max_removals: int | None = None) -> SnoopingResult:
    """Data snooping of any ``engine.problem.Problem``: removed groups are reported with the
    problem's indices and, where the problem can predict them, tested against the final
    estimate."""
    out = data_snooping(problem.estimate, problem.n_groups, max_removals=max_removals,
                        groups=problem.groups, predict=problem.predict)
    for rem in out.removed:
        rem.indices = problem.removed_indices(rem.group)
    out.kept_observations = problem.kept_observations(out.kept_groups)
    out.diagnostic_indices = problem.diagnostic_indices(out.kept_groups)
    return out


def snoop_linear(design_matrix, observations, *, max_removals: int | None = None,
                 **kwargs) -> SnoopingResult:
    """``adjust_linear`` with data snooping (keywords of ``LinearProblem``). Removed groups
    are tested against the final estimate too (``LinearProblem.predict``)."""
    return snoop(LinearProblem(design_matrix, observations, **kwargs),
                 max_removals=max_removals)


def snoop_explicit(model: str, variables: Mapping[str, Sequence[float]] | None,
                   observations: Sequence[float], parameters: Mapping[str, float], *,
                   max_removals: int | None = None, **kwargs) -> SnoopingResult:
    """``fit_explicit`` with data snooping: each re-estimate takes the variables' rows and the
    observations of the kept groups (groups of several observations move together) and starts
    from the estimate of all observations (so the result does not depend on the order in
    which candidates were tried)."""
    return snoop(ExplicitProblem(model, variables, observations, parameters, **kwargs),
                 max_removals=max_removals)


def snoop_implicit(constraint, observed, parameters, *, max_removals: int | None = None,
                   **kwargs) -> SnoopingResult:
    """``fit_implicit`` with data snooping: every point is one group."""
    return snoop(ImplicitProblem(constraint, observed, parameters, **kwargs),
                 max_removals=max_removals)


def snoop_points(fit: Callable[..., EstimationResult], points: np.ndarray,
                 covariance: ObservationCovariance | None, *, max_removals: int | None = None,
                 **kwargs) -> SnoopingResult:
    """A point model (``fit(points, covariance, start=…, options=…, parameters_of_interest=…,
    max_iterations=…)``, e.g. ``fit_point_model``) with data snooping: every point is one
    group; each re-estimate takes the kept points with their covariance and starts from
    ``start`` (default: the model's direct solution of the kept points). Removed ``indices``
    and the diagnostics' ``indices`` are the points' constraint indices; ``kept_observations``
    the kept points' coordinates (point-major)."""
    return snoop(PointProblem(fit, points, covariance, **kwargs), max_removals=max_removals)

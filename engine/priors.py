"""Prior information on parameters (Förstner ch. 5.4.2 and ch. 9.4.3): a Gaussian prior
x_P ~ N(μ, Σ_P) on some of the parameters, used as pseudo-observations

    μ = x_P + e,   D(e) = Σ_P,   uncorrelated with the observations        Förstner (5.33), (9.1) B

appended as ONE more observation group after the data's (its id is the number of data
groups), so the self-diagnosis tests the prior like any other group: redundancy share, test
statistic, estimated error, MDB, sensitivity. For a linear model the estimate is the maximum a
posteriori one, Förstner (5.39) (the printed (5.34) has Σ_yy for Σ_yy⁻¹):

    x̂ = (N + Eᵀ Σ_P⁻¹ E)⁻¹ (Aᵀ W l + Eᵀ Σ_P⁻¹ μ),   Σ_x̂x̂ = (N + Eᵀ Σ_P⁻¹ E)⁻¹

with E the k×U selection of the prior's parameters. A prior determines what the data alone
cannot (Förstner 5.5): rank-deficient data plus a prior give an estimate.

The comparison of Förstner ch. 9 (pre-calibration = the prior, in-situ self-calibration = the
data alone, model A against model B): d = x̂_data − μ, D(d) = Σ_x̂x̂,data + Σ_P (theoretical,
σ0² = 1), X = dᵀ D(d)⁻¹ d ~ χ²_k under H0. It is the test of the prior group predicted from
the data; for a linear model it equals the prior group's test in the joint adjustment (the
outlier test of a group is the test of its prediction by the other groups), for a non-linear
one it agrees to first order.

Where the parameters live on manifolds (Gauss–Helmert models), a prior is accepted only on
parameters updated additively (Euclidean blocks): a Gaussian on, e.g., the components of a
unit vector or a rotation is not a distribution on the manifold."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import special

from .covariance import ObservationCovariance, check_symmetric, finite_array
from .errors import EngineError, InvalidCovariance, InvalidInput, NotEnoughObservations
from .groups import Groups
from .manifolds import Euclidean, ParameterSpace
from .observation_block import ObservationBlock
from .result import EstimationResult, TestOptions
from .stats import TestLevels

PATH = ("priors",)


@dataclass(frozen=True)
class ParameterPrior:
    """A Gaussian prior N(``mean``, ``covariance``) on the parameters named ``parameters``
    (validated by ``ParameterPrior.build``). ``path`` names the request field in errors."""

    parameters: tuple[str, ...]
    mean: np.ndarray
    covariance: np.ndarray
    path: tuple = PATH

    @property
    def size(self) -> int:
        return len(self.parameters)

    @classmethod
    def build(cls, parameters: Sequence[str], mean: Sequence[float], *,
              sigmas: Sequence[float] | None = None, matrix=None,
              path: tuple = PATH) -> ParameterPrior:
        """The prior with its covariance from ``sigmas`` (standard deviations, uncorrelated)
        or ``matrix`` (k×k, symmetric positive definite). Duplicate names, sizes, non-finite
        numbers and covariances that are not positive definite are errors naming their path."""
        names = list(parameters) if parameters is not None else []
        if not names:
            raise InvalidInput("a prior must name at least one parameter",
                               path=(*path, "parameters"))
        seen: dict[str, int] = {}
        for j, name in enumerate(names):
            if not isinstance(name, str) or not name:
                raise InvalidInput("prior parameters are named by (non-empty) strings",
                                   path=(*path, "parameters", j))
            if name in seen:
                raise InvalidInput(f"parameter '{name}' appears twice in the prior (positions "
                                   f"{seen[name]} and {j})", path=(*path, "parameters", j))
            seen[name] = j
        k = len(names)
        mu = finite_array(mean, (*path, "mean"), "prior mean")
        if mu.shape != (k,):
            raise InvalidInput(f"the prior mean needs one value per prior parameter ({k}), got "
                               f"shape {mu.shape}", path=(*path, "mean"))
        cpath = (*path, "covariance")
        if (sigmas is None) == (matrix is None):
            raise InvalidInput("give the prior covariance as exactly one of sigmas, matrix",
                               path=cpath)
        if sigmas is not None:
            s = finite_array(sigmas, (*cpath, "sigmas"), "prior sigmas")
            if s.shape != (k,):
                raise InvalidInput(f"sigmas needs one standard deviation per prior parameter "
                                   f"({k}), got shape {s.shape}", path=(*cpath, "sigmas"))
            bad = np.flatnonzero(s <= 0)
            if bad.size:
                i = int(bad[0])
                raise InvalidCovariance(f"the prior standard deviation of '{names[i]}' must be "
                                        f"positive, got {s[i]}", path=(*cpath, "sigmas", i))
            S = np.diag(s * s)
        else:
            S = finite_array(matrix, (*cpath, "matrix"), "prior covariance matrix")
            if S.shape != (k, k):
                raise InvalidInput(f"the prior covariance matrix must be {k}×{k}, got shape "
                                   f"{S.shape}", path=(*cpath, "matrix"))
            check_symmetric(S, (*cpath, "matrix"), "prior covariance matrix")
            S = 0.5 * (S + S.T)
            try:
                np.linalg.cholesky(S)
            except np.linalg.LinAlgError:
                w = np.linalg.eigvalsh(S)
                raise InvalidCovariance(f"the prior covariance matrix is not positive definite "
                                        f"(smallest eigenvalue {w[0]:.3g})",
                                        path=(*cpath, "matrix")) from None
        return cls(tuple(names), mu, S, tuple(path))

    def with_covariance(self, covariance: np.ndarray) -> ParameterPrior:
        return replace(self, covariance=np.asarray(covariance, dtype=float))

    def indices(self, names: Sequence[str]) -> np.ndarray:
        """Positions of the prior's parameters among ``names``; unknown names are errors."""
        position = {n: j for j, n in enumerate(names)}
        out = []
        for j, name in enumerate(self.parameters):
            if name not in position:
                raise InvalidInput(f"the prior names an unknown parameter '{name}' (parameters: "
                                   f"{', '.join(names)})", path=(*self.path, "parameters", j))
            out.append(position[name])
        return np.array(out, dtype=np.int64)

    def selection(self, names: Sequence[str]) -> np.ndarray:
        """E (k×U): the prior's pseudo-observations are E x."""
        E = np.zeros((self.size, len(names)))
        E[np.arange(self.size), self.indices(names)] = 1.0
        return E


# -- one more observation group ----------------------------------------------------------------
def append_group(groups: Groups, size: int) -> Groups:
    """``groups`` plus one group of ``size`` new observations after all the others (O(N))."""
    n, gid = groups.n_obs, groups.n_groups
    g = Groups.__new__(Groups)
    g.n_obs = n + size
    g.dimension = np.append(groups.dimension, size).astype(np.int64)
    g.order = np.concatenate([groups.order, n + np.arange(size)]).astype(np.int64)
    g.offsets = np.append(groups.offsets, n + size).astype(np.int64)
    g.by_dimension = dict(groups.by_dimension)
    row = (n + np.arange(size))[None, :]
    if size in g.by_dimension:
        gids, idx = g.by_dimension[size]
        g.by_dimension[size] = (np.append(gids, gid), np.vstack([idx, row]))
    else:
        g.by_dimension[size] = (np.array([gid]), row)
    g.scalar = bool(groups.scalar and size == 1)
    return g


def drop_last_group(groups: Groups) -> Groups:
    """``groups`` without its last group, whose observations must be the last ones (the
    inverse of ``append_group``)."""
    size = int(groups.dimension[-1])
    g = Groups.__new__(Groups)
    g.n_obs = groups.n_obs - size
    g.dimension = groups.dimension[:-1]
    g.order = groups.order[:-size]
    g.offsets = groups.offsets[:-1]
    g.by_dimension = {}
    for d, (gids, idx) in groups.by_dimension.items():
        if d == size:
            gids, idx = gids[:-1], idx[:-1]
        if gids.size:
            g.by_dimension[d] = (gids, idx)
    g.scalar = bool(np.all(g.dimension == 1) and np.array_equal(g.order, np.arange(g.n_obs)))
    return g


def augment_observations(cov: ObservationCovariance, groups: Groups, prior_covariance
                         ) -> tuple[ObservationCovariance, Groups]:
    """Σ and groups of the observations followed by the k pseudo-observations of a prior,
    uncorrelated with them and forming one group: diagonal stays diagonal (for uncorrelated
    priors), a full matrix becomes the block-diagonal full matrix, otherwise blocks per group."""
    if cov.n_obs != groups.n_obs:
        raise InvalidInput(f"covariance is for {cov.n_obs} observations, there are "
                           f"{groups.n_obs}", path=("covariance",))
    if not cov.follows(groups):
        raise InvalidInput("covariance blocks must follow the observation groups",
                           path=("covariance", "blocks"))
    S = np.asarray(prior_covariance, dtype=float)
    k = S.shape[0]
    n = cov.n_obs
    new = append_group(groups, k)
    common = {"allow_singular": cov.singular, "path": cov.path}
    if cov.kind == "diagonal" and np.count_nonzero(S - np.diag(np.diag(S))) == 0:
        sig = np.concatenate([cov.sigmas, np.sqrt(np.diag(S))])
        return ObservationCovariance("diagonal", n + k, sigmas=sig, **common), new
    if cov.kind == "dense":
        D = np.zeros((n + k, n + k))
        D[:n, :n] = cov.dense
        D[n:, n:] = S
        return ObservationCovariance("dense", n + k, dense=D, **common), new
    stacks = dict(cov.group_blocks(groups))
    stacks[k] = np.concatenate([stacks[k], S[None]]) if k in stacks else S[None].copy()
    return ObservationCovariance("blocks", n + k, blocks=stacks, groups=new, **common), new


def split_observations(cov: ObservationCovariance, groups: Groups
                       ) -> tuple[ObservationCovariance, Groups, np.ndarray]:
    """The inverse of ``augment_observations``: Σ and groups of the data, and Σ_P (the last
    group's block, e.g. rescaled by a strategy)."""
    k = int(groups.dimension[-1])
    n = groups.n_obs - k
    data = drop_last_group(groups)
    common = {"allow_singular": cov.singular, "path": cov.path}
    if cov.kind == "diagonal":
        return (ObservationCovariance("diagonal", n, sigmas=cov.sigmas[:n], **common), data,
                np.diag(cov.sigmas[n:] ** 2))
    if cov.kind == "dense":
        return (ObservationCovariance("dense", n, dense=cov.dense[:n, :n], **common), data,
                cov.dense[n:, n:].copy())
    stacks = dict(cov.blocks)
    S = stacks[k][-1].copy()
    if stacks[k].shape[0] == 1:
        del stacks[k]
    else:
        stacks[k] = stacks[k][:-1]
    return ObservationCovariance("blocks", n, blocks=stacks, groups=data, **common), data, S


def augment_linear(A: np.ndarray, l: np.ndarray, a: np.ndarray, cov: ObservationCovariance,
                   groups: Groups, prior: ParameterPrior, names: Sequence[str]):
    """The linear model E(l) = A x + a with the prior's rows E x = μ appended (Förstner (5.33))."""
    cov, groups = augment_observations(cov, groups, prior.covariance)
    return (np.vstack([A, prior.selection(names)]), np.concatenate([l, prior.mean]),
            np.concatenate([a, np.zeros(prior.size)]), cov, groups)


def augment_model(model, jacobian, observations: np.ndarray, prior: ParameterPrior,
                  names: Sequence[str]):
    """l + v = f(x) with the prior's pseudo-observations μ + v_P = E x appended."""
    E = prior.selection(names)
    idx = prior.indices(names)

    def f(x):
        return np.concatenate([np.asarray(model(x), dtype=float).reshape(-1), x[idx]])

    def J(x):
        Jd = np.asarray(jacobian(x), dtype=float)
        return np.vstack([Jd.reshape(-1, E.shape[1]), E])

    return f, J, np.concatenate([observations, prior.mean])


def ambient_indices(prior: ParameterPrior, names: Sequence[str],
                    space: ParameterSpace) -> np.ndarray:
    """Ambient positions of the prior's parameters (``names`` are report coordinates). Only
    blocks updated additively, whose ambient and report coordinates are the same, are
    accepted: otherwise the prior is an error naming the parameter."""
    report = prior.indices(names)
    out = []
    amb, rep = 0, 0
    spans = []
    for b in space.blocks:
        spans.append((b, amb, rep))
        amb += b.size
        rep += b.report_size
    for j, r in enumerate(report):
        for b, a0, r0 in spans:
            if r0 <= r < r0 + b.report_size:
                additive = (isinstance(b, Euclidean) and b.size == b.tangent_size ==
                            b.report_size and type(b).report_values is Euclidean.report_values
                            and type(b).ambient_jacobian is Euclidean.ambient_jacobian)
                if not additive:
                    raise InvalidInput(
                        f"prior information is supported only on parameters updated "
                        f"additively (Euclidean); '{prior.parameters[j]}' is a component of a "
                        f"parameter on a manifold (unit vector, rotation, plane, …), where a "
                        "Gaussian on the components is not a distribution on the manifold",
                        path=(*prior.path, "parameters", j))
                out.append(a0 + int(r - r0))
                break
    return np.array(out, dtype=np.int64)


def prior_block(prior: ParameterPrior, names: Sequence[str],
                space: ParameterSpace) -> ObservationBlock:
    """The prior as a Gauss–Helmert observation block: one row y = μ with the constraint
    x_P − y = 0 (B = −I, ∂g/∂x = E in ambient coordinates)."""
    idx = ambient_indices(prior, names, space)
    k = prior.size
    E = np.zeros((k, space.size))
    E[np.arange(k), idx] = 1.0
    grp = Groups.uniform(1, k)
    cov = ObservationCovariance("blocks", k, blocks={k: prior.covariance[None]}, groups=grp,
                                path=(*prior.path, "covariance"))
    return ObservationBlock(
        constraint=lambda x, Y: x[idx][None, :] - Y,
        jacobian_x=lambda x, Y: E[None, :, :],
        jacobian_y=lambda x, Y: -np.eye(k)[None, :, :],
        observations=prior.mean[None, :], covariance=cov, path=prior.path)


# -- problems (engine.problem) with a prior -------------------------------------------------------
def attach_prior(problem, prior: ParameterPrior | None, names: Sequence[str],
                 options: TestOptions | None) -> None:
    """Make ``prior`` the last group of ``problem`` (its ``groups`` and ``cov`` gain it, so that
    re-estimates, data snooping and rescaling treat it as a group). ``names`` are the
    problem's parameter names (checked against the prior now)."""
    problem.prior = prior
    if prior is None:
        return
    prior.indices(names)
    problem.prior_names = list(names)
    problem.prior_options = options
    problem.data_groups = problem.groups
    problem.data_cov = problem.cov
    problem.cov, problem.groups = augment_observations(problem.cov, problem.groups,
                                                       prior.covariance)


def with_prior_mean(prior: ParameterPrior, values: np.ndarray
                    ) -> tuple[np.ndarray, ParameterPrior]:
    """Observations followed by the k prior values (a problem's ``N + k`` observations) →
    the N data values and the prior with those values as its mean."""
    k = prior.size
    if values.size <= k:
        raise InvalidInput(f"expected the observations followed by the {k} prior values, got "
                           f"{values.size} values", path=("observations",))
    mean = finite_array(values[-k:], (*prior.path, "mean"), "prior mean")
    return values[:-k], replace(prior, mean=mean)


def prior_truth(problem, observations: np.ndarray, values, names: Sequence[str]
                ) -> np.ndarray:
    """E(l) of a problem with a prior: the observations' followed by the true values of the
    prior's parameters (``values`` in the order ``names``)."""
    if getattr(problem, "prior", None) is None:
        return observations
    idx = problem.prior.indices(list(names))
    return np.concatenate([observations, np.asarray(values, dtype=float)[idx]])


def prior_group(problem) -> int | None:
    """The prior's group id in ``problem`` (the number of its data groups), or None."""
    return None if getattr(problem, "prior", None) is None else problem.groups.n_groups - 1


def split_prior(problem, cov: ObservationCovariance, groups: Groups, obs: np.ndarray | None):
    """The data part of an estimate's inputs and the prior, if the estimate keeps it:
    (cov, groups, obs, prior | None). The prior's observations are the last ones."""
    prior = getattr(problem, "prior", None)
    if prior is None:
        return cov, groups, obs, None
    n_data = problem.groups.n_obs - prior.size
    if obs is not None and (obs.size == 0 or obs[-1] < n_data):
        return cov, groups, obs, None
    if groups.n_groups == 1:
        raise NotEnoughObservations("only the prior is left: there are no observations",
                                    path=("observations",))
    if cov is problem.cov and obs is None:
        return problem.data_cov, problem.data_groups, None, prior
    data_cov, data_groups, S = split_observations(cov, groups)
    return data_cov, data_groups, None if obs is None else obs[:-prior.size], \
        prior.with_covariance(S)


def _prior_test(prior: ParameterPrior, values: np.ndarray, covariance: np.ndarray
                ) -> tuple[float, float, float]:
    """χ² X = dᵀ D(d)⁻¹ d, test statistic (z = −d/σ_d for k = 1, sqrt(X/k) otherwise) and
    p-value of d = x̂_P − μ, D(d) = Σ_x̂x̂,PP + Σ_P: the prior against an estimate without it."""
    d = values - prior.mean
    S = covariance + prior.covariance
    chi2 = float(d @ np.linalg.solve(S, d))
    k = d.size
    z = float(-d[0] / np.sqrt(S[0, 0])) if k == 1 else float(np.sqrt(chi2 / k))
    return chi2, z, float(special.chdtrc(k, chi2))


def prior_prediction(prior: ParameterPrior, names: Sequence[str],
                     result: EstimationResult) -> tuple[float, float]:
    """Test statistic and p-value of the prior against an estimate that does not use it (the
    ``predict`` of a removed prior group)."""
    idx = prior.indices(names)
    _, z, p = _prior_test(prior, result.values[idx],
                          result.covariance_theoretical[np.ix_(idx, idx)])
    return z, p


# -- the comparison of Förstner ch. 9 --------------------------------------------------------------
@dataclass
class Estimate:
    """The prior's parameters in one estimate: values and both covariances."""

    values: np.ndarray
    covariance_theoretical: np.ndarray
    covariance_empirical: np.ndarray | None


@dataclass
class PriorComparison:
    """Pre-calibration (the prior) against in-situ self-calibration (the data alone), Förstner
    ch. 9: ``data_only`` (None with ``data_only_reason`` where the data alone do not determine
    the estimate), ``posterior`` (the MAP estimate; None where the prior is not in the
    estimate, e.g. removed by data snooping), and the χ²_k test of d = x̂_data − μ."""

    parameters: list[str]
    group: int
    in_estimate: bool
    mean: np.ndarray
    covariance: np.ndarray
    posterior: Estimate | None
    data_only: Estimate | None
    data_only_reason: str | None
    chi2: float | None
    dimension: int
    test_statistic: float | None
    p_value: float | None
    alpha: float
    critical_value: float
    accepted: bool | None
    verdict: str
    message: str


def _part(result: EstimationResult, idx: np.ndarray) -> Estimate:
    ix = np.ix_(idx, idx)
    emp = result.covariance_empirical
    return Estimate(result.values[idx].copy(), result.covariance_theoretical[ix].copy(),
                    None if emp is None else emp[ix].copy())


def compare_prior(problem, result: EstimationResult, keep: np.ndarray | None = None,
                  variance_scale: np.ndarray | None = None) -> PriorComparison:
    """The Förstner ch. 9 comparison for ``problem`` (with a prior) and its estimate ``result``
    from the groups ``keep`` (original ids; default all): the data-only estimate from the
    kept data groups, the MAP estimate, and the test of the prior against the data.
    ``variance_scale`` (per original group, as ``Problem.estimate``; e.g. estimated variance
    components) scales Σ of the data-only estimate and Σ_P in the test."""
    prior: ParameterPrior = problem.prior
    names = problem.prior_names
    g = prior_group(problem)
    keep = np.arange(problem.n_groups) if keep is None else np.asarray(keep, dtype=np.int64)
    in_estimate = bool(np.any(keep == g))
    idx = prior.indices(names)
    posterior = _part(result, idx) if in_estimate else None
    data_keep = keep[keep != g]
    data_only, reason = None, None
    try:
        data = result if not in_estimate else problem.estimate(data_keep, variance_scale)
    except EngineError as exc:      # the same problem with the prior was estimable
        reason = f"the data alone do not determine the estimate: {exc.detail}"
    else:
        data_only = _part(data, idx)
    levels = TestLevels(problem.prior_options)
    tested = prior if variance_scale is None else \
        prior.with_covariance(float(variance_scale[g]) * prior.covariance)
    k = prior.size
    alpha, crit = levels.alpha(k), levels.chi2_critical(k)
    chi2 = z = p = accepted = None
    if data_only is not None:
        chi2, z, p = _prior_test(tested, data_only.values, data_only.covariance_theoretical)
        accepted = bool(chi2 <= crit)
    if accepted is None:
        verdict = "untestable"
        message = (f"the prior cannot be tested against the data: {reason}; the estimate of "
                   f"{', '.join(prior.parameters)} rests on the prior")
    elif accepted:
        verdict = "consistent"
        message = (f"the prior agrees with the data-only estimate (χ²_{k} = {chi2:.4g}, p = "
                   f"{p:.3g} ≥ α = {alpha:.3g})")
    else:
        verdict = "contradicts"
        message = (f"the prior contradicts the data-only estimate (χ²_{k} = {chi2:.4g} > "
                   f"{crit:.4g}, p = {p:.3g} < α = {alpha:.3g}): the pre-calibration does not "
                   "hold for these data, or the data contain errors")
    return PriorComparison(
        parameters=list(prior.parameters), group=int(g), in_estimate=in_estimate,
        mean=prior.mean, covariance=prior.covariance, posterior=posterior,
        data_only=data_only, data_only_reason=reason, chi2=chi2, dimension=k,
        test_statistic=z, p_value=p, alpha=float(alpha), critical_value=float(crit),
        accepted=accepted, verdict=verdict, message=message)

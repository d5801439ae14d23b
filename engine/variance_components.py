"""Variance component estimation (Förstner ch. 8) over any ``engine.problem.Problem`` (linear,
explicit and implicit formulas, point models): REML by Förstner's iteration, each step a full
re-estimate with the current components (``Problem.estimate(variance_scale=c)``).

Model: the covariance of group g is c_g Σ⁰_g with c_g = Σ_j σ_j² a_jg, i.e. Σ = Σ_j σ_j² V_j
with V_j = Diag(a_jg Σ⁰_g) (Förstner (8.6), (8.7)). Two component models:

- ``per_group``: each named component owns a set of groups (a_jg = 1 if g ∈ j, else 0);
- ``constant_plus_scale`` (Förstner (8.1)): D(y_g) = (σ_1² + σ_2² s_g²) Σ⁰_g (a_1g = 1,
  a_2g = s_g²).

Iteration (Förstner (8.3), (8.5)): estimate with Σ(σ²), then f_j² = v̂ᵀWV_jWv̂ / tr(WV_jWΣ_v̂v̂) and
σ_j² ← f_j² σ_j². With Ω_g = v̂_gᵀ W_g v̂_g and r_g = tr R_gg of group g under the current
weights (W_g = (c_g Σ⁰_g)⁻¹), both terms are sums over groups (Förstner (8.13)–(8.21), written with
the current c_g instead of the printed σ_01² factors, which cancel):

    v̂ᵀWV_jWv̂ = Σ_g a_jg Ω_g / c_g,      tr(WV_jWΣ_v̂v̂) = Σ_g a_jg r_g / c_g =: t_j.

Component j's shares of Ω and of the redundancy are Ω_j = σ_j² Σ_g a_jg Ω_g/c_g and
r_j = σ_j² t_j; they sum to Ω and R (Förstner (8.22), corrected; less a fixed prior's shares, see
priors below), and f_j² = Ω_j / r_j (per group: Ω_j and r_j are plain sums over the
component's groups). The fixed point f_j² = 1 is a zero of the REML score
½(v̂ᵀWV_jWv̂ − t_j): the REML estimate. At it Ω = R (without a fixed prior), so the final
estimate's σ̂0² is 1. The multiplicative step converges linearly, slowly when the components'
estimates are correlated; the default takes Fisher scoring steps on the same score (same fixed
point, a handful of iterations), never dropping a component below a tenth of its value. A
component that would fall below ``FLOOR`` is held there: its optimum is the boundary σ_j² = 0,
which the Kuhn–Tucker condition f_j² ≤ 1 confirms at convergence.

Gauss–Helmert problems: the diagnostics' groups are the constraints of each point, with
D(g_i) = B_i Σ_i B_iᵀ scaled by the same c_i as the point. The constraint-space Ω_i equals the
observation-space v̂_iᵀ Σ_i⁻¹ v̂_i (v̂_i = Σ_i B_iᵀ λ_i), and the constraint-space tr R_ii equals
the observation-space tr(Σ_v̂iv̂i W_i); so the same sums apply, with the observation residuals
(pseudo-inverse of singular blocks: v̂_i lies in the range of Σ_i).

Precision: the inverse of the REML (Fisher) information I_jk = ½ tr(P V_j P V_k),
P = W − W A N⁻¹ Aᵀ W = W Σ_v̂v̂ W, at the estimate. In whitened rows (Q: orthonormal basis of
the whitened design, h_n = ‖Q_n‖², d_jn = a_jg(n)/c_g(n)) it is
½[Σ_n d_jn d_kn (1 − 2h_n) + tr(QᵀD_jQ QᵀD_kQ)], O(N·U²·J) and no N×N matrix. For one
component this is 2σ̂⁴/r.

Priors (``engine.priors``: the last group of the problem): by default the prior keeps its
stated covariance Σ_P — a fixed, known part of Σ (a_jg = 0 for every j, c_g = 1): it is the
pre-calibration's own precision, not something these data re-estimate, and it must not
silently join a data component. The score and the information above hold unchanged (the
fixed group enters only through W and Σ_v̂v̂). Naming the prior's group id as a ``per_group``
component of its own estimates its own factor σ_P² (the in-situ check of the
pre-calibration's precision, Förstner ch. 9: σ_P² ≫ 1 says the prior is too optimistic); it may
not share a component with data groups. ``constant_plus_scale`` takes one s per data group
and keeps the prior fixed.

Sparse problems (``Problem.reml_information`` False: a network's sparse factor has no dense
orthonormal basis Q) run the same multiplicative iteration; Fisher scoring is refused, the
precision is var(σ̂_j²) ≈ 2σ̂_j⁴/r_j (``APPROXIMATE_PRECISION``) and separability is not
diagnosed. ``Problem.variance_component_groups`` / ``reported_components`` translate a
problem's own numbering of components (a network's: observations) to groups and back."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import InvalidInput, NotConverged
from .priors import prior_group
from .problem import Problem
from .result import EstimationResult

MODELS = ("per_group", "constant_plus_scale")
METHODS = ("scoring", "multiplicative")
FLOOR = 1e-8
"""A component that would fall below FLOOR (in units of the stated covariance, whose factors
start at 1) is held there and reported as going to zero."""
MAX_CORRELATION = 0.99
"""Components whose estimates are correlated more strongly are reported as not separable."""
MIN_SHARE = 2.0
"""A component estimated from less redundancy than this gets a warning (relative standard
deviation above 100 %)."""
PRECISION = ("inverse of the REML (Fisher) information ½ tr(P V_j P V_k), P = W Σ_v̂v̂ W, at "
             "the estimate (for a single component: 2σ̂⁴/r)")
APPROXIMATE_PRECISION = (
    "approximate: var(σ̂_k²) ≈ 2σ̂_k⁴ / r_k per component (r_k its share of the redundancy); "
    "exact only for a single component, it ignores the correlation between the components' "
    "estimates, so no covariance matrix is given")
"""The precision without the REML information (``Problem.reml_information`` False: a sparse
factor, whose information tr(N⁻¹N_j N⁻¹N_k) would take dense U×U products)."""


@dataclass
class VarianceComponent:
    """σ̂_j² (``variance``) with its standard deviation, its shares of the redundancy and of
    Ω, and (per group) the groups it owns."""

    name: str
    variance: float
    std: float | None
    redundancy: float
    omega: float
    groups: list[int] | None = None
    at_zero: bool = False


@dataclass
class VarianceComponentsResult:
    """``result`` is the problem estimated with the estimated components (its theoretical
    covariance uses them); ``group_factors[g]`` = c_g multiplies the stated Σ of group g."""

    result: EstimationResult
    model: str
    components: list[VarianceComponent]
    covariance: np.ndarray | None
    correlation: np.ndarray | None
    separable: bool
    iterations: int
    history: list[dict]
    group_factors: np.ndarray
    tolerance: float
    method: str = "scoring"
    messages: list[str] = field(default_factory=list)
    converged: bool = True
    precision: str = PRECISION
    fixed_groups: list[int] = field(default_factory=list)
    """Groups in no component, keeping their stated covariance (factor 1): a prior not named
    in ``components``."""


def _coefficients(problem: Problem, model: str, components, scale, path
                  ) -> tuple[list[str], np.ndarray, list[list[int]] | None]:
    """Names, a (J×G) and, per group model, the groups of each component. A prior's group
    in no component has a zero column (it keeps its stated covariance; module doc)."""
    G = problem.n_groups
    pg = prior_group(problem)
    if model not in MODELS:
        raise InvalidInput(f"unknown variance component model '{model}' (models: "
                           f"{', '.join(MODELS)})", path=(*path, "model"))
    if model == "constant_plus_scale":
        if components is not None:
            raise InvalidInput("constant_plus_scale takes `scale`, not `components`",
                               path=(*path, "components"))
        if scale is None:
            raise InvalidInput("constant_plus_scale needs `scale`: one s per observation group",
                               path=(*path, "scale"))
        s = np.asarray(scale, dtype=float).reshape(-1)
        G_data = G if pg is None else pg
        if s.size != G_data:
            with_prior = "" if pg is None else \
                " (data groups only: the prior keeps its stated covariance)"
            raise InvalidInput(f"scale must have one value per observation group ({G_data}"
                               f"{with_prior}), got {s.size}", path=(*path, "scale"))
        if not np.all(np.isfinite(s)):
            raise InvalidInput("scale contains a non-finite number",
                               path=(*path, "scale", int(np.argmax(~np.isfinite(s)))))
        if not np.any(s != 0):
            raise InvalidInput("scale is zero for every group: the scale-dependent component "
                               "has no effect and cannot be estimated", path=(*path, "scale"))
        a = np.zeros((2, G))
        a[:, :G_data] = np.vstack([np.ones(G_data), s * s])
        return ["constant", "scale"], a, None
    if scale is not None:
        raise InvalidInput("per_group takes `components`, not `scale`", path=(*path, "scale"))
    if not components:
        raise InvalidInput("per_group needs `components`: a name per component with the "
                           "observation groups it owns", path=(*path, "components"))
    owner = np.full(G, -1, dtype=np.int64)
    names = [str(k) for k in components]
    members: list[list[int]] = []
    for j, name in enumerate(names):
        ids = components[name]
        cpath = (*path, "components", name)
        if not name:
            raise InvalidInput("component names must not be empty", path=cpath)
        if len(ids) == 0:
            raise InvalidInput(f"component '{name}' owns no group", path=cpath)
        for k, g in enumerate(ids):
            if isinstance(g, bool) or not isinstance(g, (int, np.integer)):
                raise InvalidInput("group ids are integers", path=(*cpath, k))
            if not 0 <= g < G:
                raise InvalidInput(f"group {g} is outside 0..{G - 1}", path=(*cpath, k))
            if owner[g] >= 0:
                raise InvalidInput(f"group {g} is in component '{names[owner[g]]}' and again in"
                                   f" '{name}': every group belongs to exactly one component",
                                   path=(*cpath, k))
            owner[g] = j
        members.append(sorted(int(g) for g in ids))
        if pg is not None and pg in members[-1] and len(members[-1]) > 1:
            raise InvalidInput(f"group {pg} is the prior: it can be a component of its own "
                               f"(its own factor, the in-situ check of its precision), not share"
                               f" component '{name}' with observation groups", path=cpath)
    missing = np.flatnonzero((owner < 0) & (np.arange(G) != (-1 if pg is None else pg)))
    if missing.size:
        raise InvalidInput(f"groups {missing[:10].tolist()} belong to no component: every group"
                           " belongs to exactly one component" + (
                               "" if pg is None else f" (except the prior, group {pg}, which "
                               "keeps its stated covariance unless named)"),
                           path=(*path, "components"))
    a = np.zeros((len(names), G))
    owned = owner >= 0
    a[owner[owned], np.flatnonzero(owned)] = 1.0
    return names, a, members


def _check_uncorrelated(problem: Problem, labels: np.ndarray, what: str, path) -> None:
    """A full covariance matrix must not correlate observations with different ``labels``
    (per group): the scaled Σ would not be Σ_j σ_j² V_j."""
    cov = problem.cov
    if cov.kind != "dense":
        return
    per_obs = np.empty(problem.groups.n_obs, dtype=np.int64)
    per_obs[problem.groups.order] = np.repeat(labels, problem.groups.dimension)
    for lab in np.unique(labels):
        inside = per_obs == lab
        if np.any(cov.dense[np.ix_(inside, ~inside)] != 0):
            raise InvalidInput(f"the covariance matrix correlates observations of different "
                               f"{what}: variance components need {what} that are mutually "
                               "uncorrelated", path=path)


def _weighted_squares(problem: Problem):
    """Ω⁰_g(v) = v_gᵀ (Σ⁰_g)⁺ v_g per group of the problem (for a full matrix: v·(Σ⁰)⁻¹v
    summed over the group, which splits Ω⁰ exactly along uncorrelated sets of groups)."""
    groups, cov = problem.groups, problem.cov
    if cov.kind == "dense":
        owner = np.repeat(np.arange(groups.n_groups), groups.dimension)

        def omega0(v):
            vw = (v * cov.weight(v))[groups.order]
            return np.bincount(owner, weights=vw, minlength=groups.n_groups)
        return omega0
    blocks = cov.group_blocks(groups)
    pinv = {d: np.linalg.pinv(S, hermitian=True) for d, S in blocks.items()}

    def omega0(v):
        out = np.zeros(groups.n_groups)
        for d, (gids, idx) in groups.by_dimension.items():
            vg = v[idx]
            out[gids] = np.einsum("gi,gij,gj->g", vg, pinv[d], vg)
        return out
    return omega0


def _information(result: EstimationResult, a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """I_jk = ½ tr(P V_j P V_k) in the whitened rows of the estimate's factor (module doc)."""
    Q = result.factor.Q
    diag = result.diagnostics
    row_group = np.empty(diag.groups.n_obs, dtype=np.int64)
    row_group[diag.groups.order] = np.repeat(np.arange(diag.n_groups), diag.groups.dimension)
    D = a[:, row_group] / c[row_group]                       # J × rows
    h = np.einsum("nu,nu->n", Q, Q)
    first = (D * (1.0 - 2.0 * h)) @ D.T
    M = np.einsum("jn,nu,nv->juv", D, Q, Q)
    second = np.einsum("juv,kvu->jk", M, M)
    info = 0.5 * (first + second)
    return 0.5 * (info + info.T)


def _precision(info: np.ndarray, names: list[str], messages: list[str]
               ) -> tuple[np.ndarray | None, np.ndarray | None, bool]:
    """Covariance and correlation of σ̂² from the information, and whether the components
    are separable (no combination of them nearly undetermined)."""
    d = np.sqrt(np.clip(np.diag(info), 0.0, None))
    if not np.all(d > 0):
        j = int(np.argmin(d))
        messages.append(f"component '{names[j]}' carries no information about its variance: "
                        "it cannot be estimated")
        return None, None, False
    scaled = info / np.outer(d, d)
    lam = np.linalg.eigvalsh(scaled)
    J = len(names)
    if lam[0] <= 1e-10 * lam[-1]:
        messages.append("the components are not separable: their variances cannot be told "
                        "apart by these data (only a combination of them is determined; for "
                        "constant_plus_scale: the scales s are (nearly) equal); the split "
                        "reported reflects the start values, not the data")
        return None, None, False
    cov = np.linalg.inv(info)
    cov = 0.5 * (cov + cov.T)
    sd = np.sqrt(np.diag(cov))
    corr = cov / np.outer(sd, sd)
    separable = True
    if J > 1:
        off = np.abs(corr - np.eye(J))
        j, k = np.unravel_index(int(np.argmax(off)), off.shape)
        if lam[0] < 1.0 - MAX_CORRELATION:
            separable = False
            messages.append(f"the components are hardly separable: the estimates of "
                            f"'{names[j]}' and '{names[k]}' are correlated with "
                            f"{corr[j, k]:.3f} (|ρ| > {MAX_CORRELATION}): only a combination "
                            "of them is well determined")
    return cov, corr, separable


def _step(theta: np.ndarray, f2: np.ndarray, num: np.ndarray, t: np.ndarray,
          held: np.ndarray, floor: float, method: str, info: np.ndarray | None) -> np.ndarray:
    """Next σ²: multiplicative σ_j² f_j² (Förstner (8.3)); or a Fisher scoring step on the REML
    score ½(num − t) of the components not held at the floor (same fixed point), where a
    component would drop below a tenth of its value it goes to that tenth (positivity)."""
    if method != "scoring":
        return np.maximum(theta * f2, floor)
    free = ~held
    new = theta.copy()
    try:
        delta = np.linalg.solve(info[np.ix_(free, free)], 0.5 * (num - t)[free])
    except np.linalg.LinAlgError:
        delta = np.full(int(free.sum()), np.nan)
    if not np.all(np.isfinite(delta)):
        return np.maximum(theta * f2, floor)
    new[free] = np.maximum(theta[free] + delta, 0.1 * theta[free])
    return np.maximum(new, floor)


def estimate_variance_components(problem: Problem, model: str = "per_group", *,
                                 components: Mapping[str, Sequence[int]] | None = None,
                                 scale: Sequence[float] | None = None,
                                 method: str = "scoring", max_iterations: int = 100,
                                 tolerance: float = 1e-6,
                                 path: tuple = ("options", "variance_components")
                                 ) -> VarianceComponentsResult:
    """Variance components of ``problem`` (Förstner ch. 8; module doc): ``components`` (name →
    group ids, every group in exactly one) for ``per_group``, ``scale`` (s per group) for
    ``constant_plus_scale``. Iterates σ_j² ← f_j² σ_j² from σ_j² = 1 until |f_j² − 1| <
    ``tolerance`` for every component (a component held at the zero floor: until f_j² ≤ 1,
    the boundary optimum); not within ``max_iterations`` → ``NotConverged`` with history.
    ``method``: ``scoring`` (default; Fisher scoring on the REML score, a component falling
    by at most a factor 10 per step) or ``multiplicative`` (Förstner (8.3) only: slow, linear
    convergence when the components are correlated); same fixed point."""
    if method not in METHODS:
        raise InvalidInput(f"unknown method '{method}' (methods: {', '.join(METHODS)})",
                           path=(*path, "method"))
    if not (isinstance(max_iterations, int) and max_iterations >= 1):
        raise InvalidInput("max_iterations must be a positive integer",
                           path=(*path, "max_iterations"))
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise InvalidInput("tolerance must be positive", path=(*path, "tolerance"))
    dense = problem.reml_information
    if method == "scoring" and not dense:
        raise InvalidInput(f"method 'scoring' is not available for {problem.name}: the REML "
                           "information it needs, tr(N⁻¹N_j N⁻¹N_k), takes dense U×U products "
                           "of the normal matrix, which the sparse path never forms; use "
                           "method 'multiplicative' (Förstner (8.3), same fixed point)",
                           path=(*path, "method"))
    model, components = problem.variance_component_groups(model, components, path)
    names, a, members = _coefficients(problem, model, components, scale, path)
    fixed = ~np.any(a != 0, axis=0)         # a prior keeping its stated covariance
    if model == "per_group":
        _check_uncorrelated(problem, np.where(fixed, -1, np.argmax(a, axis=0)), "components",
                            (*path, "components"))
    else:
        _check_uncorrelated(problem, np.arange(problem.n_groups), "groups", (*path, "scale"))
    omega0 = _weighted_squares(problem)
    J = len(names)
    theta = np.ones(J)
    history: list[dict] = []
    for it in range(1, max_iterations + 1):
        c = theta @ a + fixed
        result = problem.estimate(variance_scale=c)
        diag = result.diagnostics
        if diag is None or diag.n_groups != problem.n_groups or (
                dense and getattr(result, "factor", None) is None):
            raise InvalidInput("variance components need one diagnosed group per observation "
                               "group; this model does not provide it", path=path)
        v = problem.stated_residuals(result)
        omega_g = omega0(v) / c if v.size == problem.groups.n_obs else np.full(c.size, np.nan)
        total = float(result.variance_factor.omega)
        if not abs(omega_g.sum() - total) <= 1e-4 * max(total, 1.0):   # pragma: no cover
            raise InvalidInput("the residuals of this model do not match its weighted sum of "
                               "squares: variance components are not available for it",
                               path=path)
        r_g = np.asarray(diag.redundancy, dtype=float)
        num = a @ (omega_g / c)
        t = a @ (r_g / c)
        share = theta * t
        tiny = 1e-9 * max(float(r_g.sum()), 1.0)
        empty = np.flatnonzero((share <= tiny) if it == 1 else ~(t > 0))
        if empty.size:
            j = int(empty[0])
            where = (*path, "components", names[j]) if members is not None else path
            raise InvalidInput(f"component '{names[j]}' has no redundancy (r = "
                               f"{share[j]:.3g}): its variance cannot be estimated; merge its "
                               "groups with another component or add observations",
                               path=where)
        f2 = num / t
        floor = FLOOR
        held = (theta <= floor * (1 + 1e-12)) & (f2 <= 1.0 + tolerance)
        history.append({"iteration": it, "variances": theta.tolist(), "factors": f2.tolist(),
                        "redundancy": share.tolist()})
        if np.all(held | (np.abs(f2 - 1.0) < tolerance)):
            break
        theta = _step(theta, f2, num, t, held, floor, method,
                      _information(result, a, c) if method == "scoring" else None)
    else:
        raise NotConverged(f"the variance component iteration did not converge within "
                           f"{max_iterations} iterations (largest |f² − 1| = "
                           f"{float(np.max(np.abs(f2 - 1.0))):.3g}, tolerance {tolerance:g})",
                           path=(*path, "max_iterations"), history=history)
    messages: list[str] = [] if dense else [
        f"separability is not diagnosed for {problem.name} (no information matrix): "
        "components the data cannot tell apart show as a slow or failing convergence"]
    fixed_groups = np.flatnonzero(fixed).tolist()
    if fixed_groups:
        messages.append(f"the prior (group {fixed_groups[0]}) keeps its stated covariance: a "
                        "known component, the pre-calibration's own precision; name its group "
                        "as a component of its own to estimate its factor")
    if dense:
        cov, corr, separable = _precision(_information(result, a, c), names, messages)
    else:                                   # var(σ̂_k²) ≈ 2σ̂_k⁴/r_k (APPROXIMATE_PRECISION)
        cov = corr = None
        separable = True
    out = []
    for j, name in enumerate(names):
        sd = (float(theta[j] * np.sqrt(2.0 / share[j])) if not dense else
              None if cov is None else float(np.sqrt(cov[j, j])))
        comp = VarianceComponent(name=name, variance=float(theta[j]), std=sd,
                                 redundancy=float(share[j]), omega=float(theta[j] * num[j]),
                                 groups=None if members is None else members[j],
                                 at_zero=bool(held[j]))
        if comp.at_zero:
            messages.append(f"component '{name}' goes to zero: held at {theta[j]:.3g} (the "
                            "floor, in units of the stated covariance): the data show no "
                            "variance of this kind beyond what the other components explain "
                            "(a boundary solution; its standard deviation is only indicative)")
        elif comp.redundancy < MIN_SHARE:
            messages.append(f"component '{name}' is estimated from a redundancy of only "
                            f"{comp.redundancy:.3g}: its variance is poorly determined")
        out.append(comp)
    return problem.reported_components(VarianceComponentsResult(
        result=result, model=model, components=out, covariance=cov, correlation=corr,
        separable=separable, iterations=len(history), history=history, group_factors=c,
        tolerance=float(tolerance), method=method, messages=messages,
        precision=PRECISION if dense else APPROXIMATE_PRECISION, fixed_groups=fixed_groups))

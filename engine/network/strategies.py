"""Data snooping and variance components per observation type for geodetic networks (issue 7;
seed ch. 6 and 8), on the dense and the sparse path of ``adjust_network`` alike.

Data snooping (``snoop_network``) is ``engine.robust.snoop``'s loop, unchanged:
``NetworkProblem.estimate(keep)`` re-adjusts the network from the request with the kept
observations (one group per observation; every re-adjustment starts from the request's
approximate coordinates, so the final estimate is exactly that of the reduced request). A removal
is refused (``Refusal``) when it would leave a free point without observations, make the
network rank deficient (a point determined by too few observations), change the datum defect
(e.g. the last distance of a direction network: a scale freedom), leave no redundancy, or not
converge. Every removed observation is tested against the final estimate (seed 6.5.1 for a new
observation): misclosure w = f_g(x̂) − l_g (v convention, angles wrapped), D(w) = Σ_gg +
A_g Σ_x̂x̂ A_gᵀ with A_g = ∂f_g/∂x at x̂ and the Σ_x̂x̂ block of the parameters it touches from
the final adjustment's covariance blocks (selected inverse on the sparse path; no U×U).
Gauge-invariant: A_g lies in the row space of the design when the datum defect is unchanged.

Variance components (``network_variance_components``) are a loop of their own, not
``engine.variance_components.estimate_variance_components``: that one reads the dense
orthonormal factor ``result.factor.Q`` (N×U) for the REML information and needs residuals in the
problem's units, neither of which a (sparse) network result has. Components are the observation
types (default) or named sets of observations; Förstner's multiplicative iteration, seed (8.3):
with c_g = σ_k² for every observation g of component k, adjust with Σ_g ← c_g Σ⁰_g, then
Ω_k = Σ_{g∈k} v_gᵀ(c_g Σ⁰_g)⁻¹v_g and r_k = Σ_{g∈k} r_g (redundancy numbers of the current
adjustment, from its diagnostics, O(N·U²) dense or by the selected inverse) and
σ_k² ← σ_k² Ω_k / r_k, until every |Ω_k/r_k − 1| < tolerance. Precision: var(σ̂_k²) ≈ 2σ̂_k⁴/r_k
(exact in distribution only for a single component; it ignores the correlation between the
components' estimates). Fisher scoring needs the REML information ½ tr(P V_j P V_k), i.e.
tr(N⁻¹N_j N⁻¹N_k) — dense U×U products, not available on the sparse path — so it is refused
(``InvalidInput``) on both paths, which then give the same answer. For the same reason the
report has no covariance or correlation of the components, and ``separable`` is not diagnosed
(reported True once the iteration converges; a message says so)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import InvalidInput, NotConverged, RankDeficient
from ..problem import Problem, group_test
from ..result import TestOptions
from ..robust import SnoopingResult, snoop
from ..variance_components import FLOOR, MIN_SHARE, VarianceComponent, VarianceComponentsResult
from .adjust import _stochastic, adjust_network, observation_groups
from .observations import incidence, parse, wrap
from .result import NetworkResult

VC_PATH = ("options", "variance_components")
PRECISION = ("approximate: var(σ̂_k²) ≈ 2σ̂_k⁴ / r_k per component (r_k its share of the "
             "redundancy); exact only for a single component, it ignores the correlation "
             "between the components' estimates, so no covariance matrix is given")


class NetworkProblem(Problem):
    """A network request as an ``engine.problem.Problem``: group g = observation g — or, with
    ``correlated`` entries, the groups of ``observation_groups`` —; its members are the
    group's rows (1, d for coordinates, 3 for a baseline). ``estimate(keep)`` adjusts the
    request with the observations of the groups ``keep`` only."""

    def __init__(self, spec: dict[str, Any], options: TestOptions | None = None) -> None:
        self.spec = spec
        self.options = options
        self.model = parse(spec)
        self.groups, self.cov, _ = _stochastic(self.model)
        # correlated entries: group g holds several observations (else group g = observation g)
        self.members = observation_groups(self.model) if self.model.correlated else None
        self.incidence = incidence(self.model)
        self.count = np.asarray(self.incidence.sum(axis=0)).ravel()
        self.gauge: tuple[str, ...] | None = None
        self.misclosures: dict[int, np.ndarray] = {}
        self._evaluated: tuple[NetworkResult, np.ndarray, sp.csr_matrix, np.ndarray] | None = \
            None

    def estimate(self, keep: np.ndarray | None = None,
                 variance_scale: np.ndarray | None = None) -> NetworkResult:
        """The adjustment from the observations ``keep`` (original ids, ascending; default
        all), each observation's covariance times ``variance_scale[g]`` (original ids)."""
        if variance_scale is not None and self.members is not None:   # per group → per obs
            per_obs = np.empty(self.model.n_obs)
            for g, ids in enumerate(self.members):
                per_obs[ids] = variance_scale[g]
            variance_scale = per_obs
        if self._all(keep):
            out = adjust_network(self.spec, self.options, variance_scale=variance_scale)
            self.gauge = tuple(out.gauge.freedoms) if out.gauge is not None else ()
            return out
        keep = self.observations_of_groups(keep)
        gone = np.setdiff1d(np.arange(self.model.n_obs), keep)
        left = self.count - np.asarray(self.incidence[gone].sum(axis=0)).ravel()
        lonely = np.flatnonzero((left == 0) & np.any(self.model.pcol >= 0, axis=1))
        if lonely.size:
            name = self.model.names[int(lonely[0])]
            raise RankDeficient(f"point '{name}' would have no observation left",
                                path=("observations",))
        obs = self.spec["observations"]
        sub = {**self.spec, "observations": [obs[int(g)] for g in keep]}
        if self.members is not None:                 # entries renumbered (kept or gone whole)
            new = {int(k): i for i, k in enumerate(keep)}
            sub["correlated"] = [{**c, "observations": [new[int(k)] for k in c["observations"]]}
                                 for c in self.spec["correlated"]
                                 if int(c["observations"][0]) in new]
        out = adjust_network(sub, self.options, variance_scale=None if variance_scale is None
                             else np.asarray(variance_scale, dtype=float)[keep])
        if self.gauge is None:
            self.estimate()
        now = tuple(out.gauge.freedoms) if out.gauge is not None else ()
        if sorted(now) != sorted(self.gauge):
            extra = [f for f in now if f not in self.gauge]
            raise RankDeficient("the network would lose its " + (", ".join(extra) or "datum")
                                + " (the datum defect would change from "
                                f"{len(self.gauge)} to {len(now)})", path=("observations",))
        return out

    def observations_of_groups(self, keep) -> np.ndarray:
        """The observations (request ids, ascending) of the groups ``keep``."""
        keep = np.asarray(keep, dtype=np.int64)
        if self.members is None:
            return keep
        return np.sort(np.concatenate([self.members[int(g)] for g in keep])) if keep.size \
            else np.zeros(0, np.int64)

    def _evaluate(self, result: NetworkResult):
        """f, J of the full model at the final estimate, and which parameters of the full
        model the estimate has (orientation sets without a kept direction are missing)."""
        if self._evaluated is not None and self._evaluated[0] is result:
            return self._evaluated[1:]
        m = self.model
        position = {n: i for i, n in enumerate(result.parameter_names)}
        where = np.array([position.get(n, -1) for n in m.parameter_names], dtype=np.int64)
        x = np.zeros(m.n_params)
        free = m.pcol >= 0
        x[m.pcol[free]] = (np.asarray(result.coordinates) - m.origin)[free]
        sets = {s: k for k, s in enumerate(result.set_names)}
        for s, name in enumerate(m.set_names):
            if name in sets:
                x[m.n_point_params + s] = result.orientation[sets[name]] * m.unit
        f, J = m.evaluate(x)
        self._evaluated = (result, f, J, where)
        return f, J, where

    def predict(self, result: NetworkResult, g: int) -> tuple[float, float] | None:
        """Test of observation ``g`` (removed) against ``result``: w = f_g(x̂) − l_g, D(w) =
        Σ_gg + A_g Σ_x̂x̂ A_gᵀ (module doc); None when it needs an orientation the final
        estimate no longer has (its set's last direction was removed). Keeps w in request
        units in ``misclosures[g]``."""
        m = self.model
        f, J, where = self._evaluate(result)
        rows = self.groups.members(int(g))
        Ag = J[rows].toarray()
        cols = np.flatnonzero(np.any(Ag != 0, axis=0))
        if np.any(where[cols] < 0):
            return None
        w = f[rows] - m.observed()[rows]
        w[m.row_angular[rows]] = wrap(w[m.row_angular[rows]])
        S = self.cov.subset(self.groups, [int(g)])
        Sgg = S[0].group_blocks(S[1])[rows.size][0]
        if cols.size:
            Sx = result.covariance_blocks([where[cols]])[0]
            Sgg = Sgg + Ag[:, cols] @ Sx @ Ag[:, cols].T
        self.misclosures[int(g)] = w * np.where(m.row_angular[rows], 1.0 / m.unit, 1.0)
        return group_test(w, Sgg)


@dataclass
class NetworkSnooping:
    """``snooping``: the ``engine.robust.SnoopingResult`` (``snooping.result`` is the
    NetworkResult of the kept observations, its diagnostics numbered over them; groups =
    observations, indices = observation rows); ``misclosures``: removed observation → its
    misclosure against the final estimate, predicted − observed, in request units (angles in
    angle_unit), where it could be computed; ``kept_observations``: with correlated entries
    (groups of several observations) the request ids of the kept observations (else the kept
    groups are the kept observations)."""

    snooping: SnoopingResult
    misclosures: dict[int, np.ndarray] = field(default_factory=dict)
    kept_observations: np.ndarray | None = None

    @property
    def result(self) -> NetworkResult:
        return self.snooping.result


def snoop_network(spec: dict[str, Any], options: TestOptions | None = None, *,
                  max_removals: int | None = None) -> NetworkSnooping:
    """Iterated data snooping of a network (Baarda; seed ch. 6; module doc): remove the
    rejected observation with the smallest p-value, re-adjust, re-test, until none is
    rejected or ``max_removals`` (default: a quarter of the observations, at most 10)."""
    problem = NetworkProblem(spec, options)
    s = snoop(problem, max_removals=max_removals)
    found = {r.group: problem.misclosures[r.group] for r in s.removed
             if r.group in problem.misclosures}
    if problem.members is None:
        return NetworkSnooping(snooping=s, misclosures=found)
    per_obs = {int(k): w[i:i + 1] for g, w in found.items()      # correlated: scalars
               for i, k in enumerate(problem.members[g])} if found else {}
    return NetworkSnooping(snooping=s, misclosures=per_obs,
                           kept_observations=problem.observations_of_groups(s.kept_groups))


# -- variance components ----------------------------------------------------------------------
def _owners(model, components: Mapping[str, Sequence[int]] | None
            ) -> tuple[list[str], np.ndarray, str]:
    """Component names, the component of every observation, and the model name."""
    M = model.n_obs
    if components is None:
        names = sorted(set(model.obs_kind), key=model.obs_kind.index)
        owner = np.array([names.index(k) for k in model.obs_kind], dtype=np.int64)
        return names, owner, "per_type"
    if not components:
        raise InvalidInput("components must name at least one component (or be omitted: one "
                           "per observation type)", path=(*VC_PATH, "components"))
    owner = np.full(M, -1, dtype=np.int64)
    names = [str(k) for k in components]
    for j, name in enumerate(names):
        cpath = (*VC_PATH, "components", name)
        ids = list(components[name])
        if not name:
            raise InvalidInput("component names must not be empty", path=cpath)
        if not ids:
            raise InvalidInput(f"component '{name}' owns no observation", path=cpath)
        for k, g in enumerate(ids):
            if isinstance(g, bool) or not isinstance(g, (int, np.integer)) or not 0 <= g < M:
                raise InvalidInput(f"observation {g!r} is not an index 0..{M - 1}",
                                   path=(*cpath, k))
            if owner[g] >= 0:
                raise InvalidInput(f"observation {g} is in component '{names[owner[g]]}' and "
                                   f"again in '{name}': every observation belongs to exactly "
                                   "one component", path=(*cpath, k))
            owner[g] = j
    missing = np.flatnonzero(owner < 0)
    if missing.size:
        raise InvalidInput(f"observations {missing[:10].tolist()} belong to no component: "
                           "every observation belongs to exactly one component",
                           path=(*VC_PATH, "components"))
    return names, owner, "per_group"


def _stated_omega(model):
    """Ω⁰_g(v) = v_gᵀ (Σ⁰_g)⁻¹ v_g per observation (internal units, stated covariance)."""
    inv = [(b.obs, b.row[:, None] + np.arange(b.m), np.linalg.inv(b.cov)) for b in model.blocks]

    def omega0(v: np.ndarray) -> np.ndarray:
        out = np.zeros(model.n_obs)
        for obs, rows, W in inv:
            vg = v[rows]
            out[obs] = np.einsum("gi,gij,gj->g", vg, W, vg)
        return out
    return omega0


def network_variance_components(spec: dict[str, Any], options: TestOptions | None = None, *,
                                components: Mapping[str, Sequence[int]] | None = None,
                                method: str = "multiplicative", max_iterations: int = 100,
                                tolerance: float = 1e-6) -> VarianceComponentsResult:
    """Variance components of a network (seed ch. 8, Förstner's iteration (8.3); module doc):
    one per observation type (``components`` None) or per named set of observation indices
    (every observation in exactly one). Returns the report of
    ``engine.variance_components`` whose ``result`` is the NetworkResult adjusted with the
    estimated components (``group_factors``: the factor of every observation's covariance).
    Not converged within ``max_iterations`` → ``NotConverged`` with the history."""
    if method == "scoring":
        raise InvalidInput("method 'scoring' is not available for networks: the REML "
                           "information it needs, tr(N⁻¹N_j N⁻¹N_k), takes dense U×U products "
                           "of the normal matrix, which the sparse path never forms; use "
                           "method 'multiplicative' (seed (8.3), same fixed point)",
                           path=(*VC_PATH, "method"))
    if method != "multiplicative":
        raise InvalidInput(f"unknown method '{method}' (networks: multiplicative)",
                           path=(*VC_PATH, "method"))
    if not (isinstance(max_iterations, int) and max_iterations >= 1):
        raise InvalidInput("max_iterations must be a positive integer",
                           path=(*VC_PATH, "max_iterations"))
    if not (np.isfinite(tolerance) and 0 < tolerance < 1):
        raise InvalidInput("tolerance must lie between 0 and 1", path=(*VC_PATH, "tolerance"))
    model = parse(spec)
    names, owner, kind = _owners(model, components)
    J = len(names)
    omega0 = _stated_omega(model)
    members = observation_groups(model) if model.correlated else None
    gowner = owner if members is None else np.array([owner[int(ids[0])] for ids in members])
    if members is not None:
        for ids in members:
            if np.any(owner[ids] != owner[int(ids[0])]):
                raise InvalidInput(f"correlated observations {ids.tolist()} belong to different "
                                   "components: a correlated group shares one component",
                                   path=(*VC_PATH, "components") if kind == "per_group"
                                   else ("correlated",))
        winv = [(model.obs_rows[ids], np.linalg.inv(C)) for ids, C in model.correlated]
    to_internal = np.where(model.row_angular, model.unit, 1.0)
    theta = np.ones(J)
    history: list[dict] = []
    for it in range(1, max_iterations + 1):
        c = theta[owner]
        result = adjust_network(spec, options, variance_scale=c)
        v_int = np.asarray(result.residual) * to_internal
        omega_g = omega0(v_int) / c
        if members is not None:                 # per group: a correlated entry's v_gᵀC⁻¹v_g
            whole = {int(model.correlated[e][0][0]): float(v_int[rows] @ W @ v_int[rows])
                     for e, (rows, W) in enumerate(winv)}
            omega_g = np.array([whole[int(ids[0])] if int(ids[0]) in whole else
                                omega_g[int(ids[0])] * c[int(ids[0])] for ids in members]
                               ) / theta[gowner]
        r_g = np.asarray(result.diagnostics.redundancy, dtype=float)
        omega_k = np.bincount(gowner, omega_g, J)
        r_k = np.bincount(gowner, r_g, J)
        tiny = 1e-9 * max(float(r_g.sum()), 1.0)
        if np.any(r_k <= tiny):
            j = int(np.argmax(r_k <= tiny))
            where = (*VC_PATH, "components", names[j]) if kind == "per_group" else VC_PATH
            raise InvalidInput(f"component '{names[j]}' has no redundancy (r = {r_k[j]:.3g}): "
                               "its variance cannot be estimated; merge it with another "
                               "component or add observations", path=where)
        f2 = omega_k / r_k
        held = (theta <= FLOOR * (1 + 1e-12)) & (f2 <= 1.0 + tolerance)
        history.append({"iteration": it, "variances": theta.tolist(), "factors": f2.tolist(),
                        "redundancy": r_k.tolist()})
        if np.all(held | (np.abs(f2 - 1.0) < tolerance)):
            break
        theta = np.maximum(theta * f2, FLOOR)
    else:
        raise NotConverged(f"the variance component iteration did not converge within "
                           f"{max_iterations} iterations (largest |Ω_k/r_k − 1| = "
                           f"{float(np.max(np.abs(f2 - 1.0))):.3g}, tolerance {tolerance:g})",
                           path=(*VC_PATH, "max_iterations"), history=history)
    messages = ["separability is not diagnosed for networks (no information matrix): "
                "components the data cannot tell apart show as a slow or failing convergence"]
    out = []
    for j, name in enumerate(names):
        comp = VarianceComponent(name=name, variance=float(theta[j]),
                                 std=float(theta[j] * np.sqrt(2.0 / r_k[j])),
                                 redundancy=float(r_k[j]), omega=float(omega_k[j]),
                                 groups=np.flatnonzero(owner == j).tolist(),
                                 at_zero=bool(held[j]))
        if comp.at_zero:
            messages.append(f"component '{name}' goes to zero: held at {theta[j]:.3g} (the "
                            "floor, in units of the stated covariance)")
        elif comp.redundancy < MIN_SHARE:
            messages.append(f"component '{name}' is estimated from a redundancy of only "
                            f"{comp.redundancy:.3g}: its variance is poorly determined")
        out.append(comp)
    return VarianceComponentsResult(
        result=result, model=kind, components=out, covariance=None, correlation=None,
        separable=True, iterations=len(history), history=history, group_factors=c,
        tolerance=float(tolerance), method=method, messages=messages, precision=PRECISION)

"""A network request as an ``engine.problem.Problem``: what lets the shared strategies (data
snooping ``engine.robust.snoop``, variance components
``engine.variance_components.estimate_variance_components``) serve networks, on the dense and
the sparse path alike.

Group g = observation g — or, with ``correlated`` entries, the groups of
``observation_groups`` —; its members are the group's rows (1, d for coordinates, 3 for a
baseline). ``estimate(keep)`` re-adjusts the network from the request with the kept
observations only (every re-adjustment starts from the request's approximate coordinates, so
the final estimate is exactly that of the reduced request). A removal is refused
(``RankDeficient``) when it would leave a free point without observations or change the datum
defect (e.g. the last distance of a direction network: a scale freedom).

Every removed observation is tested against the final estimate (Förstner's lecture notes,
ch. 6, 6.5.1, a new observation): misclosure w = f_g(x̂) − l_g (v convention, angles
wrapped), D(w) = Σ_gg + A_g Σ_x̂x̂ A_gᵀ with A_g = ∂f_g/∂x at x̂ and the Σ_x̂x̂ block of the
parameters it touches from the final adjustment's covariance blocks (selected inverse on the
sparse path; no U×U). Gauge-invariant: A_g lies in the row space of the design when the datum
defect is unchanged.

Variance components: the components are the observation types (default) or named sets of
observations; ``variance_component_groups`` turns them into group ids (a correlated entry's
observations in one component) and ``reported_components`` back into observations; the shared
iteration (Förstner ch. 8, (8.3)) runs unchanged. The sparse factor has no dense orthonormal
basis (``reml_information`` False): Fisher scoring is refused, the precision is the
approximation 2σ̂_k⁴/r_k and separability is not diagnosed."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..covariance import ObservationCovariance
from ..errors import InvalidInput, RankDeficient
from ..groups import Groups
from ..problem import Problem, group_test
from ..result import TestOptions
from ..variance_components import VarianceComponentsResult
from .adjust import adjust_network
from .equations import wrap
from .inputs import NetworkInput
from .observations import NetworkModel, incidence
from .parser import parse
from .request_input import network_input
from .result import NetworkResult
from .stochastic import observation_groups, stochastic_model

VC_PATH = ("options", "variance_components")


class NetworkProblem(Problem):
    """A network request (module doc). ``spec``: the request (typed ``NetworkInput``, or
    the request ``network_input`` checks), with every coordinate when a strategy re-adjusts
    it (``approximate``: the start coordinates computed for it, reported in every estimate);
    a plain ``estimate()`` takes one without too (its adjustment computes them) and parses
    nothing else."""

    name = "networks"
    reml_information = False

    def __init__(self, spec: dict[str, Any] | NetworkInput, options: TestOptions | None = None,
                 *,
                 approximate: dict[str, list[float]] | None = None) -> None:
        self.spec = network_input(spec)
        self.options = options
        self.approximate = approximate
        self.gauge: tuple[str, ...] | None = None
        self.misclosures: dict[int, np.ndarray] = {}
        self._evaluated: tuple[NetworkResult, np.ndarray, sp.csr_matrix, np.ndarray] | None = \
            None
        self._component_model: str | None = None

    # parsed on first use: a plain estimate needs none of it (``adjust_network`` parses)
    @cached_property
    def model(self) -> NetworkModel:
        return parse(self.spec)

    @cached_property
    def _stochastic(self) -> tuple[Groups, ObservationCovariance]:
        groups, cov, _ = stochastic_model(self.model)
        return groups, cov

    @property
    def groups(self) -> Groups:                 # type: ignore[override]
        return self._stochastic[0]

    @property
    def cov(self) -> ObservationCovariance:     # type: ignore[override]
        return self._stochastic[1]

    @cached_property
    def members(self) -> list[np.ndarray] | None:
        """With correlated entries the observations of every group (else None: group g =
        observation g)."""
        return observation_groups(self.model) if self.model.correlated else None

    @cached_property
    def incidence(self) -> sp.csr_matrix:
        return incidence(self.model)

    @cached_property
    def count(self) -> np.ndarray:
        return np.asarray(self.incidence.sum(axis=0)).ravel()

    def _adjusted(self, spec: NetworkInput, variance_scale: np.ndarray | None,
                  observation_ids: np.ndarray | None = None) -> NetworkResult:
        out = adjust_network(spec, self.options, variance_scale=variance_scale)
        if self.approximate is not None:
            out.approximate = self.approximate
        out.observation_ids = observation_ids
        return out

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
            out = self._adjusted(self.spec, variance_scale)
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
        out = self._adjusted(self.spec.subset(keep), None if variance_scale is None
                             else np.asarray(variance_scale, dtype=float)[keep], keep)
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

    def observation_misclosures(self) -> dict[int, np.ndarray]:
        """The misclosures ``predict`` kept, per request observation (a correlated entry's
        per member: scalars)."""
        if self.members is None:
            return dict(self.misclosures)
        return {int(k): w[i:i + 1] for g, w in self.misclosures.items()
                for i, k in enumerate(self.members[g])}

    # -- variance components -------------------------------------------------------------
    def stated_residuals(self, result: NetworkResult) -> np.ndarray:
        """v in internal units (angles in radians): the units of ``cov``."""
        m = self.model
        return np.asarray(result.residual, dtype=float) * np.where(m.row_angular, m.unit, 1.0)

    def variance_component_groups(self, model: str, components, path: tuple):
        """Components over observations (request ids; None: one per observation type) →
        ``per_group`` components over the problem's groups (a correlated entry's observations
        in one component)."""
        names, owner, kind = _owners(self.model, components)
        self._component_model = kind
        if self.members is None:
            gowner = owner
        else:
            gowner = np.array([owner[int(ids[0])] for ids in self.members])
            for ids in self.members:
                if np.any(owner[ids] != owner[int(ids[0])]):
                    raise InvalidInput(f"correlated observations {ids.tolist()} belong to "
                                       "different components: a correlated group shares one "
                                       "component", path=(*VC_PATH, "components")
                                       if kind == "per_group" else ("correlated",))
        return "per_group", {n: np.flatnonzero(gowner == j).tolist()
                             for j, n in enumerate(names)}

    def reported_components(self, vc: VarianceComponentsResult) -> VarianceComponentsResult:
        """The report in observations: ``model`` per_type (the default components) or
        per_group, each component's observations, the factor of every observation."""
        if self._component_model is not None:
            vc.model = self._component_model
        if self.members is not None:
            per_obs = np.empty(self.model.n_obs)
            for g, ids in enumerate(self.members):
                per_obs[ids] = vc.group_factors[g]
            vc.group_factors = per_obs
            for comp in vc.components:
                comp.groups = self.observations_of_groups(comp.groups).tolist()
        return vc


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

"""Data snooping and variance components of a network as engine calls (Förstner's lecture
notes, ch. 6 and 8): the shared strategies (``engine.robust.snoop``,
``engine.variance_components.estimate_variance_components``) on a ``NetworkProblem``
(``engine.network.problem``), as ``snoop_linear`` is ``snoop`` on a ``LinearProblem``. The HTTP
route takes the same road through ``app.estimation.run``."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..result import TestOptions
from ..robust import SnoopingResult, snoop
from ..variance_components import VarianceComponentsResult, estimate_variance_components
from .inputs import NetworkInput
from .problem import VC_PATH, NetworkProblem
from .result import NetworkResult

__all__ = ["NetworkProblem", "NetworkSnooping", "network_variance_components", "snoop_network"]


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


def snoop_network(spec: dict[str, Any] | NetworkInput, options: TestOptions | None = None, *,
                  max_removals: int | None = None) -> NetworkSnooping:
    """Iterated data snooping of a network (Baarda; Förstner ch. 6; ``engine.robust.snoop``):
    remove the rejected observation with the smallest p-value, re-adjust, re-test, until none
    is rejected or ``max_removals`` (default: a quarter of the observations, at most 10)."""
    problem = NetworkProblem(spec, options)
    s = snoop(problem, max_removals=max_removals)
    return NetworkSnooping(snooping=s, misclosures=problem.observation_misclosures(),
                           kept_observations=None if problem.members is None else
                           problem.observations_of_groups(s.kept_groups))


def network_variance_components(spec: dict[str, Any] | NetworkInput,
                                options: TestOptions | None = None, *,
                                components: Mapping[str, Sequence[int]] | None = None,
                                method: str = "multiplicative", max_iterations: int = 100,
                                tolerance: float = 1e-6) -> VarianceComponentsResult:
    """Variance components of a network (Förstner ch. 8, the iteration (8.3)): one per
    observation type (``components`` None) or per named set of observation indices (every
    observation in exactly one); ``engine.variance_components`` on a ``NetworkProblem``. The
    report's ``result`` is the NetworkResult adjusted with the estimated components
    (``group_factors``: the factor of every observation's covariance)."""
    return estimate_variance_components(NetworkProblem(spec, options), "per_group",
                                        components=components, method=method,
                                        max_iterations=max_iterations, tolerance=tolerance,
                                        path=VC_PATH)

"""Design mode for geodetic networks: the precision and reliability of a planned network
(approximate coordinates, planned observations without values) before it is measured.

The planned observations are computed at the approximate coordinates (orientation unknowns
0: a direction is planned as the azimuth), so the network is linearised at the plan; the
adjustment of these noise-free observations (``adjust_network``: dense or sparse solver, the
datum of free networks) then gives the theoretical covariances (σ0² = 1), redundancy numbers,
MDBs and sensitivity factors — they depend on the geometry and the stochastic model only."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..diagnostics import summarize
from ..result import TestOptions, VarianceFactor
from .adjust import adjust_network
from .inputs import NetworkInput
from .observation_types import ANGULAR
from .parser import parse
from .request_input import network_input
from .result import NetworkResult

NO_TEST_REASON = ("design mode: there are no observations, so no variance factor can be "
                  "estimated or tested (covariances are theoretical, σ0² = 1)")


@dataclass
class NetworkDesign:
    """The adjustment of the planned (noise-free) observations and the verdict on the
    geometry: ``verdict`` ok | weak | undetermined (no redundancy), with ``messages``."""

    result: NetworkResult
    redundancy: int
    verdict: str
    messages: list[str]


def planned_observations(spec: Any) -> NetworkInput:
    """The typed request ``spec`` (``network_input``, observation values optional) with the
    observation values of the approximate coordinates (any given values are ignored): f(X0)
    with the orientations 0, angles in angle_unit (directions in [0, a turn)), coordinates
    absolute."""
    inp = network_input(spec, planned=True)
    model = parse(inp)
    x = model.start()
    x[model.n_point_params:] = 0.0
    f, _ = model.evaluate(x, jacobian=False)
    unit = model.unit
    planned = []
    for o in inp.observations:
        rows = model.obs_rows[o.observation][:, None] + np.arange(o.value.shape[1])
        v = f[rows]
        if o.type == "coordinates":
            v = v + np.tile(model.origin, o.value.shape[1] // model.dim)
        elif o.type in ANGULAR:
            v = (np.mod(v, 2 * np.pi) if o.type in ("direction", "azimuth") else v) / unit
        planned.append(replace(o, value=v))
    return replace(inp, observations=tuple(planned))


def design_network(spec: Any, options: TestOptions | None = None) -> NetworkDesign:
    """Design of the network ``spec`` (the request of POST /v1/adjust/network, typed or as
    ``network_input`` reads it, observation values optional and ignored): ``adjust_network``
    of the planned observations; the verdict judges the geometry only (redundancy numbers
    ≥ 0.1, sensitivity ≤ 10; Förstner's lecture notes, ch. 6),
    as ``engine.design.design_from_factor``. Empirical quantities are meaningless here (σ̂0 of
    exact data is rounding) and are dropped by the caller."""
    result = adjust_network(planned_observations(spec), options)
    R = int(result.variance_factor.redundancy)
    vf = VarianceFactor(estimate=1.0 if R > 0 else None, redundancy=R, omega=float(R),
                        test=None, reason=NO_TEST_REASON)
    s = summarize(result.diagnostics, vf, False)
    verdict = "undetermined" if R <= 0 else ("weak" if s.verdict == "weak" else "ok")
    messages = list(s.messages) if verdict != "ok" else [
        "every observation is controlled: redundancy numbers and sensitivity factors are "
        "acceptable"]
    return NetworkDesign(result=result, redundancy=R, verdict=verdict, messages=messages)

"""One way from a request's options to an estimate: every estimation endpoint builds an
``engine.problem.Problem`` and hands it here with its options; this picks the strategy
(plain estimate, data snooping, …) and serialises the answer with the endpoint's
``document`` (``serialize.estimation`` or the catalog's ``response``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from engine.problem import Problem
from engine.result import EstimationResult
from engine.robust import snoop
from schemas.common import TestOptions

from . import serialize

Document = Callable[[EstimationResult], dict[str, Any]]


def run(problem: Problem, spec: TestOptions | None,
        document: Document = serialize.estimation) -> dict[str, Any]:
    """Estimate ``problem`` as ``spec`` (the request's ``options``) asks."""
    if spec is not None and getattr(spec, "outliers", "none") == "snooping":
        s = snoop(problem, max_removals=spec.max_removals)
        return serialize.snooping(s, document(s.result))
    return document(problem.estimate())

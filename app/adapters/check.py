"""The problem of a ``/v1/check/monte-carlo`` request: its inner request built exactly as its
own endpoint builds it (``linear``, ``expression`` or ``catalog``)."""

from __future__ import annotations

from engine.errors import InvalidInput
from engine.problem import Problem
from schemas.check import MonteCarloRequest
from schemas.common import STRATEGIES

from .expression import expression_problem
from .linear import linear_problem
from .points import points_problem

INNER = ("linear", "expression", "catalog")
"""The fields of a Monte Carlo request that hold its problem (exactly one is given)."""


def inner_name(req: MonteCarloRequest) -> str:
    """Which of ``INNER`` the request gives."""
    return next(k for k in INNER if getattr(req, k) is not None)


def monte_carlo_problem(req: MonteCarloRequest) -> Problem:
    """The request's problem, as its endpoint builds it; strategies (snooping, …) refused:
    the check simulates the plain estimate."""
    name = inner_name(req)
    sub = getattr(req, name)
    options = sub.options
    for option in STRATEGIES:
        if getattr(options, option, None) not in (None, "none", False):
            raise InvalidInput(f"the Monte Carlo check simulates the plain estimate; remove "
                               f"options.{option}", path=(name, "options", option))
    if name == "linear":
        return linear_problem(sub)
    if name == "expression":
        return expression_problem(sub)
    return points_problem(sub.model, sub)

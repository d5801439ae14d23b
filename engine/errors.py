"""Errors the engine raises. Each carries a stable machine-readable ``code``, a ``detail``
a person can act on, and where it applies the ``path`` of the offending input (a tuple of
keys/indices, e.g. ``("covariance", "blocks", 3)``). The web layer turns them into
RFC 9457 problem documents and maps each ``code`` to its HTTP status (``app.problems``);
the engine knows nothing about HTTP."""

from __future__ import annotations

from typing import Any

Path = tuple[str | int, ...]


class EngineError(Exception):
    """Base class: an input the engine cannot turn into an estimate."""

    code = "engine_error"

    def __init__(self, detail: str, path: Path = (), **extra: Any) -> None:
        super().__init__(detail)
        self.detail = detail
        self.path = tuple(path)
        self.extra = extra


class InvalidInput(EngineError):
    """Shapes, lengths or values that do not make a problem (mismatched sizes, NaN, ...)."""

    code = "invalid_input"


class InvalidCovariance(EngineError):
    """A covariance that is not symmetric positive (semi-)definite where it must be."""

    code = "invalid_covariance"


class RankDeficient(EngineError):
    """Parameters (or combinations of them) that the observations cannot determine.

    ``extra["null_space"]`` lists the undeterminable directions, each as a mapping
    parameter name -> coefficient."""

    code = "rank_deficient"


class DisconnectedNetwork(RankDeficient):
    """A network in parts that no observation connects, which one adjustment cannot give a
    datum each; ``components`` (extra) lists the parts' point names."""

    code = "disconnected_network"


class SingularConstraints(EngineError):
    """The covariance of the constraints (Bᵀ Σ B in the Gauss–Helmert model) is singular."""

    code = "singular_constraint_covariance"


class NotConverged(EngineError):
    """An iteration that did not reach its convergence criterion. ``extra["history"]`` has
    the iterations; no estimate is returned."""

    code = "not_converged"


class NotEnoughObservations(EngineError):
    """Fewer observations (constraints) than parameters."""

    code = "not_enough_observations"


class ExpressionError(EngineError):
    """A model expression that is not allowed or cannot be parsed. ``extra["token"]`` names
    the offending token where one can be named."""

    code = "invalid_expression"


class NonFiniteResult(EngineError):
    """The model produced NaN or infinite values at the given parameters."""

    code = "non_finite_model"


class ComputeLimitExceeded(EngineError):
    """The problem exceeds a configured size or time limit."""

    code = "limit_exceeded"


class DegenerateConfiguration(EngineError):
    """Data whose geometry cannot determine the model (collinear points for a circle, fewer
    distinct points than the minimum, ...). ``detail`` names the degeneracy."""

    code = "degenerate_configuration"

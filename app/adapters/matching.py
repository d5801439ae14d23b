"""Matching requests → engine arguments (``/v1/match/lsm``, ``/v1/match/points``)."""

from __future__ import annotations


def sigma_pair(value) -> tuple[float | None, float | None]:
    """``sigma_n`` of a matching request (one σ, or [σ1, σ2] with nulls to estimate) as the
    engine's pair."""
    if value is None:
        return None, None
    if isinstance(value, list):
        return tuple(None if v is None else float(v) for v in value)
    return float(value), float(value)

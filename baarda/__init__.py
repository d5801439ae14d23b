"""baarda's command line (``baarda``, baarda.cli) and Python client (baarda.client).

``Client`` and ``BaardaError`` are imported on first use, so that the command line starts
without loading the client's pydantic models."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .client import BaardaError, Client

__all__ = ["BaardaError", "Client"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from . import client
        return getattr(client, name)
    raise AttributeError(f"module 'baarda' has no attribute {name!r}")

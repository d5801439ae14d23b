"""baarda's command line (``baarda``, baarda.cli) and Python client (baarda.client)."""

from .client import BaardaError, Client

__all__ = ["BaardaError", "Client"]

"""Service limits, read once from the environment (``BAARDA_*``) and kept on ``app.state``."""

from __future__ import annotations

import os
from dataclasses import dataclass

from fastapi import Request

DEFAULT_MAX_BODY_BYTES = 20 * 1024 * 1024
DEFAULT_MAX_SECONDS = 60.0
DEFAULT_MAX_MONTE_CARLO_SAMPLES = 2000


def _env_number(name: str, default: float, kind: type) -> float:
    raw = os.environ.get(name)
    if raw is None or raw.strip() == "":
        return default
    try:
        value = kind(raw)
    except ValueError:
        raise ValueError(f"environment variable {name} must be a {kind.__name__}, "
                         f"got {raw!r}") from None
    if value <= 0:
        raise ValueError(f"environment variable {name} must be positive, got {raw!r}")
    return value


@dataclass(frozen=True)
class Settings:
    """``max_body_bytes``: largest accepted request body (413 beyond it);
    ``max_seconds``: wall-clock limit of one computation (503 beyond it);
    ``max_monte_carlo_samples``: largest K of ``/v1/check/monte-carlo`` (413 beyond it)."""

    max_body_bytes: int = DEFAULT_MAX_BODY_BYTES
    max_seconds: float = DEFAULT_MAX_SECONDS
    max_monte_carlo_samples: int = DEFAULT_MAX_MONTE_CARLO_SAMPLES

    @classmethod
    def from_env(cls) -> Settings:
        return cls(
            max_body_bytes=int(_env_number("BAARDA_MAX_BODY_BYTES", DEFAULT_MAX_BODY_BYTES, int)),
            max_seconds=float(_env_number("BAARDA_MAX_SECONDS", DEFAULT_MAX_SECONDS, float)),
            max_monte_carlo_samples=int(_env_number("BAARDA_MAX_MONTE_CARLO_SAMPLES",
                                                    DEFAULT_MAX_MONTE_CARLO_SAMPLES, int)),
        )


def get_settings(request: Request) -> Settings:
    """Dependency: the settings of the running app (override in tests if needed)."""
    return request.app.state.settings

"""Service limits, read once from the environment (``BAARDA_*``) and kept on ``app.state``."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from fastapi import Request

DEFAULT_MAX_BODY_BYTES = 20 * 1024 * 1024
DEFAULT_MAX_SECONDS = 60.0
DEFAULT_MAX_MONTE_CARLO_SAMPLES = 2000
DEFAULT_MAX_OBSERVATIONS = 1_000_000
DEFAULT_MAX_PARAMETERS = 1000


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


def _env_list(name: str) -> tuple[str, ...]:
    """A comma-separated environment variable as a tuple of its non-empty items."""
    return tuple(item.strip() for item in os.environ.get(name, "").split(",") if item.strip())


def _env_api_keys() -> tuple[str, ...]:
    """``BAARDA_API_KEYS`` (comma-separated) plus the lines of the file ``BAARDA_API_KEYS_FILE``
    (one key a line; blank lines and ``#`` comments ignored)."""
    keys = list(_env_list("BAARDA_API_KEYS"))
    path = os.environ.get("BAARDA_API_KEYS_FILE", "").strip()
    if path:
        with open(path, encoding="utf-8") as handle:
            keys += [line.strip() for line in handle
                     if line.strip() and not line.lstrip().startswith("#")]
    return tuple(keys)


@dataclass(frozen=True)
class Settings:
    """``max_body_bytes``: largest accepted request body (413 beyond it);
    ``max_seconds``: wall-clock limit of one computation (503 beyond it);
    ``max_monte_carlo_samples``: largest K of ``/v1/check/monte-carlo`` (413 beyond it);
    ``max_observations`` / ``max_parameters``: largest problem estimated (413 beyond it);
    ``api_keys``: accepted ``X-API-Key`` values (empty: no authentication, see app/security.py);
    ``cors_origins``: origins allowed by CORS (empty: no CORS headers; ``*``: any origin)."""

    max_body_bytes: int = DEFAULT_MAX_BODY_BYTES
    max_seconds: float = DEFAULT_MAX_SECONDS
    max_monte_carlo_samples: int = DEFAULT_MAX_MONTE_CARLO_SAMPLES
    max_observations: int = DEFAULT_MAX_OBSERVATIONS
    max_parameters: int = DEFAULT_MAX_PARAMETERS
    api_keys: tuple[str, ...] = field(default=(), repr=False)      # secrets: not in repr
    cors_origins: tuple[str, ...] = ()

    @classmethod
    def from_env(cls) -> Settings:
        return cls(
            max_body_bytes=int(_env_number("BAARDA_MAX_BODY_BYTES", DEFAULT_MAX_BODY_BYTES, int)),
            max_seconds=float(_env_number("BAARDA_MAX_SECONDS", DEFAULT_MAX_SECONDS, float)),
            max_monte_carlo_samples=int(_env_number("BAARDA_MAX_MONTE_CARLO_SAMPLES",
                                                    DEFAULT_MAX_MONTE_CARLO_SAMPLES, int)),
            max_observations=int(_env_number("BAARDA_MAX_OBSERVATIONS",
                                             DEFAULT_MAX_OBSERVATIONS, int)),
            max_parameters=int(_env_number("BAARDA_MAX_PARAMETERS", DEFAULT_MAX_PARAMETERS, int)),
            api_keys=_env_api_keys(),
            cors_origins=_env_list("BAARDA_CORS_ORIGINS"),
        )


def get_settings(request: Request) -> Settings:
    """Dependency: the settings of the running app (override in tests if needed)."""
    return request.app.state.settings

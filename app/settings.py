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
DEFAULT_MAX_BATCH_ITEMS = 1000
DEFAULT_MAX_BATCH_SECONDS = 120.0
DEFAULT_WORKER_MEMORY_MB = 4096
DEFAULT_WORKER_MAX_TASKS = 1000
DEFAULT_WORKER_RECYCLE_MB = 1536
DEFAULT_MAX_GROUP_DIMENSION = 1000
DEFAULT_MAX_PREDICTED_COST = 2e10
DEFAULT_BLAS_THREADS = 1


def serving_processes() -> int:
    """uvicorn's worker processes (``--workers``, default ``WEB_CONCURRENCY``: ``make run
    WORKERS=n`` sets it), each of which serves with a pool of its own."""
    try:
        return max(1, int(os.environ.get("WEB_CONCURRENCY", "1")))
    except ValueError:
        return 1


def default_pool_size() -> int:
    """Computation workers of one serving process: the cores shared among the serving
    processes (one computation per core in all), at least one."""
    return max(1, (os.cpu_count() or 1) // serving_processes())
BATCH_EXECUTORS = ("process", "inline", "dask")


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


def _env_count(name: str) -> int | None:
    """A count ≥ 0 from the environment (None when unset)."""
    raw = os.environ.get(name, "").strip()
    if not raw:
        return None
    try:
        value = int(raw)
    except ValueError:
        raise ValueError(f"environment variable {name} must be an int, got {raw!r}") from None
    if value < 0:
        raise ValueError(f"environment variable {name} must be ≥ 0, got {raw!r}")
    return value


def _env_workers() -> int | None:
    """``BAARDA_WORKERS`` (``BAARDA_BATCH_WORKERS``, its former name, where it is unset)."""
    value = _env_count("BAARDA_WORKERS")
    return _env_count("BAARDA_BATCH_WORKERS") if value is None else value


def _env_batch_executor() -> dict[str, str | None]:
    """``BAARDA_DASK_SCHEDULER`` (the operator's cluster, e.g. ``tcp://10.0.0.5:8786``) and
    ``BAARDA_BATCH_EXECUTOR`` (default: ``dask`` when a scheduler is given, else ``process``)."""
    scheduler = os.environ.get("BAARDA_DASK_SCHEDULER", "").strip() or None
    kind = os.environ.get("BAARDA_BATCH_EXECUTOR", "").strip().lower()
    return {"batch_executor": kind or ("dask" if scheduler else "process"),
            "dask_scheduler": scheduler}


@dataclass(frozen=True)
class Settings:
    """``max_body_bytes``: largest accepted request body (413 beyond it);
    ``max_seconds``: wall-clock limit of one computation (503 beyond it);
    ``max_monte_carlo_samples``: largest K of ``/v1/check/monte-carlo`` (413 beyond it);
    ``max_observations`` / ``max_parameters``: largest problem estimated (413 beyond it);
    ``api_keys``: accepted ``X-API-Key`` values (empty: no authentication, see app/security.py);
    ``cors_origins``: origins allowed by CORS (empty: no CORS headers; ``*``: any origin);
    ``max_batch_items`` / ``max_batch_seconds``: largest ``/v1/batch`` (422 beyond it) and its
    overall deadline (unfinished items answer 503); ``batch_executor``: what runs batch items
    (``process``: local process pool, ``inline``: the serving process, ``dask``: the Dask
    cluster at ``dask_scheduler``).

    Workers (app/workers.py): ``workers`` supervised worker processes run every computation
    of the served app and the ``process`` batches (None: the cores shared among uvicorn's
    serving processes, ``default_pool_size``; 0: none, everything runs in the serving
    process as in tests); ``blas_threads``: BLAS threads of every worker and of the serving
    process (``BAARDA_BLAS_THREADS``, default 1: one computation per core; more BLAS threads
    would compete for the cores); ``queue_size``: computations that may wait for a worker
    (None: four per worker; beyond it 503 with Retry-After); ``worker_memory_mb``:
    address-space limit of a worker (a computation beyond it answers 413
    ``memory_limit_exceeded``); ``worker_max_tasks`` / ``worker_recycle_mb``: a worker is
    replaced after that many tasks or when its resident memory has grown above that;
    ``max_group_dimension`` / ``max_predicted_cost``: largest observation group and largest
    predicted cost (Σ d_i³ + N·U² + U³ floating-point operations) estimated (413 beyond).
    See docs/performance.md and docs/batches.md."""

    max_body_bytes: int = DEFAULT_MAX_BODY_BYTES
    max_seconds: float = DEFAULT_MAX_SECONDS
    max_monte_carlo_samples: int = DEFAULT_MAX_MONTE_CARLO_SAMPLES
    max_observations: int = DEFAULT_MAX_OBSERVATIONS
    max_parameters: int = DEFAULT_MAX_PARAMETERS
    api_keys: tuple[str, ...] = field(default=(), repr=False)      # secrets: not in repr
    cors_origins: tuple[str, ...] = ()
    max_batch_items: int = DEFAULT_MAX_BATCH_ITEMS
    max_batch_seconds: float = DEFAULT_MAX_BATCH_SECONDS
    batch_executor: str = "process"
    workers: int | None = None
    dask_scheduler: str | None = None
    queue_size: int | None = None
    worker_memory_mb: int = DEFAULT_WORKER_MEMORY_MB
    worker_max_tasks: int = DEFAULT_WORKER_MAX_TASKS
    worker_recycle_mb: int = DEFAULT_WORKER_RECYCLE_MB
    max_group_dimension: int = DEFAULT_MAX_GROUP_DIMENSION
    max_predicted_cost: float = DEFAULT_MAX_PREDICTED_COST
    blas_threads: int = DEFAULT_BLAS_THREADS

    def __post_init__(self) -> None:
        if self.batch_executor not in BATCH_EXECUTORS:
            raise ValueError(f"batch_executor (BAARDA_BATCH_EXECUTOR) must be one of "
                             f"{', '.join(BATCH_EXECUTORS)}, got {self.batch_executor!r}")
        if self.batch_executor == "dask" and not self.dask_scheduler:
            raise ValueError("batch_executor 'dask' needs the scheduler address "
                             "(BAARDA_DASK_SCHEDULER=tcp://host:port)")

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
            max_batch_items=int(_env_number("BAARDA_MAX_BATCH_ITEMS", DEFAULT_MAX_BATCH_ITEMS,
                                            int)),
            max_batch_seconds=float(_env_number("BAARDA_MAX_BATCH_SECONDS",
                                                DEFAULT_MAX_BATCH_SECONDS, float)),
            workers=_env_workers(),
            blas_threads=int(_env_number("BAARDA_BLAS_THREADS", DEFAULT_BLAS_THREADS, int)),
            queue_size=_env_count("BAARDA_QUEUE_SIZE"),
            worker_memory_mb=int(_env_number("BAARDA_WORKER_MEMORY_MB",
                                             DEFAULT_WORKER_MEMORY_MB, int)),
            worker_max_tasks=int(_env_number("BAARDA_WORKER_MAX_TASKS",
                                             DEFAULT_WORKER_MAX_TASKS, int)),
            worker_recycle_mb=int(_env_number("BAARDA_WORKER_RECYCLE_MB",
                                              DEFAULT_WORKER_RECYCLE_MB, int)),
            max_group_dimension=int(_env_number("BAARDA_MAX_GROUP_DIMENSION",
                                                DEFAULT_MAX_GROUP_DIMENSION, int)),
            max_predicted_cost=float(_env_number("BAARDA_MAX_PREDICTED_COST",
                                                 DEFAULT_MAX_PREDICTED_COST, float)),
            **_env_batch_executor(),
        )


async def get_settings(request: Request) -> Settings:
    """Dependency: the settings of the running app (override in tests if needed); async, so
    that FastAPI calls it on the event loop, not through its thread pool (a thread hop per
    request)."""
    return request.app.state.settings

"""Limits: request body size (a pure ASGI middleware), problem size (observations and
parameters, checked before estimating) and compute time (worker thread with a wall-clock limit
and a cooperative deadline that ends the abandoned computation, engine/deadline.py)."""

from __future__ import annotations

import logging
from collections.abc import Callable
from contextvars import ContextVar
from typing import TypeVar

import anyio
import numpy as np
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from engine.deadline import DeadlineExceeded, deadline_after
from engine.errors import ComputeLimitExceeded, EngineError
from engine.executors import in_worker, retire_after_this_call

from .problems import ProblemError, problem
from .settings import Settings

logger = logging.getLogger("baarda")
T = TypeVar("T")
WORKER_GRACE = 1.0
"""Seconds the cooperative deadline in a worker process comes after ``max_seconds``: the
supervisor stops the worker at ``max_seconds`` itself (app/workers.py); the cooperative one is
the backstop of batch items, which run under the batch deadline."""
_settings: ContextVar[Settings | None] = ContextVar("baarda_settings", default=None)
_fast: ContextVar[bool] = ContextVar("baarda_fast_path", default=False)
inline: ContextVar[bool] = ContextVar("baarda_inline", default=False)
"""Set by app/workers.py for a fast-path request that is the only request in flight: it is
computed on the event loop itself (no thread hop; nothing else waits for the loop)."""
FAST_PATH_MAX_COST = 1e7
"""Largest predicted cost (``predicted_cost``, operations: milliseconds) computed on the fast
path in the serving process; above it the request goes to a worker."""
FAST_PATH_SECONDS = 0.5
"""Cooperative deadline of the fast path; past it the request goes to a worker."""


class NeedsWorker(Exception):
    """A request on the fast path (app/workers.py) that is not small after all: its
    predicted cost or its time passed the fast path's bounds; a worker computes it."""


class BodyTooLarge(HTTPException):
    """Raised from ``receive`` when the streamed body passes the limit. FastAPI re-raises
    HTTPExceptions met while reading the body, so the 413 handler answers."""

    def __init__(self, limit: int) -> None:
        super().__init__(413, f"the request body exceeds the limit of {limit} bytes "
                              "(BAARDA_MAX_BODY_BYTES)")
        self.extra = {"limit_bytes": limit}


class BodySizeLimitMiddleware:
    """Rejects request bodies above ``settings().max_body_bytes`` with 413: at once when the
    Content-Length says so, otherwise as soon as the streamed bytes pass the limit."""

    def __init__(self, app: ASGIApp, settings: Callable[[], Settings]) -> None:
        self.app = app
        self.settings = settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.settings().max_body_bytes
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
                if declared > limit:
                    await self._reject(scope, receive, send, limit)
                    return
        received = 0
        started = False

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge(limit)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLarge:
            if started:
                raise
            await self._reject(scope, receive, send, limit)

    @staticmethod
    async def _reject(scope: Scope, receive: Receive, send: Send, limit: int) -> None:
        from starlette.requests import Request

        response = problem(Request(scope), 413, "request_too_large", BodyTooLarge(limit).detail,
                           limit_bytes=limit)
        await response(scope, receive, send)


def memory_exhausted(settings: Settings) -> ProblemError:
    """413 ``memory_limit_exceeded``: the computation needed more memory than a worker may
    use; the worker retires after answering (a fresh one replaces it)."""
    retire_after_this_call()
    if in_worker():
        limit = settings.worker_memory_mb
        return ProblemError(413, "memory_limit_exceeded",
                            f"the computation needs more memory than a worker may use "
                            f"({limit} MB, BAARDA_WORKER_MEMORY_MB); reduce the problem size",
                            limit_bytes=limit << 20)
    return ProblemError(413, "memory_limit_exceeded",
                        "the computation needs more memory than the server can give it; "
                        "reduce the problem size")


async def run_limited(fn: Callable[[], T], settings: Settings, *, fast: bool = False) -> T:
    """Run ``fn`` (engine work) in a worker thread with the wall-clock limit
    ``settings.max_seconds``. EngineErrors pass through; a MemoryError is a 413
    ``memory_limit_exceeded``; anything else is logged and becomes a 500 ``internal_error``
    (no internals in the response). In a worker process (app/workers.py) the thread is never
    abandoned: the cooperative deadline ends iterative work, and the supervisor kills the
    worker whose single long step outlasts the limit. ``fast``: the fast path of the serving
    process (``FAST_PATH_*``), computed on the event loop itself when it is the only request
    in flight (``inline``: no thread hop; its cost is predicted tiny before anything costly,
    and the cooperative deadline bounds it), else in a thread, so that the loop keeps serving
    the others; ``NeedsWorker`` when the request is not small after all."""
    if fast and inline.get() and not in_worker():
        try:
            return _limited(fn, settings, fast=True)()
        except (EngineError, ProblemError, NeedsWorker):
            raise
        except DeadlineExceeded:
            raise NeedsWorker from None
        except MemoryError:
            raise memory_exhausted(settings) from None
        except Exception as exc:
            raise _internal(exc) from None
    if in_worker():
        try:                # one request at a time: the worker's own loop thread computes
            return _limited(fn, settings, WORKER_GRACE)()
        except (EngineError, ProblemError):
            raise
        except DeadlineExceeded:
            raise _timeout(settings) from None
        except MemoryError:
            raise memory_exhausted(settings) from None
        except Exception as exc:
            raise _internal(exc) from None
    seconds = min(settings.max_seconds, FAST_PATH_SECONDS) if fast else settings.max_seconds
    try:
        with anyio.move_on_after(seconds):
            # abandon_on_cancel: on timeout we stop waiting and answer 503 at once. Python
            # cannot kill a thread, so the computation runs on in the background until it
            # finishes and its result is discarded. An abandoned thread no longer holds its
            # thread-pool token. The deadline (checked in the engine's iteration loops) ends
            # that abandoned computation at its next iteration, so it does not keep a core
            # busy; a single long step (one factorisation) still runs to its end.
            return await anyio.to_thread.run_sync(_limited(fn, settings, fast=fast),
                                                  abandon_on_cancel=True)
    except (EngineError, ProblemError, NeedsWorker):
        raise
    except DeadlineExceeded:
        pass                    # the deadline passed just before the wait was cancelled
    except MemoryError:
        raise memory_exhausted(settings) from None
    except Exception as exc:
        raise _internal(exc) from None
    if fast:
        raise NeedsWorker
    raise _timeout(settings)


def _internal(exc: Exception) -> ProblemError:
    logger.error("engine failure", exc_info=(type(exc), exc, exc.__traceback__))
    return ProblemError(500, "internal_error",
                        "an unexpected error occurred in the computation; it has been "
                        "logged. Please report it with the request that caused it")


def _timeout(settings: Settings) -> ProblemError:
    return ProblemError(503, "compute_timeout",
                        f"the computation did not finish within {settings.max_seconds:g} s "
                        "(BAARDA_MAX_SECONDS); reduce the problem size or the number of "
                        "iterations", limit_seconds=settings.max_seconds)


def _limited(fn: Callable[[], T], settings: Settings, grace: float = 0.0, *,
             fast: bool = False) -> Callable[[], T]:
    """``fn`` run under the deadline ``settings.max_seconds`` (+ ``grace``; the fast path's
    on it), with ``settings`` visible to ``check_problem_size`` (in the worker thread)."""
    seconds = min(settings.max_seconds, FAST_PATH_SECONDS) if fast else \
        settings.max_seconds + grace

    def call() -> T:
        token, fast_token = _settings.set(settings), _fast.set(fast)
        try:
            with deadline_after(seconds):
                return fn()
        finally:
            _settings.reset(token)
            _fast.reset(fast_token)
    return call


def _n_parameters(problem: object) -> int:
    design = getattr(problem, "A", None)
    if design is not None:
        return int(design.shape[1])
    start = getattr(problem, "start", None)
    if start is not None:
        return len(start)
    return len(getattr(getattr(problem, "model", None), "parameter_names", ()))


def check_problem_size(problem: object) -> None:
    """413 ``limit_exceeded`` when ``problem`` (an engine Problem) has more observations than
    ``max_observations`` or more parameters than ``max_parameters`` (BAARDA_MAX_OBSERVATIONS,
    BAARDA_MAX_PARAMETERS) of the settings of the running request (defaults outside one), a
    group larger than ``max_group_dimension`` or a predicted cost above
    ``max_predicted_cost`` (``predicted_cost``), before any of it is computed."""
    settings = _settings.get() or Settings()
    cov = getattr(problem, "cov", None)
    n_obs = int(cov.n_obs) if cov is not None else 0
    if n_obs > settings.max_observations:
        raise ComputeLimitExceeded(
            f"the problem has {n_obs} observations; at most {settings.max_observations} are "
            "accepted (BAARDA_MAX_OBSERVATIONS)", limit=settings.max_observations)
    n_params = _n_parameters(problem)
    if n_params > settings.max_parameters:
        raise ComputeLimitExceeded(
            f"the problem has {n_params} parameters; at most {settings.max_parameters} are "
            "accepted (BAARDA_MAX_PARAMETERS)", limit=settings.max_parameters)
    groups = getattr(problem, "groups", None)
    dims = (np.ones(0) if groups is None else np.asarray(groups.dimension, dtype=float))
    if dims.size and dims.max() > settings.max_group_dimension:
        i = int(np.argmax(dims))
        raise ComputeLimitExceeded(
            f"observation group {i} has dimension {int(dims[i])}; groups of at most "
            f"{settings.max_group_dimension} observations are accepted "
            "(BAARDA_MAX_GROUP_DIMENSION): its dense O(d³) steps (the group's covariance, "
            "redundancy and test) would take too long; split it into smaller groups",
            limit=settings.max_group_dimension, group=i, dimension=int(dims[i]))
    cost = predicted_cost(dims, n_obs, n_params)
    if _fast.get() and cost["total"] > FAST_PATH_MAX_COST:
        raise NeedsWorker
    if cost["total"] > settings.max_predicted_cost:
        raise ComputeLimitExceeded(
            f"the predicted cost of the estimation is {cost['total']:.3g} floating-point "
            f"operations (Σ d_i³ = {cost['groups']:.3g} for the groups' dense steps, "
            f"N·U² = {cost['diagnostics']:.3g} for the diagnostics with N = {n_obs} "
            f"observations and U = {n_params} parameters, U³ = {cost['normal']:.3g}); at most "
            f"{settings.max_predicted_cost:.3g} are accepted (BAARDA_MAX_PREDICTED_COST)",
            limit=settings.max_predicted_cost, predicted_cost=cost)


def predicted_cost(dims: np.ndarray, n_obs: int, n_params: int) -> dict[str, float]:
    """Operation counts of the dense steps of an estimation: Σ d_i³ (per group of dimension
    d_i: its covariance factor, R_ii and its eigenvalues), N·U² (the diagonal blocks of
    A N⁻¹ Aᵀ, the diagnostics) and U³ (the normal equations)."""
    groups = float(np.sum(dims ** 3))
    diagnostics = float(n_obs) * float(n_params) ** 2
    normal = float(n_params) ** 3
    return {"groups": groups, "diagnostics": diagnostics, "normal": normal,
            "total": groups + diagnostics + normal}

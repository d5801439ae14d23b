"""Supervised computation workers: every computation of the served app runs in a worker
process that the server can stop (engine/executors.py, ``LocalProcessExecutor``).

- The app's lifespan starts ``settings.workers`` workers (``start``) and stops them
  (``stop``); ``workers=0``, or an app used without its lifespan (tests with TestClient), runs
  everything in the serving process as before (threads under the cooperative deadline).
- ``WorkerMiddleware`` forwards every POST to a computing endpoint (all POST routes but
  ``/v1/batch``, which sends its items to the same workers) as raw bytes: the worker decodes,
  validates, computes and serialises it with the same app (``serve``, through
  ``app.inprocess.LocalTransport``) and its answer goes back unchanged. The serving process
  never decodes a large body nor runs engine code, so its event loop stays free (``/v1/health``
  answers while workers compute).
- At ``max_seconds`` the request answers 503 ``compute_timeout`` and its worker is killed and
  replaced (a single LAPACK call cannot be interrupted otherwise); a worker above its memory
  cap answers 413 ``memory_limit_exceeded`` and is replaced; a worker lost mid-request
  answers 503 ``worker_lost``; every worker busy and ``queue_size`` requests waiting: 503
  ``overloaded`` with ``Retry-After`` at once (admission control).
"""

from __future__ import annotations

import logging
from dataclasses import replace
from functools import partial
from typing import Any
from urllib.parse import quote

import anyio
from fastapi import FastAPI
from starlette.requests import Request
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from engine.executors import LocalProcessExecutor, PoolBusy, WorkerLost

from .limits import inline
from .problems import problem
from .settings import Settings, default_pool_size
from .strict_json import replayed
from .worker_env import limit_blas

logger = logging.getLogger("baarda")

BATCH_PATH = "/v1/batch"
FORWARDED_HEADERS = frozenset({b"content-type", b"accept", b"content-encoding"})
"""Request headers a worker sees (the API key and CORS are the serving process's)."""
_OWN_HEADERS = frozenset({"content-length", "x-content-type-options", "referrer-policy",
                          "x-frame-options", "server", "date"})
"""Response headers of the worker's app that the serving process sets itself."""


def worker_settings(settings: Settings) -> Settings:
    """The settings of the app inside a worker: no keys, no CORS (the serving process checks
    them), no workers of its own, batches inline."""
    return replace(settings, api_keys=(), cors_origins=(), workers=0, batch_executor="inline")


# -- worker side --------------------------------------------------------------------------------
def warm(settings: Settings) -> None:
    """Worker initializer: the app of ``settings`` built (unless the fork server built it
    already, app/worker_app.py) and one request served, so the first real request pays no
    import or start-up; with the warm-up on, the fast paths' examples too (every route's
    state built, app/warmup.py) and the heap frozen."""
    from . import warmup
    from .batch import transport

    limit_blas(settings.blas_threads)
    served = transport(settings)
    served.post(b"/v1/health", b"", [], b"", "GET")   # the loop of ``serve``
    if warmup.enabled():
        warmup.serve_examples_sync(served)
        warmup.freeze_heap()


def serve(path: str, query: bytes, body: bytes, headers: list[tuple[bytes, bytes]],
          settings: Settings) -> tuple[int, list[tuple[str, str]], bytes]:
    """Worker function: ``body`` POSTed to ``path`` (percent-encoded) of the app of
    ``settings`` in this process; the status, headers and body of its answer."""
    from .batch import transport

    return transport(settings).post(path.encode("latin-1"), query, headers, body)


# -- service side -------------------------------------------------------------------------------
def new_pool(settings: Settings) -> LocalProcessExecutor:
    """The supervised pool of ``settings`` (not started)."""
    workers = default_pool_size() if settings.workers is None else settings.workers
    return LocalProcessExecutor(
        workers, preload=["app.worker_env", "app.main", "app.worker_app"],
        queue_size=settings.queue_size, memory_bytes=settings.worker_memory_mb << 20,
        max_calls=settings.worker_max_tasks, recycle_bytes=settings.worker_recycle_mb << 20,
        blas_threads=settings.blas_threads,
        initializer=warm, initargs=(worker_settings(settings),))


def pool_of(app: FastAPI) -> LocalProcessExecutor:
    """The app's pool, created at first use (started by ``call``/``map`` or ``start``)."""
    pool = getattr(app.state, "pool", None)
    if pool is None:
        pool = app.state.pool = new_pool(app.state.settings)
    return pool


def serving(app: FastAPI) -> LocalProcessExecutor | None:
    """The app's pool when the lifespan started it (requests are forwarded), else None."""
    return getattr(app.state, "pool", None) if getattr(app.state, "serving", False) else None


def start(app: FastAPI) -> None:
    """Lifespan start: the BLAS threads of ``settings.blas_threads`` in the serving process
    (it computes the fast path, or everything without workers), then the workers of
    ``settings.workers`` (none when it is 0)."""
    limit_blas(app.state.settings.blas_threads)
    if app.state.settings.workers == 0:
        return
    pool_of(app).start()
    app.state.serving = True


def stop(app: FastAPI) -> None:
    """Lifespan end (also on SIGTERM): every worker stopped; no orphans."""
    app.state.serving = False
    pool = getattr(app.state, "pool", None)
    app.state.pool = None
    if pool is not None:
        pool.close()


def _forwarded_routes(app: FastAPI) -> list[Any]:
    from .report.negotiation import api_routes

    return [r.path_regex for r in api_routes(app.routes)
            if "POST" in r.methods and r.path != BATCH_PATH]


FAST_PATHS = frozenset({"/v1/adjust/linear", "/v1/fit/circle2d", "/v1/fit/ellipse2d",
                        "/v1/fit/line2d", "/v1/fit/plane3d", "/v1/fit/sphere3d",
                        "/v1/fit/transform2d"})
"""Endpoints whose every computation goes through ``app.estimation.run``, so that
``check_problem_size`` predicts its cost before anything costly: a small request there may
take the fast path in the serving process (app/limits.py, ``FAST_PATH_*``)."""
FAST_PATH_MAX_BYTES = 32 * 1024
"""Largest body of the fast path (decoded and validated on the event loop: microseconds)."""
FAST_PATH_CONCURRENCY = 2
"""Fast-path computations at a time; more small requests go to the workers (each one holds
the serving process's GIL for milliseconds, which the event loop would otherwise queue for)."""


def fast_path(scope: Scope) -> bool:
    """Whether the middleware let this request through for the fast path."""
    return bool(scope.get("baarda.fast_path"))


class WorkerMiddleware:
    """Forwards the POSTs to computing endpoints of ``fastapi_app`` to its workers (when they
    serve), with admission control and the hard deadline ``max_seconds``. A small request to
    one of ``FAST_PATHS`` goes through the serving process instead (``fast_path``): its cost,
    predicted before computing, must be tiny and its time short, else it is sent to a worker
    after all (``NeedsWorker``, app/limits.py)."""

    def __init__(self, app: ASGIApp, fastapi_app: FastAPI) -> None:
        self.app = app
        self.fastapi_app = fastapi_app
        self._routes: list[Any] | None = None
        self._fast_running = 0
        self._in_flight = 0

    def _forwards(self, path: str) -> bool:
        if self._routes is None:
            self._routes = _forwarded_routes(self.fastapi_app)
        return any(r.match(path) for r in self._routes)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        pool = serving(self.fastapi_app) if scope["type"] == "http" else None
        if pool is None or scope["method"] != "POST" or not self._forwards(scope["path"]):
            await self.app(scope, receive, send)
            return
        self._in_flight += 1
        try:
            await self._computing(scope, receive, send)
        finally:
            self._in_flight -= 1

    async def _computing(self, scope: Scope, receive: Receive, send: Send) -> None:
        body = await _read_body(receive)
        if body is None:
            return                                       # the client went away
        if (scope["path"] in FAST_PATHS and len(body) <= FAST_PATH_MAX_BYTES
                and self._fast_running < FAST_PATH_CONCURRENCY):
            scope["baarda.fast_path"] = True
            self._fast_running += 1
            token = inline.set(self._in_flight == 1)     # alone: computed on the loop
            try:
                await self.app(scope, replayed(body, receive), send)
            finally:
                inline.reset(token)
                self._fast_running -= 1
            return
        response = await computed(scope, body, self.fastapi_app)
        await response(scope, receive, send)


async def computed(scope: Scope, body: bytes, app: FastAPI) -> Response:
    """The answer of a worker of ``app`` to the POST of ``body`` (``scope``: its path, query
    and headers), or the problem document of the pool: 503 ``overloaded`` (admission),
    ``compute_timeout`` (killed at the deadline), ``worker_lost``."""
    pool = pool_of(app)
    settings: Settings = app.state.settings
    headers = [(k, v) for k, v in scope.get("headers", ()) if k in FORWARDED_HEADERS]
    # the path as it came (percent-encoded), so that any path the server took reaches the
    # worker's app unchanged
    raw_path = scope.get("raw_path") or quote(scope["path"]).encode("ascii")
    call = partial(pool.call, serve, (raw_path.decode("latin-1"),
                                      scope.get("query_string", b""), body, headers,
                                      worker_settings(settings)),
                   settings.max_seconds, admit=True)
    request = Request(scope)
    try:
        outcome = await anyio.to_thread.run_sync(call)
    except PoolBusy as busy:
        return problem(request, 503, "overloaded",
                       f"all {pool.workers} workers are busy and {pool.queue_size} requests "
                       f"are waiting (BAARDA_WORKERS, BAARDA_QUEUE_SIZE); retry after "
                       f"{busy.retry_after:g} s",
                       headers={"Retry-After": f"{busy.retry_after:g}"},
                       retry_after_seconds=busy.retry_after)
    if not outcome.finished:
        return problem(request, 503, "compute_timeout",
                       f"the computation did not finish within {settings.max_seconds:g} s "
                       "(BAARDA_MAX_SECONDS) and was stopped; reduce the problem size or the "
                       "number of iterations", limit_seconds=settings.max_seconds)
    if isinstance(outcome.error, WorkerLost):
        logger.error("worker lost on %s: %s", scope["path"], outcome.error)
        return problem(request, 503, "worker_lost",
                       "the worker process running this computation ended abruptly (it was "
                       "killed or ran out of memory); it has been replaced. Retry, or reduce "
                       "the problem size", headers={"Retry-After": "1"})
    if outcome.error is not None:
        err = outcome.error
        logger.error("worker failure on %s", scope["path"],
                     exc_info=(type(err), err, err.__traceback__))
        return problem(request, 500, "internal_error",
                       "an unexpected error occurred while handling the request; it has been "
                       "logged. Please report it with the request that caused it")
    status, answer_headers, content = outcome.value
    response = Response(content, status_code=status)
    for key, value in answer_headers:
        if key.lower() not in _OWN_HEADERS and key.lower() != "content-type":
            response.headers.append(key, value)
        elif key.lower() == "content-type":
            response.headers["content-type"] = value
    return response


async def _read_body(receive: Receive) -> bytes | None:
    chunks: list[bytes] = []
    while True:
        message: Message = await receive()
        if message["type"] == "http.disconnect":
            return None
        chunks.append(message.get("body", b""))
        if not message.get("more_body", False):
            return b"".join(chunks)

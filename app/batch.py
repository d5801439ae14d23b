"""Batches (``POST /v1/batch``): every item runs exactly as it would run alone.

Worker side: ``run_item(path, body, settings, deadline)`` posts the item's JSON body to its
endpoint of this app, served in the worker's own process through an ASGI transport (as the
client's local mode does): validation, limits (``max_seconds`` per item), errors and
serialisation are the endpoint's own code. The worker builds the app once per settings and
keeps it, with one private event loop thread.

Service side: ``check_items`` rejects a batch of the wrong shape (422: unknown path, nested
batch, the HTML report, too many items); ``run_batch`` sends the items to the executor of the
settings (engine/executors.py: inline, the app's own supervised workers of app/workers.py,
the same pool as its single requests, which wait for at most one running chunk, or the
operator's Dask cluster, created at first use and reused) under the batch deadline
``max_batch_seconds`` and answers per item. The pool and Dask get the items in chunks (about
four per worker; one task each, the items of a chunk run one after the other, each under its
own limit, the batch deadline checked before each); an item a chunk did not finish by the
deadline answers 503 (on the pool, a chunk still running then is stopped with its worker).
Executors are never chosen by a request: a request naming an address to connect to would let
anyone make the server open connections inside its network (SSRF).
"""

from __future__ import annotations

import atexit
import json
import logging
import re
import threading
import time
from collections.abc import Iterator, Sequence
from typing import Any

import httpx
import orjson
from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse
from fastapi.routing import APIRoute

from engine.executors import (
    DaskExecutor,
    Executor,
    InlineExecutor,
    Outcome,
)
from schemas.batch import BatchItem

from . import workers
from .inprocess import LocalTransport
from .problems import ProblemError, problem
from .report.negotiation import api_routes
from .settings import Settings

logger = logging.getLogger("baarda")

BATCH_PATH = "/v1/batch"
NOT_BATCHABLE = frozenset({BATCH_PATH, "/v1/report"})
"""POST endpoints an item may not name: the batch itself and the HTML report."""
_PLAIN_PATH = re.compile(r"(/[A-Za-z0-9_\-]+)+")    # whole path (fullmatch: no newline)
_BASE_URL = "http://baarda.batch"
DASK_CONNECT_TIMEOUT = 10.0
"""Seconds to reach the Dask scheduler before a batch answers 503 ``executor_unavailable``."""


# -- shape of a batch ---------------------------------------------------------------------------
def batchable_routes(app: FastAPI) -> Iterator[APIRoute]:
    """The POST routes of ``app`` that take and answer JSON, except ``NOT_BATCHABLE``."""
    for route in api_routes(app.routes):
        if ("POST" in route.methods and route.body_field is not None
                and route.path not in NOT_BATCHABLE
                and not (isinstance(route.response_class, type)
                         and issubclass(route.response_class, HTMLResponse))):
            yield route


def _shape_error(loc: tuple[str | int, ...], kind: str, msg: str) -> dict[str, Any]:
    return {"loc": ("body", *loc), "type": kind, "msg": msg}


def check_items(items: Sequence[BatchItem], app: FastAPI, settings: Settings) -> None:
    """422 ``validation_error`` listing every item whose path is not a batchable endpoint of
    ``app`` (``unknown_path``, ``not_batchable``) and a batch of more than
    ``max_batch_items`` (``too_many_items``)."""
    if len(items) > settings.max_batch_items:
        raise RequestValidationError([_shape_error(
            ("items",), "too_many_items",
            f"the batch has {len(items)} items; at most {settings.max_batch_items} are "
            "accepted (BAARDA_MAX_BATCH_ITEMS)")])
    routes = [r.path_regex for r in batchable_routes(app)]
    errors = []
    for i, item in enumerate(items):
        loc = ("items", i, "path")
        if item.path in NOT_BATCHABLE:
            errors.append(_shape_error(loc, "not_batchable",
                                       f"{item.path} cannot be an item of a batch (a batch "
                                       "holds requests of the JSON estimation, design, check "
                                       "and propagation endpoints)"))
        elif not _PLAIN_PATH.fullmatch(item.path) or not any(r.match(item.path)
                                                              for r in routes):
            errors.append(_shape_error(loc, "unknown_path",
                                       f"{item.path!r} is not a JSON POST endpoint of this "
                                       "service (see /docs); paths have no query string"))
    if errors:
        raise RequestValidationError(errors)


# -- worker side --------------------------------------------------------------------------------
_served: dict[Settings, LocalTransport] = {}
_served_lock = threading.Lock()


def transport(settings: Settings) -> LocalTransport:
    """The app of ``settings`` in this process, built at first use and kept (one private
    event loop thread each)."""
    with _served_lock:
        if settings not in _served:
            from .main import create_app
            _served[settings] = LocalTransport(create_app(settings), thread_name="baarda-batch")
        return _served[settings]


def run_item(path: str, body: bytes, settings: Settings | None = None,
             deadline: float | None = None) -> tuple[int, bytes]:
    """Worker function: ``body`` (JSON bytes) posted to ``path`` of the app with ``settings``
    (default: from the environment) in this process; the HTTP status and the JSON answer.
    ``deadline`` (epoch seconds): the batch deadline; an item starting after it is not run
    (503 ``compute_timeout``)."""
    settings = settings or Settings.from_env()
    if deadline is not None and time.time() >= deadline:
        return 503, orjson.dumps(not_finished(path, settings))
    response = transport(settings).handle_request(httpx.Request(
        "POST", _BASE_URL + path, content=body,
        headers={"content-type": "application/json", "accept": "application/json"}))
    return response.status_code, response.content


# -- service side -------------------------------------------------------------------------------
def _problem_document(path: str, status: int, code: str, detail: str,
                      **extra: Any) -> dict[str, Any]:
    doc = orjson.loads(problem(None, status, code, detail, **extra).body)
    doc["instance"] = path
    return doc


def not_finished(path: str, settings: Settings) -> dict[str, Any]:
    """The 503 ``compute_timeout`` of an item the batch deadline left unfinished."""
    return _problem_document(
        path, 503, "compute_timeout",
        f"the batch did not finish within {settings.max_batch_seconds:g} s "
        "(BAARDA_MAX_BATCH_SECONDS) and this item was not finished; send it again, alone or "
        "in a smaller batch", limit_seconds=settings.max_batch_seconds)


_INLINE = InlineExecutor()
_executors: dict[tuple[str, Any], Executor] = {}
_executors_lock = threading.Lock()


def _key(settings: Settings) -> tuple[str, Any]:
    return "dask", settings.dask_scheduler


def executor_for(settings: Settings, n_items: int, app: FastAPI | None = None) -> Executor:
    """The executor of ``settings``: ``process``, the app's own workers (app/workers.py: the
    pool that serves its single requests, no second one; also a single item of any
    executor); inline for a single item when the app serves without workers (tests); Dask
    created at first use and reused. A Dask scheduler that cannot be reached: 503
    ``executor_unavailable``."""
    if settings.batch_executor == "inline":
        return _INLINE
    pool = workers.serving(app) if app is not None else None
    if n_items <= 1:
        return pool or _INLINE
    if settings.batch_executor == "process":
        return _INLINE if app is None else workers.pool_of(app)
    key = _key(settings)
    with _executors_lock:
        if key not in _executors:
            try:
                _executors[key] = DaskExecutor(str(settings.dask_scheduler),
                                               connect_timeout=DASK_CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as exc:
                logger.error("cannot reach the Dask scheduler %s: %s",
                             settings.dask_scheduler, exc)
                raise ProblemError(503, "executor_unavailable",
                                   "the Dask cluster that runs batches "
                                   "(BAARDA_DASK_SCHEDULER) cannot be reached; try "
                                   "again later") from None
        return _executors[key]


def _discard(executor: Executor) -> None:
    with _executors_lock:
        for key, known in list(_executors.items()):
            if known is executor:
                del _executors[key]
    try:
        executor.close()
    except Exception:               # a lost cluster may not close cleanly
        logger.warning("closing a failed batch executor", exc_info=True)


@atexit.register
def close_executors(settings: Settings | None = None) -> None:
    """Close the Dask client of ``settings``, or every one opened by this process (at exit);
    the next batch opens a new one. (The process pool is the app's: ``workers.stop``.)"""
    with _executors_lock:
        keys = list(_executors) if settings is None else [_key(settings)]
        executors = [_executors.pop(k) for k in keys if k in _executors]
    for executor in executors:
        executor.close()


def _answer(index: int, item: BatchItem, outcome: Outcome, settings: Settings
            ) -> dict[str, Any]:
    status, doc = 500, None
    if not outcome.finished:
        status, doc = 503, not_finished(item.path, settings)
    elif outcome.error is None:
        status, content = outcome.value
        if content[:1] == b"{" and content.rstrip()[-1:] == b"}":
            doc = orjson.Fragment(content)    # the item's own JSON, spliced in as it is
        else:
            logger.error("batch item %d (%s) answered %d without JSON", index, item.path,
                         status)
            status, doc = 500, None
    else:
        err = outcome.error
        logger.error("batch item %d (%s) failed in its worker", index, item.path,
                     exc_info=(type(err), err, err.__traceback__))
    if doc is None:
        doc = _problem_document(item.path, 500, "internal_error",
                                "an unexpected error occurred in the worker that ran this "
                                "item; it has been logged. Please report it with the request "
                                "that caused it")
    ok = status == 200
    return {"id": item.id, "index": index, "path": item.path, "status": status, "ok": ok,
            "result": doc if ok else None, "error": None if ok else doc}


def run_batch(items: Sequence[BatchItem], settings: Settings,
              app: FastAPI | None = None) -> dict[str, Any]:
    """Run the (checked) items on the executor of ``settings`` (the workers of ``app``)
    under the batch deadline; the batch answer document (the items' answers as
    ``orjson.Fragment``: never decoded here). Blocking: call it from a thread."""
    start = time.perf_counter()
    executor = executor_for(settings, len(items), app)
    # the items are authenticated with the batch: the workers get no keys (nor CORS)
    worker = workers.worker_settings(settings)
    deadline = time.time() + settings.max_batch_seconds
    calls = [(item.path, json.dumps(item.body, separators=(",", ":")).encode(), worker,
              deadline) for item in items]
    try:
        outcomes = executor.map(run_item, calls, timeout=settings.max_batch_seconds)
    except Exception as exc:        # the executor failed as a whole (a lost cluster)
        logger.error("batch executor %s failed", executor.name,
                     exc_info=(type(exc), exc, exc.__traceback__))
        if isinstance(executor, DaskExecutor):
            _discard(executor)
        raise ProblemError(503, "executor_unavailable",
                           f"the {executor.name} executor that runs batches failed; try "
                           "again later") from None
    answers = [_answer(i, item, outcome, settings)
               for i, (item, outcome) in enumerate(zip(items, outcomes, strict=True))]
    n_ok = sum(a["ok"] for a in answers)
    return {"items": answers, "count": len(answers), "ok": n_ok, "failed": len(answers) - n_ok,
            "elapsed_seconds": time.perf_counter() - start, "executor": executor.name}

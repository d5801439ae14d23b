"""Executors for batches of independent computations: one small interface over three engines,
the calling thread (``InlineExecutor``), a local process pool (``LocalProcessExecutor``) and a
Dask distributed cluster (``DaskExecutor``).

``executor.map(fn, calls, timeout)`` runs ``fn(*args)`` for every tuple ``args`` of ``calls``
and gives one ``Outcome`` per call, in input order: the value, or the exception ``fn`` raised,
or, for a call not finished ``timeout`` seconds after ``map`` began, ``finished=False``. Work
not finished by then is cancelled where the engine can: queued calls are dropped; a running
call cannot be interrupted from outside (neither a pool worker nor a Dask task) and runs on to
its own end, so ``fn`` should bound its own time.

The process pool and Dask send the calls in chunks (``chunk_size``; by default about
``CHUNKS_PER_WORKER`` chunks per worker, at least one call each): one task per chunk instead of
one per call, so the per-task cost of the engine (pickling, scheduling, a round trip) is paid a
few times per worker, not once per call. In the worker a chunk runs its calls one after the
other, each call's exception kept as that call's outcome (a failing call never fails its
chunk), and checks the deadline before each call: calls of a chunk not started by the deadline
are not finished, and a chunk started past it runs none. A chunk still running at the deadline
is abandoned whole (its calls are not finished, also those it had finished), so smaller chunks
(``chunk_size=1``: one task per call) give a finer answer at the deadline.

For the process pool and Dask, ``fn`` must be an importable module-level callable (it is sent
by reference) and arguments and results picklable; the workers import ``fn``'s module once and
keep it. No web imports here: the service's worker function lives in app/batch.py.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import pickle
import threading
import time
import traceback
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

CHUNKS_PER_WORKER = 4
"""Default number of chunks per worker: several, so that a slow chunk does not leave the other
workers idle at the end of a batch; few, so that the per-task cost stays small."""


@dataclass(frozen=True)
class Outcome:
    """The outcome of one call: ``value`` (finished without error), ``error`` (the exception
    the call raised, or the executor's when the worker was lost) or ``finished=False`` (not
    finished before the deadline)."""

    value: Any = None
    error: BaseException | None = None
    finished: bool = True

    @property
    def ok(self) -> bool:
        return self.finished and self.error is None


class Executor(ABC):
    """Runs independent calls of a function; ``name`` says which engine it is."""

    name: ClassVar[str]

    @property
    @abstractmethod
    def workers(self) -> int:
        """How many calls run at the same time."""

    @abstractmethod
    def map(self, fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]],
            timeout: float | None = None, *, chunk_size: int | None = None) -> list[Outcome]:
        """``fn(*args)`` for every ``args`` in ``calls``; one Outcome each, in input order.
        ``chunk_size``: calls per task for the engines that send tasks to workers (default:
        about ``CHUNKS_PER_WORKER`` chunks per worker)."""

    def close(self) -> None:  # noqa: B027 (nothing to release by default)
        """Release the workers (the executor may not be used afterwards)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _deadline(timeout: float | None) -> float | None:
    return None if timeout is None else time.monotonic() + max(0.0, timeout)


def _remaining(deadline: float | None) -> float | None:
    return None if deadline is None else max(0.0, deadline - time.monotonic())


def chunk_bounds(n: int, workers: int, chunk_size: int | None = None) -> list[tuple[int, int]]:
    """``(start, stop)`` of consecutive chunks covering ``range(n)``: of ``chunk_size`` calls
    (the last one shorter), or by default ``min(n, CHUNKS_PER_WORKER · workers)`` chunks whose
    sizes differ by at most one."""
    if n <= 0:
        return []
    if chunk_size is not None:
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be ≥ 1, got {chunk_size}")
        return [(i, min(n, i + chunk_size)) for i in range(0, n, chunk_size)]
    k = min(n, CHUNKS_PER_WORKER * max(1, workers))
    q, r = divmod(n, k)
    bounds, start = [], 0
    for j in range(k):
        stop = start + q + (j < r)
        bounds.append((start, stop))
        start = stop
    return bounds


class RemoteTraceback(Exception):
    """The traceback of an exception raised in a worker (set as its ``__cause__``)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


_NOT_FINISHED = 0
_VALUE = 1
_ERROR = 2


def run_chunk(fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]],
              deadline: float | None) -> list[tuple[int, Any, str | None]]:
    """Worker side of a chunk: ``fn(*args)`` for each call in turn, unless the deadline
    (``time.time()`` seconds) has passed before it starts; per call ``(kind, value or
    exception, formatted traceback)``. An exception is kept as its call's outcome."""
    out: list[tuple[int, Any, str | None]] = []
    for args in calls:
        if deadline is not None and time.time() >= deadline:
            out.append((_NOT_FINISHED, None, None))
            continue
        try:
            out.append((_VALUE, fn(*args), None))
        except Exception as exc:
            try:                # an exception that cannot travel back would fail the chunk
                pickle.dumps(exc)
            except Exception:
                exc = RuntimeError(f"{type(exc).__name__}: {exc}")
            out.append((_ERROR, exc, traceback.format_exc()))
    return out


def _unpack(results: Sequence[tuple[int, Any, str | None]]) -> list[Outcome]:
    out = []
    for kind, value, tb in results:
        if kind == _VALUE:
            out.append(Outcome(value=value))
        elif kind == _ERROR:
            if tb is not None and value.__cause__ is None:
                value.__cause__ = RemoteTraceback(tb)
            out.append(Outcome(error=value))
        else:
            out.append(Outcome(finished=False))
    return out


def _chunked(fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]], workers: int,
             chunk_size: int | None, timeout: float | None
             ) -> tuple[list[tuple[int, int]], list[tuple[Any, ...]]]:
    """The chunks of ``calls`` and, per chunk, the arguments of ``run_chunk`` (the deadline
    as wall-clock time, which the workers share with this process)."""
    wall_deadline = None if timeout is None else time.time() + max(0.0, timeout)
    bounds = chunk_bounds(len(calls), workers, chunk_size)
    return bounds, [(fn, list(calls[a:b]), wall_deadline) for a, b in bounds]


def _spread(bounds: Sequence[tuple[int, int]], chunk_outcomes: Sequence[Outcome]
            ) -> list[Outcome]:
    """Per call, from per chunk outcomes: a chunk's value is the list of its calls' results;
    a chunk not finished, or that failed as a whole (a lost worker), gives that outcome to
    each of its calls."""
    out: list[Outcome] = []
    for (a, b), chunk in zip(bounds, chunk_outcomes, strict=True):
        if chunk.ok:
            out.extend(_unpack(chunk.value))
        else:
            out.extend([chunk] * (b - a))
    return out


class InlineExecutor(Executor):
    """The calls one after the other in the calling thread. The deadline is checked before
    each call: calls not started by then are not finished; the running one runs to its end."""

    name = "inline"

    @property
    def workers(self) -> int:
        return 1

    def map(self, fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]],
            timeout: float | None = None, *, chunk_size: int | None = None) -> list[Outcome]:
        deadline = _deadline(timeout)
        out = []
        for args in calls:
            if deadline is not None and time.monotonic() >= deadline:
                out.append(Outcome(finished=False))
                continue
            try:
                out.append(Outcome(value=fn(*args)))
            except Exception as exc:
                out.append(Outcome(error=exc))
        return out


def _collect(futures: Sequence[cf.Future], timeout: float | None) -> list[Outcome]:
    """Wait for ``futures`` up to ``timeout``; cancel those not done (queued ones are
    dropped; running ones cannot be stopped)."""
    cf.wait(futures, timeout=timeout)
    out = []
    for future in futures:
        if not future.done():
            future.cancel()
            out.append(Outcome(finished=False))
        elif future.cancelled():
            out.append(Outcome(finished=False))
        elif future.exception() is not None:
            out.append(Outcome(error=future.exception()))
        else:
            out.append(Outcome(value=future.result()))
    return out


class LocalProcessExecutor(Executor):
    """A pool of worker processes on this machine (``concurrent.futures``), started with the
    ``spawn`` method (never ``fork``: forking a threaded server copies its locks in whatever
    state other threads left them). Workers start when first needed and are reused across
    calls of ``map``; a pool broken by a lost worker (killed, out of memory) is replaced at the
    next ``map``. ``workers``: pool size (default: the number of cores)."""

    name = "process"

    def __init__(self, workers: int | None = None, *, start_method: str = "spawn") -> None:
        if start_method == "fork":
            raise ValueError("the process pool never forks; use 'spawn' or 'forkserver'")
        self._workers = int(workers or os.cpu_count() or 1)
        if self._workers < 1:
            raise ValueError(f"workers must be ≥ 1, got {workers}")
        self._context = multiprocessing.get_context(start_method)
        self._pool: cf.ProcessPoolExecutor | None = None
        self._lock = threading.Lock()

    @property
    def workers(self) -> int:
        return self._workers

    def _current(self) -> cf.ProcessPoolExecutor:
        with self._lock:
            if self._pool is not None and getattr(self._pool, "_broken", False):
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None
            if self._pool is None:
                self._pool = cf.ProcessPoolExecutor(self._workers, mp_context=self._context)
            return self._pool

    def map(self, fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]],
            timeout: float | None = None, *, chunk_size: int | None = None) -> list[Outcome]:
        deadline = _deadline(timeout)
        bounds, chunks = _chunked(fn, calls, self._workers, chunk_size, timeout)
        try:
            futures = [self._current().submit(run_chunk, *args) for args in chunks]
        except cf.BrokenExecutor:                       # broken while submitting: once more
            futures = [self._current().submit(run_chunk, *args) for args in chunks]
        return _spread(bounds, _collect(futures, _remaining(deadline)))

    def close(self) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


class DaskExecutor(Executor):
    """The workers of a Dask distributed cluster (``distributed.Client(address)``): the
    scheduler at ``address`` (``tcp://host:port``) places the calls; Dask's own engine, not
    ours. The cluster's workers must be able to import ``fn`` (the same package installed).
    Not finished by the deadline: the calls are cancelled on the cluster (queued ones never
    run; a running one finishes and its result is dropped). ``connect_timeout``: seconds to
    reach the scheduler (OSError or TimeoutError beyond)."""

    name = "dask"

    def __init__(self, address: str, *, connect_timeout: float = 10.0) -> None:
        from distributed import Client

        self.address = address
        self._client = Client(address, timeout=connect_timeout, set_as_default=False)

    @property
    def workers(self) -> int:
        info = self._client.scheduler_info()
        return int(sum(w.get("nthreads", 1) for w in info.get("workers", {}).values())) or 1

    def map(self, fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]],
            timeout: float | None = None, *, chunk_size: int | None = None) -> list[Outcome]:
        if not calls:
            return []
        workers = self.workers if chunk_size is None else 1
        bounds, chunks = _chunked(fn, calls, workers, chunk_size, timeout)
        return _spread(bounds, self._map(chunks, timeout))

    def _map(self, chunks: Sequence[tuple[Any, ...]], timeout: float | None) -> list[Outcome]:
        """One task per chunk; the per chunk outcomes."""
        from distributed import wait

        futures = [self._client.submit(run_chunk, *args, pure=False) for args in chunks]
        try:
            with self._client.as_current():     # wait() uses the current client
                wait(futures, timeout=timeout)
        except TimeoutError:
            pass
        finished = [f for f in futures if f.status == "finished"]
        values = dict(zip((f.key for f in finished), self._client.gather(finished),
                          strict=True))
        unfinished = [f for f in futures if f.status not in ("finished", "error")]
        if unfinished:
            self._client.cancel(unfinished)
        out = []
        for f in futures:
            if f.key in values:
                out.append(Outcome(value=values[f.key]))
            elif f.status == "error":
                out.append(Outcome(error=f.exception()))
            else:
                out.append(Outcome(finished=False))
        return out

    def close(self) -> None:
        self._client.close()

"""Executors for batches of independent computations: one small interface over three engines,
the calling thread (``InlineExecutor``), a local process pool (``LocalProcessExecutor``) and a
Dask distributed cluster (``DaskExecutor``).

``executor.map(fn, calls, timeout)`` runs ``fn(*args)`` for every tuple ``args`` of ``calls``
and gives one ``Outcome`` per call, in input order: the value, or the exception ``fn`` raised,
or, for a call not finished ``timeout`` seconds after ``map`` began, ``finished=False``. Work
not finished by then is cancelled where the engine can: queued calls are dropped; a running
call cannot be interrupted from outside (neither a pool worker nor a Dask task) and runs on to
its own end, so ``fn`` should bound its own time.

For the process pool and Dask, ``fn`` must be an importable module-level callable (it is sent
by reference) and arguments and results picklable; the workers import ``fn``'s module once and
keep it. No web imports here: the service's worker function lives in app/batch.py.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar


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
            timeout: float | None = None) -> list[Outcome]:
        """``fn(*args)`` for every ``args`` in ``calls``; one Outcome each, in input order."""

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


class InlineExecutor(Executor):
    """The calls one after the other in the calling thread. The deadline is checked before
    each call: calls not started by then are not finished; the running one runs to its end."""

    name = "inline"

    @property
    def workers(self) -> int:
        return 1

    def map(self, fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]],
            timeout: float | None = None) -> list[Outcome]:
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
            timeout: float | None = None) -> list[Outcome]:
        deadline = _deadline(timeout)
        try:
            futures = [self._current().submit(fn, *args) for args in calls]
        except cf.BrokenExecutor:                       # broken while submitting: once more
            futures = [self._current().submit(fn, *args) for args in calls]
        return _collect(futures, _remaining(deadline))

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
            timeout: float | None = None) -> list[Outcome]:
        from distributed import wait

        if not calls:
            return []
        futures = self._client.map(fn, *zip(*calls, strict=True), pure=False)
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

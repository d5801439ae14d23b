"""Executors for batches of independent computations: one small interface over three engines,
the calling thread (``InlineExecutor``), a local process pool (``LocalProcessExecutor``) and a
Dask distributed cluster (``DaskExecutor``).

``executor.map(fn, calls, timeout)`` runs ``fn(*args)`` for every tuple ``args`` of ``calls``
and gives one ``Outcome`` per call, in input order: the value, or the exception ``fn`` raised,
or, for a call not finished ``timeout`` seconds after ``map`` began, ``finished=False``. Work
not finished by then is cancelled where the engine can: queued calls are dropped; a running
call cannot be interrupted from outside (neither a pool worker nor a Dask task) and runs on to
its own end (Dask) or is killed with its worker, which is replaced (the process pool).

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

import contextlib
import heapq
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


class PoolBusy(Exception):
    """Admission control: every worker is busy and the queue of waiting calls is full.
    ``retry_after``: seconds after which a new call is likely to be admitted."""

    def __init__(self, retry_after: float) -> None:
        super().__init__(f"all workers are busy and the queue is full; retry after "
                         f"{retry_after:g} s")
        self.retry_after = retry_after


class WorkerLost(Exception):
    """The worker process running the call terminated abruptly (killed by the operating
    system, out of memory, a crash); ``exitcode`` as ``multiprocessing`` reports it."""

    def __init__(self, exitcode: int | None) -> None:
        super().__init__(f"the worker process running the call terminated abruptly "
                         f"(exit code {exitcode})")
        self.exitcode = exitcode


_retire_requested = False


def retire_after_this_call() -> None:
    """Called in a worker (e.g. after a MemoryError): the worker exits once the running call
    has answered, and the pool starts a fresh one."""
    global _retire_requested
    _retire_requested = True


def in_worker() -> bool:
    """Whether this process is a worker of a ``LocalProcessExecutor``."""
    return _in_worker


_in_worker = False


def _resident_bytes() -> int:
    """Resident set size of this process (Linux ``/proc``; 0 where unknown)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as statm:
            return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def _die_with_parent() -> None:
    """Exit this process when its parent has gone (checked every second in a daemon thread):
    no orphans, even when the server is killed without a chance to close its pool. (Linux's
    PR_SET_PDEATHSIG would follow the parent *thread*, which may end before the server.)"""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="baarda-parent-watch").start()


def _worker_main(conn: Any, memory_bytes: int | None, max_calls: int | None,
                 recycle_bytes: int | None, blas_threads: int | None,
                 initializer: Callable[..., Any] | None, initargs: tuple[Any, ...]) -> None:
    """A worker: limits set, ``initializer`` run, then ``(fn, args)`` calls answered one at a
    time with ``(kind, value or exception, traceback, retiring)`` until ``None`` arrives, the
    parent goes away, or it retires (``max_calls`` answered, resident memory above
    ``recycle_bytes``, or ``retire_after_this_call()``)."""
    global _in_worker
    import signal

    _in_worker = True
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)       # Ctrl-C is the server's to handle
    if blas_threads is not None:
        for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ[name] = str(blas_threads)
    if memory_bytes is not None:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
    if initializer is not None:
        initializer(*initargs)
    conn.send(("ready", os.getpid()))
    calls = 0
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        fn, args = message
        try:
            reply: tuple[Any, ...] = (_VALUE, fn(*args), None)
        except MemoryError as exc:
            retire_after_this_call()
            reply = (_ERROR, exc, traceback.format_exc())
        except Exception as exc:
            reply = (_ERROR, exc, traceback.format_exc())
        calls += 1
        retiring = (_retire_requested or (max_calls is not None and calls >= max_calls)
                    or (recycle_bytes is not None and _resident_bytes() > recycle_bytes))
        try:
            conn.send((*reply, retiring))
        except Exception as exc:                       # an answer that cannot travel back
            conn.send((_ERROR, RuntimeError(f"{type(exc).__name__}: {exc}"),
                       traceback.format_exc(), retiring))
        if retiring:
            return


class _Worker:
    """The parent's handle of one worker process."""

    __slots__ = ("busy", "conn", "process", "ready")

    def __init__(self, process: Any, conn: Any) -> None:
        self.process = process
        self.conn = conn
        self.ready = False
        self.busy = False


class LocalProcessExecutor(Executor):
    """A supervised pool of worker processes on this machine, forked from a fork server
    (``forkserver``, single-threaded, which has imported ``preload`` once: a replacement
    worker is ready in milliseconds) or started with ``spawn``; never ``fork`` (forking a
    threaded server copies its locks in whatever state other threads left them).

    - ``call(fn, args, timeout)`` runs one call on an idle worker. A call still running at
      its ``timeout`` is not finished, and its worker is **killed** and replaced: a single long
      step (one LAPACK call) cannot be interrupted otherwise, so this is how its CPU and
      memory come back at once. A worker lost while running a call (killed from outside, a
      crash) answers ``WorkerLost``; it is replaced too.
    - ``memory_bytes``: address-space limit of each worker (``RLIMIT_AS``): an allocation
      beyond it raises ``MemoryError`` in the worker, which answers it and is replaced.
    - ``max_calls`` / ``recycle_bytes``: a worker retires after that many calls, or when its
      resident memory has grown above ``recycle_bytes``; a fresh one takes its place.
    - Admission: with ``admit=True`` a call that finds every worker busy and ``queue_size``
      admitted calls already waiting raises ``PoolBusy`` at once.
    - Priorities: waiting calls get the next idle worker by ``priority`` (0 first), then in
      arrival order; ``map`` (batches) runs its chunks at priority 1, so a single call waits
      for at most one running task, not for a whole batch.

    Workers start when first needed (or at ``start()``) and are reused; a supervisor thread
    takes the new ones into service once their ``initializer`` has run and replaces workers
    that die while idle. ``workers``: pool size (default: the number of cores)."""

    name = "process"
    RETIRE_GRACE = 5.0
    """Seconds a retiring or closing worker gets to exit before it is killed."""

    def __init__(self, workers: int | None = None, *, start_method: str = "forkserver",
                 preload: Sequence[str] = (), queue_size: int | None = None,
                 memory_bytes: int | None = None,
                 max_calls: int | None = None, recycle_bytes: int | None = None,
                 blas_threads: int | None = None,
                 initializer: Callable[..., Any] | None = None,
                 initargs: tuple[Any, ...] = ()) -> None:
        if start_method == "fork":
            raise ValueError("the process pool never forks; use 'spawn' or 'forkserver'")
        self._workers = int(workers or os.cpu_count() or 1)
        if self._workers < 1:
            raise ValueError(f"workers must be ≥ 1, got {workers}")
        self.queue_size = 4 * self._workers if queue_size is None else int(queue_size)
        self._context = multiprocessing.get_context(start_method)
        if start_method == "forkserver":
            # the fork server (a single-threaded process started once) imports these once;
            # every worker, replacements included, is forked from it ready to run
            self._context.set_forkserver_preload([*preload, "engine.executors"])
        self._options = (memory_bytes, max_calls, recycle_bytes, blas_threads, initializer,
                         tuple(initargs))
        self._cond = threading.Condition()
        self._all: list[_Worker] = []
        self._idle: list[_Worker] = []
        self._waiting: list[tuple[int, int]] = []
        self._admitted_waiting = 0
        self._seq = 0
        self._closed = False
        self._started = False
        self._supervisor: threading.Thread | None = None
        self._wake_r, self._wake_w = os.pipe()
        self._mean_seconds = 0.1
        self._init_failures = 0
        self.stats = {"started": 0, "killed": 0, "retired": 0, "lost": 0}
        """Workers started, killed at a deadline, retired (recycled) and lost (died)."""

    @property
    def workers(self) -> int:
        return self._workers

    def pids(self) -> list[int]:
        """Process ids of the workers in service or starting."""
        with self._cond:
            return [w.process.pid for w in self._all if w.process.pid is not None]

    # -- workers ------------------------------------------------------------------------------
    def start(self) -> None:
        """Start every worker and the supervisor (idempotent; ``call`` starts them too)."""
        with self._cond:
            self._start_locked()

    def _start_locked(self) -> None:
        if self._closed:
            raise RuntimeError("the process pool is closed")
        if self._started:
            return
        self._started = True
        for _ in range(self._workers):
            self._spawn_locked()
        self._supervisor = threading.Thread(target=self._supervise, daemon=True,
                                            name="baarda-pool-supervisor")
        self._supervisor.start()

    def _spawn_locked(self) -> None:
        parent, child = self._context.Pipe(duplex=True)
        process = self._context.Process(target=_worker_main, args=(child, *self._options),
                                        daemon=True, name="baarda-worker")
        process.start()
        child.close()
        self._all.append(_Worker(process, parent))
        self.stats["started"] += 1
        self._wake()

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def _remove_locked(self, worker: _Worker) -> None:
        if worker in self._all:
            self._all.remove(worker)
        if worker in self._idle:
            self._idle.remove(worker)
        worker.conn.close()

    def _replace(self, worker: _Worker, *, kill: bool, stat: str) -> None:
        """Take ``worker`` out of service (killed at once or given a grace to exit) and start
        a fresh one."""
        if kill:
            worker.process.kill()
        with self._cond:
            self._remove_locked(worker)
            self.stats[stat] += 1
            if not self._closed:
                self._spawn_locked()
        worker.process.join(0 if kill else self.RETIRE_GRACE)
        if worker.process.is_alive():
            worker.process.kill()
        worker.process.join(2.0)

    def _supervise(self) -> None:
        """Take started workers into service; replace workers that die while idle."""
        from multiprocessing.connection import wait

        while True:
            with self._cond:
                if self._closed:
                    return
                starting = {w.conn: w for w in self._all if not w.ready}
                idle = {w.process.sentinel: w for w in self._idle}
            ready = wait([*starting, *idle, self._wake_r], timeout=1.0)
            for obj in ready:
                if obj == self._wake_r:
                    os.read(self._wake_r, 4096)
                elif obj in starting:
                    self._take_into_service(starting[obj])
                elif obj in idle:
                    worker = idle[obj]
                    with self._cond:
                        died = worker in self._idle and not worker.process.is_alive()
                    if died:
                        self._replace(worker, kill=True, stat="lost")

    def _take_into_service(self, worker: _Worker) -> None:
        try:
            kind, _ = worker.conn.recv()
            ok = kind == "ready"
        except (EOFError, OSError):
            ok = False
        if ok:
            with self._cond:
                self._init_failures = 0
                worker.ready = True
                if worker in self._all:
                    self._idle.append(worker)
                self._cond.notify_all()
            return
        with self._cond:                # died while starting: back off if it keeps failing
            self._init_failures += 1
            failures = self._init_failures
        if failures > 3:
            time.sleep(min(10.0, 0.5 * failures))
        self._replace(worker, kill=True, stat="lost")

    # -- calls --------------------------------------------------------------------------------
    def _retry_after(self) -> float:
        waiting = self._admitted_waiting + len(self._all)
        return float(max(1, min(60, round(self._mean_seconds * waiting / self._workers + 0.5))))

    def _acquire(self, priority: int, deadline: float | None, admit: bool) -> _Worker | None:
        with self._cond:
            self._start_locked()
            if admit and not self._idle and self._admitted_waiting >= self.queue_size:
                raise PoolBusy(self._retry_after())
            self._seq += 1
            ticket = (priority, self._seq)
            heapq.heappush(self._waiting, ticket)
            self._admitted_waiting += admit
            try:
                while not (self._idle and self._waiting[0] == ticket):
                    remaining = _remaining(deadline)
                    if remaining == 0.0 or self._closed:
                        return None
                    self._cond.wait(remaining)
                worker = self._idle.pop(0)
                worker.busy = True
                return worker
            finally:
                self._waiting.remove(ticket)
                heapq.heapify(self._waiting)
                self._admitted_waiting -= admit
                self._cond.notify_all()

    def _release(self, worker: _Worker, seconds: float) -> None:
        with self._cond:
            self._mean_seconds += 0.2 * (seconds - self._mean_seconds)
            worker.busy = False
            if worker in self._all:
                self._idle.append(worker)
            self._cond.notify_all()
        self._wake()

    def call(self, fn: Callable[..., Any], args: tuple[Any, ...] = (),
             timeout: float | None = None, *, priority: int = 0,
             admit: bool = False) -> Outcome:
        """``fn(*args)`` on a worker; not finished (and the worker killed and replaced) when
        it has not answered ``timeout`` seconds after the call began (waiting included).
        ``admit``: raise ``PoolBusy`` instead of queueing beyond ``queue_size``."""
        deadline = _deadline(timeout)
        worker = self._acquire(priority, deadline, admit)
        if worker is None:
            return Outcome(finished=False)
        began = time.monotonic()
        try:
            worker.conn.send((fn, args))
        except (OSError, EOFError):
            self._replace(worker, kill=True, stat="lost")
            return Outcome(error=WorkerLost(worker.process.exitcode))
        except Exception as exc:                        # arguments that cannot be pickled
            self._release(worker, 0.0)
            return Outcome(error=exc)
        if not worker.conn.poll(_remaining(deadline)):
            self._replace(worker, kill=True, stat="killed")
            return Outcome(finished=False)
        try:
            kind, value, tb, retiring = worker.conn.recv()
        except (EOFError, OSError):
            worker.process.join(1.0)
            exitcode = worker.process.exitcode
            self._replace(worker, kill=True, stat="lost")
            return Outcome(error=WorkerLost(exitcode))
        except Exception as exc:                        # an answer that cannot be unpickled
            self._release(worker, time.monotonic() - began)
            return Outcome(error=exc)
        if retiring:
            self._replace(worker, kill=False, stat="retired")
        else:
            self._release(worker, time.monotonic() - began)
        return _unpack([(kind, value, tb)])[0]

    def map(self, fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]],
            timeout: float | None = None, *, chunk_size: int | None = None) -> list[Outcome]:
        """The calls in chunks (``run_chunk``) at priority 1, at most ``workers`` at a time;
        a chunk still running at ``timeout`` is not finished (its worker replaced)."""
        deadline = _deadline(timeout)
        bounds, chunks = _chunked(fn, calls, self._workers, chunk_size, timeout)
        outcomes: list[Outcome | None] = [None] * len(chunks)
        pending = iter(range(len(chunks)))
        lock = threading.Lock()

        def drive() -> None:
            while True:
                with lock:
                    j = next(pending, None)
                if j is None:
                    return
                outcomes[j] = self.call(run_chunk, chunks[j], _remaining(deadline),
                                        priority=1)

        threads = [threading.Thread(target=drive, daemon=True, name="baarda-map")
                   for _ in range(min(self._workers, len(chunks)))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        return _spread(bounds, [o if o is not None else Outcome(finished=False)
                                for o in outcomes])

    def close(self) -> None:
        """Stop every worker (running calls are killed after ``RETIRE_GRACE``)."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            workers, self._all, self._idle = list(self._all), [], []
            self._cond.notify_all()
        self._wake()
        for worker in workers:
            if not worker.busy:
                with contextlib.suppress(OSError, EOFError):
                    worker.conn.send(None)
        end = time.monotonic() + self.RETIRE_GRACE
        for worker in workers:
            worker.process.join(max(0.0, end - time.monotonic()) if not worker.busy else 0.0)
            if worker.process.is_alive():
                worker.process.kill()
                worker.process.join(2.0)
            worker.conn.close()
        if self._supervisor is not None:
            self._supervisor.join(2.0)
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)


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

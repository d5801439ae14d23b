"""engine/executors.py: the three executors give the same outcomes in input order (values,
the exceptions raised, unfinished calls past the deadline); the process pool never forks,
starts its workers once and reuses them, and survives a lost worker. The functions are the
standard library's (importable by every worker): their values are known exactly."""

from __future__ import annotations

import math
import operator
import os
import time

import pytest
from distributed import LocalCluster

from engine.executors import (
    CHUNKS_PER_WORKER,
    DaskExecutor,
    Executor,
    InlineExecutor,
    LocalProcessExecutor,
    Outcome,
    RemoteTraceback,
    chunk_bounds,
)

CALLS = [(1.0, 4.0), (3.0, 0.0), (10.0, 5.0), (-7.0, 2.0)]


@pytest.fixture(scope="module")
def pool() -> LocalProcessExecutor:
    with LocalProcessExecutor(2) as executor:
        yield executor


@pytest.fixture(scope="module")
def one_worker() -> LocalProcessExecutor:
    with LocalProcessExecutor(1) as executor:
        executor.map(time.sleep, [(0.0,)])                          # worker started
        yield executor


@pytest.fixture(scope="module")
def dask() -> DaskExecutor:
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, \
            DaskExecutor(cluster.scheduler_address) as executor:
        yield executor


@pytest.fixture(params=["inline", "process", "dask"])
def executor(request) -> Executor:
    return InlineExecutor() if request.param == "inline" else request.getfixturevalue(
        {"process": "pool", "dask": "dask"}[request.param])


def test_values_and_errors_in_input_order(executor: Executor) -> None:
    out = executor.map(operator.truediv, CALLS)
    assert [o.value for o in out] == [0.25, None, 2.0, -3.5]
    assert [o.ok for o in out] == [True, False, True, True]
    assert isinstance(out[1].error, ZeroDivisionError) and out[1].finished
    assert executor.map(math.comb, []) == []
    big = executor.map(math.comb, [(n, 3) for n in range(3, 43)])
    assert [o.value for o in big] == [n * (n - 1) * (n - 2) // 6 for n in range(3, 43)]


def test_calls_past_the_deadline_are_not_finished(executor: Executor) -> None:
    """One call per task. Pool and Dask: the running calls are abandoned at the deadline,
    the queued ones dropped. Inline: the call running at the deadline ends first; the rest
    never start."""
    executor.map(time.sleep, [(0.0,)] * executor.workers)          # workers started
    start = time.monotonic()
    out = executor.map(time.sleep, [(0.0,)] + [(1.2,)] * 5, timeout=0.5, chunk_size=1)
    elapsed = time.monotonic() - start
    inline = isinstance(executor, InlineExecutor)
    assert elapsed < (1.2 if inline else 0.5) + 0.5
    assert out[0] == Outcome(value=None)
    assert [o.finished for o in out[1:]] == [inline] + [False] * 4
    assert [o.ok for o in out[1:]] == [inline] + [False] * 4
    if not inline:
        time.sleep(1.2)     # the abandoned sleeps end before the next test


def test_workers_are_other_processes_started_once(pool: LocalProcessExecutor) -> None:
    first = {o.value for o in pool.map(os.getpid, [()] * 8)}
    again = {o.value for o in pool.map(os.getpid, [()] * 8)}
    assert os.getpid() not in first | again and len(first | again) <= 2   # 2 workers in all
    assert InlineExecutor().map(os.getpid, [()])[0].value == os.getpid()


def test_a_lost_worker_fails_its_calls_and_the_pool_recovers() -> None:
    with LocalProcessExecutor(1) as executor:
        lost = executor.map(os._exit, [(3,)])
        assert not lost[0].ok and lost[0].finished
        assert "terminated abruptly" in str(lost[0].error)
        assert [o.value for o in executor.map(operator.mul, [(6, 7)])] == [42]


def test_the_pool_never_forks() -> None:
    with pytest.raises(ValueError, match="never forks"):
        LocalProcessExecutor(1, start_method="fork")
    assert LocalProcessExecutor(1)._context.get_start_method() == "forkserver"


def test_dask_reports_its_workers(dask: DaskExecutor) -> None:
    assert dask.workers == 1 and dask.name == "dask"


def test_chunk_bounds_cover_the_calls_in_order() -> None:
    assert chunk_bounds(0, 2) == []
    assert chunk_bounds(3, 2) == [(0, 1), (1, 2), (2, 3)]               # at least one call
    assert chunk_bounds(10, 1) == [(0, 3), (3, 6), (6, 8), (8, 10)]     # 4 per worker
    assert chunk_bounds(7, 2, chunk_size=3) == [(0, 3), (3, 6), (6, 7)]
    for n in (1, 5, 8, 9, 200, 1001):
        bounds = chunk_bounds(n, 2)
        sizes = [b - a for a, b in bounds]
        assert len(bounds) == min(n, 2 * CHUNKS_PER_WORKER) and max(sizes) - min(sizes) <= 1
        assert [a for a, _ in bounds[1:]] == [b for _, b in bounds[:-1]]
        assert (bounds[0][0], bounds[-1][1]) == (0, n)
    with pytest.raises(ValueError, match="chunk_size"):
        chunk_bounds(3, 1, chunk_size=0)


@pytest.mark.parametrize("chunk_size", [None, 1, 3, 100])
def test_chunks_answer_like_inline_and_keep_errors_per_call(executor: Executor,
                                                             chunk_size: int | None) -> None:
    """Chunks of every size (one chunk of all 41 calls included) give the inline outcomes in
    input order; a failing call (0/0, 1/0) fails alone, its chunk's other calls answer."""
    calls = [(float(k), float(k % 7)) for k in range(41)]        # k % 7 == 0: a ZeroDivision
    out = executor.map(operator.truediv, calls, chunk_size=chunk_size)
    assert [o.value for o in out] == [None if b == 0 else a / b for a, b in calls]
    assert [type(o.error) for o in out] == [ZeroDivisionError if b == 0 else type(None)
                                            for _, b in calls]
    assert all(o.finished for o in out)
    if not isinstance(executor, InlineExecutor):        # the worker's traceback travels back
        cause = out[0].error.__cause__
        assert isinstance(cause, RemoteTraceback) and "ZeroDivisionError" in str(cause)


def test_a_chunk_stops_at_the_deadline_between_calls(one_worker: LocalProcessExecutor) -> None:
    """One worker, chunks of 3: chunk 1 (no sleep) finishes; chunk 2 is running at the
    0.5 s deadline, abandoned whole: its worker is killed and replaced (chunk 3 never starts),
    so the pool answers again soon after the deadline, not after six 0.7 s sleeps."""
    start = time.monotonic()
    out = one_worker.map(time.sleep, [(0.0,)] * 3 + [(0.7,)] * 6, timeout=0.5,
                         chunk_size=3)
    assert time.monotonic() - start < 0.5 + 0.4
    assert [o.finished for o in out] == [True] * 3 + [False] * 6
    assert [o.ok for o in out] == [True] * 3 + [False] * 6
    assert [o.value for o in one_worker.map(operator.mul, [(6, 7)])] == [42]
    assert time.monotonic() - start < 1.2
    assert one_worker.stats["killed"] >= 1


def test_a_chunk_started_past_the_deadline_runs_nothing(one_worker: LocalProcessExecutor
                                                         ) -> None:
    """Chunks queued behind a call that outlasts the deadline (cf. app/batch.py, whose items
    answer 503 then): every call not finished, and the worker is free right after the long
    call (the queued chunk was dropped, or ran none of its 1 s sleeps)."""
    start = time.monotonic()
    out = one_worker.map(time.sleep, [(0.6,)] + [(1.0,)] * 4, timeout=0.3, chunk_size=1)
    assert [o.finished for o in out] == [False] * 5
    assert [o.value for o in one_worker.map(operator.mul, [(2, 3)])] == [6]
    assert time.monotonic() - start < 1.5

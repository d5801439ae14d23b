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
    DaskExecutor,
    Executor,
    InlineExecutor,
    LocalProcessExecutor,
    Outcome,
)

CALLS = [(1.0, 4.0), (3.0, 0.0), (10.0, 5.0), (-7.0, 2.0)]


@pytest.fixture(scope="module")
def pool() -> LocalProcessExecutor:
    with LocalProcessExecutor(2) as executor:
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
    """Pool and Dask: the running calls are abandoned at the deadline, the queued ones
    dropped. Inline: the call running at the deadline ends first; the rest never start."""
    executor.map(time.sleep, [(0.0,)] * executor.workers)          # workers started
    start = time.monotonic()
    out = executor.map(time.sleep, [(0.0,)] + [(1.2,)] * 5, timeout=0.5)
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
    assert os.getpid() not in first and len(first) <= 2 and again <= first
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
    assert LocalProcessExecutor(1)._context.get_start_method() == "spawn"


def test_dask_reports_its_workers(dask: DaskExecutor) -> None:
    assert dask.workers == 1 and dask.name == "dask"

"""Supervised computation workers (app/workers.py, engine/executors.py), through a live
uvicorn server and TestClient: a computation past its deadline answers 503 at the deadline
and its worker is killed and replaced (its CPU and memory back at once); every worker busy
and the queue full answers 503 with Retry-After at once; a heavy batch does not hold a small
request behind it; health answers while a worker computes; a worker above its memory cap
answers MemoryError and is replaced; the forwarded answer is the in-process one."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import psutil
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from engine.executors import LocalProcessExecutor
from schemas.propagation import POLYGON_EXAMPLE
from tests.api import strict_json
from tests.live_server import live_server

CIRCLE = {"points": [[6.8923, -0.0199], [6.7742, 0.4818], [6.6167, 0.9482], [6.3824, 1.3893],
                     [6.1342, 1.8396], [5.8269, 2.2088], [5.474, 2.6028]],
          "covariance": {"sigma": 0.01}}


def heavy(n: int) -> dict:
    """A straight-line fit whose n observations form one group: one dense O(n³) step that
    no cooperative deadline can interrupt (n = 2000: seconds)."""
    t = np.linspace(0.0, 1.0, n)
    return {"design_matrix": np.c_[np.ones(n), t].round(6).tolist(),
            "observations": (1 + 2 * t + 0.01 * np.sin(37 * t)).round(6).tolist(),
            "groups": [list(range(n))], "covariance": {"sigma": 0.01}}


def ready(app, n: int, timeout: float = 60.0) -> list[int]:
    """The pids of the app's ``n`` workers once they all serve."""
    pool = app.state.pool
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with pool._cond:
            idle = [w.process.pid for w in pool._idle]
        if len(idle) == n:
            return idle
        time.sleep(0.05)
    raise AssertionError("the workers did not start")


@pytest.mark.slow  # starts and kills a worker pool
def test_the_deadline_kills_and_replaces_the_worker():
    """A group of 3000 (a dense step of tens of seconds) under a 2.5 s limit: the worker is
    inside that step at the deadline, so only killing it stops it."""
    app = create_app(Settings(workers=1, max_seconds=2.5, max_group_dimension=4000,
                              max_predicted_cost=1e12))
    with live_server(timeout=60, app=app) as url:
        (first,) = ready(app, 1)
        start = time.monotonic()
        r = httpx.post(f"{url}/v1/adjust/linear", json=heavy(3000), timeout=60)
        elapsed = time.monotonic() - start
        doc = strict_json(r)
        assert r.status_code == 503 and doc["code"] == "compute_timeout", r.text[:300]
        assert doc["limit_seconds"] == 2.5 and "BAARDA_MAX_SECONDS" in doc["detail"]
        assert 2.5 <= elapsed < 2.5 + 1.0
        assert r.headers["x-content-type-options"] == "nosniff"
        gone = time.monotonic()
        while psutil.pid_exists(first) and psutil.Process(first).status() != "zombie":
            assert time.monotonic() - gone < 2.0, "the killed worker still runs"
            time.sleep(0.02)
        (second,) = ready(app, 1)
        assert second != first and app.state.pool.stats["killed"] == 1
        r = httpx.post(f"{url}/v1/fit/circle2d", json=CIRCLE, timeout=60)
        assert r.status_code == 200 and strict_json(r)["geometry"]["circle"]


@pytest.mark.slow  # a live server with its worker pool
def test_all_workers_busy_and_queue_full_is_503_with_retry_after_and_health_answers():
    app = create_app(Settings(workers=1, queue_size=0, max_seconds=4.0,
                              max_group_dimension=4000))
    with live_server(timeout=60, app=app) as url:
        ready(app, 1)
        answers: list[httpx.Response] = []
        busy = threading.Thread(target=lambda: answers.append(httpx.post(
            f"{url}/v1/adjust/linear", json=heavy(2500), timeout=60)))
        busy.start()
        time.sleep(0.5)
        start = time.monotonic()
        r = httpx.post(f"{url}/v1/propagate/area", json=POLYGON_EXAMPLE, timeout=60)
        assert time.monotonic() - start < 0.5
        doc = strict_json(r)
        assert r.status_code == 503 and doc["code"] == "overloaded"
        assert int(r.headers["retry-after"]) >= 1 and doc["retry_after_seconds"] >= 1
        # a small fit takes the bounded fast path of the serving process: answered meanwhile
        r = httpx.post(f"{url}/v1/fit/circle2d", json=CIRCLE, timeout=60)
        assert r.status_code == 200 and time.monotonic() - start < 2.0
        health = []
        with httpx.Client(timeout=5) as client:
            for _ in range(20):
                t0 = time.monotonic()
                assert client.get(f"{url}/v1/health").status_code == 200
                health.append(time.monotonic() - t0)
        assert sorted(health)[-2] < 0.2
        busy.join()
        assert answers[0].status_code == 503             # the heavy one: its own deadline


@pytest.mark.slow  # a live server with its worker pool
def test_a_heavy_batch_does_not_hold_a_small_request_behind_it():
    """One worker, a batch of four fits of about a second each (four chunks of one): a small
    request sent during the batch waits for at most the running chunk, not the batch."""
    app = create_app(Settings(workers=1, max_group_dimension=4000))
    with live_server(timeout=60, app=app) as url:
        ready(app, 1)
        items = [{"path": "/v1/adjust/linear", "body": heavy(1200)}] * 4
        batch: list[tuple[float, httpx.Response]] = []

        def post_batch() -> None:
            t0 = time.monotonic()
            r = httpx.post(f"{url}/v1/batch", json={"items": items}, timeout=120)
            batch.append((time.monotonic() - t0, r))

        thread = threading.Thread(target=post_batch)
        thread.start()
        time.sleep(0.3)
        t0 = time.monotonic()
        r = httpx.post(f"{url}/v1/propagate/area", json=POLYGON_EXAMPLE, timeout=60)
        small = time.monotonic() - t0
        thread.join()
        assert r.status_code == 200
        elapsed, answer = batch[0]
        doc = strict_json(answer)
        assert answer.status_code == 200 and doc["ok"] == 4 and doc["executor"] == "process"
        assert small < elapsed / 2, (small, elapsed)


def test_the_fast_path_sends_a_request_that_is_not_small_to_a_worker():
    """A mean of 2000 observations in one group: a body of 22 KB (the fast path's size), but
    its predicted cost (8·10⁹) is far above the fast path's, so a worker computes it, and is
    killed at the deadline like any other."""
    app = create_app(Settings(workers=1, max_seconds=1.5, max_group_dimension=4000,
                              max_predicted_cost=1e12))
    body = {"design_matrix": [[1]] * 2000, "observations": [k % 10 for k in range(2000)],
            "groups": [list(range(2000))]}
    with TestClient(app) as client:
        ready(app, 1)
        start = time.monotonic()
        r = client.post("/v1/adjust/linear", json=body)
        assert r.status_code == 503 and strict_json(r)["code"] == "compute_timeout"
        assert time.monotonic() - start < 1.5 + 1.5
        assert app.state.pool.stats["killed"] == 1


@pytest.mark.slow  # a worker pool
def test_the_forwarded_answer_is_the_in_process_one_and_errors_too():
    local = TestClient(create_app(Settings(workers=0)))
    with TestClient(create_app(Settings(workers=1))) as served:
        assert served.app.state.serving
        for path, body in (("/v1/fit/circle2d", CIRCLE), ("/v1/fit/circle2d", {"points": 3}),
                           ("/v1/adjust/linear", {"design_matrix": [[1, 2], [2, 4], [3, 6]],
                                                  "observations": [1, 2, 3.1]})):
            a, b = local.post(path, json=body), served.post(path, json=body)
            assert (a.status_code, a.headers["content-type"]) == (b.status_code,
                                                                  b.headers["content-type"])
            assert strict_json(a) == strict_json(b)
        html = served.post("/v1/fit/circle2d", json=CIRCLE, headers={"Accept": "text/html"})
        assert html.status_code == 200 and html.text.lstrip().startswith("<!DOCTYPE html>")
        assert served.get("/v1/health").status_code == 200
    assert not served.app.state.serving


def test_a_worker_over_its_memory_cap_answers_memory_error_and_is_replaced():
    with LocalProcessExecutor(1, memory_bytes=1 << 30) as pool:
        (pid,) = {o.value for o in pool.map(__import__("os").getpid, [()])}
        out = pool.call(bytearray, (2 << 30,), 30)
        assert isinstance(out.error, MemoryError)
        assert pool.call(sum, ([1, 2, 3],), 30).value == 6
        assert pool.stats["retired"] == 1 and pid not in pool.pids()


def test_a_worker_recycles_after_its_task_count():
    with LocalProcessExecutor(1, max_calls=2) as pool:
        pids = [pool.call(__import__("os").getpid, (), 30).value for _ in range(5)]
        assert pids[0] == pids[1] != pids[2] == pids[3] != pids[4]
        assert pool.stats["retired"] == 2


def _blas_threads() -> int:
    """Worker function: the BLAS threads of this process (threadpoolctl)."""
    from threadpoolctl import threadpool_info

    return max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")


@pytest.mark.slow
def test_workers_and_serving_process_run_the_configured_blas_threads():
    """BAARDA_BLAS_THREADS (settings.blas_threads) holds in each worker (set by the app
    after numpy is loaded there) and in the serving process once the app starts."""
    from app.workers import new_pool

    pool = new_pool(Settings(workers=1, blas_threads=2))   # the fork server loaded one
    try:
        assert pool.call(_blas_threads, (), 60).value == 2
    finally:
        pool.close()
    # the serving process: a fresh interpreter whose BLAS loads with two threads
    script = ("from fastapi.testclient import TestClient\n"
              "from app.main import create_app\nfrom app.settings import Settings\n"
              "from tests.hostile.test_workers import _blas_threads\n"
              "with TestClient(create_app(Settings(workers=0, blas_threads=1))):\n"
              "    print(_blas_threads())\n")
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "2", "OMP_NUM_THREADS": "2",
           "BAARDA_WARM_UP": "0"}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=300, cwd=Path(__file__).resolve().parents[2])
    assert out.stdout.split()[-1] == "1", out.stderr[-2000:]


def test_the_pool_shares_the_cores_among_uvicorns_serving_processes(monkeypatch):
    """``make run WORKERS=n`` sets WEB_CONCURRENCY=n: each of the n serving processes starts
    cores // n computation workers (at least one), so all of them together run one per core."""
    from app.settings import default_pool_size

    monkeypatch.setattr("os.cpu_count", lambda: 8)
    monkeypatch.setenv("WEB_CONCURRENCY", "2")
    assert default_pool_size() == 4
    monkeypatch.setenv("WEB_CONCURRENCY", "16")
    assert default_pool_size() == 1
    monkeypatch.delenv("WEB_CONCURRENCY")
    assert default_pool_size() == 8
    monkeypatch.setenv("BAARDA_BLAS_THREADS", "2")
    assert Settings.from_env().blas_threads == 2


def test_a_lone_fast_path_request_is_computed_on_the_event_loop():
    """No thread hop for a fast-path computation when it is the only request in flight
    (``limits.inline``, set by the worker middleware); with others in flight it runs in a
    thread, so that the loop keeps serving them."""
    import anyio

    from app.limits import inline, run_limited

    async def main() -> tuple[int, int, int]:
        token = inline.set(True)
        try:
            alone = await run_limited(threading.get_ident, Settings(), fast=True)
        finally:
            inline.reset(token)
        crowded = await run_limited(threading.get_ident, Settings(), fast=True)
        return threading.get_ident(), alone, crowded

    loop, alone, crowded = anyio.run(main)
    assert alone == loop
    assert crowded != loop

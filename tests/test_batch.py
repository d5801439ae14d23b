"""``POST /v1/batch``: every item answers exactly what it answers alone (results and problem
documents), whatever the executor (inline, the local process pool, a Dask LocalCluster); the
results are the independent ones (numpy for the seed's regression, scipy for a circle, the
shoelace formula for an area); shape errors of the batch are 422 with paths; the batch
deadline gives per-item 503s in bounded time."""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np
import pytest
from distributed import LocalCluster
from fastapi.testclient import TestClient
from scipy.optimize import least_squares

import app.batch as batch_module
from app.batch import close_executors
from app.main import create_app
from app.settings import Settings
from baarda.client import Client
from engine.executors import chunk_bounds
from schemas.batch import BATCH_EXAMPLE, BatchResponse
from schemas.linear import LINEAR_EXAMPLE
from schemas.propagation import MOTION_EXAMPLES, POLYGON_EXAMPLE
from tests.api import strict_json

BATCH = "/v1/batch"
ANGLES = np.linspace(0.0, 2 * np.pi, 9)[:-1]
NOISE = np.array([[0.01, -0.004], [0.0, 0.012], [-0.008, 0.003], [0.004, -0.01],
                  [0.006, 0.007], [-0.012, 0.0], [0.002, -0.006], [-0.003, 0.009]])
CIRCLE_POINTS = np.c_[1.0 + 2.0 * np.cos(ANGLES), -0.5 + 2.0 * np.sin(ANGLES)] + NOISE
CIRCLE = {"points": CIRCLE_POINTS.tolist(), "covariance": {"sigma": 0.01}}
RANK_DEFICIENT = {"design_matrix": [[1, 2], [2, 4], [3, 6]], "observations": [1, 2, 3.1]}
MIXED = [
    {"id": "seed-6.3", "path": "/v1/adjust/linear", "body": LINEAR_EXAMPLE},
    {"id": "circle", "path": "/v1/fit/circle2d", "body": CIRCLE},
    {"id": 7, "path": "/v1/propagate/area", "body": POLYGON_EXAMPLE},
    {"path": "/v1/propagate/motion/compose", "body": MOTION_EXAMPLES["compose"]["value"]},
    {"id": "invalid", "path": "/v1/fit/circle2d", "body": {"points": "three points"}},
    {"id": "rank", "path": "/v1/adjust/linear", "body": RANK_DEFICIENT},
    {"id": "bad-operation", "path": "/v1/propagate/motion/bogus", "body": {}},
]
# 40 random points and a tiny threshold: RANSAC runs all 100000 samples (seconds)
# about 17 s alone on a quiet 2-core machine (RANSAC scores every point in 10⁵ draws): far past
# every deadline below, however fast the engine gets
SLOW = {"points": np.random.default_rng(3).uniform(-10, 10, (400, 2)).round(4).tolist(),
        "covariance": {"sigma": 0.01},
        "options": {"ransac": {"seed": 1, "max_iterations": 100000, "threshold": 0.01,
                               "confidence": 0.999999}}}
VOLATILE = {"elapsed_seconds"}


def stable(value: Any) -> Any:
    """``value`` without the keys that change from run to run."""
    if isinstance(value, dict):
        return {k: stable(v) for k, v in value.items() if k not in VOLATILE}
    if isinstance(value, list):
        return [stable(v) for v in value]
    return value


def alone(client: TestClient, item: dict) -> tuple[int, dict]:
    r = client.post(item["path"], json=item["body"])
    return r.status_code, stable(strict_json(r))


def post_batch(client: TestClient, items: list[dict]) -> dict:
    r = client.post(BATCH, json={"items": items})
    assert r.status_code == 200, r.text[:500]
    doc = strict_json(r)
    BatchResponse.model_validate(doc)
    return doc


@pytest.fixture(scope="module")
def inline() -> TestClient:
    return TestClient(create_app(Settings(batch_executor="inline")))


def warm_pool(client: TestClient) -> None:
    """Let the app's worker processes import the app and load the compiled point-model
    kernels of a circle fit (the tests' environment turns the service's own warm-up off), so
    that a deadline test times fits, not the loading of numba's cache. The app's own batch
    deadline may end the first tries (the workers start and load); abandoned fits end at
    their own limit before the next try."""
    for _ in range(5):
        doc = post_batch(client, [{"path": "/v1/fit/circle2d", "body": CIRCLE}] * 12)
        assert doc["executor"] == "process"
        if doc["ok"] == 12:
            return
        time.sleep(2.5)
    raise AssertionError(f"the pool did not warm up: {doc['ok']} of 12 circle fits")


@pytest.fixture(scope="module")
def process() -> TestClient:
    """The default executor (a process pool, one worker per core), warmed up: every worker
    has imported the app."""
    client = TestClient(create_app(Settings()))
    doc = post_batch(client, [{"path": "/v1/propagate/area", "body": POLYGON_EXAMPLE}] * 8)
    assert doc["executor"] == "process" and doc["ok"] == 8
    return client


@pytest.fixture(scope="module")
def dask() -> TestClient:
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        settings = Settings(batch_executor="dask", dask_scheduler=cluster.scheduler_address)
        client = TestClient(create_app(settings))
        doc = post_batch(client, [{"path": "/v1/propagate/area", "body": POLYGON_EXAMPLE}] * 4)
        assert doc["executor"] == "dask" and doc["ok"] == 4
        yield client
        close_executors(settings)


def test_mixed_batch_equals_each_item_alone_and_the_independent_values(inline, process):
    doc = post_batch(process, MIXED)
    assert doc["executor"] == "process"
    assert (doc["count"], doc["ok"], doc["failed"]) == (7, 4, 3)
    assert 0 < doc["elapsed_seconds"] < 60
    for i, (item, answer) in enumerate(zip(MIXED, doc["items"], strict=True)):
        assert (answer["index"], answer["id"], answer["path"]) == (i, item.get("id"),
                                                                   item["path"])
        status, expected = alone(inline, item)
        assert answer["status"] == status and answer["ok"] == (status == 200)
        if status == 200:
            assert answer["error"] is None and stable(answer["result"]) == expected
        else:
            assert answer["result"] is None and answer["error"] == expected
    by_id = {a["id"]: a for a in doc["items"]}

    # the seed's regression: weighted least squares by numpy
    A = np.array(LINEAR_EXAMPLE["design_matrix"], float)
    y = np.array(LINEAR_EXAMPLE["observations"])
    x = np.linalg.lstsq(A, y, rcond=None)[0]
    N_inv = np.linalg.inv(A.T @ A / 0.25)
    linear = by_id["seed-6.3"]["result"]
    np.testing.assert_allclose(linear["parameters"]["values"], x, rtol=1e-12)
    np.testing.assert_allclose(linear["parameters"]["std"], np.sqrt(np.diag(N_inv)), rtol=1e-10)

    # the circle: geometric fit by scipy
    def distances(p):
        return np.hypot(CIRCLE_POINTS[:, 0] - p[0], CIRCLE_POINTS[:, 1] - p[1]) - p[2]

    ref = least_squares(distances, [0.0, 0.0, 1.0], xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    np.testing.assert_allclose(by_id["circle"]["result"]["parameters"]["values"], ref,
                               atol=1e-9)

    # the polygon: shoelace area and its first-order variance σ² |∂A/∂(x, y)|²
    V = np.array(POLYGON_EXAMPLE["vertices"], float)
    nxt, prv = np.roll(V, -1, axis=0), np.roll(V, 1, axis=0)
    area = 0.5 * np.sum(V[:, 0] * nxt[:, 1] - nxt[:, 0] * V[:, 1])
    grad = np.c_[0.5 * (nxt[:, 1] - prv[:, 1]), 0.5 * (prv[:, 0] - nxt[:, 0])]
    polygon = by_id[7]["result"]
    assert polygon["value"] == pytest.approx(area, rel=1e-14)
    assert polygon["std"][0] == pytest.approx(0.1 * np.linalg.norm(grad), rel=1e-12)

    errors = {a["id"]: a["error"] for a in doc["items"] if not a["ok"]}
    assert (errors["invalid"]["code"], errors["invalid"]["errors"][0]["path"]) == (
        "validation_error", "points")
    assert errors["rank"]["code"] == "rank_deficient"
    assert errors["rank"]["instance"] == "/v1/adjust/linear"
    assert errors["bad-operation"]["errors"][0]["path"] == "path.operation"


def test_every_executor_gives_identical_answers(inline, process, dask):
    answers = {name: post_batch(client, MIXED)
               for name, client in (("inline", inline), ("process", process), ("dask", dask))}
    for name, doc in answers.items():
        assert doc["executor"] == name
    items = [stable(doc["items"]) for doc in answers.values()]
    assert items[0] == items[1] == items[2]


def test_chunks_of_items_answer_like_inline_in_order(inline, process, dask):
    """21 items (the mixed batch thrice, ids made unique) go to the workers in chunks of 2–6
    items (2 pool workers: 8 chunks; 1 Dask worker: 4), each chunk holding failing items: every
    executor answers item by item what inline does, in input order; the polygon's area is the
    shoelace value."""
    items = [{**item, "id": f"{k}-{item.get('id')}"} for k in range(3) for item in MIXED]
    answers = {name: post_batch(client, items)
               for name, client in (("inline", inline), ("process", process), ("dask", dask))}
    for name, doc in answers.items():
        assert doc["executor"] == name and (doc["count"], doc["ok"], doc["failed"]) == (21, 12, 9)
        assert [a["id"] for a in doc["items"]] == [item["id"] for item in items]
        assert [a["index"] for a in doc["items"]] == list(range(21))
    expected = stable(answers["inline"]["items"])
    assert stable(answers["process"]["items"]) == expected
    assert stable(answers["dask"]["items"]) == expected
    V = np.array(POLYGON_EXAMPLE["vertices"], float)
    area = 0.5 * np.sum(V[:, 0] * np.roll(V[:, 1], -1) - np.roll(V[:, 0], -1) * V[:, 1])
    for k in range(3):
        assert answers["dask"]["items"][7 * k + 2]["result"]["value"] == pytest.approx(
            area, rel=1e-14)


def test_a_single_item_runs_inline(process):
    doc = post_batch(process, MIXED[:1])
    assert (doc["executor"], doc["ok"]) == ("inline", 1)


def test_items_keep_the_limits_they_have_alone():
    client = TestClient(create_app(Settings(batch_executor="inline", max_parameters=1)))
    items = [MIXED[0], MIXED[2]]
    doc = post_batch(client, items)
    status, expected = alone(client, items[0])
    assert status == 413 and expected["code"] == "limit_exceeded"
    assert doc["items"][0]["status"] == 413 and doc["items"][0]["error"] == expected
    assert doc["items"][1]["ok"]                      # a propagation has no parameters


@pytest.mark.parametrize("item, kind", [
    ({"path": "/v1/nowhere", "body": {}}, "unknown_path"),
    ({"path": "/v1/health", "body": {}}, "unknown_path"),             # GET only
    ({"path": "/v1/fit/circle2d?points=1", "body": {}}, "unknown_path"),
    ({"path": "/v1/propagate/motion/{operation}", "body": {}}, "unknown_path"),
    ({"path": "/v1/batch", "body": {"items": []}}, "not_batchable"),
    ({"path": "/v1/report", "body": {}}, "not_batchable"),
])
def test_batch_shape_errors_are_422_with_paths(inline, item, kind):
    r = inline.post(BATCH, json={"items": [MIXED[0], item]})
    assert r.status_code == 422
    doc = strict_json(r)
    assert doc["code"] == "validation_error" and doc["instance"] == BATCH
    assert [(e["path"], e["type"]) for e in doc["errors"]] == [("items[1].path", kind)]


@pytest.mark.parametrize("body, path", [({"items": {"path": "/v1/fit/circle2d"}}, "items"),
                                        ({"items": []}, "items"),
                                        ({"items": [{"path": "/v1/fit/circle2d"}]},
                                         "items[0].body"),
                                        ({"items": [{**MIXED[0], "url": "x"}]},
                                         "items[0].url")])
def test_batch_that_is_not_a_list_of_items_is_422(inline, body, path):
    r = inline.post(BATCH, json=body)
    assert r.status_code == 422
    doc = strict_json(r)
    assert doc["code"] == "validation_error" and doc["errors"][0]["path"] == path


def test_too_many_items_is_422():
    client = TestClient(create_app(Settings(batch_executor="inline", max_batch_items=3)))
    assert post_batch(client, MIXED[:3])["count"] == 3
    r = client.post(BATCH, json={"items": MIXED[:4]})
    assert r.status_code == 422
    errors = strict_json(r)["errors"]
    assert [(e["path"], e["type"]) for e in errors] == [("items", "too_many_items")]
    assert "at most 3" in errors[0]["detail"]


def test_items_need_no_key_of_their_own():
    client = TestClient(create_app(Settings(batch_executor="inline", api_keys=("k-0123456789",))))
    assert client.post(BATCH, json={"items": MIXED[:2]}).status_code == 401
    r = client.post(BATCH, json={"items": MIXED[:2]}, headers={"X-API-Key": "k-0123456789"})
    assert r.status_code == 200 and strict_json(r)["ok"] == 2


def test_inline_batch_deadline_gives_per_item_503s():
    """Inline: item 1 hits its own limit (2 s, as alone), items 2 and 3 are not started
    after the batch deadline (1 s). The first circle fit has the second of the batch deadline
    (a few ms on a quiet machine; the margin is for a loaded one)."""
    settings = Settings(batch_executor="inline", max_seconds=2.0, max_batch_seconds=1.0)
    client = TestClient(create_app(settings))
    items = [{"path": "/v1/fit/circle2d", "body": b} for b in (CIRCLE, SLOW, CIRCLE, SLOW)]
    post_batch(client, items[:1])  # the batch's own app and the compiled kernels loaded: not timed
    start = time.perf_counter()
    doc = post_batch(client, items)
    assert time.perf_counter() - start < 5.0
    assert [a["status"] for a in doc["items"]] == [200, 503, 503, 503]
    own = doc["items"][1]["error"]
    assert own == alone(client, items[1])[1]                 # the item's own time limit
    assert "BAARDA_MAX_SECONDS" in own["detail"] and own["limit_seconds"] == 2.0
    for answer in doc["items"][2:]:
        err = answer["error"]
        assert (err["code"], err["status"], err["instance"]) == ("compute_timeout", 503,
                                                                 "/v1/fit/circle2d")
        assert "BAARDA_MAX_BATCH_SECONDS" in err["detail"] and err["limit_seconds"] == 1.0


def test_process_batch_deadline_returns_in_bounded_time(process):
    """Process pool: the fast item finishes, the slow ones (seconds each) are abandoned or
    never started at the 1.5 s deadline; their own 2 s limit ends the abandoned ones."""
    settings = Settings(max_seconds=2.0, max_batch_seconds=1.5)
    client = TestClient(create_app(settings))
    items = [{"id": k, "path": "/v1/fit/circle2d", "body": b}
             for k, b in enumerate([CIRCLE, SLOW, SLOW, SLOW, SLOW])]
    warm_pool(client)
    start = time.perf_counter()
    doc = post_batch(client, items)
    assert time.perf_counter() - start < 1.5 + 1.0
    assert doc["executor"] == "process"
    assert [a["status"] for a in doc["items"]] == [200, 503, 503, 503, 503]
    assert stable(doc["items"][0]["result"]) == alone(client, items[0])[1]
    for answer in doc["items"][1:]:
        assert answer["error"]["code"] == "compute_timeout"
        assert "BAARDA_MAX_BATCH_SECONDS" in answer["error"]["detail"]


def test_chunked_batch_deadline_gives_per_item_503s_in_bounded_time(process):
    """8 circle fits, then 12 fits of seconds each. On 2 pool workers: 8 chunks of 3, 3, 3, 3,
    2, 2, 2, 2 items. Chunks 1–2 (six circle fits) finish; chunk 3 (two circles, then a slow
    fit) is running at the 1.5 s deadline and is abandoned whole; the later chunks are running
    a slow fit or start past the deadline: per-item 503s, and the batch returns at the
    deadline. (More cores: more, smaller chunks; the same rule.)"""
    settings = Settings(max_seconds=2.0, max_batch_seconds=1.5)
    client = TestClient(create_app(settings))
    items = [{"id": k, "path": "/v1/fit/circle2d", "body": CIRCLE if k < 8 else SLOW}
             for k in range(20)]
    warm_pool(client)
    start = time.perf_counter()
    doc = post_batch(client, items)
    assert time.perf_counter() - start < 1.5 + 1.0
    assert doc["executor"] == "process"
    n_ok = max(b for _, b in chunk_bounds(20, os.cpu_count() or 1) if b <= 8)  # 6 on 2 cores
    assert [a["status"] for a in doc["items"]] == [200] * n_ok + [503] * (20 - n_ok)
    first = stable(doc["items"][0]["result"])
    assert first == alone(client, items[0])[1]
    assert all(stable(a["result"]) == first for a in doc["items"][:n_ok])
    for answer in doc["items"][n_ok:]:
        assert answer["error"]["code"] == "compute_timeout"
        assert "BAARDA_MAX_BATCH_SECONDS" in answer["error"]["detail"]
    time.sleep(2.0)         # the abandoned fits end at their own 2 s limit


def test_unreachable_cluster_is_503(monkeypatch):
    monkeypatch.setattr(batch_module, "DASK_CONNECT_TIMEOUT", 0.5)
    client = TestClient(create_app(Settings(batch_executor="dask",
                                            dask_scheduler="tcp://127.0.0.1:9")))
    r = client.post(BATCH, json={"items": MIXED[:2]})
    assert r.status_code == 503
    doc = strict_json(r)
    assert doc["code"] == "executor_unavailable" and "127.0.0.1" not in r.text
    assert post_batch(client, MIXED[:1])["ok"] == 1          # a single item runs inline


def test_settings_from_the_environment(monkeypatch):
    monkeypatch.setenv("BAARDA_DASK_SCHEDULER", "tcp://10.0.0.5:8786")
    monkeypatch.setenv("BAARDA_MAX_BATCH_ITEMS", "50")
    s = Settings.from_env()
    assert (s.batch_executor, s.dask_scheduler, s.max_batch_items, s.workers) == (
        "dask", "tcp://10.0.0.5:8786", 50, None)
    monkeypatch.setenv("BAARDA_BATCH_EXECUTOR", "process")
    monkeypatch.setenv("BAARDA_BATCH_WORKERS", "3")
    s = Settings.from_env()
    assert (s.batch_executor, s.workers) == ("process", 3)
    monkeypatch.setenv("BAARDA_BATCH_EXECUTOR", "threads")
    with pytest.raises(ValueError, match="BAARDA_BATCH_EXECUTOR"):
        Settings.from_env()
    with pytest.raises(ValueError, match="BAARDA_DASK_SCHEDULER"):
        Settings(batch_executor="dask")


def test_client_batch_method():
    with Client(settings=Settings(batch_executor="inline")) as c:
        r = c.batch(BATCH_EXAMPLE)
    assert isinstance(r, BatchResponse)
    assert [(a.id, a.status, a.ok) for a in r.items] == [("regression", 200, True),
                                                         ("arc", 200, True),
                                                         ("too-few", 422, False)]
    assert r.items[2].error.code == "not_enough_observations"
    # each answer is the response class of its item's path
    from schemas.catalog import point_model_response
    from schemas.result import EstimationResponse
    assert type(r.items[0].result) is EstimationResponse
    assert type(r.items[1].result) is point_model_response("circle2d")
    assert r.items[2].result is None
    assert r.items[0].result.parameters.names == ["intercept", "slope"]


def test_sigterm_to_the_server_stops_its_batch_workers():
    """uvicorn re-raises SIGTERM after shutting down, so atexit hooks never run: the app's
    lifespan must close the process pool, or its workers outlive the server as orphans."""
    import contextlib
    import os
    import signal
    import socket
    import subprocess
    import sys

    import httpx
    import psutil

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "BAARDA_BATCH_EXECUTOR": "process", "BAARDA_BATCH_WORKERS": "1"}
    server = subprocess.Popen([sys.executable, "-m", "uvicorn", "app.main:app", "--host",
                               "127.0.0.1", "--port", str(port), "--log-level", "warning"],
                              env=env)
    workers: list = []
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"{url}/v1/health", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, "the server did not start"
            time.sleep(0.2)
        items = [{"path": "/v1/fit/circle2d", "body": CIRCLE}] * 2
        r = httpx.post(f"{url}/v1/batch", json={"items": items}, timeout=120)
        assert r.status_code == 200 and r.json()["ok"] == 2
        assert r.json()["executor"] == "process"
        workers = psutil.Process(server.pid).children(recursive=True)
        assert workers, "the process pool started no worker processes"
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=60)
        _, alive = psutil.wait_procs(workers, timeout=20)
        assert not alive, f"batch workers outlived the server: {[p.pid for p in alive]}"
    finally:
        if server.poll() is None:
            server.kill()
        for p in workers:            # never leave orphans behind, even when the test fails
            with contextlib.suppress(psutil.NoSuchProcess):
                p.kill()

"""The event loop never does unbounded work (live server): /v1/health keeps answering within
200 ms (p99) while a 1.6 MB body of 200,000 invalid elements is decoded and validated (in a
worker) and while a 2 MB batch is decoded (off the loop, in a thread); the invalid body's
answer lists 50 errors and counts the rest."""

from __future__ import annotations

import threading
import time

import httpx

from app.main import create_app
from app.settings import Settings
from tests.hostile.test_workers import CIRCLE, ready
from tests.live_server import live_server


def health_while(url: str, work) -> tuple[list[float], list]:
    """Latencies of /v1/health polled while ``work()`` runs in a thread, and its result."""
    out: list = []
    thread = threading.Thread(target=lambda: out.append(work()))
    latencies = []
    with httpx.Client(timeout=10) as client:
        client.get(f"{url}/v1/health")
        thread.start()
        while thread.is_alive():
            t0 = time.monotonic()
            assert client.get(f"{url}/v1/health").status_code == 200
            latencies.append(time.monotonic() - t0)
            time.sleep(0.02)
    thread.join()
    return latencies, out


def p99(values: list[float]) -> float:
    return sorted(values)[max(0, int(0.99 * len(values)) - 1)]


def test_health_answers_while_a_large_invalid_body_is_validated_and_errors_are_capped():
    app = create_app(Settings(workers=1, max_seconds=60.0))
    n = 200_000
    body = ('{"design_matrix": [' + ",".join(['["x"]'] * n) + '], "observations": ['
            + ",".join(["1"] * n) + "]}").encode()
    with live_server(timeout=60, app=app) as url:
        ready(app, 1)
        latencies, (r,) = health_while(url, lambda: httpx.post(
            f"{url}/v1/adjust/linear", content=body,
            headers={"content-type": "application/json"}, timeout=120))
        assert r.status_code in (422, 503), r.text[:300]
        if r.status_code == 422:
            doc = r.json()
            assert len(doc["errors"]) == 50 and doc["errors_truncated"] == n - 50
            assert len(r.content) < 20_000
        assert len(latencies) >= 5 and p99(latencies) < 0.2, sorted(latencies)[-5:]


def test_health_answers_while_a_large_batch_is_decoded():
    app = create_app(Settings(workers=1))
    items = [{"path": "/v1/fit/circle2d", "body": {**CIRCLE, "points": CIRCLE["points"] * 40}}
             ] * 150
    with live_server(timeout=60, app=app) as url:
        ready(app, 1)
        latencies, (r,) = health_while(url, lambda: httpx.post(
            f"{url}/v1/batch", json={"items": items}, timeout=300))
        assert r.status_code == 200 and r.json()["ok"] == 150
        assert len(latencies) >= 5 and p99(latencies) < 0.2, sorted(latencies)[-5:]

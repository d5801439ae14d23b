"""HTTP throughput and latency: POST /v1/fit/circle2d with 100 points (the full service: request
validation, the fit with self-diagnosis in a worker thread under the compute-time limit,
serialisation, orjson) vs a bare FastAPI endpoint that reads the same request body and returns
a fixed response of the same size (the framework's own limit). Each server is one uvicorn
process on loopback; the driver is httpx (async, ``CONCURRENCY`` connections) for a fixed
duration. On a 2-core machine server and driver share the CPU, so the bare figure is as much
the driver's limit as the framework's. Prints figures; asserts nothing.
Run: .venv/bin/python bench/http_circle_vs_bare.py [seconds per server, default 10]"""

from __future__ import annotations

import asyncio
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CONCURRENCY = 8

# the bare app, imported by its own uvicorn process as ``http_circle_vs_bare:bare``
if __name__ != "__main__" and os.environ.get("BAARDA_BENCH_PAYLOAD"):
    from fastapi import FastAPI, Request, Response

    bare = FastAPI()
    _PAYLOAD = Path(os.environ["BAARDA_BENCH_PAYLOAD"]).read_bytes()

    @bare.post("/v1/fit/circle2d")
    async def bare_circle(request: Request) -> Response:
        await request.body()
        return Response(_PAYLOAD, media_type="application/json")


def request_body(n: int = 100, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 2 * np.pi, n)
    P = np.column_stack([2 + 5 * np.cos(t), -1 + 5 * np.sin(t)]) + rng.normal(0, 0.01, (n, 2))
    return {"points": np.round(P, 5).tolist(), "covariance": {"sigma": 0.01}}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(app: str, port: int, env: dict, app_dir: Path) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-m", "uvicorn", app, "--host", "127.0.0.1",
                          "--port", str(port), "--log-level", "warning", "--no-access-log",
                          "--app-dir", str(app_dir)], cwd=ROOT, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    import httpx

    for _ in range(300):
        try:
            httpx.get(f"http://127.0.0.1:{port}/docs", timeout=1)
            return p
        except httpx.HTTPError:
            if p.poll() is not None:
                raise RuntimeError(p.stderr.read().decode()[-500:]) from None
            time.sleep(0.1)
    p.terminate()
    raise RuntimeError(f"{app} did not start")


async def drive(url: str, body: bytes, seconds: float, concurrency: int = CONCURRENCY) -> dict:
    import httpx

    latencies: list[float] = []
    errors = 0
    size = 0
    deadline = time.perf_counter() + seconds
    headers = {"content-type": "application/json"}
    async with httpx.AsyncClient(timeout=30, limits=httpx.Limits(
            max_connections=concurrency)) as client:
        async def worker():
            nonlocal errors, size
            while time.perf_counter() < deadline:
                t0 = time.perf_counter()
                r = await client.post(url, content=body, headers=headers)
                latencies.append(time.perf_counter() - t0)
                size = len(r.content)
                errors += r.status_code != 200

        t0 = time.perf_counter()
        await asyncio.gather(*(worker() for _ in range(concurrency)))
        elapsed = time.perf_counter() - t0
    q = statistics.quantiles(latencies, n=100)
    return {"rps": len(latencies) / elapsed, "p50": q[49], "p99": q[98], "n": len(latencies),
            "errors": errors, "size": size}


def main(seconds: float = 10.0) -> None:
    import httpx
    import orjson

    body = orjson.dumps(request_body())
    env = {k: v for k, v in os.environ.items() if not k.startswith(("BAARDA_API_KEYS",
                                                                      "BAARDA_WORKERS"))}
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        payload = Path(tmp) / "payload.json"
        # before (BAARDA_WORKERS=0: computed in the serving process) and after (supervised
        # worker processes, the default), in the same run
        for label, workers in (("baarda, in-process", {"BAARDA_WORKERS": "0"}),
                               ("baarda, workers", {})):
            port = free_port()
            server = start("app.main:app", port, {**env, **workers}, ROOT)
            try:
                url = f"http://127.0.0.1:{port}/v1/fit/circle2d"
                first = httpx.post(url, content=body,
                                   headers={"content-type": "application/json"})
                first.raise_for_status()
                payload.write_bytes(first.content)
                asyncio.run(drive(url, body, 1.0))                  # warm-up
                results[label] = asyncio.run(drive(url, body, seconds))
                results[label + ", 1 connection"] = asyncio.run(drive(url, body, seconds / 2,
                                                                      1))
            finally:
                server.terminate()
                server.wait(10)
        port = free_port()
        server = start("http_circle_vs_bare:bare", port,
                       {**env, "BAARDA_BENCH_PAYLOAD": str(payload)}, ROOT / "bench")
        try:
            url = f"http://127.0.0.1:{port}/v1/fit/circle2d"
            results["bare FastAPI, same size"] = asyncio.run(drive(url, body, seconds))
        finally:
            server.terminate()
            server.wait(10)
    print(f"HTTP, 100-point circle fit, one uvicorn worker, httpx driver with {CONCURRENCY} "
          f"connections, {seconds:g} s each; request {len(body):,} B")
    for label, r in results.items():
        print(f"   {label:<26} {r['rps']:8.1f} req/s  p50 {r['p50'] * 1e3:7.1f} ms  "
              f"p99 {r['p99'] * 1e3:7.1f} ms  ({r['n']} requests, {r['errors']} errors, "
              f"response {r['size']:,} B)")
    before, before1, ours, ours1, bare_ = results.values()
    print(f"   baarda reaches {ours['rps'] / bare_['rps']:.1%} of the bare endpoint's rate; "
          f"workers vs in-process: {ours['rps'] / before['rps']:.1%} of the rate, p50 "
          f"{ours['p50'] / before['p50']:.1%}; one connection: p50 "
          f"{ours1['p50'] / before1['p50']:.1%}")


if __name__ == "__main__":
    main(*[float(a) for a in sys.argv[1:2]])

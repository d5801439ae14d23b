"""HTTP throughput and latency: POST /v1/fit/circle2d with 100 points (the full service: request
validation, the fit with self-diagnosis on the fast path or in a worker under the limits,
serialisation, orjson) vs a bare FastAPI endpoint that reads the same request body and returns
a fixed response of the same size (the framework's own limit). Each server is one uvicorn
process on loopback; the driver is httpx (async, 1, 4 and 16 connections) for a fixed
duration. On a 2-core machine server and driver share the CPU, so the bare figure is as much
the driver's limit as the framework's. Prints figures; asserts nothing.
The three servers (workers, no workers, bare) run side by side and are driven in turn (same
run, interleaved): the ratio workers / no workers is issue 15's "the small request does not
get slower" check, workers / bare issue 17's serving row.
Run: .venv/bin/python bench/http_circle_vs_bare.py [seconds per round, default 3] [rounds, 3]
[baseline: also the workers server and the bare endpoint on uvicorn's pure-Python loop/parser]"""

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


def start(app: str, port: int, env: dict, app_dir: Path,
          options: tuple[str, ...] = ()) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-m", "uvicorn", app, "--host", "127.0.0.1",
                          "--port", str(port), "--log-level", "warning", "--no-access-log",
                          "--app-dir", str(app_dir), *options], cwd=ROOT, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    import httpx

    for _ in range(1200):          # 2 minutes: a loaded machine starts the pools slowly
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
    return {"rps": (len(latencies) - errors) / elapsed,         # answered with a 200
            "p50": q[49], "p99": q[98], "n": len(latencies), "errors": errors, "size": size}


CONCURRENCIES = (1, 4, 16)
SERVERS = ("workers", "no workers", "bare")
BASELINE = ("--loop", "asyncio", "--http", "h11")
"""uvicorn's pure-Python event loop and HTTP parser (what it picks without uvloop and
httptools installed): the ``baseline`` server, to show what the compiled ones bring."""


def main(seconds: float = 3.0, rounds: int = 3, baseline: bool = False) -> None:
    """Three servers at once — baarda with its supervised workers (the default), baarda
    without them (``BAARDA_WORKERS=0``: every computation in the serving process, in a thread,
    as before issue 15) and the bare endpoint — driven in turn, ``rounds`` times per
    concurrency (the order rotating), ``seconds`` each; medians of the rounds. ``baseline``:
    two more, the workers server and the bare endpoint on uvicorn's pure-Python loop and
    parser (``BASELINE``)."""
    import httpx
    import orjson

    body = orjson.dumps(request_body())
    env = {k: v for k, v in os.environ.items() if not k.startswith(("BAARDA_API_KEYS",
                                                                      "BAARDA_WORKERS",
                                                                      "WEB_CONCURRENCY"))}
    labels = SERVERS + (("workers h11", "bare h11") if baseline else ())
    runs: dict[tuple[str, int], list[dict]] = {}
    servers: dict[str, tuple[subprocess.Popen, str]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        payload = Path(tmp) / "payload.json"
        try:
            for label, extra, options in (("workers", {}, ()),
                                          ("no workers", {"BAARDA_WORKERS": "0"}, ()),
                                          ("workers h11", {}, BASELINE)):
                if label in labels:
                    port = free_port()
                    servers[label] = (start("app.main:app", port, {**env, **extra}, ROOT,
                                            options),
                                      f"http://127.0.0.1:{port}/v1/fit/circle2d")
            first = httpx.post(servers["workers"][1], content=body,
                               headers={"content-type": "application/json"})
            first.raise_for_status()
            payload.write_bytes(first.content)
            for label, options in (("bare", ()), ("bare h11", BASELINE)):
                if label in labels:
                    port = free_port()
                    servers[label] = (start("http_circle_vs_bare:bare", port,
                                            {**env, "BAARDA_BENCH_PAYLOAD": str(payload)},
                                            ROOT / "bench", options),
                                      f"http://127.0.0.1:{port}/v1/fit/circle2d")
            for _, url in servers.values():
                asyncio.run(drive(url, body, 1.0, 4))                      # warm-up
            for concurrency in CONCURRENCIES:
                for r in range(rounds):
                    k = r % len(labels)
                    for label in labels[k:] + labels[:k]:
                        runs.setdefault((label, concurrency), []).append(asyncio.run(
                            drive(servers[label][1], body, seconds, concurrency)))
        finally:
            for server, _ in servers.values():
                server.terminate()
                server.wait(10)
    med = {key: {f: statistics.median(r[f] for r in rs) for f in ("rps", "p50", "p99")}
           | {"n": sum(r["n"] for r in rs), "errors": sum(r["errors"] for r in rs),
              "size": rs[-1]["size"]} for key, rs in runs.items()}
    print(f"HTTP, 100-point circle fit (request {len(body):,} B, response "
          f"{med[('workers', 1)]['size']:,} B), one uvicorn process per server, httpx driver; "
          f"{rounds} interleaved rounds of {seconds:g} s per server and concurrency, medians")
    for concurrency in CONCURRENCIES:
        for label in labels:
            r = med[(label, concurrency)]
            print(f"   c={concurrency:<3} {label:<11} {r['rps']:8.1f} req/s (200s) p50 "
                  f"{r['p50'] * 1e3:7.1f} ms  p99 {r['p99'] * 1e3:7.1f} ms  ({r['n']} requests, "
                  f"{r['errors']} not 200)")
        w, o, b = (med[(label, concurrency)] for label in SERVERS)
        print(f"   c={concurrency:<3} workers / bare: {w['rps'] / b['rps']:.1%} of the rate; "
              f"workers / no workers: {w['rps'] / o['rps']:.1%} of the rate, p50 "
              f"{w['p50'] / o['p50']:.1%}")
        if baseline:
            h, hb = med[("workers h11", concurrency)], med[("bare h11", concurrency)]
            print(f"   c={concurrency:<3} workers / workers h11: {w['rps'] / h['rps']:.1%} of "
                  f"the rate, p99 {w['p99'] / h['p99']:.1%}; workers h11 / bare h11: "
                  f"{h['rps'] / hb['rps']:.1%}")


if __name__ == "__main__":
    main(*[float(a) for a in sys.argv[1:2]], *[int(a) for a in sys.argv[2:3]],
         baseline="baseline" in sys.argv[3:])

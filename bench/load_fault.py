"""Load and fault: one uvicorn process with its supervised workers (app/workers.py) on
loopback, driven for a bounded time by mixed traffic at the concurrency the workers allow:

- small: the 100-point circle fit and the seed's 4-observation regression (the fast path);
- heavy: a straight-line fit whose 2000 observations form one group (one dense step of
  seconds), under ``BAARDA_MAX_SECONDS`` (default here 3 s): killed at the deadline;
- hostile: duplicate keys, a lone surrogate, a 1e300 sigma, gzip, a PNG bomb, 60,000 invalid
  elements, a 5000-digit integer;
- health: ``GET /v1/health`` polled throughout.

Prints requests and errors by class (status counts), p50/p99 of the small requests and of
health, the resident memory (RSS) of the server and its workers over time, and how many
workers were killed and replaced (worker process ids seen to disappear). Asserts nothing.

    .venv/bin/python bench/load_fault.py --seconds 300      # the 5-minute run
    .venv/bin/python bench/load_fault.py                    # 30 s
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import gzip
import json
import os
import statistics
import struct
import sys
import time
import zlib
from collections import Counter
from pathlib import Path

import httpx
import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.serving import served

ROOT = Path(__file__).resolve().parent.parent


def _png_bomb() -> str:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    header = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 0, 0, 0, 0)
    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
           + chunk(b"IDAT", zlib.compress(b"\x00" * 10, 9)) + chunk(b"IEND", b""))
    return base64.b64encode(png).decode()


def traffic() -> dict[str, list[tuple[str, bytes, dict]]]:
    """Requests by class: (path, body, extra headers)."""
    rng = np.random.default_rng(15)
    t = rng.uniform(0, 2 * np.pi, 100)
    circle = {"points": np.round(np.c_[2 + 5 * np.cos(t), -1 + 5 * np.sin(t)]
                                 + rng.normal(0, 0.01, (100, 2)), 5).tolist(),
              "covariance": {"sigma": 0.01}}
    seed = {"design_matrix": [[1, -1], [1, 1], [1, 2], [1, 14]],
            "observations": [0.1271, 1.8932, 3.0604, 10.9139], "covariance": {"sigma": 0.5}}
    n = 2000
    heavy = {"design_matrix": [[1]] * n, "observations": [k % 10 for k in range(n)],
             "groups": [list(range(n))]}
    lsm = {"patch1": {"png_base64": _png_bomb()}, "patch2": [[1, 2, 3], [4, 5, 6], [7, 8, 9]]}
    j = json.dumps
    return {
        "small": [("/v1/fit/circle2d", j(circle).encode(), {}),
                  ("/v1/adjust/linear", j(seed).encode(), {})],
        "heavy": [("/v1/adjust/linear", j(heavy).encode(), {})],
        "hostile": [
            ("/v1/adjust/linear", b'{"design_matrix": [[1]], "observations": [1], '
                                  b'"observations": [2]}', {}),
            ("/v1/adjust/linear", j({**seed, "parameter_names": ["\ud800", "b"]}).encode(), {}),
            ("/v1/adjust/linear", j({**seed, "covariance": {"sigma": 1e300}}).encode(), {}),
            ("/v1/adjust/linear", gzip.compress(j(seed).encode()), {"content-encoding": "gzip"}),
            ("/v1/match/lsm", j(lsm).encode(), {}),
            ("/v1/adjust/linear", ('{"design_matrix": [' + ",".join(['["x"]'] * 60_000)
                                   + '], "observations": [1]}').encode(), {}),
            ("/v1/adjust/linear", b'{"design_matrix": [[1]], "observations": ['
                                  + b"9" * 5000 + b"]}", {}),
        ],
    }


async def run(url: str, seconds: float, concurrency: int) -> dict:
    mix = traffic()
    statuses: dict[str, Counter] = {k: Counter() for k in (*mix, "health")}
    latencies: dict[str, list[float]] = {k: [] for k in (*mix, "health")}
    deadline = time.monotonic() + seconds
    weights = {"small": 0.7, "heavy": 0.1, "hostile": 0.2}
    rng = np.random.default_rng(1)

    async def client_loop(client: httpx.AsyncClient) -> None:
        while time.monotonic() < deadline:
            kind = rng.choice(list(weights), p=list(weights.values()))
            path, body, extra = mix[kind][rng.integers(len(mix[kind]))]
            t0 = time.monotonic()
            try:
                r = await client.post(url + path, content=body, headers={
                    "content-type": "application/json", **extra})
                statuses[kind][r.status_code] += 1
            except httpx.HTTPError as exc:
                statuses[kind][type(exc).__name__] += 1
            latencies[kind].append(time.monotonic() - t0)

    async def health_loop(client: httpx.AsyncClient) -> None:
        while time.monotonic() < deadline:
            t0 = time.monotonic()
            try:
                r = await client.get(url + "/v1/health")
                statuses["health"][r.status_code] += 1
            except httpx.HTTPError as exc:
                statuses["health"][type(exc).__name__] += 1
            latencies["health"].append(time.monotonic() - t0)
            await asyncio.sleep(0.1)

    async with httpx.AsyncClient(timeout=120, limits=httpx.Limits(
            max_connections=concurrency + 2)) as client:
        await asyncio.gather(health_loop(client),
                             *(client_loop(client) for _ in range(concurrency)))
    return {"statuses": statuses, "latencies": latencies}


def rss_mb(server: psutil.Process) -> tuple[float, set[int]]:
    procs = [server, *server.children(recursive=True)]
    total, pids = 0.0, set()
    for p in procs:
        try:
            total += p.memory_info().rss / 2 ** 20
            pids.add(p.pid)
        except psutil.NoSuchProcess:
            pass
    return total, pids


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--max-seconds", type=float, default=3.0)
    args = ap.parse_args()
    workers = os.cpu_count() or 1
    concurrency = 2 * workers + 2          # the workers plus some queue
    env = {**os.environ, "BAARDA_MAX_SECONDS": str(args.max_seconds),
           "BAARDA_MAX_PREDICTED_COST": "1e12", "BAARDA_MAX_GROUP_DIMENSION": "4000"}
    with served(env) as (url, server):
        time.sleep(3.0)                    # the workers warm up
        proc = psutil.Process(server.pid)
        samples: list[tuple[float, float]] = []
        seen: set[int] = set()
        start = time.monotonic()

        async def sampled() -> dict:
            task = asyncio.ensure_future(run(url, args.seconds, concurrency))
            while not task.done():
                mb, pids = rss_mb(proc)
                seen.update(pids)
                samples.append((time.monotonic() - start, mb))
                await asyncio.sleep(2.0)
            return await task

        result = asyncio.run(sampled())
        _, final = rss_mb(proc)
        replaced = len(seen - final)
    st, lat = result["statuses"], result["latencies"]
    n = sum(sum(c.values()) for c in st.values())
    print(f"load and fault: {args.seconds:g} s, {workers} workers, concurrency {concurrency}, "
          f"BAARDA_MAX_SECONDS={args.max_seconds:g}; {n} requests")
    for kind, counts in st.items():
        q = statistics.quantiles(lat[kind], n=100) if len(lat[kind]) > 2 else [0.0] * 99
        by_status = dict(sorted(counts.items(), key=str))
        print(f"   {kind:<8} {sum(counts.values()):6d}  statuses {by_status}"
              f"  p50 {q[49] * 1e3:7.1f} ms  p99 {q[98] * 1e3:8.1f} ms")
    errors_5xx = sum(v for c in st.values() for k, v in c.items()
                     if isinstance(k, int) and k >= 500 and k != 503)
    print(f"   5xx other than 503: {errors_5xx}; worker processes replaced: {replaced}")
    marks = samples[:: max(1, len(samples) // 10)]
    print("   RSS of server + workers (MB) over time: "
          + ", ".join(f"{t:.0f}s {mb:.0f}" for t, mb in marks))


if __name__ == "__main__":
    main()

"""Load and soak test: start the service with several uvicorn workers on loopback and drive it
with an asynchronous httpx client for a bounded time.

The mix: the seed 6.3 linear regression (4 observations), a 100-point circle fit and a
1000-observation linear adjustment (U = 3). Prints throughput, p50/p99 latency (overall and per
kind), the error count (anything but 200) and the resident memory (RSS) of the server
processes at the start of the measured phase, during it and at the end.

    .venv/bin/python bench/load_soak.py --seconds 60 --concurrency 16 --workers 2
    .venv/bin/python bench/load_soak.py --seconds 300          # the 5-minute soak

Run from bench/run_all.py (no arguments) it defaults to a short 10-s run.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def payloads() -> dict[str, tuple[str, dict]]:
    """The request mix (fixed seed): name → (path, body)."""
    rng = np.random.default_rng(6)
    t = [-1.0, 1.0, 2.0, 14.0]
    seed = {"design_matrix": [[1.0, ti] for ti in t],
            "observations": [0.1271, 1.8932, 3.0604, 10.9139], "covariance": {"sigma": 0.5}}
    phi = np.linspace(0.0, 2 * np.pi, 100, endpoint=False)
    pts = np.column_stack([3 + 5 * np.cos(phi), -2 + 5 * np.sin(phi)])
    pts += rng.normal(0, 0.01, pts.shape)
    circle = {"points": pts.round(6).tolist(), "covariance": {"sigma": 0.01}}
    x = np.linspace(-1, 1, 1000)
    A = np.column_stack([np.ones_like(x), x, x ** 2])
    y = A @ [1.0, -2.0, 0.5] + rng.normal(0, 0.1, x.size)
    linear1000 = {"design_matrix": A.round(8).tolist(), "observations": y.round(8).tolist(),
                  "covariance": {"sigma": 0.1}}
    return {"linear_seed": ("/v1/adjust/linear", seed),
            "circle_100": ("/v1/fit/circle2d", circle),
            "linear_1000": ("/v1/adjust/linear", linear1000)}


MIX = ["linear_seed"] * 5 + ["circle_100"] * 3 + ["linear_1000"] * 2     # request shares


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def children(pid: int) -> list[int]:
    """Direct child processes of ``pid`` (Linux /proc; psutil when installed)."""
    try:
        import psutil
        return [c.pid for c in psutil.Process(pid).children()]
    except ImportError:
        pass
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def rss_mib(pid: int) -> float:
    """Resident set size of ``pid`` in MiB (psutil, else /proc/<pid>/status VmRSS)."""
    try:
        import psutil
        return psutil.Process(pid).memory_info().rss / 2 ** 20
    except ImportError:
        pass
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def memory(server: int) -> dict[int, float]:
    return {pid: rss_mib(pid) for pid in [server, *children(server)]}


def show_memory(label: str, mem: dict[int, float]) -> None:
    per = ", ".join(f"{pid}: {m:.1f}" for pid, m in mem.items())
    print(f"  RSS {label:<6} total {sum(mem.values()):7.1f} MiB ({per})")


async def drive(base: str, seconds: float, concurrency: int, server: int) -> None:
    mix = payloads()
    bodies = {name: httpx.Request("POST", base + path, json=body).content
              for name, (path, body) in mix.items()}
    headers = {"Content-Type": "application/json"}
    key = os.environ.get("BAARDA_API_KEYS", "").split(",")[0].strip()
    if key:
        headers["X-API-Key"] = key
    latencies: dict[str, list[float]] = {name: [] for name in mix}
    errors: dict[str, int] = {}
    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    async with httpx.AsyncClient(base_url=base, limits=limits, timeout=60.0) as client:
        for name, (path, _) in mix.items():                    # warm-up (imports, caches)
            for _ in range(4):
                r = await client.post(path, content=bodies[name], headers=headers)
                r.raise_for_status()
        start_mem = memory(server)
        t_end = time.perf_counter() + seconds
        samples: list[tuple[float, dict[int, float]]] = []

        async def worker(offset: int) -> None:
            i = offset
            while time.perf_counter() < t_end:
                name = MIX[i % len(MIX)]
                i += 7
                t0 = time.perf_counter()
                try:
                    r = await client.post(mix[name][0], content=bodies[name], headers=headers)
                    ok = r.status_code == 200
                    reason = str(r.status_code)
                except httpx.HTTPError as exc:
                    ok, reason = False, type(exc).__name__
                if ok:
                    latencies[name].append(time.perf_counter() - t0)
                else:
                    errors[reason] = errors.get(reason, 0) + 1

        async def monitor() -> None:
            step = max(seconds / 5, 1.0)
            t0 = time.perf_counter()
            while time.perf_counter() + step < t_end:
                await asyncio.sleep(step)
                samples.append((time.perf_counter() - t0, memory(server)))

        t0 = time.perf_counter()
        await asyncio.gather(monitor(), *(worker(k) for k in range(concurrency)))
        elapsed = time.perf_counter() - t0
        end_mem = memory(server)

    every = np.concatenate([np.asarray(v) for v in latencies.values()])
    n_err = sum(errors.values())
    print(f"  requests {every.size + n_err} in {elapsed:.1f} s: "
          f"{every.size / elapsed:.1f} req/s, errors {n_err} {errors or ''}")
    print(f"  latency all          p50 {1e3 * np.percentile(every, 50):7.1f} ms   "
          f"p99 {1e3 * np.percentile(every, 99):7.1f} ms")
    for name, values in latencies.items():
        v = np.asarray(values)
        if v.size:
            print(f"  latency {name:<12} p50 {1e3 * np.percentile(v, 50):7.1f} ms   "
                  f"p99 {1e3 * np.percentile(v, 99):7.1f} ms   ({v.size} requests)")
    show_memory("start", start_mem)
    for t, mem in samples:
        show_memory(f"{t:.0f}s", mem)
    show_memory("end", end_mem)


def main(argv: list[str] | None = None) -> None:
    standalone = Path(sys.argv[0]).name == "load_soak.py"
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0 if standalone else 10.0)
    parser.add_argument("--concurrency", type=int, default=16)
    parser.add_argument("--workers", type=int, default=max(2, os.cpu_count() or 2))
    args = parser.parse_args(argv if standalone or argv is not None else [])
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    print(f"load/soak: {args.workers} uvicorn workers, concurrency {args.concurrency}, "
          f"{args.seconds:g} s; {platform.node()} ({os.cpu_count()} CPUs), "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    server = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "app.main:app", "--host", "127.0.0.1", "--port",
         str(port), "--workers", str(args.workers), "--log-level", "warning",
         "--no-access-log"], cwd=ROOT)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(base + "/v1/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if server.poll() is not None or time.monotonic() > deadline:
                raise SystemExit("the server did not start")
            time.sleep(0.2)
        time.sleep(1.0)                                  # let every worker finish importing
        asyncio.run(drive(base, args.seconds, args.concurrency, server.pid))
    finally:
        server.terminate()
        try:
            server.wait(timeout=15)
        except subprocess.TimeoutExpired:
            server.kill()


if __name__ == "__main__":
    main()

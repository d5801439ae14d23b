"""Batches (``POST /v1/batch``, app/batch.py, engine/executors.py): n small items (alternately a
12-point circle fit and a 10-observation straight-line adjustment, each fully diagnosed) through
one batch request with the inline executor, the local process pool and a Dask LocalCluster,
against a loop of n single HTTP requests (one keep-alive connection) to a live uvicorn server.

Every configuration is its own uvicorn process on loopback (one worker, the executor chosen by
BAARDA_BATCH_EXECUTOR / BAARDA_BATCH_WORKERS / BAARDA_DASK_SCHEDULER, as an operator sets it);
the Dask LocalCluster (2 worker processes, 1 thread each) runs in this process. Printed:
throughput (items/s) and wall time per item, including the transfer and parsing of the answer
document; the server's own ``elapsed_seconds``; the ratio to the single-request loop; and,
separately, the start costs: the process pool's first batch (spawning the workers, each
importing the app) minus a warm one, the LocalCluster start, and the Dask workers' first
batch minus a warm one. The driver, the server and the workers share the machine's cores
(2 here), so the pool and Dask can gain at most that factor. Asserts nothing.

Run: .venv/bin/python bench/batch_executors.py [n ...] [--workers W]   (default 200 1000, W = 2)"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def items(n: int, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        if i % 2 == 0:
            t = rng.uniform(0, 2 * np.pi, 12)
            c, r = rng.uniform(-5, 5, 2), rng.uniform(1, 3)
            P = np.c_[c[0] + r * np.cos(t), c[1] + r * np.sin(t)] + rng.normal(0, 0.01, (12, 2))
            body = {"points": P.round(5).tolist(), "covariance": {"sigma": 0.01}}
            out.append({"id": i, "path": "/v1/fit/circle2d", "body": body})
        else:
            x = np.arange(10.0)
            y = 2.0 + 0.35 * x + rng.normal(0, 0.05, 10)
            body = {"design_matrix": [[1.0, v] for v in x], "observations": y.round(5).tolist(),
                    "covariance": {"sigma": 0.05}}
            out.append({"id": i, "path": "/v1/adjust/linear", "body": body})
    return out


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """uvicorn serving app.main:app in a subprocess with the given BAARDA_* environment."""

    def __init__(self, env: dict[str, str]) -> None:
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        full = {**os.environ, **env}
        for key in ("BAARDA_BATCH_EXECUTOR", "BAARDA_BATCH_WORKERS", "BAARDA_DASK_SCHEDULER"):
            if key not in env:
                full.pop(key, None)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "app.main:app", "--host", "127.0.0.1", "--port",
             str(self.port), "--log-level", "warning", "--no-access-log"], cwd=ROOT, env=full)
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(self.base + "/v1/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise SystemExit("the server did not start")
            time.sleep(0.1)
        self.client = httpx.Client(base_url=self.base, timeout=600)

    def batch(self, its: list[dict]) -> tuple[float, dict]:
        t0 = time.perf_counter()
        r = self.client.post("/v1/batch", json={"items": its})
        doc = r.json()
        dt = time.perf_counter() - t0
        if r.status_code != 200 or doc["ok"] != len(its):
            raise SystemExit(f"batch failed: {r.status_code} {str(doc)[:300]}")
        return dt, doc

    def loop(self, its: list[dict]) -> float:
        t0 = time.perf_counter()
        for it in its:
            r = self.client.post(it["path"], json=it["body"])
            r.json()
            if r.status_code != 200:
                raise SystemExit(f"{it['path']} answered {r.status_code}: {r.text[:300]}")
        return time.perf_counter() - t0

    def close(self) -> None:
        """Stop the server and whatever it started. uvicorn re-raises SIGTERM after its
        shutdown, so the app's atexit hook that closes the process pool never runs and the
        pool's workers would stay behind (orphaned, ppid 1): they are ended here by pid."""
        import psutil

        self.client.close()
        children = psutil.Process(self.proc.pid).children(recursive=True)
        self.proc.terminate()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        for child in children:
            with contextlib.suppress(psutil.NoSuchProcess):
                child.terminate()
        psutil.wait_procs(children, timeout=10)


def start_cost(server: Server, n_first: int) -> tuple[float, float]:
    """First batch (executor started, workers import the app) and a warm one of the same size."""
    its = items(n_first, seed=7)
    first, _ = server.batch(its)
    warm, _ = server.batch(its)
    return first, warm


def row(label: str, n: int, wall: float, server_s: float | None, loop_s: float | None) -> None:
    srv = f"{server_s:8.2f}" if server_s is not None else f"{'':>8}"
    ratio = f"{loop_s / wall:6.2f}×" if loop_s else ""
    print(f"{n:>5} {label:<34} {wall:8.2f} {srv} {n / wall:8.1f} {1e3 * wall / n:8.2f}   {ratio}")


def main(sizes: list[int], workers: int) -> None:
    print(f"/v1/batch: n items (circle fits, 12 points / line adjustments, 10 observations), "
          f"pool and Dask with {workers} workers; {os.cpu_count()} CPUs; load average "
          f"{os.getloadavg()[0]:.2f} at the start")
    header = (f"{'n':>5} {'how':<34} {'wall s':>8} {'server s':>8} {'items/s':>8} "
              f"{'ms/item':>8}   speed-up vs the loop")
    loops: dict[int, float] = {}
    starts: list[str] = []

    server = Server({"BAARDA_BATCH_EXECUTOR": "inline"})
    try:
        server.loop(items(20, seed=9))                       # warm-up
        server.batch(items(20, seed=9))
        print(header)
        for n in sizes:
            its = items(n)
            loops[n] = server.loop(its)
            row("loop of single requests", n, loops[n], None, None)
            wall, doc = server.batch(its)
            row("batch, inline executor", n, wall, doc["elapsed_seconds"], loops[n])
    finally:
        server.close()

    server = Server({"BAARDA_BATCH_EXECUTOR": "process", "BAARDA_BATCH_WORKERS": str(workers)})
    try:
        first, warm = start_cost(server, 2 * workers)
        starts.append(f"process pool ({workers} workers): first batch of {2 * workers} items "
                      f"{first:.2f} s, warm {warm:.3f} s → start cost {first - warm:.2f} s")
        for n in sizes:
            wall, doc = server.batch(items(n))
            row(f"batch, process pool ({workers})", n, wall, doc["elapsed_seconds"], loops[n])
    finally:
        server.close()

    os.environ["PYTHONPATH"] = os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])   # the workers import app
    from distributed import LocalCluster

    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    t_cluster = time.perf_counter() - t0
    server = Server({"BAARDA_BATCH_EXECUTOR": "dask",
                     "BAARDA_DASK_SCHEDULER": cluster.scheduler_address})
    try:
        first, warm = start_cost(server, 2 * workers)
        starts.append(f"Dask LocalCluster ({workers} worker processes): cluster start "
                      f"{t_cluster:.2f} s; first batch of {2 * workers} items {first:.2f} s, "
                      f"warm {warm:.3f} s → worker start (client connection, app import) "
                      f"{first - warm:.2f} s")
        for n in sizes:
            wall, doc = server.batch(items(n))
            row(f"batch, Dask LocalCluster ({workers})", n, wall, doc["elapsed_seconds"],
                loops[n])
    finally:
        server.close()
        cluster.close()
    print("start costs (not in the rows above):")
    for s in starts:
        print("  " + s)
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    args = sys.argv[1:]
    w = 2
    if "--workers" in args:
        i = args.index("--workers")
        w = int(args[i + 1])
        del args[i:i + 2]
    main([int(a) for a in args] or [200, 1000], w)

"""Start-up work that would otherwise fall on the first request: the compiled selected
inversion of the sparse network solver (numba, ``engine/sparse/takahashi.py``), the
compiled kernels of the keypoint matching (``engine/matching/lsm_kernels.py``) and those of the
point-model fits (``engine/linearity_kernels.py``, ``engine/gauss_helmert_kernels.py``,
``engine/models/circle2d_kernels.py``, ``engine/models/ellipse2d_kernels.py``,
``engine/models/homography_kernels.py``).

numba compiles on first call and keeps the machine code in its on-disk cache
(``__pycache__`` beside the source, or ``NUMBA_CACHE_DIR``): the first call ever compiles
(about 15–20 s on a 2-core machine), later processes load the cache (about 1–2 s). ``make venv``
and ``make run`` compile once at install (``python -m app.warmup``); the service warms up again
at start in a background thread, so that a first sparse network does not wait for it
(``BAARDA_WARM_UP=0`` turns that off, as the tests do).

The serving process itself computes the small requests of the fast paths (app/workers.py): at
start, before it accepts connections, it serves a 404 (FastAPI builds the state of every route
at the first match, ~0.5 s) and the first stored example of every fast-path endpoint through
the app (``serve_examples``: the point-model kernels, the test levels, every code path of a
small fit run once), then freezes the heap it has built (``freeze_heap``); every worker does
the same when it starts (app/workers.py, ``warm``). The first request after start is then
as fast as the next ones (docs/performance.md)."""

from __future__ import annotations

import gc
import os
import threading
import time
from typing import Any

import orjson

from schemas.network import QUADRILATERAL_EXAMPLE, NetworkRequest


def warm_up() -> float:
    """Solve the quadrilateral example network on the sparse path (every compiled kernel of
    the selected inversion runs once) and run the matching and point-model kernels once;
    returns the seconds it took."""
    from engine import gauss_helmert_kernels, linearity_kernels
    from engine.matching import lsm_kernels
    from engine.models import circle2d_kernels, ellipse2d_kernels, homography_kernels

    from .routers.network import solve_network  # lazily: the router imports the engine
    from .settings import Settings

    started = time.perf_counter()
    lsm_kernels.warm_up()
    linearity_kernels.warm_up()
    ellipse2d_kernels.warm_up()
    circle2d_kernels.warm_up()
    gauss_helmert_kernels.warm_up()
    homography_kernels.warm_up()
    request = NetworkRequest.model_validate({**QUADRILATERAL_EXAMPLE, "solver": "sparse"})
    doc = solve_network(request, Settings())
    if doc["solver"]["path"] != "sparse":            # the warm-up must reach the kernels
        raise RuntimeError(f"warm-up took the {doc['solver']['path']} path")
    return time.perf_counter() - started


NOT_FOUND_PATH = b"/v1/warm-up/not-found"
"""Requested once at start: a 404 is matched against every route (FastAPI builds their state)."""
JSON = [(b"content-type", b"application/json")]


def example_requests(app: Any) -> list[tuple[bytes, str, bytes]]:
    """(path, method, body) of the warm-up: the 404, then the first stored example
    (``openapi_examples``) of every fast-path endpoint of ``app``."""
    from .report.negotiation import api_routes
    from .workers import FAST_PATHS

    requests = [(NOT_FOUND_PATH, "GET", b"")]
    for route in api_routes(app.routes):
        params = route.dependant.body_params
        if route.path in FAST_PATHS and "POST" in route.methods and params:
            examples = params[0].field_info.openapi_examples or {}
            first = next(iter(examples.values()), None)
            if first is not None:
                requests.append((route.path.encode("ascii"), "POST",
                                 orjson.dumps(first["value"])))
    return requests


async def serve_examples(app: Any) -> float:
    """``example_requests`` served by ``app`` on the running loop (its lifespan); returns
    the seconds it took. The answers are discarded."""
    from .inprocess import LocalTransport

    started = time.perf_counter()
    transport = LocalTransport(app)
    keys = app.state.settings.api_keys        # past the API key check, when there is one
    headers = [*JSON, (b"x-api-key", keys[0].encode("latin-1"))] if keys else JSON
    for path, method, body in example_requests(app):
        await transport.post_async(path, b"", headers, body, method)
    return time.perf_counter() - started


def serve_examples_sync(transport: Any) -> None:
    """``example_requests`` served through ``transport`` (an ``app.inprocess.LocalTransport``,
    in a worker process: on the calling thread's loop)."""
    for path, method, body in example_requests(transport.app):
        transport.post(path, b"", JSON, body, method)


def freeze_heap() -> None:
    """The objects alive after start-up (modules, the app, caches: ~2·10⁵) moved out of the
    cyclic garbage collector's reach (``gc.freeze``): a full collection no longer rescans
    them (0.1–0.2 s of CPU each on this machine, a pause of every request in flight), and
    forked workers keep sharing their pages."""
    gc.collect()
    gc.freeze()


def enabled() -> bool:
    return os.environ.get("BAARDA_WARM_UP", "1").strip().lower() not in ("0", "false", "no")


def start_in_background() -> threading.Thread | None:
    """``warm_up`` in a daemon thread (the service answers meanwhile); None when disabled."""
    if not enabled():
        return None
    def warm_and_freeze() -> None:
        warm_up()
        freeze_heap()

    thread = threading.Thread(target=warm_and_freeze, name="baarda-warm-up", daemon=True)
    thread.start()
    return thread


if __name__ == "__main__":
    print(f"baarda warm-up: the sparse network solver, the matching and the point-model "
          f"kernels are compiled "
          f"({warm_up():.1f} s)")

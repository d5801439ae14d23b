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
(``BAARDA_WARM_UP=0`` turns that off, as the tests do)."""

from __future__ import annotations

import os
import threading
import time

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


def enabled() -> bool:
    return os.environ.get("BAARDA_WARM_UP", "1").strip().lower() not in ("0", "false", "no")


def start_in_background() -> threading.Thread | None:
    """``warm_up`` in a daemon thread (the service answers meanwhile); None when disabled."""
    if not enabled():
        return None
    thread = threading.Thread(target=warm_up, name="baarda-warm-up", daemon=True)
    thread.start()
    return thread


if __name__ == "__main__":
    print(f"baarda warm-up: the sparse network solver, the matching and the point-model "
          f"kernels are compiled "
          f"({warm_up():.1f} s)")

"""The baarda web service: ``uvicorn app.main:app``."""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import Depends, FastAPI

from . import examples, problems, routers, security, warmup, workers
from .limits import BodySizeLimitMiddleware
from .report.negotiation import advertise_html, remember_request
from .responses import ORJSONResponse
from .settings import Settings
from .strict_json import StrictJSONMiddleware, install_openapi_bounds

DESCRIPTION = """Estimation with self-diagnosis: post observations, their uncertainty and a
model; get the estimated parameters with both covariance matrices (theoretical, σ0² = 1, and
empirical, scaled by the estimated variance factor) and the self-diagnosis of W. Baarda and
W. Förstner: variance factor test, redundancy numbers, outlier tests, estimated errors,
minimal detectable biases and sensitivity factors.

Conventions: residuals v = fitted − observed; test statistic z = −v/σ_v; δ0 = 4.13 by default
(α0 = 0.001, β0 = 0.8); angles in radians. Errors are RFC 9457 `application/problem+json`
documents with a stable `code` and the JSON path of the offending field.

Every estimation endpoint also answers `Accept: text/html` with a self-contained HTML quality
report of its result (the charts of Förstner's lecture notes, Fig. 6.2, flagged observations);
`POST /v1/report` renders a stored result document the same way."""


# every module of app/routers that defines ``router`` is served (health first for the docs)
ROUTER_MODULES = sorted(
    (m.name for m in pkgutil.iter_modules(routers.__path__)
     if m.name != "common"), key=lambda n: (n != "health", n != "adjust", n != "fit", n))


def _version() -> str:
    from baarda.version import __version__  # the one place (pyproject.toml reads it too)
    return __version__


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Start the supervised computation workers (app/workers.py) and serve the fast paths'
    examples once (app/warmup.py: the first request is as fast as the next); on shutdown stop
    the workers and the batch executors (uvicorn re-raises SIGTERM after its shutdown, so
    ``atexit`` alone would leave them orphaned)."""
    workers.start(app)
    if warmup.enabled():        # the fast paths' first request as fast as the next ones
        await warmup.serve_examples(app)
        warmup.freeze_heap()
    if workers.serving(app) is None:   # no workers: numba's sparse kernels warm up here
        warmup.start_in_background()   # (app/warmup.py); the workers' fork server warms them itself
    try:
        yield
    finally:
        workers.stop(app)
        from .batch import close_executors  # lazily: app.batch builds apps in its workers
        close_executors()


def create_app(settings: Settings | None = None) -> FastAPI:
    """A configured app; ``settings`` default to the environment (``BAARDA_*``)."""
    # docs_url/redoc_url None: /docs and /redoc are served with local assets (routers/page.py)
    app = FastAPI(title="baarda", version=_version(), description=DESCRIPTION,
                  docs_url=None, redoc_url=None,
                  default_response_class=ORJSONResponse, lifespan=lifespan,
                  dependencies=[Depends(remember_request)])      # Accept: text/html → report
    app.state.settings = settings or Settings.from_env()
    problems.install(app)
    app.add_middleware(StrictJSONMiddleware)        # duplicate keys, surrogates, magnitudes
    app.add_middleware(workers.WorkerMiddleware, fastapi_app=app)   # computations → workers
    app.add_middleware(BodySizeLimitMiddleware, settings=lambda: app.state.settings)
    security.install(app, app.state.settings)   # API key, CORS, security headers (outermost)
    for name in ROUTER_MODULES:
        app.include_router(importlib.import_module(f"{routers.__name__}.{name}").router)
    advertise_html(app)         # text/html (the quality report) on every estimation route
    examples.install(app)       # stored example responses (schemas/examples/) in /openapi.json
    install_openapi_bounds(app)     # app/strict_json.py's bounds in every request schema
    return app


app = create_app()

"""Content negotiation of the estimation endpoints: ``Accept: text/html`` answers the HTML
quality report instead of the JSON document (errors stay ``application/problem+json``).

The app-wide dependency ``remember_request`` keeps the current request in a context variable,
so ``app.routers.common.estimate`` (called by every estimation router) can see the Accept
header and the request body (the points of the catalog pictures) without a change to the
routers' signatures."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextvars import ContextVar
from typing import Any

from fastapi import FastAPI, Request
from fastapi.routing import APIRoute

from schemas.common import SENT_AS
from schemas.network import NetworkResponse
from schemas.result import EstimationResponse

HTML = "text/html"
HTML_DESCRIPTION = ("The estimation document (`application/json`), or with `Accept: text/html`"
                    " the self-contained HTML quality report of it (the same as posting the "
                    "document to `/v1/report`).")

REPORTED = (EstimationResponse, NetworkResponse)
"""Response models of the routes that answer the HTML report (and advertise it)."""

_request: ContextVar[Request | None] = ContextVar("baarda_request", default=None)


async def remember_request(request: Request) -> None:
    """App-wide dependency: the current request for ``estimate`` (an async dependency runs
    in the endpoint's own context, so the variable is visible there). It also forgets the
    deprecated field names of an earlier request (``schemas.common.SENT_AS``): the body is
    validated after the dependencies, in this context."""
    _request.set(request)
    SENT_AS.set(None)


def current_request() -> Request | None:
    return _request.get()


def _quality(accept: str, types: tuple[str, ...]) -> float:
    """Largest q of the media ranges of ``accept`` naming one of ``types`` (RFC 9110
    §12.5.1; ranges with wildcards count only where ``types`` lists them)."""
    best = 0.0
    for part in accept.split(","):
        media, *params = (p.strip() for p in part.split(";"))
        if media.lower() not in types:
            continue
        q = 1.0
        for p in params:
            key, _, value = p.partition("=")
            if key.strip().lower() == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 0.0
        best = max(best, q)
    return best


def prefers_html(accept: str | None) -> bool:
    """Whether ``accept`` prefers HTML to JSON: text/html (or application/xhtml+xml) with a
    larger q than application/json, application/* and */* (a tie keeps JSON)."""
    if not accept:
        return False
    html = _quality(accept, (HTML, "application/xhtml+xml"))
    json_q = _quality(accept, ("application/json", "application/*", "*/*"))
    return html > 0 and html > json_q


def is_estimation_route(request: Request) -> bool:
    route = request.scope.get("route")
    model = getattr(route, "response_model", None)
    return isinstance(model, type) and issubclass(model, REPORTED)


async def html_wanted(request: Request | None) -> tuple[bool, dict | None]:
    """Whether this request asks for the HTML report of an estimation endpoint, and its JSON
    body (None when it is not an object)."""
    if request is None or not prefers_html(request.headers.get("accept")) \
            or not is_estimation_route(request):
        return False, None
    try:
        body: Any = json.loads(await request.body())
    except (ValueError, UnicodeDecodeError):
        body = None
    return True, body if isinstance(body, dict) else None


def api_routes(routes) -> Iterator[APIRoute]:
    """Every ``APIRoute`` in ``routes``, included routers flattened."""
    for route in routes:
        if isinstance(route, APIRoute):
            yield route
        elif hasattr(route, "original_router"):        # an included router (FastAPI ≥ 0.16x)
            yield from api_routes(route.original_router.routes)
        elif hasattr(route, "routes"):
            yield from api_routes(route.routes)


def advertise_html(app: FastAPI) -> None:
    """Document ``text/html`` as the second 200 media type of every estimation route."""
    for route in api_routes(app.routes):
        if isinstance(route.response_model, type) \
                and issubclass(route.response_model, REPORTED):
            ok = dict(route.responses.get(200, {}))     # the dicts are shared: copy them
            ok.setdefault("description", HTML_DESCRIPTION)
            ok["content"] = {**ok.get("content", {}), HTML: {"schema": {"type": "string"}}}
            route.responses = {**route.responses, 200: ok}

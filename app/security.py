"""Security: optional API-key authentication, CORS, and security headers on every response.

- **API keys** (``BAARDA_API_KEYS`` comma-separated and/or ``BAARDA_API_KEYS_FILE``, one key a
  line): when any key is configured, every request outside ``OPEN_PATHS`` needs the header
  ``X-API-Key`` with one of them, else 401 ``unauthorized`` (problem+json). Keys are compared
  in constant time (``hmac.compare_digest``), and every configured key is compared, so the
  answer time tells nothing about which key nearly matched. No key configured: no check.
- **CORS** (``BAARDA_CORS_ORIGINS``, comma-separated origins, ``*`` for any): Starlette's
  CORSMiddleware; off when unset. Preflight (``OPTIONS``) requests need no key.
- **Headers** on every response, errors included: ``X-Content-Type-Options: nosniff``,
  ``Referrer-Policy: no-referrer``, ``X-Frame-Options: SAMEORIGIN`` and, where the route set no
  policy of its own, ``Content-Security-Policy: frame-ancestors 'self'``. The browser page shows
  its report in a ``srcdoc`` iframe of the same page, which framing rules do not restrict.
"""

from __future__ import annotations

import hmac
from collections.abc import Callable

from fastapi import FastAPI
from starlette.datastructures import Headers, MutableHeaders
from starlette.middleware.cors import CORSMiddleware
from starlette.requests import Request
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .problems import problem, unhandled_error_handler
from .settings import Settings

API_KEY_HEADER = "X-API-Key"

# open without a key: liveness/version (load balancers), the browser page and its assets, and
# the API description (it holds no data). Everything else, the estimation endpoints, needs one.
OPEN_PATHS = frozenset({"/", "/index.html", "/v1/health", "/v1/version", "/openapi.json",
                        "/docs", "/docs/oauth2-redirect", "/redoc"})
OPEN_PREFIXES = ("/static/",)

SECURITY_HEADERS = {
    "x-content-type-options": "nosniff",
    "referrer-policy": "no-referrer",
    "x-frame-options": "SAMEORIGIN",
}
DEFAULT_CSP = "frame-ancestors 'self'"


def is_open(path: str) -> bool:
    """Whether ``path`` is served without an API key."""
    return path in OPEN_PATHS or path.startswith(OPEN_PREFIXES)


def key_accepted(given: str | None, keys: tuple[str, ...]) -> bool:
    """Constant-time check of ``given`` against every configured key (no early exit)."""
    if given is None:
        return False
    candidate = given.encode("utf-8", "surrogateescape")
    accepted = False
    for key in keys:
        accepted |= hmac.compare_digest(candidate, key.encode("utf-8"))
    return accepted


class APIKeyMiddleware:
    """401 ``unauthorized`` for requests without a configured ``X-API-Key`` (when keys are
    configured at all); open paths and CORS preflights pass."""

    def __init__(self, app: ASGIApp, settings: Callable[[], Settings]) -> None:
        self.app = app
        self.settings = settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        keys = self.settings().api_keys
        if scope["type"] != "http" or not keys or is_open(scope["path"]) \
                or scope["method"] == "OPTIONS":
            await self.app(scope, receive, send)
            return
        given = None
        for name, value in scope.get("headers", ()):
            if name == b"x-api-key":
                given = value.decode("latin-1")
                break
        if key_accepted(given, keys):
            await self.app(scope, receive, send)
            return
        detail = (f"a valid API key is required in the {API_KEY_HEADER} header"
                  if given is None else f"the API key in the {API_KEY_HEADER} header is not valid")
        response = problem(Request(scope), 401, "unauthorized", detail, header=API_KEY_HEADER,
                           headers={"WWW-Authenticate": f'ApiKey header="{API_KEY_HEADER}"'})
        await response(scope, receive, send)


class SecurityHeadersMiddleware:
    """Adds ``SECURITY_HEADERS`` (and a default frame-ancestors CSP) to every HTTP response,
    keeping any value a route set itself; unhandled errors become the generic 500 here."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        started = False

        async def send_with_headers(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                headers = MutableHeaders(scope=message)
                for name, value in SECURITY_HEADERS.items():
                    if name not in headers:
                        headers[name] = value
                if "content-security-policy" not in headers:
                    headers["content-security-policy"] = DEFAULT_CSP
            await send(message)

        try:
            await self.app(scope, receive, send_with_headers)
        except Exception as exc:
            # an error no handler took would reach Starlette's ServerErrorMiddleware, outside
            # this one (a 500 without these headers): answer the generic 500 here (logged,
            # no internals in the response)
            if started:
                raise
            response = await unhandled_error_handler(Request(scope), exc)
            await response(scope, receive, send_with_headers)


class ProblemCORSMiddleware(CORSMiddleware):
    """Starlette's CORS, with a refused preflight answered as problem+json (400
    ``cors_refused``, naming what was refused) instead of plain text."""

    def preflight_response(self, request_headers: Headers) -> Response:
        response = super().preflight_response(request_headers)
        if response.status_code != 400:
            return response
        refused = response.body.decode("latin-1").removeprefix("Disallowed CORS ")
        doc = problem(None, 400, "cors_refused",
                      f"the CORS preflight is refused: its {refused} is not allowed "
                      "(BAARDA_CORS_ORIGINS)", refused=refused.split(", "))
        for name, value in response.headers.items():
            if name.lower() not in ("content-length", "content-type"):
                doc.headers[name] = value
        return doc


def install(app: FastAPI, settings: Settings) -> None:
    """Add the middlewares, innermost first: API key, CORS (so a 401 carries CORS headers
    and preflights are answered before the key check), security headers (outermost)."""
    app.add_middleware(APIKeyMiddleware, settings=lambda: app.state.settings)
    if settings.cors_origins:
        origins = list(settings.cors_origins)
        app.add_middleware(ProblemCORSMiddleware, allow_origins=origins,
                           allow_methods=["GET", "POST", "OPTIONS"],
                           allow_headers=["Content-Type", "Accept", API_KEY_HEADER],
                           expose_headers=["WWW-Authenticate"], max_age=600)
    app.add_middleware(SecurityHeadersMiddleware)

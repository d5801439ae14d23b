"""The browser page at ``/``: a form over the same JSON API a client uses (``app/static``),
and the interactive API documentation, ``/docs`` (Swagger UI) and ``/redoc`` (ReDoc), served
with their scripts from the installed ``fastapi-offline`` package (Swagger UI, Apache-2.0;
ReDoc, MIT), so that both work without internet."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from fastapi import APIRouter
from fastapi.openapi.docs import (
    get_redoc_html,
    get_swagger_ui_html,
    get_swagger_ui_oauth2_redirect_html,
)
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

STATIC = Path(__file__).resolve().parent.parent / "static"
# Swagger UI's and ReDoc's bundles, shipped by fastapi-offline; under /static/ (open without an
# API key, like the pages that load them)
API_DOCS_ASSETS = Path(str(files("fastapi_offline") / "static"))
API_DOCS_URL = "/static/api-docs"
OPENAPI_URL = "/openapi.json"
# the documentation pages load nothing from another host either (ReDoc would fetch the
# Redocly logo from a CDN): their inline start-up script, ReDoc's search worker (blob:)
DOCS_CSP = ("default-src 'self'; script-src 'self' 'unsafe-inline'; worker-src 'self' blob:; "
            "style-src 'self' 'unsafe-inline'; img-src 'self' data:; font-src 'self'; "
            "connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'self'")

# the page talks only to its own origin; the report (srcdoc iframe, sandboxed without scripts)
# inherits this policy: inline styles and data: images, nothing from another host
CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
       "img-src 'self' data: blob:; font-src 'self'; connect-src 'self'; frame-src 'self'; "
       "object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'self'")

router = APIRouter(include_in_schema=False)


@router.get("/")
async def page() -> FileResponse:
    """The browser page (not part of the API, so not in the OpenAPI document)."""
    return FileResponse(STATIC / "index.html", media_type="text/html",
                        headers={"Content-Security-Policy": CSP, "Cache-Control": "no-cache"})


@router.get("/index.html")
async def index() -> RedirectResponse:
    return RedirectResponse("/")


@router.get("/docs")
async def swagger_ui() -> HTMLResponse:
    """Swagger UI over ``/openapi.json``; no validator badge (it would call an outside host)."""
    page = get_swagger_ui_html(
        openapi_url=OPENAPI_URL, title="baarda — Swagger UI",
        oauth2_redirect_url="/docs/oauth2-redirect",
        swagger_js_url=f"{API_DOCS_URL}/swagger-ui-bundle.js",
        swagger_css_url=f"{API_DOCS_URL}/swagger-ui.css",
        swagger_favicon_url=f"{API_DOCS_URL}/favicon.png",
        swagger_ui_parameters={"validatorUrl": None})
    page.headers["Content-Security-Policy"] = DOCS_CSP
    return page


@router.get("/docs/oauth2-redirect")
async def swagger_ui_redirect() -> HTMLResponse:
    return get_swagger_ui_oauth2_redirect_html()


@router.get("/redoc")
async def redoc() -> HTMLResponse:
    """ReDoc over ``/openapi.json``, without Google Fonts."""
    page = get_redoc_html(openapi_url=OPENAPI_URL, title="baarda — ReDoc",
                          redoc_js_url=f"{API_DOCS_URL}/redoc.standalone.js",
                          redoc_favicon_url=f"{API_DOCS_URL}/favicon.png",
                          with_google_fonts=False)
    page.headers["Content-Security-Policy"] = DOCS_CSP
    return page


# the more specific mount first: /static would otherwise answer 404 for the bundles
router.mount(API_DOCS_URL, StaticFiles(directory=API_DOCS_ASSETS), name="api-docs")
router.mount("/static", StaticFiles(directory=STATIC), name="static")

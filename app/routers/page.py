"""The browser page at ``/``: a form over the same JSON API a client uses (``app/static``)."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

STATIC = Path(__file__).resolve().parent.parent / "static"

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


router.mount("/static", StaticFiles(directory=STATIC), name="static")

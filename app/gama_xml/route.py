"""GNU Gama's formats on ``POST /v1/adjust/network``: a request with
``Content-Type: application/xml`` (or ``text/xml``) is a gama-local input document, converted
(``reader.read_gama``) into the JSON request, checked as every JSON body (``strict_json``) and
validated by the route's schema as it is; ``Accept: application/xml`` answers a 200 in
gama-local's adjustment XML (``writer.write_gama``). Errors stay RFC 9457 problem+json."""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from typing import Any

import anyio
import orjson
from fastapi.routing import APIRoute
from starlette.requests import Request
from starlette.responses import Response

from engine.errors import InvalidInput
from schemas.network import network_rows

from ..problems import ProblemError
from ..serialize import gc_paused
from ..strict_json import OFF_LOOP_BYTES, PreparsedRequest, check, replayed
from .reader import GamaContext, read_gama
from .writer import context_from_request, write_gama

XML_TYPES = frozenset({"application/xml", "text/xml"})

GAMA_EXAMPLE = ('<?xml version="1.0"?><gama-local xmlns="http://www.gnu.org/software/gama/'
                'gama-local"><network><parameters sigma-apr="2"/><points-observations>'
                '<point id="A" z="100" fix="z"/><point id="B" adj="z"/><height-differences>'
                '<dh from="A" to="B" val="1.2" dist="0.25"/><dh from="B" to="A" val="-1.203" '
                'dist="0.25"/></height-differences></points-observations></network>'
                '</gama-local>')
OPENAPI_EXTRA = {
    "requestBody": {"content": {"application/xml": {
        "schema": {"type": "string", "maxLength": 50_000_000,
                   "description": "A gama-local input document (GNU Gama's .gkf schema)."},
        "example": GAMA_EXAMPLE}}},
    "responses": {"200": {"content": {"application/xml": {
        "schema": {"type": "string", "description": "With `Accept: application/xml`: the "
                   "answer in gama-local's adjustment XML schema."}}}}}}
"""The XML content types of the route in the OpenAPI document (``openapi_extra``)."""


def _media(value: str | None) -> str:
    return (value or "").split(";")[0].strip().lower()


def wants_xml(accept: str | None) -> bool:
    """Whether ``Accept`` names XML before (or without) JSON."""
    types = [_media(part) for part in (accept or "").split(",")]
    for t in types:
        if t in XML_TYPES:
            return True
        if t in ("application/json", "application/problem+json", "text/html"):
            return False
    return False


async def _as_json(request: Request) -> tuple[Request, dict[str, Any], GamaContext]:
    body = await request.body()
    spec, ctx = await anyio.to_thread.run_sync(read_gama, body)
    errors, _more = check(spec)
    if errors:
        first = errors[0]
        raise ProblemError(422, "validation_error", f"the gama-local document converts to a "
                           f"request the service refuses: {first['path']}: {first['detail']}",
                           errors=errors)
    return _json_request(request, spec), spec, ctx


def _json_request(request: Request, spec: dict[str, Any]) -> Request:
    payload = orjson.dumps(spec)
    headers = [(k, v) for k, v in request.scope["headers"]
               if k not in (b"content-type", b"content-length")]
    headers += [(b"content-type", b"application/json"),
                (b"content-length", str(len(payload)).encode())]
    scope = {**request.scope, "headers": headers, "baarda.json": spec}
    return PreparsedRequest(scope, replayed(payload, request.receive))


class GamaXMLRoute(APIRoute):
    """Route class of the network router: XML in (gama-local input), XML out on request."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def route(request: Request) -> Response:
            # the body StrictJSONMiddleware decoded (not a second decode); a large one
            # validated, computed and serialised with the cyclic GC paused (its 10⁶ small
            # containers are acyclic: the collector's full passes would cost as much again)
            request = PreparsedRequest(request.scope, request.receive)
            if int(request.headers.get("content-length") or 0) > OFF_LOOP_BYTES:
                with gc_paused():
                    return await _route(request)
            return await _route(request)

        async def _route(request: Request) -> Response:
            spec: dict[str, Any] | None = None
            ctx: GamaContext | None = None
            if request.method == "POST" and _media(request.headers.get("content-type")) \
                    in XML_TYPES:
                request, spec, ctx = await _as_json(request)
            xml = wants_xml(request.headers.get("accept"))
            if xml and spec is None:
                try:
                    spec = orjson.loads(await request.body())
                except orjson.JSONDecodeError:
                    spec = None
            try:
                response = await handler(request)
            except InvalidInput as e:
                if ctx is None or spec is None or "datum" not in spec or e.path != ("datum",):
                    raise
                # Gama's constrained coordinates define the datum of a free network only:
                # where the fixed points leave no defect they are ordinary unknowns
                spec = {k: v for k, v in spec.items() if k != "datum"}
                ctx.constrained = set()
                response = await handler(_json_request(request, spec))
            if not xml or response.status_code != 200 or spec is None or \
                    not response.media_type or "json" not in response.media_type:
                return response
            doc = network_rows(orjson.loads(response.body))     # either options.layout
            context = ctx or context_from_request(spec)
            text = await anyio.to_thread.run_sync(write_gama, doc, spec, context)
            return Response(text.encode("utf-8"), media_type="application/xml",
                            headers={"Vary": "Accept"})

        return route

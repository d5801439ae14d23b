"""The JSON a request body may hold, checked once before the schema sees it
(``StrictJSONMiddleware``): what pydantic cannot see, or sees too late.

- **Duplicate keys** (``{"sigma": 1, "sigma": 2}``): the client meant one of them; 422.
- **Lone UTF-16 surrogates** (``"\\ud800"``): not Unicode, so no answer could echo them; 422.
- **NUL characters** in strings, and strings longer than ``MAX_STRING_CHARS`` (names,
  labels; images and formulas, ``LONG_STRINGS``, have their own bounds); 422.
- **Integers** beyond 64 bits (thousands of digits included); 422 with their size.
- **Numbers** of extreme magnitude: every number must be 0 or of magnitude in
  [``MIN_MAGNITUDE``, ``MAX_MAGNITUDE``]: products of a few such numbers (weights, normal
  equations, propagated covariances) then stay finite in floating point, so a 200 never
  carries an overflow (``/v1/report``, which renders a result document, is exempt).
- **Compressed bodies** (``Content-Encoding``, or the gzip magic bytes): 415, plainly said.

At most ``MAX_ERRORS`` errors are listed (``errors_truncated``: how many more); the walk stops
there. Bodies above ``OFF_LOOP_BYTES`` are decoded in a worker thread, not on the event loop;
routes of ``PreparsedJSONRoute`` (``/v1/batch``) take that decoded body as it is.
Malformed JSON is left to FastAPI (400 ``malformed_json`` with line and column)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Coroutine
from typing import Any

import anyio
from fastapi.routing import APIRoute
from starlette.requests import Request
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from schemas.common import MAX_MAGNITUDE

from .problems import field_error, problem

MIN_MAGNITUDE = 1e-50           # MAX_MAGNITUDE: schemas/common.py (in the OpenAPI schema)
MAX_INTEGER = 2 ** 63 - 1
MAX_ERRORS = 50
MAX_STRING_CHARS = 10_000
LONG_STRINGS = frozenset({"png_base64", "model", "expression", "constraint"})
"""Keys whose strings may be longer: images (bounded by the body size) and formulas (whose
parser has its own limit, with its own message)."""
OFF_LOOP_BYTES = 64 * 1024
EXEMPT_MAGNITUDE = frozenset({"/v1/report"})
"""Paths whose numbers are not bounded in magnitude (documents, not problems)."""


class _Object(dict):
    """A decoded JSON object that remembers the keys it had more than once."""

    __slots__ = ("duplicates",)


def _pairs(pairs: list[tuple[str, Any]]) -> dict:
    obj = _Object()
    duplicates: list[str] = []
    for key, value in pairs:
        if key in obj:
            duplicates.append(key)
        obj[key] = value
    obj.duplicates = duplicates
    return obj


class _LongInteger:
    """An integer literal too long to convert (its digit count)."""

    __slots__ = ("digits",)

    def __init__(self, text: str) -> None:
        self.digits = len(text.lstrip("-"))


def _integer(text: str) -> int | _LongInteger:
    return int(text) if len(text) <= 20 else _LongInteger(text)


def _string_problem(s: str) -> str | None:
    if s.isascii():
        return "the string contains a NUL character" if "\x00" in s else None
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        return ("the string contains a lone UTF-16 surrogate (an unpaired \\ud800–\\udfff "
                "escape), which is not a Unicode character")
    return "the string contains a NUL character" if "\x00" in s else None


def _number_problem(x: Any, magnitudes: bool) -> str | None:
    if isinstance(x, _LongInteger):
        return (f"an integer with {x.digits} digits; integers must fit in 64 bits "
                f"(|n| ≤ {MAX_INTEGER})")
    if isinstance(x, bool):
        return None
    if isinstance(x, int):
        if abs(x) > MAX_INTEGER:
            return f"the integer {x} does not fit in 64 bits (|n| ≤ {MAX_INTEGER})"
        x = float(x)
        if not magnitudes:
            return None
    if not math.isfinite(x):
        return None             # NaN, ±Infinity: the schema's own (finite) check names them
    if magnitudes and x != 0.0 and not MIN_MAGNITUDE <= abs(x) <= MAX_MAGNITUDE:
        return (f"the number {x:g} is out of the range the service computes with: every "
                f"number must be 0 or of magnitude between {MIN_MAGNITUDE:g} and "
                f"{MAX_MAGNITUDE:g}; rescale the input (other units)")
    return None


def _plain_float(x: Any, magnitudes: bool) -> bool:
    return type(x) is float and (not magnitudes or x == 0.0 or MIN_MAGNITUDE <= abs(x) <=
                                 MAX_MAGNITUDE or x != x or abs(x) == math.inf)


def _plain(item: Any, magnitudes: bool) -> bool:
    """Whether ``item`` is a float that ``_number_problem`` accepts, or a list of them (the
    walk's shortcut for arrays of numbers)."""
    if type(item) is list:
        return all(_plain_float(x, magnitudes) for x in item)
    return _plain_float(item, magnitudes)


def check(value: Any, *, magnitudes: bool = True) -> tuple[list[dict[str, Any]], int]:
    """The first ``MAX_ERRORS`` field errors of decoded JSON ``value`` and how many more
    there are (counted up to ten times ``MAX_ERRORS``, then the walk stops)."""
    errors: list[dict[str, Any]] = []
    more = 0
    stack: list[tuple[tuple, Any]] = [((), value)]

    def add(loc: tuple, detail: str, kind: str) -> bool:
        nonlocal more
        if len(errors) < MAX_ERRORS:
            errors.append(field_error(loc, detail, type=kind))
        else:
            more += 1
        return len(errors) + more < 10 * MAX_ERRORS

    while stack:
        loc, node = stack.pop()
        if isinstance(node, dict):
            for key in getattr(node, "duplicates", ()):
                if not add((*loc, key), f"duplicate key {key!r}: the object has it more than "
                                        "once; send it once", "duplicate_key"):
                    return errors, more
            for key, item in reversed(list(node.items())):
                why = _string_problem(key)
                if why is not None:
                    if not add(loc, f"a key: {why}", "invalid_string"):
                        return errors, more
                    continue
                stack.append(((*loc, key), item))
        elif isinstance(node, list):
            # floats within the bounds and lists of them (nearly all of a large body: points,
            # rows) are accepted here, without a stack entry or a path; the rest is walked
            rest = [(i, item) for i, item in enumerate(node) if not _plain(item, magnitudes)]
            stack.extend(((*loc, i), item) for i, item in reversed(rest))
        elif isinstance(node, str):
            why = _string_problem(node)
            if why is None and len(node) > MAX_STRING_CHARS and not (
                    loc and loc[-1] in LONG_STRINGS):
                why = (f"the string has {len(node)} characters; at most {MAX_STRING_CHARS} "
                       "are accepted")
            if why is not None and not add(loc, why, "invalid_string"):
                return errors, more
        elif node is not None and not isinstance(node, bool):
            why = _number_problem(node, magnitudes)
            if why is not None and not add(loc, why, "number_out_of_range"):
                return errors, more
    return errors, more


_MALFORMED = object()


def _decode_and_check(body: bytes, magnitudes: bool
                      ) -> tuple[Any, list[dict[str, Any]], int]:
    from .serialize import gc_paused  # lazily: the serving process imports this module

    # 10⁶ small acyclic containers: without the pause, the cyclic collector's full passes
    # over the growing heap cost about as much as the decoding itself
    with gc_paused():
        try:
            value = json.loads(body, object_pairs_hook=_pairs, parse_int=_integer)
        except (ValueError, RecursionError, UnicodeDecodeError):
            return _MALFORMED, [], 0    # malformed: FastAPI's own decoder answers it (400)
        return (value, *check(value, magnitudes=magnitudes))


class PreparsedRequest(Request):
    """A request whose ``json()`` is the body ``StrictJSONMiddleware`` decoded already (off
    the event loop for large bodies), not a second decode on the loop."""

    async def json(self) -> Any:
        if "baarda.json" in self.scope:
            return self.scope["baarda.json"]
        return await super().json()


class PreparsedJSONRoute(APIRoute):
    """Route class of routers whose bodies are large and decoded in the serving process
    (``/v1/batch``): FastAPI reads the middleware's decoded body."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def preparsed(request: Request) -> Response:
            return await handler(PreparsedRequest(request.scope, request.receive))

        return preparsed


def _is_json(scope: Scope) -> bool:
    for name, value in scope.get("headers", ()):
        if name == b"content-type":
            media = value.split(b";")[0].strip().lower()
            return media == b"application/json" or media.endswith(b"+json")
    return True                     # no Content-Type: FastAPI decodes it as JSON


class StrictJSONMiddleware:
    """Refuses POST bodies with the faults above before the route decodes them."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in ("POST", "PUT", "PATCH"):
            await self.app(scope, receive, send)
            return
        encoding = next((v for k, v in scope.get("headers", ()) if k == b"content-encoding"),
                        b"identity").strip().lower()
        if encoding not in (b"", b"identity"):
            await self._refuse(scope, receive, send, 415, "unsupported_media_type",
                               f"the request body is encoded (Content-Encoding: "
                               f"{encoding.decode('latin-1')}); send it as plain JSON, "
                               "uncompressed")
            return
        chunks: list[bytes] = []
        while True:
            message: Message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunks.append(message.get("body", b""))
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        if body[:2] == b"\x1f\x8b":
            await self._refuse(scope, receive, send, 415, "unsupported_media_type",
                               "the request body is gzip-compressed; send it as plain JSON, "
                               "uncompressed (without Content-Encoding)")
            return
        if body and _is_json(scope):
            magnitudes = scope["path"] not in EXEMPT_MAGNITUDE
            if len(body) > OFF_LOOP_BYTES:
                value, errors, more = await anyio.to_thread.run_sync(_decode_and_check, body,
                                                                     magnitudes)
            else:
                value, errors, more = _decode_and_check(body, magnitudes)
            if value is not _MALFORMED:
                scope["baarda.json"] = value
            if errors:
                first = errors[0]
                total = len(errors) + more
                extra = {"errors_truncated": more} if more else {}
                await self._refuse(scope, receive, send, 422, "validation_error",
                                   f"{total}{'+' if more else ''} field(s) do not match the "
                                   f"schema; first: {first['path'] or '(body)'}: "
                                   f"{first['detail']}", errors=errors, **extra)
                return
        await self.app(scope, replayed(body, receive), send)

    @staticmethod
    async def _refuse(scope: Scope, receive: Receive, send: Send, status: int, code: str,
                      detail: str, **extra: Any) -> None:
        await problem(Request(scope), status, code, detail, **extra)(scope, receive, send)


def replayed(body: bytes, receive: Receive) -> Receive:
    """A ``receive`` that hands the app the body already read, then the connection's own."""
    sent = False

    async def replay() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay


# -- the same bounds in the OpenAPI document ------------------------------------------------------
FORMULA_STRINGS = frozenset({"model", "expression", "expressions", "constraint",
                             "parameter_constraints"})
"""Keys whose strings are formulas: at most ``engine.expression.MAX_LENGTH`` characters."""
NO_NUL = "^[^\\u0000]*$"
"""JSON Schema (ECMA-262) pattern of a string without NUL characters."""
_VALUES = frozenset({"examples", "example", "default", "const", "enum"})
RULES = f"""

Every request body is checked before its schema (the OpenAPI schemas state what JSON Schema
can): object keys appear once; strings hold no NUL character and no lone UTF-16 surrogate and
have at most {MAX_STRING_CHARS:,} characters (formulas {{formula}}, images: the body size);
integers fit in 64 bits and are written without a fraction or exponent (`3`, not `3.0`);
every number is 0 or of magnitude in [{MIN_MAGNITUDE:g}, {MAX_MAGNITUDE:g}] (the schemas
state the upper bound; not in `POST /v1/report`, whose body is a result document). Rules
between fields that JSON Schema cannot state (matching lengths, square or symmetric
matrices, partitions) are in the field descriptions; a body that breaks one is answered
with a 422 and the field's path."""


def _bound(node: Any, key: str | None, magnitudes: bool) -> None:
    """Write this module's bounds into one JSON schema (in place); ``key``: the property the
    schema describes (formulas and images have their own string bounds)."""
    if isinstance(node, list):
        for item in node:
            _bound(item, key, magnitudes)
        return
    if not isinstance(node, dict):
        return
    kind = node.get("type")
    if kind == "number" and magnitudes:
        if "minimum" not in node and "exclusiveMinimum" not in node:
            node["minimum"] = -MAX_MAGNITUDE
        if "maximum" not in node and "exclusiveMaximum" not in node:
            node["maximum"] = MAX_MAGNITUDE
    elif kind == "integer":
        node["minimum"] = max(node.get("minimum", -MAX_INTEGER), -MAX_INTEGER)
        node["maximum"] = min(node.get("maximum", MAX_INTEGER), MAX_INTEGER)
    elif kind == "string":
        from engine.expression import MAX_LENGTH as FORMULA_CHARS

        if key != "png_base64":             # a PNG is bounded by the body size alone
            limit = FORMULA_CHARS if key in FORMULA_STRINGS else MAX_STRING_CHARS
            node["maxLength"] = min(node.get("maxLength", limit), limit)
        if "pattern" not in node and "enum" not in node and "const" not in node:
            node["pattern"] = NO_NUL
    elif kind == "object" and isinstance(node.get("additionalProperties"), dict):
        node.setdefault("propertyNames", {"maxLength": MAX_STRING_CHARS, "pattern": NO_NUL})
    for name, sub in node.items():
        if name == "properties" and isinstance(sub, dict):
            for prop, schema in sub.items():
                _bound(schema, prop, magnitudes)
        elif name not in _VALUES and name != "$ref":
            _bound(sub, key, magnitudes)


def _refs(node: Any, components: dict[str, Any], found: set[str]) -> None:
    """The names of the components ``node`` refers to, directly or through others."""
    if isinstance(node, dict):
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/components/schemas/"):
            name = ref.rsplit("/", 1)[1]
            if name not in found:
                found.add(name)
                _refs(components.get(name), components, found)
        for name, sub in node.items():
            if name not in _VALUES:
                _refs(sub, components, found)
    elif isinstance(node, list):
        for item in node:
            _refs(item, components, found)


def bound_request_schemas(doc: dict[str, Any]) -> dict[str, Any]:
    """The OpenAPI document ``doc`` (changed in place) with the bounds ``check`` enforces
    written into the schema of every request body: numbers within ±``MAX_MAGNITUDE``
    (not in ``EXEMPT_MAGNITUDE``), integers within 64 bits, strings and object keys at most
    ``MAX_STRING_CHARS`` characters (formulas: the parser's limit); the rules JSON Schema
    cannot state go into the API description (``RULES``)."""
    from engine.expression import MAX_LENGTH as FORMULA_CHARS

    components = doc.get("components", {}).get("schemas", {})
    bounded: dict[str, bool] = {}          # component → with magnitudes
    for path, item in doc.get("paths", {}).items():
        for operation in item.values():
            body = operation.get("requestBody") if isinstance(operation, dict) else None
            if not body:
                continue
            magnitudes = path not in EXEMPT_MAGNITUDE
            for media in body.get("content", {}).values():
                schema = media.get("schema", {})
                _bound(schema, None, magnitudes)
                found: set[str] = set()
                _refs(schema, components, found)
                for name in found:
                    bounded[name] = bounded.get(name, False) or magnitudes
    for name, magnitudes in bounded.items():
        _bound(components[name], None, magnitudes)
    info = doc.setdefault("info", {})
    info["description"] = (info.get("description") or "") + RULES.format(
        formula=f"{FORMULA_CHARS:,}")
    return doc


def install_openapi_bounds(app: Any) -> None:
    """Wrap ``app.openapi`` so that its document states the bounds of the requests."""
    generate = app.openapi
    done: list[int] = []

    def openapi() -> dict[str, Any]:
        doc = generate()
        if id(doc) not in done:
            bound_request_schemas(doc)
            done.append(id(doc))
        return doc

    app.openapi = openapi

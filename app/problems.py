"""RFC 9457 problem documents (``application/problem+json``) for every error the service gives.

Every document has ``type``, ``title``, ``status``, a stable machine-readable ``code``, a human
``detail`` and the ``instance`` (the request path). Errors tied to an input field carry
``errors``: ``[{"path": "covariance.blocks[3]", "loc": ["covariance", "blocks", 3],
"detail": ...}]`` — ``path`` and ``loc`` point into the request body."""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from engine.errors import EngineError
from schemas.common import SENT_AS

from .responses import ProblemResponse

logger = logging.getLogger("baarda")

PROBLEM_BASE = "https://baarda.dev/problems/"
_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_RESERVED = {"type", "title", "status", "code", "detail", "instance", "errors"}

TITLES = {
    "invalid_input": "Invalid input",
    "invalid_covariance": "Invalid covariance",
    "rank_deficient": "Parameters cannot be determined",
    "singular_constraint_covariance": "Singular covariance of the constraints",
    "not_converged": "The iteration did not converge",
    "not_enough_observations": "Not enough observations",
    "invalid_expression": "Invalid model expression",
    "non_finite_model": "The model is not finite",
    "limit_exceeded": "Problem too large",
    "engine_error": "The problem cannot be estimated",
    "validation_error": "The request does not match the schema",
    "malformed_json": "Malformed JSON",
    "bad_request": "Bad request",
    "not_found": "Not found",
    "method_not_allowed": "Method not allowed",
    "request_too_large": "Request body too large",
    "unsupported_media_type": "Unsupported media type",
    "compute_timeout": "Computation timed out",
    "memory_limit_exceeded": "Memory limit exceeded",
    "overloaded": "The service is busy",
    "cors_refused": "CORS preflight refused",
    "worker_lost": "The computation was lost",
    "internal_error": "Internal server error",
}

ENGINE_STATUS = {"limit_exceeded": 413}
"""HTTP status of an engine error (``engine.errors``) by its code; every other engine error
is a 422 (the request is well-formed, the problem it states cannot be estimated)."""


def engine_status(exc: EngineError) -> int:
    """The HTTP status of an engine error."""
    return ENGINE_STATUS.get(exc.code, 422)


MAX_ERRORS = 50
"""Field errors listed in a problem document; ``errors_truncated`` counts the others."""

HTTP_CODES = {400: "bad_request", 404: "not_found", 405: "method_not_allowed",
              413: "request_too_large", 415: "unsupported_media_type"}


class ProblemError(Exception):
    """An error raised by the web layer itself (timeouts, limits, missing features)."""

    def __init__(self, status: int, code: str, detail: str, **extra: Any) -> None:
        super().__init__(detail)
        self.status = status
        self.code = code
        self.detail = detail
        self.extra = extra


def format_path(loc: Iterable[str | int]) -> str:
    """``("covariance", "blocks", 3)`` → ``"covariance.blocks[3]"`` (keys that are not
    identifiers are quoted: ``variables["a b"]``)."""
    out = ""
    for part in loc:
        if isinstance(part, int) and not isinstance(part, bool):
            out += f"[{part}]"
        elif _IDENTIFIER.match(str(part)):
            out += f".{part}" if out else str(part)
        else:
            out += f"[{json.dumps(str(part))}]"
    return out


def json_safe(value: Any) -> Any:
    """A JSON-ready copy of small nested data: numpy → Python, non-finite floats → None."""
    kind = type(value)                  # the common leaves first, by exact type
    if kind is float:
        return value if math.isfinite(value) else None
    if kind is str or kind is int or kind is bool or value is None:
        return value
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f":
            finite = np.isfinite(value)
            return value.tolist() if finite.all() else np.where(finite, value, None).tolist()
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, (str, int, bool)):
        return value
    return str(value)


def as_sent(loc: Sequence[str | int]) -> list[str | int]:
    """``loc`` naming a renamed field as the request sent it: a request that used a
    deprecated name (schemas.common.Renamed) reads its errors under that name."""
    sent = SENT_AS.get()
    parts = list(loc)
    if sent:
        for i, part in enumerate(parts):
            if isinstance(part, str) and part in sent:
                parts[i] = sent[part]
                break
    return parts


def field_error(loc: Sequence[str | int], detail: str, **more: Any) -> dict[str, Any]:
    loc = as_sent(loc)
    return {"path": format_path(loc), "loc": list(loc), "detail": detail, **more}


def problem(request: Request | None, status: int, code: str, detail: str, *,
            errors: list[dict[str, Any]] | None = None, headers: dict[str, str] | None = None,
            **extra: Any) -> ProblemResponse:
    doc: dict[str, Any] = {
        "type": PROBLEM_BASE + code,
        "title": TITLES.get(code, code.replace("_", " ").capitalize()),
        "status": status,
        "code": code,
        "detail": detail,
        "instance": request.url.path if request is not None else None,
    }
    if errors is not None:
        doc["errors"] = errors
    from .serialize import extension_members  # serialize imports this module

    for key, value in extension_members(extra).items():
        doc[key if key not in _RESERVED else f"extra_{key}"] = json_safe(value)
    return ProblemResponse(doc, status_code=status, headers=headers)


# -- handlers -----------------------------------------------------------------------------------
async def engine_error_handler(request: Request, exc: EngineError) -> ProblemResponse:
    errors = [field_error(exc.path, exc.detail)] if exc.path else None
    return problem(request, engine_status(exc), exc.code, exc.detail, errors=errors,
                   **exc.extra)


async def problem_error_handler(request: Request, exc: ProblemError) -> ProblemResponse:
    return problem(request, exc.status, exc.code, exc.detail, **exc.extra)


def _body_loc(loc: Sequence[Any]) -> list[str | int]:
    """FastAPI's ``("body", "covariance", 3)`` → ``["covariance", 3]``; other sources (query,
    path, header) keep their prefix."""
    parts = [p if isinstance(p, int) else str(p) for p in loc]
    return parts[1:] if parts and parts[0] == "body" else parts


async def validation_error_handler(request: Request,
                                   exc: RequestValidationError) -> ProblemResponse:
    raw = list(exc.errors())
    bad_json = next((e for e in raw if e.get("type") == "json_invalid"), None)
    if bad_json is not None:
        pos = bad_json["loc"][-1] if bad_json.get("loc") else None
        reason = (bad_json.get("ctx") or {}).get("error", "JSON decode error")
        where = ""
        body = getattr(exc, "body", None)
        if isinstance(pos, int) and isinstance(body, str):
            line = body.count("\n", 0, pos) + 1
            column = pos - (body.rfind("\n", 0, pos) + 1) + 1
            where = f" at line {line}, column {column} (character {pos})"
        return problem(request, 400, "malformed_json",
                       f"the request body is not valid JSON: {reason}{where}",
                       position=pos if isinstance(pos, int) else None)
    content_type = request.headers.get("content-type", "")
    if content_type and "json" not in content_type.lower() and any(
            not _body_loc(e.get("loc", ())) for e in raw):
        return problem(request, 415, "unsupported_media_type",
                       f"the request body must be JSON (Content-Type: application/json), got "
                       f"Content-Type: {content_type}")
    errors = []
    for e in raw[:MAX_ERRORS]:
        loc = _body_loc(e.get("loc", ()))
        msg = str(e.get("msg", "invalid value"))
        if e.get("type") == "missing" and not loc:
            msg = "a JSON request body is required"
        errors.append(field_error(loc, msg, type=e.get("type")))
    first = errors[0] if errors else None
    detail = (f"{len(raw)} field(s) do not match the schema; first: "
              f"{first['path'] or '(body)'}: {first['detail']}" if first
              else "the request does not match the schema")
    extra = {"errors_truncated": len(raw) - MAX_ERRORS} if len(raw) > MAX_ERRORS else {}
    return problem(request, 422, "validation_error", detail, errors=errors, **extra)


async def http_exception_handler(request: Request,
                                 exc: StarletteHTTPException) -> ProblemResponse:
    status = exc.status_code
    code = HTTP_CODES.get(status, f"http_{status}")
    detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    if status == 400 and detail == "There was an error parsing the body":
        # FastAPI's answer when the JSON decoder fails other than by a syntax error
        # (RecursionError on deeply nested arrays): still a malformed body
        code = "malformed_json"
        detail = ("the request body could not be parsed as JSON (it is nested too deeply or "
                  "not decodable)")
    elif status == 404 and detail == "Not Found":
        detail = (f"there is no endpoint at {request.url.path}; the API is described at /docs "
                  "(Swagger UI), /redoc (ReDoc) and /openapi.json, served here")
    elif status == 405 and detail == "Method Not Allowed":
        allowed = (exc.headers or {}).get("Allow") or (exc.headers or {}).get("allow")
        detail = f"{request.method} is not allowed on {request.url.path}" + (
            f"; allowed: {allowed}" if allowed else "")
    return problem(request, status, code, detail, headers=exc.headers,
                   **getattr(exc, "extra", {}))


async def memory_error_handler(request: Request, exc: MemoryError) -> ProblemResponse:
    """A MemoryError outside the computation (decoding or validating a body): 413, and a
    worker retires after answering."""
    from .limits import memory_exhausted

    err = memory_exhausted(request.app.state.settings)
    return problem(request, err.status, err.code, err.detail, **err.extra)


async def unhandled_error_handler(request: Request, exc: Exception) -> ProblemResponse:
    logger.error("unhandled error on %s %s", request.method, request.url.path,
                 exc_info=(type(exc), exc, exc.__traceback__))
    return internal_error(request)


def internal_error(request: Request | None) -> ProblemResponse:
    return problem(request, 500, "internal_error",
                   "an unexpected error occurred while handling the request; it has been "
                   "logged. Please report it with the request that caused it")


def install(app: FastAPI) -> None:
    """Register every handler on ``app``."""
    app.add_exception_handler(EngineError, engine_error_handler)
    app.add_exception_handler(ProblemError, problem_error_handler)
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    app.add_exception_handler(StarletteHTTPException, http_exception_handler)
    app.add_exception_handler(MemoryError, memory_error_handler)
    app.add_exception_handler(Exception, unhandled_error_handler)

"""JSON responses rendered with orjson.

RFC 8259 JSON has no NaN or Infinity. The engine marks unavailable values with NaN and the
serialisers turn them into ``None``; as a final guard, orjson itself writes every non-finite
float (Python floats and numpy scalars/arrays alike) as ``null``, so no response can contain
``NaN`` or ``Infinity`` tokens whatever slips through (tested in tests/test_api_errors.py)."""

from __future__ import annotations

from typing import Any

import orjson
from fastapi.responses import JSONResponse

OPTIONS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def dumps(content: Any) -> bytes:
    """Strict JSON bytes; non-finite floats become ``null`` (orjson's documented behaviour)."""
    return orjson.dumps(content, option=OPTIONS)


class ORJSONResponse(JSONResponse):
    """``application/json`` rendered by orjson (numpy arrays allowed, NaN/inf → null)."""

    media_type = "application/json"

    def render(self, content: Any) -> bytes:
        return dumps(content)

    @classmethod
    def from_bytes(cls, body: bytes, status_code: int = 200) -> ORJSONResponse:
        """A response of JSON already rendered (e.g. in a worker thread)."""
        response = cls(None, status_code=status_code)
        response.body = body
        response.headers["content-length"] = str(len(body))
        return response


class ProblemResponse(ORJSONResponse):
    """RFC 9457 problem document."""

    media_type = "application/problem+json"

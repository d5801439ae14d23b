"""What the HTTP tests share: strict JSON parsing (NaN and Infinity are refused) and the check
of a 200 estimation answer."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from schemas.result import EstimationResponse


def _reject_constant(token: str) -> None:
    raise AssertionError(f"non-JSON constant {token} in response")


def strict_json(response_or_text) -> Any:
    """Parse a response (or its text) with a parser that refuses NaN and Infinity."""
    text = getattr(response_or_text, "text", response_or_text)
    return json.loads(text, parse_constant=_reject_constant)


def ok(response) -> dict:
    """A 200 answer, strictly parsed and valid against the estimation response model."""
    assert response.status_code == 200, response.text
    doc = strict_json(response)
    EstimationResponse.model_validate(doc)
    return doc


DOCS = Path(__file__).resolve().parents[1] / "docs"


def docs_request(page: str, name: str) -> dict:
    """The JSON body of the request ``as=NAME`` on docs/PAGE (its curl command's here-document)."""
    text = (DOCS / page).read_text(encoding="utf-8")
    m = re.search(rf"<!--\s*request:\s*POST \S+ as={re.escape(name)}\s*-->\s*\n```sh\n"
                  r".*?<<'JSON'\n(.*?)\nJSON\n```", text, re.S)
    assert m, f"{page} has no request as={name}"
    return json.loads(m.group(1))

"""Stored example responses: the answer to every request example of the OpenAPI document.

One JSON file per POST operation (named after its path), written by ``python -m app.examples``
from real runs and checked against the live answers by tests/test_docs.py. Long lists are
trimmed to their first entries for reading; ``trimmed`` records each trimmed list's JSON
pointer and original length."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

DIRECTORY = Path(__file__).parent


def file_for(path: str) -> Path:
    """The file holding the examples of the operation at OpenAPI ``path``."""
    return DIRECTORY / (re.sub(r"[^a-z0-9]+", "_", path.lower()).strip("_") + ".json")


def load() -> dict[str, dict[str, Any]]:
    """OpenAPI path → {example name → {"url", "trimmed", "value"}}."""
    stored: dict[str, dict[str, Any]] = {}
    for file in sorted(DIRECTORY.glob("*.json")):
        doc = json.loads(file.read_text(encoding="utf-8"))
        stored[doc["path"]] = doc["examples"]
    return stored

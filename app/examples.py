"""Example responses in the OpenAPI document: the stored answer (schemas/examples/) to every
request example is attached to its operation's 200 response.

``python -m app.examples`` runs every request example through the app and rewrites the stored
answers; tests/test_docs.py checks that they equal what the API answers now."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

from fastapi import FastAPI

from schemas import examples as stored

MAX_RECORDS = 5
"""A list of objects (diagnostics, histories) longer than this keeps KEEP_RECORDS entries."""
KEEP_RECORDS = 3
MAX_VALUES = 12
"""A list of numbers or strings longer than this keeps KEEP_VALUES entries (matrices up to
12×12 stay whole)."""
KEEP_VALUES = 6
VOLATILE = frozenset({"elapsed_seconds"})
"""Keys whose values change from run to run (not compared with the live answer)."""


def trim(value: Any, pointer: str = "", trimmed: dict[str, dict[str, int]] | None = None
         ) -> Any:
    """``value`` with long lists cut to their first entries; ``trimmed`` collects each cut
    list's JSON pointer with the entries kept and its original length."""
    if trimmed is None:
        trimmed = {}
    if isinstance(value, dict):
        return {k: trim(v, f"{pointer}/{k}", trimmed) for k, v in value.items()}
    if isinstance(value, list):
        records = any(isinstance(v, dict) for v in value)
        limit, keep = (MAX_RECORDS, KEEP_RECORDS) if records else (MAX_VALUES, KEEP_VALUES)
        if len(value) > limit:
            trimmed[pointer] = {"kept": keep, "of": len(value)}
            value = value[:keep]
        return [trim(v, f"{pointer}/{i}", trimmed) for i, v in enumerate(value)]
    return value


def describe(trimmed: dict[str, dict[str, int]]) -> str:
    """The note that says which lists of an example were trimmed."""
    if not trimmed:
        return "The complete answer to the request example of the same name."
    cuts = ", ".join(f"`{p}` ({c['kept']} of {c['of']})" for p, c in trimmed.items())
    return ("The answer to the request example of the same name, trimmed for reading: "
            f"long lists show their first entries only: {cuts}.")


def answers_json(op: dict[str, Any]) -> bool:
    """Whether an operation's 200 answer is JSON (not, e.g., the HTML report)."""
    return "application/json" in op.get("responses", {}).get("200", {}).get("content", {})


def request_examples(schema: dict[str, Any]) -> Iterator[tuple[str, str, str, Any]]:
    """(OpenAPI path, example name, URL, request body) of every request example of a POST
    operation answering JSON; a path parameter takes the example's name (the motion examples
    are named after their operation)."""
    for path, ops in schema["paths"].items():
        op = ops.get("post")
        if op is None or not answers_json(op):
            continue
        content = op.get("requestBody", {}).get("content", {}).get("application/json", {})
        for name, ex in (content.get("examples") or {}).items():
            yield path, name, path.replace("{operation}", name), ex["value"]


def attach(schema: dict[str, Any], examples: dict[str, dict[str, Any]]) -> None:
    """Put the stored answers into the 200 responses of ``schema`` (in place)."""
    for path, by_name in examples.items():
        op = schema["paths"].get(path, {}).get("post")
        if op is None:
            continue
        requests = op.get("requestBody", {}).get("content", {}).get("application/json", {})
        summaries = {n: e.get("summary", n) for n, e in (requests.get("examples") or {}).items()}
        content = op.setdefault("responses", {}).setdefault("200", {}).setdefault("content", {})
        media = content.setdefault("application/json", {})
        media["examples"] = {
            name: {"summary": summaries.get(name, name), "description": describe(ex["trimmed"]),
                   "value": ex["value"]}
            for name, ex in by_name.items()}


def install(app: FastAPI) -> None:
    """Wrap ``app.openapi`` so that the document carries the stored example responses."""
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            attach(generate(), stored.load())
        return app.openapi_schema

    app.openapi = openapi


def dumps(value: Any, indent: str = "") -> str:
    """JSON with one line per object member and lists of numbers or strings on one line."""
    inner = indent + " "
    if isinstance(value, dict) and value:
        members = [f"{inner}{json.dumps(k)}: {dumps(v, inner)}" for k, v in value.items()]
        return "{\n" + ",\n".join(members) + "\n" + indent + "}"
    if isinstance(value, list) and any(isinstance(v, dict | list) for v in value):
        return "[\n" + ",\n".join(inner + dumps(v, inner) for v in value) + "\n" + indent + "]"
    return json.dumps(value, ensure_ascii=False)


def regenerate() -> list[str]:
    """Run every request example through the app and store the answers; the files written."""
    from fastapi.testclient import TestClient

    from .main import create_app

    app = create_app()
    client = TestClient(app)
    answers: dict[str, dict[str, Any]] = {}
    for path, name, url, body in request_examples(app.openapi()):
        r = client.post(url, json=body)
        if r.status_code != 200:
            raise SystemExit(f"{url} ({name}) answered {r.status_code}: {r.text[:300]}")
        if not r.headers["content-type"].startswith("application/json"):
            continue
        cuts: dict[str, dict[str, int]] = {}
        value = trim(r.json(), "", cuts)
        answers.setdefault(path, {})[name] = {"url": url, "trimmed": cuts, "value": value}
    for old in stored.DIRECTORY.glob("*.json"):
        old.unlink()
    written = []
    for path, by_name in answers.items():
        file = stored.file_for(path)
        file.write_text(dumps({"path": path, "examples": by_name}) + "\n", encoding="utf-8")
        written.append(file.name)
    return written


if __name__ == "__main__":
    for name in regenerate():
        print(name)

"""Fuzzing the service against its own OpenAPI document (schemathesis, in-process ASGI).

Every POST operation gets a bounded number of generated requests (fixed seed, derandomized):
no 5xx (a 503 ``compute_timeout`` from the compute limit is the one allowed 5xx: it is the
limit answering, see app/limits.py), 200 responses conform to the declared response schema, and
every 4xx is an RFC 9457 problem document with a stable ``code``."""

from __future__ import annotations

import json

import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, seed, settings
from schemathesis import GenerationMode
from schemathesis.specs.openapi.checks import response_schema_conformance

from app.main import create_app
from app.settings import Settings

# a tight compute limit: the fuzzer builds large problems, the limit must answer them quickly
APP = create_app(Settings(max_seconds=2.0, max_body_bytes=2 * 1024 * 1024,
                          max_monte_carlo_samples=200))
SCHEMA = schemathesis.openapi.from_asgi("/openapi.json", APP)
OPERATIONS = sorted(
    (op.ok() for op in SCHEMA.get_all_operations() if op.ok().method.upper() == "POST"),
    key=lambda op: op.path)
# examples per operation: schema-valid bodies (the engine's checks answer most of them) and
# schema-violating ones (the validation layer must answer every one with a problem document)
MAX_EXAMPLES = {GenerationMode.POSITIVE: 12, GenerationMode.NEGATIVE: 5}
CASES = [(op, mode) for op in OPERATIONS for mode in MAX_EXAMPLES]


def check_problem_document(response, label: str) -> None:
    """4xx (and the 503 limit answer) must be problem+json with type/title/status/code."""
    content_type = response.headers.get("content-type") or [""]
    assert content_type[0].startswith("application/problem+json"), (label, response.headers)
    doc = json.loads(response.content)
    assert doc["status"] == response.status_code, (label, doc)
    assert isinstance(doc["code"], str) and doc["code"], (label, doc)
    assert doc["type"].endswith(doc["code"]), (label, doc)
    assert isinstance(doc["detail"], str) and doc["detail"], (label, doc)
    assert "Traceback" not in response.text
    for err in doc.get("errors") or []:
        assert isinstance(err["path"], str) and isinstance(err["loc"], list), (label, err)


def test_every_post_operation_is_fuzzed() -> None:
    paths = {op.path for op in OPERATIONS}
    assert {"/v1/adjust/linear", "/v1/fit/expression", "/v1/fit/circle2d", "/v1/report",
            "/v1/propagate/expression", "/v1/check/monte-carlo"} <= paths
    assert len(OPERATIONS) >= 30


@pytest.mark.parametrize(("operation", "mode"), CASES,
                         ids=[f"{op.path}-{mode.value}" for op, mode in CASES])
def test_fuzz_operation(operation, mode: GenerationMode) -> None:
    label = f"POST {operation.path} ({mode.value})"

    @seed(20260613)
    @settings(max_examples=MAX_EXAMPLES[mode], deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck),
              phases=[Phase.explicit, Phase.generate])
    @given(case=operation.as_strategy(generation_mode=mode))
    def run(case) -> None:
        response = case.call()
        status = response.status_code
        body = case.body if not isinstance(case.body, bytes) else case.body[:200]
        where = f"{label} -> {status}: {str(body)[:600]}\n{response.text[:600]}"
        if status >= 500:
            assert status == 503 and json.loads(response.content)["code"] == "compute_timeout", \
                where
            check_problem_document(response, where)
            return
        if 400 <= status < 500:
            check_problem_document(response, where)
            return
        assert status == 200, where
        case.validate_response(response, checks=[response_schema_conformance])

    run()

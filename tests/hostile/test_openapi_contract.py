"""The OpenAPI document is no looser than the server (issue 15): what the server's own
validation refuses (app/strict_json.py before the schema, the request models' field bounds and
their cross-field ``model_validator`` rules) is stated in the JSON schema of the request
wherever JSON Schema can state it, so a client (or a fuzzer) that follows the schema is not
refused by the validation layer.

- statically: every number of a request schema is bounded by ±1e50, every integer by 64 bits,
  every string by a maxLength and the NUL-free pattern, every map's keys likewise; every
  request model with a cross-field rule carries it as ``allOf`` (or is listed, with where its
  rule is stated instead);
- by example: bodies that break one rule each are refused by the server (422) *and* invalid
  against the JSON schema; the same bodies repaired are valid against both;
- generated (slow lane): schema-valid bodies of every operation (schemathesis, fixed seed)
  pass the server's validation, after the two rules JSON Schema cannot state are applied
  (integers written without a fraction; nonzero magnitudes ≥ 1e-50).
"""

from __future__ import annotations

import copy
import json
import math
from typing import Any

import jsonschema_rs
import pytest
from fastapi.testclient import TestClient
from pydantic import BaseModel, TypeAdapter, ValidationError

import schemas
from app import strict_json
from app.main import create_app
from app.settings import Settings
from schemas.common import MAX_MAGNITUDE

APP = create_app(Settings(max_seconds=10.0))
CLIENT = TestClient(APP, raise_server_exceptions=False)
DOC = APP.openapi()
COMPONENTS = DOC["components"]["schemas"]
MAX_INTEGER = 2 ** 63 - 1

# request models whose cross-field rule JSON Schema cannot state, or states in a field type:
# where the rule is stated instead
RULES_ELSEWHERE = {
    "LsmRequest": "sigma_n: SigmaPair (two items)",
    "MatchPointsRequest": "patch_size: OddPatchSize (not a multiple of 2); sigma_n: SigmaPair",
    "DesignNetworkRequest": "a `before` validator filling placeholders, no rule",
    "ReportRequest": "a `wrap` validator choosing the network document, no rule",
}


def _operations() -> list[tuple[str, str, dict[str, Any]]]:
    """(method, path, request-body schema) of every operation with a JSON body."""
    out = []
    for path, item in DOC["paths"].items():
        for method, op in item.items():
            content = (op.get("requestBody") or {}).get("content", {})
            if "application/json" in content:
                out.append((method, path, content["application/json"]["schema"]))
    return out


OPERATIONS = _operations()


def _request_nodes() -> list[tuple[str, Any, str | None, bool]]:
    """(where, schema node, property name, magnitudes bounded) of every node of every request
    schema (components included once), skipping example values."""
    seen: set[tuple[str, bool]] = set()
    out: list[tuple[str, Any, str | None, bool]] = []

    def walk(node: Any, where: str, key: str | None, magnitudes: bool) -> None:
        if isinstance(node, list):
            for i, item in enumerate(node):
                walk(item, f"{where}[{i}]", key, magnitudes)
            return
        if not isinstance(node, dict):
            return
        out.append((where, node, key, magnitudes))
        ref = node.get("$ref")
        if ref:
            name = ref.rsplit("/", 1)[1]
            if (name, magnitudes) not in seen:
                seen.add((name, magnitudes))
                walk(COMPONENTS[name], name, None, magnitudes)
        for name, sub in node.items():
            if name == "properties":
                for prop, schema in sub.items():
                    walk(schema, f"{where}.{prop}", prop, magnitudes)
            elif name not in ("examples", "example", "default", "const", "enum", "$ref"):
                walk(sub, f"{where}/{name}", key, magnitudes)

    for _, path, schema in OPERATIONS:
        walk(schema, path, None, path not in strict_json.EXEMPT_MAGNITUDE)
    return out


NODES = _request_nodes()


def test_every_request_number_integer_and_string_is_bounded() -> None:
    numbers = integers = strings = 0
    for where, node, key, magnitudes in NODES:
        kind = node.get("type")
        if kind == "number" and magnitudes:
            numbers += 1
            low = node.get("minimum", node.get("exclusiveMinimum"))
            high = node.get("maximum", node.get("exclusiveMaximum"))
            assert low is not None and high is not None, (where, node)
            assert low >= -MAX_MAGNITUDE and high <= MAX_MAGNITUDE, (where, node)
        elif kind == "integer":
            integers += 1
            assert node["minimum"] >= -MAX_INTEGER and node["maximum"] <= MAX_INTEGER, where
        elif kind == "string" and key != "png_base64":    # images: bounded by the body size
            strings += 1
            assert node["maxLength"] <= strict_json.MAX_STRING_CHARS, (where, node)
            assert "pattern" in node or "enum" in node or "const" in node, (where, node)
        elif kind == "object" and isinstance(node.get("additionalProperties"), dict):
            assert node["propertyNames"]["maxLength"] <= strict_json.MAX_STRING_CHARS, where
    assert numbers > 200 and integers > 50 and strings > 100, (numbers, integers, strings)


def _request_models() -> list[type[BaseModel]]:
    """Every model of a request schema (by component name), with its validators."""
    names = {where.split(".")[0].split("/")[0] for where, *_ in NODES}
    found = {}
    for module in vars(schemas).values():
        for value in vars(module).values() if hasattr(module, "__dict__") else ():
            if (isinstance(value, type) and issubclass(value, BaseModel)
                    and value.__name__ in names):
                found[value.__name__] = value
    return sorted(found.values(), key=lambda m: m.__name__)


def _has_rule(model: type[BaseModel]) -> bool:
    return bool(model.__pydantic_decorators__.model_validators)


def test_every_cross_field_rule_is_in_the_schema() -> None:
    import importlib
    import pkgutil

    for info in pkgutil.iter_modules(schemas.__path__):
        importlib.import_module(f"schemas.{info.name}")
    models = [m for m in _request_models() if _has_rule(m)]
    assert len(models) >= 30, [m.__name__ for m in models]
    missing = [m.__name__ for m in models
               if m.__name__ not in RULES_ELSEWHERE and "allOf" not in COMPONENTS[m.__name__]]
    assert not missing, missing


def _validator(path: str, method: str = "post") -> jsonschema_rs.Validator:
    schema = next(s for m, p, s in OPERATIONS if p == path and m == method)
    return jsonschema_rs.Draft202012Validator({**schema, "components": DOC["components"]})


def _example(path: str) -> dict[str, Any]:
    op = DOC["paths"][path]["post"]["requestBody"]["content"]["application/json"]
    return copy.deepcopy(next(iter(op["examples"].values()))["value"])


CIRCLE = {"points": [[5.0 + 5.0 * math.cos(t / 3), -1.0 + 5.0 * math.sin(t / 3)]
                     for t in range(8)], "covariance": {"sigma": 0.01}}
TRIANGULATION = {"rays": [{"center": [0, 0, 0], "direction": [1, 1, 10], "sigma_angle": 0.001},
                          {"center": [1, 0, 0], "direction": [0, 1, 10], "sigma_angle": 0.001}]}
# (path, valid body, how to break one rule) — each broken body must be refused by both
BROKEN = [
    ("/v1/fit/circle2d", CIRCLE, lambda b: b["covariance"].update(sigmas=[0.01] * 8)),
    ("/v1/fit/circle2d", CIRCLE, lambda b: b["covariance"].pop("sigma")),
    ("/v1/fit/circle2d", CIRCLE, lambda b: b["points"][0].__setitem__(0, 1e60)),
    ("/v1/fit/circle2d", CIRCLE, lambda b: b.update(options={"alpha": 0.01, "delta0": 4.0})),
    ("/v1/fit/circle2d", CIRCLE, lambda b: b.update(options={"outliers": "snooping",
                                                            "robust": {"norm": "huber"}})),
    ("/v1/fit/circle2d", CIRCLE, lambda b: b.update(options={"robust": {
        "norm": "huber", "outlier_fraction": 0.1, "outlier_range": 40.0}})),
    ("/v1/fit/circle2d", CIRCLE, lambda b: b.update(parameters_of_interest=["x" * 10_001])),
    ("/v1/fit/circle2d", CIRCLE, lambda b: b.update(parameters_of_interest=["a\u0000b"])),
    ("/v1/fit/circle2d", CIRCLE, lambda b: b.update(max_iterations=2 ** 64)),
    ("/v1/fit/triangulation", TRIANGULATION, lambda b: b.update(rays=[])),
    ("/v1/fit/triangulation", TRIANGULATION, lambda b: b["rays"][0].update(
        direction_covariance=[[1e-6, 0, 0], [0, 1e-6, 0], [0, 0, 1e-6]])),
    ("/v1/fit/expression", None, lambda b: b.update(constraint="a*x - y")),
    ("/v1/fit/expression", None, lambda b: b.update(observed={"x": [1.0]})),
    ("/v1/propagate/expression", None, lambda b: b.update(expression="x + y",
                                                          expressions=["x - y"])),
]


@pytest.mark.parametrize(("path", "body", "breaking"), BROKEN,
                         ids=[f"{p}-{i}" for i, (p, _, _) in enumerate(BROKEN)])
def test_what_the_server_refuses_the_schema_refuses(path: str, body: Any, breaking) -> None:
    body = copy.deepcopy(body) if body is not None else _example(path)
    validator = _validator(path)
    assert validator.is_valid(body), list(validator.iter_errors(body))[:3]
    assert CLIENT.post(path, json=body).status_code == 200
    breaking(body)
    response = CLIENT.post(path, content=json.dumps(body, ensure_ascii=False).encode(),
                           headers={"content-type": "application/json"})
    assert response.status_code == 422, response.text[:400]
    assert response.json()["code"] == "validation_error", response.text[:400]
    assert not validator.is_valid(body), f"the schema accepts what the server refused: {body}"


def _normalise(value: Any) -> Any:
    """The two rules JSON Schema cannot state, applied to a generated body: integers written
    without a fraction (3.0 → 3), nonzero magnitudes at least 1e-50."""
    if isinstance(value, dict):
        return {k: _normalise(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_normalise(v) for v in value]
    if isinstance(value, float) and value.is_integer() and abs(value) <= MAX_INTEGER:
        return int(value)
    if isinstance(value, float) and 0 < abs(value) < strict_json.MIN_MAGNITUDE:
        return math.copysign(strict_json.MIN_MAGNITUDE, value)
    return value


# fields whose content is open (extra keys allowed, untyped values): a batch item's body is
# checked against its own endpoint's schema; an LSM result pasted whole; a result document
OPEN_FIELDS = {"/v1/batch": "items", "/v1/fit/relative-pose": "lsm",
               "/v1/match/triplet-check": "lsm", "/v1/report": ""}


def _body_models() -> dict[tuple[str, str], TypeAdapter]:
    def walk(routes):
        for route in routes:
            if hasattr(route, "original_router"):
                yield from walk(route.original_router.routes)
            else:
                yield route
    out = {}
    for route in walk(APP.routes):
        if getattr(route, "body_field", None) is not None:
            for method in route.methods:
                out[(method.lower(), route.path)] = TypeAdapter(
                    route.body_field.field_info.annotation)
    return out


def _refusals(path: str, body: dict[str, Any], adapter: TypeAdapter, open_field: str | None,
              magnitudes: bool) -> list[str]:
    """What the server's validation says against a schema-valid ``body`` (normalised)."""
    body = _normalise(body)
    errors, _ = strict_json.check(body, magnitudes=magnitudes)
    out = [f"{path}: {e['path']}: {e['detail']}" for e in errors
           if open_field is None or (open_field != "" and open_field not in e["loc"])]
    try:
        adapter.validate_python(body)
    except ValidationError as exc:
        e = exc.errors()[0]
        out.append(f"{path}: {e['loc']}: {e['msg']} <- {json.dumps(body)[:300]}")
    return out


def _generated_refusals(op: Any, adapter: TypeAdapter) -> tuple[int, list[str]]:
    """(bodies checked, refusals) of eight schema-valid bodies of operation ``op``."""
    from hypothesis import HealthCheck, Phase, given, seed, settings
    from schemathesis import GenerationMode

    open_field = OPEN_FIELDS.get(op.path)
    magnitudes = op.path not in strict_json.EXEMPT_MAGNITUDE
    refused: list[str] = []
    checked = 0

    @seed(15)
    @settings(max_examples=8, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck), phases=[Phase.explicit, Phase.generate])
    @given(case=op.as_strategy(generation_mode=GenerationMode.POSITIVE))
    def run(case) -> None:
        nonlocal checked
        if isinstance(case.body, dict):
            checked += 1
            refused.extend(_refusals(op.path, case.body, adapter, open_field, magnitudes)[:1])

    run()
    return checked, refused


@pytest.mark.slow
def test_schema_valid_bodies_pass_the_servers_validation() -> None:
    import schemathesis

    models = _body_models()
    refused: list[str] = []
    checked = 0
    for result in schemathesis.openapi.from_dict(DOC).get_all_operations():
        op = result.ok()
        key = (op.method.lower(), op.path)
        if key in models:
            n, found = _generated_refusals(op, models[key])
            checked += n
            refused += found
    assert checked > 200, checked
    assert not refused, "\n".join(refused[:20])


STRICTER_THAN_THE_SERVER = {
    "/v1/design/network": "its observations share the adjustment's schemas, which require "
                          "`value`; the server fills a placeholder where it is omitted",
}
"""Operations whose schema is stricter than the server (not looser): known, not fixed."""


def test_every_request_example_is_valid_against_its_schema() -> None:
    """The stored examples (posted by the docs tests, answered 200) satisfy the tightened
    schemas: the rules state what the server accepts, not less."""
    checked = 0
    for method, path, _ in OPERATIONS:
        if path in STRICTER_THAN_THE_SERVER:
            continue
        content = DOC["paths"][path][method]["requestBody"]["content"]["application/json"]
        validator = _validator(path, method)
        for name, example in (content.get("examples") or {}).items():
            errors = list(validator.iter_errors(example["value"]))
            assert not errors, (path, name, [str(e)[:300] for e in errors[:3]])
            checked += 1
    assert checked >= 40, checked


@pytest.mark.parametrize("path", ["/v1/design/expression", "/v1/fit/expression"])
def test_an_implicit_model_without_points_is_refused_not_a_500(path: str) -> None:
    """The fuzz run's find (a 500: no points, so no covariance block to stack): an observed
    variable without values, or no observed variable, is a 422 at the field, and the schema
    says so (minItems, minProperties)."""
    validator = _validator(path)
    for observed in ({"x": []}, {}):
        body = {"constraint": "x - a", "observed": observed, "parameters": {"a": 0.0},
                "covariance": {"blocks": []}}
        response = CLIENT.post(path, json=body)
        assert response.status_code == 422, response.text[:400]
        doc = response.json()
        assert doc["code"] == "validation_error", doc
        assert doc["errors"][0]["path"].startswith("observed"), doc
        assert not validator.is_valid(body)

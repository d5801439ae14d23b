"""One vocabulary across the API (docs/api-conventions.md): the OpenAPI document is walked
schema by schema and property by property; it fails on a second name for one concept (in
requests and answers), on a covariance form beside the two covariance specs, on a response
field a generated client could not give a class (untyped, or an open object without a typed
value), on a response class answering members it does not declare (every stored answer is
walked against its schema), and on a value with its std that is not an `Estimate` and not
listed with its reason."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.catalog import POINT_MODELS
from app.main import app

DOC = app.openapi()
COMPONENTS: dict[str, dict[str, Any]] = DOC["components"]["schemas"]
client = TestClient(app)

SYNONYMS = {
    # image noise σ_n (the grey-value noise of a patch, the white noise a filter smooths)
    "sigma_noise": "sigma_n", "noise_sigma": "sigma_n", "sigma_image": "sigma_n",
    # start values of an iteration (and the planned values a design linearises at)
    "start_values": "start", "initial": "start", "initial_values": "start", "x0": "start",
    "approximate_parameters": "start",
    # standard deviations and covariances
    "sd": "std", "stddev": "std", "std_dev": "std", "standard_deviation": "std",
    "sigma_theoretical": "std", "cov": "covariance", "covariance_matrix": "covariance",
    "vcv": "covariance", "cofactor": "covariance",
    # tests and iterations
    "pvalue": "p_value", "p": "p_value", "significance": "alpha",
    "max_iter": "max_iterations", "maxiter": "max_iterations", "iterations_max":
    "max_iterations", "tol": "tolerance", "seed_value": "seed",
    # degrees of freedom of a test distribution; the redundancy R of an adjustment (or of a
    # part of it) is `redundancy`, an observation group's redundancy number r_i = tr R_ii
    # `redundancy_number` (docs/api-conventions.md; `test_an_observations_redundancy_...`)
    "dof": "degrees_of_freedom", "df": "degrees_of_freedom",
    "redundancy_min": "redundancy_number_min", "row_redundancy": "row_redundancy_number",
    # the parameter set of a match is its model (as in the request)
    "parameter_set": "model",
    # an iteration's step: its length (fraction of the computed step) or its kind
    "step": "step_length or step_kind", "line_search": "step_length",
    # the gauge's type as the request names it
    "gauge_kind": "gauge_type",
}
"""A deprecated or foreign name → the API's one name for the concept."""

RESPONSE_SYNONYMS = {
    "sigma": "std (or sigma_n for image noise)",
    "sigma_criterion": "std_criterion",
    "type": "`kind` for a tag choosing a form, `gauge_type` for the gauge's type; `type` is "
            "a network observation's",
}
"""Names answers do not use (requests may: `sigma` is a covariance form and a filter's σ)."""

TYPE_TAGS = {
    "ObservationResult": "a network observation's type (GNU Gama's names), as requested",
    "DesignNetworkObservation": "a planned network observation's type, as requested",
    "IgnoredObservation": "the dropped network observation's type",
    "Problem": "RFC 9457: the URI of the problem type",
}
"""The answers' properties named `type`: network observation types and RFC 9457's."""

CHOICE_TAGS = {
    ("GaugeCriterion", "kind"): "the form of the criterion matrix (a tag of its fields), "
                                "not an estimated model",
    ("RotationParametrisation", "kind"): "a representation of a rotation (a tag of its "
                                         "fields), not an estimated model",
    ("CompareResponse", "kind"): "which comparison answered (explicit formulas or point "
                                 "models), not a model",
}
"""Properties named `kind` that choose a form, not the model: the model is `model`."""

MAPS_OF_NUMBERS = {"start", "truth"}
"""Request maps parameter name → number: `start` (start or planned values), `truth`
(the true values of a Monte Carlo check)."""

COVARIANCE_SPECS = {"Covariance", "PointCovariance"}
"""The two covariance specs: of observations (a vector) and of points."""
COVARIANCE_FORMS = {"sigma", "sigmas", "matrix", "blocks", "per_variable"}
COVARIANCE_PARTS = {"VariableSigma": "an entry of `Covariance.per_variable`"}

OPEN_RESPONSE_FIELDS = {
}
"""Response fields without a type (the list may only shrink)."""


def _refs(node: Any, found: set[str]) -> set[str]:
    if isinstance(node, dict):
        if "$ref" in node:
            found.add(node["$ref"].rsplit("/", 1)[-1])
        for value in node.values():
            _refs(value, found)
    elif isinstance(node, list):
        for value in node:
            _refs(value, found)
    return found


def _closure(names: set[str]) -> set[str]:
    todo, seen = list(names), set(names)
    while todo:
        for name in _refs(COMPONENTS.get(todo.pop(), {}), set()) - seen:
            seen.add(name)
            todo.append(name)
    return seen


def _bodies(kind: str) -> set[str]:
    found: set[str] = set()
    for ops in DOC["paths"].values():
        for op in ops.values():
            if kind == "request":
                _refs(op.get("requestBody", {}), found)
            else:
                for response in op.get("responses", {}).values():
                    _refs(response.get("content", {}), found)
    return _closure(found)


REQUESTS, RESPONSES = _bodies("request"), _bodies("response")


def _properties(names: set[str] | None = None) -> Iterator[tuple[str, str, dict[str, Any]]]:
    """(schema, property, its schema) of every current (not deprecated) property."""
    for schema, body in COMPONENTS.items():
        if names is not None and schema not in names:
            continue
        for name, prop in (body.get("properties") or {}).items():
            if not prop.get("deprecated"):
                yield schema, name, prop


def _alternatives(prop: dict[str, Any]) -> list[dict[str, Any]]:
    """The non-null alternatives of a property schema."""
    options = prop.get("anyOf") or prop.get("oneOf") or [prop]
    return [o for o in options if o.get("type") != "null"]


def test_the_walker_sees_the_whole_api() -> None:
    # the test fails loudly if the document it walks shrinks (a walker over nothing passes)
    assert len(COMPONENTS) > 150 and len(REQUESTS) > 80 and len(RESPONSES) > 80
    assert sum(1 for _ in _properties()) > 1000


def test_no_synonym_of_a_canonical_name() -> None:
    found = [f"{schema}.{name}: say `{SYNONYMS[name]}`" for schema, name, _ in _properties()
             if name in SYNONYMS]
    assert not found, found


def test_no_synonym_in_an_answer() -> None:
    found = [f"{schema}.{name}: say `{RESPONSE_SYNONYMS[name]}`"
             for schema, name, _ in _properties(RESPONSES)
             if name in RESPONSE_SYNONYMS and (name != "type" or schema not in TYPE_TAGS)]
    assert not found, found
    # the tags named `type` are still there (else drop them from the list)
    assert all("type" in COMPONENTS[s]["properties"] for s in TYPE_TAGS)


PER_OBSERVATION = {"mdb", "test_statistic"}
"""Members that make a class one observation group's self-diagnosis (a diagnostics row, its
columns, a design group, a planned network observation)."""


def _redundancy_misnamed(components: dict[str, dict[str, Any]], names: set[str]) -> list[str]:
    """Per-observation classes among ``names`` whose redundancy number is named `redundancy`
    (that name is the redundancy R of an adjustment or of a part of it)."""
    return [f"{schema}.redundancy: an observation's r_i is `redundancy_number`"
            for schema in sorted(names)
            if PER_OBSERVATION & set(components[schema].get("properties") or {})
            and "redundancy" in components[schema]["properties"]]


def test_an_observations_redundancy_number_is_redundancy_number() -> None:
    """Two concepts, two names: R = N − U (+ constraints) is `redundancy` (variance factor,
    designs, Monte Carlo, LSM, `m0_by_type`, variance components); an observation group's
    r_i = (Σ_v̂v̂ W)_ii is `redundancy_number` (Förstner's lecture notes, ch. 6, (6.24))."""
    assert not _redundancy_misnamed(COMPONENTS, RESPONSES | REQUESTS)
    rows = {"GroupDiagnostic", "DiagnosticColumns", "DesignGroup", "DesignNetworkObservation"}
    for schema in rows:           # the walker sees them, and they answer the new names
        props = COMPONENTS[schema]["properties"]
        assert PER_OBSERVATION & set(props), schema
        assert {"redundancy_number", "redundancy_number_min"} <= set(props), schema
    assert "row_redundancy_number" in COMPONENTS["ObservationResult"]["properties"]
    # and R keeps its name where it is R
    for schema in ("VarianceFactor", "DesignResponse", "DesignNetworkResponse",
                   "MonteCarloResponse", "LsmResponse", "M0ByType",
                   "VarianceComponentEstimate"):
        assert "redundancy" in COMPONENTS[schema]["properties"], schema


def test_the_redundancy_check_catches_a_row_named_redundancy() -> None:
    fake = {"Row": {"properties": {"redundancy": {"type": "number"},
                                   "mdb": {"type": "number"}}},
            "Total": {"properties": {"redundancy": {"type": "integer"},
                                     "omega": {"type": "number"}}}}
    assert _redundancy_misnamed(fake, {"Row", "Total"}) == [
        "Row.redundancy: an observation's r_i is `redundancy_number`"]


def test_the_model_choice_is_called_model() -> None:
    """`kind` choosing among several values, and `parameters` as a choice of parameter set,
    are the model: `model` (`transform2d`, `lsm`, `triplet-check`, variance components)."""
    found = []
    for schema, name, prop in _properties():
        enums = [o for o in _alternatives(prop) if "enum" in o and len(o["enum"]) > 1]
        if name == "kind" and enums and (schema, name) not in CHOICE_TAGS:
            found.append(f"{schema}.kind: say `model`")
        if name == "parameters" and enums:
            found.append(f"{schema}.parameters (a choice of {enums[0]['enum']}): say `model`")
    assert not found, found


def test_parameter_values_in_a_request_are_start_or_truth() -> None:
    found = []
    for schema, name, prop in _properties(REQUESTS):
        for o in _alternatives(prop):
            value = o.get("additionalProperties")
            if (o.get("type") == "object" and isinstance(value, dict)
                    and value.get("type") == "number" and name not in MAPS_OF_NUMBERS):
                found.append(f"{schema}.{name}: parameter values are `start`")
    assert not found, found


def test_two_covariance_specs_at_most() -> None:
    specs = {schema for schema in REQUESTS - set(COVARIANCE_PARTS)
             if len(COVARIANCE_FORMS & set(COMPONENTS[schema].get("properties", {}))) >= 2}
    assert specs <= COVARIANCE_SPECS, sorted(specs - COVARIANCE_SPECS)
    assert specs == COVARIANCE_SPECS     # both are in use (the walker found them)


def _typed(node: Any) -> bool:
    """A generated client gives ``node`` a class or a primitive type."""
    if not isinstance(node, dict) or not node:
        return False
    if "$ref" in node or "const" in node or "enum" in node:
        return True
    for key in ("anyOf", "oneOf", "allOf"):
        if key in node:
            return all(_typed(o) for o in node[key])
    kind = node.get("type")
    if kind is None:
        return False
    if isinstance(kind, list):
        return all(k != "object" and k != "array" for k in kind)
    if kind == "array":
        items = node.get("items")
        return items is not None and (_typed(items) if not isinstance(items, list)
                                      else all(_typed(i) for i in items))
    if kind == "object":
        extra = node.get("additionalProperties")
        if node.get("properties"):
            return extra in (None, False) or _typed(extra)
        return isinstance(extra, dict) and _typed(extra)
    return True


def test_every_response_field_is_typed() -> None:
    found = [f"{schema}.{name}: {str(prop)[:120]}" for schema, name, prop in
             _properties(RESPONSES)
             if not _typed(prop) and (schema, name) not in OPEN_RESPONSE_FIELDS]
    assert not found, "\n".join(found)
    # the open fields listed are still there and still open (else drop them from the list)
    for schema, name in OPEN_RESPONSE_FIELDS:
        assert not _typed(COMPONENTS[schema]["properties"][name]), (schema, name)


OPEN_RESPONSE_CLASSES = {"Problem"}
"""Response classes that answer more members than they declare (``extra="allow"``): only the
RFC 9457 problem document, whose extension members depend on its `code` (open by design).
A columns object (`RecordColumns`) answers one member per field of its rows, typed by its
`additionalProperties`."""


def test_no_new_open_response_class() -> None:
    open_classes = {schema for schema in RESPONSES
                    if COMPONENTS[schema].get("additionalProperties") is True}
    assert open_classes <= OPEN_RESPONSE_CLASSES, sorted(open_classes - OPEN_RESPONSE_CLASSES)
    assert open_classes == OPEN_RESPONSE_CLASSES, "declared now, drop from the list: " + str(
        sorted(OPEN_RESPONSE_CLASSES - open_classes))


@pytest.mark.parametrize("untyped", [
    {"type": "object", "additionalProperties": True},
    {"type": "object"},
    {"type": "array", "items": {}},
    {"title": "Value"},
    {"anyOf": [{"type": "object", "additionalProperties": True}, {"type": "null"}]},
])
def test_the_type_check_catches_untyped_fields(untyped: dict[str, Any]) -> None:
    assert not _typed(untyped)


def test_every_deprecated_name_is_accepted_and_refused_beside_its_new_name() -> None:
    """A renamed request field keeps its old name for one minor version: listed as a
    `deprecated` property of the schema, accepted alone, refused (422) beside the new one."""
    from schemas.common import Renamed

    renamed = {}

    def walk(cls: type) -> None:
        for sub in cls.__subclasses__():
            for old, new in sub.__dict__.get("RENAMED", {}).items():
                renamed[(sub.__name__, old)] = new
            walk(sub)
    walk(Renamed)
    assert len(renamed) >= 8, renamed
    for (schema, old), new in renamed.items():
        props = COMPONENTS[schema]["properties"]
        assert props[old].get("deprecated") is True, (schema, old)
        assert new in props and not props[new].get("deprecated"), (schema, new)


# one request of each renamed field, sent with its old name, its new name and both
BODIES = [
    ("/v1/fit/transform2d", "kind", "model",
     {"kind": "similarity", "source": [[0, 0], [1, 0], [0, 1], [1, 1]],
      "target": [[2, 3], [3.01, 3], [2, 4.01], [3.0, 4.0]],
      "target_covariance": {"sigma": 0.01}}),
    ("/v1/fit/expression", "parameters", "start",
     {"model": "a + b*t", "variables": {"t": [0, 1, 2, 3]},
      "observations": [1.0, 3.1, 4.9, 7.05], "parameters": {"a": 0, "b": 1}}),
    ("/v1/filters/noise-suppression", "sigma_noise", "sigma_n",
     {"filter": "box", "dimension": 1, "size": 3, "sigma_noise": 2.0}),
    ("/v1/fit/relative-pose", "covariance", "std_model",
     {"model": "rotation_only",
      "correspondences": [{"point1": [0.1 * i, -0.05 * i], "point2": [0.1 * i, -0.05 * i],
                           "affinity": [[1.0, 0.0], [0.0, 1.0]]} for i in range(3)],
      "covariance": {"sigma_point": 1e-3, "sigma_affinity": 1e-2}}),
]


@pytest.mark.parametrize("path, old, new, body", BODIES, ids=[b[0] for b in BODIES])
def test_old_and_new_names_give_the_same_answer(path: str, old: str, new: str,
                                                body: dict[str, Any]) -> None:
    with_old = client.post(path, json=body)
    renamed = {(new if k == old else k): v for k, v in body.items()}
    with_new = client.post(path, json=renamed)
    assert with_old.status_code == with_new.status_code == 200, with_old.text[:300]
    assert with_old.json() == with_new.json()
    both = client.post(path, json={**renamed, old: body[old]})
    assert both.status_code == 422, both.text[:300]
    assert old in both.json()["detail"] and new in both.json()["detail"]


def test_noise_suppression_answers_sigma_n_and_its_deprecated_name() -> None:
    r = client.post("/v1/filters/noise-suppression",
                    json={"filter": "box", "dimension": 1, "size": 3, "sigma_n": 2.0}).json()
    # box R_3: H = [1, 1, 1]/3, Σ H² = 1/3, so σ_n̄ = 2/√3 (Förstner's lecture notes, (32.25))
    assert r["sigma_n"] == r["sigma_noise"] == 2.0
    assert r["sigma_filtered"] == pytest.approx(2.0 / 3 ** 0.5, rel=1e-12)


def test_an_error_names_the_field_as_the_request_sent_it() -> None:
    """A request that uses a deprecated name reads its errors under that name; one that uses
    the canonical name under the canonical name."""
    points = {"points": [[1, 0], [0, 1], [-1, 0], [0, -1]]}
    for name in ("parameters", "start"):
        r = client.post("/v1/design/circle2d", json={**points, name: {"cx": 0, "cy": 0,
                                                                      "rr": 1}})
        assert r.status_code == 422, r.text
        assert r.json()["errors"][0]["loc"] == [name, "rr"]
    for name in ("kind", "model"):
        body = {k: v for k, v in BODIES[0][3].items() if k != "kind"}
        r = client.post("/v1/fit/transform2d", json={**body, name: "warp"})
        assert r.status_code == 422, r.text
        assert r.json()["errors"][0]["loc"][0] == name, r.json()


def test_a_deprecated_covariance_form_elsewhere_is_a_422_naming_it() -> None:
    """The two covariance specs carry forms some endpoints do not take: the answer names the
    form (never a silent fallback)."""
    square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    r = client.post("/v1/fit/circle2d", json={
        "points": [[1, 0], [0, 1], [-1, 0], [0, -1], [0.7071, 0.7071]],
        "covariance": {"matrix": [[1.0 if i == j else 0.0 for j in range(10)]
                                  for i in range(10)]}})
    assert r.status_code == 422 and r.json()["errors"][0]["path"] == "covariance.matrix"
    r = client.post("/v1/fit/expression", json={
        "model": "a + b*t", "variables": {"t": [0, 1, 2, 3]},
        "observations": [1.0, 3.1, 4.9, 7.05], "start": {"a": 0, "b": 1},
        "covariance": {"per_variable": {"t": {"sigma": 0.1}}}})
    assert r.status_code == 422, r.text
    r = client.post("/v1/adjust/linear", json={
        "design_matrix": [[1, 0], [0, 1], [1, 1]], "observations": [1, 2, 3.1],
        "covariance": {"per_variable": {"x": {"sigma": 0.1}}}})
    assert r.status_code == 422 and r.json()["errors"][0]["path"] == "covariance.per_variable"
    # the propagation takes the full matrix: the unit square with σ = 0.01 per coordinate has
    # σ_A² = σ²/4 Σ_i d_i² (d_i the diagonal opposite vertex i, √2) = 2σ² = 2e-4
    by_sigma = client.post("/v1/propagate/area", json={"vertices": square,
                                                       "covariance": {"sigma": 0.01}})
    by_matrix = client.post("/v1/propagate/area", json={"vertices": square, "covariance": {
        "matrix": [[1e-4 if i == j else 0.0 for j in range(8)] for i in range(8)]}})
    for r in (by_sigma, by_matrix):
        assert r.status_code == 200, r.text
        assert r.json()["covariance"][0][0] == pytest.approx(2e-4, rel=1e-12)


def test_a_null_deprecated_name_is_absent() -> None:
    body = {k: v for k, v in BODIES[0][3].items() if k != "kind"}
    r = client.post("/v1/fit/transform2d", json={**body, "kind": None, "model": "similarity"})
    assert r.status_code == 200, r.text


def _first_example(path: str) -> dict[str, Any]:
    content = DOC["paths"][path]["post"]["requestBody"]["content"]["application/json"]
    return next(iter(content["examples"].values()))["value"]


def test_the_old_names_work_where_they_are_nested() -> None:
    """Candidates of a comparison and the formula of a Monte Carlo check take the old name
    too, with the same answer; the LSM parameter set likewise."""
    compare = _first_example("/v1/compare/expression")
    old = {**compare, "candidates": [{("parameters" if k == "start" else k): v
                                      for k, v in c.items()} for c in compare["candidates"]]}
    a, b = client.post("/v1/compare/expression", json=compare), \
        client.post("/v1/compare/expression", json=old)
    assert a.status_code == b.status_code == 200, b.text[:300]
    assert a.json()["rankings"] == b.json()["rankings"]
    lsm = _first_example("/v1/match/lsm")
    old_lsm = {("parameters" if k == "model" else k): v for k, v in lsm.items()}
    assert "parameters" in old_lsm
    a, b = client.post("/v1/match/lsm", json=lsm), client.post("/v1/match/lsm", json=old_lsm)
    assert a.status_code == b.status_code == 200, b.text[:300]
    assert a.json()["values"] == b.json()["values"]


def test_the_merged_specs_take_the_forms_of_their_spec() -> None:
    """A prior's covariance as `sigma` (one for both parameters) is `sigmas` repeated; the
    observations of a basis fit as 1×1 `blocks` are `sigmas` (one group per y_i)."""
    linear = _first_example("/v1/adjust/linear")
    prior = {"parameters": ["intercept", "slope"], "mean": [0.5, 1.0]}
    by_sigma = client.post("/v1/adjust/linear", json={
        **linear, "priors": {**prior, "covariance": {"sigma": 0.3}}})
    by_sigmas = client.post("/v1/adjust/linear", json={
        **linear, "priors": {**prior, "covariance": {"sigmas": [0.3, 0.3]}}})
    assert by_sigma.status_code == by_sigmas.status_code == 200, by_sigma.text[:300]
    assert by_sigma.json()["parameters"] == by_sigmas.json()["parameters"]
    # and a prior's blocks are a 422 naming them
    blocks = client.post("/v1/adjust/linear", json={
        **linear, "priors": {**prior, "covariance": {"blocks": [[[0.09]], [[0.09]]]}}})
    assert blocks.status_code == 422
    assert blocks.json()["errors"][0]["path"] == "priors.covariance.blocks"
    basis = _first_example("/v1/fit/basis")
    n = len(basis["x"])
    sigmas = [0.01 * (1 + i % 3) for i in range(n)]
    a = client.post("/v1/fit/basis", json={**basis, "covariance": {"sigmas": sigmas}})
    b = client.post("/v1/fit/basis", json={**basis, "covariance": {
        "blocks": [[[s * s]] for s in sigmas]}})
    assert a.status_code == b.status_code == 200, b.text[:300]
    assert b.json()["parameters"]["values"] == pytest.approx(a.json()["parameters"]["values"],
                                                            rel=1e-12, abs=1e-15)
    assert b.json()["parameters"]["std"] == pytest.approx(a.json()["parameters"]["std"],
                                                         rel=1e-12)


def test_a_deprecated_name_does_not_leak_into_the_next_request() -> None:
    """Which names a request used is forgotten at the next request, even when the old name
    was validated in this very thread (the test client's portal copies its context)."""
    from schemas.transforms import Transform2DRequest

    body = {k: v for k, v in BODIES[0][3].items() if k != "kind"}
    Transform2DRequest.model_validate({**body, "kind": "rigid"})
    r = TestClient(app).post("/v1/fit/transform2d", json={**body, "model": "warp"})
    assert r.status_code == 422 and r.json()["errors"][0]["loc"][0] == "model", r.json()


def _resolve(node: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in node:
        node = COMPONENTS[node["$ref"].rsplit("/", 1)[-1]]
    return node


def _misfit(value: Any, node: dict[str, Any]) -> int:
    """How badly ``value`` fits ``node`` at its top level (to pick an `anyOf` alternative)."""
    node = _resolve(node)
    options = node.get("anyOf") or node.get("oneOf")
    if options:
        return min(_misfit(value, o) for o in options)
    kind = node.get("type")
    if isinstance(value, dict):
        return 0 if kind in (None, "object") and all(k in (node.get("properties") or value)
                                                     for k in value) else 1
    if isinstance(value, list):
        return 0 if kind in (None, "array") else 1
    return 0 if value is None or kind != "null" else 1


def _undeclared(value: Any, node: dict[str, Any], where: str, found: list[str]) -> None:
    """Members of ``value`` that its schema ``node`` does not declare (recursively)."""
    name = node.get("$ref", "").rsplit("/", 1)[-1]
    node = _resolve(node)
    options = node.get("anyOf") or node.get("oneOf")
    if options:
        return _undeclared(value, min(options, key=lambda o: _misfit(value, o)), where, found)
    if name in UNDECLARED_BY_DESIGN:
        return None
    if isinstance(value, dict):
        props = node.get("properties") or {}
        extra = node.get("additionalProperties")
        for key, member in value.items():
            if key in props:
                _undeclared(member, props[key], f"{where}.{key}", found)
            elif isinstance(extra, dict):
                _undeclared(member, extra, f"{where}.{key}", found)
            elif props:
                found.append(f"{where}.{key} ({name or node.get('title')})")
    elif isinstance(value, list) and isinstance(node.get("items"), dict):
        for i, member in enumerate(value):
            _undeclared(member, node["items"], f"{where}[{i}]", found)
    return None


UNDECLARED_BY_DESIGN = {
    "Problem": "RFC 9457 extension members (open by design)",
    "GeometryBlock": "issue 16 item 4 (typed geometry blocks) declares its members",
}
"""Schemas whose answers may carry members they do not name."""


def test_every_stored_answer_has_only_declared_members() -> None:
    """The stored answer to every request example (schemas/examples) carries only members
    its response class declares (a generated client would drop the others)."""
    from schemas import examples as stored

    found: list[str] = []
    checked = 0
    for path, by_name in stored.load().items():
        schema = DOC["paths"][path]["post"]["responses"]["200"]["content"][
            "application/json"]["schema"]
        for name, example in by_name.items():
            _undeclared(example["value"], schema, f"{path}:{name}", found)
            checked += 1
    assert checked > 80
    assert not found, "\n".join(found[:40])


def test_the_member_check_catches_an_undeclared_member() -> None:
    found: list[str] = []
    _undeclared({"value": 1.0, "surplus": 2}, {"$ref": "#/components/schemas/Quantity"},
                "x", found)
    assert found == ["x.surplus (Quantity)"]


def test_a_batch_item_answers_the_response_class_of_its_path() -> None:
    """`BatchItemResult.result` lists the response classes of every JSON POST endpoint (the
    paths an item may name), no more. A point model's route answers `CatalogResponse` with
    its own geometry class (`Circle2dResponse`, …): the batch lists their base, whose
    `geometry` is the union of those classes on `model`."""
    per_model = {e.response.__name__: "CatalogResponse" for e in POINT_MODELS.values()}
    answers = set()
    for path, ops in DOC["paths"].items():
        op = ops.get("post")
        content = (op or {}).get("responses", {}).get("200", {}).get("content", {})
        ref = content.get("application/json", {}).get("schema", {}).get("$ref")
        if ref and path != "/v1/batch":
            name = ref.rsplit("/", 1)[-1]
            answers.add(per_model.get(name, name))
    listed = {o["$ref"].rsplit("/", 1)[-1] for o in _alternatives(
        COMPONENTS["BatchItemResult"]["properties"]["result"])}
    assert listed == answers, sorted(listed ^ answers)


ONE_ESTIMATE = "Estimate"
"""The one class of a value with its std and covariance (docs/api-conventions.md)."""

PROPAGATED = ("propagated or given, with no variance factor: one covariance (`covariance`, "
              "`std`), no empirical members")
DIFFERENT_VALUE_SHAPES = {
    "Parameters": "an estimation answer's `parameters`: the members of an `Estimate` whose "
                  "`covariance` is answered beside it (`EstimationResponse.covariance`, the "
                  "same `ParameterCovariance`), so that the table reads without the U×U "
                  "matrices",
    "DesignParameters": "a design: nothing is observed, so there is no σ̂0 and no empirical "
                        "member (`covariance.theoretical` only)",
    "DesignNetworkPoint": "a network design: theoretical only (nothing observed)",
    "PrecisionResponse": "the precision potential of a patch (a design): theoretical only",
    "PointResult": "a network point as GNU Gama lists it: d coordinates with a d×d "
                   "`covariance` and `covariance_empirical` beside (one array per member in "
                   "the columns layout)",
    "OrientationResult": "one scalar unknown per direction set: `value`, `std`, "
                         "`std_empirical` (its covariances with the points are not answered)",
    "Quantity": "one component of a geometry block; the block holds the joint covariance",
    "LsmResponse": "also the input `lsm` of relative pose and the triplet check "
                   "(`parameter_names`, `values`, `covariance` as `LsmResult` reads them)",
    "MatchedPoint": "a keypoint's image `x2`, `y2` beside the keypoint `x`, `y`: `std` and "
                    "`covariance` are those of (x2, y2)",
    **{name: PROPAGATED for name in (
        "AreaResponse", "CircularityResponse", "ExpressionPropagationResponse",
        "MatrixInverseResponse", "MotionResponse", "RotationResponse", "FirstOrder",
        "SmallRotation", "STransformResponse", "TripletCheckResponse",
        "SurfaceSlopeResponse", "PriorValues")},
}
"""Answers of a value with its std (and covariance) that are not an `Estimate`, and why."""


def test_a_value_with_std_and_covariance_is_an_estimate() -> None:
    """A response class with `std` beside a `value(s)` or a `covariance` is an `Estimate`
    (or extends it), or is listed with the reason it differs."""
    members = set(COMPONENTS[ONE_ESTIMATE]["properties"])
    assert members == {"names", "values", "std", "std_empirical", "covariance"}
    shapes = {}
    for schema in RESPONSES:
        props = set(COMPONENTS[schema].get("properties") or {})
        if "std" in props and props & {"covariance", "value", "values"}:
            shapes[schema] = members <= props
    unexplained = sorted(s for s, one in shapes.items()
                         if not one and s not in DIFFERENT_VALUE_SHAPES)
    assert not unexplained, unexplained
    # the listed ones are still there and still differ (else drop them from the list)
    assert all(shapes.get(s) is False for s in DIFFERENT_VALUE_SHAPES), [
        s for s in DIFFERENT_VALUE_SHAPES if shapes.get(s) is not False]
    # the Estimate is answered (prior estimates, the half transformation of LSM)
    assert {s for s, one in shapes.items() if one} >= {"Estimate", "HalfTransformation"}

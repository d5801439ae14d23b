"""The bad-input catalogue: garbage posted to every kind of endpoint is answered
with a 4xx ``application/problem+json`` document carrying a stable ``code`` and, where the fault
lies in one field, that field's path (``errors[].path``, the JSON path into the request body).

The expected status, code and path are what the contract (app/problems.py, engine/errors.py,
docs/api-conventions.md) promises a careful user — never a 500, never a NaN, never a 200 for
garbage."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from tests.api import strict_json

MAX_BODY = 1_000_000
CLIENT = TestClient(create_app(Settings(max_body_bytes=MAX_BODY, max_seconds=10.0)))

# -- valid bases, each varied by one fault --------------------------------------------------------
LIN = {"design_matrix": [[1, -1], [1, 1], [1, 2], [1, 14]],
       "observations": [0.1271, 1.8932, 3.0604, 10.9139], "covariance": {"sigma": 0.5}}
EXP = {"model": "b1*(1-exp(-b2*x))",
       "variables": {"x": [77.6, 141.1, 239.9, 332.8, 434.8, 536.8, 689.1]},
       "observations": [10.07, 17.94, 29.61, 40.02, 50.76, 61.01, 75.47],
       "start": {"b1": 500, "b2": 0.0001}, "covariance": {"sigma": 0.1}}
X = [4.954, 3.032, -0.127, -0.972, 0.965, 3.909]
Y = [1.522, 3.846, 3.111, 0.467, -1.809, -1.291]
IMP = {"constraint": "(x-xc)**2+(y-yc)**2-r**2", "observed": {"x": X, "y": Y},
       "parameters": {"xc": 1.5, "yc": 0.5, "r": 2.5}, "covariance": {"sigma": 0.02}}
ARC = [[6.8923, -0.0199], [6.7742, 0.4818], [6.6167, 0.9482], [6.3824, 1.3893],
       [6.1342, 1.8396], [5.8269, 2.2088], [5.474, 2.6028]]
SIG = {"sigma": 0.01}
PROP = {"expression": "x*y", "names": ["x", "y"], "mean": [2.0, -1.0],
        "covariance": [[0.25, 0.2], [0.2, 0.64]]}
T2D = {"kind": "similarity", "source": [[-7.0, 7.0], [1.0, 1.0], [2.0, 2.0], [-1.0, -2.0]],
       "target": [[-14.48, 8.50], [4.50, 0.51], [6.00, 3.00], [2.01, -6.49]],
       "target_covariance": SIG}
CMP = {"variables": {"t": [0, 1, 2, 3, 4]}, "observations": [1.0, 2.1, 2.9, 4.2, 5.0],
       "covariance": {"sigma": 0.05}}
LINE = {"name": "line", "model": "a + b*t", "parameters": {"a": 0, "b": 1}}
MC = {"linear": LIN, "samples": 50, "seed": 1}


def raw(text: str) -> bytes:
    return text.encode()


def nested(depth: int) -> bytes:
    return b'{"design_matrix": ' + b"[" * depth + b"]" * depth + b', "observations": [1]}'


SINGULAR = [[1, 2], [2, 4], [3, 6], [4, 8]]
CASES: list[tuple[str, str, str, Any, int, str, str | None, str | None]] = [
    # (name, method, url, body (dict → JSON, bytes → raw), status, code, errors[].path,
    #  a phrase the detail must contain)
    # ---- linear adjustment: shapes, numbers, covariance, rank ----
    ("lin-length-mismatch", "POST", "/v1/adjust/linear", {**LIN, "observations": [1, 2, 3]},
     422, "invalid_input", "observations", None),
    ("lin-ragged-design", "POST", "/v1/adjust/linear",
     {**LIN, "design_matrix": [[1, -1], [1], [1, 2], [1, 14]]}, 422, "invalid_input",
     "design_matrix", None),
    ("lin-design-not-a-matrix", "POST", "/v1/adjust/linear", {**LIN, "design_matrix": [1, 2]},
     422, "validation_error", "design_matrix[0]", None),
    ("lin-empty-arrays", "POST", "/v1/adjust/linear",
     {**LIN, "design_matrix": [], "observations": []}, 422, "invalid_input", "design_matrix",
     None),
    ("lin-nan-token", "POST", "/v1/adjust/linear",
     raw('{"design_matrix": [[1, -1], [1, 1], [1, 2], [1, 14]], '
         '"observations": [0.1, NaN, 2, 3]}'), 422, "validation_error", "observations[1]",
     None),
    ("lin-infinity-token-in-design", "POST", "/v1/adjust/linear",
     raw('{"design_matrix": [[1, -1], [1, Infinity], [1, 2], [1, 14]], '
         '"observations": [0.1, 1, 2, 3]}'), 422, "validation_error", "design_matrix[1][1]",
     None),
    ("lin-overflowing-number", "POST", "/v1/adjust/linear",
     raw('{"design_matrix": [[1, -1], [1, 1], [1, 2], [1, 14]], '
         '"observations": [1e400, 1, 2, 3]}'), 422, "validation_error", "observations[0]",
     None),
    ("lin-string-for-number", "POST", "/v1/adjust/linear",
     {**LIN, "observations": [1, "2", 2, 3]}, 422, "validation_error", "observations[1]",
     None),
    ("lin-boolean-for-number", "POST", "/v1/adjust/linear",
     {**LIN, "observations": [True, 1, 2, 3]}, 422, "validation_error", "observations[0]",
     None),
    ("lin-boolean-sigma", "POST", "/v1/adjust/linear", {**LIN, "covariance": {"sigma": True}},
     422, "validation_error", "covariance.sigma", None),
    ("lin-zero-sigma", "POST", "/v1/adjust/linear", {**LIN, "covariance": {"sigma": 0}},
     422, "invalid_covariance", "covariance.sigma", "positive"),
    ("lin-negative-sigma", "POST", "/v1/adjust/linear",
     {**LIN, "covariance": {"sigmas": [1, 1, -1, 1]}}, 422, "invalid_covariance",
     "covariance.sigmas[2]", None),
    ("lin-non-symmetric-covariance", "POST", "/v1/adjust/linear",
     {**LIN, "covariance": {"matrix": [[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0],
                                       [0, 0, 0, 1]]}},
     422, "invalid_covariance", "covariance.matrix", "symmetric"),
    ("lin-indefinite-covariance", "POST", "/v1/adjust/linear",
     {**LIN, "covariance": {"matrix": [[1, 2, 0, 0], [2, 1, 0, 0], [0, 0, 1, 0],
                                       [0, 0, 0, 1]]}},
     422, "invalid_covariance", "covariance.matrix", "positive definite"),
    ("lin-covariance-wrong-size", "POST", "/v1/adjust/linear",
     {**LIN, "covariance": {"matrix": [[1, 0], [0, 1]]}}, 422, "invalid_input",
     "covariance.matrix", None),
    ("lin-singular-design", "POST", "/v1/adjust/linear", {**LIN, "design_matrix": SINGULAR},
     422, "rank_deficient", "design_matrix", "x1 - 0.5*x2"),
    ("lin-rank-deficient-3-columns", "POST", "/v1/adjust/linear",
     {**LIN, "design_matrix": [[1, 2, 3], [1, 3, 4], [1, 4, 5], [1, 5, 6]]},
     422, "rank_deficient", "design_matrix", "x1 + x2 - x3"),
    ("lin-fewer-observations-than-parameters", "POST", "/v1/adjust/linear",
     {"design_matrix": [[1, 2, 3]], "observations": [1.0]}, 422, "not_enough_observations",
     "observations", None),
    ("lin-duplicate-parameter-names", "POST", "/v1/adjust/linear",
     {**LIN, "parameter_names": ["a", "a"]}, 422, "invalid_input", "parameter_names[1]",
     "twice"),
    ("lin-unknown-parameter-of-interest", "POST", "/v1/adjust/linear",
     {**LIN, "parameters_of_interest": ["zz"]}, 422, "invalid_input",
     "parameters_of_interest[0]", "zz"),
    ("lin-unknown-field", "POST", "/v1/adjust/linear", {**LIN, "sigma": 0.5},
     422, "validation_error", "sigma", None),
    ("lin-group-index-out-of-range", "POST", "/v1/adjust/linear",
     {**LIN, "groups": [[0, 1], [2, 9]]}, 422, "invalid_input", "groups[1][1]", None),
    ("lin-two-strategies", "POST", "/v1/adjust/linear",
     {**LIN, "options": {"outliers": "snooping", "robust": {"norm": "huber"}}},
     422, "validation_error", "options", None),
    ("lin-snooping-without-redundancy", "POST", "/v1/adjust/linear",
     {"design_matrix": [[1, 0], [0, 1]], "observations": [1, 2], "covariance": SIG,
      "options": {"outliers": "snooping"}}, 422, "not_enough_observations",
     "options.outliers", "redundancy"),
    # ---- the body itself ----
    ("body-not-json", "POST", "/v1/adjust/linear", raw("hello"), 400, "malformed_json", None,
     None),
    ("body-truncated-json", "POST", "/v1/adjust/linear", raw('{"observations": [1, 2'), 400,
     "malformed_json", None, None),
    ("body-deeply-nested-lists", "POST", "/v1/adjust/linear", nested(100_000), 400,
     "malformed_json", None, None),
    ("body-deeply-nested-objects", "POST", "/v1/fit/expression",
     b'{"variables": ' + b'{"a": ' * 100_000 + b"1" + b"}" * 100_000 + b"}", 400,
     "malformed_json", None, None),
    ("body-huge-integer", "POST", "/v1/adjust/linear",
     raw('{"observations": [' + "9" * 5000 + "]}"), 422, "validation_error",
     "observations[0]", "5000 digits"),
    ("body-too-large", "POST", "/v1/adjust/linear",
     raw('{"observations": [' + "1.0," * (MAX_BODY // 4) + "1]}"), 413,
     "request_too_large", None, None),
    ("body-an-array", "POST", "/v1/adjust/linear", raw("[1, 2, 3]"), 422, "validation_error",
     "", None),
    # ---- explicit expression: malicious and wrong formulas ----
    ("exp-attribute-access", "POST", "/v1/fit/expression", {**EXP, "model": "x.__class__"},
     422, "invalid_expression", "model", "attribute"),
    ("exp-dunder-import", "POST", "/v1/fit/expression",
     {**EXP, "model": "__import__('os').system('ls')"}, 422, "invalid_expression", "model",
     "dunder"),
    ("exp-lambda", "POST", "/v1/fit/expression", {**EXP, "model": "(lambda b1: b1)(x)"},
     422, "invalid_expression", "model", None),
    ("exp-huge-exponent", "POST", "/v1/fit/expression", {**EXP, "model": "b1*x**10**10"},
     422, "invalid_expression", "model", "exponent"),
    ("exp-huge-constant-power", "POST", "/v1/fit/expression",
     {**EXP, "model": "b2*x + b1*9**9**9"}, 422, "invalid_expression", "model", "exponent"),
    ("exp-very-long", "POST", "/v1/fit/expression",
     {**EXP, "model": "+".join(["b1*x"] * 20_000) + "+b2"}, 422, "invalid_expression",
     "model", "too long"),
    ("exp-deep-parentheses", "POST", "/v1/fit/expression",
     {**EXP, "model": "(" * 600 + "b1*x+b2" + ")" * 600}, 422, "invalid_expression", "model",
     "nested"),
    ("exp-unary-chain", "POST", "/v1/fit/expression",
     {**EXP, "model": "-" * 1500 + "b1*x+b2"}, 422, "invalid_expression", "model", None),
    ("exp-subscript", "POST", "/v1/fit/expression", {**EXP, "model": "b1*x[0]+b2"},
     422, "invalid_expression", "model", None),
    ("exp-statement", "POST", "/v1/fit/expression", {**EXP, "model": "b1*x; import os"},
     422, "invalid_expression", "model", None),
    ("exp-syntax-error", "POST", "/v1/fit/expression", {**EXP, "model": "b1*(1-"},
     422, "invalid_expression", "model", None),
    ("exp-unknown-name", "POST", "/v1/fit/expression", {**EXP, "model": "b1*(1-exp(-b2*z))"},
     422, "invalid_expression", "model", "'z'"),
    ("exp-parameter-not-in-model", "POST", "/v1/fit/expression",
     {**EXP, "start": {"b1": 500, "b2": 0.0001, "b3": 1}}, 422, "invalid_input",
     "start.b3", None),
    ("exp-dunder-parameter-name", "POST", "/v1/fit/expression",
     {**EXP, "model": "__b1*(1-exp(-b2*x))", "start": {"__b1": 500, "b2": 0.0001}},
     422, "invalid_expression", "start.__b1", None),
    ("exp-name-both-parameter-and-variable", "POST", "/v1/fit/expression",
     {**EXP, "start": {"b1": 500, "b2": 0.0001, "x": 1}}, 422, "invalid_input",
     "variables.x", None),
    ("exp-variable-length", "POST", "/v1/fit/expression", {**EXP, "observations": [1, 2, 3]},
     422, "invalid_input", "variables.x", None),
    ("exp-string-start-value", "POST", "/v1/fit/expression",
     {**EXP, "start": {"b1": "500", "b2": 0.0001}}, 422, "validation_error",
     "start.b1", None),
    ("exp-not-finite-at-start", "POST", "/v1/fit/expression",
     {**EXP, "model": "b1*log(b2-x)"}, 422, "non_finite_model", "parameters", None),
    ("exp-model-and-constraint", "POST", "/v1/fit/expression", {**EXP, "constraint": "x-b1"},
     422, "validation_error", "", "exactly one"),
    # ---- implicit expression ----
    ("imp-unequal-observed-lengths", "POST", "/v1/fit/expression",
     {**IMP, "observed": {"x": X[:5], "y": Y}}, 422, "invalid_input", "observed.y", None),
    ("imp-negative-sigma", "POST", "/v1/fit/expression",
     {**IMP, "covariance": {"per_variable": {"x": {"sigma": -1}, "y": {"sigma": 0.02}}}},
     422, "invalid_covariance", "covariance.per_variable.x.sigma", None),
    ("imp-lambda-in-constraint", "POST", "/v1/fit/expression",
     {**IMP, "constraint": "(lambda: x)()"}, 422, "invalid_expression", "constraint", None),
    ("imp-dunder-observed-name", "POST", "/v1/fit/expression",
     {**IMP, "constraint": "(__x-xc)**2+(y-yc)**2-r**2", "observed": {"__x": X, "y": Y}},
     422, "invalid_expression", "observed.__x", None),
    ("imp-fewer-constraints-than-parameters", "POST", "/v1/fit/expression",
     {**IMP, "observed": {"x": X[:2], "y": Y[:2]}}, 422, "not_enough_observations",
     "parameters", None),
    ("imp-snooping-without-redundancy", "POST", "/v1/fit/expression",
     {**IMP, "observed": {"x": X[:3], "y": Y[:3]}, "options": {"outliers": "snooping"}},
     422, "not_enough_observations", "options.outliers", None),
    # ---- catalog fits: degenerate geometry ----
    ("circle-collinear", "POST", "/v1/fit/circle2d",
     {"points": [[0, 0], [1, 1], [2, 2], [3, 3], [4, 4]], "covariance": SIG}, 422,
     "degenerate_configuration", "points", "collinear"),
    ("circle-coincident", "POST", "/v1/fit/circle2d", {"points": [[1, 1]] * 5,
                                                       "covariance": SIG},
     422, "degenerate_configuration", "points", "coincide"),
    ("circle-three-columns", "POST", "/v1/fit/circle2d",
     {"points": [[1, 1, 1]] * 5, "covariance": SIG}, 422, "invalid_input", "points", None),
    ("circle-empty", "POST", "/v1/fit/circle2d", {"points": [], "covariance": SIG}, 422,
     "validation_error", "points", None),
    ("circle-two-points", "POST", "/v1/fit/circle2d",
     {"points": [[0, 0], [1, 1]], "covariance": SIG}, 422, "not_enough_observations",
     "points", None),
    ("circle-snooping-without-redundancy", "POST", "/v1/fit/circle2d",
     {"points": [[1, 0], [0, 1], [-1, 0]], "covariance": SIG,
      "options": {"outliers": "snooping"}}, 422, "not_enough_observations",
     "options.outliers", None),
    ("circle-unknown-field", "POST", "/v1/fit/circle2d", {"points": ARC, "covariance": SIG,
                                                          "sigma": 1},
     422, "validation_error", "sigma", None),
    ("line-coincident", "POST", "/v1/fit/line2d", {"points": [[1, 1]] * 4, "covariance": SIG},
     422, "degenerate_configuration", "points", None),
    ("plane-collinear", "POST", "/v1/fit/plane3d",
     {"points": [[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]], "covariance": SIG},
     422, "degenerate_configuration", "points", "collinear"),
    ("sphere-coplanar", "POST", "/v1/fit/sphere3d",
     {"points": [[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [0.7, 0.7, 0]],
      "covariance": SIG}, 422, "degenerate_configuration", "points", "coplanar"),
    ("ellipse-collinear", "POST", "/v1/fit/ellipse2d",
     {"points": [[i, 2 * i] for i in range(8)], "covariance": SIG}, 422,
     "degenerate_configuration", "points", "collinear"),
    # ---- transforms ----
    ("t2d-length-mismatch", "POST", "/v1/fit/transform2d", {**T2D, "target": T2D["target"][:2]},
     422, "invalid_input", "target", None),
    ("t2d-coincident-source", "POST", "/v1/fit/transform2d",
     {**T2D, "source": [[1, 1]] * 4}, 422, "degenerate_configuration", "source", None),
    ("t2d-unknown-kind", "POST", "/v1/fit/transform2d", {**T2D, "kind": "warp"}, 422,
     "validation_error", "kind", None),
    ("t2d-homography-collinear", "POST", "/v1/fit/transform2d",
     {"kind": "homography", "source": [[i, i] for i in range(6)],
      "target": [[i, 2 * i] for i in range(6)], "target_covariance": SIG},
     422, "degenerate_configuration", "source", "collinear"),
    ("t3d-rigid-collinear", "POST", "/v1/fit/transform3d",
     {"kind": "rigid", "source": [[i, i, i] for i in range(4)],
      "target": [[i, i, i] for i in range(4)], "target_covariance": SIG},
     422, "degenerate_configuration", "source", "collinear"),
    # ---- propagation ----
    ("prop-non-symmetric", "POST", "/v1/propagate/expression",
     {**PROP, "covariance": [[0.25, 0.2], [0.1, 0.64]]}, 422, "invalid_covariance",
     "covariance", "symmetric"),
    ("prop-indefinite", "POST", "/v1/propagate/expression",
     {**PROP, "covariance": [[0.25, 1], [1, 0.64]]}, 422, "invalid_covariance", "covariance",
     None),
    ("prop-negative-variance", "POST", "/v1/propagate/expression",
     {**PROP, "covariance": [[-0.25, 0], [0, 0.64]]}, 422, "invalid_covariance", "covariance",
     None),
    ("prop-duplicate-names", "POST", "/v1/propagate/expression", {**PROP, "names": ["x", "x"]},
     422, "invalid_expression", "names", "twice"),
    ("prop-mean-length", "POST", "/v1/propagate/expression", {**PROP, "mean": [2.0]}, 422,
     "invalid_input", "mean", None),
    ("prop-attribute-access", "POST", "/v1/propagate/expression",
     {**PROP, "expression": "x.__class__"}, 422, "invalid_expression", "expression", None),
    ("prop-huge-exponent", "POST", "/v1/propagate/expression",
     {**PROP, "expression": "x**(10**10)"}, 422, "invalid_expression", "expression", None),
    ("prop-not-finite-at-mean", "POST", "/v1/propagate/expression",
     {**PROP, "expression": "log(x-2)"}, 422, "non_finite_model", "expression", None),
    ("prop-inverse-singular", "POST", "/v1/propagate/matrix-inverse",
     {"matrix": [[1, 2], [2, 4]], "covariance": [[0] * 4] * 4, "vec_order": "row_major"},
     422, "degenerate_configuration", "matrix", "singular"),
    ("prop-inverse-not-square", "POST", "/v1/propagate/matrix-inverse",
     {"matrix": [[1, 2, 3], [2, 4, 5]], "covariance": [[0] * 6] * 6,
      "vec_order": "row_major"}, 422, "invalid_input", "matrix", None),
    ("prop-area-two-vertices", "POST", "/v1/propagate/area",
     {"vertices": [[0, 0], [1, 1]], "covariance": {"sigma": 0.1}}, 422,
     "degenerate_configuration", "vertices", None),
    ("prop-motion-unknown-operation", "POST", "/v1/propagate/motion/frobnicate",
     {"representation": "exponential", "motions": []}, 422, "validation_error",
     "path.operation", None),
    # ---- design (no observations) ----
    ("design-rank-deficient", "POST", "/v1/design/linear",
     {"design_matrix": SINGULAR, "covariance": {"sigma": 0.5}}, 422, "rank_deficient",
     "design_matrix", "x1 - 0.5*x2"),
    ("design-zero-sigma", "POST", "/v1/design/linear",
     {"design_matrix": LIN["design_matrix"], "covariance": {"sigma": 0}}, 422,
     "invalid_covariance", "covariance.sigma", None),
    ("design-infinity-token", "POST", "/v1/design/linear",
     raw('{"design_matrix": [[1, -1], [1, 1], [1, 2], [1, -Infinity]], '
         '"covariance": {"sigma": 1}}'), 422, "validation_error", "design_matrix[3][1]", None),
    ("design-circle-collinear", "POST", "/v1/design/circle2d",
     {"points": [[0, 0], [1, 1], [2, 2], [3, 3]], "covariance": SIG}, 422,
     "degenerate_configuration", "points", None),
    # ---- Monte Carlo check ----
    ("check-too-many-samples", "POST", "/v1/check/monte-carlo", {**MC, "samples": 10**7},
     413, "limit_exceeded", "samples", None),
    ("check-zero-samples", "POST", "/v1/check/monte-carlo", {**MC, "samples": 0}, 422,
     "validation_error", "samples", None),
    ("check-unknown-truth-parameter", "POST", "/v1/check/monte-carlo",
     {**MC, "truth": {"x1": 1, "zz": 2}}, 422, "invalid_input", "truth.zz", None),
    ("check-two-problems", "POST", "/v1/check/monte-carlo", {**MC, "expression": IMP}, 422,
     "validation_error", "", None),
    ("check-rank-deficient-problem", "POST", "/v1/check/monte-carlo",
     {**MC, "linear": {**LIN, "design_matrix": SINGULAR}}, 422, "rank_deficient",
     "linear.design_matrix", "x1 - 0.5*x2"),
    ("check-negative-sigma-in-problem", "POST", "/v1/check/monte-carlo",
     {**MC, "linear": {**LIN, "covariance": {"sigmas": [1, -1, 1, 1]}}}, 422,
     "invalid_covariance", "linear.covariance.sigmas[1]", None),
    # ---- model comparison ----
    ("compare-duplicate-candidate-names", "POST", "/v1/compare/expression",
     {**CMP, "candidates": [LINE, LINE]}, 422, "invalid_input", "candidates", None),
    ("compare-no-candidates", "POST", "/v1/compare/expression", {**CMP, "candidates": []},
     422, "validation_error", "candidates", None),
    ("compare-malicious-candidate", "POST", "/v1/compare/expression",
     {**CMP, "candidates": [{"name": "m", "model": "t.__class__", "parameters": {"a": 0}}]},
     422, "invalid_expression", "candidates[0].model", "attribute"),
    ("compare-points-too-few", "POST", "/v1/compare/points",
     {"points": [[0, 0], [1, 1]], "covariance": SIG, "candidates": [{"model": "circle2d"}]},
     422, "not_enough_observations", "points", None),
    # ---- report of a stored result ----
    ("report-empty-object", "POST", "/v1/report", {}, 422, "validation_error", "parameters",
     None),
    ("report-result-not-an-object", "POST", "/v1/report", {"result": "hello"}, 422,
     "validation_error", "result", None),
    ("report-nan-token", "POST", "/v1/report",
     raw('{"result": {"parameters": {"names": ["a"], "values": [NaN], "std": [1]}}}'), 422,
     "validation_error", "result.parameters.values[0]", None),
]


def test_the_catalogue_is_broad() -> None:
    assert len({c[0] for c in CASES}) == len(CASES) >= 40
    endpoints = {c[2] for c in CASES}
    for family in ("/v1/adjust/", "/v1/fit/expression", "/v1/fit/circle2d", "/v1/fit/transform",
                   "/v1/propagate/", "/v1/design/", "/v1/check/", "/v1/compare/", "/v1/report"):
        assert any(e.startswith(family) for e in endpoints), family


@pytest.mark.parametrize(("name", "method", "url", "body", "status", "code", "path", "phrase"),
                         CASES, ids=[c[0] for c in CASES])
def test_bad_input(name: str, method: str, url: str, body: Any, status: int, code: str,
                   path: str | None, phrase: str | None) -> None:
    if isinstance(body, bytes):
        r = CLIENT.request(method, url, content=body,
                           headers={"content-type": "application/json"})
    else:
        r = CLIENT.request(method, url, json=body)
    assert r.status_code == status, r.text[:2000]
    assert r.headers["content-type"] == "application/problem+json"
    doc = strict_json(r)
    assert doc["status"] == status and doc["code"] == code, doc
    assert doc["type"] == f"https://baarda.dev/problems/{code}"
    assert doc["instance"] == url
    assert isinstance(doc["detail"], str) and doc["detail"]
    assert "Traceback" not in r.text and "File \"" not in r.text
    if phrase is not None:
        assert phrase in doc["detail"], doc["detail"]
    if path is None:
        assert not doc.get("errors"), doc
        return
    paths = [e["path"] for e in doc["errors"]]
    assert path in paths, paths
    for e in doc["errors"]:
        assert isinstance(e["loc"], list) and isinstance(e["detail"], str) and e["detail"]


def test_rank_deficiency_names_the_undetermined_combination() -> None:
    doc = CLIENT.post("/v1/adjust/linear",
                      json={**LIN, "design_matrix": SINGULAR,
                            "parameter_names": ["a", "b"]}).json()
    assert doc["code"] == "rank_deficient"
    (combo,) = doc["null_space"]
    # the null space of A = [1 2]·t is (2, -1)/√5 up to scale: b = -a/2
    assert combo["b"] / combo["a"] == pytest.approx(-0.5, rel=1e-6)
    assert "a - 0.5*b" in doc["detail"]


def test_non_convergence_carries_the_history() -> None:
    r = CLIENT.post("/v1/fit/expression", json={**EXP, "model": "b1*exp(b2*x)",
                                                "start": {"b1": 1, "b2": 1}})
    assert r.status_code == 422
    doc = strict_json(r)
    assert doc["code"] == "not_converged"
    assert [e["path"] for e in doc["errors"]] == ["parameters"]
    history = doc["history"]
    assert len(history) >= 2 and [h["iteration"] for h in history] == list(range(len(history)))


def test_service_is_fine_after_the_catalogue() -> None:
    r = CLIENT.post("/v1/adjust/linear", json=LIN)
    assert r.status_code == 200
    expected = np.linalg.lstsq(np.array(LIN["design_matrix"], float), LIN["observations"],
                               rcond=None)[0]
    assert r.json()["parameters"]["values"] == pytest.approx(expected, abs=1e-10)

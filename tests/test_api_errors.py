"""Errors through HTTP: every failure is an RFC 9457 problem document with a stable code and,
for field errors, the JSON path of the offending field."""

from __future__ import annotations

import json
import logging
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app import responses
from app.main import create_app
from app.problems import format_path
from app.settings import Settings
from engine.errors import ExpressionError, NotConverged
from tests.api import strict_json

URL = "/v1/adjust/linear"
GOOD = {"design_matrix": [[1, -1], [1, 1], [1, 2], [1, 14]],
        "observations": [0.1271, 1.8932, 3.0604, 10.9139], "covariance": {"sigma": 0.5}}


def problem(response, status: int, code: str) -> dict:
    """Check the problem envelope and return the parsed document."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == "application/problem+json"
    doc = strict_json(response)
    assert doc["status"] == status
    assert doc["code"] == code
    assert doc["type"] == f"https://baarda.dev/problems/{code}"
    assert isinstance(doc["title"], str) and doc["title"]
    assert isinstance(doc["detail"], str) and doc["detail"]
    assert "Traceback" not in response.text
    return doc


def first_error(doc: dict) -> dict:
    assert doc["errors"], doc
    return doc["errors"][0]


@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings()))


def post(client: TestClient, **changes):
    body = {**GOOD, **changes}
    return client.post(URL, json={k: v for k, v in body.items() if v is not None})


# -- shapes and numbers ------------------------------------------------------------------------
def test_shape_mismatch(client: TestClient) -> None:
    doc = problem(post(client, observations=[1.0, 2.0, 3.0]), 422, "invalid_input")
    e = first_error(doc)
    assert e["path"] == "observations" and e["loc"] == ["observations"]
    assert "4" in doc["detail"] and "3" in doc["detail"]
    assert doc["instance"] == URL


def test_ragged_design_matrix(client: TestClient) -> None:
    doc = problem(post(client, design_matrix=[[1, -1], [1], [1, 2], [1, 14]]), 422,
                  "invalid_input")
    assert first_error(doc)["path"] == "design_matrix"


@pytest.mark.parametrize("token", ["1e999", "-1e999", "NaN", "Infinity"])
def test_non_finite_numbers_are_422_with_path(client: TestClient, token: str) -> None:
    body = ('{"design_matrix": [[1, -1], [1, 1], [1, 2], [1, 14]], '
            f'"observations": [0.1, 1.9, {token}, 10.9]}}')
    r = client.post(URL, content=body, headers={"content-type": "application/json"})
    doc = problem(r, 422, "validation_error")
    e = first_error(doc)
    assert e["path"] == "observations[2]"
    assert e["loc"] == ["observations", 2]
    assert "finite" in e["detail"]


def test_non_finite_in_nested_covariance(client: TestClient) -> None:
    body = ('{"design_matrix": [[1, -1], [1, 1], [1, 2], [1, 14]], '
            '"observations": [0.1, 1.9, 3.0, 10.9], '
            '"covariance": {"blocks": [[[1]], [[1]], [[1]], [[1e999]]]}}')
    r = client.post(URL, content=body, headers={"content-type": "application/json"})
    assert first_error(problem(r, 422, "validation_error"))["path"] == \
        "covariance.blocks[3][0][0]"


def test_wrong_types(client: TestClient) -> None:
    doc = problem(post(client, observations=[0.1, "1.9", 3.0, True]), 422, "validation_error")
    assert [e["path"] for e in doc["errors"]] == ["observations[1]", "observations[3]"]


def test_missing_required_field(client: TestClient) -> None:
    r = client.post(URL, json={"observations": [1.0]})
    e = first_error(problem(r, 422, "validation_error"))
    assert e["path"] == "design_matrix" and e["type"] == "missing"


# -- covariance --------------------------------------------------------------------------------
def test_not_positive_definite_matrix(client: TestClient) -> None:
    r = client.post(URL, json={"design_matrix": [[1], [1]], "observations": [1.0, 1.2],
                               "covariance": {"matrix": [[1, 2], [2, 1]]}})
    doc = problem(r, 422, "invalid_covariance")
    assert first_error(doc)["path"] == "covariance.matrix"
    assert "positive definite" in doc["detail"]


def test_asymmetric_matrix(client: TestClient) -> None:
    r = client.post(URL, json={"design_matrix": [[1], [1]], "observations": [1.0, 1.2],
                               "covariance": {"matrix": [[1, 0.5], [0.1, 1]]}})
    doc = problem(r, 422, "invalid_covariance")
    assert "symmetric" in doc["detail"]
    assert first_error(doc)["path"] == "covariance.matrix"


def test_negative_sigma(client: TestClient) -> None:
    doc = problem(post(client, covariance={"sigma": -0.5}), 422, "invalid_covariance")
    assert first_error(doc)["path"] == "covariance.sigma"


def test_zero_sigma_rejected_in_linear_model(client: TestClient) -> None:
    doc = problem(post(client, covariance={"sigmas": [0.5, 0.5, 0.0, 0.5]}), 422,
                  "invalid_covariance")
    assert first_error(doc)["path"] == "covariance.sigmas[2]"


def test_wrong_number_of_sigmas(client: TestClient) -> None:
    doc = problem(post(client, covariance={"sigmas": [0.5, 0.5, 0.5]}), 422, "invalid_input")
    assert first_error(doc)["path"] == "covariance.sigmas"
    assert "4" in doc["detail"]


def test_two_covariance_forms(client: TestClient) -> None:
    doc = problem(post(client, covariance={"sigma": 0.5, "sigmas": [1, 1, 1, 1]}), 422,
                  "validation_error")
    e = first_error(doc)
    assert e["path"] == "covariance"
    assert "exactly one" in e["detail"]


def test_empty_covariance_object(client: TestClient) -> None:
    doc = problem(post(client, covariance={}), 422, "validation_error")
    assert first_error(doc)["path"] == "covariance"


def test_blocks_not_matching_groups(client: TestClient) -> None:
    groups = [[0, 1], [2, 3]]
    doc = problem(post(client, groups=groups, covariance={"blocks": [[[1]], [[1]], [[1]]]}),
                  422, "invalid_input")
    assert first_error(doc)["path"] == "covariance.blocks"
    doc = problem(post(client, groups=groups,
                       covariance={"blocks": [[[1, 0], [0, 1]], [[1]]]}), 422, "invalid_input")
    assert first_error(doc)["path"] == "covariance.blocks[1]"
    assert "2×2" in doc["detail"]


def test_block_not_positive_definite(client: TestClient) -> None:
    doc = problem(post(client, groups=[[0, 1], [2, 3]],
                       covariance={"blocks": [[[1, 0], [0, 1]], [[1, 2], [2, 1]]]}), 422,
                  "invalid_covariance")
    assert first_error(doc)["path"] == "covariance.blocks[1]"


# -- groups ------------------------------------------------------------------------------------
def test_groups_overlap(client: TestClient) -> None:
    doc = problem(post(client, groups=[[0, 1], [1, 2], [3]]), 422, "invalid_input")
    assert first_error(doc)["path"] == "groups[1][0]"
    assert "partition" in doc["detail"]


def test_groups_incomplete(client: TestClient) -> None:
    doc = problem(post(client, groups=[[0, 1], [2]]), 422, "invalid_input")
    assert first_error(doc)["path"] == "groups"
    assert "[3]" in doc["detail"]


def test_group_index_out_of_range(client: TestClient) -> None:
    doc = problem(post(client, groups=[[0, 7], [1], [2], [3]]), 422, "invalid_input")
    assert first_error(doc)["path"] == "groups[0][1]"


def test_group_index_not_integer(client: TestClient) -> None:
    doc = problem(post(client, groups=[[0, 1.5], [2], [3]]), 422, "validation_error")
    assert first_error(doc)["path"] == "groups[0][1]"


# -- the model ---------------------------------------------------------------------------------
def test_rank_deficient_names_the_combination(client: TestClient) -> None:
    r = client.post(URL, json={"design_matrix": [[1, 1], [2, 2], [3, 3]],
                               "observations": [1.0, 2.1, 2.9],
                               "parameter_names": ["a", "b"]})
    doc = problem(r, 422, "rank_deficient")
    (combo,) = doc["null_space"]  # one direction: a and b enter only as a + b
    assert combo == {"a": pytest.approx(1.0), "b": pytest.approx(-1.0)}
    assert "parameter combination" in doc["detail"]
    assert "a - b" in doc["detail"]
    assert first_error(doc)["path"] == "design_matrix"


def test_not_enough_observations(client: TestClient) -> None:
    doc = problem(client.post(URL, json={"design_matrix": [[1, 2]], "observations": [1.0]}),
                  422, "not_enough_observations")
    assert first_error(doc)["path"] == "observations"


def test_parameter_names_and_interest(client: TestClient) -> None:
    doc = problem(post(client, parameter_names=["a"]), 422, "invalid_input")
    assert first_error(doc)["path"] == "parameter_names"
    doc = problem(post(client, parameter_names=["a", "b"], parameters_of_interest=["c"]),
                  422, "invalid_input")
    assert first_error(doc)["path"] == "parameters_of_interest[0]"
    assert "a, b" in doc["detail"]
    doc = problem(post(client, parameters_of_interest=[True]), 422, "validation_error")
    assert first_error(doc)["path"] == "parameters_of_interest[0]"


def test_options(client: TestClient) -> None:
    doc = problem(post(client, options={"alpha": 1.5}), 422, "invalid_input")
    assert first_error(doc)["path"] == "options.alpha"
    doc = problem(post(client, options={"alpha": 0.01, "delta0": 4}), 422, "validation_error")
    assert first_error(doc)["path"] == "options"
    assert "not both" in first_error(doc)["detail"]


def test_unknown_fields(client: TestClient) -> None:
    doc = problem(post(client, design=[[1]]), 422, "validation_error")
    e = first_error(doc)
    assert e["path"] == "design" and e["type"] == "extra_forbidden"
    doc = problem(post(client, options={"alfa": 0.01}), 422, "validation_error")
    assert first_error(doc)["path"] == "options.alfa"
    doc = problem(post(client, covariance={"sigma": 1, "rho": 0.3}), 422, "validation_error")
    assert "covariance.rho" in [e["path"] for e in doc["errors"]]


# -- transport ---------------------------------------------------------------------------------
def test_malformed_json(client: TestClient) -> None:
    r = client.post(URL, content='{"design_matrix": [[1, 2]],\n "observations": [1,}',
                    headers={"content-type": "application/json"})
    doc = problem(r, 400, "malformed_json")
    assert doc["position"] == 48
    assert "line 2" in doc["detail"]


def test_body_not_an_object(client: TestClient) -> None:
    r = client.post(URL, content="[1, 2]", headers={"content-type": "application/json"})
    assert first_error(problem(r, 422, "validation_error"))["path"] == ""


def test_wrong_content_type(client: TestClient) -> None:
    r = client.post(URL, content=json.dumps(GOOD), headers={"content-type": "text/plain"})
    assert "application/json" in problem(r, 415, "unsupported_media_type")["detail"]


def test_unknown_route(client: TestClient) -> None:
    doc = problem(client.get("/v1/nothing"), 404, "not_found")
    assert doc["instance"] == "/v1/nothing"
    assert "/v1/nothing" in doc["detail"]


def test_method_not_allowed(client: TestClient) -> None:
    r = client.get(URL)
    doc = problem(r, 405, "method_not_allowed")
    assert r.headers["allow"] == "POST"
    assert "POST" in doc["detail"]


def test_body_too_large_by_content_length() -> None:
    small = TestClient(create_app(Settings(max_body_bytes=300)))
    assert small.post(URL, json=GOOD).status_code == 200  # 118 bytes: under the limit
    big = {**GOOD, "parameter_names": ["a" * 200, "b" * 200]}
    doc = problem(small.post(URL, json=big), 413, "request_too_large")
    assert doc["limit_bytes"] == 300
    assert "300" in doc["detail"]


def test_body_too_large_streamed() -> None:
    small = TestClient(create_app(Settings(max_body_bytes=300)))
    payload = json.dumps({**GOOD, "parameter_names": ["a" * 200, "b" * 200]}).encode()

    def chunks():
        for i in range(0, len(payload), 64):
            yield payload[i:i + 64]

    r = small.post(URL, content=chunks(), headers={"content-type": "application/json"})
    assert "content-length" not in {k.lower() for k in r.request.headers}
    assert problem(r, 413, "request_too_large")["limit_bytes"] == 300


def test_body_limit_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BAARDA_MAX_BODY_BYTES", "100")
    monkeypatch.setenv("BAARDA_MAX_SECONDS", "2.5")
    app = create_app()
    assert app.state.settings == Settings(max_body_bytes=100, max_seconds=2.5)
    problem(TestClient(app).post(URL, json=GOOD), 413, "request_too_large")  # 118 bytes
    monkeypatch.setenv("BAARDA_MAX_BODY_BYTES", "lots")
    with pytest.raises(ValueError, match="BAARDA_MAX_BODY_BYTES"):
        Settings.from_env()
    monkeypatch.delenv("BAARDA_MAX_BODY_BYTES")
    monkeypatch.delenv("BAARDA_MAX_SECONDS")
    assert Settings.from_env() == Settings(max_body_bytes=20 * 1024 * 1024, max_seconds=60.0)


# -- compute limits and internal errors --------------------------------------------------------
def test_compute_timeout(monkeypatch: pytest.MonkeyPatch) -> None:
    import engine.problem as problem_module

    def slow(*args, **kwargs):
        time.sleep(1.0)
        raise AssertionError("the result of a timed-out computation must be discarded")

    monkeypatch.setattr(problem_module, "adjust_linear", slow)
    c = TestClient(create_app(Settings(max_seconds=0.05)))
    t0 = time.perf_counter()
    doc = problem(c.post(URL, json=GOOD), 503, "compute_timeout")
    assert time.perf_counter() - t0 < 0.9
    assert doc["limit_seconds"] == 0.05


def test_engine_bug_is_a_generic_500(monkeypatch: pytest.MonkeyPatch,
                                     caplog: pytest.LogCaptureFixture) -> None:
    import engine.problem as problem_module

    def broken(*args, **kwargs):
        raise RuntimeError("secret internal state 0xdeadbeef")

    monkeypatch.setattr(problem_module, "adjust_linear", broken)
    c = TestClient(create_app(Settings()))
    with caplog.at_level(logging.ERROR, logger="baarda"):
        r = c.post(URL, json=GOOD)
    doc = problem(r, 500, "internal_error")
    assert "secret" not in r.text and "RuntimeError" not in r.text
    assert any("secret internal state" in str(rec.exc_info[1]) for rec in caplog.records
               if rec.exc_info)
    assert doc["instance"] == URL


def test_unhandled_error_outside_engine_is_500() -> None:
    app = create_app(Settings())

    @app.get("/boom")
    def boom() -> None:
        raise KeyError("password")

    r = TestClient(app, raise_server_exceptions=False).get("/boom")
    doc = problem(r, 500, "internal_error")
    assert "password" not in r.text
    assert doc["instance"] == "/boom"


def test_engine_error_extras_are_json_safe() -> None:
    app = create_app(Settings())

    @app.get("/not-converged")
    def not_converged() -> None:
        raise NotConverged("no convergence", path=("parameters",),
                           history=[{"iteration": 1, "omega": float("inf"),
                                     "step": np.float64("nan"), "x": np.array([1.0, np.nan])}])

    @app.get("/bad-token")
    def bad_token() -> None:
        raise ExpressionError("name 'open' is not allowed", path=("model",), token="open",
                              detail_extra=None)

    c = TestClient(app)
    doc = problem(c.get("/not-converged"), 422, "not_converged")
    assert doc["history"] == [{"iteration": 1, "omega": None, "step_length": None,
                              "x": [1.0, None]}]
    assert first_error(doc)["path"] == "parameters"
    doc = problem(c.get("/bad-token"), 422, "invalid_expression")
    assert doc["token"] == "open"
    assert first_error(doc)["path"] == "model"


# -- serialisation guard -----------------------------------------------------------------------
def test_json_guard_never_emits_nan_or_infinity() -> None:
    content = {"a": float("nan"), "b": float("inf"), "c": -float("inf"),
               "d": np.array([1.0, np.nan, np.inf]), "e": np.float64("nan"),
               "f": [np.float32("inf")], "g": 1.5}
    for cls in (responses.ORJSONResponse, responses.ProblemResponse):
        body = cls(content).body.decode()
        assert "NaN" not in body and "Infinity" not in body
        parsed = strict_json(body)
        assert parsed == {"a": None, "b": None, "c": None, "d": [1.0, None, None], "e": None,
                          "f": [None], "g": 1.5}


def test_format_path() -> None:
    assert format_path(("covariance", "blocks", 3)) == "covariance.blocks[3]"
    assert format_path(("design_matrix", 0, 1)) == "design_matrix[0][1]"
    assert format_path(("variables", "a b", 2)) == 'variables["a b"][2]'
    assert format_path(()) == ""

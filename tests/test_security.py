"""Security and limits: API keys, CORS, security headers, no stack traces, no payloads in the
logs, problem-size limits, the event loop staying free and the cooperative deadline."""

from __future__ import annotations

import asyncio
import logging
import threading
import time

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.optimize import curve_fit

import app.routers.adjust as adjust_router
from app import limits
from app.main import create_app
from app.settings import Settings
from engine.deadline import DeadlineExceeded, check_deadline, deadline_after
from engine.problem import ExplicitProblem
from schemas.expression import EXPLICIT_EXAMPLE

T = [-1.0, 1.0, 2.0, 14.0]
Y = [0.1271, 1.8932, 3.0604, 10.9139]
SEED = {"design_matrix": [[1.0, t] for t in T], "observations": Y, "covariance": {"sigma": 0.5}}
LINEAR = "/v1/adjust/linear"
MARKER = "PAYLOAD-MARKER-5b1e9c"
KEYS = ("k-alpha-0123456789", "k-beta-9876543210")


def ols() -> np.ndarray:
    """Independent oracle of the seed 6.3 regression (equal weights: plain least squares)."""
    return np.linalg.lstsq(np.array(SEED["design_matrix"]), np.array(Y), rcond=None)[0]


@pytest.fixture(scope="module")
def open_client() -> TestClient:
    return TestClient(create_app(Settings()))


@pytest.fixture(scope="module")
def keyed_client() -> TestClient:
    return TestClient(create_app(Settings(api_keys=KEYS)))


# -- API keys ---------------------------------------------------------------------------------
def test_no_keys_configured_means_no_authentication(open_client: TestClient) -> None:
    r = open_client.post(LINEAR, json=SEED)
    assert r.status_code == 200, r.text
    np.testing.assert_allclose(r.json()["parameters"]["values"], ols(), rtol=1e-10)


@pytest.mark.parametrize("headers, detail", [({}, "is required"),
                                             ({"X-API-Key": "wrong"}, "not valid"),
                                             ({"X-API-Key": KEYS[0][:-1]}, "not valid"),
                                             ({"X-API-Key": KEYS[0] + "x"}, "not valid"),
                                             ({"X-API-Key": ""}, "not valid")])
def test_missing_or_wrong_key_is_401(keyed_client: TestClient, headers: dict,
                                     detail: str) -> None:
    r = keyed_client.post(LINEAR, json=SEED, headers=headers)
    assert r.status_code == 401
    assert r.headers["content-type"] == "application/problem+json"
    assert r.headers["www-authenticate"] == 'ApiKey header="X-API-Key"'
    doc = r.json()
    assert doc["code"] == "unauthorized" and doc["status"] == 401 and detail in doc["detail"]
    assert doc["instance"] == LINEAR
    assert KEYS[0] not in r.text and KEYS[1] not in r.text


@pytest.mark.parametrize("key", KEYS)
def test_every_configured_key_is_accepted(keyed_client: TestClient, key: str) -> None:
    r = keyed_client.post(LINEAR, json=SEED, headers={"X-API-Key": key})
    assert r.status_code == 200, r.text
    np.testing.assert_allclose(r.json()["parameters"]["values"], ols(), rtol=1e-10)


@pytest.mark.parametrize("path", ["/", "/v1/health", "/v1/version", "/openapi.json", "/docs",
                                  "/redoc", "/static/app.js"])
def test_open_paths_need_no_key(keyed_client: TestClient, path: str) -> None:
    assert keyed_client.get(path).status_code == 200


def test_unknown_paths_are_not_revealed_without_key(keyed_client: TestClient) -> None:
    assert keyed_client.get("/v1/nothing-here").status_code == 401
    assert keyed_client.get("/v1/nothing-here", headers={"X-API-Key": KEYS[1]}).status_code == 404


def test_keys_from_environment_and_file(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    keyfile = tmp_path / "keys"
    keyfile.write_text("# service keys\nfile-key-1\n\n  file-key-2  \n")
    monkeypatch.setenv("BAARDA_API_KEYS", " env-a, env-b ,")
    monkeypatch.setenv("BAARDA_API_KEYS_FILE", str(keyfile))
    monkeypatch.setenv("BAARDA_CORS_ORIGINS", "https://a.example, https://b.example")
    s = Settings.from_env()
    assert s.api_keys == ("env-a", "env-b", "file-key-1", "file-key-2")
    assert s.cors_origins == ("https://a.example", "https://b.example")
    assert "env-a" not in repr(s) and "file-key" not in repr(s)
    for name in ("BAARDA_API_KEYS", "BAARDA_API_KEYS_FILE", "BAARDA_CORS_ORIGINS"):
        monkeypatch.delenv(name)
    assert Settings.from_env().api_keys == () and Settings.from_env().cors_origins == ()


# -- CORS -------------------------------------------------------------------------------------
def test_cors_off_by_default(open_client: TestClient) -> None:
    r = open_client.post(LINEAR, json=SEED, headers={"Origin": "https://front.example"})
    assert r.status_code == 200 and "access-control-allow-origin" not in r.headers
    pre = open_client.options(LINEAR, headers={"Origin": "https://front.example",
                                               "Access-Control-Request-Method": "POST"})
    assert "access-control-allow-origin" not in pre.headers


def test_cors_configured_origins_with_keys() -> None:
    client = TestClient(create_app(Settings(api_keys=KEYS,
                                            cors_origins=("https://front.example",))))
    origin = {"Origin": "https://front.example"}
    pre = client.options(LINEAR, headers={**origin, "Access-Control-Request-Method": "POST",
                                          "Access-Control-Request-Headers": "x-api-key,"
                                                                            "content-type"})
    assert pre.status_code == 200     # preflight needs no key
    assert pre.headers["access-control-allow-origin"] == "https://front.example"
    assert "x-api-key" in pre.headers["access-control-allow-headers"].lower()
    ok = client.post(LINEAR, json=SEED, headers={**origin, "X-API-Key": KEYS[0]})
    assert ok.status_code == 200
    assert ok.headers["access-control-allow-origin"] == "https://front.example"
    denied = client.post(LINEAR, json=SEED, headers=origin)      # the browser can read the 401
    assert denied.status_code == 401
    assert denied.headers["access-control-allow-origin"] == "https://front.example"
    other = client.post(LINEAR, json=SEED, headers={"Origin": "https://evil.example",
                                                    "X-API-Key": KEYS[0]})
    assert "access-control-allow-origin" not in other.headers
    bad_pre = client.options(LINEAR, headers={"Origin": "https://evil.example",
                                              "Access-Control-Request-Method": "POST"})
    assert bad_pre.status_code == 400


# -- security headers -------------------------------------------------------------------------
def _assert_security_headers(r: httpx.Response) -> None:
    assert r.headers["x-content-type-options"] == "nosniff"
    assert r.headers["referrer-policy"] == "no-referrer"
    assert r.headers["x-frame-options"] == "SAMEORIGIN"
    assert "frame-ancestors 'self'" in r.headers["content-security-policy"]


def test_security_headers_on_every_kind_of_response(open_client: TestClient,
                                                    keyed_client: TestClient) -> None:
    small = TestClient(create_app(Settings(max_body_bytes=100)))
    responses = {
        200: open_client.post(LINEAR, json=SEED),
        400: open_client.post(LINEAR, content=b"{not json", headers={"Content-Type":
                                                                     "application/json"}),
        401: keyed_client.post(LINEAR, json=SEED),
        404: open_client.get("/v1/nothing-here"),
        405: open_client.get(LINEAR),
        413: small.post(LINEAR, json=SEED),
        422: open_client.post(LINEAR, json={**SEED, "observations": Y[:3]}),
    }
    for status, r in responses.items():
        assert r.status_code == status, (status, r.text)
        _assert_security_headers(r)
    for path in ("/v1/health", "/openapi.json", "/docs", "/static/style.css"):
        _assert_security_headers(open_client.get(path))


def test_page_keeps_its_own_policy_and_can_show_the_report_frame(
        open_client: TestClient) -> None:
    from app.routers.page import CSP

    r = open_client.get("/")
    _assert_security_headers(r)
    assert r.headers["content-security-policy"] == CSP       # not overwritten
    assert "frame-src 'self'" in CSP                          # the srcdoc report iframe
    html = open_client.post(LINEAR, json=SEED, headers={"Accept": "text/html"})
    assert html.status_code == 200 and html.headers["content-type"].startswith("text/html")
    _assert_security_headers(html)


# -- no stack traces, no payloads in the logs -------------------------------------------------
def _failing_run(*_args, **_kwargs):
    raise ZeroDivisionError("internal failure deep in the engine")


def test_500_has_no_stack_trace(open_client: TestClient,
                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(adjust_router, "run", _failing_run)
    r = open_client.post(LINEAR, json=SEED)
    assert r.status_code == 500
    doc = r.json()
    assert doc["code"] == "internal_error"
    for leak in ("Traceback", "ZeroDivisionError", "internal failure", 'File "', ".py"):
        assert leak not in r.text
    _assert_security_headers(r)


def test_unhandled_error_outside_the_engine_is_a_generic_500() -> None:
    application = create_app(Settings())

    @application.get("/boom")
    def boom() -> None:
        raise RuntimeError("secret internal state")

    r = TestClient(application, raise_server_exceptions=False).get("/boom")
    assert r.status_code == 500 and r.json()["code"] == "internal_error"
    assert "secret internal state" not in r.text and "Traceback" not in r.text
    _assert_security_headers(r)


def test_logs_never_contain_the_request_payload(open_client: TestClient,
                                                monkeypatch: pytest.MonkeyPatch,
                                                caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    named = {**SEED, "parameter_names": [MARKER, "slope"]}
    assert open_client.post(LINEAR, json=named).status_code == 200
    bad = {**named, "observations": [MARKER, 1.0, 2.0, 3.0], MARKER: MARKER}
    assert open_client.post(LINEAR, json=bad).status_code == 422
    assert open_client.post(LINEAR, content=b'{"' + MARKER.encode() + b'": ',
                            headers={"Content-Type": "application/json"}).status_code == 400
    fit = {**EXPLICIT_EXAMPLE, "model": f"b1*(1-exp(-b2*x)) + {MARKER}"}
    assert open_client.post("/v1/fit/expression", json=fit).status_code == 422
    monkeypatch.setattr(adjust_router, "run", _failing_run)
    assert open_client.post(LINEAR, json=named).status_code == 500
    assert "internal failure" in caplog.text         # the failure itself is logged ...
    assert MARKER not in caplog.text                 # ... but never the payload


# -- limits -----------------------------------------------------------------------------------
def test_problem_size_limits() -> None:
    client = TestClient(create_app(Settings(max_observations=4, max_parameters=1)))
    r = client.post(LINEAR, json=SEED)           # 4 observations, 2 parameters
    assert r.status_code == 413 and r.json()["code"] == "limit_exceeded"
    assert "2 parameters" in r.json()["detail"] and r.json()["limit"] == 1
    client = TestClient(create_app(Settings(max_observations=3)))
    r = client.post(LINEAR, json=SEED)
    assert r.status_code == 413 and r.json()["code"] == "limit_exceeded"
    assert "4 observations" in r.json()["detail"] and r.json()["limit"] == 3
    r = client.post("/v1/fit/expression", json=EXPLICIT_EXAMPLE)       # 7 observations
    assert r.status_code == 413 and "BAARDA_MAX_OBSERVATIONS" in r.json()["detail"]
    client = TestClient(create_app(Settings(max_observations=4, max_parameters=2)))
    assert client.post(LINEAR, json=SEED).status_code == 200            # at the limits


def test_iterations_are_capped_by_the_schema(open_client: TestClient) -> None:
    r = open_client.post("/v1/fit/expression", json={**EXPLICIT_EXAMPLE,
                                                     "max_iterations": 10**9})
    assert r.status_code == 422 and r.json()["errors"][0]["path"] == "max_iterations"


def test_cpu_heavy_request_does_not_block_the_event_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    real_run = adjust_router.run

    def slow_run(*args, **kwargs):
        end = time.perf_counter() + 1.5
        while time.perf_counter() < end:          # pure-Python CPU work holding the GIL
            sum(i * i for i in range(1000))
        return real_run(*args, **kwargs)

    monkeypatch.setattr(adjust_router, "run", slow_run)
    application = create_app(Settings())

    async def scenario() -> tuple[float, float, int]:
        transport = httpx.ASGITransport(app=application)
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as client:
            t0 = time.perf_counter()
            slow = asyncio.create_task(client.post(LINEAR, json=SEED))
            await asyncio.sleep(0.2)                   # the slow fit is running
            t1 = time.perf_counter()
            health = await client.get("/v1/health")
            health_time = time.perf_counter() - t1
            assert health.status_code == 200 and not slow.done()
            response = await slow
            return health_time, time.perf_counter() - t0, response.status_code

    health_time, slow_time, status = asyncio.run(scenario())
    assert status == 200 and slow_time >= 1.5
    assert health_time < 0.5, health_time


def test_deadline_stops_the_engine_iteration() -> None:
    problem = ExplicitProblem(EXPLICIT_EXAMPLE["model"], EXPLICIT_EXAMPLE["variables"],
                              EXPLICIT_EXAMPLE["observations"], EXPLICIT_EXAMPLE["start"])
    with deadline_after(0.0):
        time.sleep(0.001)
        with pytest.raises(DeadlineExceeded):
            problem.estimate()
    with deadline_after(60.0):                            # a generous deadline: no effect
        values = problem.estimate().values
    x = np.array(EXPLICIT_EXAMPLE["variables"]["x"])
    oracle, _ = curve_fit(lambda x, b1, b2: b1 * (1 - np.exp(-b2 * x)), x,
                          np.array(EXPLICIT_EXAMPLE["observations"]), p0=[500, 1e-4])
    np.testing.assert_allclose(values, oracle, rtol=1e-5)
    check_deadline()                                      # no deadline outside: no-op


def test_timeout_answers_503_and_the_worker_is_fine_afterwards(
        monkeypatch: pytest.MonkeyPatch) -> None:
    finished = threading.Event()
    iterations = []

    def endless_run(*_args, **_kwargs):
        try:
            while True:                  # an engine loop that would never end by itself
                check_deadline()
                iterations.append(1)
                time.sleep(0.005)
        finally:
            finished.set()

    client = TestClient(create_app(Settings(max_seconds=0.3)))
    monkeypatch.setattr(adjust_router, "run", endless_run)
    t0 = time.perf_counter()
    r = client.post(LINEAR, json=SEED)
    assert r.status_code == 503 and r.json()["code"] == "compute_timeout"
    assert time.perf_counter() - t0 < 2.0
    assert finished.wait(2.0), "the abandoned computation kept running"
    count = len(iterations)
    time.sleep(0.1)
    assert len(iterations) == count                       # and it stays stopped
    monkeypatch.undo()
    for _ in range(3):                                    # the worker serves normally again
        ok = client.post(LINEAR, json=SEED)
        assert ok.status_code == 200
        np.testing.assert_allclose(ok.json()["parameters"]["values"], ols(), rtol=1e-10)


def test_check_problem_size_outside_a_request_uses_defaults() -> None:
    problem = ExplicitProblem(EXPLICIT_EXAMPLE["model"], EXPLICIT_EXAMPLE["variables"],
                              EXPLICIT_EXAMPLE["observations"], EXPLICIT_EXAMPLE["start"])
    limits.check_problem_size(problem)                    # 7 observations, 2 parameters: fine

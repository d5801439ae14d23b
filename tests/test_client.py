"""The Python client (baarda.client) against a live server (uvicorn in a thread) and in local
mode: every POST route has a method, both modes give the same results, the results are the
independent ones (dense numpy for the seed's regression, scipy for a circle), errors carry the
problem+json code, detail and path."""

import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import least_squares

from app.main import app
from baarda.client import ENDPOINTS, BaardaError, Client
from schemas.catalog import CatalogResponse
from schemas.check import MONTE_CARLO_LINEAR_EXAMPLE, MonteCarloResponse
from schemas.linear import LINEAR_EXAMPLE, LinearAdjustmentRequest
from schemas.result import EstimationResponse
from tests.live_server import live_server

SPEC = app.openapi()                 # shared with every module using app.main.app
POST_PATHS = {p for p, ops in SPEC["paths"].items() if "post" in ops}

T = np.array([-1.0, 1.0, 2.0, 14.0])
Y = np.array([0.1271, 1.8932, 3.0604, 10.9139])
SIGMA = 0.5

ANGLES = np.linspace(0.0, 2 * np.pi, 9)[:-1]
NOISE = np.array([[0.01, -0.004], [0.0, 0.012], [-0.008, 0.003], [0.004, -0.01],
                  [0.006, 0.007], [-0.012, 0.0], [0.002, -0.006], [-0.003, 0.009]])
CIRCLE_POINTS = (np.c_[1.0 + 2.0 * np.cos(ANGLES), -0.5 + 2.0 * np.sin(ANGLES)]
                 + NOISE).tolist()
CIRCLE_REQUEST = {"points": CIRCLE_POINTS, "covariance": {"sigma": 0.01}}


@pytest.fixture(scope="module")
def server_url():
    with live_server() as url:
        yield url


@pytest.fixture(scope="module")
def remote(server_url):
    with Client(server_url, timeout=30) as c:
        yield c


@pytest.fixture(scope="module")
def local():
    with Client() as c:
        yield c


def _ref(schema):
    return schema["$ref"].rsplit("/", 1)[-1] if schema and "$ref" in schema else None


def test_every_post_route_has_a_method():
    listed = {e.path for e in ENDPOINTS}
    assert listed == POST_PATHS, (f"routes without a client method: {POST_PATHS - listed}; "
                                  f"methods without a route: {listed - POST_PATHS}")
    for e in ENDPOINTS:
        assert callable(getattr(Client, e.method, None)), f"Client.{e.method} is missing"
        op = SPEC["paths"][e.path]["post"]
        if e.request is None:           # /v1/report takes any response document
            continue
        body = op["requestBody"]["content"]["application/json"]["schema"]
        answer = op["responses"]["200"]["content"]["application/json"]["schema"]
        assert _ref(body) == e.request.__name__, e.path
        assert _ref(answer) == e.response.__name__, e.path


def _endpoint(path):
    template = "/v1/propagate/motion/{operation}" if "/motion/" in path else path
    return next(e for e in ENDPOINTS if e.path == template)


def _call(client, path, body):
    """The typed method of ``path`` (point models and motions take their name first)."""
    method = getattr(client, _endpoint(path).method)
    last = path.rsplit("/", 1)[-1]
    if method.__name__ in ("fit", "design", "propagate_motion"):
        return method(last, body)
    return method(body)


def _examples():
    for path, ops in SPEC["paths"].items():
        op = ops.get("post")
        examples = (op or {}).get("requestBody", {}).get("content", {}).get(
            "application/json", {}).get("examples") or {}
        for name, ex in examples.items():
            if path in ("/v1/report", "/v1/check/monte-carlo"):   # tested on their own
                continue
            yield pytest.param(path.replace("{operation}", name), ex["value"],
                               id=f"{path}:{name}")


@pytest.mark.parametrize("path, body", list(_examples()))
def test_every_example_parses_into_the_response_model(local, path, body):
    assert isinstance(_call(local, path, body), _endpoint(path).response)


def test_seed_regression_both_modes_agree_with_numpy(local, remote):
    A = np.c_[np.ones(4), T]
    N = A.T @ A / SIGMA**2
    x = np.linalg.solve(N, A.T @ Y / SIGMA**2)
    v = A @ x - Y
    s2 = v @ v / SIGMA**2 / 2
    for client in (local, remote):
        r = client.adjust_linear(LINEAR_EXAMPLE)
        assert isinstance(r, EstimationResponse)
        np.testing.assert_allclose(r.parameters.values, x, rtol=1e-12)
        np.testing.assert_allclose(r.parameters.std, np.sqrt(np.diag(np.linalg.inv(N))),
                                   rtol=1e-10)
        np.testing.assert_allclose(r.residuals, v, atol=1e-12)
        assert r.variance_factor.estimate == pytest.approx(s2, rel=1e-12)
        assert r.variance_factor.estimate == pytest.approx(0.7168, abs=1e-4)   # seed (6.28)²
    assert local.post("/v1/adjust/linear", LINEAR_EXAMPLE) == \
        remote.post("/v1/adjust/linear", LINEAR_EXAMPLE)


def test_pydantic_request_equals_the_dict(local):
    typed = local.adjust_linear(LinearAdjustmentRequest.model_validate(LINEAR_EXAMPLE))
    assert typed == local.adjust_linear(LINEAR_EXAMPLE)


def test_circle_both_modes_agree_with_scipy(local, remote):
    P = np.array(CIRCLE_POINTS)

    def distances(p):
        return np.hypot(P[:, 0] - p[0], P[:, 1] - p[1]) - p[2]

    ref = least_squares(distances, [0.0, 0.0, 1.0], xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    results = [c.fit("circle2d", CIRCLE_REQUEST) for c in (local, remote)]
    for r in results:
        assert isinstance(r, CatalogResponse)
        np.testing.assert_allclose(r.parameters.values, ref, atol=1e-9)
        omega = np.sum(distances(ref) ** 2) / 0.01**2
        assert r.variance_factor.omega == pytest.approx(omega, rel=1e-6)
        assert r.geometry.circle.radius.value == pytest.approx(ref[2], abs=1e-9)
    assert results[0] == results[1]


@pytest.mark.parametrize("mode", ["local", "remote"])
def test_engine_error_raises_code_detail_and_path(request, mode):
    client = request.getfixturevalue(mode)
    with pytest.raises(BaardaError) as info:
        client.fit("circle2d", {"points": CIRCLE_POINTS, "covariance": {"sigma": -1.0}})
    err = info.value
    assert (err.status, err.code, err.path) == (422, "invalid_covariance", "covariance.sigma")
    assert "positive" in err.detail
    assert err.document["instance"] == "/v1/fit/circle2d"


@pytest.mark.parametrize("mode", ["local", "remote"])
def test_validation_error_raises_code_and_path(request, mode):
    client = request.getfixturevalue(mode)
    with pytest.raises(BaardaError) as info:
        client.adjust_linear({**LINEAR_EXAMPLE, "observation_typo": [1.0]})
    err = info.value
    assert (err.status, err.code, err.path) == (422, "validation_error", "observation_typo")
    assert "observation_typo" in str(err)


def test_unknown_catalog_model_is_refused_before_sending(local):
    with pytest.raises(ValueError, match="circle2d"):
        local.fit("hyperbola", CIRCLE_REQUEST)


def test_unreachable_server_is_a_connection_error():
    with live_server() as url:
        pass                        # the port is free again: nobody answers
    with Client(url, timeout=5) as c, pytest.raises(BaardaError) as info:
        c.health()
    assert (info.value.status, info.value.code) == (0, "connection_error")


def test_monte_carlo_progress_in_local_mode_and_same_report_as_the_server(local, remote):
    body = {**MONTE_CARLO_LINEAR_EXAMPLE, "samples": 60, "seed": 11}
    calls = []
    with_progress = local.check_monte_carlo(body, progress=lambda k, n: calls.append((k, n)))
    assert calls == [(k, 60) for k in range(1, 61)]
    over_http = remote.check_monte_carlo(body)
    assert isinstance(with_progress, MonteCarloResponse)

    def stable(r):
        d = r.model_dump()
        d["samples"].pop("elapsed_seconds")
        return d
    assert stable(with_progress) == stable(over_http)
    assert with_progress.samples.used == 60


def test_monte_carlo_errors_in_local_progress_mode(local):
    body = {**MONTE_CARLO_LINEAR_EXAMPLE, "samples": 1, "seed": 1}
    with pytest.raises(BaardaError) as info:
        local.check_monte_carlo(body, progress=lambda k, n: None)
    assert (info.value.code, info.value.path) == ("invalid_input", "samples")
    with pytest.raises(BaardaError) as info:          # schema errors: the app's own 422
        local.check_monte_carlo({**body, "samples": "many"}, progress=lambda k, n: None)
    assert (info.value.code, info.value.path) == ("validation_error", "samples")


def test_report_is_html_in_both_modes(local, remote):
    doc = local.post("/v1/adjust/linear", LINEAR_EXAMPLE)
    assert "<html" in remote.report(doc).lower()
    titled = local.report(doc, request=LINEAR_EXAMPLE, title="Seed regression 6.3")
    assert "<html" in titled.lower() and "Seed regression 6.3" in titled
    with pytest.raises(BaardaError) as info:           # not an estimation result
        local.report({"value": 1.0})
    assert info.value.code == "validation_error"


def test_local_client_works_inside_a_running_loop_and_lets_python_exit(local):
    import asyncio

    async def inside_a_notebook():
        return local.adjust_linear(LINEAR_EXAMPLE)
    assert asyncio.run(inside_a_notebook()) == local.adjust_linear(LINEAR_EXAMPLE)
    script = ("from baarda.client import Client; from schemas.linear import LINEAR_EXAMPLE; "
              "print(Client().adjust_linear(LINEAR_EXAMPLE).variance_factor.redundancy)")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60)           # an unclosed local client must not hang
    assert (done.returncode, done.stdout.strip()) == (0, "2"), done.stderr


def test_network_columns_restored_to_rows(local):
    """A columnar network answer: kept as columns objects, or restored to the rows of the
    same request (points exactly; diagnostics to the 7 digits sent)."""
    from schemas.network import QUADRILATERAL_EXAMPLE, NetworkResponse

    rows = local.adjust_network(QUADRILATERAL_EXAMPLE)
    body = {**QUADRILATERAL_EXAMPLE, "options": {"layout": "columns"}}
    cols = local.adjust_network(body)
    assert isinstance(rows, NetworkResponse) and cols.observations.count == 18
    back = local.adjust_network(body, rows=True)
    assert [p.model_dump() for p in back.points] == [p.model_dump() for p in rows.points]
    for b, r in zip(back.diagnostics, rows.diagnostics, strict=True):
        assert b.group == r.group and b.outlier == r.outlier
        np.testing.assert_allclose(b.test_statistic, r.test_statistic, rtol=1e-6)
    for b, r, d in zip(back.observations, rows.observations, rows.diagnostics, strict=True):
        assert b.type == r.type and b.observed == r.observed     # fitted: observed + v (7 digits)
        np.testing.assert_allclose(b.fitted, r.fitted, rtol=0, atol=1e-6 * abs(d.residual))

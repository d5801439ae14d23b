"""End to end in a real headless Chromium (Debian's ``chromium``, driven by Playwright): the
page at ``/`` loads an OpenAPI example, posts it to the endpoint, shows the verdict, the
parameters, the JSON and the HTML report with its plots; the picture of the data (flagged
point, residual vectors) and a pasted network's plan are drawn on the page (checked on
screenshots); labels follow the model; bad input shows the error with its code and field path;
the page talks to no host but the test server; ``/docs`` and ``/redoc`` render every operation
with every request to another host blocked. Screenshots are saved in ``test-artifacts/``.
Every test here that opens a page is marked ``browser`` (tests/conftest.py); without Chromium
they fail with the command that installs it."""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import pytest
from playwright.sync_api import expect, sync_playwright
from scipy import optimize, stats

from app.catalog_examples import CIRCLE2D_EXAMPLE as CIRCLE_EXAMPLE
from tests.live_server import live_server

CHROMIUM = os.environ.get("BAARDA_CHROMIUM", "/usr/bin/chromium")
ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
TIMEOUT_MS = 10_000
MODELS = {"circle2d": "/v1/fit/circle2d", "line2d": "/v1/fit/line2d",
          "ellipse2d": "/v1/fit/ellipse2d", "plane3d": "/v1/fit/plane3d",
          "sphere3d": "/v1/fit/sphere3d", "transform2d": "/v1/fit/transform2d",
          "linear": "/v1/adjust/linear", "expression": "/v1/fit/expression",
          "network": "/v1/adjust/network"}


@pytest.fixture(scope="module")
def server() -> Iterator[str]:
    """The app served by uvicorn on a free localhost port, in a background thread."""
    with live_server() as url:
        yield url


@pytest.fixture(scope="module")
def browser():
    path = shutil.which(CHROMIUM) or CHROMIUM
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        pytest.fail(f"Chromium not found at {CHROMIUM!r} (env BAARDA_CHROMIUM): `make test` "
                    "installs Debian's chromium package (apt-get install chromium)",
                    pytrace=False)
    # Playwright gives every launch a fresh temporary user data dir (the profile)
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=path, args=FLAGS)
        yield b
        b.close()


@pytest.fixture
def page(browser, server):
    """A page at 1280×800 that records every request it makes."""
    ARTIFACTS.mkdir(exist_ok=True)
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    pg = context.new_page()
    pg.set_default_timeout(TIMEOUT_MS)
    pg.requests = []
    pg.on("request", lambda req: pg.requests.append(req.url))
    pg.console_errors = []
    pg.on("console", lambda m: m.type == "error" and pg.console_errors.append(m.text))
    pg.on("pageerror", lambda e: pg.console_errors.append(str(e)))
    pg.goto(server + "/")
    pg.wait_for_selector("body[data-ready=true]")
    yield pg
    context.close()


def _only_local(pg, server: str) -> None:
    host = urlsplit(server).netloc
    others = [u for u in pg.requests
              if urlsplit(u).scheme not in ("data", "blob", "about")
              and urlsplit(u).netloc != host]
    assert not others, f"requests to other hosts: {others}"
    assert pg.requests, "no request recorded"


def _circle_oracle(points: np.ndarray, sigma: float) -> tuple[np.ndarray, float, int]:
    """Orthogonal-distance circle fit with scipy (the ML estimate for isotropic equal σ):
    centre, radius; Ω/σ² and the redundancy."""
    def dist(p):
        return np.hypot(points[:, 0] - p[0], points[:, 1] - p[1]) - p[2]
    c0 = points.mean(axis=0)
    sol = optimize.least_squares(dist, [*c0 - [5, 0], 5.0], xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return sol.x, float(sol.fun @ sol.fun) / sigma ** 2, len(points) - 3


def _json_shown(pg) -> dict:
    return json.loads(pg.locator("#json").text_content())


def test_circle_example_end_to_end(page, server):
    pg = page
    pg.select_option("#model", "circle2d")
    pg.select_option("#example", "short_arc")
    pg.click("#load-example")
    csv = pg.input_value("#csv")
    assert csv.splitlines()[0] == "x,y" and len(csv.splitlines()) == 8
    assert pg.input_value("#sigma") == "0.01"
    pg.click("#run")
    pg.wait_for_selector("#verdict-text")

    # the parameters in the JSON shown agree with an independent scipy fit
    points = np.array(CIRCLE_EXAMPLE["points"])
    x, omega, r = _circle_oracle(points, 0.01)
    pg.click("#json-box summary")                                 # collapsed by default
    expect(pg.locator("#json")).to_be_visible()
    doc = _json_shown(pg)
    assert doc["parameters"]["names"] == ["cx", "cy", "r"]
    np.testing.assert_allclose(doc["parameters"]["values"], x, rtol=1e-6, atol=1e-8)
    # the variance factor test accepts (scipy χ² with 4 degrees of freedom, α = 0.001 two
    # sided), no point is rejected: the verdict is "ok"
    assert r == 4 and stats.chi2.ppf(0.0005, r) < omega < stats.chi2.ppf(0.9995, r)
    assert pg.text_content("#verdict-text") == "ok"
    table = pg.locator("table.params tbody tr")
    shown = [float(table.nth(i).locator("td").first.text_content()) for i in range(3)]
    np.testing.assert_allclose(shown, x, rtol=1e-6)           # 7 significant digits shown
    pg.screenshot(path=str(ARTIFACTS / "browser-circle2d.png"), full_page=True)

    # the HTML report of POST /v1/report, in the sandboxed iframe: verdict and plots
    frame = pg.frame_locator("#report")
    frame.locator("svg").first.wait_for(state="attached")
    assert frame.locator("svg").count() >= 1
    assert frame.locator("#verdict").inner_text().strip() == "verdict: ok"
    assert pg.get_attribute("#report", "sandbox") == "allow-same-origin"
    pg.screenshot(path=str(ARTIFACTS / "browser-circle2d-report.png"), full_page=True)
    pg.locator("header").scroll_into_view_if_needed()
    pg.screenshot(path=str(ARTIFACTS / "browser-circle2d-1280x800.png"))

    posted = json.loads(pg.text_content("#request-json"))
    assert posted == CIRCLE_EXAMPLE
    assert not pg.console_errors, pg.console_errors
    _only_local(pg, server)


def test_linear_example_matches_numpy(page, server):
    pg = page
    pg.select_option("#model", "linear")
    pg.select_option("#example", "regression")
    pg.click("#load-example")
    pg.click("#run")
    pg.wait_for_selector("#verdict-text")
    doc = _json_shown(pg)
    A = np.array([[1, -1], [1, 1], [1, 2], [1, 14]], float)
    lsq = np.linalg.lstsq(A, [0.1271, 1.8932, 3.0604, 10.9139], rcond=None)[0]
    std = 0.5 * np.sqrt(np.diag(np.linalg.inv(A.T @ A)))
    assert doc["parameters"]["names"] == ["intercept", "slope"]
    np.testing.assert_allclose(doc["parameters"]["values"], lsq, rtol=1e-10)
    np.testing.assert_allclose(doc["parameters"]["std"], std, rtol=1e-10)
    assert json.loads(pg.text_content("#request-json"))["options"] == {"delta0": 4}

    # the outlier select adds its strategy to the options of the extra fields
    pg.select_option("#outliers", "snooping")
    with pg.expect_response(lambda r: r.url.endswith("/v1/adjust/linear")) as answer:
        pg.click("#run")
    assert answer.value.status == 200
    posted = json.loads(pg.text_content("#request-json"))
    assert posted["options"] == {"outliers": "snooping", "delta0": 4}
    pg.wait_for_selector("#verdict-text")
    assert "outliers" in _json_shown(pg)
    _only_local(pg, server)


def test_explicit_formula_matches_scipy(page, server):
    pg = page
    pg.select_option("#model", "expression")
    pg.select_option("#example", "explicit")
    pg.click("#load-example")
    assert pg.input_value("#formula") == "b1*(1-exp(-b2*x))"
    assert pg.input_value("#start") == "b1=500, b2=0.0001"
    pg.click("#run")
    pg.wait_for_selector("#verdict-text")
    doc = _json_shown(pg)
    x = np.array([77.6, 141.1, 239.9, 332.8, 434.8, 536.8, 689.1])
    y = np.array([10.07, 17.94, 29.61, 40.02, 50.76, 61.01, 75.47])
    p, cov = optimize.curve_fit(lambda x, b1, b2: b1 * (1 - np.exp(-b2 * x)), x, y,
                                p0=[500, 1e-4], sigma=np.full(7, 0.1), absolute_sigma=True,
                                xtol=1e-14, ftol=1e-14)
    assert doc["parameters"]["names"] == ["b1", "b2"]
    np.testing.assert_allclose(doc["parameters"]["values"], p, rtol=1e-6)
    np.testing.assert_allclose(doc["parameters"]["std"], np.sqrt(np.diag(cov)), rtol=1e-4)
    _only_local(pg, server)


def test_every_example_round_trips_through_the_form(page, server, openapi):
    """Each model's OpenAPI examples, loaded into the form and run, post exactly the example
    (σ, σ per point, strategy and other fields mapped to the form and back) and answer 200."""
    pg = page
    # the report is checked above; here it is stubbed so that 16 runs stay fast
    pg.route("**/v1/report", lambda route: route.fulfill(
        status=200, content_type="text/html", body="<p>report</p>"))
    runs = 0
    for model, path in MODELS.items():
        pg.select_option("#model", model)
        examples = openapi["paths"][path]["post"]["requestBody"]["content"][
            "application/json"]["examples"]
        for name in pg.locator("#example option").evaluate_all("os => os.map(o => o.value)"):
            pg.select_option("#example", name)
            pg.click("#load-example")
            with pg.expect_response(lambda r, path=path: r.url.endswith(path)) as answer:
                pg.click("#run")
            assert answer.value.status == 200, (model, name, answer.value.text()[:300])
            assert json.loads(pg.text_content("#request-json")) == examples[name]["value"], \
                (model, name)
            runs += 1
    assert runs >= 18
    _only_local(pg, server)


def test_bad_csv_shows_the_error(page, server):
    pg = page
    pg.select_option("#model", "circle2d")
    # a file read by FileReader, with a cell that is not a number: refused before posting
    pg.set_input_files("#csv-file", files=[{"name": "bad.csv", "mimeType": "text/csv",
                                            "buffer": b"x,y\n0,1\n1,abc\n2,0\n"}])
    expect(pg.locator("#csv")).to_have_value(re.compile("abc"))
    pg.click("#run")
    pg.wait_for_selector("#error:not([hidden])")
    assert "line 3, column 2: 'abc' is not a number" in pg.text_content("#error")

    # collinear points: the endpoint's 422 problem+json with its code and field path
    pg.fill("#csv", "0,0\n1,1\n2,2\n3,3\n")
    pg.fill("#sigma", "0.1")
    with pg.expect_response(lambda r: r.url.endswith("/v1/fit/circle2d")) as answer:
        pg.click("#run")
    assert answer.value.status == 422
    assert answer.value.headers["content-type"] == "application/problem+json"
    pg.wait_for_selector("#error .error-code")
    assert pg.text_content("#error .error-code") == "degenerate_configuration"
    assert pg.text_content("#error .error-path") == "points"
    assert "collinear" in pg.text_content("#error .error-detail")
    assert pg.is_hidden("#verdict")
    pg.screenshot(path=str(ARTIFACTS / "browser-error.png"), full_page=True)

    # a schema violation: the path points into the request (σ must be a number > 0 …)
    pg.fill("#csv", "0,0\n1,1\n2,0\n1,-1\n")
    pg.fill("#extra", '{"max_iterations": 0}')
    pg.click("#run")
    pg.wait_for_selector("#error .error-path")
    assert pg.text_content("#error .error-code") == "validation_error"
    assert pg.text_content("#error .error-path") == "max_iterations"
    _only_local(pg, server)


def test_page_is_served_outside_the_api(openapi, client):
    """``/`` and ``/static`` are served with a same-origin content security policy, are not
    part of the OpenAPI document, and the page's files name no other host."""
    r = client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "default-src 'self'" in r.headers["content-security-policy"]
    assert '<script src="/static/app.js"' in r.text
    assert client.get("/static/app.js").headers["content-type"].startswith(
        ("text/javascript", "application/javascript"))
    assert client.get("/static/style.css").headers["content-type"].startswith("text/css")
    assert client.get("/static/missing.js").status_code == 404
    assert not any(p == "/" or p.startswith("/static") for p in openapi["paths"])
    static = Path(__file__).resolve().parent.parent / "app" / "static"
    for f in static.iterdir():
        assert not re.search(r"(https?:)?//[a-z0-9.-]+\.[a-z]{2,}", f.read_text()), f.name


def _operations(openapi: dict) -> list[tuple[str, str]]:
    return [(method.upper(), path) for path, item in openapi["paths"].items()
            for method in item if method in ("get", "post", "put", "delete", "patch")]


@pytest.fixture
def offline_page(browser, server):
    """A page whose every request to a host other than the test server is aborted (and
    recorded): the API documentation must work on a network without internet."""
    host = urlsplit(server).netloc
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    blocked: list[str] = []

    def guard(route):
        url = route.request.url
        if urlsplit(url).scheme in ("http", "https", "ws", "wss") \
                and urlsplit(url).netloc != host:
            blocked.append(url)
            route.abort("internetdisconnected")
        else:
            route.continue_()

    context.route("**/*", guard)
    pg = context.new_page()
    pg.set_default_timeout(TIMEOUT_MS)
    pg.blocked = blocked
    pg.console_errors = []
    pg.on("pageerror", lambda e: pg.console_errors.append(str(e)))
    pg.csp_refused = []
    pg.on("console", lambda m: "Content Security Policy" in m.text
          and pg.csp_refused.append(m.text))
    yield pg
    context.close()


def test_swagger_ui_renders_every_operation_offline(offline_page, server, openapi):
    pg = offline_page
    ARTIFACTS.mkdir(exist_ok=True)
    assert pg.goto(server + "/docs").status == 200
    pg.wait_for_selector(".opblock-summary-path", timeout=3 * TIMEOUT_MS)
    operations = _operations(openapi)
    shown = pg.locator(".opblock-summary").evaluate_all(
        "els => els.map(e => [e.querySelector('.opblock-summary-method').textContent,"
        " e.querySelector('.opblock-summary-path').getAttribute('data-path')])")
    assert sorted(map(tuple, shown)) == sorted(operations)
    assert len(operations) > 40
    assert pg.locator(".info .title").inner_text().startswith("baarda")
    pg.screenshot(path=str(ARTIFACTS / "docs-swagger-offline.png"))
    assert not pg.blocked, f"/docs asked other hosts: {pg.blocked}"
    assert not pg.console_errors, pg.console_errors
    assert not pg.csp_refused, pg.csp_refused           # it needs nothing the policy refuses


def test_redoc_renders_every_operation_offline(offline_page, server, openapi):
    pg = offline_page
    ARTIFACTS.mkdir(exist_ok=True)
    assert pg.goto(server + "/redoc").status == 200
    pg.wait_for_selector("[data-section-id^='operation/']", timeout=3 * TIMEOUT_MS)
    sections = pg.locator("[data-section-id^='operation/']").count()
    operations = _operations(openapi)
    assert sections == len(operations)
    summary = openapi["paths"]["/v1/adjust/linear"]["post"]["summary"]
    expect(pg.get_by_role("heading", name=summary).first).to_be_attached()
    pg.screenshot(path=str(ARTIFACTS / "docs-redoc-offline.png"))
    assert not pg.blocked, f"/redoc asked other hosts: {pg.blocked}"
    assert not pg.console_errors, pg.console_errors
    # the one thing the page's policy refuses is ReDoc's hard-coded Redocly logo on a CDN
    assert all("cdn.redoc.ly" in m for m in pg.csp_refused), pg.csp_refused


def _plot_pixels(pg, path: Path) -> tuple[int, int]:
    """Screenshot of the page's plot: (pixels that are not white, red ones)."""
    from PIL import Image

    pg.locator("#plot svg").screenshot(path=str(path))
    im = np.asarray(Image.open(path).convert("RGB")).astype(int)
    ink = (im.sum(axis=2) < 3 * 235).sum()
    red = ((im[..., 0] > 150) & (im[..., 1] < 110) & (im[..., 2] < 110)).sum()
    return int(ink), int(red)


def test_the_page_draws_the_data_the_fit_and_the_flagged_point(page, server):
    """A circle with one 30σ outlier: the plot on the page (the report's picture) shows the
    points, the circle and the flagged point with its residual vector, red in the
    screenshot; the caption states the magnification."""
    pg = page
    ARTIFACTS.mkdir(exist_ok=True)
    t = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    rng = np.random.default_rng(30)
    P = np.column_stack([5 * np.cos(t), 5 * np.sin(t)]) + rng.normal(0, 0.01, (16, 2))
    P[6] += 0.30 * np.array([np.cos(t[6]), np.sin(t[6])])
    pg.select_option("#model", "circle2d")
    pg.fill("#csv", "x,y\n" + "\n".join(f"{x!r},{y!r}" for x, y in P.tolist()))
    pg.fill("#sigma", "0.01")
    pg.click("#run")
    pg.wait_for_selector("#plot svg", timeout=3 * TIMEOUT_MS)     # the report renders it
    expect(pg.locator("#plot-box")).to_be_visible()
    assert pg.locator("#plot svg #flagged-points").count() == 1
    assert pg.locator("#plot svg #flagged-residuals").count() == 1
    assert re.search(r"magnified \d+×", pg.text_content("#plot-caption"))
    ink, red = _plot_pixels(pg, ARTIFACTS / "browser-plot-circle.png")
    assert ink > 5000 and red > 100, (ink, red)     # drawn, and the flagged point in red
    pg.screenshot(path=str(ARTIFACTS / "browser-plot-circle-page.png"))
    assert pg.text_content("#verdict-text") == "suspect"
    _only_local(pg, server)


def test_a_pasted_network_shows_its_plan_with_ellipses(page, server, openapi):
    """The network model takes a pasted request (JSON); the plan with the error ellipses is
    drawn on the page, the σ fields (per observation in the JSON) are hidden, and switching
    back to a points model gives its own labels and no stale data, file name or result."""
    pg = page
    ARTIFACTS.mkdir(exist_ok=True)
    pg.select_option("#model", "circle2d")
    pg.set_input_files("#csv-file", files=[{"name": "points.csv", "mimeType": "text/csv",
                                            "buffer": b"x,y\n0,1\n1,0\n0,-1\n-1,0.01\n"}])
    expect(pg.locator("#csv")).to_have_value(re.compile("0,-1"))
    pg.select_option("#model", "network")
    assert pg.input_value("#csv") == "" and pg.input_value("#csv-file") == ""
    assert pg.is_hidden("#uncertainty") and pg.is_hidden("#csv-file-row")
    assert pg.text_content("#csv-label").startswith("Network request (JSON")
    assert pg.locator("#outliers option[value=ransac]").is_disabled()
    assert pg.locator("#outliers option[value=robust-huber]").is_disabled()
    example = openapi["paths"]["/v1/adjust/network"]["post"]["requestBody"]["content"][
        "application/json"]["examples"]["quadrilateral"]["value"]
    pg.fill("#csv", json.dumps(example))
    with pg.expect_response(lambda r: r.url.endswith("/v1/adjust/network")) as answer:
        pg.click("#run")
    assert answer.value.status == 200
    pg.wait_for_selector("#plot svg", timeout=3 * TIMEOUT_MS)     # the report renders it
    assert json.loads(pg.text_content("#request-json")) == example
    caption = pg.text_content("#plot-caption")
    assert "ellipses" in caption and re.search(r"magnified [\d.]+×", caption)
    ink, _ = _plot_pixels(pg, ARTIFACTS / "browser-plot-network.png")
    assert ink > 3000, ink
    pg.screenshot(path=str(ARTIFACTS / "browser-network-page.png"))
    # back to a linear adjustment: its own labels, the network's data and plan are gone
    pg.select_option("#model", "linear")
    assert pg.text_content("#sigma-label") == "σ: standard deviation of every observation"
    assert pg.text_content("#csv-label") == "CSV, one observation per line"
    assert pg.input_value("#csv") == "" and pg.is_hidden("#plot-box")
    assert pg.is_visible("#uncertainty")
    pg.select_option("#model", "transform2d")
    assert pg.text_content("#sigma-label") == ("σ: standard deviation of every target "
                                                "coordinate")
    _only_local(pg, server)

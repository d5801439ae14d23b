"""The documentation cannot go stale.

- Every POST operation of /openapi.json answering JSON (all but the HTML report) shows an
  example response for each request example;
  the stored responses (schemas/examples/) equal what the API answers now for their request
  (numbers to rtol 1e-6, iteration histories and start values to 1e-3, printed decimals in
  messages to their last digit; trimmed lists compared on the entries kept) and validate
  against the operation's response model. Regenerate them with ``python -m app.examples``.
- docs/: every request is a ```sh block after ``<!-- request: POST /v1/... -->`` (optionally
  ``as=NAME``) that shows it as a curl command against `make run`, method and path visible::

      curl -s -X POST http://127.0.0.1:8000/v1/... \\
        -H 'Content-Type: application/json' -d @- <<'JSON'
      {the request}
      JSON

  The command's method and path must be the marker's; the JSON between the heredoc lines is
  posted and expected to answer 200 (and, in the slow lane, one curl per page is run as
  written against a live server). Every ```json block is a quoted response
  (``<!-- response: NAME -->``), a partial answer whose every number must equal the live
  answer of request NAME to the digits printed. Relative links between the pages resolve.
"""

from __future__ import annotations

import importlib
import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient

from app.examples import VOLATILE, request_examples, trim
from app.main import ROUTER_MODULES, app
from schemas.examples import load

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
APP = app                           # the module-level app (OpenAPI built once a session)
CLIENT = TestClient(APP)
SPEC = APP.openapi()
STORED = load()
REQUESTS = list(request_examples(SPEC))
RTOL, ATOL = 1e-6, 1e-9
PATH_RTOL = 1e-3
"""How an iteration got there (its history, its start values) depends on the rounding of
each step and of the closed-form start: compared to 1e-3 only (the result to 1e-6)."""
PATH_KEYS = frozenset({"history", "start"})
REGENERATE = "regenerate the stored answers with `python -m app.examples`"


EPS = sys.float_info.epsilon
CONDITION_KEYS = frozenset({"condition_number", "raw_power_condition_number",
                            "normal_condition_number"})
"""Condition numbers κ: computed in double precision, a κ near 1/ε is itself only known to
a relative error of about κ·ε (it depends on the BLAS kernel)."""


def same_condition(stored: float, live: float, rtol: float = RTOL) -> bool:
    """κ equal within rtol plus the rounding of its own computation, 10·κ·ε relative."""
    kappa = max(abs(stored), abs(live))
    return abs(stored - live) <= (rtol + 10.0 * kappa * EPS) * kappa


def _numeric(*values) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


ROUNDING_STEPS = 2
"""An iteration that ends at the rounding floor may take a step more or less on another BLAS
kernel, and end on either of two stopping rules of that floor: the iteration count may differ
by this much, the stopping rule's wording freely, never whether it converged."""


def same_cuts(stored: dict, live: dict) -> bool:
    """The trimmed lists of a stored and a live answer: equal, but for the length of an
    iteration history (``ROUNDING_STEPS``)."""
    if set(stored) != set(live):
        return False
    return all(stored[k]["kept"] == live[k]["kept"] and (
        abs(stored[k]["of"] - live[k]["of"]) <= ROUNDING_STEPS
        if k.rsplit("/", 1)[-1] in PATH_KEYS else stored[k]["of"] == live[k]["of"])
        for k in stored)


def mismatches(stored, live, pointer="", rtol=RTOL, atol=ATOL):
    """JSON pointers where ``stored`` and ``live`` differ (numbers within the tolerance)."""
    if isinstance(stored, dict) and pointer.endswith("/convergence") and isinstance(live, dict) \
            and _numeric(stored.get("iterations"), live.get("iterations")):
        if abs(stored["iterations"] - live["iterations"]) > ROUNDING_STEPS:
            return [f"{pointer}/iterations: {stored['iterations']} vs {live['iterations']}"]
        stored = {k: v for k, v in stored.items() if k not in ("iterations", "criterion")}
        live = {k: v for k, v in live.items() if k not in ("iterations", "criterion")}
    if isinstance(stored, dict):
        if not isinstance(live, dict) or set(stored) != set(live):
            return [f"{pointer}: keys {sorted(stored) if isinstance(stored, dict) else stored}"
                    f" vs {sorted(live) if isinstance(live, dict) else live}"]
        conditions = [k for k in stored if k in CONDITION_KEYS and _numeric(stored[k], live[k])]
        if pointer.endswith("/conditioning") and _numeric(stored.get("value"), live.get("value")):
            conditions.append("value")
        bad = [f"{pointer}/{k}: {stored[k]!r} vs {live[k]!r}" for k in conditions
               if not same_condition(stored[k], live[k], rtol)]
        if pointer.endswith("/conditioning") and "value" in conditions:   # log10 of κ
            kappa = max(stored["value"], live["value"])
            if abs(stored["digits_lost"] - live["digits_lost"]) > (
                    rtol + math.log10(1.0 + 10.0 * kappa * EPS)):
                bad.append(f"{pointer}/digits_lost: {stored['digits_lost']!r} vs "
                           f"{live['digits_lost']!r}")
            conditions.append("digits_lost")
        return bad + [m for k in stored if k not in VOLATILE and k not in conditions
                for m in mismatches(stored[k], live[k], f"{pointer}/{k}",
                                    max(rtol, PATH_RTOL) if k in PATH_KEYS else rtol, atol)]
    if isinstance(stored, list):
        if not isinstance(live, list) or len(stored) != len(live):
            return [f"{pointer}: list of {len(stored)} vs {live!r:.80}"]
        return [m for i, (s, v) in enumerate(zip(stored, live, strict=True))
                for m in mismatches(s, v, f"{pointer}/{i}", rtol, atol)]
    if isinstance(stored, bool) or isinstance(live, bool) or stored is None or live is None:
        return [] if stored == live else [f"{pointer}: {stored!r} vs {live!r}"]
    if isinstance(stored, int | float) and isinstance(live, int | float):
        ok = math.isclose(stored, live, rel_tol=rtol, abs_tol=atol)
        return [] if ok else [f"{pointer}: {stored!r} vs {live!r}"]
    if isinstance(stored, str) and isinstance(live, str) and same_text(stored, live):
        return []
    return [] if stored == live else [f"{pointer}: {stored!r:.120} vs {live!r:.120}"]


NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def same_text(stored: str, live: str) -> bool:
    """Messages equal but for decimal numbers printed in them, each within one unit of its
    last printed digit (a value on a rounding boundary may print either way on another
    machine); integers (group numbers, counts) must be equal."""
    if NUMBER.sub("#", stored) != NUMBER.sub("#", live):
        return False
    for a, b in zip(NUMBER.findall(stored), NUMBER.findall(live), strict=True):
        if a == b:
            continue
        if not re.search(r"[.eE]", a + b) or \
                abs(float(a) - float(b)) > 2.0001 * Printed(a).half_unit:
            return False
    return True


# --- example responses in the OpenAPI document ---------------------------------------------


def _json_200(path: str) -> dict | None:
    return SPEC["paths"][path]["post"]["responses"]["200"].get("content", {}).get(
        "application/json")


def test_every_post_operation_has_a_response_example_per_request_example():
    missing = []
    for path, ops in SPEC["paths"].items():
        if "post" not in ops:
            continue
        media = _json_200(path)
        if media is None:       # the HTML report: its answer is a page, not a document
            assert set(ops["post"]["responses"]["200"]["content"]) == {"text/html"}, path
            continue
        names = {n for p, n, _, _ in REQUESTS if p == path}
        shown = set(media.get("examples") or {})
        if not shown or names - shown:
            missing.append(f"{path}: {sorted(names - shown) or 'no example'}")
    assert not missing, f"no example response for {missing}: {REGENERATE}"


def test_no_stored_answer_without_its_request():
    requested = {(p, n) for p, n, _, _ in REQUESTS}
    orphans = [(p, n) for p, by_name in STORED.items() for n in by_name if (p, n) not in requested]
    assert not orphans, f"stored answers without a request example: {orphans}: {REGENERATE}"


def test_response_examples_say_what_was_trimmed():
    for path, by_name in STORED.items():
        for name, ex in by_name.items():
            shown = _json_200(path)["examples"][name]
            assert shown["value"] == ex["value"]
            for pointer, cut in ex["trimmed"].items():
                assert f"`{pointer}` ({cut['kept']} of {cut['of']})" in shown["description"]


@pytest.mark.slow                                   # a docs snapshot: every request posted
@pytest.mark.parametrize("path, name, url, body",
                         [pytest.param(*r, id=f"{r[0]}:{r[1]}") for r in REQUESTS])
def test_stored_answer_is_what_the_api_answers_now(path, name, url, body):
    stored = STORED.get(path, {}).get(name)
    assert stored is not None, f"no stored answer for {path} {name}: {REGENERATE}"
    assert stored["url"] == url
    r = CLIENT.post(url, json=body)
    assert r.status_code == 200, r.text[:300]
    cuts: dict = {}
    live = trim(r.json(), "", cuts)
    assert same_cuts(stored["trimmed"], cuts), REGENERATE
    diff = mismatches(stored["value"], live)
    assert not diff, f"{path} {name} changed at {diff[:5]}: {REGENERATE}"


def _response_models():
    for name in ROUTER_MODULES:
        for route in importlib.import_module(f"app.routers.{name}").router.routes:
            if isinstance(route, APIRoute) and "POST" in route.methods and route.path in STORED:
                yield route.path, route.response_model


@pytest.mark.parametrize("path, model", [pytest.param(p, m, id=p) for p, m in _response_models()])
def test_response_examples_validate_against_the_response_model(path, model):
    assert model is not None, f"{path} declares no response model"
    for ex in STORED[path].values():
        model.model_validate(ex["value"])


def test_response_models_cover_every_stored_operation():
    assert {p for p, _ in _response_models()} == set(STORED)


# --- docs/ -----------------------------------------------------------------------------------

MARKER = re.compile(r"<!--\s*(request|response):\s*(.*?)\s*-->\s*\n```(?:json|sh)\n(.*?)\n```",
                    re.S)
JSON_BLOCK = re.compile(r"^```(?:json|sh)\s*$", re.M)
BASE = "http://127.0.0.1:8000"
"""Where `make run` serves: the address every curl command in docs/ uses."""
CURL = re.compile(r"curl -s -X (?P<method>[A-Z]+) " + re.escape(BASE) + r"(?P<path>/\S+) \\\n"
                  r"  -H 'Content-Type: application/json' -d @- <<'JSON'\n"
                  r"(?P<body>.*)\nJSON", re.S)
PAGES = sorted(DOCS.glob("*.md"))


class Printed(float):
    """A number quoted in the docs, with the precision it is printed to."""

    def __new__(cls, text: str) -> Printed:
        number = super().__new__(cls, float(text))
        mantissa, _, exponent = text.lower().partition("e")
        decimals = len(mantissa.partition(".")[2])
        number.half_unit = 0.5 * 10.0 ** (int(exponent or 0) - decimals)
        return number


def _blocks():
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        for kind, head, body in MARKER.findall(text):
            yield page.name, kind, head, body


def visible_request(page: str, head: str, block: str) -> tuple[str, str | None, str]:
    """(path, name, JSON text) of a request block: the curl command of the visible form, its
    method and path checked against the marker."""
    m = re.fullmatch(r"(POST)\s+(\S+)(?:\s+as=(\S+))?", head)
    assert m, f"{page}: bad request marker {head!r}"
    c = CURL.fullmatch(block)
    assert c, (f"{page}: the request for {m.group(2)} is not shown as a curl command "
               f"(curl -s -X POST {BASE}/v1/... -d @- <<'JSON' … JSON): {block[:120]!r}")
    assert (c["method"], c["path"]) == (m.group(1), m.group(2)), (
        f"{page}: the curl command posts to {c['method']} {c['path']}, the marker says {head}")
    return c["path"], m.group(3), c["body"]


def _requests():
    for page, kind, head, body in _blocks():
        if kind == "request":
            path, name, text = visible_request(page, head, body)
            yield page, path, name, json.loads(text)


DOC_REQUESTS = list(_requests())
ANSWERS: dict[str, dict] = {}


def test_docs_exist_and_are_linked():
    names = {p.name for p in PAGES}
    assert "README.md" in names and len(names) >= 11, names
    index = (DOCS / "README.md").read_text(encoding="utf-8")
    for name in names - {"README.md"}:
        assert f"({name})" in index, f"docs/README.md does not link {name}"
    assert "(docs/README.md)" in (ROOT / "README.md").read_text(encoding="utf-8")


def test_every_json_block_is_marked():
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        assert len(JSON_BLOCK.findall(text)) == len(MARKER.findall(text)), (
            f"{page.name}: a ```json or ```sh block without a request/response marker")


def test_every_request_shows_method_path_and_a_curl_command():
    """The visible form: 52 requests, each a curl command whose method and path (checked
    against the marker by ``visible_request``) a reader sees; responses stay JSON."""
    kinds = {}
    for page, kind, head, body in _blocks():
        kinds.setdefault(kind, 0)
        kinds[kind] += 1
        if kind == "request":
            assert body.startswith(f"curl -s -X POST {BASE}/v1/"), (page, head)
        else:
            assert not body.startswith("curl"), (page, head)
    assert kinds["request"] == len(DOC_REQUESTS) >= 52
    with pytest.raises(AssertionError, match="not shown as a curl command"):
        visible_request("x.md", "POST /v1/adjust/linear", '{"observations": [1]}')
    with pytest.raises(AssertionError, match="the marker says"):
        visible_request("x.md", "POST /v1/adjust/linear",
                        f"curl -s -X POST {BASE}/v1/fit/basis \\\n"
                        "  -H 'Content-Type: application/json' -d @- <<'JSON'\n{}\nJSON")


@pytest.mark.slow                                   # a live server and one curl per page
def test_curl_commands_work_as_written():
    """The first request of every page, run by bash exactly as printed (only the port is the
    test server's), answers what the API answers in-process."""
    from tests.live_server import live_server

    bash, curl = shutil.which("bash"), shutil.which("curl")
    assert bash and curl, "the docs test needs bash and curl (apt-get install curl)"
    firsts: dict[str, str] = {}
    for page, kind, _, body in _blocks():
        if kind == "request":
            firsts.setdefault(page, body)
    assert len(firsts) >= 15
    with live_server() as url:
        for page, command in firsts.items():
            done = subprocess.run([bash, "-c", command.replace(BASE, url)], capture_output=True,
                                  text=True, timeout=120)
            assert done.returncode == 0, (page, done.stderr)
            live = json.loads(done.stdout)
            c = CURL.fullmatch(command)
            expected = CLIENT.post(c["path"], json=json.loads(c["body"])).json()
            assert not mismatches(expected, live), (page, mismatches(expected, live)[:3])


def test_relative_links_resolve():
    for page in PAGES:
        for target in re.findall(r"\]\(([^)#:\s]+)(?:#[^)]*)?\)", page.read_text("utf-8")):
            assert (page.parent / target).exists(), f"{page.name}: broken link {target}"


@pytest.mark.slow                                   # a docs snapshot: every request posted
@pytest.mark.parametrize("page, url, name, body",
                         [pytest.param(*r, id=f"{r[0]}:{r[1]}:{i}")
                          for i, r in enumerate(DOC_REQUESTS)])
def test_every_request_in_the_docs_answers_200(page, url, name, body):
    r = CLIENT.post(url, json=body)
    assert r.status_code == 200, f"{page}: {url} answered {r.status_code}: {r.text[:400]}"
    if name:
        ANSWERS[name] = r.json()


def _subset_mismatches(quoted, live, pointer=""):
    """Where the quoted (partial) answer differs from the live one, to the printed digits."""
    if isinstance(quoted, dict):
        if not isinstance(live, dict):
            return [f"{pointer}: not an object"]
        return [m for k, v in quoted.items()
                for m in (_subset_mismatches(v, live[k], f"{pointer}/{k}") if k in live
                          else [f"{pointer}/{k}: not in the answer"])]
    if isinstance(quoted, list):
        if not isinstance(live, list) or len(quoted) != len(live):
            return [f"{pointer}: list of {len(quoted)} vs {live!r:.60}"]
        return [m for i, (q, v) in enumerate(zip(quoted, live, strict=True))
                for m in _subset_mismatches(q, v, f"{pointer}/{i}")]
    if isinstance(quoted, Printed):      # half a unit of the last digit, and a rounding's slack
        ok = isinstance(live, int | float) and abs(live - quoted) <= quoted.half_unit * 1.0001 \
            + 1e-9 * abs(quoted)
        return [] if ok else [f"{pointer}: printed {float(quoted)!r}, answer {live!r}"]
    if isinstance(quoted, str) and isinstance(live, str) and same_text(quoted, live):
        return []
    return [] if quoted == live else [f"{pointer}: printed {quoted!r}, answer {live!r}"]


QUOTED = [(page, head, body) for page, kind, head, body in _blocks() if kind == "response"]


@pytest.mark.slow                                   # a docs snapshot: every request posted
@pytest.mark.parametrize("page, name, body",
                         [pytest.param(*q, id=f"{q[0]}:{q[1]}") for q in QUOTED])
def test_quoted_numbers_are_what_the_api_answers(page, name, body):
    request = [(u, b) for _, u, n, b in DOC_REQUESTS if n == name]
    assert len(request) == 1, f"{page}: response {name!r} needs exactly one request as={name}"
    url, req = request[0]
    if name not in ANSWERS:
        r = CLIENT.post(url, json=req)
        assert r.status_code == 200, r.text[:300]
        ANSWERS[name] = r.json()
    diff = _subset_mismatches(json.loads(body, parse_float=Printed), ANSWERS[name])
    assert not diff, f"{page}: quoted numbers differ from the answer: {diff[:6]}"


def test_the_tutorial_quotes_the_seed_example():
    assert any(page == "linear-adjustment.md" for page, _, _ in QUOTED)


def test_messages_compare_decimals_to_their_printed_digits_and_integers_exactly():
    assert same_text("familywise p = 1.1e-05 at group 7", "familywise p = 1.2e-05 at group 7")
    assert same_text("factor 21.87 is", "factor 21.88 is")
    assert not same_text("factor 21.87 is", "factor 21.90 is")
    assert not same_text("at group 7", "at group 8")
    assert not same_text("groups [7, 9]", "groups [9, 7]")
    assert not same_text("is larger", "is smaller")

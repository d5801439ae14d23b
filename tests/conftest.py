"""What every test shares: one app per session, and the two lanes.

- ``slow``: Monte Carlo calibrations, fuzzing (schemathesis, hypothesis property tests), docs
  snapshots (every request of docs/ and of the OpenAPI examples posted and compared),
  comparisons with other libraries, with dense oracles or of two paths to the same answer,
  and tests that start worker pools, live servers or fresh interpreters.
  Besides
  explicit ``@pytest.mark.slow``, a test is slow when its module is in ``SLOW_MODULES``, its
  name says it is a Monte Carlo run or a rate study (``SLOW_NAMES``), or it is a hypothesis
  property test. The fast lane does not import the ``SLOW_MODULES`` at all.
- ``browser``: drives headless Chromium (every test using the ``browser`` fixture).

``make test`` runs everything (CI's command); ``make test-fast`` runs
``-m "not slow and not browser"`` for development."""

from __future__ import annotations

import os
import re
from collections.abc import Iterator

import pytest

# the service's start-up warm-up (app/warmup.py) would compete with the tests for the cores
os.environ.setdefault("BAARDA_WARM_UP", "0")

SLOW_MODULES = frozenset({
    "test_fuzz_openapi",            # schemathesis over every operation
    "test_library_comparison",      # scikit-image, OpenCV
    "test_openapi_examples",        # every OpenAPI example request posted
    "test_monte_carlo",             # false-alarm rates of the outlier tests
    "test_check_monte_carlo",       # POST /v1/check/monte-carlo
    "test_executors",               # process pools and Dask clusters started and killed
    "test_batch",                   # the same behind /v1/batch
    "test_match_precision",         # Monte Carlo calibration of least squares matching
    "test_lsm_textures",            # matching studies over real textures (rates of verdicts)
    "test_event_loop",              # live servers with worker pools under large bodies
})
SLOW_NAMES = re.compile(
    r"monte_carlo|false_alarm|_is_calibrated|calibrated_for|calibrated_invariants|"
    r"removed_at_about_alpha|excluded_at_about_alpha|with_power_beta0|selection_rates|"
    r"test_property_|"                          # hypothesis property tests (fuzzing)
    r"console_script|lets_python_exit|"         # fresh interpreters importing everything
    r"large_network|/v1/batch|"                 # big renders, a batch's worker pool
    r"ten_thousand|many_observations|medium_network|generator_network|"   # scale
    r"unbiased_where|"                          # simulation studies of a bias
    r"suspect_about_as_often|as_often_as_the_familywise|found_with_its_chi2_power|"  # rates
    r"first_order_covariance_holds")            # Monte Carlo of the linearity threshold


def _deselects_slow(config: pytest.Config) -> bool:
    """Whether the marker expression is a conjunction that excludes ``slow`` (``-m "not slow
    and not browser"``, the fast lane)."""
    expr = config.getoption("markexpr", "") or ""
    return bool(re.search(r"\bnot\s+slow\b", expr)) and not re.search(r"\bor\b", expr)


def pytest_ignore_collect(collection_path, config: pytest.Config) -> bool | None:
    """The fast lane does not even import the modules that are slow as a whole (their imports
    and module-level apps cost collection time in every xdist worker)."""
    if collection_path.suffix == ".py" and collection_path.stem in SLOW_MODULES \
            and _deselects_slow(config):
        return True
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1] if item.module else ""
        if "browser" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.browser)
        if module in SLOW_MODULES or SLOW_NAMES.search(item.name) \
                or getattr(getattr(item, "obj", None), "is_hypothesis_test", False):
            item.add_marker(pytest.mark.slow)       # hypothesis property tests: fuzzing


@pytest.fixture(scope="session")
def app():
    """The service's module-level app (``app.main.app``, settings from the environment),
    built once per session; test modules that import it share it and its OpenAPI document
    (built on first use, then cached by FastAPI). Tests that need other settings build
    their own with ``create_app(Settings(...))``."""
    from app.main import app as service

    return service


@pytest.fixture(scope="session")
def client(app) -> Iterator:
    """A TestClient of the session's app (tests that need other settings build their own)."""
    from fastapi.testclient import TestClient

    yield TestClient(app)


@pytest.fixture(scope="session")
def openapi(app) -> dict:
    """The OpenAPI document of the session's app."""
    return app.openapi()

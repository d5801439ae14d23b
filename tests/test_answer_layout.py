"""``options.diagnostics`` (all / flagged / none) and ``options.layout`` (rows / columns):
the same numbers in every shape, on the plain path, through data snooping and for a point
model; the client's summary and the HTML report read both layouts alike."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.report.render import render_report
from app.settings import Settings
from baarda.summary import estimation as summary_text
from schemas.result import EstimationResponse, diagnostic_rows
from tests.api import strict_json

T = np.linspace(0.0, 10.0, 12)
Y = 1.0 + 0.5 * T + np.random.default_rng(5).normal(0, 0.1, T.size)
Y[7] += 2.0                                        # 20 σ: flagged by the outlier test
LINEAR = {"design_matrix": [[1.0, t] for t in T], "observations": Y.tolist(),
          "covariance": {"sigma": 0.1}}
ANGLES = np.linspace(0, 2 * np.pi, 9)[:-1]
CIRCLE = {"points": np.c_[3 + 2 * np.cos(ANGLES), -1 + 2 * np.sin(ANGLES)].tolist(),
          "covariance": {"sigma": 0.01}}
CIRCLE["points"][2][1] += 0.3                  # radial: flagged


@pytest.fixture(scope="module")
def client() -> TestClient:
    return TestClient(create_app(Settings()))


def answer(client, path, body, **options) -> dict:
    r = client.post(path, json={**body, "options": {**body.get("options", {}), **options}})
    assert r.status_code == 200, r.text
    doc = strict_json(r)
    EstimationResponse.model_validate(doc)
    return doc


@pytest.mark.parametrize("path,body,extra", [
    ("/v1/adjust/linear", LINEAR, {}),
    ("/v1/adjust/linear", LINEAR, {"outliers": "snooping"}),
    ("/v1/fit/circle2d", CIRCLE, {}),
])
def test_every_shape_gives_the_same_numbers(client, path, body, extra):
    rows = answer(client, path, body, **extra)["diagnostics"]
    assert isinstance(rows, list) and rows
    cols = answer(client, path, body, layout="columns", **extra)["diagnostics"]
    assert isinstance(cols, dict)
    assert all(len(v) == len(rows) for v in cols.values())
    assert diagnostic_rows(cols) == rows
    flagged = [r for r in rows if r["outlier"]]
    assert bool(flagged) == (not extra)     # the planted error is found (snooping removes it)
    assert answer(client, path, body, diagnostics="flagged", **extra)["diagnostics"] == flagged
    fc = answer(client, path, body, diagnostics="flagged", layout="columns", **extra)
    assert diagnostic_rows(fc["diagnostics"]) == flagged
    assert answer(client, path, body, diagnostics="none", **extra)["diagnostics"] == []
    none_cols = answer(client, path, body, diagnostics="none", layout="columns",
                       **extra)["diagnostics"]
    assert none_cols["group"] == [] and none_cols["mdb"] == []


def test_columns_hold_the_textbook_redundancy_numbers(client):
    cols = answer(client, "/v1/adjust/linear", LINEAR, layout="columns")["diagnostics"]
    A = np.c_[np.ones_like(T), T]
    r = 1.0 - np.einsum("ij,ji->i", A, np.linalg.solve(A.T @ A, A.T))   # diag(I − H)
    np.testing.assert_allclose(cols["redundancy"], r, rtol=1e-12)
    assert cols["group"] == list(range(T.size))
    assert 7 in [g for g, o in zip(cols["group"], cols["outlier"], strict=True) if o]
    assert int(np.argmax(np.abs(cols["test_statistic"]))) == 7


def test_summary_and_report_read_both_layouts(client):
    rows = answer(client, "/v1/adjust/linear", LINEAR)
    cols = answer(client, "/v1/adjust/linear", LINEAR, layout="columns")
    assert summary_text(cols) == summary_text(rows)
    assert render_report(cols) == render_report(rows)

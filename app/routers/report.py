"""``POST /v1/report``: the HTML quality report of an estimation result (Förstner ch. 6)."""

from __future__ import annotations

from typing import Annotated, Any

import orjson
from fastapi import APIRouter, Body, Depends
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse
from pydantic import TypeAdapter, ValidationError

from schemas.linear import LINEAR_EXAMPLE, LinearAdjustmentRequest
from schemas.report import ReportDocument, ReportRequest

from ..adapters.linear import linear_problem
from ..estimation import run
from ..limits import run_limited
from ..report import render_report
from ..responses import dumps
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS

router = APIRouter(prefix="/v1", tags=["report"])

_RESULT = TypeAdapter(ReportDocument)
_WRAPPED = TypeAdapter(ReportRequest)

# the response of /v1/adjust/linear to its Förstner ch. 6.3 example, computed once at start-up
_SEED_63 = LinearAdjustmentRequest.model_validate(LINEAR_EXAMPLE)
SEED_63_RESULT: dict[str, Any] = orjson.loads(dumps(run(linear_problem(_SEED_63),
                                                        _SEED_63.options)))
EXAMPLES = {
    "seed_6_3": {"summary": "The result of the Förstner ch. 6.3 regression (four observations) "
                            "with its request",
                 "value": {"result": SEED_63_RESULT, "request": LINEAR_EXAMPLE,
                           "title": "Förstner ch. 6.3: straight line through four points"}},
    "bare": {"summary": "A bare result document (the response of /v1/adjust/linear)",
             "value": SEED_63_RESULT},
}


def _invalid(exc: ValidationError, prefix: tuple) -> RequestValidationError:
    return RequestValidationError([{**e, "loc": ("body", *prefix, *e["loc"])}
                                   for e in exc.errors(include_url=False)])


def parse(body: Any) -> tuple[dict, dict | None, str | None]:
    """(result, request, title) of a bare or wrapped body; a document that is not an
    estimation result (``ReportDocument``) is a RequestValidationError with the paths of its
    faults."""
    if isinstance(body, dict) and "result" in body and "parameters" not in body:
        try:
            wrapped = _WRAPPED.validate_python(body)
        except ValidationError as exc:
            raise _invalid(exc, ()) from None
        doc, request, title, prefix = wrapped.result, wrapped.request, wrapped.title, ("result",)
    else:
        doc, request, title, prefix = body, None, None, ()
    try:
        _RESULT.validate_python(doc)
    except ValidationError as exc:
        raise _invalid(exc, prefix) from None
    return doc, request, title


@router.post("/report", response_class=HTMLResponse, responses={
    200: {"description": "The self-contained HTML page (inline CSS and SVG charts; it loads "
                         "nothing).", "content": {"text/html": {"schema": {"type": "string"}}}},
    **ESTIMATION_ERRORS},
    summary="HTML quality report of an estimation result")
async def report(
    body: Annotated[dict[str, Any], Body(
        description="The response document of any estimation endpoint, bare, or as `result` "
                    "of `{\"result\": …, \"request\": …, \"title\": …}` (see `ReportRequest`;"
                    " the request adds the picture of the data for catalog models).",
        openapi_examples=EXAMPLES)],
    settings: Annotated[Settings, Depends(get_settings)],
) -> HTMLResponse:
    """One self-contained page: the verdict, the variance factor test, the parameters with
    both standard deviations and their correlations (heat map), the summary of extremes with
    the thresholds, the diagnostics per observation group as charts (Förstner Fig. 6.2) and as a
    table with the flagged rows, the strategy reports (snooping, robust, RANSAC, variance
    components, priors) and, for 2-D / 3-D catalog models with their request, a picture of
    the points, the fitted entity and 95 % confidence ellipses. The same page is the answer
    of every estimation endpoint to `Accept: text/html`."""
    doc, request, title = parse(body)
    return HTMLResponse(await run_limited(
        lambda: render_report(doc, title=title, request=request), settings))

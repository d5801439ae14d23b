"""What the estimation routers share: documented responses and the limited engine call."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import orjson
from fastapi.responses import HTMLResponse, Response

from schemas.problem import Problem

from .. import workers
from ..limits import NeedsWorker, run_limited
from ..report import negotiation, render_report
from ..responses import ORJSONResponse, dumps
from ..settings import Settings


def _problem(description: str) -> dict[str, Any]:
    return {"model": Problem, "description": description,
            "content": {"application/problem+json": {}}}


ESTIMATION_ERRORS: dict[int | str, dict[str, Any]] = {
    400: _problem("Malformed JSON (`malformed_json`)."),
    413: _problem("Request body or problem too large (`request_too_large`, `limit_exceeded`)."),
    422: _problem("Invalid request (`validation_error`) or a problem the engine cannot estimate"
                  " (`invalid_input`, `invalid_covariance`, `rank_deficient`, …)."),
    503: _problem("The computation exceeded the time limit (`compute_timeout`)."),
}


async def estimate(work: Callable[[], dict[str, Any]],
                   settings: Settings) -> Response:
    """Run ``work`` (engine call + serialisation) in a worker thread under the time limit.
    With ``Accept: text/html`` on an estimation endpoint the answer is the HTML quality report
    of the JSON document (rendered in the same worker thread, under the same limit). On the
    fast path of a served app (app/workers.py) a request that is not small after all is
    answered by a worker."""
    request = negotiation.current_request()
    html, body = await negotiation.html_wanted(request)
    fast = request is not None and workers.fast_path(request.scope)
    try:
        if not html:
            return ORJSONResponse(await run_limited(work, settings, fast=fast),
                                  headers={"Vary": "Accept"})

        def report() -> str:
            return render_report(orjson.loads(dumps(work())), request=body,
                                 title=f"Quality report: {request.url.path}")

        return HTMLResponse(await run_limited(report, settings, fast=fast),
                            headers={"Vary": "Accept"})
    except NeedsWorker:         # the fast path's request is not small: a worker computes it
        return await workers.computed(request.scope, await request.body(), request.app)

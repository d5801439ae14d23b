"""``POST /v1/batch``: many independent requests of the JSON POST endpoints in one request,
run by the configured executor (local process pool, inline or a Dask cluster; app/batch.py)."""

from __future__ import annotations

from typing import Annotated

import anyio
from fastapi import APIRouter, Body, Depends, Request

from schemas.batch import BATCH_EXAMPLE, BatchRequest, BatchResponse

from ..batch import check_items, run_batch
from ..responses import ORJSONResponse, dumps
from ..settings import Settings, get_settings
from ..strict_json import PreparsedJSONRoute
from .common import ESTIMATION_ERRORS

# the batch body is decoded (off the event loop) once, by the strict JSON middleware
router = APIRouter(prefix="/v1", tags=["batch"], route_class=PreparsedJSONRoute)


@router.post("/batch", response_model=BatchResponse,
             responses={**ESTIMATION_ERRORS,
                        422: {**ESTIMATION_ERRORS[422],
                              "description": "The batch itself has the wrong shape "
                                             "(`validation_error`: not a list of items, an "
                                             "unknown or non-batchable path, too many items). "
                                             "Errors of single items are not errors of the "
                                             "batch."},
                        503: {**ESTIMATION_ERRORS[503],
                              "description": "The executor cannot be reached "
                                             "(`executor_unavailable`)."}},
             summary="Many independent requests in one, answered per item")
async def batch(
    req: Annotated[BatchRequest, Body(openapi_examples={
        "mixed": {"summary": "Förstner's regression, a circle fit and a circle with too few "
                             "points (a per-item 422, the others unaffected)",
                  "value": BATCH_EXAMPLE}})],
    request: Request,
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Each item (`path` of a JSON POST endpoint, its `body`) is answered exactly as if posted
    alone: per item its HTTP `status`, `ok`, and either `result` (the endpoint's answer) or
    `error` (its problem+json document), in input order. A failing item (invalid, rank
    deficient, over the time limit `BAARDA_MAX_SECONDS`) never fails the batch. The whole batch
    has a deadline (`BAARDA_MAX_BATCH_SECONDS`): items not finished by then answer 503
    `compute_timeout`. The items run on the server's executor (`executor` in the answer): a
    local process pool by default, or the operator's Dask cluster; a single item runs
    inline."""
    check_items(req.items, request.app, settings)

    def answer() -> bytes:      # run and rendered in a thread: the event loop stays free
        return dumps(run_batch(req.items, settings, request.app))

    return ORJSONResponse.from_bytes(await anyio.to_thread.run_sync(answer))

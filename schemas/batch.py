"""``POST /v1/batch``: many independent requests of the JSON POST endpoints in one request."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, WithJsonSchema

from .basis import BasisResponse
from .catalog import CatalogResponse
from .check import MonteCarloResponse
from .common import StrictModel
from .compare import CompareResponse
from .design import DesignResponse
from .design_network import DesignNetworkResponse
from .gauge import GaugeCompareResponse, STransformResponse
from .linear import LINEAR_EXAMPLE
from .match_tools import (
    LocalAffinityResponse,
    NoiseSuppressionResponse,
    SurfaceSlopeResponse,
    TripletCheckResponse,
)
from .matching import LsmResponse, MatchPointsResponse, PrecisionResponse
from .network import NetworkResponse
from .problem import Problem
from .propagation import (
    AreaResponse,
    CircularityResponse,
    ExpressionPropagationResponse,
    MatrixInverseResponse,
    MotionResponse,
    RotationResponse,
)
from .result import EstimationResponse

ClientId = Annotated[str, Field(strict=True, max_length=200)] | Annotated[
    int, Field(strict=True)]

# a 0.6 rad arc of the circle with centre (2, −1) and radius 5, σ = 0.01 (as /v1/fit/circle2d)
_ARC = {"points": [[6.8923, -0.0199], [6.7742, 0.4818], [6.6167, 0.9482], [6.3824, 1.3893],
                   [6.1342, 1.8396], [5.8269, 2.2088], [5.474, 2.6028]],
        "covariance": {"sigma": 0.01}}
BATCH_EXAMPLE = {"items": [
    {"id": "regression", "path": "/v1/adjust/linear", "body": LINEAR_EXAMPLE},
    {"id": "arc", "path": "/v1/fit/circle2d", "body": _ARC},
    {"id": "too-few", "path": "/v1/fit/circle2d",
     "body": {"points": [[0, 1], [1, 0]], "covariance": {"sigma": 0.01}}},
]}


class BatchItem(StrictModel):
    """One request: the endpoint's path and the body it would be posted with alone."""

    id: ClientId | None = Field(None, description="Your name for the item, echoed in its "
                                                  "answer (optional; `index` is always given).")
    path: str = Field(max_length=200, examples=["/v1/fit/circle2d"],
                      description="A JSON POST endpoint of this service, e.g. "
                                  "`/v1/fit/circle2d` or `/v1/propagate/motion/compose` (not "
                                  "`/v1/batch` or the HTML `/v1/report`).")
    body: Any = Field(description="The request body of that endpoint, exactly as it would be "
                                  "posted alone.")


class BatchRequest(StrictModel):
    """Independent requests, answered one by one in input order; an item that fails does not
    fail the others."""

    items: list[BatchItem] = Field(min_length=1, description="At most the server's limit "
                                                             "(BAARDA_MAX_BATCH_ITEMS, default "
                                                             "1000).")


ITEM_ANSWERS: tuple[type[BaseModel], ...] = (
    EstimationResponse, CatalogResponse, BasisResponse, NetworkResponse, DesignResponse,
    DesignNetworkResponse, CompareResponse, MonteCarloResponse, LsmResponse,
    MatchPointsResponse, PrecisionResponse, TripletCheckResponse, LocalAffinityResponse,
    SurfaceSlopeResponse, NoiseSuppressionResponse, AreaResponse, CircularityResponse,
    ExpressionPropagationResponse, MatrixInverseResponse, MotionResponse, RotationResponse,
    GaugeCompareResponse, STransformResponse)
"""The response classes of the endpoints a batch item may name (tests/test_api_vocabulary.py
checks that they are those of every JSON POST endpoint but `/v1/batch`)."""

ItemAnswer = Annotated[dict[str, Any] | None, WithJsonSchema({"anyOf": [
    *({"$ref": f"#/components/schemas/{cls.__name__}"} for cls in ITEM_ANSWERS),
    {"type": "null"}]})]
"""The answer of an item: the response class of its `path` (one of ``ITEM_ANSWERS``). Kept
as plain data when validated (the class follows from the sibling `path`, not from the
answer); ``baarda.client`` parses it into that class."""


class BatchItemResult(BaseModel):
    """The answer to one item: what the endpoint would have answered alone."""

    id: ClientId | None = Field(description="The item's `id` (null if it had none).")
    index: int = Field(description="0-based position of the item in the request.")
    path: str
    status: int = Field(description="The HTTP status the item would have had alone (200, "
                                    "422, 413, 503 …).")
    ok: bool = Field(description="Whether status is 200.")
    result: ItemAnswer = Field(description="The endpoint's JSON answer (ok items): the "
                                           "response class of the item's `path`.")
    error: Problem | None = Field(description="The endpoint's problem+json document (failed "
                                              "items); 503 `compute_timeout` for items the "
                                              "batch deadline left unfinished.")


class BatchResponse(BaseModel):
    items: list[BatchItemResult] = Field(description="One answer per item, in input order.")
    count: int = Field(description="Number of items.")
    ok: int = Field(description="Items answered 200.")
    failed: int = Field(description="Items answered with an error.")
    elapsed_seconds: float = Field(description="Wall-clock time of the whole batch.")
    executor: Literal["inline", "process", "dask"] = Field(
        description="What ran the items: `inline` (the serving process; always for a single "
                    "item), `process` (the local process pool) or `dask` (the operator's Dask "
                    "cluster).")

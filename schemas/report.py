"""The request of ``POST /v1/report``: an estimation response document, bare or wrapped with the
request that produced it."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .common import StrictModel
from .network import network_rows


class ReportRequest(StrictModel):
    """A result with its request (the catalog pictures need the request's points)."""

    result: dict[str, Any] = Field(description="The response document of an estimation "
                                               "endpoint (`EstimationResponse` or "
                                               "`CatalogResponse`).")
    request: dict[str, Any] | None = Field(None, description="The request that produced it "
                                                             "(optional).")
    title: str | None = Field(None, max_length=200, description="Title of the page.")


Num = Annotated[float, Field(allow_inf_nan=False)] | None
"""A number of a result document: the service writes null, never NaN or ±Infinity."""


class _Open(BaseModel):
    """Members beyond the ones named are allowed (and shown where the report knows them)."""

    model_config = ConfigDict(extra="allow")


class ReportParameters(_Open):
    names: list[str]
    values: list[Num]
    std: list[Num]
    std_empirical: list[Num] | None = None


class ReportCovariance(_Open):
    theoretical: list[list[Num]]
    empirical: list[list[Num]] | None = None


class ReportGroup(_Open):
    group: int
    indices: list[int]
    residual: Num | list[Num] = None
    redundancy_number: Num = None
    redundancy_number_min: Num = None
    test_statistic: Num = None
    p_value: Num = None
    estimated_error: Num | list[Num] = None
    mdb: Num = None
    sensitivity: Num = None
    outlier: bool | None = None
    available: bool | None = None
    reason: str | None = None


class ReportSummary(_Open):
    verdict: str
    messages: list[str] = Field(default_factory=list)


def is_network_document(doc: Any) -> bool:
    """Whether ``doc`` is the answer of ``POST /v1/adjust/network`` (``points``, no
    ``parameters``) rather than a parameter-vector estimation result."""
    return isinstance(doc, dict) and "points" in doc and "parameters" not in doc


class ReportPoint(_Open):
    name: str
    fixed: bool = False
    coordinates: list[Num]
    std: list[Num] | None = None
    covariance: list[list[Num]] | None = None


class ReportObservation(_Open):
    type: str


class ReportNetworkDocument(_Open):
    """What the report needs of a network answer (``POST /v1/adjust/network``): the points,
    the observations, their diagnostics and the summary; gauge, solver, orientations, relative
    ellipses and the variance factor are shown when present."""

    dimension: int = Field(ge=1, le=3)
    angle_unit: str = "rad"
    points: list[ReportPoint]
    observations: list[ReportObservation]
    diagnostics: list[ReportGroup]
    summary: ReportSummary
    gauge: dict[str, Any] | None = None
    solver: dict[str, Any] | None = None
    variance_factor: dict[str, Any] | None = None
    test_levels: dict[str, Any] | None = None


class ReportDocument(_Open):
    """What the report needs of a result document: the parameters, their covariance, the
    diagnostics and the summary. Members that are null may be left out; everything else of the
    response (variance factor, geometry, strategy reports, …) is shown when present. A network
    answer (``points``, no ``parameters``) is validated as ``ReportNetworkDocument``."""

    parameters: ReportParameters
    covariance: ReportCovariance
    diagnostics: list[ReportGroup]
    summary: ReportSummary
    variance_factor: dict[str, Any] | None = None
    test_levels: dict[str, Any] | None = None

    @model_validator(mode="wrap")
    @classmethod
    def _network_variant(cls, data: Any, handler: Any) -> Any:
        if is_network_document(data):
            return ReportNetworkDocument.model_validate(network_rows(data))  # either layout
        return handler(data)

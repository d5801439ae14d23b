"""The Python client of the baarda service: one typed method per endpoint.

``Client(url)`` talks HTTP to a running service (``make run``); ``Client()`` runs the same app
in-process. Local mode sends the same HTTP requests through the same FastAPI app (an ASGI
transport driven by a private event loop thread), so validation, error documents and response
JSON are exactly those of the server. Requests are pydantic models from ``schemas`` or plain
dicts; responses are parsed into the endpoint's response model (``schemas.result``,
``schemas.catalog``, …). Errors raise ``BaardaError`` with the problem+json ``code``,
``detail`` and field ``path``.

    from baarda.client import Client
    with Client() as c:                       # or Client("http://127.0.0.1:8000")
        r = c.fit("circle2d", {"points": [[1, 0], [0, 1], [-1, 0], [0, -1.02]],
                               "covariance": {"sigma": 0.01}})
        print(r.parameters.values, r.variance_factor.estimate)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import httpx
from pydantic import BaseModel, ValidationError

from schemas.basis import BasisRequest, BasisResponse
from schemas.batch import BatchRequest, BatchResponse
from schemas.camera import CameraRequest
from schemas.catalog import (
    CATALOG_POINT_MODEL_NAMES,
    CatalogResponse,
    PointsRequest,
    point_model_response,
)
from schemas.check import MonteCarloRequest, MonteCarloResponse
from schemas.compare import CompareResponse, ExpressionCompareRequest, PointsCompareRequest
from schemas.design import (
    DesignBasisRequest,
    DesignCameraRequest,
    DesignExpressionRequest,
    DesignIntersectionRequest,
    DesignLinearRequest,
    DesignPointsRequest,
    DesignResponse,
    DesignTransform2DRequest,
    DesignTransform3DRequest,
    DesignTriangulationRequest,
)
from schemas.design_network import DesignNetworkRequest, DesignNetworkResponse
from schemas.expression import ExpressionFitRequest
from schemas.gauge import (
    GaugeCompareRequest,
    GaugeCompareResponse,
    STransformRequest,
    STransformResponse,
)
from schemas.intersection2d import IntersectionRequest
from schemas.linear import LinearAdjustmentRequest
from schemas.match_tools import (
    LocalAffinityRequest,
    LocalAffinityResponse,
    NoiseSuppressionRequest,
    NoiseSuppressionResponse,
    SurfaceSlopeRequest,
    SurfaceSlopeResponse,
    TripletCheckRequest,
    TripletCheckResponse,
)
from schemas.matching import (
    LsmRequest,
    LsmResponse,
    MatchPointsRequest,
    MatchPointsResponse,
    PrecisionRequest,
    PrecisionResponse,
)
from schemas.network import NetworkRequest, NetworkResponse, network_rows
from schemas.propagation import (
    AreaRequest,
    AreaResponse,
    CircularityRequest,
    CircularityResponse,
    ExpressionPropagationResponse,
    ExpressionRequest,
    MatrixInverseRequest,
    MatrixInverseResponse,
    MotionRequest,
    MotionResponse,
    RotationRequest,
    RotationResponse,
)
from schemas.relative_pose import RelativePoseRequest
from schemas.result import EstimationResponse
from schemas.transforms import Transform2DRequest, Transform3DRequest
from schemas.triangulation import TriangulationRequest

R = TypeVar("R", bound=BaseModel)
Body = BaseModel | Mapping[str, Any]
Progress = Callable[[int, int], None]

DEFAULT_TIMEOUT = 120.0
MOTION_OPERATIONS = ("compose", "invert", "relative", "convert")


@dataclass(frozen=True)
class Endpoint:
    """One POST endpoint: its path (``{model}``/``{operation}`` filled in by the method), the
    client method that calls it, and its request and response models."""

    path: str
    method: str
    request: type[BaseModel] | None
    response: type[BaseModel] | None


ENDPOINTS: tuple[Endpoint, ...] = (
    Endpoint("/v1/adjust/linear", "adjust_linear", LinearAdjustmentRequest, EstimationResponse),
    Endpoint("/v1/adjust/network", "adjust_network", NetworkRequest, NetworkResponse),
    Endpoint("/v1/fit/expression", "fit_expression", ExpressionFitRequest, EstimationResponse),
    *(Endpoint(f"/v1/fit/{m}", "fit", PointsRequest, point_model_response(m))
      for m in CATALOG_POINT_MODEL_NAMES),
    Endpoint("/v1/fit/basis", "fit_basis", BasisRequest, BasisResponse),
    Endpoint("/v1/fit/camera", "fit_camera", CameraRequest, CatalogResponse),
    Endpoint("/v1/fit/intersection2d", "fit_intersection2d", IntersectionRequest,
             CatalogResponse),
    Endpoint("/v1/fit/transform2d", "fit_transform2d", Transform2DRequest, CatalogResponse),
    Endpoint("/v1/fit/transform3d", "fit_transform3d", Transform3DRequest, CatalogResponse),
    Endpoint("/v1/fit/triangulation", "fit_triangulation", TriangulationRequest,
             CatalogResponse),
    Endpoint("/v1/fit/relative-pose", "fit_relative_pose", RelativePoseRequest,
             CatalogResponse),
    Endpoint("/v1/check/monte-carlo", "check_monte_carlo", MonteCarloRequest,
             MonteCarloResponse),
    Endpoint("/v1/compare/expression", "compare_expression", ExpressionCompareRequest,
             CompareResponse),
    Endpoint("/v1/compare/points", "compare_points", PointsCompareRequest, CompareResponse),
    Endpoint("/v1/design/linear", "design_linear", DesignLinearRequest, DesignResponse),
    Endpoint("/v1/design/network", "design_network", DesignNetworkRequest,
             DesignNetworkResponse),
    Endpoint("/v1/design/expression", "design_expression", DesignExpressionRequest,
             DesignResponse),
    *(Endpoint(f"/v1/design/{m}", "design", DesignPointsRequest, DesignResponse)
      for m in CATALOG_POINT_MODEL_NAMES),
    Endpoint("/v1/design/transform2d", "design_transform2d", DesignTransform2DRequest,
             DesignResponse),
    Endpoint("/v1/design/transform3d", "design_transform3d", DesignTransform3DRequest,
             DesignResponse),
    Endpoint("/v1/design/basis", "design_basis", DesignBasisRequest, DesignResponse),
    Endpoint("/v1/design/intersection2d", "design_intersection2d", DesignIntersectionRequest,
             DesignResponse),
    Endpoint("/v1/design/camera", "design_camera", DesignCameraRequest, DesignResponse),
    Endpoint("/v1/design/triangulation", "design_triangulation", DesignTriangulationRequest,
             DesignResponse),
    Endpoint("/v1/propagate/motion/{operation}", "propagate_motion", MotionRequest,
             MotionResponse),
    Endpoint("/v1/propagate/rotation", "propagate_rotation", RotationRequest,
             RotationResponse),
    Endpoint("/v1/propagate/area", "propagate_area", AreaRequest, AreaResponse),
    Endpoint("/v1/propagate/circularity", "propagate_circularity", CircularityRequest,
             CircularityResponse),
    Endpoint("/v1/propagate/matrix-inverse", "propagate_matrix_inverse", MatrixInverseRequest,
             MatrixInverseResponse),
    Endpoint("/v1/propagate/expression", "propagate_expression", ExpressionRequest,
             ExpressionPropagationResponse),
    Endpoint("/v1/match/triplet-check", "match_triplet_check", TripletCheckRequest,
             TripletCheckResponse),
    Endpoint("/v1/match/local-affinity", "match_local_affinity", LocalAffinityRequest,
             LocalAffinityResponse),
    Endpoint("/v1/match/surface-slope", "match_surface_slope", SurfaceSlopeRequest,
             SurfaceSlopeResponse),
    Endpoint("/v1/filters/noise-suppression", "filters_noise_suppression",
             NoiseSuppressionRequest, NoiseSuppressionResponse),
    Endpoint("/v1/gauge/s-transform", "gauge_s_transform", STransformRequest,
             STransformResponse),
    Endpoint("/v1/gauge/compare", "gauge_compare", GaugeCompareRequest, GaugeCompareResponse),
    Endpoint("/v1/match/lsm", "match_lsm", LsmRequest, LsmResponse),
    Endpoint("/v1/match/precision", "match_precision", PrecisionRequest, PrecisionResponse),
    Endpoint("/v1/match/points", "match_points", MatchPointsRequest, MatchPointsResponse),
    Endpoint("/v1/report", "report", None, None),
    Endpoint("/v1/batch", "batch", BatchRequest, BatchResponse),
)
"""Every POST endpoint of the service and the method that calls it (tests/test_client.py
checks the list against the app's routes)."""


def answer_class(path: str) -> type[BaseModel] | None:
    """The response class of an endpoint path (``/v1/fit/circle2d``,
    ``/v1/propagate/motion/compose``), None for an unknown path."""
    for e in ENDPOINTS:
        head, brace, _ = e.path.partition("{")
        if path == e.path or (brace and path.startswith(head) and "/" not in path[len(head):]
                              and len(path) > len(head)):
            return e.response
    return None


class BaardaError(Exception):
    """An error answer of the service (RFC 9457 problem+json): HTTP ``status``, stable
    ``code``, human ``detail``, the field ``errors`` (each with ``path``, ``loc``, ``detail``)
    and ``path``, the first offending field (or None). ``document`` is the whole problem
    document. Connection failures have status 0 and code ``connection_error``."""

    def __init__(self, status: int, code: str, detail: str, *,
                 errors: list[dict[str, Any]] | None = None,
                 document: dict[str, Any] | None = None) -> None:
        self.status = status
        self.code = code
        self.detail = detail
        self.errors = errors or []
        self.path: str | None = next((e.get("path") for e in self.errors if e.get("path")),
                                     None)
        self.document = document or {}
        where = f" (at {self.path})" if self.path else ""
        super().__init__(f"{code}: {detail}{where}")

    @classmethod
    def from_response(cls, response: httpx.Response) -> BaardaError:
        try:
            doc = response.json()
        except ValueError:
            doc = None
        if isinstance(doc, dict) and "code" in doc:
            return cls(int(doc.get("status") or response.status_code), str(doc["code"]),
                       str(doc.get("detail", "")), errors=doc.get("errors"), document=doc)
        text = response.text.strip().replace("\n", " ")[:300]
        return cls(response.status_code, f"http_{response.status_code}",
                   text or response.reason_phrase)


def _body(request: Body) -> Any:
    """The JSON body: a pydantic request as the fields that were set, a mapping as it is."""
    if isinstance(request, BaseModel):
        return request.model_dump(mode="json", exclude_unset=True)
    if isinstance(request, Mapping):
        return dict(request)
    raise TypeError(f"a request is a pydantic model or a dict, got {type(request).__name__}")


class Client:
    """The baarda service over HTTP (``url``) or in-process (``url=None``, the default).

    ``timeout``: seconds per request (HTTP). ``settings``: local mode only, the service
    limits (``app.settings.Settings``; default from the ``BAARDA_*`` environment)."""

    def __init__(self, url: str | None = None, *, timeout: float = DEFAULT_TIMEOUT,
                 settings: Any = None) -> None:
        if url and "://" not in url:
            url = f"http://{url}"
        self.url = url.rstrip("/") if url else None
        self._app = None
        if self.url is None:
            from app.inprocess import LocalTransport
            from app.main import create_app
            self._app = create_app(settings)
            transport: httpx.BaseTransport = LocalTransport(self._app)
            self._http = httpx.Client(transport=transport, base_url="http://baarda.local",
                                      timeout=timeout)
        else:
            self._http = httpx.Client(base_url=self.url, timeout=timeout)

    @property
    def local(self) -> bool:
        """Whether the service runs in this process."""
        return self.url is None

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- raw access -------------------------------------------------------------------------
    def _send(self, method: str, path: str, json: Any = None,
              headers: dict[str, str] | None = None) -> httpx.Response:
        try:
            r = self._http.request(method, path, json=json, headers=headers)
        except httpx.TimeoutException as exc:
            raise BaardaError(0, "client_timeout", f"no answer from {self.url} within the "
                              f"timeout ({exc})") from exc
        except httpx.TransportError as exc:
            raise BaardaError(0, "connection_error", f"cannot reach {self.url}: {exc}") from exc
        if r.status_code >= 400:
            raise BaardaError.from_response(r)
        return r

    def post(self, path: str, request: Body) -> dict[str, Any]:
        """POST ``request`` to ``path`` (e.g. ``/v1/fit/circle2d``); the response JSON."""
        return self._send("POST", path, _body(request)).json()

    def get(self, path: str) -> Any:
        return self._send("GET", path).json()

    def _call(self, path: str, request: Body, response: type[R]) -> R:
        return response.model_validate(self.post(path, request))

    # -- service ------------------------------------------------------------------------------
    def health(self) -> dict[str, str]:
        return self.get("/v1/health")

    def version(self) -> dict[str, str]:
        return self.get("/v1/version")

    # -- estimation ---------------------------------------------------------------------------
    def adjust_linear(self, request: LinearAdjustmentRequest | Body) -> EstimationResponse:
        """``POST /v1/adjust/linear``: linear Gauss–Markov adjustment."""
        return self._call("/v1/adjust/linear", request, EstimationResponse)

    def adjust_network(self, request: NetworkRequest | Body, *,
                       rows: bool = False) -> NetworkResponse:
        """``POST /v1/adjust/network``: geodetic network adjustment (1D, 2D, 3D). An answer
        asked for with ``options.layout`` = ``columns`` keeps its columns objects, or with
        ``rows=True`` is restored to rows (``schemas.network.network_rows``: the numbers sent,
        derived fields computed) as if asked for in rows."""
        doc = self.post("/v1/adjust/network", request)
        return NetworkResponse.model_validate(network_rows(doc) if rows else doc)

    def fit_expression(self, request: ExpressionFitRequest | Body) -> EstimationResponse:
        """``POST /v1/fit/expression``: explicit or implicit model formula."""
        return self._call("/v1/fit/expression", request, EstimationResponse)

    def fit(self, model: str, request: PointsRequest | Body) -> CatalogResponse:
        """``POST /v1/fit/<model>``: a catalog point model (circle2d, ellipse2d, line2d,
        plane3d, sphere3d, cylinder3d): its response class has the model's geometry class
        (``schemas.geometry``)."""
        name = _point_model(model)
        return self._call(f"/v1/fit/{name}", request, point_model_response(name))

    def fit_basis(self, request: BasisRequest | Body) -> BasisResponse:
        return self._call("/v1/fit/basis", request, BasisResponse)

    def fit_camera(self, request: CameraRequest | Body) -> CatalogResponse:
        return self._call("/v1/fit/camera", request, CatalogResponse)

    def fit_intersection2d(self, request: IntersectionRequest | Body) -> CatalogResponse:
        return self._call("/v1/fit/intersection2d", request, CatalogResponse)

    def fit_transform2d(self, request: Transform2DRequest | Body) -> CatalogResponse:
        return self._call("/v1/fit/transform2d", request, CatalogResponse)

    def fit_transform3d(self, request: Transform3DRequest | Body) -> CatalogResponse:
        return self._call("/v1/fit/transform3d", request, CatalogResponse)

    def fit_triangulation(self, request: TriangulationRequest | Body) -> CatalogResponse:
        return self._call("/v1/fit/triangulation", request, CatalogResponse)

    def fit_relative_pose(self, request: RelativePoseRequest | Body) -> CatalogResponse:
        return self._call("/v1/fit/relative-pose", request, CatalogResponse)

    # -- self-check ---------------------------------------------------------------------------
    def check_monte_carlo(self, request: MonteCarloRequest | Body, *,
                          progress: Progress | None = None) -> MonteCarloResponse:
        """``POST /v1/check/monte-carlo``. ``progress(k, K)`` is called after each sample in
        local mode (over HTTP the server gives no progress)."""
        return MonteCarloResponse.model_validate(
            self.monte_carlo_document(request, progress=progress))

    def monte_carlo_document(self, request: MonteCarloRequest | Body, *,
                             progress: Progress | None = None) -> dict[str, Any]:
        """The Monte Carlo response JSON; see ``check_monte_carlo``."""
        if progress is None or not self.local:
            return self.post("/v1/check/monte-carlo", request)
        return self._local_monte_carlo(_body(request), progress)

    def _local_monte_carlo(self, body: Any, progress: Progress) -> dict[str, Any]:
        """The check router's computation with a progress callback: the request validated by
        its model, the problem built by ``app.routers.check`` and the report turned into the
        same document; an invalid request goes through the app for its exact 422."""
        from app.problems import engine_status, field_error, json_safe
        from app.routers import check
        from engine.errors import EngineError
        try:
            req = MonteCarloRequest.model_validate(body)
        except ValidationError:
            return self.post("/v1/check/monte-carlo", body)
        try:
            return check.check_monte_carlo(req, self._app.state.settings, progress)
        except EngineError as exc:
            errors = [field_error(exc.path, exc.detail)] if exc.path else None
            status = engine_status(exc)
            doc = {"status": status, "code": exc.code, "detail": exc.detail,
                   "instance": "/v1/check/monte-carlo", "errors": errors,
                   **json_safe(exc.extra)}
            raise BaardaError(status, exc.code, exc.detail, errors=errors,
                              document=doc) from exc

    # -- model selection ----------------------------------------------------------------------
    def compare_expression(self, request: ExpressionCompareRequest | Body) -> CompareResponse:
        return self._call("/v1/compare/expression", request, CompareResponse)

    def compare_points(self, request: PointsCompareRequest | Body) -> CompareResponse:
        return self._call("/v1/compare/points", request, CompareResponse)

    # -- design -------------------------------------------------------------------------------
    def design_linear(self, request: DesignLinearRequest | Body) -> DesignResponse:
        return self._call("/v1/design/linear", request, DesignResponse)

    def design_network(self, request: DesignNetworkRequest | Body) -> DesignNetworkResponse:
        """``POST /v1/design/network``: planned precision and reliability of a network."""
        return self._call("/v1/design/network", request, DesignNetworkResponse)

    def design_expression(self, request: DesignExpressionRequest | Body) -> DesignResponse:
        return self._call("/v1/design/expression", request, DesignResponse)

    def design(self, model: str, request: DesignPointsRequest | Body) -> DesignResponse:
        """``POST /v1/design/<model>`` for a catalog point model."""
        return self._call(f"/v1/design/{_point_model(model)}", request, DesignResponse)

    def design_transform2d(self, request: DesignTransform2DRequest | Body) -> DesignResponse:
        return self._call("/v1/design/transform2d", request, DesignResponse)

    def design_transform3d(self, request: DesignTransform3DRequest | Body) -> DesignResponse:
        return self._call("/v1/design/transform3d", request, DesignResponse)

    def design_basis(self, request: DesignBasisRequest | Body) -> DesignResponse:
        return self._call("/v1/design/basis", request, DesignResponse)

    def design_intersection2d(self, request: DesignIntersectionRequest | Body
                              ) -> DesignResponse:
        return self._call("/v1/design/intersection2d", request, DesignResponse)

    def design_camera(self, request: DesignCameraRequest | Body) -> DesignResponse:
        return self._call("/v1/design/camera", request, DesignResponse)

    def design_triangulation(self, request: DesignTriangulationRequest | Body
                             ) -> DesignResponse:
        return self._call("/v1/design/triangulation", request, DesignResponse)

    # -- propagation --------------------------------------------------------------------------
    def propagate_motion(self, operation: str, request: MotionRequest | Body
                         ) -> MotionResponse:
        """``POST /v1/propagate/motion/<operation>``: compose, invert, relative or convert."""
        if operation not in MOTION_OPERATIONS:
            raise ValueError(f"operation must be one of {', '.join(MOTION_OPERATIONS)}, "
                             f"got {operation!r}")
        return self._call(f"/v1/propagate/motion/{operation}", request, MotionResponse)

    def propagate_rotation(self, request: RotationRequest | Body) -> RotationResponse:
        return self._call("/v1/propagate/rotation", request, RotationResponse)

    def propagate_area(self, request: AreaRequest | Body) -> AreaResponse:
        return self._call("/v1/propagate/area", request, AreaResponse)

    def propagate_circularity(self, request: CircularityRequest | Body
                              ) -> CircularityResponse:
        return self._call("/v1/propagate/circularity", request, CircularityResponse)

    def propagate_matrix_inverse(self, request: MatrixInverseRequest | Body
                                 ) -> MatrixInverseResponse:
        return self._call("/v1/propagate/matrix-inverse", request, MatrixInverseResponse)

    def propagate_expression(self, request: ExpressionRequest | Body
                             ) -> ExpressionPropagationResponse:
        return self._call("/v1/propagate/expression", request, ExpressionPropagationResponse)

    # -- matching tools (Förstner ch. 26, 30, 31, 32) ---------------------------------------------
    def match_triplet_check(self, request: TripletCheckRequest | Body) -> TripletCheckResponse:
        """``POST /v1/match/triplet-check``: χ² closure test of three pairwise results."""
        return self._call("/v1/match/triplet-check", request, TripletCheckResponse)

    def match_local_affinity(self, request: LocalAffinityRequest | Body
                             ) -> LocalAffinityResponse:
        """``POST /v1/match/local-affinity``: local affinity of a homography, decomposed."""
        return self._call("/v1/match/local-affinity", request, LocalAffinityResponse)

    def match_surface_slope(self, request: SurfaceSlopeRequest | Body) -> SurfaceSlopeResponse:
        """``POST /v1/match/surface-slope``: plane slope from an affine match."""
        return self._call("/v1/match/surface-slope", request, SurfaceSlopeResponse)

    def filters_noise_suppression(self, request: NoiseSuppressionRequest | Body
                                  ) -> NoiseSuppressionResponse:
        """``POST /v1/filters/noise-suppression``: σ_n̄/σ_n of a filter on white noise."""
        return self._call("/v1/filters/noise-suppression", request, NoiseSuppressionResponse)

    # -- gauge --------------------------------------------------------------------------------
    def gauge_s_transform(self, request: STransformRequest | Body) -> STransformResponse:
        """``POST /v1/gauge/s-transform``: a covariance moved to another datum."""
        return self._call("/v1/gauge/s-transform", request, STransformResponse)

    def gauge_compare(self, request: GaugeCompareRequest | Body) -> GaugeCompareResponse:
        """``POST /v1/gauge/compare``: a covariance against a criterion matrix."""
        return self._call("/v1/gauge/compare", request, GaugeCompareResponse)

    # -- batch --------------------------------------------------------------------------------
    def batch(self, request: BatchRequest | Body) -> BatchResponse:
        """``POST /v1/batch``: many requests in one (``{"items": [{"id", "path", "body"}]}``);
        per item its ``status`` and the endpoint's ``result`` or its problem ``error``. A
        failing item does not raise; a batch of the wrong shape does (422)."""
        answer = self._call("/v1/batch", request, BatchResponse)
        for item in answer.items:
            cls = answer_class(item.path)
            if item.result is not None and cls is not None:
                item.result = cls.model_validate(item.result)
        return answer

    # -- matching -----------------------------------------------------------------------------
    def match_lsm(self, request: LsmRequest | Body) -> LsmResponse:
        """``POST /v1/match/lsm``: least squares matching of two patches with covariance."""
        return self._call("/v1/match/lsm", request, LsmResponse)

    def match_precision(self, request: PrecisionRequest | Body) -> PrecisionResponse:
        """``POST /v1/match/precision``: the precision potential of one patch."""
        return self._call("/v1/match/precision", request, PrecisionResponse)

    def match_points(self, request: MatchPointsRequest | Body) -> MatchPointsResponse:
        """``POST /v1/match/points``: a keypoint list of an image pair, each matched by LSM."""
        return self._call("/v1/match/points", request, MatchPointsResponse)

    # -- report -------------------------------------------------------------------------------
    def report(self, document: BaseModel | Mapping[str, Any], *,
               request: Body | None = None, title: str | None = None) -> str:
        """``POST /v1/report``: the HTML quality report of a response document (the JSON
        of any estimation endpoint, as a dict or a parsed response model). ``request``: the
        request that produced it (adds the picture of the data for catalog models)."""
        if isinstance(document, BaseModel):
            document = document.model_dump(mode="json")
        body: dict[str, Any] = dict(document)
        if request is not None or title is not None:
            body = {"result": body}
            if request is not None:
                body["request"] = _body(request)
            if title is not None:
                body["title"] = title
        return self._send("POST", "/v1/report", body, headers={"Accept": "text/html"}).text


def _point_model(model: str) -> str:
    if model not in CATALOG_POINT_MODEL_NAMES:
        raise ValueError(f"model must be one of {', '.join(CATALOG_POINT_MODEL_NAMES)}, "
                         f"got {model!r}")
    return model

"""``POST /v1/fit/transform2d``: plane transformations (rigid, similarity, affine, homography)
from point pairs, with the source fixed (Gauss–Markov) or observed (Gauss–Helmert)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends

from engine.models import transform2d
from engine.models.transforms_common import TransformModel
from schemas.catalog import CatalogResponse
from schemas.transforms import Transform2DRequest, TransformRequest

from ..adapters.transforms import pairs_problem
from ..documents.catalog import geometry_document
from ..estimation import run
from ..responses import ORJSONResponse
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/fit", tags=["catalog"])

# Förstner ch. 6.4 (Example 6.4.23/24): five points, fixed source, target σ = 0.01
EXAMPLE = {"model": "similarity",
           "source": [[-7.0, 7.0], [1.0, 1.0], [2.0, 2.0], [-1.0, -2.0], [-2.0, -1.0]],
           "target": [[-14.4841, 8.5003], [4.5033, 0.5121], [6.0026, 3.0038],
                      [2.0108, -6.4928], [-0.5082, -4.9796]],
           "target_covariance": {"sigma": 0.01},
           "parameters_of_interest": ["c", "d"]}

# an image-to-image homography, both point sets measured with σ = 0.3 px
EXAMPLE_HOMOGRAPHY = {
    "model": "homography",
    "source": [[100, 100], [600, 120], [620, 450], [90, 470], [350, 300], [200, 380]],
    "target": [[105.37, 97.63], [503.06, 91.08], [548.74, 429.37], [120.03, 521.47],
               [328.09, 296.95], [210.56, 402.23]],
    "source_covariance": {"sigma": 0.3},
    "target_covariance": {"sigma": 0.3},
    "transfer": [[400, 250]],
}

# eight control points, two of them mismatched: MSAC finds and tests them
EXAMPLE_RANSAC = {
    "model": "similarity",
    "source": [[0, 0], [10, 0], [10, 10], [0, 10], [5, 5], [2, 8], [8, 3], [4, 1]],
    "target": [[100.003, 50.008], [109.003, 52.987], [106.809, 61.504], [96.995, 59.006],
               [103.004, 56.003], [99.4, 57.805], [105.093, 55.498], [103.295, 52.106]],
    "target_covariance": {"sigma": 0.01},
    "options": {"ransac": {"seed": 1}},
}


def fit_pairs(model: TransformModel, req: TransformRequest) -> dict[str, Any]:
    """A pairs request through ``model`` (runs in a worker thread), with the request's
    strategy (``app.estimation.run``: data snooping, RANSAC over the pairs, …)."""
    return run(pairs_problem(model, req), req.options, geometry_document)


@router.post("/transform2d", response_model=CatalogResponse, responses=ESTIMATION_ERRORS,
             summary="Plane transformation from point pairs (rigid, similarity, affine, "
                     "homography)")
async def transform2d_endpoint(
    req: Annotated[Transform2DRequest, Body(openapi_examples={
        "similarity": {"summary": "Förstner ch. 6.4: similarity from five points, source fixed",
                       "value": EXAMPLE},
        "homography": {"summary": "Homography from six pairs, both point sets observed, one "
                                  "point transferred", "value": EXAMPLE_HOMOGRAPHY},
        "ransac": {"summary": "MSAC over eight pairs with two mismatches (seeded), then the "
                              "rigorous estimate from the six inliers",
                   "value": EXAMPLE_RANSAC}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Rigorous estimate of a plane transformation t = T(s) from pairs (source_i, target_i),
    each pair one observation group. Without `source_covariance` the source points are fixed
    (Gauss–Markov model); with it both point sets are observed (Gauss–Helmert model).
    `geometry` presents the natural quantities (rigid: angle and translation; similarity:
    scale, angle, translation; the 2×3 matrix; homography: unit H and H/h33) with both
    covariances, and `geometry.transfer` the requested points with their covariance.
    Too few pairs, coincident or collinear points (affine, homography) and a target that is a
    mirror image (rigid, similarity) are a 422 `degenerate_configuration`.
    `options.outliers = "snooping"` removes rejected pairs one by one; `options.ransac` finds
    the consensus of minimal samples first (RANSAC / MSAC, `ransac` in the response)."""
    return await estimate(lambda: fit_pairs(transform2d.model_for(req.model), req), settings)

"""``/v1/fit/transform2d`` and ``/v1/fit/transform3d`` requests: point pairs as an engine
``PairProblem`` (every strategy of the dispatcher applies), and the plane pairs of a
``transform3d`` request as the keywords of ``fit_transform3d`` and ``design_transform3d`` or
as a ``PlanePairsProblem``."""

from __future__ import annotations

from typing import Any

import numpy as np

from engine.covariance import ObservationCovariance
from engine.errors import InvalidInput
from engine.gauss_markov import as_matrix
from engine.models.pairs import PairProblem
from engine.models.transform3d import PlanePairsProblem
from engine.models.transforms_common import TransformModel, as_pairs
from schemas.transforms import TransformRequest

from .. import convert
from .points import point_covariance


def transfer_covariance(req, dim: int) -> ObservationCovariance | None:
    """The covariance of the points to transfer (``transfer_covariance``), if given."""
    if req.transfer_covariance is None:
        return None
    if req.transfer is None:
        raise InvalidInput("transfer_covariance needs transfer points",
                           path=("transfer_covariance",))
    return point_covariance(req.transfer_covariance, len(req.transfer), dim,
                            path=("transfer_covariance",))


def pairs_problem(model: TransformModel, req: TransformRequest) -> PairProblem:
    """A pairs request as an engine problem of ``model``."""
    S, T = as_pairs(req.source, req.target, model.dim)
    n, d = S.shape
    src = point_covariance(req.source_covariance, n, d, path=("source_covariance",))
    tgt = point_covariance(req.target_covariance, n, d, path=("target_covariance",))
    trf = transfer_covariance(req, d)
    return PairProblem(model, S, T, src, tgt, transfer=req.transfer,
                       transfer_covariance=trf, options=convert.options(req.options),
                       parameters_of_interest=req.parameters_of_interest,
                       max_iterations=req.max_iterations)


def pairs_and_planes(req) -> dict[str, Any]:
    """The point pairs (source, target and their covariances) and the plane pairs (keywords
    of ``fit_transform3d`` and ``design_transform3d``) of a request with ``planes``."""
    n = len(req.source)
    if len(req.target) != n:
        raise InvalidInput(f"source and target must have the same number of points (got {n} "
                           f"and {len(req.target)})", path=("target",))
    src = tgt = None
    if n:
        src = point_covariance(req.source_covariance, n, 3, path=("source_covariance",))
        tgt = point_covariance(req.target_covariance, n, 3, path=("target_covariance",))

    def matrix(m, i, which):
        a = np.zeros((4, 4)) if m is None else as_matrix(m, ("planes", i, which), which)
        if a.shape != (4, 4):
            raise InvalidInput(f"{which} must be a 4×4 matrix", path=("planes", i, which))
        return a

    planes = req.planes
    return {"pairs": (req.source, req.target, src, tgt), "planes": {
        "planes_source": [p.source for p in planes],
        "planes_target": [p.target for p in planes],
        "planes_source_covariance": np.array([matrix(p.source_covariance, i, "source_covariance")
                                              for i, p in enumerate(planes)]),
        "planes_target_covariance": np.array([matrix(p.target_covariance, i, "target_covariance")
                                              for i, p in enumerate(planes)])}}


def plane_pairs_problem(model: TransformModel, req) -> PlanePairsProblem:
    """A transform3d request with ``planes`` as an engine problem of ``model`` (point pairs,
    then plane pairs, one group each)."""
    inputs = pairs_and_planes(req)
    if req.options is not None and req.options.ransac is not None:
        raise InvalidInput("options.ransac is available for point pairs alone, not with "
                           "planes: its minimal samples are drawn from point pairs through "
                           "their minimal solver, which plane pairs do not have; use "
                           "options.robust or options.outliers", path=("options", "ransac"))
    return PlanePairsProblem(model, *inputs["pairs"], **inputs["planes"],
                             transfer=req.transfer,
                             transfer_covariance=transfer_covariance(req, 3),
                             options=convert.options(req.options),
                             parameters_of_interest=req.parameters_of_interest,
                             max_iterations=req.max_iterations)

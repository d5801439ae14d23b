"""``/v1/fit/camera`` requests as an engine ``Problem`` (one group per correspondence)."""

from __future__ import annotations

from engine.errors import InvalidInput
from engine.gauss_markov import as_matrix
from engine.models.camera import CameraProblem
from schemas.camera import CameraRequest

from .. import convert
from .points import point_covariance


def camera_problem(req: CameraRequest) -> CameraProblem:
    """A camera request as an engine problem."""
    n = len(req.points_3d)
    cov2 = point_covariance(req.covariance, n, 2, path=("covariance",))
    cov3 = point_covariance(req.covariance_3d, n, 3, path=("covariance_3d",))
    start = None
    if req.start is not None:
        start = as_matrix(req.start, ("start",), "start")
        if start.shape != (3, 4):
            raise InvalidInput(f"start must be a 3×4 matrix, got shape {start.shape}",
                               path=("start",))
    return CameraProblem(req.points_3d, req.points_2d, cov2, cov3, predict=req.predict,
                         start=start, options=convert.options(req.options),
                         max_iterations=req.max_iterations)

"""``POST /v1/match/points``: least squares matching of a keypoint list of an image pair, each
keypoint exactly as ``/v1/match/lsm`` matches the two patches cut around it; one bad keypoint
is its own error, not the request's."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Body, Depends

from engine.errors import EngineError, InvalidInput
from engine.matching.lsm import MIN_SIZE, MatchResult
from engine.matching.lsm_batch import match_many
from schemas.matching import Keypoint, MatchPointsRequest, MatchPointsResponse

from ..adapters.matching import sigma_pair
from ..documents.matching import lsm_document
from ..images import patch_array
from ..responses import ORJSONResponse
from ..serialize import gc_paused
from ..settings import Settings, get_settings
from .common import ESTIMATION_ERRORS, estimate

router = APIRouter(prefix="/v1/match", tags=["matching"])

CONVENTION = ("image pixels as OpenCV counts them: origin at the centre of the top-left pixel, "
              "x to the right (column), y down (row); patch 1 is cut around the pixel nearest "
              "the keypoint, patch 2 around the pixel nearest its approximate image; x2, y2 "
              "is the keypoint's own image: (patch-2 centre) + A·d + t, d the keypoint's "
              "offset from the patch-1 centre")


def _cut(image: np.ndarray, cx: int, cy: int, size: int, which: str, k: int) -> np.ndarray:
    r = size // 2
    h, w = image.shape
    if cx - r < 0 or cy - r < 0 or cx + r >= w or cy + r >= h:
        raise InvalidInput(f"the {size}×{size} patch around pixel ({cx}, {cy}) leaves {which} "
                           f"({w}×{h})", path=("keypoints", k))
    return image[cy - r:cy + r + 1, cx - r:cx + r + 1]


def point_jacobian(r: MatchResult, d: np.ndarray) -> np.ndarray:
    """∂(A d + t)/∂(parameters) (2×U): the keypoint's image in patch 2 as a function of the
    estimated parameters (column-wise affine order a11, a21, a12, a22, tx, ty)."""
    J = np.zeros((2, len(r.names)))
    if r.parameter_set == "affine":
        J[:, :6] = [[d[0], 0, d[1], 0, 1, 0], [0, d[0], 0, d[1], 0, 1]]
    else:
        J[:, :2] = np.eye(2)
        if r.parameter_set == "shift_scale":
            J[:, 2] = r.A @ d / r.values[2]
    return J


def cut_keypoint(req: MatchPointsRequest, g1: np.ndarray, g2: np.ndarray, k: int,
                 kp: Keypoint) -> dict[str, Any]:
    """The patches of keypoint ``k`` and the approximation of their match."""
    size = kp.patch_size or req.patch_size
    size2 = size + (2 * req.search_margin if req.mode == "asymmetric" else 0)
    xi, yi = int(np.floor(kp.x + 0.5)), int(np.floor(kp.y + 0.5))
    d = np.array([kp.x - xi, kp.y - yi])                # keypoint in patch-1 coordinates
    A0, t_img = np.eye(2), np.zeros(2)
    if kp.shift is not None:
        if len(kp.shift) != 2:
            raise InvalidInput("shift must be [dx, dy]", path=("keypoints", k, "shift"))
        t_img = np.asarray(kp.shift, float)
    elif kp.affine is not None:
        M = np.asarray(kp.affine, float)
        if M.shape != (2, 3):
            raise InvalidInput("affine must be 2×3 [[a11, a12, dx], [a21, a22, dy]]",
                               path=("keypoints", k, "affine"))
        A0, t_img = M[:, :2], M[:, 2]
    centre2 = np.array([kp.x, kp.y]) + t_img - A0 @ d   # image of the patch-1 centre
    cx2, cy2 = (int(np.floor(v + 0.5)) for v in centre2)
    return {"p1": _cut(g1, xi, yi, size, "image 1", k), "p2": _cut(g2, cx2, cy2, size2,
                                                                  "image 2", k),
            "A0": A0, "t0": centre2 - [cx2, cy2], "d": d, "c1": [xi, yi], "c2": [cx2, cy2]}


def keypoint_entry(req: MatchPointsRequest, k: int, kp: Keypoint, cut: dict[str, Any],
                   r: MatchResult) -> dict[str, Any]:
    """The answer of keypoint ``k`` from its match ``r``: its image in image 2 (x2, y2) with
    covariance, the verdict and (unless compact) the whole LSM answer."""
    d = cut["d"]
    J = point_jacobian(r, d)
    x2 = np.array(cut["c2"]) + r.A @ d + r.t
    cov = J @ r.covariance_theoretical @ J.T
    entry = {"index": k, "x": kp.x, "y": kp.y, "x2": float(x2[0]), "y2": float(x2[1]),
             "std": np.sqrt(np.diag(cov)).tolist(), "verdict": r.verdict}
    if not req.compact:
        entry.update(covariance={"theoretical": cov.tolist(),
                                 "empirical": (r.variance_factor * cov).tolist()},
                     patch1_centre=cut["c1"], patch2_centre=cut["c2"],
                     match=lsm_document(r, cut["p1"].shape, cut["p2"].shape))
    return entry


def _error(k: int, kp: Keypoint, exc: EngineError) -> dict[str, Any]:
    error = {"code": exc.code, "detail": exc.detail, "path": ".".join(str(p) for p in exc.path)}
    if "failed_check" in exc.extra:
        error["failed_check"] = exc.extra["failed_check"]
    return {"index": k, "x": kp.x, "y": kp.y, "error": error}


def _image(value: Any, path: tuple) -> np.ndarray:
    g = patch_array(value, path)
    if g.ndim != 2 or min(g.shape) < MIN_SIZE:
        raise InvalidInput(f"an image is a 2-D array of at least {MIN_SIZE}×{MIN_SIZE} grey "
                           "values (rows of numbers) or a PNG", path=path)
    return g


def solve_points(req: MatchPointsRequest) -> dict[str, Any]:
    """All keypoints: cut, matched together (``engine.matching.lsm_batch.match_many``: the
    answers of ``match`` one by one, vectorised over the keypoints), answered."""
    g1 = _image(req.image1, ("image1",))
    g2 = _image(req.image2, ("image2",))
    points: list[dict[str, Any] | None] = [None] * len(req.keypoints)
    cuts: dict[int, dict[str, Any]] = {}
    for k, kp in enumerate(req.keypoints):
        try:
            cuts[k] = cut_keypoint(req, g1, g2, k, kp)
        except EngineError as exc:
            points[k] = _error(k, kp, exc)
    order = list(cuts)
    with gc_paused():     # thousands of small answers: no collector passes over them
        results = match_many(
            [cuts[k]["p1"] for k in order], [cuts[k]["p2"] for k in order],
            [cuts[k]["A0"] for k in order], [cuts[k]["t0"] for k in order], mode=req.mode,
            parameters=req.model, radiometric=req.radiometric,
            sigma_n=sigma_pair(req.sigma_n), interpolation=req.interpolation,
            coarse_to_fine=req.coarse_to_fine, search_start=req.ncc_start,
            ambiguity=req.ambiguity)
    verdicts: dict[str, int] = {}
    for k, r in zip(order, results, strict=True):
        kp = req.keypoints[k]
        if isinstance(r, EngineError):
            points[k] = _error(k, kp, r)
            continue
        try:
            points[k] = entry = keypoint_entry(req, k, kp, cuts[k], r)
        except EngineError as exc:
            points[k] = _error(k, kp, exc)
            continue
        verdicts[entry["verdict"]] = verdicts.get(entry["verdict"], 0) + 1
    n_ok = sum("error" not in p for p in points)
    return {"points": points, "n_matched": n_ok, "n_failed": len(points) - n_ok,
            "verdicts": verdicts, "convention": CONVENTION}


def _example() -> dict[str, Any]:
    """Two 64×64 views of a smooth texture, the second shifted by (1.3, −0.6) px."""
    rng = np.random.default_rng(21)
    f = rng.uniform(0.03, 0.08, (20, 2)) * rng.choice([-1, 1], (20, 2))
    ph = rng.uniform(0, 2 * np.pi, 20)
    yy, xx = np.mgrid[0:64, 0:64].astype(float)

    def render(dx: float, dy: float) -> list:
        g = 128 + 9 * np.cos(2 * np.pi * ((xx[..., None] - dx) * f[:, 0]
                                          + (yy[..., None] - dy) * f[:, 1]) + ph).sum(-1)
        return np.round(g + rng.normal(0, 1.0, g.shape)).tolist()
    return {"image1": render(0, 0), "image2": render(1.3, -0.6),
            "keypoints": [{"x": 20, "y": 20}, {"x": 40.5, "y": 30.25, "patch_size": 15},
                          {"x": 2, "y": 2}],
            "model": "shift", "sigma_n": 1.0, "compact": True}


EXAMPLE = _example()


@router.post("/points", response_model=MatchPointsResponse, responses=ESTIMATION_ERRORS,
             summary="Least squares matching of a keypoint list of an image pair")
async def points_endpoint(
    req: Annotated[MatchPointsRequest, Body(openapi_examples={
        "three_keypoints": {"summary": "Three keypoints (the last too close to the border)",
                            "value": EXAMPLE}})],
    settings: Annotated[Settings, Depends(get_settings)],
) -> ORJSONResponse:
    """Each keypoint (x, y in image-1 pixels, OpenCV convention: origin at the centre of the
    top-left pixel, x right, y down) is matched by least squares matching of the patch around
    it with the patch of image 2 around its approximate image — the same computation, and
    the same answer, as `/v1/match/lsm` on those two patches. Per keypoint: its image (x2,
    y2) with covariance and std, the verdict and (unless `compact`) the whole LSM answer; or
    its own `error` — a keypoint whose patch leaves the image, or whose match fails, does not
    fail the request."""
    return await estimate(lambda: solve_points(req), settings)

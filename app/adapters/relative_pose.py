"""``/v1/fit/relative-pose`` requests as an engine ``Problem`` (one group per
correspondence); LSM answers converted to correspondences (``engine.matching.pipeline``)."""

from __future__ import annotations

from engine.errors import InvalidInput
from engine.matching.pipeline import pose_correspondence
from engine.models.relative_pose import RelativePoseProblem, correspondence_covariance
from engine.propagation.common import finite_array
from schemas.relative_pose import RelativePoseRequest

from .. import convert


def observed_correspondences(req: RelativePoseRequest) -> tuple[list, list, list, list, list[int]]:
    """point1, point2, affinity and 8×8 blocks (None: from the covariance fields) per
    correspondence, LSM answers converted (engine.matching.pipeline), and which were LSM."""
    p1, p2, aff, blocks, from_lsm = [], [], [], [], []
    for i, c in enumerate(req.correspondences):
        if c.lsm is None:
            at = ("correspondences", i)
            p1.append(finite_array(c.point1, (*at, "point1"), "point1 [x, y]", (2,)))
            p2.append(finite_array(c.point2, (*at, "point2"), "point2 [x, y]", (2,)))
            aff.append(finite_array(c.affinity, (*at, "affinity"), "the affinity (2×2, rows)",
                                    (2, 2)))
            blocks.append(c.covariance)
            continue
        if req.K1 is None:
            raise InvalidInput("lsm correspondences are in pixels: give K1 (and K2 if the "
                               "cameras differ)", path=("K1",))
        x1, x2, A, S = pose_correspondence(
            c.lsm.parameter_names, c.lsm.values, getattr(c.lsm.covariance, req.lsm_covariance),
            c.patch1_centre, c.patch2_centre, ("correspondences", i, "lsm"))
        p1.append(x1)
        p2.append(x2)
        aff.append(A)
        blocks.append(S)
        from_lsm.append(i)
    return p1, p2, aff, blocks, from_lsm


def relative_pose_problem(req: RelativePoseRequest) -> tuple[RelativePoseProblem, list[int]]:
    """A relative-pose request as an engine problem, and the correspondences that came from
    LSM answers."""
    cs = req.correspondences
    sigma = req.std_model
    p1, p2, aff, blocks, from_lsm = observed_correspondences(req)
    cov = correspondence_covariance(
        len(cs), blocks=blocks, point1=[c.point1_covariance for c in cs],
        point2=[c.point2_covariance for c in cs],
        affinity=[c.affinity_covariance for c in cs],
        sigma_point=None if sigma is None else sigma.sigma_point,
        sigma_affinity=None if sigma is None else sigma.sigma_affinity)
    start = None if req.start is None else (req.start.rotation_vector, req.start.baseline)
    K2 = req.K2 if req.K2 is not None else req.K1
    return RelativePoseProblem(p1, p2, aff, cov, K1=req.K1, K2=K2, model=req.model,
                               start=start, options=convert.options(req.options),
                               parameters_of_interest=req.parameters_of_interest,
                               max_iterations=req.max_iterations), from_lsm

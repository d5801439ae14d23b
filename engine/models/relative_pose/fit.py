"""``fit_relative_pose``: the Gauss–Helmert estimate of the general or the rotation-only
model, chosen by the zero-baseline test (Förstner ch. 37), with the parameter names and
representations it reports."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats
from scipy.spatial.transform import Rotation

from ...covariance import ObservationCovariance
from ...errors import (
    DegenerateConfiguration,
    EngineError,
    InvalidInput,
)
from ...gauss_helmert import fit_gauss_helmert_blocks
from ...geometry import ModelGeometry
from ...groups import Groups
from ...manifolds import ParameterSpace, Rotation3
from ...propagation.common import finite_array
from ...result import EstimationResult, TestOptions
from ..base import GeometryBlock, present
from .affine_epipolar import _general_block, _general_space, _pose
from .cheirality import depths
from .correspondences import Correspondences, correspondences
from .geometry import _general_geometry, _rotation_geometry
from .rotation_only import _rotation_block
from .start import _weights, general_start, linear_constraint_matrix, rotation_start


@dataclass(frozen=True)
class RelativePoseGeometry(ModelGeometry):
    """A relative pose's estimate: the representations of the model that answered
    (``accepted_model``: ``general``: ``pose``, ``baseline``, ``baseline_tangent``, the rotation
    as ``rotation_vector``, ``rotation_matrix``, ``quaternion``, ``essential_matrix``,
    ``translation``; ``rotation_only``: the rotation and its ``homography``), whether the
    baseline is determinable (``baseline_status``), the zero-baseline test, the singular values
    of the linear constraints, the start (general model) and the order of the observations of
    a correspondence."""

    model = "relative_pose"
    block_names = ("pose", "baseline", "baseline_tangent", "rotation_vector", "rotation_matrix",
                   "quaternion", "essential_matrix", "translation", "homography")
    accepted_model: str
    baseline_status: dict
    zero_baseline_test: dict | None
    linear_constraints: dict
    observation_order: tuple[str, ...]
    start: dict | None = None

GENERAL_NAMES = ("rx", "ry", "rz", "bx", "by", "bz")
ROTATION_NAMES = ("rx", "ry", "rz")
MODELS = ("auto", "general", "rotation_only")
OBSERVATION_ORDER = ("x1", "y1", "x2", "y2", "a11", "a21", "a12", "a22")
GENERAL_REPRESENTATION = (
    "relative pose X₂ = R (X − b) (camera 1 = [I | 0], E = S(b) Rᵀ): rotation vector "
    "(rx, ry, rz) of R (radians) and the unit baseline direction (bx, by, bz) in the camera-1 "
    "frame; the covariance of the rotation part is that of the left-multiplied small rotation "
    "δr, R̂ = exp(S(δr)) R (not that of the rotation vector); the 3×3 covariance of b is "
    "singular along b (2 degrees of freedom, see geometry.pose for the 5×5 tangent covariance)")
ROTATION_REPRESENTATION = (
    "rotation-only relative pose X₂ = R X (zero baseline): rotation vector (rx, ry, rz) of R "
    "(radians); its covariance is that of the left-multiplied small rotation δr, "
    "R̂ = exp(S(δr)) R")


def _normalised_blocks(C: Correspondences, cov: ObservationCovariance) -> np.ndarray:
    S = cov.group_blocks(Groups.uniform(C.n, 8))[8]
    return C.T @ S @ C.T.T


def _zero_baseline_test(omega: float, n: int, alpha: float) -> dict:
    dof = 6 * n - 3
    crit = float(stats.chi2.isf(alpha, dof))
    return {"hypothesis": "zero baseline: the correspondences are explained by the rotation "
                          "alone (x̃₂ ≅ R x̃₁, A = local affinity of the homography H = R)",
            "statistic": float(omega), "distribution": f"chi2({dof})", "degrees_of_freedom": dof,
            "critical_value": crit, "p_value": float(stats.chi2.sf(omega, dof)),
            "alpha": alpha, "accepted": bool(omega <= crit),
            "description": "Ω₀ = weighted sum of squared residuals of the rotation-only model "
                           "(6 constraints per correspondence, 3 parameters), one-sided "
                           "against the 1 − alpha quantile of χ²(6I − 3); assumes the stated "
                           "covariances (σ0 = 1)"}


def fit_relative_pose(points1, points2, affinities, covariance: ObservationCovariance, *,
                      K1=None, K2=None, model: str = "auto",
                      start: tuple[Sequence[float], Sequence[float]] | None = None,
                      options: TestOptions | None = None,
                      parameters_of_interest: Sequence[str | int] | None = None,
                      max_iterations: int = 100, tolerance: float = 1e-8) -> EstimationResult:
    """Relative pose (R, b) from I ≥ 2 affine correspondences, each one group of 8 observations
    [x₁, y₁, x₂, y₂, a₁₁, a₂₁, a₁₂, a₂₂] with ``covariance`` (I·8 values, point-major,
    diagonal or 8×8 blocks) in the units given (pixels when K1/K2 are given, else normalised).
    ``model``: ``auto`` (the rotation-only model when the zero-baseline test accepts it, else
    the general one), ``general`` or ``rotation_only``. ``start``: (rotation vector, baseline)
    for the general model (default: ``general_start``). Gauss–Helmert estimate with the full
    self-diagnosis (one 3-dim (general) or 6-dim (rotation-only) constraint group per
    correspondence); ``geometry`` (``RelativePoseGeometry``) carries the representations, the
    zero-baseline test and the start."""
    if model not in MODELS:
        raise InvalidInput(f"model must be one of {', '.join(MODELS)}, got {model!r}",
                           path=("model",))
    C = correspondences(points1, points2, affinities, K1, K2)
    if covariance.n_obs != 8 * C.n:
        raise InvalidInput(f"the covariance is for {covariance.n_obs} values, the "
                           f"correspondences have {8 * C.n}", path=("covariance",))
    opts = options or TestOptions()
    Yn = C.normalised(C.Y)
    Sn = _normalised_blocks(C, covariance)
    sv = np.linalg.svd(linear_constraint_matrix(Yn), compute_uv=False)
    seed_indicator = {"singular_values": sv / sv[0],
                      "description": "singular values (relative to the largest) of the 3I×9 "
                                     "linear constraint matrix of E (29.65): a pure rotation "
                                     "leaves three ≈ 0 (every E = S(b)Rᵀ fits, Förstner "
                                     "(37.17)), a general pose one; informative for I ≥ 3"}

    R_rot = rotation_start(Yn, _weights(covariance, C.n))
    rot_result = None
    rot_error = None
    rot_interest = None
    if parameters_of_interest is not None:
        rot_interest = [p for p in parameters_of_interest
                        if p in ROTATION_NAMES or (isinstance(p, int) and 0 <= p < 3)] or None
    if model != "general":
        try:
            rot_result = fit_gauss_helmert_blocks(
                [_rotation_block(C, covariance)], R_rot.ravel(),
                space=ParameterSpace([Rotation3()]), parameter_names=list(ROTATION_NAMES),
                parameters_of_interest=rot_interest, options=options,
                max_iterations=max_iterations, tolerance=tolerance)
        except EngineError as exc:
            if model == "rotation_only":
                raise
            rot_error = exc
    test = None
    if rot_result is not None:
        test = _zero_baseline_test(rot_result.variance_factor.omega, C.n,
                                   opts.alpha_variance_factor)
    elif rot_error is not None:
        test = {"accepted": False, "statistic": None,
                "description": f"the rotation-only model could not be fitted: "
                               f"{rot_error.detail}"}
    use_rotation = model == "rotation_only" or (model == "auto" and test["accepted"])
    if use_rotation:
        result = rot_result
        R = result.extras["ambient_parameters"].reshape(3, 3)
        geo = _rotation_geometry(R, 3)
        geo.append(GeometryBlock(
            "homography", [("matrix", 9)], R.ravel(), geo[1].jacobian,
            "the homography x̃₂ ≅ H x̃₁ of a pure rotation, H = R (normalised coordinates)"))
        blocks = present(geo, result)
        representation, accepted, pose_start = ROTATION_REPRESENTATION, "rotation_only", None
        baseline = {
            "determinable": False,
            "reason": ("the zero-baseline hypothesis is accepted: the correspondences are "
                       "explained by the rotation alone, the baseline direction is not "
                       "determinable" if model == "auto" else
                       "the rotation-only model was requested")}
    else:
        if start is not None:
            r0 = finite_array(start[0], ("start", "rotation_vector"), "start rotation vector", (3,))
            b0 = finite_array(start[1], ("start", "baseline"), "start baseline", (3,))
            if not np.linalg.norm(b0) > 0:
                raise InvalidInput("the start baseline is the zero vector",
                                   path=("start", "baseline"))
            init = {"R": Rotation.from_rotvec(r0).as_matrix(), "b": b0 / np.linalg.norm(b0),
                    "method": "given"}
        else:
            init = general_start(Yn, Sn, R_rot if rot_result is None else
                                 rot_result.extras["ambient_parameters"].reshape(3, 3))
            init["method"] = "multi-start: smallest first-order chi2, cheirality"
        result = fit_gauss_helmert_blocks(
            [_general_block(C, covariance)], np.r_[init["R"].ravel(), init["b"]],
            space=_general_space(), parameter_names=list(GENERAL_NAMES),
            parameters_of_interest=parameters_of_interest, options=options,
            max_iterations=max_iterations, tolerance=tolerance)
        x = result.extras["ambient_parameters"]
        R, b, _ = _pose(x)
        lam = depths(R, b, Yn)
        front = np.all(lam > 0, axis=1)
        if np.all(np.isnan(lam)):
            raise DegenerateConfiguration(
                "the rays of every correspondence are parallel for the estimated pose: a pure "
                "rotation (zero baseline), whose baseline direction is not determinable; use "
                "model 'auto' or 'rotation_only'", path=("correspondences",))
        if not front.any():
            raise DegenerateConfiguration(
                "no correspondence lies in front of both cameras for the estimated pose",
                path=("correspondences",))
        blocks = present(_general_geometry(x, C), result)
        representation, accepted = GENERAL_REPRESENTATION, "general"
        pose_start = {"rotation_vector": Rotation.from_matrix(init["R"]).as_rotvec(),
                      **{k: v for k, v in init.items() if k != "R"}}
        for a in pose_start.get("alternatives", []):
            a.pop("R")
        baseline = {"determinable": True, "in_front": int(front.sum()),
                    "ambiguous": bool(init.get("alternatives")),
                    "behind": [int(i) for i in np.flatnonzero(~front)]}
    result.geometry = RelativePoseGeometry(
        blocks=blocks, parameter_representation=representation, accepted_model=accepted,
        baseline_status=baseline, zero_baseline_test=test, linear_constraints=seed_indicator,
        observation_order=tuple(OBSERVATION_ORDER), start=pose_start)
    return result

"""Spatial transformations from point pairs — absolute orientation (Horn 6.6, corrected; Förstner
ch. 18.6.1): rigid t = R s + τ, similarity t = λ R s + τ, affine t = A s + τ.

Each pair is one group with the three constraints T(x; s_i) − t_i = 0 (``transforms_common``);
with the source fixed this is Förstner (18.121) E(t_i) = M s_i. The rotation lives on SO(3)
(``Rotation3``): it is updated by a left-multiplied small rotation R ← exp(S(δr)) R, and the
translation additively — the partially exponential representation ζ = (ρ, τ) of Förstner (18.4),
(18.142)–(18.143). The covariance of the rotation is that of δr in R̂ = exp(S(δr)) R̃ (left,
in the target frame, radians), the parameters report the rotation vector of R̂ beside it.

Start: weighted Kabsch / Umeyama (SVD of the cross-covariance with the determinant
correction; LS-optimal, any n ≥ 3 non-collinear points) instead of Horn's 1972 four-point
method, whose printed orthogonalisation R − ½(RᵀR − I) lacks the factor R
(corrected: R − ½R(RᵀR − I)) and whose three-point claim fails without a cross
product; a reflection needed to fit is reported, not returned (``procrustes``). Affine: lin

The package: ``models`` (the transformations), ``planes`` (Hessian planes as observations),
``plane_constraints``, ``plane_start`` (direct solutions), ``plane_pairs`` (``fit_transform3d``),
``plane_problem`` (``PlanePairsProblem``); SO(3) Jacobians in ``engine.models.rotation3d``."""

from __future__ import annotations

from ..rotation3d import left_jacobian, quaternion_jacobian
from .models import MODELS, Affine3D, Rigid3D, Similarity3D, model_for, rotation_blocks
from .plane_constraints import (
    AFFINE_PLANE_REPRESENTATION,
    PLANE_REPRESENTATION,
    AffinePlaneConstraints,
    PlaneConstraints,
)
from .plane_pairs import fit_plane_pairs, fit_transform3d, plane_pair_block, plane_pair_inputs
from .plane_problem import PlanePairsProblem
from .plane_start import affine_plane_start, plane_start
from .planes import as_planes, plane_covariance_blocks

__all__ = [
    "AFFINE_PLANE_REPRESENTATION", "MODELS", "PLANE_REPRESENTATION", "Affine3D",
    "AffinePlaneConstraints", "PlaneConstraints", "PlanePairsProblem", "Rigid3D", "Similarity3D",
    "affine_plane_start", "as_planes", "fit_plane_pairs", "fit_transform3d", "left_jacobian",
    "model_for", "plane_covariance_blocks", "plane_pair_block", "plane_pair_inputs",
    "plane_start", "quaternion_jacobian", "rotation_blocks",
]

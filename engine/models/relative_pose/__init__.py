"""Relative pose of two calibrated views from affine correspondences (Förstner ch. 29, with its
Jacobians corrected), with zero-baseline detection (Förstner ch. 37).

Conventions. Camera 1 is [I | 0]; a point X (camera-1 frame) is X₂ = R (X − b) in camera 2,
so b is the direction of the second projection centre in the camera-1 frame (|b| = 1: the
scale is not observable) and E = S(b) Rᵀ (29.8)–(29.10) with x̃₁ᵀ E x̃₂ = 0 for homogeneous
normalised image points x̃ = [x, y, 1] (x = X₁/X₃, y = X₂/X₃; the camera looks along +z).
OpenCV's convention X₂ = R X + t has the same R and t = −R b.

An affine correspondence i is one observation group of 8 values
y_i = [x₁, y₁, x₂, y₂, a₁₁, a₂₁, a₁₂, a₂₂]: the point in image 1, in image 2, and the local
affinity A (column-wise vectorised, Förstner's convention (29.19)) that maps image-1 neighbourhoods
to image 2, dx₂ = A dx₁ (29.14). Pixel coordinates with calibration matrices K₁, K₂ (last row
[0, 0, 1] after scaling) are mapped linearly to normalised ones inside the constraints, so
residuals and fitted values stay in the units given.

General model: the three constraints per correspondence (Eichhardt–Chetverikov; Förstner
(29.60)–(29.62)) c = Xᵀ E x̃₂ + Zᵀ Eᵀ x̃₁ = 0 with X = [[I₂, x₁], [0ᵀ, 1]],
Z = [[A, x₂], [0ᵀ, 1]]: rows 1–2 (E x̃₂)₁:₂ + Aᵀ (Eᵀ x̃₁)₁:₂, row 3 twice the epipolar
constraint. Parameters on manifolds: R ← exp(S(δr)) R (left small rotation, (29.102)) and
b ← N(b + J_b δb), J_b = null(bᵀ) (29.103)–(29.105). Redundancy 3I − 5.

Rotation-only model (b = 0, Förstner ch. 37.4: the ML model with the baseline removed, not the
E-based N_pp whose value depends on the arbitrary b): x̃₂ ≅ R x̃₁ and A = the local affinity
of the homography H = R at x₁ (29.220), six constraints per correspondence, redundancy 6I − 3.

Zero-baseline test: H0 "b = 0" is the rotation-only model; its weighted sum of squared
residuals Ω₀ ~ χ²(6I − 3) under H0 (8 values per correspondence minus the 2 of its ray,
minus the 3 of R). Ω₀ above the 1 − α quantile rejects H0. The Förstner's own indicator, the
singular values of the linear constraint matrix (three ≈ 0 for a pure rotation, (37.13)–
(37.17) carried over to affine constraints), is reported beside it.

The package: ``correspondences`` (observations and covariances), ``affine_epipolar`` (the
general model), ``rotation_only``, ``start`` (start values), ``cheirality``, ``geometry``, ``fit``
(``fit_relative_pose``) and ``problem`` (``RelativePoseProblem``)."""

from __future__ import annotations

from .affine_epipolar import affine_constraints, affine_jacobian_pose, affine_jacobian_y
from .cheirality import depths
from .correspondences import Correspondences, correspondence_covariance, correspondences
from .fit import (
    GENERAL_NAMES,
    GENERAL_REPRESENTATION,
    MODELS,
    OBSERVATION_ORDER,
    ROTATION_NAMES,
    ROTATION_REPRESENTATION,
    fit_relative_pose,
)
from .problem import RelativePoseProblem
from .rotation_only import rotation_constraints, rotation_jacobian_r, rotation_jacobian_y
from .start import general_start, linear_constraint_matrix, rotation_start

__all__ = [
    "GENERAL_NAMES", "GENERAL_REPRESENTATION", "MODELS", "OBSERVATION_ORDER", "ROTATION_NAMES",
    "ROTATION_REPRESENTATION", "Correspondences", "RelativePoseProblem", "affine_constraints",
    "affine_jacobian_pose", "affine_jacobian_y", "correspondence_covariance", "correspondences",
    "depths", "fit_relative_pose", "general_start", "linear_constraint_matrix",
    "rotation_constraints", "rotation_jacobian_r", "rotation_jacobian_y", "rotation_start",
]

"""Least squares matching results as inputs of the triplet check and of the relative pose: the
one place where LSM's parameters are mapped onto the downstream orders.

An LSM result (``engine.matching.lsm.match``, ``POST /v1/match/lsm``) has the parameter names
``tx, ty`` (shift), ``tx, ty, scale`` or ``a11, a21, a12, a22, tx, ty`` (affine, column-wise),
optionally followed by ``contrast, brightness``, and the covariance in that order. T(x) = A x + t
maps patch-1 coordinates into patch 2 (x = col − (W−1)/2, y = row − (H−1)/2: origin at the patch
centre, y down) and g₂(T x) = contrast·g₁(x) + brightness.

* Triplet (Förstner ch. 26, ``engine.matching.triplet``): θ = [a11, a21, a12, a22, p1, p2, s, t]
  with x_j = G x_i and g_j = s g_i + t for the pair i→j (``maps = first_to_second``) — LSM of
  patch 1 = image i, patch 2 = image j gives p = t, s = contrast, t = brightness: a selection,
  no sign or transpose.
* Relative pose (Förstner ch. 29, ``engine.models.relative_pose``): y = [x1, y1, x2, y2, a11, a21,
  a12, a22] with point1 = the patch-1 centre c₁ in image 1 and point2 = c₂ + t, c₂ the
  image position of the patch-2 centre (both exact: they are where the patches were cut),
  and dx₂ = A dx₁ in pixels. Σ_y = J Σ_θ Jᵀ with J the 8×U selection: x1, y1 have zero
  variance, x2, y2 carry Σ_tt, the affinity Σ_AA and the cross-covariance Σ_tA."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InvalidInput
from .lsm import GEOMETRIC, RADIOMETRIC

LSM_SETS = {tuple(g + r): (kind, bool(r)) for kind, g in GEOMETRIC.items()
            for r in ([], RADIOMETRIC)}
"""Parameter-name list of an LSM result → (parameter set, radiometric)."""
TRIPLET_FROM_LSM = {"shift": ("tx", "ty"),
                    "affine": ("a11", "a21", "a12", "a22", "tx", "ty"),
                    "affine_radiometric": ("a11", "a21", "a12", "a22", "tx", "ty", "contrast",
                                           "brightness")}
"""Triplet model → the LSM parameters that are its θ, in the triplet's order (p1 = tx,
p2 = ty, s = contrast, t = brightness)."""
POSE_FROM_LSM = ("tx", "ty", "a11", "a21", "a12", "a22")
"""The LSM parameters behind [x2, y2, a11, a21, a12, a22] of a relative-pose correspondence."""


def lsm_estimate(names: Any, values: Any, covariance: Any, path: tuple
                 ) -> tuple[dict[str, int], np.ndarray, np.ndarray]:
    """Validate an LSM result: its names (one of LSM's parameter lists), values and covariance
    (U×U, symmetric, finite). Returns (index by name, values, covariance)."""
    key = tuple(names) if isinstance(names, (list, tuple)) else None
    if key not in LSM_SETS:
        raise InvalidInput("parameter_names is not one of LSM's parameter lists (e.g. "
                           "[a11, a21, a12, a22, tx, ty, contrast, brightness])",
                           path=(*path, "parameter_names"))
    u = len(key)
    try:
        v = np.asarray(values, dtype=float)
        C = np.asarray(covariance, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput("values and covariance must be numbers", path=path) from exc
    if v.shape != (u,) or not np.all(np.isfinite(v)):
        raise InvalidInput(f"values must be {u} finite numbers (one per parameter name)",
                           path=(*path, "values"))
    if C.shape != (u, u) or not np.all(np.isfinite(C)):
        raise InvalidInput(f"the covariance must be a finite {u}×{u} matrix",
                           path=(*path, "covariance"))
    if np.max(np.abs(C - C.T)) > 1e-9 * (np.max(np.abs(C)) + 1e-300):
        raise InvalidInput("the covariance is not symmetric", path=(*path, "covariance"))
    return {n: k for k, n in enumerate(key)}, v, 0.5 * (C + C.T)


def _select(index: dict[str, int], wanted: tuple[str, ...], u: int) -> np.ndarray:
    J = np.zeros((len(wanted), u))
    for row, name in enumerate(wanted):
        J[row, index[name]] = 1.0
    return J


def triplet_parameters(names: Any, values: Any, covariance: Any, model: str, path: tuple
                       ) -> tuple[np.ndarray, np.ndarray]:
    """θ and Σ_θθ of an LSM result in the order of the triplet ``model`` (Förstner (26.2)/(26.3)):
    ``shift`` [p1, p2] = [tx, ty]; ``affine`` [a11, a21, a12, a22, p1, p2]; ``affine_radiometric``
    also [s, t] = [contrast, brightness]. The model's parameters must all have been estimated:
    ``affine`` needs LSM's ``affine`` set (``shift``/``shift_scale`` hold the shape of A fixed),
    ``affine_radiometric`` also ``radiometric: true``; ``shift`` needs LSM's ``shift`` set (the
    shift model assumes A = I: an estimated affinity would be ignored, measured: mean closure
    χ² 3.7 instead of 2 for A ≈ 1.1 I)."""
    index, v, C = lsm_estimate(names, values, covariance, path)
    if model not in TRIPLET_FROM_LSM:
        raise InvalidInput(f"model must be one of {', '.join(TRIPLET_FROM_LSM)}",
                           path=("model",))
    if model == "shift" and "a11" in index:
        raise InvalidInput("the triplet model shift composes translations only (A = I) and "
                           "would ignore the affinity this LSM result estimated: use model "
                           "affine (or LSM with parameters: shift and A₀ = I)",
                           path=(*path, "parameter_names"))
    missing = [n for n in TRIPLET_FROM_LSM[model] if n not in index]
    if missing:
        need = ("LSM with parameters: affine and radiometric: true"
                if model == "affine_radiometric" else "LSM with parameters: affine")
        raise InvalidInput(f"the triplet model {model} needs {', '.join(missing)}, which this "
                           f"LSM result did not estimate (it has {', '.join(index)}): use {need}"
                           f", or a smaller triplet model", path=(*path, "parameter_names"))
    J = _select(index, TRIPLET_FROM_LSM[model], len(v))
    return J @ v, J @ C @ J.T


def pose_correspondence(names: Any, values: Any, covariance: Any, centre1: Any, centre2: Any,
                        path: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """point1, point2, A (2×2) and the 8×8 covariance of [x1, y1, x2, y2, a11, a21, a12, a22]
    (Förstner (29.19) order) of an affine LSM result between patches centred at ``centre1`` (image
    1) and ``centre2`` (image 2), pixels [u, v] = (column, row): point1 = c₁, point2 = c₂ + t,
    A as estimated (pixels to pixels). c₁, c₂ are exact; Σ from LSM's covariance by the
    selection J (zero rows for x1, y1; Σ_tt, Σ_tA, Σ_AA)."""
    index, v, C = lsm_estimate(names, values, covariance, path)
    if "a11" not in index:
        raise InvalidInput("a relative-pose correspondence needs the affinity: use LSM with "
                           f"parameters: affine (this result has {', '.join(index)})",
                           path=(*path, "parameter_names"))
    c = []
    for value, name in ((centre1, "patch1_centre"), (centre2, "patch2_centre")):
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInput(f"{name} must be [u, v]", path=(*path[:-1], name)) from exc
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise InvalidInput(f"{name} must be two finite numbers [u, v]",
                               path=(*path[:-1], name))
        c.append(a)
    J = np.zeros((8, len(v)))
    J[2:] = _select(index, POSE_FROM_LSM, len(v))
    y = J @ v
    A = np.array([[y[4], y[6]], [y[5], y[7]]])
    return c[0], c[1] + y[2:4], A, J @ C @ J.T

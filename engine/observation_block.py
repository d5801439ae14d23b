"""One uniform block of Gauss–Helmert observation groups: observations, their covariance and
the constraints g(x, y_i) = 0 per group (Förstner's lecture notes, ch. 7.5, (7.15))."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .covariance import ObservationCovariance

Constraint = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class ConstraintKernel:
    """A compiled evaluation of a block with one constraint per group, supplied by a model:
    ``values(x, Y) -> (g (I,), A (I×U), B (I×d))`` — the constraint, ∂g/∂x (ambient
    parameters) and ∂g/∂y in one pass, the same numbers as the block's three callables (C-
    contiguous float64 x and Y). The Gauss–Helmert iteration and its linearity check then
    run their compiled per-group passes (``engine.gauss_helmert_kernels``); blocks without a
    kernel take the generic path, the reference. Optionally ``second(x, Y) -> (g_xx
    (I×1×U×U), g_xy (I×1×U×d), g_yy (I×1×d×d))``, the analytic second derivatives for the
    linearity check (used for parameters without a manifold: tangent = ambient; otherwise,
    and without ``second``, central differences of the Jacobians)."""

    values: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
    second: Callable[[np.ndarray, np.ndarray],
                     tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None


@dataclass
class ObservationBlock:
    """One uniform block of observation groups: ``observations`` (I×d, one row per group),
    ``covariance`` over its I·d values in point-major order (diagonal or d×d blocks per row;
    may be singular), and c constraints per row: ``constraint(x, Y) -> (I, c)``,
    ``jacobian_x(x, Y) -> (I, c, U)`` (ambient parameters), ``jacobian_y(x, Y) -> (I, c, d)``.
    ``path`` names the block's field in errors (row i is ``(*path, i)``); ``kernel``
    optionally the same constraint compiled (c = 1, ``ConstraintKernel``)."""

    constraint: Constraint
    jacobian_x: Constraint
    jacobian_y: Constraint
    observations: np.ndarray
    covariance: ObservationCovariance
    path: tuple = ("observed",)
    kernel: ConstraintKernel | None = None

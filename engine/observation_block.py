"""One uniform block of Gauss–Helmert observation groups: observations, their covariance and
the constraints g(x, y_i) = 0 per group (Förstner's lecture notes, ch. 7.5, (7.15))."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .covariance import ObservationCovariance

Constraint = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass
class ObservationBlock:
    """One uniform block of observation groups: ``observations`` (I×d, one row per group),
    ``covariance`` over its I·d values in point-major order (diagonal or d×d blocks per row;
    may be singular), and c constraints per row: ``constraint(x, Y) -> (I, c)``,
    ``jacobian_x(x, Y) -> (I, c, U)`` (ambient parameters), ``jacobian_y(x, Y) -> (I, c, d)``.
    ``path`` names the block's field in errors (row i is ``(*path, i)``)."""

    constraint: Constraint
    jacobian_x: Constraint
    jacobian_y: Constraint
    observations: np.ndarray
    covariance: ObservationCovariance
    path: tuple = ("observed",)

"""Typed geometry of an estimate: the derived quantities of each representation of a model
(a circle's centre and radius, a plane's normal and distance, …) with their theoretical and
empirical covariance, and one frozen dataclass per model that holds them (declared by the
model's module, e.g. ``engine.models.circle2d.Circle2dGeometry``).

The quantities follow by first-order propagation Σ_q = J Σ_x Jᵀ (Förstner's lecture notes,
ch. 2, (2.136)); the serialisation layer (``app.documents``) turns them into the response
classes of ``schemas.geometry``."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np


@dataclass(frozen=True)
class Quantity:
    """One derived quantity: value with its theoretical (σ0 = 1) and empirical (σ̂0) standard
    deviations (floats for a scalar, arrays for a vector)."""

    value: float | np.ndarray
    std: float | np.ndarray
    std_empirical: float | np.ndarray | None


@dataclass(frozen=True)
class Block:
    """One representation of the result (e.g. a circle's ``circle`` or ``segment``): its
    quantities in order, their joint covariance (components named in ``order``), what they
    mean, and model-specific additions (``extra``: tests, conditioning) beside them.
    ``block["center"]`` is a quantity (or an addition) by name."""

    quantities: Mapping[str, Quantity]
    order: tuple[str, ...]
    covariance: np.ndarray
    covariance_empirical: np.ndarray | None
    representation: str
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> Any:
        if name in self.quantities:
            return self.quantities[name]
        return self.extra[name]

    def __contains__(self, name: str) -> bool:
        return name in self.quantities or name in self.extra


@dataclass(frozen=True)
class PointsBlock:
    """Points mapped with their uncertainty (e.g. the transfer of points by a transformation):
    per point its coordinates, standard deviations and covariance block."""

    points: np.ndarray
    std: np.ndarray
    std_empirical: np.ndarray | None
    covariance: np.ndarray                  # (n, d, d)
    covariance_empirical: np.ndarray | None
    order: tuple[str, ...]
    representation: str


@dataclass(frozen=True)
class ModelGeometry:
    """The geometry of one model's estimate: its representations (``blocks``, by name, in
    order) and what the estimated parameters are (``parameter_representation``), plus the
    model's own typed members declared by the subclass. ``model`` is the
    model's name (the discriminator of ``schemas.geometry``); ``block_names`` the
    representations it may hold (checked on construction)."""

    model: ClassVar[str] = ""
    block_names: ClassVar[tuple[str, ...]] = ()
    blocks: Mapping[str, Block | PointsBlock]
    parameter_representation: str

    def __post_init__(self) -> None:
        unknown = [n for n in self.blocks if n not in self.block_names]
        if unknown:
            raise ValueError(f"{type(self).__name__}: unknown geometry blocks {unknown}")

    def __getitem__(self, name: str) -> Block | PointsBlock:
        return self.blocks[name]

    def __contains__(self, name: str) -> bool:
        return name in self.blocks


@dataclass(frozen=True)
class ExpressionGeometry(ModelGeometry):
    """An explicit formula fit l + v = f(x): the formula (``formula``)."""

    model = "expression"
    formula: str


@dataclass(frozen=True)
class ImplicitExpressionGeometry(ModelGeometry):
    """An implicit formula fit g(x, y) = 0: the constraints, the observed variables and the
    ambient parameter vector of the estimate."""

    model = "implicit"
    constraint: tuple[str, ...]
    observed: tuple[str, ...]
    ambient_parameters: np.ndarray

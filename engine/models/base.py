"""What the catalog models share: the implicit point model g(x, p_i) = 0 (one group of
constraints per observed point, Gauss–Helmert), its fitting with full self-diagnosis, and the
presentation of derived quantities with both covariances."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..covariance import ObservationCovariance, covariance_or_sigma
from ..errors import InvalidInput, NotEnoughObservations
from ..gauss_helmert import fit_gauss_helmert
from ..geometry import Block, ModelGeometry, Quantity
from ..manifolds import ParameterSpace
from ..observation_block import ConstraintKernel
from ..priors import ParameterPrior
from ..result import EstimationResult, TestOptions


@dataclass
class GeometryBlock:
    """Derived quantities q(x) of one representation, with ∂q/∂x (x in report coordinates).

    ``parts`` names consecutive pieces of ``values`` with their sizes, e.g.
    [("center", 2), ("radius", 1)]; ``representation`` says what they mean and in which order."""

    name: str
    parts: list[tuple[str, int]]
    values: np.ndarray
    jacobian: np.ndarray
    representation: str
    extra: dict = field(default_factory=dict)


def present(blocks: Sequence[GeometryBlock], result: EstimationResult) -> dict[str, Block]:
    """Each block's quantities with theoretical and empirical standard deviations and
    covariance (first-order propagation Σ_q = J Σ_x Jᵀ), by block name."""
    out: dict[str, Block] = {}
    for b in blocks:
        J = np.atleast_2d(b.jacobian)
        C = J @ result.covariance_theoretical @ J.T
        C = 0.5 * (C + C.T)
        Ce = None if result.covariance_empirical is None else C * result.variance_factor.estimate
        std = np.sqrt(np.maximum(C.diagonal(), 0.0))
        std_e = None if Ce is None else np.sqrt(np.maximum(Ce.diagonal(), 0.0))
        quantities = {}
        k = 0
        order: list[str] = []
        for name, size in b.parts:
            sl = slice(k, k + size)
            scalar = size == 1
            quantities[name] = Quantity(
                value=float(b.values[k]) if scalar else b.values[sl],
                std=float(std[k]) if scalar else std[sl],
                std_empirical=None if std_e is None else (float(std_e[k]) if scalar
                                                          else std_e[sl]))
            order += [name] if scalar else [f"{name}[{j}]" for j in range(size)]
            k += size
        out[b.name] = Block(quantities, tuple(order), C, Ce, b.representation, dict(b.extra))
    return out


@dataclass(frozen=True)
class PointModelGeometry(ModelGeometry):
    """The geometry of a point model's estimate: its blocks and the start (``start``, the
    direct solution or the given start, in report coordinates)."""

    start: np.ndarray


class PointModel:
    """An implicit model g(x, p_i) = 0 for every observed point p_i ∈ R^d.

    Subclasses set ``parameter_names`` (report coordinates), ``point_dim``, ``min_points`` and
    implement ``constraint``, ``jacobian_x`` (w.r.t. the ambient parameter vector),
    ``jacobian_y``, ``initial`` (direct solution, raising ``DegenerateConfiguration``) and
    ``geometry``; optionally ``kernel`` (the same constraint compiled); ``geometry_type`` is
    the model's ``PointModelGeometry`` that holds the blocks of ``geometry`` on the result."""

    name = "model"
    geometry_type: type[PointModelGeometry]
    representation = ""        # what the parameters are, in their order
    point_dim = 2
    min_points = 1
    parameter_names: tuple[str, ...] = ()

    def space(self) -> ParameterSpace | None:
        return None

    def kernel(self) -> ConstraintKernel | None:
        """The constraint compiled (one constraint per point, ``ConstraintKernel``), or None:
        the fit then takes the generic Gauss–Helmert path."""
        return None

    def ambient(self, report: np.ndarray) -> np.ndarray:
        """The ambient parameter vector of parameters given in report coordinates (the same
        vector unless the model's space reports something else, e.g. a plane's offset)."""
        return np.asarray(report, dtype=float)

    def initial(self, points: np.ndarray, weights: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def constraint(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def jacobian_x(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def jacobian_y(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def geometry(self, x: np.ndarray, result: EstimationResult) -> list[GeometryBlock]:
        return []


def as_points(points, dim: int, path: tuple = ("points",)) -> np.ndarray:
    try:
        P = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput("points must be a list of coordinate lists", path=path) from exc
    if P.ndim != 2 or P.shape[1] != dim:
        raise InvalidInput(f"points must be a list of [{', '.join('xyz'[:dim])}] coordinates,"
                           f" got shape {P.shape}", path=path)
    bad = ~np.isfinite(P)
    if bad.any():
        i, j = map(int, np.argwhere(bad)[0])
        raise InvalidInput("points contain a non-finite number", path=(*path, i, j))
    return P


def point_weights(cov: ObservationCovariance, n_points: int, dim: int) -> np.ndarray:
    """A scalar weight per point for direct solutions: 1 / (mean variance of its coordinates)
    (zero-variance points get the largest weight seen)."""
    from ..groups import Groups
    S = cov.group_blocks(Groups.uniform(n_points, dim))[dim]
    var = np.einsum("ijj->i", S) / dim
    pos = var > 0
    w = np.zeros(n_points)
    w[pos] = 1.0 / var[pos]
    w[~pos] = w[pos].max() if pos.any() else 1.0
    return w / w.mean()


def prepare_points(model: PointModel, points, covariance: ObservationCovariance | None,
                   sigma: float | None = None, *, weights: bool = True
                   ) -> tuple[np.ndarray, ObservationCovariance, np.ndarray | None]:
    """Validated points (I×d), their covariance (default σ = 1; ``sigma``: σ for every
    coordinate) and direct-solution weights (None unless ``weights``); too few points is
    ``NotEnoughObservations``."""
    P = as_points(points, model.point_dim)
    n, d = P.shape
    covariance = covariance_or_sigma(covariance, sigma, n * d)
    if n < model.min_points:
        raise NotEnoughObservations(f"{model.name}: at least {model.min_points} points are "
                                    f"needed, got {n}", path=("points",))
    cov = covariance or ObservationCovariance.identity(n * d)
    if cov.n_obs != n * d:
        raise InvalidInput(f"the covariance is for {cov.n_obs} coordinates, the points have "
                           f"{n * d}", path=("covariance",))
    return P, cov, point_weights(cov, n, d) if weights else None


def fit_point_model(model: PointModel, points, covariance: ObservationCovariance | None = None,
                    *, sigma: float | None = None, start: Sequence[float] | None = None,
                    options: TestOptions | None = None,
                    parameters_of_interest: Sequence[str | int] | None = None,
                    max_iterations: int = 100, tolerance: float = 1e-8,
                    priors: ParameterPrior | None = None) -> EstimationResult:
    """Rigorous (geometric, maximum-likelihood) fit of ``model`` to ``points`` with their
    covariance, started from the model's direct solution (or ``start``); the result carries
    ``geometry`` (the model's ``geometry_type``, with the start in ``start``). ``priors``: a
    Gaussian prior on some of the model's (Euclidean) parameters, one more group after the
    points (``engine.priors``).
    ``sigma``: the same standard deviation for every coordinate, instead of ``covariance``."""
    P, cov, weights = prepare_points(model, points, covariance, sigma, weights=start is None)
    x0 = model.initial(P, weights) if start is None else np.asarray(start, dtype=float)
    result = fit_gauss_helmert(model.constraint, model.jacobian_x, model.jacobian_y, x0, P,
                               covariance=cov, space=model.space(),
                               parameter_names=list(model.parameter_names),
                               parameters_of_interest=parameters_of_interest, options=options,
                               max_iterations=max_iterations, tolerance=tolerance,
                               observations_path=("points",), priors=priors,
                               kernel=model.kernel())
    x = result.extras["ambient_parameters"]
    points_only = result if priors is None else replace(result, fitted=result.fitted[:P.size])
    result.geometry = model.geometry_type(
        blocks=present(model.geometry(x, points_only), result),
        parameter_representation=model.representation, start=np.asarray(x0, dtype=float))
    return result

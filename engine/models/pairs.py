"""Point pairs of a transformation as a point model and a re-estimable problem: what RANSAC
(minimal samples, scoring), data snooping and the tests of removed pairs need of a
``TransformModel`` (transforms_common).

``PairModel`` states the d constraints T(x; s_i) − t_i = 0 of the pair [s_i, t_i] in the given
coordinates (no centring, no conditioning), so that its ambient parameters follow from the
reported ones: the same vector, except a 3-D rotation, reported as a rotation vector and
carried as its matrix. Its direct solution centres the sample and calls the transformation's
own. ``PairProblem`` re-estimates rigorously through ``fit_transform`` (centred, conditioned)
from any subset of the pairs."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from ..covariance import ObservationCovariance
from ..groups import Groups
from ..manifolds import ParameterSpace, Rotation3
from ..problem import PointProblem
from ..result import EstimationResult, TestOptions
from .base import PointModel
from .transforms_common import (
    TransformModel,
    as_pairs,
    covariance_blocks,
    fit_transform,
    pair_covariance,
)


class PairModel(PointModel):
    """The pairs [s_i, t_i] (2d values) of ``transform`` as a point model, in the given
    coordinates (a private copy of the transformation, not centred)."""

    def __init__(self, transform: TransformModel, alpha: float = 0.001) -> None:
        self.t = type(transform)()
        self.d = transform.dim
        self.alpha = alpha
        self.name = transform.name
        self.point_dim = 2 * self.d
        self.min_points = transform.min_pairs
        self.parameter_names = tuple(transform.parameter_names)
        self.representation = transform.representation
        self._given()

    def _given(self) -> None:
        """No centring, no conditioning: the given coordinates."""
        self.t.m_s = np.zeros(self.d)
        self.t.m_t = np.zeros(self.d)
        if hasattr(self.t, "s1"):
            self.t.s1 = self.t.s2 = 1.0

    def _rotation(self) -> bool:
        return isinstance(self.t.inner_space().blocks[0], Rotation3)

    def space(self) -> ParameterSpace:
        return self.t.inner_space()

    def ambient(self, report: np.ndarray) -> np.ndarray:
        r = np.asarray(report, dtype=float)
        if self._rotation():
            return np.r_[Rotation.from_rotvec(r[:3]).as_matrix().ravel(), r[3:]]
        return r

    def initial(self, points: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """The transformation's direct solution of the centred sample, in given coordinates."""
        S, T = points[:, :self.d], points[:, self.d:]
        w = np.asarray(weights, dtype=float)
        try:
            self.t.m_s, self.t.m_t = w @ S / w.sum(), w @ T / w.sum()
            x = self.t.initial(S - self.t.m_s, T - self.t.m_t, w, self.alpha)
            report = self.t.report(self.t.inner_space().normalise(np.asarray(x, dtype=float)))
        finally:
            self._given()
        return self.ambient(report)

    def constraint(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return self.t.apply(x, Y[:, :self.d]) - Y[:, self.d:]

    def jacobian_x(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return self.t.jacobian_x(x, Y[:, :self.d])

    def jacobian_y(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        Jp = self.t.jacobian_p(x, Y[:, :self.d])
        return np.concatenate([Jp, -np.broadcast_to(np.eye(self.d), Jp.shape)], axis=2)


class PairProblem(PointProblem):
    """``fit_transform`` of the pairs (source_i, target_i) as a re-estimable problem: one group
    [s_i, t_i] per pair, d constraints each; ``model`` is the ``PairModel``. Re-estimates
    take the kept pairs with their source and target covariance (source fixed when
    ``source_covariance`` is None) and the same transfer points."""

    observations_path = ("source",)

    def __init__(self, transform: TransformModel, source, target,
                 source_covariance: ObservationCovariance | None = None,
                 target_covariance: ObservationCovariance | None = None, *,
                 transfer=None, transfer_covariance: ObservationCovariance | None = None,
                 options: TestOptions | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 max_iterations: int = 100) -> None:
        d = transform.dim
        S, T = as_pairs(source, target, d)
        n = len(S)
        cov = pair_covariance(
            covariance_blocks(source_covariance, n, d, 0.0, ("source_covariance",)),
            covariance_blocks(target_covariance, n, d, 1.0, ("target_covariance",)))
        alpha = (options or TestOptions()).alpha
        super().__init__(self._fit, np.c_[S, T], cov, options=options,
                         parameters_of_interest=parameters_of_interest,
                         max_iterations=max_iterations, model=PairModel(transform, alpha))
        self.transform = transform
        self.S, self.T = S, T
        self.pair_groups = Groups.uniform(n, d)
        self.source_covariance = source_covariance
        self.target_covariance = target_covariance
        self.transfer = {"transfer": transfer, "transfer_covariance": transfer_covariance}
        self._rows = np.arange(n)

    def _subset(self, cov: ObservationCovariance | None) -> ObservationCovariance | None:
        if cov is None or self._rows.size == len(self.S):
            return cov
        return cov.subset(self.pair_groups, self._rows)[0]

    def _fit(self, points, covariance, *, start=None, options=None,
             parameters_of_interest=None, max_iterations=100) -> EstimationResult:
        if covariance is self.cov or self._unscaled(covariance):
            src = self._subset(self.source_covariance)
            tgt = self._subset(self.target_covariance)
        else:                   # a strategy's rescaled blocks diag(Σ_s,i, Σ_t,i) of the pairs
            d = self.S.shape[1]
            k = self._rows.size
            B = covariance.group_blocks(Groups.uniform(k, 2 * d))[2 * d]
            one = Groups.uniform(k, d)
            src = None if self.source_covariance is None else ObservationCovariance(
                "blocks", k * d, blocks={d: B[:, :d, :d].copy()}, groups=one,
                allow_singular=True, path=("source_covariance",))
            tgt = ObservationCovariance("blocks", k * d, blocks={d: B[:, d:, d:].copy()},
                                        groups=one, allow_singular=True,
                                        path=("target_covariance",))
        return fit_transform(self.transform, self.S[self._rows], self.T[self._rows], src, tgt,
                             **self.transfer, options=options,
                             parameters_of_interest=parameters_of_interest,
                             max_iterations=max_iterations)

    def _unscaled(self, covariance: ObservationCovariance) -> bool:
        """``covariance`` is the stated one of the kept pairs (no strategy rescaled it)."""
        d2 = 2 * self.S.shape[1]
        k = self._rows.size
        mine = self.cov.subset(self.groups, self._rows)[0] if k < len(self.S) else self.cov
        grp = Groups.uniform(k, d2)
        return bool(np.array_equal(covariance.group_blocks(grp)[d2],
                                   mine.group_blocks(grp)[d2]))

    def _estimate(self, cov, groups, obs):
        k = self.P.shape[1]
        self._rows = np.arange(len(self.S)) if obs is None else obs[::k] // k
        return super()._estimate(cov, groups, obs)

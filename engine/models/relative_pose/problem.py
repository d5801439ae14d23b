"""The relative pose as an ``engine.problem.Problem`` (``RelativePoseProblem``): one group of
8 observations per correspondence, so that every strategy of the dispatcher applies."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...covariance import ObservationCovariance
from ...groups import Groups
from ...manifolds import ParameterSpace, Rotation3
from ...problem import _PointRows
from ...result import TestOptions
from .affine_epipolar import _general_block, _general_space
from .correspondences import Correspondences, correspondences
from .fit import fit_relative_pose
from .rotation_only import _rotation_block


class RelativePoseProblem(_PointRows):
    """The relative pose as an ``engine.problem.Problem``: one group of 8 observations per
    correspondence, so that data snooping, robust estimation, variance components and the
    Monte Carlo check of the dispatcher apply. With ``model="auto"`` the estimate from every
    correspondence decides the model (the zero-baseline test); re-estimates keep it, so that
    every estimate has the same parameters."""

    def __init__(self, points1, points2, affinities, covariance: ObservationCovariance, *,
                 K1=None, K2=None, model: str = "auto",
                 start: tuple[Sequence[float], Sequence[float]] | None = None,
                 options: TestOptions | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 max_iterations: int = 100) -> None:
        self.points1 = [np.asarray(p, dtype=float) for p in points1]
        self.points2 = [np.asarray(p, dtype=float) for p in points2]
        self.affinities = [np.asarray(a, dtype=float) for a in affinities]
        n = len(self.points1)
        self.groups = Groups.uniform(n, 8)
        self.cov = covariance
        self.model = model
        self.common = {"K1": K1, "K2": K2, "start": start, "options": options,
                       "parameters_of_interest": parameters_of_interest,
                       "max_iterations": max_iterations}

    def _estimate(self, cov, groups, obs):
        rows = range(len(self.points1)) if obs is None else obs[::8] // 8
        pick = [int(i) for i in rows]
        result = fit_relative_pose([self.points1[i] for i in pick],
                                   [self.points2[i] for i in pick],
                                   [self.affinities[i] for i in pick], cov, model=self.model,
                                   **self.common)
        if obs is None and self.model == "auto":
            self.model = result.geometry.accepted_model
        return self._remember(result, len(pick))

    def predict(self, result, g):
        """Correspondence g (not used in ``result``) against the pose, Förstner 6.5.1: its
        constraints w = g(x̂, y_g) of the model that answered, D(w) = B Σ_g Bᵀ + A Σ_x̂x̂ Aᵀ
        (first order, A in the report coordinates of ``result``)."""
        C = correspondences(self.points1, self.points2, self.affinities, self.common["K1"],
                            self.common["K2"])
        Y = C.Y[int(g):int(g) + 1]
        one = Correspondences(Y, C.T, C.t)
        general = result.geometry.accepted_model == "general"
        block = (_general_block if general else _rotation_block)(one, self.cov)
        space = _general_space() if general else ParameterSpace([Rotation3()])
        x = np.asarray(result.extras["ambient_parameters"], dtype=float)
        return self._point_test(result, g, space, x, block.constraint(x, Y)[0],
                                block.jacobian_y(x, Y)[0], block.jacobian_x(x, Y)[0])

    def _set_observations(self, values):
        V = values.reshape(-1, 8)          # [x1, y1, x2, y2, a11, a21, a12, a22]
        self.points1 = list(V[:, 0:2].copy())
        self.points2 = list(V[:, 2:4].copy())
        self.affinities = [v[4:8].reshape(2, 2).T.copy() for v in V]

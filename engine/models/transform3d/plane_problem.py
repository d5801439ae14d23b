"""``fit_transform3d`` with planes as an ``engine.problem.Problem`` (``PlanePairsProblem``):
one group per point pair and per plane pair, so that every strategy of the dispatcher applies."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...covariance import ObservationCovariance
from ...errors import NotEnoughObservations
from ...groups import Groups
from ...priors import ParameterPrior, attach_prior, prior_group, prior_prediction, split_prior
from ...problem import _PointRows
from ...result import TestOptions
from ..pairs import PairModel
from ..transforms_common import TransformModel
from .models import Affine3D
from .plane_constraints import AffinePlaneConstraints, PlaneConstraints
from .plane_pairs import fit_plane_pairs, fit_transform3d, plane_pair_inputs


class PlanePairsProblem(_PointRows):
    """``fit_transform3d`` with planes as an ``engine.problem.Problem``: one group per point
    pair ([s, t], 6 values) and per plane pair ([n_s, d_s, n_t, d_t], 8 values), the points
    first, three constraints each; so data snooping, robust estimation, priors, variance
    components and the Monte Carlo check of the dispatcher apply. The estimate with every
    group and the stated covariances is ``fit_transform3d`` itself; re-estimates take the
    kept pairs and planes with their (rescaled) blocks and keep at least one plane pair."""

    def __init__(self, model: TransformModel, source, target,
                 source_covariance: ObservationCovariance | None = None,
                 target_covariance: ObservationCovariance | None = None, *,
                 planes_source, planes_target, planes_source_covariance=None,
                 planes_target_covariance=None, transfer=None,
                 transfer_covariance: ObservationCovariance | None = None,
                 options: TestOptions | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 max_iterations: int = 100, priors: ParameterPrior | None = None) -> None:
        self.model = model
        self.inputs = plane_pair_inputs(model, source, target, source_covariance,
                                        target_covariance, planes_source, planes_target,
                                        planes_source_covariance, planes_target_covariance,
                                        transfer, transfer_covariance)
        S, _, Ss, St, As, _, Cs, Ct = self.inputs
        n, m = len(S), len(As)
        self.n_points = n
        B6 = np.zeros((n, 6, 6))
        B6[:, :3, :3], B6[:, 3:, 3:] = Ss, St
        B8 = np.zeros((m, 8, 8))
        B8[:, :4, :4], B8[:, 4:, 4:] = Cs, Ct
        self.groups = Groups(6 * n + 8 * m, [list(range(6 * i, 6 * i + 6)) for i in range(n)]
                             + [list(range(6 * n + 8 * j, 6 * n + 8 * j + 8))
                                for j in range(m)])
        blocks = {8: B8} if n == 0 else {6: B6, 8: B8}
        self.cov = ObservationCovariance("blocks", 6 * n + 8 * m, blocks=blocks,
                                         groups=self.groups, allow_singular=True,
                                         path=("planes",))
        self.first = {"source_covariance": source_covariance,
                      "target_covariance": target_covariance,
                      "planes_source": planes_source, "planes_target": planes_target,
                      "planes_source_covariance": planes_source_covariance,
                      "planes_target_covariance": planes_target_covariance}
        self.common = {"transfer": transfer, "transfer_covariance": transfer_covariance,
                       "options": options, "parameters_of_interest": parameters_of_interest,
                       "max_iterations": max_iterations}
        self.source_observed = source_covariance is not None
        attach_prior(self, priors, list(model.parameter_names), options)

    def _estimate(self, cov, groups, obs):
        cov, groups, obs, prior = split_prior(self, cov, groups, obs)
        S, T, _, _, As, At, _, _ = self.inputs
        n = self.n_points
        if obs is None and prior is None and cov is self.cov:
            f = self.first
            return self._remember(fit_transform3d(
                self.model, S, T, f["source_covariance"], f["target_covariance"],
                planes_source=f["planes_source"], planes_target=f["planes_target"],
                planes_source_covariance=f["planes_source_covariance"],
                planes_target_covariance=f["planes_target_covariance"], **self.common),
                groups.n_groups)
        obs = np.arange(groups.n_obs) if obs is None else obs
        pts = obs[obs < 6 * n][::6] // 6
        pls = (obs[obs >= 6 * n] - 6 * n)[::8] // 8
        if pls.size == 0:
            raise NotEnoughObservations("the estimate with planes keeps at least one plane "
                                        "pair", path=("planes",))
        blocks = cov.group_blocks(groups)
        B6 = blocks.get(6, np.zeros((0, 6, 6)))
        B8 = blocks[8]
        result = fit_plane_pairs(
            self.model, S[pts], T[pts], B6[:, :3, :3], B6[:, 3:, 3:], As[pls], At[pls],
            B8[:, :4, :4], B8[:, 4:, 4:], source_observed=self.source_observed, priors=prior,
            **self.common)
        return self._remember(result, pts.size + pls.size, prior)

    def predict(self, result, g):
        """Group g (not used in ``result``) against it, Förstner 6.5.1: the three constraints
        w of its point pair (``PairModel``) or plane pair (``PlaneConstraints``,
        ``AffinePlaneConstraints``) at the reported parameters, written in the given
        coordinates (no centring, so that they hold for any estimate's own centring),
        D(w) = B Σ_g Bᵀ + A Σ_x̂x̂ Aᵀ (first order, A in the report coordinates)."""
        if g == prior_group(self):
            return prior_prediction(self.prior, self.prior_names, result)
        S, T, _, _, As, At, _, _ = self.inputs
        given = PairModel(self.model)
        space = given.space()
        x = space.normalise(given.ambient(np.asarray(result.values, dtype=float)))
        g, n = int(g), self.n_points
        if g < n:
            Y = np.c_[S[g:g + 1], T[g:g + 1]]
            block = given
        else:
            Y = np.c_[As[g - n:g - n + 1], At[g - n:g - n + 1]]
            block = (AffinePlaneConstraints if isinstance(given.t, Affine3D)
                     else PlaneConstraints)(given.t, Y)
        return self._point_test(result, g, space, x, block.constraint(x, Y)[0],
                                block.jacobian_y(x, Y)[0], block.jacobian_x(x, Y)[0])

    def _set_observations(self, values):
        _, _, Ss, St, _, _, Cs, Ct = self.inputs
        n = self.n_points
        P = values[:6 * n].reshape(n, 6)
        L = values[6 * n:].reshape(-1, 8)
        self.inputs = (P[:, :3].copy(), P[:, 3:].copy(), Ss, St, L[:, :4].copy(),
                       L[:, 4:].copy(), Cs, Ct)
        f = self.first
        self.first = {**f, "planes_source": self.inputs[4], "planes_target": self.inputs[5]}

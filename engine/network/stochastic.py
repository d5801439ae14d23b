"""The stochastic model of a network: its observation groups (one per observation, or per
``correlated`` entry), their covariance and the sparse block-diagonal whitening L⁻¹
(Σ = L Lᵀ, Cholesky per block as in ``ObservationCovariance``)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..covariance import ObservationCovariance
from ..groups import Groups
from .observations import NetworkModel


def observation_groups(model: NetworkModel) -> list[np.ndarray]:
    """The observation groups (observation indices each): one per observation, except that
    the observations of a ``correlated`` entry form one group, placed at its first
    observation (groups ordered by their first observation)."""
    entry_of = {int(g): e for e, (ids, _C) in enumerate(model.correlated) for g in ids}
    out, done = [], set()
    for k in range(model.n_obs):
        e = entry_of.get(k)
        if e is None:
            out.append(np.array([k]))
        elif e not in done:
            done.add(e)
            out.append(model.correlated[e][0])
    return out


def stochastic_model(model: NetworkModel) -> tuple[Groups, ObservationCovariance, sp.csr_matrix]:
    """One group per observation (consecutive rows) — or per ``correlated`` entry
    (``observation_groups``) —, its covariance, and the sparse block-diagonal whitening L⁻¹
    (Σ = L Lᵀ, Cholesky per block as in ObservationCovariance)."""
    if model.correlated:
        return correlated_stochastic_model(model)
    dims = np.diff(model.obs_rows)
    g = Groups.__new__(Groups)
    g.n_obs = model.n_rows
    g.dimension = dims.astype(np.int64)
    g.order = np.arange(model.n_rows)
    g.offsets = model.obs_rows.astype(np.int64)
    g.scalar = bool(np.all(dims == 1))
    g.by_dimension = {}
    pos = np.empty(model.n_obs, dtype=np.int64)
    for d in np.unique(dims):
        gids = np.flatnonzero(dims == d)
        pos[gids] = np.arange(gids.size)
        g.by_dimension[int(d)] = (gids, model.obs_rows[gids][:, None] + np.arange(d))
    stacks = {d: np.empty((gids.size, d, d)) for d, (gids, _i) in g.by_dimension.items()}
    for b in model.blocks:
        stacks[b.m][pos[b.obs]] = b.cov
    cov = ObservationCovariance("blocks", model.n_rows, blocks=stacks, groups=g,
                                path=("observations",))
    return g, cov, whitening(g, stacks, model.n_rows)


def whitening(g: Groups, stacks: dict[int, np.ndarray], n_rows: int) -> sp.csr_matrix:
    """The sparse whitening L⁻¹ (block diagonal along the groups ``g``; Σ_g = L Lᵀ) of the
    covariance blocks ``stacks`` (per dimension, in the order of ``g.by_dimension``)."""
    rows, cols, vals = [], [], []
    for d, (_gids, idx) in g.by_dimension.items():
        Li = np.linalg.inv(np.linalg.cholesky(stacks[d]))
        rows.append(np.broadcast_to(idx[:, :, None], Li.shape).ravel())
        cols.append(np.broadcast_to(idx[:, None, :], Li.shape).ravel())
        vals.append(Li.ravel())
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(n_rows, n_rows))


def correlated_stochastic_model(model: NetworkModel
                           ) -> tuple[Groups, ObservationCovariance, sp.csr_matrix]:
    """``stochastic_model`` with correlated entries: the groups' rows need not be consecutive."""
    members = observation_groups(model)
    own = {}
    for b in model.blocks:
        for n, k in enumerate(b.obs):
            own[int(k)] = b.cov[n]
    whole = {int(ids[0]): C for ids, C in model.correlated}
    rows_of = [np.concatenate([np.arange(model.obs_rows[k], model.obs_rows[k + 1])
                               for k in ids]) for ids in members]
    g = Groups(model.n_rows, rows_of, path=("correlated",))
    stacks = {}
    for d, (gids, _idx) in g.by_dimension.items():
        stacks[d] = np.stack([whole[int(members[j][0])] if int(members[j][0]) in whole
                              else own[int(members[j][0])] for j in gids])
    cov = ObservationCovariance("blocks", model.n_rows, blocks=stacks, groups=g,
                                path=("correlated",))
    return g, cov, whitening(g, stacks, model.n_rows)

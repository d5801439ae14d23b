"""Covariances of a network adjustment without a U×U matrix: Σ₀ blocks of the reduced
(gauge-fixed) problem by the solver (selected inverse on the sparse path), moved to the
minimum-norm datum (``engine.gauge.GaugeCovariance``, S-transformation, Förstner's lecture
notes, ch. 15, (15.6)); per point, per orientation set and per relative pair."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..gauge import GaugeCovariance
from .observations import NetworkModel
from .solvers import masked_blocks

Blocks = Callable[[list[np.ndarray]], list[np.ndarray]]


def covariance_blocks(solver, keep: np.ndarray, n_params: int,
                      gauge_fields: np.ndarray | None = None,
                      datum_weights: np.ndarray | None = None,
                      freedoms: list[str] | None = None) -> Blocks:
    """Σ₀ blocks for index arrays into the full parameter vector: of the reduced problem
    (parameters ``keep``; the others held, zero rows and columns), and with the datum's
    ``gauge_fields`` (U×k, the freedoms' columns) in the minimum-norm datum of
    ``datum_weights``."""
    red = np.full(n_params, -1, dtype=np.int64)
    red[keep] = np.arange(keep.size)

    def sigma0_blocks(index_list: list[np.ndarray]) -> list[np.ndarray]:
        out: list[np.ndarray | None] = [None] * len(index_list)
        by_len: dict[int, list[int]] = {}
        for n_, ia in enumerate(index_list):
            by_len.setdefault(ia.size, []).append(n_)
        for members in by_len.values():
            idx = np.stack([index_list[n_] for n_ in members])
            out_m = masked_blocks(solver, red[idx])
            for n_, blk in zip(members, out_m, strict=True):
                out[n_] = blk
        return out

    if gauge_fields is None:
        return sigma0_blocks

    def solve_sigma0(R: np.ndarray) -> np.ndarray:
        out = np.zeros_like(R)
        out[keep] = solver.solve_normal(R[keep])
        return out

    return GaugeCovariance(solve_sigma0, sigma0_blocks, gauge_fields, datum_weights,
                           names=freedoms).blocks


def point_covariances(model: NetworkModel, blocks_of: Blocks) -> tuple[np.ndarray, np.ndarray]:
    """Σ₀ per point (P×d×d; zeros for fixed axes, the free axes' block for partially fixed
    points) and the variance of every orientation unknown (S)."""
    P, d = len(model.names), model.dim
    pt_cov = np.zeros((P, d, d))
    full = np.flatnonzero(np.all(model.pcol >= 0, axis=1))
    if full.size:
        pt_cov[full] = np.stack(blocks_of(list(model.pcol[full])))
    part = np.flatnonzero(np.any(model.pcol >= 0, axis=1) & np.any(model.pcol < 0, axis=1))
    if part.size:                              # partially fixed: the free axes' block
        live = [np.flatnonzero(model.pcol[p] >= 0) for p in part]
        for p, ax, blk in zip(part, live, blocks_of([model.pcol[p][a] for p, a in
                                                     zip(part, live, strict=True)]),
                              strict=True):
            pt_cov[p][np.ix_(ax, ax)] = blk
    n_sets = len(model.set_names)
    if n_sets:
        ocols = model.n_point_params + np.arange(n_sets)
        o_var = np.stack(blocks_of([np.array([c]) for c in ocols]))[:, 0, 0]
    else:
        o_var = np.zeros(0)
    return pt_cov, o_var


def relative_covariances(model: NetworkModel, pairs: list[tuple[int, int]], blocks_of: Blocks,
                         X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per relative pair (a, b): the coordinate difference X_b − X_a and its Σ₀, Σ_bb + Σ_aa −
    Σ_ab − Σ_ba (fixed axes: zero)."""
    d = model.dim
    rel_cov = np.zeros((len(pairs), d, d))
    diff = np.zeros((len(pairs), d))
    if pairs:
        Dm = np.hstack([-np.eye(d), np.eye(d)])
        union = [np.concatenate([model.pcol[a], model.pcol[b]]) for a, b in pairs]
        live = [np.flatnonzero(ia >= 0) for ia in union]
        use = [n_ for n_, sel in enumerate(live) if sel.size]
        got = blocks_of([union[n_][live[n_]] for n_ in use]) if use else []
        for n_, blk in zip(use, got, strict=True):
            full = np.zeros((2 * d, 2 * d))
            full[np.ix_(live[n_], live[n_])] = blk
            rel_cov[n_] = Dm @ full @ Dm.T
        for n_, (a, b) in enumerate(pairs):
            diff[n_] = X[b] - X[a]
    return rel_cov, diff

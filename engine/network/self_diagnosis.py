"""The self-diagnosis of a network adjustment in its own terms: diagnostics in request units,
the summary without the single directions of their sets (which check nothing), the
linearity check of small networks, and what surveyors read (``engine.network.reading``)."""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any

import numpy as np

from .. import linearity
from ..diagnostics import summarize
from ..groups import Groups
from . import reading
from .observations import NetworkModel
from .stochastic import observation_groups


def in_units(diag, model: NetworkModel):
    """Diagnostics with residuals, estimated errors and MDBs of angles in angle_unit."""
    row = np.where(model.row_angular, 1.0 / model.unit, 1.0)
    grp = row[[model.obs_rows[ids[0]] for ids in observation_groups(model)]
              if model.correlated else model.obs_rows[:-1]]
    return replace(diag, residual=diag.residual * row, estimated_error=diag.estimated_error * row,
                   mdb=diag.mdb * grp)


# networks up to this many free unknowns get the second-order bias check (2 U evaluations)
LINEARITY_MAX_UNKNOWNS = 200


def linearity_check(model: NetworkModel, Linv, x: np.ndarray, keep: np.ndarray, vf):
    """``engine.linearity.gauss_markov`` in the unknowns ``keep`` (the datum held by the
    others); None for larger networks."""
    if keep.size > LINEARITY_MAX_UNKNOWNS:
        return None

    def linearise(xk: np.ndarray) -> np.ndarray:
        xx = x.copy()
        xx[keep] = xk
        return (Linv @ model.evaluate(xx)[1]).tocsc()[:, keep].toarray()

    s0 = 1.0 if vf.estimate is None else float(np.sqrt(vf.estimate))
    return linearity.gauss_markov(linearise, x[keep], linearise(x[keep]), s0)


def single_direction_groups(model: NetworkModel) -> np.ndarray:
    """Groups of the directions that are alone in their set (and not in a correlated
    entry): each determines its own orientation and nothing else."""
    in_entry = {int(g) for ids, _ in model.correlated for g in ids}
    out = []
    for b in model.blocks:
        if b.kind == "direction":
            count = np.bincount(b.sets, minlength=len(model.set_names))
            alone = b.obs[count[b.sets] == 1]
            out.extend(int(k) for k in alone if int(k) not in in_entry)
    if not out:
        return np.zeros(0, np.int64)
    if not model.correlated:
        return np.asarray(sorted(out), dtype=np.int64)
    group_of = {int(ids[0]): g for g, ids in enumerate(observation_groups(model))
                if ids.size == 1}
    return np.asarray(sorted(group_of[k] for k in out), dtype=np.int64)


SINGLE_DIRECTION = ("the only direction of its set: it determines its own orientation and "
                    "nothing else (no check, no effect on the coordinates)")


def summary_without(diag, vf, single: np.ndarray, model: NetworkModel):
    """The summary of the groups other than the single directions of their sets (``single``;
    labelled with their own numbers), which get their reason and one message instead of the
    zero-redundancy alarm."""
    n = diag.n_groups
    keep = np.setdiff1d(np.arange(n), single)
    g = diag.groups
    sizes = g.dimension[keep]
    mask = np.ones(n, dtype=bool)
    mask[single] = False
    rows = np.flatnonzero(np.repeat(mask, g.dimension))     # group-major rows of the kept
    sub = Groups.__new__(Groups)
    sub.n_obs = int(rows.size)
    sub.dimension = sizes
    sub.order = np.arange(rows.size)
    sub.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    sub.scalar = bool(np.all(sizes == 1))
    sub.by_dimension = {}
    per_group = {f.name for f in fields(diag) if isinstance(getattr(diag, f.name), np.ndarray)
                 and getattr(diag, f.name).shape[:1] == (n,)}
    changes = {name: getattr(diag, name)[keep] for name in per_group}
    changes.update(groups=sub, residual=diag.residual[rows],
                   estimated_error=diag.estimated_error[rows],
                   reasons={i: diag.reasons[int(k)] for i, k in enumerate(keep)
                            if int(k) in diag.reasons})
    for k in single:
        diag.reasons[int(k)] = SINGLE_DIRECTION
    summary = summarize(replace(diag, **changes), vf, False, group_ids=keep)
    summary.messages.append(f"{single.size} direction set(s) of a single direction (first: "
                            f"group {int(single[0])}): each determines only its own "
                            "orientation; not tested, no effect on the coordinates")
    return summary


def surveyors_reading(model: NetworkModel, diag, vw: np.ndarray, groups: Groups,
             members: list[np.ndarray] | None, redundancy: int, omega: float,
             probability: float | None) -> dict[str, Any]:
    """What surveyors read (``engine.network.reading``): m0′/m0 per type, the largest decrease
    of m0, the confidence scales of ``probability`` (default ``reading.DEFAULT_CONFIDENCE``)."""
    omega_g = reading.group_omega(vw, groups.order, groups.offsets)
    if members is None:
        kinds, count = list(model.obs_kind), np.ones(model.n_obs, dtype=np.int64)
    else:
        kinds = []
        for ids in members:
            ks = {model.obs_kind[int(k)] for k in ids}
            kinds.append(ks.pop() if len(ks) == 1 else "correlated")
        count = np.array([ids.size for ids in members], dtype=np.int64)
    dims = groups.dimension
    X = np.where(diag.available, dims * np.square(diag.test_statistic), np.nan)
    worst = reading.largest_m0_decrease(X, dims, np.asarray(diag.available, dtype=bool),
                                        omega, redundancy)
    if worst is not None:
        g = worst["group"]
        worst["observation"] = int(g) if members is None else int(min(members[g]))
    conf = reading.confidence(reading.DEFAULT_CONFIDENCE if probability is None
                              else float(probability),
                              redundancy)
    return {"m0_by_type": reading.m0_by_type(kinds, count, omega_g, diag.redundancy),
            "largest_m0_decrease": worst, "confidence": conf}

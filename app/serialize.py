"""``engine.result.EstimationResult`` → the JSON document of the v1 contract
(schemas/result.py). Vectorised: one ``tolist()`` per column, then a zip over the groups, so
10⁵+ observations stay cheap. NaN and ±inf become ``None`` here already."""

from __future__ import annotations

import gc
from contextlib import contextmanager
from typing import Any

import numpy as np

from engine.m_estimation import RobustResult
from engine.ransac import RansacResult
from engine.result import (
    Conditioning,
    Convergence,
    EstimationResult,
    Extreme,
    GroupDiagnostics,
    StatisticalTest,
    Summary,
    TestStatisticExtreme,
    VarianceFactor,
)
from engine.robust import SnoopingResult
from engine.variance_components import VarianceComponentsResult

from .problems import json_safe


def column(a: np.ndarray | None) -> list | None:
    """Array → nested lists with ``None`` for non-finite entries."""
    if a is None:
        return None
    a = np.asarray(a, dtype=float)
    finite = np.isfinite(a)
    if finite.all():
        return a.tolist()
    return np.where(finite, a, None).tolist()


def _number(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None


def _test(t: StatisticalTest | None) -> dict[str, Any] | None:
    if t is None:
        return None
    return {"statistic": _number(t.statistic), "distribution": t.distribution,
            "p_value": _number(t.p_value), "lower": _number(t.lower),
            "upper": _number(t.upper), "accepted": bool(t.accepted), "alpha": float(t.alpha)}


def extreme(e: Extreme | None) -> dict[str, Any] | None:
    """A summary extreme (value, group, acceptable, threshold; for the largest test statistic
    also its familywise p-value and threshold) as JSON."""
    if e is None:
        return None
    out = {"value": _number(e.value), "at": None if e.at is None else int(e.at),
           "acceptable": None if e.acceptable is None else bool(e.acceptable),
           "threshold": _number(e.threshold)}
    if isinstance(e, TestStatisticExtreme):
        out["p_value_familywise"] = _number(e.p_value_familywise)
        out["threshold_familywise"] = _number(e.threshold_familywise)
    return out


def conditioning(c: Conditioning) -> dict[str, Any]:
    return {"value": _number(c.value), "digits_lost": _number(c.digits_lost),
            "acceptable": None if c.acceptable is None else bool(c.acceptable)}


def per_group(values: np.ndarray, diag: GroupDiagnostics,
               blank: np.ndarray | None = None) -> list:
    """Group-major flat values → one entry per group: a number for d = 1, a list for d > 1;
    ``None`` for the groups flagged in ``blank``."""
    groups = diag.groups
    n = groups.n_groups
    values = np.asarray(values, dtype=float)
    if len(groups.by_dimension) == 1 and 1 in groups.by_dimension:
        out = column(values)
    else:
        out = [None] * n
        for d, (gids, _idx) in groups.by_dimension.items():
            pos = groups.offsets[gids][:, None] + np.arange(d)
            chunk = column(values[pos])
            if d == 1:
                chunk = [c[0] for c in chunk]
            for g, c in zip(gids.tolist(), chunk, strict=True):
                out[g] = c
    if blank is not None and blank.any():
        for g in np.flatnonzero(blank).tolist():
            out[g] = None
    return out


def group_indices(diag: GroupDiagnostics) -> list[list[int]]:
    """The observation indices of every group, in group order."""
    groups = diag.groups
    if len(groups.by_dimension) == 1:
        (_d, (gids, idx)), = groups.by_dimension.items()
        if np.array_equal(gids, np.arange(groups.n_groups)):
            return idx.tolist()
    return groups.members_list()


def diagnostics(diag: GroupDiagnostics | None, which: str = "all",
                layout: str = "rows") -> list[dict[str, Any]] | dict[str, list]:
    """The per-group diagnostics: one JSON row per group (``layout="rows"``) or one array per
    field (``"columns"``, far smaller and faster for 10⁵+ groups), of every group
    (``which="all"``), of the flagged ones only (``"flagged"``: outlier test rejects) or of
    none. 10⁵ rows of fresh containers: the cyclic GC, which would rescan them again and
    again, is paused meanwhile (1.5–2× faster)."""
    with gc_paused():
        cols = _columns(diag, which)
        if layout == "columns":
            return cols
        return _rows(cols)


def _columns(diag: GroupDiagnostics | None, which: str = "all") -> dict[str, list]:
    if diag is None:
        return {k: [] for k in DIAGNOSTIC_FIELDS}
    n = diag.n_groups
    available = np.asarray(diag.available, dtype=bool)
    if which == "none":
        keep = np.zeros(0, dtype=np.int64)
    elif which == "flagged":
        keep = np.flatnonzero(np.asarray(diag.outlier, dtype=bool) & available)
    else:
        keep = None

    def pick(values):
        return values if keep is None else [values[i] for i in keep.tolist()]

    def col(a):
        return column(a if keep is None else np.asarray(a)[keep])

    outlier = [bool(o) if a else None for o, a in zip(np.asarray(diag.outlier).tolist(),
                                                      available.tolist(), strict=True)]
    reasons = [diag.reasons.get(g) for g in range(n)] if diag.reasons else [None] * n
    cols = {
        "group": list(range(n)) if keep is None else keep.tolist(),
        "indices": pick(group_indices(diag)),
        "residual": pick(per_group(diag.residual, diag)),
        "redundancy": col(diag.redundancy),
        "redundancy_min": col(diag.redundancy_min),
        "test_statistic": col(diag.test_statistic),
        "p_value": col(diag.p_value),
        "estimated_error": pick(per_group(diag.estimated_error, diag, blank=~available)),
        "mdb": col(diag.mdb),
        "sensitivity": col(diag.sensitivity),
        "influence": col(diag.influence),
    }
    if diag.sensitivity_of_interest is not None:
        cols["sensitivity_of_interest"] = col(diag.sensitivity_of_interest)
        cols["influence_of_interest"] = col(diag.influence_of_interest)
    cols["outlier"] = pick(outlier)
    cols["available"] = pick(available.tolist())
    cols["reason"] = pick(reasons)
    return cols


DIAGNOSTIC_FIELDS = ("group", "indices", "residual", "redundancy", "redundancy_min",
                     "test_statistic", "p_value", "estimated_error", "mdb", "sensitivity",
                     "influence", "outlier", "available", "reason")


def _rows(cols: dict[str, list]) -> list[dict[str, Any]]:
    if "sensitivity_of_interest" not in cols:      # dict literals: 2× faster than dict(zip())
        return [{"group": g, "indices": i, "residual": v, "redundancy": r,
                 "redundancy_min": rm, "test_statistic": z, "p_value": p,
                 "estimated_error": e, "mdb": m, "sensitivity": s, "influence": f,
                 "outlier": o, "available": a, "reason": why}
                for g, i, v, r, rm, z, p, e, m, s, f, o, a, why
                in zip(*cols.values(), strict=True)]
    return [{"group": g, "indices": i, "residual": v, "redundancy": r,
             "redundancy_min": rm, "test_statistic": z, "p_value": p,
             "estimated_error": e, "mdb": m, "sensitivity": s, "influence": f,
             "sensitivity_of_interest": sk, "influence_of_interest": fk, "outlier": o,
             "available": a, "reason": why}
            for g, i, v, r, rm, z, p, e, m, s, f, sk, fk, o, a, why
            in zip(*cols.values(), strict=True)]


def shape_diagnostics(doc: dict[str, Any], which: str = "all",
                      layout: str = "rows") -> dict[str, Any]:
    """``doc`` (any estimation answer, diagnostics as rows) with its diagnostics reduced to
    ``which`` groups and laid out as ``layout`` (``options.diagnostics`` / ``options.layout``);
    idempotent, a no-op for all / rows."""
    rows = doc.get("diagnostics")
    if not isinstance(rows, list) or (which == "all" and layout == "rows"):
        return doc
    if which == "none":
        rows = []
    elif which == "flagged":
        rows = [r for r in rows if r.get("outlier")]
    if layout == "columns":
        keys = list(rows[0]) if rows else list(DIAGNOSTIC_FIELDS)
        doc["diagnostics"] = {k: [r.get(k) for r in rows] for k in keys}
    else:
        doc["diagnostics"] = rows
    return doc


@contextmanager
def gc_paused():
    """Pause the cyclic garbage collector while building many small acyclic containers (the
    objects are still freed by reference counting); restored only by whoever paused it."""
    paused = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if paused:
            gc.enable()


def test_levels(diag: GroupDiagnostics | None) -> dict[str, Any] | None:
    if diag is None:
        return None
    return {"delta0": float(diag.delta0),
            "alpha_by_dimension": {str(d): float(a)
                                   for d, a in sorted(diag.alpha_by_dimension.items())},
            "critical_values": {str(d): float(c)
                                for d, c in sorted(diag.critical_values.items())}}


def variance_factor(vf: VarianceFactor) -> dict[str, Any]:
    return {"estimate": _number(vf.estimate), "redundancy": int(vf.redundancy),
            "omega": _number(vf.omega), "test": _test(vf.test), "reason": vf.reason}


def summary(s: Summary) -> dict[str, Any]:
    return {
        "max_residual": extreme(s.max_residual),
        "min_redundancy_number": extreme(s.min_redundancy_number),
        "max_test_statistic": extreme(s.max_test_statistic),
        "max_mdb": extreme(s.max_mdb),
        "max_sensitivity": extreme(s.max_sensitivity),
        "max_sensitivity_of_interest": extreme(s.max_sensitivity_of_interest),
        "max_influence": extreme(s.max_influence),
        "conditioning": conditioning(s.conditioning),
        "verdict": s.verdict,
        "messages": list(s.messages),
        "linearity": linearity(s.linearity),
    }


def linearity(lin) -> dict[str, Any] | None:
    """``summary.linearity`` (engine.linearity.Linearity) as JSON; None if not computed."""
    if lin is None:
        return None
    return {"value": _number(lin.value), "threshold": _number(lin.threshold),
            "acceptable": None if lin.acceptable is None else bool(lin.acceptable),
            "measure": lin.measure, "value_theoretical": _number(lin.value_theoretical),
            "bias": None if lin.bias is None else json_safe(np.asarray(lin.bias))}


def convergence(conv: Convergence | None) -> dict[str, Any] | None:
    if conv is None:
        return None
    return {"converged": bool(conv.converged), "iterations": int(conv.iterations),
            "method": conv.method, "criterion": getattr(conv, "criterion", ""),
            "history": json_safe(conv.history)}


def estimation(result: EstimationResult, *, which: str = "all",
               layout: str = "rows") -> dict[str, Any]:
    """The full response document of an estimation endpoint; ``which`` / ``layout``: the
    diagnostics asked for (``options.diagnostics`` / ``options.layout``)."""
    doc: dict[str, Any] = {
        "parameters": {"names": list(result.parameter_names), "values": column(result.values),
                       "std": column(result.std), "std_empirical": column(result.std_empirical)},
        "covariance": {"theoretical": column(result.covariance_theoretical),
                       "empirical": column(result.covariance_empirical)},
        "fitted": column(result.fitted),
        "residuals": column(result.residuals),
        "variance_factor": variance_factor(result.variance_factor),
        "diagnostics": diagnostics(result.diagnostics, which, layout),
        "summary": summary(result.summary),
        "convergence": convergence(result.convergence),
        "test_levels": test_levels(result.diagnostics),
    }
    if result.extras:
        doc["extras"] = json_safe(result.extras)
    return doc



def map_to_original(doc: dict[str, Any], kept_groups, kept_observations,
                    diagnostic_indices=None) -> np.ndarray:
    """Renumber ``doc``'s diagnostics from an estimate of the kept groups to the original
    problem: ``group`` → ``kept_groups[group]``, ``indices`` through ``diagnostic_indices``
    (default: the kept observations). Returns the kept observations' original indices."""
    groups = np.asarray(kept_groups).tolist()
    obs = np.asarray(kept_observations)
    index = obs if diagnostic_indices is None else np.asarray(diagnostic_indices)
    for entry in doc["diagnostics"]:
        entry["group"] = groups[entry["group"]]
        entry["indices"] = index[np.asarray(entry["indices"], dtype=np.int64)].tolist()
    return obs


def snooping(s: SnoopingResult, doc: dict[str, Any] | None = None) -> dict[str, Any]:
    """The response of an estimation with data snooping: the final estimate (``doc``, default
    ``estimation(s.result)``) with group numbers and observation indices mapped back to the
    original problem, plus ``outliers``."""
    if doc is None:
        doc = estimation(s.result)
    obs = map_to_original(doc, s.kept_groups, s.kept_observations, s.diagnostic_indices)
    removed = []
    for r in s.removed:
        err = column(r.estimated_error)
        removed.append({"group": r.group, "indices": list(r.indices), "iteration": r.iteration,
                        "test_statistic": _number(r.test_statistic), "chi2": _number(r.chi2),
                        "p_value": _number(r.p_value),
                        "estimated_error": err[0] if len(err) == 1 else err,
                        "final_test_statistic": _number(r.final_test_statistic),
                        "final_p_value": _number(r.final_p_value)})
    doc["outliers"] = {
        "method": "snooping", "removed": removed,
        "refused": [{"group": f.group, "iteration": f.iteration, "reason": f.reason}
                    for f in s.refused],
        "iterations": int(s.iterations), "max_removals": int(s.max_removals),
        "stopped": s.stopped, "kept_indices": obs.tolist()}
    return doc


def ransac(r: RansacResult, doc: dict[str, Any] | None = None) -> dict[str, Any]:
    """The response of an estimation with a RANSAC / MSAC start: the final estimate (``doc``,
    default ``estimation(r.result)``) with group numbers and indices mapped back to the
    original points (as ``snooping``), plus ``ransac``."""
    if doc is None:
        doc = estimation(r.result)
    groups = r.inliers.tolist()
    obs = map_to_original(doc, r.inliers, r.kept_observations, r.diagnostic_indices)
    doc["ransac"] = {
        "method": r.scoring, "seed": int(r.seed), "seed_given": bool(r.seed_given),
        "iterations": int(r.iterations), "degenerate_samples": int(r.degenerate_samples),
        "required_iterations": _number(r.required_iterations),
        "max_iterations": int(r.max_iterations), "confidence": float(r.confidence),
        "sample_size": int(r.sample_size), "threshold": float(r.threshold),
        "threshold_default": bool(r.threshold_default), "inlier_ratio": float(r.inlier_ratio),
        "inliers": groups, "kept_indices": obs.tolist(),
        "rejected": [{"point": q.point, "indices": list(q.indices),
                      "distance": _number(q.distance),
                      "test_statistic": _number(q.test_statistic),
                      "p_value": _number(q.p_value), "rejected": q.rejected}
                     for q in r.rejected],
        "refinements": int(r.refinements), "consensus_stable": bool(r.consensus_stable),
        "stopped": r.stopped, "best_sample": [int(i) for i in r.best_sample]}
    return doc


def robust(r: RobustResult, doc: dict[str, Any] | None = None) -> dict[str, Any]:
    """The response of a robust M-estimation: least squares from the inliers (``doc``, default
    ``estimation(r.result)``) with group numbers and observation indices mapped back to the
    original problem (as ``snooping``), plus ``robust``."""
    if doc is None:
        doc = estimation(r.result)
    groups = r.inliers.tolist()
    obs = map_to_original(doc, r.inliers, r.kept_observations, r.diagnostic_indices)
    doc["robust"] = {
        "method": "m_estimation", "norm": r.norm, "tuning": float(r.tuning),
        "tuning_source": r.tuning_source, "outlier_fraction": _number(r.outlier_fraction),
        "outlier_range": _number(r.outlier_range), "argument": r.argument, "start": r.start,
        "iterations": int(r.iterations),
        "parameters": {"names": list(r.parameter_names), "values": column(r.robust_values)},
        "weights": column(r.weights), "arguments": column(r.arguments), "inliers": groups,
        "excluded": [{"group": e.group, "indices": list(e.indices),
                      "argument": _number(e.argument), "weight": _number(e.weight),
                      "test_statistic": _number(e.test_statistic), "chi2": _number(e.chi2),
                      "p_value": _number(e.p_value), "reason": e.reason,
                      "final_test_statistic": _number(e.final_test_statistic),
                      "final_p_value": _number(e.final_p_value)} for e in r.excluded],
        "history": json_safe([vars(h) for h in r.history]),
        "kept_indices": obs.tolist()}
    return doc


def variance_components(v: VarianceComponentsResult,
                        doc: dict[str, Any] | None = None) -> dict[str, Any]:
    """The response of an estimation with variance components: the estimate with the
    estimated components (``doc``, default ``estimation(v.result)``) plus
    ``variance_components``."""
    if doc is None:
        doc = estimation(v.result)
    doc["variance_components"] = {
        "model": v.model, "method": v.method,
        "components": [{"name": c.name, "variance": float(c.variance), "std": _number(c.std),
                        "redundancy": float(c.redundancy), "omega": float(c.omega),
                        "groups": c.groups, "at_zero": bool(c.at_zero)}
                       for c in v.components],
        "covariance": column(v.covariance), "correlation": column(v.correlation),
        "precision": v.precision, "separable": bool(v.separable),
        "converged": bool(v.converged), "iterations": int(v.iterations),
        "tolerance": float(v.tolerance), "history": json_safe(v.history),
        "group_factors": column(v.group_factors),
        "fixed_groups": [int(g) for g in v.fixed_groups], "messages": list(v.messages)}
    return doc


def _prior_estimate(e) -> dict[str, Any] | None:
    if e is None:
        return None
    std = np.sqrt(np.clip(np.diag(e.covariance_theoretical), 0.0, None))
    emp = e.covariance_empirical
    return {"values": column(e.values), "std": column(std),
            "std_empirical": None if emp is None else column(
                np.sqrt(np.clip(np.diag(emp), 0.0, None))),
            "covariance": {"theoretical": column(e.covariance_theoretical),
                           "empirical": column(emp)}}


def prior_comparison(c) -> dict[str, Any]:
    """``engine.priors.PriorComparison`` → the response's ``priors`` section."""
    test = None
    if c.chi2 is not None:
        test = {"chi2": _number(c.chi2), "dimension": int(c.dimension),
                "test_statistic": _number(c.test_statistic), "p_value": _number(c.p_value),
                "alpha": float(c.alpha), "critical_value": float(c.critical_value),
                "accepted": bool(c.accepted)}
    return {
        "parameters": list(c.parameters), "group": int(c.group),
        "in_estimate": bool(c.in_estimate),
        "prior": {"values": column(c.mean),
                  "std": column(np.sqrt(np.diag(c.covariance))),
                  "covariance": column(c.covariance)},
        "posterior": _prior_estimate(c.posterior),
        "data_only": _prior_estimate(c.data_only),
        "data_only_reason": c.data_only_reason,
        "test": test, "verdict": c.verdict, "message": c.message}

"""``engine.result.EstimationResult`` → the JSON document of the v1 contract
(schemas/result.py). Vectorised: one ``tolist()`` per column, then a zip over the groups, so
10⁵+ observations stay cheap. NaN and ±inf become ``None`` here already."""

from __future__ import annotations

import gc
from contextlib import contextmanager
from typing import Any

import numpy as np
from scipy import special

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
    field (``"columns"``: numpy arrays, compacted by ``compact_columns``; far smaller and
    faster for 10⁵+ groups), of every group (``which="all"``), of the flagged ones only
    (``"flagged"``: outlier test rejects) or of none. 10⁵ rows of fresh containers: the cyclic
    GC, which would rescan them again and again, is paused meanwhile (1.5–2× faster)."""
    if layout == "columns":
        cols = _columns(diag, which, arrays=True)
        crit = None if diag is None else diag.critical_values.get(1)
        return compact_columns(cols, None if diag is None else diag.delta0, crit)
    with gc_paused():
        return _rows(_columns(diag, which))


def _columns(diag: GroupDiagnostics | None, which: str = "all",
             arrays: bool = False) -> dict[str, Any]:
    """The diagnostic fields of the groups ``which`` asks for, one list each (``arrays``:
    numeric fields as float arrays, NaN for null, and scalar groups' indices as a G×1 array)."""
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
    scalar = set(diag.groups.by_dimension) == {1}

    def pick(values):
        return values if keep is None else [values[i] for i in keep.tolist()]

    def col(a):
        a = np.asarray(a, dtype=float) if keep is None else np.asarray(a, dtype=float)[keep]
        return a if arrays else column(a)

    def grouped(values, blank=None):
        if arrays and scalar:
            a = np.asarray(values, dtype=float)[diag.groups.offsets[:-1]]
            if blank is not None:
                a = np.where(blank, np.nan, a)
            return a if keep is None else a[keep]
        return pick(per_group(values, diag, blank=blank))

    def indices():
        if arrays and scalar:
            idx = diag.groups.order[diag.groups.offsets[:-1]].reshape(-1, 1)
            return idx if keep is None else idx[keep]
        return pick(group_indices(diag))

    if arrays:        # flags as arrays: null where not available (``flags`` makes the list)
        outlier = np.asarray(diag.outlier, dtype=bool)
        outlier = (outlier if keep is None else outlier[keep],
                   available if keep is None else available[keep])
    else:
        outlier = [bool(o) if a else None for o, a in zip(np.asarray(diag.outlier).tolist(),
                                                          available.tolist(), strict=True)]
    reasons = [diag.reasons.get(g) for g in range(n)] if diag.reasons else None
    cols = {
        "group": (range(n) if arrays else list(range(n))) if keep is None else
        (keep if arrays else keep.tolist()),
        "indices": indices(),
        "residual": grouped(diag.residual),
        "redundancy_number": col(diag.redundancy),
        "redundancy_number_min": col(diag.redundancy_min),
        "test_statistic": col(diag.test_statistic),
        "p_value": col(diag.p_value),
        "estimated_error": grouped(diag.estimated_error, blank=~available),
        "mdb": col(diag.mdb),
        "sensitivity": col(diag.sensitivity),
        "influence": col(diag.influence),
    }
    if diag.sensitivity_of_interest is not None:
        cols["sensitivity_of_interest"] = col(diag.sensitivity_of_interest)
        cols["influence_of_interest"] = col(diag.influence_of_interest)
    if arrays:
        cols["outlier"] = outlier
        cols["available"] = (outlier[1], np.ones(outlier[1].size, dtype=bool))
        cols["reason"] = None if reasons is None else pick(reasons)
        return cols
    cols["outlier"] = pick(outlier)
    cols["available"] = pick(available.tolist())
    cols["reason"] = pick([None] * n if reasons is None else reasons)
    return cols


def _flags(v) -> tuple[np.ndarray, np.ndarray] | None:
    """(value, known) boolean arrays of a flag column: a (value, known) pair already, or a
    list of true / false / null; None if it holds anything else."""
    if isinstance(v, tuple):
        return v
    if not all(x is None or isinstance(x, bool) for x in v):
        return None
    known = np.array([x is not None for x in v], dtype=bool)
    return np.array([bool(x) for x in v], dtype=bool), known


COLUMN_DIGITS = 7
"""Significant digits of the diagnostics in ``layout: columns`` (relative 5·10⁻⁸: far below
the uncertainty of any of these statistics, e.g. the relative standard deviation of an
estimated residual or test statistic is of order 1); estimates and covariances keep full
precision."""
P_VALUE_RTOL = 1e-4   # a p-value is given by its test statistic when derivable to 4 digits
DERIVED_RTOL = 1e-6   # other fields: derivable to 6 digits from the rounded ones
DERIVED = {
    "group": "k: the position in the arrays",
    "indices": "[group]: each group is its observation",
    "redundancy_number_min": "redundancy_number",
    "p_value": "erfc(|test_statistic| / √2)",
    "estimated_error": "test_statistic · mdb / delta0",
    "sensitivity": "√((1 − redundancy_number_min) / redundancy_number_min)",
    "influence": "delta0 · sensitivity",
    "influence_of_interest": "delta0 · sensitivity_of_interest",
    "outlier": "test_statistic² > chi2_critical (null where test_statistic is null)",
}
"""The fields a compact columns object may leave out, and how a reader restores them (the
formulas of the scalar case, Förstner's lecture notes ch. 6, (6.48), (6.53), (6.26);
``schemas.result.expand_columns`` implements them)."""


_POW10 = 10.0 ** np.arange(23)           # exact powers of ten


def significant(a, digits: int = COLUMN_DIGITS) -> np.ndarray:
    """``a`` rounded to ``digits`` significant decimal digits (vectorised: the scaled value
    rounded to an integer, divided by an exact power of ten, so the result is the double
    nearest to the rounded decimal and JSON writes at most ``digits`` digits). NaN stays NaN;
    magnitudes outside [10^(digits − 23), 10^(digits − 1)) keep full precision."""
    a = np.asarray(a, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.log10(np.abs(a))
        np.floor(q, out=q)
        np.subtract(digits - 1, q, out=q)
        if a.size and np.min(q) >= 0 and np.max(q) <= 22:   # all in range (NaN: not)
            scale = _POW10[q.astype(np.int64)]
            y = a * scale
            np.round(y, out=y)
            y /= scale
            return y
        ok = (q >= 0) & (q <= 22)
    k = np.where(ok, q, 0.0).astype(np.int64)
    scale = _POW10[k]
    y = a * scale
    np.round(y, out=y)
    y /= scale
    return np.where(ok, y, a)


def _close(derived: np.ndarray, actual: np.ndarray, rtol: float) -> bool:
    with np.errstate(invalid="ignore"):
        return bool(np.all((np.isnan(derived) & np.isnan(actual))
                           | (np.abs(derived - actual) <= rtol * np.abs(actual))))


NUMERIC_FIELDS = ("residual", "redundancy_number", "redundancy_number_min",
                  "test_statistic", "p_value", "estimated_error", "mdb", "sensitivity", "influence",
                  "sensitivity_of_interest", "influence_of_interest")


def _numbers(v) -> np.ndarray | None:
    """A numeric column as a float array (null → NaN), None when ragged (groups of several)."""
    try:
        a = np.asarray([np.nan if x is None else x for x in v] if isinstance(v, list) else v,
                       dtype=float)
    except (TypeError, ValueError):
        return None
    return a if a.ndim == 1 else None


def compact_columns(cols: dict[str, Any], delta0: float | None,
                    chi2_critical: float | None) -> dict[str, Any]:
    """The columns object of ``layout: columns``: numbers to ``COLUMN_DIGITS`` significant
    digits, fields that are derivable from the others left out and named in ``derived``
    (``DERIVED``: checked on the numbers sent, so a reader's derivation agrees to
    ``DERIVED_RTOL``, p-values to ``P_VALUE_RTOL``), fields whose entries are all equal given
    once in ``equal``; ``count``: the number of groups. ``delta0`` and ``chi2_critical`` (χ²₁
    critical value) are the constants the derivations need."""
    a = {k: _numbers(cols[k]) for k in NUMERIC_FIELDS if k in cols}
    every = isinstance(cols["group"], range)             # 0 … G − 1, not materialised
    group = np.arange(len(cols["group"])) if every else np.asarray(cols["group"], np.int64)
    n = group.size
    try:
        idx = np.asarray(cols["indices"], dtype=np.int64).reshape(n, -1)
    except (TypeError, ValueError):
        idx = None
    scalar = idx is not None and idx.shape[1] == 1 and all(
        a.get(k) is not None for k in ("residual", "estimated_error"))
    rounded: dict[str, np.ndarray] = {}

    def r(name):
        if name not in rounded:
            rounded[name] = significant(a[name])
        return rounded[name]

    out: dict[str, Any] = {}
    derived: dict[str, str] = {}

    def derive(name, value, rtol=DERIVED_RTOL):
        if a.get(name) is not None and _close(value, a[name], rtol):
            derived[name] = DERIVED[name]

    if every or np.array_equal(group, np.arange(n)):
        derived["group"] = DERIVED["group"]
    else:
        out["group"] = group
    if scalar and np.array_equal(idx[:, 0], group):
        derived["indices"] = DERIVED["indices"]
    else:
        out["indices"] = idx if scalar else cols["indices"]
    if a.get("redundancy_number") is not None:
        derive("redundancy_number_min", a["redundancy_number"])
    flags = {k: _flags(cols[k]) for k in ("outlier", "available") if cols.get(k) is not None}
    with np.errstate(divide="ignore", invalid="ignore"):
        if scalar and delta0:
            z = r("test_statistic")
            rmin = r("redundancy_number" if "redundancy_number_min" in derived
                     else "redundancy_number_min")
            derive("p_value", special.erfc(np.abs(z) / np.sqrt(2.0)), P_VALUE_RTOL)
            derive("estimated_error", z * r("mdb") / delta0)
            derive("sensitivity", np.where(rmin > 0, np.sqrt((1.0 - rmin) / rmin), np.nan))
        if delta0:
            for k, base in (("influence", "sensitivity"),
                            ("influence_of_interest", "sensitivity_of_interest")):
                if a.get(base) is not None and k in a:
                    derived[k] = DERIVED[k]
        if scalar and chi2_critical is not None and flags.get("outlier") is not None:
            z = r("test_statistic")
            value, known = flags["outlier"]
            tested = np.isfinite(z)
            if np.array_equal(tested, known) and np.array_equal(
                    (z * z > chi2_critical)[tested], value[tested]):
                derived["outlier"] = DERIVED["outlier"]
    equal: dict[str, Any] = {}
    for k, v in cols.items():
        if k in derived or k in ("group", "indices"):
            continue
        if a.get(k) is not None:
            out[k] = r(k)
        elif k in flags and flags[k] is not None:
            value, known = flags[k]
            if n and known.all() and (value == value[0]).all():
                equal[k] = bool(value[0])
            elif n and not known.any():
                equal[k] = None
            else:
                out[k] = [bool(x) if y else None for x, y in zip(value.tolist(), known.tolist(),
                                                                 strict=True)]
        elif k == "reason" and (v is None or all(x is None for x in v)):
            equal[k] = None
        else:
            out[k] = v
    out["derived"] = derived
    out["equal"] = equal
    out["count"] = n
    out["delta0"] = None if delta0 is None else float(delta0)
    out["chi2_critical"] = None if chi2_critical is None else float(chi2_critical)
    return out


DIAGNOSTIC_FIELDS = ("group", "indices", "residual", "redundancy_number", "redundancy_number_min",
                     "test_statistic", "p_value", "estimated_error", "mdb", "sensitivity",
                     "influence", "outlier", "available", "reason")


def _rows(cols: dict[str, list]) -> list[dict[str, Any]]:
    if "sensitivity_of_interest" not in cols:      # dict literals: 2× faster than dict(zip())
        return [{"group": g, "indices": i, "residual": v, "redundancy_number": r,
                 "redundancy_number_min": rm, "test_statistic": z, "p_value": p,
                 "estimated_error": e, "mdb": m, "sensitivity": s, "influence": f,
                 "outlier": o, "available": a, "reason": why}
                for g, i, v, r, rm, z, p, e, m, s, f, o, a, why
                in zip(*cols.values(), strict=True)]
    return [{"group": g, "indices": i, "residual": v, "redundancy_number": r,
             "redundancy_number_min": rm, "test_statistic": z, "p_value": p,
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
    doc["diagnostics"] = shaped_rows(rows, which, layout, doc.get("test_levels"))
    if layout == "columns":
        compact_answer(doc)
    return doc


def shaped_rows(rows: list[dict[str, Any]], which: str, layout: str,
                levels: dict[str, Any] | None) -> list[dict[str, Any]] | dict[str, Any]:
    """Diagnostics rows reduced to ``which`` groups, as rows or as a compact columns object
    (``levels``: the answer's ``test_levels``, for δ0 and the χ²₁ critical value)."""
    if which == "none":
        rows = []
    elif which == "flagged":
        rows = [r for r in rows if r.get("outlier")]
    if layout != "columns":
        return rows
    keys = list(rows[0]) if rows else list(DIAGNOSTIC_FIELDS)
    levels = levels or {}
    crit = (levels.get("critical_values") or {}).get("1")
    return compact_columns({k: [r.get(k) for r in rows] for k in keys},
                           levels.get("delta0"), crit)


def record_columns(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Rows of any answer list (points, observations) → one columns object of the same
    conventions as the diagnostics' (``schemas.result.RecordColumns``): one array per field
    (entry k of every array belongs to row k), a field whose rows all hold dicts as a nested
    columns object, fields whose entries are all equal given once in ``equal``, fields that
    some rows lack named in ``absent`` (their nulls stand for the missing key); ``count``:
    the number of rows. Numbers are sent as they are (estimates keep full precision)."""
    n = len(rows)
    keys: dict[str, None] = {}
    for row in rows:
        for k in row:
            keys.setdefault(k)
    cols = {k: [row.get(k) for row in rows] for k in keys}
    absent = [k for k in keys if any(k not in row for row in rows)]
    return columns_object(cols, n, absent)


def columns_object(cols: dict[str, Any], n: int, absent: list[str] | tuple = ()
                   ) -> dict[str, Any]:
    """``cols`` (field → list or numpy array of ``n`` entries; None for a missing value)
    compacted as ``record_columns`` describes."""
    out: dict[str, Any] = {}
    equal: dict[str, Any] = {}
    for k, v in cols.items():
        if isinstance(v, np.ndarray):
            with np.errstate(invalid="ignore"):
                same = n > 0 and v.ndim >= 1 and bool(np.all(v == v[0]))
            if same:
                equal[k] = column(v[0])
            else:
                out[k] = v
            continue
        first = v[0] if n else None
        if n and all(isinstance(x, dict) for x in v):
            out[k] = record_columns(v)
        elif n and all(type(x) is type(first) and x == first for x in v):
            equal[k] = first
        else:
            out[k] = v
    out["count"] = n
    out["equal"] = equal
    out["absent"] = list(absent)
    out["derived"] = {}
    return out


def compact_answer(doc: dict[str, Any]) -> dict[str, Any]:
    """The top level of a ``layout: columns`` answer: ``fitted`` left out (null: it is
    observed + ``residuals``), and ``residuals`` too (null) when the diagnostics' ``residual``
    column holds them, every group a single observation in order."""
    cols = doc.get("diagnostics")
    doc["fitted"] = None
    res = doc.get("residuals")
    if isinstance(cols, dict) and res is not None and "residual" in cols and \
            {"group", "indices"} <= set(cols.get("derived", {})):
        v = np.asarray(cols["residual"], dtype=float)
        full = np.asarray([np.nan if x is None else x for x in res]
                          if isinstance(res, list) else res, dtype=float)
        if v.shape == full.shape and np.array_equal(v, significant(full), equal_nan=True):
            doc["residuals"] = None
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


def _iteration(step: dict[str, Any]) -> dict[str, Any]:
    """An engine iteration record as answered: its ``step`` is `step_kind` when it names the
    kind of step (Gauss–Helmert), `step_length` when it is the length taken (networks)."""
    if "step" not in step:
        return step
    kind = "step_kind" if isinstance(step["step"], str) else "step_length"
    return {(kind if k == "step" else k): v for k, v in step.items()}


def extension_members(extra: dict[str, Any]) -> dict[str, Any]:
    """An engine error's extension members as answered (its `history` as iterations are)."""
    if isinstance(extra.get("history"), list):
        return {**extra, "history": [_iteration(h) if isinstance(h, dict) else h
                                     for h in extra["history"]]}
    return extra


def convergence(conv: Convergence | None) -> dict[str, Any] | None:
    if conv is None:
        return None
    return {"converged": bool(conv.converged), "iterations": int(conv.iterations),
            "method": conv.method, "criterion": getattr(conv, "criterion", ""),
            "history": json_safe([_iteration(h) for h in conv.history])}


def estimation(result: EstimationResult, *, which: str = "all",
               layout: str = "rows") -> dict[str, Any]:
    """The full response document of an estimation endpoint; ``which`` / ``layout``: the
    diagnostics asked for (``options.diagnostics`` / ``options.layout``)."""
    doc: dict[str, Any] = {
        "parameters": {"names": list(result.parameter_names), "values": column(result.values),
                       "std": column(result.std), "std_empirical": column(result.std_empirical)},
        "covariance": {"theoretical": column(result.covariance_theoretical),
                       "empirical": column(result.covariance_empirical)},
        "fitted": None if layout == "columns" else column(result.fitted),
        "residuals": np.asarray(result.residuals, dtype=float) if layout == "columns" else
        column(result.residuals),
        "variance_factor": variance_factor(result.variance_factor),
        "diagnostics": diagnostics(result.diagnostics, which, layout),
        "summary": summary(result.summary),
        "convergence": convergence(result.convergence),
        "test_levels": test_levels(result.diagnostics),
    }
    if result.geometry is not None:
        from .documents.catalog import model_geometry_document
        doc["geometry"] = model_geometry_document(result.geometry)
    return compact_answer(doc) if layout == "columns" else doc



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


def _prior_estimate(e, names) -> dict[str, Any] | None:
    """An estimate of the prior's parameters as an ``Estimate`` (schemas/result.py)."""
    if e is None:
        return None
    std = np.sqrt(np.clip(np.diag(e.covariance_theoretical), 0.0, None))
    emp = e.covariance_empirical
    return {"names": list(names), "values": column(e.values), "std": column(std),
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
        "posterior": _prior_estimate(c.posterior, c.parameters),
        "data_only": _prior_estimate(c.data_only, c.parameters),
        "data_only_reason": c.data_only_reason,
        "test": test, "verdict": c.verdict, "message": c.message}

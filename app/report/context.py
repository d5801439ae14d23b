"""What the report shows, taken from a response document (any estimation endpoint): the verdict,
the variance factor test, the parameters, the summary of extremes (Förstner's Example 6.4.24), the
per-group diagnostics (Förstner's Fig. 6.2), the geometry and the strategy reports. Every
field may be missing (design documents, hand-made results): the report shows what there is."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

MAX_ROWS = 300
"""Rows of the per-observation table: every flagged group and the first others up to this."""

EXTREMES = [
    ("max_residual", "largest |residual|", "v"),
    ("min_redundancy_number", "smallest redundancy number", "r ≥ 0.1"),
    ("max_test_statistic", "largest test statistic", "test not rejected"),
    ("max_mdb", "largest minimal detectable bias", "∇₀l"),
    ("max_sensitivity", "largest sensitivity factor", "μ ≤ 10"),
    ("max_sensitivity_of_interest", "largest sensitivity (parameters of interest)", "μ ≤ 10"),
]

REDUNDANCY_MIN = 0.1
SENSITIVITY_MAX = 10.0


@dataclass
class Row:
    group: Any
    indices: str
    residual: Any
    redundancy: Any
    test_statistic: Any
    p_value: Any
    estimated_error: Any
    mdb: Any
    sensitivity: Any
    status: str
    css: str


@dataclass
class Removal:
    group: int
    how: str
    test_statistic: Any
    p_value: Any
    detail: str


@dataclass
class Context:
    verdict: str = "unknown"
    messages: list[str] = field(default_factory=list)
    variance_factor: dict | None = None
    parameters: list[dict] = field(default_factory=list)
    summary: list[dict] = field(default_factory=list)
    test_levels: dict | None = None
    rows: list[Row] = field(default_factory=list)
    n_groups: int = 0
    n_flagged: int = 0
    removals: list[Removal] = field(default_factory=list)
    geometry: list[dict] = field(default_factory=list)
    convergence: dict | None = None
    redundancy: Any = None
    strategies: dict[str, Any] = field(default_factory=dict)


def _list(value: Any) -> list:
    return value if isinstance(value, list) else []


def as_dict(value: Any) -> dict:
    return value if isinstance(value, dict) else {}


_dict = as_dict


def _finite(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if np.isfinite(f) else None


def parameter_rows(doc: dict) -> list[dict]:
    p = _dict(doc.get("parameters"))
    names = _list(p.get("names"))
    cols = {k: _list(p.get(k)) for k in ("values", "std", "std_empirical")}
    return [{"name": n, **{k: (c[i] if i < len(c) else None) for k, c in cols.items()}}
            for i, n in enumerate(names)]


def removals(doc: dict) -> list[Removal]:
    """Groups the strategy took out of the final estimate (snooping, robust, RANSAC)."""
    out = []
    for r in _list(_dict(doc.get("outliers")).get("removed")):
        out.append(Removal(r.get("group"), f"removed by data snooping (round "
                                           f"{r.get('iteration')})",
                           r.get("test_statistic"), r.get("p_value"),
                           "estimated error " + _fmt(r.get("estimated_error"))))
    for r in _list(_dict(doc.get("robust")).get("excluded")):
        out.append(Removal(r.get("group"), "excluded by robust estimation",
                           r.get("test_statistic"), r.get("p_value"), str(r.get("reason", ""))))
    for r in _list(_dict(doc.get("ransac")).get("rejected")):
        out.append(Removal(r.get("point"), "rejected by RANSAC",
                           r.get("test_statistic"), r.get("p_value"),
                           "distance " + _fmt(r.get("distance")) + " σ"))
    return [r for r in out if isinstance(r.group, int)]


def _fmt(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    f = _finite(v)
    return "—" if f is None else f"{f:.4g}"


def _status(d: dict) -> tuple[str, str]:
    if d.get("outlier") is True:
        return "outlier: test rejects", "flagged"
    if d.get("available") is False:
        return str(d.get("reason") or "not testable"), "weak"
    r, s = _finite(d.get("redundancy_min", d.get("redundancy"))), _finite(d.get("sensitivity"))
    notes = []
    if r is not None and r < REDUNDANCY_MIN:
        notes.append(f"redundancy < {REDUNDANCY_MIN:g}")
    if s is not None and s > SENSITIVITY_MAX:
        notes.append(f"sensitivity > {SENSITIVITY_MAX:g}")
    return ("; ".join(notes), "weak") if notes else ("ok", "")


def observation_rows(diagnostics: list[dict], removed: list[Removal]) -> tuple[list[Row], int]:
    """Table rows: all flagged / removed groups, then the others in order, at most
    ``MAX_ROWS``; and the number of flagged groups."""
    rows, flagged = [], 0
    for d in diagnostics:
        status, css = _status(d)
        flagged += css == "flagged"
        idx = _list(d.get("indices"))
        rows.append(Row(d.get("group"), ", ".join(str(i) for i in idx[:6])
                        + (" …" if len(idx) > 6 else ""), d.get("residual"),
                        d.get("redundancy"), d.get("test_statistic"), d.get("p_value"),
                        d.get("estimated_error"), d.get("mdb"), d.get("sensitivity"),
                        status, css))
    for r in removed:
        rows.append(Row(r.group, "", None, None, r.test_statistic, r.p_value, None, None, None,
                        f"{r.how}: {r.detail}", "flagged"))
        flagged += 1
    if len(rows) > MAX_ROWS:
        first = [r for r in rows if r.css == "flagged"][:MAX_ROWS]
        rest = [r for r in rows if r.css != "flagged"][:MAX_ROWS - len(first)]
        rows = sorted(first + rest, key=lambda r: (r.group if isinstance(r.group, int)
                                                    else -1))
    else:
        rows.sort(key=lambda r: r.group if isinstance(r.group, int) else -1)
    return rows, flagged


def summary_rows(summary: dict) -> list[dict]:
    out = []
    for key, label, rule in EXTREMES:
        e = summary.get(key)
        if not isinstance(e, dict):
            continue
        out.append({"label": label, "value": e.get("value"), "at": e.get("at"),
                    "threshold": e.get("threshold"), "rule": rule,
                    "acceptable": e.get("acceptable")})
    return out


def geometry_rows(doc: dict) -> list[dict]:
    """Per representation of ``geometry``: its quantities with value and both standard
    deviations, and its description."""
    out = []
    for name, block in _dict(doc.get("geometry")).items():
        if not isinstance(block, dict):
            continue
        quantities = [{"name": q, "value": v.get("value"), "std": v.get("std"),
                       "std_empirical": v.get("std_empirical")}
                      for q, v in block.items()
                      if isinstance(v, dict) and "value" in v and "std" in v]
        if quantities:
            out.append({"name": name, "quantities": quantities,
                        "representation": str(block.get("representation") or "")})
    return out


def _test_levels(value: Any) -> dict | None:
    levels = _dict(value)
    if not levels:
        return None
    return {**levels, "alpha_by_dimension": _dict(levels.get("alpha_by_dimension")),
            "critical_values": _dict(levels.get("critical_values"))}


def build(doc: dict) -> Context:
    summary = _dict(doc.get("summary"))
    diagnostics = [d for d in _list(doc.get("diagnostics")) if isinstance(d, dict)]
    removed = removals(doc)
    rows, flagged = observation_rows(diagnostics, removed)
    strategies = {k: doc[k] for k in ("outliers", "robust", "ransac", "variance_components",
                                      "priors") if isinstance(doc.get(k), dict)}
    return Context(
        verdict=str(summary.get("verdict") or "unknown"),
        messages=[str(m) for m in _list(summary.get("messages"))],
        variance_factor=doc.get("variance_factor") if isinstance(doc.get("variance_factor"),
                                                                 dict) else None,
        parameters=parameter_rows(doc), summary=summary_rows(summary),
        test_levels=_test_levels(doc.get("test_levels")),
        rows=rows, n_groups=len(diagnostics) + len(removed), n_flagged=flagged,
        removals=removed, geometry=geometry_rows(doc),
        convergence=_dict(doc.get("convergence")) or None, redundancy=doc.get("redundancy"),
        strategies=strategies)

"""What the report shows, taken from a response document (any estimation endpoint): the verdict,
the variance factor test, the parameters, the summary of extremes (Förstner's Example 6.4.24), the
per-group diagnostics (Förstner's Fig. 6.2), the geometry and the strategy reports. Every
field may be missing (design documents, hand-made results): the report shows what there is."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from schemas.result import diagnostic_rows
from schemas.units import ReportUnits

MAX_ROWS = 300
"""Rows of the per-observation table: every flagged group and the first others up to this."""

EXTREMES = [
    ("max_residual", "largest |residual|", "v"),
    ("min_redundancy_number", "smallest redundancy number", "r ≥ 0.1"),
    ("max_test_statistic", "largest test statistic", "test not rejected"),
    ("max_mdb", "largest minimal detectable bias", "∇₀l"),
    ("max_sensitivity", "largest sensitivity factor", "μ ≤ 10"),
    ("max_sensitivity_of_interest", "largest sensitivity (parameters of interest)", "μ ≤ 10"),
    ("max_influence", "largest influence δ0·μ (σ of a parameter function)", "δ0·μ ≤ 10·δ0"),
]

REDUNDANCY_MIN = 0.1
SENSITIVITY_MAX = 10.0
CONFIDENCE = 0.95
"""Probability of the parameters' confidence intervals."""


@dataclass
class Row:
    group: Any
    indices: str
    residual: Any
    redundancy_number: Any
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
    n_observations: int | None = None
    n_unknowns: int | None = None
    sigma0: float | None = None
    spread: str | None = None
    units: ReportUnits = field(default_factory=ReportUnits)
    """``options.units`` of the request (labels shown next to the values; none without it)."""
    unit_notes: list[str] = field(default_factory=list)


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


def _interval(value: Any, std: Any, k: float | None) -> list[float] | None:
    v, s = _finite(value), _finite(std)
    return None if v is None or s is None or k is None else [v - k * s, v + k * s]


def interval_factors(redundancy: Any) -> tuple[float, float | None]:
    """Half-width factors of the two-sided ``CONFIDENCE`` intervals: the normal quantile with
    the theoretical σ (σ0 known) and Student's t with R degrees of freedom with the empirical
    σ̂ (σ0 estimated from R; what statsmodels and lmfit report); None without redundancy."""
    q = 0.5 + CONFIDENCE / 2
    r = _finite(redundancy)
    return float(stats.norm.ppf(q)), (float(stats.t.ppf(q, r)) if r and r > 0 else None)


def parameter_rows(doc: dict, units: ReportUnits | None = None) -> list[dict]:
    """Name, value, both std, both intervals and the unit (None without one) per
    parameter."""
    units = units or ReportUnits()
    p = _dict(doc.get("parameters"))
    names = _list(p.get("names"))
    cols = {k: _list(p.get(k)) for k in ("values", "std", "std_empirical")}
    k_theoretical, k_empirical = interval_factors(_dict(doc.get("variance_factor"))
                                                  .get("redundancy"))
    rows = [{"name": n, **{k: (c[i] if i < len(c) else None) for k, c in cols.items()}}
            for i, n in enumerate(names)]
    for r in rows:
        r["interval"] = _interval(r["values"], r["std"], k_theoretical)
        r["interval_empirical"] = _interval(r["values"], r["std_empirical"], k_empirical)
        r["unit"] = units.parameter(r["name"])
    return rows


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
    r = _finite(d.get("redundancy_number_min", d.get("redundancy_number")))
    s = _finite(d.get("sensitivity"))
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
                        d.get("redundancy_number"), d.get("test_statistic"), d.get("p_value"),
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


def test_threshold(levels: dict | None, dimension: int) -> float | None:
    """The critical value in the unit of the test statistic: a group of dimension d is
    rejected when its statistic sqrt(X/d) exceeds sqrt(χ²_d critical value / d) (3.29 for a
    scalar at α = 0.001), the ``test_levels.critical_values`` being those of X."""
    c = _finite(_dict(_dict(levels).get("critical_values")).get(str(dimension)))
    return None if c is None or c < 0 else float(np.sqrt(c / dimension))


def _dimension(d: dict) -> int:
    v = d.get("residual")
    return len(v) if isinstance(v, list) and v else 1


OBSERVATION_UNIT = frozenset({"max_residual", "max_mdb"})
"""Extremes in the unit of the observations (the others are ratios or in units of σ)."""


def summary_rows(summary: dict, levels: dict | None = None,
                 diagnostics: list[dict] | None = None,
                 units: ReportUnits | None = None) -> list[dict]:
    out = []
    observation_unit = (units or ReportUnits()).observations
    by_group = {d.get("group"): d for d in diagnostics or []}
    for key, label, rule in EXTREMES:
        e = summary.get(key)
        if not isinstance(e, dict):
            continue
        threshold = e.get("threshold")
        if key == "max_test_statistic" and threshold is None:
            at = by_group.get(e.get("at"))
            dims = list(_dict(_dict(levels).get("critical_values")))
            dim = _dimension(at) if at else (int(dims[0]) if len(dims) == 1 else None)
            threshold = test_threshold(levels, dim) if dim else None
            rule = "√(X/d) ≤ √(χ²_d critical value / d)" if threshold is not None else rule
        out.append({"label": label, "value": e.get("value"), "at": e.get("at"),
                    "threshold": threshold, "rule": rule, "acceptable": e.get("acceptable"),
                    "unit": observation_unit if key in OBSERVATION_UNIT else None})
    return out


def spread_note(diagnostics: list[dict], strategies: dict) -> str | None:
    """When several groups are rejected and no strategy ran: one blunder spreads into the
    residuals of the others (v = −R e: an error in one observation moves every residual its
    redundancy matrix couples to it), so test one group at a time."""
    rejected = [d for d in diagnostics if d.get("outlier") is True]
    if len(rejected) < 2 or strategies:
        return None
    worst = max(rejected, key=lambda d: abs(_finite(d.get("test_statistic")) or 0.0))
    return (f"{len(rejected)} groups are rejected. A single blunder spreads into the "
            "residuals of the observations it is coupled to, so several tests can reject "
            f"because of one error: the largest test statistic, at group {worst.get('group')} "
            f"({_fmt(worst.get('test_statistic'))}), is the first suspect. Re-run with "
            '"options": {"outliers": "snooping"} (data snooping removes one group at a time '
            "and tests again) to see which groups remain rejected.")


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


def unit_notes(units: ReportUnits, doc: dict) -> list[str]:
    """What the report says about units it could not place (a misspelt parameter name)."""
    names = _list(_dict(doc.get("parameters")).get("names"))
    unknown = units.unknown(names)
    if not unknown or not names:
        return []
    return [f"options.units.parameters names {', '.join(repr(n) for n in unknown)}, which "
            f"{'is not a parameter' if len(unknown) == 1 else 'are not parameters'} of this "
            f"answer ({', '.join(str(n) for n in names)}): shown without a unit."]


def build(doc: dict, units: ReportUnits | None = None) -> Context:
    """The report's content of response document ``doc``; ``units`` from the request."""
    units = units or ReportUnits()
    summary = _dict(doc.get("summary"))
    diagnostics = [d for d in diagnostic_rows(doc.get("diagnostics")) if isinstance(d, dict)]
    removed = removals(doc)
    rows, flagged = observation_rows(diagnostics, removed)
    strategies = {k: doc[k] for k in ("outliers", "robust", "ransac", "variance_components",
                                      "priors") if isinstance(doc.get(k), dict)}
    vf = _dict(doc.get("variance_factor"))
    fitted = doc.get("fitted")
    n_obs = (len(fitted) if isinstance(fitted, list)
             else sum(len(_list(d.get("indices"))) for d in diagnostics) or None)
    estimate = _finite(vf.get("estimate"))
    return Context(
        n_observations=n_obs,
        n_unknowns=len(_list(_dict(doc.get("parameters")).get("names"))) or None,
        sigma0=float(np.sqrt(estimate)) if estimate is not None and estimate >= 0 else None,
        spread=spread_note(diagnostics, strategies),
        verdict=str(summary.get("verdict") or "unknown"),
        messages=[str(m) for m in _list(summary.get("messages"))],
        variance_factor=doc.get("variance_factor") if isinstance(doc.get("variance_factor"),
                                                                 dict) else None,
        parameters=parameter_rows(doc, units),
        summary=summary_rows(summary, _dict(doc.get("test_levels")), diagnostics, units),
        units=units, unit_notes=unit_notes(units, doc),
        test_levels=_test_levels(doc.get("test_levels")),
        rows=rows, n_groups=len(diagnostics) + len(removed), n_flagged=flagged,
        removals=removed, geometry=geometry_rows(doc),
        convergence=_dict(doc.get("convergence")) or None, redundancy=doc.get("redundancy"),
        strategies=strategies)

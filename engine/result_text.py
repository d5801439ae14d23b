"""The text summary of an ``EstimationResult`` (``result.summary_text()``, ``print(result)``):
what the HTML quality report shows, as a terminal page in the manner of statsmodels'
``summary()``: the key figures, the variance factor test, the parameters with both standard
deviations and confidence intervals, the extremes of the self-diagnosis against their
thresholds (the summary box of Förstner's lecture notes, Example 6.4.24) and the flagged
observation groups (ch. 6)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import stats

if TYPE_CHECKING:
    from .result import EstimationResult, Extreme

WIDTH = 78

EXTREMES = (
    ("max_residual", "largest |residual|"),
    ("min_redundancy_number", "smallest redundancy number"),
    ("max_test_statistic", "largest test statistic"),
    ("max_mdb", "largest minimal detectable bias"),
    ("max_sensitivity", "largest sensitivity factor"),
    ("max_sensitivity_of_interest", "largest sensitivity (of interest)"),
    ("max_influence", "largest influence δ0·μ"),
)


def _num(x: Any, digits: int = 6) -> str:
    if x is None:
        return "–"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    f = float(x)
    return f"{f:.{digits}g}" if math.isfinite(f) else "–"


def _table(rows: Sequence[Sequence[str]], right: int = 1) -> list[str]:
    """Columns padded to their widest cell; columns from ``right`` on right-aligned."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  ".join(c.rjust(w) if i >= right else c.ljust(w)
                      for i, (c, w) in enumerate(zip(r, widths, strict=True))).rstrip()
            for r in rows]


def _rule(title: str) -> str:
    return f"── {title} " + "─" * max(3, WIDTH - len(title) - 4)


def interval_factors(redundancy: int, confidence: float) -> tuple[float, float | None]:
    """Half-widths in σ of the two-sided intervals: normal quantile (σ0 known) and Student's t
    with R degrees of freedom (σ0 estimated from R; None without redundancy)."""
    q = 0.5 + confidence / 2
    return float(stats.norm.ppf(q)), (float(stats.t.ppf(q, redundancy)) if redundancy > 0
                                      else None)


def _key_figures(r: EstimationResult) -> list[str]:
    vf = r.variance_factor
    groups = r.diagnostics.n_groups if r.diagnostics is not None else None
    s0 = math.sqrt(vf.estimate) if vf.estimate is not None and vf.estimate >= 0 else None
    n = int(np.asarray(r.residuals).size)
    lines = [f"observations N = {n}" + (f" in G = {groups} groups" if groups else "")
             + f", unknowns U = {len(r.parameter_names)}, redundancy R = {vf.redundancy}",
             f"σ̂0 = {_num(s0, 4)} (σ̂0² = {_num(vf.estimate, 4)}), verdict: {r.summary.verdict}"]
    model = getattr(r.geometry, "model", None)
    if model:
        lines.insert(0, f"model: {model}")
    if r.convergence is not None:
        c = r.convergence
        state = "converged" if c.converged else "NOT converged"
        lines.append(f"{c.method or 'iteration'}: {state} after {c.iterations} iteration(s)"
                     + (f" ({c.criterion})" if c.criterion else ""))
    lines += [f"  {m}" for m in r.summary.messages]
    return lines


def _variance_factor(r: EstimationResult) -> list[str]:
    vf = r.variance_factor
    lines = [f"Ω = vᵀWv = {_num(vf.omega)}, R = {vf.redundancy}, σ̂0² = Ω/R = "
             f"{_num(vf.estimate)}"]
    t = vf.test
    if t is None:
        lines.append(f"not testable: {vf.reason or 'no redundancy'}")
    else:
        lines.append(f"test of σ0² = 1: σ̂0² ~ {t.distribution}, non-rejection region "
                     f"[{_num(t.lower, 5)}, {_num(t.upper, 5)}] at α = {_num(t.alpha, 3)}, "
                     f"p = {_num(t.p_value, 4)}: "
                     + ("accepted" if t.accepted else "REJECTED (the stated precision does "
                                                      "not fit the data)"))
    return lines


def _parameters(r: EstimationResult, confidence: float) -> list[str]:
    k_n, k_t = interval_factors(r.variance_factor.redundancy, confidence)
    std, emp = r.std, r.std_empirical
    pct = f"{confidence:.0%}"
    rows = [["parameter", "value", "std (σ0=1)", "std (σ̂0)", f"{pct} interval (normal)",
             f"{pct} interval (t_R)"]]
    for i, name in enumerate(r.parameter_names):
        x = float(r.values[i])
        e = None if emp is None else float(emp[i])
        rows.append([name, _num(x, 10), _num(std[i], 5), _num(e, 5),
                     f"[{_num(x - k_n * std[i], 7)}, {_num(x + k_n * std[i], 7)}]",
                     f"[{_num(x - k_t * e, 7)}, {_num(x + k_t * e, 7)}]"
                     if k_t is not None and e is not None else "–"])
    note = (f"intervals: value ± {k_n:.4g}·std (σ0 known)"
            + (f", value ± t_{r.variance_factor.redundancy} = {k_t:.4g}·std(σ̂0) "
               "(σ0 estimated)" if k_t is not None else ""))
    return [*_table(rows), note]


def _threshold(key: str, e: Extreme, r: EstimationResult) -> float | None:
    """The threshold in the unit of the quantity: for the largest test statistic
    √(χ²_d critical value / d) of the group it is at."""
    if e.threshold is not None or key != "max_test_statistic" or e.at is None \
            or r.diagnostics is None:
        return e.threshold
    d = int(r.diagnostics.groups.dimension[e.at])
    c = r.diagnostics.critical_values.get(d)
    return None if c is None else math.sqrt(c / d)


def _extremes(r: EstimationResult) -> list[str]:
    rows = [["self-diagnosis", "value", "at group", "threshold", "acceptable"]]
    for key, label in EXTREMES:
        e = getattr(r.summary, key, None)
        if e is None or e.value is None:
            continue
        rows.append([label, _num(e.value), _num(e.at), _num(_threshold(key, e, r)),
                     "–" if e.acceptable is None else ("yes" if e.acceptable else "NO")])
    out = _table(rows) if len(rows) > 1 else []
    d = r.diagnostics
    if d is not None and d.critical_values:
        out.append(f"test levels: δ0 = {d.delta0:.4g}; " + "; ".join(
            f"d = {k}: α = {d.alpha_by_dimension.get(k, float('nan')):.3g}, rejected above "
            f"{math.sqrt(c / k):.4g}" for k, c in sorted(d.critical_values.items())))
    return out


def _flagged(r: EstimationResult, max_rows: int) -> list[str]:
    d = r.diagnostics
    if d is None:
        return ["no per-group diagnostics"]
    flagged = np.flatnonzero(d.outlier)
    flagged = flagged[np.argsort(-np.abs(d.test_statistic[flagged]), kind="stable")]
    untested = np.flatnonzero(~d.available)
    lines = [f"flagged groups (the outlier test rejects): {flagged.size or 'none'} of "
             f"{d.n_groups}" + (", largest test statistic first" if flagged.size > 1 else "")]
    if flagged.size:
        rows = [["group", "observations", "residual v", "test statistic", "p-value",
                 "estimated error", "MDB"]]
        for g in flagged[:max_rows]:
            a, b = d.groups.offsets[g], d.groups.offsets[g + 1]
            members = d.groups.members(int(g))
            rows.append([str(g), _list(members, 0), _list(d.residual[a:b], 5),
                         _num(d.test_statistic[g], 4), _num(d.p_value[g], 3),
                         _list(d.estimated_error[a:b], 5), _num(d.mdb[g], 4)])
        lines += _table(rows)
        if flagged.size > max_rows:
            lines.append(f"… and {flagged.size - max_rows} more")
        if flagged.size > 1:
            lines.append("several groups rejected: one blunder spreads into the residuals it "
                         "is coupled to; test one group at a time (data snooping)")
    if untested.size:
        shown = ", ".join(str(g) for g in untested[:max_rows])
        lines.append(f"groups without a test (no redundancy): {shown}"
                     + (" …" if untested.size > max_rows else ""))
    return lines


def _list(values: np.ndarray, digits: int) -> str:
    v = np.asarray(values).ravel()
    if digits == 0:
        text = ", ".join(str(int(x)) for x in v[:6]) + (" …" if v.size > 6 else "")
        return text if v.size == 1 else f"[{text}]"
    return _num(v[0], digits) if v.size == 1 else "[" + ", ".join(_num(x, digits) for x in v) + "]"


def summary_text(result: EstimationResult, *, title: str = "estimation",
                 confidence: float = 0.95, max_rows: int = 20) -> str:
    """The result as a text page: key figures, variance factor test, parameters with
    ``confidence`` intervals, extremes with thresholds, the flagged groups (at most
    ``max_rows``)."""
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    blocks = [[_rule(f"baarda · {title}")], _key_figures(result),
              [_rule("variance factor"), *_variance_factor(result)],
              [_rule("parameters"), *_parameters(result, confidence)],
              [_rule("self-diagnosis"), *_extremes(result)],
              [_rule("observations"), *_flagged(result, max_rows)]]
    return "\n\n".join("\n".join(b) for b in blocks if b) + "\n"

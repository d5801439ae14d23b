"""Terminal summaries of response documents, after the summary box of a self-diagnosis in
Förstner's lecture notes (Example 6.4.24: σ̂0², the parameters with their standard deviations,
then maximal residual, minimal redundancy number, maximal test statistic, largest minimal
detectable bias and sensitivity factors, each with where it occurs)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from schemas.units import ReportUnits

MAX_ROWS = 20
"""At most this many flagged groups (or rejected points) are listed."""

EXTREMES = (
    ("max_residual", "maximal residual |v|"),
    ("min_redundancy_number", "minimal redundancy number"),
    ("max_test_statistic", "maximal test statistic |z|"),
    ("max_mdb", "largest minimal detectable bias"),
    ("max_sensitivity", "maximal sensitivity factor"),
    ("max_sensitivity_of_interest", "maximal sensitivity (of interest)"),
)


def num(x: Any, digits: int = 6) -> str:
    """A number with ``digits`` significant digits; ``–`` for null."""
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        return f"{x:.{digits}g}" if math.isfinite(x) else str(x)
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(num(v, digits) for v in x) + "]"
    return str(x)


def with_unit(text: str, unit: str | None) -> str:
    """A formatted number and its unit (``options.units`` of the request); none invented."""
    return f"{text} {unit}" if unit and text != "–" else text


def _label(unit: str | None) -> str:
    return f" [{unit}]" if unit else ""


OBSERVATION_UNIT = frozenset({"max_residual", "max_mdb"})
"""Extremes in the unit of the observations."""


def flag(x: bool | None) -> str:
    return "–" if x is None else ("yes" if x else "NO")


def table(rows: Sequence[Sequence[str]], indent: str = "  ") -> list[str]:
    """Left-aligned columns; the first row (the header) starts at the margin, the others
    are indented under it."""
    rows = [[rows[0][0], *rows[0][1:]], *([indent + r[0], *r[1:]] for r in rows[1:])]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
            for r in rows]


def sections(title: str, *blocks: list[str]) -> str:
    """The title rule and the non-empty blocks, separated by blank lines."""
    head = f"── baarda · {title} " if title else "── baarda "
    parts = [head + "─" * max(3, 72 - len(head))]
    for b in blocks:
        if b:
            parts.append("\n".join(b))
    return "\n\n".join(parts)


def _test_line(test: dict[str, Any] | None) -> str:
    if not test:
        return "not testable"
    verdict = "accepted" if test.get("accepted") else "REJECTED"
    return (f"{test.get('distribution', '')} test {verdict}: p = {num(test.get('p_value'), 4)},"
            f" non-rejection region [{num(test.get('lower'), 5)}, {num(test.get('upper'), 5)}]"
            f" at α = {num(test.get('alpha'), 3)}")


def _parameters(p: dict[str, Any], empirical: bool = True,
                units: ReportUnits | None = None) -> list[str]:
    names = p.get("names") or []
    if not names:               # a network: its points are the unknowns (_network_points)
        return []
    values = p.get("values") or [None] * len(names)
    std = p.get("std") or [None] * len(names)
    header = ["parameter", "value", "std (σ0² = 1)"]
    if empirical:
        header.append("std (σ̂0²)")
    rows = [header]
    emp = p.get("std_empirical") or [None] * len(names)
    for i, name in enumerate(names):
        unit = units.parameter(name) if units else None
        row = [name, with_unit(num(values[i], 8), unit), with_unit(num(std[i], 4), unit)]
        if empirical:
            row.append(with_unit(num(emp[i], 4), unit))
        rows.append(row)
    return table(rows)


def _extremes(summary: dict[str, Any], units: ReportUnits | None = None) -> list[str]:
    rows = [["self-diagnosis", "value", "at group", "threshold", "acceptable"]]
    for key, label in EXTREMES:
        e = summary.get(key)
        if not e:
            continue
        unit = units.observations if units and key in OBSERVATION_UNIT else None
        rows.append([label, with_unit(num(e.get("value")), unit), num(e.get("at")),
                     with_unit(num(e.get("threshold")), unit), flag(e.get("acceptable"))])
    return table(rows) if len(rows) > 1 else []


def _test_levels(levels: dict[str, Any] | None) -> list[str]:
    if not levels:
        return []
    crit = levels.get("critical_values") or {}
    alpha = levels.get("alpha_by_dimension") or {}
    dims = "; ".join(f"d = {d}: α = {num(alpha.get(d), 3)}, rejected when the test statistic"
                     f" > {num(_sqrt(c / int(d)) if str(d).isdigit() else None, 4)}"
                     for d, c in crit.items())
    return [f"test levels: δ0 = {num(levels.get('delta0'), 4)}; {dims}"]


def _flagged(diagnostics: Iterable[dict[str, Any]], unit: str | None = None) -> list[str]:
    rows = [["group", "observations", f"residual v{_label(unit)}", "test statistic", "p-value",
             f"estimated error{_label(unit)}", f"MDB{_label(unit)}"]]
    untested = []
    for d in diagnostics:
        if d.get("outlier"):
            rows.append([str(d.get("group")), num(d.get("indices")), num(d.get("residual"), 4),
                         num(d.get("test_statistic"), 4), num(d.get("p_value"), 3),
                         num(d.get("estimated_error"), 4), num(d.get("mdb"), 4)])
        elif d.get("available") is False:
            untested.append(str(d.get("group")))
    n = len(rows) - 1
    out = [f"flagged groups (the outlier test rejects): {n if n else 'none'}"]
    if n:
        out += table(rows[:MAX_ROWS + 1])
        if n > MAX_ROWS:
            out.append(f"  … and {n - MAX_ROWS} more (see --json)")
    if untested:
        shown = ", ".join(untested[:MAX_ROWS]) + (" …" if len(untested) > MAX_ROWS else "")
        out.append(f"groups without a test (no redundancy): {shown}")
    return out


def _removed_line(items: list[dict[str, Any]], key: str = "group") -> str:
    parts = [f"{r.get(key)} (z = {num(r.get('test_statistic'), 4)}, "
             f"p = {num(r.get('p_value'), 3)})" for r in items[:MAX_ROWS]]
    more = f", … {len(items) - MAX_ROWS} more" if len(items) > MAX_ROWS else ""
    return ", ".join(parts) + more if parts else "none"


def _reports(doc: dict[str, Any]) -> list[str]:
    out: list[str] = []
    if doc.get("outliers"):
        o = doc["outliers"]
        out.append(f"data snooping: removed groups {_removed_line(o.get('removed') or [])}; "
                   f"stopped: {o.get('stopped')}")
        for r in o.get("refused") or []:
            out.append(f"  kept group {r.get('group')}: {r.get('reason')}")
    if doc.get("robust"):
        r = doc["robust"]
        out.append(f"robust M-estimation ({r.get('norm')}, c = {num(r.get('tuning'), 4)}): "
                   f"excluded groups {_removed_line(r.get('excluded') or [])}")
    if doc.get("ransac"):
        r = doc["ransac"]
        rejected = [x for x in r.get("rejected") or [] if x.get("rejected")]
        out.append(f"RANSAC ({r.get('method')}, seed {r.get('seed')}, {r.get('iterations')} "
                   f"samples): {len(r.get('inliers') or [])} inliers; rejected points "
                   f"{_removed_line(rejected, 'point')}")
    if doc.get("variance_components"):
        vc = doc["variance_components"]
        comps = ", ".join(f"{c.get('name')}: σ̂² = {num(c.get('variance'), 4)} ± "
                          f"{num(c.get('std'), 2)}" for c in vc.get("components") or [])
        out.append(f"variance components ({vc.get('model')}): {comps}")
        out += [f"  {m}" for m in vc.get("messages") or []]
    if doc.get("priors"):
        p = doc["priors"]
        out.append(f"prior on {', '.join(p.get('parameters') or [])}: {p.get('verdict')} — "
                   f"{p.get('message')}")
    return out


def _geometry(geometry: dict[str, Any] | None) -> list[str]:
    if not geometry:
        return []
    rows = [["geometry", "value", "std (σ0² = 1)", "std (σ̂0²)"]]
    for rep, block in geometry.items():
        if not isinstance(block, dict):
            continue
        for name, q in block.items():
            if isinstance(q, dict) and "value" in q:
                rows.append([f"{rep}.{name}", num(q.get("value"), 8), num(q.get("std"), 4),
                             num(q.get("std_empirical"), 4)])
    return table(rows) if len(rows) > 1 else []


def _verdict(verdict: Any, messages: Iterable[str] | None, what: str = "") -> list[str]:
    return [f"verdict: {verdict if verdict is not None else '–'}{what}",
            *(f"  {m}" for m in messages or [])]


def _fixed(fixed: Any) -> str:
    """"yes" for a fixed point, its fixed axes ("x, y") for a partly fixed one, else ""."""
    if fixed is True:
        return "yes"
    return ", ".join(str(a) for a in fixed) if isinstance(fixed, list) else ""


def _network_points(points: list[dict[str, Any]] | None, length: str | None = None
                    ) -> list[str]:
    """A network's points: coordinates, standard deviations and the standard error ellipse
    (``length``: the unit of the coordinates, one ``options.units.parameters`` string)."""
    if not points:
        return []
    unit = _label(length)
    rows = [["point", "fixed", f"coordinates{unit}", f"std{unit}",
             f"ellipse a, b{unit}, azimuth"]]
    for p in points[:MAX_ROWS]:
        e = p.get("ellipse") or {}
        rows.append([str(p.get("name")), _fixed(p.get("fixed")),
                     num(p.get("coordinates"), 10), num(p.get("std"), 3),
                     f"{num(e.get('semi_major'), 3)}, {num(e.get('semi_minor'), 3)}, "
                     f"{num(e.get('azimuth'), 4)}" if e else "–"])
    out = table(rows)
    if len(points) > MAX_ROWS:
        out.append(f"  … and {len(points) - MAX_ROWS} more points (see --json)")
    return out


def estimation(doc: dict[str, Any], title: str = "", units: ReportUnits | None = None) -> str:
    """An estimation response (``EstimationResponse``, ``CatalogResponse``); ``units``: those
    of the request (``schemas.units.request_units``), printed next to the values."""
    s = doc.get("summary") or {}
    vf = doc.get("variance_factor") or {}
    variance = [f"estimated variance factor σ̂0² = {num(vf.get('estimate'))} "
                f"(σ̂0 = {num(_sqrt(vf.get('estimate')), 4)}), redundancy R = "
                f"{num(vf.get('redundancy'))}, Ω = vᵀWv = {num(vf.get('omega'))}",
                "  " + (_test_line(vf.get("test")) if vf.get("test")
                        else f"not testable: {vf.get('reason') or 'no redundancy'}")]
    if doc.get("convergence"):
        c = doc["convergence"]
        variance.append(f"convergence: {'converged' if c.get('converged') else 'NOT converged'}"
                        f" after {c.get('iterations')} iterations ({c.get('method')})")
    from schemas.network import network_rows  # lazily: `baarda --help` loads no pydantic
    from schemas.result import diagnostic_rows

    if "dimension" in doc:                      # a network answer in either layout
        doc = network_rows(doc)

    return sections(title, _verdict(s.get("verdict"), s.get("messages")), variance,
                    _parameters(doc.get("parameters") or {}, units=units),
                    _geometry(doc.get("geometry")),
                    _network_points(doc.get("points") if "dimension" in doc else None,
                                    units.every_parameter if units else None),
                    _extremes(s, units) + _test_levels(doc.get("test_levels")),
                    _flagged(diagnostic_rows(doc.get("diagnostics")),
                             units.observations if units else None), _reports(doc))


def design(doc: dict[str, Any], title: str = "", units: ReportUnits | None = None) -> str:
    """A design response (``DesignResponse``): precision and reliability before measuring."""
    s = doc.get("summary") or {}
    return sections(title, _verdict(s.get("verdict"), s.get("messages"),
                                    " (planned configuration)"),
                    [f"redundancy R = {num(doc.get('redundancy'))}"],
                    _parameters(doc.get("parameters") or {}, empirical=False, units=units),
                    _extremes(s, units) + _test_levels(doc.get("test_levels")))


def monte_carlo(doc: dict[str, Any], title: str = "") -> str:
    """A Monte Carlo self-check (``MonteCarloResponse``)."""
    smp = doc.get("samples") or {}
    run = [f"samples: {smp.get('used')} used of {smp.get('done')} done "
           f"({smp.get('requested')} requested, stopped: {smp.get('stopped')}), seed "
           f"{doc.get('seed')}, noise scale {num(doc.get('noise_scale'))}, truth: "
           f"{doc.get('truth_source')}"]
    if smp.get("failed"):
        run.append(f"  failed samples by code: {smp['failed']}")
    tests = doc.get("tests") or {}
    rows = [["check", "statistic", "distribution", "p-value", "accepted"]]
    for key in ("variance_factor", "covariance", "bias"):
        t = tests.get(key)
        if t:
            rows.append([key.replace("_", " "), num(t.get("statistic"), 5),
                         str(t.get("distribution")), num(t.get("p_value"), 3),
                         flag(t.get("accepted"))])
    fa = doc.get("false_alarms")
    if fa and fa.get("test"):
        t = fa["test"]
        rows.append(["false alarms", f"{fa.get('flagged')}/{fa.get('tests')}",
                     str(t.get("distribution")), num(t.get("p_value"), 3),
                     flag(t.get("accepted"))])
    checks = table(rows) if len(rows) > 1 else []
    vf = tests.get("variance_factor") or {}
    if vf.get("mean") is not None:
        checks.append(f"mean σ̂0² = {num(vf.get('mean'), 5)}, interval "
                      f"{num(vf.get('interval'), 4)}")
    prow = [["parameter", "truth", "mean", "bias", "std theoretical", "std empirical",
             "ratio"]]
    for p in doc.get("parameters") or []:
        prow.append([str(p.get("name")), num(p.get("truth"), 8), num(p.get("mean"), 8),
                     num(p.get("bias"), 3), num(p.get("std_theoretical"), 4),
                     num(p.get("std_empirical"), 4), num(p.get("std_ratio"), 4)])
    return sections(title, _verdict(doc.get("verdict"), doc.get("messages")), run, checks,
                    table(prow) if len(prow) > 1 else [])


def compare(doc: dict[str, Any], title: str = "") -> str:
    """A model comparison (``CompareResponse``)."""
    preferred = ["preferred: " + ", ".join(f"{k}: {v}" for k, v in
                                           (doc.get("preferred") or {}).items())]
    crit = list(doc.get("rankings") or {})
    rows = [["candidate", "status", "verdict", "σ̂0²", *crit]]
    errors = []
    for c in doc.get("candidates") or []:
        vf = c.get("variance_factor") or {}
        values = c.get("criteria") or {}
        rows.append([str(c.get("name")), str(c.get("status")), str(c.get("verdict") or "–"),
                     num(vf.get("estimate"), 4), *(num(values.get(k), 6) for k in crit)])
        if c.get("error"):
            e = c["error"]
            errors.append(f"{c.get('name')}: {e.get('code')}: {e.get('detail')}")
    return sections(title, preferred, table(rows), errors)


def propagation(doc: dict[str, Any], title: str = "") -> str:
    """An uncertainty propagation (``PropagationResponse``)."""
    value = doc.get("value")
    values = ([f"value.{k}: {num(v, 8)}" for k, v in value.items()]
              if isinstance(value, dict) else [f"value: {num(value, 8)}"])
    return sections(title, [*values, f"std: {num(doc.get('std'), 4)}"],
                    [str(doc.get("representation"))])


def render(doc: dict[str, Any], title: str = "", request: dict[str, Any] | None = None) -> str:
    """The summary for any response document, chosen by its fields; ``request``: the request
    that produced it (its ``options.units`` are printed next to the values)."""
    units = None
    if request is not None:
        from schemas.units import request_units  # lazily: `baarda --help` loads no pydantic

        units = request_units(request) or None
    if "variance_factor" in doc and "diagnostics" in doc:
        return estimation(doc, title, units)
    if "samples" in doc and "tests" in doc:
        return monte_carlo(doc, title)
    if "rankings" in doc:
        return compare(doc, title)
    if "redundancy" in doc and "summary" in doc:
        return design(doc, title, units)
    if "value" in doc and "std" in doc:
        return propagation(doc, title)
    return str(doc)


def _sqrt(x: float | None) -> float | None:
    return math.sqrt(x) if isinstance(x, (int, float)) and x >= 0 else None

"""The HTML quality report: one self-contained page (inline CSS and SVG, nothing loaded) from
the JSON document of any estimation endpoint, rendered with jinja2 (autoescaping on)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from jinja2 import ChainableUndefined, Environment, FileSystemLoader, Undefined, select_autoescape

from schemas.network import network_rows
from schemas.report import is_network_document
from schemas.result import diagnostic_rows
from schemas.units import request_units

from . import charts, context, network, pictures

TEMPLATES = Path(__file__).resolve().parent.parent / "templates"

_env = Environment(loader=FileSystemLoader(TEMPLATES), autoescape=select_autoescape(
    enabled_extensions=("html",), default_for_string=True, default=True),
    trim_blocks=True, lstrip_blocks=True, undefined=ChainableUndefined)
"""Missing members of a hand-made document render as empty / ``—``, never as an error."""


def number(value: Any, digits: int = 6) -> str:
    """A number for the tables: ``—`` for null / NaN, lists as ``[a, b]``."""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(number(v, digits) for v in value) + "]"
    if value is None or isinstance(value, Undefined):
        return "—"
    try:
        f = float(value)
    except (TypeError, ValueError):
        return str(value)
    if not math.isfinite(f):
        return "—"
    return f"{f:.{digits}g}"


_env.filters["num"] = number


def with_unit(text: str, unit: str | None) -> str:
    """A formatted number followed by its unit (``options.units`` of the request); nothing
    is added without a unit or to a missing number."""
    return f"{text} {unit}" if unit and text != "—" else text


def unit_label(unit: str | None) -> str:
    """`` [unit]`` for a column heading; empty without a unit."""
    return f" [{unit}]" if unit else ""


_env.filters["unit"] = with_unit
_env.filters["unit_label"] = unit_label


def _flags(doc: dict, removed: list[context.Removal]) -> tuple[np.ndarray, np.ndarray]:
    """Flags per diagnostics entry (the test rejects) and per group number (rejected or
    removed by the strategy)."""
    diagnostics = [d for d in diagnostic_rows(doc.get("diagnostics")) if isinstance(d, dict)]
    per_entry = np.array([d.get("outlier") is True for d in diagnostics], dtype=bool)
    groups = [d.get("group") for d in diagnostics] + [r.group for r in removed]
    size = max([g for g in groups if isinstance(g, int) and g >= 0] + [-1]) + 1
    per_group = np.zeros(size, dtype=bool)
    for d, f in zip(diagnostics, per_entry, strict=True):
        if f and isinstance(d.get("group"), int) and d["group"] >= 0:
            per_group[d["group"]] = True
    for r in removed:
        if r.group >= 0:
            per_group[r.group] = True
    return per_entry, per_group


def observed_values(doc: dict, diagnostics: list[dict]) -> np.ndarray | None:
    """l = fitted − v per scalar group (None when a group is not scalar): ``fitted[k]`` and
    ``residuals[k]`` belong to observation ``kept_indices[k]`` of a strategy, else to k."""
    fitted, residuals = doc.get("fitted"), doc.get("residuals")
    if not isinstance(fitted, list) or not isinstance(residuals, list) \
            or len(fitted) != len(residuals):
        return None
    kept = next((doc[k]["kept_indices"] for k in ("outliers", "robust", "ransac")
                 if isinstance(doc.get(k), dict) and isinstance(doc[k].get("kept_indices"),
                                                                list)), None)
    if sum(len(d.get("indices") or []) for d in diagnostics) != len(fitted):
        return None          # e.g. implicit models: groups of constraints, not observations
    where = {i: k for k, i in enumerate(kept if kept is not None else range(len(fitted)))}
    out = []
    for d in diagnostics:
        idx = d.get("indices") or []
        if len(idx) != 1 or idx[0] not in where:
            return None
        f, v = fitted[where[idx[0]]], residuals[where[idx[0]]]
        out.append(np.nan if f is None or v is None else float(f) - float(v))
    return np.array(out)


def render_report(doc: dict, *, title: str | None = None, request: dict | None = None) -> str:
    """The quality report of a response document ``doc`` (as a dict) as an HTML page.
    ``request``: the request that produced it (optional; catalog pictures need its points)."""
    doc = doc if isinstance(doc, dict) else {}
    if is_network_document(doc):
        return render_network(doc, title=title, request=request)
    ctx = context.build(doc, request_units(request))
    per_entry, per_group = _flags(doc, ctx.removals)
    diagnostics = [d for d in diagnostic_rows(doc.get("diagnostics")) if isinstance(d, dict)]
    p = doc.get("parameters") if isinstance(doc.get("parameters"), dict) else {}
    cov = doc.get("covariance") if isinstance(doc.get("covariance"), dict) else {}
    panels = charts.diagnostics_panels(diagnostics, ctx.test_levels, per_entry,
                                       observed_values(doc, diagnostics))
    heatmap = (charts.correlation_heatmap(list(p.get("names") or []), cov["theoretical"])
               if isinstance(cov.get("theoretical"), list) else None)
    picture = pictures.geometry_picture(doc, request, per_group)
    geometry = context.as_dict(doc.get("geometry"))
    model = geometry.get("transformation") or geometry.get("formula") or geometry.get("model")
    k_normal, k_student = context.interval_factors(
        (ctx.variance_factor or {}).get("redundancy"))
    return _env.get_template("report.html").render(
        title=title or "baarda quality report", model=model, c=ctx, panels=panels,
        confidence_pct=f"{context.CONFIDENCE:.0%}", k_normal=k_normal, k_student=k_student,
        heatmap=heatmap, picture=picture, max_rows=context.MAX_ROWS,
        dense=charts.DENSE, probability=pictures.PROBABILITY)


def render_network(doc: dict, *, title: str | None = None, request: dict | None = None) -> str:
    """The quality report of a network answer (``POST /v1/adjust/network``): everything it
    needs is in the answer (points, observations with their end points), not the request
    (whose ``options.units.parameters``, one string, names the unit of lengths). Either
    ``options.layout``: a columns answer is read as its rows (``network_rows``)."""
    doc = network_rows(doc)
    diagnostics = [d for d in diagnostic_rows(doc.get("diagnostics")) if isinstance(d, dict)]
    ctx = context.build({**doc, "diagnostics": []})       # its table rows are not used here
    ctx.n_groups = len(diagnostics)
    net = network.build(doc)
    observations = doc.get("observations") if isinstance(doc.get("observations"), list) else []
    for row in ctx.summary:                 # name the observation of each extreme
        at = row.get("at")
        if isinstance(at, int) and 0 <= at < len(observations) \
                and isinstance(observations[at], dict):
            o = observations[at]
            row["at"] = f"{at}: {o.get('type')} {network.observation_label(o)}"
    def flagged(i: int, d: dict) -> bool:     # css is per observation, d["group"] its number
        g = d.get("group", i)
        return isinstance(g, int) and 0 <= g < len(net.css) and net.css[g] == "flagged"

    per_entry = np.array([flagged(i, d) for i, d in enumerate(diagnostics)], dtype=bool)
    panels = charts.diagnostics_panels(diagnostics, ctx.test_levels, per_entry)
    length = request_units(request).every_parameter
    model = (f"geodetic network, {net.dimension}D, angles in {net.unit}"
             + (f", lengths in {length}" if length else ""))
    return _env.get_template("network.html").render(
        title=title or "baarda network quality report", model=model, c=ctx, net=net,
        panels=panels, plan=network.network_plan(doc, net), dense=charts.DENSE,
        rows_cap=network.OBSERVATION_ROWS)

"""SVG charts of the self-diagnosis with matplotlib (Figure objects, no pyplot state): the
per-group panels of Förstner's Fig. 6.2 and the correlation heat map of the parameters. Text is
drawn as paths, so the SVG needs no font and loads nothing."""

from __future__ import annotations

import io
import re
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import numpy as np
from matplotlib import rc_context
from matplotlib.figure import Figure

DENSE = 2000
"""Above this many groups a panel draws, per bin of consecutive groups, the range min–max of
the values (every group counted) instead of one marker per group."""

FLAG = "#c0392b"
MAIN = "#1f5f8b"
RC = {"svg.fonttype": "path", "text.parse_math": False, "font.family": "sans-serif",
      "font.size": 8.5, "axes.titlesize": 9,
      "axes.spines.top": False, "axes.spines.right": False}

_PROLOG = re.compile(r"<\?xml.*?\?>|<!DOCTYPE.*?>|<!--.*?-->|<metadata>.*?</metadata>", re.S)


@contextmanager
def style(name: str) -> Iterator[None]:
    """matplotlib settings of every report chart (user text is never parsed as mathtext).
    ``name`` salts the SVG ids: deterministic, and distinct between the charts of a page."""
    with rc_context({**RC, "svg.hashsalt": f"baarda-{name}"}):
        yield


def svg(fig: Figure, *, tight: bool = True) -> str:
    """The figure as an inline ``<svg>`` element: no XML prolog, doctype, comments or
    metadata. ``tight``: crop to the drawn area (costs a second drawing)."""
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight" if tight else None,
                metadata={"Date": None})
    return _PROLOG.sub("", buf.getvalue()).strip()


def _values(values: Sequence[float | None]) -> np.ndarray:
    return np.array([np.nan if v is None else float(v) for v in values], dtype=float)


def _panel(ax, x: np.ndarray, y: np.ndarray, flagged: np.ndarray, *, stems: bool,
           gid: str) -> None:
    finite = np.isfinite(y)
    if len(x) > DENSE:
        bins = np.array_split(np.arange(len(x)), 1000)
        lo = np.array([np.nanmin(y[b]) if finite[b].any() else np.nan for b in bins])
        hi = np.array([np.nanmax(y[b]) if finite[b].any() else np.nan for b in bins])
        mid = np.array([x[b].mean() for b in bins])
        ax.fill_between(mid, lo, hi, color=MAIN, alpha=0.6, lw=0.4, step="mid")
    else:
        ms = 4 if len(x) <= 200 else 2
        if stems and len(x) <= 200:
            ax.vlines(x[finite], 0, y[finite], color=MAIN, lw=1)
        ax.plot(x[finite], y[finite], ls="none", marker="o", ms=ms, color=MAIN)
    bad = flagged & finite
    if bad.any():
        ax.plot(x[bad], y[bad], ls="none", marker="o", ms=6, mfc="none", mec=FLAG, mew=1.5,
                label="flagged", gid=gid)


def diagnostics_panels(diagnostics: list[dict], test_levels: dict | None,
                       flagged: np.ndarray, observed: np.ndarray | None = None) -> str | None:
    """Förstner's Fig. 6.2: per group (x: group number) the observation l (``observed``, scalar
    groups only), residual, normalised residual / test statistic with the critical values,
    redundancy number with the 0.1 threshold, estimated error, MDB and sensitivity with the
    threshold 10. Panels without any value are left out; for groups of d > 1 the residual and
    estimated error are their Euclidean norms."""
    if not diagnostics:
        return None
    x = np.array([d.get("group", i) for i, d in enumerate(diagnostics)], dtype=float)

    def column(key: str, norm: bool = False) -> np.ndarray:
        out = []
        for d in diagnostics:
            v = d.get(key)
            if isinstance(v, list):
                vals = _values(v)
                out.append(float(np.sqrt(np.sum(vals ** 2))) if np.isfinite(vals).all()
                           else np.nan)
            else:
                out.append(np.nan if v is None else float(v))
        return np.array(out)

    scalar = all(len(d.get("indices") or [0]) == 1 for d in diagnostics)
    crit = _critical_values(diagnostics, test_levels)
    panels = [
        ("residual", "residual v" if scalar else "|v| (group norm)", True, None),
        ("test_statistic", "test statistic z = −v/σ_v" if scalar else "test statistic",
         True, crit),
        ("redundancy_number", "redundancy number r", True, ("below", 0.1)),
        ("estimated_error", "estimated error −v/r" if scalar else "|estimated error|",
         True, None),
        ("mdb", "MDB ∇₀l", True, None),
        ("sensitivity", "sensitivity factor μ", True, ("above", 10.0)),
    ]
    columns = [(key, label, stems, extra, column(key)) for key, label, stems, extra in panels]
    if observed is not None and len(observed) == len(diagnostics):
        columns.insert(0, ("observation", "observation l", False, None, observed))
    columns = [c for c in columns if np.isfinite(c[4]).any()]
    if not columns:
        return None
    with style("diagnostics"):
        fig = Figure(figsize=(7.2, 1.45 * len(columns) + 0.4))
        axes = fig.subplots(len(columns), 1, sharex=True, squeeze=False)[:, 0]
        for ax, (key, label, stems, extra, y) in zip(axes, columns, strict=True):
            _panel(ax, x, y, flagged, stems=stems, gid=f"flagged-{key}")
            ax.axhline(0, color="#888", lw=0.6)
            ax.set_ylabel(label, rotation=0, ha="right", va="center", fontsize=8)
            ax.yaxis.set_label_coords(-0.1, 0.5)
            if key == "test_statistic" and extra:
                for k, c in enumerate(sorted(set(extra))):
                    lines = (-c, c) if scalar else (c,)
                    for level in lines:
                        ax.axhline(level, color=FLAG, lw=0.8, ls="--",
                                   label="critical value" if k == 0 and level == lines[0]
                                   else None)
            elif extra:
                ax.axhline(extra[1], color=FLAG, lw=0.8, ls="--",
                           label=f"threshold {extra[1]:g}")
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="upper right", fontsize=7, frameon=False, ncol=2)
        axes[-1].set_xlabel("observation group")
        height = fig.get_figheight()
        fig.subplots_adjust(left=0.3, right=0.98, top=1 - 0.12 / height, bottom=0.45 / height,
                            hspace=0.25)
        return svg(fig, tight=False)


def _critical_values(diagnostics: list[dict], test_levels: dict | None) -> list[float]:
    """Critical values of the plotted statistic per group dimension d: sqrt(χ²_d,crit / d)
    (for d = 1 the |z| bound)."""
    crit = (test_levels or {}).get("critical_values") or {}
    dims = {len(d.get("indices") or [0]) for d in diagnostics}
    out = []
    for dim in dims:
        c = crit.get(str(dim))
        if c is not None and dim > 0:
            out.append(float(np.sqrt(c / dim)))
    return out


def correlation_heatmap(names: list[str], covariance: list[list[float | None]]) -> str | None:
    """Heat map of the parameter correlations ρ_ij = Σ_ij / sqrt(Σ_ii Σ_jj) (the same for the
    theoretical and the empirical covariance, which differ by the factor σ̂0²)."""
    try:
        C = np.array([[np.nan if v is None else v for v in row] for row in covariance],
                     dtype=float)
    except (TypeError, ValueError):  # ragged rows or non-numbers: a document, no heat map
        return None
    if C.ndim != 2 or C.shape[0] != C.shape[1] or C.shape[0] < 2:
        return None
    s = np.sqrt(np.diag(C))
    with np.errstate(invalid="ignore", divide="ignore"):
        R = C / np.outer(s, s)
    R[~np.isfinite(R)] = np.nan
    u = R.shape[0]
    with style("correlation"):
        size = min(7.0, 1.6 + 0.42 * u)
        fig = Figure(figsize=(size + 1.0, size))
        ax = fig.subplots()
        im = ax.pcolormesh(np.arange(u + 1) - 0.5, np.arange(u + 1) - 0.5,
                           np.ma.masked_invalid(R), cmap="RdBu_r", vmin=-1, vmax=1)
        ax.set_aspect("equal")
        ax.invert_yaxis()
        if u <= 30:
            labels = [str(n) for n in names] if len(names) == u else [str(i) for i in range(u)]
            ax.set_xticks(range(u), labels, rotation=60, ha="right")
            ax.set_yticks(range(u), labels)
        if u <= 12:
            for i in range(u):
                for j in range(u):
                    if np.isfinite(R[i, j]):
                        ax.text(j, i, f"{R[i, j]:.2f}", ha="center", va="center", fontsize=7,
                                color="white" if abs(R[i, j]) > 0.6 else "black")
        bar = fig.colorbar(im, ax=ax, shrink=0.8, label="correlation")
        bar.solids.set_rasterized(False)        # vector, not an embedded bitmap
        return svg(fig)

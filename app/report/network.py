"""The quality report of a geodetic network (the answer of ``POST /v1/adjust/network``): the
datum statement, the solver, the points with their standard ellipses, the worst observations
by |test statistic| and the network plan (points, observation lines, magnified ellipses,
flagged observations) drawn with matplotlib like the other charts."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.figure import Figure
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

from . import context
from .charts import FLAG, MAIN, style, svg

OBSERVATION_ROWS = 50
"""Rows of the table of the worst observations (by |test statistic|)."""
POINT_ROWS = context.MAX_ROWS
"""Rows of the points and orientations tables; larger networks show the weakest points."""
PLAN_LINES = 4000
"""Observation lines drawn in the plan; beyond, every k-th unflagged line (flagged: all)."""
PLAN_ELLIPSES = 1000
"""Error ellipses drawn in the plan; beyond, those with the largest semi-major axes."""
PLAN_POINTS = 3000
"""Free points marked in the plan; beyond, every k-th (fixed points: all)."""
PLAN_LABELS = 60
"""Point names are written into the plan up to this many points."""
WEAK = "#b26a00"
DATUM = "#7b1fa2"
ELLIPSE = "#1b3a57"
ANGULAR = frozenset({"direction", "angle", "zenith_angle"})
HALF_TURN = {"rad": math.pi, "gon": 200.0, "deg": 180.0}


def _list(value: Any) -> list:
    return value if isinstance(value, list) else []


def _float(value: Any) -> float:
    try:
        f = float(value)
    except (TypeError, ValueError):
        return math.nan
    return f


def standard_ellipses(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Semi-axes a ≥ b and the azimuth (radians, clockwise from +y, in [0, π)) of the major
    axis of the standard ellipses of the 2×2 blocks ``cov[k]`` (closed-form eigenvalues)."""
    sxx, syy, sxy = cov[:, 0, 0], cov[:, 1, 1], cov[:, 0, 1]
    mean, half = (sxx + syy) / 2, np.hypot((sxx - syy) / 2, sxy)
    a = np.sqrt(np.clip(mean + half, 0, None))
    b = np.sqrt(np.clip(mean - half, 0, None))
    phi = 0.5 * np.arctan2(2 * sxy, sxx - syy)          # from +x, counter-clockwise
    return a, b, np.where(half > 0, np.mod(np.pi / 2 - phi, np.pi), 0.0)   # circles: 0


def _blocks(points: list[dict], key: str, dim: int) -> np.ndarray:
    """The d×d covariance ``key`` of every point (NaN where missing)."""
    out = np.full((len(points), dim, dim), np.nan)
    for k, p in enumerate(points):
        C = p.get(key)
        try:
            M = np.array([[np.nan if v is None else v for v in row] for row in C], dtype=float)
        except (TypeError, ValueError):
            continue
        if M.shape == (dim, dim):
            out[k] = M
    return out


@dataclass
class PointRow:
    name: str
    fixed: bool | list                     # true, or the fixed axes of a partly fixed point
    coordinates: list
    std: list
    std_empirical: list
    ellipse: tuple | None = None           # a, b, azimuth (angle unit), a_emp, b_emp
    ellipsoid: list | None = None
    css: str = ""


@dataclass
class ObservationRow:
    index: int
    type: str
    label: str
    unit: str
    observed: Any
    fitted: Any
    std: Any
    d: dict
    status: str
    css: str


@dataclass
class Network:
    dimension: int
    unit: str
    n_points: int
    n_fixed: int
    fixed_names: list[str]
    gauge: dict | None
    solver: dict
    fill: float | None
    points: list[PointRow]
    points_note: str
    orientations: list[dict]
    relative: list[dict]
    observations: list[ObservationRow]
    n_observations: int
    n_rejected: int
    n_weak: int
    css: list[str]
    ellipses: tuple[np.ndarray, ...]
    by_type: dict[str, int] = field(default_factory=dict)
    partly_fixed: list[str] = field(default_factory=list)   # "B (x, y)": fixed axes


def observation_label(o: dict) -> str:
    """``A → B`` of a two-point observation, ``A: B → C`` of an angle, the point of
    coordinates; a direction names its set when it is not the station's own."""
    t = o.get("type")
    if t == "coordinates":
        return str(o.get("point"))
    if t == "angle":
        return f"{o.get('station')}: {o.get('from')} → {o.get('to')}"
    if t == "direction":
        label = f"{o.get('station')} → {o.get('to')}"
        return label if o.get("set") in (None, o.get("station")) else \
            f"{label} (set {o.get('set')})"
    return f"{o.get('from')} → {o.get('to')}"


def observation_status(diagnostics: list[dict], observations: list
                       ) -> tuple[list[str], list[str]]:
    """(status text, css class) per observation (each observation is one group, so a
    diagnostics entry's ``group`` is its observation number — after data snooping the
    diagnostics cover the kept observations only): ``flagged`` where the test rejects or
    snooping removed it, ``weak`` for weak control (the rules of the observation table of every
    report)."""
    text = ["removed by data snooping" if isinstance(o, dict) and o.get("removed") else ""
            for o in observations]
    css = ["flagged" if t else "" for t in text]
    for k, d in enumerate(diagnostics):
        g = d.get("group", k)
        if isinstance(g, int) and 0 <= g < len(text):
            text[g], css[g] = context._status(d)
    return text, css


def _horizontal(points: list[dict], dim: int, key: str) -> np.ndarray:
    return _blocks(points, key, dim)[:, :2, :2]


def _fixed(fixed: Any) -> bool | list:
    """True for a fixed point, the list of its fixed axes for a partly fixed one (["x", "y"]:
    plan known, height free), else False."""
    if fixed is True:
        return True
    return [str(a) for a in fixed] if isinstance(fixed, list) and fixed else False


def _point_rows(doc: dict, dim: int, unit: str, ellipses: tuple[np.ndarray, ...]
                ) -> tuple[list[PointRow], str]:
    points = [p for p in _list(doc.get("points")) if isinstance(p, dict)]
    scale = HALF_TURN.get(unit, math.pi) / math.pi
    rows = [PointRow(str(p.get("name")), _fixed(p.get("fixed")), _list(p.get("coordinates")),
                     _list(p.get("std")), _list(p.get("std_empirical")) or [None] * dim)
            for p in points]
    if dim >= 2:
        a, b, az = ellipses
        for k, (row, p) in enumerate(zip(rows, points, strict=True)):
            e = p.get("ellipse") if dim == 2 else None
            if isinstance(e, dict):           # the answer's own numbers
                row.ellipse = (e.get("semi_major"), e.get("semi_minor"), e.get("azimuth"),
                               e.get("semi_major_empirical"), e.get("semi_minor_empirical"))
            else:                             # 3D: the horizontal (x, y) block
                ae, be, _ = standard_ellipses(_horizontal([p], dim, "covariance_empirical"))
                row.ellipse = (a[k], b[k], az[k] * scale, ae[0], be[0])
            if dim == 3 and isinstance(p.get("ellipsoid"), dict):
                row.ellipsoid = _list(p["ellipsoid"].get("semi_axes"))
        size = a
    else:
        size = np.array([_float((r.std or [None])[0]) for r in rows])
    for row in rows:
        row.css = "fixed" if row.fixed is True else ""
    if len(rows) <= POINT_ROWS:
        return rows, f"all {len(rows)} points"
    order = np.argsort(-np.nan_to_num(size, nan=-1.0), kind="stable")[:POINT_ROWS]
    what = "semi-major axis" if dim >= 2 else "standard deviation"
    return ([rows[i] for i in order],
            f"the {POINT_ROWS} points with the largest {what} (of {len(rows)}; "
            f"{len(rows) - POINT_ROWS} not shown)")


def _relative_rows(doc: dict, dim: int, unit: str) -> list[dict]:
    rel = [r for r in _list(doc.get("relative")) if isinstance(r, dict)]
    scale = HALF_TURN.get(unit, math.pi) / math.pi
    out = []
    if dim >= 2 and rel:
        a, b, az = standard_ellipses(_blocks(rel, "covariance", dim)[:, :2, :2])
    for k, r in enumerate(rel):
        row = {"from": r.get("from"), "to": r.get("to"), "difference": r.get("difference"),
               "std": None, "ellipse": None}
        if dim == 1:
            row["std"] = math.sqrt(_float(((r.get("covariance") or [[None]])[0] or [None])[0]))
        elif dim == 2 and isinstance(r.get("ellipse"), dict):
            e = r["ellipse"]
            row["ellipse"] = (e.get("semi_major"), e.get("semi_minor"), e.get("azimuth"))
        else:
            row["ellipse"] = (a[k], b[k], az[k] * scale)
        out.append(row)
    return out


def worst_observations(doc: dict, statuses: tuple[list[str], list[str]]
                       ) -> list[ObservationRow]:
    """The ``OBSERVATION_ROWS`` observations with the largest |test statistic| (untestable
    ones last), in that order."""
    obs = _list(doc.get("observations"))
    diagnostics = [d if isinstance(d, dict) else {} for d in _list(doc.get("diagnostics"))]
    T = np.array([abs(_float(d.get("test_statistic"))) for d in diagnostics])
    order = np.argsort(-np.nan_to_num(T, nan=-1.0), kind="stable")[:OBSERVATION_ROWS]
    unit = str(doc.get("angle_unit") or "rad")
    rows = []
    for k in order.tolist():
        d = diagnostics[k]
        g = d.get("group", k)
        g = g if isinstance(g, int) and 0 <= g < len(obs) else k
        o = obs[g] if g < len(obs) and isinstance(obs[g], dict) else {}
        text, css = (statuses[0][g], statuses[1][g]) if g < len(statuses[0]) else ("", "")
        rows.append(ObservationRow(g, str(o.get("type", "")), observation_label(o),
                                   unit if o.get("type") in ANGULAR else "",
                                   o.get("observed"), o.get("fitted"), o.get("std"), d,
                                   text, css))
    return rows


def build(doc: dict) -> Network:
    dim = doc.get("dimension") if doc.get("dimension") in (1, 2, 3) else 2
    unit = str(doc.get("angle_unit") or "rad")
    points = [p for p in _list(doc.get("points")) if isinstance(p, dict)]
    fixed = [str(p.get("name")) for p in points if p.get("fixed") is True]
    partly = [f"{p.get('name')} ({', '.join(axes)})" for p in points
              if (axes := _fixed(p.get("fixed"))) and axes is not True]
    solver = context.as_dict(doc.get("solver"))
    u, nnz_n, nnz_l = (solver.get(k) for k in ("unknowns", "nnz_normal", "nnz_factor"))
    fill = None
    if all(isinstance(v, int) for v in (u, nnz_n, nnz_l)) and nnz_n > u:
        fill = nnz_l / ((nnz_n - u) / 2)       # L (strictly lower) vs the lower triangle of N
    ellipses = (standard_ellipses(_horizontal(points, dim, "covariance")) if dim >= 2
                else (np.empty(0),) * 3)
    rows, note = _point_rows(doc, dim, unit, ellipses)
    diagnostics = [d if isinstance(d, dict) else {} for d in _list(doc.get("diagnostics"))]
    statuses = observation_status(diagnostics, _list(doc.get("observations")))
    by_type: dict[str, int] = {}
    for o in _list(doc.get("observations")):
        t = str((o or {}).get("type"))
        by_type[t] = by_type.get(t, 0) + 1
    gauge = doc.get("gauge") if isinstance(doc.get("gauge"), dict) else None
    return Network(
        dimension=dim, unit=unit, n_points=len(points), n_fixed=len(fixed),
        fixed_names=fixed, partly_fixed=partly, gauge=gauge, solver=solver, fill=fill, points=rows,
        points_note=note,
        orientations=[o for o in _list(doc.get("orientations")) if isinstance(o, dict)],
        relative=_relative_rows(doc, dim, unit),
        observations=worst_observations(doc, statuses),
        n_observations=len(statuses[1]), n_rejected=statuses[1].count("flagged"),
        n_weak=statuses[1].count("weak"), css=statuses[1], ellipses=ellipses, by_type=by_type)


# -- the plan -----------------------------------------------------------------------------------
@dataclass
class Plan:
    svg: str
    caption: str
    factor: float
    ellipses: int


def nice(value: float) -> float:
    """The largest 1, 2 or 5 × 10^k not above ``value`` (> 0)."""
    e = 10.0 ** math.floor(math.log10(value))
    return max(m * e for m in (1, 2, 5) if m * e <= value * (1 + 1e-12))


def sample(n: int, k: int) -> np.ndarray:
    """``k`` of ``range(n)`` at random (fixed seed: the same page for the same answer), in
    increasing order; a regular every-m-th choice would draw stripes in a grid network."""
    return np.sort(np.random.default_rng(0).choice(n, size=k, replace=False))


def _segments(doc: dict, index: dict[str, int], css: list[str]
              ) -> tuple[dict[str, dict[tuple[int, int], None]], list[tuple[int, str]]]:
    """Unique point pairs of the observation lines, split into normal / gnss / weak /
    flagged (a pair takes the worst status of its observations), and the coordinate
    observations as (point, css)."""
    kinds: dict[str, dict[tuple[int, int], None]] = {k: {} for k in
                                                     ("line", "gnss", "weak", "flagged")}
    rank = {"flagged": 3, "weak": 2}
    status: dict[tuple[int, int], tuple[int, str]] = {}
    marks = []
    for k, o in enumerate(_list(doc.get("observations"))):
        if not isinstance(o, dict):
            continue
        c = css[k] if k < len(css) else ""
        t = o.get("type")
        if t == "coordinates":
            if o.get("point") in index:
                marks.append((index[o["point"]], c))
            continue
        ends = ([(o.get("station"), o.get("from")), (o.get("station"), o.get("to"))]
                if t == "angle" else
                [(o.get("station"), o.get("to"))] if t == "direction" else
                [(o.get("from"), o.get("to"))])
        for a, b in ends:
            if a not in index or b not in index:
                continue
            i, j = sorted((index[a], index[b]))
            r = rank.get(c, 1 if t == "gnss_baseline" else 0)
            if status.get((i, j), (-1, ""))[0] < r:
                status[(i, j)] = (r, c if c else ("gnss" if t == "gnss_baseline" else "line"))
    for pair, (_, kind) in status.items():
        kinds[kind][pair] = None
    return kinds, marks


def network_plan(doc: dict, net: Network) -> Plan | None:
    """Plan view (x east, y north) of a 2D or 3D network: observation lines, fixed and free
    points, standard error ellipses magnified by a stated factor (scale bars for both), the
    rejected observations red and weakly controlled ones orange. None for 1D."""
    if net.dimension < 2:
        return None
    points = [p for p in _list(doc.get("points")) if isinstance(p, dict)]
    names = [str(p.get("name")) for p in points]
    P = np.array([[_float(c) for c in [*_list(p.get("coordinates")), None, None][:2]]
                  for p in points]).reshape(-1, 2)
    ok = np.isfinite(P).all(axis=1)
    if not ok.any():
        return None
    index = {n: k for k, n in enumerate(names) if ok[k]}
    fixed = np.array([p.get("fixed") is True for p in points])
    kinds, marks = _segments(doc, index, net.css)
    a, b, az = net.ellipses
    extent = float(max(np.ptp(P[ok, 0]), np.ptp(P[ok, 1]), 1e-9))
    n = int(ok.sum())
    with style("network-plan"):
        fig = Figure(figsize=(7.6, 7.4))
        ax = fig.subplots()
        notes = []
        drawn = {}
        for kind, color, lw, ls, label in (
                ("line", "#9a9a9a", 0.5, "-", "observation lines"),
                ("gnss", "#2e7d32", 0.7, "--", "GNSS baselines"),
                ("weak", WEAK, 1.1, "-", "weak control (r < 0.1, μ > 10 or untestable)"),
                ("flagged", FLAG, 1.8, "-", "rejected by the test")):
            pairs = np.array(list(kinds[kind]), dtype=int).reshape(-1, 2)
            if not len(pairs):
                continue
            if kind in ("line", "gnss") and len(pairs) > PLAN_LINES:
                notes.append(f"{PLAN_LINES} of the {len(pairs)} {label} are drawn (a random "
                             "selection; all flagged and weak ones are)")
                pairs = pairs[sample(len(pairs), PLAN_LINES)]
            drawn[kind] = len(pairs)
            ax.add_collection(LineCollection(np.stack([P[pairs[:, 0]], P[pairs[:, 1]]], axis=1),
                                             colors=color, linewidths=lw, linestyles=ls,
                                             label=label, gid=f"plan-{kind}",
                                             zorder=3 if kind == "flagged" else 2))
        free = ok & ~fixed
        ms = 3.5 if n <= 500 else 1.2
        shown = np.flatnonzero(free)
        if len(shown) > PLAN_POINTS:
            notes.append(f"{PLAN_POINTS} of the {len(shown)} free points are marked (a random "
                         "selection; all fixed ones are)")
            shown = shown[sample(len(shown), PLAN_POINTS)]
        if len(shown):
            ax.plot(P[shown, 0], P[shown, 1], ls="none", marker="o", ms=ms, color=MAIN,
                    label="free points", zorder=4)
        if (ok & fixed).any():
            ax.plot(P[ok & fixed, 0], P[ok & fixed, 1], ls="none", marker="^", ms=7,
                    color="black", label="fixed points", zorder=5, gid="fixed-points")
        datum = [index[d] for d in _list((net.gauge or {}).get("datum_points")) if d in index]
        if datum and len(datum) < n:
            ax.plot(P[datum, 0], P[datum, 1], ls="none", marker="o", ms=ms + 1, color=DATUM,
                    label="datum points", zorder=4, gid="datum-points")
        if marks:
            M = np.array([m[0] for m in marks])
            bad = np.array([m[1] == "flagged" for m in marks])
            ax.plot(P[M[~bad], 0], P[M[~bad], 1], ls="none", marker="s", ms=ms + 5, mfc="none",
                    mec="#2e7d32", label="coordinate observations", zorder=4)
            if bad.any():
                ax.plot(P[M[bad], 0], P[M[bad], 1], ls="none", marker="s", ms=ms + 5,
                        mfc="none", mec=FLAG, mew=1.8, zorder=5, gid="plan-flagged-points")
        with_ellipse = np.flatnonzero(free & np.isfinite(a) & (a > 0))
        factor = 0.0
        if len(with_ellipse):
            if len(with_ellipse) > PLAN_ELLIPSES:
                order = np.argsort(-a[with_ellipse], kind="stable")
                largest, rest = order[:PLAN_ELLIPSES // 10], order[PLAN_ELLIPSES // 10:]
                keep = np.r_[largest, rest[sample(len(rest), PLAN_ELLIPSES - len(largest))]]
                notes.append(f"ellipses of {PLAN_ELLIPSES} of the {len(with_ellipse)} free "
                             f"points are drawn (the {len(largest)} largest and a random "
                             "selection of the others)")
                with_ellipse = np.sort(with_ellipse[keep])
            spacing = extent / math.sqrt(n)
            a_max, a_med = float(a[with_ellipse].max()), float(np.median(a[with_ellipse]))
            factor = nice(min(0.3 * spacing / a_med, 0.08 * extent / a_max))
            k = with_ellipse
            ax.add_collection(EllipseCollection(
                2 * factor * a[k], 2 * factor * b[k], np.degrees(np.pi / 2 - az[k]),
                units="xy", offsets=P[k], offset_transform=ax.transData, facecolors="none",
                edgecolors=ELLIPSE, linewidths=0.9, gid="error-ellipses", zorder=6))
            ax.plot([], [], ls="none", marker="o", ms=8, mfc="none", mec=ELLIPSE,
                    label=f"standard ellipses (×{factor:g})")
            bar = nice(a_max)
            ax.add_artist(AnchoredSizeBar(ax.transData, bar * factor,
                                          f"ellipses: {bar:g}", "lower right", pad=0.4,
                                          frameon=False, size_vertical=extent / 400))
        if n <= PLAN_LABELS:
            for k in np.flatnonzero(ok):
                ax.annotate(names[k], P[k], xytext=(4, 4), textcoords="offset points",
                            fontsize=7.5, zorder=7)
        length = nice(extent / 5)
        ax.add_artist(AnchoredSizeBar(ax.transData, length, f"{length:g}", "lower left",
                                      pad=0.4, frameon=False, size_vertical=extent / 400))
        _equal_limits(ax, P[ok], box=(7.6 * 0.88, 7.4 * 0.8))
        ax.set_xlabel("x (east)")
        ax.set_ylabel("y (north)")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.07), fontsize=7.5, ncol=3,
                  frameon=False)
        fig.subplots_adjust(left=0.1, right=0.98, top=0.98, bottom=0.18)
        caption = _caption(net, factor, len(with_ellipse), drawn, notes)
        return Plan(svg(fig, tight=False), caption, factor, len(with_ellipse))


def _equal_limits(ax, xy: np.ndarray, box: tuple[float, float], margin: float = 0.08
                  ) -> None:
    """Axis limits with equal scales in x and y that fill an axes box of ``box`` inches."""
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    centre, span = (lo + hi) / 2, np.maximum(hi - lo, 1e-9) * (1 + 2 * margin)
    ratio = box[0] / box[1]
    if span[0] / span[1] < ratio:
        span[0] = span[1] * ratio
    else:
        span[1] = span[0] / ratio
    ax.set_xlim(centre[0] - span[0] / 2, centre[0] + span[0] / 2)
    ax.set_ylim(centre[1] - span[1] / 2, centre[1] + span[1] / 2)
    ax.set_aspect("equal", adjustable="box")


def _caption(net: Network, factor: float, ellipses: int, drawn: dict, notes: list[str]) -> str:
    view = ("Plan view (x east, y north) of the 3D network: each ellipse is the horizontal "
            "standard ellipse of the point's x, y covariance block (the marginal of its "
            "ellipsoid); heights are not drawn. "
            if net.dimension == 3 else "Plan of the network (x east, y north). ")
    lines = sum(drawn.values())
    text = (f"{view}Fixed points black triangles, free points blue; {lines} observation "
            "lines (each pair of points once); observations the test rejects red, weakly "
            "controlled ones orange. ")
    if ellipses:
        text += (f"Standard (1σ, theoretical: σ0² = 1) error ellipses of {ellipses} free "
                 f"points magnified {factor:g}×; the bar at the lower right is the ellipse "
                 "scale, the one at the lower left the map scale (units of the coordinates). ")
    if net.gauge:
        text += ("The ellipses refer to the datum of this free network (minimum norm on the "
                 "datum points, purple): another datum changes them. ")
    if notes:
        text += "Large network: " + "; ".join(notes) + "."
    return text.strip()

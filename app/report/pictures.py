"""Pictures of catalog geometry: the observed points, the fitted entity drawn from the response's
``geometry`` and confidence ellipses (theoretical covariance, σ0² = 1) scaled to a stated
probability. The points come from the request; without it there is no picture."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure
from scipy.stats import chi2, norm

from schemas.result import diagnostic_rows

from .charts import DENSE, FLAG, MAIN, style, svg
from .network import nice

PROBABILITY = 0.95
K2 = float(np.sqrt(chi2.ppf(PROBABILITY, 2)))
"""Scale of a 2-D confidence ellipse of probability P: k = sqrt(χ²₂(P)) = 2.448 for 95 %."""
K1 = float(norm.ppf(0.5 + PROBABILITY / 2))
"""Half-width factor of a pointwise two-sided 1-D interval of probability P: 1.960."""


@dataclass
class Picture:
    svg: str
    caption: str


def _matrix(value) -> np.ndarray | None:
    try:
        M = np.array([[np.nan if v is None else v for v in row] for row in value], dtype=float)
    except (TypeError, ValueError):
        return None
    return M if M.ndim == 2 and np.isfinite(M).all() else None


def _points(request: dict | None, key: str, dim: int) -> np.ndarray | None:
    raw = (request or {}).get(key)
    try:
        P = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        return None
    if P.ndim != 2 or P.shape[1] != dim or len(P) == 0 or not np.isfinite(P).all():
        return None
    return P


def point_covariances(spec: dict | None, n: int, dim: int) -> list[np.ndarray] | None:
    """The d×d covariance of every point from the request's ``covariance`` (σ, σ per point or
    blocks; default σ = 1, the catalog's default)."""
    spec = spec or {}
    if spec.get("blocks") is not None:
        blocks = [_matrix(b) for b in spec["blocks"]]
        if len(blocks) != n or any(b is None or b.shape != (dim, dim) for b in blocks):
            return None
        return blocks
    if spec.get("sigmas") is not None:
        s = np.asarray(spec["sigmas"], dtype=float)
        return [si ** 2 * np.eye(dim) for si in s] if len(s) == n else None
    sigma = float(spec.get("sigma", 1.0) or 1.0)
    return [sigma ** 2 * np.eye(dim)] * n


def ellipse(center, cov: np.ndarray, k: float = K2, n: int = 72) -> np.ndarray:
    """Points of {x: (x − c)ᵀ Σ⁻¹ (x − c) = k²}."""
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    t = np.linspace(0, 2 * np.pi, n)
    circle = np.stack([np.cos(t), np.sin(t)])
    return (np.asarray(center, float)[:, None] + k * V @ (np.sqrt(np.clip(w, 0, None))[:, None]
                                                          * circle)).T


def _block(geometry: dict, name: str) -> dict:
    block = geometry.get(name)
    return block if isinstance(block, dict) else {}


def _quantity(block: dict, name: str):
    q = block.get(name)
    return None if not isinstance(q, dict) else q.get("value")


def _theoretical(block: dict) -> np.ndarray | None:
    return _matrix(((block.get("covariance") or {}).get("theoretical")) or [[None]])


def point_residuals(doc: dict, n: int) -> np.ndarray | None:
    """v = fitted − observed per point (n×2, NaN for a point a strategy did not keep), from
    the answer's ``fitted`` and ``residuals`` (two coordinates per point, in the order of the
    kept points); None when they do not fit ``n`` points."""
    fitted, residuals = doc.get("fitted"), doc.get("residuals")
    if not isinstance(fitted, list) or not isinstance(residuals, list) or len(residuals) % 2:
        return None
    try:
        R = np.array([np.nan if v is None else v for v in residuals], dtype=float).reshape(-1, 2)
    except (TypeError, ValueError):
        return None
    kept = next((doc[k]["kept_indices"] for k in ("outliers", "robust", "ransac")
                 if isinstance(doc.get(k), dict) and isinstance(doc[k].get("kept_indices"),
                                                                list)), None)
    out = np.full((n, 2), np.nan)
    if kept is None:
        if len(R) != n:
            return None
        out[:] = R
    else:
        idx = np.asarray(kept, dtype=int) if kept else np.zeros(0, int)
        if len(idx) != len(R) or (len(idx) and (idx.min() < 0 or idx.max() >= n)):
            return None
        out[idx] = R
    return out


def magnification(P: np.ndarray, V: np.ndarray | None, covs: list[np.ndarray] | None,
                  flagged: np.ndarray) -> float:
    """One factor (1, 2 or 5 × 10^k, at least 1) for residual vectors and point ellipses, so
    that the typical ones (95th percentile of the unflagged points) are about 6 % of the
    picture and the longest residual at most half of it: at σ = 0.01 on a 10-unit circle the
    ellipses become visible and a 30σ blunder's residual points at its point."""
    extent = float(np.ptp(P, axis=0).max()) or 1.0
    typical, longest = [], 0.0
    good = ~flagged[:len(P)] if len(flagged) >= len(P) else np.ones(len(P), bool)
    if V is not None:
        length = np.hypot(V[:, 0], V[:, 1])
        ok = np.isfinite(length)
        if (ok & good).any():
            typical.append(float(np.percentile(length[ok & good], 95)))
        if ok.any():
            longest = float(length[ok].max())
    if covs is not None:
        typical.append(K2 * float(np.sqrt(max(np.linalg.eigvalsh(C).max() for C in covs))))
    top = max(typical, default=0.0)
    if top <= 0:
        return 1.0
    factor = 0.06 * extent / top
    if longest > 0:
        factor = min(factor, 0.5 * extent / longest)
    return nice(factor) if factor > 1 else 1.0


def _draw_residuals(ax, P: np.ndarray, V: np.ndarray, flagged: np.ndarray,
                    factor: float) -> None:
    """Residual vectors v (from the observed point towards the fitted one), ``factor``×."""
    bad = flagged[:len(P)] if len(flagged) >= len(P) else np.zeros(len(P), bool)
    ok = np.isfinite(V).all(axis=1)
    for which, color, label, gid in ((ok & ~bad, "#555", "residual vectors", None),
                                     (ok & bad, FLAG, "residuals of flagged points",
                                      "flagged-residuals")):
        if which.any():
            ax.quiver(P[which, 0], P[which, 1], V[which, 0], V[which, 1], angles="xy",
                      scale_units="xy", scale=1 / factor, color=color, width=0.003,
                      label=f"{label} (×{factor:g})", gid=gid)
            ends = P[which] + factor * V[which]
            ax.update_datalim(ends)


def _draw_points(ax, P: np.ndarray, flagged: np.ndarray, covs: list[np.ndarray] | None,
                 factor: float = 1.0) -> None:
    bad = flagged[:len(P)] if len(flagged) >= len(P) else np.zeros(len(P), bool)
    if len(P) > DENSE:          # a density of hexagonal cells: every point counted
        ax.hexbin(P[~bad, 0], P[~bad, 1], gridsize=90, mincnt=1, cmap="Blues", linewidths=0,
                  label="observed points (density)")
    else:
        ax.plot(P[~bad, 0], P[~bad, 1], ls="none", marker="o", ms=4 if len(P) <= 500 else 2,
                color=MAIN, label="observed points")
    if bad.any():
        ax.plot(P[bad, 0], P[bad, 1], ls="none", marker="X", ms=7, color=FLAG,
                label="flagged / removed", gid="flagged-points")
    if covs is not None and len(P) <= 500:
        for p, C in zip(P, covs, strict=False):
            e = ellipse(p, C * factor ** 2)
            ax.plot(e[:, 0], e[:, 1], color="#777", lw=0.5)


def _circle2d(ax, geometry: dict) -> str:
    block = _block(geometry, "circle")
    c, r = _quantity(block, "center"), _quantity(block, "radius")
    if c is None or r is None:
        return ""
    t = np.linspace(0, 2 * np.pi, 361)
    ax.plot(c[0] + r * np.cos(t), c[1] + r * np.sin(t), color="black", lw=1,
            label="fitted circle")
    ax.plot([c[0]], [c[1]], marker="+", color="black", ms=8)
    C = _theoretical(block)
    if C is not None and C.shape[0] >= 2:
        e = ellipse(c, C[:2, :2])
        ax.plot(e[:, 0], e[:, 1], color=FLAG, lw=1, ls="--", label="centre, 95 %")
        return "the centre's confidence ellipse (dashed); "
    return ""


def _ellipse2d(ax, geometry: dict) -> str:
    block = _block(geometry, "ellipse")
    c, axes_, angle = (_quantity(block, k) for k in ("center", "semi_axes", "angle"))
    if c is None or axes_ is None or angle is None:
        return ""
    t = np.linspace(0, 2 * np.pi, 361)
    R = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    E = (R @ np.stack([axes_[0] * np.cos(t), axes_[1] * np.sin(t)])).T + np.asarray(c)
    ax.plot(E[:, 0], E[:, 1], color="black", lw=1, label="fitted ellipse")
    ax.plot([c[0]], [c[1]], marker="+", color="black", ms=8)
    C = _theoretical(block)
    if C is not None and C.shape[0] >= 2:
        e = ellipse(c, C[:2, :2])
        ax.plot(e[:, 0], e[:, 1], color=FLAG, lw=1, ls="--", label="centre, 95 %")
        return "the centre's confidence ellipse (dashed); "
    return ""


def _line2d(ax, geometry: dict, P: np.ndarray) -> str:
    block = _block(geometry, "centroid")
    x0, d = block.get("point"), block.get("direction_vector")
    if x0 is None or d is None:
        return ""
    x0, d = np.asarray(x0, float), np.asarray(d, float)
    s = (P - x0) @ d
    span = max(s.max() - s.min(), 1e-12)
    t = np.linspace(s.min() - 0.05 * span, s.max() + 0.05 * span, 200)
    L = x0 + t[:, None] * d
    ax.plot(L[:, 0], L[:, 1], color="black", lw=1, label="fitted line")
    C = _theoretical(block)
    if C is not None and C.shape == (2, 2):
        # offset q across the line and direction φ at the centroid: σ(t)² = σ_q² + t² σ_φ²
        half = K1 * np.sqrt(C[0, 0] + t ** 2 * C[1, 1] + 2 * t * C[0, 1])
        n = np.array([-d[1], d[0]])
        for sign in (1, -1):
            B = L + sign * half[:, None] * n
            ax.plot(B[:, 0], B[:, 1], color=FLAG, lw=0.8, ls="--",
                    label="95 % band" if sign == 1 else None)
        return (f"the pointwise 95 % band of the line's position (dashed, ±{K1:.3f} σ across "
                "the line, σ² = σ_q² + t² σ_φ² from the centroid form); ")
    return ""


def _intersection2d(ax, geometry: dict, request: dict | None, flagged: np.ndarray) -> str:
    block = _block(geometry, "point")
    x = _quantity(block, "point")
    if x is None or len(x) != 2:
        return ""
    lines = (request or {}).get("lines") or []
    for i, line in enumerate(lines):
        try:
            p, d = np.asarray(line["point"], float), np.asarray(line["direction"], float)
        except (KeyError, TypeError, ValueError):
            continue
        if p.shape != (2,) or d.shape != (2,) or not np.linalg.norm(d):
            continue
        d = d / np.linalg.norm(d)
        s = (np.asarray(x) - p) @ d
        reach = max(abs(s), np.linalg.norm(np.asarray(x) - p), 1e-9) * 1.3
        t = np.linspace(-reach, reach, 2) + s
        bad = i < len(flagged) and flagged[i]
        ax.plot(p[0] + t * d[0], p[1] + t * d[1], color=FLAG if bad else MAIN,
                lw=1.4 if bad else 0.8, gid=f"flagged-line-{i}" if bad else None)
        ax.plot([p[0]], [p[1]], marker="o", ms=3, color=FLAG if bad else MAIN)
    ax.plot([x[0]], [x[1]], marker="+", color="black", ms=10, label="intersection")
    C = _theoretical(block)
    if C is not None and C.shape == (2, 2):
        e = ellipse(x, C)
        ax.plot(e[:, 0], e[:, 1], color="black", lw=1, ls="--", label="95 % ellipse")
        return "the given lines (flagged ones red) and the intersection's confidence ellipse; "
    return "the given lines and the intersection; "


def _transform2d(ax, doc: dict, request: dict, flagged: np.ndarray) -> str:
    T = _points(request, "target", 2)
    if T is None:
        return ""
    covs = point_covariances(request.get("target_covariance"), len(T), 2)
    _draw_points(ax, T, flagged, covs)
    res = {}
    for g in diagnostic_rows(doc.get("diagnostics")):
        v = g.get("residual")
        idx = g.get("indices") or []
        if isinstance(v, list) and len(v) == 2 and None not in v and len(idx) == 2 \
                and idx[0] % 2 == 0 and idx[1] == idx[0] + 1 and idx[0] // 2 < len(T):
            res[idx[0] // 2] = v
    if res:
        k = np.array(sorted(res))
        V = np.array([res[i] for i in k])
        extent = np.ptp(T, axis=0).max() or 1.0
        scale = 0.08 * extent / max(np.abs(V).max(), 1e-300)
        ax.quiver(T[k, 0], T[k, 1], V[:, 0], V[:, 1], angles="xy", scale_units="xy",
                  scale=1 / scale, color=FLAG, width=0.004, label="residuals")
        return (f"the target points with their residual vectors v (magnified {scale:.3g}×) "
                "and the points' confidence ellipses; ")
    return "the target points and their confidence ellipses; "


def _view3d(doc: dict, request: dict, flagged: np.ndarray, kind: str) -> Picture | None:
    P = _points(request, "points", 3)
    if P is None:
        return None
    geometry = doc.get("geometry") or {}
    with style("picture"):
        fig = Figure(figsize=(6.4, 5.4))
        ax = fig.add_subplot(projection="3d")
        bad = flagged[:len(P)] if len(flagged) >= len(P) else np.zeros(len(P), bool)
        step = -(-len(P) // DENSE)              # every step-th good point in the view
        good = np.flatnonzero(~bad)[::step]
        ax.scatter(P[good, 0], P[good, 1], P[good, 2], s=8 if len(P) < 500 else 1,
                   color=MAIN, depthshade=False, label="observed points")
        if bad.any():
            ax.scatter(P[bad, 0], P[bad, 1], P[bad, 2], s=40, marker="X", color=FLAG,
                       depthshade=False, label="flagged / removed", gid="flagged-points")
        what = ""
        if kind == "plane":
            hess = _block(geometry, "hessian")
            n, dist = _quantity(hess, "normal"), _quantity(hess, "distance")
            if n is not None and dist is not None:
                n = np.asarray(n, float)
                x0 = n * dist
                a = np.linalg.svd(n[None, :])[2][1:]          # two directions in the plane
                s = (P - x0) @ a.T
                u = np.linspace(s[:, 0].min(), s[:, 0].max(), 8)
                v = np.linspace(s[:, 1].min(), s[:, 1].max(), 8)
                U, V = np.meshgrid(u, v)
                S = x0 + U[..., None] * a[0] + V[..., None] * a[1]
                ax.plot_wireframe(S[..., 0], S[..., 1], S[..., 2], color="black", lw=0.5)
                what = "the fitted plane (wire frame over the points' extent)"
        elif kind == "sphere":
            block = _block(geometry, "sphere")
            c, r = _quantity(block, "center"), _quantity(block, "radius")
            if c is not None and r is not None:
                th, ph = np.meshgrid(np.linspace(0, np.pi, 13), np.linspace(0, 2 * np.pi, 25))
                ax.plot_wireframe(c[0] + r * np.sin(th) * np.cos(ph),
                                  c[1] + r * np.sin(th) * np.sin(ph),
                                  c[2] + r * np.cos(th), color="black", lw=0.3)
                what = "the fitted sphere (wire frame)"
        ax.set_aspect("equal")                  # true proportions
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
        ax.legend(loc="upper left", fontsize=7, frameon=False)
        shown = f" (every {step}-th of them)" if step > 1 else ""
        caption = (f"3-D view of the observed points{shown} and {what or 'no fitted entity'}; "
                   "flagged or removed points (all of them) are red crosses. No confidence "
                   "ellipsoids are drawn in this view; see the tables for the standard "
                   "deviations.")
        return Picture(svg(fig), caption)


def _n_points(request: dict) -> int:
    raw = request.get("points") or request.get("target") or []
    return len(raw) if isinstance(raw, list) else 0


PLANAR: dict[str, Callable] = {"circle": _circle2d, "ellipse": _ellipse2d}
PICTURED = {"circle2d": "circle", "ellipse2d": "ellipse", "line2d": "line", "plane3d": "plane",
            "sphere3d": "sphere"}
"""The picture of a catalog model (``geometry.model``) by its drawing's name."""


def geometry_picture(doc: dict, request: dict | None, flagged: np.ndarray) -> Picture | None:
    """The picture of a catalog result, or None when the model has none or the request (with
    the points) is missing. ``flagged[g]``: point / line g is flagged or was removed."""
    if not isinstance(request, dict):
        return None
    geometry = doc.get("geometry")
    if not isinstance(geometry, dict):
        return None
    model = str(geometry.get("model") or "")
    model = PICTURED.get(model, model)
    if model in ("plane", "sphere"):
        return _view3d(doc, request, flagged, model)
    if model not in ("circle", "ellipse", "line", "intersection2d", "transform2d"):
        return None
    with style("picture"):
        fig = Figure(figsize=(6.4, 5.4))
        ax = fig.subplots()
        if model == "intersection2d":
            what = _intersection2d(ax, geometry, request, flagged)
        elif model == "transform2d":
            what = _transform2d(ax, doc, request, flagged)
        else:
            P = _points(request, "points", 2)
            if P is None:
                return None
            covs = point_covariances(request.get("covariance"), len(P), 2)
            V = point_residuals(doc, len(P)) if len(P) <= 500 else None
            factor = magnification(P, V, covs if len(P) <= 500 else None, flagged)
            _draw_points(ax, P, flagged, covs, factor)
            if V is not None:
                _draw_residuals(ax, P, V, flagged, factor)
            what = (_line2d(ax, geometry, P) if model == "line"
                    else PLANAR[model](ax, geometry))
            what = f"the observed points, the fitted {model}, {what}"
            if V is not None:
                what += (f"the residual vectors v = fitted − observed (from each point towards "
                         f"its fitted position; flagged ones red) magnified {factor:g}×, ")
            if covs is not None and len(P) <= 500:
                what += (f"each point's confidence ellipse (grey) magnified {factor:g}×"
                         if factor != 1 else "each point's confidence ellipse (grey)") + "; "
        if not what:
            return None
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.legend(loc="best", fontsize=7, frameon=False)
        dense = (f"With more than {DENSE} points their density is drawn (hexagonal cells, "
                 "darker: more points). ") if _n_points(request) > DENSE else ""
        caption = (f"{what[0].upper()}{what[1:]}flagged or removed points in red. {dense}"
                   "Confidence "
                   f"ellipses contain the true point with probability {PROBABILITY:.0%}: "
                   f"k = sqrt(χ²₂({PROBABILITY:g})) = {K2:.3f} times the standard ellipse of "
                   "the theoretical covariance (σ0² = 1; the empirical one is σ̂0 times "
                   "larger or smaller).")
        return Picture(svg(fig), caption)

"""The answer of ``POST /v1/adjust/network`` in gama-local's adjustment XML
(``<gama-local-adjustment>``), for tools that read Gama's output.

Conventions (Gama's): coordinates in Gama's frame (``GamaContext.frame``: baarda's (x, y) back
to Gama's axes); angles in gon; standard deviations, ellipse axes, residual-like quantities in
mm and cc (10⁻⁴ gon); ellipse ``alpha`` in gon from Gama's x axis towards its y axis. With
``sigma-act`` aposteriori (Gama's default) every standard deviation is scaled by the estimated
σ̂0 (baarda's ``*_empirical``), with apriori the theoretical ones. Weights p = sigma-apr²/σ², so
``sum-of-squares`` = sigma-apr²·Ω and ``aposteriori`` = sigma-apr·σ̂0. Per observation row:
``stdev`` the standard deviation of the adjusted observation σ·√(1 − r); ``qrr`` Gama's q_vv =
r/p (not the redundancy number r); ``f`` = 100(1 − √(1 − r)) %; ``std-residual`` |w| (baarda's
normalised residual, σ0 = 1); ``err-obs`` = v/r with v = adjusted − observed (the opposite sign
of baarda's ``estimated_error``), ``err-adj`` = err-obs − v. Rows of a vector or coordinate
observation, and the observations of a correlated entry, have Gama's per-row r
(``row_redundancy_number``: of the rows decorrelated by the group's Cholesky factor, in baarda's row
order — for vectors and coordinates Gama's order is (y, x, z) of baarda's, so their rows
differ from Gama's by that order unless the covariance is diagonal)."""

from __future__ import annotations

import math
from typing import Any
from xml.sax.saxutils import escape

from scipy import stats

from .reader import Frame, GamaContext

RAD_PER = {"rad": 1.0, "gon": math.pi / 200.0, "deg": math.pi / 180.0}
TAG_OUT = {"direction": "direction", "distance": "distance", "angle": "angle",
           "slope_distance": "slope-distance", "zenith_angle": "zenith-angle",
           "azimuth": "azimuth", "height_difference": "height-diff"}
SUMMARY = (("distances", ("distance",)), ("directions", ("direction",)),
           ("angles", ("angle",)), ("xyz-coords", ("coordinates",)),
           ("h-diffs", ("height_difference",)), ("z-angles", ("zenith_angle",)),
           ("s-dists", ("slope_distance",)), ("vectors", ("gnss_baseline",)),
           ("azimuths", ("azimuth",)))
ANGULAR = {"direction", "angle", "zenith_angle", "azimuth"}


def context_from_request(spec: dict[str, Any]) -> GamaContext:
    """The Gama context of a JSON request: axes ne, left-handed angles (baarda's x east,
    y north become Gama's y, x), sigma-apr 1, the a posteriori σ."""
    ctx = GamaContext(frame=Frame(), sigma_apr=1.0, dimension=int(spec.get("dimension", 2)))
    ctx.points = [str(p.get("name")) for p in spec.get("points") or []]
    datum = (spec.get("datum") or {}).get("points") or []
    ctx.constrained = {d if isinstance(d, str) else d.get("point") for d in datum}
    return ctx


def _f(v: float | None, digits: int = 10) -> str:
    return "0" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def _e(v: float | None) -> str:
    return "0" if v is None or not math.isfinite(v) else f"{v:.7e}"


def _xyz(ctx: GamaContext, c: list[float | None], dim: int, caps: bool = False,
         parts: tuple[bool, bool] = (True, True)) -> str:
    """``<x>..</x> <y>..</y> <z>..</z>`` of baarda coordinates in Gama's frame; ``parts``:
    whether the plan (x, y) and the height (z) are written."""
    X, Y, Z = ("X", "Y", "Z") if caps else ("x", "y", "z")
    if dim == 1:
        return f"<{Z}>{_f(c[0])}</{Z}>"
    out = []
    if parts[0]:
        gx, gy = ctx.frame.to_gama(c[0], c[1])
        out.append(f"<{X}>{_f(gx)}</{X}> <{Y}>{_f(gy)}</{Y}>")
    if dim == 3 and parts[1]:
        out.append(f"<{Z}>{_f(c[2])}</{Z}>")
    return " ".join(out)


def _parts(p: dict[str, Any], dim: int, ctx: GamaContext, free: bool) -> tuple[bool, bool]:
    """Which of a point's plan and height are free (``free``) or fixed, as Gama lists them:
    a point with ``fixed`` ["x", "y"] is fixed in plan and adjusted in height."""
    f = p["fixed"]
    axes = set(["z"] if dim == 1 else ["x", "y", "z"][:dim]) if f is True else set(f or [])
    plan_fixed, height_fixed = bool(axes & {"x", "y"}), "z" in axes
    if not free and p["name"] in ctx.no_height:
        return dim > 1, False
    if dim == 1:
        return False, height_fixed != free
    return plan_fixed != free, dim == 3 and height_fixed != free


def _rows(value: Any) -> list[float]:
    return list(value) if isinstance(value, list) else [value]


def write_gama(doc: dict[str, Any], spec: dict[str, Any], ctx: GamaContext) -> str:
    """The response document ``doc`` of the request ``spec`` as gama-local adjustment XML
    (observations listed in ``ignored_observations`` are left out, as Gama's passive ones)."""
    gone = {i["observation"] for i in doc.get("ignored_observations") or []}
    if gone:
        spec = {**spec, "observations": [o for k, o in enumerate(spec["observations"])
                                         if k not in gone]}
    dim = int(doc["dimension"])
    unit = RAD_PER[doc.get("angle_unit", "rad")]
    to_gon = unit / RAD_PER["gon"]
    m0 = ctx.sigma_apr
    vf = doc["variance_factor"]
    r_total = int(vf.get("redundancy") or 0)
    s0 = math.sqrt(vf["estimate"]) if vf.get("estimate") is not None else None
    apost = ctx.sigma_act == "aposteriori" and s0 is not None
    scale = s0 if apost else 1.0
    out: list[str] = ['<?xml version="1.0"?>',
                      '<gama-local-adjustment xmlns="http://www.gnu.org/software/gama/'
                      'gama-local-adjustment">', "",
                      f"<description>{escape(ctx.description)}</description>", "",
                      "<network-general-parameters", '   gama-local-version="baarda"',
                      '   gama-local-algorithm="gauss-newton"',
                      f'   axes-xy="{ctx.frame.axes}"', f'   angles="{ctx.frame.angles}"',
                      "/>", "", "<network-processing-summary>", ""]
    points = doc["points"]
    free = [p for p in points if any(_parts(p, dim, ctx, True))]
    held = [p for p in points if any(_parts(p, dim, ctx, False))]
    out += ["<coordinates-summary>"]
    for label, pts, as_free in (("adjusted", free, True),
                                ("constrained", [p for p in free if p["name"] in ctx.constrained],
                                 True), ("fixed", held, False)):
        kinds = [_parts(p, dim, ctx, as_free) for p in pts]
        xyz = sum(1 for a, b in kinds if a and b)
        xy = sum(1 for a, b in kinds if a and not b)
        z = sum(1 for a, b in kinds if b and not a)
        if dim == 1:
            xyz, xy, z = 0, 0, len(pts)
        out.append(f"   <coordinates-summary-{label}> <count-xyz>{xyz}</count-xyz> "
                   f"<count-xy>{xy}</count-xy> <count-z>{z}</count-z> "
                   f"</coordinates-summary-{label}>")
    out += ["</coordinates-summary>", "", "<observations-summary>"]
    for label, kinds in SUMMARY:
        n = sum(len(_rows(o["observed"])) if o["type"] in ("coordinates", "gnss_baseline")
                else 1 for o in doc["observations"] if o["type"] in kinds)
        out.append(f"   <{label}>{n}</{label}>")
    solver = doc.get("solver") or {}
    defect = (doc.get("gauge") or {}).get("defect", 0)
    omega = vf.get("omega") or 0.0
    out += ["</observations-summary>", "", "<project-equations>",
            f"   <equations>{solver.get('observations', 0)}</equations>",
            f"   <unknowns>{solver.get('unknowns', 0) + defect}</unknowns>",
            f"   <degrees-of-freedom>{r_total}</degrees-of-freedom>",
            f"   <defect>{defect}</defect>",
            f"   <sum-of-squares>{_e(m0 * m0 * omega)}</sum-of-squares>",
            "</project-equations>", "", "<standard-deviation>",
            f"   <apriori>{_e(m0)}</apriori>",
            f"   <aposteriori>{_e(m0 * s0 if s0 is not None else 0.0)}</aposteriori>",
            f"   <used>{'aposteriori' if apost else 'apriori'}</used>", "",
            f"   <probability>{ctx.conf_pr:.3f}</probability>"]
    if r_total > 0 and s0 is not None:
        a = 1.0 - ctx.conf_pr
        lower = math.sqrt(stats.chi2.ppf(a / 2, r_total) / r_total)
        upper = math.sqrt(stats.chi2.ppf(1 - a / 2, r_total) / r_total)
        out += [f"   <ratio>{s0:.3f}</ratio>", f"   <lower>{lower:.3f}</lower>",
                f"   <upper>{upper:.3f}</upper>",
                "   <passed/>" if lower <= s0 <= upper else "   <failed/>"]
        q = (stats.t.ppf((1 + ctx.conf_pr) / 2, r_total) if apost
             else stats.norm.ppf((1 + ctx.conf_pr) / 2))
    else:
        out += ["   <ratio>0</ratio>", "   <lower>0</lower>", "   <upper>0</upper>",
                "   <not-applicable/>"]
        q = 0.0
    out += ["", f"   <confidence-scale>{_e(q)}</confidence-scale>", "</standard-deviation>",
            "", "</network-processing-summary>", "", "<coordinates>", "", "<fixed>"]
    for p in held:
        out.append(f"   <point> <id>{escape(p['name'])}</id> "
                   f"{_xyz(ctx, p['coordinates'], dim, parts=_parts(p, dim, ctx, False))}"
                   " </point>")
    out += ["</fixed>", "", "<approximate>"]
    for p in free:
        start = p.get("approximate_coordinates") or _given(spec, p["name"]) or p["coordinates"]
        out.append(f"   <point> <id>{escape(p['name'])}</id> "
                   f"{_xyz(ctx, start, dim, parts=_parts(p, dim, ctx, True))} </point>")
    out += ["</approximate>", "", "<!-- capital X,Y,Z denote constrained coordinates -->",
            "<adjusted>"]
    for p in free:
        caps = p["name"] in ctx.constrained
        out.append(f"   <point> <id>{escape(p['name'])}</id> "
                   f"{_xyz(ctx, p['coordinates'], dim, caps, _parts(p, dim, ctx, True))}"
                   " </point>")
    out += ["</adjusted>", "", "<std-error-ellipses>"]
    key_e = "_empirical" if apost else ""
    if dim > 1:
        for p in free:
            if not _parts(p, dim, ctx, True)[0]:
                continue                            # plan fixed: no ellipse (as Gama)
            e = p.get("ellipse") or {}
            if dim == 3:
                e = p.get("horizontal_ellipse") or _ellipse_of(p, apost, unit)
            major = e.get("semi_major" + key_e) if key_e else e.get("semi_major")
            minor = e.get("semi_minor" + key_e) if key_e else e.get("semi_minor")
            az = (e.get("azimuth") or 0.0) * to_gon
            alpha = (-az if ctx.frame.mirror else az) % 200.0
            out.append(f"<ellipse> <id>{escape(p['name'])}</id> <major>"
                       f"{_e((major or 0.0) * 1e3)}</major> <minor>{_e((minor or 0.0) * 1e3)}"
                       f"</minor> <alpha>{_e(alpha)}</alpha> </ellipse>")
    out += ["</std-error-ellipses>", "", "<orientation-shifts>"]
    for o in doc.get("orientations") or []:
        v = o["value"] * to_gon
        out.append(f"   <orientation> <id>{escape(o['station'])}</id> <approx>{v:.6f}"
                   f"</approx> <adj>{v:.6f}</adj> </orientation>")
    out += ["</orientation-shifts>", "", "<!-- upper part of symmetric matrix band by rows -->",
            "<!-- baarda: the variances of the unknowns (band 0); the covariances of each "
            "point are in its ellipse -->", "<cov-mat>"]
    variances: list[float] = []
    for p in free:
        cov = p.get("covariance_empirical") if apost else p.get("covariance")
        cov = cov or p["covariance"]
        diag = [cov[k][k] for k in range(dim)]
        if dim > 1:
            diag[0], diag[1] = diag[1], diag[0]     # Gama's x = baarda's y
            plan, height = _parts(p, dim, ctx, True)
            diag = (diag[:2] if plan else []) + (diag[2:] if height else [])
        variances += [v * 1e6 for v in diag]
    for o in doc.get("orientations") or []:
        sd = o.get("std_empirical") if apost else o.get("std")
        variances.append(((sd or 0.0) * to_gon * 1e4) ** 2)
    out.append(f"<dim>{len(variances)}</dim> <band>0</band>")
    out.append(" ".join(f"<flt>{_e(v)}</flt>" for v in variances) + " </cov-mat>")
    out += ["", "<original-index>"]
    out += [f"<ind>{k + 1}</ind>" for k in range(len(variances))]
    out += ["</original-index>", "", "</coordinates>", "", "<observations>", ""]
    out += _observations(doc, spec, ctx, to_gon, m0, scale)
    out += ["</observations>", "", "</gama-local-adjustment>", ""]
    return "\n".join(out)


def _given(spec: dict[str, Any], name: str) -> list[float] | None:
    for p in spec.get("points") or []:
        if p.get("name") == name:
            c = p.get("coordinates")
            return c if c is not None and all(v is not None for v in c) else None
    return None


def _ellipse_of(p: dict[str, Any], apost: bool, unit: float) -> dict[str, Any]:
    """The horizontal standard ellipse of a 3D point from its covariance (x, y block);
    azimuth in the angle unit (``unit`` radians)."""
    cov = (p.get("covariance_empirical") if apost else None) or p["covariance"]
    a, b, c = cov[0][0], cov[1][1], cov[0][1]
    mean, half = (a + b) / 2, math.hypot((a - b) / 2, c)
    az = 0.5 * math.atan2(2 * c, b - a)             # from +y (north) towards +x
    key = "_empirical" if apost else ""
    return {"semi_major" + key: math.sqrt(max(mean + half, 0.0)),
            "semi_minor" + key: math.sqrt(max(mean - half, 0.0)),
            "azimuth": (az % math.pi) / unit}


def _observations(doc, spec, ctx: GamaContext, to_gon: float, m0: float, scale: float
                  ) -> list[str]:
    """One element per observation row, with Gama's per-row statistics."""
    rows_of: list[list[int]] = []
    n = 0
    for o in doc["observations"]:
        k = len(_rows(o["observed"])) if o["type"] in ("coordinates", "gnss_baseline") else 1
        rows_of.append(list(range(n, n + k)))
        n += k
    per_row: dict[int, tuple[float, float, float]] = {}   # row → (v, r, w)
    for d in doc["diagnostics"]:
        idx = d["indices"]
        res = _rows(d["residual"])
        red = d.get("redundancy_number") or 0.0
        w = d.get("test_statistic")
        for k, row in enumerate(idx):
            per_row[row] = (res[k] if k < len(res) else 0.0, red / max(len(idx), 1),
                            abs(w) if w is not None else 0.0)
    out: list[str] = []
    vec_names = ("dx", "dy", "dz")
    coord_names = ("coordinate-x", "coordinate-y", "coordinate-z")
    dim = int(doc["dimension"])
    for g, (o, rows) in enumerate(zip(doc["observations"], rows_of, strict=True)):
        kind = o["type"]
        obs_vals, fit_vals, stds = _rows(o["observed"]), _rows(o["fitted"]), _rows(o["std"])
        src = spec["observations"][g]
        order = list(range(len(rows)))
        if kind in ("gnss_baseline", "coordinates") and dim > 1:   # Gama's x (= y) first
            order = [b + {0: 1, 1: 0}.get(a, a) for b in range(0, len(rows), dim)
                     for a in range(dim)]
        for k in order:
            row = rows[k]
            v, r, w = per_row.get(row, (0.0, 0.0, 0.0))
            if o.get("row_redundancy_number") is not None:        # Gama's per-row r
                r = _rows(o["row_redundancy_number"])[k]
            angular = kind in ANGULAR
            f_val = to_gon if angular else 1.0
            f_sd = f_val * (1e4 if angular else 1e3)
            obs, adj, sd = obs_vals[k], fit_vals[k], stds[k]
            if kind == "azimuth":                   # Gama's azimuth: from north
                north = ctx.frame.north / to_gon
                obs = (obs - north) % (400.0 / to_gon)
                adj = None if adj is None else (adj - north) % (400.0 / to_gon)
            if kind in ("gnss_baseline", "coordinates"):
                axis = k % dim if dim > 1 else 2
                gk = {0: 1, 1: 0, 2: 2}[axis] if dim > 1 else 2
                sign = -1.0 if (ctx.frame.mirror and axis == 0) else 1.0
                obs, adj, v = sign * obs, (sign * adj if adj is not None else None), sign * v
                if kind == "gnss_baseline":
                    head = (f"<{vec_names[gk]}> <from>{escape(src['from'])}</from> "
                            f"<to>{escape(src['to'])}</to>")
                    tag = vec_names[gk]
                else:
                    names = src.get("points") or [src.get("point")]
                    pid = names[k // (dim if dim > 1 else 1)]
                    head = f"<{coord_names[gk]}> <id>{escape(str(pid))}</id>"
                    tag = coord_names[gk]
            else:
                tag = TAG_OUT[kind]
                if kind == "angle":
                    head = (f"<angle> <from>{escape(src['station'])}</from> <left>"
                            f"{escape(src['from'])}</left> <right>{escape(src['to'])}</right>")
                elif kind == "direction":
                    head = (f"<direction> <from>{escape(src['station'])}</from> "
                            f"<to>{escape(src['to'])}</to>")
                else:
                    head = (f"<{tag}> <from>{escape(src['from'])}</from> "
                            f"<to>{escape(src['to'])}</to>")
            sd_out = (sd or 0.0) * f_sd                     # a priori, mm / cc
            p = (m0 / sd_out) ** 2 if sd_out > 0 else 0.0
            qrr = r / p if p > 0 else 0.0
            fpct = 100.0 * (1.0 - math.sqrt(max(1.0 - r, 0.0)))
            stdev_adj = scale * sd_out * math.sqrt(max(1.0 - r, 0.0))
            v_out = v * f_sd
            err_obs = v_out / r if r > 1e-12 else 0.0
            adj_s = _f(adj * f_val if adj is not None else None, 16)
            out += [head,
                    f"   <obs>{_f(obs * f_val, 16)}</obs> <adj>{adj_s}</adj> "
                    f"<stdev>{_f(stdev_adj, 16)}</stdev>",
                    f"   <qrr>{qrr:.3f}</qrr> <f>{fpct:.3f}</f> <std-residual>{w:.3f}"
                    "</std-residual>",
                    f"   <err-obs>{err_obs:.3f}</err-obs> <err-adj>{err_obs - v_out:.3f}"
                    "</err-adj>",
                    f"   </{tag}>"]
    return out

"""GNU Gama's input format (gama-local ``.gkf``) → the JSON request of
``POST /v1/adjust/network``.

Parsed with defusedxml: document type declarations, entities and external references are
refused (422 ``xml_forbidden``), malformed XML is 422 ``invalid_xml`` with its line, and every
element or attribute this reader does not know is 422 ``unsupported_gama_element`` naming it
(so nothing in a file is silently ignored but the attributes listed in ``IGNORED``).

Frames (``<network axes-xy angles>``, default ``ne`` and ``left-handed``): Gama computes the
bearing atan2(Δy, Δx) from its x axis towards its y axis. When the axes' handedness agrees with
the angles' ("consistent": ne, sw, es, wn with left-handed angles; en, nw, se, ws with
right-handed) baarda's (x, y) = Gama's (y, x) and every angle is taken as it is; otherwise
Gama mirrors y, and baarda's (x, y) = Gama's (−y, x). Heights (z) are up in both. A Gama
azimuth is measured from north (``Frame.north``), not from Gama's x axis.

Constrained coordinates (capitals in ``adj``) become ``datum.points``; where the fixed points
leave no defect the route drops that datum (Gama uses them in free networks only). A height
neither given nor observed by a vertical observation is not an unknown (``no_height``).

Units: lengths in metres; angles in gon, or sexagesimal ``d-m-s`` strings; standard deviations
in mm and cc (1 cc = 10⁻⁴ gon; of a ``d-m-s`` value in sexagesimal seconds, 1 cc = 0.324″);
covariance matrices in mm², cc² and mm·cc; ``distance-stdev="a b c"``: σ = a + b·D^c mm with D
in km; ``<dh dist>`` in km, default σ = sigma-apr·√dist mm. The request uses gon and metres."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

from defusedxml import DefusedXmlException
from defusedxml.ElementTree import ParseError, fromstring

from ..problems import ProblemError

LEFT_HANDED_AXES = frozenset({"ne", "sw", "es", "wn"})
AXES = LEFT_HANDED_AXES | {"en", "nw", "se", "ws"}
MM = 1e-3
CC = 1e-4                        # gon
SEXAGESIMAL_SECOND_IN_CC = 1.0 / 0.324
DMS = re.compile(r"^\s*([+-]?)(\d+)-(\d+)-(\d+(?:\.\d*)?)\s*$")
MAX_ELEMENTS = 2_000_000
VERTICAL = frozenset({"slope_distance", "zenith_angle", "height_difference", "gnss_baseline",
                      "coordinates"})

IGNORED = {"gama-local": {"version", "xmlns"}, "network": {"epoch"},
           "parameters": {"update-constrained-coordinates", "algorithm",
                          "cov-band", "latitude", "ellipsoid"},
           "obs": {"orientation"}, "*": {"extern"}}
"""Attributes accepted and not used: approximate orientations, numerical settings of Gama's
own solver, and Gama's ``extern`` labels."""


@dataclass
class Frame:
    """Gama's axes and angle handedness; ``mirror``: Gama's y is mirrored (inconsistent)."""

    axes: str = "ne"
    angles: str = "left-handed"

    @property
    def mirror(self) -> bool:
        return (self.axes in LEFT_HANDED_AXES) != (self.angles == "left-handed")

    @property
    def north(self) -> float:
        """Gama's ``xNorthAngle`` in gon: the bearing (from Gama's x towards its y, in the
        frame Gama computes in, i.e. baarda's azimuth) of north. A Gama azimuth is measured
        from north, so baarda's azimuth = Gama's value + north (GNU Gama manual, Azimuths)."""
        quarter = {"ne": 0, "nw": 0, "en": 300, "es": 300, "se": 200, "sw": 200, "ws": 100,
                   "wn": 100}[self.axes]
        return float((400 - quarter) % 400 if self.angles == "right-handed" else quarter)

    def to_baarda(self, x: float | None, y: float | None) -> tuple[float | None, float | None]:
        """Gama (x, y) → baarda (x east-like, y north-like)."""
        if y is not None and self.mirror:
            y = -y
        return y, x

    def to_gama(self, bx: float, by: float) -> tuple[float, float]:
        """baarda (x, y) → Gama (x, y)."""
        gx, gy = by, bx
        return gx, (-gy if self.mirror else gy)


@dataclass
class GamaContext:
    """What the writer needs to answer in Gama's terms: the frame, the description and
    parameters, the points in input order with their Gama roles, and per request observation
    the Gama element it came from (``tags``, ``ends``)."""

    frame: Frame = field(default_factory=Frame)
    description: str = ""
    sigma_apr: float = 10.0
    conf_pr: float = 0.95
    sigma_act: str = "aposteriori"
    tol_abs: float = 1000.0          # mm; gama-local applies its default 1000 mm always
    degrees: bool = False
    dimension: int = 2
    points: list[str] = field(default_factory=list)
    constrained: set[str] = field(default_factory=set)
    no_height: set[str] = field(default_factory=set)
    tags: list[str] = field(default_factory=list)
    ends: list[tuple[str, ...]] = field(default_factory=list)
    dms: list[bool] = field(default_factory=list)


def _refuse(detail: str, code: str = "unsupported_gama_element", status: int = 422,
            **extra: Any) -> ProblemError:
    return ProblemError(status, code, detail, **extra)


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1] if tag.startswith("{") else tag


def _number(el, name: str, where: str, default: float | None = None) -> float | None:
    raw = el.attrib.get(name)
    if raw is None:
        return default
    try:
        v = float(raw)
    except ValueError:
        raise _refuse(f"{where}: {name}={raw!r} is not a number", "invalid_gama_xml") from None
    if not math.isfinite(v):
        raise _refuse(f"{where}: {name}={raw!r} is not finite", "invalid_gama_xml")
    return v


def _angle(raw: str, where: str) -> tuple[float, bool]:
    """An angle in gon (a number) or d-m-s (sexagesimal): (gon, was d-m-s)."""
    m = DMS.match(raw)
    if m:
        sign, d, mi, s = m.groups()
        gon = (int(d) / 360.0 + int(mi) / 21600.0 + float(s) / 1296000.0) * 400.0
        return (-gon if sign == "-" else gon), True
    try:
        v = float(raw)
    except ValueError:
        raise _refuse(f"{where}: val={raw!r} is neither gon nor d-m-s",
                      "invalid_gama_xml") from None
    if not math.isfinite(v):
        raise _refuse(f"{where}: val={raw!r} is not finite", "invalid_gama_xml")
    return v, False


class _Reader:
    def __init__(self) -> None:
        self.ctx = GamaContext()
        self.points: dict[str, dict[str, Any]] = {}
        self.observations: list[dict[str, Any]] = []
        self.correlated: list[dict[str, Any]] = []
        self.sets: dict[str, int] = {}
        self.distance_stdev = (0.0, 0.0, 1.0)
        self.stdev = {"direction": 0.0, "angle": 0.0, "zenith": 0.0, "azimuth": 0.0}
        self.unknown: list[str] = []
        self.heights = False
        self.plan = False
        self._pending_coordinates: list[tuple[list, dict | None, int]] = []
        self._where: dict[int, str] = {}

    # -- checks ---------------------------------------------------------------------------
    def _attributes(self, el, allowed: set[str], where: str) -> None:
        tag = _local(el.tag)
        ok = allowed | IGNORED.get(tag, set()) | IGNORED["*"]
        for name in el.attrib:
            if _local(name) not in ok:
                self.unknown.append(f"{where}: attribute {_local(name)!r}")

    def _element(self, el, where: str) -> None:
        self.unknown.append(f"{where}: element <{_local(el.tag)}>")

    # -- document -------------------------------------------------------------------------
    def read(self, root) -> dict[str, Any]:
        if _local(root.tag) != "gama-local":
            raise _refuse(f"the document element is <{_local(root.tag)}>; a gama-local input "
                          "document starts with <gama-local>", "invalid_gama_xml")
        self._attributes(root, set(), "<gama-local>")
        networks = [c for c in root if _local(c.tag) == "network"]
        for c in root:
            if _local(c.tag) != "network":
                self._element(c, "<gama-local>")
        if len(networks) != 1:
            raise _refuse("a gama-local document holds exactly one <network>",
                          "invalid_gama_xml")
        net = networks[0]
        self._attributes(net, {"axes-xy", "angles"}, "<network>")
        axes = net.attrib.get("axes-xy", "ne")
        angles = net.attrib.get("angles", "left-handed")
        if axes not in AXES:
            raise _refuse(f"<network axes-xy={axes!r}>: one of {', '.join(sorted(AXES))}",
                          "invalid_gama_xml")
        if angles not in ("left-handed", "right-handed"):
            raise _refuse(f"<network angles={angles!r}>: left-handed or right-handed",
                          "invalid_gama_xml")
        self.ctx.frame = Frame(axes, angles)
        for c in net:
            tag = _local(c.tag)
            if tag == "description":
                for sub in c:
                    self._element(sub, "<description>")
                self.ctx.description = (c.text or "").strip()
            elif tag == "parameters":
                self._parameters(c)
            elif tag == "points-observations":
                self._points_observations(c)
            else:
                self._element(c, "<network>")
        if self.unknown:
            shown = "; ".join(self.unknown[:20])
            raise _refuse(f"{len(self.unknown)} unsupported element(s) or attribute(s) in the "
                          f"gama-local document: {shown}", elements=self.unknown[:200])
        return self._request()

    def _parameters(self, el) -> None:
        self._attributes(el, {"sigma-apr", "conf-pr", "sigma-act", "angles", "tol-abs"},
                         "<parameters>")
        self.ctx.tol_abs = _number(el, "tol-abs", "<parameters>", 1000.0)
        if self.ctx.tol_abs <= 0:
            raise _refuse("<parameters>: tol-abs must be positive (mm)", "invalid_gama_xml")
        self.ctx.sigma_apr = _number(el, "sigma-apr", "<parameters>", 10.0)
        self.ctx.conf_pr = _number(el, "conf-pr", "<parameters>", 0.95)
        if self.ctx.sigma_apr <= 0 or not 0 < self.ctx.conf_pr < 1:
            raise _refuse("<parameters>: sigma-apr must be positive and conf-pr in (0, 1)",
                          "invalid_gama_xml")
        act = el.attrib.get("sigma-act", "aposteriori")
        if act not in ("aposteriori", "apriori"):
            raise _refuse(f"<parameters sigma-act={act!r}>: aposteriori or apriori",
                          "invalid_gama_xml")
        self.ctx.sigma_act = act
        angles = el.attrib.get("angles", "400")
        if angles not in ("400", "360"):
            raise _refuse(f"<parameters angles={angles!r}>: 400 or 360", "invalid_gama_xml")
        self.ctx.degrees = angles == "360"

    def _points_observations(self, el) -> None:
        self._attributes(el, {"distance-stdev", "direction-stdev", "angle-stdev",
                              "zenith-angle-stdev", "azimuth-stdev"}, "<points-observations>")
        where = "<points-observations>"
        raw = el.attrib.get("distance-stdev")
        if raw is not None:
            parts = raw.split()
            try:
                vals = [float(p) for p in parts]
            except ValueError:
                vals = []
            if not 1 <= len(vals) <= 3 or not all(map(math.isfinite, vals)):
                raise _refuse(f"{where}: distance-stdev={raw!r} is 'a [b [c]]' (mm, mm/km^c)",
                              "invalid_gama_xml")
            self.distance_stdev = tuple(vals + [0.0, 1.0][len(vals) - 1:])[:3]
        for key, name in (("direction", "direction-stdev"), ("angle", "angle-stdev"),
                          ("zenith", "zenith-angle-stdev"), ("azimuth", "azimuth-stdev")):
            self.stdev[key] = _number(el, name, where, 0.0)
        for count, c in enumerate(el, 1):
            if count > MAX_ELEMENTS:
                raise _refuse(f"more than {MAX_ELEMENTS} elements", "limit_exceeded", 413)
            tag = _local(c.tag)
            if tag == "point":
                self._point(c)
            elif tag == "obs":
                self._obs(c)
            elif tag == "height-differences":
                self._hdiffs(c)
            elif tag == "vectors":
                self._vectors(c)
            elif tag == "coordinates":
                self._coordinates(c)
            else:
                self._element(c, where)

    # -- points -----------------------------------------------------------------------------
    def _point(self, el) -> None:
        self._attributes(el, {"id", "x", "y", "z", "fix", "adj"}, "<point>")
        pid = el.attrib.get("id")
        if not pid:
            raise _refuse("<point> without id", "invalid_gama_xml")
        where = f"<point id={pid!r}>"
        p = self.points.setdefault(pid, {"x": None, "y": None, "z": None, "fix": set(),
                                         "adj": set(), "constrained": set()})
        p.pop("undeclared", None)
        x, y, z = (_number(el, a, where) for a in ("x", "y", "z"))
        if (x is None) != (y is None):
            raise _refuse(f"{where}: x and y come together", "invalid_gama_xml")
        if x is not None:
            p["x"], p["y"] = x, y
        if z is not None:
            p["z"] = z
        for attr in ("fix", "adj"):
            raw = el.attrib.get(attr)
            if raw is None:
                continue
            if raw not in ("xy", "xyz", "z", "XY", "XYZ", "XYz", "xyZ", "Z"):
                raise _refuse(f"{where}: {attr}={raw!r} is one of xy, xyz, z (capitals: "
                              "constrained)", "invalid_gama_xml")
            axes = {"x", "y"} if raw.lower().startswith("xy") else set()
            if raw.lower().endswith("z"):
                axes.add("z")
            self.plan |= "x" in axes
            self.heights |= "z" in axes
            p[attr] |= axes
            if attr == "adj":
                if raw.startswith("XY"):
                    p["constrained"] |= {"x", "y"}
                if raw.endswith("Z"):
                    p["constrained"].add("z")

    def _touch(self, *ids: str) -> None:
        for pid in ids:
            self.points.setdefault(pid, {"x": None, "y": None, "z": None, "fix": set(),
                                         "adj": set(), "constrained": set(),
                                         "undeclared": True})

    # -- observations -----------------------------------------------------------------------
    def _add(self, obs: dict[str, Any], tag: str, ends: tuple[str, ...], dms: bool = False
             ) -> int:
        self.observations.append(obs)
        self.ctx.tags.append(tag)
        self.ctx.ends.append(ends)
        self.ctx.dms.append(dms)
        return len(self.observations) - 1

    def _std_distance(self, d: float) -> float:
        a, b, c = self.distance_stdev
        return a + b * (d / 1000.0) ** c

    def _obs(self, el) -> None:
        self._attributes(el, {"from", "from_dh"}, "<obs>")
        station = el.attrib.get("from")
        obs_dh = _number(el, "from_dh", "<obs>", 0.0)
        set_name = None
        rows: list[tuple[int, float]] = []       # (observation index, unit scale of its std)
        cov = None
        for c in el:
            tag = _local(c.tag)
            if tag == "cov-mat":
                cov = self._cov(c, f"<obs from={station!r}>")
                continue
            if cov is not None:
                raise _refuse(f"<obs from={station!r}>: observations after <cov-mat>",
                              "invalid_gama_xml")
            where = f"<obs from={station!r}> <{tag}>"
            if tag not in ("direction", "distance", "angle", "s-distance", "z-angle",
                           "azimuth"):
                self._element(c, f"<obs from={station!r}>")
                continue
            allowed = {"to", "val", "stdev", "from_dh", "to_dh", "from"}
            if tag == "angle":
                allowed = {"from", "bs", "fs", "val", "stdev", "from_dh", "bs_dh", "fs_dh"}
            if tag == "direction":
                allowed = {"to", "val", "stdev", "from_dh", "to_dh"}
            self._attributes(c, allowed, where)
            frm = c.attrib.get("from", station)
            raw = c.attrib.get("val")
            if not frm or raw is None:
                raise _refuse(f"{where}: needs a station (from) and val", "invalid_gama_xml")
            std = _number(c, "stdev", where)
            if tag == "angle":
                bs, fs = c.attrib.get("bs"), c.attrib.get("fs")
                if not bs or not fs:
                    raise _refuse(f"{where}: needs bs and fs", "invalid_gama_xml")
                value, dms = _angle(raw, where)
                k = self._add({"type": "angle", "station": frm, "from": bs, "to": fs,
                               "value": value}, "angle", (frm, bs, fs), dms)
                self._touch(frm, bs, fs)
                rows.append((k, self._angle_std(std, "angle", dms, where, k)))
                self.plan = True
                continue
            to = c.attrib.get("to")
            if not to:
                raise _refuse(f"{where}: needs to", "invalid_gama_xml")
            self._touch(frm, to)
            fdh = _number(c, "from_dh", where, obs_dh)
            tdh = _number(c, "to_dh", where, 0.0)
            if tag in ("distance", "s-distance"):
                value = _number(c, "val", where)
                kind = "distance" if tag == "distance" else "slope_distance"
                o = {"type": kind, "from": frm, "to": to, "value": value}
                if kind == "slope_distance":
                    o.update(self._dh(fdh, tdh))
                    self.heights = True
                self.plan = True
                k = self._add(o, tag, (frm, to))
                sd = std if std is not None else self._std_distance(value)
                o["std"] = sd * MM
                self._where[k] = f"{where} (stdev or distance-stdev)"
                rows.append((k, MM))
                continue
            value, dms = _angle(raw, where)
            if tag == "direction":
                if set_name is None:
                    n = self.sets.get(frm, 0)
                    self.sets[frm] = n + 1
                    set_name = frm if n == 0 else f"{frm}#{n + 1}"
                o = {"type": "direction", "station": frm, "to": to, "value": value,
                     "set": set_name}
                key = "direction"
                self.plan = True
            elif tag == "azimuth":
                o = {"type": "azimuth", "from": frm, "to": to,
                     "value": (value + self.ctx.frame.north) % 400.0}
                key = "azimuth"
                self.plan = True
            else:
                o = {"type": "zenith_angle", "from": frm, "to": to, "value": value,
                     **self._dh(fdh, tdh)}
                key = "zenith"
                self.heights = True
            k = self._add(o, tag, (frm, to), dms)
            rows.append((k, self._angle_std(std, key, dms, where, k)))
        self._cluster(rows, cov, f"<obs from={station!r}>")

    @staticmethod
    def _dh(fdh: float, tdh: float) -> dict[str, float]:
        return {k: v for k, v in (("from_dh", fdh), ("to_dh", tdh)) if v}

    def _angle_std(self, std: float | None, key: str, dms: bool, where: str, k: int) -> float:
        """Set the std (gon) of observation k and return the scale of its unit to gon: cc,
        or sexagesimal seconds for a d-m-s value (Gama scales such rows by 1/0.324)."""
        scale = CC * (SEXAGESIMAL_SECOND_IN_CC if dms else 1.0)
        sd = std if std is not None else self.stdev[key]
        self.observations[k]["std"] = sd * scale
        self._where[k] = f"{where} (stdev or the default {key}-stdev)".replace(
            "zenith-", "zenith-angle-")
        return scale

    def _cov(self, el, where: str) -> dict[str, Any]:
        self._attributes(el, {"dim", "band"}, f"{where} <cov-mat>")
        dim, band = _number(el, "dim", where), _number(el, "band", where)
        if dim is None or band is None or dim != int(dim) or band != int(band) or dim < 1 \
                or not 0 <= band < dim:
            raise _refuse(f"{where} <cov-mat>: dim ≥ 1 and 0 ≤ band < dim (integers)",
                          "invalid_gama_xml")
        dim, band = int(dim), int(band)
        for sub in el:
            self._element(sub, f"{where} <cov-mat>")
        try:
            values = [float(v) for v in (el.text or "").split()]
        except ValueError:
            raise _refuse(f"{where} <cov-mat>: the elements are numbers",
                          "invalid_gama_xml") from None
        expected = dim * (band + 1) - band * (band + 1) // 2
        if len(values) != expected or not all(map(math.isfinite, values)):
            raise _refuse(f"{where} <cov-mat dim={dim} band={band}>: {expected} finite "
                          f"elements (the upper band by rows), {len(values)} given",
                          "invalid_gama_xml")
        M = [[0.0] * dim for _ in range(dim)]
        it = iter(values)
        for r in range(dim):
            for c in range(r, min(dim, r + band + 1)):
                M[r][c] = M[c][r] = next(it)
        return {"dim": dim, "band": band, "matrix": M}

    def _cluster(self, rows: list[tuple[int, float]], cov: dict | None, where: str) -> None:
        """Apply a cluster's <cov-mat> (units: each row's scale) to its observations: band 0
        → individual std; band > 0 → one `correlated` entry."""
        if cov is None:
            for k, _s in rows:
                if not self.observations[k]["std"] > 0:
                    raise _refuse(f"no standard deviation: {self._where.get(k, where)}",
                                  "invalid_gama_xml")
            return
        if cov["dim"] != len(rows):
            raise _refuse(f"{where} <cov-mat dim={cov['dim']}>: the cluster has {len(rows)} "
                          "observations", "invalid_gama_xml")
        M = cov["matrix"]
        scales = [s for _k, s in rows]
        if cov["band"] == 0:
            for (k, s), r in zip(rows, range(len(rows)), strict=True):
                if not M[r][r] > 0:
                    raise _refuse(f"{where} <cov-mat>: variances must be positive",
                                  "invalid_gama_xml")
                self.observations[k]["std"] = math.sqrt(M[r][r]) * s
            return
        full = [[M[i][j] * scales[i] * scales[j] for j in range(len(rows))]
                for i in range(len(rows))]
        for k, _s in rows:
            self.observations[k].pop("std", None)
        self.correlated.append({"observations": [k for k, _s in rows], "covariance": full})

    def _hdiffs(self, el) -> None:
        self._attributes(el, set(), "<height-differences>")
        rows: list[tuple[int, float]] = []
        cov = None
        for c in el:
            tag = _local(c.tag)
            if tag == "cov-mat":
                cov = self._cov(c, "<height-differences>")
                continue
            if tag != "dh":
                self._element(c, "<height-differences>")
                continue
            where = "<height-differences> <dh>"
            self._attributes(c, {"from", "to", "val", "stdev", "dist"}, where)
            frm, to = c.attrib.get("from"), c.attrib.get("to")
            value = _number(c, "val", where)
            if not frm or not to or value is None:
                raise _refuse(f"{where}: needs from, to and val", "invalid_gama_xml")
            dist = _number(c, "dist", where, 0.0)
            std = _number(c, "stdev", where)
            sd = std if std is not None else self.ctx.sigma_apr * math.sqrt(max(dist, 0.0))
            self._touch(frm, to)
            k = self._add({"type": "height_difference", "from": frm, "to": to,
                           "value": value, "std": sd * MM}, "dh", (frm, to))
            self._where[k] = f"{where} {frm}→{to} (stdev, or dist with sigma-apr)"
            rows.append((k, MM))
            self.heights = True
        self._cluster(rows, cov, "<height-differences>")

    def _vectors(self, el) -> None:
        self._attributes(el, set(), "<vectors>")
        vecs: list[tuple[str, str, list[float]]] = []
        cov = None
        for c in el:
            tag = _local(c.tag)
            if tag == "cov-mat":
                cov = self._cov(c, "<vectors>")
                continue
            if tag != "vec":
                self._element(c, "<vectors>")
                continue
            where = "<vectors> <vec>"
            self._attributes(c, {"from", "to", "dx", "dy", "dz", "from_dh", "to_dh"}, where)
            frm, to = c.attrib.get("from"), c.attrib.get("to")
            d = [_number(c, a, where) for a in ("dx", "dy", "dz")]
            if not frm or not to or any(v is None for v in d):
                raise _refuse(f"{where}: needs from, to, dx, dy, dz", "invalid_gama_xml")
            fdh, tdh = _number(c, "from_dh", where, 0.0), _number(c, "to_dh", where, 0.0)
            bx, by = self.ctx.frame.to_baarda(d[0], d[1])
            vecs.append((frm, to, [bx, by, d[2] + fdh - tdh]))
            self._touch(frm, to)
        if cov is None or cov["dim"] != 3 * len(vecs):
            raise _refuse("<vectors>: a <cov-mat> of dimension 3 per <vec> is required",
                          "invalid_gama_xml")
        M = cov["matrix"]
        for i, (frm, to, value) in enumerate(vecs):
            for j in range(len(vecs)):
                if j != i and any(M[3 * i + a][3 * j + b] for a in range(3) for b in range(3)):
                    raise _refuse("<vectors>: covariances between different vectors are not "
                                  "supported (one 3×3 block per <vec>)")
            mirror = -1.0 if self.ctx.frame.mirror else 1.0
            perm, sign = (1, 0, 2), (mirror, 1.0, 1.0)     # baarda (x, y, z) from Gama's
            block = [[M[3 * i + perm[a]][3 * i + perm[b]] * sign[a] * sign[b] * MM * MM
                      for b in range(3)] for a in range(3)]
            self._add({"type": "gnss_baseline", "from": frm, "to": to, "value": value,
                       "covariance": block}, "vec", (frm, to))
        self.plan = self.heights = True

    def _coordinates(self, el) -> None:
        self._attributes(el, set(), "<coordinates>")
        pts: list[tuple[str, float | None, float | None, float | None]] = []
        cov = None
        for c in el:
            tag = _local(c.tag)
            if tag == "cov-mat":
                cov = self._cov(c, "<coordinates>")
                continue
            if tag != "point":
                self._element(c, "<coordinates>")
                continue
            where = "<coordinates> <point>"
            self._attributes(c, {"id", "x", "y", "z", "fix", "adj"}, where)
            pid = c.attrib.get("id")
            if pid and ("fix" in c.attrib or "adj" in c.attrib):   # also a point definition
                self._point(c)
            x, y, z = (_number(c, a, where) for a in ("x", "y", "z"))
            if not pid or (x is None) != (y is None) or (x is None and z is None):
                raise _refuse(f"{where}: needs id and x with y and/or z", "invalid_gama_xml")
            pts.append((pid, x, y, z))
            self._touch(pid)
            self.plan |= x is not None
            self.heights |= z is not None
        self._pending_coordinates.append((pts, cov, len(self.observations)))
        # placeholders keep the request order; filled in _request (the dimension is known then)
        self._add({"type": "coordinates"}, "coordinates", tuple(p[0] for p in pts))

    # -- the request ------------------------------------------------------------------------
    def _dimension(self) -> int:
        if self.plan and self.heights:
            return 3
        return 2 if self.plan else 1

    def _coordinate_observation(self, pts, cov, dim: int) -> dict[str, Any]:
        axes_of = []
        for _pid, x, _y, z in pts:
            axes = ([0, 1] if x is not None else []) + ([2] if z is not None else [])
            if dim == 1:
                axes = [2] if z is not None else axes
            axes_of.append(axes)
        d = {1: 1, 2: 2, 3: 3}[dim]
        for (pid, *_r), axes in zip(pts, axes_of, strict=True):
            want = [2] if dim == 1 else ([0, 1] if dim == 2 else [0, 1, 2])
            if axes != want:
                raise _refuse(f"<coordinates> <point id={pid!r}>: a coordinate observation "
                              f"gives all {d} coordinates of the network's points here")
        n = sum(len(a) for a in axes_of)
        if cov is None or cov["dim"] != n:
            raise _refuse(f"<coordinates>: a <cov-mat> of dimension {n} is required",
                          "invalid_gama_xml")
        value: list[float] = []
        for _pid, x, y, z in pts:
            bx, by = self.ctx.frame.to_baarda(x, y)
            value += [z] if dim == 1 else [bx, by, *([z] if dim == 3 else [])]
        # reorder within each point block (x ↔ y) and mirror signs
        C = [[0.0] * n for _ in range(n)]
        M = cov["matrix"]
        idx, sign = [], []
        o = 0
        for axes in axes_of:
            local = list(range(o, o + len(axes)))
            for a in axes:
                if a == 0:
                    idx.append(local[axes.index(1)])
                    sign.append(-1.0 if self.ctx.frame.mirror else 1.0)
                elif a == 1:
                    idx.append(local[axes.index(0)])
                    sign.append(1.0)
                else:
                    idx.append(local[axes.index(2)])
                    sign.append(1.0)
            o += len(axes)
        for i in range(n):
            for j in range(n):
                C[i][j] = M[idx[i]][idx[j]] * sign[i] * sign[j] * MM * MM
        names = [p[0] for p in pts]
        obs: dict[str, Any] = {"type": "coordinates", "value": value, "covariance": C}
        if len(names) == 1:
            obs["point"] = names[0]
        else:
            obs["points"] = names
        return obs

    def _request(self) -> dict[str, Any]:
        dim = self._dimension()
        self.ctx.dimension = dim
        for pts, cov, k in self._pending_coordinates:
            self.observations[k] = self._coordinate_observation(pts, cov, dim)
        points, datum, undeclared = [], [], []
        vertical = {n for o in self.observations if o["type"] in VERTICAL
                    for n in (o.get("points") or [o.get("point"), o.get("from"), o.get("to")])}
        axes_all = ["z"] if dim == 1 else ["x", "y", "z"][:dim]
        for pid, p in self.points.items():
            if p.get("undeclared"):
                undeclared.append(pid)
                continue
            bx, by = self.ctx.frame.to_baarda(p["x"], p["y"])
            coords = [p["z"]] if dim == 1 else ([bx, by] + ([p["z"]] if dim == 3 else []))
            adj = p["adj"] - p["fix"]
            if dim == 3 and p["z"] is None and "z" in adj and pid not in vertical:
                # Gama: a height neither given nor observed is not an unknown (the point is
                # reported with its plan coordinates only)
                adj = adj - {"z"}
                self.ctx.no_height.add(pid)
            free = [a for a in axes_all if a in adj]
            fixed = [a for a in axes_all if a not in adj]
            for k, a in enumerate(axes_all):
                if a in fixed and coords[k] is None:
                    if a in p["fix"]:
                        raise _refuse(f"<point id={pid!r}>: the {a} coordinate is fixed but "
                                      "not given", "invalid_gama_xml")
                    coords[k] = 0.0     # neither fixed nor adjusted: unused by Gama, held
            entry: dict[str, Any] = {"name": pid}
            if any(v is not None for v in coords):
                entry["coordinates"] = coords
            entry["fixed"] = True if len(fixed) == len(axes_all) else (fixed or False)
            points.append(entry)
            cons = [a for a in axes_all if a in p["constrained"] and a in free]
            if cons:
                self.ctx.constrained.add(pid)
                datum.append(pid if cons == free else {"point": pid, "axes": cons})
        self.ctx.points = [p["name"] for p in points]
        if not points:
            raise _refuse("the gama-local document declares no <point>", "invalid_gama_xml")
        if not self.observations:
            raise _refuse("the gama-local document has no observations", "invalid_gama_xml")
        req: dict[str, Any] = {"dimension": dim, "angle_unit": "gon", "points": points,
                               "observations": self.observations}
        if datum:                  # constrained coordinates: the datum of what is left free
            req["datum"] = {"points": datum}
        if self.correlated:
            req["correlated"] = self.correlated
        # Gama's tol-abs (mm; its default when absent) → options.tolerance_absolute (m)
        # and its angular terms weighted by sigma-apr (cc) over σ (network.cpp, test_abs_term)
        req["options"] = {"tolerance_absolute": self.ctx.tol_abs / 1000.0,
                          "tolerance_angular_reference": self.ctx.sigma_apr * CC}
        if undeclared:
            req["options"]["ignore_undeclared_points"] = True
        return req


def read_gama(body: bytes) -> tuple[dict[str, Any], GamaContext]:
    """A gama-local input document → (the JSON request of POST /v1/adjust/network, the
    context the XML writer needs). Raises ProblemError (422) naming what is wrong."""
    try:
        root = fromstring(body, forbid_dtd=True, forbid_entities=True, forbid_external=True)
    except DefusedXmlException as e:
        raise _refuse(f"the XML document declares a DTD, entities or external references, "
                      f"which are refused ({type(e).__name__})", "xml_forbidden") from None
    except ParseError as e:
        raise _refuse(f"the body is not well-formed XML: {e}", "invalid_xml") from None
    reader = _Reader()
    try:
        return reader.read(root), reader.ctx
    except RecursionError:
        raise _refuse("the XML document nests elements too deeply", "invalid_gama_xml") \
            from None

"""baarda against GNU Gama on Gama's own test networks (issue 19): every gama-local input
(``*.gkf``, searched recursively) in the directory given is posted in-process to
``POST /v1/adjust/network`` as ``Content-Type: application/xml`` with ``Accept:
application/xml``; both baarda's and Gama's adjustment XML (``NAME.gama-2.33.xml`` beside the
input, or ``--answer-suffix``) are read by the same reader and compared: degrees of freedom,
adjusted coordinates, their standard deviations (diagonal of ``<cov-mat>``, as sorted lists:
Gama orders its unknowns its own way), residuals
(adj − obs, in mm / cc), Gama's ``qrr`` and ``f``. Prints a Markdown table.

    python bench/gama_refdata.py DIR [--answer-suffix .gama-2.33.xml]

The directory is an argument (no default): Gama's test data are GPL-licensed and are not part
of baarda."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

from fastapi.testclient import TestClient

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.main import create_app

NS = "{http://www.gnu.org/software/gama/gama-local-adjustment}"


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _child(el, name: str):
    for c in el:
        if _local(c.tag) == name:
            return c
    return None


def _float(el, name: str) -> float | None:
    c = _child(el, name)
    try:
        return float(c.text) if c is not None and c.text else None
    except ValueError:
        return None


def read_adjustment(text: bytes) -> dict[str, Any]:
    """The numbers compared of a gama-local adjustment XML document."""
    root = ElementTree.fromstring(text)
    out: dict[str, Any] = {"dof": None, "coords": {}, "std": [], "obs": []}
    summary = _child(root, "network-processing-summary")
    if summary is not None:
        eq = _child(summary, "project-equations")
        if eq is not None:
            dof = _float(eq, "degrees-of-freedom")
            out["dof"] = None if dof is None else int(dof)
    coords = _child(root, "coordinates")
    if coords is not None:
        adjusted = _child(coords, "adjusted")
        for p in adjusted if adjusted is not None else []:
            pid = _child(p, "id").text
            out["coords"][pid] = {_local(c.tag).lower(): float(c.text) for c in p
                                  if _local(c.tag).lower() in ("x", "y", "z")}
        cov = _child(coords, "cov-mat")
        if cov is not None:
            dim, band = int(_child(cov, "dim").text), int(_child(cov, "band").text)
            flt = [float(c.text) for c in cov if _local(c.tag) == "flt"]
            k, diag = 0, []
            for r in range(dim):
                width = min(band, dim - 1 - r) + 1
                diag.append(flt[k] if k < len(flt) else math.nan)
                k += width
            out["std"] = [math.sqrt(max(v, 0.0)) for v in diag]
    observations = _child(root, "observations")
    for o in observations if observations is not None else []:
        obs, adj = _float(o, "obs"), _float(o, "adj")
        out["obs"].append({"tag": _local(o.tag), "obs": obs, "adj": adj,
                           "qrr": _float(o, "qrr"), "f": _float(o, "f")})
    return out


ANGULAR = {"direction", "angle", "zenith-angle", "azimuth"}


def _residual(o: dict[str, Any]) -> float:
    """adj − obs in mm or cc (angles wrapped to ±200 gon)."""
    if o["obs"] is None or o["adj"] is None:
        return math.nan
    v = o["adj"] - o["obs"]
    if o["tag"] in ANGULAR:
        v = (v + 200.0) % 400.0 - 200.0
        return v * 1e4
    return v * 1e3


def compare(ours: dict[str, Any], gama: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"dof": f"{ours['dof']}/{gama['dof']}"}
    common = set(ours["coords"]) & set(gama["coords"])
    dc = [abs(ours["coords"][p][a] - gama["coords"][p][a]) for p in common
          for a in gama["coords"][p] if a in ours["coords"][p]]
    row["coord"] = max(dc) if dc else math.nan
    row["points"] = f"{len(common)}/{len(gama['coords'])}"
    if len(ours["std"]) == len(gama["std"]) and gama["std"]:
        # Gama's <cov-mat> is in its own order of unknowns: compared as sorted lists
        ratios = [o / g - 1.0 for o, g in zip(sorted(ours["std"]), sorted(gama["std"]),
                                              strict=True) if g > 1e-9]
        row["std"] = max((abs(r) for r in ratios), default=0.0)
    else:
        row["std"] = math.nan
    if len(ours["obs"]) == len(gama["obs"]):
        pairs = list(zip(ours["obs"], gama["obs"], strict=True))
        row["v"] = max((abs(_residual(a) - _residual(b)) for a, b in pairs), default=0.0)
        row["qrr"] = max((abs(a["qrr"] - b["qrr"]) for a, b in pairs
                          if a["qrr"] is not None and b["qrr"] is not None), default=0.0)
        row["f"] = max((abs(a["f"] - b["f"]) for a, b in pairs
                        if a["f"] is not None and b["f"] is not None), default=0.0)
    else:
        row["v"] = row["qrr"] = row["f"] = math.nan
        row["obs"] = f"{len(ours['obs'])}/{len(gama['obs'])} rows"
    return row


def _fmt(v: Any, spec: str) -> str:
    if isinstance(v, float):
        return "–" if math.isnan(v) else format(v, spec)
    return str(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("directory", type=Path)
    ap.add_argument("--answer-suffix", default=".gama-2.33.xml")
    args = ap.parse_args(argv)
    client = TestClient(create_app())
    files = sorted(args.directory.rglob("*.gkf"))
    print("| file | status | dof (baarda/Gama) | points | max Δ coordinate [m] "
          "| max abs(σ ratio − 1) | max Δ residual [mm, cc] | max Δ qrr | max Δ f [%] |")
    print("|---|---|---|---|---|---|---|---|---|")
    agree = 0
    for f in files:
        answer = f.with_name(f.name[: -len(".gkf")] + args.answer_suffix)
        name = str(f.relative_to(args.directory))
        r = client.post("/v1/adjust/network", content=f.read_bytes(),
                        headers={"Content-Type": "application/xml",
                                 "Accept": "application/xml"})
        if r.status_code != 200:
            detail = r.json().get("code", "") if r.headers.get("content-type", "").endswith(
                "json") else ""
            print(f"| {name} | {r.status_code} {detail} | | | | | | | |")
            continue
        if not answer.exists():
            print(f"| {name} | 200, no Gama answer | | | | | | | |")
            continue
        row = compare(read_adjustment(r.content), read_adjustment(answer.read_bytes()))
        ok = row["coord"] < 1e-4 and (math.isnan(row["std"]) or row["std"] < 1e-3) and \
            row["dof"].split("/")[0] == row["dof"].split("/")[1]
        agree += ok
        print(f"| {name} | 200{' agrees' if ok else ''} | {row['dof']} | {row['points']} | "
              f"{_fmt(row['coord'], '.2e')} | {_fmt(row['std'], '.2e')} | "
              f"{_fmt(row['v'], '.3f')} | {_fmt(row['qrr'], '.3f')} | "
              f"{_fmt(row['f'], '.3f')} |")
    print(f"\n{agree} of {len(files)} networks agree (coordinates within 0.1 mm, standard "
          "deviations within 0.1 %, equal degrees of freedom).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

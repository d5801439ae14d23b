"""The ``baarda`` command: estimation with self-diagnosis from the terminal.

    baarda fit circle2d points.csv --sigma 0.01 --html report.html
    baarda adjust design.json --fail-on suspect
    baarda network network.json --html plan.html
    baarda check monte-carlo request.json --samples 500 --seed 1
    baarda report result.json --request request.json

Runs the engine in-process by default (``baarda.client.Client()``), or against a service with
``--url``. Prints a summary (``--json``: the response JSON). Exit status: 0 done, 1 the
service rejected the problem (its code, detail and field path on stderr), 2 usage or input
file error, 3 the verdict is at or beyond ``--fail-on`` (weak or suspect).

Nothing heavy is imported before the arguments are parsed (no pydantic, numpy or httpx), so
``baarda --help`` and usage errors answer at once."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import summary
from .inputs import InputFileError, read_json, read_points
from .progress import Bar

if TYPE_CHECKING:
    from .client import BaardaError, Client

EXIT_OK, EXIT_PROBLEM, EXIT_USAGE, EXIT_VERDICT = 0, 1, 2, 3

# copies, so that parsing needs no pydantic (tests/test_cli.py checks they are the same):
# schemas.catalog.CATALOG_POINT_MODEL_NAMES and baarda.client.MOTION_OPERATIONS
CATALOG_POINT_MODEL_NAMES = ("circle2d", "ellipse2d", "line2d", "plane3d", "sphere3d",
                             "cylinder3d")
MOTION_OPERATIONS = ("compose", "invert", "relative", "convert")

# --fail-on: how bad each verdict is; "unchecked" (no redundancy) and a design's
# "undetermined" count as weak and suspect: nothing was checked / nothing is determined
VERDICT_SEVERITY = {"ok": 0, "weak": 1, "unchecked": 1, "suspect": 2, "undetermined": 2}

FIT_JSON_MODELS = ("expression", "basis", "camera", "intersection2d", "transform2d",
                   "transform3d", "triangulation")
DESIGN_KINDS = ("linear", "expression", *CATALOG_POINT_MODEL_NAMES, "transform2d",
                "transform3d", "basis", "intersection2d", "triangulation")
PROPAGATE_KINDS = ("rotation", "area", "circularity", "matrix-inverse", "expression",
                   *(f"motion-{op}" for op in MOTION_OPERATIONS))


class UsageError(Exception):
    """Wrong use of the command (exit status 2)."""


def _positive(text: str) -> float:
    """argparse type: a finite number > 0 (else a usage error, exit status 2)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value > 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def _probability(text: str) -> float:
    value = _positive(text)
    if value >= 1:
        raise argparse.ArgumentTypeError(f"must lie in (0, 1), got {text}")
    return value


def _count(minimum: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {text}")
        return value
    parse.__name__ = f"integer ≥ {minimum}"
    return parse


def _units(text: str) -> dict[str, Any]:
    """argparse type: ``options.units`` from ``KEY=UNIT[,KEY=UNIT…]`` with KEY ``parameters``
    (every parameter), ``parameters.NAME`` (one parameter) or ``observations``, or from the
    JSON object itself (``{"parameters": {"r": "m"}, "observations": "m"}``)."""
    text = text.strip()
    if text.startswith("{"):
        try:
            units = json.loads(text)
        except json.JSONDecodeError as exc:
            raise argparse.ArgumentTypeError(f"not a JSON object: {exc.msg}") from None
        if not isinstance(units, dict):
            raise argparse.ArgumentTypeError("not a JSON object")
        return units
    units: dict[str, Any] = {}
    names: dict[str, str] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, unit = (x.strip() for x in item.partition("="))
        if not sep or not unit:
            raise argparse.ArgumentTypeError(f"{item!r}: expected KEY=UNIT (KEY: parameters, "
                                             "parameters.NAME or observations)")
        if key in ("parameters", "observations"):
            units[key] = unit
        elif key.startswith("parameters.") and key[len("parameters."):]:
            names[key[len("parameters."):]] = unit
        else:
            raise argparse.ArgumentTypeError(f"{key!r}: KEY is parameters, parameters.NAME or "
                                             "observations")
    if names:
        if "parameters" in units:
            raise argparse.ArgumentTypeError("give parameters=UNIT (every parameter) or "
                                             "parameters.NAME=UNIT, not both")
        units["parameters"] = names
    if not units:
        raise argparse.ArgumentTypeError("no unit given: expected KEY=UNIT")
    return units


def _point_dim(model: str) -> int:
    from app.catalog import catalog_model
    return catalog_model(model)[0].point_dim


# -- the parser ------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    out = common.add_argument_group("service and output")
    out.add_argument("--url", help="a running baarda service (default: run in-process)")
    out.add_argument("--json", action="store_true", help="print the response JSON")
    out.add_argument("--timeout", type=_positive, default=120.0,
                     help="seconds to wait for the service (default 120)")
    out.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                     help="progress bar on stderr (default: when stderr is a terminal)")

    gate = argparse.ArgumentParser(add_help=False)
    gate.add_argument("--fail-on", choices=("weak", "suspect"),
                      help="exit status 3 when the verdict is this or worse (weak: also "
                           "suspect and unchecked; suspect: a test rejects): a gate for "
                           "scripts and CI")

    levels = argparse.ArgumentParser(add_help=False)
    lev = levels.add_argument_group("test levels").add_mutually_exclusive_group()
    lev.add_argument("--delta0", type=_positive, help="non-centrality δ0 (default 4.13)")
    lev.add_argument("--alpha", type=_probability, help="significance of the outlier tests "
                                                        "(default 0.001)")

    units = argparse.ArgumentParser(add_help=False)
    units.add_argument("--units", type=_units, metavar="KEY=UNIT,…",
                       help="units printed next to the values (options.units; labels only): "
                            "parameters=UNIT, parameters.NAME=UNIT, observations=UNIT, "
                            "comma-separated, or the JSON object; replaces those of the "
                            "request")

    est = argparse.ArgumentParser(add_help=False, parents=[gate, levels, units])
    est.add_argument("--html", metavar="FILE", help="write the HTML quality report to FILE")
    g = est.add_argument_group("estimation options (override those of a JSON request)")
    sig = g.add_mutually_exclusive_group()
    sig.add_argument("--sigma", type=_positive, help="one standard deviation for every "
                                                     "coordinate (or observation)")
    sig.add_argument("--sigmas-column", metavar="COL",
                     help="CSV column (0-based index or header name) with one standard "
                          "deviation per point")
    strat = g.add_mutually_exclusive_group()
    strat.add_argument("--snooping", action="store_true", help="Baarda's data snooping")
    strat.add_argument("--robust", choices=("huber", "biweight", "truncated"),
                       help="robust M-estimation with this norm")
    strat.add_argument("--ransac", action="store_true",
                       help="RANSAC/MSAC start (catalog point models)")
    g.add_argument("--seed", type=int, help="RANSAC seed")
    g.add_argument("--max-removals", type=_count(0),
                   help="data snooping: at most this many groups")

    p = argparse.ArgumentParser(prog="baarda", description=__doc__.split("\n\n")[0],
                                epilog="Run `baarda COMMAND --help` for a command's options.")
    p.add_argument("--version", action="version", version=f"baarda {_version()}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    f = sub.add_parser("fit", parents=[common, est], help="fit a model to points or a request",
                       description="Fit a catalog model to points (CSV: x,y[,z] per line, "
                                   "optional header, # comments; or a JSON request), or "
                                   "post a request to /v1/fit/<model>. Several files: one "
                                   "fit each (a batch, with a progress bar).")
    f.add_argument("model", choices=(*CATALOG_POINT_MODEL_NAMES, *FIT_JSON_MODELS),
                   metavar="MODEL", help="point models (CSV or JSON): "
                   f"{', '.join(CATALOG_POINT_MODEL_NAMES)}; request JSON only: "
                   f"{', '.join(FIT_JSON_MODELS)}")
    f.add_argument("files", nargs="+", metavar="FILE")

    a = sub.add_parser("adjust", parents=[common, est], help="linear adjustment",
                       description="Linear Gauss–Markov adjustment of a "
                                   "LinearAdjustmentRequest JSON (/v1/adjust/linear).")
    a.add_argument("files", nargs="+", metavar="FILE")

    c = sub.add_parser("check", parents=[common], help="Monte Carlo self-check",
                       description="Monte Carlo self-check (/v1/check/monte-carlo) of a "
                                   "MonteCarloRequest JSON, of a linear request JSON, or "
                                   "(with --model) of points.")
    c.add_argument("kind", choices=("monte-carlo",))
    c.add_argument("file", metavar="FILE")
    c.add_argument("--samples", type=_count(1), help="K, the number of samples")
    c.add_argument("--seed", type=int, help="seed of the simulation")
    c.add_argument("--noise-scale", type=_positive, help="simulate with c·σ")
    c.add_argument("--model", choices=CATALOG_POINT_MODEL_NAMES,
                   help="FILE holds points (CSV or a points request) of this catalog model")
    c.add_argument("--sigma", type=_positive,
                   help="with --model and a CSV: σ of the coordinates")

    n = sub.add_parser("network", parents=[common, gate, levels, units],
                       help="geodetic network adjustment",
                       description="Adjust a geodetic network (/v1/adjust/network) from a "
                                   "NetworkRequest JSON: points, observations (levelling, "
                                   "distances, directions, angles, GNSS baselines, …); "
                                   "prints the verdict, the points with their error "
                                   "ellipses and the flagged observations.")
    n.add_argument("file", metavar="FILE")
    n.add_argument("--html", metavar="FILE",
                   help="write the HTML report (the network plan with ellipses) to FILE")
    n.add_argument("--snooping", action="store_true", help="Baarda's data snooping")
    n.add_argument("--max-removals", type=_count(0),
                   help="data snooping: at most this many observations")
    n.add_argument("--solver", choices=("auto", "dense", "sparse"),
                   help="dense QR or sparse normal equations (default auto)")

    d = sub.add_parser("design", parents=[common, gate, units],
                       help="plan precision and reliability",
                       description="Precision and reliability of a planned configuration "
                                   "(/v1/design/<kind>) from a request JSON.")
    d.add_argument("kind", choices=DESIGN_KINDS, metavar="KIND",
                   help=", ".join(DESIGN_KINDS))
    d.add_argument("file", metavar="FILE")

    m = sub.add_parser("compare", parents=[common], help="model selection",
                       description="Compare candidate models (/v1/compare/<kind>).")
    m.add_argument("kind", choices=("expression", "points"))
    m.add_argument("file", metavar="FILE")

    u = sub.add_parser("propagate", parents=[common], help="uncertainty propagation",
                       description="Propagate uncertainty (/v1/propagate/<kind>; motions: "
                                   "motion-<operation>).")
    u.add_argument("kind", choices=PROPAGATE_KINDS, metavar="KIND",
                   help=", ".join(PROPAGATE_KINDS))
    u.add_argument("file", metavar="FILE")

    r = sub.add_parser("report", parents=[common], help="HTML report of a stored response",
                       description="Write the HTML quality report (--html FILE, default "
                                   "report.html) of a response JSON saved with --json. Give "
                                   "the request too (--request, or FILE as "
                                   '{"result": …, "request": …}) for the pictures of the '
                                   "data: points, fitted entity, residual vectors.")
    r.add_argument("file", metavar="FILE")
    r.add_argument("--request", metavar="FILE",
                   help="the request that produced the response (points or network)")
    r.add_argument("--html", metavar="FILE", help="where to write it (default report.html)")
    return p


def _version() -> str:
    from .version import __version__
    return __version__


# -- requests from the command line ----------------------------------------------------------
def _options(args: argparse.Namespace, request: dict[str, Any]) -> dict[str, Any]:
    """The request with the command-line estimation options merged into ``options``."""
    opts = dict(request.get("options") or {})
    robust, ransac, seed = (getattr(args, k, None) for k in ("robust", "ransac", "seed"))
    if args.snooping:
        opts["outliers"] = "snooping"
    if robust:
        opts["robust"] = {**(opts.get("robust") or {}), "norm": robust}
    if ransac or (seed is not None and "ransac" in opts):
        ransac = dict(opts.get("ransac") or {})
        if seed is not None:
            ransac["seed"] = seed
        opts["ransac"] = ransac
    elif seed is not None:
        raise UsageError("--seed is the RANSAC seed: use it with --ransac")
    if args.max_removals is not None:
        opts["max_removals"] = args.max_removals
    if args.delta0 is not None:
        opts["delta0"] = args.delta0
        opts.pop("alpha", None)
    if args.alpha is not None:
        opts["alpha"] = args.alpha
        opts.pop("delta0", None)
    if opts:
        request = {**request, "options": opts}
    return _with_units(args, request)


def _with_units(args: argparse.Namespace, request: dict[str, Any]) -> dict[str, Any]:
    """The request with ``--units`` in ``options.units`` (its keys replace the request's)."""
    units = getattr(args, "units", None)
    if units is None:
        return request
    opts = dict(request.get("options") or {})
    given = opts.get("units")
    opts["units"] = {**(given if isinstance(given, dict) else {}), **units}
    return {**request, "options": opts}


def _points_request(path: str, model: str, sigma: float | None,
                    sigmas_column: str | None) -> dict[str, Any]:
    """A points request from a CSV file or a JSON request document."""
    if Path(path).suffix.lower() == ".json":
        if sigmas_column is not None:
            raise UsageError("--sigmas-column is for CSV files")
        request = read_json(path)
    else:
        points, sigmas = read_points(path, _point_dim(model), sigmas_column)
        request = {"points": points}
        if sigmas is not None:
            request["covariance"] = {"sigmas": sigmas}
    if sigma is not None:
        request = {**request, "covariance": {"sigma": sigma}}
    return request


def _json_request(path: str, args: argparse.Namespace) -> dict[str, Any]:
    if Path(path).suffix.lower() not in (".json", ""):
        raise UsageError(f"{path}: this command takes a JSON request document")
    if getattr(args, "sigmas_column", None) is not None:
        raise UsageError("--sigmas-column is for CSV point files")
    request = read_json(path)
    if getattr(args, "sigma", None) is not None:
        request = {**request, "covariance": {"sigma": args.sigma}}
    return request


# -- running ---------------------------------------------------------------------------------
Job = tuple[str, str, dict[str, Any], Callable[["Client"], dict[str, Any]]]
"""(file, title, request body, call): one request of the command."""


def _jobs(args: argparse.Namespace, progress: bool) -> list[Job]:
    cmd = args.command
    if cmd == "fit":
        model = args.model
        jobs = []
        for path in args.files:
            if model in CATALOG_POINT_MODEL_NAMES:
                body = _options(args, _points_request(path, model, args.sigma,
                                                      args.sigmas_column))
            else:
                body = _options(args, _json_request(path, args))
            jobs.append((path, f"fit {model} {path}", body, _post(f"/v1/fit/{model}", body)))
        return jobs
    if cmd == "adjust":
        bodies = [(p, _options(args, _json_request(p, args))) for p in args.files]
        return [(p, f"adjust {p}", b, _post("/v1/adjust/linear", b)) for p, b in bodies]
    if cmd == "network":
        body = _options(args, _json_request(args.file, args))
        if args.solver is not None:
            body["solver"] = args.solver
        return [(args.file, f"network {args.file}", body, _post("/v1/adjust/network", body))]
    if cmd == "check":
        body = _monte_carlo_request(args)
        bar = Bar("Monte Carlo") if progress else None

        def run(client: Client) -> dict[str, Any]:
            try:
                return client.monte_carlo_document(body, progress=bar)
            finally:
                if bar is not None:
                    bar.close()
        return [(args.file, f"check monte-carlo {args.file}", body, run)]
    # design, compare, propagate: a request document to /v1/<command>/<kind>
    kind = args.kind.replace("motion-", "motion/")
    path = f"/v1/{cmd}/{kind}"
    body = _with_units(args, _json_request(args.file, args))
    return [(args.file, f"{cmd} {args.kind} {args.file}", body, _post(path, body))]


def _post(path: str, body: dict[str, Any]) -> Callable[[Client], dict[str, Any]]:
    return lambda client: client.post(path, body)


def _monte_carlo_request(args: argparse.Namespace) -> dict[str, Any]:
    if args.model is not None:
        problem = _points_request(args.file, args.model, args.sigma, None)
        body: dict[str, Any] = {"catalog": {"model": args.model, **problem}}
    else:
        body = read_json(args.file)
        if args.sigma is not None:
            raise UsageError("--sigma is for points given with --model")
        if not any(k in body for k in ("linear", "expression", "catalog")):
            if "design_matrix" not in body:
                raise UsageError(f"{args.file}: expected a MonteCarloRequest (with linear, "
                                 "expression or catalog), a linear adjustment request, or "
                                 "points with --model")
            body = {"linear": body}
    for key, value in (("samples", args.samples), ("seed", args.seed),
                       ("noise_scale", args.noise_scale)):
        if value is not None:
            body[key] = value
    return body


def _print_error(err: BaardaError, source: str, as_json: bool) -> None:
    if as_json:
        print(json.dumps(err.document or {"status": err.status, "code": err.code,
                                          "detail": err.detail}, indent=2,
                         ensure_ascii=False))
    status = f" {err.status}" if err.status else ""
    print(f"baarda: {source}: error{status} {err.code}: {err.detail}", file=sys.stderr)
    for e in err.errors[:10]:
        print(f"  at {e.get('path') or '(request)'}: {e.get('detail')}", file=sys.stderr)


def _write_html(client: Client, doc: dict[str, Any], path: str, title: str,
                request: dict[str, Any] | None = None) -> None:
    """The HTML report (``POST /v1/report``, which renders it with
    ``app.report.render_report``; in-process by default)."""
    html = client.report(doc, request=request, title=title[:200])
    try:
        Path(path).write_text(html, encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"cannot write {path}: {exc}") from None


def _report(args: argparse.Namespace, client: Client) -> int:
    doc = read_json(args.file)
    request = read_json(args.request) if args.request else None
    if "result" in doc and isinstance(doc["result"], dict):      # a /v1/report body
        if request is not None and doc.get("request") is not None:
            raise UsageError(f"{args.file} holds its request already: drop --request")
        doc, request = doc["result"], request if request is not None else doc.get("request")
    target = args.html or "report.html"
    _write_html(client, doc, target, f"report {args.file}", request)
    print(f"wrote {target}", file=sys.stderr)
    return EXIT_OK


def _verdict_fails(doc: dict[str, Any], fail_on: str | None) -> str | None:
    """The verdict of ``doc`` when it is at or beyond ``fail_on``, else None."""
    verdict = (doc.get("summary") or {}).get("verdict")
    if fail_on is None or verdict is None:
        return None
    return verdict if VERDICT_SEVERITY.get(verdict, 2) >= VERDICT_SEVERITY[fail_on] else None


def _run(args: argparse.Namespace) -> int:
    from .client import BaardaError, Client

    args.html = getattr(args, "html", None)
    show_progress = args.progress if args.progress is not None else sys.stderr.isatty()
    if args.command == "report":
        with Client(args.url, timeout=args.timeout) as client:
            return _report(args, client)
    jobs = _jobs(args, show_progress)
    if args.html and len(jobs) > 1:
        raise UsageError("--html writes one report: give one input file")
    batch = len(jobs) > 1
    bar = Bar(f"{args.command} ×{len(jobs)}") if batch and show_progress else None
    status = EXIT_OK
    documents: dict[str, Any] = {}
    with Client(args.url, timeout=args.timeout) as client:
        for k, (source, title, body, call) in enumerate(jobs):
            try:
                doc = call(client)
            except BaardaError as err:
                status = EXIT_PROBLEM
                if batch:
                    documents[source] = {"error": err.document or {"code": err.code,
                                                                   "detail": err.detail}}
                    _print_error(err, source, False)
                else:
                    _print_error(err, source, args.json)
                continue
            finally:
                if bar is not None:
                    bar(k + 1, len(jobs))
            documents[source] = doc
            if not args.json:
                if bar is not None:
                    bar.close()
                print(summary.render(doc, title, body))
                if batch and k + 1 < len(jobs):
                    print()
            if args.html:
                _write_html(client, doc, args.html, title, body)
        if bar is not None:
            bar.close()
    if args.json and documents:
        out = documents if batch else next(iter(documents.values()))
        print(json.dumps(out, indent=2, ensure_ascii=False))
    if args.html and status == EXIT_OK:
        print(f"wrote {args.html}", file=sys.stderr)
    failed = {source: v for source, doc in documents.items() if "error" not in doc
              and (v := _verdict_fails(doc, getattr(args, "fail_on", None)))}
    for source, verdict in failed.items():
        print(f"baarda: {source}: verdict {verdict} (--fail-on {args.fail_on})",
              file=sys.stderr)
    if failed and status == EXIT_OK:
        return EXIT_VERDICT
    return status


def main(argv: Sequence[str] | None = None) -> int:
    """The ``baarda`` console script; returns the exit status."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:           # --help, --version (0) and usage errors (2)
        return int(exc.code or 0)
    from .client import BaardaError

    try:
        return _run(args)
    except (UsageError, InputFileError) as exc:
        print(f"baarda: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BaardaError as err:          # e.g. the service cannot be reached (report)
        _print_error(err, getattr(args, "file", args.command), args.json)
        return EXIT_PROBLEM
    except KeyboardInterrupt:
        print("baarda: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:             # `baarda … | head`: stop quietly
        with contextlib.suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

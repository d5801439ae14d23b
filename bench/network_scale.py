"""Scale of the network adjustment (issue 7): a 2D network of P points (jittered grid, each
station observing directions and distances to its 5 nearest neighbours: ≈ 10 observations per
point, 3 points fixed) for P = 10³, 3·10³, 10⁴, fully diagnosed, through the engine and through
HTTP in-process. Prints per size: the phases (request validation, build, Gauss–Newton per
iteration and the factorisations in it, datum detection, the diagnostics with the selected
inverse, point covariances and ellipses, serialisation), the peak memory (tracemalloc of the
engine call; the process's peak RSS), the memory a dense path would need (design N·U·8 bytes,
normal matrix / covariance U²·8 bytes), and the growth exponents t ∝ P^k. Asserts nothing.
Each size runs in its own process (so that the peak RSS is that size's), after a warm-up on a
small network (numba's JIT compilation of the selected inverse is not timed).

``--end-to-end``: per size, the request bytes (``options.layout`` = columns, written by
a separate process) posted through the app in a fresh process: wall and CPU time (the machine
may be loaded: CPU is what a quiet core would take), peak RSS of that process, answer size.

Run: .venv/bin/python bench/network_scale.py [P ...] [--no-http] [--no-tracemalloc]
     .venv/bin/python bench/network_scale.py 100000 --end-to-end"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
import tracemalloc
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

SIZES = (1_000, 3_000, 10_000)
TIMED = defaultdict(float)
CPU = defaultdict(float)       # process CPU time of the same phases (a loaded machine's wall
COUNTS = defaultdict(int)      # time is mostly waiting for a core)


def _timed(owner, attribute: str, label: str) -> None:
    """Wrap ``owner.attribute`` (a module function or a class method) to add its wall time to
    TIMED[label] (the benchmark's own instrumentation; the engine is not changed)."""
    inner = getattr(owner, attribute)

    def wrapper(*args, **kwargs):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return inner(*args, **kwargs)
        finally:
            TIMED[label] += time.perf_counter() - t0
            CPU[label] += time.process_time() - c0
            COUNTS[label] += 1

    setattr(owner, attribute, wrapper)


def instrument() -> None:
    import engine.network.adjust as adjust
    import engine.sparse.factor as factor
    import engine.sparse.takahashi as takahashi

    _timed(adjust, "parse", "build")
    _timed(adjust, "stochastic_model", "build")
    _timed(adjust.datum, "detect", "datum detection")
    _timed(adjust, "gauss_newton", "gauss-newton")
    _timed(factor.SparseNormalFactor, "__init__", "factorisation")
    _timed(takahashi, "takahashi_csc", "selected inverse")
    _timed(adjust, "diagnose_groups", "diagnostics")


@contextmanager
def clock(into: dict, key: str):
    t0, c0 = time.perf_counter(), time.process_time()
    yield
    into[key] = time.perf_counter() - t0
    into.setdefault("cpu", {})[key] = time.process_time() - c0


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0    # Linux: kB


def one(points: int, http: bool, trace: bool) -> dict:
    """Measure one size (in this process)."""
    from app.documents.network import network_document
    from app.responses import dumps
    from bench.network_generator import generate_network
    from engine.network import adjust_network
    from schemas.network import NetworkRequest

    instrument()
    warm = generate_network(60, seed=2).request            # numba JIT, pydantic: not timed
    adjust_network(NetworkRequest.model_validate({**warm, "solver": "sparse"}))
    out: dict = {"P": points, "rss_start_mb": rss_mb()}
    with clock(out, "generate"):
        net = generate_network(points, seed=1)
    with clock(out, "validate"):
        req = NetworkRequest.model_validate(net.request)
    TIMED.clear()
    CPU.clear()
    COUNTS.clear()
    with clock(out, "engine"):
        result = adjust_network(req)     # the request objects, as the service passes them
    with clock(out, "document"):
        doc = network_document(req, result)
    with clock(out, "dumps"):
        body = dumps(doc)
    out["phases"] = dict(TIMED)
    out["phases_cpu"] = dict(CPU)
    out["counts"] = dict(COUNTS)
    out["iterations"] = result.convergence.iterations
    out["solver"] = result.solver
    out["N"] = int(result.solver["observations"])
    out["U"] = int(result.solver["unknowns"])
    out["response_mb"] = len(body) / 1e6
    out["verdict"] = result.summary.verdict
    out["sigma0_squared"] = result.variance_factor.estimate
    out["rss_engine_mb"] = rss_mb()
    del doc, body
    if trace:
        tracemalloc.start()
        adjust_network(req)
        out["tracemalloc_engine_mb"] = tracemalloc.get_traced_memory()[1] / 1e6
        tracemalloc.stop()
    del result
    if http:
        import orjson
        from fastapi.testclient import TestClient

        from app.main import create_app
        from app.settings import Settings

        client = TestClient(create_app(Settings(max_seconds=600.0)))
        payload = orjson.dumps(net.request)
        out["request_mb"] = len(payload) / 1e6
        with clock(out, "http"):
            r = client.post("/v1/adjust/network", content=payload,
                            headers={"Content-Type": "application/json"})
        out["http_status"] = r.status_code
        out["rss_http_mb"] = rss_mb()
    return out


def cpu_seconds() -> float:
    """CPU time of this process and its finished children (user + system)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def write_payload(points: int, path: str) -> None:
    """The request body of a P-point network with ``options.layout`` = columns, as bytes in
    ``path`` (made in its own process, so that the measuring one never holds the generator's
    objects)."""
    import orjson

    from bench.network_generator import generate_network

    body = generate_network(points, seed=1).request
    body["options"] = {**(body.get("options") or {}), "layout": "columns"}
    Path(path).write_bytes(orjson.dumps(body))


def end_to_end(path: str) -> dict:
    """Request bytes → answer bytes through the app (in-process test client, the served
    app's routing, validation, engine and serialisation): wall and CPU time, peak RSS, answer
    size; after a warm-up request on a small network (numba JIT, pydantic: not timed)."""
    import orjson
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings
    from bench.network_generator import generate_network

    instrument()
    client = TestClient(create_app(Settings(   # limits raised to the size asked for
        max_seconds=3600.0, max_body_bytes=1 << 31, max_observations=10_000_000,
        max_parameters=10_000_000, max_predicted_cost=float("inf"))))
    warm = generate_network(60, seed=2).request
    client.post("/v1/adjust/network", json={**warm, "solver": "sparse",
                                             "options": {"layout": "columns"}})
    payload = Path(path).read_bytes()
    out: dict = {"request_mb": len(payload) / 1e6, "rss_start_mb": rss_mb()}
    TIMED.clear()
    CPU.clear()
    COUNTS.clear()
    t0, c0 = time.perf_counter(), cpu_seconds()
    r = client.post("/v1/adjust/network", content=payload,
                    headers={"Content-Type": "application/json"})
    body = r.content
    out["wall"] = time.perf_counter() - t0
    out["cpu"] = cpu_seconds() - c0
    out["status"] = r.status_code
    out["answer_mb"] = len(body) / 1e6
    if r.status_code != 200:
        raise SystemExit(body[:2000].decode(errors="replace"))
    out["rss_peak_mb"] = rss_mb()
    out["phases_cpu"] = dict(CPU)
    out["counts"] = dict(COUNTS)
    doc = orjson.loads(body)
    out["verdict"] = (doc.get("summary") or {}).get("verdict")
    out["N"] = (doc.get("solver") or {}).get("observations")
    out["U"] = (doc.get("solver") or {}).get("unknowns")
    out["iterations"] = (doc.get("convergence") or {}).get("iterations")
    out["layout"] = {k: type(doc.get(k)).__name__ for k in ("points", "observations",
                                                           "diagnostics")}
    out["load_average"] = os.getloadavg()
    return out


def report_end_to_end(points: int, r: dict) -> None:
    pc = r["phases_cpu"]
    print(f"\nend to end, P = {points} (layout columns; in-process test client): N = {r['N']}, "
          f"U = {r['U']}, {r['iterations']} iterations, status {r['status']}, verdict "
          f"{r['verdict']}")
    print(f"  wall {r['wall']:.1f} s, CPU {r['cpu']:.1f} s (load average "
          f"{', '.join(f'{x:.1f}' for x in r['load_average'])}); of the CPU: build "
          f"{pc.get('build', 0):.1f} s, Gauss–Newton {pc.get('gauss-newton', 0):.1f} s, "
          f"factorisations {pc.get('factorisation', 0):.1f} s "
          f"({r['counts'].get('factorisation', 0)}), diagnostics {pc.get('diagnostics', 0):.1f}"
          f" s (selected inverse {pc.get('selected inverse', 0):.1f} s)")
    print(f"  request {r['request_mb']:.1f} MB, answer {r['answer_mb']:.1f} MB "
          f"({', '.join(f'{k}: {v}' for k, v in r['layout'].items())}), peak RSS "
          f"{r['rss_peak_mb']:.0f} MB (after the warm-up {r['rss_start_mb']:.0f} MB)")


def _seconds(x: float) -> str:
    return f"{x:8.2f}"


def report(rows: list[dict]) -> None:
    print("2D network, ≈10 observations per point (5 neighbours: directions + distances), "
          f"3 fixed points; {os.cpu_count()} cores")
    for r in rows:
        ph = r["phases"]
        it = max(r["iterations"], 1)
        other = r["engine"] - sum(ph.get(k, 0.0) for k in ("build", "datum detection",
                                                            "gauss-newton", "diagnostics"))
        print(f"\nP = {r['P']}: N = {r['N']} observations, U = {r['U']} unknowns, "
              f"{r['iterations']} Gauss–Newton iterations, nnz(N) = "
              f"{r['solver']['nnz_normal']}, nnz(L) = {r['solver']['nnz_factor']}, "
              f"verdict {r['verdict']}, σ̂0² = {r['sigma0_squared']:.3f}")
        print(f"  {'generate (bench)':34s}{_seconds(r['generate'])} s")
        print(f"  {'request validation (pydantic)':34s}{_seconds(r['validate'])} s")
        print(f"  {'build (parse, whitening)':34s}{_seconds(ph.get('build', 0.0))} s")
        print(f"  {'datum detection':34s}{_seconds(ph.get('datum detection', 0.0))} s")
        print(f"  {'Gauss–Newton, per iteration':34s}{_seconds(ph.get('gauss-newton', 0) / it)}"
              f" s  (total {ph.get('gauss-newton', 0.0):.2f} s)")
        print(f"  {'  factorisations (AMD + LDLᵀ)':34s}"
              f"{_seconds(ph.get('factorisation', 0.0))} s  "
              f"({r['counts'].get('factorisation', 0)} of them, all phases)")
        print(f"  {'diagnostics':34s}{_seconds(ph.get('diagnostics', 0.0))} s")
        print(f"  {'  selected inverse (Takahashi)':34s}"
              f"{_seconds(ph.get('selected inverse', 0.0))} s  "
              f"({r['counts'].get('selected inverse', 0)} of them, all phases)")
        print(f"  {'covariances, ellipses, rest':34s}{_seconds(other)} s")
        print(f"  {'engine total':34s}{_seconds(r['engine'])} s")
        cpu, pc = r.get("cpu", {}), r.get("phases_cpu", {})
        if cpu:
            print(f"  {'  CPU time (engine / validation)':34s}{_seconds(cpu.get('engine', 0))} s"
                  f"  / {cpu.get('validate', 0):.2f} s; factorisations "
                  f"{pc.get('factorisation', 0):.2f} s, selected inverse "
                  f"{pc.get('selected inverse', 0):.2f} s, diagnostics "
                  f"{pc.get('diagnostics', 0):.2f} s, build {pc.get('build', 0):.2f} s, "
                  f"serialisation {cpu.get('document', 0) + cpu.get('dumps', 0):.2f} s")
        print(f"  {'serialisation (document + JSON)':34s}"
              f"{_seconds(r['document'] + r['dumps'])} s  ({r['response_mb']:.1f} MB)")
        if "http" in r:
            print(f"  {'HTTP in-process (total)':34s}{_seconds(r['http'])} s  "
                  f"(status {r['http_status']}, request {r['request_mb']:.1f} MB)")
        dense_design = r["N"] * r["U"] * 8 / 1e6
        dense_normal = r["U"] ** 2 * 8 / 1e6
        mem = f"  peak RSS {r['rss_engine_mb']:.0f} MB after the engine"
        if "rss_http_mb" in r:
            mem += f", {r['rss_http_mb']:.0f} MB after HTTP"
        mem += f" (process start {r['rss_start_mb']:.0f} MB)"
        if "tracemalloc_engine_mb" in r:
            mem += f"; engine peak (tracemalloc) {r['tracemalloc_engine_mb']:.0f} MB"
        print(mem)
        print(f"  dense path would need: design N·U·8 = {dense_design:,.0f} MB, "
              f"normal matrix U²·8 = {dense_normal:,.0f} MB")
    if len(rows) >= 2:
        P = np.log([r["P"] for r in rows])
        print("\ngrowth exponents k (t ∝ P^k, least squares over the sizes):")
        for label, key in (("engine total", "engine"), ("HTTP total", "http")):
            if all(key in r for r in rows):
                k = np.polyfit(P, np.log([r[key] for r in rows]), 1)[0]
                print(f"  {label:30s} {k:.2f}")
        for label in ("gauss-newton", "diagnostics", "selected inverse", "factorisation"):
            t = [r["phases"].get(label, 0.0) for r in rows]
            if all(x > 0 for x in t):
                print(f"  {label:30s} {np.polyfit(P, np.log(t), 1)[0]:.2f}")
        if all("tracemalloc_engine_mb" in r for r in rows):
            m = [r["tracemalloc_engine_mb"] for r in rows]
            print(f"  {'engine peak memory':30s} {np.polyfit(P, np.log(m), 1)[0]:.2f}")


def main(argv: list[str]) -> None:
    if argv[:1] == ["--payload"]:
        write_payload(int(argv[1]), argv[2])
        return
    if argv[:1] == ["--end-to-end-one"]:
        print(json.dumps(end_to_end(argv[1])))
        return
    if argv[:1] == ["--one"]:
        print(json.dumps(one(int(argv[1]), "--no-http" not in argv,
                             "--no-tracemalloc" not in argv)))
        return
    flags = [a for a in argv if a.startswith("--")]
    sizes = [int(a) for a in argv if not a.startswith("--")] or list(SIZES)
    rows = []
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    if "--end-to-end" in flags:
        import tempfile
        for p in sizes:
            with tempfile.TemporaryDirectory() as tmp:
                path = str(Path(tmp) / "request.json")
                subprocess.run([sys.executable, __file__, "--payload", str(p), path],
                               env=env, cwd=ROOT, check=True)
                done = subprocess.run([sys.executable, __file__, "--end-to-end-one", path],
                                      capture_output=True, text=True, env=env, cwd=ROOT,
                                      check=False)
            if done.returncode != 0:
                print(f"P = {p} failed:\n{done.stderr[-2000:]}")
                continue
            report_end_to_end(p, json.loads(done.stdout.strip().splitlines()[-1]))
        return
    for p in sizes:
        done = subprocess.run([sys.executable, __file__, "--one", str(p), *flags],
                              capture_output=True, text=True, env=env, cwd=ROOT, check=False)
        if done.returncode != 0:
            print(f"P = {p} failed:\n{done.stderr[-2000:]}")
            continue
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
    report(rows)


if __name__ == "__main__":
    main(sys.argv[1:] if Path(sys.argv[0]).name == "network_scale.py" else [])

"""Linear Gauss–Markov with full self-diagnosis (baarda) vs statsmodels WLS with its influence
measures (OLSInfluence: hat diagonal, internally studentized residuals, Cook's distance), U = 10,
σ per observation. Every case runs in its own subprocess, so peak memory figures don't mix:
`rss` is the process's maximum resident set (ru_maxrss, includes the interpreter, the libraries
and the input) and `peak` its growth during the work (the work's own peak; for baarda the
engine's, the JSON document's is printed apart; tracemalloc is not
used: it slows Python-object code several-fold and would distort the serialisation times).

baarda's time is split into the engine (estimate + diagnostics + summary) and the JSON document
(app/serialize.py) that the HTTP endpoint returns. Prints figures; asserts nothing.

Times: best of 3 for N ≤ 10⁵, one run above.
Run: .venv/bin/python bench/linear_vs_statsmodels.py [N ...]   (default 10³ 10⁴ 10⁵ 10⁶)"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

U = 10
ROOT = Path(__file__).resolve().parent.parent


def problem(n: int, u: int = U, seed: int = 0):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, u))
    s = rng.uniform(0.5, 2.0, n)
    l = A @ rng.normal(size=u) + rng.normal(size=n) * s
    return A, l, s


def run_baarda(A, l, s) -> dict:
    from app.serialize import estimation
    from engine.covariance import build_covariance
    from engine.gauss_markov import adjust_linear
    from engine.groups import Groups

    n = A.shape[0]
    t0 = time.perf_counter()
    g = Groups(n)
    res = adjust_linear(A, l, covariance=build_covariance(n, g, sigmas=s), groups=g)
    t1 = time.perf_counter()
    rss_engine = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    doc = estimation(res)
    t2 = time.perf_counter()
    d = res.diagnostics
    return {"time": t1 - t0, "serialize": t2 - t1, "x0": float(res.values[0]),
            "s0": float(np.sqrt(res.variance_factor.estimate)),
            "z": d.test_statistic[:3].tolist(), "r": d.redundancy[:3].tolist(),
            "groups": len(doc["diagnostics"]), "rss_engine": rss_engine}


def run_statsmodels(A, l, s) -> dict:
    import statsmodels.api as sm

    t0 = time.perf_counter()
    fit = sm.OLS(l / s, A / s[:, None]).fit()       # WLS = OLS of the whitened problem:
    infl = fit.get_influence()                      # OLSInfluence needs OLS results
    h = infl.hat_matrix_diag
    z = infl.resid_studentized_internal
    cooks, _ = infl.cooks_distance
    t1 = time.perf_counter()
    return {"time": t1 - t0, "x0": float(fit.params[0]), "z": z[:3].tolist(),
            "r": (1 - h[:3]).tolist(), "cooks0": float(cooks[0])}


def run_statsmodels_external(A, l, s) -> dict:
    """Externally studentized residuals: statsmodels refits N times (leave-one-out loop)."""
    import statsmodels.api as sm

    t0 = time.perf_counter()
    fit = sm.OLS(l / s, A / s[:, None]).fit()
    t = fit.get_influence().resid_studentized_external
    return {"time": time.perf_counter() - t0, "x0": float(fit.params[0]), "t0": float(t[0])}


CASES = {"baarda": run_baarda, "statsmodels": run_statsmodels,
         "statsmodels_external": run_statsmodels_external}


def child(case: str, n: int) -> None:
    A, l, s = problem(n)
    CASES[case](A[:50], l[:50], s[:50])               # imports and first-call costs outside
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    out = CASES[case](A, l, s)
    out["rss"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    out["peak"] = out.get("rss_engine", out["rss"]) - before   # growth of the high-water mark
    out["peak_all"] = out["rss"] - before                       # with the JSON document
    for _ in range(2 if n <= 100_000 and case in ("baarda", "statsmodels") else 0):  # best of 3
        again = CASES[case](A, l, s)
        for k in ("time", "serialize"):
            if k in out:
                out[k] = min(out[k], again[k])
    print(json.dumps(out))


def measure(case: str, n: int, timeout: float = 600) -> dict:
    try:
        p = subprocess.run([sys.executable, __file__, "--child", case, str(n)], cwd=ROOT,
                           capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"not finished in {timeout:.0f} s"}
    if p.returncode != 0:
        return {"error": (p.stderr.strip().splitlines() or [f"exit {p.returncode}"])[-1]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(sizes: list[int]) -> None:
    mib = 2**20
    print(f"linear Gauss–Markov, U = {U}, σ per observation; one subprocess per case")
    print(f"{'N':>9} {'library':<12} {'time s':>8} {'+json s':>8} {'peak MiB':>9} "
          f"{'rss MiB':>8}  agreement")
    for n in sizes:
        ours, sm_ = measure("baarda", n), measure("statsmodels", n)
        for name, r in (("baarda", ours), ("statsmodels", sm_)):
            if "error" in r:
                print(f"{n:>9,} {name:<12} not feasible: {r['error']}")
                continue
            ser = f"{r['serialize']:8.3f}" if "serialize" in r else f"{'':>8}"
            agree = ""
            if name == "statsmodels" and "error" not in ours:
                # baarda's z = −v/σ_v (σ0 = 1) is statsmodels' internally studentized residual
                # times σ̂0 (statsmodels scales by the estimated σ); r = 1 − h
                dz = max(abs(a / ours["s0"] - b) / max(abs(b), 1e-12)
                         for a, b in zip(ours["z"], r["z"], strict=True))
                dr = max(abs(a - b) for a, b in zip(ours["r"], r["r"], strict=True))
                agree = f"|x0| diff {abs(ours['x0'] - r['x0']):.1e}, r diff {dr:.1e}, " \
                        f"z/σ̂0 rel diff {dz:.1e}"
            if name == "baarda":
                agree = f"peak with the JSON document {r['peak_all'] / mib:.0f} MiB"
            print(f"{n:>9,} {name:<12} {r['time']:8.3f} {ser} {r['peak'] / mib:9.0f} "
                  f"{r['rss'] / mib:8.0f}  {agree}")
        if "error" not in ours and "error" not in sm_:
            print(f"{'':>9} ratio baarda/statsmodels: time {ours['time'] / sm_['time']:.2f}×, "
                  f"peak memory {ours['peak'] / sm_['peak']:.2f}×")
    n_ext = min(sizes)
    ext = measure("statsmodels_external", n_ext)
    if "error" in ext:
        print(f"statsmodels externally studentized residuals, N = {n_ext:,}: {ext['error']}")
    else:
        print(f"statsmodels externally studentized residuals (leave-one-out loop, N refits), "
              f"N = {n_ext:,}: {ext['time']:.2f} s — O(N²U²), not run at larger N")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        sys.path.insert(0, str(ROOT))
        child(sys.argv[2], int(sys.argv[3]))
    else:
        main([int(a) for a in sys.argv[1:]] or [10**3, 10**4, 10**5, 10**6])

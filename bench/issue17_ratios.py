"""Every in-process row of issue 17's table as a ratio baarda / named peer, measured in one
run; optionally "before" and "after" trees side by side (interleaved: each round runs every
case once per tree, each in its own subprocess, and the medians over the rounds are printed).

Rows: linear Gauss–Markov + full diagnostics (U = 10, σ per observation) vs numpy ``lstsq``
of the whitened system, N = 10³, 10⁴, 10⁶; circle fit (ML, diagnostics) vs a scipy
``least_squares`` orthogonal-distance fit of the same estimate, 100–10⁴ points; ellipse vs
scikit-image ``EllipseModel``; homography (source fixed, 50 points) vs skimage
``ProjectiveTransform`` and OpenCV ``findHomography`` (least squares, method 0); non-linear
formula fits (NIST Misra1a, Thurber, a 10⁴-point decay) vs scipy ``least_squares`` with the
analytic Jacobian and lmfit. BLAS is set to one thread. Asserts nothing.

Run: .venv/bin/python bench/issue17_ratios.py [--before TREE] [--rounds 3] [--cpu]
(``--cpu``: each side's least CPU time over 4× the runs — on a loaded machine the wall time
mostly measures the other jobs)
(TREE: a checkout of the base commit, e.g. ``git worktree add /tmp/before <base>``)."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CASES = ["linear 1e3", "linear 1e4", "linear 1e6", "circle 100", "circle 1000",
         "circle 10000", "ellipse 100", "ellipse 1000", "homography 50", "formula Misra1a",
         "formula Thurber", "formula decay 1e4"]


CPU = False   # --cpu: the least CPU time (process_time) of 4× the runs, not the median wall time


def _median_time(fn, repeats: int) -> float:
    fn()
    clock = time.process_time if CPU else time.perf_counter
    times = []
    for _ in range(max(4 * repeats, 20) if CPU else repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return min(times) if CPU else statistics.median(times)


def _linear(n: int) -> dict[str, float]:
    import numpy as np

    from engine.covariance import build_covariance
    from engine.gauss_markov import adjust_linear
    from engine.groups import Groups
    rng = np.random.default_rng(0)
    A = rng.normal(size=(n, 10))
    s = rng.uniform(0.5, 2.0, n)
    l = A @ rng.normal(size=10) + rng.normal(size=n) * s

    def ours():
        g = Groups(n)
        adjust_linear(A, l, covariance=build_covariance(n, g, sigmas=s), groups=g)

    def lstsq():
        np.linalg.lstsq(A / s[:, None], l / s, rcond=None)
    reps = 3 if n >= 10**6 else 15
    out = {"baarda": _median_time(ours, reps), "numpy lstsq": _median_time(lstsq, reps)}
    if n >= 10**6:
        out.update(_large_answer(A, l, s))
    return out


def _large_answer(A, l, s) -> dict[str, float]:
    """Issue 17 parts 1 and 4 (keys starting with '#': not times): the engine's peak memory
    (tracemalloc) over the design's size, and the `layout: columns` answer (size, time to
    build and dump it over the estimation's)."""
    import tracemalloc

    from engine.covariance import build_covariance
    from engine.gauss_markov import adjust_linear
    from engine.groups import Groups
    n = A.shape[0]
    g = Groups(n)
    cov = build_covariance(n, g, sigmas=s)
    tracemalloc.start()
    adjust_linear(A, l, covariance=cov, groups=g)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    out = {"# peak memory / design": peak / A.nbytes}
    from app.responses import dumps  # imported before timing
    from app.serialize import estimation
    ratios, body = [], b""
    for _ in range(3):                                 # median of 3 pairs
        t0 = time.perf_counter()
        result = adjust_linear(A, l, covariance=cov, groups=g)
        t1 = time.perf_counter()
        try:
            body = dumps(estimation(result, layout="columns"))
        except TypeError:                              # a tree without options.layout
            return out
        ratios.append((time.perf_counter() - t1) / (t1 - t0))
        del result
    out["# columns answer MB"] = len(body) / 1e6
    out["# columns serialise / estimate"] = statistics.median(ratios)
    return out


def _geometry(kind: str, n: int) -> dict[str, float]:
    sys.path.insert(1, str(ROOT / "bench"))
    import geometry_vs_skimage_opencv as g
    P = g.points(n, kind)
    fit = (g.circle_fitters if kind == "circle" else g.ellipse_fitters)(P)
    reps = 5 if n >= 10**4 else 15
    out = {"baarda": _median_time(fit["baarda (ML + diagnostics)"], reps)}
    peer = "scipy least_squares ODR" if kind == "circle" else "skimage EllipseModel"
    out[peer] = _median_time(fit[peer], reps)
    return out


def _homography(n: int) -> dict[str, float]:
    import cv2
    import numpy as np
    from skimage.transform import ProjectiveTransform

    from engine.covariance import build_covariance
    from engine.groups import Groups
    from engine.models.transform2d import Homography2D
    from engine.models.transforms_common import fit_transform
    rng = np.random.default_rng(24)
    P = rng.uniform(0, 600, (n, 2))
    H = np.array([[0.9, 0.05, 12.0], [-0.04, 1.1, -7.0], [2e-4, -1e-4, 1.0]])
    W = np.c_[P, np.ones(n)] @ H.T
    Q = W[:, :2] / W[:, 2:] + rng.normal(0, 0.5, (n, 2))

    def ours():
        fit_transform(Homography2D(), P, Q, None,
                      build_covariance(2 * n, Groups.uniform(n, 2), sigma=0.5))

    def sk():
        ProjectiveTransform.from_estimate(P, Q) if hasattr(ProjectiveTransform,
                                                           "from_estimate") else \
            ProjectiveTransform().estimate(P, Q)

    P32, Q32 = P.astype(np.float32), Q.astype(np.float32)
    return {"baarda": _median_time(ours, 15), "skimage ProjectiveTransform": _median_time(sk, 15),
            "OpenCV findHomography": _median_time(lambda: cv2.findHomography(P32, Q32, 0), 15)}


def _formula(which: str) -> dict[str, float]:
    sys.path.insert(1, str(ROOT / "bench"))
    import nonlinear_vs_scipy as nl
    c = next(c for c in nl.cases() if c["name"].split()[0 if which == "decay" else 1]
             .startswith(which.split()[0]))
    fit = nl.fitters(c)
    return {"baarda": _median_time(fit["baarda (with diagnostics)"], 7),
            "scipy least_squares": _median_time(fit["scipy least_squares lm + jac"], 7),
            "lmfit": _median_time(fit["lmfit Model"], 7)}


def measure(case: str) -> dict[str, float]:
    """Seconds per call of baarda and of each peer for one row (engine from sys.path[0])."""
    warnings.simplefilter("ignore")
    kind, arg = case.split(" ", 1)
    if kind == "linear":
        return _linear(int(float(arg)))
    if kind in ("circle", "ellipse"):
        return _geometry(kind, int(arg))
    if kind == "homography":
        return _homography(int(arg))
    return _formula(arg)


def _run(tree: Path, case: str) -> dict[str, float]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
               PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--case", case,
                          "--tree", str(tree)] + (["--cpu"] if CPU else []), env=env,
                         capture_output=True, text=True, check=True, cwd=tree)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--case")
    p.add_argument("--tree")
    p.add_argument("--before")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--only", nargs="*")
    p.add_argument("--cpu", action="store_true",
                   help="least CPU time of each side instead of median wall time (a loaded "
                        "machine's preemptions do not count)")
    a = p.parse_args()
    global CPU
    CPU = a.cpu
    if a.case:
        sys.path.insert(0, a.tree)
        import engine  # the tree's engine, before any bench module's path
        assert Path(engine.__file__).resolve().is_relative_to(Path(a.tree).resolve())
        print(json.dumps(measure(a.case)))
        return
    trees = {"after": ROOT} | ({"before": Path(a.before)} if a.before else {})
    cases = a.only or CASES
    runs: dict = {}
    for _ in range(a.rounds):
        for case in cases:
            for label, tree in trees.items():
                runs.setdefault((case, label), []).append(_run(tree, case))
    what = "least CPU time" if CPU else "median wall time"
    print(f"ratios baarda / peer ({what} per call), medians of {a.rounds} interleaved rounds, "
          f"one BLAS thread; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    for case in cases:
        for label in trees:
            rs = runs[(case, label)]
            med = {k: statistics.median(r[k] for r in rs) for k in rs[0]}
            ratios = "  ".join(f"{k} {med['baarda'] / v:5.2f}×" for k, v in med.items()
                               if k != "baarda" and not k.startswith("#"))
            ratios += "".join(f"  {k[2:]} {v:.2f}" for k, v in med.items() if k[0] == "#")
            print(f"{case:<20} {label:<6} baarda {med['baarda'] * 1e3:9.2f} ms  {ratios}")


if __name__ == "__main__":
    main()

"""Relative pose (engine.models.relative_pose, ``POST /v1/fit/relative-pose``: Gauss–Helmert
estimate from affine correspondences with full self-diagnosis and covariance) vs OpenCV's
five-point solver ``cv2.findEssentialMat`` (LMEDS: no inlier threshold to tune; every
correspondence is an inlier here) + ``cv2.recoverPose`` (points only, no non-linear refinement)
on synthetic scenes, I = 2, 5, 20, 100 correspondences.

Scenes as in tests/test_relative_pose.py: points 4–8 units in front of camera 1, baseline 1,
rotation 7.6°, each point on its own local plane, the affinity by central differences of the
explicit ray–plane–camera mapping; normalised image coordinates (K = I) with noise
σ = 2·10⁻⁴ on the points (≈ 0.2 px at f = 1000 px) and 10⁻³ on the affinity entries; one
scene per I, K noise realisations. OpenCV gets the same noisy points (not the affinities: it
cannot use them) and needs ≥ 5 of them; when it returns several essential matrices the one
with the most points in front of both cameras (recoverPose's count) is taken.

Printed per I: the median time, the RMS rotation error (angle of R̂Rᵀ) and the RMS baseline
direction error (angle between b̂ and b), and for ours the reported σ (the theoretical
covariance: √tr Σ_r, √tr Σ_b, RMS over the trials) beside them. Asserts nothing.

Run: .venv/bin/python bench/relative_pose_vs_opencv.py [I ...] [--trials K]"""

from __future__ import annotations

import os
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from engine.errors import EngineError  # noqa: E402
from tests.test_relative_pose import (  # noqa: E402 (the tests' independent scenes)
    B_TRUE,
    R_TRUE,
    SIG,
    angle,
    fit,
    observations,
    pose_of,
    scene,
)


def direction_angle(a: np.ndarray, b: np.ndarray) -> float:
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def ours(Y: np.ndarray):
    r = fit(Y, model="general")
    R, b = pose_of(r)
    C = r.covariance_theoretical
    return R, b, float(np.sqrt(np.trace(C[:3, :3]))), float(np.sqrt(np.trace(C[3:, 3:])))


def opencv(Y: np.ndarray):
    import cv2

    x1, x2 = Y[:, :2].copy(), Y[:, 2:4].copy()
    E, _ = cv2.findEssentialMat(x1, x2, np.eye(3), method=cv2.LMEDS)
    if E is None:
        return None
    best = None
    for k in range(len(E) // 3):
        n_front, R, t, _ = cv2.recoverPose(E[3 * k:3 * k + 3], x1, x2, np.eye(3))
        if best is None or n_front > best[0]:
            best = (n_front, R, t.ravel())
    _, R, t = best
    return R, -R.T @ t, None, None                     # OpenCV's t = −R b


def measure(fn, n: int, k: int) -> dict:
    rng = np.random.default_rng(100 + n)
    Y0 = observations(*scene(n, rng))
    times, er, eb, sr, sb, failed = [], [], [], [], [], 0
    fn(Y0 + rng.normal(size=Y0.shape) * SIG)              # first-call costs outside
    for _ in range(k):
        Y = Y0 + rng.normal(size=Y0.shape) * SIG
        t0 = time.perf_counter()
        try:
            out = fn(Y)
        except EngineError:
            out = None
        dt = time.perf_counter() - t0
        if out is None:
            failed += 1
            continue
        times.append(dt)
        R, b, s_r, s_b = out
        er.append(angle(R, R_TRUE))
        eb.append(direction_angle(b, B_TRUE))
        if s_r is not None:
            sr.append(s_r)
            sb.append(s_b)
    if not times:
        return {"failed": failed}

    def rms(v):
        return float(np.sqrt(np.mean(np.square(v))))
    return {"time": statistics.median(times), "rot": rms(er), "base": rms(eb),
            "s_rot": rms(sr) if sr else None, "s_base": rms(sb) if sb else None,
            "failed": failed, "k": len(times)}


def _sigma(err: float, s: float | None) -> str:
    return f"{1e3 * s:7.3f} {err / s:6.2f}" if s else f"{'—':>7} {'':>6}"


def main(sizes: list[int], trials: int) -> None:
    warnings.simplefilter("ignore")
    print(f"relative pose: σ point {SIG[0]:g}, σ affinity {SIG[4]:g} (normalised), {trials} "
          f"trials per I; angles in mrad; σ = ours reported (theoretical); load average "
          f"{os.getloadavg()[0]:.2f}")
    print(f"{'I':>4} {'method':<34} {'ms':>7} {'K':>3} {'RMS rot':>8} {'σ rot':>7} {'RMS/σ':>6} "
          f"{'RMS base':>9} {'σ base':>7} {'RMS/σ':>6}")
    for n in sizes:
        rows = {"baarda (affine corr., Gauss–Helmert)": measure(ours, n, trials)}
        if n >= 5:
            rows["OpenCV findEssentialMat+recoverPose"] = measure(opencv, n, trials)
        for name, r in rows.items():
            if "time" not in r:
                print(f"{n:>4} {name:<34} all {r['failed']} trials failed")
                continue
            fail = f"  ({r['failed']} failed)" if r["failed"] else ""
            print(f"{n:>4} {name:<34} {r['time'] * 1e3:7.2f} {r['k']:>3} {1e3 * r['rot']:8.3f} "
                  f"{_sigma(r['rot'], r['s_rot'])} {1e3 * r['base']:9.3f} "
                  f"{_sigma(r['base'], r['s_base'])}{fail}")
        if len(rows) == 2 and all("time" in r for r in rows.values()):
            a, b = rows.values()
            print(f"{'':>4} ratio baarda / OpenCV: time {a['time'] / b['time']:.1f}×, RMS "
                  f"rotation {a['rot'] / b['rot']:.2f}×, RMS baseline {a['base'] / b['base']:.2f}×")
        else:
            print(f"{'':>4} OpenCV: no estimate from {n} points (the five-point solver needs ≥ 5)")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    args = sys.argv[1:]
    trials = 50
    if "--trials" in args:
        i = args.index("--trials")
        trials = int(args[i + 1])
        del args[i:i + 2]
    main([int(a) for a in args] or [2, 5, 20, 100], trials)

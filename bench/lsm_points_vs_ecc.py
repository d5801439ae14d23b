"""``POST /v1/match/points`` (its worker, ``app.routers.match_points.solve_points``) vs OpenCV
``cv2.findTransformECC`` (MOTION_AFFINE) on the same keypoints, in one run: time per keypoint
and accuracy against the truth.

Image 1: scikit-image's ``camera`` (blurred by a Gaussian PSF σ = 1 px, ``tests.textures``)
with white noise σ = 2; image 2: the same image under the affinity x₂ = c + A(x₁ − c) + t
about the image centre c (A = 1.02·R(3°), t = (1.3, −0.7) px; resampled by scipy's cubic
B-spline), with independent noise σ = 2. Keypoints: random textured points (the smaller
eigenvalue of the structure tensor above 4² (grey/px)²). Patch 1: 21×21 around the keypoint;
patch 2: 31×31 around its approximate image (t rounded: the integer prediction of a
tracker). Ours: asymmetric affine LSM with contrast and brightness, σ_n = 2 given, compact
output, with (default) and without the ambiguity check. ECC: template = patch 1, input =
patch 2, warp started at the same integer offset, 50 iterations or ε = 1e-6, gaussFiltSize 1.

The keypoints are matched together (``engine.matching.lsm_batch``: the single-patch
algorithm vectorised over the keypoints, each answer equal to the single one to rounding).
On the shared 2-core test machine the times vary ±30 % between runs, ECC's too: run it
twice. Output: see docs/matching.md (keypoint list).

Run: .venv/bin/python bench/lsm_points_vs_ecc.py [n_keypoints [repeats]] [--noise-omitted]
(default 1000 3; the three methods interleaved, their order rotated, median wall and CPU
(process) times: on a loaded machine the CPU times are the steadier ratio).
``--noise-omitted``: ours without ``sigma_n`` (estimated from the patches, then from the
residuals of each match)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import cv2

from app.routers.match_points import solve_points
from schemas.matching import MatchPointsRequest
from tests.textures import image, textured_centres, warp

SIZE, MARGIN, SIGMA = 21, 5, 2.0
NOISE_GIVEN = "--noise-omitted" not in sys.argv


def scene(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    g = image("camera")
    h, w = g.shape
    c = np.array([(w - 1) / 2, (h - 1) / 2])
    phi = np.radians(3.0)
    A = 1.02 * np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    t = np.array([1.3, -0.7])
    g1 = g + rng.normal(0, SIGMA, g.shape)
    g2 = warp("camera", tuple(c), g.shape, A, t) + rng.normal(0, SIGMA, g.shape)
    pts = np.array(textured_centres("camera", n, SIZE, rng, margin=40), float)
    pts += rng.uniform(-0.5, 0.5, pts.shape)
    truth = c + (pts - c) @ A.T + t
    return g1, g2, pts, truth, A


def ours(g1, g2, pts, truth, ambiguity: bool):
    shift = np.round(truth - pts)       # the integer prediction
    req = MatchPointsRequest.model_validate({
        "image1": g1.tolist(), "image2": g2.tolist(), "patch_size": SIZE,
        "search_margin": MARGIN, "mode": "asymmetric", "parameters": "affine",
        "sigma_n": SIGMA if NOISE_GIVEN else None, "compact": True, "ambiguity": ambiguity,
        "keypoints": [{"x": float(x), "y": float(y), "shift": s.tolist()}
                      for (x, y), s in zip(pts, shift, strict=True)]})
    t0 = time.perf_counter()
    doc = solve_points(req)
    dt = time.perf_counter() - t0
    est = np.array([[p.get("x2", np.nan), p.get("y2", np.nan)] for p in doc["points"]])
    return dt, est, doc["verdicts"]


def ecc(g1, g2, pts, truth):
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-6)
    r, r2 = SIZE // 2, SIZE // 2 + MARGIN
    est = np.full((len(pts), 2), np.nan)
    a = g1.astype(np.float32)
    b = g2.astype(np.float32)
    t0 = time.perf_counter()
    for k, ((x, y), tr) in enumerate(zip(pts, truth, strict=True)):
        xi, yi = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
        s = np.round(tr - (x, y))
        x2, y2 = int(xi + s[0]), int(yi + s[1])
        tmpl = a[yi - r:yi + r + 1, xi - r:xi + r + 1]
        inp = b[y2 - r2:y2 + r2 + 1, x2 - r2:x2 + r2 + 1]
        W = np.array([[1, 0, MARGIN], [0, 1, MARGIN]], np.float32)
        try:
            _, W = cv2.findTransformECC(tmpl, inp, W, cv2.MOTION_AFFINE, criteria, None, 1)
        except cv2.error:
            continue
        # input(W u) ≈ template(u), u in template pixels; the keypoint is at u = (r, r) + d
        u = np.array([r + x - xi, r + y - yi])
        est[k] = W[:, :2] @ u + W[:, 2] + (x2 - r2, y2 - r2)
    return time.perf_counter() - t0, est


def main() -> None:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    n = int(args[0]) if args else 1000
    repeats = int(args[1]) if len(args) > 1 else 3
    g1, g2, pts, truth, _ = scene(n)
    n = len(pts)
    load0 = os.getloadavg()[0]
    runs = (("ours, ambiguity on", lambda: ours(g1, g2, pts, truth, True)),
            ("ours, ambiguity off", lambda: ours(g1, g2, pts, truth, False)),
            ("OpenCV ECC affine", lambda: (*ecc(g1, g2, pts, truth), None)))
    times: dict[str, list[float]] = {name: [] for name, _ in runs}
    cpu: dict[str, list[float]] = {name: [] for name, _ in runs}
    rows = {}
    for rep in range(repeats):            # interleaved, the order rotated: a load change
        for name, run in runs[rep % 3:] + runs[:rep % 3]:          # hits every method
            c0 = time.process_time()
            dt, est, verdicts = run()
            cpu[name].append(time.process_time() - c0)
            times[name].append(dt)
            err = np.hypot(*(est - truth).T)
            ok = np.isfinite(err)
            good = ok & (err < 0.5)
            rows[name] = (ok.sum(), good.sum(), np.sqrt(np.mean(err[good] ** 2)), verdicts)
    print(f"{n} keypoints, {SIZE}×{SIZE} patches in {SIZE + 2 * MARGIN}×{SIZE + 2 * MARGIN}, "
          f"camera, affine 1.02·R(3°), noise σ = {SIGMA} "
          f"({'given' if NOISE_GIVEN else 'omitted: estimated'}); "
          f"{repeats} interleaved runs, median; "
          f"load average {load0:.2f} before, {os.getloadavg()[0]:.2f} after "
          f"({os.cpu_count()} CPUs)")
    ecc_time = float(np.median(times["OpenCV ECC affine"]))
    ecc_cpu = float(np.median(cpu["OpenCV ECC affine"]))
    for name, _ in runs:
        dt, dc = float(np.median(times[name])), float(np.median(cpu[name]))
        ok, good, rms, verdicts = rows[name]
        ratios = "/".join(f"{t / e:.1f}" for t, e in zip(times[name], times["OpenCV ECC affine"],
                                                         strict=True))
        print(f"  {name:22s} wall {1e3 * dt / n:6.2f} ms/keypoint ({dt / ecc_time:5.1f}× ECC; "
              f"per run {ratios}), CPU {1e3 * dc / n:6.2f} ms/keypoint ({dc / ecc_cpu:5.1f}× "
              f"ECC)  answered {ok}/{n}, within 0.5 px {good}, RMS there {rms:.3f} px"
              + (f"  verdicts {verdicts}" if verdicts else ""))


if __name__ == "__main__":
    main()

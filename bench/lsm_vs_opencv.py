"""Least squares matching (engine.matching.lsm, ``POST /v1/match/lsm``: asymmetric and symmetric,
shift and affine, with contrast and brightness) vs OpenCV's enhanced correlation coefficient
maximisation ``cv2.findTransformECC`` (MOTION_TRANSLATION / MOTION_AFFINE; invariant to
contrast and brightness) and phase correlation ``cv2.phaseCorrelate`` (shift only, Hanning
window, means removed) on the same synthetic patch pairs.

Patches are rendered analytically (tests/test_lsm.py: a band-limited sum of sinusoids, grey
mean 128, sd 40) at the transformed coordinates, never resampled: patch 2 shows
1.1·f(T⁻¹z) + 5 with T = shift (0.35, −0.45) px (the shift case) or that shift with
A = [[1.03, 0.02], [−0.03, 0.98]] (the affine case), and both patches get independent white
noise of σ = 2 grey values (the stated σ_n of ours). K noise realisations per case.

Printed per patch size and case: the median time per match, the RMS error of the shift
(per coordinate) and of the four affine entries over the K trials, and for ours the reported
σ (the theoretical σ0 = 1 covariance, RMS over the trials) beside the achieved RMS: their
ratio ≈ 1 is a calibrated covariance; ``bias`` is the mean shift error over the trials (RMS of
its two coordinates: a systematic error, e.g. of the interpolation, that σ does not cover).
OpenCV returns no covariance (ECC returns its correlation coefficient, phase correlation its
peak response). Asserts nothing.

Run: .venv/bin/python bench/lsm_vs_opencv.py [size ...] [--trials K]   (default 21 51 101)"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from engine.matching.lsm import match  # noqa: E402
from tests.test_lsm import render, texture  # noqa: E402 (the tests' analytic patches)

SIGMA = 2.0
T_TRUE = np.array([0.35, -0.45])
A_AFFINE = np.array([[1.03, 0.02], [-0.03, 0.98]])
CONTRAST, BRIGHTNESS = 1.1, 5.0
CASES = {"shift": np.eye(2), "affine": A_AFFINE}


def pairs(n: int, A: np.ndarray, k: int, seed: int = 0):
    f = texture(1)
    g1 = render(f, (n, n))
    g2 = render(f, (n, n), A, T_TRUE, CONTRAST, BRIGHTNESS)
    rng = np.random.default_rng(seed)
    for _ in range(k):
        yield g1 + rng.normal(0, SIGMA, g1.shape), g2 + rng.normal(0, SIGMA, g2.shape)


def centre(n: int) -> np.ndarray:
    return np.array([(n - 1) / 2, (n - 1) / 2])


def ours(mode: str, parameters: str):
    def run(g1, g2):
        r = match(g1, g2, mode=mode, parameters=parameters, sigma_n=(SIGMA, SIGMA))
        sd = np.sqrt(np.diag(r.covariance_theoretical))
        i = [r.names.index("tx"), r.names.index("ty")]
        sd_a = sd[:4] if parameters == "affine" else None
        return r.A, r.t, sd[i], sd_a
    return run


def ecc(parameters: str):
    import cv2

    motion = cv2.MOTION_TRANSLATION if parameters == "shift" else cv2.MOTION_AFFINE
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 200, 1e-8)

    def run(g1, g2):
        warp = np.eye(2, 3, dtype=np.float32)
        # template(x) ≈ input(W x), W in pixel coordinates (origin at the top-left pixel);
        # gaussFiltSize 1: no pre-smoothing (the patches are band-limited already)
        _, W = cv2.findTransformECC(g1.astype(np.float32), g2.astype(np.float32), warp,
                                    motion, criteria, None, 1)
        A = W[:, :2].astype(float)
        c = centre(g1.shape[0])
        return A, W[:, 2].astype(float) - c + A @ c, None, None
    return run


def phase(_parameters: str):
    import cv2

    def run(g1, g2):
        win = cv2.createHanningWindow(g1.shape[::-1], cv2.CV_64F)
        # the means removed first: windowing the mean grey value swamps this texture's
        # few cycles (with it, the shift found is 0.5 instead of 2.35 px at 101² px)
        (dx, dy), _ = cv2.phaseCorrelate(g1 - g1.mean(), g2 - g2.mean(), win)
        return np.eye(2), np.array([dx, dy]), None, None
    return run


def measure(fn, n: int, A_true: np.ndarray, k: int) -> dict:
    fn(*next(pairs(n, A_true, 1, seed=99)))                 # first-call costs outside
    times, dt, da, sd_t, sd_a, failed = [], [], [], [], [], 0
    for g1, g2 in pairs(n, A_true, k):
        t0 = time.perf_counter()
        try:
            A, t, s_t, s_a = fn(g1, g2)
        except Exception:           # EngineError, cv2.error: counted as failed
            failed += 1
            continue
        times.append(time.perf_counter() - t0)
        dt.append(t - T_TRUE)
        da.append((A - A_true).ravel())
        if s_t is not None:
            sd_t.append(s_t)
        if s_a is not None:
            sd_a.append(s_a)
    if not times:
        return {"failed": failed}

    def rms(v):
        return float(np.sqrt(np.mean(np.square(v))))
    return {"time": statistics.median(times), "rms_t": rms(dt), "rms_a": rms(da),
            "bias_t": rms(np.mean(dt, axis=0)),
            "sd_t": rms(sd_t) if sd_t else None, "sd_a": rms(sd_a) if sd_a else None,
            "failed": failed, "k": len(times)}


def main(sizes: list[int], trials: int | None) -> None:
    print(f"LSM vs OpenCV: contrast {CONTRAST}, brightness {BRIGHTNESS}, shift {T_TRUE.tolist()}"
          f" px, noise σ = {SIGMA} on both patches (texture sd 40); median time per match; "
          "RMS errors over K trials (shift per coordinate, affine entries); σ = ours reported "
          f"(theoretical), ratio = RMS/σ; load average {os.getloadavg()[0]:.2f}")
    print(f"{'size':>7} {'case':<7} {'method':<26} {'ms':>8} {'K':>3} {'RMS shift':>10} "
          f"{'σ shift':>8} {'RMS/σ':>6} {'bias':>7} {'RMS A':>8} {'σ A':>8} {'RMS/σ':>6}")
    for n in sizes:
        k = trials or (60 if n <= 31 else 40 if n <= 61 else 30)
        for case, A_true in CASES.items():
            methods = {"baarda asymmetric": ours("asymmetric", case),
                       "baarda symmetric": ours("symmetric", case),
                       f"OpenCV ECC {'translation' if case == 'shift' else 'affine'}":
                           ecc(case)}
            if case == "shift":
                methods["OpenCV phaseCorrelate"] = phase(case)
            rows = {name: measure(fn, n, A_true, k) for name, fn in methods.items()}
            for name, r in rows.items():
                if "time" not in r:
                    print(f"{n:>4}²px {case:<7} {name:<26} all {r['failed']} trials failed")
                    continue
                st = f"{r['sd_t']:8.4f} {r['rms_t'] / r['sd_t']:6.2f}" if r["sd_t"] else \
                    f"{'—':>8} {'':>6}"
                sa = ""
                if case == "affine":
                    sa = f"{r['rms_a']:8.5f} " + (f"{r['sd_a']:8.5f} {r['rms_a'] / r['sd_a']:6.2f}"
                                                  if r["sd_a"] else f"{'—':>8}")
                fail = f"  ({r['failed']} failed)" if r["failed"] else ""
                print(f"{n:>4}²px {case:<7} {name:<26} {r['time'] * 1e3:8.2f} {r['k']:>3} "
                      f"{r['rms_t']:10.4f} {st} {r['bias_t']:7.4f} {sa}{fail}")
            base = rows["baarda symmetric"]
            for name, r in rows.items():
                if name.startswith("OpenCV") and "time" in r and "time" in base:
                    print(f"{'':>7} {case:<7} ratio baarda symmetric / {name}: time "
                          f"{base['time'] / r['time']:.1f}×, RMS shift "
                          f"{base['rms_t'] / r['rms_t']:.2f}×")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    args = sys.argv[1:]
    trials = None
    if "--trials" in args:
        i = args.index("--trials")
        trials = int(args[i + 1])
        del args[i:i + 2]
    main([int(a) for a in args] or [21, 51, 101], trials)

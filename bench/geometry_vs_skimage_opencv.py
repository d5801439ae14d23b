"""Circle and ellipse fits: baarda's rigorous geometric (maximum-likelihood, Gauss–Helmert) fit
with full self-diagnosis and propagated geometry vs scikit-image CircleModel / EllipseModel
(algebraic / their own least squares, estimate only), OpenCV cv2.fitEllipse (algebraic,
float32, estimate only) and a plain scipy least_squares orthogonal-distance circle fit (the
same estimate as baarda's, without diagnostics: the difference is the cost of the extras).
OpenCV has no least-squares circle fit (minEnclosingCircle encloses, it does not fit), so it
appears for the ellipse only.

Points on a full circle (centre (2, −1), r = 5) / ellipse (centre (1, 2), a = 4, b = 2,
θ = 0.3), isotropic noise σ = 0.01, N = 10², 10³, 10⁴. Prints the median time and the largest
difference of centre and radius / semi-axes from baarda's. Asserts nothing.
Run: .venv/bin/python bench/geometry_vs_skimage_opencv.py [N ...]"""

from __future__ import annotations

import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from engine.covariance import build_covariance
from engine.groups import Groups
from engine.models.base import fit_point_model
from engine.models.circle2d import Circle2D
from engine.models.ellipse2d import fit_ellipse

SIGMA = 0.01


def points(n: int, kind: str, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 2 * np.pi, n)
    if kind == "circle":
        P = np.column_stack([2 + 5 * np.cos(t), -1 + 5 * np.sin(t)])
    else:
        a, b, th = 4.0, 2.0, 0.3
        P = np.column_stack([1 + a * np.cos(t) * np.cos(th) - b * np.sin(t) * np.sin(th),
                             2 + a * np.cos(t) * np.sin(th) + b * np.sin(t) * np.cos(th)])
    return P + rng.normal(0, SIGMA, P.shape)


def covariance(n: int):
    return build_covariance(2 * n, Groups.uniform(n, 2), sigma=SIGMA)


def circle_fitters(P):
    import skimage.measure as skm
    from scipy.optimize import least_squares

    n = len(P)

    def ours():
        return fit_point_model(Circle2D(), P, covariance(n)).values

    def sk():
        m = skm.CircleModel.from_estimate(P)
        return np.array([*m.center, m.radius])

    def odr():
        def res(p):
            return np.hypot(P[:, 0] - p[0], P[:, 1] - p[1]) - p[2]

        def jac(p):
            d = np.hypot(P[:, 0] - p[0], P[:, 1] - p[1])
            return np.column_stack([(p[0] - P[:, 0]) / d, (p[1] - P[:, 1]) / d,
                                    -np.ones(n)])
        c = P.mean(axis=0)
        p0 = [*c, np.hypot(*(P - c).T).mean()]
        return least_squares(res, p0, jac=jac, method="lm").x

    return {"baarda (ML + diagnostics)": ours, "scipy least_squares ODR": odr,
            "skimage CircleModel": sk}


def ellipse_fitters(P):
    import cv2
    import skimage.measure as skm

    n = len(P)
    P32 = P.astype(np.float32)

    def ours():
        r = fit_ellipse(P, covariance(n))
        if not hasattr(r, "geometry"):          # a tree before 0.3.0 (--before in issue17_ratios)
            g = r.extras["geometry"]["ellipse"]
            return np.array([*g["center"]["value"], *g["semi_axes"]["value"]])
        g = r.geometry["ellipse"]
        return np.array([*g["center"].value, *g["semi_axes"].value])

    def sk():
        m = skm.EllipseModel.from_estimate(P)
        return np.array([*m.center, *sorted(m.axis_lengths, reverse=True)])

    def cv():
        (cx, cy), (w, h), _ang = cv2.fitEllipse(P32)
        return np.array([cx, cy, max(w, h) / 2, min(w, h) / 2])

    return {"baarda (ML + diagnostics)": ours, "skimage EllipseModel": sk,
            "OpenCV fitEllipse": cv}


def median_time(fn, n: int):
    fn()
    repeats = 21 if n <= 1000 else 5
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, statistics.median(times)


def main(sizes: list[int]) -> None:
    warnings.simplefilter("ignore")
    print(f"circle / ellipse fits, σ = {SIGMA}, median time; diff = max |value − baarda's| of "
          "centre and radius / semi-axes")
    for kind, fitters in (("circle", circle_fitters), ("ellipse", ellipse_fitters)):
        for n in sizes:
            P = points(n, kind)
            rows = {k: median_time(f, n) for k, f in fitters(P).items()}
            ref, t_ours = rows["baarda (ML + diagnostics)"]
            print(f"-- {kind}, N = {n:,}")
            for label, (est, t) in rows.items():
                extra = "" if label.startswith("baarda") else \
                    f"  baarda costs {t_ours / t:6.1f}×, diff {np.max(np.abs(est - ref)):.1e}"
                print(f"   {label:<28} {t * 1e3:9.3f} ms{extra}")


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [100, 1000, 10_000])

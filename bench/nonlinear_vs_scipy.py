"""Non-linear least squares: baarda's expression fit (Levenberg–Marquardt, symbolic Jacobian,
full self-diagnosis) vs scipy.optimize.least_squares (analytic Jacobian), scipy curve_fit and
lmfit (the model function only, finite-difference Jacobian: what their users usually write) on
the same models and start values: NIST StRD Misra1a and Thurber (tests/data/nist, start 1)
and a 10⁴-point exponential decay. Prints the median wall time of repeated fits and the largest
relative difference of the estimates from the certified (NIST) or baarda's values.
Asserts nothing. Run: .venv/bin/python bench/nonlinear_vs_scipy.py [repeats]"""

from __future__ import annotations

import json
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from engine.expression_fit import fit_explicit  # noqa: E402


def misra1a(x, b1, b2):
    return b1 * (1 - np.exp(-b2 * x))


def misra1a_jac(x, b1, b2):
    e = np.exp(-b2 * x)
    return np.column_stack([1 - e, b1 * x * e])


def thurber(x, b1, b2, b3, b4, b5, b6, b7):
    return (b1 + b2 * x + b3 * x**2 + b4 * x**3) / (1 + b5 * x + b6 * x**2 + b7 * x**3)


def thurber_jac(x, b1, b2, b3, b4, b5, b6, b7):
    num = b1 + b2 * x + b3 * x**2 + b4 * x**3
    den = 1 + b5 * x + b6 * x**2 + b7 * x**3
    p = np.column_stack([np.ones_like(x), x, x**2, x**3])
    return np.column_stack([p / den[:, None], -(num / den**2)[:, None] * p[:, 1:]])


def decay(x, a, b, c):
    return a * np.exp(-b * x) + c


def decay_jac(x, a, b, c):
    e = np.exp(-b * x)
    return np.column_stack([e, -a * x * e, np.ones_like(x)])


def cases():
    out = []
    for name, f, jac in (("Misra1a", misra1a, misra1a_jac), ("Thurber", thurber, thurber_jac)):
        d = json.loads((ROOT / "tests/data/nist" / f"{name}.json").read_text())
        names = d["parameters"]
        out.append({"name": f"NIST {name} (N = {len(d['y'])})", "text": d["model"],
                    "x": np.array(d["x"], float), "y": np.array(d["y"], float), "f": f,
                    "jac": jac, "names": names, "start": [d["start1"][k] for k in names],
                    "reference": np.array([d["certified_values"][k] for k in names]),
                    "ref_label": "certified"})
    rng = np.random.default_rng(1)
    x = np.linspace(0, 10, 10_000)
    y = decay(x, 5.0, 0.7, 1.0) + rng.normal(0, 0.05, x.size)
    out.append({"name": "exponential decay (N = 10,000)", "text": "a*exp(-b*x) + c", "x": x,
                "y": y, "f": decay, "jac": decay_jac, "names": ["a", "b", "c"],
                "start": [1.0, 0.1, 0.0], "reference": None, "ref_label": "baarda"})
    return out


def fitters(c):
    from lmfit import Model
    from scipy.optimize import curve_fit, least_squares

    x, y, f, jac, p0 = c["x"], c["y"], c["f"], c["jac"], np.array(c["start"], float)
    start = dict(zip(c["names"], c["start"], strict=True))
    lm_model = Model(f, independent_vars=["x"])

    def ours():
        return fit_explicit(c["text"], {"x": x.tolist()}, y.tolist(), start).values

    def ls():
        r = least_squares(lambda p: f(x, *p) - y, p0, jac=lambda p: jac(x, *p), method="lm",
                          xtol=1e-15, ftol=1e-15, gtol=1e-15)
        return r.x

    def cf():
        return curve_fit(f, x, y, p0=p0, maxfev=20000)[0]

    def lmf():
        r = lm_model.fit(y, x=x, **start)
        return np.array([r.params[k].value for k in c["names"]])

    return {"baarda (with diagnostics)": ours, "scipy least_squares lm + jac": ls,
            "scipy curve_fit": cf, "lmfit Model": lmf}


def timed(fn, repeats: int):
    fn()                                              # first call: compile / import costs
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, statistics.median(times)


def main(repeats: int = 5) -> None:
    warnings.simplefilter("ignore")
    print(f"non-linear fits, median of {repeats} after a warm-up call")
    for c in cases():
        print(f"-- {c['name']}: {c['text']}")
        rows = {}
        for label, fn in fitters(c).items():
            try:
                rows[label] = timed(fn, repeats)
            except Exception as e:  # a peer that fails from this start is a figure too
                rows[label] = (None, f"failed: {type(e).__name__}: {e}"[:80])
        ref = c["reference"] if c["reference"] is not None else rows[
            "baarda (with diagnostics)"][0]
        t_ours = rows["baarda (with diagnostics)"][1]
        for label, (est, t) in rows.items():
            if est is None:
                print(f"   {label:<30} {t}")
                continue
            dev = np.max(np.abs(np.asarray(est) - ref) / np.abs(ref))
            print(f"   {label:<30} {t * 1e3:9.2f} ms  ({t / t_ours:5.2f}× baarda's time)   "
                  f"max rel. diff from {c['ref_label']}: {dev:.1e}")


if __name__ == "__main__":
    main(*[int(a) for a in sys.argv[1:2]])

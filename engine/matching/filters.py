"""Noise suppression factors of box, binomial and Gaussian filters and of Gaussian derivatives
(Förstner ch. 32, corrected per the notes).

White noise of standard deviation σ_n filtered with the kernel H has σ_n̄ = c·σ_n with
c² = Σ_k H(k)² (discrete, exact) or ∫ H² (continuous) (32.1)–(32.3). 2D filters are separable
products of the 1D kernels, so their c² are products of 1D sums ((32.32)–(32.35)); the
Laplacian of Gaussian G_xx·G + G·G_xx has c² = 2 Σ G_xx² Σ G² + 2 (Σ G_xx G)².

Kernels: box R_m (m taps 1/m), binomial B_m (order m, m + 1 taps C(m, k)/2^m), sampled
Gaussian G(k; σ) normalised to sum 1 on |k| ≤ round(truncate·σ) and its derivatives
−k/σ²·G and (k²/σ⁴ − 1/σ²)·G (the kernels of scipy.ndimage.gaussian_filter).

Exact discrete c²: box 1/m (1D), 1/m² (2D); binomial (2m − 1)!!/(2m)!! (32.6), squared in 2D
(Table 32.1; (32.13) prints (1/10)² for (1/16)², and (32.14) labelled 2D is the 1D value).
Continuous approximations (Table 32.2 and (32.25)–(32.31), with the widths σ_R = √((m² − 1)/12)
(32.4) and σ_B = √(m/4) (32.5)): box 1/(√12 σ_R) (1D), 1/(12 σ_R²) (2D); binomial 1/(2√π σ_B),
1/(4π σ_B²); Gaussian G: 1/(2√π σ), 1/(4π σ²); G_x: 1/(4√π σ³), 1/(8π σ⁴); G_xx:
3/(8√π σ⁵), 3/(16π σ⁶); G_xy: 1/(16π σ⁶); Laplacian ΔG: 1/(2π σ⁶) — corrected, the printed
(32.37) 3/(8π σ⁶) drops the cross term 2 (∫G_xx G)² = 2/(16π σ⁶)."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import special, stats

from engine.errors import InvalidInput
from engine.propagation.common import finite_array

FILTERS = ("box", "binomial", "gaussian", "kernel")
DERIVATIVES = ("none", "x", "xx", "xy", "laplacian")
MAX_BOX = 10001
MAX_BINOMIAL = 10000
MAX_RADIUS = 10000
MAX_KERNEL = 1_000_000          # entries of an explicit kernel
SHOW_KERNEL = 1001              # 1D kernels up to this length are returned

SQRT_PI = np.sqrt(np.pi)


def box_kernel(m: int) -> np.ndarray:
    return np.full(m, 1.0 / m)


def binomial_kernel(m: int) -> np.ndarray:
    if m <= 1000:
        return special.comb(m, np.arange(m + 1)) / 2.0**m
    return stats.binom.pmf(np.arange(m + 1), m, 0.5)


def gaussian_kernel(sigma: float, order: int, radius: int) -> np.ndarray:
    """Sampled, normalised Gaussian on −radius…radius and its first or second derivative."""
    k = np.arange(-radius, radius + 1, dtype=float)
    phi = np.exp(-0.5 * (k / sigma) ** 2)
    phi /= phi.sum()
    if order == 0:
        return phi
    if order == 1:
        return -k / sigma**2 * phi
    return (k * k / sigma**4 - 1.0 / sigma**2) * phi


def _gauss_continuous(sigma: float, derivative: str, dimension: int) -> tuple[float, str]:
    s = sigma
    table = {
        (1, "none"): (1.0 / (2 * SQRT_PI * s), "1/(2√π σ) (32.25)"),
        (1, "x"): (1.0 / (4 * SQRT_PI * s**3), "1/(4√π σ³) (32.26)"),
        (1, "xx"): (3.0 / (8 * SQRT_PI * s**5), "3/(8√π σ⁵) (32.27)"),
        (2, "none"): (1.0 / (4 * np.pi * s**2), "1/(4π σ²) (32.28)"),
        (2, "x"): (1.0 / (8 * np.pi * s**4), "1/(8π σ⁴) (32.29)"),
        (2, "xx"): (3.0 / (16 * np.pi * s**6), "3/(16π σ⁶) (32.30)"),
        (2, "xy"): (1.0 / (16 * np.pi * s**6), "1/(16π σ⁶) (32.31)"),
        (2, "laplacian"): (1.0 / (2 * np.pi * s**6),
                           "1/(2π σ⁶) (32.37 corrected; printed 3/(8π σ⁶) is wrong)"),
    }
    return table[(dimension, derivative)]


def noise_suppression(filter: str, *, dimension: int, size: int | None = None,
                      sigma: float | None = None, derivative: str = "none",
                      truncate: float = 4.0, kernel: Any = None,
                      sigma_n: float | None = None) -> dict[str, Any]:
    """c² exact (Σ H²) and, for box, binomial and Gaussian filters, the continuous
    approximation, with σ_n̄ = c σ_n when ``sigma_n`` is given."""
    if filter not in FILTERS:
        raise InvalidInput(f"filter must be one of {', '.join(FILTERS)}", path=("filter",))
    if dimension not in (1, 2):
        raise InvalidInput("dimension must be 1 or 2", path=("dimension",))
    if derivative not in DERIVATIVES:
        raise InvalidInput(f"derivative must be one of {', '.join(DERIVATIVES)}",
                           path=("derivative",))
    if filter != "gaussian" and derivative != "none":
        raise InvalidInput("derivatives are defined for the Gaussian filter only (give other "
                           "derivative kernels as filter = kernel)", path=("derivative",))
    if derivative in ("xy", "laplacian") and dimension == 1:
        raise InvalidInput(f"derivative {derivative} needs dimension = 2", path=("derivative",))
    needs = {"box": "size", "binomial": "size", "gaussian": "sigma", "kernel": "kernel"}[filter]
    for name, value in (("size", size), ("sigma", sigma), ("kernel", kernel)):
        if (value is not None) != (name == needs):
            others = " or ".join(n for n in ("size", "sigma", "kernel") if n != needs)
            raise InvalidInput(f"the {filter} filter needs {needs} and no {others}",
                               path=(name if value is not None else needs,))
    out: dict[str, Any] = {"filter": filter, "dimension": dimension, "derivative": derivative}
    approx, formula, width, factors = None, None, None, None
    if filter == "kernel":
        K = finite_array(kernel, ("kernel",), "kernel")
        if K.ndim != dimension or K.size == 0:
            shape = "vector" if dimension == 1 else "matrix"
            raise InvalidInput(f"a {dimension}D filter needs a {shape} kernel, got {K.ndim} "
                               "dimensions", path=("kernel",))
        if K.size > MAX_KERNEL:
            raise InvalidInput(f"the kernel has {K.size} entries; at most {MAX_KERNEL}",
                               path=("kernel",))
        c2 = float(np.sum(K * K))
        out["kernel_shape"] = list(K.shape)
    elif filter in ("box", "binomial"):
        limit = MAX_BOX if filter == "box" else MAX_BINOMIAL
        low = 1
        if not (isinstance(size, int) and low <= size <= limit):
            raise InvalidInput(f"size must be an integer in {low}…{limit}", path=("size",))
        if filter == "box":
            h = box_kernel(size)
            width = float(np.sqrt((size * size - 1) / 12.0))
            if width > 0:
                approx1 = 1.0 / (np.sqrt(12.0) * width)
                formula = ("1/(√12 σ_R) (Table 32.2)" if dimension == 1
                           else "1/(12 σ_R²) (Table 32.2)")
        else:
            h = binomial_kernel(size)
            width = float(np.sqrt(size / 4.0))
            approx1 = 1.0 / (2.0 * SQRT_PI * width)
            formula = ("1/(2√π σ_B) = 1/√(πm) (Table 32.2, (32.16))" if dimension == 1
                       else "1/(4π σ_B²) = 1/(πm) (Table 32.2)")
            out["closed_form_c2_1d"] = float(np.exp(special.gammaln(2 * size + 1)
                                                    - 2 * special.gammaln(size + 1)
                                                    - size * np.log(4.0)))
        s1 = float(np.sum(h * h))
        c2 = s1 ** dimension
        if width > 0:
            approx = approx1 ** dimension
        factors = [h]
    else:
        if not (sigma is not None and np.isfinite(sigma) and 0.1 <= sigma <= 1000.0):
            raise InvalidInput("sigma must lie in [0.1, 1000] (pixels)", path=("sigma",))
        if not (np.isfinite(truncate) and 0.5 <= truncate <= 20.0):
            raise InvalidInput("truncate must lie in [0.5, 20]", path=("truncate",))
        radius = max(1, int(truncate * sigma + 0.5))
        if radius > MAX_RADIUS:
            raise InvalidInput(f"the kernel radius round(truncate·σ) = {radius} exceeds "
                               f"{MAX_RADIUS}", path=("sigma",))
        g0 = gaussian_kernel(sigma, 0, radius)
        order = {"none": 0, "x": 1, "xx": 2, "xy": 1, "laplacian": 2}[derivative]
        gd = gaussian_kernel(sigma, order, radius)
        sg, sd = float(g0 @ g0), float(gd @ gd)
        if dimension == 1:
            c2 = sd
        elif derivative == "none":
            c2 = sg * sg
        elif derivative in ("x", "xx"):
            c2 = sd * sg
        elif derivative == "xy":
            c2 = sd * sd
        else:
            c2 = 2.0 * sd * sg + 2.0 * float(gd @ g0) ** 2
        width = float(sigma)
        approx, formula = _gauss_continuous(float(sigma), derivative, dimension)
        out["radius"] = radius
        factors = [g0] if order == 0 else [gd, g0]
    if not np.isfinite(c2):
        raise InvalidInput("the kernel's sum of squares overflows", path=("kernel",))
    out["c2"] = c2
    out["c"] = float(np.sqrt(c2))
    out["width"] = width
    if approx is not None:
        out["approximation"] = {"c2": float(approx), "c": float(np.sqrt(approx)),
                                "formula": formula,
                                "relative_difference": float(approx / c2 - 1.0)
                                if c2 > 0 else None}
    if sigma_n is not None:
        if not (np.isfinite(sigma_n) and sigma_n >= 0):
            raise InvalidInput("sigma_n must be ≥ 0", path=("sigma_n",))
        out["sigma_n"] = float(sigma_n)
        out["sigma_filtered"] = float(np.sqrt(c2) * sigma_n)
        if not np.isfinite(out["sigma_filtered"]):
            raise InvalidInput("sigma_n is too large", path=("sigma_n",))
    if factors is not None and len(factors[0]) <= SHOW_KERNEL:
        out["kernel_1d"] = factors
    out["representation"] = _representation(filter, dimension, derivative)
    return out


def _representation(filter: str, dimension: int, derivative: str) -> str:
    head = ("c2 = σ_n̄²/σ_n² = Σ H² of the discrete kernel (exact for white noise, Förstner "
            "(32.3)); c = √c2; approximation: the notes' continuous expression in the kernel "
            "width (σ_R, σ_B or σ), valid for large kernels. ")
    if filter == "kernel":
        return head + "The kernel is the one given."
    if filter == "gaussian":
        what = {"none": "G", "x": "G_x", "xx": "G_xx", "xy": "G_xy", "laplacian": "G_xx + G_yy"}
        k = ("kernel_1d: [sampled normalised Gaussian]" if derivative == "none" else
             "kernel_1d: [derivative factor, Gaussian factor]")
        return head + (f"Filter {what[derivative]} ({dimension}D, separable); {k}; the 2D "
                       "kernels are outer products of the 1D factors (the Laplacian the sum "
                       "of two).")
    return head + (f"kernel_1d: the 1D {filter} kernel; the 2D kernel is its outer product "
                   "with itself." if dimension == 2 else f"kernel_1d: the 1D {filter} kernel.")

"""Is a least squares match ambiguous? Whether another position within the search window
fits about as well as the one found.

1. A dense scan of the normalised cross-correlation ρ of the central part of patch 1 over
   every integer position of patch 2 (``ncc_map``).
2. The local maxima of ρ farther than ``EXCLUSION`` px from the match are the candidates, the
   best first. With a linear radiometric fit, the residual variance is ∝ 1 − ρ², so
   (1 − ρ_c²)/(1 − ρ_best²) is a cheap proxy of the ratio of the variance factors; a
   candidate whose proxy already exceeds ``PROXY_FACTOR`` × the critical value is not
   competing.
3. Least squares matching restarted at a competing candidate (its result is the second-best
   solution if it converges more than ``SAME_SOLUTION`` px from the match). The two fits are
   compared by the F-test on their variance factors: value = σ̂0²(second)/σ̂0²(match),
   critical value F_{1−α}(R₂, R₁) (Förstner's lecture notes, ch. 6, the F-test of two
   variance estimates); the match is unambiguous when value > threshold. A value below 1
   means the other position fits *better*: the match found is a secondary minimum."""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import fft, ndimage, special

from ..errors import EngineError
from . import patches as pt

EXCLUSION = 2.0
SAME_SOLUTION = 1.0
PROXY_FACTOR = 4.0
MAX_RESTARTS = 2
MIN_SEARCH = 2


@dataclass
class Ambiguity:
    """value = σ̂0²(second)/σ̂0²(match) (None: no other position competes), threshold the
    F quantile, acceptable: not ambiguous."""

    value: float | None
    threshold: float | None
    acceptable: bool
    alpha: float
    method: str
    second: dict[str, Any] | None = None
    candidates: list[dict[str, Any]] = field(default_factory=list)
    message: str = ""


def _f_quantile(p: float, d1: float, d2: float) -> float:
    """The F(d1, d2) quantile: ``scipy.stats.f.ppf``'s own kernel ``special.fdtri``, without
    the distribution object's per-call overhead (100 µs, once per keypoint)."""
    return float(special.fdtri(d1, d2, p))


def _box_sums(g: np.ndarray, h: int, w: int) -> np.ndarray:
    """Σ of g over every h×w window wholly inside (integral image)."""
    c = np.zeros((*g.shape[:-2], g.shape[-2] + 1, g.shape[-1] + 1))
    c[..., 1:, 1:] = g.cumsum(-2).cumsum(-1)
    return c[..., h:, w:] - c[..., :-h, w:] - c[..., h:, :-w] + c[..., :-h, :-w]


CONSTANT_WINDOW = 1e-10   # a window whose variance is below this × its mean square: constant


def ncc_map(template: np.ndarray, image: np.ndarray) -> np.ndarray:
    """ρ of ``template`` at every position where it lies wholly inside ``image``
    (valid correlation, (H−h+1)×(W−w+1)); 0 where a window is constant. Stacks (P×h×w
    templates, P×H×W images): each pair on its own. The cross products by FFT, the window
    variances from integral images of the image less its mean (ρ does not change with it)."""
    h, w = template.shape[-2:]
    t = template - template.mean(axis=(-2, -1), keepdims=True)
    tn = np.sqrt(np.sum(t * t, axis=(-2, -1)))[..., None, None]
    g = image - image.mean(axis=(-2, -1), keepdims=True)
    H, W = g.shape[-2:]
    size = (fft.next_fast_len(H, real=True), fft.next_fast_len(W, real=True))
    # circular cross-correlation; no wrap-around at the valid positions (size ≥ image)
    num = fft.irfft2(fft.rfft2(g, s=size) * np.conj(fft.rfft2(t, s=size)),
                     s=size)[..., :H - h + 1, :W - w + 1]
    s1, s2 = _box_sums(g, h, w), _box_sums(g * g, h, w)
    var = s2 - s1 * s1 / (h * w)
    den = np.sqrt(np.clip(var, 0.0, None)) * tn
    ok = (var > CONSTANT_WINDOW * s2) & (den > 0)
    return np.where(ok, num / np.where(ok, den, 1.0), 0.0)


def scan(g1: np.ndarray, g2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The NCC map of the central part of patch 1 over patch 2 and, per map cell, the patch-2
    coordinate (x, y) at which the patch-1 centre then lies. The central part leaves patch 2
    at least ±MIN_SEARCH px (± a fifth of its size) of search range in each axis. Stacks of
    equal-sized patches (P×H×W): the maps P×I×J, the positions (I×J×2) common to all."""
    h2, w2 = g2.shape[-2:]
    h1, w1 = g1.shape[-2:]
    sizes = []
    for n1, n2 in ((h1, h2), (w1, w2)):
        r = max(MIN_SEARCH, n2 // 5)
        m = min(n1, n2 - 2 * r)
        m -= (n1 - m) % 2           # keep the template centred on the patch-1 centre
        sizes.append(max(m, 3))
    mh, mw = sizes
    oy, ox = (h1 - mh) // 2, (w1 - mw) // 2
    template = g1[..., oy:oy + mh, ox:ox + mw]
    rho = ncc_map(template, g2)
    cx2, cy2 = pt.centre((h2, w2))
    # the template's centre (= patch-1 centre) at map cell (i, j) is at array (j + (mw−1)/2,
    # i + (mh−1)/2) of patch 2
    ii, jj = np.mgrid[0:rho.shape[-2], 0:rho.shape[-1]]
    pos = np.stack([jj + (mw - 1) / 2 - cx2, ii + (mh - 1) / 2 - cy2], -1)
    return rho, pos


def local_maxima(rho: np.ndarray) -> np.ndarray:
    """Where the NCC map (or each map of a stack ·×h×w) equals the maximum of its 3×3
    neighbourhood (outside the map: −inf)."""
    size = (1,) * (rho.ndim - 2) + (3, 3)
    return rho == ndimage.maximum_filter(rho, size=size, mode="constant", cval=-np.inf)


def assess(result: Any, g1: np.ndarray, g2: np.ndarray, *, alpha: float,
           rerun: Callable[[np.ndarray, np.ndarray], Any],
           scanned: tuple[np.ndarray, np.ndarray] | None = None) -> Ambiguity:
    """Ambiguity of ``result`` (an ``engine.matching.lsm.MatchResult``); ``rerun(A, t)``
    matches again from the approximation (A, t); ``scanned``: ``scan(g1, g2)`` if already
    computed (the NCC start)."""
    steps = assess_steps(result, g1, g2, alpha=alpha, scanned=scanned)
    try:
        request = next(steps)
        while True:
            try:
                other = rerun(*request)
            except EngineError as exc:
                other = exc
            request = steps.send(other)
    except StopIteration as done:
        return done.value


def assess_steps(result: Any, g1: np.ndarray, g2: np.ndarray, *, alpha: float,
                 scanned: tuple[np.ndarray, np.ndarray] | None = None,
                 peaks: np.ndarray | None = None
                 ) -> Generator[tuple[np.ndarray, np.ndarray], Any, Ambiguity]:
    """``assess`` as a generator: yields each restart's approximation (A, t) and receives
    its result (or EngineError), returns the Ambiguity — so that the restarts of many
    matches can run together (``lsm_batch``, which passes the local maxima of the NCC map,
    ``local_maxima``, of all matches computed at once)."""
    method = ("dense NCC scan of the central part of patch 1 over patch 2, local maxima "
              f"> {EXCLUSION:g} px from the match restarted by least squares matching (at most "
              f"{MAX_RESTARTS}); F-test of the variance factors, value = "
              "vf(second)/vf(match), ambiguous when value <= F_(1-alpha)(R2, R1)")
    rho, pos = scan(g1, g2) if scanned is None else scanned
    dist = np.hypot(*(pos - result.t).transpose(2, 0, 1))
    near = dist <= EXCLUSION
    if rho.size <= 1 or near.all():
        return Ambiguity(None, None, True, alpha, method,
                         message="the search window leaves no other position to compare")
    rho_best = float(rho[near].max()) if near.any() else float(rho.max())
    if peaks is None:
        peaks = local_maxima(rho)
    cand = np.flatnonzero((peaks & ~near).ravel())
    cand = cand[np.argsort(-rho.ravel()[cand])]
    r1 = result.redundancy_effective
    listed: list[dict[str, Any]] = []
    for flat in cand[:MAX_RESTARTS]:
        i, j = divmod(int(flat), rho.shape[1])
        r = float(rho[i, j])
        proxy = (1 - r * r) / max(1 - rho_best * rho_best, 1e-12)
        entry = {"position": pos[i, j].tolist(), "ncc": r, "ncc_match": rho_best,
                 "proxy": float(proxy)}
        listed.append(entry)
        if proxy > PROXY_FACTOR * _f_quantile(1 - alpha, r1, r1):
            entry["restarted"] = False      # the candidates are sorted: none competes
            break
        entry["restarted"] = True
        other = yield result.A, pos[i, j]
        if isinstance(other, EngineError):
            entry["outcome"] = other.code
            continue
        moved = float(np.hypot(*(other.t - result.t)))
        entry["outcome"] = "converged"
        entry["t"] = other.t.tolist()
        entry["variance_factor"] = other.variance_factor
        if moved <= SAME_SOLUTION:
            entry["outcome"] = "same solution"
            continue
        value = other.variance_factor / result.variance_factor
        threshold = _f_quantile(1 - alpha, other.redundancy_effective, r1)
        acceptable = bool(value > threshold)
        second = {"t": other.t.tolist(), "A": other.A.tolist(),
                  "variance_factor": other.variance_factor,
                  "redundancy_effective": other.redundancy_effective}
        if acceptable:
            msg = (f"the best other position ({other.t[0]:.2f}, {other.t[1]:.2f}) fits "
                   f"{value:.3g}× worse (F-test: significantly worse above {threshold:.3g})")
        elif value < 1:
            msg = (f"another position ({other.t[0]:.2f}, {other.t[1]:.2f}) fits better "
                   f"(variance factor ratio {value:.3g}): the match found is probably a "
                   "secondary minimum")
        else:
            msg = (f"another position ({other.t[0]:.2f}, {other.t[1]:.2f}) fits about as well "
                   f"(variance factor ratio {value:.3g} <= {threshold:.3g}): the match is "
                   "ambiguous (repetitive texture?)")
        return Ambiguity(float(value), threshold, acceptable, alpha, method, second, listed,
                         msg)
    return Ambiguity(None, None, True, alpha, method, None, listed,
                     "no other position within the search window fits comparably "
                     "(NCC scan and restarts)")

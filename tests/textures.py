"""Patch pairs from real images (scikit-image's sample images) under a known affinity, gain,
offset and noise — the test bed of least squares matching on real textures.

Patch 1 is a crop of the image (patch coordinates as in ``engine.matching.patches``: x = col −
(W−1)/2, y = row − (H−1)/2) around an image point c; patch 2 shows, at its patch coordinate
z, contrast · I(c + T⁻¹(z)) + brightness with T(x) = A x + t, resampled from the image by
scipy's cubic B-spline (``map_coordinates(order=3)``, prefiltered: an interpolator independent
of the matching's cubic convolution). Both get independent white noise."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from scipy import ndimage

IMAGES = ("camera", "astronaut", "brick", "grass", "text", "moon")


PSF = 1.0
"""σ (px) of the Gaussian point spread function applied to the sample images: they are sharp
to the pixel (aliased), which no interpolation reproduces under rotation and scale; a camera's
optics band-limit the image like this."""


@cache
def image(name: str) -> np.ndarray:
    """A sample image as float grey values (astronaut: the mean of its channels), blurred by
    the PSF."""
    from skimage import data
    g = np.asarray(getattr(data, name)(), dtype=float)
    g = g.mean(axis=2) if g.ndim == 3 else g
    return ndimage.gaussian_filter(g, PSF, mode="mirror") if PSF > 0 else g


@cache
def _spline(name: str) -> np.ndarray:
    return ndimage.spline_filter(image(name), order=3, mode="mirror")


def warp(name: str, centre: tuple[float, float], shape: tuple[int, int], A: np.ndarray,
         t: np.ndarray, contrast: float = 1.0, brightness: float = 0.0) -> np.ndarray:
    """The patch of ``shape`` whose pixel at patch coordinate z shows contrast·I(c + T⁻¹ z) +
    brightness (c = (x, y) image position of the patch-1 centre)."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    Z = np.stack([xx - (w - 1) / 2, yy - (h - 1) / 2], -1).reshape(-1, 2)
    X = (Z - t) @ np.linalg.inv(A).T + np.asarray(centre, float)
    v = ndimage.map_coordinates(_spline(name), [X[:, 1], X[:, 0]], order=3, mode="mirror",
                                prefilter=False)
    return contrast * v.reshape(shape) + brightness


def crop(name: str, centre: tuple[float, float], shape: tuple[int, int]) -> np.ndarray:
    """The image's pixels around an integer centre (x, y)."""
    h, w = shape
    x, y = int(centre[0]), int(centre[1])
    return image(name)[y - (h - 1) // 2: y + h // 2 + 1, x - (w - 1) // 2: x + w // 2 + 1]


def textured_centres(name: str, n: int, size: int, rng: np.random.Generator,
                     margin: int = 40, min_gradient: float = 4.0) -> list[tuple[int, int]]:
    """n random image points whose size×size neighbourhood has a two-dimensional texture: the
    smaller eigenvalue of the mean structure tensor above min_gradient² (grey/px)²."""
    g = image(name)
    gy, gx = np.gradient(ndimage.gaussian_filter(g, 0.7))
    box = lambda a: ndimage.uniform_filter(a, size)  # noqa: E731
    jxx, jyy, jxy = box(gx * gx), box(gy * gy), box(gx * gy)
    lam = 0.5 * (jxx + jyy) - np.sqrt(0.25 * (jxx - jyy) ** 2 + jxy ** 2)
    h, w = g.shape
    out: list[tuple[int, int]] = []
    for _ in range(200 * n):
        x, y = int(rng.integers(margin, w - margin)), int(rng.integers(margin, h - margin))
        if lam[y, x] > min_gradient ** 2:
            out.append((x, y))
            if len(out) == n:
                break
    return out


@dataclass
class Pair:
    name: str
    centre: tuple[int, int]
    patch1: np.ndarray
    patch2: np.ndarray
    A: np.ndarray
    t: np.ndarray
    contrast: float
    brightness: float


def random_affinity(rng: np.random.Generator, shift: float = 2.0, rotation_deg: float = 10.0,
                    scale: tuple[float, float] = (0.9, 1.1)) -> tuple[np.ndarray, np.ndarray]:
    """A = s R(φ), φ ∈ ±rotation, s ∈ scale; t uniform in the disc of radius ``shift``."""
    phi = np.radians(rng.uniform(-rotation_deg, rotation_deg))
    s = rng.uniform(*scale)
    A = s * np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    r, a = shift * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
    return A, np.array([r * np.cos(a), r * np.sin(a)])


def pairs(name: str, n: int, seed: int, size: int = 21, search: int | None = None,
          sigma: float = 2.0, shift: float = 2.0, rotation_deg: float = 10.0,
          scale: tuple[float, float] = (0.9, 1.1), radiometry: bool = True) -> list[Pair]:
    """n textured pairs: patch 1 size×size, patch 2 search×search (default size), random
    affinity, gain ∈ [0.8, 1.2] and offset ∈ [−20, 20] (if ``radiometry``), noise σ."""
    rng = np.random.default_rng(seed)
    search = size if search is None else search
    out = []
    for c in textured_centres(name, n, size, rng):
        A, t = random_affinity(rng, shift, rotation_deg, scale)
        a, b = (rng.uniform(0.8, 1.2), rng.uniform(-20, 20)) if radiometry else (1.0, 0.0)
        g1 = crop(name, c, (size, size)) + rng.normal(0, sigma, (size, size))
        g2 = warp(name, c, (search, search), A, t, a, b) + rng.normal(0, sigma,
                                                                      (search, search))
        out.append(Pair(name, c, g1, g2, A, t, a, b))
    return out

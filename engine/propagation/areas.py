"""Area of a polygon and volume of a closed triangulated surface with their standard
deviation from the vertex covariances (Förstner ch. 25, corrected per the notes).

Polygon (25.1)/(25.3): A = ½ Σᵢ xᵢ (yᵢ₊₁ − yᵢ₋₁) (indices mod n; positive for
counter-clockwise vertices). Gradient ∂A/∂xᵢ = ½(yᵢ₊₁ − yᵢ₋₁) (25.7) and
∂A/∂yᵢ = ½(xᵢ₋₁ − xᵢ₊₁) ((25.8) corrected: the printed ½(xᵢ₊₁ − xᵢ₋₁) has the wrong sign,
which matters once x and y are correlated). σ_A² = gᵀΣg, first order; for i.i.d. σ this is
(25.11) σ_A² = ¼ Σ dᵢ² σ², dᵢ = |pᵢ₋₁ pᵢ₊₁|. The area is a quadratic form in the
coordinates with constant Hessian H, so for Gaussian vertices E(A) = A + ½ tr(HΣ) and
D(A) = gᵀΣg + ½ tr(HΣHΣ) hold exactly (i.i.d.: + nσ⁴/2, as derived in the notes).

Closed surface: V = (1/6) Σ_faces pᵢ · (pⱼ × pₖ), ∂V/∂pᵢ = (1/6) Σ_{faces (i, j, k)}
pⱼ × pₖ (the exact gradient of the notes; (25.16)–(25.21) is its approximation
σ_V ≈ Sσ/√n, with (25.20) corrected to (1/9)(3S/n)²·n)."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from engine.errors import DegenerateConfiguration, InvalidInput, Path

from .common import PointCovariance, Propagation, finite_array

POLYGON = ("value: the signed area A of the polygon (positive when the vertices run "
           "counter-clockwise), in squared coordinate units; covariance [[σ_A²]] first order. "
           "jacobian: ∂A/∂(vertex coordinates) point-major [x0, y0, x1, y1, …]. "
           "second_order: mean A + ½ tr(HΣ) and variance gᵀΣg + ½ tr(HΣHΣ), exact for "
           "Gaussian vertices because A is quadratic in the coordinates.")
VOLUME = ("value: the signed volume V enclosed by the triangulated surface (positive when "
          "the faces are oriented counter-clockwise seen from outside, i.e. normals point "
          "out), in cubed coordinate units; covariance [[σ_V²]] first order. jacobian: "
          "∂V/∂(vertex coordinates) point-major [x0, y0, z0, x1, …].")


def polygon_area(vertices: Any, covariance: PointCovariance,
                 path: Path = ("vertices",)) -> Propagation:
    """Signed area of a simple or self-intersecting polygon (shoelace) with σ_A."""
    P = finite_array(vertices, path, "vertices", (None, 2))
    n = len(P)
    if n < 3:
        raise DegenerateConfiguration(f"a polygon needs at least 3 vertices, got {n}",
                                      path=path)
    x, y = P[:, 0], P[:, 1]
    nxt, prv = np.roll(np.arange(n), -1), np.roll(np.arange(n), 1)
    area = 0.5 * float(np.sum(x * (y[nxt] - y[prv])))
    g = np.empty(2 * n)
    g[0::2] = 0.5 * (y[nxt] - y[prv])
    g[1::2] = 0.5 * (x[prv] - x[nxt])
    var = covariance.quadratic(g)
    # Hessian: A = ½ Σ (xᵢ yᵢ₊₁ − xᵢ₊₁ yᵢ), so ∂²A/∂xᵢ∂yᵢ₊₁ = ½ and ∂²A/∂xᵢ₊₁∂yᵢ = −½
    i = np.arange(n)
    rows = np.r_[2 * i, 2 * nxt + 1, 2 * nxt, 2 * i + 1]
    cols = np.r_[2 * nxt + 1, 2 * i, 2 * i + 1, 2 * nxt]
    vals = np.r_[np.full(n, 0.5), np.full(n, 0.5), np.full(n, -0.5), np.full(n, -0.5)]
    H = sp.csr_matrix((vals, (rows, cols)), shape=(2 * n, 2 * n))
    HS = H @ covariance.sparse()
    bias = 0.5 * float(HS.diagonal().sum())
    var2 = var + 0.5 * float(HS.multiply(HS.T).sum())
    perimeter = float(np.sum(np.linalg.norm(P[nxt] - P, axis=1)))
    extras: dict[str, Any] = {
        "area": abs(area), "orientation": "counter-clockwise" if area > 0 else (
            "clockwise" if area < 0 else "zero area"),
        "perimeter": perimeter,
        "second_order": {"mean": area + bias, "bias": bias, "variance": var2,
                         "std": float(np.sqrt(max(var2, 0.0)))},
    }
    sigma = covariance.isotropic_sigma
    if sigma is not None:
        chords = np.linalg.norm(P[nxt] - P[prv], axis=1)
        extras["approximations"] = {
            "chords_25_11": 0.5 * sigma * float(np.sqrt(np.sum(chords**2))),
            "perimeter_25_14": perimeter * sigma / np.sqrt(n),
            "description": "σ_A for i.i.d. σ: (25.11) ½σ√(Σ dᵢ²), dᵢ = |pᵢ₋₁pᵢ₊₁| (equal "
                           "to the first-order value); (25.14) Cσ/√n for dense, equally "
                           "spaced vertices (C the perimeter)"}
    return Propagation(area, np.array([[var]]), g[None, :], POLYGON, extras)


def _check_closed(faces: np.ndarray, path: Path) -> None:
    """Every directed edge (i, j) of a face must be matched by exactly one (j, i) of another
    face: a closed, consistently oriented (edge-manifold) surface."""
    edges: dict[tuple[int, int], int] = {}
    for f, (a, b, c) in enumerate(faces.tolist()):
        for e in ((a, b), (b, c), (c, a)):
            if e in edges:
                raise DegenerateConfiguration(
                    f"faces {edges[e]} and {f} both run along the edge {e} in the same "
                    "direction: orient all faces consistently (counter-clockwise seen from "
                    "outside), and no edge may belong to more than two faces",
                    path=(*path, f))
            edges[e] = f
    for (a, b), f in edges.items():
        if (b, a) not in edges:
            raise DegenerateConfiguration(f"the surface is not closed: the edge ({a}, {b}) "
                                          f"of face {f} has no neighbouring face running "
                                          f"({b}, {a})", path=(*path, f))


def polyhedron_volume(vertices: Any, faces: Any, covariance: PointCovariance,
                      path: Path = ("vertices",), faces_path: Path = ("faces",)) -> Propagation:
    """Signed volume of a closed triangulated surface with σ_V from the exact gradient."""
    P = finite_array(vertices, path, "vertices", (None, 3))
    n = len(P)
    try:
        F = np.asarray(faces)
    except (TypeError, ValueError):
        raise InvalidInput("faces must be triples of vertex indices", path=faces_path) from None
    if F.ndim != 2 or F.shape[1] != 3 or F.shape[0] < 4 or F.dtype.kind not in "iu":
        raise InvalidInput("faces must be a list of at least 4 triples of vertex indices "
                           "(integers)", path=faces_path)
    bad = np.flatnonzero((F < 0).any(axis=1) | (n <= F).any(axis=1))
    if bad.size:
        raise InvalidInput(f"face {int(bad[0])} names a vertex outside 0…{n - 1}",
                           path=(*faces_path, int(bad[0])))
    repeated = np.flatnonzero((F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2]))
    if repeated.size:
        raise DegenerateConfiguration(f"face {int(repeated[0])} repeats a vertex",
                                      path=(*faces_path, int(repeated[0])))
    _check_closed(F, faces_path)
    a, b, c = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    volume = float(np.sum(np.einsum("ij,ij->i", a, np.cross(b, c)))) / 6.0
    G = np.zeros((n, 3))
    np.add.at(G, F[:, 0], np.cross(b, c) / 6.0)
    np.add.at(G, F[:, 1], np.cross(c, a) / 6.0)
    np.add.at(G, F[:, 2], np.cross(a, b) / 6.0)
    g = G.ravel()
    var = covariance.quadratic(g)
    used = np.unique(F)
    surface = 0.5 * float(np.sum(np.linalg.norm(np.cross(b - a, c - a), axis=1)))
    extras: dict[str, Any] = {
        "volume": abs(volume),
        "orientation": "outward" if volume > 0 else ("inward" if volume < 0 else "zero volume"),
        "surface_area": surface, "closed": True, "vertices_used": int(used.size)}
    sigma = covariance.isotropic_sigma
    if sigma is not None:
        extras["approximations"] = {
            "surface_25_21": surface * sigma / np.sqrt(used.size),
            "description": "(25.21) σ_V ≈ Sσ/√n for n vertices evenly spread over the surface "
                           "area S; a lower bound (Cauchy–Schwarz) when element sizes vary"}
    return Propagation(volume, np.array([[var]]), g[None, :], VOLUME, extras)

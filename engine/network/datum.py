"""Datum (gauge) of a free network, seed ch. 15 (corrected as in the seed notes).

Candidate gauge freedoms are affine vector fields X ↦ t + M (X − c) on the free points
(translations: M = 0; rotations: M skew; scale: M = I), c the centroid of the datum points.
Their parameter columns H get the matching change of the orientation unknowns by projection
(o components = −(A_oᵀA_o)⁻¹A_oᵀ A_p H_p: a rotation about z turns every orientation with it).
The combinations with ‖Ã h‖ ≤ tol ‖Ã‖ ‖h‖ (whitened Jacobian) are the datum defect.

The estimate is computed in a gauge-fixed reduced problem (k parameters held, chosen by pivoted
QR on the datum points' rows of the gauge basis G), then moved to the minimum-norm datum:
coordinates by the exact (finite) transformation of the defect's group that brings the datum
points closest to their approximate coordinates (so that distances, angles and residuals stay
exactly those of the reduced solution), covariance blocks by the S-transformation (15.6), (15.9)
S = I − G (GᵀWG)⁻¹ GᵀW, W = 1 on the datum points' coordinates, with low-rank corrections
(``engine.gauge.GaugeCovariance``: Σ₀ W G by k solves) — no dense U×U."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy import linalg

from ..errors import InvalidInput
from .observations import NetworkModel

NULL_RTOL = 1e-8


@dataclass
class Candidate:
    name: str
    t: np.ndarray
    M: np.ndarray


def candidates(dim: int, radius: float) -> list[Candidate]:
    """Translations, rotations (2D: one, about the vertical; 3D: about z, x, y) and scale; the
    rotation/scale fields scaled by 1/radius for conditioning. Rotation sense: positive turns
    azimuths clockwise (δx = Δy, δy = −Δx), so orientations change by +1 per unit."""
    e = np.eye(dim)
    if dim == 1:
        return [Candidate("height", e[0], np.zeros((1, 1)))]
    out = [Candidate(f"translation {a}", e[k], np.zeros((dim, dim)))
           for k, a in enumerate("xyz"[:dim])]
    Rz = np.zeros((dim, dim))
    Rz[0, 1], Rz[1, 0] = 1.0, -1.0
    out.append(Candidate("rotation" if dim == 2 else "rotation about z", np.zeros(dim),
                         Rz / radius))
    if dim == 3:
        Rx = np.zeros((3, 3))
        Rx[1, 2], Rx[2, 1] = 1.0, -1.0
        Ry = np.zeros((3, 3))
        Ry[2, 0], Ry[0, 2] = 1.0, -1.0
        out.append(Candidate("rotation about x", np.zeros(3), Rx / radius))
        out.append(Candidate("rotation about y", np.zeros(3), Ry / radius))
    out.append(Candidate("scale", np.zeros(dim), np.eye(dim) / radius))
    return out


# pivot preference when naming combinations: rotations and scale before translations
def _preference(cands: list[Candidate]) -> list[int]:
    return sorted(range(len(cands)), key=lambda i: cands[i].name.startswith("translation"))


def field_columns(model: NetworkModel, fields: list[Candidate], X: np.ndarray,
                  center: np.ndarray, Jw: sp.csr_matrix) -> np.ndarray:
    """Parameter columns (U×k) of the fields at coordinates X (relative to the model's origin)
    with the orientation components by projection on the whitened Jacobian Jw (all U
    columns)."""
    U = model.n_params
    H = np.zeros((U, len(fields)))
    pts = np.flatnonzero(~model.fixed)
    for k, fl in enumerate(fields):
        vals = fl.t + (X[pts] - center) @ fl.M.T          # n×dim
        H[model.pcol[pts].ravel(), k] = vals.ravel()
    npp = model.n_point_params
    if npp < U:
        Ao = Jw[:, npp:]
        B = Jw[:, :npp] @ H[:npp]
        d = np.asarray(Ao.multiply(Ao).sum(axis=0)).ravel()
        H[npp:] = -(Ao.T @ B) / np.where(d > 0, d, 1.0)[:, None]
    return H


def spectral_norm(Jw: sp.csr_matrix, iterations: int = 8) -> float:
    """‖Ã‖₂: exact for small designs, else by power iteration on ÃᵀÃ (a few percent are
    enough for a tolerance)."""
    if Jw.shape[1] <= 50:
        return float(np.linalg.norm(Jw.toarray(), 2))
    v = np.random.default_rng(1).standard_normal(Jw.shape[1])
    s = 0.0
    for _ in range(iterations):
        w = Jw.T @ (Jw @ v)
        nw = np.linalg.norm(w)
        if nw == 0:
            return 0.0
        s = np.sqrt(nw / np.linalg.norm(v))
        v = w / nw
    return float(s)


@dataclass
class Defect:
    """The datum defect: ``fields`` (k combined affine fields), their names, ``columns``
    G (U×k, at the approximate coordinates), the center of the fields."""

    fields: list[Candidate]
    names: list[str]
    columns: np.ndarray
    center: np.ndarray

    @property
    def k(self) -> int:
        return len(self.fields)


def detect(model: NetworkModel, Jw: sp.csr_matrix, X: np.ndarray, center: np.ndarray,
           radius: float) -> Defect:
    """Which combinations of the candidate freedoms lie in the null space of Ã."""
    cands = candidates(model.dim, radius)
    H = field_columns(model, cands, X, center, Jw)
    norms = np.linalg.norm(H, axis=0)
    live = norms > 0
    cands = [c for c, ok in zip(cands, live, strict=True) if ok]
    H = H[:, live] / norms[live]
    if not cands:
        return Defect([], [], np.zeros((model.n_params, 0)), center)
    B = np.asarray(Jw @ H)
    R = linalg.qr(B, mode="r")[0][: B.shape[1]] if B.shape[0] >= B.shape[1] else B
    _, s, Vt = np.linalg.svd(R)
    s_full = np.zeros(len(cands))
    s_full[: s.size] = s
    null = s_full <= NULL_RTOL * max(spectral_norm(Jw), 1e-300)
    if not null.any():
        return Defect([], [], np.zeros((model.n_params, 0)), center)
    V = Vt[null].T                                          # kc × k (Vt is kc × kc)
    # reduced form with pivots chosen in the order of preference
    piv: list[int] = []
    for i in _preference(cands):
        trial = [*piv, i]
        if np.linalg.matrix_rank(V[trial], tol=1e-6) == len(trial):
            piv = trial
        if len(piv) == V.shape[1]:
            break
    piv.sort()
    C = V @ np.linalg.inv(V[piv])                           # C[piv] = I
    C[np.abs(C) < 1e-12] = 0.0
    fields, names = [], []
    for j, p in enumerate(piv):
        coef = C[:, j] / norms[live]
        t = sum(c * f.t for c, f in zip(coef, cands, strict=True))
        M = sum(c * f.M for c, f in zip(coef, cands, strict=True))
        s = 1.0 / np.max(np.abs(np.concatenate([t, M.ravel() * radius])))
        fields.append(Candidate(cands[p].name, t * s, M * s))
        names.append(cands[p].name)
    return Defect(fields, names, field_columns(model, fields, X, center, Jw), center)


def datum_weights(model: NetworkModel, datum_points: np.ndarray) -> np.ndarray:
    """w (U): 1 on the free coordinates of the datum points, 0 elsewhere."""
    w = np.zeros(model.n_params)
    cols = model.pcol[datum_points].ravel()
    w[cols[cols >= 0]] = 1.0
    return w


def hold(defect: Defect, w: np.ndarray, degree: np.ndarray) -> np.ndarray:
    """k parameters to hold: pivoted QR on the datum points' rows of G, each row weighted by
    the number of observations of its parameter (``degree``), so that well-connected points
    carry the gauge (a weakly determined point held would smear a further, non-datum defect
    over the whole network in the RankDeficient report). InvalidInput if the datum points
    cannot fix the defect."""
    rows = np.flatnonzero(w > 0)
    if rows.size < defect.k:
        raise InvalidInput(f"the datum points have {rows.size} free coordinates; the datum "
                           f"defect is {defect.k} ({', '.join(defect.names)})",
                           path=("datum", "points"))
    G = defect.columns[rows]
    d = np.abs(np.diag(linalg.qr(G.T, mode="economic", pivoting=True)[1]))
    if d[-1] <= 1e-8 * d[0]:
        raise InvalidInput("the datum points do not fix the datum freedoms "
                           f"({', '.join(defect.names)}): add datum points (e.g. not all on "
                           "one line, at least two for a rotation or scale)",
                           path=("datum", "points"))
    Gw = G * (degree[rows] / max(degree[rows].max(), 1))[:, None]
    held = rows[linalg.qr(Gw.T, mode="economic", pivoting=True)[2][: defect.k]]
    if np.linalg.cond(defect.columns[held]) > 1e8:  # pragma: no cover - extreme weights
        held = rows[linalg.qr(G.T, mode="economic", pivoting=True)[2][: defect.k]]
    return held


def _flow(field: Candidate, center: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The finite transformation X ↦ E X + e of the affine field's flow at time 1."""
    d = field.t.size
    A = np.zeros((d + 1, d + 1))
    A[:d, :d] = field.M
    A[:d, d] = field.t - field.M @ center
    E = _expm(A)
    return E[:d, :d], E[:d, d]


def _expm(A: np.ndarray) -> np.ndarray:
    """exp(A) of a small matrix by scaling and squaring of the Taylor series (the alignment's
    matrices have norms ≪ 1; 18 terms after scaling to ‖A‖ ≤ 1/2 give full precision)."""
    norm = np.abs(A).sum(axis=0).max()
    s = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    B = A / 2.0 ** s
    E = np.eye(A.shape[0])
    term = np.eye(A.shape[0])
    for n in range(1, 19):
        term = term @ B / n
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def _omega(field: Candidate) -> float:
    """Rate of turn of azimuths (orientation change) of a field."""
    if field.M.shape[0] < 2:
        return 0.0
    return 0.5 * (field.M[0, 1] - field.M[1, 0])


def align(model: NetworkModel, x: np.ndarray, defect: Defect, datum_points: np.ndarray,
          max_iterations: int = 50) -> np.ndarray:
    """Move the estimate along the defect's group (exact finite transformations) until the
    datum points are closest to their approximate coordinates (the minimum-norm condition).
    Gauge-invariant functions of x are unchanged (to rounding)."""
    x = x.copy()
    X, o = model.split(x)
    free_pts = np.flatnonzero(~model.fixed)
    dp = np.array([p for p in datum_points if not model.fixed[p]], dtype=np.int64)
    X0 = model.X0
    c = defect.center
    scale = max(np.abs(X0).max(), 1.0)
    for _ in range(max_iterations):
        Xd = X[dp]
        F = np.stack([(fl.t + (Xd - c) @ fl.M.T).ravel() for fl in defect.fields], axis=1)
        r = (X0[dp] - Xd).ravel()
        delta = np.linalg.lstsq(F, r, rcond=None)[0]
        comb = Candidate("", sum(dl * fl.t for dl, fl in zip(delta, defect.fields, strict=True)),
                         sum(dl * fl.M for dl, fl in zip(delta, defect.fields, strict=True)))
        E, e = _flow(comb, c)
        X[free_pts] = X[free_pts] @ E.T + e
        o = o + _omega(comb)
        if np.max(np.abs(F @ delta)) <= 1e-15 * scale:
            break
    free = model.pcol >= 0
    x[model.pcol[free]] = X[free]
    x[model.n_point_params:] = o
    return x

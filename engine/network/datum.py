"""Datum (gauge) of a free network (Förstner's lecture notes, ch. 15, (15.4)–(15.11)).

Candidate gauge freedoms are affine vector fields X ↦ t + M (X − c) on the free points
(translations: M = 0; rotations: M skew; scale: M = I), c the centroid of the datum points.
Their parameter columns H get the matching change of the orientation unknowns by projection
(o components = −(A_oᵀA_o)⁻¹A_oᵀ A_p H_p: a rotation about z turns every orientation with it).
The defect is decided from the numbers (``detect``). Only combinations that leave the fixed
points in place can be datum freedoms (``_vanishing``; fields that are combinations of others
on the free points — seven fields on two 3D points — are the zero vector, not a freedom). In
the column-scaled whitened Jacobian (unit columns, so the tolerance is relative to the
columns involved, not to ‖Ã‖, which heavily weighted orientation columns dominate) the
combinations with singular value ≤ ``NULL_RTOL`` are the numerical defect, and each is
verified (``verify``): its field must change no observation by more than ``STRUCTURAL_RTOL``
of its σ and move no fixed point (else: an ill-conditioned datum, a 422 with the condition
number, never a minimum-norm datum).

The estimate is computed in a gauge-fixed reduced problem (k parameters held, chosen by pivoted
QR on the datum points' rows of the gauge basis G), then moved to the minimum-norm datum:
coordinates by the exact (finite) transformation of the defect's group that brings the datum
points closest to their approximate coordinates (so that distances, angles and residuals stay
exactly those of the reduced solution), covariance blocks by the S-transformation
S = I − G (GᵀWG)⁻¹ GᵀW (ch. 15, (15.6), (15.9)), W = 1 on the datum points' coordinates, with
low-rank corrections (``engine.gauge.GaugeCovariance``: Σ₀ W G by k solves) — no dense U×U.
The orientations are re-fitted after the move (``_orientations``); fields that turn about a
free point held by a coordinate observation are refitted where they act (``refit``), and
freedoms of the linearisation only (``exact`` fails) are followed by alternating fit and move
(``engine.network.adjust``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy import linalg
from scipy.sparse.linalg import spsolve

from ..errors import DegenerateConfiguration, InvalidInput
from .observations import NetworkModel

NULL_RTOL = 1e-6        # singular values of the column-scaled design along the fields
FIELD_RTOL = 1e-8       # a field that is a combination of others on the free points (to this)
FIXED_RTOL = 1e-5       # a field moving the fixed points by less than this (relative) is tested
STRUCTURAL_RTOL = 1e-10  # a freedom changes no observation by more than this (in σ)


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
    columns): least squares on the orientation columns (diagonal unless correlated entries
    couple directions of several sets)."""
    U = model.n_params
    H = np.zeros((U, len(fields)))
    free = model.pcol >= 0
    for k, fl in enumerate(fields):
        vals = fl.t + (X - center) @ fl.M.T                # P×dim
        H[model.pcol[free], k] = vals[free]
    npp = model.n_point_params
    if npp < U:
        Ao = Jw[:, npp:]
        B = Jw[:, :npp] @ H[:npp]
        No = (Ao.T @ Ao).tocsc()
        d = No.diagonal()
        if No.count_nonzero() > np.count_nonzero(d):    # correlated directions: the exact
            H[npp:] = -np.asarray(spsolve(No, Ao.T @ B)).reshape(U - npp, -1)  # projection
        else:                                           # one set per row: orthogonal columns
            H[npp:] = -(Ao.T @ B) / np.where(d > 0, d, 1.0)[:, None]
    return H


def spectral_norm(Jw: sp.csr_matrix, iterations: int = 8) -> float:
    """‖Ã‖₂: exact for small designs, else by power iteration on ÃᵀÃ (a few percent are
    enough for a condition number)."""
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
    G (U×k, at the approximate coordinates), the center of the fields; ``singular_values``:
    ‖Â ĝ‖/‖ĝ‖ of the defect's directions in the column-scaled design (round-off)."""

    fields: list[Candidate]
    names: list[str]
    columns: np.ndarray
    center: np.ndarray
    singular_values: np.ndarray | None = None
    pivots: list[int] | None = None
    radius: float = 1.0

    @property
    def k(self) -> int:
        return len(self.fields)


def _no_defect(model: NetworkModel, center: np.ndarray) -> Defect:
    return Defect([], [], np.zeros((model.n_params, 0)), center, np.zeros(0))


def _values(fields: list[Candidate], Xp: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Displacements (n·dim × k) of the fields at the points Xp."""
    if not fields:
        return np.zeros((Xp.size, 0))
    return np.stack([(fl.t + (Xp - center) @ fl.M.T).ravel() for fl in fields], axis=1)


def _vanishing(free_vals: np.ndarray, fixed_vals: np.ndarray) -> np.ndarray:
    """Coefficient combinations (kc × m) of the candidate fields that move the free points
    (‖free_vals c‖ = 1 each, orthogonal there) and leave the fixed points in place (‖fixed_vals
    c‖ ≤ ``FIXED_RTOL``, choosing freely among fields that vanish on the free points). With
    few free points some fields vanish on them or repeat others (seven fields on the six
    coordinates of two 3D points): such a combination is the zero vector of the parameters,
    not a freedom."""
    kc = free_vals.shape[1]                 # thin SVDs: only the kc×kc right factor is needed
    _, sf, Vt = np.linalg.svd(free_vals, full_matrices=free_vals.shape[0] < kc)
    r = int(np.sum(sf > FIELD_RTOL * sf[0])) if sf.size and sf[0] > 0 else 0
    Y = Vt[:r].T / sf[:r]                                   # ‖free_vals Y e_i‖ = 1
    Z = Vt[r:].T                                            # fields zero on the free points
    if fixed_vals.shape[0] == 0 or r == 0:
        return Y
    T = fixed_vals @ Y
    FZ = fixed_vals @ Z
    alpha = -np.linalg.lstsq(FZ, T, rcond=None)[0] if Z.shape[1] else np.zeros((0, r))
    T = T + FZ @ alpha
    _, st, Wt = np.linalg.svd(T, full_matrices=T.shape[0] < r)
    st_all = np.zeros(r)
    st_all[: st.size] = st
    keep = Wt[st_all <= FIXED_RTOL].T                       # r × m
    return (Y + Z @ alpha) @ keep


def detect(model: NetworkModel, Jw: sp.csr_matrix, X: np.ndarray, center: np.ndarray,
           radius: float) -> Defect:
    """Which combinations of the candidate freedoms lie in the null space of Ã.

    Only fields that leave the fixed points in place can be datum freedoms (a rotation about
    the axis through two fixed 3D points, about one fixed 2D point; ``_vanishing``); a field
    that moves the free points alone (one point's height) is a defect of the configuration
    that the solver names (RankDeficient), not a datum. In the column-scaled design Â = Ã S⁻¹
    (S the column norms: every column has norm 1, so the tolerance is relative to the scale
    of the columns involved, not to ‖Ã‖, which heavily weighted orientation columns dominate)
    those fields are ĥ = S h, orthonormalised (Q R = Ĥ), and the singular values of Â Q,
    ‖Â ĥ‖/‖ĥ‖ over their span, ≤ ``NULL_RTOL`` are the numerical defect. Each reported freedom
    is then verified (``verify``): its field must leave every observation unchanged to first
    order and the fixed points in place. A numerical null direction that fails is an
    ill-conditioned datum (DegenerateConfiguration with the condition number), never a
    minimum-norm constraint that would change the estimate."""
    found = _null_space(model, Jw, X, center, radius)
    if found is None:
        return _no_defect(model, center)
    cands, V, s_null, S = found
    piv: list[int] = []                     # reduced form, pivots in the order of preference
    for i in _preference(cands):
        trial = [*piv, i]
        if np.linalg.matrix_rank(V[trial], tol=1e-6 * np.abs(V).max()) == len(trial):
            piv = trial
        if len(piv) == V.shape[1]:
            break
    piv.sort()
    fields = _reduced_fields(cands, V, piv, radius)
    defect = Defect(fields, [f.name for f in fields],
                    field_columns(model, fields, X, center, Jw), center, s_null, piv, radius)
    verify(model, Jw, defect, S, s_null, X)
    return defect


def _null_space(model: NetworkModel, Jw: sp.csr_matrix, X: np.ndarray, center: np.ndarray,
                radius: float, k: int | None = None):
    """(candidates, coefficients V (kc × k) of the null combinations, their singular values,
    column norms S), or None: the null space of Â on the fields that leave the fixed points
    in place, by ``NULL_RTOL`` or (``k`` given) the k smallest."""
    cands = candidates(model.dim, radius)
    free = (model.pcol >= 0).ravel()          # per coordinate: partially fixed points
    if not free.any():
        return None
    vals = _values(cands, X, center)
    E = _vanishing(vals[free], vals[~free])
    if E.shape[1] == 0:
        return None
    H = field_columns(model, cands, X, center, Jw) @ E
    S = np.sqrt(np.asarray(Jw.multiply(Jw).sum(axis=0)).ravel())
    S = np.where(S > 0, S, 1.0)
    _, Rh = np.linalg.qr(H * S[:, None])
    dr = np.abs(np.diag(Rh))
    if dr.min() <= FIELD_RTOL * dr.max():  # pragma: no cover - excluded by _vanishing
        raise InvalidInput("the candidate datum fields are degenerate", path=("points",))
    B = np.asarray(Jw @ H) @ np.linalg.inv(Rh)              # Â Q (N×m)
    R = linalg.qr(B, mode="r")[0][: B.shape[1]] if B.shape[0] >= B.shape[1] else B
    _, s, Vt = np.linalg.svd(R)
    s_full = np.zeros(H.shape[1])
    s_full[: s.size] = s
    if k is None:
        null = s_full <= NULL_RTOL
    else:
        null = np.zeros(s_full.size, dtype=bool)
        null[s_full.size - k:] = True
    if not null.any():
        return None
    return cands, E @ np.linalg.solve(Rh, Vt[null].T), s_full[null], S


def _reduced_fields(cands: list[Candidate], V: np.ndarray, piv: list[int], radius: float
                    ) -> list[Candidate]:
    """The null combinations V in reduced form (coefficient 1 at its own pivot, 0 at the
    others), each scaled to largest component 1, named after its pivot."""
    C = V @ np.linalg.inv(V[piv])                           # C[piv] = I
    C[np.abs(C) < 1e-12 * np.abs(C).max()] = 0.0
    fields = []
    for j, p in enumerate(piv):
        coef = C[:, j]
        t = sum(c * f.t for c, f in zip(coef, cands, strict=True))
        M = sum(c * f.M for c, f in zip(coef, cands, strict=True))
        sc = 1.0 / np.max(np.abs(np.concatenate([t, M.ravel() * radius])))
        fields.append(Candidate(cands[p].name, t * sc, M * sc))
    return fields


def refit(model: NetworkModel, defect: Defect, Jw: sp.csr_matrix, X: np.ndarray) -> Defect:
    """The defect's freedoms at other coordinates X (Jacobian Jw there), same pivots: a
    rotation about a point that a coordinate observation holds turns about that point's
    estimate, not its approximate position, so the fields are taken where they act."""
    found = _null_space(model, Jw, X, defect.center, defect.radius, k=defect.k)
    if found is None:  # pragma: no cover - k > 0
        return defect
    cands, V, s_null, _ = found
    fields = _reduced_fields(cands, V, defect.pivots, defect.radius)
    return Defect(fields, defect.names, field_columns(model, fields, X, defect.center, Jw),
                  defect.center, s_null, defect.pivots, defect.radius)


def verify(model: NetworkModel, Jw: sp.csr_matrix, defect: Defect, S: np.ndarray,
           singular: np.ndarray, X: np.ndarray) -> None:
    """Every reported freedom must be a freedom. Its field g, scaled so that the parameter it
    moves most moves by one unit of 1/S_j (the change that alone would move the observations
    by one standard deviation), must change every observation by at most ``STRUCTURAL_RTOL``
    of its standard deviation to first order (|(Ã g)_i|, Ã whitened), and it must move no
    fixed point by more than ``STRUCTURAL_RTOL`` of its largest move of a free point. Else the
    defect was found numerically, not structurally: DegenerateConfiguration (an
    ill-conditioned datum) with the condition number ‖Â‖₂/s of the column-scaled design."""
    bad = []
    for j, name in enumerate(defect.names):
        g = defect.columns[:, j]
        size = float(np.max(np.abs(g * S)))
        change = float(np.max(np.abs(Jw @ g))) / size if size > 0 else np.inf
        vals = _values([defect.fields[j]], X, defect.center)[:, 0]
        free = (model.pcol >= 0).ravel()
        moved = float(np.max(np.abs(vals[free])))
        held = float(np.max(np.abs(vals[~free]), initial=0.0))
        held = held / moved if moved > 0 else np.inf
        if change > STRUCTURAL_RTOL or held > STRUCTURAL_RTOL:
            bad.append((name, change, held))
    if not bad:
        return
    Js = Jw @ sp.diags(1.0 / S)
    cond = spectral_norm(Js.tocsr()) / max(float(np.min(singular)), 1e-300)
    listed = "; ".join(
        f"the {n} (along it the observations change by at most {c:.2g} σ per σ of the most "
        "moved coordinate"
        + (f", and it moves the fixed points by {h:.2g} of the free points' move"
           if h > STRUCTURAL_RTOL else "") + ")" for n, c, h in bad)
    raise DegenerateConfiguration(
        f"ill-conditioned datum: the observations barely determine {listed}; condition "
        f"number {cond:.3g} of the column-scaled design. It is not a datum defect, so no "
        "minimum-norm datum is chosen: improve the geometry (e.g. control points not nearly "
        "on one vertical or one line) or add observations that determine it",
        path=("points",), condition_number=cond,
        freedoms=[n for n, _, _ in bad])


def datum_weights(model: NetworkModel, datum: np.ndarray) -> np.ndarray:
    """w (U): 1 on the free coordinates of the datum (``datum``: P×d bools, the datum
    coordinates), 0 elsewhere."""
    w = np.zeros(model.n_params)
    cols = model.pcol[datum]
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


def align(model: NetworkModel, x: np.ndarray, defect: Defect, datum: np.ndarray,
          max_iterations: int = 50,
          jacobian: Callable[[np.ndarray], sp.csr_matrix] | None = None) -> np.ndarray:
    """Move the estimate along the defect's group (exact finite transformations) until the
    datum coordinates (``datum``: P×d bools) are closest to their approximate values (the
    minimum-norm condition). Gauge-invariant functions of x are unchanged (to rounding); fixed
    coordinates stay (the defect's fields leave them in place). With ``jacobian`` (whitened
    Ã at x) the fields are refitted at every step (``refit``): needed when a freedom turns
    about a free point held by a coordinate observation."""
    x = x.copy()
    X, o = model.split(x)
    free = model.pcol >= 0
    sel = datum & free
    X0 = model.X0
    c = defect.center
    scale = max(np.abs(X0).max(), 1.0)
    for _ in range(max_iterations):
        if jacobian is not None:
            free = model.pcol >= 0
            x[model.pcol[free]] = X[free]
            x[model.n_point_params:] = o
            defect = refit(model, defect, jacobian(x), X)
        F = np.stack([(fl.t + (X - c) @ fl.M.T)[sel] for fl in defect.fields], axis=1)
        r = (X0 - X)[sel]
        delta = np.linalg.lstsq(F, r, rcond=None)[0]
        comb = Candidate("", sum(dl * fl.t for dl, fl in zip(delta, defect.fields, strict=True)),
                         sum(dl * fl.M for dl, fl in zip(delta, defect.fields, strict=True)))
        E, e = _flow(comb, c)
        X = np.where(free, X @ E.T + e, X)
        o = o + _omega(comb)
        if np.max(np.abs(F @ delta)) <= 1e-15 * scale:
            break
    free = model.pcol >= 0
    x[model.pcol[free]] = X[free]
    x[model.n_point_params:] = _orientations(model, X, o)
    return x


def exact(model: NetworkModel, Linv: sp.csr_matrix, observed: np.ndarray, x: np.ndarray,
          defect: Defect, turn: float = 1e-3, rtol: float = 1e-6) -> bool:
    """Whether the defect's fields are exact symmetries of the observations (their finite
    flows, by a turn of 1e-3, change no whitened residual by more than 1e-6 after the
    orientations are re-fitted) or freedoms of the linearisation only — in 3D a rotation
    about the horizontal line of a distance keeps it to first order, not to second — whose
    minimum-norm move leaves the solutions and must be corrected (``adjust_network``)."""
    X, o = model.split(x)
    free = model.pcol >= 0
    f0, _ = model.evaluate(x, jacobian=False)
    r0 = Linv @ model.residual(f0, observed)
    tau = turn * defect.radius               # a turn of ``turn``, a shift of turn × radius
    for fl in defect.fields:
        E, e = _flow(Candidate("", fl.t * tau, fl.M * tau), defect.center)
        Xm = np.where(free, X @ E.T + e, X)
        xm = x.copy()
        xm[model.pcol[free]] = Xm[free]
        xm[model.n_point_params:] = _orientations(model, Xm, o + _omega(fl) * tau)
        f1, _ = model.evaluate(xm, jacobian=False)
        r1 = Linv @ model.residual(f1, observed)
        if not np.max(np.abs(r1 - r0), initial=0.0) <= rtol:
            return False
    return True


def _orientations(model: NetworkModel, X: np.ndarray, o: np.ndarray) -> np.ndarray:
    """The orientation unknowns that fit the directions best at coordinates X: per set the
    weighted mean of azimuth − direction (exact: the directions are linear in o). A rotation
    about a tilted axis (two fixed 3D points) turns the azimuths of a set by different
    amounts, so the orientations do not simply follow its rate of turn."""
    o = o.copy()
    n_sets = o.size
    if n_sets == 0:
        return o
    if any(model.obs_kind[int(g)] == "direction" for ids, _ in model.correlated for g in ids):
        return _orientations_correlated(model, X, o)
    num = np.zeros(n_sets)
    den = np.zeros(n_sets)
    for b in model.blocks:
        if b.kind == "direction":
            D = X[b.pts["to"]] - X[b.pts["station"]]
            r = np.arctan2(D[:, 0], D[:, 1]) - o[b.sets] - b.value[:, 0]
            r = np.pi - np.mod(np.pi - r, 2.0 * np.pi)
            w = 1.0 / b.cov[:, 0, 0]
            num += np.bincount(b.sets, r * w, n_sets)
            den += np.bincount(b.sets, w, n_sets)
    return o + num / np.where(den > 0, den, 1.0)


def _orientations_correlated(model: NetworkModel, X: np.ndarray, o: np.ndarray) -> np.ndarray:
    """``_orientations`` when directions are correlated (``correlated`` entries): the
    generalised least-squares fit of the orientations alone, (DᵀWD) δ = DᵀW r with D the
    rows' set indicator, W = Σ⁻¹ per group and r the residuals at (X, o)."""
    x = np.zeros(model.n_params)
    free = model.pcol >= 0
    x[model.pcol[free]] = X[free]
    x[model.n_point_params:] = o
    f, _ = model.evaluate(x, jacobian=False)
    r = model.residual(f, model.observed())
    n_sets = o.size
    set_of_row = np.full(model.n_rows, -1, dtype=np.int64)
    var = np.zeros(model.n_rows)
    for b in model.blocks:
        if b.kind == "direction":
            set_of_row[b.row] = b.sets
            var[b.row] = b.cov[:, 0, 0]
    inside = np.zeros(model.n_rows, dtype=bool)
    rows_a, cols_a, vals_a = [], [], []
    rhs = np.zeros(n_sets)
    for ids, C in model.correlated:
        rows = model.obs_rows[ids]
        inside[rows] = True
        sel = set_of_row[rows] >= 0
        if not sel.any():
            continue
        W = np.linalg.inv(C)
        Dg = np.zeros((rows.size, n_sets))
        Dg[np.flatnonzero(sel), set_of_row[rows[sel]]] = 1.0
        used = np.unique(set_of_row[rows[sel]])
        Ng = Dg[:, used].T @ W @ Dg[:, used]
        rows_a.append(np.repeat(used, used.size))
        cols_a.append(np.tile(used, used.size))
        vals_a.append(Ng.ravel())
        rhs[used] += Dg[:, used].T @ (W @ r[rows])
    alone = (set_of_row >= 0) & ~inside
    w = np.zeros(model.n_rows)
    w[alone] = 1.0 / var[alone]
    rows_a.append(set_of_row[alone])
    cols_a.append(set_of_row[alone])
    vals_a.append(w[alone])
    rhs += np.bincount(set_of_row[alone], w[alone] * r[alone], n_sets)
    A = sp.csc_matrix((np.concatenate(vals_a), (np.concatenate(rows_a),
                                                np.concatenate(cols_a))), shape=(n_sets,) * 2)
    return o + np.atleast_1d(spsolve(A, rhs))

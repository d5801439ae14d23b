"""Normal equations done soundly: the whitened design L⁻¹A is column-scaled and QR-factorised
(never AᵀWA formed), its triangular factor's singular values give the rank, and the
right singular vectors of the small ones name the undeterminable parameter combinations."""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from scipy import linalg
from scipy.linalg import blas, lapack

from .errors import NotEnoughObservations, RankDeficient

RANK_RTOL = 1e-11
STRUCTURAL_RTOL = 1e-13   # relative singular values below this (or 10·√N·eps if larger) are
# zero to working precision: a defect of the model; between it and RANK_RTOL: a combination
# determined in exact arithmetic but not resolvable in double precision


def rank_defect_kind(relative_singular_values: np.ndarray, n_rows: int) -> str:
    """``structural`` when every small singular value (relative to the largest) is at the
    rounding level of a QR of n_rows rows, ``numerical`` when none is, else ``mixed``."""
    rounding = max(STRUCTURAL_RTOL, 10.0 * np.sqrt(n_rows) * np.finfo(float).eps)
    at_rounding = np.asarray(relative_singular_values) <= rounding
    return "structural" if at_rounding.all() else ("numerical" if not at_rounding.any()
                                                   else "mixed")


def rank_message(combos: list[dict[str, float]], kind: str, condition: float) -> str:
    """The 422 detail of a rank defect: which combinations, and whether they are not
    determined at all (structural) or only not resolvable in double precision (numerical)."""
    listed = "; ".join(format_combination(c) for c in combos)
    n = len(combos)
    s = "s" if n > 1 else ""
    if kind == "structural":
        return (f"the observations do not determine {n} parameter combination{s}: {listed}. "
                "Add observations or constraints (or fix a datum) that determine them")
    if kind == "mixed":
        return (f"the observations do not determine {n} parameter combinations: {listed}. "
                "Some are not determined at all, the others are determined in exact arithmetic "
                f"but not resolvable in double precision (the column-scaled design has "
                f"condition number {condition:.3g}). Add observations, constraints or a datum, "
                "and centre or rescale the parameters")
    return (f"{n} parameter combination{s} cannot be resolved in double precision: {listed}. "
            f"They are determined in exact arithmetic, but the column-scaled design has "
            f"condition number {condition:.3g} (normal equations {condition * condition:.3g}),"
            " so rounding errors swamp them. Centre or rescale the parameters, use a "
            "better-conditioned representation (e.g. an orthogonal basis), or add observations "
            "that separate them")


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _describe_combinations(null: np.ndarray, names: Sequence[str]) -> list[dict[str, float]]:
    """Null-space basis (U×k) brought to reduced row form, each direction scaled to largest
    coefficient ±1 with its first coefficient positive; tiny coefficients dropped."""
    B = null.T
    _, _, piv = linalg.qr(B, pivoting=True, mode="economic")
    lead = piv[: B.shape[0]]
    C = np.linalg.solve(B[:, lead], B)
    out = []
    for row in C:
        row = row / np.max(np.abs(row))
        keep = np.abs(row) > 1e-8
        row = row * np.sign(row[np.argmax(keep)])     # first coefficient positive: stable text
        out.append({names[j]: float(np.round(row[j], 10)) for j in np.flatnonzero(
            np.abs(row) > 1e-8)})
    return out


def format_combination(combo: dict[str, float]) -> str:
    parts = []
    for name, c in combo.items():
        if abs(c - 1) < 1e-9:
            term = name
        elif abs(c + 1) < 1e-9:
            term = f"-{name}"
        else:
            term = f"{c:.6g}*{name}"
        parts.append(term)
    return " + ".join(parts).replace("+ -", "- ")


CHUNK_ROWS = 8192   # rows per block of the tall-skinny QR: a block and its R stay in cache


@lru_cache(maxsize=64)
def _strictly_lower(rows: int, cols: int) -> np.ndarray:
    """Boolean mask of the entries below the diagonal of a rows×cols matrix (np.triu's
    complement, cached per shape)."""
    mask = np.tril(np.ones((rows, cols), dtype=bool), -1)
    mask.flags.writeable = False
    return mask


def _triangular_factor(blocks) -> np.ndarray:
    """R of the stacked row blocks (each a copy the QR may overwrite) by a tall-skinny QR
    (TSQR: Demmel et al. 2012): each block's Householder R, then the R of the stacked Rs.
    Same backward error as one Householder QR of the whole matrix, no Q formed, no
    temporary beyond one block."""
    Rs = []
    for block in blocks:
        qr, _tau, _work, _info = lapack.dgeqrf(block, overwrite_a=1)
        k = min(qr.shape)
        R = qr[:k].copy()
        R[_strictly_lower(*R.shape)] = 0.0
        Rs.append(R)
    if len(Rs) == 1:
        return Rs[0]
    return _triangular_factor([np.vstack(Rs)])


def _reference(x):
    """A weak reference to ``x`` (a strong one for objects that allow none, e.g. lists)."""
    try:
        return weakref.ref(x)
    except TypeError:
        return lambda: x


class LeastSquaresFactor:
    """QR factor of a whitened design Ã (N×U): Ã D⁻¹ = Q R with D the column norms.

    R comes from a blocked tall-skinny QR (``_triangular_factor``); Q = Ã D⁻¹ R⁻¹ is formed
    only when asked for (``Q``, by a triangular solve in place). Given ``rhs`` (the whitened
    observations), Qᵀ rhs comes out of the same Householder sweep (R of [ÃD⁻¹ | rhs]), so
    ``solve(rhs)`` has the accuracy of a Householder QR whatever the conditioning.
    ``overwrite_design``: the caller's whitened design (C-ordered) may become Q (no N×U copy).
    Otherwise a one-block design (N ≤ ``CHUNK_ROWS``) is referenced, not copied, until Q is
    first asked for: the caller must not change it before (as for ``solve`` without ``rhs``).
    Gives the solution, N⁻¹ = (ÃᵀÃ)⁻¹ and the pieces the diagnostics need, in O(N·U²) time
    and O(N·U) memory. Raises ``RankDeficient`` naming the null-space directions."""

    def __init__(self, whitened_design: np.ndarray, names: Sequence[str],
                 parameter_map: np.ndarray | None = None, path: tuple = ("design_matrix",),
                 rhs: np.ndarray | None = None, overwrite_design: bool = False) -> None:
        A = np.asarray(whitened_design, dtype=float)
        n, u = A.shape
        if n < u:   # wide: QR would give a non-square R; U − N directions are free
            raise NotEnoughObservations(f"{A.shape[0]} observations (constraints) cannot "
                                        f"determine {u} parameters", path=path)
        self.names = list(names)
        self.parameter_map = parameter_map  # E: x = E t (None: identity)
        norms = np.sqrt(np.einsum("ij,ij->j", A, A))
        if not norms.all():                                  # a zero column (NaN is not zero)
            zero = norms == 0
            combos = [{self._names_full()[j]: 1.0} for j in np.flatnonzero(zero)] \
                if parameter_map is None else self._combos(np.eye(u)[:, zero])
            raise RankDeficient(self._message(combos), path=path, null_space=combos,
                                defect="structural")
        self.scale = norms
        in_place = overwrite_design and A.flags.c_contiguous and A.flags.writeable
        b = None if rhs is None else np.asarray(rhs, dtype=float).reshape(n)
        step = max(CHUNK_ROWS, 4 * (u + 1))
        if in_place:
            scaled = np.divide(A, norms, out=A)              # becomes Q: no N×U copy
        if n <= step:
            # one block: [ÃD⁻¹ | b̃] scaled straight into the Fortran-ordered array the QR
            # overwrites; the C-ordered ÃD⁻¹ that becomes Q is formed only when Q is asked for
            aug = np.empty((n, u + (b is not None)), order="F")
            if in_place:
                aug[:, :u] = scaled
            else:
                np.divide(A, norms, out=aug[:, :u])
            if b is not None:
                aug[:, u] = b
            qr = lapack.dgeqrf(aug, overwrite_a=1)[0]
            R = qr[:u, :u].copy()                            # C-ordered
            R[_strictly_lower(u, u)] = 0.0
            qtb = None if b is None else qr[:u, u].copy()
        else:
            if not in_place:
                scaled = np.divide(A, norms, order="C")      # the one N×U copy: becomes Q

            def block(i: int) -> np.ndarray:
                """Rows i… of [ÃD⁻¹ | b̃], a Fortran-ordered copy the QR overwrites."""
                rows = scaled[i:i + step]
                if b is None:
                    return np.array(rows, order="F")
                out = np.empty((rows.shape[0], u + 1), order="F")
                out[:, :u] = rows
                out[:, u] = b[i:i + step]
                return out

            Raug = _triangular_factor(block(i) for i in range(0, n, step))
            R = np.ascontiguousarray(Raug[:u, :u])
            qtb = None if b is None else Raug[:u, u].copy()
        self.R = R
        self._rhs, self._qtb = (None, None) if b is None else (_reference(rhs), qtb)
        # (a weak reference: no N-vector kept)
        # F = (R D)⁻¹ : N⁻¹ = F Fᵀ in the (reduced) parameters t
        Rinv, info = lapack.dtrtri(R, lower=0)   # direct LAPACK: no per-call overhead
        # rank: κ₂(R) ≤ U·κ₁(R) (norm equivalence); a κ₁ far from 1/RANK_RTOL needs no SVD
        # here (the singular values are computed when asked for)
        self._s: np.ndarray | None = None
        kappa1 = lapack.dlange("1", R) * lapack.dlange("1", Rinv) if info == 0 else np.inf
        if not u * kappa1 < 1e-3 / RANK_RTOL:
            s = self.singular_values
            small = s <= RANK_RTOL * s[0]
            if small.any():
                _, _, Vt = np.linalg.svd(R)
                combos = self._combos(Vt[small].T / norms[:, None])
                kind = rank_defect_kind(s[small] / s[0], A.shape[0])
                raise RankDeficient(rank_message(combos, kind, self.condition), path=path,
                                    null_space=combos, singular_values=s.tolist(),
                                    defect=kind, condition_number=_finite(self.condition),
                                    normal_condition_number=_finite(self.condition ** 2))
        self._design = A if b is None and not in_place else None   # else Ã = Q R D
        # ÃD⁻¹ (C-ordered, becomes Q), or the design it is formed from on first use of Q
        self._scaled = scaled if in_place or n > step else None
        self._unscaled = A if self._scaled is None else None
        self._Q: np.ndarray | None = None
        if info != 0:  # pragma: no cover - excluded by the rank test above
            raise RankDeficient("the normal equations are singular", path=path)
        self.F = Rinv / norms[:, None]

    @property
    def singular_values(self) -> np.ndarray:
        """Singular values of R (of the column-scaled whitened design), descending."""
        if self._s is None:        # LAPACK's dgesdd directly (numpy's svd: the same values)
            _, s, _, info = lapack.dgesdd(self.R, compute_uv=0)
            self._s = s if info == 0 else np.linalg.svd(self.R, compute_uv=False)
        return self._s

    @property
    def condition(self) -> float:
        """Condition number κ(R) of the column-scaled whitened design."""
        s = self.singular_values
        return float(s[0] / s[-1]) if s[-1] > 0 else np.inf

    @property
    def Q(self) -> np.ndarray:
        """The orthonormal factor Q = Ã D⁻¹ R⁻¹ (N×U), by one in-place triangular solve on the
        scaled copy of the design (its rows: Rᵀ qⱼ = ãⱼ / D)."""
        if self._Q is None:
            scaled = self._scaled if self._scaled is not None else \
                np.divide(self._unscaled, self.scale, order="C")
            Qt = blas.dtrsm(1.0, self.R, scaled.T, side=0, lower=0, trans_a=1, overwrite_b=1)
            self._Q, self._scaled, self._unscaled = Qt.T, None, None
        return self._Q

    @property
    def normal_condition(self) -> float:
        """Condition number of the column-scaled normal equations, κ(D⁻¹ÃᵀÃD⁻¹) = κ(R)²."""
        return self.condition ** 2

    def _names_full(self) -> list[str]:
        return self.names

    def _combos(self, null_t: np.ndarray) -> list[dict[str, float]]:
        null = null_t if self.parameter_map is None else self.parameter_map @ null_t
        return _describe_combinations(null, self.names)

    @staticmethod
    def _message(combos: list[dict[str, float]]) -> str:
        return rank_message(combos, "structural", np.nan)

    # -- solution -------------------------------------------------------------------------------
    def solve(self, whitened_rhs: np.ndarray) -> np.ndarray:
        """argmin ‖Ã t − b̃‖ in the reduced parameters t. For the ``rhs`` given at construction
        from the Householder sweep (t = F Qᵀb̃); otherwise from Qᵀb̃ with one step of
        refinement on the residual (corrected semi-normal equations, Björck 1987)."""
        if self._qtb is not None and whitened_rhs is self._rhs():
            return self.F @ self._qtb
        b = np.asarray(whitened_rhs, dtype=float)
        Q = self.Q
        t = self.F @ (Q.T @ b)
        fitted = self._design @ t if self._design is not None else Q @ (self.R @ (self.scale * t))
        return t + self.F @ (Q.T @ (b - fitted))

    @property
    def EF(self) -> np.ndarray:
        """E F: N⁻¹ in the full parameters is (EF)(EF)ᵀ."""
        return self.F if self.parameter_map is None else self.parameter_map @ self.F

    def covariance(self) -> np.ndarray:
        """Theoretical covariance of the full parameters, Σ_x̂x̂ = E N⁻¹ Eᵀ (σ0² = 1)."""
        EF = self.EF
        C = EF @ EF.T
        return 0.5 * (C + C.T)

    # -- diagnostics protocol -------------------------------------------------------------------
    def projector(self, cov) -> DenseProjector:
        """What ``engine.diagnostics.diagnose_groups`` needs, for observations with covariance
        ``cov`` (an ``engine.covariance.ObservationCovariance``)."""
        return DenseProjector(self, cov)


class DenseProjector:
    """Diagnostic projections of the dense QR factor. With K = W A and Q' = L_Σ⁻ᵀ Q (N×U):
    K N⁻¹ Kᵀ = Q' Q'ᵀ, never formed beyond the blocks asked for.

    The protocol (shared with ``engine.sparse.SparseProjector``): ``hat_diagonal()``,
    ``projection_blocks(index)`` and ``interest_projection(interest)``; ``blocks_by_chunk``:
    ``projection_blocks`` costs O(rows asked for), so the diagnostics ask block by block."""

    blocks_by_chunk = True

    def __init__(self, factor: LeastSquaresFactor, cov) -> None:
        self.factor = factor
        self.cov = cov
        self._Qp: np.ndarray | None = None
        self._h: np.ndarray | None = None

    @property
    def Qp(self) -> np.ndarray:
        """L⁻ᵀ Q (N×U), formed on first use (scalar observations with a diagonal Σ need it
        only for the parameters of interest)."""
        if self._Qp is None:
            self._Qp = self.cov.unwhiten_transpose(self.factor.Q)
        return self._Qp

    def hat_diagonal(self) -> np.ndarray:
        """(A N⁻¹ Aᵀ W)_jj = (L Q)_j · (L⁻ᵀ Q)_j; with Σ block diagonal along the groups its
        per-group sums equal those of ‖Q_j‖² (the whitened hat diagonal), which need no extra
        product."""
        if self._h is None:
            Q = self.factor.Q
            self._h = np.einsum("ij,ij->i", self.cov.color(Q), self.Qp) \
                if self.cov.kind == "dense" else np.einsum("ij,ij->i", Q, Q)
        return self._h

    def projection_blocks(self, index: np.ndarray) -> np.ndarray:
        """P_g = K_g N⁻¹ K_gᵀ (G×d×d) for the observation groups ``index`` (G×d); for scalars
        with a diagonal Σ, P_jj = ‖q_j‖² / σ_j² from the hat diagonal (no N×U product)."""
        if index.shape[1] == 1:
            i = index[:, 0]
            if self.cov.kind == "diagonal":
                return (self.hat_diagonal()[i] / self.cov.sigmas[i] ** 2)[:, None, None]
            Qp = self.Qp
            Qi = Qp if np.array_equal(i, np.arange(Qp.shape[0])) else Qp[i]   # no N×U copy
            return np.einsum("ij,ij->i", Qi, Qi)[:, None, None]
        Qg = self.Qp[index]                                 # G × d × U
        return Qg @ np.swapaxes(Qg, -1, -2)

    def interest_projection(self, interest: Sequence[int]) -> np.ndarray:
        """S (N×k) with P^k_g = S_g S_gᵀ, the part of P_g acting on the parameters of interest
        with the others as nuisance: S = Q' T L_k⁻ᵀ, T = ((E F)[k])ᵀ, L_k = chol(N⁻¹_kk)."""
        T = self.factor.EF[list(interest)].T                 # U_red × k
        Lk = np.linalg.cholesky(T.T @ T)                     # N⁻¹_kk = Tᵀ T
        return self.Qp @ np.linalg.solve(Lk, T.T).T          # Q' T L_k⁻ᵀ

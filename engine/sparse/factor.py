"""Sparse normal equations for large networks: N = ÃᵀÃ of a whitened sparse design (never
densified), column-scaled, ordered by minimum degree and factorised supernodally (SuperLU on
the symmetric pattern; qdldl with AMD as the fallback) as P N_s Pᵀ = (I+L) D (I+L)ᵀ;
selected entries of N⁻¹ by the Takahashi recurrences (Förstner ch. 9 'sparseinv', ch. 17)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import qdldl
import scipy.sparse as sp
from scipy import linalg
from scipy.sparse.linalg import splu

from ..deadline import check_deadline
from ..errors import InvalidInput, NotEnoughObservations, RankDeficient
from ..linalg import (
    LeastSquaresFactor,
    _describe_combinations,
    rank_defect_kind,
    rank_message,
)

PIVOT_RTOL = 1e-10     # pivots of the unit-diagonal scaled N below this: rank deficient
_NULL_SHIFT = 1e-8     # shift of the regularised factor used to find null directions
_NULL_RTOL = 1e-8      # Ritz values below this (scaled N) are null directions
_SOLVE_CHUNK = 256     # right-hand sides per chunk in dense fallbacks
_CONDITION_STEPS = 30   # Lanczos steps on N_s for the condition number estimate
_CONDITION_SOLVES = 15  # ... and on N_s⁻¹ (one solve each)
_MAX_SOLVE_GROUPS = 32  # more groups/blocks outside the pattern: augment the pattern instead


def _extreme_eigenvalue_ratio(Ns: sp.csc_matrix, solver) -> float:
    """λmax/λmin of the scaled normal matrix (see ``SparseNormalFactor.normal_condition``):
    dense eigenvalues up to 200 parameters, else the largest Ritz values of short Lanczos
    runs on N_s and on N_s⁻¹ (one solve with the factor per step) from a fixed start."""
    u = Ns.shape[0]
    if u <= 200:
        ev = np.linalg.eigvalsh(Ns.toarray())
        return float(ev[-1] / ev[0]) if ev[0] > 0 else np.inf
    start = np.random.default_rng(0).standard_normal(u)
    return (_largest_ritz_value(lambda x: Ns @ x, start, _CONDITION_STEPS)
            * _largest_ritz_value(solver.solve, start, _CONDITION_SOLVES))


def _largest_ritz_value(apply, x: np.ndarray, steps: int) -> float:
    """Largest eigenvalue estimate (a lower bound) of the SPD operator ``apply`` from
    ``steps`` Lanczos steps with full reorthogonalisation."""
    dot = np.einsum                     # einsum, not BLAS: no thread start-up per small product
    V = np.empty((steps, x.size))
    alpha, beta = [], []
    q = x / np.sqrt(dot("i,i->", x, x))
    for k in range(steps):
        V[k] = q
        y = np.asarray(apply(q), dtype=float)
        alpha.append(float(dot("i,i->", q, y)))
        y -= dot("kj,k->j", V[:k + 1], dot("kj,j->k", V[:k + 1], y))   # reorthogonalise
        b = float(np.sqrt(dot("i,i->", y, y)))
        if b <= 1e-12 * abs(alpha[-1]):
            break
        beta.append(b)
        q = y / b
    m = len(alpha)
    return float(linalg.eigvalsh_tridiagonal(np.array(alpha), np.array(beta[:m - 1]))[-1])


def _upper(N: sp.csc_matrix) -> sp.csc_matrix:
    U = sp.triu(N, format="csc")
    U.sort_indices()
    return U


class _SupernodalSolver:
    """Solves with a SuperLU factor (``solve(b)`` for a vector or a U×k block at once)."""

    def __init__(self, lu) -> None:
        self._lu = lu

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        return self._lu.solve(np.asarray(rhs, dtype=float))


def _strictly_lower(L1: sp.csc_matrix) -> sp.csc_matrix:
    """L of a unit lower triangular I + L (CSC): the diagonal dropped in place of the
    columns (the first entry of each sorted column), without a COO round trip."""
    L1 = sp.csc_matrix(L1)
    L1.sort_indices()
    n = L1.shape[0]
    first = L1.indptr[:-1]
    if not (np.all(np.diff(L1.indptr) > 0) and np.array_equal(L1.indices[first], np.arange(n))):
        return sp.tril(L1, k=-1, format="csc")
    keep = np.ones(L1.nnz, dtype=bool)
    keep[first] = False
    return sp.csc_matrix((L1.data[keep], L1.indices[keep], L1.indptr - np.arange(n + 1)),
                         shape=L1.shape)


def _supernodal(Ns: sp.csc_matrix):
    """SuperLU's factor of N_s on the symmetric pattern (minimum degree on N_s, no pivoting:
    N_s is positive definite when regular), where P N_s Pᵀ = (I + L) U with U = D (I + L)ᵀ —
    3–4× faster than the simplicial qdldl at 3·10⁵ unknowns, with the same fill; None if it
    pivots off the diagonal or meets a zero pivot. Its L is exported only when the selected
    inverse needs it (``SparseNormalFactor._export``): solves use the factor as it is."""
    try:
        lu = splu(Ns, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options={"SymmetricMode": True})
    except RuntimeError:                     # exactly singular: a zero pivot
        return None
    return lu if np.array_equal(lu.perm_r, lu.perm_c) else None


def _supernodal_lower(lu) -> sp.csc_matrix | None:
    """The strictly lower L of a ``_supernodal`` factor (sorted CSC), or None if its pattern
    is not closed under elimination: SuperLU drops exact zeros of L, and the Takahashi
    recurrences need the closed pattern."""
    from . import takahashi  # lazily: numba loads on the sparse path only

    L = _strictly_lower(lu.L)
    L.sort_indices()
    if takahashi.pattern_closed(L.shape[0], L.indptr.astype(np.int64),
                                L.indices.astype(np.int64)):
        return L
    return None


def _simplicial(Ns: sp.csc_matrix):
    """(solver, L, D, perm) of qdldl's AMD + up-looking LDLᵀ, P N_s Pᵀ = (I + L) D (I + L)ᵀ (L
    strictly lower; row i of the factored matrix is row perm[i] of N_s), or D None at a zero
    pivot (qdldl refuses)."""
    try:
        solver = qdldl.Solver(_upper(Ns), upper=True)
        L, D, perm = solver.factors()
    except RuntimeError:
        return None, None, None, None
    return solver, L, D, perm


class SparseNormalFactor:
    """Sparse counterpart of ``engine.linalg.LeastSquaresFactor`` for a whitened design Ã
    (N×U, scipy.sparse). N⁻¹ is in σ0² = 1 units (the theoretical covariance); it is never
    formed densely: use ``variances``, ``covariance_blocks`` or ``selected_inverse``.

    ``nnz_normal``: stored entries of N (both triangles); ``nnz_factor``: of the strictly
    lower L; ``min_pivot``: smallest pivot of the unit-diagonal scaled N. Rank deficiency is
    a pivot ≤ ``PIVOT_RTOL`` (1e-10): the normal equations square the condition number, so
    this is stricter than the dense QR test (singular values ≤ 1e-11 relative)."""

    def __init__(self, whitened_design, names: Sequence[str],
                 path: tuple = ("parameters",)) -> None:
        A = sp.csr_matrix(whitened_design, dtype=float)
        A.sum_duplicates()
        A.sort_indices()
        n, u = A.shape
        self.names = [str(x) for x in names]
        if len(self.names) != u:
            raise InvalidInput(f"{len(self.names)} parameter names for {u} parameters",
                               path=path)
        if not np.all(np.isfinite(A.data)):
            raise InvalidInput("the design contains a non-finite number", path=path)
        if u == 0:
            raise InvalidInput("the design has no parameters", path=path)
        if n < u:
            raise NotEnoughObservations(f"{n} observations (constraints) cannot determine {u} "
                                        "parameters", path=path)
        self.n_params = u
        self.n_obs = n
        norms = np.sqrt(np.asarray(A.multiply(A).sum(axis=0)).ravel())
        zero = norms == 0
        if zero.any():
            combos = [{self.names[j]: 1.0} for j in np.flatnonzero(zero)]
            raise RankDeficient(LeastSquaresFactor._message(combos), path=path,
                                null_space=combos, defect="structural")
        self.scale = norms
        self.design = A                                   # whitened Ã (CSR)
        As = (A @ sp.diags(1.0 / norms)).tocsr()
        Ns = (As.T @ As).tocsc()
        Ns.sort_indices()
        self.nnz_normal = int(Ns.nnz)
        lu = _supernodal(Ns)
        if lu is not None:
            solver, L, D, perm = _SupernodalSolver(lu), None, lu.U.diagonal(), \
                np.argsort(lu.perm_c)
        else:
            solver, L, D, perm = _simplicial(Ns)
        self._path = path
        self._check_pivots(Ns, D)
        self._solver = solver
        self._lu = lu                                     # L not exported yet (SuperLU)
        self._factors = None if lu is not None else self._exported(L, D, perm, "AMD")
        self._design_scaled = As                          # Ã S⁻¹ (CSR)
        self._normal = Ns                                 # N_s = S⁻¹ N S⁻¹ (CSC)
        self._sel: _Selected | None = None
        self._selected: sp.csc_matrix | None = None
        self._condition: float | None = None

    def _check_pivots(self, Ns: sp.csc_matrix, D: np.ndarray | None) -> None:
        """RankDeficient (with the null combinations) at a zero pivot (D None) or a pivot of
        the unit-diagonal N_s ≤ PIVOT_RTOL."""
        if D is not None and np.all(D > PIVOT_RTOL):
            return
        combos = self._null_combinations(Ns)
        # pivots of the unit-diagonal N_s at the rounding level of forming it: structural
        kind = "structural" if D is None else rank_defect_kind(
            np.clip(D[D <= PIVOT_RTOL], 0.0, None) / max(float(np.max(D)), 1.0), self.n_obs)
        kappa = None if D is None else float(np.max(D) / max(float(np.min(D)), 1e-300))
        raise RankDeficient(
            rank_message(combos, kind, np.sqrt(kappa) if kappa else np.inf),
            path=self._path, null_space=combos, defect=kind,
            min_pivot=None if D is None else float(np.min(D)),
            normal_condition_number=kappa)

    # -- the factor's arrays (exported on first use) -------------------------------------------
    @staticmethod
    def _exported(L, D, perm, ordering: str) -> tuple:
        L = sp.csc_matrix(L)
        L.sort_indices()
        perm = np.asarray(perm, dtype=np.int64)
        iperm = np.empty_like(perm)
        iperm[perm] = np.arange(perm.size)
        return L, np.asarray(D, dtype=float), perm, iperm, ordering

    def _export(self) -> tuple:
        """(L, D, perm, iperm, ordering) of the factor the selected inverse uses: SuperLU's L
        once exported (a Gauss–Newton step only solves, so its factor never pays for the
        copy); if SuperLU dropped exact zeros so that its pattern is not closed, N_s is
        factorised again by qdldl (AMD), which then also does the solves."""
        if self._factors is None:
            lu = self._lu
            L = _supernodal_lower(lu)
            if L is not None:
                self._factors = self._exported(L, lu.U.diagonal(), np.argsort(lu.perm_c),
                                               "MMD")
            else:
                solver, L, D, perm = _simplicial(self._normal)
                self._check_pivots(self._normal, D)
                self._solver = solver
                self._factors = self._exported(L, D, perm, "AMD")
            self._lu = None
        return self._factors

    @property
    def L(self) -> sp.csc_matrix:
        """Strictly lower L of P N_s Pᵀ = (I + L) D (I + L)ᵀ (CSC, sorted rows)."""
        return self._export()[0]

    @property
    def D(self) -> np.ndarray:
        return self._export()[1]

    @property
    def perm(self) -> np.ndarray:
        """Row i of the factored matrix is row perm[i] of N_s."""
        return self._export()[2]

    @property
    def iperm(self) -> np.ndarray:
        return self._export()[3]

    @property
    def ordering(self) -> str:
        """Of the factor: "MMD" (SuperLU's minimum degree) or "AMD" (qdldl)."""
        return self._export()[4]

    @property
    def nnz_factor(self) -> int:
        return int(self.L.nnz)

    @property
    def min_pivot(self) -> float:
        return float(self.D.min())

    @property
    def normal_condition(self) -> float:
        """Condition number of the column-scaled normal equations N_s = S⁻¹NS⁻¹, λmax/λmin:
        exact (dense eigenvalues) up to 200 parameters, else estimated by short Lanczos runs
        (a lower bound, usually to a few digits)."""
        if self._condition is None:
            self._condition = _extreme_eigenvalue_ratio(self._normal, self._solver)
        return self._condition

    # -- rank deficiency ------------------------------------------------------------------------
    def _null_combinations(self, Ns: sp.csc_matrix) -> list[dict[str, float]]:
        """Null directions of the scaled N by block inverse iteration with the regularised
        factor of N_s + δI, then Rayleigh–Ritz on N_s; named in the original parameters."""
        u = Ns.shape[0]
        shifted = qdldl.Solver(_upper((Ns + _NULL_SHIFT * sp.eye(u, format="csc")).tocsc()),
                               upper=True)
        _, Dr, _ = shifted.factors()
        m = min(u, int(np.sum(Dr < np.sqrt(_NULL_SHIFT))) + 3)
        V = np.random.default_rng(0).standard_normal((u, m))
        for _ in range(4):
            V = np.column_stack([shifted.solve(V[:, c]) for c in range(m)])
            V, _ = np.linalg.qr(V)
            check_deadline()
        H = V.T @ (Ns @ V)
        theta, W = np.linalg.eigh(0.5 * (H + H.T))
        null = theta <= _NULL_RTOL
        if not null.any():
            null[0] = True
        Y = (V @ W[:, null]) / self.scale[:, None]
        return _describe_combinations(Y, self.names)

    # -- solutions ------------------------------------------------------------------------------
    def _solve_scaled(self, rhs: np.ndarray) -> np.ndarray:
        """N_s⁻¹ rhs (rhs U or U×k)."""
        if rhs.ndim == 1:
            return self._solver.solve(rhs)
        if isinstance(self._solver, _SupernodalSolver):   # a block at a time
            out = np.empty_like(rhs)
            for c in range(0, rhs.shape[1], 64):
                out[:, c:c + 64] = self._solver.solve(rhs[:, c:c + 64])
                check_deadline()
            return out
        out = np.empty_like(rhs)
        for c in range(rhs.shape[1]):
            out[:, c] = self._solver.solve(np.ascontiguousarray(rhs[:, c]))
            if c % 64 == 63:
                check_deadline()
        return out

    def solve_normal(self, rhs: np.ndarray) -> np.ndarray:
        """N⁻¹ rhs for rhs of U rows (vector or U×k)."""
        r = np.asarray(rhs, dtype=float)
        if r.shape[0] != self.n_params:
            raise InvalidInput(f"right-hand side has {r.shape[0]} rows, expected "
                               f"{self.n_params}")
        s = self.scale if r.ndim == 1 else self.scale[:, None]
        return self._solve_scaled(r / s) / s

    def solve(self, whitened_rhs: np.ndarray) -> np.ndarray:
        """argmin ‖Ã x − b̃‖ = N⁻¹ Ãᵀ b̃, with one step of refinement on the residual
        (corrected semi-normal equations, Björck): accuracy close to that of QR."""
        b = np.asarray(whitened_rhs, dtype=float)
        A = self.design
        x = self.solve_normal(A.T @ b)
        return x + self.solve_normal(A.T @ (b - A @ x))

    # -- selected inverse -----------------------------------------------------------------------
    def _own(self) -> _Selected:
        """The selected inverse on the pattern of this factor (Takahashi, cached)."""
        if self._sel is None:
            self._sel = _Selected(self.L, self.D, self.perm, self.iperm)
        return self._sel

    def _augmented(self, cliques: sp.csr_matrix) -> _Selected:
        """Selected inverse of the same N on its pattern augmented by explicit zeros so that
        the column set of every row of ``cliques`` (m×U) is a clique: a fresh AMD + qdldl
        factorisation and Takahashi; then all those pairs are found."""
        C = sp.csr_matrix((np.ones(cliques.nnz), cliques.indices, cliques.indptr),
                          shape=cliques.shape)
        pattern = (C.T @ C).tocoo()
        Ns = self._normal.tocoo()
        full = sp.csc_matrix((np.concatenate([Ns.data, np.zeros(pattern.nnz)]),
                              (np.concatenate([Ns.row, pattern.row]),
                               np.concatenate([Ns.col, pattern.col]))), shape=Ns.shape)
        L, D, perm = qdldl.Solver(_upper(full), upper=True).factors()
        check_deadline()
        perm = np.asarray(perm, dtype=np.int64)
        iperm = np.empty_like(perm)
        iperm[perm] = np.arange(perm.size)
        return _Selected(sp.csc_matrix(L), np.asarray(D, dtype=float), perm, iperm)

    def selected_inverse(self) -> sp.csc_matrix:
        """Entries of N⁻¹ on the pattern of L + Lᵀ (which contains that of N), in the original
        parameter order, symmetric (both triangles stored)."""
        if self._selected is None:
            sel = self._own()
            Zx, Zd = sel.Z
            L = sel.L
            cols = np.repeat(np.arange(self.n_params), np.diff(L.indptr))
            r = self.perm[L.indices]
            c = self.perm[cols]
            s = self.scale
            off = Zx / (s[r] * s[c])
            diag_idx = self.perm
            rows = np.concatenate([r, c, diag_idx])
            cc = np.concatenate([c, r, diag_idx])
            vals = np.concatenate([off, off, Zd / s[diag_idx] ** 2])
            Z = sp.csc_matrix((vals, (rows, cc)), shape=(self.n_params, self.n_params))
            Z.sort_indices()
            self._selected = Z
        return self._selected

    def variances(self) -> np.ndarray:
        """diag N⁻¹ (U,)."""
        _, Zd = self._own().Z
        return Zd[self.iperm] / self.scale ** 2

    def covariance_blocks(self, index_blocks: np.ndarray) -> np.ndarray:
        """Blocks N⁻¹[b, b] (B×d×d) for index rows b of ``index_blocks`` (B×d): from the
        selected inverse where the entries lie in its pattern; the others (e.g. relative
        covariances of far-apart points) by solves if few, else from the selected inverse on
        the pattern augmented by the blocks."""
        idx = np.asarray(index_blocks, dtype=np.int64)
        if idx.ndim != 2 or (idx.size and (idx.min() < 0 or idx.max() >= self.n_params)):
            raise InvalidInput("index blocks must be a B×d array of parameter indices")
        d = idx.shape[1]
        vals, found = self._own().pairs(idx)
        missing = np.flatnonzero(~found)
        if missing.size > _MAX_SOLVE_GROUPS:
            rows = np.repeat(np.arange(missing.size), d)
            cl = sp.csr_matrix((np.ones(rows.size), (rows, idx[missing].ravel())),
                               shape=(missing.size, self.n_params))
            vals[missing] = self._augmented(cl).pairs(idx[missing])[0]
        elif missing.size:
            need = np.unique(idx[missing])
            where = np.full(self.n_params, -1, dtype=np.int64)
            where[need] = np.arange(need.size)
            for start in range(0, need.size, _SOLVE_CHUNK):
                part = need[start:start + _SOLVE_CHUNK]
                E = np.zeros((self.n_params, part.size))
                E[part, np.arange(part.size)] = 1.0
                X = self._solve_scaled(E)             # columns of N_s⁻¹ = S N⁻¹ S
                for b in missing:
                    for a2 in range(d):
                        k = where[idx[b, a2]] - start
                        if 0 <= k < part.size:
                            vals[b, :, a2] = X[idx[b], k]
            vals[missing] = 0.5 * (vals[missing] + np.swapaxes(vals[missing], -1, -2))
        s = self.scale[idx]
        return vals / (s[:, :, None] * s[:, None, :])

    def covariance(self):
        """Not available: a sparse factor never forms the dense U×U covariance."""
        raise NotImplementedError("the sparse factor does not form the dense covariance; use "
                                  "variances(), covariance_blocks() or selected_inverse()")

    # -- diagnostics protocol -------------------------------------------------------------------
    def whitened_grams(self, index: np.ndarray) -> np.ndarray:
        """Ã_g N⁻¹ Ã_gᵀ (G×d×d) for row groups ``index`` (G×d) of the whitened design, from
        the selected inverse. Pairs of a group's columns lie in the pattern of N whenever one
        row of the group holds them all (a full covariance block whitens so); the others by
        solves with the group's rows if few, else from the selected inverse on the pattern
        augmented by the groups' columns."""
        idx = np.asarray(index, dtype=np.int64)
        out, ok = self._own().grams(self._design_scaled, idx)
        missing = np.flatnonzero(~ok)
        d = idx.shape[1]
        if missing.size > _MAX_SOLVE_GROUPS:
            H = sp.csr_matrix((np.ones(missing.size * d), (np.repeat(np.arange(missing.size), d),
                                                           idx[missing].ravel())),
                              shape=(missing.size, self.n_obs))
            aug = self._augmented((H @ abs(self._design_scaled)).tocsr())
            out[missing] = aug.grams(self._design_scaled, idx[missing])[0]
            return out
        per = max(1, _SOLVE_CHUNK // max(d, 1))
        for start in range(0, missing.size, per):
            gs = missing[start:start + per]
            At = self.design[idx[gs].ravel()]              # (m·d)×U sparse
            G = np.asarray(At @ self.solve_normal(At.T.toarray()))
            for k, g in enumerate(gs):                     # keep the diagonal blocks
                blk = G[k * d:(k + 1) * d, k * d:(k + 1) * d]
                out[g] = 0.5 * (blk + blk.T)
        return out

    def projector(self, cov) -> SparseProjector:
        """What ``engine.diagnostics.diagnose_groups`` needs, for observations with covariance
        ``cov`` (block diagonal along the groups: kind ``diagonal`` or ``blocks``)."""
        return SparseProjector(self, cov)


class _Selected:
    """Z = (P N_s Pᵀ)⁻¹ on the pattern of a factor (L, D, perm) of the scaled N, with lookups
    in the original (scaled) parameter indices."""

    def __init__(self, L: sp.csc_matrix, D: np.ndarray, perm: np.ndarray,
                 iperm: np.ndarray) -> None:
        L.sort_indices()
        self.L = L
        self.Lp = L.indptr.astype(np.int64)
        self.Li = L.indices.astype(np.int64)
        self.iperm = iperm
        check_deadline()
        from . import takahashi  # lazily: numba loads (and compiles) on the sparse path only

        self._kernels = takahashi
        self.Z = takahashi.takahashi_csc(L.shape[0], self.Lp, self.Li, L.data, D,
                                         takahashi.supernodes(self.Lp, self.Li))
        check_deadline()

    def pairs(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Blocks Z[b, b] (B×d×d) of N_s⁻¹ and whether each block lies in the pattern."""
        B, d = idx.shape
        pi = self.iperm[idx]
        vals, found = self._kernels.lookup_pairs(self.Lp, self.Li, *self.Z,
                                                 np.repeat(pi, d, axis=1).ravel(),
                                                 np.tile(pi, (1, d)).ravel())
        return vals.reshape(B, d, d), found.reshape(B, d * d).all(axis=1)

    def grams(self, As: sp.csr_matrix, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """As_g N_s⁻¹ As_gᵀ for row groups ``idx`` of the scaled design, and whether found."""
        return self._kernels.group_grams(As.indptr.astype(np.int64), self.iperm[As.indices],
                                         As.data, self.Lp, self.Li, *self.Z, idx)


class SparseProjector:
    """Diagnostic projections of a sparse factor (protocol of ``engine.linalg.DenseProjector``):
    K = W A = L_Σ⁻ᵀ Ã with Σ = L_Σ L_Σᵀ block diagonal along the groups."""

    def __init__(self, factor: SparseNormalFactor, cov) -> None:
        if cov.kind == "dense":
            raise InvalidInput("the sparse solver needs the covariance of the observations "
                               "block diagonal along the groups (sigmas or blocks), not a full "
                               "matrix", path=cov.path)
        if cov.n_obs != factor.n_obs:
            raise InvalidInput(f"covariance of {cov.n_obs} observations for a design of "
                               f"{factor.n_obs}", path=cov.path)
        self.factor = factor
        self.cov = cov
        self._hat: np.ndarray | None = None

    def hat_diagonal(self) -> np.ndarray:
        """(Ã N⁻¹ Ãᵀ)_jj: the whitened hat-matrix diagonal (N,)."""
        if self._hat is None:
            n = self.factor.n_obs
            self._hat = self.factor.whitened_grams(np.arange(n).reshape(-1, 1))[:, 0, 0]
        return self._hat

    def projection_blocks(self, index: np.ndarray) -> np.ndarray:
        """P_g = K_g N⁻¹ K_gᵀ (G×d×d) = L_g⁻ᵀ (Ã_g N⁻¹ Ã_gᵀ) L_g⁻¹ for groups ``index`` (G×d)."""
        idx = np.asarray(index, dtype=np.int64)
        d = idx.shape[1]
        Gm = self.hat_diagonal()[idx][:, :, None] if d == 1 else self.factor.whitened_grams(idx)
        X = np.zeros((self.cov.n_obs, d))
        X[idx] = Gm
        Y = self.cov.unwhiten_transpose(X)[idx]             # L_g⁻ᵀ G_g
        X[idx] = np.swapaxes(Y, -1, -2)                     # G_g L_g⁻¹
        P = self.cov.unwhiten_transpose(X)[idx]
        return 0.5 * (P + np.swapaxes(P, -1, -2))

    def interest_projection(self, interest: Sequence[int]) -> np.ndarray:
        """S (N×k) with P^k_g = S_g S_gᵀ: S = K N⁻¹ E_k chol(N⁻¹_kk)⁻ᵀ (k solves)."""
        k = list(interest)
        f = self.factor
        E = np.zeros((f.n_params, len(k)))
        E[k, np.arange(len(k))] = 1.0
        X = f.solve_normal(E)                               # N⁻¹ E_k
        Lk = np.linalg.cholesky(0.5 * (X[k] + X[k].T))
        T = np.linalg.solve(Lk, X.T).T                      # N⁻¹ E_k L_k⁻ᵀ
        return self.cov.unwhiten_transpose(np.asarray(f.design @ T))

"""Selected inverse of a sparse LDLᵀ factor by the Takahashi recurrences (Förstner ch. 9
'sparseinv', ch. 17).

With P N Pᵀ = (I + L) D (I + L)ᵀ (L strictly lower, CSC) the entries of Z = (P N Pᵀ)⁻¹ on the
pattern of L satisfy, for j = U−1 … 0 and i ∈ struct(L[:, j]),

    Z_ij = −Σ_{k ∈ struct(L[:, j])} L_kj Z_ik ,   Z_jj = 1/D_j − Σ_{k ∈ struct(L[:, j])} L_kj Z_kj,

and every Z_ik needed lies in the pattern already computed (struct(L[:, j]) is a clique of the
filled graph). The kernels work on CSC arrays (sorted rows). Columns with nested structure form
supernodes, whose shared part of Z is gathered once into a dense block: the recurrences then
cost dense, contiguous products (selected inversion costs a few factorisations)."""

from __future__ import annotations

import numpy as np
from numba import njit


def supernodes(Lp: np.ndarray, Li: np.ndarray) -> np.ndarray:
    """Starts of the fundamental supernodes of L (and U at the end): column j joins j + 1
    when struct(L[:, j]) = {j + 1} ∪ struct(L[:, j + 1])."""
    n = Lp.size - 1
    c = np.diff(Lp)
    first = np.full(n, -1, dtype=np.int64)
    nz = c > 0
    first[nz] = Li[Lp[:-1][nz]]
    merge = (c[:-1] == c[1:] + 1) & (first[:-1] == np.arange(1, n))
    return np.concatenate([[0], np.flatnonzero(~merge) + 1, [n]]).astype(np.int64)


@njit(cache=True)
def pattern_closed(n: int, Lp: np.ndarray, Li: np.ndarray) -> bool:
    """Whether the pattern of a strictly lower L (CSC, sorted rows) is closed under elimination,
    as the Takahashi recurrences need: the rows of column j other than its parent p (its first
    row) lie in column p. A factorisation that drops numerically zero entries (SuperLU) can
    leave it open; the recurrences would then give wrong entries of Z."""
    mark = np.full(n, -1, dtype=np.int64)
    for j in range(n):
        a, b = Lp[j], Lp[j + 1]
        if b - a <= 1:
            continue
        p = Li[a]
        for k in range(Lp[p], Lp[p + 1]):
            mark[Li[k]] = j
        for k in range(a + 1, b):
            if mark[Li[k]] != j:
                return False
    return True


@njit(cache=True, fastmath=True)
def takahashi_csc(n: int, Lp: np.ndarray, Li: np.ndarray, Lx: np.ndarray, D: np.ndarray,
                  starts: np.ndarray):
    """(Zx, Zd): Z on the pattern of L (strictly lower, sorted rows, same order as ``Li``)
    and diag Z. Supernode by supernode (``starts`` from ``supernodes``), last first. For a
    supernode J with shared structure S (L_JJ unit lower, L_SJ below):
    Y = −Z_SS L_SJ (one dense product), then for t = last … first
    Z_St = Y_t − Σ_{k>t} Z_Sk L_kt,  Z_it = −Σ_{k>t} Z_ik L_kt − Σ_q Z_{S_q i} L_{S_q t} (i > t),
    Z_tt = 1/D_t − Σ_{k>t} L_kt Z_kt − Σ_q L_{S_q t} Z_{S_q t}."""
    Zx = np.empty_like(Lx)
    Zd = np.empty(n)
    n_super = starts.shape[0] - 1
    wmax = 1
    for b in range(n_super):
        wmax = max(wmax, starts[b + 1] - starts[b])
    Zjj = np.zeros((wmax, wmax))
    for b in range(n_super - 1, -1, -1):
        f = starts[b]
        last = starts[b + 1] - 1
        w = last - f + 1
        s0 = Lp[last]
        ns = Lp[last + 1] - s0                       # S = struct(L[:, last])
        Zss = np.empty((ns, ns))
        for q in range(ns):                          # gather Z_SS (later supernodes):
            k = Li[s0 + q]                           # S_{>k} ⊆ struct(L[:, k]) (a clique of
            Zss[q, q] = Zd[k]                        # the filled graph), both sorted — merge,
            p = q + 1                                # stop when S is exhausted
            t = Lp[k]
            end = Lp[k + 1]
            while p < ns and t < end:
                r = Li[t]
                if r == Li[s0 + p]:
                    Zss[p, q] = Zx[t]
                    Zss[q, p] = Zx[t]
                    p += 1
                t += 1
        Lsj = np.empty((ns, w))
        for t in range(w):                           # L_SJ
            off = Lp[f + t] + (w - t - 1)
            for q in range(ns):
                Lsj[q, t] = Lx[off + q]
        Zsj = np.zeros((ns, w))                      # Y = −Z_SS L_SJ (no BLAS: its threads
        for q in range(ns):                          # thrash when the cores are shared)
            for k in range(ns):
                z = Zss[q, k]
                for t in range(w):
                    Zsj[q, t] -= z * Lsj[k, t]
        for t in range(w - 1, -1, -1):
            c0 = Lp[f + t]                           # L[f + i, f + t] at Lx[c0 + i − t − 1]
            for q in range(ns):
                acc = Zsj[q, t]
                for k in range(t + 1, w):
                    acc -= Zsj[q, k] * Lx[c0 + k - t - 1]
                Zsj[q, t] = acc
            for i in range(t + 1, w):
                acc = 0.0
                for k in range(t + 1, w):
                    acc -= Zjj[i, k] * Lx[c0 + k - t - 1]
                Zjj[t, i] = acc
            for q in range(ns):                      # row-wise: contiguous in i
                lq = Lsj[q, t]
                for i in range(t + 1, w):
                    Zjj[t, i] -= Zsj[q, i] * lq
            for i in range(t + 1, w):
                Zjj[i, t] = Zjj[t, i]
            djj = 1.0 / D[f + t]
            for i in range(t + 1, w):
                djj -= Lx[c0 + i - t - 1] * Zjj[i, t]
                Zx[c0 + i - t - 1] = Zjj[i, t]
            off = c0 + (w - t - 1)
            for q in range(ns):
                djj -= Lsj[q, t] * Zsj[q, t]
                Zx[off + q] = Zsj[q, t]
            Zjj[t, t] = djj
            Zd[f + t] = djj
    return Zx, Zd


@njit(cache=True)
def _find(Lp, Li, Zx, Zd, a, b):
    """Z_ab from the stored pattern (binary search in column min(a, b)); (value, found)."""
    if a == b:
        return Zd[a], True
    c = min(a, b)
    r = max(a, b)
    lo = Lp[c]
    hi = Lp[c + 1]
    while lo < hi:
        mid = (lo + hi) // 2
        v = Li[mid]
        if v < r:
            lo = mid + 1
        elif v > r:
            hi = mid
        else:
            return Zx[mid], True
    return 0.0, False


@njit(cache=True)
def lookup_pairs(Lp, Li, Zx, Zd, rows, cols):
    """Z at (rows[t], cols[t]) (permuted indices); found[t] False where not in the pattern."""
    m = rows.shape[0]
    out = np.zeros(m)
    found = np.ones(m, dtype=np.bool_)
    for t in range(m):
        v, f = _find(Lp, Li, Zx, Zd, rows[t], cols[t])
        out[t] = v
        found[t] = f
    return out, found


@njit(cache=True)
def group_grams(Ap, Ai, Ax, Lp, Li, Zx, Zd, index):
    """G_g = Ã_g Z Ã_gᵀ (d×d) for the row groups ``index`` (G×d) of a CSR matrix Ã whose
    column indices are permuted like Z; ok[g] False if a needed entry is outside the pattern."""
    G, d = index.shape
    out = np.zeros((G, d, d))
    ok = np.ones(G, dtype=np.bool_)
    for g in range(G):
        for a in range(d):
            ra = index[g, a]
            for b in range(a, d):
                rb = index[g, b]
                s = 0.0
                for p in range(Ap[ra], Ap[ra + 1]):
                    cp = Ai[p]
                    xp = Ax[p]
                    for q in range(Ap[rb], Ap[rb + 1]):
                        v, f = _find(Lp, Li, Zx, Zd, cp, Ai[q])
                        if not f:
                            ok[g] = False
                        s += xp * Ax[q] * v
                out[g, a, b] = s
                out[g, b, a] = s
    return out, ok

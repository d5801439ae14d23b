"""Scale of the sparse solver path (engine.sparse): grid-like 2-D networks (distances and
directions to the 8 neighbours, datum by three coordinates) with U = 10⁴ and 3·10⁴ unknowns.
Times the AMD + qdldl factorisation, the Takahashi selected inverse, the diagnostics' hat
diagonal, nnz(N), nnz(L) and peak Python memory (tracemalloc), against scipy's SuperLU
(splu) with solves for the diagonal of N⁻¹ (extrapolated from a sample of columns), and the
dense inverse at a small size. Also the first-call (JIT compile or cache load) time.

Prints figures; asserts nothing. Run: .venv/bin/python bench/sparse_selected_inverse.py [U ...]"""

from __future__ import annotations

import sys
import time
import tracemalloc

import numpy as np
import scipy.sparse as sp
from scipy.sparse import linalg as spla


def grid_network(nx: int, ny: int, seed: int = 0, reach: int = 1, datum: bool = True,
                 azimuths: bool = True) -> tuple[sp.csr_matrix, list[str]]:
    """Whitened design and parameter names of a 2-D network: points on a jittered nx×ny grid
    (100 m spacing; unknowns x, y per point), distances (σ 2–5 mm) and directions (azimuth
    derivatives, σ 1e-5 rad) to all neighbours within ``reach`` grid steps (1: the 8
    neighbours), nearest first; with ``datum`` three coordinate observations (point 0: x, y;
    point 1: y) fix the datum. Without ``datum`` the defect is 2 (translations), or 3 without
    ``azimuths`` (rotation). Also used by tests/test_sparse_factor.py and
    test_sparse_diagnostics.py."""
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float), indexing="ij")
    xy = np.c_[gx.ravel(), gy.ravel()] * 100.0 + rng.uniform(-20, 20, (nx * ny, 2))
    idx = np.arange(nx * ny).reshape(nx, ny)
    offsets = sorted(((di, dj) for di in range(0, reach + 1) for dj in range(-reach, reach + 1)
                      if (di, dj) > (0, 0)), key=lambda o: (o[0]**2 + o[1]**2, -o[0], -o[1]))
    pairs = np.concatenate([
        np.c_[idx[:nx - di, max(0, -dj):ny - max(0, dj)].ravel(),
              idx[di:, max(0, dj):ny - max(0, -dj) or None].ravel()] for di, dj in offsets])
    i, j = pairs[:, 0], pairs[:, 1]
    d = xy[j] - xy[i]
    r2 = np.einsum("ij,ij->i", d, d)
    r = np.sqrt(r2)
    m = len(pairs)
    cols = np.c_[2 * i, 2 * i + 1, 2 * j, 2 * j + 1]
    dist = np.c_[-d / r[:, None], d / r[:, None]] / rng.uniform(0.002, 0.005, m)[:, None]
    az = np.c_[-d[:, 1], d[:, 0], d[:, 1], -d[:, 0]] / r2[:, None] / 1e-5
    u = 2 * nx * ny
    k = 2 if azimuths else 1
    A = sp.csr_matrix((np.concatenate([dist, az][:k]).ravel(),
                       (np.repeat(np.arange(k * m), 4), np.concatenate([cols] * k).ravel())),
                      shape=(k * m, u))
    if datum:
        fix = sp.csr_matrix((np.full(3, 1e3), ([0, 1, 2], [0, 1, 3])), shape=(3, u))
        A = sp.vstack([A, fix]).tocsr()
    return A, [f"P{p}.{c}" for p in range(nx * ny) for c in "xy"]


def grid_design(n_unknowns: int, seed: int = 0, reach: int = 1) -> sp.csr_matrix:
    """``grid_network`` of ≈ n_unknowns / 2 points, datum by three coordinates."""
    nx = int(np.ceil(np.sqrt(n_unknowns / 2)))
    ny = int(np.ceil(n_unknowns / 2 / nx))
    return grid_network(nx, ny, seed, reach)[0]


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def first_call() -> None:
    from engine.sparse import SparseNormalFactor
    A = grid_design(200)
    f = SparseNormalFactor(A, [f"p{k}" for k in range(A.shape[1])])
    _, t = timed(f.selected_inverse)
    _, t2 = timed(lambda: f.whitened_grams(np.arange(A.shape[0]).reshape(-1, 1)))
    print(f"first call (numba compile, or load from its cache): takahashi {t:.2f} s, "
          f"grams {t2:.2f} s")


def run(u_target: int, reach: int = 1) -> None:
    from engine.sparse import SparseNormalFactor
    A = grid_design(u_target, reach=reach)
    n, u = A.shape
    names = [f"p{k}" for k in range(u)]
    tracemalloc.start()
    f, t_fac = timed(lambda: SparseNormalFactor(A, names))
    _, t_tak = timed(f._own)
    _, t_sel = timed(f.selected_inverse)
    h, t_hat = timed(lambda: f.whitened_grams(np.arange(n).reshape(-1, 1))[:, 0, 0])
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(f"U = {u}, N = {n}, neighbours within {reach} grid step(s): nnz(N) = "
          f"{f.nnz_normal}, nnz(L) = {f.nnz_factor} ({f.nnz_factor / u:.0f} per column)")
    print(f"  factor (scale + AMD + qdldl) {t_fac:.2f} s, Takahashi {t_tak:.2f} s, "
          f"to CSC original order {t_sel:.2f} s, hat diagonal (N rows) {t_hat:.2f} s, "
          f"peak traced memory {peak / 2**20:.0f} MiB; Σ hat = {h.sum():.6f} (U = {u})")
    # scipy SuperLU of N with solves for the diagonal, extrapolated from a sample of columns
    N = (A.T @ A).tocsc()
    lu, t_lu = timed(lambda: spla.splu(N, permc_spec="COLAMD"))
    sample = np.random.default_rng(1).choice(u, size=min(200, u), replace=False)
    E = np.zeros((u, sample.size))
    E[sample, np.arange(sample.size)] = 1.0
    X, t_solve = timed(lambda: lu.solve(E))
    var = f.variances()
    err = np.max(np.abs(var[sample] - X[sample, np.arange(sample.size)]) / X[
        sample, np.arange(sample.size)])
    print(f"  scipy splu {t_lu:.2f} s (nnz L+U = {lu.L.nnz + lu.U.nnz}); diagonal by solves "
          f"≈ {t_solve * u / sample.size:.1f} s for all {u} columns (measured "
          f"{t_solve:.2f} s for {sample.size}); max rel. difference of the sampled "
          f"variances {err:.1e}")


def small_dense(u_target: int = 2000) -> None:
    from engine.sparse import SparseNormalFactor
    A = grid_design(u_target)
    u = A.shape[1]
    f = SparseNormalFactor(A, [f"p{k}" for k in range(u)])
    Z, t_tak = timed(f.selected_inverse)
    Nd = (A.T @ A).toarray()
    Ninv, t_inv = timed(lambda: np.linalg.inv(Nd))
    Zc = Z.tocoo()
    s = np.sqrt(np.diag(Ninv))
    err = np.max(np.abs(Zc.data - Ninv[Zc.row, Zc.col]) / (s[Zc.row] * s[Zc.col]))
    print(f"U = {u}: Takahashi + CSC {t_tak:.3f} s vs dense np.linalg.inv {t_inv:.2f} s; "
          f"max |Z − N⁻¹| / (σ_i σ_j) on the pattern {err:.1e}")


if __name__ == "__main__":
    first_call()
    small_dense()
    for arg in sys.argv[1:] or ["10000", "30000"]:
        run(int(arg))
    run(30000, reach=3)        # a denser network: nnz(L) towards 10⁷

"""Covariance of the observations, D(l) = Σ (Förstner (6.4), (7.3)): one σ, one σ per observation,
blocks per observation group, or a full matrix. Validated once (finite, symmetric, positive
definite — or semi-definite where the model allows it, Förstner 6.5.2), factorised once.

The block and diagonal forms never build an N×N matrix. The full form is the user's own N×N
input; it is factorised with a dense Cholesky and therefore bounded by ``MAX_DENSE``."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import linalg

from .errors import ComputeLimitExceeded, InvalidCovariance, InvalidInput
from .groups import Groups

MAX_DENSE = 4000
_SYM_TOL = 1e-9


def finite_array(value, path: tuple, name: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be numbers", path=path) from exc
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise InvalidInput(f"{name} contains a non-finite number", path=(*path, *map(int, bad)))
    return a


def check_symmetric(S: np.ndarray, path: tuple, what: str) -> None:
    scale = np.max(np.abs(S), axis=(-1, -2), keepdims=True) + 1e-300
    asym = np.abs(S - np.swapaxes(S, -1, -2)) / scale
    if np.any(asym > _SYM_TOL):
        idx = np.argwhere(asym > _SYM_TOL)[0]
        raise InvalidCovariance(f"{what} is not symmetric (entries {tuple(map(int, idx[-2:]))} "
                                "and their transpose differ)", path=(*path, *map(int, idx[:-2])))


def _psd_check(S: np.ndarray, path_of, what: str, allow_singular: bool):
    """Cholesky factors of a stack of symmetric blocks; semidefinite blocks (when allowed) get
    ``None`` factors and are checked by eigenvalues."""
    try:
        return np.linalg.cholesky(S), None
    except np.linalg.LinAlgError:
        pass
    w = np.linalg.eigvalsh(S)
    scale = np.maximum(np.abs(w).max(axis=-1), 1e-300)
    rel = w.min(axis=-1) / scale
    tol = 1e-12 * S.shape[-1]
    bad = np.flatnonzero(rel < -tol) if allow_singular else np.flatnonzero(rel <= tol)
    if bad.size:
        b = int(bad[0])
        kind = "positive semi-definite" if allow_singular else "positive definite"
        raise InvalidCovariance(f"{what} {path_of(b)[-1]} is not {kind} (smallest eigenvalue "
                                f"{w[b].min():.3g})", path=path_of(b))
    return None, w


class ObservationCovariance:
    """Σ of N observations in one of three forms: ``diagonal`` (σ per observation),
    ``blocks`` (one block per group of ``groups``) or ``dense`` (full N×N)."""

    def __init__(self, kind: str, n_obs: int, *, sigmas: np.ndarray | None = None,
                 blocks: dict[int, np.ndarray] | None = None, groups: Groups | None = None,
                 dense: np.ndarray | None = None, allow_singular: bool = False,
                 path: tuple = ("covariance",)) -> None:
        self.kind = kind
        self.n_obs = n_obs
        self.sigmas = sigmas
        self.blocks = blocks
        self.groups = groups
        self.dense = dense
        self.path = path
        self.singular = False
        self._chol_blocks: dict[int, np.ndarray] = {}
        self._chol_dense = None
        self._weight_dense = None
        if kind == "diagonal":
            zero = sigmas == 0
            if np.any(sigmas < 0) or (zero.any() and not allow_singular):
                i = int(np.argmax((sigmas < 0) | zero))
                raise InvalidCovariance(f"standard deviation of observation {i} must be positive,"
                                        f" got {sigmas[i]}", path=(*path, "sigmas", i))
            self.singular = bool(zero.any())
        elif kind == "blocks":
            for d, S in blocks.items():
                gids = groups.by_dimension[d][0]
                check_symmetric(S, (*path, "blocks"), "covariance block")

                def path_of(b, gids=gids):
                    return (*path, "blocks", int(gids[b]))

                L, _ = _psd_check(S, path_of, "covariance block", allow_singular)
                if L is None:
                    self.singular = True
                else:
                    self._chol_blocks[d] = L
        elif kind == "dense":
            check_symmetric(dense, (*path, "matrix"), "covariance matrix")
            try:
                self._chol_dense = linalg.cholesky(dense, lower=True, check_finite=False)
            except linalg.LinAlgError:
                if not allow_singular:
                    w = np.linalg.eigvalsh(dense)
                    raise InvalidCovariance("covariance matrix is not positive definite (smallest"
                                            f" eigenvalue {w.min():.3g})",
                                            path=(*path, "matrix")) from None
                w = np.linalg.eigvalsh(dense)
                if w.min() < -1e-12 * max(abs(w).max(), 1e-300) * n_obs:
                    raise InvalidCovariance("covariance matrix is not positive semi-definite "
                                            f"(smallest eigenvalue {w.min():.3g})",
                                            path=(*path, "matrix")) from None
                self.singular = True
        else:  # pragma: no cover - programming error
            raise ValueError(kind)

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def identity(cls, n_obs: int) -> ObservationCovariance:
        return cls("diagonal", n_obs, sigmas=np.ones(n_obs))

    # -- algebra ------------------------------------------------------------------------------
    def _require_regular(self) -> None:
        if self.singular:
            raise InvalidCovariance("the covariance of the observations is singular; this model "
                                    "needs a positive definite covariance", path=self.path)

    def apply(self, M: np.ndarray) -> np.ndarray:
        """Σ M for M with N rows."""
        if self.kind == "diagonal":
            return (self.sigmas ** 2).reshape(-1, *([1] * (M.ndim - 1))) * M
        if self.kind == "dense":
            return self.dense @ M
        return self._blockwise(self.blocks, M, _batched_multiply)

    def whiten(self, M: np.ndarray) -> np.ndarray:
        """L⁻¹ M with Σ = L Lᵀ (Cholesky): decorrelated, unit-variance rows."""
        self._require_regular()
        if self.kind == "diagonal":
            return M / self.sigmas.reshape(-1, *([1] * (M.ndim - 1)))
        if self.kind == "dense":
            return linalg.solve_triangular(self._chol_dense, M, lower=True, check_finite=False)
        return self._blockwise(self._chol_blocks, M, _batched_lower_solve)

    def color(self, M: np.ndarray) -> np.ndarray:
        """L M (the inverse of ``whiten``)."""
        self._require_regular()
        if self.kind == "diagonal":
            return M * self.sigmas.reshape(-1, *([1] * (M.ndim - 1)))
        if self.kind == "dense":
            return self._chol_dense @ M
        return self._blockwise(self._chol_blocks, M, _batched_multiply)

    def follows(self, groups: Groups) -> bool:
        """Whether this covariance can serve observations grouped as ``groups`` (blocks must
        follow the groups; the other forms fit any grouping)."""
        return self.kind != "blocks" or groups is self.groups or _same_groups(groups,
                                                                               self.groups)

    def unwhiten_transpose(self, M: np.ndarray) -> np.ndarray:
        """L⁻ᵀ M: with ``whiten`` this gives W M = L⁻ᵀ L⁻¹ M."""
        self._require_regular()
        if self.kind == "diagonal":
            return M / self.sigmas.reshape(-1, *([1] * (M.ndim - 1)))
        if self.kind == "dense":
            return linalg.solve_triangular(self._chol_dense, M, lower=True, trans="T",
                                           check_finite=False)
        return self._blockwise({d: np.swapaxes(L, -1, -2) for d, L in self._chol_blocks.items()},
                               M, _batched_lower_solve)

    def _blockwise(self, stacks: dict[int, np.ndarray], M: np.ndarray, op) -> np.ndarray:
        """Apply ``op(stack, rows)`` to the rows of M of each group, stacked by dimension."""
        out = np.empty_like(M, dtype=float)
        for d, S in stacks.items():
            idx = self.groups.by_dimension[d][1]
            out[idx] = op(S, M[idx])
        return out

    def weight(self, M: np.ndarray) -> np.ndarray:
        """W M = Σ⁻¹ M."""
        return self.unwhiten_transpose(self.whiten(M))

    def group_blocks(self, groups: Groups) -> dict[int, np.ndarray]:
        """Σ_ii for every group of ``groups``, stacked by group dimension."""
        out = {}
        for d, (_gids, idx) in groups.by_dimension.items():
            if self.kind == "diagonal":
                s2 = self.sigmas[idx] ** 2
                out[d] = s2[:, :, None] * np.eye(d)
            elif self.kind == "dense":
                out[d] = self.dense[idx[:, :, None], idx[:, None, :]]
            elif self.follows(groups):
                out[d] = self.blocks[d]
            else:
                raise InvalidInput("covariance blocks must follow the observation groups",
                                   path=self.path)
        return out

    def weight_group_blocks(self, groups: Groups) -> dict[int, np.ndarray]:
        """(Σ⁻¹)_ii for every group: the inverse of the block when Σ is block diagonal along
        the groups, the block of the inverse when Σ is a full matrix."""
        self._require_regular()
        if self.kind != "dense":
            return {d: 1.0 / S if d == 1 else np.linalg.inv(S)
                    for d, S in self.group_blocks(groups).items()}
        if self._weight_dense is None:
            self._weight_dense = linalg.cho_solve((self._chol_dense, True), np.eye(self.n_obs),
                                                  check_finite=False)
        W = self._weight_dense
        return {d: W[idx[:, :, None], idx[:, None, :]]
                for d, (_g, idx) in groups.by_dimension.items()}

    def subset(self, groups: Groups, keep) -> tuple[ObservationCovariance, Groups]:
        """Σ of the observations of the groups ``keep`` (group ids of ``groups``, in the order
        given) and those groups renumbered (``Groups.subset``): new observation k is the k-th
        smallest kept original index. Diagonal: the kept σ; blocks: the kept blocks; full
        matrix: the kept sub-matrix (cross-correlations among the kept observations stay)."""
        keep = np.asarray(keep, dtype=np.int64).reshape(-1)
        sub = groups.subset(keep)
        kept = [groups.members(int(g)) for g in keep]
        obs = np.sort(np.concatenate(kept)) if kept else np.zeros(0, dtype=np.int64)
        if self.kind == "diagonal":
            cov = ObservationCovariance("diagonal", obs.size, sigmas=self.sigmas[obs],
                                        allow_singular=self.singular, path=self.path)
        elif self.kind == "dense":
            cov = ObservationCovariance("dense", obs.size, dense=self.dense[np.ix_(obs, obs)],
                                        allow_singular=self.singular, path=self.path)
        else:
            if not self.follows(groups):
                raise InvalidInput("covariance blocks must follow the observation groups",
                                   path=self.path)
            position = np.empty(groups.n_groups, dtype=np.int64)
            for gids, _idx in self.groups.by_dimension.values():
                position[gids] = np.arange(gids.size)
            stacks = {d: self.blocks[d][position[keep[gids]]]
                      for d, (gids, _idx) in sub.by_dimension.items()}
            cov = ObservationCovariance("blocks", obs.size, blocks=stacks, groups=sub,
                                        allow_singular=self.singular, path=self.path)
        return cov, sub

    def scaled(self, factor: float) -> ObservationCovariance:
        """factor · Σ."""
        if self.kind == "diagonal":
            return ObservationCovariance("diagonal", self.n_obs, sigmas=self.sigmas * np.sqrt(
                factor), allow_singular=self.singular, path=self.path)
        if self.kind == "dense":
            return ObservationCovariance("dense", self.n_obs, dense=self.dense * factor,
                                         allow_singular=self.singular, path=self.path)
        return ObservationCovariance("blocks", self.n_obs, groups=self.groups,
                                     blocks={d: S * factor for d, S in self.blocks.items()},
                                     allow_singular=self.singular, path=self.path)


    def scaled_groups(self, groups: Groups, factors) -> ObservationCovariance:
        """Σ with the variances of every group g of ``groups`` multiplied by ``factors[g]``
        (> 0): D Σ D with D = diag(√factor of each observation's group), so cross-group
        correlations (full matrix) keep their correlation coefficients. What robust
        reweighting (factor 1/w) and variance components (factor σ_k²) do to Σ."""
        f = np.asarray(factors, dtype=float).reshape(-1)
        if f.size != groups.n_groups or groups.n_obs != self.n_obs:
            raise ValueError("one factor per group of a grouping of these observations")
        per_obs = np.empty(self.n_obs)
        for g_ids, idx in groups.by_dimension.values():
            per_obs[idx] = f[g_ids][:, None]
        root = np.sqrt(per_obs)
        if self.kind == "diagonal":
            return ObservationCovariance("diagonal", self.n_obs, sigmas=self.sigmas * root,
                                         allow_singular=self.singular, path=self.path)
        if self.kind == "dense":
            return ObservationCovariance("dense", self.n_obs,
                                         dense=self.dense * root[:, None] * root[None, :],
                                         allow_singular=self.singular, path=self.path)
        stacks = {}
        for d, (_g, idx) in self.groups.by_dimension.items():
            r = root[idx]
            stacks[d] = self.blocks[d] * r[:, :, None] * r[:, None, :]
        return ObservationCovariance("blocks", self.n_obs, groups=self.groups, blocks=stacks,
                                     allow_singular=self.singular, path=self.path)


def _same_groups(a: Groups, b: Groups | None) -> bool:
    return b is not None and a.n_groups == b.n_groups and np.array_equal(a.order, b.order) and \
        np.array_equal(a.offsets, b.offsets)


def _batched_multiply(S: np.ndarray, B: np.ndarray) -> np.ndarray:
    """S_g B_g for a stack of small matrices S_g (B_g: vectors or matrices)."""
    return np.einsum("gij,gj...->gi...", S, B)


def _batched_lower_solve(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve L_g X_g = B_g for a stack of small (triangular) L_g (B_g: vectors or matrices)."""
    if L.shape[-1] == 1:
        return B / L[:, 0, 0].reshape(-1, *([1] * (B.ndim - 1)))
    vec = B.ndim == 2
    X = np.linalg.solve(L, B[..., None] if vec else B)
    return X[..., 0] if vec else X


def covariance_or_sigma(covariance: ObservationCovariance | None, sigma: float | None,
                        n_obs: int) -> ObservationCovariance | None:
    """The ``sigma=`` shortcut of the public fitters: one standard deviation σ for all ``n_obs``
    observations (Σ = σ²I, ``build_covariance(n_obs, Groups(n_obs), sigma=σ)``) instead of a
    ``covariance``; without ``sigma`` the ``covariance`` as given. Both given: an error."""
    if sigma is None:
        return covariance
    if covariance is not None:
        raise InvalidInput("give covariance or sigma, not both", path=("sigma",))
    return build_covariance(n_obs, Groups(n_obs), sigma=sigma, path=())


def build_covariance(n_obs: int, groups: Groups, *, sigma: float | None = None,
                     sigmas: Sequence[float] | None = None, matrix=None,
                     blocks: Sequence | None = None, allow_singular: bool = False,
                     path: tuple = ("covariance",)) -> ObservationCovariance:
    """Σ from exactly one of ``sigma`` (same σ for all), ``sigmas`` (σ per observation),
    ``matrix`` (full N×N) or ``blocks`` (one d_g×d_g block per group, in group order).
    None of them: σ = 1."""
    given = [k for k, v in (("sigma", sigma), ("sigmas", sigmas), ("matrix", matrix),
                            ("blocks", blocks)) if v is not None]
    if len(given) > 1:
        raise InvalidInput(f"give exactly one of sigma, sigmas, matrix, blocks (got "
                           f"{', '.join(given)})", path=path)
    if not given:
        return ObservationCovariance.identity(n_obs)
    if sigma is not None:
        s = finite_array(sigma, (*path, "sigma"), "sigma")
        if s.ndim != 0:
            raise InvalidInput("sigma must be one number", path=(*path, "sigma"))
        if s <= 0 and not (allow_singular and s == 0):
            raise InvalidCovariance(f"sigma must be positive, got {float(s)}",
                                    path=(*path, "sigma"))
        return ObservationCovariance("diagonal", n_obs, sigmas=np.full(n_obs, float(s)),
                                     allow_singular=allow_singular, path=path)
    if sigmas is not None:
        s = finite_array(sigmas, (*path, "sigmas"), "sigmas")
        if s.shape != (n_obs,):
            raise InvalidInput(f"sigmas must have one entry per observation ({n_obs}), got "
                               f"shape {s.shape}", path=(*path, "sigmas"))
        return ObservationCovariance("diagonal", n_obs, sigmas=s, allow_singular=allow_singular,
                                     path=path)
    if matrix is not None:
        if n_obs > MAX_DENSE:
            raise ComputeLimitExceeded(f"a full covariance matrix is accepted for at most "
                                       f"{MAX_DENSE} observations (got {n_obs}); give blocks per"
                                       " group instead", path=(*path, "matrix"))
        M = finite_array(matrix, (*path, "matrix"), "covariance matrix")
        if M.shape != (n_obs, n_obs):
            raise InvalidInput(f"covariance matrix must be {n_obs}×{n_obs}, got shape {M.shape}",
                               path=(*path, "matrix"))
        return ObservationCovariance("dense", n_obs, dense=M, allow_singular=allow_singular,
                                     path=path)
    if len(blocks) != groups.n_groups:
        raise InvalidInput(f"blocks must have one matrix per group ({groups.n_groups}), got "
                           f"{len(blocks)}", path=(*path, "blocks"))
    stacks: dict[int, np.ndarray] = {}
    for d, (gids, _idx) in groups.by_dimension.items():
        if len(gids) == 0:          # no observations: nothing to stack (refused downstream)
            continue
        mats = []
        for g in gids:
            B = finite_array(blocks[g], (*path, "blocks", int(g)), "covariance block")
            if B.shape != (d, d):
                raise InvalidInput(f"block {int(g)} must be {d}×{d} (its group has {d} "
                                   f"observations), got shape {B.shape}",
                                   path=(*path, "blocks", int(g)))
            mats.append(B)
        stacks[d] = np.stack(mats)
    return ObservationCovariance("blocks", n_obs, blocks=stacks, groups=groups,
                                 allow_singular=allow_singular, path=path)

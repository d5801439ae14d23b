"""Observation groups: sets of observations tested together (Förstner ch. 6). The default is one
group per scalar observation. Groups partition the observations; per-group work is batched by
group dimension so that 10⁶ scalar groups cost array operations, not a Python loop."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import InvalidInput


class Groups:
    """A partition of ``n_obs`` observations into groups.

    ``order`` lists the observation indices group-major and ``offsets`` delimits the groups in
    it; ``by_dimension[d] = (group_ids, index_matrix)`` with ``index_matrix[j]`` the members of
    group ``group_ids[j]``, in the order given."""

    def __init__(self, n_obs: int, members: Sequence[Sequence[int]] | None = None,
                 path: tuple = ("groups",)) -> None:
        self.n_obs = int(n_obs)
        if members is None:
            self.scalar = True
            self.dimension = np.ones(n_obs, dtype=np.int64)
            self.order = np.arange(n_obs)
            self.offsets = np.arange(n_obs + 1)
            self.by_dimension = {1: (np.arange(n_obs), np.arange(n_obs).reshape(-1, 1))}
            return
        arrays = []
        for g, m in enumerate(members):
            a = np.asarray(m)
            if a.ndim != 1 or a.size == 0:
                raise InvalidInput(f"group {g} must be a non-empty list of observation indices",
                                   path=(*path, g))
            if not np.issubdtype(a.dtype, np.integer):
                raise InvalidInput(f"group {g} must contain integer observation indices",
                                   path=(*path, g))
            bad = (a < 0) | (a >= n_obs)
            if bad.any():
                k = int(np.argmax(bad))
                raise InvalidInput(f"observation index {int(a[k])} in group {g} is outside "
                                   f"0..{n_obs - 1}", path=(*path, g, k))
            arrays.append(a.astype(np.int64))
        flat = np.concatenate(arrays) if arrays else np.zeros(0, dtype=np.int64)
        owner = np.repeat(np.arange(len(arrays)), [a.size for a in arrays])
        counts = np.bincount(flat, minlength=n_obs)
        if (counts > 1).any():
            i = int(np.argmax(counts > 1))
            gs = owner[flat == i]
            k = int(np.flatnonzero(arrays[gs[1]] == i)[0])
            raise InvalidInput(f"observation {i} appears in group {int(gs[0])} and again in group "
                               f"{int(gs[1])}; groups must partition the observations",
                               path=(*path, int(gs[1]), k))
        missing = np.flatnonzero(counts == 0)
        if missing.size:
            raise InvalidInput(f"observations {missing[:10].tolist()} belong to no group; groups "
                               "must partition all observations", path=path)
        self.dimension = np.array([a.size for a in arrays], dtype=np.int64)
        self.order = np.concatenate(arrays) if arrays else np.zeros(0, dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.dimension)])
        self.scalar = bool(np.all(self.dimension == 1) and np.array_equal(self.order,
                                                                          np.arange(n_obs)))
        self.by_dimension = {}
        for d in np.unique(self.dimension):
            gids = np.flatnonzero(self.dimension == d)
            self.by_dimension[int(d)] = (gids, np.stack([arrays[g] for g in gids]))

    @classmethod
    def uniform(cls, n_groups: int, dimension: int) -> Groups:
        """Consecutive groups of equal size: group g holds observations g·d … g·d + d − 1."""
        if dimension == 1:
            return cls(n_groups)
        g = cls.__new__(cls)
        g.n_obs = n_groups * dimension
        g.scalar = False
        g.dimension = np.full(n_groups, dimension, dtype=np.int64)
        g.order = np.arange(g.n_obs)
        g.offsets = np.arange(0, g.n_obs + 1, dimension)
        g.by_dimension = {dimension: (np.arange(n_groups), g.order.reshape(n_groups, dimension))}
        return g

    @property
    def n_groups(self) -> int:
        return int(self.dimension.size)

    def members(self, g: int) -> np.ndarray:
        return self.order[self.offsets[g]:self.offsets[g + 1]]

    def members_list(self) -> list[list[int]]:
        return [self.members(g).tolist() for g in range(self.n_groups)]

    def subset(self, keep: np.ndarray) -> Groups:
        """The groups ``keep`` (group ids), renumbered over the observations they hold."""
        kept = [self.members(int(g)) for g in keep]
        old = np.concatenate(kept) if kept else np.zeros(0, dtype=np.int64)
        new_index = np.full(self.n_obs, -1, dtype=np.int64)
        new_index[np.sort(old)] = np.arange(old.size)
        return Groups(old.size, [new_index[m] for m in kept])

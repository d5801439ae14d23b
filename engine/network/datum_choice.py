"""The datum the request chooses for a free network: which coordinates enter the
minimum-norm condition (``datum.points``), and the relative pairs (``relative``) whose
covariance the answer reports."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import InvalidInput
from .inputs import DatumChoice, RelativePair
from .observations import NetworkModel, fixed_axes


def datum_coordinates(given: DatumChoice | None, model: NetworkModel
                      ) -> tuple[np.ndarray, bool]:
    """The coordinates of the minimum-norm datum (P×d bools; only free ones count) and
    whether the request chose them (``given``: the request's ``datum``): ``datum.points``
    items are a point name (every free axis of the point) or {"point": name, "axes": [...]}
    (only those axes)."""
    if given is None:
        return model.pcol >= 0, False
    index = {n: i for i, n in enumerate(model.names)}
    out = np.zeros(model.pcol.shape, dtype=bool)
    seen = set()
    for k, item in enumerate(given.points):
        path = ("datum", "points", k)
        nm, axes = item.point, item.axes
        if item.as_object:
            path = (*path, "point")
        if nm not in index:
            raise InvalidInput(f"unknown point {nm!r}", path=path)
        if nm in seen:
            raise InvalidInput("a datum point is named twice", path=("datum", "points"))
        seen.add(nm)
        p = index[nm]
        if axes is None:
            out[p] = True
        else:
            want = fixed_axes(axes, model.dim, ("datum", "points", k, "axes"))
            if not want.any():
                raise InvalidInput("a datum point needs at least one axis",
                                   path=("datum", "points", k, "axes"))
            if np.any(want & (model.pcol[p] < 0)):
                raise InvalidInput(f"point '{nm}': a fixed axis cannot be in the datum",
                                   path=("datum", "points", k, "axes"))
            out[p] = want
    if not seen:
        raise InvalidInput("datum.points must name at least one point", path=("datum", "points"))
    return out & (model.pcol >= 0), True


def relative_pairs(relative: Sequence[RelativePair], model: NetworkModel
                   ) -> list[tuple[int, int]]:
    """The point indices of the request's ``relative`` pairs, checked against the model."""
    index = {n: i for i, n in enumerate(model.names)}
    out = []
    for k, pair in enumerate(relative):
        ij = []
        for c, nm in enumerate((pair.from_, pair.to)):
            if nm not in index:
                raise InvalidInput(f"unknown point {nm!r}", path=("relative", k, c))
            ij.append(index[nm])
        if ij[0] == ij[1]:
            raise InvalidInput("a relative pair needs two different points",
                               path=("relative", k, 1))
        out.append((ij[0], ij[1]))
    return out

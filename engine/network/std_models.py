"""The stated covariance of a block of observations without their own ``std`` /
``covariance``: the request's std models (a + b·distance for lengths, a + b/distance for
angles, ``std_models``)."""

from __future__ import annotations

import numpy as np

from ..errors import InvalidCovariance
from .equations import Block
from .inputs import StdModel


def block_covariance(b: Block, need: np.ndarray, distance: np.ndarray | None, X0: np.ndarray,
                     dim: int, unit: float, model: StdModel) -> None:
    """Covariances (internal units) of the observations ``need`` of block ``b`` from the std
    model (``NetworkInput.std_models``, checked). Lengths σ = a + b·d, angles σ = a + b/d (a in
    angle_unit, b a length, b/d in radians); d is the observed distance (distances), the
    horizontal distance of the approximate coordinates (height differences in 3D; in 1D the
    observation's optional 'distance', else 0), the horizontal distance (directions,
    azimuths), the slope distance (zenith angles); for an angle 1/d = √(1/d₁² + 1/d₂²) of
    its two legs."""
    a, bb = model.a, model.b

    def hz(c1, c2):
        D = X0[b.pts[c2]] - X0[b.pts[c1]]
        return np.hypot(D[:, 0], D[:, 1])

    if b.kind in ("distance", "slope_distance"):
        sig = a + bb * np.abs(b.value[:, 0])
    elif b.kind == "height_difference":
        d = hz("from", "to") if dim == 3 else np.where(np.isnan(distance), 0.0, distance)
        sig = a + bb * np.abs(d)
    elif b.kind == "direction":
        sig = a * unit + bb / hz("station", "to")
    elif b.kind == "azimuth":
        sig = a * unit + bb / hz("from", "to")
    elif b.kind == "angle":
        sig = a * unit + bb * np.sqrt(1 / hz("station", "from") ** 2 + 1 / hz("station", "to")
                                      ** 2)
    else:  # zenith_angle
        D = X0[b.pts["to"]] - X0[b.pts["from"]]
        D[:, -1] += b.dh
        sig = a * unit + bb / np.sqrt((D ** 2).sum(axis=1))
    bad = need & ~(sig > 0)
    if bad.any():
        k = int(np.argmax(bad))
        raise InvalidCovariance(f"the std model of {b.kind} gives σ = {sig[k]:.3g} for "
                                f"observation {int(b.obs[k])}; it must be positive",
                                path=("observations", int(b.obs[k]), "std"))
    b.cov[need, 0, 0] = sig[need] ** 2

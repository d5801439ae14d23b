"""The estimate from plane pairs beside (or instead of) point pairs: ``fit_transform3d``,
one Gauss–Helmert estimate over the point-pair and the plane-pair observation blocks."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...covariance import ObservationCovariance
from ...errors import InvalidInput
from ...gauss_helmert import fit_gauss_helmert_blocks
from ...groups import Groups
from ...observation_block import ObservationBlock
from ...priors import ParameterPrior
from ...result import EstimationResult, TestOptions
from ..base import as_points, present
from ..transforms_common import (
    TransformModel,
    covariance_blocks,
    direct_weights,
    fit_transform,
    pair_block,
    pair_covariance,
    rms_scale,
    transfer_block,
    transform_geometry,
)
from .models import Affine3D, _Orientation3D
from .plane_constraints import (
    AFFINE_PLANE_REPRESENTATION,
    PLANE_REPRESENTATION,
    AffinePlaneConstraints,
    PlaneConstraints,
)
from .plane_start import affine_plane_start, plane_start
from .planes import as_planes, plane_covariance_blocks


def _tangent_covariance(model, x: np.ndarray, blocks, Ys) -> np.ndarray:
    """N⁻¹ of the tangent corrections of the centred parameters at the estimate, summed over the
    observation blocks: N = Σ X_iᵀ (B_i Σ_i B_iᵀ)⁻¹ X_i."""
    amb = model.inner_space().ambient_jacobian(x)
    N = 0.0
    for b, Y in zip(blocks, Ys, strict=True):
        X = b.jacobian_x(x, Y) @ amb
        B = b.jacobian_y(x, Y)
        S = b.covariance.group_blocks(Groups.uniform(*Y.shape))[Y.shape[1]]
        N = N + np.einsum("iau,iab,ibv->uv", X, np.linalg.inv(B @ S @ np.swapaxes(B, 1, 2)), X)
    C = np.linalg.inv(N)
    return 0.5 * (C + C.T)


def plane_pair_block(model: TransformModel, As: np.ndarray, At: np.ndarray, Cs: np.ndarray,
                     Ct: np.ndarray) -> ObservationBlock:
    """The Gauss–Helmert block of the plane pairs (``as_planes`` I×4 each, covariances from
    ``plane_covariance_blocks``): observations [n_s, d_s, n_t, d_t] (I×8) with the 8×8 blocks
    diag(Cs_i, Ct_i) and three constraints per pair (``PlaneConstraints``, for an affinity
    ``AffinePlaneConstraints``) in the centred coordinates ``model.m_s``, ``model.m_t``."""
    Lp = np.c_[As, At]
    Bp = np.zeros((len(As), 8, 8))
    Bp[:, :4, :4] = Cs
    Bp[:, 4:, 4:] = Ct
    affine = isinstance(model, Affine3D)
    pc = AffinePlaneConstraints(model, Lp) if affine else PlaneConstraints(model, Lp)
    return ObservationBlock(
        pc.constraint, pc.jacobian_x, pc.jacobian_y, Lp,
        ObservationCovariance("blocks", Lp.size, blocks={8: Bp},
                              groups=Groups.uniform(len(Lp), 8), allow_singular=True,
                              path=("planes",)), ("planes",))


def fit_transform3d(model: TransformModel, source, target,
                    source_covariance: ObservationCovariance | None = None,
                    target_covariance: ObservationCovariance | None = None, *,
                    planes_source=None, planes_target=None, planes_source_covariance=None,
                    planes_target_covariance=None, transfer=None,
                    transfer_covariance: ObservationCovariance | None = None,
                    options: TestOptions | None = None,
                    parameters_of_interest: Sequence[str | int] | None = None,
                    max_iterations: int = 100, tolerance: float = 1e-8) -> EstimationResult:
    """``fit_transform`` with plane pairs beside (or instead of) point pairs. Without planes it
    is ``fit_transform``. With planes (rigid, similarity, affine): one Gauss–Helmert estimate
    over two observation blocks (``fit_gauss_helmert_blocks``): the point pairs [s_i, t_i] (3
    constraints, as in ``fit_transform``) and the plane pairs [n_s, d_s, n_t, d_t]
    (``PlaneConstraints``, for an affinity ``AffinePlaneConstraints``); groups, fitted values
    and residuals list the points first, then the planes. ``planes_source_covariance``
    (I, 4, 4) with zero blocks for fixed source planes (``None``: all fixed);
    ``planes_target_covariance`` (I, 4, 4) is required."""
    if planes_source is None:
        return fit_transform(model, source, target, source_covariance, target_covariance,
                             transfer=transfer, transfer_covariance=transfer_covariance,
                             options=options, parameters_of_interest=parameters_of_interest,
                             max_iterations=max_iterations, tolerance=tolerance)
    inputs = plane_pair_inputs(model, source, target, source_covariance, target_covariance,
                               planes_source, planes_target, planes_source_covariance,
                               planes_target_covariance, transfer, transfer_covariance)
    return fit_plane_pairs(model, *inputs, source_observed=source_covariance is not None,
                           transfer=transfer, transfer_covariance=transfer_covariance,
                           options=options, parameters_of_interest=parameters_of_interest,
                           max_iterations=max_iterations, tolerance=tolerance)


def plane_pair_inputs(model: TransformModel, source, target, source_covariance,
                      target_covariance, planes_source, planes_target,
                      planes_source_covariance, planes_target_covariance, transfer,
                      transfer_covariance) -> tuple[np.ndarray, ...]:
    """The checked inputs of ``fit_plane_pairs``: points S, T (n×3) with their 3×3 blocks Ss
    (zero: fixed), St, and planes As, At (m×4) with their projected 4×4 blocks Cs, Ct."""
    affine = isinstance(model, Affine3D)
    if not affine and not isinstance(model, _Orientation3D):
        raise InvalidInput(f"plane pairs are supported for rigid, similarity and affine "
                           f"transformations, not {model.kind}", path=("planes",))
    As = as_planes(planes_source, ("planes", "source"))
    At = as_planes(planes_target, ("planes", "target"))
    if len(As) != len(At) or len(As) == 0:
        raise InvalidInput("planes need a source and a target plane each", path=("planes",))
    if planes_target_covariance is None:
        raise InvalidInput("plane pairs need target_covariance", path=("planes",))
    Cs = plane_covariance_blocks(planes_source_covariance, As, ("planes", "source_covariance"))
    Ct = plane_covariance_blocks(planes_target_covariance, At, ("planes", "target_covariance"))
    if transfer is None and transfer_covariance is not None:
        raise InvalidInput("transfer_covariance needs transfer points",
                           path=("transfer_covariance",))
    empty = np.zeros((0, 3))
    S = empty if source is None or len(source) == 0 else as_points(source, 3, ("source",))
    T = empty if target is None or len(target) == 0 else as_points(target, 3, ("target",))
    if len(S) != len(T):
        raise InvalidInput(f"source and target must have the same number of points (got "
                           f"{len(S)} and {len(T)})", path=("target",))
    n = len(S)
    Ss = covariance_blocks(source_covariance, n, 3, 0.0, ("source_covariance",))
    St = covariance_blocks(target_covariance, n, 3, 1.0, ("target_covariance",))
    return S, T, Ss, St, As, At, Cs, Ct


def fit_plane_pairs(model: TransformModel, S: np.ndarray, T: np.ndarray, Ss: np.ndarray,
                    St: np.ndarray, As: np.ndarray, At: np.ndarray, Cs: np.ndarray,
                    Ct: np.ndarray, *, source_observed: bool, transfer=None,
                    transfer_covariance: ObservationCovariance | None = None,
                    options: TestOptions | None = None,
                    parameters_of_interest: Sequence[str | int] | None = None,
                    max_iterations: int = 100, tolerance: float = 1e-8,
                    priors: ParameterPrior | None = None) -> EstimationResult:
    """The estimate of ``fit_transform3d`` with planes from the checked inputs of
    ``plane_pair_inputs`` (a strategy's subsets and rescaled blocks); ``priors``: a prior on
    some parameters, one more group after the planes (``engine.priors``)."""
    affine = isinstance(model, Affine3D)
    n = len(S)
    alpha = (options or TestOptions()).alpha
    # centring: the points' centroids, or for planes alone the least-squares point of the planes
    if n:
        model.m_s, model.m_t = S.mean(axis=0), T.mean(axis=0)
    else:
        model.m_s = np.linalg.lstsq(As[:, :3], As[:, 3], rcond=None)[0]
        model.m_t = np.linalg.lstsq(At[:, :3], At[:, 3], rcond=None)[0]
    ms, mt = model.m_s, model.m_t
    lam0 = rms_scale(S, T) if n > 1 else 1.0
    w = direct_weights(Ss, St, lam0) if n else np.zeros(0)
    var_n = (np.einsum("ijj->i", Cs[:, :3, :3]) + np.einsum("ijj->i", Ct[:, :3, :3])) / 2
    var_d = Ct[:, 3, 3] + lam0 ** 2 * Cs[:, 3, 3]

    def inverse(v):
        out = np.zeros(len(v))
        out[v > 0] = 1.0 / v[v > 0]
        out[v <= 0] = out.max() if (v > 0).any() else 1.0
        return out

    Asc = np.c_[As[:, :3], As[:, 3] - As[:, :3] @ ms]
    Atc = np.c_[At[:, :3], At[:, 3] - At[:, :3] @ mt]
    length = max(float(np.max(np.abs(S), initial=0.0)), float(np.max(np.abs(As[:, 3]))),
                 float(np.max(np.abs(ms))), 1e-300)
    if affine:
        x0 = affine_plane_start(S - ms, T - mt, w, Asc, Atc, inverse(var_n), inverse(var_d),
                                max(length, float(np.max(np.abs(T), initial=0.0)),
                                    float(np.max(np.abs(At[:, 3]))), float(np.max(np.abs(mt)))))
    else:
        x0 = plane_start(model, S - ms, T - mt, w, Asc, Atc, inverse(var_n), inverse(var_d),
                         alpha, length)

    blocks = []
    if n:
        blocks.append(pair_block(model, S, T, pair_covariance(Ss, St), ("source",)))
    blocks.append(plane_pair_block(model, As, At, Cs, Ct))
    result = fit_gauss_helmert_blocks(
        blocks, x0, space=model.space(), parameter_names=list(model.parameter_names),
        parameters_of_interest=parameters_of_interest, options=options,
        max_iterations=max_iterations, tolerance=tolerance, priors=priors)
    x = result.extras["ambient_parameters"]
    geometry = present(model.geometry(x, result), result)
    Ys = ([result.fitted[:6 * n].reshape(n, 6)] if n else []) + [
        result.fitted[6 * n:].reshape(-1, 8)]
    if transfer is not None:
        Pq = as_points(transfer, 3, ("transfer",))
        Cp = None if transfer_covariance is None else covariance_blocks(
            transfer_covariance, len(Pq), 3, 0.0, ("transfer_covariance",))
        geometry["transfer"] = transfer_block(model, x, result,
                                               _tangent_covariance(model, x, blocks, Ys), Pq, Cp)
    result.geometry = transform_geometry(
        model, blocks=geometry, start=model.report(model.inner_space().normalise(x0)),
        source_observed=source_observed, observation_blocks=(
        {"name": "point pairs", "groups": n, "values": ["sx", "sy", "sz", "tx", "ty", "tz"],
         "constraints": 3},
        {"name": "plane pairs", "groups": len(As),
         "values": ["nsx", "nsy", "nsz", "ds", "ntx", "nty", "ntz", "dt"], "constraints": 3,
         "representation": AFFINE_PLANE_REPRESENTATION if affine else PLANE_REPRESENTATION}))
    return result

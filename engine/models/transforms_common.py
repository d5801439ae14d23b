"""Transformations estimated from point pairs (source_i, target_i): what the 2-D and 3-D models
share (Förstner ch. 6.4–6.5, 18.6; Horn 6.6 corrected).

Every pair is one observation group of 2d values [source_i, target_i] with the d constraints

    g_i(x, s_i, t_i) = T(x; s_i) − t_i = 0.

Both point sets may be observed (Gauss–Helmert). Without a source covariance the source block
of every group gets zero covariance: the source is held fixed, and the Gauss–Helmert iteration
then gives exactly the Gauss–Markov estimate t_i + v_i = T(x; s_i) (Förstner 6.5.2; with this sign
of g the constraint residuals v_g are the target residuals of the Gauss–Markov model, so the
estimated errors keep their Gauss–Markov sign; tests/test_seed_similarity.py uses the opposite
sign and has to flip them).

The estimation runs in centred coordinates (``TransformModel``): the constraints stay free of
cancellation and the iteration converges also for far-off coordinates (UTM with millimetres),
where the shared Gauss–Helmert convergence test would otherwise never see the fitted
observations settle below rounding.

The direct (start) solutions are weighted Procrustes solutions (Kabsch / Umeyama, with the
determinant correction) or linear least squares; a configuration that needs a reflection is a
``DegenerateConfiguration``, never a silently returned det −1 matrix."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from ..covariance import ObservationCovariance
from ..errors import DegenerateConfiguration, InvalidInput
from ..gauss_helmert import fit_gauss_helmert_blocks
from ..geometry import ModelGeometry, PointsBlock
from ..groups import Groups
from ..manifolds import ParameterSpace
from ..observation_block import ObservationBlock
from ..result import EstimationResult, TestOptions
from .base import GeometryBlock, as_points, present


@dataclass(frozen=True)
class TransformGeometry(ModelGeometry):
    """A transformation's estimate: its representations (the kind's own block, ``matrix``,
    for 3-D ``quaternion`` and ``rotation_vector``, for a homography ``homography`` and
    ``homography_h33``, and ``transfer``: the given transfer points mapped with their
    covariance); ``transformation``: which one (e.g. "similarity transformation (2-D)");
    ``start``: the direct solution; ``source_observed``: whether the source points had a
    covariance; ``observation_blocks``: the kinds of observation (point and plane pairs)."""

    start: np.ndarray
    transformation: str
    source_observed: bool
    observation_blocks: tuple[dict, ...] | None = None


@dataclass(frozen=True)
class Transform2dGeometry(TransformGeometry):
    model = "transform2d"
    block_names = ("rigid", "similarity", "matrix", "homography", "homography_h33", "transfer")


@dataclass(frozen=True)
class Transform3dGeometry(TransformGeometry):
    model = "transform3d"
    block_names = ("rigid", "similarity", "quaternion", "rotation_vector", "matrix", "transfer")


def transform_geometry(model: TransformModel, **members) -> TransformGeometry:
    """The geometry dataclass of ``model``'s dimension."""
    return (Transform2dGeometry if model.dim == 2 else Transform3dGeometry)(
        transformation=model.name, parameter_representation=model.representation, **members)

DEGENERATE_RTOL = 1e-9       # relative singular value below which a point set has lost a dimension


class TransformModel:
    """A transformation t = T(x; s) of d-dimensional points.

    The estimation runs in centred coordinates s' = s − m_s, t' = t − m_t (m the centroids of
    the observed point sets, fixed constants set by ``fit_transform``): the ambient parameters
    x describe t' = T'(x; s'), which keeps the constraints free of cancellation and the normal
    equations well conditioned for far-off coordinates (e.g. UTM), while the reported
    parameters (``report``) are those of the transformation in the given coordinates, with
    the covariance propagated through ``report_jacobian`` (∂report/∂tangent corrections).

    Subclasses set ``kind``, ``dim``, ``min_pairs``, ``parameter_names`` (report coordinates),
    ``representation`` and implement ``inner_space`` (the manifold of x), ``initial`` (the
    direct solution from centred points, raising ``DegenerateConfiguration``), ``apply``,
    ``jacobian_x`` (w.r.t. the ambient x), ``jacobian_p`` (w.r.t. the centred source point),
    ``report``, ``report_jacobian`` and ``geometry`` (Jacobians w.r.t. the report
    coordinates)."""

    kind = "transformation"
    dim = 2
    min_pairs = 1
    parameter_names: tuple[str, ...] = ()
    representation = ""

    def __init__(self) -> None:
        self.m_s = np.zeros(self.dim)
        self.m_t = np.zeros(self.dim)

    @property
    def name(self) -> str:
        return f"{self.kind} transformation ({self.dim}-D)"

    def inner_space(self) -> ParameterSpace:
        return ParameterSpace.euclidean_space(len(self.parameter_names))

    def initial(self, source: np.ndarray, target: np.ndarray, weights: np.ndarray,
                alpha: float) -> np.ndarray:
        raise NotImplementedError

    def apply(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """T'(x; p') in centred coordinates."""
        raise NotImplementedError

    def jacobian_x(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def jacobian_p(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def report(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def report_jacobian(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def geometry(self, x: np.ndarray, result: EstimationResult) -> list[GeometryBlock]:
        return []

    def fit_fixed_source(self, source: np.ndarray, target: np.ndarray, target_blocks: np.ndarray,
                         start: np.ndarray, **kwargs) -> EstimationResult | None:
        """The estimate with the source fixed by a model's own specialised iteration (the
        same result as the general Gauss–Helmert fit), or ``None``: the general fit runs."""
        return None

    # -- derived ------------------------------------------------------------------------------
    def space(self) -> ParameterSpace:
        return ParameterSpace([_Reported(self)])

    def transform(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """T(x; p) in the given coordinates."""
        return self.apply(x, P - self.m_s) + self.m_t

    def tangent_jacobian(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """∂T(x; p)/∂δ (tangent corrections of the centred parameters), (m, d, tangent)."""
        return self.jacobian_x(x, P - self.m_s) @ self.inner_space().ambient_jacobian(x)


class _Reported:
    """The model's ambient manifold, reported as the parameters in the given coordinates."""

    def __init__(self, model: TransformModel) -> None:
        self.model = model
        self.inner = model.inner_space()
        self.size = self.inner.size
        self.tangent_size = self.inner.tangent_size
        self.report_size = len(model.parameter_names)

    def normalise(self, x: np.ndarray) -> np.ndarray:
        return self.inner.normalise(x)

    def plus(self, x: np.ndarray, delta: np.ndarray) -> np.ndarray:
        return self.inner.plus(x, delta)

    def ambient_jacobian(self, x: np.ndarray) -> np.ndarray:
        return self.inner.ambient_jacobian(x)

    def report_values(self, x: np.ndarray) -> np.ndarray:
        return self.model.report(x)

    def report_jacobian(self, x: np.ndarray) -> np.ndarray:
        return self.model.report_jacobian(x)


# -- input ---------------------------------------------------------------------------------------
def as_pairs(source, target, dim: int) -> tuple[np.ndarray, np.ndarray]:
    S = as_points(source, dim, ("source",))
    T = as_points(target, dim, ("target",))
    if len(S) != len(T):
        raise InvalidInput(f"source and target must have the same number of points (got "
                           f"{len(S)} and {len(T)})", path=("target",))
    return S, T


def covariance_blocks(cov: ObservationCovariance | None, n: int, dim: int, default: float,
                      path: tuple) -> np.ndarray:
    """The d×d blocks (n, d, d) of a point covariance; ``None``: ``default``·I."""
    if cov is None:
        return np.broadcast_to(default * np.eye(dim), (n, dim, dim)).copy()
    if cov.n_obs != n * dim:
        raise InvalidInput(f"the covariance is for {cov.n_obs} coordinates, the points have "
                           f"{n * dim}", path=path)
    return np.array(cov.group_blocks(Groups.uniform(n, dim))[dim], dtype=float)


def pair_covariance(S_src: np.ndarray, S_tgt: np.ndarray) -> ObservationCovariance:
    """Blocks diag(Σ_s,i, Σ_t,i) of the groups [s_i, t_i] (2d values each)."""
    n, d, _ = S_tgt.shape
    B = np.zeros((n, 2 * d, 2 * d))
    B[:, :d, :d] = S_src
    B[:, d:, d:] = S_tgt
    return ObservationCovariance("blocks", n * 2 * d, blocks={2 * d: B},
                                 groups=Groups.uniform(n, 2 * d), allow_singular=True,
                                 path=("target_covariance",))


def direct_weights(S_src: np.ndarray, S_tgt: np.ndarray, scale: float) -> np.ndarray:
    """Scalar weights 1 / (mean variance of t_i + scale²·mean variance of s_i) for the direct
    solutions (absolute: 1/σ² when the covariance is isotropic, so that Ω differences of the
    direct solutions are χ² quantities); zero variances get the largest weight seen."""
    d = S_tgt.shape[1]
    var = (np.einsum("ijj->i", S_tgt) + scale ** 2 * np.einsum("ijj->i", S_src)) / d
    pos = var > 0
    w = np.zeros(len(var))
    w[pos] = 1.0 / var[pos]
    w[~pos] = w[pos].max() if pos.any() else 1.0
    return w


def rms_scale(source: np.ndarray, target: np.ndarray) -> float:
    """Rough scale factor |t − t̄| / |s − s̄| (rms), 1 when undefined."""
    a = np.sqrt(np.mean(np.sum((source - source.mean(axis=0)) ** 2, axis=1)))
    b = np.sqrt(np.mean(np.sum((target - target.mean(axis=0)) ** 2, axis=1)))
    return float(b / a) if a > 0 and b > 0 else 1.0


# -- degeneracies ---------------------------------------------------------------------------------
def spread_rank(P: np.ndarray, w: np.ndarray) -> tuple[int, np.ndarray]:
    """Number of dimensions spanned by the (weighted, centred) points and the singular values;
    a dimension counts when its singular value exceeds DEGENERATE_RTOL of the largest
    coordinate magnitude."""
    m = w @ P / w.sum()
    sv = np.linalg.svd(np.sqrt(w / w.mean())[:, None] * (P - m), compute_uv=False)
    ref = max(float(np.max(np.abs(P))), 1e-300) * np.sqrt(len(P))
    return int(np.sum(sv > DEGENERATE_RTOL * ref)), sv


def check_spread(P: np.ndarray, w: np.ndarray, need: int, which: str, kind: str,
                 consequence: str, path: tuple) -> None:
    """``DegenerateConfiguration`` when the points span fewer than ``need`` dimensions:
    coincident (0), collinear (1), coplanar (2)."""
    rank, _ = spread_rank(P, w)
    if rank >= need:
        return
    shape = {0: "coincide", 1: "are collinear", 2: "are coplanar"}[rank]
    raise DegenerateConfiguration(f"the {which} points {shape}: {consequence} (a {kind} "
                                  "transformation needs points spanning "
                                  f"{['a point', 'a line', 'a plane', 'space'][need]})",
                                  path=path)


def check_count(model: TransformModel, n: int) -> None:
    if n < model.min_pairs:
        raise DegenerateConfiguration(
            f"too few point pairs: a {model.kind} transformation in {model.dim}-D has "
            f"{len(model.parameter_names) if model.kind != 'homography' else 8} degrees of "
            f"freedom and needs at least {model.min_pairs} pairs, got {n}", path=("source",))


# -- direct solutions -----------------------------------------------------------------------------
def procrustes(source: np.ndarray, target: np.ndarray, w: np.ndarray, *, scale: bool,
               alpha: float = 0.001) -> tuple[np.ndarray, float, np.ndarray]:
    """Weighted Kabsch (``scale=False``) / Umeyama (``scale=True``) solution of
    t_i ≈ λ R s_i + τ with det R = +1 (the determinant correction: the smallest singular
    direction of C = Σ w_i t̃_i s̃_iᵀ gets the sign of det(U Vᵀ)). Returns (R, λ, τ).

    If the best orthogonal matrix is a reflection (det(U Vᵀ) < 0) and the correction costs
    ΔΩ = 4σ_d (rigid) or 4σ_d(σ_1 + … + σ_{d−1}) / Σ w_i|s̃_i|² (similarity) more than the
    (1 − α) quantile of χ²₁, the data call for a mirror image: ``DegenerateConfiguration``."""
    d = source.shape[1]
    ms, mt = w @ source / w.sum(), w @ target / w.sum()
    P, Q = source - ms, target - mt
    C = (Q * w[:, None]).T @ P
    U, sv, Vt = np.linalg.svd(C)
    sign = 1.0 if np.linalg.det(U @ Vt) >= 0 else -1.0
    D = np.ones(d)
    D[-1] = sign
    R = (U * D) @ Vt
    varp = float(w @ np.sum(P * P, axis=1))
    lam = float(sv @ D / varp) if scale else 1.0
    if sign < 0:
        d_omega = 4 * sv[-1] if not scale else 4 * sv[-1] * sv[:-1].sum() / varp
        if d_omega > stats.chi2.isf(alpha, 1):
            raise DegenerateConfiguration(
                "a reflection is needed: the target is (nearly) a mirror image of the source, "
                "the best orthogonal matrix has determinant −1 and the best rotation fits "
                f"worse by ΔΩ = {d_omega:.4g} (χ²₁ critical value "
                f"{stats.chi2.isf(alpha, 1):.4g}); a {'similarity' if scale else 'rigid'} "
                "transformation cannot mirror — swap one axis or fit an affine transformation",
                path=("target",))
    return R, lam, mt - lam * R @ ms


def weighted_linear(design: np.ndarray, rhs: np.ndarray, w: np.ndarray) -> np.ndarray:
    """argmin Σ_i w_i |A_i x − b_i|² for stacked (n, d, U) designs and (n, d) right sides."""
    sw = np.sqrt(w)[:, None, None]
    A = (sw * design).reshape(-1, design.shape[-1])
    b = (sw[..., 0] * rhs).ravel()
    return np.linalg.lstsq(A, b, rcond=None)[0]


# -- fitting --------------------------------------------------------------------------------------
def tangent_covariance(model: TransformModel, x: np.ndarray, Y: np.ndarray,
                       blocks: np.ndarray) -> np.ndarray:
    """N⁻¹ of the tangent corrections of the centred parameters, relinearised at the estimate
    (x̂, fitted pairs Y): N = Σ_i X_iᵀ (B_i Σ_i B_iᵀ)⁻¹ X_i. In centred coordinates this stays
    accurate where the covariance of the parameters in far-off given coordinates (e.g. a
    translation at the UTM origin) would lose digits by cancellation when propagated."""
    d = model.dim
    S = Y[:, :d]
    X = model.tangent_jacobian(x, S)
    Jp = model.jacobian_p(x, S - model.m_s)
    B = np.concatenate([Jp, -np.broadcast_to(np.eye(d), Jp.shape)], axis=2)
    Sgg = B @ blocks @ np.swapaxes(B, 1, 2)
    N = np.einsum("iau,iab,ibv->uv", X, np.linalg.inv(Sgg), X)
    C = np.linalg.inv(N)
    return 0.5 * (C + C.T)


def transfer_block(model: TransformModel, x: np.ndarray, result: EstimationResult,
                    tangent_cov: np.ndarray, points: np.ndarray,
                    cov_blocks: np.ndarray | None) -> PointsBlock:
    """T(x̂; p_j) with Σ_q = J_δ Σ_δδ J_δᵀ + J_p Σ_pp J_pᵀ per point (first order, in the
    tangent space of the centred parameters; the empirical version scales both terms by
    σ̂0²)."""
    d = model.dim
    q = model.transform(x, points)
    Jx = model.tangent_jacobian(x, points)
    C = np.einsum("iau,uv,ibv->iab", Jx, tangent_cov, Jx)
    if cov_blocks is not None:
        Jp = model.jacobian_p(x, points - model.m_s)
        C = C + Jp @ cov_blocks @ np.swapaxes(Jp, 1, 2)
    C = 0.5 * (C + np.swapaxes(C, 1, 2))
    vf = result.variance_factor.estimate
    Ce = None if vf is None else C * vf
    std = np.sqrt(np.clip(np.einsum("ijj->ij", C), 0, None))
    axes = ["x", "y", "z"][:d]
    return PointsBlock(
        points=q,
        std=std,
        std_empirical=None if Ce is None else std * np.sqrt(vf),
        covariance=C,
        covariance_empirical=Ce,
        order=tuple(axes),
        representation=(
            "the given transfer points mapped by the estimated transformation, one entry per "
            f"point with coordinates [{', '.join(axes)}] and a {d}×{d} covariance block each: "
            "the uncertainty of the estimated transformation"
            + (" plus that of the given point (its stated covariance)" if cov_blocks is not None
               else " (the points themselves taken as exact)")
            + "; first-order propagation; the empirical blocks scale every term by σ̂0²"))


def pair_inputs(model: TransformModel, source, target,
                source_covariance: ObservationCovariance | None,
                target_covariance: ObservationCovariance | None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The pairs (source, target: n×d each, enough of them for ``model``) and their d×d
    covariance blocks (source default 0: fixed; target default σ = 1)."""
    d = model.dim
    S, T = as_pairs(source, target, d)
    n = len(S)
    check_count(model, n)
    Ss = covariance_blocks(source_covariance, n, d, 0.0, ("source_covariance",))
    St = covariance_blocks(target_covariance, n, d, 1.0, ("target_covariance",))
    return S, T, Ss, St


def pair_block(model: TransformModel, S: np.ndarray, T: np.ndarray,
               covariance: ObservationCovariance, path: tuple = ("observed",)
               ) -> ObservationBlock:
    """The Gauss–Helmert block of the pairs, one group [s_i, t_i] each, in the model's centred
    coordinates (``model.m_s``, ``model.m_t``): T(x; s − m_s) − (t − m_t) = 0."""
    d = model.dim
    ms, mt = model.m_s, model.m_t

    def constraint(x, Y):
        return model.apply(x, Y[:, :d] - ms) - (Y[:, d:] - mt)

    def jac_x(x, Y):
        return model.jacobian_x(x, Y[:, :d] - ms)

    def jac_y(x, Y):
        Jp = model.jacobian_p(x, Y[:, :d] - ms)
        out = np.empty((*Jp.shape[:2], 2 * d))     # [∂T/∂s, −I]
        out[:, :, :d] = Jp
        out[:, :, d:] = -np.eye(d)
        return out

    return ObservationBlock(constraint, jac_x, jac_y, np.c_[S, T], covariance, path)


def fit_transform(model: TransformModel, source, target,
                  source_covariance: ObservationCovariance | None = None,
                  target_covariance: ObservationCovariance | None = None, *,
                  transfer=None, transfer_covariance: ObservationCovariance | None = None,
                  options: TestOptions | None = None,
                  parameters_of_interest: Sequence[str | int] | None = None,
                  max_iterations: int = 100, tolerance: float = 1e-8) -> EstimationResult:
    """Rigorous estimate of ``model`` from the pairs (source_i, target_i): Gauss–Helmert with
    one group [s_i, t_i] per pair; without ``source_covariance`` the source is fixed (this is
    the Gauss–Markov estimate, Förstner 6.5.2). ``target_covariance`` defaults to σ = 1.
    ``transfer`` points (with an optional covariance) are mapped with their covariance into
    ``geometry["transfer"]``."""
    d = model.dim
    if transfer is None and transfer_covariance is not None:
        raise InvalidInput("transfer_covariance needs transfer points", path=(
            "transfer_covariance",))
    S, T, Ss, St = pair_inputs(model, source, target, source_covariance, target_covariance)
    n = len(S)
    alpha = (options or TestOptions()).alpha
    w = direct_weights(Ss, St, rms_scale(S, T))
    model.m_s, model.m_t = S.mean(axis=0), T.mean(axis=0)
    ms, mt = model.m_s, model.m_t
    x0 = model.initial(S - ms, T - mt, w, alpha)
    result = None if source_covariance is not None else model.fit_fixed_source(
        S, T, St, x0, options=options, parameters_of_interest=parameters_of_interest,
        max_iterations=max_iterations, tolerance=tolerance)
    cov = pair_covariance(Ss, St) if result is None or transfer is not None else None
    if result is None:
        result = fit_gauss_helmert_blocks([pair_block(model, S, T, cov)], x0,
                                          space=model.space(),
                                          parameter_names=list(model.parameter_names),
                                          parameters_of_interest=parameters_of_interest,
                                          options=options, max_iterations=max_iterations,
                                          tolerance=tolerance)
    x = result.extras["ambient_parameters"]
    geometry = present(model.geometry(x, result), result)
    if transfer is not None:
        P = as_points(transfer, d, ("transfer",))
        Cp = None if transfer_covariance is None else covariance_blocks(
            transfer_covariance, len(P), d, 0.0, ("transfer_covariance",))
        Ct = tangent_covariance(model, x, result.fitted.reshape(n, 2 * d),
                                cov.group_blocks(Groups.uniform(n, 2 * d))[2 * d])
        geometry["transfer"] = transfer_block(model, x, result, Ct, P, Cp)
    result.geometry = transform_geometry(
        model, blocks=geometry,
        start=model.report(model.inner_space().normalise(np.asarray(x0, dtype=float))),
        source_observed=source_covariance is not None)
    return result

"""Design mode: the precision and reliability of a planned experiment, before any observation
is made (Förstner ch. 6: the quantities of the self-diagnosis that do not depend on residuals).

Everything here follows from the Jacobians at the planned parameters (and, in a Gauss–Helmert
model, the planned points) and from the observations' covariance: the theoretical covariance
Σ_x̂x̂ = N⁻¹, the redundancy numbers, the MDB, the sensitivity factors and the effect of an
MDB-sized error on the parameters. The linearised model is factorised once
(``LeastSquaresFactor``) and ``engine.diagnostics.diagnose_groups`` is run with zero residuals;
only its residual-free columns are kept, so no test, residual or variance factor can leak into a
design. Rank deficiency raises ``RankDeficient`` naming the undetermined combinations."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .assemble import interest_indices, parameter_names_for
from .covariance import ObservationCovariance
from .diagnostics import conditioning_message, diagnose_groups, summarize
from .errors import InvalidInput, NonFiniteResult, NotEnoughObservations, RankDeficient
from .expression_fit import columns, explicit_model, implicit_model
from .gauss_helmert import PreparedBlock, constraint_covariance, constraint_null_space
from .gauss_markov import as_matrix, as_vector, setup_observations
from .groups import Groups
from .linalg import LeastSquaresFactor
from .manifolds import ParameterSpace, UnitVector
from .models.base import as_points, fit_point_model, prepare_points
from .models.basis import basis_design, explain_rank_deficiency
from .models.camera import PARAMETER_NAMES as CAMERA_PARAMETER_NAMES
from .models.camera import REPRESENTATION as CAMERA_REPRESENTATION
from .models.camera import (
    calibrate_camera,
    camera_block,
    camera_geometry,
    original_units_map,
    project,
)
from .models.intersection2d import Intersection2D, fit_intersection2d
from .models.transform3d import (
    as_planes,
    fit_transform3d,
    plane_covariance_blocks,
    plane_pair_block,
)
from .models.transforms_common import (
    covariance_blocks,
    fit_transform,
    pair_block,
    pair_covariance,
    pair_inputs,
)
from .models.triangulation import (
    PARAMETER_NAMES,
    REPRESENTATION,
    ray_observations,
    triangulate,
    triangulation_block,
)
from .observation_block import ObservationBlock
from .result import Conditioning, Extreme, TestOptions, VarianceFactor
from .stats import TestLevels

OFF_MODEL_SIGMA = 1.0   # planned points farther off the model (in σ of g) earn a message


@dataclass
class DesignDiagnostics:
    """Per group: the residual-free part of ``GroupDiagnostics`` (NaN where a group has zero
    redundancy) and ``mdb_effect`` (G×U): the parameter change ∇x_i = N⁻¹AᵀW H_i ∇_i caused
    by an error ∇_i of MDB size in the group's least detectable direction (scalar: +MDB)."""

    groups: Groups
    redundancy: np.ndarray
    redundancy_min: np.ndarray
    mdb: np.ndarray
    mdb_direction: np.ndarray          # group-major flat unit vectors of ∇_i (NaN: unavailable)
    mdb_effect: np.ndarray
    sensitivity: np.ndarray
    sensitivity_of_interest: np.ndarray | None
    available: np.ndarray
    reasons: dict[int, str]
    critical_values: dict[int, float]
    alpha_by_dimension: dict[int, float]
    delta0: float

    @property
    def n_groups(self) -> int:
        return self.groups.n_groups

    @property
    def influence(self) -> np.ndarray:
        """δ0 μ: the largest shift of a function of the parameters, in its standard
        deviations, by an undetectable (MDB-sized) error in the group."""
        return self.delta0 * self.sensitivity

    @property
    def influence_of_interest(self) -> np.ndarray | None:
        s = self.sensitivity_of_interest
        return None if s is None else self.delta0 * s


@dataclass
class DesignSummary:
    min_redundancy_number: Extreme
    max_mdb: Extreme
    max_sensitivity: Extreme
    max_sensitivity_of_interest: Extreme | None
    verdict: str            # ok | weak | undetermined
    messages: list[str]
    max_influence: Extreme | None = None
    conditioning: Conditioning | None = None


@dataclass(frozen=True)
class PlannedModel:
    """What a design planned (the typed ``Design.geometry``): the model's name, where the
    planned parameters come from (``given`` or the fit of the planned observations), what
    they are, and the model's additions: whether a transformation's source is observed and
    its kinds of observation, whether a camera's 3-D points are, a camera's planned geometry
    ``blocks`` (K, R, C; projection; predicted points with their theoretical covariance),
    the planned observations f(x) of a formula, an implicit formula's constraints and
    observed variables."""

    model: str | None = None
    parameters_from: str | None = None
    parameter_representation: str | None = None
    source_observed: bool | None = None
    observation_blocks: tuple[dict, ...] | None = None
    points_3d_observed: bool | None = None
    planned_observations: np.ndarray | None = None
    constraint: tuple[str, ...] | None = None
    observed: tuple[str, ...] | None = None
    blocks: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class Design:
    """Precision and reliability of a planned configuration (σ0² = 1); ``geometry``: what was
    planned (``PlannedModel``; None for a linear model)."""

    parameter_names: list[str]
    values: np.ndarray | None               # planned parameters (None: a linear model)
    covariance_theoretical: np.ndarray
    redundancy: int
    diagnostics: DesignDiagnostics
    summary: DesignSummary
    parameters_of_interest: list[int] | None = None
    geometry: PlannedModel | None = None
    extras: dict[str, Any] = field(default_factory=dict)
    """Internal to the engine, never answered: the ambient planned parameters."""

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.covariance_theoretical), 0.0, None))


# -- the core ------------------------------------------------------------------------------------
def _mdb_directions(factor: LeastSquaresFactor, cov: ObservationCovariance, groups: Groups,
                    mdb: np.ndarray, available: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """∇_i of MDB size along the least detectable direction (the eigenvector of the smallest
    eigenvalue of M_i = D(w_i), Förstner (6.74); sign: largest component positive) and its effect
    E F Q'_iᵀ ∇_i on the parameters, Q' = L⁻ᵀ Q (N⁻¹AᵀW = F Qᵀ L⁻¹: the QR factor's pieces)."""
    EF = factor.EF
    Qp = cov.unwhiten_transpose(factor.Q)
    direction = np.full(groups.n_obs, np.nan)
    effect = np.full((groups.n_groups, EF.shape[0]), np.nan)
    Wbar = cov.weight_group_blocks(groups)
    for d, (gids, idx) in groups.by_dimension.items():
        ok = available[gids]
        g, rows = gids[ok], idx[ok]
        pos = (groups.offsets[g][:, None] + np.arange(d)).ravel()
        if d == 1:
            u = np.ones((g.size, 1))
        else:
            Qg = Qp[rows]
            M = Wbar[d][ok] - Qg @ np.swapaxes(Qg, -1, -2)
            u = _least_detectable_direction(0.5 * (M + np.swapaxes(M, -1, -2)))
        direction[pos] = u.ravel()
        nabla = u * mdb[g][:, None]
        effect[g] = np.einsum("gdu,gd->gu", Qp[rows], nabla) @ EF.T
    return direction, effect


TIE_RTOL = 1e-9   # eigenvalues equal within this (relative): one eigenspace, no preferred axis


def _least_detectable_direction(M: np.ndarray) -> np.ndarray:
    """Unit eigenvector of the smallest eigenvalue of each M_i (G×d×d), sign: largest
    component positive. When the smallest eigenvalue is multiple (an isotropic group: any
    direction in its eigenspace is least detectable) the canonical one: the projection onto
    that eigenspace of the coordinate axis it keeps best (the lowest axis on ties), so the
    answer does not depend on the rounding of the factorisation."""
    w, V = np.linalg.eigh(M)
    u = V[..., 0]
    tied = (w - w[:, :1]) <= TIE_RTOL * np.maximum(np.abs(w).max(axis=1, keepdims=True),
                                                    np.finfo(float).tiny)
    multiple = tied[:, 1]
    if multiple.any():
        Vt = V[multiple] * tied[multiple][:, None, :]            # the tied eigenvectors only
        P = Vt @ np.swapaxes(Vt, -1, -2)                         # projector on the eigenspace
        keep = np.round(np.einsum("gii->gi", P), 9)
        axis = np.argmax(keep, axis=1)                            # first maximum: lowest axis
        c = np.take_along_axis(P, axis[:, None, None], axis=2)[..., 0]
        u = u.copy()
        u[multiple] = c / np.linalg.norm(c, axis=1, keepdims=True)
    big = np.take_along_axis(u, np.argmax(np.abs(u), axis=1)[:, None], axis=1)
    return u * np.where(big < 0, -1.0, 1.0)


def design_from_factor(factor: LeastSquaresFactor, cov: ObservationCovariance, groups: Groups,
                       *, names: list[str], values: np.ndarray | None, redundancy: int,
                       options: TestOptions | None = None, interest: list[int] | None = None,
                       planned: PlannedModel | None = None,
                       extras: dict | None = None) -> Design:
    """The design of a linearised Gauss–Markov model whose whitened design is ``factor``
    (for a Gauss–Helmert model: the quasi Gauss–Markov model of its constraints)."""
    levels = TestLevels(options)
    diag = diagnose_groups(factor, cov, groups, np.zeros(groups.n_obs), levels, interest)
    direction, effect = _mdb_directions(factor, cov, groups, diag.mdb, diag.available)
    # summarize() with zero residuals and no variance-factor test judges the geometry only
    vf = VarianceFactor(estimate=1.0 if redundancy > 0 else None, redundancy=redundancy,
                        omega=float(redundancy), test=None,
                        reason="the redundancy is zero: every observation is needed to fix the "
                        "parameters, no error can be detected")
    s = summarize(diag, vf, interest is not None)
    verdict = "undetermined" if redundancy <= 0 else ("weak" if s.verdict == "weak" else "ok")
    messages = list(s.messages) if verdict != "ok" else [
        *([conditioning_message(s.conditioning)] if s.conditioning.acceptable is False else []),
        "every group is controlled: redundancy numbers and sensitivity factors are acceptable"]
    summary = DesignSummary(s.min_redundancy_number, s.max_mdb, s.max_sensitivity,
                            s.max_sensitivity_of_interest, verdict, messages,
                            s.max_influence, s.conditioning)
    dd = DesignDiagnostics(
        groups=groups, redundancy=diag.redundancy, redundancy_min=diag.redundancy_min,
        mdb=diag.mdb, mdb_direction=direction, mdb_effect=effect, sensitivity=diag.sensitivity,
        sensitivity_of_interest=diag.sensitivity_of_interest, available=diag.available,
        reasons=diag.reasons, critical_values=diag.critical_values,
        alpha_by_dimension=diag.alpha_by_dimension, delta0=diag.delta0)
    return Design(parameter_names=names,
                  values=None if values is None else np.asarray(values, dtype=float),
                  covariance_theoretical=factor.covariance(), redundancy=int(redundancy),
                  diagnostics=dd, summary=summary, parameters_of_interest=interest,
                  geometry=planned, extras=extras or {})


# -- Gauss–Markov models -------------------------------------------------------------------------
def design_linear(design_matrix, *, covariance: ObservationCovariance | None = None,
                  groups: Groups | Sequence[Sequence[int]] | None = None,
                  parameter_names: Sequence[str] | None = None,
                  parameters_of_interest: Sequence[str | int] | None = None,
                  options: TestOptions | None = None) -> Design:
    """Design of E(l) = A x + a, D(l) = Σ: it depends on A and Σ only."""
    A = as_matrix(design_matrix, ("design_matrix",), "design_matrix")
    n, u = A.shape
    groups, cov, names, interest = setup_observations(n, u, covariance, groups,
                                                      parameter_names, parameters_of_interest)
    factor = LeastSquaresFactor(cov.whiten(A), names)
    return design_from_factor(factor, cov, groups, names=names, values=None,
                              redundancy=n - u, options=options, interest=interest)


def design_explicit(model: str, variables: Mapping[str, Sequence[float]] | None,
                    parameters: Mapping[str, float], *, n_observations: int | None = None,
                    covariance: ObservationCovariance | None = None,
                    groups: Groups | Sequence[Sequence[int]] | None = None,
                    parameters_of_interest: Sequence[str | int] | None = None,
                    options: TestOptions | None = None) -> Design:
    """Design of l + v = f(x; variables), linearised at the planned parameters: one planned
    observation per row of ``variables`` (or ``n_observations`` without variables)."""
    n = columns(variables, "variables", None)[1]
    if n is None:
        if n_observations is None:
            raise InvalidInput("without variables, give the number of planned observations",
                               path=("n_observations",))
        n = int(n_observations)
    elif n_observations is not None and n_observations != n:
        raise InvalidInput(f"n_observations is {n_observations}, the variables have {n} rows",
                           path=("n_observations",))
    m = explicit_model(model, variables, parameters, n)
    groups, cov, names, interest = setup_observations(n, len(m.names), covariance, groups,
                                                      m.names, parameters_of_interest)
    x = m.start
    f, J = m.value(x), m.jacobian(x)
    for what, a in (("model", f), ("Jacobian of the model", J)):
        if not np.all(np.isfinite(a)):
            raise NonFiniteResult(f"the {what} is not finite at the planned parameters",
                                  path=("start",))
    factor = LeastSquaresFactor(cov.whiten(np.array(J, dtype=float)), names,
                                path=("parameters",))
    return design_from_factor(factor, cov, groups, names=names, values=x,
                              redundancy=n - len(names), options=options, interest=interest,
                              planned=PlannedModel(model=model,
                                                   planned_observations=np.array(f)))


# -- Gauss–Helmert models ------------------------------------------------------------------------
def design_gauss_helmert(block: ObservationBlock | Sequence[ObservationBlock], parameters, *,
                         space: ParameterSpace | None = None,
                         parameter_names: Sequence[str] | None = None,
                         parameters_of_interest: Sequence[str | int] | None = None,
                         parameter_constraint: tuple | None = None,
                         options: TestOptions | None = None,
                         planned: PlannedModel | None = None) -> Design:
    """Design of g(x, y_i) = 0 per planned point y_i (the rows of ``block.observations``, I×d),
    linearised at the planned (ambient) parameters and points as ``fit_gauss_helmert``
    linearises at its estimate: the quasi Gauss–Markov model c_g + v_g = X Δx, D(c_g) =
    B Σ Bᵀ (Förstner 7.115, 6.5.1). The groups are the constraint groups (one per point).
    ``parameter_constraint`` = (h, ∂h/∂x) restricts the corrections to the null space of
    ∂h/∂x. Several blocks (as ``fit_gauss_helmert_blocks`` takes them; the same number of
    constraints per group in each) are stacked in their order."""
    blocks = [block] if isinstance(block, ObservationBlock) else list(block)
    x = np.asarray(parameters, dtype=float).copy()
    space = space or ParameterSpace.euclidean_space(x.size)
    if x.size != space.size:
        raise InvalidInput(f"{x.size} planned values for {space.size} parameter components",
                           path=("start",))
    try:
        x = space.normalise(x)
    except ValueError as exc:
        raise InvalidInput(str(exc), path=("start",)) from exc
    names = parameter_names_for(space.report_size, parameter_names)
    interest = interest_indices(names, parameters_of_interest)
    parts = []
    for b in blocks:
        prepared = PreparedBlock(b, space)
        parts.append(prepared.linearise(x, prepared.L))
    if len({p.c for p in parts}) != 1:
        raise InvalidInput("the observation blocks of a design need the same number of "
                           "constraints per group", path=blocks[1].path)
    cg, Bx, Lgg = (np.concatenate([getattr(p, k) for p in parts]) for k in ("cg", "Bx", "Lgg"))
    n_pts, c = cg.shape
    cov_g, groups = constraint_covariance([p.c for p in parts], [p.cg.shape[0] for p in parts],
                                          [p.Sgg for p in parts])
    Xw = cov_g.whiten(Bx.reshape(n_pts * c, -1))
    E, H = None, 0
    if parameter_constraint is not None:
        h, _Hx, E = constraint_null_space(parameter_constraint, x, space)
        H = h.size
        if np.max(np.abs(h)) > 1e-8 * max(1.0, float(np.max(np.abs(x)))):
            raise InvalidInput("the planned parameters violate the parameter constraints "
                               f"(largest |h| = {np.max(np.abs(h)):.3g})",
                               path=("start",))
    redundancy = n_pts * c - space.tangent_size + H
    if redundancy < 0:
        raise NotEnoughObservations(f"{n_pts * c} constraints cannot determine "
                                    f"{space.tangent_size - H} free parameters",
                                    path=blocks[0].path)
    rep = space.report_jacobian(x)
    pmap = (rep if E is None else rep @ E) if not space.euclidean or E is not None else None
    factor = LeastSquaresFactor(Xw if E is None else Xw @ E, names, parameter_map=pmap,
                                path=("parameters",))
    wc = np.linalg.solve(Lgg, cg[..., None])[..., 0]       # misclosures in σ of g
    off = np.sqrt(np.einsum("ic,ic->i", wc, wc))
    design = design_from_factor(factor, cov_g, groups, names=names,
                                values=space.report_values(x), redundancy=redundancy,
                                options=options, interest=interest,
                                planned=planned, extras={"ambient_parameters": x})
    worst = int(np.argmax(off)) if off.size else 0
    if off.size and off[worst] > OFF_MODEL_SIGMA:
        design.summary.messages.append(
            f"planned point {worst} lies {off[worst]:.3g} σ off the model at the planned "
            "parameters (largest misclosure): the design is linearised at the points as given")
    return design


def design_implicit(constraint: str | Sequence[str], observed: Mapping[str, Sequence[float]],
                    parameters: Mapping[str, float], *,
                    variables: Mapping[str, Sequence[float]] | None = None,
                    covariance: ObservationCovariance | None = None,
                    parameters_of_interest: Sequence[str | int] | None = None,
                    options: TestOptions | None = None,
                    parameter_constraints: Sequence[str] | None = None,
                    unit_vectors: Sequence[Sequence[str]] | None = None) -> Design:
    """Design of g(x, y; variables) = 0 per planned point (``observed``, point-major), as
    ``fit_implicit`` models it (``implicit_model``), linearised at the planned parameters and
    points."""
    m = implicit_model(constraint, observed, parameters, variables=variables,
                       parameter_constraints=parameter_constraints, unit_vectors=unit_vectors)
    cov = ObservationCovariance.identity(m.points.size) if covariance is None else covariance
    block = ObservationBlock(m.constraint, m.jacobian_x, m.jacobian_y, m.points, cov,
                             ("observed",))
    return design_gauss_helmert(
        block, m.start, space=m.space, parameter_names=m.names,
        parameters_of_interest=parameters_of_interest,
        parameter_constraint=m.parameter_constraint, options=options,
        planned=PlannedModel(constraint=tuple(m.texts), observed=tuple(m.observed)))


def design_point_model(model, points, covariance: ObservationCovariance | None = None, *,
                       parameters: Sequence[float] | None = None, fit=None,
                       options: TestOptions | None = None,
                       parameters_of_interest: Sequence[str | int] | None = None) -> Design:
    """Design of a catalog point model (``engine.models.base.PointModel``) at planned points.
    ``parameters`` (report coordinates, which are the ambient ones of the catalog's point
    models) default to the fit of the planned points — they lie on the model, so the fit
    reproduces them — by ``fit(points, covariance, …)`` (default ``fit_point_model``)."""
    P, cov, _w = prepare_points(model, points, covariance)
    source = "given"
    if parameters is None:
        fitter = fit or (lambda *a, **k: fit_point_model(model, *a, **k))
        parameters = fitter(P, cov, options=options).values
        source = "fit of the planned points"
    block = ObservationBlock(model.constraint, model.jacobian_x, model.jacobian_y, P, cov,
                             ("points",))
    return design_gauss_helmert(
        block, parameters, space=model.space(), parameter_names=list(model.parameter_names),
        parameters_of_interest=parameters_of_interest, options=options,
        planned=PlannedModel(model=model.name, parameters_from=source,
                             parameter_representation=model.representation))


def design_transform(model, source, target,
                     source_covariance: ObservationCovariance | None = None,
                     target_covariance: ObservationCovariance | None = None, *,
                     options: TestOptions | None = None,
                     parameters_of_interest: Sequence[str | int] | None = None) -> Design:
    """Design of a transformation (``engine.models.transforms_common.TransformModel``) from
    planned pairs: the target points are where the planned transformation maps the source
    points; its parameters are the fit of the planned pairs (which reproduces them). Without
    ``source_covariance`` the source is fixed (Gauss–Markov)."""
    S, T, Ss, St = pair_inputs(model, source, target, source_covariance, target_covariance)
    fitted = fit_transform(model, S, T, source_covariance, target_covariance, options=options)
    x = fitted.extras["ambient_parameters"]       # centred: model.m_s, model.m_t now set
    return design_gauss_helmert(
        pair_block(model, S, T, pair_covariance(Ss, St), ("source",)), x,
        space=model.space(), parameter_names=list(model.parameter_names),
        parameters_of_interest=parameters_of_interest, options=options,
        planned=PlannedModel(model=model.name, parameters_from="fit of the planned pairs",
                             source_observed=source_covariance is not None,
                             parameter_representation=model.representation))


def design_basis(x, basis, *, covariance: ObservationCovariance | None = None,
                 options: TestOptions | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None) -> Design:
    """Design of a linear combination of basis functions (``engine.models.basis``) observed at
    the planned abscissae ``x``: the linear model with A = basis.design(x)."""
    xv = as_vector(x, None, ("x",), "x")
    A = basis_design(basis, xv, "planned")
    try:
        d = design_linear(A, covariance=covariance, parameter_names=basis.names,
                          parameters_of_interest=parameters_of_interest, options=options)
    except RankDeficient as exc:
        raise explain_rank_deficiency(exc, basis) from None
    d.geometry = PlannedModel(model=f"{basis.kind} basis",
                              parameter_representation=basis.description())
    return d


def design_intersection2d(lines, *, options: TestOptions | None = None,
                          parameters_of_interest: Sequence[str | int] | None = None) -> Design:
    """Design of the intersection of planned lines (``LineObservation``s through the planned
    point): the point is the fit of the planned lines (which reproduces it)."""
    lines = list(lines)
    X = fit_intersection2d(lines, options=options).values
    n = len(lines)
    Y = np.c_[[ln.offset for ln in lines], [ln.angle for ln in lines]]
    cov = ObservationCovariance("blocks", 2 * n, blocks={2: np.array([ln.covariance
                                                                      for ln in lines])},
                                groups=Groups.uniform(n, 2), allow_singular=True,
                                path=("lines",))
    model = Intersection2D(np.array([ln.point for ln in lines]))
    block = ObservationBlock(model.constraint, model.jacobian_x, model.jacobian_y, Y, cov,
                             ("lines",))
    return design_gauss_helmert(
        block, X, parameter_names=list(model.parameter_names),
        parameters_of_interest=parameters_of_interest, options=options,
        planned=PlannedModel(model="intersection2d", parameters_from="fit of the planned lines",
                             parameter_representation=model.representation))


def design_triangulation(rays=None, views=None, *, options: TestOptions | None = None,
                         parameters_of_interest: Sequence[str | int] | None = None) -> Design:
    """Design of a triangulation from planned rays and/or views (``RayObservation``,
    ``ViewObservation``) pointing at the planned point: the point is their fit, which
    reproduces it (with the triangulation's checks: parallel rays, zero baseline, …)."""
    X = triangulate(rays, views, options=options).values
    block = triangulation_block(ray_observations(rays, views),
                                ("rays",) if rays else ("views",))
    return design_gauss_helmert(
        block, X, parameter_names=list(PARAMETER_NAMES),
        parameters_of_interest=parameters_of_interest, options=options,
        planned=PlannedModel(model="triangulation",
                             parameters_from="fit of the planned rays/views",
                             parameter_representation=REPRESENTATION))


def design_camera(points_3d, points_2d=None, *, projection=None,
                  covariance_2d: ObservationCovariance | None = None,
                  covariance_3d: ObservationCovariance | None = None,
                  predict: Sequence[Sequence[float]] | None = None,
                  options: TestOptions | None = None) -> Design:
    """Design of a DLT camera calibration (``engine.models.camera``) from planned control
    points and either their planned image points (which should lie on a projection) or a
    planned projection matrix P (3×4, any scale; the image points are then π(P X̃)). The
    parameters are those of the calibration of the planned correspondences (started at P),
    which reproduces the planned camera; the design is linearised there in the calibration's
    conditioned parameters p̄ and reported, like the calibration, for p (unit 12-vector,
    covariance J Σ_p̄ Jᵀ, MDB effects J ∇p̄), with the camera's K, R, C and their
    theoretical covariance in ``geometry.blocks``. Coplanar or collinear control points
    raise ``DegenerateConfiguration`` (the DLT cannot determine P)."""
    X = as_points(points_3d, 3, ("points_3d",))
    if (points_2d is None) == (projection is None):
        raise InvalidInput("give the planned image points or the planned projection matrix "
                           "(exactly one)", path=("points_2d",))
    start, source = None, "calibration of the planned image points"
    if projection is not None:
        start = as_matrix(projection, ("projection",), "projection")
        if start.shape != (3, 4):
            raise InvalidInput(f"projection must be a 3×4 matrix, got shape {start.shape}",
                               path=("projection",))
        depth = np.c_[X, np.ones(len(X))] @ start[2]
        scale = float(np.max(np.abs(start[2]))) * max(1.0, float(np.max(np.abs(X))))
        if not np.all(np.abs(depth) > 1e-12 * scale):
            i = int(np.argmin(np.abs(depth)))
            raise InvalidInput(f"control point {i} lies in the principal plane of the planned "
                               "camera (depth 0): its image is at infinity",
                               path=("points_3d", i))
        points_2d = project(start, X)
        source = "calibration of the image points projected by the planned P"
    fitted = calibrate_camera(X, points_2d, covariance_2d, covariance_3d, start=start,
                              options=options)
    T, U = fitted.geometry.conditioning["T"], fitted.geometry.conditioning["U"]
    pb = (T @ fitted.values.reshape(3, 4) @ np.linalg.inv(U)).ravel()
    pb /= np.linalg.norm(pb)
    x = np.asarray(points_2d, dtype=float)
    n = len(X)
    S2 = (np.broadcast_to(np.eye(2), (n, 2, 2)).copy() if covariance_2d is None
          else covariance_2d.group_blocks(Groups.uniform(n, 2))[2])
    S3 = (np.zeros((n, 3, 3)) if covariance_3d is None
          else covariance_3d.group_blocks(Groups.uniform(n, 3))[3])
    d = design_gauss_helmert(camera_block(X, x, S2, S3, T, U), pb,
                             space=ParameterSpace([UnitVector(12)]),
                             parameter_names=list(CAMERA_PARAMETER_NAMES), options=options)
    p, J = original_units_map(pb, T, U, X)
    C = J @ d.covariance_theoretical @ J.T
    d.covariance_theoretical = 0.5 * (C + C.T)
    d.values = p
    d.diagnostics.mdb_effect = d.diagnostics.mdb_effect @ J.T
    d.geometry = PlannedModel(
        model="camera", parameters_from=source, points_3d_observed=covariance_3d is not None,
        parameter_representation=CAMERA_REPRESENTATION,
        blocks=camera_geometry(p, X, predict, d.covariance_theoretical))
    return d


def design_transform3d(model, source, target,
                       source_covariance: ObservationCovariance | None = None,
                       target_covariance: ObservationCovariance | None = None, *,
                       planes_source=None, planes_target=None, planes_source_covariance=None,
                       planes_target_covariance=None, options: TestOptions | None = None,
                       parameters_of_interest: Sequence[str | int] | None = None) -> Design:
    """Design of a spatial transformation from planned point pairs and/or plane pairs (Hessian
    form, target = T(source)), as ``fit_transform3d`` models them: its parameters are the fit
    of the planned pairs (which reproduces them); the groups are the point pairs, then the
    plane pairs (three constraints each). Without planes it is ``design_transform``."""
    if planes_source is None:
        return design_transform(model, source, target, source_covariance, target_covariance,
                                options=options, parameters_of_interest=parameters_of_interest)
    fitted = fit_transform3d(model, source, target, source_covariance, target_covariance,
                             planes_source=planes_source, planes_target=planes_target,
                             planes_source_covariance=planes_source_covariance,
                             planes_target_covariance=planes_target_covariance,
                             options=options)
    x = fitted.extras["ambient_parameters"]       # centred: model.m_s, model.m_t now set
    blocks = []
    n = 0 if source is None else len(source)
    if n:
        S, T = as_points(source, 3, ("source",)), as_points(target, 3, ("target",))
        Ss = covariance_blocks(source_covariance, n, 3, 0.0, ("source_covariance",))
        St = covariance_blocks(target_covariance, n, 3, 1.0, ("target_covariance",))
        blocks.append(pair_block(model, S, T, pair_covariance(Ss, St), ("source",)))
    As = as_planes(planes_source, ("planes", "source"))
    At = as_planes(planes_target, ("planes", "target"))
    blocks.append(plane_pair_block(
        model, As, At,
        plane_covariance_blocks(planes_source_covariance, As, ("planes", "source_covariance")),
        plane_covariance_blocks(planes_target_covariance, At, ("planes", "target_covariance"))))
    return design_gauss_helmert(
        blocks, x, space=model.space(), parameter_names=list(model.parameter_names),
        parameters_of_interest=parameters_of_interest, options=options,
        planned=PlannedModel(model=model.name, parameters_from="fit of the planned pairs",
                             source_observed=source_covariance is not None,
                             observation_blocks=fitted.geometry.observation_blocks,
                             parameter_representation=model.representation))

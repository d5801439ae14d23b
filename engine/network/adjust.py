"""Network adjustment (Förstner's lecture notes, ch. 15–17): the entry point
``adjust_network``. Gauss–Newton on the whitened sparse Jacobian (``gauss_newton``), the datum
of free networks (``datum``, ``datum_choice``), the self-diagnosis (``self_diagnosis``), point
covariances and ellipses (``covariances``, ``ellipses``).

Each observation is one group, whitened by its σ (scalars) or the Cholesky factor of its block
(coordinates, baselines; ``stochastic``). Solver: the dense QR ``LeastSquaresFactor`` for small
problems, the sparse ``SparseNormalFactor`` above (``solvers``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from .. import linearity
from ..assemble import variance_factor
from ..deadline import check_deadline
from ..diagnostics import diagnose_groups, summarize
from ..errors import (
    DegenerateConfiguration,
    DisconnectedNetwork,
    EngineError,
    InvalidInput,
    RankDeficient,
)
from ..result import Convergence, TestOptions
from ..stats import TestLevels
from . import approximate, datum, reading
from .covariances import covariance_blocks, point_covariances, relative_covariances
from .datum_choice import datum_coordinates, relative_pairs
from .ellipses import error_ellipses
from .gauss_newton import gauss_newton
from .inputs import NetworkInput
from .observations import NetworkModel, incidence
from .parser import parse
from .request_input import network_input
from .result import GaugeInfo, NetworkResult
from .self_diagnosis import (
    in_units,
    linearity_check,
    single_direction_groups,
    summary_without,
    surveyors_reading,
)
from .solvers import choose_solver
from .stochastic import observation_groups, stochastic_model

ALIGN_ROUNDS = 20        # fit / minimum-norm move alternations for linearised freedoms
METHOD = ("minimum norm on the datum points (S-transformation, Förstner's lecture notes, "
          "ch. 15, (15.6))")


# -- the entry point --------------------------------------------------------------------------
def adjust_network(spec: dict[str, Any] | NetworkInput, options: TestOptions | None = None, *,
                   variance_scale: np.ndarray | None = None) -> NetworkResult:
    """Adjust the network ``spec`` (the typed ``NetworkInput``, or the request of POST
    /v1/adjust/network as plain data: dimension, angle_unit, points, observations,
    correlated, std_models, datum, relative, solver, options.confidence, checked and typed
    by ``engine.network.request_input.network_input``) with the test levels ``options``;
    ``variance_scale`` (one factor per observation, optional) multiplies each observation's
    stated covariance (variance components, ``engine.network.problem``). Missing
    coordinates are computed first (``engine.network.approximate``) and reported in
    ``NetworkResult.approximate``. Raises engine.errors with request paths; a network in
    parts that no observation connects, which one datum cannot hold, is
    ``DisconnectedNetwork`` naming the parts."""
    try:
        return _adjust(spec, options, variance_scale)
    except (RankDeficient, DegenerateConfiguration) as exc:
        if isinstance(exc, DisconnectedNetwork):
            raise
        try:
            model = parse(spec)
        except EngineError:     # coordinates the approximation computed: not in ``spec``
            raise exc from None
        _refuse_disconnected(model, exc)
        raise


def _refuse_disconnected(model: NetworkModel, exc: EngineError) -> None:
    """DisconnectedNetwork (from ``exc``) when the points fall into several components: each
    needs a datum of its own. The advice is what an adjustment accepts: one request per part,
    or observations that connect them."""
    parts = reading.components(incidence(model))
    if len(parts) < 2:
        return
    names = [[model.names[p] for p in c] for c in parts]
    shown = "; ".join("[" + ", ".join(c[:8]) + (", …" if len(c) > 8 else "") + "]"
                      for c in names[:6])
    lonely = [c[0] for c in names if len(c) == 1]
    raise DisconnectedNetwork(
        f"the network falls into {len(parts)} parts that no observation connects: {shown}"
        + ("" if len(parts) <= 6 else f" and {len(parts) - 6} more") + ". Each part needs its "
        "own datum, which one adjustment cannot give: adjust each part as a request of its "
        "own (its points and observations), or add observations that connect the parts"
        + (f"; points without observations: {', '.join(lonely[:10])} (remove them)"
           if lonely else "") + f". ({exc.detail})",
        path=exc.path or ("observations",), **{**exc.extra, "components": names}) from exc

def _adjust(spec: dict[str, Any] | NetworkInput, options: TestOptions | None,
            variance_scale: np.ndarray | None) -> NetworkResult:
    levels = TestLevels(options)
    inp, computed = approximate.approximate_coordinates(network_input(spec))
    model = parse(inp)
    if variance_scale is not None:
        _scale_covariances(model, variance_scale)
    pairs = relative_pairs(inp.relative, model)
    dmask, datum_given = datum_coordinates(inp.datum, model)
    groups, cov, Linv = stochastic_model(model)
    fit = _fit(model, Linv, dmask, datum_given, inp.solver)
    x, keep, defect = fit["x"], fit["keep"], fit["defect"]
    k, redundancy = defect.k, fit["redundancy"]
    check_deadline()
    observed = model.observed()
    f, J = model.evaluate(x)
    Jfull = (Linv @ J).tocsr()
    names_keep = [model.parameter_names[j] for j in keep]
    solver = fit["solver_class"](Jfull[:, keep].tocsr(), names_keep)
    v = model.residual(f, observed)
    vw = Linv @ v
    vf = variance_factor(float(vw @ vw), redundancy, levels)
    diag = diagnose_groups(solver.factor, cov, groups, v, levels, None)
    diag = in_units(diag, model)
    single = single_direction_groups(model)
    if single.size:
        summary = summary_without(diag, vf, single, model)
    else:
        summary = summarize(diag, vf, False)
    summary = linearity.judged(summary, linearity_check(model, Linv, x, keep, vf))
    members = observation_groups(model) if model.correlated else None
    read = surveyors_reading(model, diag, vw, groups, members, redundancy, float(vw @ vw),
                             inp.confidence)
    convergence = Convergence(converged=True, iterations=len(fit["history"]) - 1,
                              history=fit["history"], method="gauss-newton",
                              criterion=fit["criterion"])
    if k:       # Σ₀ of the reduced problem, moved to the minimum-norm datum
        at_x = datum.refit(model, defect, Jfull, model.split(x)[0]) \
            if fit["held_by_observation"] or not fit["symmetric"] else defect
        G = datum.field_columns(model, at_x.fields, model.split(x)[0], fit["center"], Jfull)
        blocks_of = covariance_blocks(solver, keep, model.n_params, G, fit["weights"],
                                      defect.names)
    else:
        blocks_of = covariance_blocks(solver, keep, model.n_params)
    pt_cov, o_var = point_covariances(model, blocks_of)
    X, o = model.split(x)
    rel_cov, diff = relative_covariances(model, pairs, blocks_of, X)
    coords = X + model.origin
    for p, a in zip(*np.nonzero(model.fixed), strict=True):   # fixed coordinates exactly as
        coords[p, a] = inp.points.coordinates[p, a]   # given (no round trip via origin)
    gauge = None
    if k:
        gauge = GaugeInfo(defect=k, freedoms=list(defect.names),
                          datum_points=[model.names[p] for p in fit["datum_points"]],
                          method=METHOD,
                          held_parameters=[model.parameter_names[j] for j in fit["held"]])
    s2 = vf.estimate
    d, unit, ang = model.dim, model.unit, model.row_angular
    scale = np.where(ang, 1.0 / unit, 1.0)
    pt_emp = pt_cov * s2 if s2 is not None else None
    rel_emp = rel_cov * s2 if s2 is not None else None
    std = np.sqrt(np.clip(np.einsum("pii->pi", pt_cov), 0.0, None))
    obs_std = np.sqrt(np.clip(np.concatenate(
        [np.diagonal(blk, axis1=1, axis2=2).ravel() for blk in _cov_rows(model)]), 0, None))
    obs_std = obs_std[_row_order(model)]
    values = x.copy()
    free = model.pcol >= 0
    values[model.pcol[free]] = coords[free]
    values[model.n_point_params:] = wrap_positive(o) / unit
    return NetworkResult(
        dimension=d, angle_unit=model.angle_unit, point_names=list(model.names),
        point_fixed=model.fixed.copy(), coordinates=coords, covariance=pt_cov,
        covariance_empirical=pt_emp, std=std,
        std_empirical=std * np.sqrt(s2) if s2 is not None else None,
        ellipses=error_ellipses(pt_cov, pt_emp, unit) if d > 1 else None,
        horizontal_ellipses=(error_ellipses(pt_cov[:, :2, :2], None if pt_emp is None else
                                            pt_emp[:, :2, :2], unit) if d == 3 else None),
        mean_position_error=reading.mean_position_error(pt_cov),
        mean_position_error_empirical=(reading.mean_position_error(pt_emp)
                                       if pt_emp is not None else None),
        reading=read,
        set_names=list(model.set_names),
        set_stations=[model.names[s] for s in model.set_station],
        orientation=wrap_positive(o) / unit,
        orientation_std=np.sqrt(np.clip(o_var, 0.0, None)) / unit,
        orientation_std_empirical=(np.sqrt(np.clip(o_var * s2, 0.0, None)) / unit
                                   if s2 is not None else None),
        relative_pairs=[(model.names[a], model.names[b]) for a, b in pairs],
        relative_difference=diff, relative_covariance=rel_cov,
        relative_covariance_empirical=rel_emp,
        relative_ellipses=error_ellipses(rel_cov, rel_emp, unit) if d > 1 and pairs else None,
        observation_types=list(model.obs_kind), observation_offsets=model.obs_rows.copy(),
        observed=_observed_in_units(model, observed) * scale,
        fitted=(_observed_in_units(model, observed) + v) * scale,
        residual=v * scale, observation_std=obs_std * scale, observation_angular=ang.copy(),
        diagnostics=diag, variance_factor=vf, summary=summary, convergence=convergence,
        parameter_names=list(model.parameter_names), values=values, gauge=gauge,
        solver={"path": solver.path, "unknowns": int(keep.size), "observations": int(model.n_rows),
                "nnz_normal": solver.nnz_normal, "nnz_factor": solver.nnz_factor,
                "ordering": solver.factor.ordering if solver.path == "sparse" else None},
        covariance_blocks=blocks_of, approximate=computed,
        row_redundancy=reading.row_redundancy(solver.factor, cov, groups))


def _scale_covariances(model: NetworkModel, variance_scale: np.ndarray) -> None:
    """Every observation's stated covariance (and its correlated entry's) times its factor."""
    scale = np.asarray(variance_scale, dtype=float).reshape(model.n_obs)
    for b in model.blocks:
        b.cov = b.cov * scale[b.obs][:, None, None]
    model.correlated = [(ids, C * np.sqrt(np.outer(scale[ids], scale[ids])))
                        for ids, C in model.correlated]


def _fit(model: NetworkModel, Linv: sp.csr_matrix, dmask: np.ndarray, datum_given: bool,
         solver_choice: str) -> dict[str, Any]:
    """The estimate: the datum defect detected at the approximate coordinates, Gauss–Newton
    in the parameters not held by the gauge, then (free networks) the move to the minimum-norm
    datum on the coordinates ``dmask``."""
    observed = model.observed()
    dp = np.flatnonzero(dmask.any(axis=1))
    U, N = model.n_params, model.n_rows
    if U == 0:
        raise InvalidInput("nothing to estimate: every point is fixed and there are no "
                           "directions (orientation unknowns)", path=("points",))
    x = model.start()
    f0, J0 = model.evaluate(x)
    if not np.all(np.isfinite(f0)):
        raise InvalidInput("the observation equations are not finite at the approximate "
                           "coordinates", path=("points",))
    Jw0 = (Linv @ J0).tocsr()
    X0 = model.X0
    center = X0[dp].mean(axis=0) if dp.size else np.zeros(model.dim)
    radius = float(np.sqrt(((X0[dp] - center) ** 2).sum(axis=1).mean())) if dp.size else 1.0
    radius = radius or 1.0
    defect = datum.detect(model, Jw0, X0, center, radius)
    k = defect.k
    if k == 0 and datum_given:
        raise InvalidInput("the fixed points (or coordinate observations) already fix the "
                           "datum; a datum cannot be chosen", path=("datum",))
    w = datum.datum_weights(model, dmask)
    degree = np.diff(Jw0.tocsc().indptr).astype(float)
    held = datum.hold(defect, w, degree) if k else np.zeros(0, np.int64)
    keep = np.setdiff1d(np.arange(U), held)
    redundancy = N - (U - k)
    solver_class = choose_solver(solver_choice, N, keep.size)
    x, history, criterion = gauss_newton(model, Linv, observed, x, keep, solver_class,
                                         redundancy)
    held_by_observation = any(b.kind == "coordinates" for b in model.blocks)

    def whitened_jacobian(x_: np.ndarray) -> sp.csr_matrix:
        return (Linv @ model.evaluate(x_)[1]).tocsr()

    symmetric = True
    if k:
        x = datum.align(model, x, defect, dmask,
                        jacobian=whitened_jacobian if held_by_observation else None)
        here = datum.refit(model, defect, whitened_jacobian(x), model.split(x)[0]) \
            if held_by_observation else defect
        symmetric = datum.exact(model, Linv, observed, x, here)
        if not symmetric:
            # freedoms of the linearisation only: the minimum-norm move leaves the solutions
            # at second order; alternate the fit (held parameters at their moved values) and
            # the move along the freedoms refitted where they act, to the minimum-norm
            # solution (its first-order condition Gᵀ W (x − x₀) = 0 on the solutions)
            scale = max(float(np.abs(model.X0).max()), 1.0)
            for _ in range(ALIGN_ROUNDS):
                x_fit = gauss_newton(model, Linv, observed, x, keep, solver_class,
                                     redundancy)[0]
                x = datum.align(model, x_fit, defect, dmask, jacobian=whitened_jacobian)
                step = np.abs(x - x_fit)[: model.n_point_params]
                if np.max(step, initial=0.0) <= 1e-12 * scale:
                    break
    return {"x": x, "history": history, "criterion": criterion, "defect": defect,
            "keep": keep, "held": held, "redundancy": redundancy, "solver_class": solver_class,
            "symmetric": symmetric, "center": center, "weights": w, "datum_points": dp,
            "held_by_observation": held_by_observation}


def wrap_positive(a: np.ndarray) -> np.ndarray:
    """Angle in [0, 2π)."""
    return np.mod(a, 2.0 * np.pi)


def _cov_rows(model: NetworkModel) -> list[np.ndarray]:
    return [b.cov for b in model.blocks]


def _row_order(model: NetworkModel) -> np.ndarray:
    """Position in the per-block concatenation of each row (to bring it to row order)."""
    rows = np.concatenate([(b.row[:, None] + np.arange(b.m)).ravel() for b in model.blocks])
    out = np.empty(model.n_rows, dtype=np.int64)
    out[rows] = np.arange(rows.size)
    return out


def _observed_in_units(model: NetworkModel, observed: np.ndarray) -> np.ndarray:
    """Observed values as given (coordinate observations back from the origin)."""
    out = observed.copy()
    for b in model.blocks:
        if b.kind == "coordinates":
            rows = b.row[:, None] + np.arange(b.m)
            out[rows] += np.tile(model.origin, b.m // model.dim)
    return out

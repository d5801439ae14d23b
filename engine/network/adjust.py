"""Network adjustment (issue 7): Gauss–Newton on the whitened sparse Jacobian, the datum of free
networks (``engine.network.datum``), the self-diagnosis, point covariances and ellipses.

Each observation is one group, whitened by its σ (scalars) or the Cholesky factor of its block
(coordinates, baselines). Converged when every step is below 1e-8 standard deviations
(σ_j ≥ 1/√N_jj bounds the step in σ without a selected inverse per iteration, with the
empirical σ̂0 clipped to [1e-4, 1] as in ``engine.levenberg_marquardt``). Solver: the dense
QR ``LeastSquaresFactor`` for small problems, the sparse ``SparseNormalFactor`` above."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from .. import linearity
from ..assemble import variance_factor
from ..covariance import ObservationCovariance
from ..deadline import check_deadline
from ..diagnostics import diagnose_groups, summarize
from ..errors import InvalidInput, NotConverged
from ..gauge import GaugeCovariance
from ..groups import Groups
from ..linalg import LeastSquaresFactor
from ..result import Convergence, TestOptions
from ..sparse import SparseNormalFactor
from ..stats import TestLevels
from . import datum
from .observations import NetworkModel, parse
from .result import ErrorEllipses, GaugeInfo, NetworkResult

TOLERANCE = 1e-8
ROUNDING_STEP = 1e-6
ALIGN_ROUNDS = 20        # fit / minimum-norm move alternations for linearised freedoms
OMEGA_RESOLUTION = 1e-8   # relative: decreases of Ω below this are not resolved by rounding
MAX_ITERATIONS = 50
DENSE_MAX_UNKNOWNS = 300
DENSE_MAX_ENTRIES = 2_000_000
METHOD = "minimum norm on the datum points (S-transformation, seed (15.6))"


# -- solvers ----------------------------------------------------------------------------------
class _Dense:
    path = "dense"

    def __init__(self, Jw: sp.csr_matrix, names: Sequence[str]) -> None:
        self.factor = LeastSquaresFactor(Jw.toarray(), names, path=("points",))
        self.nnz_normal = int((abs(Jw.T) @ abs(Jw)).nnz)
        self.nnz_factor = None

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        return self.factor.solve(rhs)

    def solve_normal(self, R: np.ndarray) -> np.ndarray:
        F = self.factor.F
        return F @ (F.T @ R)

    def blocks(self, idx: np.ndarray) -> np.ndarray:
        Fi = self.factor.F[idx]                             # B×m×U
        return Fi @ np.swapaxes(Fi, -1, -2)


class _Sparse:
    path = "sparse"

    def __init__(self, Jw: sp.csr_matrix, names: Sequence[str]) -> None:
        self.factor = SparseNormalFactor(Jw, names, path=("points",))
        self.nnz_normal = self.factor.nnz_normal
        self.nnz_factor = self.factor.nnz_factor

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        return self.factor.solve(rhs)

    def solve_normal(self, R: np.ndarray) -> np.ndarray:
        return self.factor.solve_normal(R)

    def blocks(self, idx: np.ndarray) -> np.ndarray:
        return self.factor.covariance_blocks(idx)


def _choose_solver(choice: str, n_rows: int, n_unknowns: int):
    if choice not in ("auto", "dense", "sparse"):
        raise InvalidInput("solver must be 'auto', 'dense' or 'sparse'", path=("solver",))
    if choice == "auto":
        small = n_unknowns <= DENSE_MAX_UNKNOWNS and n_rows * n_unknowns <= DENSE_MAX_ENTRIES
        choice = "dense" if small else "sparse"
    return _Dense if choice == "dense" else _Sparse


# -- stochastic model -------------------------------------------------------------------------
def _stochastic(model: NetworkModel) -> tuple[Groups, ObservationCovariance, sp.csr_matrix]:
    """One group per observation (consecutive rows), its covariance, and the sparse
    block-diagonal whitening L⁻¹ (Σ = L Lᵀ, Cholesky per block as in ObservationCovariance)."""
    dims = np.diff(model.obs_rows)
    g = Groups.__new__(Groups)
    g.n_obs = model.n_rows
    g.dimension = dims.astype(np.int64)
    g.order = np.arange(model.n_rows)
    g.offsets = model.obs_rows.astype(np.int64)
    g.scalar = bool(np.all(dims == 1))
    g.by_dimension = {}
    pos = np.empty(model.n_obs, dtype=np.int64)
    for d in np.unique(dims):
        gids = np.flatnonzero(dims == d)
        pos[gids] = np.arange(gids.size)
        g.by_dimension[int(d)] = (gids, model.obs_rows[gids][:, None] + np.arange(d))
    stacks = {d: np.empty((gids.size, d, d)) for d, (gids, _i) in g.by_dimension.items()}
    for b in model.blocks:
        stacks[b.m][pos[b.obs]] = b.cov
    cov = ObservationCovariance("blocks", model.n_rows, blocks=stacks, groups=g,
                                path=("observations",))
    rows, cols, vals = [], [], []
    for d, (_gids, idx) in g.by_dimension.items():
        Li = np.linalg.inv(np.linalg.cholesky(stacks[d]))
        rows.append(np.broadcast_to(idx[:, :, None], Li.shape).ravel())
        cols.append(np.broadcast_to(idx[:, None, :], Li.shape).ravel())
        vals.append(Li.ravel())
    Linv = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(model.n_rows, model.n_rows))
    return g, cov, Linv


# -- estimation -------------------------------------------------------------------------------
def _gauss_newton(model: NetworkModel, Linv: sp.csr_matrix, observed: np.ndarray,
                  x: np.ndarray, keep: np.ndarray, solver_class, redundancy: int):
    """Gauss–Newton with step halving on the parameters ``keep`` (the others held). The normal
    equations are refactorised only when the iteration slows down: a step with the factor of
    an earlier iterate, N₀⁻¹ J(x)ᵀ r(x), has the same fixed point (the gradient vanishes) and
    converges linearly at the rate of the geometry's change, so good approximate coordinates
    cost two factorisations instead of one per iteration."""
    names = [model.parameter_names[j] for j in keep]
    cmap = np.full(model.n_params, -1, dtype=np.int64)
    cmap[keep] = np.arange(keep.size)
    f, J = model.evaluate(x, columns=cmap)
    r = -(Linv @ model.residual(f, observed))
    omega = float(r @ r)
    history: list[dict[str, Any]] = [{"iteration": 0, "omega": omega, "step": None,
                                      "max_step_over_sigma": None, "refactorised": None}]
    solver = None
    previous = np.inf
    for it in range(1, MAX_ITERATIONS + 1):
        check_deadline()
        Jw = (Linv @ J).tocsr()
        fresh = solver is None
        if fresh:
            solver = solver_class(Jw, names)
        dx = solver.solve_normal(Jw.T @ r)
        col = np.sqrt(np.asarray(Jw.multiply(Jw).sum(axis=0)).ravel())
        s0 = np.sqrt(omega / redundancy) if redundancy > 0 else 1.0
        bound = float(np.max(np.abs(dx) * col) / np.clip(s0, 1e-4, 1.0)) if dx.size else 0.0
        # a step whose predicted decrease ‖Ã dx‖² is below the resolution of Ω (rounding of
        # the residuals of large coordinates) is taken whole: comparing Ω's there is noise
        tiny = float(np.sum(np.square(Jw @ dx))) <= OMEGA_RESOLUTION * omega
        t = 1.0
        for _ in range(30):
            x_try = x.copy()
            x_try[keep] += t * dx
            f_try, J_try = model.evaluate(x_try, columns=cmap)
            r_try = -(Linv @ model.residual(f_try, observed))
            om_try = float(r_try @ r_try)
            if np.isfinite(om_try) and (om_try <= omega * (1 + 1e-10) + 1e-300 or (
                    tiny and t == 1.0 and om_try <= omega * (1 + 1e-6))):
                break
            t *= 0.5
        else:
            om_try = np.inf
        accepted = bool(np.isfinite(om_try))
        omega_before = omega
        history.append({"iteration": it, "omega": om_try if accepted else omega,
                        "step": t if accepted else 0.0, "max_step_over_sigma": bound,
                        "refactorised": fresh})
        if accepted:
            x, f, J, r, omega = x_try, f_try, J_try, r_try, om_try
        if bound < TOLERANCE:
            return x, history, f"step below {TOLERANCE:g} standard deviations"
        # the rounding floor: with (nearly) exact data σ̂0 is tiny and the step in its units
        # stalls above the tolerance; a step of a fresh factor that is below ROUNDING_STEP a
        # priori standard deviations and no longer reduces Ω is as converged as it gets
        theoretical = bound * float(np.clip(s0, 1e-4, 1.0))
        if fresh and theoretical < ROUNDING_STEP and om_try >= omega_before * (1 - 1e-12):
            return x, history, (f"stationary within rounding (step {theoretical:.2g} a priori "
                                "standard deviations, Ω no longer decreases)")
        if not accepted and fresh:
            if bound < 1e-4:
                return x, history, "stationary within rounding"
            raise NotConverged("Gauss–Newton cannot reduce the weighted sum of squared "
                               f"residuals although the step is {bound:.3g} standard "
                               "deviations: the approximate coordinates are too poor",
                               path=("points",), history=history)
        if t < 1.0 or bound > 0.1 * previous:
            solver = None                                   # slow: refactorise
        previous = bound
    raise NotConverged(f"no convergence within {MAX_ITERATIONS} iterations (last step "
                       f"{bound:.3g} standard deviations)", path=("points",), history=history)


# -- presentation -----------------------------------------------------------------------------
def error_ellipses(cov: np.ndarray, cov_emp: np.ndarray | None, unit: float
                   ) -> ErrorEllipses | None:
    """Standard ellipses / ellipsoids of a stack of 2×2 / 3×3 covariances; azimuth of the
    major axis (2D) in [0, π) divided by ``unit`` (radians per angle unit)."""
    d = cov.shape[-1]
    if d == 1:
        return None
    lam, V = np.linalg.eigh(cov)
    lam, V = lam[:, ::-1], V[:, :, ::-1]
    semi = np.sqrt(np.clip(lam, 0.0, None))
    zero = ~(np.abs(cov).reshape(len(cov), -1).max(axis=1) > 0)
    V[zero] = np.eye(d)
    az = None
    if d == 2:
        az = np.mod(np.arctan2(V[:, 0, 0], V[:, 1, 0]), np.pi)
        az[zero] = 0.0
        az = az / unit
    semi_e = None
    if cov_emp is not None:
        semi_e = np.sqrt(np.clip(np.linalg.eigvalsh(cov_emp)[:, ::-1], 0.0, None))
    return ErrorEllipses(semi_axes=semi, axes=V, azimuth=az, semi_axes_empirical=semi_e)


def _in_units(diag, model: NetworkModel):
    """Diagnostics with residuals, estimated errors and MDBs of angles in angle_unit."""
    row = np.where(model.row_angular, 1.0 / model.unit, 1.0)
    grp = row[model.obs_rows[:-1]]
    return replace(diag, residual=diag.residual * row, estimated_error=diag.estimated_error * row,
                   mdb=diag.mdb * grp)


def _datum_points(spec: dict, model: NetworkModel) -> tuple[np.ndarray, bool]:
    given = spec.get("datum")
    if not given or given.get("points") is None:
        return np.flatnonzero(~model.fixed), False
    index = {n: i for i, n in enumerate(model.names)}
    out = []
    for k, nm in enumerate(given["points"]):
        if nm not in index:
            raise InvalidInput(f"unknown point {nm!r}", path=("datum", "points", k))
        out.append(index[nm])
    if len(set(out)) != len(out):
        raise InvalidInput("a datum point is named twice", path=("datum", "points"))
    if not out:
        raise InvalidInput("datum.points must name at least one point", path=("datum", "points"))
    return np.asarray(out, dtype=np.int64), True


def _pairs(spec: dict, model: NetworkModel) -> list[tuple[int, int]]:
    index = {n: i for i, n in enumerate(model.names)}
    out = []
    for k, pair in enumerate(spec.get("relative") or []):
        if len(pair) != 2:
            raise InvalidInput("a relative pair names two points", path=("relative", k))
        ij = []
        for c, nm in enumerate(pair):
            if nm not in index:
                raise InvalidInput(f"unknown point {nm!r}", path=("relative", k, c))
            ij.append(index[nm])
        if ij[0] == ij[1]:
            raise InvalidInput("a relative pair needs two different points",
                               path=("relative", k, 1))
        out.append((ij[0], ij[1]))
    return out


# networks up to this many free unknowns get the second-order bias check (2 U evaluations)
LINEARITY_MAX_UNKNOWNS = 200


def _linearity(model: NetworkModel, Linv, x: np.ndarray, keep: np.ndarray, vf):
    """``engine.linearity.gauss_markov`` in the unknowns ``keep`` (the datum held by the
    others); None for larger networks."""
    if keep.size > LINEARITY_MAX_UNKNOWNS:
        return None

    def linearise(xk: np.ndarray) -> np.ndarray:
        xx = x.copy()
        xx[keep] = xk
        return (Linv @ model.evaluate(xx)[1]).tocsc()[:, keep].toarray()

    s0 = 1.0 if vf.estimate is None else float(np.sqrt(vf.estimate))
    return linearity.gauss_markov(linearise, x[keep], linearise(x[keep]), s0)


# -- the entry point --------------------------------------------------------------------------
def adjust_network(spec: dict[str, Any], options: TestOptions | None = None, *,
                   variance_scale: np.ndarray | None = None) -> NetworkResult:
    """Adjust the network ``spec`` (the request of POST /v1/adjust/network as plain data:
    dimension, angle_unit, points, observations, std_models, datum, relative, solver) with
    the test levels ``options``; ``variance_scale`` (one factor per observation, optional)
    multiplies each observation's stated covariance (variance components,
    ``engine.network.strategies``). Raises engine.errors with request paths."""
    levels = TestLevels(options)
    model = parse(spec)
    if variance_scale is not None:
        scale = np.asarray(variance_scale, dtype=float).reshape(model.n_obs)
        for b in model.blocks:
            b.cov = b.cov * scale[b.obs][:, None, None]
    pairs = _pairs(spec, model)
    dp, datum_given = _datum_points(spec, model)
    groups, cov, Linv = _stochastic(model)
    observed = model.observed()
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
    w = datum.datum_weights(model, dp)
    degree = np.diff(Jw0.tocsc().indptr).astype(float)
    held = datum.hold(defect, w, degree) if k else np.zeros(0, np.int64)
    keep = np.setdiff1d(np.arange(U), held)
    redundancy = N - (U - k)
    solver_class = _choose_solver(spec.get("solver") or "auto", N, keep.size)
    x, history, criterion = _gauss_newton(model, Linv, observed, x, keep, solver_class,
                                          redundancy)
    held_by_observation = any(b.kind == "coordinates" for b in model.blocks)

    def whitened_jacobian(x_: np.ndarray) -> sp.csr_matrix:
        return (Linv @ model.evaluate(x_)[1]).tocsr()

    if k:
        x = datum.align(model, x, defect, dp,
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
                x_fit = _gauss_newton(model, Linv, observed, x, keep, solver_class,
                                      redundancy)[0]
                x = datum.align(model, x_fit, defect, dp, jacobian=whitened_jacobian)
                step = np.abs(x - x_fit)[: model.n_point_params]
                if np.max(step, initial=0.0) <= 1e-12 * scale:
                    break
    check_deadline()
    f, J = model.evaluate(x)
    Jfull = (Linv @ J).tocsr()
    names_keep = [model.parameter_names[j] for j in keep]
    solver = solver_class(Jfull[:, keep].tocsr(), names_keep)
    v = model.residual(f, observed)
    vw = Linv @ v
    vf = variance_factor(float(vw @ vw), redundancy, levels)
    diag = diagnose_groups(solver.factor, cov, groups, v, levels, None)
    diag = _in_units(diag, model)
    summary = linearity.judged(summarize(diag, vf, False),
                               _linearity(model, Linv, x, keep, vf))
    convergence = Convergence(converged=True, iterations=len(history) - 1, history=history,
                              method="gauss-newton", criterion=criterion)

    # covariance blocks: Σ₀ of the reduced problem, moved to the minimum-norm datum
    red = np.full(U, -1, dtype=np.int64)
    red[keep] = np.arange(keep.size)

    def sigma0_blocks(index_list: list[np.ndarray]) -> list[np.ndarray]:
        out: list[np.ndarray | None] = [None] * len(index_list)
        by_len: dict[int, list[int]] = {}
        for n_, ia in enumerate(index_list):
            by_len.setdefault(ia.size, []).append(n_)
        for members in by_len.values():
            idx = np.stack([index_list[n_] for n_ in members])
            out_m = _masked_blocks(solver, red[idx])
            for n_, blk in zip(members, out_m, strict=True):
                out[n_] = blk
        return out

    if k:
        at_x = datum.refit(model, defect, Jfull, model.split(x)[0]) \
            if held_by_observation or not symmetric else defect
        G = datum.field_columns(model, at_x.fields, model.split(x)[0], center, Jfull)

        def solve_sigma0(R: np.ndarray) -> np.ndarray:
            out = np.zeros_like(R)
            out[keep] = solver.solve_normal(R[keep])
            return out

        gc = GaugeCovariance(solve_sigma0, sigma0_blocks, G, w, names=defect.names)
        blocks_of = gc.blocks
    else:
        blocks_of = sigma0_blocks

    P, d = len(model.names), model.dim
    free_pts = np.flatnonzero(~model.fixed)
    pt_cov = np.zeros((P, d, d))
    if free_pts.size:
        pt_cov[free_pts] = np.stack(blocks_of(list(model.pcol[free_pts])))
    n_sets = len(model.set_names)
    if n_sets:
        ocols = model.n_point_params + np.arange(n_sets)
        o_var = np.stack(blocks_of([np.array([c]) for c in ocols]))[:, 0, 0]
    else:
        o_var = np.zeros(0)
    s2 = vf.estimate
    X, o = model.split(x)
    coords = X + model.origin
    control = np.flatnonzero(model.fixed)       # fixed points exactly as given (no round trip
    if control.size:                            # through the origin, which may cost an ulp)
        coords[control] = [spec["points"][p]["coordinates"] for p in control]
    std = np.sqrt(np.clip(np.einsum("pii->pi", pt_cov), 0.0, None))
    pt_emp = pt_cov * s2 if s2 is not None else None

    rel_cov = np.zeros((len(pairs), d, d))
    diff = np.zeros((len(pairs), d))
    if pairs:
        Dm = np.hstack([-np.eye(d), np.eye(d)])
        union = [np.concatenate([model.pcol[a], model.pcol[b]]) for a, b in pairs]
        live = [np.flatnonzero(ia >= 0) for ia in union]
        use = [n_ for n_, sel in enumerate(live) if sel.size]
        got = blocks_of([union[n_][live[n_]] for n_ in use]) if use else []
        for n_, blk in zip(use, got, strict=True):
            full = np.zeros((2 * d, 2 * d))
            full[np.ix_(live[n_], live[n_])] = blk
            rel_cov[n_] = Dm @ full @ Dm.T
        for n_, (a, b) in enumerate(pairs):
            diff[n_] = X[b] - X[a]
    rel_emp = rel_cov * s2 if s2 is not None else None

    unit = model.unit
    ang = model.row_angular
    scale = np.where(ang, 1.0 / unit, 1.0)
    obs_std = np.sqrt(np.clip(np.concatenate(
        [np.diagonal(blk, axis1=1, axis2=2).ravel() for blk in _cov_rows(model)]), 0, None))
    obs_std = obs_std[_row_order(model)]
    values = x.copy()
    free = model.pcol >= 0
    values[model.pcol[free]] = coords[free]
    values[model.n_point_params:] = wrap_positive(o) / unit
    gauge = None
    if k:
        gauge = GaugeInfo(defect=k, freedoms=list(defect.names),
                          datum_points=[model.names[p] for p in dp if not model.fixed[p]],
                          method=METHOD, held_parameters=[model.parameter_names[j] for j in held])
    return NetworkResult(
        dimension=d, angle_unit=model.angle_unit, point_names=list(model.names),
        point_fixed=model.fixed.copy(), coordinates=coords, covariance=pt_cov,
        covariance_empirical=pt_emp, std=std,
        std_empirical=std * np.sqrt(s2) if s2 is not None else None,
        ellipses=error_ellipses(pt_cov, pt_emp, unit) if d > 1 else None,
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
        solver={"path": solver.path, "unknowns": int(keep.size), "observations": int(N),
                "nnz_normal": solver.nnz_normal, "nnz_factor": solver.nnz_factor,
                "ordering": solver.factor.ordering if solver.path == "sparse" else None},
        covariance_blocks=blocks_of)


def wrap_positive(a: np.ndarray) -> np.ndarray:
    """Angle in [0, 2π)."""
    return np.mod(a, 2.0 * np.pi)


def _masked_blocks(solver, idx: np.ndarray) -> np.ndarray:
    """Σ₀ blocks for reduced indices (−1: held parameter, zero rows and columns)."""
    mask = idx >= 0
    out = solver.blocks(np.where(mask, idx, 0))
    return out * (mask[:, :, None] & mask[:, None, :])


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
            out[rows] += model.origin
    return out

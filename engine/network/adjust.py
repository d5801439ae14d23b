"""Network adjustment (issue 7): Gauss–Newton on the whitened sparse Jacobian, the datum of free
networks (``engine.network.datum``), the self-diagnosis, point covariances and ellipses.

Each observation is one group, whitened by its σ (scalars) or the Cholesky factor of its block
(coordinates, baselines). Converged when every step is below 1e-8 standard deviations
(σ_j ≥ 1/√N_jj bounds the step in σ without a selected inverse per iteration, with the
empirical σ̂0 clipped to [1e-4, 1] as in ``engine.levenberg_marquardt``). Solver: the dense
QR ``LeastSquaresFactor`` for small problems, the sparse ``SparseNormalFactor`` above."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields, replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from .. import linearity
from ..assemble import variance_factor
from ..covariance import ObservationCovariance
from ..deadline import check_deadline
from ..diagnostics import diagnose_groups, summarize
from ..errors import (
    DegenerateConfiguration,
    DisconnectedNetwork,
    EngineError,
    InvalidInput,
    NotConverged,
    RankDeficient,
)
from ..gauge import GaugeCovariance
from ..groups import Groups
from ..linalg import LeastSquaresFactor
from ..result import Convergence, TestOptions
from ..sparse import SparseNormalFactor
from ..stats import TestLevels
from . import approximate, datum, reading
from .observations import NetworkModel, fixed_axes, incidence, parse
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

    @property
    def nnz_factor(self) -> int:       # a property: a Gauss–Newton factor never exports its L
        return self.factor.nnz_factor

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
def observation_groups(model: NetworkModel) -> list[np.ndarray]:
    """The observation groups (observation indices each): one per observation, except that
    the observations of a ``correlated`` entry form one group, placed at its first
    observation (groups ordered by their first observation)."""
    entry_of = {int(g): e for e, (ids, _C) in enumerate(model.correlated) for g in ids}
    out, done = [], set()
    for k in range(model.n_obs):
        e = entry_of.get(k)
        if e is None:
            out.append(np.array([k]))
        elif e not in done:
            done.add(e)
            out.append(model.correlated[e][0])
    return out


def _stochastic(model: NetworkModel) -> tuple[Groups, ObservationCovariance, sp.csr_matrix]:
    """One group per observation (consecutive rows) — or per ``correlated`` entry
    (``observation_groups``) —, its covariance, and the sparse block-diagonal whitening L⁻¹
    (Σ = L Lᵀ, Cholesky per block as in ObservationCovariance)."""
    if model.correlated:
        return _correlated_stochastic(model)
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
    return g, cov, _whitening(g, stacks, model.n_rows)


def _whitening(g: Groups, stacks: dict[int, np.ndarray], n_rows: int) -> sp.csr_matrix:
    """The sparse whitening L⁻¹ (block diagonal along the groups ``g``; Σ_g = L Lᵀ) of the
    covariance blocks ``stacks`` (per dimension, in the order of ``g.by_dimension``)."""
    rows, cols, vals = [], [], []
    for d, (_gids, idx) in g.by_dimension.items():
        Li = np.linalg.inv(np.linalg.cholesky(stacks[d]))
        rows.append(np.broadcast_to(idx[:, :, None], Li.shape).ravel())
        cols.append(np.broadcast_to(idx[:, None, :], Li.shape).ravel())
        vals.append(Li.ravel())
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(n_rows, n_rows))


def _correlated_stochastic(model: NetworkModel
                           ) -> tuple[Groups, ObservationCovariance, sp.csr_matrix]:
    """``_stochastic`` with correlated entries: the groups' rows need not be consecutive."""
    members = observation_groups(model)
    own = {}
    for b in model.blocks:
        for n, k in enumerate(b.obs):
            own[int(k)] = b.cov[n]
    whole = {int(ids[0]): C for ids, C in model.correlated}
    rows_of = [np.concatenate([np.arange(model.obs_rows[k], model.obs_rows[k + 1])
                               for k in ids]) for ids in members]
    g = Groups(model.n_rows, rows_of, path=("correlated",))
    stacks = {}
    for d, (gids, _idx) in g.by_dimension.items():
        stacks[d] = np.stack([whole[int(members[j][0])] if int(members[j][0]) in whole
                              else own[int(members[j][0])] for j in gids])
    cov = ObservationCovariance("blocks", model.n_rows, blocks=stacks, groups=g,
                                path=("correlated",))
    return g, cov, _whitening(g, stacks, model.n_rows)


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
    grp = row[[model.obs_rows[ids[0]] for ids in observation_groups(model)]
              if model.correlated else model.obs_rows[:-1]]
    return replace(diag, residual=diag.residual * row, estimated_error=diag.estimated_error * row,
                   mdb=diag.mdb * grp)


def _datum_coordinates(spec: dict, model: NetworkModel) -> tuple[np.ndarray, bool]:
    """The coordinates of the minimum-norm datum (P×d bools; only free ones count) and
    whether the request chose them: ``datum.points`` items are a point name (every free axis
    of the point) or {"point": name, "axes": [...]} (only those axes)."""
    given = spec.get("datum")
    if not given or given.get("points") is None:
        return model.pcol >= 0, False
    index = {n: i for i, n in enumerate(model.names)}
    out = np.zeros(model.pcol.shape, dtype=bool)
    seen = set()
    for k, item in enumerate(given["points"]):
        path = ("datum", "points", k)
        if isinstance(item, dict):
            nm, axes = item.get("point"), item.get("axes")
            path = (*path, "point")
        else:
            nm, axes = item, None
        if nm not in index:
            raise InvalidInput(f"unknown point {nm!r}", path=path)
        if nm in seen:
            raise InvalidInput("a datum point is named twice", path=("datum", "points"))
        seen.add(nm)
        p = index[nm]
        if axes is None:
            out[p] = True
        else:
            want = fixed_axes(list(axes), model.dim, ("datum", "points", k, "axes"))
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
    dimension, angle_unit, points, observations, correlated, std_models, datum, relative,
    solver, options.confidence) with the test levels ``options``; ``variance_scale`` (one
    factor per observation, optional) multiplies each observation's stated covariance
    (variance components, ``engine.network.strategies``). Missing coordinates are computed
    first (``engine.network.approximate``). Raises engine.errors with request paths; a
    network in parts that no observation connects, which one datum cannot hold, is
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


def _adjust(spec: dict[str, Any], options: TestOptions | None,
            variance_scale: np.ndarray | None) -> NetworkResult:
    levels = TestLevels(options)
    computed: dict[str, list[float]] = {}
    if approximate.missing(spec):
        spec, computed = approximate.approximate_coordinates(spec)
    model = parse(spec)
    if variance_scale is not None:
        scale = np.asarray(variance_scale, dtype=float).reshape(model.n_obs)
        for b in model.blocks:
            b.cov = b.cov * scale[b.obs][:, None, None]
        model.correlated = [(ids, C * np.sqrt(np.outer(scale[ids], scale[ids])))
                            for ids, C in model.correlated]
    pairs = _pairs(spec, model)
    dmask, datum_given = _datum_coordinates(spec, model)
    dp = np.flatnonzero(dmask.any(axis=1))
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
    w = datum.datum_weights(model, dmask)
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
                x_fit = _gauss_newton(model, Linv, observed, x, keep, solver_class,
                                      redundancy)[0]
                x = datum.align(model, x_fit, defect, dmask, jacobian=whitened_jacobian)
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
    single = _single_direction_groups(model)
    if single.size:
        summary = _summary_without(diag, vf, single, model)
    else:
        summary = summarize(diag, vf, False)
    summary = linearity.judged(summary, _linearity(model, Linv, x, keep, vf))
    members = observation_groups(model) if model.correlated else None
    read = _reading(model, diag, vw, groups, members, redundancy, float(vw @ vw), spec)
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
    pt_cov = np.zeros((P, d, d))
    full = np.flatnonzero(np.all(model.pcol >= 0, axis=1))
    if full.size:
        pt_cov[full] = np.stack(blocks_of(list(model.pcol[full])))
    part = np.flatnonzero(np.any(model.pcol >= 0, axis=1) & np.any(model.pcol < 0, axis=1))
    if part.size:                              # partially fixed: the free axes' block
        live = [np.flatnonzero(model.pcol[p] >= 0) for p in part]
        for p, ax, blk in zip(part, live, blocks_of([model.pcol[p][a] for p, a in
                                                     zip(part, live, strict=True)]),
                              strict=True):
            pt_cov[p][np.ix_(ax, ax)] = blk
    n_sets = len(model.set_names)
    if n_sets:
        ocols = model.n_point_params + np.arange(n_sets)
        o_var = np.stack(blocks_of([np.array([c]) for c in ocols]))[:, 0, 0]
    else:
        o_var = np.zeros(0)
    s2 = vf.estimate
    X, o = model.split(x)
    coords = X + model.origin
    for p, a in zip(*np.nonzero(model.fixed), strict=True):   # fixed coordinates exactly as
        coords[p, a] = spec["points"][p]["coordinates"][a]   # given (no round trip via origin)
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
                          datum_points=[model.names[p] for p in dp],
                          method=METHOD, held_parameters=[model.parameter_names[j] for j in held])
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
        solver={"path": solver.path, "unknowns": int(keep.size), "observations": int(N),
                "nnz_normal": solver.nnz_normal, "nnz_factor": solver.nnz_factor,
                "ordering": solver.factor.ordering if solver.path == "sparse" else None},
        covariance_blocks=blocks_of, approximate=computed,
        row_redundancy=reading.row_redundancy(solver.factor, cov, groups))


def _single_direction_groups(model: NetworkModel) -> np.ndarray:
    """Groups of the directions that are alone in their set (and not in a correlated
    entry): each determines its own orientation and nothing else."""
    in_entry = {int(g) for ids, _ in model.correlated for g in ids}
    out = []
    for b in model.blocks:
        if b.kind == "direction":
            count = np.bincount(b.sets, minlength=len(model.set_names))
            alone = b.obs[count[b.sets] == 1]
            out.extend(int(k) for k in alone if int(k) not in in_entry)
    if not out:
        return np.zeros(0, np.int64)
    if not model.correlated:
        return np.asarray(sorted(out), dtype=np.int64)
    group_of = {int(ids[0]): g for g, ids in enumerate(observation_groups(model))
                if ids.size == 1}
    return np.asarray(sorted(group_of[k] for k in out), dtype=np.int64)


SINGLE_DIRECTION = ("the only direction of its set: it determines its own orientation and "
                    "nothing else (no check, no effect on the coordinates)")


def _summary_without(diag, vf, single: np.ndarray, model: NetworkModel):
    """The summary of the groups other than the single directions of their sets (``single``;
    labelled with their own numbers), which get their reason and one message instead of the
    zero-redundancy alarm."""
    n = diag.n_groups
    keep = np.setdiff1d(np.arange(n), single)
    g = diag.groups
    sizes = g.dimension[keep]
    mask = np.ones(n, dtype=bool)
    mask[single] = False
    rows = np.flatnonzero(np.repeat(mask, g.dimension))     # group-major rows of the kept
    sub = Groups.__new__(Groups)
    sub.n_obs = int(rows.size)
    sub.dimension = sizes
    sub.order = np.arange(rows.size)
    sub.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    sub.scalar = bool(np.all(sizes == 1))
    sub.by_dimension = {}
    per_group = {f.name for f in fields(diag) if isinstance(getattr(diag, f.name), np.ndarray)
                 and getattr(diag, f.name).shape[:1] == (n,)}
    changes = {name: getattr(diag, name)[keep] for name in per_group}
    changes.update(groups=sub, residual=diag.residual[rows],
                   estimated_error=diag.estimated_error[rows],
                   reasons={i: diag.reasons[int(k)] for i, k in enumerate(keep)
                            if int(k) in diag.reasons})
    for k in single:
        diag.reasons[int(k)] = SINGLE_DIRECTION
    summary = summarize(replace(diag, **changes), vf, False, group_ids=keep)
    summary.messages.append(f"{single.size} direction set(s) of a single direction (first: "
                            f"group {int(single[0])}): each determines only its own "
                            "orientation; not tested, no effect on the coordinates")
    return summary


def _reading(model: NetworkModel, diag, vw: np.ndarray, groups: Groups,
             members: list[np.ndarray] | None, redundancy: int, omega: float,
             spec: dict) -> dict[str, Any]:
    """What surveyors read (``engine.network.reading``): m0′/m0 per type, the largest decrease
    of m0, the confidence scales."""
    omega_g = reading.group_omega(vw, groups.order, groups.offsets)
    if members is None:
        kinds, count = list(model.obs_kind), np.ones(model.n_obs, dtype=np.int64)
    else:
        kinds = []
        for ids in members:
            ks = {model.obs_kind[int(k)] for k in ids}
            kinds.append(ks.pop() if len(ks) == 1 else "correlated")
        count = np.array([ids.size for ids in members], dtype=np.int64)
    dims = groups.dimension
    X = np.where(diag.available, dims * np.square(diag.test_statistic), np.nan)
    worst = reading.largest_m0_decrease(X, dims, np.asarray(diag.available, dtype=bool),
                                        omega, redundancy)
    if worst is not None:
        g = worst["group"]
        worst["observation"] = int(g) if members is None else int(min(members[g]))
    p = (spec.get("options") or {}).get("confidence")
    conf = reading.confidence(reading.DEFAULT_CONFIDENCE if p is None else float(p),
                              redundancy)
    return {"m0_by_type": reading.m0_by_type(kinds, count, omega_g, diag.redundancy),
            "largest_m0_decrease": worst, "confidence": conf}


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
            out[rows] += np.tile(model.origin, b.m // model.dim)
    return out

"""Non-linear Gauss–Helmert model g(x, l + v) = 0, D(l) = Σ (Förstner ch. 7.5, Algorithm 2).

Observations come in I independent groups l_i (d values each) and every group has its own c
constraints g_i(x, y_i) = 0 (Förstner (7.15)). Each iteration linearises at the current parameters
x^a and fitted observations y^a (7.95)–(7.96) and solves the quasi Gauss–Markov model
c_g + v_g = X Δx, D(c_g) = Bᵀ Σ B (7.115) with, corrected from Förstner,

    c_g = −(g(x^a, y^a) + B (l − y^a))          [Förstner (7.99) writes −g(x^a, l): that is only
                                                 right in the first iteration, where y^a = l]
    v   = Σ Bᵀ (B Σ Bᵀ)⁻¹ (c_g − X Δx),  y^a ← l + v               (7.103), (7.128)

(with B = ∂g/∂y = Yᵀ of Förstner, and the sign of (7.93) corrected: Δx = x − x^a). Σ may be
singular — observations held fixed — as long as every B_i Σ_i B_iᵀ is regular (Förstner 6.5.2).
Parameters may live on manifolds (``ParameterSpace``: tangent-space updates, (7.78)–(7.88)),
and may obey constraints h(x) = 0, eliminated in each iteration through the null space of ∂h/∂x.
The self-diagnosis tests the constraint groups in the quasi Gauss–Markov model (Förstner 6.5.1)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from . import linearity
from .assemble import assemble_result, interest_indices, parameter_names_for
from .covariance import ObservationCovariance, _batched_lower_solve, covariance_or_sigma
from .deadline import check_deadline
from .errors import (
    EngineError,
    InvalidInput,
    NonFiniteResult,
    NotConverged,
    NotEnoughObservations,
    RankDeficient,
    SingularConstraints,
)
from .groups import Groups
from .linalg import LeastSquaresFactor
from .manifolds import Euclidean, ParameterSpace
from .observation_block import Constraint, ConstraintKernel, ObservationBlock
from .priors import ParameterPrior, prior_block
from .result import Convergence, EstimationResult, TestOptions

__all__ = ["BlockLinearisation", "GaussHelmertIteration", "Linearisation", "ObservationBlock",
           "PreparedBlock", "constraint_covariance", "constraint_null_space", "fit_gauss_helmert",
           "fit_gauss_helmert_blocks"]

EPS = np.finfo(float).eps


def _finite(a: np.ndarray, what: str) -> np.ndarray:
    # a finite sum has no inf/NaN term (one reduction); an overflowing sum is checked in full
    if not np.isfinite(a.sum()) and not np.isfinite(a).all():
        raise NonFiniteResult(f"the {what} is not finite at the current parameters",
                              path=("parameters",))
    return a


def _flat(space: ParameterSpace) -> bool:
    """Whether the tangent coordinates are the ambient ones (every block Euclidean, also with
    its own normalisation, e.g. the ellipse's): ∂x/∂δ = I, no product needed."""
    return all(isinstance(b, Euclidean) and type(b).ambient_jacobian is Euclidean.ambient_jacobian
               for b in space.blocks)


def _lower_solve(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """L_g X_g = B_g for the stack of lower triangular factors L_g of Σ_gg (B_g: vectors or
    matrices): 2×2 by forward substitution in closed form, other sizes as in
    ``_batched_lower_solve``."""
    if L.shape[-1] != 2:
        return _batched_lower_solve(L, B)
    tail = (slice(None),) + (None,) * (B.ndim - 2)
    X = np.empty(B.shape)
    X[:, 0] = B[:, 0] / L[:, 0, 0][tail]
    X[:, 1] = (B[:, 1] - L[:, 1, 0][tail] * X[:, 0]) / L[:, 1, 1][tail]
    return X


def _solve_blocks(S: np.ndarray, B: np.ndarray) -> np.ndarray:
    """S_g x_g = b_g for a stack of small symmetric matrices S_g (b_g: I×c vectors): 1×1 a
    division, 2×2 by Cramer's rule (forward stable for 2×2), larger ones by LAPACK."""
    if S.shape[-1] != 2:
        return _batched_lower_solve(S, B)
    s00, s01, s11 = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
    det = s00 * s11 - s01 * s01
    X = np.empty(B.shape)
    X[:, 0] = (s11 * B[:, 0] - s01 * B[:, 1]) / det
    X[:, 1] = (s00 * B[:, 1] - s01 * B[:, 0]) / det
    return X


def fit_gauss_helmert(constraint: Constraint, jacobian_x: Constraint, jacobian_y: Constraint,
                      start, observations, *, covariance: ObservationCovariance | None = None,
                      sigma: float | None = None, space: ParameterSpace | None = None,
                      parameter_names: Sequence[str] | None = None,
                      parameters_of_interest: Sequence[str | int] | None = None,
                      parameter_constraint: tuple[Callable, Callable] | None = None,
                      options: TestOptions | None = None, max_iterations: int = 100,
                      tolerance: float = 1e-8, extras: dict | None = None,
                      observations_path: tuple = ("observed",),
                      priors: ParameterPrior | None = None,
                      kernel: ConstraintKernel | None = None) -> EstimationResult:
    """Estimate x from ``observations`` (I×d: one row per group) with constraints
    ``constraint(x, Y) -> (I, c)``, Jacobians ``jacobian_x(x, Y) -> (I, c, U)`` (w.r.t. the
    ambient parameter vector) and ``jacobian_y(x, Y) -> (I, c, d)``. ``covariance`` is over the
    I·d observations in point-major order, diagonal or in blocks per row (may be singular).
    ``parameter_constraint = (h, dh/dx)`` adds h(x) = 0 (H equations). ``observations_path``
    names the observations' field in errors (row i is ``(*observations_path, i)``).
    The one-block case of ``fit_gauss_helmert_blocks``. ``sigma``: the same standard deviation
    for every observed value instead of ``covariance`` (neither: σ = 1). ``kernel``: the same
    constraint compiled (one constraint per row, ``ConstraintKernel``)."""
    if covariance is None or sigma is not None:
        n_obs = int(np.size(np.asarray(observations, dtype=float)))
        covariance = covariance_or_sigma(covariance, sigma, n_obs)
        if covariance is None:
            covariance = ObservationCovariance.identity(n_obs)
    block = ObservationBlock(constraint, jacobian_x, jacobian_y, observations, covariance,
                             observations_path, kernel)
    return fit_gauss_helmert_blocks(
        [block], start, space=space, parameter_names=parameter_names,
        parameters_of_interest=parameters_of_interest,
        parameter_constraint=parameter_constraint, options=options,
        max_iterations=max_iterations, tolerance=tolerance, extras=extras, priors=priors)


@dataclass(frozen=True, slots=True)
class BlockLinearisation:
    """One block's quasi Gauss–Markov model at (x, Y) (Förstner 7.115): per group i the
    contradictions ``cg`` (I×c, c_g = −(g + B (l − y))), ``Bx`` = A = ∂g/∂x in tangent
    coordinates (I×c×k), ``By`` = B = ∂g/∂y (I×c×d), ``Sgg`` = Σ_gg = B Σ Bᵀ (I×c×c), its
    lower Cholesky factor ``Lgg`` and ``BS`` = B Σ (I×c×d, for the update of y (7.103))."""

    cg: np.ndarray
    Bx: np.ndarray
    By: np.ndarray
    Sgg: np.ndarray
    Lgg: np.ndarray
    BS: np.ndarray

    @property
    def c(self) -> int:
        """Constraints per group."""
        return self.cg.shape[1]


class PreparedBlock:
    """An ``ObservationBlock`` validated, with its d×d covariance blocks; ``linearise`` gives
    the quasi Gauss–Markov model of its constraints (Förstner 7.115)."""

    def __init__(self, block: ObservationBlock, space: ParameterSpace) -> None:
        path = block.path
        L = np.asarray(block.observations, dtype=float)
        if L.ndim != 2 or L.size == 0:
            raise InvalidInput("observations must be a non-empty I×d array", path=path)
        if not np.all(np.isfinite(L)):
            raise InvalidInput("observations contain a non-finite number", path=path)
        self.block, self.L, self.path, self.space = block, L, path, space
        self.n, self.d = n_pts, d = L.shape
        covariance = block.covariance
        if covariance.n_obs != n_pts * d or covariance.kind == "dense":
            raise InvalidInput("the Gauss–Helmert model needs the covariance per observation or "
                               f"in blocks per group of {d} observations", path=("covariance",))
        self.Sigma = covariance.group_blocks(Groups.uniform(n_pts, d))[d]     # I × d × d
        variances = np.einsum("ijj->ij", self.Sigma)
        self.sd_obs = np.sqrt(variances)
        # Σ diagonal: B Σ by a broadcast product (no batched matmul)
        self.variances = variances.copy() if covariance.kind == "diagonal" else None
        self.sd_safe = np.where(self.sd_obs > 0, self.sd_obs, 1.0)
        self.fixed = bool((self.sd_obs <= 0).any())
        self.kernel = block.kernel          # compiled c = 1 passes (gauss_helmert_kernels)
        if self.kernel is not None:
            from . import gauss_helmert_kernels  # lazily: numba loads here

            self.passes = gauss_helmert_kernels
            self.flat = _flat(space)
            self.L = np.ascontiguousarray(L)     # one compiled signature
            self.S = np.ascontiguousarray(self.Sigma)
            self.free = self.sd_obs > 0

    def values(self, x: np.ndarray, Y: np.ndarray, with_x: bool = True):
        """g (I), A = ∂g/∂x (I×U, ambient; None unless ``with_x``) and B = ∂g/∂y (I×d) from the
        block's compiled kernel, checked finite."""
        g, A, B = self.kernel.values(x, Y)
        bad = self.passes.first_non_finite(g, A, B, with_x)
        if bad:
            _finite(g if bad == 1 else (B if bad == 2 else A),
                    "constraint" if bad == 1 else "Jacobian of the constraint")
        return g, (A if with_x else None), B

    def projection(self, x: np.ndarray, Y: np.ndarray):
        """One pass of ``GaussHelmertIteration.project`` on this block (compiled kernel):
        (new fitted observations, Ω of the block, max |Δy|/σ), or None where a value is not
        finite."""
        try:
            g, _, B = self.values(x, Y, with_x=False)
        except NonFiniteResult:
            return None
        Y_new, omega, change = self.passes.scalar_projection(g, B, self.L, Y, self.S,
                                                             self.sd_safe, self.free)
        return None if np.isnan(omega) else (Y_new, omega, change)

    def observation_change(self, Y_new: np.ndarray, Y: np.ndarray) -> tuple[float, bool]:
        """max |ΔY|/σ over the observations with σ > 0, and whether every change is at the
        observations' own rounding level (|ΔY| ≤ 10³ ε max(|Y_new|, 1))."""
        if self.kernel is not None:
            change, rounding = self.passes.observation_change(Y_new, Y, self.sd_safe,
                                                              self.free, 1e3 * EPS)
            return change, rounding
        return self.change_over_sigma(Y_new, Y), bool(np.all(
            np.abs(Y_new - Y) <= 1e3 * EPS * np.maximum(np.abs(Y_new), 1.0)))

    def change_over_sigma(self, Y_new: np.ndarray, Y: np.ndarray) -> float:
        """max |ΔY| / σ over the observations with σ > 0."""
        r = np.abs(Y_new - Y) / self.sd_safe
        if self.fixed:
            r[self.sd_obs <= 0] = 0.0
        return float(r.max())

    def contradictions(self, x: np.ndarray, Y: np.ndarray):
        """c_g, B = ∂g/∂y, Σ_gg = B Σ Bᵀ and B Σ at (x, Y)."""
        b, n_pts, d = self.block, self.n, self.d
        if self.kernel is not None:
            g, _, By = self.values(x, Y, with_x=False)
            cg, sgg, BS = self.passes.scalar_contradictions(g, By, self.L, Y, self.S)
            return cg[:, None], By[:, None, :], sgg[:, None, None], BS[:, None, :]
        g = _finite(np.asarray(b.constraint(x, Y), dtype=float).reshape(n_pts, -1), "constraint")
        By = _finite(np.asarray(b.jacobian_y(x, Y), dtype=float).reshape(n_pts, g.shape[1], d),
                     "Jacobian of the constraint")
        cg = -(g + np.einsum("icd,id->ic", By, self.L - Y))
        BS = By * self.variances[:, None, :] if self.variances is not None else By @ self.Sigma
        return cg, By, BS @ np.swapaxes(By, 1, 2), BS

    def update(self, BS: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """The fitted observations l + Σ Bᵀ λ (7.103)."""
        return self.L + np.einsum("icd,ic->id", BS, lam)

    def linearise(self, x: np.ndarray, Y: np.ndarray) -> BlockLinearisation:
        """The block's quasi Gauss–Markov model at (x, Y) (Förstner 7.115)."""
        b, n_pts, space = self.block, self.n, self.space
        if self.kernel is not None:
            g, A, By = self.values(x, Y)
            cg1, sgg, BS = self.passes.scalar_contradictions(g, By, self.L, Y, self.S)
            if not self.flat:
                A = A @ space.ambient_jacobian(x)
            cg, Bx, By, Sgg, BS = (cg1[:, None], A[:, None, :], By[:, None, :],
                                   sgg[:, None, None], BS[:, None, :])
            c = 1
        else:
            Bx = np.asarray(b.jacobian_x(x, Y), dtype=float)  # first: models may cache ∂g/∂y
            cg, By, Sgg, BS = self.contradictions(x, Y)
            c = cg.shape[1]
            Bx = _finite(Bx.reshape(n_pts, c, space.size), "Jacobian of the constraint")
            if not space.euclidean:
                Bx = Bx @ space.ambient_jacobian(x)
        if c == 1:
            if not (Sgg > 0).all():
                i = int(np.argmin(Sgg[:, 0, 0]))
                raise SingularConstraints(
                    f"the covariance B Σ Bᵀ of the constraints of group {i} is singular: its "
                    "observations are held fixed (zero variance) in every direction the "
                    "constraint depends on, or the constraint does not depend on them",
                    path=(*self.path, i))
            return BlockLinearisation(cg, Bx, By, Sgg, np.sqrt(Sgg), BS)
        try:
            Lgg = np.linalg.cholesky(Sgg)
        except np.linalg.LinAlgError:
            w = np.linalg.eigvalsh(Sgg)
            i = int(np.argmin(w[:, 0] / np.maximum(w[:, -1], 1e-300)))
            raise SingularConstraints(
                f"the covariance B Σ Bᵀ of the constraints of group {i} is singular: its "
                "observations are held fixed (zero variance) in every direction the constraint"
                " depends on, or the constraint does not depend on them",
                path=(*self.path, i)) from None
        return BlockLinearisation(cg, Bx, By, Sgg, Lgg, BS)


def constraint_null_space(parameter_constraint: tuple[Callable, Callable], x: np.ndarray,
                          space: ParameterSpace) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """h(x), H_x = ∂h/∂x in tangent coordinates and a basis E of its null space: the
    corrections that keep h(x) = 0 to first order (the constraints must be independent)."""
    h = np.asarray(parameter_constraint[0](x), dtype=float).ravel()
    Hx = np.asarray(parameter_constraint[1](x), dtype=float).reshape(h.size, -1) \
        @ space.ambient_jacobian(x)
    E = linalg.null_space(Hx)
    if E.shape[1] != space.tangent_size - h.size:
        raise InvalidInput("the parameter constraints are not independent",
                           path=("parameter_constraints",))
    return h, Hx, E


@dataclass(frozen=True, slots=True)
class Linearisation:
    """The stacked quasi Gauss–Markov model of all blocks at (x, Y) and its solution: the
    blocks' ``parts``, the whitened design ``Xw`` (before the null space ``E`` of the
    parameter constraints, if any), its ``factor``, the tangent correction ``dx``, per block
    u = c_g − A Δx (= −v_g (7.120)) and the updated fitted observations ``Y`` (7.103),
    Ω = Σ uᵀ Σ_gg⁻¹ u and the ``reduction`` of the linearised Ω by the step, ‖X̃ Δx‖² (of the
    correction within the parameter constraints)."""

    parts: list[BlockLinearisation]
    Xw: np.ndarray
    E: np.ndarray | None
    factor: LeastSquaresFactor
    dx: np.ndarray
    u: list[np.ndarray]
    Y: list[np.ndarray]
    omega: float
    reduction: float = 0.0

    @property
    def c(self) -> list[int]:
        """Constraints per group, per block."""
        return [p.c for p in self.parts]

    @property
    def Sgg(self) -> list[np.ndarray]:
        """Σ_gg per block."""
        return [p.Sgg for p in self.parts]

    @property
    def jacobians(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(A, B) per block."""
        return [(p.Bx, p.By) for p in self.parts]


class GaussHelmertIteration:
    """The iteration of Förstner's Algorithm 2 (ch. 7.5) over prepared blocks from the start
    ``x``: ``step()`` linearises, solves and takes the (step-length controlled) correction;
    ``converged``, ``stopped`` (a non-finite step) and ``history`` tell where it stands.
    Converged when the corrections of the parameters and of the fitted observations are below
    ``tolerance`` empirical standard deviations (σ̂0 times the theoretical ones, σ̂0 floored at
    Ω's rounding level), or at their rounding level, or when the Gauss–Newton step reduces Ω by
    less than its rounding: nothing depends on a common scale of the observations' σs."""

    def __init__(self, prepared: Sequence[PreparedBlock], space: ParameterSpace, x: np.ndarray,
                 names: Sequence[str], *,
                 parameter_constraint: tuple[Callable, Callable] | None = None,
                 tolerance: float = 1e-8) -> None:
        self.prepared, self.space, self.names = list(prepared), space, names
        self.parameter_constraint, self.tolerance = parameter_constraint, tolerance
        self.flat = _flat(space)
        # the compiled passes when a block has a kernel (gauss_helmert_kernels), else None
        self.passes = next((pb.passes for pb in self.prepared if pb.kernel is not None), None)
        self.H = 0
        if parameter_constraint is not None:
            self.H = int(np.asarray(parameter_constraint[0](x)).size)
        self.x = x
        self.Ys = [pb.L.copy() for pb in self.prepared]
        self.n_con: int | None = None
        self.redundancy: int | None = None
        self.history: list[dict] = []
        self.converged = False
        self.stopped = False
        self.iteration = 0
        self.merit: float | None = None
        self.previous_ratio = np.inf
        self.sigma0 = 1.0          # σ̂0 of the last linearisation (the projection's tolerance)
        # the fitted observations' rounding level in σs: where the projection's change ends
        self.y_rounding = 1e3 * EPS * max(
            float(np.max(np.abs(pb.L) / pb.sd_safe, initial=0.0, where=pb.sd_obs > 0))
            for pb in self.prepared)

    def solve(self, x: np.ndarray, Ys: list[np.ndarray], final: bool = False) -> Linearisation:
        """One linearisation and its factor; the factor maps to the report coordinates
        (for the covariance, and to name rank defects) only when ``final`` or on a defect."""
        prepared, space, names = self.prepared, self.space, self.names
        parameter_constraint = self.parameter_constraint
        parts = [pb.linearise(x, Y) for pb, Y in zip(prepared, Ys, strict=True)]
        Xws, cws = [], []
        for pb, p in zip(prepared, parts, strict=True):
            if pb.kernel is not None:
                Xw_b, cw_b, _ = pb.passes.scalar_whiten(p.Bx.reshape(pb.n, -1),
                                                        p.cg.reshape(pb.n), p.Sgg.reshape(pb.n))
            else:
                Xw_b = _lower_solve(p.Lgg, p.Bx).reshape(pb.n * p.c, -1)
                cw_b = _lower_solve(p.Lgg, p.cg).ravel()
            Xws.append(Xw_b)
            cws.append(cw_b)
        Xw, cw = (Xws[0], cws[0]) if len(parts) == 1 else (np.concatenate(Xws),
                                                           np.concatenate(cws))
        dp = None
        E = None
        if parameter_constraint is not None:
            h, Hx, E = constraint_null_space(parameter_constraint, x, space)
            dp = -np.linalg.pinv(Hx) @ h
        design = Xw if E is None else Xw @ E

        def parameter_map():
            if space.euclidean and E is None:
                return None
            rep = space.report_jacobian(x)
            return rep if E is None else rep @ E

        rhs = cw if dp is None else cw - Xw @ dp          # (no constraints: dp = 0)
        try:
            factor = LeastSquaresFactor(design, names, path=("parameters",), rhs=rhs,
                                        parameter_map=parameter_map() if final else None)
        except RankDeficient:
            if final:
                raise
            LeastSquaresFactor(design, names, path=("parameters",), rhs=rhs,
                               parameter_map=parameter_map())
            raise                 # pragma: no cover - the line above raises, with the names
        t = factor.solve(rhs)
        dx = t if dp is None else dp + (t if E is None else E @ t)
        reduced = factor.R @ (factor.scale * t)          # X̃ t = Q R D t: ‖X̃ t‖ in U×U
        us, Ynew = [], []
        omega = 0.0
        for pb, p in zip(prepared, parts, strict=True):
            if pb.kernel is not None:
                u1, Y_b, omega_b = pb.passes.scalar_update(
                    p.cg.reshape(pb.n), p.Bx.reshape(pb.n, -1), dx, p.Sgg.reshape(pb.n),
                    p.BS.reshape(pb.n, -1), pb.L)
                us.append(u1[:, None])
                Ynew.append(Y_b)
                omega += omega_b
                continue
            u = p.cg - p.Bx @ dx
            lam = _solve_blocks(p.Sgg, u)
            us.append(u)
            Ynew.append(pb.update(p.BS, lam))
            omega += float(np.vdot(u, lam))
        return Linearisation(parts=parts, Xw=Xw, E=E, factor=factor, dx=dx, u=us, Y=Ynew,
                             omega=omega, reduction=float(reduced @ reduced))

    def project(self, x: np.ndarray, Ys: list[np.ndarray]) -> tuple[list[np.ndarray], float]:
        """y*(x): the fitted observations nearest to l on g(x, y) = 0 (the update of the fitted
        observations with Δx = 0, repeated), and the profile objective Ω*(x) — the weighted sum
        of squared residuals the parameters x allow. Used only to control the step length."""
        omega = np.inf
        for _ in range(10):
            omega, change, new = 0.0, 0.0, []
            for pb, Y in zip(self.prepared, Ys, strict=True):
                if pb.kernel is not None:
                    projected = pb.projection(x, Y)
                    if projected is None:
                        return Ys, np.inf
                    Y_new, omega_b, change_b = projected
                    omega += omega_b
                    change = max(change, change_b)
                    new.append(Y_new)
                    continue
                try:
                    cg, _, Sgg, BS = pb.contradictions(x, Y)
                    with np.errstate(divide="ignore", invalid="ignore"):
                        lam = _solve_blocks(Sgg, cg)
                except (np.linalg.LinAlgError, NonFiniteResult):
                    return Ys, np.inf          # not a usable point: the step is shortened
                omega_b = float(np.vdot(cg, lam))
                if not np.isfinite(omega_b) and not np.isfinite(lam).all():
                    return Ys, np.inf
                Y_new = pb.update(BS, lam)
                omega += omega_b
                change = max(change, pb.change_over_sigma(Y_new, Y))
                new.append(Y_new)
            Ys = new
            # 1e-8 empirical σs (invariant to a common scale of the σs), or rounding
            if change < max(1e-8 * self.sigma0, self.y_rounding):
                break
        return Ys, omega

    def gradient(self, x: np.ndarray, Ys: list[np.ndarray]) -> np.ndarray:
        """m(x) = Xᵀ W_gg c_g at the projected fitted observations: −½ ∂Ω*/∂δ."""
        Yp, _ = self.project(x, Ys)
        m = np.zeros(self.space.tangent_size)
        for pb, Y in zip(self.prepared, Yp, strict=True):
            p = pb.linearise(x, Y)
            lam = _solve_blocks(p.Sgg, p.cg)
            m += np.einsum("icu,ic->u", p.Bx, lam)
        return m

    def profile_newton(self, x: np.ndarray, Ys: list[np.ndarray], sig: np.ndarray,
                       magnitude: np.ndarray) -> np.ndarray | None:
        """Newton step δ = H⁻¹ m on Ω*, H = −∂m/∂δ by central differences: steps 1e-4 of the
        empirical σ ``sig`` (invariant to a common scale of the σs), at least 1e-8 of the
        coordinate's ``magnitude`` (above its rounding)."""
        space = self.space
        k = space.tangent_size
        Hn = np.empty((k, k))
        steps = np.maximum(1e-4 * sig, 1e-8 * magnitude)
        try:
            m0 = self.gradient(x, Ys)
            for j in range(k):
                h = steps[j] if steps[j] > 0 else 1e-8 * max(float(magnitude.max()), 1.0)
                e = np.zeros(k)
                e[j] = h
                Hn[:, j] = -(self.gradient(space.plus(x, e), Ys)
                             - self.gradient(space.plus(x, -e), Ys)) / (2 * h)
        except (EngineError, np.linalg.LinAlgError):
            return None
        Hn = 0.5 * (Hn + Hn.T)
        try:
            C = np.linalg.cholesky(Hn)
        except np.linalg.LinAlgError:
            return None
        step = np.linalg.solve(C.T, np.linalg.solve(C, m0))
        return step if np.all(np.isfinite(step)) else None

    def magnitude(self, x: np.ndarray) -> np.ndarray:
        """|x| in tangent coordinates (|x| |∂x/∂δ|): the size of each correction's rounding."""
        return np.abs(x) if self.flat else np.abs(x) @ np.abs(self.space.ambient_jacobian(x))

    def omega_level(self, parts: Sequence[BlockLinearisation], magnitude: np.ndarray) -> float:
        """The rounding level of √Ω at a linearisation: the whitened size of the terms of the
        contradictions c_g = −(g + B (l − y)), which carry the rounding of l and y through B
        (2 |B| |l|) and that of x through A (|A| |x|: a constraint's value near zero can be
        the difference of large terms); Σ_gg's diagonal whitens."""
        total = 0.0
        for pb, p in zip(self.prepared, parts, strict=True):
            terms = 2.0 * np.einsum("icd,id->ic", np.abs(p.By), np.abs(pb.L)) \
                + np.abs(p.Bx) @ magnitude
            total += float(np.sum(terms * terms / np.einsum("icc->ic", p.Sgg)))
        return float(np.sqrt(total))

    def _count(self, s: Linearisation) -> None:
        """Constraints and redundancy, from the first linearisation."""
        space, prepared = self.space, self.prepared
        self.n_con = sum(pb.n * c for pb, c in zip(prepared, s.c, strict=True))
        self.redundancy = self.n_con - space.tangent_size + self.H
        if self.redundancy < 0:
            raise NotEnoughObservations(f"{self.n_con} constraints cannot determine "
                                        f"{space.tangent_size - self.H} free parameters",
                                        path=prepared[0].path)

    def step(self) -> None:
        """One iteration: linearise at (x, Y), solve, control the step length on Ω*, update
        x and Y, append to ``history`` and set ``converged`` (or ``stopped``)."""
        check_deadline()
        self.iteration += 1
        it, x, Ys, space = self.iteration, self.x, self.Ys, self.space
        redundancy = self.redundancy
        s = self.solve(x, Ys)
        if self.n_con is None:
            self._count(s)
            redundancy = self.redundancy
        # the step against the empirical standard deviations (σ̂0 times the theoretical ones):
        # invariant to a common scale of the observations' σs, as the estimate is; σ̂0 is
        # floored at the rounding level of Ω (exact data), where also a Gauss–Newton step that
        # reduces Ω by less than that level ends the iteration
        EF = s.factor.F if s.E is None else s.E @ s.factor.F
        magnitude = self.magnitude(x)
        level = self.omega_level(s.parts, magnitude)
        floor = (1e3 * EPS * level) ** 2
        s0 = float(np.sqrt(max(s.omega, floor) / max(redundancy, 1)))
        self.sigma0 = s0
        within_rounding = s.reduction <= floor
        # steps at the rounding level of the parameters themselves also end the iteration
        if self.passes is not None:                # the same in one compiled pass
            ratio_x, rounding = self.passes.step_ratio(EF, s.dx, s0, magnitude, 1e3 * EPS)
        else:
            sig = np.sqrt(np.einsum("ij,ij->i", EF, EF)) * s0   # (also in profile_newton)
            ratio_x = float(np.max(np.abs(s.dx) / np.where(sig > 0, sig, 1.0)))
            rounding = bool(np.all(np.abs(s.dx) <= 1e3 * EPS * np.maximum(magnitude, 1.0)))
        ratio_y = 0.0
        y_rounding = True
        Ys_new = []
        for pb, Y, Y_new in zip(self.prepared, Ys, s.Y, strict=True):
            # fitted observations that change only at their own rounding level have converged
            change, at_rounding = pb.observation_change(Y_new, Y)
            ratio_y = max(ratio_y, change / s0)         # in empirical σs, as ratio_x
            y_rounding = y_rounding and at_rounding
            Ys_new.append(Y_new)
        # step-length control on the profile objective Ω*(x): the full step is taken unless it
        # increases Ω* (a Gauss–Helmert iteration may otherwise cycle), then it is halved
        if self.merit is None:
            self.merit = self.project(x, Ys)[1]
        merit = self.merit
        # Ω* is accepted up to its rounding (2 √Ω* ε level, with a margin) and 1e-12 of it:
        # both scale with Ω*, as a common scale of the σs does
        slack = 1e-12 * merit + 20 * EPS * level * float(np.sqrt(max(merit, 0.0))) + floor
        step, method = s.dx, "gauss-newton"
        slow = it > 3 and ratio_x > 0.5 * self.previous_ratio \
            and self.parameter_constraint is None
        if slow:
            # linear convergence: the Gauss–Newton matrix misses the curvature of the
            # constraints; take a Newton step on Ω* with its Hessian from differences of the
            # analytic gradient (U extra projections), if it is positive definite and helps
            newton = self.profile_newton(x, Ys, np.sqrt(np.einsum("ij,ij->i", EF, EF)) * s0,
                                         magnitude)
            if newton is not None:
                x_n = space.plus(x, newton)
                Y_n, m_n = self.project(x_n, Ys)
                if m_n <= merit + slack:
                    step, method = newton, "newton (profile)"
        self.previous_ratio = ratio_x
        if method != "gauss-newton":
            x_try, Y_proj, m_try, Ys_new = x_n, Y_n, m_n, Y_n
        else:
            x_try = space.plus(x, step)
            Y_proj, m_try = self.project(x_try, Ys_new)
        alpha = 1.0
        while not m_try <= merit + slack and alpha > 1 / 64:
            alpha /= 2
            x_try = space.plus(x, alpha * step)
            Y_proj, m_try = self.project(x_try, Ys)
            Ys_new = Y_proj
        self.merit = m_try if np.isfinite(m_try) else merit
        self.x = x_try
        # continue from the projected observations (they satisfy g(x, y) = 0 more closely)
        self.Ys = Y_proj if np.isfinite(m_try) else Ys_new
        self.history.append({"iteration": it, "omega": s.omega, "max_step_over_sigma": ratio_x,
                             "max_observation_change_over_sigma": ratio_y,
                             "step_length": alpha, "step": method})
        tolerance = self.tolerance
        if (ratio_x < tolerance or rounding or within_rounding) \
                and (ratio_y < tolerance or y_rounding):
            self.converged = True
        elif not np.isfinite(ratio_x):
            self.stopped = True

    def run(self, max_iterations: int) -> None:
        """Step until converged; ``NotConverged`` (with the history) otherwise."""
        for _ in range(max_iterations):
            self.step()
            if self.converged or self.stopped:
                break
        if not self.converged:
            raise NotConverged(f"the Gauss–Helmert iteration did not converge within "
                               f"{len(self.history)} iterations", path=("parameters",),
                               history=self.history)

    def jacobian_y(self, k: int, xv: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """∂g/∂y of block k at (xv, Y)."""
        pb = self.prepared[k]
        if pb.kernel is not None:                  # unchecked, as the callables below
            return pb.kernel.values(xv, Y)[2][:, None, :]
        return np.asarray(pb.block.jacobian_y(xv, Y), dtype=float).reshape(pb.n, -1, pb.d)

    def jacobians(self, xv: np.ndarray, Yv: Sequence[np.ndarray], with_x: bool = True) -> list:
        """Per block (∂g/∂x in tangent coordinates or None, ∂g/∂y)."""
        space = self.space
        out = []
        for k, (pb, Y) in enumerate(zip(self.prepared, Yv, strict=True)):
            if pb.kernel is not None:
                _, A, B = pb.kernel.values(xv, Y)
                A = A if with_x else None
                if A is not None and not pb.flat:
                    A = A @ space.ambient_jacobian(xv)
                out.append((None if A is None else A[:, None, :], B[:, None, :]))
                continue
            Bx = None
            if with_x:
                Bx = np.asarray(pb.block.jacobian_x(xv, Y), dtype=float).reshape(
                    pb.n, -1, space.size)
                if not space.euclidean:
                    Bx = Bx @ space.ambient_jacobian(xv)
            out.append((Bx, self.jacobian_y(k, xv, Y)))
        return out

    def second_derivatives(self) -> Callable | None:
        """The models' analytic (g_xx, g_xy, g_yy) per block for the linearity check, when
        every block's kernel has them and the parameters have no manifold (tangent = ambient
        coordinates); else None (central differences of the Jacobians)."""
        prepared = self.prepared
        if not all(pb.kernel is not None and pb.kernel.second is not None for pb in prepared) \
                or not all(isinstance(b, Euclidean) for b in self.space.blocks):
            return None
        return lambda xv, Ys: [pb.kernel.second(xv, Y)
                               for pb, Y in zip(prepared, Ys, strict=True)]

    def result(self, *, options: TestOptions | None, interest, extras: dict | None
               ) -> EstimationResult:
        """The estimate with its diagnostics, from a final linearisation at the converged
        (x, Y) (Δx ≈ 0): the constraint groups tested in the quasi Gauss–Markov model
        (Förstner 6.5.1), and the second-order bias."""
        prepared, space, x, Ys = self.prepared, self.space, self.x, self.Ys
        s = self.solve(x, Ys, final=True)
        cov_g, con_groups = constraint_covariance(s.c, [pb.n for pb in prepared], s.Sgg)
        v_g = -np.concatenate([u.ravel() for u in s.u])   # v_g = X Δx − c_g (7.120)
        convergence = Convergence(converged=True, iterations=len(self.history),
                                  history=self.history, method="gauss-helmert")
        fitted = np.concatenate([Y.ravel() for Y in Ys])
        residuals = np.concatenate([(Y - pb.L).ravel()
                                    for pb, Y in zip(prepared, Ys, strict=True)])
        result = assemble_result(names=self.names, values=space.report_values(x),
                                 factor=s.factor, cov=cov_g, groups=con_groups, residual=v_g,
                                 omega=s.omega, redundancy=int(self.redundancy),
                                 options=options, interest=interest, fitted=fitted,
                                 observation_residuals=residuals, convergence=convergence,
                                 extras={**(extras or {}), "ambient_parameters": x})
        s0 = 1.0 if result.variance_factor.estimate is None else \
            float(np.sqrt(result.variance_factor.estimate))
        lin = linearity.gauss_helmert(self.jacobians, space.plus, x, Ys,
                                      [pb.Sigma for pb in prepared], s0, s.E,
                                      base=s.jacobians, constraint_covariances=s.Sgg,
                                      jacobian_y=self.jacobian_y,
                                      second_derivatives=self.second_derivatives(),
                                      magnitude=self.magnitude(x))
        if not all(isinstance(b, Euclidean) for b in space.blocks):
            lin.bias = None                # tangent coordinates: not the reported parameters
        return linearity.attach(result, lin)


def constraint_covariance(cs: list[int], counts: list[int], Sggs: list[np.ndarray]
                           ) -> tuple[ObservationCovariance, Groups]:
    """D(c_g) = B Σ Bᵀ over the constraint groups of all blocks (one group per row, in
    block order; ``cs[b]`` constraints per group and ``counts[b]`` groups in block b, Σ_gg
    per block ``Sggs``) and those groups (Förstner 7.115)."""
    n_groups = sum(counts)
    if len(set(cs)) == 1:
        c = cs[0]
        con_groups = Groups.uniform(n_groups, c)
        Sgg = np.concatenate(Sggs)
        if c == 1:
            return ObservationCovariance("diagonal", n_groups,
                                         sigmas=np.sqrt(Sgg[:, 0, 0])), con_groups
        return ObservationCovariance("blocks", n_groups * c, blocks={c: Sgg},
                                     groups=con_groups), con_groups
    sizes = np.repeat(cs, counts)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    con_groups = Groups(int(offsets[-1]), [np.arange(offsets[g], offsets[g + 1])
                                           for g in range(n_groups)])
    stacks: dict[int, list[np.ndarray]] = {}
    for c, Sgg in zip(cs, Sggs, strict=True):
        stacks.setdefault(c, []).append(Sgg)          # group ids ascend with block order
    return ObservationCovariance("blocks", int(offsets[-1]),
                                 blocks={c: np.concatenate(v) for c, v in stacks.items()},
                                 groups=con_groups), con_groups


def fit_gauss_helmert_blocks(blocks: Sequence[ObservationBlock], start, *,
                             space: ParameterSpace | None = None,
                             parameter_names: Sequence[str] | None = None,
                             parameters_of_interest: Sequence[str | int] | None = None,
                             parameter_constraint: tuple[Callable, Callable] | None = None,
                             options: TestOptions | None = None, max_iterations: int = 100,
                             tolerance: float = 1e-8,
                             extras: dict | None = None,
                             priors: ParameterPrior | None = None) -> EstimationResult:
    """``fit_gauss_helmert`` with several uniform blocks of observation groups (e.g. point
    pairs and plane pairs): every block has its own I_b×d_b observations, covariance and c_b
    constraints per row; the quasi Gauss–Markov rows of all blocks are stacked. ``fitted`` and
    ``residuals`` concatenate the blocks' values (each point-major) in block order, and the
    diagnostics have one constraint group per row of every block, in block order (groups of
    mixed dimension when the c_b differ). ``priors``: a Gaussian prior on some (Euclidean)
    parameters as one more block after the others, with the constraint x_P − y = 0 for its
    pseudo-observations y = μ (``engine.priors.prior_block``)."""
    if len(blocks) == 0:
        raise InvalidInput("observations must be a non-empty I×d array", path=("observed",))
    x = np.asarray(start, dtype=float).copy()
    space = space or ParameterSpace.euclidean_space(x.size)
    if priors is not None:
        blocks = [*blocks, prior_block(priors, parameter_names_for(space.report_size,
                                                                   parameter_names), space)]
    prepared = [PreparedBlock(b, space) for b in blocks]
    if x.size != space.size:
        raise InvalidInput(f"{x.size} start values for {space.size} parameter components",
                           path=("parameters",))
    try:
        x = space.normalise(x)
    except ValueError as exc:
        raise InvalidInput(str(exc), path=("parameters",)) from exc
    names = parameter_names_for(space.report_size, parameter_names)
    interest = interest_indices(names, parameters_of_interest)
    iteration = GaussHelmertIteration(prepared, space, x, names,
                                      parameter_constraint=parameter_constraint,
                                      tolerance=tolerance)
    iteration.run(max_iterations)
    return iteration.result(options=options, interest=interest, extras=extras)

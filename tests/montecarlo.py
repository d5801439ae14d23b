"""Monte Carlo calibration helpers (seed ch. 6.3.3, PCV 4.6.8 = seed App. 28.8.3).

A ``Scenario`` is an estimation task with known truth x̃ and known observation covariance Σ_ll:
``simulate`` draws K observation vectors l_k = f(x̃) + e_k, e_k ~ N(0, Σ_ll), ``estimate`` runs
one engine path on them, optionally telling the engine a deliberately mis-scaled covariance
c·Σ_ll. ``run`` collects what the engine reports into arrays (one row per sample), and the
``*_test`` functions turn them into statistical tests whose critical values come from
scipy.stats. Every test returns a ``Check`` (statistic, acceptance region, p-value); the tests
themselves are those of the engine's self-check, ``engine.monte_carlo``.

All tests here are exact under H0 for a linear model with Gaussian noise, except the
covariance tests of Koch/PCV and Nagao, which are asymptotic in K (and say so); for the
non-linear paths the scenarios use noise small enough (σ_l/|l| ≲ 1e-3) for second-order effects
to be far below the resolution of K samples."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np

from engine.covariance import build_covariance
from engine.expression_fit import fit_explicit, fit_implicit
from engine.gauss_helmert import fit_gauss_helmert
from engine.gauss_markov import adjust_linear, fit_nonlinear
from engine.groups import Groups
from engine.monte_carlo import (  # noqa: F401 (the engine's statistics, used from here)
    ALPHA,
    Check,
    bias_test,
    binomial_test,
    covariance_lr_test,
    mean_variance_factor_test,
    nagao_test,
    uniformity_test,
    whitened_scatter_test,
)
from engine.result import EstimationResult, TestOptions

FALSE_ALARM_OPTIONS = TestOptions(alpha=0.05)   # so that false alarms are frequent enough


# -- running a scenario -----------------------------------------------------------------------
@dataclass
class Run:
    """What the engine reported for K samples (row k = sample k)."""

    scenario: str
    scale: float
    values: np.ndarray                 # K × U
    cov_theoretical: np.ndarray        # K × U × U
    cov_empirical: np.ndarray          # K × U × U
    variance_factor: np.ndarray        # K
    redundancy: int
    outlier: np.ndarray                # K × G
    p_value: np.ndarray                # K × G
    chi2: np.ndarray                   # K × G
    mdb: np.ndarray                    # K × G
    group_dimension: np.ndarray        # G
    alpha_by_dimension: dict[int, float]
    iterations: np.ndarray             # K (0 for a linear model)

    @property
    def K(self) -> int:
        return int(self.values.shape[0])

    @property
    def sigma(self) -> np.ndarray:
        """The reference theoretical covariance: the mean of the reported ones (they vary with
        the estimate only to second order, seed 28.8.3.2)."""
        return self.cov_theoretical.mean(axis=0)

    def alpha_per_group(self) -> np.ndarray:
        return np.array([self.alpha_by_dimension[int(d)] for d in self.group_dimension])

    def one_per_sample(self, a: np.ndarray) -> np.ndarray:
        """Entry of group k mod G in sample k: K independent values (tests of different groups
        in one sample are correlated, tests of different samples are not)."""
        G = a.shape[1]
        return a[np.arange(self.K), np.arange(self.K) % G]


def collect(results: list[EstimationResult], name: str, scale: float) -> Run:
    diag = [r.diagnostics for r in results]
    return Run(
        scenario=name, scale=scale,
        values=np.array([r.values for r in results]),
        cov_theoretical=np.array([r.covariance_theoretical for r in results]),
        cov_empirical=np.array([r.covariance_empirical for r in results]),
        variance_factor=np.array([r.variance_factor.estimate for r in results]),
        redundancy=results[0].variance_factor.redundancy,
        outlier=np.array([d.outlier for d in diag]),
        p_value=np.array([d.p_value for d in diag]),
        chi2=np.array([d.chi2 for d in diag]),
        mdb=np.array([d.mdb for d in diag]),
        group_dimension=np.asarray(diag[0].groups.dimension),
        alpha_by_dimension=dict(diag[0].alpha_by_dimension),
        iterations=np.array([r.convergence.iterations if r.convergence else 0
                             for r in results]),
    )


@dataclass
class Scenario:
    """An estimation task with known truth. ``observe(noise)`` gives the observations for an
    N-vector of noise (N = number of observations); ``estimate(l, scale, options)`` runs the
    engine telling it the covariance scale·Σ_ll. ``chol`` is a factor of Σ_ll (N × N) used to
    draw the noise; ``reference_covariance`` is Σ_x̂x̂ computed independently of the engine
    (dense textbook formulas at the truth)."""

    name: str
    truth: np.ndarray
    observe: Callable[[np.ndarray], Any]
    estimate: Callable[[Any, float, TestOptions], EstimationResult]
    chol: np.ndarray
    reference_covariance: np.ndarray
    K: int
    seed: int
    extra: dict[str, Any] = field(default_factory=dict)

    def noise(self, rng: np.random.Generator) -> np.ndarray:
        return self.chol @ rng.standard_normal(self.chol.shape[0])

    def run(self, K: int | None = None, scale: float = 1.0, seed: int | None = None,
            options: TestOptions = FALSE_ALARM_OPTIONS,
            perturb: Callable[[np.ndarray], np.ndarray] | None = None) -> Run:
        rng = np.random.default_rng(self.seed if seed is None else seed)
        results = []
        for _ in range(self.K if K is None else K):
            e = self.noise(rng)
            if perturb is not None:
                e = perturb(e)
            results.append(self.estimate(self.observe(e), scale, options))
        return collect(results, self.name, scale)


def _per_scale(make: Callable[[float], Any]) -> Callable[[float], Any]:
    """The engine's covariance object for scale·Σ, built once per scale and reused for every
    sample (as a caller estimating many data sets with one Σ would)."""
    return cache(make)


def _block_chol(blocks: np.ndarray) -> np.ndarray:
    """Dense lower factor of a block-diagonal covariance given as a stack of blocks."""
    n, d, _ = blocks.shape
    L = np.zeros((n * d, n * d))
    for i, B in enumerate(blocks):
        L[i * d:(i + 1) * d, i * d:(i + 1) * d] = np.linalg.cholesky(B)
    return L


def _random_blocks(rng: np.random.Generator, n: int, d: int, sd_range: tuple[float, float],
                   max_corr: float) -> np.ndarray:
    """n fixed, well-conditioned, correlated d×d covariance blocks."""
    out = []
    for _ in range(n):
        while True:
            C = np.eye(d)
            iu = np.triu_indices(d, 1)
            C[iu] = rng.uniform(-max_corr, max_corr, len(iu[0]))
            C = np.triu(C) + np.triu(C, 1).T
            if np.linalg.eigvalsh(C).min() > 0.2:
                break
        s = rng.uniform(*sd_range, d)
        out.append(C * np.outer(s, s))
    return np.array(out)


# -- (a) linear Gauss–Markov ------------------------------------------------------------------
def polynomial_scenario() -> Scenario:
    """Quadratic l(t) = x1 + x2 t + x3 t², N = 20, a full (dense) covariance: heteroscedastic
    σ_i = 0.01 (1 + |t_i|) with AR(1) correlation 0.5^|i−j|; scalar groups."""
    t = np.linspace(-1.0, 1.0, 20)
    A = np.vander(t, 3, increasing=True)
    truth = np.array([1.0, -0.5, 0.25])
    s = 0.01 * (1.0 + np.abs(t))
    idx = np.arange(t.size)
    Sigma = 0.5 ** np.abs(idx[:, None] - idx[None, :]) * np.outer(s, s)
    n = t.size

    cov = _per_scale(lambda c: build_covariance(n, Groups(n), matrix=c * Sigma))

    def estimate(lv, scale, options):
        return adjust_linear(A, lv, covariance=cov(scale), options=options)

    ref = np.linalg.inv(A.T @ np.linalg.solve(Sigma, A))
    return Scenario("linear polynomial (dense Σ)", truth, lambda e: A @ truth + e, estimate,
                    np.linalg.cholesky(Sigma), ref, K=600, seed=20240601,
                    extra={"A": A, "Sigma": Sigma})


def similarity_design(src: np.ndarray) -> np.ndarray:
    return np.vstack([[[x, -y, 1.0, 0.0], [y, x, 0.0, 1.0]] for x, y in src])


def similarity_scenario() -> Scenario:
    """The seed's planar similarity x' = a x − b y + c, y' = b x + a y + d (6.87) as a linear
    Gauss–Markov model: 10 known source points, observed target points with their own
    correlated 2×2 covariance blocks (σ 0.005–0.02, |ρ| ≤ 0.7); 2-D point groups."""
    rng = np.random.default_rng(7)
    src = rng.uniform(-10.0, 10.0, (10, 2))
    A = similarity_design(src)
    truth = np.array([0.9, 0.3, 2.0, -1.0])
    blocks = _random_blocks(rng, 10, 2, (0.005, 0.02), 0.7)
    groups = Groups.uniform(10, 2)
    n = 20

    cov = _per_scale(lambda c: build_covariance(n, groups, blocks=list(c * blocks)))

    def estimate(lv, scale, options):
        return adjust_linear(A, lv, covariance=cov(scale), groups=groups, options=options)

    L = _block_chol(blocks)
    Sigma = L @ L.T
    ref = np.linalg.inv(A.T @ np.linalg.solve(Sigma, A))
    return Scenario("linear similarity (2×2 blocks)", truth, lambda e: A @ truth + e, estimate,
                    L, ref, K=400, seed=20240602, extra={"A": A, "Sigma": Sigma})


# -- (b) non-linear Gauss–Markov --------------------------------------------------------------
DECAY_T = np.linspace(0.0, 4.0, 25)
DECAY_TRUTH = np.array([2.0, 0.7, 0.3])
DECAY_START = np.array([2.1, 0.65, 0.33])
DECAY_SIGMAS = 0.002 * (1.0 + DECAY_T / 4.0)


def decay(b: np.ndarray) -> np.ndarray:
    return b[0] * np.exp(-b[1] * DECAY_T) + b[2]


def decay_jacobian(b: np.ndarray) -> np.ndarray:
    e = np.exp(-b[1] * DECAY_T)
    return np.stack([e, -b[0] * DECAY_T * e, np.ones_like(e)], axis=1)


def _decay_reference() -> np.ndarray:
    J = decay_jacobian(DECAY_TRUTH) / DECAY_SIGMAS[:, None]
    return np.linalg.inv(J.T @ J)


def decay_scenario() -> Scenario:
    """b1 exp(−b2 t) + b3, N = 25, σ_i = 0.002 (1 + t/4) (diagonal), via ``fit_nonlinear``
    with the analytic Jacobian."""
    n = DECAY_T.size

    cov = _per_scale(lambda c: build_covariance(n, Groups(n), sigmas=DECAY_SIGMAS * np.sqrt(c)))

    def estimate(lv, scale, options):
        return fit_nonlinear(decay, decay_jacobian, DECAY_START, lv, covariance=cov(scale),
                             parameter_names=["b1", "b2", "b3"], options=options)

    return Scenario("non-linear decay (fit_nonlinear)", DECAY_TRUTH,
                    lambda e: decay(DECAY_TRUTH) + e, estimate, np.diag(DECAY_SIGMAS),
                    _decay_reference(), K=400, seed=20240603)


DECAY_FORMULA = "b1*exp(-b2*t)+b3"


def decay_formula_scenario() -> Scenario:
    """The same model as a formula string through ``fit_explicit`` (symbolic Jacobian)."""
    n = DECAY_T.size
    start = dict(zip(["b1", "b2", "b3"], DECAY_START.tolist(), strict=True))

    cov = _per_scale(lambda c: build_covariance(n, Groups(n), sigmas=DECAY_SIGMAS * np.sqrt(c)))

    def estimate(lv, scale, options):
        return fit_explicit(DECAY_FORMULA, {"t": DECAY_T}, lv, start, covariance=cov(scale),
                            options=options)

    return Scenario("non-linear decay (fit_explicit formula)", DECAY_TRUTH,
                    lambda e: decay(DECAY_TRUTH) + e, estimate, np.diag(DECAY_SIGMAS),
                    _decay_reference(), K=150, seed=20240604)


# -- (c) Gauss–Helmert ------------------------------------------------------------------------
CIRCLE = "(x-xc)**2+(y-yc)**2-r**2"


def circle_scenario() -> Scenario:
    """Circle (x−xc)² + (y−yc)² − r² = 0 through 16 points on ~3/4 of the circle, both
    coordinates observed with correlated 2×2 blocks (σ 0.002–0.006), via ``fit_implicit``."""
    rng = np.random.default_rng(11)
    truth = np.array([3.0, -1.0, 5.0])
    n = 16
    phi = np.sort(rng.uniform(0.0, 1.5 * np.pi, n))
    P = truth[:2] + truth[2] * np.c_[np.cos(phi), np.sin(phi)]
    blocks = _random_blocks(rng, n, 2, (0.002, 0.006), 0.7)
    groups = Groups.uniform(n, 2)
    start = {"xc": 3.02, "yc": -1.03, "r": 4.97}

    def observe(e):
        return P + e.reshape(n, 2)

    cov = _per_scale(lambda c: build_covariance(2 * n, groups, blocks=list(c * blocks)))

    def estimate(Lobs, scale, options):
        return fit_implicit(CIRCLE, {"x": Lobs[:, 0], "y": Lobs[:, 1]}, start,
                            covariance=cov(scale),
                            options=options)

    # reference: N = Σ_i b_xᵀ b_x / (b_y Σ_i b_yᵀ) at the truth
    d = P - truth[:2]
    Bx = np.c_[-2 * d, -2 * truth[2] * np.ones(n)]
    By = 2 * d
    sgg = np.einsum("ij,ijk,ik->i", By, blocks, By)
    ref = np.linalg.inv((Bx / sgg[:, None]).T @ Bx)
    return Scenario("Gauss–Helmert circle (fit_implicit)", truth, observe, estimate,
                    _block_chol(blocks), ref, K=100, seed=20240605)


def _sim_g(p, Y):
    a, b, c, d = p
    x, y, xp, yp = Y.T
    return np.c_[xp - (a * x - b * y + c), yp - (b * x + a * y + d)]


def _sim_gx(p, Y):
    x, y = Y[:, 0], Y[:, 1]
    one, zero = np.ones_like(x), np.zeros_like(x)
    return np.stack([np.c_[-x, y, -one, zero], np.c_[-y, -x, zero, -one]], axis=1)


def _sim_gy(p, Y):
    a, b = p[0], p[1]
    n = Y.shape[0]
    row1 = np.tile([-a, b, 1.0, 0.0], (n, 1))
    row2 = np.tile([-b, -a, 0.0, 1.0], (n, 1))
    return np.stack([row1, row2], axis=1)


def gh_similarity_scenario() -> Scenario:
    """The similarity with both point sets observed (errors in variables): 10 points, each
    (x, y, x', y') with its own correlated 4×4 covariance block (σ 0.002–0.008, source and
    target correlated too), via ``fit_gauss_helmert`` with analytic Jacobians."""
    rng = np.random.default_rng(13)
    truth = np.array([0.9, 0.3, 2.0, -1.0])
    n = 10
    src = rng.uniform(-10.0, 10.0, (n, 2))
    dst = (similarity_design(src) @ truth).reshape(n, 2)
    Y0 = np.c_[src, dst]
    blocks = _random_blocks(rng, n, 4, (0.002, 0.008), 0.5)
    groups = Groups.uniform(n, 4)
    start = truth + np.array([0.01, -0.01, 0.05, 0.05])

    def observe(e):
        return Y0 + e.reshape(n, 4)

    cov = _per_scale(lambda c: build_covariance(4 * n, groups, blocks=list(c * blocks)))

    def estimate(Lobs, scale, options):
        return fit_gauss_helmert(_sim_g, _sim_gx, _sim_gy, start, Lobs, covariance=cov(scale),
                                 parameter_names=["a", "b", "c", "d"], options=options)

    Bx = _sim_gx(truth, Y0)
    By = _sim_gy(truth, Y0)
    Sgg = By @ blocks @ np.swapaxes(By, 1, 2)
    N = np.einsum("icu,icd,idv->uv", Bx, np.linalg.inv(Sgg), Bx)
    return Scenario("Gauss–Helmert similarity (fit_gauss_helmert)", truth, observe, estimate,
                    _block_chol(blocks), np.linalg.inv(N), K=200, seed=20240606)


SCENARIOS: dict[str, Callable[[], Scenario]] = {
    "linear-polynomial": polynomial_scenario,
    "linear-similarity": similarity_scenario,
    "nonlinear-decay": decay_scenario,
    "explicit-decay": decay_formula_scenario,
    "implicit-circle": circle_scenario,
    "gh-similarity": gh_similarity_scenario,
}

# K for the runs with a deliberately mis-scaled covariance: enough for every test to reject
MISSCALED_K = {"linear-polynomial": 100, "linear-similarity": 100, "nonlinear-decay": 100,
               "explicit-decay": 100, "implicit-circle": 100, "gh-similarity": 100}


@cache
def scenario(name: str) -> Scenario:
    return SCENARIOS[name]()


@cache
def calibration_run(name: str, scale: float = 1.0) -> Run:
    """K samples of scenario ``name`` estimated with covariance scale·Σ (scale ≠ 1: the engine
    is told a wrong covariance; the samples are drawn with another seed)."""
    sc = scenario(name)
    if scale == 1.0:
        return sc.run()
    return sc.run(K=MISSCALED_K[name], scale=scale, seed=sc.seed + 1000)

"""Model selection: compare candidate models fitted to the *same* observations with the *same*
covariance by correctly normalised Gaussian likelihoods — AIC, AICc, BIC — by Kanatani's
geometric AIC / MDL for point models with latent true points, and by the description length of
Förstner ch. 1.7 (1.48–1.50, generalised).

What is comparable with what: only candidates on identical observations l (same order) and
identical Σ. Every number here is, up to a constant that depends on l and Σ alone, a penalised
−2 ln L; that constant cancels in the differences only when it is the same for all candidates.
``compare_explicit`` and ``compare_points`` refuse candidates whose observation vectors differ.

Gauss–Markov models (explicit formulas l + v = f(x)), N observations, U free parameters:

* σ0² = 1 known (the theoretical Σ): −2 ln L = Ω + N ln 2π + ln det Σ, Ω = vᵀ Σ⁻¹ v (Förstner's
  (5.24) lacks the |Σ|^{−1/2}); ln det Σ from the covariance's
  own factor (σ's, Cholesky of the blocks or of the user's full matrix), never an N×N product.
  k = U parameters.
* σ0² estimated: the profile likelihood at the ML estimate σ̂0² = Ω/N (not Ω/R):
  −2 ln L = N ln(2π Ω/N) + N + ln det Σ, with k = U + 1 parameters (statsmodels counts only
  the U regression coefficients in ``aic``/``bic``: its values are ours − 2 and − ln N).

AIC = −2 ln L + 2k, AICc = AIC + 2k(k + 1)/(N − k − 1) (None for N − k − 1 ≤ 0), BIC =
−2 ln L + k ln N.

Point models (Gauss–Helmert, the catalog: I points of dimension D on a model manifold of
dimension d = D − c, c constraints per point: d = 1 for a curve in the plane, 2 for a surface in
space). The true points are latent parameters: dI of them besides the U model parameters, and
k = U + dI = N − R. Their number grows with I, so BIC and AICc have no justification and are
not given. Instead (Kanatani, "Geometric information criterion for model selection", IJCV 26,
1998; "Uncertainty modeling and model selection for geometric inference", PAMI 26, 2004), with Σ
known: G-AIC = Ω + 2(dI + U) and G-MDL = Ω + (dI + U) ln(L/ε)², ε² the mean coordinate variance
and L a reference length (``parameter_range``). ``aic`` is the same G-AIC with the likelihood's
constant N ln 2π + ln det Σ, so its differences equal those of G-AIC. With σ0² unknown, Kanatani
estimates it once, unbiasedly, from the most general candidate (the one with the most
parameters k): σ̂0² = Ω/R of that candidate, and every candidate is then scored with
σ̂0² Σ as known. (The ML σ̂0² = Ω/N is inconsistent when the latent points grow with N:
Neyman–Scott.)

Description length (bits), Förstner (1.50) without outliers (n_O = 0, so no labels Φ_idx):
Φ = Φ_par + Φ_I. Φ_par = U lb(R/σ_p), σ_p = σ/√n (Förstner ch. 1.7): each parameter coded over the
range R to the precision σ/√n of a mean of the n observations (n = N for explicit models, the
number of points I for point models as in Förstner's line; σ² the mean coordinate variance
tr Σ / N, times σ0²). This is the BIC-type penalty (U/2) lb n plus a range term (Förstner
ch. 1.7); the exact precision ½ lb det Σ_x̂x̂ is not used, because a parameter the data
hardly determine (the radius of a circle through nearly collinear points) would then cost
fewer bits than nothing. Φ_I codes each observation to the resolution ε given the model:
Σ [(lb e/2) (v/σ)² + ½ lb 2π(σ/ε)²], generalised to −lb L − N lb ε with the normalised
likelihood above. For point models Förstner codes a point as its position along the line
(uniform over R, to ε: lb(R/ε)) plus its offset from the line (Gaussian, to ε); generalised:
d lb(R/ε) per point for the foot point on the manifold plus the Gaussian of the c normal
offsets with their normal-space covariance B Σ_i Bᵀ (B: orthonormal rows spanning the normals).
With σ0² estimated the variance factor, a dimensionless ratio, is one more parameter coded to
its own relative precision √(2/N): ½ lb(N/2) bits (explicit models; for point models
σ̂0² is Kanatani's and held fixed). The differences of Φ do not depend on ε; they depend on R
through (ΔU + Δ(dI)) lb R. A difference of ΔΦ bits is a likelihood ratio 2^ΔΦ.

Akaike weights: exp(−Δ/2) normalised over the ranked candidates (Δ = criterion − its minimum);
for the description length 2^(−ΔΦ) normalised (the relative code probabilities)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .covariance import ObservationCovariance
from .errors import DegenerateConfiguration, InvalidCovariance, InvalidInput
from .groups import Groups
from .result import EstimationResult

VARIANCE_MODES = ("known", "estimated")
EXPLICIT_CRITERIA = ("aic", "aicc", "bic", "description_length")
POINT_CRITERIA = ("aic", "geometric_aic", "geometric_mdl", "description_length")
LN2 = float(np.log(2.0))


def log_det_covariance(cov: ObservationCovariance) -> float:
    """ln det Σ from the covariance's factor: 2 Σ ln σ (diagonal), 2 Σ ln diag L of the
    blocks' or the full matrix's Cholesky factor. A singular Σ has no density: refused."""
    if cov.singular:
        raise InvalidCovariance("the covariance of the observations is singular (a zero "
                                "variance): the likelihood has no density, models cannot be "
                                "compared by it", path=cov.path)
    if cov.kind == "diagonal":
        return float(2.0 * np.sum(np.log(cov.sigmas)))
    # the factors ObservationCovariance computed once when it validated Σ
    if cov.kind == "dense":
        L = cov._chol_dense
        return float(2.0 * np.sum(np.log(np.diagonal(L))))
    total = 0.0
    for L in cov._chol_blocks.values():
        total += float(2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1))))
    return total


@dataclass
class Score:
    """One candidate's likelihood and criteria (smaller is better for every criterion)."""

    name: str
    n_observations: int
    n_parameters: int          # free model parameters U
    n_latent: int              # latent coordinates dI of the true points (0: Gauss–Markov)
    k: int                     # parameters the criteria count (U + dI, + 1 for an estimated σ0²)
    omega: float               # vᵀ Σ⁻¹ v (with σ0² = 1)
    variance_factor: float     # σ0² of the likelihood: 1 (known), Ω/N (ML), Kanatani's Ω/R
    log_likelihood: float
    criteria: dict[str, float | None]


@dataclass
class Ranking:
    """Candidates ranked by one criterion (those for which it is defined)."""

    criterion: str
    order: list[str]                   # best first
    values: dict[str, float]
    differences: dict[str, float]      # value − best value
    weights: dict[str, float]
    preferred: str


@dataclass
class Comparison:
    kind: str                          # "explicit" | "points"
    variance: str                      # "known" | "estimated"
    parameter_range: float
    resolution: float
    scores: list[Score]
    rankings: dict[str, Ranking]
    variance_source: str | None = None  # points, estimated: the candidate σ̂0² comes from
    notes: list[str] = field(default_factory=list)


def _information(m2ll: float, k: int, n: int) -> tuple[float, float | None, float]:
    aic = m2ll + 2.0 * k
    aicc = aic + 2.0 * k * (k + 1) / (n - k - 1) if n - k - 1 > 0 else None
    return aic, aicc, m2ll + k * float(np.log(n))


def score_explicit(name: str, result: EstimationResult, cov: ObservationCovariance, *,
                   variance: str = "known", parameter_range: float = 1.0,
                   resolution: float = 1.0, log_det: float | None = None) -> Score:
    """Likelihood and criteria of a Gauss–Markov estimate (module docstring)."""
    n = int(result.residuals.size)
    omega = float(result.variance_factor.omega)
    u = n - int(result.variance_factor.redundancy)
    ld = log_det_covariance(cov) if log_det is None else log_det
    if variance == "known":
        s2, k = 1.0, u
        m2ll = omega + n * np.log(2 * np.pi) + ld
    else:
        if not omega > 0:
            raise DegenerateConfiguration(f"candidate '{name}' fits the observations exactly "
                                          "(Ω = 0): with an estimated variance factor its "
                                          "likelihood is unbounded", path=("candidates",))
        s2, k = omega / n, u + 1
        m2ll = n * np.log(2 * np.pi * s2) + n + ld
    aic, aicc, bic = _information(float(m2ll), k, n)
    phi_par = u * np.log2(parameter_range * np.sqrt(n / (s2 * _mean_variance(cov))))
    if variance == "estimated":
        phi_par += 0.5 * np.log2(n / 2.0)
    dl = phi_par + 0.5 * m2ll / LN2 - n * np.log2(resolution)
    return Score(name, n, u, 0, k, omega, float(s2), float(-0.5 * m2ll),
                 {"aic": aic, "aicc": aicc, "bic": bic, "description_length": float(dl)})


def point_normals(model, result: EstimationResult, point_dim: int) -> np.ndarray:
    """Unit normals (I × c × D) of a catalog model's manifold at the fitted points, from its
    ``jacobian_y`` at the estimate (ambient parameters)."""
    Y = np.asarray(result.fitted, dtype=float).reshape(-1, point_dim)
    B = np.asarray(model.jacobian_y(result.extras["ambient_parameters"], Y), dtype=float)
    return B.reshape(len(Y), -1, point_dim)


def _normal_space_log_det(cov: ObservationCovariance, normals: np.ndarray) -> float:
    """Σ_i ln det(B_i Σ_i B_iᵀ) with B_i orthonormal rows spanning point i's normals."""
    n_pts, _c, dim = normals.shape
    S = cov.group_blocks(Groups.uniform(n_pts, dim))[dim]
    Q, Rr = np.linalg.qr(np.swapaxes(normals, 1, 2))          # columns of Q: orthonormal
    if not np.all(np.abs(np.diagonal(Rr, axis1=1, axis2=2)) > 0):
        raise DegenerateConfiguration("the model's normal is undefined at a fitted point")
    M = np.swapaxes(Q, 1, 2) @ S @ Q
    sign, ld = np.linalg.slogdet(M)
    if not np.all(sign > 0):
        raise InvalidCovariance("a point's covariance vanishes across the model: the "
                                "description length needs a positive normal variance")
    return float(np.sum(ld))


def score_points(name: str, result: EstimationResult, cov: ObservationCovariance,
                 normals: np.ndarray, *, variance_factor: float = 1.0,
                 parameter_range: float = 1.0, resolution: float = 1.0,
                 log_det: float | None = None) -> Score:
    """Geometric criteria of a Gauss–Helmert point-model estimate with σ0² Σ known
    (``variance_factor`` = σ0²; module docstring). ``normals``: ``point_normals``."""
    normals = np.asarray(normals, dtype=float)
    n_pts, c, dim = normals.shape
    n = int(result.residuals.size)
    if n != n_pts * dim:
        raise InvalidInput(f"candidate '{name}': {n} observations, {n_pts} points of "
                           f"dimension {dim}", path=("candidates",))
    s2 = float(variance_factor)
    omega = float(result.variance_factor.omega)
    k = n - int(result.variance_factor.redundancy)
    latent = n_pts * (dim - c)
    u = k - latent
    ld = (log_det_covariance(cov) if log_det is None else log_det) + n * np.log(s2)
    om = omega / s2
    m2ll = om + n * np.log(2 * np.pi) + ld
    noise2 = s2 * _mean_variance(cov)
    g_aic = om + 2.0 * k
    g_mdl = om + k * float(np.log(parameter_range ** 2 / noise2))
    phi = (u + latent) * np.log2(parameter_range) - n * np.log2(resolution)
    phi -= 0.5 * u * np.log2(noise2 / n_pts)                   # U lb(1/σ_p), σ_p = σ/√I
    normal_ld = _normal_space_log_det(cov, normals) + n_pts * c * np.log(s2)
    phi += 0.5 * (om + n_pts * c * np.log(2 * np.pi) + normal_ld) / LN2
    return Score(name, n, u, latent, k, omega, s2, float(-0.5 * m2ll),
                 {"aic": float(m2ll + 2.0 * k), "geometric_aic": float(g_aic),
                  "geometric_mdl": g_mdl, "description_length": float(phi)})


def _mean_variance(cov: ObservationCovariance) -> float:
    """tr Σ / N (Kanatani's ε² for σ0² = 1)."""
    if cov.kind == "diagonal":
        return float(np.mean(cov.sigmas ** 2))
    if cov.kind == "dense":
        return float(np.mean(np.diagonal(cov.dense)))
    return float(sum(np.einsum("gii->", S) for S in cov.blocks.values()) / cov.n_obs)


def rank(scores: Sequence[Score], criteria: Sequence[str]) -> dict[str, Ranking]:
    """Per criterion: the candidates (where it is defined) best first, differences to the best,
    weights (exp(−Δ/2); 2^(−Δ) for the description length in bits) and the preferred one."""
    out = {}
    for crit in criteria:
        vals = {s.name: float(s.criteria[crit]) for s in scores
                if s.criteria.get(crit) is not None and np.isfinite(s.criteria[crit])}
        if not vals:
            continue
        order = sorted(vals, key=lambda k: (vals[k], k))
        best = vals[order[0]]
        diff = {k: vals[k] - best for k in order}
        rel = {k: (2.0 ** -d if crit == "description_length" else np.exp(-0.5 * d))
               for k, d in diff.items()}
        total = sum(rel.values())
        out[crit] = Ranking(crit, order, vals, diff, {k: float(w / total) for k, w in rel.items()},
                            order[0])
    return out


def _observed(result: EstimationResult) -> np.ndarray:
    return np.asarray(result.fitted, dtype=float) - np.asarray(result.residuals, dtype=float)


def _check_same(candidates, cov: ObservationCovariance) -> np.ndarray:
    if not candidates:
        raise InvalidInput("no candidate to compare", path=("candidates",))
    names = [c[0] for c in candidates]
    if len(set(names)) != len(names):
        raise InvalidInput("candidate names must be distinct", path=("candidates",))
    ref = _observed(candidates[0][1])
    for i, c in enumerate(candidates):
        obs = _observed(c[1])
        if obs.size != cov.n_obs or ref.size != obs.size:
            raise InvalidInput(f"candidate '{c[0]}' has {obs.size} observations, the "
                               f"covariance is for {cov.n_obs}", path=("candidates", i))
        scale = max(float(np.max(np.abs(ref))), 1.0) if ref.size else 1.0
        if not np.allclose(obs, ref, rtol=0, atol=1e-6 * scale):
            raise InvalidInput(f"candidate '{c[0]}' was fitted to other observations than "
                               f"'{names[0]}': only candidates on identical observations are "
                               "comparable", path=("candidates", i))
    return ref


def data_range(values: np.ndarray, point_dim: int = 1) -> float:
    """Default range R: the largest extent of the observed values (for points: of any one
    coordinate), like Förstner's image size."""
    v = np.asarray(values, dtype=float).reshape(-1, point_dim)
    r = float(np.max(np.ptp(v, axis=0))) if v.size else 0.0
    if not r > 0:
        raise InvalidInput("the observations have no extent; give parameter_range",
                           path=("parameter_range",))
    return r


def _check_scalars(variance: str, parameter_range: float | None, resolution: float) -> None:
    if variance not in VARIANCE_MODES:
        raise InvalidInput(f"variance must be one of {', '.join(VARIANCE_MODES)}",
                           path=("variance",))
    if parameter_range is not None and not (np.isfinite(parameter_range)
                                            and parameter_range > 0):
        raise InvalidInput("parameter_range must be positive", path=("parameter_range",))
    if not (np.isfinite(resolution) and resolution > 0):
        raise InvalidInput("resolution must be positive", path=("resolution",))


def compare_explicit(candidates: Sequence[tuple[str, EstimationResult]],
                     covariance: ObservationCovariance | None, *, variance: str = "known",
                     parameter_range: float | None = None,
                     resolution: float = 1.0) -> Comparison:
    """Score and rank Gauss–Markov candidates ``(name, result)`` on the same observations
    with covariance Σ (None: σ = 1)."""
    _check_scalars(variance, parameter_range, resolution)
    n = candidates[0][1].residuals.size if candidates else 0
    cov = covariance or ObservationCovariance.identity(n)
    obs = _check_same(candidates, cov)
    R = data_range(obs) if parameter_range is None else float(parameter_range)
    ld = log_det_covariance(cov)
    scores = [score_explicit(nm, r, cov, variance=variance, parameter_range=R,
                             resolution=resolution, log_det=ld) for nm, r in candidates]
    return Comparison("explicit", variance, R, resolution, scores,
                      rank(scores, EXPLICIT_CRITERIA))


def compare_points(candidates: Sequence[tuple[str, EstimationResult, np.ndarray]],
                   covariance: ObservationCovariance | None, point_dim: int, *,
                   variance: str = "known", parameter_range: float | None = None,
                   resolution: float = 1.0) -> Comparison:
    """Score and rank point-model candidates ``(name, result, normals)`` (``point_normals``)
    on the same points with covariance Σ (None: σ = 1). ``variance="estimated"``: σ̂0² = Ω/R
    of the candidate with the most parameters (Kanatani), then as known."""
    _check_scalars(variance, parameter_range, resolution)
    n = candidates[0][1].residuals.size if candidates else 0
    cov = covariance or ObservationCovariance.identity(n)
    obs = _check_same(candidates, cov)
    R = data_range(obs, point_dim) if parameter_range is None else float(parameter_range)
    ld = log_det_covariance(cov)
    s2, source = 1.0, None
    if variance == "estimated":
        def generality(c):
            vf = c[1].variance_factor
            return (n - vf.redundancy, -vf.omega)
        general = max(candidates, key=generality)
        vf = general[1].variance_factor
        if vf.redundancy <= 0 or not vf.omega > 0:
            raise DegenerateConfiguration(f"the most general candidate '{general[0]}' has no "
                                          "redundancy (or fits exactly): the variance factor "
                                          "cannot be estimated from it", path=("variance",))
        s2, source = float(vf.omega / vf.redundancy), general[0]
    scores = [score_points(nm, r, cov, nr, variance_factor=s2, parameter_range=R,
                           resolution=resolution, log_det=ld) for nm, r, nr in candidates]
    return Comparison("points", variance, R, resolution, scores, rank(scores, POINT_CRITERIA),
                      variance_source=source)

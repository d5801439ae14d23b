"""RANSAC / MSAC starts for the catalog point models (Fischler & Bolles 1981; Torr & Zisserman
2000), ending in the rigorous estimate with its full self-diagnosis.

1. Hypotheses: minimal samples of ``model.min_points`` points drawn with
   ``numpy.random.default_rng(seed)``, each solved by the model's direct solution
   (``initial``); a sample it refuses (``DegenerateConfiguration``, or a non-finite solution) is
   skipped and counted.
2. Score of point j under a hypothesis x: the first-order normalised (Sampson) distance of its
   c constraints, X_j = g_jᵀ (B_j Σ_j B_jᵀ)⁻¹ g_j with g_j = g(x, p_j) and B_j = ∂g/∂p at p_j
   (X_j ~ χ²_c for a point of the model; for c = 1, sqrt(X_j) is the distance in σ units).
   Inlier: X_j ≤ t². RANSAC maximises the number of inliers (ties: smaller MSAC cost), MSAC
   minimises the truncated quadratic cost Σ min(X_j, t²).
3. Adaptive stop: after N = log(1 − confidence) / log(1 − ε^m) samples (ε the inlier ratio of
   the best hypothesis so far), never more than ``max_iterations``.
4. Local optimisation: the rigorous estimate on the consensus, the consensus re-determined with
   it, repeated until the consensus is stable (at most ``MAX_REFINEMENTS`` rounds).
5. The final estimate (``problem.estimate(keep=inliers)``) and the test of every rejected point
   against it (``problem.predict``: its misclosure with the uncertainty of the point and of the
   estimate)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from . import linearity
from .deadline import check_deadline
from .diagnostics import summarize
from .errors import DegenerateConfiguration, EngineError, InvalidInput, NotEnoughObservations
from .models.base import PointModel, point_weights
from .problem import PointProblem
from .result import EstimationResult, TestOptions
from .stats import TestLevels

MAX_REFINEMENTS = 5
SEED_LIMIT = 2 ** 53          # seeds are exact JSON integers in every client
Scoring = Literal["msac", "ransac"]


@dataclass
class RejectedPoint:
    """A point outside the final consensus: its distance under the final model (as scored,
    sqrt(X) in σ units) and its test against the final estimate (``PointProblem.predict``)."""

    point: int
    indices: list[int]
    distance: float
    test_statistic: float | None
    p_value: float | None
    rejected: bool | None


@dataclass
class RansacResult:
    """``result`` is the rigorous estimate from the points ``inliers`` (ascending): its
    diagnostics are numbered over the inliers (``diagnostic_indices`` maps them to the original
    constraint indices), its fitted values over ``kept_observations``; its summary already
    names original point numbers."""

    result: EstimationResult
    inliers: np.ndarray
    kept_observations: np.ndarray
    diagnostic_indices: np.ndarray | None
    rejected: list[RejectedPoint]
    seed: int
    seed_given: bool
    iterations: int
    degenerate_samples: int
    required_iterations: float
    max_iterations: int
    confidence: float
    threshold: float
    threshold_default: bool
    scoring: str
    sample_size: int
    refinements: int
    consensus_stable: bool
    stopped: str
    best_sample: list[int] = field(default_factory=list)

    @property
    def inlier_ratio(self) -> float:
        return float(self.inliers.size / (self.inliers.size + len(self.rejected)))


def required_iterations(inlier_ratio: float, sample_size: int, confidence: float) -> float:
    """Samples needed to draw one all-inlier sample with probability ``confidence``:
    log(1 − confidence) / log(1 − ε^m) (inf for ε = 0, 1 for ε = 1)."""
    good = inlier_ratio ** sample_size
    if good >= 1.0:
        return 1.0
    if good <= 0.0:
        return float("inf")
    return float(np.ceil(np.log1p(-confidence) / np.log1p(-good)))


def squared_distances(model: PointModel, x: np.ndarray, points: np.ndarray,
                      sigma: np.ndarray) -> np.ndarray:
    """X_j = g_jᵀ (B_j Σ_j B_jᵀ)⁻¹ g_j for every point (inf where it cannot be evaluated):
    the squared first-order (Sampson) distance in σ units, χ²_c for a point of the model."""
    n, d = points.shape
    with np.errstate(all="ignore"):
        g = np.asarray(model.constraint(x, points), dtype=float).reshape(n, -1)
        c = g.shape[1]
        B = np.asarray(model.jacobian_y(x, points), dtype=float).reshape(n, c, d)
        S = B @ sigma @ np.swapaxes(B, 1, 2)
        if c == 1:
            X = g[:, 0] ** 2 / S[:, 0, 0]
        else:
            X = np.full(n, np.inf)
            ok = np.isfinite(S).all(axis=(1, 2)) & (np.linalg.det(S) > 0)
            if ok.any():
                X[ok] = np.einsum("ic,ic->i", g[ok],
                                  np.linalg.solve(S[ok], g[ok][..., None])[..., 0])
    X = np.where(np.isfinite(X) & (X >= 0), X, np.inf)
    return X


def _cost(X: np.ndarray, t2: float, scoring: str) -> tuple:
    """Smaller is better: MSAC Σ min(X, t²); RANSAC −#inliers, then the MSAC cost."""
    msac = float(np.minimum(X, t2).sum())
    inside = int(np.count_nonzero(np.less_equal(X, t2)))
    return (msac,) if scoring == "msac" else (-inside, msac)


def _point_model(problem) -> PointModel:
    model = getattr(problem, "model", None)
    if not isinstance(problem, PointProblem) or not isinstance(model, PointModel):
        raise InvalidInput("RANSAC needs a point model (the catalog's point fits): this "
                           "problem has no minimal solver", path=("options", "ransac"))
    return model


def ransac(problem: PointProblem, *, threshold: float | None = None, confidence: float = 0.999,
           max_iterations: int = 1000, seed: int | None = None, scoring: Scoring = "msac",
           options: TestOptions | None = None) -> RansacResult:
    """RANSAC / MSAC over the points of ``problem`` (a ``PointProblem`` with a ``model``),
    then the rigorous estimate from the consensus. ``threshold``: the largest distance sqrt(X)
    of an inlier in σ units (default: sqrt of the χ²_c critical value of the test level of
    ``options``, default the problem's: 3.29 for α0 = 0.001 and one constraint per point).
    ``seed`` (default: drawn, and reported) makes the result reproducible."""
    model = _point_model(problem)
    path = ("options", "ransac")
    if getattr(problem, "prior", None) is not None:
        raise InvalidInput("RANSAC is not combined with parameter priors: sample the points "
                           "without them", path=path)
    if scoring not in ("msac", "ransac"):
        raise InvalidInput("scoring must be 'msac' or 'ransac'", path=(*path, "scoring"))
    if not 0.0 < confidence < 1.0:
        raise InvalidInput("confidence must be in (0, 1)", path=(*path, "confidence"))
    if int(max_iterations) < 1:
        raise InvalidInput("max_iterations must be at least 1", path=(*path, "max_iterations"))
    if threshold is not None and not (np.isfinite(threshold) and threshold > 0):
        raise InvalidInput("threshold must be a positive number (σ units)",
                           path=(*path, "threshold"))
    seed_given = seed is not None
    if seed is None:
        seed = int(np.random.default_rng().integers(SEED_LIMIT))
    if not 0 <= int(seed) < SEED_LIMIT:
        raise InvalidInput("seed must be an integer in [0, 2^53)", path=(*path, "seed"))
    seed = int(seed)
    P = problem.P
    n, d = P.shape
    m = int(model.min_points)
    where = getattr(problem, "observations_path", ("points",))
    if n <= m:
        raise NotEnoughObservations(
            f"RANSAC for a {model.name} needs more than its minimal sample of {m} points (a "
            f"consensus must be checkable), got {n}", path=where)
    sigma = problem.cov.group_blocks(problem.groups)[d]
    weights = point_weights(problem.cov, n, d)
    levels = TestLevels(options if options is not None else problem.common.get("options"))

    rng = np.random.default_rng(seed)
    best = None                                   # (cost, x, X, sample)
    t2 = None if threshold is None else float(threshold) ** 2
    drawn = degenerate = 0
    needed = float("inf")
    while drawn < min(max_iterations, needed):
        check_deadline()
        drawn += 1
        sample = np.sort(rng.choice(n, m, replace=False))
        try:
            x = np.asarray(model.initial(P[sample], weights[sample]), dtype=float)
        except (EngineError, np.linalg.LinAlgError, ValueError, FloatingPointError):
            degenerate += 1
            continue
        if not np.all(np.isfinite(x)):
            degenerate += 1
            continue
        X = squared_distances(model, x, P, sigma)
        if t2 is None:
            c = np.asarray(model.constraint(x, P[:1]), dtype=float).size
            t2 = levels.chi2_critical(c)
        cost = _cost(X, t2, scoring)
        if best is None or cost < best[0]:
            best = (cost, x, X, sample)
            needed = required_iterations(np.count_nonzero(np.less_equal(X, t2)) / n, m,
                                         confidence)
    if best is None:
        raise DegenerateConfiguration(
            f"RANSAC: every one of the {drawn} samples of {m} points was degenerate for a "
            f"{model.name} (the direct solution refused it): no model to score", path=where)
    inliers = np.flatnonzero(np.less_equal(best[2], t2))
    if inliers.size <= m:
        raise NotEnoughObservations(
            f"RANSAC: no {model.name} found whose consensus has more than the {m} points of "
            f"its minimal sample within the threshold of {np.sqrt(t2):.4g} σ after {drawn} "
            "samples: raise the threshold or max_iterations, or check the data",
            path=where)

    # local optimisation: rigorous estimate, consensus again, until it is stable
    result = problem.estimate(keep=inliers)
    refinements, stable = 1, False
    while True:
        X = squared_distances(model, model.ambient(result.values), P, sigma)
        new = np.flatnonzero(np.less_equal(X, t2))
        if np.array_equal(new, inliers):
            stable = True
            break
        if new.size <= m or refinements >= MAX_REFINEMENTS:
            break
        try:
            candidate = problem.estimate(keep=new)
        except EngineError:
            break
        inliers, result = new, candidate
        refinements += 1

    levels_c = {}
    rejected = []
    X_final = squared_distances(model, model.ambient(result.values), P, sigma)
    for j in np.setdiff1d(np.arange(n), inliers).tolist():
        try:
            out = problem.predict(result, j)
        except (EngineError, np.linalg.LinAlgError, ValueError):
            out = None
        stat, p = (None, None) if out is None or not np.all(np.isfinite(out)) else out
        rej = None
        if p is not None:
            c = len(problem.removed_indices(j))
            if c not in levels_c:
                levels_c[c] = levels.alpha(c)
            rej = bool(p < levels_c[c])
        rejected.append(RejectedPoint(point=int(j), indices=problem.removed_indices(j),
                                      distance=float(np.sqrt(X_final[j])),
                                      test_statistic=stat, p_value=p, rejected=rej))
    if result.diagnostics is not None:
        result.summary = linearity.carried(result.summary, summarize(
            result.diagnostics, result.variance_factor,
            result.parameters_of_interest is not None, group_ids=inliers))
    stopped = ("confidence reached" if drawn >= needed else
               f"max_iterations ({max_iterations}) reached")
    return RansacResult(
        result=result, inliers=inliers, kept_observations=problem.kept_observations(inliers),
        diagnostic_indices=problem.diagnostic_indices(inliers), rejected=rejected, seed=seed,
        seed_given=seed_given, iterations=drawn, degenerate_samples=degenerate,
        required_iterations=needed, max_iterations=int(max_iterations),
        confidence=float(confidence), threshold=float(np.sqrt(t2)),
        threshold_default=threshold is None, scoring=scoring, sample_size=m,
        refinements=refinements, consensus_stable=stable, stopped=stopped,
        best_sample=best[3].tolist())

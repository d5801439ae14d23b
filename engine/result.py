"""Result containers shared by every estimator. Columnar (arrays per quantity, not objects per
observation) so that a result for 10⁶ observations stays cheap; the web layer turns them into
the per-group JSON of the v1 contract."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class TestOptions:
    """Significance and power of the tests (DESIGN.md: α0 = 0.001, β0 = 0.8, δ0 derived).

    ``alpha`` is the significance of one-dimensional outlier tests; groups of dimension d are
    tested with the α_d that gives the same δ0 at power β0 (Baarda's B-method).
    ``alpha_variance_factor`` is the two-sided significance of the global test."""

    __test__ = False  # not a pytest test class

    alpha: float = 0.001
    beta0: float = 0.8
    delta0: float | None = None
    alpha_variance_factor: float = 0.001


@dataclass
class StatisticalTest:
    statistic: float
    distribution: str
    p_value: float
    lower: float
    upper: float
    accepted: bool
    alpha: float


@dataclass
class VarianceFactor:
    """Estimated variance factor σ̂0² = Ω / R with its test against σ0² = 1 (F(R, ∞))."""

    estimate: float | None
    redundancy: int
    omega: float
    test: StatisticalTest | None
    reason: str | None = None


@dataclass
class GroupDiagnostics:
    """Self-diagnosis per observation group (seed ch. 6), one entry per group in each array.

    ``groups`` (an ``engine.groups.Groups``) says which observations form each group (for the
    Gauss–Helmert model: which constraints); ``residual`` and ``estimated_error`` are flattened
    group-major: group g owns ``residual[groups.offsets[g]:groups.offsets[g+1]]``. For the
    Gauss–Helmert model these are the residuals of the constraints (seed 6.5.1).
    Entries of unavailable groups (zero redundancy) are NaN in the arrays; ``available`` says
    which, and ``reasons`` says why. The web layer emits ``null`` for them, never NaN."""

    groups: Any
    residual: np.ndarray
    redundancy: np.ndarray
    redundancy_min: np.ndarray
    test_statistic: np.ndarray
    chi2: np.ndarray
    p_value: np.ndarray
    estimated_error: np.ndarray
    mdb: np.ndarray
    sensitivity: np.ndarray
    sensitivity_of_interest: np.ndarray | None
    outlier: np.ndarray
    available: np.ndarray
    reasons: dict[int, str] = field(default_factory=dict)
    critical_values: dict[int, float] = field(default_factory=dict)
    alpha_by_dimension: dict[int, float] = field(default_factory=dict)
    delta0: float = 4.13

    @property
    def n_groups(self) -> int:
        return self.groups.n_groups


@dataclass
class Extreme:
    value: float | None
    at: int | None
    acceptable: bool | None
    threshold: float | None = None


@dataclass
class Summary:
    max_residual: Extreme
    min_redundancy_number: Extreme
    max_test_statistic: Extreme
    max_mdb: Extreme
    max_sensitivity: Extreme
    max_sensitivity_of_interest: Extreme | None
    verdict: str
    messages: list[str]
    linearity: Any = None           # engine.linearity.Linearity of an iterative estimate


@dataclass
class Convergence:
    converged: bool
    iterations: int
    history: list[dict[str, Any]]
    method: str = ""
    criterion: str = ""


@dataclass
class EstimationResult:
    """What every estimator returns: the skeleton of every v1 estimation response."""

    parameter_names: list[str]
    values: np.ndarray
    covariance_theoretical: np.ndarray
    covariance_empirical: np.ndarray | None
    fitted: np.ndarray
    residuals: np.ndarray
    variance_factor: VarianceFactor
    diagnostics: GroupDiagnostics | None
    summary: Summary
    convergence: Convergence | None = None
    parameters_of_interest: list[int] | None = None
    extras: dict[str, Any] = field(default_factory=dict)
    factor: Any = field(default=None, repr=False, compare=False)
    """The ``LeastSquaresFactor`` of the whitened (linearised) design at the estimate, for
    strategies that need more than the diagnostics (variance components' information)."""

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.covariance_theoretical), 0.0, None))

    @property
    def std_empirical(self) -> np.ndarray | None:
        if self.covariance_empirical is None:
            return None
        return np.sqrt(np.clip(np.diag(self.covariance_empirical), 0.0, None))

"""Result containers shared by every estimator. Columnar (arrays per quantity, not objects per
observation) so that a result for 10⁶ observations stays cheap; the web layer turns them into
the per-group JSON of the v1 contract."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .geometry import ModelGeometry


@dataclass(frozen=True)
class TestOptions:
    """Significance and power of the tests (Baarda's B-method: α0 = 0.001, β0 = 0.8, δ0 derived).

    ``alpha`` is the significance of one-dimensional outlier tests; groups of dimension d are
    tested with the α_d that gives the same δ0 at power β0 (Baarda's B-method).
    ``alpha_variance_factor`` is the two-sided significance of the global test;
    ``alpha_familywise`` the significance of the largest test statistic over all tested groups
    (Šidák), which makes the verdict ``suspect``."""

    __test__ = False  # not a pytest test class

    alpha: float = 0.001
    beta0: float = 0.8
    delta0: float | None = None
    alpha_variance_factor: float = 0.001
    alpha_familywise: float = 0.01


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
    """Self-diagnosis per observation group (Förstner ch. 6), one entry per group in each array.

    ``groups`` (an ``engine.groups.Groups``) says which observations form each group (for the
    Gauss–Helmert model: which constraints); ``residual`` and ``estimated_error`` are flattened
    group-major: group g owns ``residual[groups.offsets[g]:groups.offsets[g+1]]``. For the
    Gauss–Helmert model these are the residuals of the constraints (Förstner 6.5.1).
    Entries of unavailable groups (zero redundancy) are NaN in the arrays; ``available`` says
    which, and ``reasons`` says why. The web layer emits ``null`` for them, never NaN.
    ``influence`` = δ0·``sensitivity``: the largest shift of any function of the parameters,
    in units of its standard deviation, that an error of the group's MDB size causes.
    ``normal_condition``: condition number of the column-scaled normal equations (None when
    the factor does not know it)."""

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
    alpha_familywise: float = 0.01
    normal_condition: float | None = None
    group_blocks: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict,
                                                                    repr=False)
    """Per dimension d > 1: (W̄_i, P_i) of the groups ``groups.by_dimension[d]`` in that
    order, W̄_i = (W)_ii and P_i = K_i N⁻¹ K_iᵀ (M_i = W̄_i − P_i, Förstner (6.72)–(6.76)):
    what the exact test of a reweighted group needs (``engine.m_estimation``)."""

    @property
    def n_groups(self) -> int:
        return self.groups.n_groups

    @property
    def influence(self) -> np.ndarray:
        """δ0 μ per group (Förstner (6.26)/(6.75) times δ0)."""
        return self.delta0 * self.sensitivity

    @property
    def influence_of_interest(self) -> np.ndarray | None:
        """δ0 μ_k per group for the parameters of interest (Förstner (6.27)/(6.76) times δ0)."""
        s = self.sensitivity_of_interest
        return None if s is None else self.delta0 * s


@dataclass
class Extreme:
    value: float | None
    at: int | None
    acceptable: bool | None
    threshold: float | None = None


@dataclass
class TestStatisticExtreme(Extreme):
    """The largest test statistic with its familywise p-value (the probability under H0 that
    the largest statistic over all tested groups is at least this one) and the familywise
    critical value at ``alpha_familywise``, in the unit of the statistic."""

    __test__ = False  # not a pytest test class

    p_value_familywise: float | None = None
    threshold_familywise: float | None = None


@dataclass
class Conditioning:
    """Condition number κ of the column-scaled normal equations, the decimal digits it costs
    (log10 κ) and whether at least half of the double-precision digits remain."""

    value: float | None
    digits_lost: float | None
    acceptable: bool | None


@dataclass
class Summary:
    max_residual: Extreme
    min_redundancy_number: Extreme
    max_test_statistic: TestStatisticExtreme
    max_mdb: Extreme
    max_sensitivity: Extreme
    max_sensitivity_of_interest: Extreme | None
    verdict: str
    messages: list[str]
    max_influence: Extreme = field(default_factory=lambda: Extreme(None, None, None))
    conditioning: Conditioning = field(default_factory=lambda: Conditioning(None, None, None))
    linearity: Any = None           # engine.linearity.Linearity of an iterative estimate

    def __call__(self, *args: Any, **kwargs: Any) -> str:
        """Not the statsmodels ``summary()``: this is the field of the extremes and the verdict;
        say where the text summary is."""
        raise TypeError("result.summary holds the extremes and the verdict; the text summary "
                        "is result.summary_text() (or print(result))")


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
    geometry: ModelGeometry | None = None
    """The model's typed geometry (an ``engine.geometry.ModelGeometry``: e.g. a circle's centre
    and radius with their covariance), None for models without one."""
    extras: dict[str, Any] = field(default_factory=dict)
    """Internal to the engine, never part of an answer: the ambient parameter vector of a
    manifold estimate (``ambient_parameters``), for the strategies that re-linearise."""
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

    def summary_text(self, *, title: str = "estimation", confidence: float = 0.95,
                     max_rows: int = 20) -> str:
        """The text summary (statsmodels' ``summary()``; ``summary`` is the field of the
        extremes and the verdict): key figures, variance factor test, parameters with both
        std and ``confidence`` intervals, extremes against their thresholds and the flagged
        groups — what the HTML quality report shows (``engine.result_text``)."""
        from .result_text import summary_text

        return summary_text(self, title=title, confidence=confidence, max_rows=max_rows)

    def __str__(self) -> str:
        return self.summary_text()

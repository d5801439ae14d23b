"""baarda's estimation engine: numpy/scipy (and sympy for formulas) only, usable without HTTP.

    from engine import adjust_linear
    result = adjust_linear(A, l, sigma=0.5)      # or covariance=build_covariance(...)
    result.values, result.covariance_theoretical, result.summary.verdict
    print(result)                                # the text summary (result.summary_text())

The catalog's models and fitters are in ``engine.models``. Imports are cheap: sympy loads with
the first formula (``engine.expression``), numba with the first sparse factor
(``engine.sparse.takahashi``) or Gauss–Helmert linearity check (``engine.linearity_kernels``).
"""

from .covariance import ObservationCovariance, build_covariance
from .design import Design, design_linear
from .errors import EngineError
from .expression_fit import fit_explicit, fit_implicit
from .gauss_helmert import fit_gauss_helmert
from .gauss_markov import adjust_linear, fit_nonlinear
from .groups import Groups
from .m_estimation import RobustResult, m_estimate
from .manifolds import Euclidean, ParameterSpace, Rotation3, UnitVector
from .model_selection import Comparison, compare_explicit, compare_points
from .monte_carlo import MonteCarloReport, monte_carlo_check
from .priors import ParameterPrior
from .problem import ExplicitProblem, ImplicitProblem, LinearProblem, PointProblem, Problem
from .ransac import RansacResult, ransac
from .result import EstimationResult, TestOptions
from .robust import (
    SnoopingResult,
    data_snooping,
    snoop,
    snoop_explicit,
    snoop_implicit,
    snoop_linear,
    snoop_points,
)
from .variance_components import VarianceComponentsResult, estimate_variance_components

__all__ = [
    "Comparison",
    "Design",
    "EngineError",
    "EstimationResult",
    "Euclidean",
    "ExplicitProblem",
    "Groups",
    "ImplicitProblem",
    "LinearProblem",
    "MonteCarloReport",
    "ObservationCovariance",
    "ParameterPrior",
    "ParameterSpace",
    "PointProblem",
    "Problem",
    "RansacResult",
    "RobustResult",
    "Rotation3",
    "SnoopingResult",
    "TestOptions",
    "UnitVector",
    "VarianceComponentsResult",
    "adjust_linear",
    "build_covariance",
    "compare_explicit",
    "compare_points",
    "data_snooping",
    "design_linear",
    "estimate_variance_components",
    "fit_explicit",
    "fit_gauss_helmert",
    "fit_implicit",
    "fit_nonlinear",
    "m_estimate",
    "monte_carlo_check",
    "ransac",
    "snoop",
    "snoop_explicit",
    "snoop_implicit",
    "snoop_linear",
    "snoop_points",
]

"""baarda's estimation engine: numpy/scipy (and sympy for formulas) only, usable without HTTP.

    from engine import adjust_linear, build_covariance, Groups
    result = adjust_linear(A, l, covariance=build_covariance(len(l), Groups(len(l)), sigma=0.5))
    result.values, result.covariance_theoretical, result.summary.verdict
"""

from .covariance import ObservationCovariance, build_covariance
from .errors import EngineError
from .expression_fit import fit_explicit, fit_implicit
from .gauss_helmert import fit_gauss_helmert
from .gauss_markov import adjust_linear, fit_nonlinear
from .groups import Groups
from .m_estimation import RobustResult, m_estimate
from .manifolds import Euclidean, ParameterSpace, Rotation3, UnitVector
from .monte_carlo import MonteCarloReport, monte_carlo_check
from .ransac import RansacResult, ransac
from .result import EstimationResult, TestOptions
from .robust import SnoopingResult, data_snooping, snoop_explicit, snoop_linear, snoop_points

__all__ = [
    "EngineError",
    "EstimationResult",
    "Euclidean",
    "Groups",
    "MonteCarloReport",
    "ObservationCovariance",
    "ParameterSpace",
    "RansacResult",
    "RobustResult",
    "Rotation3",
    "SnoopingResult",
    "TestOptions",
    "UnitVector",
    "adjust_linear",
    "build_covariance",
    "data_snooping",
    "fit_explicit",
    "fit_gauss_helmert",
    "fit_implicit",
    "fit_nonlinear",
    "m_estimate",
    "monte_carlo_check",
    "ransac",
    "snoop_explicit",
    "snoop_linear",
    "snoop_points",
]

"""baarda's estimation engine: numpy/scipy (and sympy for formulas) only, usable without HTTP.

    from engine import adjust_linear
    result = adjust_linear(A, l, sigma=0.5)      # or covariance=build_covariance(...)
    result.values, result.covariance_theoretical, result.summary.verdict
    print(result)                                # the text summary (result.summary_text())

The catalog's models and fitters are in ``engine.models``. Imports are cheap: each public name
loads its module at first use; sympy loads with the first formula (``engine.expression``),
numba with the first sparse factor (``engine.sparse.takahashi``) or Gauss–Helmert linearity
check (``engine.linearity_kernels``), scipy.stats with the first test levels that need a root
(``engine.stats``).
"""

import importlib
import sys
import types
from typing import Any

_EXPORTS = {
    "ObservationCovariance": "covariance", "build_covariance": "covariance",
    "Design": "design", "design_linear": "design",
    "EngineError": "errors",
    "fit_explicit": "expression_fit", "fit_implicit": "expression_fit",
    "fit_gauss_helmert": "gauss_helmert",
    "adjust_linear": "gauss_markov", "fit_nonlinear": "gauss_markov",
    "Groups": "groups",
    "RobustResult": "m_estimation", "m_estimate": "m_estimation",
    "Euclidean": "manifolds", "ParameterSpace": "manifolds", "Rotation3": "manifolds",
    "UnitVector": "manifolds",
    "Comparison": "model_selection", "compare_explicit": "model_selection",
    "compare_points": "model_selection",
    "MonteCarloReport": "monte_carlo", "monte_carlo_check": "monte_carlo",
    "ParameterPrior": "priors",
    "ExplicitProblem": "problem", "ImplicitProblem": "problem", "LinearProblem": "problem",
    "PointProblem": "problem", "Problem": "problem",
    "RansacResult": "ransac", "ransac": "ransac",
    "EstimationResult": "result", "TestOptions": "result",
    "SnoopingResult": "robust", "data_snooping": "robust", "snoop": "robust",
    "snoop_explicit": "robust", "snoop_implicit": "robust", "snoop_linear": "robust",
    "snoop_points": "robust",
    "VarianceComponentsResult": "variance_components",
    "estimate_variance_components": "variance_components",
}
"""Public name → the submodule that defines it, imported at the first use of the name
(PEP 562), so that ``from engine.errors import …`` or ``from engine import adjust_linear``
loads only what it needs."""


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    if name != "ransac":        # engine.ransac is also a submodule: see _Engine below
        globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


class _Engine(types.ModuleType):
    """The package's module type: ``engine.ransac`` is the function (as the eager imports
    made it), although importing the submodule ``engine.ransac`` sets that attribute to the
    module."""

    @property
    def ransac(self) -> Any:
        return importlib.import_module(".ransac", __name__).ransac

    @ransac.setter
    def ransac(self, value: Any) -> None:
        pass                    # the import system setting the submodule: the function wins


sys.modules[__name__].__class__ = _Engine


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

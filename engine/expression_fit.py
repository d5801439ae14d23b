"""User models written as formulas (parsed by ``engine.expression``, never evaluated as code):
explicit ones l + v = f(x; variables) in the Gauss–Markov model, implicit ones
g(x, y; variables) = 0 with y the observed quantities (errors in variables) in the
Gauss–Helmert model. Jacobians are symbolic."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from .covariance import ObservationCovariance, covariance_or_sigma
from .errors import InvalidInput
from .gauss_helmert import fit_gauss_helmert
from .gauss_markov import as_vector, fit_nonlinear
from .geometry import ExpressionGeometry, ImplicitExpressionGeometry
from .groups import Groups
from .manifolds import Euclidean, ParameterSpace, UnitVector
from .priors import ParameterPrior
from .result import EstimationResult, TestOptions

if TYPE_CHECKING:
    from .expression import SafeExpression


@lru_cache(maxsize=512)
def compiled(text: str, names: tuple[str, ...], path: tuple) -> SafeExpression:
    """A parsed formula, shared between requests (its lambdified functions are cached inside;
    parsing and compiling cost tens of milliseconds)."""
    from .expression import SafeExpression  # lazily: sympy only for formulas

    return SafeExpression(text, names, path=path)


def start_values(parameters: Mapping[str, float]) -> tuple[list[str], np.ndarray]:
    """Parameter names and their (finite) start values, in the given order."""
    if not parameters:
        raise InvalidInput("give start values for at least one parameter", path=("start",))
    from .expression import validate_names  # lazily: the parser loads sympy (formulas only)

    names = list(parameters)
    x0 = []
    for name in names:
        validate_names([name], path=("start", name))   # the path names the parameter
        value = parameters[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not np.isfinite(value):
            raise InvalidInput(f"start value of '{name}' must be a finite number",
                               path=("start", name))
        x0.append(float(value))
    return names, np.array(x0)


def columns(data: Mapping[str, Sequence[float]] | None, key: str,
            n: int | None) -> tuple[dict[str, np.ndarray], int | None]:
    """Named columns of equal length (``n`` if given) and that length (None: no columns)."""
    from .expression import validate_names  # lazily: the parser loads sympy (formulas only)

    out = {}
    for name, values in (data or {}).items():
        validate_names([name], path=(key, name))
        v = as_vector(values, n, (key, name), f"{key} '{name}'")
        n = v.size
        out[name] = v
    return out, n


def check_disjoint(**named: Sequence[str]) -> None:
    """No name is declared twice (e.g. as a parameter and as a variable)."""
    seen: dict[str, str] = {}
    for kind, names in named.items():
        for name in names:
            if name in seen:
                raise InvalidInput(f"'{name}' is declared both as {seen[name]} and as {kind}",
                                   path=(kind, name))
            seen[name] = kind


def check_used(expressions: Sequence[SafeExpression], names: Sequence[str],
                priors: ParameterPrior | None = None) -> None:
    """Every parameter occurs in the model (or has a prior, which determines it)."""
    used = set().union(*(e.used_names for e in expressions))
    if priors is not None:
        used |= set(priors.parameters)
    for name in names:
        if name not in used:
            raise InvalidInput(f"parameter '{name}' does not occur in the model, so the data "
                               "cannot determine it", path=("start", name))


@dataclass
class ExplicitModel:
    """A parsed explicit formula f(x; variables) over ``n`` rows, with its parameters' names
    and start values."""

    text: str
    names: list[str]
    start: np.ndarray
    variables: dict[str, np.ndarray]
    n: int
    expression: SafeExpression

    def __post_init__(self) -> None:
        self._value, self._jacobian = self.expression.bound(self.variables, self.names, self.n)

    def value(self, x: np.ndarray) -> np.ndarray:
        """f(x) (n)."""
        return self._value(x)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """∂f/∂x (n×U)."""
        return self._jacobian(x)


def explicit_model(model: str, variables: Mapping[str, Sequence[float]] | None,
                   parameters: Mapping[str, float], n: int,
                   priors: ParameterPrior | None = None) -> ExplicitModel:
    """The formula ``model`` over ``n`` rows: the ``parameters`` (start values) and
    ``variables`` (columns of n rows), checked: names disjoint, every parameter used (or with
    a prior)."""
    names, x0 = start_values(parameters)
    cols, _ = columns(variables, "variables", n)
    check_disjoint(parameters=names, variables=list(cols))
    expr = compiled(model, (*names, *cols), ("model",))
    check_used([expr], names, priors)
    return ExplicitModel(model, names, x0, cols, n, expr)


def fit_explicit(model: str, variables: Mapping[str, Sequence[float]] | None,
                 observations: Sequence[float], parameters: Mapping[str, float], *,
                 covariance: ObservationCovariance | None = None, sigma: float | None = None,
                 groups: Groups | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 options: TestOptions | None = None, max_iterations: int = 500,
                 tolerance: float = 1e-8,
                 priors: ParameterPrior | None = None) -> EstimationResult:
    """l + v = f(x; variables) with f the formula ``model``: e.g. ``b1*(1-exp(-b2*x))``.
    ``priors``: a Gaussian prior on some parameters (``engine.priors``)."""
    lvec = as_vector(observations, None, ("observations",), "observations")
    m = explicit_model(model, variables, parameters, lvec.size, priors)
    result = fit_nonlinear(m.value, m.jacobian, m.start, lvec, covariance=covariance,
                           sigma=sigma, groups=groups, parameter_names=m.names,
                           parameters_of_interest=parameters_of_interest, options=options,
                           max_iterations=max_iterations, tolerance=tolerance, priors=priors)
    result.geometry = ExpressionGeometry(blocks={}, parameter_representation="", formula=model)
    return result


@dataclass
class ImplicitModel:
    """Parsed implicit constraints g(x, y; variables) = 0 per point: the parameters' names,
    start values and space (None: Euclidean), the observed names and points (I×d,
    point-major), and the parameter constraints (h, ∂h/∂x) or None."""

    texts: list[str]
    names: list[str]
    start: np.ndarray
    observed: list[str]
    points: np.ndarray
    variables: dict[str, np.ndarray]
    expressions: list[SafeExpression]
    space: ParameterSpace | None
    parameter_constraint: tuple | None

    def _env(self, x: np.ndarray, Y: np.ndarray) -> dict:
        e = dict(zip(self.names, x, strict=True))
        e.update({k: Y[:, j] for j, k in enumerate(self.observed)})
        e.update(self.variables)
        return e

    def constraint(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """g (I×c)."""
        ev, n = self._env(x, Y), len(self.points)
        return np.stack([np.broadcast_to(e.evaluate(ev), (n,)) for e in self.expressions],
                        axis=1)

    def _gradient(self, x: np.ndarray, Y: np.ndarray, wrt: list[str]) -> np.ndarray:
        ev, n = self._env(x, Y), len(self.points)
        return np.stack([np.broadcast_to(e.gradient(wrt, ev), (n, len(wrt)))
                         for e in self.expressions], axis=1)

    def jacobian_x(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """∂g/∂x (I×c×U)."""
        return self._gradient(x, Y, self.names)

    def jacobian_y(self, x: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """∂g/∂y (I×c×d)."""
        return self._gradient(x, Y, self.observed)


def implicit_model(constraint: str | Sequence[str], observed: Mapping[str, Sequence[float]],
                   parameters: Mapping[str, float], *,
                   variables: Mapping[str, Sequence[float]] | None = None,
                   parameter_constraints: Sequence[str] | None = None,
                   unit_vectors: Sequence[Sequence[str]] | None = None,
                   priors: ParameterPrior | None = None) -> ImplicitModel:
    """The constraint formula(s) over ``parameters`` (start values), ``observed`` and
    ``variables`` (columns, one row per point), checked: names disjoint, every parameter used
    (or with a prior); ``parameter_constraints`` and ``unit_vectors`` as for
    ``fit_implicit``."""
    names, x0 = start_values(parameters)
    if not observed:
        raise InvalidInput("name at least one observed quantity", path=("observed",))
    obs_cols, n_pts = columns(observed, "observed", None)
    var_cols, _ = columns(variables, "variables", n_pts)
    obs_names = list(obs_cols)
    check_disjoint(parameters=names, observed=obs_names, variables=list(var_cols))
    texts = [constraint] if isinstance(constraint, str) else list(constraint)
    if not texts:
        raise InvalidInput("give at least one constraint", path=("constraint",))
    all_names = (*names, *obs_names, *var_cols)
    exprs = [compiled(t, all_names, ("constraint",) if isinstance(constraint, str)
                      else ("constraint", k)) for k, t in enumerate(texts)]
    check_used(exprs, names, priors)
    points = np.stack([obs_cols[k] for k in obs_names], axis=1)
    space = parameter_space(names, unit_vectors)
    h = None
    if parameter_constraints:
        hx = [compiled(t, tuple(names), ("parameter_constraints", k))
              for k, t in enumerate(parameter_constraints)]

        def h_value(x):
            e = dict(zip(names, x, strict=True))
            return np.array([float(np.asarray(c.evaluate(e)).reshape(-1)[0]) for c in hx])

        def h_jacobian(x):
            e = dict(zip(names, x, strict=True))
            return np.vstack([c.gradient(names, e)[0] for c in hx])

        h = (h_value, h_jacobian)
    return ImplicitModel(texts, names, x0, obs_names, points, var_cols, exprs, space, h)


def fit_implicit(constraint: str | Sequence[str], observed: Mapping[str, Sequence[float]],
                 parameters: Mapping[str, float], *,
                 variables: Mapping[str, Sequence[float]] | None = None,
                 covariance: ObservationCovariance | None = None, sigma: float | None = None,
                 groups: Groups | None = None,
                 parameters_of_interest: Sequence[str | int] | None = None,
                 options: TestOptions | None = None, max_iterations: int = 100,
                 tolerance: float = 1e-8,
                 parameter_constraints: Sequence[str] | None = None,
                 unit_vectors: Sequence[Sequence[str]] | None = None,
                 priors: ParameterPrior | None = None) -> EstimationResult:
    """g(x, y; variables) = 0 per point, y the observed values of that point (all ``observed``
    names; point-major order l = [x_0, y_0, x_1, y_1, …]). One or several constraint formulas
    per point; each point is one observation group and one constraint group.

    ``parameter_constraints``: formulas h(x) = 0 over the parameters, held exactly.
    ``unit_vectors``: groups of consecutive parameters forming a unit vector (updated in its
    tangent space; start values are normalised).
    ``priors``: a Gaussian prior on some parameters (not on unit vectors; ``engine.priors``)."""
    m = implicit_model(constraint, observed, parameters, variables=variables,
                       parameter_constraints=parameter_constraints, unit_vectors=unit_vectors,
                       priors=priors)
    n_pts, d = m.points.shape
    n_obs = n_pts * d
    if groups is not None and not (groups.n_groups == n_pts and
                                   np.all(groups.dimension == d) and
                                   np.array_equal(groups.order, np.arange(n_obs))):
        raise InvalidInput("in an implicit model every point is one observation group; "
                           "custom groups are not supported", path=("groups",))
    covariance = covariance_or_sigma(covariance, sigma, n_obs)
    if covariance is None:
        covariance = ObservationCovariance.identity(n_obs)
    result = fit_gauss_helmert(m.constraint, m.jacobian_x, m.jacobian_y, m.start, m.points,
                               covariance=covariance, space=m.space, parameter_names=m.names,
                               parameters_of_interest=parameters_of_interest, options=options,
                               max_iterations=max_iterations, tolerance=tolerance,
                               parameter_constraint=m.parameter_constraint, priors=priors)
    result.geometry = ImplicitExpressionGeometry(
        blocks={}, parameter_representation="", constraint=tuple(m.texts),
        observed=tuple(m.observed), ambient_parameters=result.extras["ambient_parameters"])
    return result


def parameter_space(names: list[str], unit_vectors: Sequence[Sequence[str]] | None
                    ) -> ParameterSpace | None:
    """Euclidean parameters, with the named consecutive groups as unit vectors."""
    if not unit_vectors:
        return None
    blocks: list = []
    position = 0
    starts = {}
    for k, group in enumerate(unit_vectors):
        group = list(group)
        if len(group) < 2:
            raise InvalidInput("a unit vector needs at least two parameters",
                               path=("unit_vectors", k))
        for j, name in enumerate(group):
            if name not in names:
                raise InvalidInput(f"unknown parameter '{name}'", path=("unit_vectors", k, j))
        first = names.index(group[0])
        if names[first:first + len(group)] != group:
            raise InvalidInput("the parameters of a unit vector must be consecutive in "
                               f"'parameters' ({', '.join(group)})", path=("unit_vectors", k))
        if any(first <= s < first + len(group) or s <= first < s + n for s, n in
               starts.values()):
            raise InvalidInput("unit vectors must not overlap", path=("unit_vectors", k))
        starts[k] = (first, len(group))
    for first, size in sorted(starts.values()):
        if first > position:
            blocks.append(Euclidean(first - position))
        blocks.append(UnitVector(size))
        position = first + size
    if position < len(names):
        blocks.append(Euclidean(len(names) - position))
    return ParameterSpace(blocks)

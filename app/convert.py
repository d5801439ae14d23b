"""Request models → engine inputs (groups, covariance, test options). No numerics: shapes and
values are validated by the engine, which names the offending path."""

from __future__ import annotations

from typing import Any

import numpy as np

from engine.covariance import ObservationCovariance, build_covariance
from engine.errors import EngineError, InvalidCovariance, InvalidInput
from engine.groups import Groups
from engine.priors import ParameterPrior
from engine.result import TestOptions as EngineTestOptions
from schemas.common import Covariance, TestOptions
from schemas.priors import Priors

OUTLIER_FIELDS = ("outliers", "max_removals")


def options(spec: TestOptions | None) -> EngineTestOptions:
    if spec is None:
        return EngineTestOptions()
    return EngineTestOptions(**{k: v for k, v in spec.model_dump().items()
                                if v is not None and k not in OUTLIER_FIELDS
                                and k in TestOptions.model_fields})


def groups(n_obs: int, members: list[list[int]] | None) -> Groups:
    return Groups(n_obs, members)


def covariance(spec: Covariance | None, n_obs: int, grp: Groups, *,
               allow_singular: bool = False) -> ObservationCovariance | None:
    """Σ from one of sigma / sigmas / matrix / blocks; None means σ = 1 (``per_variable`` is
    for implicit models: ``implicit_covariance``)."""
    if spec is None:
        return None
    if spec.per_variable is not None:
        raise InvalidInput("covariance.per_variable is for implicit models (a `constraint` "
                           "with `observed` variables); give sigma, sigmas, matrix or blocks",
                           path=("covariance", "per_variable"))
    return build_covariance(n_obs, grp, sigma=spec.sigma, sigmas=spec.sigmas, matrix=spec.matrix,
                            blocks=spec.blocks, allow_singular=allow_singular)


def implicit_layout(observed: dict[str, list[float]]) -> tuple[list[str], int]:
    """Names of the observed variables and the number of points (all lists equally long)."""
    names = list(observed)
    if not names:
        raise InvalidInput("observed must name at least one observed variable",
                           path=("observed",))
    n_points = len(observed[names[0]])
    for name in names[1:]:
        if len(observed[name]) != n_points:
            raise InvalidInput(f"observed variable '{name}' has {len(observed[name])} values, "
                               f"'{names[0]}' has {n_points}; every observed variable needs "
                               "one value per point", path=("observed", name))
    return names, n_points


def implicit_covariance(spec: Covariance | None, names: list[str], n_points: int,
                        grp: Groups) -> ObservationCovariance | None:
    """Σ of the point-major observations [x_0, y_0, x_1, y_1, …] of an implicit model. Zero
    standard deviations are allowed (those values are held fixed)."""
    if spec is None:
        return None
    d = len(names)
    n_obs = n_points * d
    if spec.per_variable is None:
        return covariance(spec, n_obs, grp, allow_singular=True)
    per = spec.per_variable
    for name in per:
        if name not in names:
            raise InvalidInput(f"covariance.per_variable names '{name}', which is not an "
                               f"observed variable ({', '.join(names)})",
                               path=("covariance", "per_variable", name))
    missing = [n for n in names if n not in per]
    if missing:
        raise InvalidInput(f"covariance.per_variable must give a standard deviation for every "
                           f"observed variable; missing: {', '.join(missing)}",
                           path=("covariance", "per_variable"))
    columns = []
    for name in names:
        entry = per[name]
        if entry.sigmas is not None:
            if len(entry.sigmas) != n_points:
                raise InvalidInput(f"sigmas of '{name}' must have one entry per point "
                                   f"({n_points}), got {len(entry.sigmas)}",
                                   path=("covariance", "per_variable", name, "sigmas"))
            columns.append(np.asarray(entry.sigmas, dtype=float))
        else:
            columns.append(np.full(n_points, float(entry.sigma)))
    sigmas = np.column_stack(columns).reshape(-1) if columns else np.zeros(0)
    try:
        return build_covariance(n_obs, grp, sigmas=sigmas, allow_singular=True)
    except EngineError as exc:
        raise _per_variable_error(exc, names, per) from None


def _per_variable_error(exc: EngineError, names: list[str], per: dict[str, Any]) -> EngineError:
    """Map an error about point-major sigma i back to its variable and point."""
    path = exc.path
    if len(path) == 3 and path[:2] == ("covariance", "sigmas") and isinstance(path[2], int):
        point, k = divmod(path[2], len(names))
        name = names[k]
        if per[name].sigmas is not None:
            where: tuple = ("covariance", "per_variable", name, "sigmas", point)
            value = per[name].sigmas[point]
        else:
            where = ("covariance", "per_variable", name, "sigma")
            value = per[name].sigma
        return InvalidCovariance(f"the standard deviation of '{name}' at point {point} must not "
                                 f"be negative, got {value}", path=where)
    return exc


def prior(spec: Priors | None) -> ParameterPrior | None:
    """The request's ``priors`` as an engine prior (validated there, with paths)."""
    if spec is None:
        return None
    c = spec.covariance
    for form in ("blocks", "per_variable"):
        if getattr(c, form) is not None:
            raise InvalidInput(f"priors.covariance takes sigma, sigmas or matrix, not {form}",
                               path=("priors", "covariance", form))
    sigmas = [c.sigma] * len(spec.mean) if c.sigma is not None else c.sigmas
    return ParameterPrior.build(spec.parameters, spec.mean, sigmas=sigmas, matrix=c.matrix)

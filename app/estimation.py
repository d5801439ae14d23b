"""One way from a request's options to an estimate: every estimation endpoint builds an
``engine.problem.Problem`` and hands it here with its options; this picks the strategy
(plain estimate, data snooping, …) and serialises the answer with the endpoint's
``document`` (``serialize.estimation`` or the catalog's ``response``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from engine.errors import InvalidInput, NonFiniteResult
from engine.m_estimation import m_estimate
from engine.priors import compare_prior
from engine.problem import Problem
from engine.ransac import ransac
from engine.result import EstimationResult
from engine.robust import snoop
from engine.variance_components import estimate_variance_components
from schemas.common import TestOptions

from . import serialize
from .limits import check_problem_size

Document = Callable[[EstimationResult], dict[str, Any]]


def run(problem: Problem, spec: TestOptions | None,
        document: Document = serialize.estimation, *,
        check: Callable[[Problem], None] | None = check_problem_size,
        shape: Callable[[dict[str, Any], str, str], dict[str, Any]] =
        serialize.shape_diagnostics) -> dict[str, Any]:
    """Estimate ``problem`` as ``spec`` (the request's ``options``) asks; its diagnostics as
    ``options.diagnostics`` and ``options.layout`` ask (``shape``). ``check``: the size
    limits before anything is computed (None: the adapter checked them, as the network
    adapter does in its own terms: its sparse cost is not the dense N·U² of
    ``check_problem_size``)."""
    which = getattr(spec, "diagnostics", "all")
    layout = getattr(spec, "layout", "rows")
    if check is not None:
        check(problem)          # BAARDA_MAX_OBSERVATIONS / BAARDA_MAX_PARAMETERS → 413
    return shape(_run(problem, spec, document, which, layout), which, layout)


def _run(problem: Problem, spec: TestOptions | None, document: Document, which: str,
         layout: str) -> dict[str, Any]:
    _check_prior_strategy(problem, spec)
    if spec is not None and getattr(spec, "ransac", None) is not None:
        r = ransac(problem, **spec.ransac.model_dump())
        check_finite(r.result)
        return serialize.ransac(r, document(r.result))
    if spec is not None and getattr(spec, "robust", None) is not None:
        o = spec.robust
        m = m_estimate(problem, o.norm, tuning=o.tuning, argument=o.argument,
                       outlier_fraction=o.outlier_fraction, outlier_range=o.outlier_range,
                       max_iterations=o.max_iterations)
        check_finite(m.result)
        return _with_prior(serialize.robust(m, document(m.result)), problem, m.result,
                           m.inliers)
    if spec is not None and getattr(spec, "variance_components", None) is not None:
        o = spec.variance_components
        vc = estimate_variance_components(problem, getattr(o, "model", "per_group"),
                                          components=o.components,
                                          scale=getattr(o, "scale", None), method=o.method,
                                          max_iterations=o.max_iterations,
                                          tolerance=o.tolerance)
        check_finite(vc.result)
        return _with_prior(serialize.variance_components(vc, document(vc.result)), problem,
                           vc.result, variance_scale=vc.group_factors)
    if spec is not None and getattr(spec, "outliers", "none") == "snooping":
        s = snoop(problem, max_removals=spec.max_removals)
        check_finite(s.result)
        return _with_prior(serialize.snooping(s, document(s.result)), problem, s.result,
                           s.kept_groups)
    result = problem.estimate()
    check_finite(result)
    if document is serialize.estimation:     # built in the asked shape: no rows in between
        return _with_prior(serialize.estimation(result, which=which, layout=layout), problem,
                           result)
    return _with_prior(document(result), problem, result)


def check_finite(result: EstimationResult) -> None:
    """422 ``non_finite_model`` when an estimate or its covariance overflowed: a 200 never
    carries a null where a number is promised."""
    for name in ("values", "covariance_theoretical"):      # networks: values only
        value = getattr(result, name, None)
        if value is not None and not np.all(np.isfinite(value)):
            raise NonFiniteResult(
                f"the estimate overflowed (non-finite {name.replace('_', ' ')}); rescale the "
                "input (other units, centred coordinates) so that values are of moderate "
                "magnitude")


def _check_prior_strategy(problem: Problem, spec: TestOptions | None) -> None:
    """Priors combine with every strategy but RANSAC, whose minimal samples and hypotheses
    come from the data alone."""
    if problem.prior is None or spec is None:
        return
    if getattr(spec, "ransac", None) is not None:
        raise InvalidInput("priors cannot be combined with options.ransac: its minimal "
                           "samples and hypotheses are drawn from the data points alone, so "
                           "the prior would take part only in the final estimate, not in the "
                           "search for the consensus; use options.robust (the prior is then "
                           "one group, downweighted like any other) or options.outliers = "
                           "snooping", path=("priors",))


def _with_prior(doc: dict[str, Any], problem: Problem, result: EstimationResult,
                keep=None, variance_scale=None) -> dict[str, Any]:
    """``doc`` with the ``priors`` section (Förstner ch. 9 comparison) when the problem has one."""
    if problem.prior is not None:
        doc["priors"] = serialize.prior_comparison(compare_prior(problem, result, keep,
                                                                 variance_scale))
    return doc

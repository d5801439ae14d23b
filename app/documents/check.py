"""The answer of the Monte Carlo self-check (``schemas.check.MonteCarloResponse``)."""

from __future__ import annotations

from typing import Any

from engine.monte_carlo import Check, MonteCarloReport

from ..problems import json_safe


def _check(c: Check | None, **more: Any) -> dict[str, Any] | None:
    if c is None:
        return None
    return {"name": c.name, "statistic": c.statistic, "distribution": c.distribution,
            "lower": c.lower, "upper": c.upper, "p_value": c.p_value, "alpha": c.alpha,
            "accepted": c.accepted, "detail": c.detail, **more}


def monte_carlo_document(rep: MonteCarloReport) -> dict[str, Any]:
    """The report as the response document (schemas.check.MonteCarloResponse)."""
    p = rep.parameters
    fa = rep.false_alarms
    doc = {
        "verdict": rep.verdict, "messages": rep.messages, "seed": rep.seed,
        "noise_scale": rep.noise_scale, "alpha": rep.alpha, "redundancy": rep.redundancy,
        "truth_source": rep.truth_source,
        "samples": {"requested": rep.samples_requested, "done": rep.samples_done,
                    "used": rep.samples_used, "failed": rep.failed,
                    "failure_examples": rep.failure_examples, "stopped": rep.stopped,
                    "elapsed_seconds": rep.elapsed_seconds},
        "parameters": None if p is None else [
            {"name": n, "truth": p.truth[i], "mean": p.mean[i], "bias": p.bias[i],
             "bias_interval": [p.bias_lower[i], p.bias_upper[i]],
             "std_theoretical": p.std_theoretical[i], "std_empirical": p.std_empirical[i],
             "std_ratio": p.std_ratio[i],
             "std_ratio_interval": [p.std_ratio_lower[i], p.std_ratio_upper[i]]}
            for i, n in enumerate(p.names)],
        "covariance": None if p is None else {
            "order": p.names, "theoretical": p.covariance_theoretical,
            "empirical": p.covariance_empirical, "reported_mean": p.covariance_reported_mean},
        "tests": {
            "variance_factor": _check(rep.variance_factor, mean=rep.variance_factor_mean,
                                      interval=rep.variance_factor_interval),
            "covariance": _check(rep.covariance, scatter=_check(rep.covariance_scatter)),
            "bias": _check(rep.bias), "reasons": rep.reasons},
        "false_alarms": None if fa is None else {
            "flagged": fa.flagged, "tests": fa.tests, "rate": fa.rate,
            "expected_rate": fa.expected_rate, "alpha_by_dimension": fa.alpha_by_dimension,
            "test": _check(fa.check)},
    }
    return json_safe(doc)

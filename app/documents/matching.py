"""Matching results → response documents (``/v1/match/lsm`` and each keypoint of
``/v1/match/points``)."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np

from engine.matching.lsm import MatchResult

from ..serialize import summary

CONVENTION = ("patch = array[row][col]; x = col − (W−1)/2, y = row − (H−1)/2 (origin at the "
              "patch centre, y down); T(x) = A x + t maps patch-1 coordinates into patch 2; "
              "g2(T(x)) = contrast·g1(x) + brightness; affine parameters column-wise "
              "[a11, a21, a12, a22, tx, ty]")


def as_list(a) -> list:
    """An array as nested lists of floats."""
    return np.asarray(a, dtype=float).tolist()


def noise_document(noise: dict[str, Any]) -> dict[str, Any]:
    """An engine noise record as answered: its σ is `sigma_n` (docs/api-conventions.md)."""
    out = {("sigma_n" if k == "sigma" else k): v for k, v in noise.items()}
    if out.get("single_patch_estimate"):
        out["single_patch_estimate"] = noise_document(out["single_patch_estimate"])
    return out


def lsm_document(r: MatchResult, shape1: tuple[int, int], shape2: tuple[int, int]
                 ) -> dict[str, Any]:
    """The answer of `/v1/match/lsm` for an engine result."""
    h2, w2 = shape2
    h1, w1 = shape1
    half = None
    if r.half is not None:
        half = {"description": "the estimated half transformation B (B∘B = T) and half "
                               "radiometry (s, τ): f = s·g1 + τ, g2 = s·f + τ (Förstner 28.2)",
                "names": r.half["names"], "values": as_list(r.half["values"]),
                "std": as_list(np.sqrt(np.diag(r.half["covariance_theoretical"]))),
                "std_empirical": as_list(np.sqrt(np.diag(r.half["covariance_empirical"]))),
                "covariance": {"theoretical": as_list(r.half["covariance_theoretical"]),
                               "empirical": as_list(r.half["covariance_empirical"])}}
    sm = summary(r.summary)
    sm["ambiguity"] = None if r.ambiguity is None else asdict(r.ambiguity)
    test = asdict(r.variance_factor_test)
    test["distribution"] = f"F({r.redundancy_effective:.2f}, inf)"
    return {
        "parameter_names": r.names, "values": as_list(r.values),
        "std": as_list(np.sqrt(np.diag(r.covariance_theoretical))),
        "covariance": {"theoretical": as_list(r.covariance_theoretical),
                       "empirical": as_list(r.covariance_empirical)},
        "transformation": {"A": as_list(r.A), "t": as_list(r.t), "contrast": r.contrast,
                           "brightness": r.brightness, "maps": "patch1 -> patch2"},
        "point_pair": {"patch1": [0.0, 0.0], "patch2": as_list(r.t),
                       "patch1_array": [(w1 - 1) / 2, (h1 - 1) / 2],
                       "patch2_array": [r.t[0] + (w2 - 1) / 2, r.t[1] + (h2 - 1) / 2],
                       "array_order": "[col, row]",
                       "covariance": {"theoretical": as_list(r.point_covariance_theoretical),
                                      "empirical": as_list(r.point_covariance_empirical)}},
        "variance_factor": {"estimate": r.variance_factor, "omega": r.omega,
                            "redundancy": r.redundancy,
                            "redundancy_effective": r.redundancy_effective,
                            "test": test},
        "redundancy": r.redundancy, "n_observations": r.n_observations,
        "noise": [noise_document(n) for n in r.noise], "stopping": r.stopping,
        "history": [{("step_kind" if k == "step" else k): v for k, v in h.items()}
                    for h in r.history], "half": half,
        "residuals": r.residuals, "start": r.start, "summary": sm, "verdict": sm["verdict"],
        "mode": r.mode, "model": r.parameter_set, "interpolation": r.interpolation,
        "interpolation_aware": r.interpolation_aware, "convention": CONVENTION,
    }

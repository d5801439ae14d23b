"""The answer of design mode (``schemas.design.DesignResponse``): parameters with their
theoretical covariance, per observation group redundancy, MDB, its direction and effect,
sensitivity, and the summary — everything that needs no observations."""

from __future__ import annotations

from typing import Any

import numpy as np

from engine.design import Design

from ..problems import json_safe
from ..serialize import column, conditioning, extreme, group_indices, per_group, test_levels


def design_document(d: Design) -> dict[str, Any]:
    """A ``Design`` as the JSON document of ``schemas.design.DesignResponse``."""
    diag = d.diagnostics
    n = diag.n_groups
    available = np.asarray(diag.available, dtype=bool)
    effect = column(diag.mdb_effect)
    cols: dict[str, Any] = {
        "group": range(n),
        "indices": group_indices(diag),
        "redundancy_number": column(diag.redundancy),
        "redundancy_number_min": column(diag.redundancy_min),
        "mdb": column(diag.mdb),
        "mdb_direction": per_group(diag.mdb_direction, diag, blank=~available),
        "mdb_effect": [e if a else None for e, a in zip(effect, available.tolist(),
                                                        strict=True)],
        "sensitivity": column(diag.sensitivity),
        "influence": column(diag.influence),
    }
    if diag.sensitivity_of_interest is not None:
        cols["sensitivity_of_interest"] = column(diag.sensitivity_of_interest)
        cols["influence_of_interest"] = column(diag.influence_of_interest)
    cols["available"] = available.tolist()
    cols["reason"] = [diag.reasons.get(g) for g in range(n)]
    keys = list(cols)
    s = d.summary
    extras = {k: v for k, v in d.extras.items() if k != "ambient_parameters"}
    doc: dict[str, Any] = {
        "parameters": {"names": list(d.parameter_names), "values": column(d.values),
                       "std": column(d.std)},
        "covariance": {"theoretical": column(d.covariance_theoretical)},
        "redundancy": int(d.redundancy),
        "diagnostics": [dict(zip(keys, row, strict=True))
                        for row in zip(*cols.values(), strict=True)],
        "summary": {"min_redundancy_number": extreme(s.min_redundancy_number),
                    "max_mdb": extreme(s.max_mdb),
                    "max_sensitivity": extreme(s.max_sensitivity),
                    "max_sensitivity_of_interest": extreme(s.max_sensitivity_of_interest),
                    "max_influence": extreme(s.max_influence),
                    "conditioning": conditioning(s.conditioning),
                    "verdict": s.verdict, "messages": list(s.messages)},
        "test_levels": test_levels(diag),
    }
    if extras:
        doc["extras"] = json_safe(extras)
    return doc

"""The answer of design mode (``schemas.design.DesignResponse``): parameters with their
theoretical covariance, per observation group redundancy, MDB, its direction and effect,
sensitivity, and the summary — everything that needs no observations."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import numpy as np

from engine.design import Design

from ..problems import json_safe
from ..serialize import column, conditioning, extreme, group_indices, per_group, test_levels
from .catalog import block_document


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
    geometry = design_geometry_document(d)
    if geometry:
        doc["geometry"] = geometry
    return doc


def design_geometry_document(d: Design) -> dict[str, Any]:
    """The planned model (``schemas.geometry.DesignGeometry``) of ``d.geometry``
    (``engine.design.PlannedModel``): its set members, a camera's blocks beside them."""
    g = d.geometry
    if g is None:
        return {}
    info = {f.name: getattr(g, f.name) for f in fields(g)
            if f.name != "blocks" and getattr(g, f.name) is not None}
    info.update({name: block_document(b) for name, b in g.blocks.items()})
    return json_safe(info)

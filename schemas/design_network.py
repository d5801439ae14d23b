"""``POST /v1/design/network``: the planned network (the request of ``/v1/adjust/network``
whose observations need no value) and the design answer (theoretical precision and
reliability). Served by app/routers/design_network.py."""

from __future__ import annotations

import copy
from typing import Any, Literal

from pydantic import BaseModel, Field, model_validator

from .design import DesignSummary
from .network import (
    FREE_NETWORK_EXAMPLE,
    QUADRILATERAL_EXAMPLE,
    AngleUnit,
    Ellipse,
    Ellipsoid,
    Gauge,
    NetworkRequest,
    ObservationIdentity,
    RelativeResult,
    Solver,
)
from .result import Number, TestLevels


# -- request -----------------------------------------------------------------------------------
class DesignNetworkRequest(NetworkRequest):
    """A planned network: the request of `POST /v1/adjust/network` whose observations need
    no `value` (given values are ignored: the planned observations are computed at the
    approximate coordinates, which are the plan). `options.outliers` and
    `options.variance_components` do not apply."""

    @model_validator(mode="before")
    @classmethod
    def _placeholder_values(cls, data: Any) -> Any:
        """Observations without `value` get a placeholder (ignored by the engine), so that
        the observation models of the adjustment are reused unchanged."""
        if not isinstance(data, dict) or not isinstance(data.get("observations"), list):
            return data
        data = dict(data)
        dim = data.get("dimension", 2)
        obs = []
        for o in data["observations"]:
            if isinstance(o, dict) and "value" not in o:
                kind = o.get("type")            # the schema refuses a type of the wrong kind
                k = len(o["points"]) if isinstance(o.get("points"), list) else 1
                m = {"coordinates": k * (dim if isinstance(dim, int) else 2),
                     "gnss_baseline": 3}.get(kind) if isinstance(kind, str) else None
                o = {**o, "value": 0.0 if m is None else [0.0] * m}
            obs.append(o)
        data["observations"] = obs
        return data


# -- response -------------------------------------------------------------------------------
class DesignNetworkPoint(BaseModel):
    name: str
    fixed: bool
    coordinates: list[Number] = Field(description="The planned (approximate) coordinates.")
    std: list[Number] = Field(description="Theoretical standard deviations (σ0² = 1).")
    covariance: list[list[Number]] = Field(description="d×d theoretical covariance.")
    ellipse: Ellipse | None = None
    ellipsoid: Ellipsoid | None = None
    mean_position_error: Number | None = Field(None, description="Helmert's √(tr Σ) "
                                               "(theoretical).")


class DesignNetworkObservation(ObservationIdentity):
    planned: Number | list[Number] = Field(description="The observation at the approximate "
                                                       "coordinates (directions: azimuth, "
                                                       "orientation 0; angles in "
                                                       "`angle_unit`).")
    std: Number | list[Number] = Field(description="A priori standard deviation.")
    redundancy_number: Number = Field(description="Redundancy number (tr R_ii for a vector).")
    redundancy_number_min: Number
    mdb: Number = Field(description="Minimal detectable bias in the observation's unit "
                                    "(angles in `angle_unit`): δ0 σ/√r for a scalar.")
    sensitivity: Number = Field(description="Sensitivity factor μ: an undetectable "
                                            "(MDB-sized) error moves a function of the "
                                            "unknowns by up to δ0·μ times its standard "
                                            "deviation.")
    influence: Number = Field(None, description="δ0·μ: the largest shift of a function of the "
                                                "unknowns, in its standard deviations, by an "
                                                "undetectable (MDB-sized) error.")
    available: bool
    reason: str | None


class DesignNetworkResponse(BaseModel):
    """Theoretical precision and reliability of the planned network (σ0² = 1)."""

    dimension: int
    angle_unit: AngleUnit
    points: list[DesignNetworkPoint]
    relative: list[RelativeResult]
    gauge: Gauge | None
    redundancy: int
    observations: list[DesignNetworkObservation]
    summary: DesignSummary
    variance_factor: None = Field(None, description="Always null: nothing is observed.")
    variance_factor_reason: str
    test_levels: TestLevels
    solver: Solver
    mode: Literal["design"] = "design"


def _without_values(example: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(example)
    for o in out["observations"]:
        o.pop("value", None)
    return out


QUADRILATERAL_DESIGN_EXAMPLE = _without_values(QUADRILATERAL_EXAMPLE)
FREE_NETWORK_DESIGN_EXAMPLE = _without_values(FREE_NETWORK_EXAMPLE)

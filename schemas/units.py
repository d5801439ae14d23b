"""Units of a request's numbers (``options.units``): labels only. The service computes in
whatever units the numbers are given; the HTML report and the CLI summary print the labels
next to the values (parameters, their standard deviations and confidence intervals; residuals,
estimated errors and minimal detectable biases in the unit of the observations). Without
``units`` no unit is shown (none is guessed)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field

MAX_UNIT_LENGTH = 32
_UNIT_PATTERN = r"^[^\x00-\x1f\x7f]+$"

Unit = Annotated[str, Field(min_length=1, max_length=MAX_UNIT_LENGTH, pattern=_UNIT_PATTERN,
                            examples=["m", "mm", "gon", "mg/L"])]


class Units(BaseModel):
    """Units of the parameters and of the observations, shown in the report next to the
    values; not used in the computation (give every number in its stated unit)."""

    model_config = ConfigDict(extra="forbid")

    parameters: Unit | dict[str, Unit] | None = Field(
        None, description="The unit of every parameter (one string), or units by parameter "
                          "name (parameters not named are shown without a unit). Also the unit "
                          "of the parameter's standard deviations and confidence intervals.")
    observations: Unit | None = Field(
        None, description="The unit of the observations: of the residuals, estimated errors "
                          "and minimal detectable biases (test statistics and redundancy "
                          "numbers have none).")


@dataclass(frozen=True)
class ReportUnits:
    """The units of ``options.units`` of a request document as plain data (the report and the
    CLI read request documents, which need not have been validated: malformed members are
    dropped, never guessed)."""

    parameters: dict[str, str] = field(default_factory=dict)
    every_parameter: str | None = None
    observations: str | None = None

    def parameter(self, name: Any) -> str | None:
        """The unit of parameter ``name`` (None when the request gives none)."""
        return self.parameters.get(str(name), self.every_parameter)

    def unknown(self, names: list[Any]) -> list[str]:
        """Parameter names in ``units.parameters`` that the answer has no parameter of."""
        known = {str(n) for n in names}
        return [n for n in self.parameters if n not in known]

    def __bool__(self) -> bool:
        return bool(self.parameters or self.every_parameter or self.observations)


def _unit(value: Any) -> str | None:
    if not isinstance(value, str) or not 0 < len(value) <= MAX_UNIT_LENGTH:
        return None
    return None if any(ord(c) < 0x20 or ord(c) == 0x7f for c in value) else value


def request_units(request: Any) -> ReportUnits:
    """``options.units`` of a request document (a dict), or no units."""
    options = request.get("options") if isinstance(request, dict) else None
    units = options.get("units") if isinstance(options, dict) else None
    if not isinstance(units, dict):
        return ReportUnits()
    p = units.get("parameters")
    by_name = ({str(k): u for k, v in p.items() if (u := _unit(v)) is not None}
               if isinstance(p, dict) else {})
    return ReportUnits(by_name, _unit(p), _unit(units.get("observations")))

"""Geodetic networks (issue 7): points in 1D, 2D or 3D, typed observations, orientation
unknowns, datum defect detection and the minimum-norm gauge (seed ch. 15–17).

Entry point: ``adjust_network(spec, options) -> NetworkResult`` with ``spec`` the request of
``POST /v1/adjust/network`` as plain Python data (/docs: the network format)."""

from .adjust import adjust_network
from .result import ErrorEllipses, GaugeInfo, NetworkResult

__all__ = ["ErrorEllipses", "GaugeInfo", "NetworkResult", "adjust_network"]

"""Geodetic networks: points in 1D, 2D or 3D, typed observations, orientation unknowns,
datum defect detection and the minimum-norm gauge (Förstner's lecture notes, ch. 15–17).

Entry point: ``adjust_network(spec, options) -> NetworkResult`` with ``spec`` the request of
``POST /v1/adjust/network`` as plain Python data (/docs: the network format), as objects with
the same attribute names (the request models), or typed (``NetworkInput``, which
``network_input`` builds from either)."""

from .adjust import adjust_network
from .inputs import NetworkInput
from .request_input import network_input
from .result import ErrorEllipses, GaugeInfo, NetworkResult

__all__ = ["ErrorEllipses", "GaugeInfo", "NetworkInput", "NetworkResult", "adjust_network",
           "network_input"]

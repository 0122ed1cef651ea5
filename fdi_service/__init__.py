"""Onboard fault detection and isolation for small fixed-wing UAVs.

The estimator (``fdi_service.model``, ``fdi_service.estimation``) is pure numpy: no I/O, no
clocks, no asyncio. Everything else is a thin shell that feeds it samples and reports its
decisions over MAVLink, Rerun and JSON.
"""

__version__ = "0.1.0"

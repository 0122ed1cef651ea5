"""The estimator: Kalman filters, R/Q adaptation, detection, isolation and the supervisor.

Pure numpy. No I/O, no clocks, no asyncio: feed it measurements and inputs, read its results.
"""

from fdi_service.estimation.config import SupervisorConfig
from fdi_service.estimation.supervisor import BatchStep, BatchSupervisor, Supervisor
from fdi_service.estimation.types import FaultClass, FaultEvent, Mode, StepResult

__all__ = [
    "BatchStep",
    "BatchSupervisor",
    "FaultClass",
    "FaultEvent",
    "Mode",
    "StepResult",
    "Supervisor",
    "SupervisorConfig",
]

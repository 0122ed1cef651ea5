"""The Rerun logger of a monitor: laid out and filled as the monitor's own ``plot_layout``
says (fdi_service.monitor_contract), so one logger serves every airframe."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fdi_service.monitor_contract import FaultMonitor
from fdi_service.outputs.rerun_log import RerunLogger


def rerun_logger_for(
    monitor: FaultMonitor, section: Mapping[str, Any] | None, **sinks: Any
) -> RerunLogger:
    """The Rerun logger of ``monitor`` from the [rerun] ``section``, with ``sinks`` (save,
    spawn, serve, connect, provenance) as :class:`RerunLogger` takes them."""
    return RerunLogger.from_config(section, layout=monitor.plot_layout, **sinks)

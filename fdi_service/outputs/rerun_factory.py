"""Choose the Rerun logger that fits a monitor.

This sits above both loggers (:mod:`fdi_service.outputs.rerun_log` for the RAKF on a derived
model, :mod:`fdi_service.outputs.rerun_command` for the command path of an identified
airframe), so neither logger module needs to know the other.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fdi_service.outputs.rerun_log import RerunLogger


def rerun_logger_for(monitor: Any, section: Mapping[str, Any] | None, **sinks: Any) -> RerunLogger:
    """The Rerun logger that fits the monitor: the RAKF's figures for a derived model, the
    command path's for an identified airframe (fdi_service.outputs.rerun_command)."""
    from fdi_service.command_monitor import CommandMonitor

    if isinstance(monitor, CommandMonitor):
        from fdi_service.outputs.rerun_command import CommandPathRerunLogger

        return CommandPathRerunLogger.from_config(section, model=monitor.model, **sinks)
    model = monitor.model
    return RerunLogger.from_config(
        section,
        channels=model.measurement_names,
        inputs=model.input_names,
        states=model.state_names,
        H=model.H,
        **sinks,
    )

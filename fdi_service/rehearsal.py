"""A sensor fault rehearsed at start on objects of its own, so that the first real fault is not
the first run of the code that handles it.

The steps that raise an alarm, name the fault and clear it run Python and numpy code that
nominal steps never touch, and a process runs such code slower the first time (Python's
interpreter specialises a function's bytecode as it runs it, numpy sets up what a function
needs at its first call), and the alarm is the step that should not wait. The daemon
therefore flies one synthetic fault through a supervisor, an alert policy and a codec of its
own before it opens its links: a bias on one channel, its detection, isolation and clearing,
then the channel missing and back. Each phase lasts twice what the configuration needs for it
(hold-off, isolation window, clearing window, dropout). Nothing is sent, and the monitor's own
supervisor is not touched. Sans-I/O.
"""

from __future__ import annotations

import itertools
import types
from typing import Any

import numpy as np

from fdi_service.mavlink.codec import Codec
from fdi_service.outputs.alerts import AlertPolicy, AlertsConfig

BIAS_STD = 30.0  # the rehearsed bias, in standard deviations of the channel's noise
MARGIN = 2  # each phase lasts this many times what the configuration needs for it
SEED = 0


class RehearsalError(RuntimeError):
    """The rehearsed fault raised: the monitor would fail the same way at a real one."""


def _phases(config: Any) -> list[tuple[str, int]]:
    """The phases in order, each with the step it ends before: the nominal start (past the
    detector's hold-off), the fault (detected and isolated), its clearing (the clearing
    window), a dropout (the channel left out) and the channel back for as long."""
    lengths = (
        MARGIN * (config.startup_holdoff_steps + 10),
        MARGIN * (config.isolation_steps + 10),
        MARGIN * config.clear_window,
        MARGIN * config.dropout_steps,
        MARGIN * config.dropout_steps,
    )
    names = ("nominal", "bias", "clearing", "dropout", "restored")
    return list(zip(names, itertools.accumulate(lengths), strict=True))


def rehearse(
    model: Any,
    supervisor_config: Any,
    alerts_config: AlertsConfig,
    module: types.ModuleType,
    compiled: bool = True,
) -> list[Any]:
    """Fly the rehearsal on a supervisor compiled or numpy as the monitor's (``compiled``);
    returns the events it reported, in order. Raises :class:`RehearsalError`, naming the
    phase and step, if any part of it raises."""
    from fdi_service.estimation import Supervisor

    supervisor = Supervisor(model, supervisor_config, compiled=compiled)
    alerts = AlertPolicy(alerts_config, module, measurement_names=model.measurement_names)
    codec = Codec(module)
    noise_std = np.sqrt(np.diag(model.R))
    channel = model.n_measurements // 2
    rng = np.random.default_rng(SEED)
    control = np.zeros(model.n_inputs)
    events: list[Any] = []
    phases = _phases(supervisor_config)
    for j in range(phases[-1][1]):
        phase = next(name for name, end in phases if j < end)
        measurement = rng.normal(0.0, noise_std)
        if phase == "bias":
            measurement[channel] += BIAS_STD * noise_std[channel]
        elif phase == "dropout":
            measurement[channel] = np.nan
        try:
            result = supervisor.step(measurement, control)
            events.extend(result.events)
            now = j * float(model.dt)
            for msg in alerts.on_step(result, now) + alerts.tick(now):
                codec.encode(msg)  # built and framed as for sending, then dropped
        except Exception as exc:
            raise RehearsalError(
                f"the start-up rehearsal of a fault failed at its step {j} ({phase} phase, "
                f"channel {model.measurement_names[channel]}): {type(exc).__name__}: {exc}"
            ) from exc
    return events

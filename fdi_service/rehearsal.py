"""A sensor fault rehearsed at start on objects of its own, so that the first real fault is not
the first run of the code that handles it.

The steps that raise an alarm, name the fault and clear it run Python and numpy code that
nominal steps never touch, and a process runs such code slower the first time (Python's
interpreter specialises a function's bytecode as it runs it, numpy sets up what a function
needs at its first call): in a loop, the live step that raised the alarm took 0.97 ms the first
time and 0.65 to 0.84 ms in later runs of the same flight in the same process. The daemon
therefore flies one synthetic fault through a supervisor, an alert policy and a codec of its
own before it opens its links: a bias on one channel, its detection, isolation and clearing,
then the channel missing and back.
Nothing is sent, and the monitor's own supervisor is not touched. Sans-I/O.
"""

from __future__ import annotations

import types
from typing import Any

import numpy as np

from fdi_service.mavlink.codec import Codec
from fdi_service.outputs.alerts import AlertPolicy, AlertsConfig

NOMINAL_STEPS = 60  # past the start-up hold-off, so that the detector is armed
FAULT_STEPS = 60  # long enough to be detected and isolated
CLEAR_STEPS = 60  # the fault gone: long enough for the clearing test's window
DROPOUT_STEPS = 20  # then the channel missing, long enough to be left out, and back
BACK_STEPS = 10
BIAS_STD = 30.0  # the rehearsed bias, in standard deviations of the channel's noise
SEED = 0


def rehearse(
    model: Any, supervisor_config: Any, alerts_config: AlertsConfig, module: types.ModuleType
) -> list[Any]:
    """Fly the rehearsal; returns the events its supervisor reported, in order."""
    from fdi_service.estimation import Supervisor

    supervisor = Supervisor(model, supervisor_config)
    alerts = AlertPolicy(alerts_config, module, measurement_names=model.measurement_names)
    codec = Codec(module)
    noise_std = np.sqrt(np.diag(model.R))
    channel = model.n_measurements // 2
    rng = np.random.default_rng(SEED)
    control = np.zeros(model.n_inputs)
    events: list[Any] = []
    fault_end = NOMINAL_STEPS + FAULT_STEPS
    dropout_start = fault_end + CLEAR_STEPS
    for j in range(dropout_start + DROPOUT_STEPS + BACK_STEPS):
        measurement = rng.normal(0.0, noise_std)
        if NOMINAL_STEPS <= j < fault_end:
            measurement[channel] += BIAS_STD * noise_std[channel]
        elif dropout_start <= j < dropout_start + DROPOUT_STEPS:
            measurement[channel] = np.nan
        result = supervisor.step(measurement, control)
        events.extend(result.events)
        now = j * float(model.dt)
        for msg in alerts.on_step(result, now) + alerts.tick(now):
            codec.encode(msg)  # built and framed as for sending, then dropped
    return events

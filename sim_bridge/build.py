"""Assemble a simulator and its telemetry dialect from a configuration and an airframe name.

Both the `sim-bridge run` command and the fleet generator build their simulators here, so a
flight in a fleet and a flight from the command line are made the same way.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from typing import Any

from sim_bridge.simulator import SimConfig, Simulator

HOME_HEIGHT = 100.0  # m: home lies this far below the trim altitude (relative_alt ~ 100 m)


class BuildError(ValueError):
    """The configuration asks for something the airframe cannot give (e.g. a 6-DOF plant)."""


def build_simulator(config: SimConfig, airframe_name: str) -> Simulator:
    """Load the airframe (model, PWM mapping, 6-DOF parameters) and assemble the simulator."""
    from fdi_service.model.airframe import load_model_airframe

    airframe = load_model_airframe(airframe_name)
    model = airframe.linear_model()
    plant = None
    if config.fidelity == "nonlinear":
        if airframe.parameters is None:
            raise BuildError(
                f"--fidelity nonlinear: airframe {airframe_name!r} gives only a linear model; "
                "the 6-DOF plant needs a physical airframe file"
            )
        from sim_bridge.plant.nonlinear import NonlinearPlant
        from sim_bridge.plant.turbulence import DrydenGusts

        sigma = config.envelope.turbulence_sigma_w if config.envelope else 0.0
        gusts = DrydenGusts(model.trim.airspeed, model.dt, sigma, config.seed) if sigma else None
        plant = NonlinearPlant(
            airframe.parameters, model.trim, model, config.substeps, config.seed,
            config.process_noise, gusts,
        )  # fmt: skip
    home = replace(config.home, alt_amsl=model.trim.altitude - HOME_HEIGHT)
    return Simulator(replace(config, home=home), model, airframe.mavlink, plant=plant)


def load_dialect() -> Any:
    """The FDI MAVLink dialect, or pymavlink's ardupilotmega when it cannot be generated."""
    try:
        from fdi_service.mavlink import dialect

        return dialect.load()
    except Exception as exc:  # the FDI dialect is generated at run time; fall back to APM
        print(f"sim-bridge: FDI dialect unavailable ({exc}); using ardupilotmega", file=sys.stderr)
        from pymavlink.dialects.v20 import ardupilotmega

        return ardupilotmega

"""A simple stabilising autopilot: pitch, roll and airspeed holds (plus altitude via pitch).

Linear state feedback on the 9-state perturbation x = [u, w, q, theta, h, beta, p, r, phi] about
trim, u = [elevator, throttle, aileron, rudder] perturbations:

  elevator = k_theta (theta - theta_ref) + k_q q,  theta_ref = -k_h h   (Mde < 0: +de pitches down)
  throttle = -k_u u
  aileron  = -(k_beta beta + k_p p + k_r r + k_phi phi)   (k_r < 0: yaw rate vs spiral)

The autopilot sees the true state (an ideal navigation solution), so sensor faults stay in the
transmitted data as in the paper's eqs. 23-24 and do not feed back into the flight. With the
reference ZAGI model at 12 m/s the default gains put the continuous closed-loop eigenvalues at
real parts <= -0.21 (longitudinal) and <= -0.47 (lateral); the open-loop lateral model with a
plain roll hold has an unstable spiral, hence the yaw-rate and sideslip terms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fdi_service.model.linear_model import Trim
from sim_bridge.telemetry import NavDemand


@dataclass(frozen=True)
class AutopilotGains:
    k_theta: float = 0.3
    k_q: float = 0.05
    k_h: float = 0.03
    k_u: float = 0.2
    k_beta: float = 0.2
    k_p: float = 0.05
    k_r: float = -1.0
    k_phi: float = 0.3

    def matrix(self) -> np.ndarray:
        """K with inputs = -K x."""
        k = np.zeros((4, 9))
        k[0, [2, 3, 4]] = [-self.k_q, -self.k_theta, -self.k_theta * self.k_h]
        k[1, 0] = self.k_u
        k[2, [5, 6, 7, 8]] = [self.k_beta, self.k_p, self.k_r, self.k_phi]
        return k


@dataclass(frozen=True)
class Autopilot:
    gains: AutopilotGains = AutopilotGains()

    def command(self, x: np.ndarray) -> np.ndarray:
        """Perturbation inputs [elevator, throttle, aileron, rudder] for the state x."""
        return -self.gains.matrix() @ np.asarray(x, dtype=float)

    def demands(self, x: np.ndarray, trim: Trim) -> NavDemand:
        """The loop's targets for NAV_CONTROLLER_OUTPUT: wings level, the pitch the altitude
        hold asks for, the trim airspeed and altitude (x[0] is the airspeed perturbation u,
        x[4] the altitude perturbation h)."""
        theta_ref = -self.gains.k_h * float(x[4])
        return NavDemand(
            roll=0.0,
            pitch=trim.theta + trim.alpha + theta_ref,
            airspeed_error=-float(x[0]),
            altitude_error=-float(x[4]),
        )

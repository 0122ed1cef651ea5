"""Steady, wings-level, constant-altitude trim of the 6-DOF model (Beard & McLain ch. 5.3).

Unknowns alpha, elevator, throttle; level flight means theta = alpha (flight-path angle 0),
u = Va cos(alpha), w = Va sin(alpha), all rates, sideslip and lateral controls zero. The trim is
the operating point of the paper's linear model (Appendix A); in the stability frame used there
theta0 = 0 and w0 = 0, so :class:`Trim` stores theta = 0 (flight-path angle) and the angle of
attack separately.
"""

from __future__ import annotations

import math

import numpy as np

from fdi_service.model.dynamics import state_derivative
from fdi_service.model.linear_model import Trim
from fdi_service.model.parameters import AircraftParameters

RESIDUAL_TOL = 1e-9  # |d(u, v, w, p, q, r)/dt| at the solution, m/s^2 and rad/s^2


class TrimError(ValueError):
    """No admissible steady level flight at the requested condition (message says why)."""


def level_flight_state(airspeed: float, alpha: float, altitude: float = 0.0) -> np.ndarray:
    """The 12-state [pn, pe, pd, u, v, w, phi, theta, psi, p, q, r] of level flight at alpha."""
    state = np.zeros(12)
    state[2] = -altitude
    state[3] = airspeed * math.cos(alpha)
    state[5] = airspeed * math.sin(alpha)
    state[7] = alpha
    return state


def _residual(params: AircraftParameters, airspeed: float, x: np.ndarray) -> np.ndarray:
    alpha, elevator, throttle = x
    dx = state_derivative(
        params, level_flight_state(airspeed, alpha), (elevator, throttle, 0.0, 0.0)
    )
    return dx[[3, 5, 10]]


def solve_trim(
    params: AircraftParameters,
    airspeed: float,
    altitude: float = 0.0,
    elevator_limit: float = math.inf,
    throttle_range: tuple[float, float] = (0.0, 1.0),
) -> Trim:
    """Trim for steady level flight at ``airspeed`` (m/s); raises TrimError if none is admissible.

    Admissible: the solver converged, the remaining accelerations vanish (so lateral moments
    such as propeller torque k_Tp need no aileron), alpha is below the stall angle alpha0,
    |elevator| <= elevator_limit (rad) and the throttle lies in throttle_range.
    """
    from scipy.optimize import root  # here: an airframe given by its matrices needs no trim

    if not (math.isfinite(airspeed) and airspeed > 0.0):
        raise TrimError(f"trim airspeed {airspeed!r} m/s: must be a finite number > 0")
    # Start from the lift balance with zero elevator: C_L0 + C_La alpha = m g / (qbar S).
    cl_needed = params.mass * params.g / (0.5 * params.rho * airspeed**2 * params.S)
    alpha_guess = min(max((cl_needed - params.C_L0) / params.C_La, -0.3), 0.3)
    sol = root(
        lambda x: _residual(params, airspeed, x),
        np.array([alpha_guess, 0.0, 0.5]),
        method="hybr",
        options={"xtol": 1e-13},
    )
    alpha, elevator, throttle = (float(v) for v in sol.x)
    where = f"trim at Va = {airspeed:g} m/s"
    if not sol.success:
        raise TrimError(f"{where}: solver did not converge ({sol.message})")
    full = state_derivative(
        params, level_flight_state(airspeed, alpha, altitude), (elevator, throttle, 0.0, 0.0)
    )
    worst = float(np.max(np.abs(full[3:6])) + np.max(np.abs(full[9:12])))
    if worst > RESIDUAL_TOL:
        raise TrimError(f"{where}: accelerations remain ({worst:.3g}); not a wings-level trim")
    if abs(alpha) >= params.alpha0:
        raise TrimError(
            f"{where}: alpha = {math.degrees(alpha):.2f} deg is past the stall angle "
            f"{math.degrees(params.alpha0):.2f} deg"
        )
    if abs(elevator) > elevator_limit:
        raise TrimError(
            f"{where}: elevator = {math.degrees(elevator):.2f} deg exceeds the limit "
            f"+-{math.degrees(elevator_limit):.2f} deg (fly faster)"
        )
    lo, hi = throttle_range
    if not lo <= throttle <= hi:
        raise TrimError(
            f"{where}: throttle = {throttle:.4f} is outside [{lo:g}, {hi:g}] "
            "(not enough thrust for this airspeed)"
        )
    return Trim(
        airspeed=float(airspeed),
        alpha=alpha,
        theta=0.0,
        elevator=elevator,
        throttle=throttle,
        aileron=0.0,
        rudder=0.0,
        altitude=float(altitude),
    )

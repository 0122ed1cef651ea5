"""Rigid-body 6-DOF equations of motion (Beard & McLain 2012, eqs. 3.14-3.17), flat Earth.

``state_derivative(params, state12, controls)`` is the nonlinear plant the simulator integrates:

- state12 = [pn, pe, pd, u, v, w, phi, theta, psi, p, q, r]: NED position (m), body velocity
  relative to the ground (m/s), Z-Y-X Euler angles (rad), body rates (rad/s);
- controls = [elevator, throttle, aileron, rudder], absolute: rad, 0..1, rad, rad (not clipped
  here; the caller applies actuator limits);
- wind_ned: optional steady wind (m/s, NED); the aerodynamics see v_body - R(euler) wind.

Returns d(state12)/dt as a new float array (12,). Scalar math inside, so that a call stays
well within the budget of a 50-100 Hz loop. Singular at theta = +-90 deg (Euler angles).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fdi_service.model.aerodynamics import forces_moments
from fdi_service.model.frames import euler_rotation
from fdi_service.model.parameters import AircraftParameters

STATE12_NAMES: tuple[str, ...] = (
    "pn",
    "pe",
    "pd",
    "u",
    "v",
    "w",
    "phi",
    "theta",
    "psi",
    "p",
    "q",
    "r",
)


def state_derivative(
    params: AircraftParameters,
    state12: Sequence[float] | np.ndarray,
    controls: Sequence[float] | np.ndarray,
    wind_ned: Sequence[float] | None = None,
) -> np.ndarray:
    """d/dt of [pn, pe, pd, u, v, w, phi, theta, psi, p, q, r] (Beard eqs. 3.14-3.17)."""
    _, _, _, u, v, w, phi, theta, psi, pr, qr, rr = (float(x) for x in state12)
    elevator, throttle, aileron, rudder = (float(x) for x in controls)

    sp, cp = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    # Rows of the body-to-NED rotation (Beard eq. 3.14); its transpose maps NED to body.
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = euler_rotation(phi, theta, psi)

    u_r, v_r, w_r = u, v, w
    if wind_ned is not None:
        wn, we, wd = (float(x) for x in wind_ned)
        u_r -= r11 * wn + r21 * we + r31 * wd
        v_r -= r12 * wn + r22 * we + r32 * wd
        w_r -= r13 * wn + r23 * we + r33 * wd

    f = forces_moments(
        params, u_r, v_r, w_r, phi, theta, pr, qr, rr, elevator, throttle, aileron, rudder
    )
    _, g1, g2, g3, g4, g5, g6, g7, g8 = params.gammas
    inv_m = 1.0 / params.mass
    tt = st / ct
    return np.array(
        (
            r11 * u + r12 * v + r13 * w,
            r21 * u + r22 * v + r23 * w,
            r31 * u + r32 * v + r33 * w,
            rr * v - qr * w + f.fx * inv_m,
            pr * w - rr * u + f.fy * inv_m,
            qr * u - pr * v + f.fz * inv_m,
            pr + (sp * qr + cp * rr) * tt,
            cp * qr - sp * rr,
            (sp * qr + cp * rr) / ct,
            g1 * pr * qr - g2 * qr * rr + g3 * f.l + g4 * f.n,
            g5 * pr * rr - g6 * (pr * pr - rr * rr) + f.m / params.Jy,
            g7 * pr * qr - g1 * qr * rr + g4 * f.l + g8 * f.n,
        )
    )

"""Forces and moments on a small fixed-wing aircraft (Beard & McLain 2012, ch. 4).

Scalar ``math`` code on purpose: the simulator evaluates one state at 50-100 Hz, where numpy's
per-call overhead on 3-vectors would dominate. Conventions (Beard): body axes x forward, y right,
z down; alpha = atan2(w, u), beta = asin(v / Va); elevator, aileron and rudder in rad with the
signs of the coefficient tables (positive elevator trailing edge down gives C_mde < 0; positive
aileron gives C_lda > 0, i.e. right wing down); throttle 0..1.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from fdi_service.model.parameters import AircraftParameters


class ForcesMoments(NamedTuple):
    """Body-axis force (N) and moment (N m) about the centre of gravity."""

    fx: float
    fy: float
    fz: float
    l: float  # noqa: E741 (Beard's symbol for the rolling moment)
    m: float
    n: float


def _logistic(x: float) -> float:
    """1 / (1 + exp(-x)) without overflow for large |x|."""
    if x >= 0.0:
        return 1.0 / (1.0 + math.exp(-x))
    ex = math.exp(x)
    return ex / (1.0 + ex)


def stall_blend(alpha: float, big_m: float, alpha0: float) -> float:
    """sigma(alpha) of Beard eq. 4.10: ~0 in the linear range, ~1 beyond +-alpha0.

    Beard's (1 + e^{-M(a-a0)} + e^{M(a+a0)}) / ((1 + e^{-M(a-a0)})(1 + e^{M(a+a0)})) equals
    1 - s1 s2 with s1 = logistic(-M(a - a0)), s2 = logistic(M(a + a0)); that form cannot overflow.
    """
    return 1.0 - _logistic(-big_m * (alpha - alpha0)) * _logistic(big_m * (alpha + alpha0))


def stall_blend_slope(alpha: float, big_m: float, alpha0: float) -> float:
    """d sigma / d alpha (for the analytic lift-curve slope at trim)."""
    s1 = _logistic(-big_m * (alpha - alpha0))
    s2 = _logistic(big_m * (alpha + alpha0))
    ds1 = -big_m * s1 * (1.0 - s1)
    ds2 = big_m * s2 * (1.0 - s2)
    return -(ds1 * s2 + s1 * ds2)


def _flat_plate(alpha: float) -> float:
    sa = math.sin(alpha)
    return 2.0 * math.copysign(1.0, alpha) * sa * sa * math.cos(alpha)


def _flat_plate_slope(alpha: float) -> float:
    sa, ca = math.sin(alpha), math.cos(alpha)
    return 2.0 * math.copysign(1.0, alpha) * (2.0 * sa * ca * ca - sa * sa * sa)


def lift_coefficient(p: AircraftParameters, alpha: float) -> float:
    """C_L(alpha), Beard eq. 4.9: linear lift blended into a flat plate past the stall."""
    sigma = stall_blend(alpha, p.M, p.alpha0)
    return (1.0 - sigma) * (p.C_L0 + p.C_La * alpha) + sigma * _flat_plate(alpha)


def lift_slope(p: AircraftParameters, alpha: float) -> float:
    """d C_L / d alpha, including the (tiny, below the stall) blending terms."""
    sigma = stall_blend(alpha, p.M, p.alpha0)
    dsigma = stall_blend_slope(alpha, p.M, p.alpha0)
    linear = p.C_L0 + p.C_La * alpha
    plate = _flat_plate(alpha)
    return (1.0 - sigma) * p.C_La + sigma * _flat_plate_slope(alpha) + dsigma * (plate - linear)


def drag_coefficient(p: AircraftParameters, alpha: float) -> float:
    """C_D(alpha): Beard eq. 4.11 drag polar, or the linear C_D0 + C_Da alpha of the tables."""
    if p.drag_model == "linear":
        return p.C_D0 + p.C_Da * alpha
    cl = p.C_L0 + p.C_La * alpha
    return p.C_Dp + cl * cl / (math.pi * p.e * p.aspect_ratio)


def drag_slope(p: AircraftParameters, alpha: float) -> float:
    """d C_D / d alpha."""
    if p.drag_model == "linear":
        return p.C_Da
    return 2.0 * (p.C_L0 + p.C_La * alpha) * p.C_La / (math.pi * p.e * p.aspect_ratio)


def thrust(p: AircraftParameters, airspeed: float, throttle: float) -> float:
    """Thrust along body x, Beard 1st ed. eq. 4.18: 0.5 rho S_prop C_prop [(k dT)^2 - Va^2].

    Negative when the airspeed exceeds k_motor * throttle (the model's windmilling drag).
    """
    kd = p.k_motor * throttle
    return 0.5 * p.rho * p.S_prop * p.C_prop * (kd * kd - airspeed * airspeed)


def thrust_throttle_slope(p: AircraftParameters, throttle: float) -> float:
    """dT / d throttle."""
    return p.rho * p.S_prop * p.C_prop * p.k_motor * p.k_motor * throttle


def thrust_airspeed_slope(p: AircraftParameters, airspeed: float) -> float:
    """dT / d Va."""
    return -p.rho * p.S_prop * p.C_prop * airspeed


def air_data(u: float, v: float, w: float) -> tuple[float, float, float]:
    """(Va, alpha, beta) from the body-axis air-relative velocity (Beard eq. 2.8)."""
    va = math.sqrt(u * u + v * v + w * w)
    alpha = math.atan2(w, u)
    beta = math.asin(max(-1.0, min(1.0, v / va))) if va > 0.0 else 0.0
    return va, alpha, beta


def forces_moments(
    p: AircraftParameters,
    u_r: float,
    v_r: float,
    w_r: float,
    phi: float,
    theta: float,
    pr: float,
    qr: float,
    rr: float,
    elevator: float,
    throttle: float,
    aileron: float,
    rudder: float,
) -> ForcesMoments:
    """Gravity + aerodynamics + propeller in body axes (Beard eqs. 4.18-4.20, 1st ed.).

    u_r, v_r, w_r: air-relative body velocity (m/s); pr, qr, rr: body rates (rad/s).
    """
    va, alpha, beta = air_data(u_r, v_r, w_r)
    qbar_s = 0.5 * p.rho * va * va * p.S
    # Non-dimensional rates; at zero airspeed the aero terms vanish with qbar anyway.
    inv2va = 0.5 / va if va > 1e-6 else 0.0
    qn = p.c * qr * inv2va
    pn = p.b * pr * inv2va
    rn = p.b * rr * inv2va

    ca, sa = math.cos(alpha), math.sin(alpha)
    cl = lift_coefficient(p, alpha) + p.C_Lq * qn + p.C_Lde * elevator
    cd = drag_coefficient(p, alpha) + p.C_Dq * qn + p.C_Dde * elevator
    # Lift and drag act in the wind frame; rotate by alpha into body x / z (Beard eq. 4.19).
    cx = -cd * ca + cl * sa
    cz = -cd * sa - cl * ca
    cy = p.C_Y0 + p.C_Yb * beta + p.C_Yp * pn + p.C_Yr * rn + p.C_Yda * aileron + p.C_Ydr * rudder
    cl_roll = (
        p.C_l0 + p.C_lb * beta + p.C_lp * pn + p.C_lr * rn + p.C_lda * aileron + p.C_ldr * rudder
    )
    cm = p.C_m0 + p.C_ma * alpha + p.C_mq * qn + p.C_mde * elevator
    cn = p.C_n0 + p.C_nb * beta + p.C_np * pn + p.C_nr * rn + p.C_nda * aileron + p.C_ndr * rudder

    mg = p.mass * p.g
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(phi), math.cos(phi)
    omega = p.k_Omega * throttle
    return ForcesMoments(
        fx=-mg * st + qbar_s * cx + thrust(p, va, throttle),
        fy=mg * ct * sp + qbar_s * cy,
        fz=mg * ct * cp + qbar_s * cz,
        l=qbar_s * p.b * cl_roll - p.k_Tp * omega * omega,
        m=qbar_s * p.c * cm,
        n=qbar_s * p.b * cn,
    )

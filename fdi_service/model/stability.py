"""Dimensional stability derivatives at trim, in body-fixed stability axes (closed form).

Stability axes: x along the trim velocity, rotated by the trim alpha0 about body y; at trim
u0 = Va, w0 = 0, theta0 = 0 (level flight). Force derivatives X*, Y*, Z* are per unit mass
(m/s^2 per m/s, rad/s, rad or throttle); M* is divided by Jy; L*, N* are the primed moments of
the stability-axis inertia (L = Gamma3 l + Gamma4 n, N = Gamma4 l + Gamma8 n), i.e. Jxz is
folded in. These are the symbols of the paper's eqs. A-1 and A-2 (its ref. [20]).

The body-axis coefficient tables are moved to stability axes exactly: stability-axis moments
are rotated body moments, and body rates are rotated stability rates, so the tests can compare
these numbers with a numeric Jacobian of the body-axis 6-DOF model.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from fdi_service.model import aerodynamics as aero
from fdi_service.model.linear_model import Trim
from fdi_service.model.parameters import (
    AircraftParameters,
    inertia_gammas,
    stability_axes_inertia,
)


@dataclass(frozen=True)
class StabilityDerivatives:
    """The reference list of ZAGI.md; names as in Nelson / the paper's template."""

    u0: float
    theta0: float
    g: float
    Xu: float
    Xw: float
    Xq: float
    Xde: float
    XdT: float
    Zu: float
    Zw: float
    Zq: float
    Zde: float
    ZdT: float
    Mu: float
    Mw: float
    Mq: float
    Mwdot: float
    Mde: float
    MdT: float
    Yb: float
    Yp: float
    Yr: float
    Yda: float
    Ydr: float
    Lb: float
    Lp: float
    Lr: float
    Lda: float
    Ldr: float
    Nb: float
    Np: float
    Nr: float
    Nda: float
    Ndr: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def stability_derivatives(p: AircraftParameters, trim: Trim) -> StabilityDerivatives:
    """Closed-form derivatives of the Beard ch. 4 model at a level-flight trim."""
    u0, a0, de0, dt0 = trim.airspeed, trim.alpha, trim.elevator, trim.throttle
    ca, sa = math.cos(a0), math.sin(a0)
    m = p.mass
    qbar_s = 0.5 * p.rho * u0 * u0 * p.S
    rho_s = p.rho * u0 * p.S  # d(qbar S)/du
    cl = aero.lift_coefficient(p, a0) + p.C_Lde * de0
    cd = aero.drag_coefficient(p, a0) + p.C_Dde * de0
    cm = p.C_m0 + p.C_ma * a0 + p.C_mde * de0
    cl_a, cd_a = aero.lift_slope(p, a0), aero.drag_slope(p, a0)
    t_va = aero.thrust_airspeed_slope(p, u0)
    t_dt = aero.thrust_throttle_slope(p, dt0)
    lift, drag = qbar_s * cl, qbar_s * cd
    # Stability axes: X = -D cos(as) + L sin(as) + T cos(a0), Z = -D sin(as) - L cos(as)
    # - T sin(a0) with as = atan2(w, u); d(as)/dw = 1/u0 and d(Va)/dw = 0 at w0 = 0.
    half_c, half_b = p.c / (2.0 * u0), p.b / (2.0 * u0)

    lat = _lateral(p, a0, qbar_s, half_b)
    return StabilityDerivatives(
        u0=u0,
        theta0=trim.theta,
        g=p.g,
        Xu=(-rho_s * cd + t_va * ca) / m,
        Xw=(lift - qbar_s * cd_a) / (m * u0),
        Xq=-qbar_s * p.C_Dq * half_c / m,
        Xde=-qbar_s * p.C_Dde / m,
        XdT=t_dt * ca / m,
        Zu=(-rho_s * cl - t_va * sa) / m,
        Zw=(-qbar_s * cl_a - drag) / (m * u0),
        Zq=-qbar_s * p.C_Lq * half_c / m,
        Zde=-qbar_s * p.C_Lde / m,
        ZdT=-t_dt * sa / m,
        Mu=rho_s * p.c * cm / p.Jy,  # zero at trim: C_m has no airspeed term and C_m = 0
        Mw=qbar_s * p.c * p.C_ma / (p.Jy * u0),
        Mq=qbar_s * p.c * p.C_mq * half_c / p.Jy,
        Mwdot=0.0,  # no alpha-dot term in the Beard model
        Mde=qbar_s * p.c * p.C_mde / p.Jy,
        MdT=0.0,  # thrust line through the centre of gravity
        **lat,
    )


def _lateral(p: AircraftParameters, a0: float, qbar_s: float, half_b: float) -> dict:
    ca, sa = math.cos(a0), math.sin(a0)
    m = p.mass
    # Body-axis dimensional derivatives w.r.t. (beta, p_b, r_b, da, dr).
    fy = qbar_s * p.b
    y_body = [p.C_Yb, p.C_Yp * half_b, p.C_Yr * half_b, p.C_Yda, p.C_Ydr]
    l_body = [fy * k for k in (p.C_lb, p.C_lp * half_b, p.C_lr * half_b, p.C_lda, p.C_ldr)]
    n_body = [fy * k for k in (p.C_nb, p.C_np * half_b, p.C_nr * half_b, p.C_nda, p.C_ndr)]
    y_body = [qbar_s * k / m for k in y_body]

    # Body rates from stability rates: p_b = ca p_s - sa r_s, r_b = sa p_s + ca r_s.
    def to_stab_rates(d: list[float]) -> list[float]:
        return [d[0], ca * d[1] + sa * d[2], -sa * d[1] + ca * d[2], d[3], d[4]]

    y_s = to_stab_rates(y_body)
    l_r, n_r = to_stab_rates(l_body), to_stab_rates(n_body)
    # Stability-axis moments: l_s = ca l + sa n, n_s = -sa l + ca n.
    l_s = [ca * li + sa * ni for li, ni in zip(l_r, n_r, strict=True)]
    n_s = [-sa * li + ca * ni for li, ni in zip(l_r, n_r, strict=True)]
    jx, jz, jxz = stability_axes_inertia(p, a0)
    _, _, _, g3, g4, _, _, _, g8 = inertia_gammas(jx, p.Jy, jz, jxz)
    big_l = [g3 * li + g4 * ni for li, ni in zip(l_s, n_s, strict=True)]
    big_n = [g4 * li + g8 * ni for li, ni in zip(l_s, n_s, strict=True)]
    out = {}
    for prefix, values in (("Y", y_s), ("L", big_l), ("N", big_n)):
        for suffix, value in zip(("b", "p", "r", "da", "dr"), values, strict=True):
            out[prefix + suffix] = value
    return out

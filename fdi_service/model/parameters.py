"""Physical and aerodynamic parameters of a fixed-wing airframe (Beard & McLain 2012, ch. 4).

One flat frozen dataclass: the 6-DOF model reads these attributes at 50-100 Hz, so the hot path
must not walk nested tables. Coefficients are per radian; rates enter non-dimensionalised as
b p / (2 Va) and c q / (2 Va) (Beard eqs. 4.18-4.20).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property


@dataclass(frozen=True)
class AircraftParameters:
    """Everything :mod:`fdi_service.model.aerodynamics` and the equations of motion need (SI)."""

    # mass properties (kg, kg m^2); Jxz = integral of x z dm (Beard eq. 3.10 sign)
    mass: float
    Jx: float
    Jy: float
    Jz: float
    Jxz: float
    # geometry (m^2, m, m)
    S: float
    b: float
    c: float
    # environment
    rho: float
    g: float
    # propeller (Beard 1st ed. eq. 4.18) and motor torque
    S_prop: float
    C_prop: float
    k_motor: float
    k_Tp: float
    k_Omega: float
    # drag polar and stall blending (Beard eqs. 4.9-4.11)
    e: float
    M: float
    alpha0: float
    epsilon: float
    C_Dp: float
    drag_model: str  # "polar": C_Dp + C_L(alpha)^2/(pi e AR); "linear": C_D0 + C_Da alpha
    # longitudinal coefficients
    C_L0: float
    C_La: float
    C_Lq: float
    C_Lde: float
    C_D0: float
    C_Da: float
    C_Dq: float
    C_Dde: float
    C_m0: float
    C_ma: float
    C_mq: float
    C_mde: float
    # lateral coefficients
    C_Y0: float
    C_Yb: float
    C_Yp: float
    C_Yr: float
    C_Yda: float
    C_Ydr: float
    C_l0: float
    C_lb: float
    C_lp: float
    C_lr: float
    C_lda: float
    C_ldr: float
    C_n0: float
    C_nb: float
    C_np: float
    C_nr: float
    C_nda: float
    C_ndr: float

    @cached_property
    def aspect_ratio(self) -> float:
        return self.b * self.b / self.S

    @cached_property
    def gammas(self) -> tuple[float, ...]:
        """Inertia constants Gamma, Gamma_1..Gamma_8 of Beard eq. 3.13."""
        return inertia_gammas(self.Jx, self.Jy, self.Jz, self.Jxz)


def inertia_gammas(jx: float, jy: float, jz: float, jxz: float) -> tuple[float, ...]:
    """(Gamma, Gamma_1, ..., Gamma_8) of Beard eq. 3.13 for any body-fixed axes."""
    gam = jx * jz - jxz * jxz
    return (
        gam,
        jxz * (jx - jy + jz) / gam,
        (jz * (jz - jy) + jxz * jxz) / gam,
        jz / gam,
        jxz / gam,
        (jz - jx) / jy,
        jxz / jy,
        ((jx - jy) * jx + jxz * jxz) / gam,
        jx / gam,
    )


def stability_axes_inertia(p: AircraftParameters, alpha0: float) -> tuple[float, float, float]:
    """(Jx, Jz, Jxz) in body axes rotated by alpha0 about y (x along the trim velocity).

    The stability x axis lies alpha0 below the body x axis (nose up). With the inertia tensor
    [[Jx, 0, -Jxz], [0, Jy, 0], [-Jxz, 0, Jz]] and v_s = R v_b, J_s = R J R^T.
    """
    ca, sa = math.cos(alpha0), math.sin(alpha0)
    jx = p.Jx * ca * ca + p.Jz * sa * sa - 2.0 * p.Jxz * ca * sa
    jz = p.Jx * sa * sa + p.Jz * ca * ca + 2.0 * p.Jxz * ca * sa
    jxz = p.Jxz * (ca * ca - sa * sa) + (p.Jx - p.Jz) * ca * sa
    return jx, jz, jxz

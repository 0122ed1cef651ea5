"""The paper's linear template (eqs. A-1, A-2, A-3), zero-order-hold discretisation and modes.

x = [u, w, q, theta, h, beta, p, r, phi], u = [elevator, throttle, aileron, rudder].
Corrections to the printed template (shared/airframes/ZAGI.md, note 3):

- lateral row 1, r column: -(u0 - Yr)/u0 (the printed "+" makes the dutch roll unstable);
- dw/dq slot: u0 by default as printed; ``dw_dq="u0+Zq"`` gives the exact Jacobian entry;
- Zq and Xq are otherwise dropped (the template has no place for them), Mu = Mwdot = 0 here;
- the B_lat aileron entry of the beta row is Yda/u0 (the paper prints 0; C_Yda = 0 for the ZAGI);
- -g cos(theta0) and g cos(theta0)/u0 as in Nelson's form (theta0 = 0 in level flight).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.linalg import expm

from fdi_service.model.stability import StabilityDerivatives

DwDq = Literal["u0", "u0+Zq"]


def continuous_matrices(
    d: StabilityDerivatives, dw_dq: DwDq = "u0"
) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (A 9x9, B 9x4) of eq. A-3 from the derivatives (eqs. A-1 and A-2)."""
    u0, g, ct = d.u0, d.g, math.cos(d.theta0)
    zq = u0 + d.Zq if dw_dq == "u0+Zq" else u0
    a_lon = np.array(
        [
            [d.Xu, d.Xw, 0.0, -g * ct, 0.0],
            [d.Zu, d.Zw, zq, 0.0, 0.0],
            [d.Mu + d.Mwdot * d.Zu, d.Mw + d.Mwdot * d.Zw, d.Mq + d.Mwdot * u0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0, u0, 0.0],
        ]
    )
    b_lon = np.array(
        [
            [d.Xde, d.XdT],
            [d.Zde, d.ZdT],
            [d.Mde + d.Mwdot * d.Zde, d.MdT + d.Mwdot * d.ZdT],
            [0.0, 0.0],
            [0.0, 0.0],
        ]
    )
    a_lat = np.array(
        [
            [d.Yb / u0, d.Yp / u0, -(u0 - d.Yr) / u0, g * ct / u0],
            [d.Lb, d.Lp, d.Lr, 0.0],
            [d.Nb, d.Np, d.Nr, 0.0],
            [0.0, 1.0, 0.0, 0.0],
        ]
    )
    b_lat = np.array(
        [
            [d.Yda / u0, d.Ydr / u0],
            [d.Lda, d.Ldr],
            [d.Nda, d.Ndr],
            [0.0, 0.0],
        ]
    )
    a = np.zeros((9, 9))
    b = np.zeros((9, 4))
    a[:5, :5], a[5:, 5:] = a_lon, a_lat
    b[:5, :2], b[5:, 2:] = b_lon, b_lat
    return a, b


def discretise(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order hold: Ad = e^{A dt}, Bd = int_0^dt e^{A s} ds B (one matrix exponential)."""
    n, p = b.shape
    block = np.zeros((n + p, n + p))
    block[:n, :n], block[:n, n:] = a, b
    phi = expm(block * dt)
    return phi[:n, :n], phi[:n, n:]


@dataclass(frozen=True)
class Mode:
    """One eigenvalue (or conjugate pair) of a continuous A."""

    eigenvalue: complex
    natural_frequency: float  # |lambda|, rad/s
    damping: float  # -Re(lambda)/|lambda| (1 for a stable real root, nan for lambda = 0)
    time_constant: float  # -1/Re(lambda), s (inf for lambda = 0)


def modes(a: np.ndarray, tol: float = 1e-9) -> list[Mode]:
    """Eigenvalues of ``a`` with wn, zeta and tau; conjugate pairs listed once (Im >= 0)."""
    out = []
    for lam in np.linalg.eigvals(a):
        if lam.imag < -tol:
            continue
        lam = complex(lam.real, lam.imag if abs(lam.imag) > tol else 0.0)
        wn = abs(lam)
        zeta = -lam.real / wn if wn > tol else math.nan
        tau = -1.0 / lam.real if abs(lam.real) > tol else math.inf
        out.append(Mode(lam, wn, zeta, tau))
    return sorted(out, key=lambda mode: (mode.natural_frequency, mode.eigenvalue.imag))


def named_modes(a: np.ndarray) -> dict[str, Mode]:
    """Modes of the paper's block-diagonal 9-state A by name (conventional aircraft).

    Longitudinal block (first 5 states): the faster oscillation is the short period, the slower
    the phugoid, the zero root the altitude integrator. Lateral block: the oscillation is the
    dutch roll, the fastest real root the roll subsidence, the slowest the spiral. Raises
    ValueError if a block does not have that shape (e.g. an overdamped short period).
    """
    lon, lat = modes(a[:5, :5]), modes(a[5:, 5:])
    lon_osc = [m for m in lon if m.eigenvalue.imag > 0]
    lat_osc = [m for m in lat if m.eigenvalue.imag > 0]
    lat_real = sorted((m for m in lat if m.eigenvalue.imag == 0), key=lambda m: m.eigenvalue.real)
    zero = [m for m in lon if m.natural_frequency < 1e-9]
    if len(lon_osc) != 2 or len(zero) != 1 or len(lat_osc) != 1 or len(lat_real) != 2:
        raise ValueError("A does not have the conventional 2 + 1 / 1 + 2 mode structure")
    return {
        "short period": lon_osc[1],
        "phugoid": lon_osc[0],
        "altitude": zero[0],
        "roll": lat_real[0],
        "dutch roll": lat_osc[0],
        "spiral": lat_real[1],
    }


def modes_table(a: np.ndarray) -> str:
    """A plain-text table of :func:`named_modes` (for the README and reports)."""
    lines = [f"{'mode':<13}{'eigenvalue':>22}{'wn rad/s':>10}{'zeta':>8}{'tau s':>8}"]
    for name, m in named_modes(a).items():
        lam = m.eigenvalue
        eig = f"{lam.real:.4f} +- {lam.imag:.4f}j" if lam.imag else f"{lam.real:.4f}"
        osc = lam.imag != 0
        wn = f"{m.natural_frequency:.3f}" if osc else ""
        zeta = f"{m.damping:.3f}" if osc else ""
        tau = f"{m.time_constant:.2f}" if not osc and math.isfinite(m.time_constant) else ""
        lines.append(f"{name:<13}{eig:>22}{wn:>10}{zeta:>8}{tau:>8}")
    return "\n".join(lines)

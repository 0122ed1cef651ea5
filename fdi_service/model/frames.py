"""Exact map between the 12-state body-axis 6-DOF state and the paper's 9-state stability frame.

The stability frame is body-fixed, rotated by the trim alpha0 about body y (x along the trim
velocity). x9 = [du, w, q, theta, h, beta, p, r, phi] holds perturbations: stability-axis
velocity (u minus the trim airspeed), Euler angles of the stability frame, stability-axis rates,
h = altitude minus the trim altitude, beta = asin(v / Va). Used to compare a numeric Jacobian
of :func:`fdi_service.model.dynamics.state_derivative` with the linear template, and by a
simulator that wants the true x9 of its nonlinear plant. No wind (air = ground velocity).

(:mod:`observables` approximates the same map to first order for sensor fields: it takes
phi_s = phi_b, whereas exactly phi_s = phi_b cos(alpha0) + O(2), because the roll axis of the
Euler angles is the body x axis.)
"""

from __future__ import annotations

import math

import numpy as np

from fdi_service.model.linear_model import Trim


def euler_rotation(phi: float, theta: float, psi: float) -> tuple[float, ...]:
    """Body -> NED rotation of Z-Y-X Euler angles (Beard eq. 3.14), row-major, 9 floats.

    The one place the rotation is written: the 6-DOF dynamics, these frames and the simulator
    use it. Floats, not an array, so the dynamics' scalar loop pays no array overhead.
    """
    sp, cp = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    ss, cs = math.sin(psi), math.cos(psi)
    return (
        ct * cs,
        sp * st * cs - cp * ss,
        cp * st * cs + sp * ss,
        ct * ss,
        sp * st * ss + cp * cs,
        cp * st * ss - sp * cs,
        -st,
        sp * ct,
        cp * ct,
    )


def body_to_ned(phi: float, theta: float, psi: float) -> np.ndarray:
    """The matrix of :func:`euler_rotation`: v_ned = R v_body."""
    return np.array(euler_rotation(phi, theta, psi)).reshape(3, 3)


def _euler_matrix(phi: float, theta: float, psi: float) -> np.ndarray:
    """NED -> frame rotation of Z-Y-X Euler angles (transpose of Beard eq. 3.14)."""
    return body_to_ned(phi, theta, psi).T


def _euler_angles(rot: np.ndarray) -> tuple[float, float, float]:
    theta = -math.asin(max(-1.0, min(1.0, rot[0, 2])))
    return math.atan2(rot[1, 2], rot[2, 2]), theta, math.atan2(rot[0, 1], rot[0, 0])


def body_to_stability(alpha0: float) -> np.ndarray:
    """R with v_stability = R v_body."""
    c, s = math.cos(alpha0), math.sin(alpha0)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def stability_state(state12: np.ndarray, trim: Trim) -> np.ndarray:
    """12-state [pn, pe, pd, u, v, w, phi, theta, psi, p, q, r] -> 9-state perturbation x."""
    x = np.asarray(state12, dtype=float)
    rot = body_to_stability(trim.alpha)
    u_s, v_s, w_s = rot @ x[3:6]
    p_s, q_s, r_s = rot @ x[9:12]
    phi, theta, _ = _euler_angles(rot @ _euler_matrix(*x[6:9]))
    va = math.sqrt(u_s * u_s + v_s * v_s + w_s * w_s)
    beta = math.asin(v_s / va) if va > 0.0 else 0.0
    h = -x[2] - trim.altitude
    return np.array([u_s - trim.airspeed, w_s, q_s, theta - trim.theta, h, beta, p_s, r_s, phi])


def body_state(x9: np.ndarray, trim: Trim, psi: float = 0.0) -> np.ndarray:
    """Inverse of :func:`stability_state` (stability-frame heading ``psi``, position 0, 0)."""
    du, w_s, q_s, theta, h, beta, p_s, r_s, phi = (float(v) for v in x9)
    u_s = trim.airspeed + du
    v_s = math.tan(beta) * math.hypot(u_s, w_s)
    rot_t = body_to_stability(trim.alpha).T
    out = np.zeros(12)
    out[2] = -(h + trim.altitude)
    out[3:6] = rot_t @ (u_s, v_s, w_s)
    out[9:12] = rot_t @ (p_s, q_s, r_s)
    out[6:9] = _euler_angles(rot_t @ _euler_matrix(phi, theta + trim.theta, psi))
    return out

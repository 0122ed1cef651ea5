"""The one place where the model's perturbation state meets physical, sensor-frame quantities.

The linear model lives in a body-fixed *stability* frame (x axis along the trim velocity,
rotated by the trim angle of attack alpha0 from the body x axis). Sensors and MAVLink speak the
body frame: airspeed, angle of attack, sideslip, Euler angles, body rates, altitude.
The simulator uses :func:`observables_from_state` to turn its state into what it transmits; the
service uses :func:`measurement_from_observables` to turn received fields back into the
measurement vector z. Keeping both directions here makes them exact inverses by construction.

Attitude uses the small-angle relation theta_s = theta_body - alpha0, phi_s = phi_body, which is
the linearisation's own approximation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fdi_service.model.linear_model import Trim

ArrayLike = float | np.ndarray


@dataclass(frozen=True)
class Observables:
    """Physical quantities as sensors report them (SI, radians, body frame)."""

    airspeed: ArrayLike  # true airspeed Va, m/s
    alpha: ArrayLike  # angle of attack, rad
    beta: ArrayLike  # sideslip angle, rad
    roll: ArrayLike  # Euler roll phi, rad
    pitch: ArrayLike  # Euler pitch theta, rad
    p: ArrayLike  # body roll rate, rad/s
    q: ArrayLike  # body pitch rate, rad/s
    r: ArrayLike  # body yaw rate, rad/s
    altitude: ArrayLike  # altitude, m (same datum as altitude_ref)


def measurement_from_observables(
    obs: Observables, trim: Trim, altitude_ref: float | None = None
) -> np.ndarray:
    """Map physical observables to z = [u, w, q, theta, h, beta, p, r, phi] (perturbations).

    Works element-wise on arrays: the result has the 9 channels on the last axis.
    """
    alpha0 = trim.alpha
    ref = trim.altitude if altitude_ref is None else altitude_ref
    if all(isinstance(value, float | int) for value in vars(obs).values()):  # numpy float64 too
        return scalar_measurement(obs, trim, float(ref))
    va, alpha, beta = np.asarray(obs.airspeed), np.asarray(obs.alpha), np.asarray(obs.beta)
    u_s = va * np.cos(beta) * np.cos(alpha - alpha0)
    w_s = va * np.cos(beta) * np.sin(alpha - alpha0)
    p_b, r_b = np.asarray(obs.p), np.asarray(obs.r)
    p_s = p_b * np.cos(alpha0) + r_b * np.sin(alpha0)
    r_s = -p_b * np.sin(alpha0) + r_b * np.cos(alpha0)
    channels = [
        u_s - trim.airspeed,
        w_s,
        np.asarray(obs.q),
        np.asarray(obs.pitch) - (trim.theta + alpha0),
        np.asarray(obs.altitude) - ref,
        beta,
        p_s,
        r_s,
        np.asarray(obs.roll),
    ]
    return np.stack(np.broadcast_arrays(*channels), axis=-1).astype(float)


def scalar_measurement(obs: Observables, trim: Trim, ref: float) -> np.ndarray:
    """:func:`measurement_from_observables` for one sample of plain numbers and an altitude
    reference (the ingest's case, every step: called directly, without the type check)."""
    alpha0 = trim.alpha
    va, alpha, beta = float(obs.airspeed), float(obs.alpha), float(obs.beta)
    planar = va * math.cos(beta)
    cos0, sin0 = math.cos(alpha0), math.sin(alpha0)
    p_b, r_b = float(obs.p), float(obs.r)
    return np.array(
        [
            planar * math.cos(alpha - alpha0) - trim.airspeed,
            planar * math.sin(alpha - alpha0),
            float(obs.q),
            float(obs.pitch) - (trim.theta + alpha0),
            float(obs.altitude) - ref,
            beta,
            p_b * cos0 + r_b * sin0,
            -p_b * sin0 + r_b * cos0,
            float(obs.roll),
        ]
    )


def observables_from_state(
    x: np.ndarray, trim: Trim, altitude_ref: float | None = None
) -> Observables:
    """Inverse of :func:`measurement_from_observables` for a state (or measurement) vector."""
    x = np.asarray(x, dtype=float)
    alpha0 = trim.alpha
    ref = trim.altitude if altitude_ref is None else altitude_ref
    du, w_s, q, theta, h, beta, p_s, r_s, phi = np.moveaxis(x, -1, 0)
    u_s = trim.airspeed + du
    planar = np.hypot(u_s, w_s)  # = Va cos(beta)
    airspeed = planar / np.cos(beta)
    alpha = alpha0 + np.arctan2(w_s, u_s)
    p_b = p_s * np.cos(alpha0) - r_s * np.sin(alpha0)
    r_b = p_s * np.sin(alpha0) + r_s * np.cos(alpha0)
    return Observables(
        airspeed=airspeed,
        alpha=alpha,
        beta=beta,
        roll=phi,
        pitch=theta + trim.theta + alpha0,
        p=p_b,
        q=q,
        r=r_b,
        altitude=h + ref,
    )


def inputs_from_controls(controls: np.ndarray, trim: Trim) -> np.ndarray:
    """Absolute controls [elevator rad, throttle 0..1, aileron rad, rudder rad] -> perturbations."""
    return np.asarray(controls, dtype=float) - trim.inputs()


def controls_from_inputs(inputs: np.ndarray, trim: Trim) -> np.ndarray:
    """Perturbation inputs -> absolute controls (inverse of :func:`inputs_from_controls`)."""
    return np.asarray(inputs, dtype=float) + trim.inputs()

"""Dryden turbulence (MIL-F-8785C, low altitude): seeded gust velocities in body axes.

The three gust components are white noise shaped by the Dryden transfer functions at the
trim airspeed V and scale lengths L (tau = L / V):

  u: sigma_u sqrt(2 L_u / (pi V)) / (1 + tau_u s)
  v, w: sigma sqrt(L / (pi V)) (1 + sqrt(3) tau s) / (1 + tau s)^2

discretised with a zero-order hold at the model step (scipy.signal.cont2discrete) and scaled
so that each component's stationary standard deviation is exactly its sigma (the discrete
Lyapunov equation), so the intensity given is the intensity flown. The scale lengths and the
ratio sigma_u / sigma_w are the low-altitude ones at ``height`` m above ground; the intensity is
given as sigma_w (MIL-F-8785C "light" at 100 m is about 0.8 m/s, a calm day half of it).
Linear time-invariant at the trim airspeed: the filter's bandwidth does not follow the flown
airspeed, a simplification that keeps the gusts a pure function of the seed.
"""

from __future__ import annotations

import math

import numpy as np

FT = 0.3048


def scales(height: float, sigma_w: float) -> tuple[tuple[float, float, float], np.ndarray]:
    """(L_u, L_v, L_w) in m and (sigma_u, sigma_v, sigma_w) for a height above ground in m."""
    h_ft = max(height, 10 * FT) / FT
    k = 0.177 + 0.000823 * h_ft
    length_u = h_ft / k**1.2 * FT
    length_w = min(h_ft, 1000.0) * FT  # 8785C low altitude: L_w = h
    sigma_u = sigma_w / k**0.4
    return (length_u, length_u, length_w), np.array([sigma_u, sigma_u, sigma_w])


def _discrete(tau: float, second_order: bool, dt: float, sigma: float) -> tuple:
    import scipy.linalg  # here: scipy.signal takes a second to import, and only a flight in
    import scipy.signal  # turbulence needs it

    if second_order:
        num, den = [math.sqrt(3.0) * tau, 1.0], [tau * tau, 2.0 * tau, 1.0]
    else:
        num, den = [1.0], [tau, 1.0]
    a, b, c, d = scipy.signal.tf2ss(num, den)
    ad, bd, cd, dd, _ = scipy.signal.cont2discrete((a, b, c, d), dt, method="zoh")
    p = scipy.linalg.solve_discrete_lyapunov(ad, bd @ bd.T)
    variance = float((cd @ p @ cd.T + dd @ dd.T).item())
    gain = sigma / math.sqrt(variance)
    return ad, bd * gain, cd, dd * gain


class DrydenGusts:
    """Gust velocity (m/s, body axes u, v, w) one model step at a time; deterministic per seed."""

    def __init__(
        self, airspeed: float, dt: float, sigma_w: float, seed: int, height: float = 100.0
    ):
        if not (math.isfinite(sigma_w) and sigma_w >= 0):
            raise ValueError(f"turbulence intensity {sigma_w!r} m/s: must be a number >= 0")
        lengths, sigmas = scales(height, sigma_w)
        self.sigmas = sigmas
        self._filters = [
            _discrete(length / airspeed, axis > 0, dt, float(sigma))
            for axis, (length, sigma) in enumerate(zip(lengths, sigmas, strict=True))
        ]
        self._states = [np.zeros((f[0].shape[0], 1)) for f in self._filters]
        self._rng = np.random.default_rng([seed, 11])
        self.gust = np.zeros(3)

    def step(self) -> np.ndarray:
        """Advance one step; the gust to hold over it (all three streams drawn every step)."""
        noise = self._rng.standard_normal(3)
        out = np.zeros(3)
        for i, ((ad, bd, cd, dd), n) in enumerate(zip(self._filters, noise, strict=True)):
            x = self._states[i]
            out[i] = float((cd @ x + dd * n).item())
            self._states[i] = ad @ x + bd * n
        self.gust = out
        return out

"""Nonlinear 6-DOF ZAGI plant: Beard & McLain ch. 3-4 equations, integrated with RK4.

``fdi_service.model.dynamics.state_derivative`` gives d(state12)/dt; this module holds the state,
integrates it with classical fourth-order Runge-Kutta over ``substeps`` sub-steps of each model
step dt (default 10, i.e. 100 Hz for dt = 0.1 s) with the controls held (zero-order hold, the
same convention as the linear model), and maps the state to the paper's 9-state perturbation
through :mod:`fdi_service.model.observables` so that both plants report the same channels.

Turbulence (optional, :class:`sim_bridge.plant.turbulence.DrydenGusts`): a gust velocity in body
axes drawn once per model step and held over it as a wind (NED) on the air mass; the
aerodynamics and the air data (airspeed, alpha, beta) see the velocity relative to the air.

Process noise: the same G w(j) as the linear model, added once per model step to the matching
6-DOF states (stability-frame u, w and p, r rotated to body axes; beta as v = Va beta; h as -pd).
"""

from __future__ import annotations

import math

import numpy as np

from fdi_service.model.dynamics import state_derivative
from fdi_service.model.frames import body_to_ned  # the one Euler rotation (Beard eq. 3.14)
from fdi_service.model.linear_model import LinearModel, Trim
from fdi_service.model.observables import Observables, measurement_from_observables
from fdi_service.model.parameters import AircraftParameters
from fdi_service.model.trim import level_flight_state
from sim_bridge.plant.linear import _chol
from sim_bridge.plant.turbulence import DrydenGusts


class NonlinearPlant:
    def __init__(
        self,
        params: AircraftParameters,
        trim: Trim,
        model: LinearModel,
        substeps: int = 10,
        seed: int = 0,
        process_noise: bool = True,
        gusts: DrydenGusts | None = None,
    ):
        self.params, self.trim, self.model = params, trim, model
        self.dt, self.substeps = model.dt, substeps
        self.s = level_flight_state(trim.airspeed, trim.alpha, trim.altitude)
        self._rng = np.random.default_rng([seed, 1])
        self._q_chol = _chol(model.Q)
        self._noise = process_noise
        self.gusts = gusts
        self.wind_ned = np.zeros(3)  # the gust held over the current step

    def _air_relative(self) -> tuple[float, float, float]:
        """Body velocity relative to the air mass (the ground-relative one without gusts)."""
        u, v, w = self.s[3:6]
        if self.gusts is None:
            return float(u), float(v), float(w)
        rel = np.array([u, v, w]) - body_to_ned(*self.s[6:9]).T @ self.wind_ned
        return float(rel[0]), float(rel[1]), float(rel[2])

    def observables(self) -> Observables:
        """True air data, attitude, body rates and altitude of the current state."""
        _, _, pd, _, _, _, phi, theta, _, p, q, r = self.s
        u, v, w = self._air_relative()
        va = math.sqrt(u * u + v * v + w * w)
        return Observables(
            airspeed=va,
            alpha=math.atan2(w, u),
            beta=math.asin(v / va) if va > 0 else 0.0,
            roll=phi,
            pitch=theta,
            p=p,
            q=q,
            r=r,
            altitude=-pd,
        )

    def state9(self) -> np.ndarray:
        """The paper's perturbation state of the current 6-DOF state."""
        return measurement_from_observables(self.observables(), self.trim)

    def derivative(self, controls: np.ndarray) -> np.ndarray:
        return state_derivative(self.params, self.s, controls, self._wind())

    def _wind(self) -> np.ndarray | None:
        return None if self.gusts is None else self.wind_ned

    def specific_force(self, controls: np.ndarray) -> tuple[float, float, float]:
        """What an accelerometer reads (body axes, m/s^2): acceleration minus gravity."""
        d = self.derivative(controls)
        _, _, _, u, v, w, phi, theta, _, p, q, r = self.s
        g = self.params.g
        accel = (d[3] + q * w - r * v, d[4] + r * u - p * w, d[5] + p * v - q * u)
        grav = (-g * math.sin(theta), g * math.cos(theta) * math.sin(phi),
                g * math.cos(theta) * math.cos(phi))  # fmt: skip
        return tuple(float(a - b) for a, b in zip(accel, grav, strict=True))

    def step(self, applied_controls: np.ndarray) -> None:
        controls = np.asarray(applied_controls, dtype=float)
        h = self.dt / self.substeps
        s = self.s
        if self.gusts is not None:  # the air mass moves with the gust of this step
            self.wind_ned = body_to_ned(*s[6:9]) @ self.gusts.step()
        wind = self._wind()
        for _ in range(self.substeps):
            k1 = state_derivative(self.params, s, controls, wind)
            k2 = state_derivative(self.params, s + 0.5 * h * k1, controls, wind)
            k3 = state_derivative(self.params, s + 0.5 * h * k2, controls, wind)
            k4 = state_derivative(self.params, s + h * k3, controls, wind)
            s = s + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        w = self._q_chol @ self._rng.standard_normal(self.model.Q.shape[0])
        if self._noise:
            s = s + self._state12_increment(self.model.G @ w)
        if not np.all(np.isfinite(s)):
            raise FloatingPointError("nonlinear plant diverged (non-finite state)")
        self.s = s

    def _state12_increment(self, dx: np.ndarray) -> np.ndarray:
        du, dw, dq, dtheta, dh, dbeta, dp, dr, dphi = dx
        a0 = self.trim.alpha
        ca, sa = math.cos(a0), math.sin(a0)
        out = np.zeros(12)
        out[2] = -dh
        out[3], out[5] = du * ca - dw * sa, du * sa + dw * ca
        out[4] = self.trim.airspeed * dbeta
        out[6], out[7] = dphi, dtheta
        out[9], out[11] = dp * ca - dr * sa, dp * sa + dr * ca
        out[10] = dq
        return out

    def truth(self) -> dict:
        names = ("pn", "pe", "pd", "u", "v", "w", "phi", "theta", "psi", "p", "q", "r")
        out = {"state12": dict(zip(names, (float(v) for v in self.s), strict=True))}
        if self.gusts is not None:
            out["wind_ned"] = [float(v) for v in self.wind_ned]
        return out

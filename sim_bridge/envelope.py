"""The envelope excitation: an autopilot flying a seeded schedule of airspeeds, turns and climbs.

For identification a flight must cover the envelope the aircraft is flown in, not one trim
point. :func:`envelope_schedule` draws legs of 15-30 s (seeded), each with a target airspeed in
``[v_min, v_max]``, a bank angle (a turn either way, or wings level) and an altitude change;
:func:`targets` is a pure function of time that ramps each target from one leg's value to the
next at a rate an autopilot would use (TECS-like airspeed and climb rates, a roll-rate limit).

:class:`TrackingAutopilot` flies those targets on the 6-DOF plant the way ArduPlane's loops do,
in absolute terms: feedforward of the level trim at the target airspeed (solved once per
airspeed on a grid, interpolated), proportional-integral pitch and airspeed loops, a coordinated
turn's yaw and pitch rates subtracted from the dampers, and a demanded pitch from the climb rate
the altitude error asks for. Its demands (nav_roll, nav_pitch, airspeed and altitude errors) go
out in NAV_CONTROLLER_OUTPUT. Stateful (two integrators), deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fdi_service.model.parameters import AircraftParameters
from fdi_service.model.trim import solve_trim
from sim_bridge.telemetry import NavDemand

G0 = 9.80665


@dataclass(frozen=True)
class EnvelopeSpec:
    """What the envelope flies; configuration as data (a scenario's [envelope] table)."""

    v_min: float = 12.5  # m/s: below ~12 m/s the ZAGI's trim elevator nears its 30 deg stop
    v_max: float = 16.0  # m/s: near full throttle at 16 m/s
    max_bank_deg: float = 25.0
    max_climb_m: float = 15.0  # per leg, up or down
    ceiling_m: float = 30.0  # altitude targets stay within trim altitude +- this
    leg_s: tuple[float, float] = (15.0, 30.0)
    turbulence_sigma_w: float = 0.4  # m/s, Dryden intensity (0: none)

    def __post_init__(self) -> None:
        if not 0 < self.v_min < self.v_max:
            raise ValueError(f"envelope airspeeds {self.v_min!r}..{self.v_max!r}: need 0 < lo < hi")
        if not 0 <= self.max_bank_deg <= 45:
            raise ValueError(f"envelope max_bank_deg {self.max_bank_deg!r}: must be 0..45")
        if not (0 < self.leg_s[0] <= self.leg_s[1]):
            raise ValueError(f"envelope leg_s {self.leg_s!r}: need 0 < shortest <= longest")
        if not self.turbulence_sigma_w >= 0:
            raise ValueError(f"envelope turbulence {self.turbulence_sigma_w!r}: must be >= 0")


@dataclass(frozen=True)
class Leg:
    start: float
    airspeed: float
    bank: float  # rad
    altitude: float  # m relative to trim altitude


@dataclass(frozen=True)
class Targets:
    airspeed: float  # m/s
    bank: float  # rad
    altitude: float  # m relative to trim altitude
    climb_rate: float  # m/s, the altitude target's own rate


AIRSPEED_RATE = 0.5  # m/s^2
BANK_RATE = math.radians(15.0)  # rad/s
CLIMB_RATE = 1.0  # m/s


def envelope_schedule(duration: float, seed: int, spec: EnvelopeSpec, v0: float) -> tuple[Leg, ...]:
    """Legs from t = 0 (the first at the trim airspeed, wings level) to past ``duration``."""
    rng = np.random.default_rng([seed, 13])
    legs = [Leg(0.0, v0, 0.0, 0.0)]
    t = float(rng.uniform(*spec.leg_s)) / 2
    while t < duration:
        previous = legs[-1]
        airspeed = float(rng.uniform(spec.v_min, spec.v_max))
        turn = rng.uniform() < 0.6
        bank = math.radians(float(rng.uniform(0.4, 1.0) * spec.max_bank_deg)) * rng.choice([-1, 1])
        climb = float(rng.uniform(-spec.max_climb_m, spec.max_climb_m))
        length = float(rng.uniform(*spec.leg_s))
        climb = climb if rng.uniform() < 0.5 else 0.0
        climb = min(abs(climb), CLIMB_RATE * 0.8 * length) * math.copysign(1.0, climb)
        altitude = float(np.clip(previous.altitude + climb, -spec.ceiling_m, spec.ceiling_m))
        legs.append(Leg(t, airspeed, float(bank) if turn else 0.0, altitude))
        t += length
    return tuple(legs)


def _ramp(a: float, b: float, tau: float, rate: float) -> tuple[float, float]:
    """(value, its rate) tau s into a ramp from a to b at ``rate``."""
    span = b - a
    if span == 0 or tau >= abs(span) / rate:
        return b, 0.0
    return a + math.copysign(rate * tau, span), math.copysign(rate, span)


def targets(legs: tuple[Leg, ...], t: float) -> Targets:
    """The targets at time t: each ramps from the previous leg's value to this leg's."""
    index = max(i for i, leg in enumerate(legs) if leg.start <= t) if t >= 0 else 0
    leg, before = legs[index], legs[max(index - 1, 0)]
    tau = t - leg.start
    airspeed, _ = _ramp(before.airspeed, leg.airspeed, tau, AIRSPEED_RATE)
    bank, _ = _ramp(before.bank, leg.bank, tau, BANK_RATE)
    altitude, climb = _ramp(before.altitude, leg.altitude, tau, CLIMB_RATE)
    return Targets(airspeed, bank, altitude, climb)


@dataclass(frozen=True)
class TrackingGains:
    k_theta: float = 0.6  # elevator rad per rad of pitch error (+ elevator pitches down)
    k_q: float = 0.08
    ki_theta: float = 0.15  # per s
    k_h: float = 0.25  # demanded climb rate per m of altitude error, 1/s
    max_climb: float = 2.0  # m/s
    k_u: float = 0.08  # throttle per m/s of airspeed error
    ki_u: float = 0.02
    k_gamma: float = 1.2  # throttle per rad of flight-path angle (climbing takes power)
    k_beta: float = 0.2
    k_p: float = 0.05
    k_r: float = -1.0
    k_phi: float = 0.5


class TrackingAutopilot:
    """Absolute controls [elevator, throttle, aileron, rudder] from the true observables."""

    def __init__(
        self,
        params: AircraftParameters,
        legs: tuple[Leg, ...],
        dt: float,
        spec: EnvelopeSpec,
        gains: TrackingGains = TrackingGains(),
    ):
        self.legs, self.dt, self.gains = legs, dt, gains
        grid = np.arange(spec.v_min - 1.0, spec.v_max + 1.01, 0.5)
        trims = [solve_trim(params, float(v)) for v in grid]
        self._grid = grid
        self._alpha = np.array([t.alpha for t in trims])
        self._elevator = np.array([t.elevator for t in trims])
        self._throttle = np.array([t.throttle for t in trims])
        self._i_theta = 0.0
        self._i_u = 0.0
        self.demand = NavDemand(0.0, 0.0, 0.0, 0.0)

    def _trim(self, airspeed: float) -> tuple[float, float, float]:
        return tuple(
            float(np.interp(airspeed, self._grid, table))
            for table in (self._alpha, self._elevator, self._throttle)
        )

    def command(self, obs, altitude: float, heading: float, t: float) -> np.ndarray:
        """``obs``: true Observables; ``altitude`` relative to the trim altitude."""
        g, target = self.gains, targets(self.legs, t)
        alpha_ff, elevator_ff, throttle_ff = self._trim(target.airspeed)
        va = max(float(obs.airspeed), 1.0)
        roll = float(obs.roll)
        climb = target.climb_rate + g.k_h * (target.altitude - altitude)
        climb = min(max(climb, -g.max_climb), g.max_climb)
        gamma = math.asin(min(max(climb / va, -0.5), 0.5))
        cos_roll = max(math.cos(roll), 0.5)
        # banked, the wing needs 1/cos(roll) more lift: more alpha, from more up elevator; the
        # pitch attitude of a turn is still about alpha cos(roll) + gamma = alpha_ff + gamma
        alpha_turn = alpha_ff / cos_roll
        elevator_ff = float(np.interp(alpha_turn, self._alpha[::-1], self._elevator[::-1]))
        nav_pitch = alpha_ff + gamma
        # the steady rates of the demanded coordinated turn are not disturbances the dampers
        # should fight (from the demanded bank, not the flown one: the yaw-rate feedback about
        # the demanded turn is what keeps this finless wing's spiral and yaw stable)
        turn_rate = G0 * math.tan(target.bank) / va
        q_turn = turn_rate * math.sin(target.bank)
        r_turn = turn_rate * math.cos(target.bank)
        pitch_error = float(obs.pitch) - nav_pitch
        self._i_theta = _clamp(self._i_theta + g.ki_theta * pitch_error * self.dt, 0.1)
        elevator = (elevator_ff + g.k_theta * pitch_error + self._i_theta
                    + g.k_q * (float(obs.q) - q_turn))  # fmt: skip
        speed_error = target.airspeed - va
        self._i_u = _clamp(self._i_u + g.ki_u * speed_error * self.dt, 0.15)
        throttle = throttle_ff + g.k_u * speed_error + self._i_u + g.k_gamma * gamma
        aileron = -(g.k_beta * float(obs.beta) + g.k_p * float(obs.p)
                    + g.k_r * (float(obs.r) - r_turn) + g.k_phi * (roll - target.bank))  # fmt: skip
        self.demand = NavDemand(
            roll=target.bank,
            pitch=nav_pitch,
            airspeed_error=speed_error,
            altitude_error=target.altitude - altitude,
            bearing=heading,
        )
        return np.array([elevator, min(max(throttle, 0.0), 1.0), aileron, 0.0])


def _clamp(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)

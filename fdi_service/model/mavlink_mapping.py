"""Servo PWM <-> control surface mapping of an elevon airframe (the airframe file's [mavlink]).

Sign convention (Beard & McLain): each elevon deflection is positive trailing edge down, and a
PWM above ``pwm_center_us`` is a positive deflection (reversal is the autopilot's business and
is already applied to SERVO_OUTPUT_RAW). Mixing: left = elevator + aileron, right = elevator -
aileron, so elevator = (left + right)/2 and aileron = (left - right)/2; positive aileron rolls
right wing down (C_lda > 0). Throttle 0..1 maps linearly onto [throttle_pwm_min_us, _max_us].

Limits: outgoing PWM is clamped to [pwm_min_us, pwm_max_us] (as a servo output is), throttle to
0..1, so the round trip is exact only inside the limits. Incoming PWM outside that range, not
finite or missing marks the affected controls NaN, which the estimator rejects as a step with a
reason rather than reading a disabled channel (PWM 0) as full deflection.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MavlinkMapping:
    """Servo channels (1-based SERVO_OUTPUT_RAW numbers) and PWM calibration (us)."""

    elevon_left_servo: int
    elevon_right_servo: int
    throttle_servo: int
    rudder_servo: int | None
    pwm_center_us: float
    pwm_per_rad: float
    pwm_min_us: float
    pwm_max_us: float
    throttle_pwm_min_us: float
    throttle_pwm_max_us: float

    def _clamp(self, pwm: float) -> float:
        return min(max(pwm, self.pwm_min_us), self.pwm_max_us)

    def servo_pwm_from_controls(self, controls: Sequence[float] | np.ndarray) -> dict[int, float]:
        """[elevator rad, throttle 0..1, aileron rad, rudder rad] -> {servo number: PWM us}.

        The rudder entry is present only if the airframe has a rudder servo.
        """
        elevator, throttle, aileron, rudder = (float(x) for x in controls)
        if not all(math.isfinite(x) for x in (elevator, throttle, aileron, rudder)):
            raise ValueError(f"controls must be finite, got {list(controls)!r}")
        span = self.throttle_pwm_max_us - self.throttle_pwm_min_us
        out = {
            self.elevon_left_servo: self._clamp(
                self.pwm_center_us + self.pwm_per_rad * (elevator + aileron)
            ),
            self.elevon_right_servo: self._clamp(
                self.pwm_center_us + self.pwm_per_rad * (elevator - aileron)
            ),
            self.throttle_servo: self.throttle_pwm_min_us + span * min(max(throttle, 0.0), 1.0),
        }
        if self.rudder_servo is not None:
            out[self.rudder_servo] = self._clamp(self.pwm_center_us + self.pwm_per_rad * rudder)
        return out

    def controls_from_servo_rows(self, pwm: Mapping[int, np.ndarray]) -> np.ndarray:
        """:meth:`controls_from_servo_pwm` for many messages at once: {servo: PWM column} ->
        (rows, 4), the same operations in the same order (so the same numbers, bit for bit)."""
        lo, hi = self.pwm_min_us, self.pwm_max_us
        rows = len(next(iter(pwm.values()))) if pwm else 0

        def valid(servo: int | None, low: float, high: float) -> np.ndarray:
            column = pwm.get(servo) if servo is not None else None
            if column is None:
                return np.full(rows, math.nan)
            column = np.asarray(column, dtype=float)
            with np.errstate(invalid="ignore"):
                return np.where((column >= low) & (column <= high), column, math.nan)

        left = valid(self.elevon_left_servo, lo, hi)
        right = valid(self.elevon_right_servo, lo, hi)
        t_lo, t_hi = self.throttle_pwm_min_us, self.throttle_pwm_max_us
        thr = valid(self.throttle_servo, min(lo, t_lo), max(hi, t_hi))
        d_left = (left - self.pwm_center_us) / self.pwm_per_rad
        d_right = (right - self.pwm_center_us) / self.pwm_per_rad
        throttle = np.minimum(np.maximum((thr - t_lo) / (t_hi - t_lo), 0.0), 1.0)
        throttle = np.where(np.isnan(thr), math.nan, throttle)
        rudder = np.zeros(rows)
        if self.rudder_servo is not None:
            rudder = (valid(self.rudder_servo, lo, hi) - self.pwm_center_us) / self.pwm_per_rad
        return np.column_stack(
            [(d_left + d_right) / 2.0, throttle, (d_left - d_right) / 2.0, rudder]
        )

    def _valid(self, pwm: Mapping[int, float], servo: int, lo: float, hi: float) -> float:
        value = pwm.get(servo)
        if value is None:
            return math.nan
        value = float(value)
        return value if math.isfinite(value) and lo <= value <= hi else math.nan

    def controls_from_servo_pwm(self, pwm: Mapping[int, float]) -> np.ndarray:
        """{servo number: PWM us} -> [elevator, throttle, aileron, rudder] (rad, 0..1, rad, rad).

        Rudder is 0 when the airframe has no rudder servo. Invalid channels give NaN entries.
        """
        lo, hi = self.pwm_min_us, self.pwm_max_us
        left = self._valid(pwm, self.elevon_left_servo, lo, hi)
        right = self._valid(pwm, self.elevon_right_servo, lo, hi)
        t_lo, t_hi = self.throttle_pwm_min_us, self.throttle_pwm_max_us
        thr = self._valid(pwm, self.throttle_servo, min(lo, t_lo), max(hi, t_hi))
        d_left = (left - self.pwm_center_us) / self.pwm_per_rad
        d_right = (right - self.pwm_center_us) / self.pwm_per_rad
        throttle = min(max((thr - t_lo) / (t_hi - t_lo), 0.0), 1.0) if thr == thr else math.nan
        rudder = 0.0
        if self.rudder_servo is not None:
            rud = self._valid(pwm, self.rudder_servo, lo, hi)
            rudder = (rud - self.pwm_center_us) / self.pwm_per_rad
        return np.array([(d_left + d_right) / 2.0, throttle, (d_left - d_right) / 2.0, rudder])

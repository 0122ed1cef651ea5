"""Shared helpers for the ingest tests: real pymavlink messages and a small model."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fdi_service.ingest import IngestConfig, SampleAssembler
from fdi_service.model.linear_model import STATE_NAMES, LinearModel, Trim

TRIM = Trim(airspeed=12.0, alpha=0.05, theta=0.0, elevator=-0.02, throttle=0.4, altitude=100.0)


def small_model(trim: Trim = TRIM) -> LinearModel:
    n = 9
    return LinearModel(
        A=np.eye(n) * 0.99,
        B=np.full((n, 4), 0.01),
        G=np.eye(n),
        H=np.eye(n),
        Q=np.eye(n) * 1e-4,
        R=np.eye(n) * 1e-2,
        dt=0.1,
        trim=trim,
        name="test",
    )


@dataclass(frozen=True)
class ContractMapping:
    """The [mavlink] calibration of TEAM.md, used only until the airframe module is present."""

    elevon_left_servo: int = 1
    elevon_right_servo: int = 2
    throttle_servo: int = 3
    rudder_servo: int | None = None
    pwm_center_us: float = 1500.0
    pwm_per_rad: float = 500.0 / math.radians(30.0)
    throttle_pwm_min_us: float = 1000.0
    throttle_pwm_max_us: float = 2000.0

    def controls_from_servo_pwm(self, pwm: dict[int, float]) -> np.ndarray:
        left = (pwm[self.elevon_left_servo] - self.pwm_center_us) / self.pwm_per_rad
        right = (pwm[self.elevon_right_servo] - self.pwm_center_us) / self.pwm_per_rad
        span = self.throttle_pwm_max_us - self.throttle_pwm_min_us
        throttle = (pwm[self.throttle_servo] - self.throttle_pwm_min_us) / span
        return np.array([(left + right) / 2, throttle, (left - right) / 2, 0.0])


def mapping():
    """The airframe's mapping when the airframe module exists, else the contract stand-in."""
    try:
        from fdi_service.airframes import load_airframe
    except ImportError:
        return ContractMapping()
    return load_airframe("zagi").mavlink


_MAV = {}


def wire(msg, system: int = 1, component: int = 1):
    """Encode ``msg`` as a MAVLink 2 frame from (system, component) and decode it back."""
    key = (system, component)
    if key not in _MAV:
        _MAV[key] = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    mav = _MAV[key]
    return mav.decode(bytearray(msg.pack(mav)))


def attitude(t_ms, roll=0.0, pitch=0.0, p=0.0, q=0.0, r=0.0, **ids):
    return wire(mavlink.MAVLink_attitude_message(t_ms, roll, pitch, 0.0, p, q, r), **ids)


def scaled_imu(t_ms, gx, gy, gz, **ids):
    """Gyros in mrad/s as the message carries them."""
    return wire(mavlink.MAVLink_scaled_imu_message(t_ms, 0, 0, -1000, gx, gy, gz, 0, 0, 0), **ids)


def raw_imu(t_us, gx, gy, gz, **ids):
    return wire(mavlink.MAVLink_raw_imu_message(t_us, 0, 0, 0, gx, gy, gz, 0, 0, 0), **ids)


def highres_imu(t_us, gx, gy, gz, **ids):
    msg = mavlink.MAVLink_highres_imu_message(
        t_us, 0, 0, -9.8, gx, gy, gz, 0, 0, 0, 1000, 0, 0, 20, 0
    )
    return wire(msg, **ids)


def global_position(t_ms, alt_m, rel_m=0.0, **ids):
    msg = mavlink.MAVLink_global_position_int_message(
        t_ms, 0, 0, round(alt_m * 1000), round(rel_m * 1000), 0, 0, 0, 0
    )
    return wire(msg, **ids)


def gps_raw(t_us, fix, alt_m, **ids):
    msg = mavlink.MAVLink_gps_raw_int_message(t_us, fix, 0, 0, round(alt_m * 1000), 0, 0, 0, 0, 8)
    return wire(msg, **ids)


def vfr_hud(airspeed, alt=0.0, throttle=40, **ids):
    return wire(mavlink.MAVLink_vfr_hud_message(airspeed, airspeed, 0, throttle, alt, 0.0), **ids)


def aoa_ssa(t_us, aoa_deg, ssa_deg, **ids):
    return wire(mavlink.MAVLink_aoa_ssa_message(t_us, aoa_deg, ssa_deg), **ids)


def servo(t_us, pwms, **ids):
    values = [0] * 16
    for i, v in enumerate(pwms):
        values[i] = v
    return wire(mavlink.MAVLink_servo_output_raw_message(t_us, 0, *values), **ids)


def dataflash(name, **fields):
    """A stand-in with the DFMessage interface the assembler uses (get_type and attributes)."""
    return SimpleNamespace(get_type=lambda: name, **fields)


CH = {name: i for i, name in enumerate(STATE_NAMES)}  # channel name -> index in z


def assembler(**ingest):
    """A SampleAssembler on the small model with [ingest] overrides."""
    return SampleAssembler(IngestConfig.from_config(ingest), small_model(), mapping())


def feed_all(asm, messages, flush: bool = False):
    """Feed (time_s, msg) pairs; the samples that came out (and the rest if ``flush``)."""
    out = []
    for t, msg in messages:
        out += asm.feed(msg, t)
    return out + asm.flush() if flush else out

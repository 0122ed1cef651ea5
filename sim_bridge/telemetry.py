"""Sans-I/O telemetry: one simulation step in, the MAVLink 2 frames due at that step out.

Looks like an ArduPlane telemetry link: HEARTBEAT (fixed wing, ArduPilot, AUTO), SYS_STATUS,
SYSTEM_TIME, ATTITUDE, HIGHRES_IMU, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, VFR_HUD, AOA_SSA,
SERVO_OUTPUT_RAW and NAV_CONTROLLER_OUTPUT (the autopilot's own demands), plus PARAM_VALUE for the
SERVOn_FUNCTION parameters at the first few seconds (so a log names its servo outputs, as an
ArduPlane log read by a ground station does). Units are the MAVLink spec's: rad and rad/s
(ATTITUDE, HIGHRES_IMU), mm and cm/s and centidegrees (GLOBAL_POSITION_INT), degrees (AOA_SSA,
VFR_HUD.heading, NAV_CONTROLLER_OUTPUT nav_roll/nav_pitch/bearings), m and m/s (VFR_HUD,
LOCAL_POSITION_NED, alt_error, xtrack_error), microseconds of PWM (SERVO_OUTPUT_RAW). One
exception, as ArduPlane does it: NAV_CONTROLLER_OUTPUT.aspd_error is in cm/s (the spec says m/s;
ArduPlane sends airspeed_error * 100, and so do the real ALFA logs), so a simulated log reads
like a real one.

Timing: every message describing step j carries t_j = j dt (time_boot_ms = t_j in ms,
time_usec = t_j in us since boot; SYSTEM_TIME adds the epoch). A message of rate f is sent at
the steps j with j % round(1 / (f dt)) == 0, so rates must be 1 / (k dt) for an integer k.

Missing channels (a dropout fault, or NaN for any reason) are sent as NaN in the float fields
that carry them, the MAVLink convention for "unknown"; HIGHRES_IMU also clears the matching
``fields_updated`` bits and SYS_STATUS the health bit of that sensor. A message stops altogether
when every measured quantity it carries is missing; GLOBAL_POSITION_INT, whose altitude is an
integer field that cannot hold NaN, stops whenever the altitude is missing.

Redundant units (``REDUNDANT_RATES``, sent only when named in ``rates`` and the frame carries
``units``; ``sim-bridge run --redundant-units``): what an ArduPlane streams of its other
sensors, in the ardupilotmega dialect's units, so that an airframe identified on such a log
reads them as it reads the ALFA logs. RAW_IMU is IMU 1 (the primary: the transmitted p, q, r
and HIGHRES_IMU's specific force) and SCALED_IMU2 is IMU 2, both with gyros in mrad/s and
accelerometers in mG as ArduPilot sends them; RAW_IMU, whose fields are integers, stops when
any of IMU 1's rates is missing. SCALED_PRESSURE is the baro and the pitot (press_abs in hPa
from the transmitted altitude through the standard atmosphere, press_diff in hPa from the
transmitted airspeed, as HIGHRES_IMU), GPS_RAW_INT the GPS (alt in mm, its own error), AHRS2
the second attitude estimate and WIND the wind estimate (degrees it blows from, m/s).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import ModuleType

from sim_bridge.units import RedundantUnits

G0 = 9.80665
DEFAULT_RATES: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "SYSTEM_TIME": 1.0,
    "ATTITUDE": 10.0,
    "HIGHRES_IMU": 10.0,
    "GLOBAL_POSITION_INT": 10.0,
    "LOCAL_POSITION_NED": 10.0,
    "VFR_HUD": 10.0,
    "AOA_SSA": 10.0,
    "SERVO_OUTPUT_RAW": 10.0,
    "NAV_CONTROLLER_OUTPUT": 10.0,  # ArduPlane streams it at up to 20 Hz; here the step rate
}
MESSAGES: tuple[str, ...] = tuple(DEFAULT_RATES)
#: The redundant units' messages (off unless given a rate; ``sim-bridge run --redundant-units``).
REDUNDANT_RATES: dict[str, float] = {
    "RAW_IMU": 10.0,
    "SCALED_IMU2": 10.0,
    "SCALED_PRESSURE": 10.0,
    "GPS_RAW_INT": 5.0,
    "AHRS2": 10.0,
    "WIND": 10.0,
}
KNOWN_MESSAGES: tuple[str, ...] = (*MESSAGES, *REDUNDANT_RATES)
EARTH_RADIUS = 6378137.0  # m, WGS-84 equatorial, for the flat-earth lat/lon of the track
PLANE_MODE_AUTO = 10  # ArduPlane custom_mode: the autopilot flies its own targets
PARAM_STEPS = (0, 10, 20)  # steps at which the parameters go out (t = 0, 1, 2 s at dt 0.1 s)
# SYS_STATUS sensor bits (MAV_SYS_STATUS_SENSOR)
_GYRO, _ACCEL, _MAG, _BARO, _DIFF, _GPS = 1, 2, 4, 8, 16, 32
_AHRS, _MOTORS = 1 << 21, 1 << 15


class TelemetryError(ValueError):
    """Bad telemetry configuration (unknown message, rate not a divisor of the step rate)."""


@dataclass(frozen=True)
class NavDemand:
    """What the autopilot asks for at a step (SI units, radians), for NAV_CONTROLLER_OUTPUT."""

    roll: float  # rad, the roll the attitude loop is holding
    pitch: float  # rad, the pitch the attitude loop is holding
    airspeed_error: float  # m/s, target minus actual
    altitude_error: float  # m, target minus actual
    bearing: float = 0.0  # rad, the heading the autopilot steers to


@dataclass(frozen=True)
class Frame:
    """What the aircraft would report at one step (SI units, radians; NaN = missing).

    The measured quantities (airspeed .. altitude) come from the transmitted channel values;
    the others (position, heading, velocity, accelerations) from the true state.
    """

    step: int
    time_s: float
    airspeed: float
    alpha: float
    beta: float
    roll: float
    pitch: float
    p: float
    q: float
    r: float
    altitude: float  # m AMSL
    yaw: float  # rad, true heading of the nose
    north: float  # m from home
    east: float
    v_north: float  # m/s ground velocity
    v_east: float
    v_down: float
    accel: tuple[float, float, float]  # m/s^2 specific force, body axes
    servo_pwm: Mapping[int, float]  # servo number (1-based) -> commanded PWM, us
    throttle: float  # commanded, 0..1
    nav: NavDemand | None = None  # the autopilot's demands; None: no NAV_CONTROLLER_OUTPUT
    units: RedundantUnits | None = None  # the redundant units; None: their messages not sent


@dataclass(frozen=True)
class Home:
    """Where the flight starts; the default is ArduPilot SITL's home (CMAC, Australia)."""

    lat_deg: float = -35.363261
    lon_deg: float = 149.165230
    alt_amsl: float = 584.0


def _ok(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


@dataclass
class TelemetryEncoder:
    """Packs the messages due at each step with one MAVLink 2 sequence (sans-I/O)."""

    dialect: ModuleType
    dt: float
    rates: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES))
    home: Home = field(default_factory=Home)
    epoch_s: float = 1767225600.0  # 2026-01-01T00:00:00Z: fixed so that a seed fixes the bytes
    system_id: int = 1
    component_id: int = 1
    parameters: Mapping[str, float] = field(default_factory=dict)  # sent as PARAM_VALUE

    def __post_init__(self) -> None:
        self.periods = message_periods(self.rates, self.dt)
        self.mav = self.dialect.MAVLink(
            None, srcSystem=self.system_id, srcComponent=self.component_id
        )

    def encode(self, frame: Frame) -> list[tuple[str, bytes]]:
        """(message name, MAVLink 2 frame bytes) for each message due at ``frame.step``."""
        out = []
        for name in KNOWN_MESSAGES:
            period = self.periods.get(name)
            if period is None or frame.step % period:
                continue
            msg = getattr(self, f"_{name.lower()}")(frame)
            if msg is not None:
                out.append((name, msg.pack(self.mav)))
                self.mav.seq = (self.mav.seq + 1) % 256  # pack() alone does not advance it
        if frame.step in PARAM_STEPS:
            out.extend(self._param_values())
        return out

    def _param_values(self) -> list[tuple[str, bytes]]:
        """Every parameter as PARAM_VALUE (index i of count), as a parameter download sends."""
        out = []
        real32 = self.dialect.MAV_PARAM_TYPE_REAL32
        count = len(self.parameters)
        for index, (name, value) in enumerate(sorted(self.parameters.items())):
            msg = self.mav.param_value_encode(name.encode(), float(value), real32, count, index)
            out.append(("PARAM_VALUE", msg.pack(self.mav)))
            self.mav.seq = (self.mav.seq + 1) % 256
        return out

    # ---- one builder per message -------------------------------------------------------

    def _boot_ms(self, f: Frame) -> int:
        return round(f.time_s * 1000.0)

    def _boot_us(self, f: Frame) -> int:
        return round(f.time_s * 1e6)

    def _heartbeat(self, f: Frame):
        m = self.dialect
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m.MAV_MODE_FLAG_SAFETY_ARMED
        base |= m.MAV_MODE_FLAG_STABILIZE_ENABLED | m.MAV_MODE_FLAG_GUIDED_ENABLED
        base |= m.MAV_MODE_FLAG_AUTO_ENABLED
        return self.mav.heartbeat_encode(
            m.MAV_TYPE_FIXED_WING, m.MAV_AUTOPILOT_ARDUPILOTMEGA, base, PLANE_MODE_AUTO,
            m.MAV_STATE_ACTIVE,
        )  # fmt: skip

    def _sys_status(self, f: Frame):
        present = _GYRO | _ACCEL | _BARO | _DIFF | _GPS | _AHRS | _MOTORS
        health = present
        if not _ok(f.p, f.q, f.r):
            health &= ~_GYRO
        if not _ok(f.altitude):
            health &= ~(_BARO | _GPS)
        if not _ok(f.airspeed):
            health &= ~_DIFF
        if not _ok(f.roll, f.pitch):
            health &= ~_AHRS
        return self.mav.sys_status_encode(
            present, present, health, 200, 12600, -1, -1, 0, 0, 0, 0, 0, 0
        )

    def _system_time(self, f: Frame):
        unix_us = round(self.epoch_s * 1e6) + self._boot_us(f)
        return self.mav.system_time_encode(unix_us, self._boot_ms(f))

    def _attitude(self, f: Frame):
        if not _ok(f.roll) and not _ok(f.pitch) and not _ok(f.p, f.q, f.r):
            return None
        return self.mav.attitude_encode(
            self._boot_ms(f), f.roll, f.pitch, _wrap_pi(f.yaw), f.p, f.q, f.r
        )

    def _highres_imu(self, f: Frame):
        ax, ay, az = f.accel
        gyro = (f.p, f.q, f.r)
        updated = 0b111  # accelerometers
        for bit, value in zip((3, 4, 5), gyro, strict=True):
            updated |= (1 << bit) if _ok(value) else 0
        abs_p, temp = _isa_pressure_hpa(f.altitude), _isa_temperature_c(f.altitude)
        diff_p = _pitot_pressure_hpa(f.airspeed)
        updated |= (1 << 9 | 1 << 11 | 1 << 12) if _ok(f.altitude) else 0
        updated |= (1 << 10) if _ok(f.airspeed) else 0
        return self.mav.highres_imu_encode(
            self._boot_us(f), ax, ay, az, *gyro, 0.0, 0.0, 0.0,
            abs_p, diff_p, f.altitude, temp, updated,
        )  # fmt: skip

    def _lat_lon(self, f: Frame) -> tuple[int, int]:
        lat = self.home.lat_deg + math.degrees(f.north / EARTH_RADIUS)
        coslat = math.cos(math.radians(self.home.lat_deg))
        lon = self.home.lon_deg + math.degrees(f.east / (EARTH_RADIUS * coslat))
        return round(lat * 1e7), round(lon * 1e7)

    def _global_position_int(self, f: Frame):
        if not _ok(f.altitude):
            return None
        lat, lon = self._lat_lon(f)
        alt_mm = round(f.altitude * 1000.0)
        rel_mm = round((f.altitude - self.home.alt_amsl) * 1000.0)
        vel = [round(v * 100.0) for v in (f.v_north, f.v_east, f.v_down)]
        hdg = round(math.degrees(f.yaw) * 100.0) % 36000
        return self.mav.global_position_int_encode(
            self._boot_ms(f), lat, lon, alt_mm, rel_mm, *vel, hdg
        )

    def _local_position_ned(self, f: Frame):
        z = -(f.altitude - self.home.alt_amsl)
        return self.mav.local_position_ned_encode(
            self._boot_ms(f), f.north, f.east, z, f.v_north, f.v_east, f.v_down
        )

    def _vfr_hud(self, f: Frame):
        if not _ok(f.airspeed) and not _ok(f.altitude):
            return None
        ground = math.hypot(f.v_north, f.v_east)
        heading = round(math.degrees(f.yaw)) % 360
        throttle = round(min(max(f.throttle, 0.0), 1.0) * 100.0)
        return self.mav.vfr_hud_encode(f.airspeed, ground, heading, throttle, f.altitude, -f.v_down)

    def _aoa_ssa(self, f: Frame):
        if not _ok(f.alpha) and not _ok(f.beta):
            return None
        return self.mav.aoa_ssa_encode(
            self._boot_us(f), math.degrees(f.alpha), math.degrees(f.beta)
        )

    def _servo_output_raw(self, f: Frame):
        pwm = [round(f.servo_pwm.get(i, 0)) for i in range(1, 9)]
        # time_usec is uint32 in this message: it wraps after 71.6 minutes, as on the autopilot
        return self.mav.servo_output_raw_encode(self._boot_us(f) % (1 << 32), 0, *pwm)

    def _nav_controller_output(self, f: Frame):
        nav = f.nav
        if nav is None:
            return None
        bearing = round(math.degrees(nav.bearing)) % 360
        bearing = bearing - 360 if bearing > 180 else bearing  # int16 degrees, -180..180
        return self.mav.nav_controller_output_encode(
            math.degrees(nav.roll), math.degrees(nav.pitch), bearing, bearing, 0,
            nav.altitude_error, nav.airspeed_error * 100.0, 0.0,
        )  # fmt: skip

    # ---- the redundant units -------------------------------------------------------------

    def _temperature_cdeg(self, f: Frame) -> int:
        t = _isa_temperature_c(f.altitude) if _ok(f.altitude) else 15.0
        return max(1, round(t * 100.0))  # 0 would mean "no temperature"

    def _raw_imu(self, f: Frame):
        if f.units is None or not _ok(f.p, f.q, f.r):
            return None
        return self.mav.raw_imu_encode(
            self._boot_us(f), *_milli_g(f.accel), *_milli_rad(f.p, f.q, f.r), 0, 0, 0, 0,
            self._temperature_cdeg(f),
        )  # fmt: skip

    def _scaled_imu2(self, f: Frame):
        u = f.units
        if u is None:
            return None
        return self.mav.scaled_imu2_encode(
            self._boot_ms(f), *_milli_g(u.imu2_accel), *_milli_rad(*u.imu2_rates), 0, 0, 0,
            self._temperature_cdeg(f),
        )  # fmt: skip

    def _scaled_pressure(self, f: Frame):
        if f.units is None or (not _ok(f.altitude) and not _ok(f.airspeed)):
            return None
        abs_p = _isa_pressure_hpa(f.altitude)
        diff_p = _pitot_pressure_hpa(f.airspeed)
        return self.mav.scaled_pressure_encode(
            self._boot_ms(f), abs_p, diff_p, self._temperature_cdeg(f)
        )

    def _gps_raw_int(self, f: Frame):
        u = f.units
        if u is None or not _ok(u.gps_altitude):
            return None
        lat, lon = self._lat_lon(f)
        ground = math.hypot(f.v_north, f.v_east)
        cog = round(math.degrees(math.atan2(f.v_east, f.v_north)) * 100.0) % 36000
        fix_3d = self.dialect.GPS_FIX_TYPE_3D_FIX
        return self.mav.gps_raw_int_encode(
            self._boot_us(f), fix_3d, lat, lon, round(u.gps_altitude * 1000.0), 121, 200,
            round(ground * 100.0), cog, 12,
        )  # fmt: skip

    def _ahrs2(self, f: Frame):
        u = f.units
        if u is None:
            return None
        lat, lon = self._lat_lon(f)
        roll, pitch, yaw = u.ahrs2
        return self.mav.ahrs2_encode(roll, pitch, _wrap_pi(yaw), u.gps_altitude, lat, lon)

    def _wind(self, f: Frame):
        u = f.units
        if u is None:
            return None
        direction, speed, speed_z = u.wind
        return self.mav.wind_encode(math.degrees(direction), speed, speed_z)


def _milli_g(accel: tuple[float, float, float]) -> list[int]:
    """Specific force (m/s^2) in mG, int16 as ArduPilot's RAW_IMU and SCALED_IMUn send it."""
    return [_int16(a * 1000.0 / G0) for a in accel]


def _milli_rad(*rates: float) -> list[int]:
    """Body rates (rad/s) in mrad/s, int16 as ArduPilot's RAW_IMU and SCALED_IMUn send them."""
    return [_int16(w * 1000.0) for w in rates]


def _int16(value: float) -> int:
    return max(-32768, min(32767, round(value)))


#: ArduPilot SERVOn_FUNCTION of each servo role of the airframe's [mavlink] mapping.
SERVO_FUNCTIONS = {
    "elevon_left_servo": 77,
    "elevon_right_servo": 78,
    "throttle_servo": 70,
    "rudder_servo": 21,
}


def servo_function_parameters(mapping: object, outputs: int = 8) -> dict[str, float]:
    """SERVO1..n_FUNCTION as ArduPlane reports them (0 = disabled) from the servo mapping."""
    params = {f"SERVO{n}_FUNCTION": 0.0 for n in range(1, outputs + 1)}
    for role, function in SERVO_FUNCTIONS.items():
        servo = getattr(mapping, role, None)
        if servo is not None:
            params[f"SERVO{servo}_FUNCTION"] = float(function)
    return params


def message_periods(rates: Mapping[str, float], dt: float) -> dict[str, int]:
    """Steps between sends per message; a rate of 0 switches the message off."""
    periods = {}
    for name, hz in rates.items():
        if name not in KNOWN_MESSAGES:
            raise TelemetryError(
                f"rate for {name!r}: unknown message; known: {', '.join(KNOWN_MESSAGES)}"
            )
        if not isinstance(hz, int | float) or hz < 0 or not math.isfinite(hz):
            raise TelemetryError(f"rate for {name}: must be a number of Hz >= 0, got {hz!r}")
        if hz == 0:
            continue
        steps = 1.0 / (hz * dt)
        if steps < 1 - 1e-9 or abs(steps - round(steps)) > 1e-6:
            allowed = ", ".join(f"{1 / (k * dt):g}" for k in (1, 2, 5, 10, 20))
            raise TelemetryError(
                f"rate for {name}: {hz:g} Hz is not 1/(k*dt) for dt = {dt:g} s; "
                f"allowed e.g. {allowed} Hz, or 0 to switch it off"
            )
        periods[name] = round(steps)
    return periods


def _wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _pitot_pressure_hpa(airspeed: float) -> float:
    """The pitot's differential pressure (hPa) of an indicated airspeed (sea-level density)."""
    return 0.5 * 1.225 * airspeed**2 / 100.0


def _isa_pressure_hpa(alt: float) -> float:
    return 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588


def _isa_temperature_c(alt: float) -> float:
    return 15.0 - 0.0065 * alt

"""Where each physical quantity lives in MAVLink and DataFlash messages, and in which unit.

A *source* is written ``"MESSAGE.field"`` (for example ``"SCALED_IMU.xgyro"``); the table below
gives the factor that turns the field into SI units (m/s, rad, rad/s, m) as the MAVLink message
definitions and the ArduPilot DataFlash formats state them. A source not in the table may carry
its own factor: ``"MY_MSG.gyro_x*0.001"``. Reading fields is duck-typed (``getattr``), so pymavlink
MAVLink messages and DataFlash ``DFMessage`` objects are handled by the same code.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import cache
from typing import Any

DEG = math.pi / 180.0

#: Physical quantities the assembler collects (the fields of ``Observables``).
QUANTITIES: tuple[str, ...] = (
    "airspeed",
    "alpha",
    "beta",
    "roll",
    "pitch",
    "p",
    "q",
    "r",
    "altitude",
)

# Factors to SI per (message, field). "RAW" marks RAW_IMU gyros, whose scale is sensor specific
# (configured as ingest.raw_imu_gyro_scale).
RAW = "raw"
_UNITS: dict[str, float | str] = {
    # MAVLink (common / ardupilotmega)
    "ATTITUDE.roll": 1.0,  # rad
    "ATTITUDE.pitch": 1.0,
    "ATTITUDE.rollspeed": 1.0,  # rad/s
    "ATTITUDE.pitchspeed": 1.0,
    "ATTITUDE.yawspeed": 1.0,
    "HIGHRES_IMU.xgyro": 1.0,  # rad/s
    "HIGHRES_IMU.ygyro": 1.0,
    "HIGHRES_IMU.zgyro": 1.0,
    "SCALED_IMU.xgyro": 1e-3,  # mrad/s
    "SCALED_IMU.ygyro": 1e-3,
    "SCALED_IMU.zgyro": 1e-3,
    "SCALED_IMU2.xgyro": 1e-3,
    "SCALED_IMU2.ygyro": 1e-3,
    "SCALED_IMU2.zgyro": 1e-3,
    "SCALED_IMU3.xgyro": 1e-3,
    "SCALED_IMU3.ygyro": 1e-3,
    "SCALED_IMU3.zgyro": 1e-3,
    "RAW_IMU.xgyro": RAW,
    "RAW_IMU.ygyro": RAW,
    "RAW_IMU.zgyro": RAW,
    "GLOBAL_POSITION_INT.alt": 1e-3,  # mm AMSL
    "GLOBAL_POSITION_INT.relative_alt": 1e-3,  # mm above home
    "GPS_RAW_INT.alt": 1e-3,  # mm AMSL
    "VFR_HUD.airspeed": 1.0,  # m/s
    "VFR_HUD.alt": 1.0,  # m AMSL
    "ALTITUDE.altitude_amsl": 1.0,  # m AMSL (PX4 streams it)
    "AOA_SSA.AOA": DEG,  # deg
    "AOA_SSA.SSA": DEG,
    # DataFlash (ArduPilot .bin): angles in degrees, gyros in rad/s, heights in m
    "ATT.Roll": DEG,
    "ATT.Pitch": DEG,
    "AHR2.Roll": DEG,
    "AHR2.Pitch": DEG,
    "IMU.GyrX": 1.0,
    "IMU.GyrY": 1.0,
    "IMU.GyrZ": 1.0,
    "IMU2.GyrX": 1.0,
    "IMU2.GyrY": 1.0,
    "IMU2.GyrZ": 1.0,
    "BARO.Alt": 1.0,  # m above the boot-time baro reference
    "GPS.Alt": 1.0,  # m AMSL
    "POS.Alt": 1.0,  # m AMSL (EKF)
    "POS.RelHomeAlt": 1.0,
    "CTUN.As": 1.0,  # m/s (older ArduPlane CTUN carries airspeed)
    "ARSP.Airspeed": 1.0,  # m/s
    "AOA.AOA": DEG,  # deg
    "AOA.SSA": DEG,
    # PX4 ULog topics (fdi_service/logs/ulog.py): SI units; roll, pitch and alt are derived
    # by the reader (from the quaternion q, and ref_alt - z)
    "vehicle_attitude.roll": 1.0,  # rad
    "vehicle_attitude.pitch": 1.0,
    "sensor_combined.gyro_rad[0]": 1.0,  # rad/s
    "sensor_combined.gyro_rad[1]": 1.0,
    "sensor_combined.gyro_rad[2]": 1.0,
    "airspeed_validated.true_airspeed_m_s": 1.0,  # m/s
    "airspeed.true_airspeed_m_s": 1.0,
    "vehicle_local_position.alt": 1.0,  # m AMSL
}

# Sources whose value depends on a GPS fix: ignored until a fix is known (ingest.gps_min_fix).
GPS_DERIVED: frozenset[str] = frozenset(
    {"GLOBAL_POSITION_INT", "GPS_RAW_INT", "GPS2_RAW", "GPS", "GPS2", "POS"}
)
# Messages that carry the fix type, and the field that holds it.
FIX_FIELDS: dict[str, str] = {"GPS_RAW_INT": "fix_type", "GPS2_RAW": "fix_type", "GPS": "Status"}

# Fields naming which of several streams of one message a message belongs to (a DataFlash
# instance, RAW_IMU's id): part of a stream's identity.
INSTANCE_FIELDS: tuple[str, ...] = ("I", "id")


def instance_field(field_names: Iterable[str]) -> str | None:
    """The instance field among a message's own ``field_names``, if it has one."""
    names = frozenset(field_names)
    return next((name for name in INSTANCE_FIELDS if name in names), None)


class InstanceReader:
    """The value of a MAVLink message's own instance field (:func:`instance_field`), the field
    found once per message type among the message's own fields, never an attribute of its
    class (every pymavlink message class has ``id``, its message id). None without one, or
    where its value is not an integer. Shared by the RAKF's assembler and the signal grid, so
    both read a unit the same way."""

    def __init__(self) -> None:
        self._fields: dict[str, str | None] = {}  # message -> its instance field

    def __call__(self, msg: Any, message: str) -> int | None:
        try:
            field = self._fields[message]
        except KeyError:
            own = msg.get_fieldnames() if hasattr(msg, "get_fieldnames") else vars(msg)
            field = self._fields[message] = instance_field(own)
        value = None if field is None else getattr(msg, field, None)
        return value if isinstance(value, int) else None


# Servo outputs: message -> field name pattern with the servo number in it, 1-based ({n}) or
# as a 0-based index into an array field ({i}).
SERVO_FIELDS: dict[str, str] = {
    "SERVO_OUTPUT_RAW": "servo{n}_raw",
    "RCOU": "C{n}",
    "actuator_outputs": "pwm{n}",  # PX4 ULog, 1-based names added by the reader
    "ACTUATOR_OUTPUT_STATUS": "actuator[{i}]",  # PX4 MAVLink: float[32], PWM us on PWM outputs
}


@cache  # a few (message, servo) pairs, asked for by every servo message
def servo_field(message: str, servo: int) -> str:
    """The name of servo ``servo``'s (1-based) field in ``message``, e.g. "actuator[0]"."""
    return SERVO_FIELDS[message].format(n=servo, i=servo - 1)


def servo_value(msg: object, message: str, servo: int) -> object:
    """Servo ``servo``'s raw value in ``msg`` (None if it has no such field)."""
    return servo_value_of(lambda name: getattr(msg, name, None), message, servo)


def servo_value_of(value_of: Callable[[str], Any], message: str, servo: int) -> object:
    """The same from a getter of the message's fields (a decoded object or a log's columns)."""
    name = servo_field(message, servo)
    if not name.endswith("]"):
        return value_of(name)
    array, index = name[:-1].split("[")
    values = value_of(array)
    return values[int(index)] if values is not None and int(index) < len(values) else None


def servo_field_names(message: str) -> tuple[str, str]:
    """The (prefix, suffix) every servo field of ``message`` has; an array's name alone."""
    pattern = SERVO_FIELDS.get(message, "")
    if pattern.endswith("]"):
        return pattern.split("[")[0], ""
    prefix, _, rest = pattern.partition("{")
    return prefix, rest.partition("}")[2]


@dataclass(frozen=True)
class Source:
    """One field of one message, with the factor that makes it SI."""

    text: str  # as configured, e.g. "SCALED_IMU.xgyro"
    message: str
    field: str
    scale: float
    gps_derived: bool = False  # ignored until a GPS fix (see GPS_DERIVED)


def known_sources() -> tuple[str, ...]:
    return tuple(_UNITS)


def parse_source(text: str, raw_gyro_scale: float) -> Source:
    """Parse ``"MSG.field"`` or ``"MSG.field*factor"``; raises ValueError with what is allowed."""
    spec, _, factor_text = text.partition("*")
    message, dot, field = spec.strip().partition(".")
    if not dot or not message or not field:
        raise ValueError("must be 'MESSAGE.field' or 'MESSAGE.field*factor'")
    if factor_text:
        try:
            scale = float(factor_text)
        except ValueError as exc:
            raise ValueError(f"factor {factor_text!r} is not a number") from exc
        if not math.isfinite(scale) or scale == 0.0:
            raise ValueError(f"factor {factor_text!r} must be finite and non-zero")
    else:
        unit = _UNITS.get(f"{message}.{field}")
        if unit is None:
            raise ValueError(
                "unknown source; give its factor to SI as 'MSG.field*factor' or use one of: "
                + ", ".join(_UNITS)
            )
        scale = raw_gyro_scale if unit == RAW else float(unit)
    return Source(text, message, field, scale, gps_derived=message in GPS_DERIVED)


# Messages whose boot stamp is a 32-bit count of microseconds (SERVO_OUTPUT_RAW.time_usec):
# it wraps every STAMP_WRAP_S, which is no clock jump.
WRAPPING_STAMPS = frozenset({"SERVO_OUTPUT_RAW"})
STAMP_WRAP_S = 2**32 * 1e-6  # 71.6 min


def stamp_wraps(message: str) -> bool:
    """Whether ``message``'s boot stamp wraps (see WRAPPING_STAMPS): such a stamp is unwrapped
    against the clock of the other streams and never anchors or moves a log clock itself."""
    return message in WRAPPING_STAMPS


def unwrap_stamp(stamp_s: float, reference_s: float) -> float:
    """A wrapping stamp moved by the whole number of wraps that brings it nearest
    ``reference_s`` (the time the other streams give). Plain arithmetic, so the compiled fast
    log path (fdi_service.ingest.batch_kernel) compiles this same function."""
    return stamp_s + round((reference_s - stamp_s) / STAMP_WRAP_S) * STAMP_WRAP_S


def boot_stamp_s(msg: object, message: str) -> float | None:
    """The autopilot's time since boot carried by ``msg``, in seconds, or None if it has none.

    ``time_usec`` may be UNIX time in some messages (HIGHRES_IMU, RAW_IMU): values above
    1e14 us (about three years of uptime) are taken as wall-clock and ignored here.
    """
    value = getattr(msg, "time_boot_ms", None)
    if value is not None:
        return value * 1e-3
    value = getattr(msg, "TimeUS", None)
    if value is None:
        value = getattr(msg, "time_usec", None)
    if value is None or value > 1e14 or value <= 0:
        return None
    return value * 1e-6


def clock_stamp_s(msg: object, message: str) -> float | None:
    """The boot time ``msg`` gives a clock that follows the autopilot's (the log clock, the
    identified grid's pace): :func:`boot_stamp_s`, but none for a wrapping stamp
    (:func:`stamp_wraps`), whose wrap is not a clock jump."""
    return None if stamp_wraps(message) else boot_stamp_s(msg, message)

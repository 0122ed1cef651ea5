"""Sensor and servo-output faults written into a .tlog's own frames, as the failing unit would
have sent them.

:func:`write_fault` copies a telemetry log and changes one quantity of one unit inside a time
window: every frame of the unit's message in ``[start_s, end_s)`` is decoded, the field is
changed in the message's own units (mrad/s for the IMU gyros, m/s for VFR_HUD.airspeed, hPa
for SCALED_PRESSURE) and the frame is re-packed with the same MAVLink version, sequence
number, system and component ids and a fresh CRC (CRC-16/MCRF4XX over the frame and the
dialect's crc_extra, computed by pymavlink). The 8-byte record stamps and every other byte of
the file stay as they were. A replay of the result therefore goes through the whole ingest
(``fdi-service replay``), unlike the array-level ``evaluation/injection.py``.

Units and what they change:

- ``RAW_IMU``, ``SCALED_IMU``, ``SCALED_IMU2``, ``SCALED_IMU3``: ``xgyro``/``ygyro``/``zgyro``
  (mrad/s, int16: rounded and saturated as the sensor's own integer would be).
- ``pitot``: ``VFR_HUD.airspeed`` (m/s) and ``SCALED_PRESSURE.press_diff`` (hPa) together. The
  pressure follows the airspeed through the log's own ratio ``press_diff = k V^2`` (ArduPilot's
  ``V = sqrt(ARSPD_RATIO * dp)``), fitted on the log before the fault where the pitot reads
  above 5 m/s; without such samples ArduPilot's default ratio 1.9936 is used.
- ``VFR_HUD``: ``VFR_HUD.airspeed`` alone, its pitot pressure left as it was: a fault of the
  airspeed the autopilot reports (a fault written the simple way) rather than of the tube.
- ``baro``: ``SCALED_PRESSURE.press_abs`` (hPa), through the standard atmosphere's
  pressure-altitude relation, so that an altitude fault in metres is an exact pressure change.
  ``VFR_HUD.alt`` is left alone: in ArduPlane it is the EKF's position altitude (on the ALFA
  flights it equals GLOBAL_POSITION_INT.alt within 0.03 m while it sits 43 m from the baro's
  pressure altitude), not the barometer's own reading.
- ``servo1`` to ``servo16``: ``SERVO_OUTPUT_RAW.servoN_raw`` (us), the output of the servo that
  drives the fault's quantity, a part ("rudder"): a part stuck as ALFA's were injected, its
  output at neutral (1500) or at a stop. Parts joined by ``+`` ("rudder+aileron_left", units
  "servo4+servo5") fail together, from the same frame on, as ALFA's rudder and left aileron
  stuck at zero in one flight; such a fault is named right once each of its parts is. Only
  the output the autopilot reports changes: the surface in the log went on moving as it did,
  so the aircraft still answers the loop and the loop's demands do not grow as after a real
  failure. What finds a stuck part first, its output no longer following the loop, sees the
  same for the first seconds.

Kinds (``size`` in SI: rad/s, m/s, m; us for a servo): ``bias`` adds ``size``; ``drift`` adds
``size * (t - start_s)``; ``stuck`` holds the first faulty frame's true value (per field);
``at`` writes ``size``; ``zero`` writes 0 in the field; ``noise`` adds Gaussian noise of std
``size`` drawn from ``seed``. On the ``pitot`` the noise is the pressure's, one draw a
SCALED_PRESSURE frame, and VFR_HUD reports it as the autopilot does, low-passed
(REPORTED_LOW_PASS a pressure frame): a tube with water in it is noisy at its pressure, and a
draw of its own for each VFR_HUD frame would make a reported airspeed that no low-pass of the
written pressure gives. Time ``t`` is the record stamp in seconds after the log's first
record.
"""

from __future__ import annotations

import itertools
import math
import re
import struct
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fdi_service.estimation.redundancy import low_pass
from fdi_service.identification.servo_map import PARTS
from fdi_service.ingest.tlog import tlog_spans

QUANTITIES = ("gyro_p", "gyro_q", "gyro_r", "airspeed", "baro_alt")
IMU_UNITS = ("RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3")
AIRSPEED_UNITS = ("pitot", "VFR_HUD")  # the pitot (airspeed and pressure), or its airspeed alone
SERVO_MESSAGE = "SERVO_OUTPUT_RAW"
SERVO_UNITS = tuple(f"servo{n}" for n in range(1, 17))  # its servoN_raw fields (us)
SERVO_OUTPUT_US = (500.0, 2500.0)  # what a servo's pulse can be (0 is a servo not driven)
UNITS = (*IMU_UNITS, *AIRSPEED_UNITS, "baro", *SERVO_UNITS)
KINDS = ("bias", "stuck", "drift", "zero", "noise", "at")
GYRO_FIELDS = {"gyro_p": "xgyro", "gyro_q": "ygyro", "gyro_r": "zgyro"}
# the units that carry a quantity other than a gyro's (an IMU's), the first its own
UNITS_OF_QUANTITY = {"airspeed": AIRSPEED_UNITS, "baro_alt": ("baro",)}
UNIT_OF_QUANTITY = {quantity: units[0] for quantity, units in UNITS_OF_QUANTITY.items()}

ARSPD_RATIO_DEFAULT = 1.9936  # ArduPilot's ARSPD_RATIO: dp [Pa] = V^2 / ratio
RATIO_FIT_MIN_AIRSPEED = 5.0  # m/s: below it the pitot reading says little about the ratio
# The autopilot's low-pass from its pitot's pressure to the airspeed it reports, a pressure
# sample: ArduPlane's on ALFA as `identify` fits it (gain 0.3 a 0.1-s step, the pressure sent at
# 8-10 Hz): a noisy pressure's noise reaches VFR_HUD at about 0.42 of its std
REPORTED_LOW_PASS = 0.3
RATIO_FIT_MIN_PAIRS = 5
SEA_LEVEL_HPA = 1013.25
ISA_HEIGHT_M = 44330.77  # h = H (1 - (p / p0)^n), the standard atmosphere's pressure altitude
ISA_EXPONENT = 0.190263

_STX_V2 = 0xFD
_SIGNED = 0x01
_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
}


class LogFaultError(ValueError):
    """A fault that cannot be written: a bad description, or a log that lacks the unit.
    ``problem``: what is wrong, without the fault's description (the message's end)."""

    def __init__(self, message: str, problem: str | None = None) -> None:
        super().__init__(message)
        self.problem = message if problem is None else problem


@dataclass(frozen=True)
class LogFault:
    """One sensor or servo-output fault to write into a log (the module docstring has the
    units)."""

    quantity: str  # "gyro_p" | "gyro_q" | "gyro_r" | "airspeed" | "baro_alt", or parts ("a+b")
    unit: str  # an IMU_UNITS message, "pitot" or "VFR_HUD" (AIRSPEED_UNITS), "baro", servos
    kind: str  # "bias" | "stuck" | "drift" | "zero" | "noise" | "at"
    size: float  # SI: rad/s, m/s, m; us for a servo; drift: units per second; noise: std
    start_s: float  # seconds after the log's first frame
    end_s: float | None = None  # the sensor comes right again (None: to the end)
    seed: int = 0

    def __post_init__(self) -> None:
        problem = fault_problem(self)
        if problem:
            raise LogFaultError(f"{self.describe()}: {problem}", problem)

    def describe(self) -> str:
        """'bias 0.05 on gyro_q of SCALED_IMU2 from 30 s' (for messages and tables)."""
        until = "" if self.end_s is None else f" to {self.end_s:g} s"
        return (
            f"{self.kind} {self.size:g} on {self.quantity} of {self.unit} "
            f"from {self.start_s:g} s{until}"
        )

    def active(self, time_s: float) -> bool:
        return time_s >= self.start_s and (self.end_s is None or time_s < self.end_s)


def parts_of(quantity: str) -> tuple[str, ...]:
    """The parts a fault's quantity names: one ("rudder"), or several that fail together
    ("rudder+aileron_left", as ALFA's rudder and left aileron stuck at once); none for a
    sensor's quantity."""
    parts = tuple(quantity.split("+"))
    return parts if all(part in PARTS for part in parts) else ()


def servos_of(unit: str) -> tuple[str, ...]:
    """The servo outputs a unit names: one ("servo4"), or one per part failing together
    ("servo4+servo5"); none for a sensor's unit."""
    servos = tuple(unit.split("+"))
    return servos if all(servo in SERVO_UNITS for servo in servos) else ()


def fault_problem(fault: LogFault) -> str | None:
    """What is wrong with a fault's description, or None."""
    parts, servos = parts_of(fault.quantity), servos_of(fault.unit)
    if fault.quantity not in QUANTITIES and not parts:
        return (
            f"quantity {fault.quantity!r} is not one of {', '.join((*QUANTITIES, *PARTS))}, "
            "nor parts joined by '+'"
        )
    if len(set(parts)) < len(parts):
        return f"{fault.quantity}: a part fails together only with other parts"
    if fault.unit not in UNITS and not servos:
        return f"unit {fault.unit!r} is not one of {', '.join(UNITS)}"
    if fault.kind not in KINDS:
        return f"kind {fault.kind!r} is not one of {', '.join(KINDS)}"
    if parts and len(servos) != len(parts):
        if len(parts) == 1:
            return f"{fault.quantity} is driven by a servo (servo1 to servo16), not {fault.unit}"
        return (
            f"{fault.quantity}: each part is driven by a servo of its own, the servos joined by "
            f"'+' as the parts are (servo4+servo5), not {fault.unit}"
        )
    if len(set(servos)) < len(servos):
        return f"{fault.unit}: parts failing together are driven by different servos"
    if servos and not parts:
        return f"{fault.unit} drives a part ({', '.join(PARTS)}), not {fault.quantity}"
    allowed = UNITS_OF_QUANTITY.get(fault.quantity)
    if allowed is not None and fault.unit not in allowed:
        units = f" ({' or '.join(allowed)})" if len(allowed) > 1 else ""
        return f"{fault.quantity} is carried by the {allowed[0]} unit{units}, not {fault.unit}"
    if allowed is None and not parts and fault.unit not in IMU_UNITS:
        return f"{fault.quantity} is carried by an IMU ({', '.join(IMU_UNITS)}), not {fault.unit}"
    numbers = {"size": fault.size, "start_s": fault.start_s}
    if fault.end_s is not None:
        numbers["end_s"] = fault.end_s
    for name, value in numbers.items():
        if not isinstance(value, int | float) or not math.isfinite(value):
            return f"{name} must be a finite number, got {value!r}"
    if fault.start_s < 0:
        return f"start_s must be >= 0, got {fault.start_s}"
    if fault.end_s is not None and fault.end_s <= fault.start_s:
        return f"end_s ({fault.end_s}) must come after start_s ({fault.start_s})"
    if fault.kind == "noise" and fault.size < 0:
        return f"a noise std cannot be negative, got {fault.size}"
    low, high = SERVO_OUTPUT_US
    if parts and fault.kind == "at" and not low <= fault.size <= high:
        return (
            f"a servo output reads {low:g} to {high:g} us, not {fault.size:g} "
            f"(at:{fault.quantity}=1500 is neutral, ALFA's stuck at zero)"
        )
    return None


# -- the .tlog's records --------------------------------------------------------------------
@dataclass(frozen=True)
class _Record:
    stamp_us: int
    start: int  # offset of the frame (after the 8-byte stamp)
    end: int  # one past the frame's last byte
    msg_id: int


def _records(data: bytes) -> Iterator[_Record]:
    """The well-formed ``[stamp][frame]`` records, as the replay frames them; the bytes between
    them are copied unchanged."""
    return (_Record(*span) for span in tlog_spans(data))


# -- converting a field to SI and back --------------------------------------------------------
@dataclass(frozen=True)
class _Field:
    """One field the fault changes, with its conversion to the fault's SI quantity and back."""

    message: str
    name: str
    to_si: Callable[[float], float]
    from_si: Callable[[float], float]


def _gyro(message: str, quantity: str) -> _Field:
    return _Field(message, GYRO_FIELDS[quantity], lambda v: v * 1e-3, lambda si: si * 1e3)


def _airspeed() -> _Field:
    """VFR_HUD.airspeed as it is (a pitot cannot read a negative airspeed, so a falling or
    noisy value stops at 0)."""
    return _Field("VFR_HUD", "airspeed", lambda v: v, lambda si: max(si, 0.0))


def _pitot(hpa_per_v2: float) -> tuple[_Field, _Field]:
    """The airspeed (:func:`_airspeed`) and press_diff through ``dp = k V^2``."""
    airspeed = _airspeed()
    pressure = _Field(
        "SCALED_PRESSURE",
        "press_diff",
        lambda dp: math.sqrt(max(dp, 0.0) / hpa_per_v2),
        lambda si: hpa_per_v2 * max(si, 0.0) ** 2,
    )
    return airspeed, pressure


def pressure_altitude(press_hpa: float) -> float:
    """The standard atmosphere's altitude (m) of a static pressure (hPa)."""
    return ISA_HEIGHT_M * (1.0 - (max(press_hpa, 0.0) / SEA_LEVEL_HPA) ** ISA_EXPONENT)


def altitude_pressure(altitude_m: float) -> float:
    """The inverse of :func:`pressure_altitude` (0 hPa above the model's top)."""
    ratio = max(1.0 - altitude_m / ISA_HEIGHT_M, 0.0)
    return SEA_LEVEL_HPA * ratio ** (1.0 / ISA_EXPONENT)


def _baro() -> _Field:
    return _Field("SCALED_PRESSURE", "press_abs", pressure_altitude, altitude_pressure)


def _servo(unit: str) -> _Field:
    """A servo's output (us), as it is."""
    return _Field(SERVO_MESSAGE, f"{unit}_raw", lambda v: v, lambda si: si)


# -- one frame --------------------------------------------------------------------------------
def _coerce(value: float, field_type: str) -> float | int:
    """A value as the field's wire type holds it: integers rounded and saturated."""
    if field_type in _INT_RANGES:
        low, high = _INT_RANGES[field_type]
        return int(min(max(round(value), low), high))
    return float(np.float32(value)) if field_type == "float" else float(value)


def repack(frame: bytes, cls: Any, values: dict[str, float]) -> bytes:
    """``frame`` with ``values`` written into its payload: header (but for the MAVLink 2
    length byte), version, sequence and ids kept, CRC computed over it with ``cls.crc_extra``.

    A MAVLink 2 payload keeps the sender's trailing-zero truncation: if the original was
    truncated the new one is too; one sent at full length stays at full length."""
    v2 = frame[0] == _STX_V2
    header_len = 10 if v2 else 6
    if v2 and frame[2] & _SIGNED:
        raise LogFaultError(f"{cls.msgname}: a signed frame cannot be re-signed without its key")
    length = frame[1]
    payload = frame[header_len : header_len + length]
    unpacker = cls.unpacker
    fields = list(unpacker.unpack(payload.ljust(unpacker.size, b"\0")[: unpacker.size]))
    for name, value in values.items():
        index = cls.ordered_fieldnames.index(name)
        fields[index] = _coerce(value, cls.fieldtypes[cls.fieldnames.index(name)])
    full = unpacker.pack(*fields)
    if v2:
        truncated = length < unpacker.size or payload[-1:] != b"\0"
        new_len = max(1, len(full.rstrip(b"\0"))) if truncated else length
    else:
        if full[length:].strip(b"\0"):
            raise LogFaultError(f"{cls.msgname}: the field lies outside a short MAVLink 1 frame")
        new_len = length
    header = bytearray(frame[:header_len])
    header[1] = new_len
    body = bytes(header) + full[:new_len]
    checksum = sys.modules[cls.__module__].x25crc(body[1:])  # the dialect's own CRC
    checksum.accumulate(bytes([cls.crc_extra]))
    return body + struct.pack("<H", checksum.crc)


# -- the whole log ---------------------------------------------------------------------------
def write_fault(src: Path, dst: Path, fault: LogFault) -> dict[str, int]:
    """Copy the .tlog ``src`` to ``dst`` with ``fault`` written into its frames.

    Returns the frames changed per message (every message the unit carries, 0 where the
    window held none). Frames of that message whose CRC fails are left as they were.
    Raises LogFaultError if ``src`` holds no frame of the unit's message(s).
    """
    from fdi_service.mavlink import dialect

    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise LogFaultError(f"{src}: no such file")
    if src.resolve() == dst.resolve():
        raise LogFaultError(f"{dst}: the copy must not overwrite its source")
    data = src.read_bytes()
    records = list(_records(data))
    if not records:
        raise LogFaultError(f"{src}: no .tlog record found")
    module = dialect.load()
    mav = module.MAVLink(None)
    first_us = records[0].stamp_us
    by_id: dict[int, list[_Field]] = {}  # a message's fields (two servos of one message)
    for field in _fields(fault, data, records, module, first_us):
        by_id.setdefault(getattr(module, f"MAVLINK_MSG_ID_{field.message}"), []).append(field)
    counts = {fields[0].message: 0 for fields in by_id.values()}
    present = dict.fromkeys(counts, False)
    rng = np.random.default_rng(fault.seed)
    held: dict[tuple[str, str], float] = {}
    reported = _ReportedNoise(fault.kind == "noise" and fault.unit == "pitot")
    out, copied = [], 0
    for record in records:
        fields = by_id.get(record.msg_id)
        if fields is None:
            continue
        message = fields[0].message
        present[message] = True
        time_s = (record.stamp_us - first_us) * 1e-6
        if not fault.active(time_s):
            continue
        frame = data[record.start : record.end]
        try:
            msg = mav.decode(bytearray(frame))
        except module.MAVError:
            continue  # a damaged frame: left as it was
        values = {}
        for field in fields:
            true_si = field.to_si(float(getattr(msg, field.name)))
            stuck_at = held.setdefault((message, field.name), true_si)
            value = reported.value(field, true_si, rng, fault.size)
            if value is None:
                value = _faulty(fault, true_si, time_s, stuck_at, rng, field)
            values[field.name] = value
        new = repack(frame, type(msg), values)
        for field in fields:
            _check(mav, new, field, values[field.name], type(msg))
        out += [data[copied : record.start], new]
        copied = record.end
        counts[message] += 1
    missing = [m for m, seen in present.items() if not seen]
    if missing:
        raise LogFaultError(f"{src}: no {' or '.join(missing)} frame: the log lacks {fault.unit}")
    out.append(data[copied:])
    dst.write_bytes(b"".join(out))
    return counts


class _ReportedNoise:
    """A noisy pitot, as an autopilot reports it: a draw for each pressure frame, and VFR_HUD
    the true airspeed plus those draws low-passed (REPORTED_LOW_PASS a pressure frame)."""

    def __init__(self, on: bool) -> None:
        self.on = on
        self.filtered = 0.0  # the reported part of the noise so far (m/s)

    def value(self, field: _Field, true_si: float, rng: Any, std: float) -> float | None:
        """The frame's new raw value; None where the fault is written as any other."""
        if not self.on:
            return None
        if field.message == "VFR_HUD":
            return field.from_si(true_si + self.filtered)
        draw = float(rng.normal(0.0, std))
        self.filtered = low_pass(self.filtered, draw, REPORTED_LOW_PASS)  # the pair's own filter
        return field.from_si(true_si + draw)


def _faulty(
    fault: LogFault, true_si: float, time_s: float, held: float, rng: Any, field: _Field
) -> float:
    """The field's new raw value (in the message's units) at ``time_s``."""
    if fault.kind == "zero":
        return 0.0
    if fault.kind == "bias":
        si = true_si + fault.size
    elif fault.kind == "drift":
        si = true_si + fault.size * (time_s - fault.start_s)
    elif fault.kind == "stuck":
        si = held
    elif fault.kind == "at":
        si = fault.size
    else:
        si = true_si + float(rng.normal(0.0, fault.size))
    return field.from_si(si)


def _check(mav: Any, frame: bytes, field: _Field, value: float, cls: Any) -> None:
    """The re-packed frame decodes (its CRC checks) to the value written."""
    msg = mav.decode(bytearray(frame))
    expected = _coerce(value, cls.fieldtypes[cls.fieldnames.index(field.name)])
    read = getattr(msg, field.name)
    if read != expected:
        raise LogFaultError(
            f"{field.message}.{field.name}: wrote {expected} but the frame reads back {read}"
        )


def _fields(
    fault: LogFault, data: bytes, records: list[_Record], module: Any, first_us: int
) -> tuple[_Field, ...]:
    if fault.unit in IMU_UNITS:
        return (_gyro(fault.unit, fault.quantity),)
    if fault.unit == "baro":
        return (_baro(),)
    if servos := servos_of(fault.unit):
        return tuple(_servo(servo) for servo in servos)
    if fault.unit == "VFR_HUD":  # the autopilot's airspeed alone, its pitot pressure as it was
        return (_airspeed(),)
    return _pitot(_pitot_ratio(data, records, module, (fault.start_s * 1e6) + first_us))


def _pitot_ratio(data: bytes, records: list[_Record], module: Any, before_us: float) -> float:
    """k in ``press_diff [hPa] = k airspeed^2``: the median over the log's SCALED_PRESSURE
    frames before ``before_us`` paired with the latest VFR_HUD airspeed above 5 m/s (the
    whole log if the part before has too few), else ArduPilot's default ratio."""
    mav = module.MAVLink(None)
    hud, pressure = module.MAVLINK_MSG_ID_VFR_HUD, module.MAVLINK_MSG_ID_SCALED_PRESSURE
    early: list[float] = []
    late: list[float] = []
    airspeed = math.nan
    for record in records:
        msg_id = record.msg_id
        if msg_id not in (hud, pressure):
            continue
        try:
            msg = mav.decode(bytearray(data[record.start : record.end]))
        except module.MAVError:
            continue
        if msg_id == hud:
            airspeed = float(msg.airspeed)
        elif airspeed > RATIO_FIT_MIN_AIRSPEED and msg.press_diff > 0:
            pick = early if record.stamp_us < before_us else late
            pick.append(float(msg.press_diff) / airspeed**2)
    ratios = early if len(early) >= RATIO_FIT_MIN_PAIRS else early + late
    if len(ratios) >= RATIO_FIT_MIN_PAIRS:
        return float(np.median(ratios))
    return 1.0 / (ARSPD_RATIO_DEFAULT * 100.0)


# -- is the unit working? --------------------------------------------------------------------
PITOT_DEAD_AIRSPEED = 1.0  # m/s: a flying aircraft's pitot reads more than this
PITOT_DEAD_SHARE = 0.5  # of the frames before the fault


def unit_messages(unit: str) -> tuple[str, ...]:
    """The messages a unit's readings come in."""
    if unit in IMU_UNITS or unit == "VFR_HUD":
        return (unit,)
    if servos_of(unit):
        return (SERVO_MESSAGE,)
    return ("VFR_HUD", "SCALED_PRESSURE") if unit == "pitot" else ("SCALED_PRESSURE",)


def unit_problem(src: Path, unit: str, until_s: float) -> str | None:
    """Why ``unit`` cannot carry a fault in the log ``src`` (absent, or reading 0 through the
    part before ``until_s``), or None. A fault written into a dead unit measures nothing."""
    from fdi_service.mavlink import dialect

    data = Path(src).read_bytes()
    records = list(_records(data))
    if not records:
        return "no .tlog record"
    module = dialect.load()
    mav = module.MAVLink(None)
    wanted = {getattr(module, f"MAVLINK_MSG_ID_{m}"): m for m in unit_messages(unit)}
    seen: dict[str, list[Any]] = {m: [] for m in wanted.values()}
    for record in records:
        message = wanted.get(record.msg_id)
        if message is None or (record.stamp_us - records[0].stamp_us) * 1e-6 >= until_s:
            continue
        try:
            seen[message].append(mav.decode(bytearray(data[record.start : record.end])))
        except module.MAVError:
            continue
    missing = [m for m, msgs in seen.items() if not msgs]
    if missing:
        return f"no {' or '.join(missing)} frame before {until_s:.1f} s"
    return _dead_reading(unit, seen, until_s)


def _dead_reading(unit: str, seen: dict[str, list[Any]], until_s: float) -> str | None:
    if unit in AIRSPEED_UNITS:
        low = sum(m.airspeed < PITOT_DEAD_AIRSPEED for m in seen["VFR_HUD"])
        if low > PITOT_DEAD_SHARE * len(seen["VFR_HUD"]):
            return (
                f"the pitot reads 0: VFR_HUD.airspeed under {PITOT_DEAD_AIRSPEED:g} m/s in "
                f"{low} of {len(seen['VFR_HUD'])} frames before {until_s:.1f} s"
            )
        return None
    if unit == "baro":
        if all(m.press_abs <= 0 for m in seen["SCALED_PRESSURE"]):
            return "the barometer reads 0 hPa"
        return None
    servos = servos_of(unit)
    for servo in servos:
        if all(getattr(m, f"{servo}_raw") == 0 for m in seen[SERVO_MESSAGE]):
            return f"the {servo} output reads 0: it drives nothing"
    if servos:
        return None
    if all(m.xgyro == m.ygyro == m.zgyro == 0 for m in seen[unit]):
        return f"the {unit} gyros read 0"
    return None


def messages_in(src: Path) -> set[str]:
    """The names of the messages the .tlog ``src`` holds (of the dialect's, by id)."""
    from fdi_service.mavlink import dialect

    module = dialect.load()
    data = Path(src).read_bytes()
    ids = {record.msg_id for record in _records(data)}
    return {module.mavlink_map[i].msgname for i in ids if i in module.mavlink_map}


def log_duration_s(src: Path) -> float:
    """Seconds from the log's first record to its last."""
    records = list(_records(Path(src).read_bytes()))
    return (records[-1].stamp_us - records[0].stamp_us) * 1e-6 if records else 0.0


# -- naming: did the monitor name the fault right? ---------------------------------------------
QUANTITY_WORDS = {
    "gyro_p": {"p"},
    "gyro_q": {"q"},
    "gyro_r": {"r"},
    "airspeed": {"airspeed"},
    "baro_alt": {"alt", "altitude", "baro", "h"},
}
IMU_NUMBER = {"RAW_IMU": 1, "SCALED_IMU": 1, "SCALED_IMU2": 2, "SCALED_IMU3": 3}
AIRSPEED_UNIT_WORDS = {"pitot", "gps", "wind", "synthetic"}
ALTITUDE_UNIT_WORDS = {"baro", "barometer", "gps"}


def named_right(fault: LogFault, fault_class: str | None, name: str | None) -> bool:
    """The monitor's name for a finding fits the fault written: class sensor, the quantity's
    word ("q", "airspeed", "altitude") and, where the name says which unit, that unit
    ("gyro q, IMU 2"; "airspeed (pitot)"; "baro altitude"). A name with no unit word (the
    monitor reads one unit of each quantity) is judged on the quantity alone. A servo's fault
    is named right as an actuator fault of its part alone; of parts failing together, as one
    of them (or several: a row counts them named right once each is, :func:`all_parts_named_s`)."""
    parts = parts_of(fault.quantity)
    if parts:
        named = set((name or "").split("+"))
        return fault_class == "actuator" and named <= set(parts)
    if fault_class != "sensor" or not name:
        return False
    words = re.findall(r"[a-z]+|\d+", name.lower())
    if not QUANTITY_WORDS[fault.quantity] & set(words):
        return False
    if fault.unit in IMU_UNITS:
        named = {int(b) for a, b in itertools.pairwise(words) if a == "imu" and b.isdigit()}
        named |= {1} if "raw" in words else set()
        return not named or named == {IMU_NUMBER[fault.unit]}
    airspeed = fault.unit in AIRSPEED_UNITS  # the autopilot's airspeed is the pitot's
    units = (AIRSPEED_UNIT_WORDS if airspeed else ALTITUDE_UNIT_WORDS) & set(words)
    wanted = {"pitot"} if airspeed else {"baro", "barometer"}
    return units <= wanted


# -- scoring a replay of a faulty log ----------------------------------------------------------
WINDOW_S = {"gyro": 2.0, "airspeed": 3.0, "baro_alt": 5.0, "part": 5.0}  # the targets' windows
LONG_WINDOW_S = 5.0
CLEAR_WINDOW_S = 5.0
ALARM_EVENTS = ("detected", "isolated")


def window_s(fault: LogFault) -> float:
    if parts_of(fault.quantity):
        return WINDOW_S["part"]
    return WINDOW_S["gyro" if fault.quantity.startswith("gyro") else fault.quantity]


#: The response model's state of each quantity whose estimate is compared with the fault-free
#: run's (the baro altitude is not a state of it).
ESTIMATED_STATE = {"gyro_p": "p", "gyro_q": "q", "gyro_r": "r", "airspeed": "airspeed"}

Estimates = dict[float, tuple[np.ndarray, np.ndarray]]  # step time -> (x(k/k), its std)


def estimates_of(result_steps: list[Any], origin_s: float | None) -> Estimates:
    """The monitor's estimate at each step of a replay, by the step's time in the report's
    terms (from ``origin_s``); steps without one left out."""
    out: Estimates = {}
    origin = origin_s or 0.0
    for monitor_step in result_steps:
        estimate, std = monitor_step.step.estimate, monitor_step.step.estimate_std
        if estimate is not None and std is not None:
            out[round(monitor_step.time_s - origin, 3)] = (estimate, std)
    return out


def estimate_kept(
    faulty: Estimates, fault_free: Estimates, state: int, start_s: float, end_s: float
) -> float | None:
    """The share of the steps in [start_s, end_s) whose estimate of ``state`` is within 2 of
    its own sigmas of the fault-free run's (None: no step to compare)."""
    kept = [
        abs(faulty[t][0][state] - fault_free[t][0][state]) < 2.0 * faulty[t][1][state]
        for t in faulty
        if start_s <= t < end_s and t in fault_free
    ]
    return round(float(sum(kept)) / len(kept), 3) if kept else None


def score_replay(
    fault: LogFault,
    events: list[dict[str, Any]],
    baseline: list[dict[str, Any]],
    failure_onset_s: float | None,
    kept: Callable[[float, float], float | None] | None = None,
    around_failure: bool = False,
) -> dict[str, Any]:
    """One faulty replay's events (``time_s`` from the log's first frame) against the fault:
    the first alarm at or after its start, the first name given within the long window, a
    false alarm before it, whether the fault-free replay also alarmed in that window, the
    clearing after ``end_s`` and a real failure still found after the fault. A fault that
    starts before the real failure's onset is scored up to it (an alarm after the onset is
    that failure's); one that starts after it, or is written ``around_failure`` (at a time
    from its onset, before or after), on the events that are not the failure's own
    (:func:`_of_the_failure`). ``kept(start, end)``, if given, says how much of that span the
    monitor's estimate of the quantity stayed with the fault-free run's: scored from the
    naming to the fault's end."""
    start, everything = fault.start_s, events
    after = failure_onset_s is not None and (around_failure or start >= failure_onset_s)
    until = failure_onset_s if failure_onset_s is not None and not after else math.inf
    if after:
        events = [e for e in events if not _of_the_failure(e, failure_onset_s)]
        baseline = [e for e in baseline if not _of_the_failure(e, failure_onset_s)]
    alarms = [e for e in events if e["type"] in ALARM_EVENTS]
    first = next((e for e in alarms if start <= e["time_s"] < until), None)
    delay = None if first is None else round(first["time_s"] - start, 3)
    named = next(
        (
            e
            for e in events
            if e["type"] == "isolated" and start <= e["time_s"] <= start + LONG_WINDOW_S
        ),
        None,
    )
    window = window_s(fault)
    first_right = named is not None and named_right(fault, named["fault_class"], named["channel"])
    every_named = all_parts_named_s(fault, events, until)
    return {
        "fault": fault.describe(),
        "kind": fault.kind,
        "quantity": fault.quantity,
        "unit": fault.unit,
        "size": fault.size,
        "start_s": round(start, 2),
        "false_alarm": any(e["time_s"] < start for e in alarms),
        "delay_s": delay,
        "window_s": window,
        "detected_in_window": delay is not None and delay <= window,
        "detected_in_5s": delay is not None and delay <= LONG_WINDOW_S,
        "named_as": None if named is None else f"{named['fault_class']} {named['channel']}",
        "named_right": first_right and every_named is not None and every_named <= LONG_WINDOW_S,
        "all_parts_named_s": every_named if len(parts_of(fault.quantity)) > 1 else None,
        "baseline_alarm": any(
            e["type"] in ALARM_EVENTS and start <= e["time_s"] <= start + LONG_WINDOW_S
            for e in baseline
        ),
        "cleared_in_5s": _cleared(fault, events),
        "raised_again": _raised_again(fault, events, until),
        **_during_fault(fault, events, delay, until),
        "others_named": _others_named(fault, events, until),
        "failure_found_5s": _failure_found(everything, failure_onset_s),
        "estimate_kept": _estimate_kept(fault, named, kept, until),
    }


def all_parts_named_s(fault: LogFault, events: list[dict[str, Any]], until: float) -> float | None:
    """Seconds from the fault's start until each of its parts had been named right (parts
    failing together are named in turn; any other fault: its first right naming), before
    ``until``; None where one never was."""
    parts = parts_of(fault.quantity)
    wanted = set(parts) if parts else {fault.quantity}
    first: dict[str, float] = {}
    for e in events:
        if not (e["type"] == "isolated" and fault.start_s <= e["time_s"] < until):
            continue
        if named_right(fault, e["fault_class"], e["channel"]):
            for part in (e["channel"] or "").split("+") if parts else (fault.quantity,):
                first.setdefault(part, e["time_s"])
    if set(first) != wanted:
        return None
    return round(max(first.values()) - fault.start_s, 3)


def _of_the_failure(event: dict[str, Any], onset: float) -> bool:
    """An event of the real failure: raised from its onset on, and not a sensor's."""
    return event["time_s"] >= onset and event.get("fault_class") != "sensor"


def _during_fault(
    fault: LogFault, events: list[dict[str, Any]], delay: float | None, until: float
) -> dict[str, bool]:
    """Whether the fault was found, and named right, at any time while it lasted (before
    ``end_s`` and any real failure): a slow drift may be found only after the 5-s window."""
    end = min(until, math.inf if fault.end_s is None else fault.end_s)
    named = next(
        (e for e in events if e["type"] == "isolated" and fault.start_s <= e["time_s"] < end),
        None,
    )
    return {
        "found_during_fault": delay is not None and fault.start_s + delay < end,
        "named_during_fault": named is not None
        and named_right(fault, named["fault_class"], named["channel"])
        and all_parts_named_s(fault, events, end) is not None,
    }


def _others_named(fault: LogFault, events: list[dict[str, Any]], until: float) -> list[str]:
    """What else was named while the fault lasted (before ``end_s`` and any real failure),
    once each in the order first named: a part or unit that is not the fault's."""
    end = min(until, math.inf if fault.end_s is None else fault.end_s)
    names = [
        f"{e['fault_class']} {e['channel']}"
        for e in events
        if e["type"] == "isolated"
        and fault.start_s <= e["time_s"] < end
        and not named_right(fault, e["fault_class"], e["channel"])
    ]
    return list(dict.fromkeys(names))


def _estimate_kept(
    fault: LogFault,
    named: dict[str, Any] | None,
    kept: Callable[[float, float], float | None] | None,
    until: float,
) -> float | None:
    if kept is None or named is None:
        return None
    end = min(until, math.inf if fault.end_s is None else fault.end_s)
    return kept(named["time_s"], end)


def _cleared(fault: LogFault, events: list[dict[str, Any]]) -> bool | None:
    if fault.end_s is None:
        return None
    end = fault.end_s
    return any(
        e["type"] == "cleared" and end <= e["time_s"] <= end + CLEAR_WINDOW_S for e in events
    )


def _raised_again(fault: LogFault, events: list[dict[str, Any]], until: float) -> bool | None:
    """Whether an alarm follows the fault's clearing within CLEAR_WINDOW_S (before any real
    failure): a monitor that clears and raises the same fault again flaps (None: no clearing
    after the sensor came right)."""
    if fault.end_s is None:
        return None
    end = fault.end_s
    cleared = next((e["time_s"] for e in events if e["type"] == "cleared" and e["time_s"] >= end),
                   None)  # fmt: skip
    if cleared is None:
        return None
    return any(
        e["type"] in ALARM_EVENTS
        and cleared < e["time_s"] <= cleared + CLEAR_WINDOW_S
        and e["time_s"] < until
        for e in events
    )


def _failure_found(events: list[dict[str, Any]], onset: float | None) -> bool | None:
    """An actuator named within 5 s of the real failure's onset (None: no failure)."""
    if onset is None:
        return None
    return any(
        e["type"] == "isolated"
        and e["fault_class"] == "actuator"
        and onset <= e["time_s"] <= onset + LONG_WINDOW_S
        for e in events
    )


# -- the measure over a folder of flights -------------------------------------------------------
@dataclass(frozen=True)
class FaultSpec:
    """A fault to write into every flight; ``unit`` None is the quantity's own unit (for a
    gyro: each IMU the log has, one that reads nothing then skipped with its reason; for a
    part: the servo that drives it in the airframe's map, none where the map has none; for
    parts failing together, each one's)."""

    kind: str
    quantity: str
    size: float
    unit: str | None = None

    def units(self, src: Path, servos: dict[str, int] | None = None) -> tuple[str, ...]:
        """The units to write the fault into; ``servos``: the servo that drives each part."""
        if self.unit is not None:
            return (self.unit,)
        parts = parts_of(self.quantity)
        if parts:
            each = [(servos or {}).get(part) for part in parts]
            return () if None in each else ("+".join(f"servo{servo}" for servo in each),)
        if self.quantity in UNIT_OF_QUANTITY:
            return (UNIT_OF_QUANTITY[self.quantity],)
        present = messages_in(src)
        return tuple(u for u in IMU_UNITS if u in present) or IMU_UNITS  # none: each skipped


DEFAULT_FAULTS = (
    FaultSpec("bias", "gyro_p", 0.05),
    FaultSpec("bias", "gyro_q", 0.05),
    FaultSpec("bias", "gyro_r", 0.05),
    FaultSpec("stuck", "airspeed", 0.0),
    FaultSpec("zero", "airspeed", 0.0),
    FaultSpec("drift", "airspeed", -1.0),
    FaultSpec("drift", "baro_alt", 0.5),
)


def parse_faults(text: str | None) -> tuple[FaultSpec, ...]:
    """``KIND:QUANTITY[@UNIT][=SIZE],...``, e.g. ``bias:gyro_q@SCALED_IMU2=0.05,stuck:airspeed``
    (no unit: the quantity's own, each IMU for a gyro; no size: 0); parts joined by ``+``
    fail together (``at:rudder+aileron_left=1500``)."""
    if not text:
        return DEFAULT_FAULTS
    specs = []
    for item in text.split(","):
        head, _, size = item.strip().partition("=")
        kind, colon, target = head.partition(":")
        quantity, _, unit = target.partition("@")
        try:
            value = float(size) if size else 0.0
        except ValueError:
            raise LogFaultError(f"--faults {item!r}: SIZE must be a number") from None
        if not colon:
            raise LogFaultError(f"--faults {item!r}: expected KIND:QUANTITY[@UNIT][=SIZE]")
        quantity, unit = ("+".join(w.strip() for w in part.split("+")) for part in (quantity, unit))
        spec = FaultSpec(kind.strip(), quantity, value, unit or None)
        try:  # checked as a fault on some unit of the quantity, the one not given said nowhere
            LogFault(spec.quantity, spec.unit or _some_unit(spec.quantity), spec.kind, value, 0.0)
        except LogFaultError as exc:
            raise LogFaultError(f"--faults {item.strip()!r}: {exc.problem}") from None
        specs.append(spec)
    return tuple(specs)


def _some_unit(quantity: str) -> str:
    parts = parts_of(quantity)
    if parts:
        return "+".join(SERVO_UNITS[: len(parts)])
    return UNIT_OF_QUANTITY.get(quantity, IMU_UNITS[0])


NO_FAILURE = "no failure to follow"  # a flight's skip, faults after the real failure


def fault_start_s(
    truth: dict[str, Any], duration_s: float, after_failure_s: float | None = None
) -> float:
    """Half-way through the nominal part: to the failure's onset, else the whole flight; or
    ``after_failure_s`` after the failure's onset (before it if negative)."""
    onset = truth.get("failure_start_s")
    if after_failure_s is not None and onset:
        return float(onset) + after_failure_s
    return float(onset) / 2.0 if onset else duration_s / 2.0


def fault_starts(
    truth: dict[str, Any],
    duration_s: float,
    armed_s: float,
    after_failure_s: float | None = None,
    every_s: float | None = None,
) -> list[float]:
    """Where a fault begins in a flight: once (:func:`fault_start_s`), or with ``every_s`` at
    every ``every_s`` of the nominal part from ``every_s`` after the tests arm (``armed_s`` into
    the log) to LONG_WINDOW_S before the part's end (none in a part too short for one)."""
    if every_s is None:
        return [fault_start_s(truth, duration_s, after_failure_s)]
    end = truth.get("failure_start_s") or duration_s
    count = math.floor((end - LONG_WINDOW_S - armed_s) / every_s + 1e-9)
    return [armed_s + k * every_s for k in range(1, count + 1)]


def score_flight(
    index: int,
    src: Path,
    truth: dict[str, Any],
    doc: dict[str, Any],
    config: dict[str, Any],
    specs: tuple[FaultSpec, ...],
    fault_duration_s: float | None,
    work: Path,
    after_failure_s: float | None = None,
    every_s: float | None = None,
) -> list[dict[str, Any]]:
    """Every fault of ``specs`` written into ``src`` in turn and replayed with the airframe
    ``doc`` (identified without this flight), as ``fdi-service replay --airframe``: from
    half-way through the nominal part, or ``after_failure_s`` after the real failure's onset
    (before it if negative; a flight without one is skipped), or from each of the starts
    every ``every_s`` (:func:`fault_starts`), a replay each."""
    from fdi_service.airframes import load_airframe
    from fdi_service.config import with_airframe
    from fdi_service.identification.airframe_file import to_toml
    from fdi_service.replay import replay_log

    onset = truth.get("failure_start_s") or None
    servos = {part: int(servo) for servo, part in doc.get("servos", {}).items()}
    if after_failure_s is not None and onset is None:
        return _all_skipped(src, specs, servos, NO_FAILURE)
    armed_s = float(doc.get("command_path", {}).get("startup_s", 0.0))
    starts = fault_starts(truth, log_duration_s(src), armed_s, after_failure_s, every_s)
    if not starts:
        return _all_skipped(src, specs, servos, "the nominal part is too short for a start")
    if starts[0] < 0:
        return _all_skipped(src, specs, servos, f"the failure comes {onset:g} s into the log")
    around = after_failure_s is not None  # scored on the events that are not the failure's
    airframe = work / f"fold-{index}.toml"
    airframe.write_text(to_toml(doc))
    config = with_airframe(config, str(airframe))
    response = load_airframe(str(airframe)).command_path.response
    states = () if response is None else response.states
    free_steps: list[Any] = []
    fault_free = replay_log(src, config, on_step=free_steps.append)
    baseline = fault_free.report["events"]
    free_estimates = estimates_of(free_steps, fault_free.origin_s)
    faulty = work / f"faulty-{index}{src.suffix}"
    rows = []
    for spec in specs:
        units = spec.units(src, servos)  # a gyro's reads the log for the IMUs it holds
        if not units:
            unmapped = [p for p in parts_of(spec.quantity) if p not in servos]
            rows.append(_skipped(src, spec, "-", f"the airframe maps no servo to {unmapped[0]}"))
        for unit in units:
            problem = unit_problem(src, unit, starts[0])
            if problem:
                rows.append(_skipped(src, spec, unit, problem))
                continue
            for start in starts:
                end = None if fault_duration_s is None else start + fault_duration_s
                fault = LogFault(spec.quantity, unit, spec.kind, spec.size, start, end)
                write_fault(src, faulty, fault)
                steps: list[Any] = []
                result = replay_log(faulty, config, on_step=steps.append)
                estimates = estimates_of(steps, result.origin_s)
                kept = _kept_for(spec.quantity, states, estimates, free_estimates)
                events = result.report["events"]
                scored = score_replay(fault, events, baseline, onset, kept, around)
                rows.append({"log": src.name, **scored})
    faulty.unlink(missing_ok=True)
    return rows


def _all_skipped(
    src: Path, specs: tuple[FaultSpec, ...], servos: dict[str, int], why: str
) -> list[dict[str, Any]]:
    """A row for each fault of ``specs`` not written into ``src``, with why."""
    return [_skipped(src, spec, unit, why) for spec in specs for unit in spec.units(src, servos)]


def _skipped(src: Path, spec: FaultSpec, unit: str, why: str) -> dict[str, Any]:
    """The row of a fault not written into ``src``, with why."""
    return {"log": src.name, "kind": spec.kind, "quantity": spec.quantity, "unit": unit,
            "size": spec.size, "skipped": why}  # fmt: skip


def _kept_for(
    quantity: str, states: tuple[str, ...], faulty: Estimates, fault_free: Estimates
) -> Callable[[float, float], float | None] | None:
    state = ESTIMATED_STATE.get(quantity)
    if state not in states:
        return None
    index = states.index(state)
    return lambda start, end: estimate_kept(faulty, fault_free, index, start, end)


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per fault (kind, quantity, unit, size): cases scored and skipped, found within the
    window and within 5 s, named right, delays, false alarms, clearing; and a line for all the
    gyro biases together."""
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["kind"], row["quantity"], row["unit"], row["size"]), []).append(row)
    biases = [r for r in rows if r["kind"] == "bias" and r["quantity"].startswith("gyro")]
    out = [_line(key, mine) for key, mine in groups.items()]
    sizes = {r["size"] for r in biases}
    if len(groups) > 1 and biases and len(sizes) == 1:
        out.append(_line(("bias", "gyro (all)", "all IMUs", sizes.pop()), biases))
    return out


def _line(key: tuple[Any, ...], rows: list[dict[str, Any]]) -> dict[str, Any]:
    kind, quantity, unit, size = key
    scored = [r for r in rows if "skipped" not in r]
    delays = [r["delay_s"] for r in scored if r["detected_in_5s"]]
    cleared = [r["cleared_in_5s"] for r in scored if r["cleared_in_5s"] is not None]
    again = [r["raised_again"] for r in scored if r.get("raised_again") is not None]
    failures = [r["failure_found_5s"] for r in scored if r["failure_found_5s"] is not None]
    return {
        "kind": kind,
        "quantity": quantity,
        "unit": unit,
        "size": size,
        "window_s": scored[0]["window_s"] if scored else None,
        "cases": len(scored),
        "skipped": len(rows) - len(scored),
        "skip_reasons": sorted({r["skipped"].split(":")[0] for r in rows if "skipped" in r}),
        "detected_in_window": sum(r["detected_in_window"] for r in scored),
        "detected_in_5s": sum(r["detected_in_5s"] for r in scored),
        "named_right": sum(r["named_right"] for r in scored),
        "median_delay_s": round(float(np.median(delays)), 2) if delays else None,
        "found_during_fault": sum(r.get("found_during_fault", False) for r in scored),
        "named_during_fault": sum(r.get("named_during_fault", False) for r in scored),
        "others_named": sum(bool(r.get("others_named")) for r in scored),
        "median_delay_during_fault_s": _median_or_none(
            [r["delay_s"] for r in scored if r.get("found_during_fault")]
        ),
        "false_alarms_before": sum(r["false_alarm"] for r in scored),
        "baseline_alarms": sum(r["baseline_alarm"] for r in scored),
        "cleared_in_5s": f"{sum(cleared)}/{len(cleared)}" if cleared else None,
        "raised_again": f"{sum(again)}/{len(again)}" if again else None,
        "failure_found_5s": f"{sum(failures)}/{len(failures)}" if failures else None,
        "estimate_kept_median": _median_or_none(
            [r["estimate_kept"] for r in scored if r.get("estimate_kept") is not None]
        ),
    }


def _median_or_none(values: list[float]) -> float | None:
    return round(float(np.median(values)), 3) if values else None


def format_table(summary: list[dict[str, Any]]) -> str:
    """The summary as a Markdown table, a line per fault (docs/sensor-faults-on-real-flights.md
    and docs/identification.md quote its columns)."""
    head = (
        "| fault | unit | cases | skipped | found in window | in 5 s | named right | "
        "median delay s | false alarm before | fault-free run alarmed too | cleared in 5 s | "
        "raised again after it | real failure found | estimate kept (median share) | "
        "another named |"
    )
    lines = [head, "|" + "---|" * 15]
    for s in summary:
        window = "-" if s["window_s"] is None else f"{s['window_s']:g} s"
        lines.append(
            f"| {s['kind']} {s['size']:g} {s['quantity']} | {s['unit']} | {s['cases']} | "
            f"{s['skipped']} | {s['detected_in_window']} ({window}) | {s['detected_in_5s']} | "
            f"{s['named_right']} | {_dash(s['median_delay_s'])} | {s['false_alarms_before']} | "
            f"{s['baseline_alarms']} | {_dash(s['cleared_in_5s'])} | "
            f"{_dash(s.get('raised_again'))} | {_dash(s['failure_found_5s'])} | "
            f"{_dash(s.get('estimate_kept_median'))} | {s.get('others_named', 0)} |"
        )
    return "\n".join(lines)


def _dash(value: Any) -> str:
    return "-" if value is None else str(value)


def _score_fold(job: tuple[Any, ...]) -> list[dict[str, Any]]:
    """One held-out flight: identify without it (and the flights held out with it), then every
    fault (a worker's task)."""
    from fdi_service.identification.leave_one_out import fold_document

    i, fold, src, truth, inputs, options, config, specs, duration, work, after, every = job
    doc = fold_document(inputs, fold, options)
    return score_flight(i, src, truth, doc, config, specs, duration, work, after, every)


def measure(
    folder: Path,
    servos: str | None,
    specs: tuple[FaultSpec, ...],
    fault_duration_s: float | None = None,
    workers: int = 1,
    progress: Callable[[str], None] | None = None,
    by_day: bool = False,
    after_failure_s: float | None = None,
    every_s: float | None = None,
) -> list[dict[str, Any]]:
    """Each flight of ``folder`` with ground truth, against an airframe identified without
    it (``score --leave-one-out``'s folds; with ``by_day``, without any flight of its day, as
    ``score --leave-out-day``), with each fault written in from half-way through its nominal
    part (or ``after_failure_s`` after its failure's onset, or at every ``every_s`` of it:
    :func:`fault_starts`). Everything written goes to a temporary folder, removed at the end."""
    import tempfile
    from concurrent.futures import ProcessPoolExecutor

    from fdi_service.config import load_config
    from fdi_service.evaluation.scoring import find_flights
    from fdi_service.identification.identify import IdentifyOptions
    from fdi_service.identification.leave_one_out import fold_of_each, nominal_parts
    from fdi_service.identification.servo_map import parse_servo_map

    flights = find_flights(folder)
    if len(flights) < 2:
        raise LogFaultError(f"{folder}: need at least two logs with a .truth.json beside them")
    config = load_config()
    options = IdentifyOptions.from_config(config.get("identify"))
    servo_map = parse_servo_map(servos) if servos else None
    inputs = nominal_parts(flights, servo_map, options.dt)
    fold_of = fold_of_each(inputs.flights, by_day)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="log-faults-") as tmp:
        jobs = [
            (i, fold_of[i], src, truth, inputs, options, config, specs, fault_duration_s,
             Path(tmp), after_failure_s, every_s)
            for i, (src, truth) in enumerate(flights)
        ]  # fmt: skip
        if workers > 1:
            with ProcessPoolExecutor(workers) as pool:
                results = pool.map(_score_fold, jobs)
                for (_, _, src, *_rest), result in zip(jobs, results, strict=True):
                    rows += result
                    if progress:
                        progress(f"{src.name}: {len(result)} faults scored")
        else:
            for job in jobs:
                rows += _score_fold(job)
                if progress:
                    progress(f"{job[2].name}: {len(rows)} faults scored so far")
    return rows


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json
    import time

    parser = argparse.ArgumentParser(
        prog="python -m fdi_service.evaluation.log_faults",
        description="Write sensor or servo-output faults into the frames of each flight with "
        "ground truth, replay them with an airframe identified without that flight, and score "
        "the monitor.",
    )
    parser.add_argument("dir", type=Path, help="folder of .tlog files with .truth.json beside")
    parser.add_argument("--servos", help="servo map when the logs carry none")
    parser.add_argument("--faults", help="KIND:QUANTITY[@UNIT][=SIZE],... (default: the targets)")
    parser.add_argument(
        "--fault-duration", type=float, help="s the sensor stays faulty (default: to the end)"
    )
    parser.add_argument("--workers", type=int, default=1, help="processes (one per flight)")
    parser.add_argument(
        "--leave-out-day",
        action="store_true",
        help="identify without every flight of the replayed flight's day (its log's UTC date)",
    )
    parser.add_argument(
        "--after-failure",
        type=float,
        metavar="S",
        help="start each fault S s after the flight's real failure (before it if S < 0; "
        "flights without one skipped)",
    )
    parser.add_argument(
        "--every",
        type=float,
        metavar="S",
        help="write each fault at every S s of the nominal part instead, from S s after the "
        "tests arm to 5 s before the part's end (a replay each)",
    )
    parser.add_argument("--json", action="store_true", help="print rows and summary as JSON")
    args = parser.parse_args(argv)
    try:
        specs = parse_faults(args.faults)
        if args.fault_duration is not None and not args.fault_duration > 0:
            raise LogFaultError(f"--fault-duration must be > 0 s, got {args.fault_duration}")
        if args.after_failure is not None and not math.isfinite(args.after_failure):
            raise LogFaultError(f"--after-failure must be a number of s, got {args.after_failure}")
        if args.every is not None and not (math.isfinite(args.every) and args.every > 0):
            raise LogFaultError(f"--every must be > 0 s, got {args.every}")
        if args.every is not None and args.after_failure is not None:
            raise LogFaultError("--every and --after-failure each say where a fault starts: one")
        if not args.dir.is_dir():
            raise LogFaultError(f"{args.dir}: no such folder")
        started = time.monotonic()
        rows = measure(args.dir, args.servos, specs, args.fault_duration, args.workers, _say,
                       args.leave_out_day, args.after_failure, args.every)  # fmt: skip
    except (LogFaultError, ValueError) as exc:
        print(f"log_faults: {exc}", file=sys.stderr)
        return 2
    summary = summarise(rows)
    elapsed = round(time.monotonic() - started, 1)
    if args.json:
        print(json.dumps({"rows": rows, "summary": summary, "wall_s": elapsed}, indent=1))
        return 0
    print(format_table(summary))
    for line in _skips(rows):
        print(line)
    print(f"({len(rows)} faults on {len({r['log'] for r in rows})} flights in {elapsed:.0f} s)")
    return 0


def _say(text: str) -> None:
    """Progress on stderr, beside the table or the JSON on stdout."""
    print(text, file=sys.stderr, flush=True)


def _skips(rows: list[dict[str, Any]]) -> list[str]:
    """One line per flight and unit left out, with the reason."""
    seen: dict[tuple[str, str], str] = {}
    for r in rows:
        if "skipped" in r:
            seen.setdefault((r["log"], r["unit"]), r["skipped"])
    return [f"skipped {unit} on {log}: {why}" for (log, unit), why in sorted(seen.items())]


if __name__ == "__main__":
    raise SystemExit(main())

"""Sensor faults written into a .tlog's own frames, as the failing sensor would have sent them.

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
- ``baro``: ``SCALED_PRESSURE.press_abs`` (hPa), through the standard atmosphere's
  pressure-altitude relation, so that an altitude fault in metres is an exact pressure change.
  ``VFR_HUD.alt`` is left alone: in ArduPlane it is the EKF's position altitude (on the ALFA
  flights it equals GLOBAL_POSITION_INT.alt within 0.03 m while it sits 43 m from the baro's
  pressure altitude), not the barometer's own reading.

Kinds (``size`` in SI: rad/s, m/s, m): ``bias`` adds ``size``; ``drift`` adds
``size * (t - start_s)``; ``stuck`` holds the first faulty frame's true value (per message);
``zero`` writes 0 in the field; ``noise`` adds Gaussian noise of std ``size`` drawn from
``seed``. Time ``t`` is the record stamp in seconds after the log's first record.
"""

from __future__ import annotations

import math
import struct
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

QUANTITIES = ("gyro_p", "gyro_q", "gyro_r", "airspeed", "baro_alt")
IMU_UNITS = ("RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3")
UNITS = (*IMU_UNITS, "pitot", "baro")
KINDS = ("bias", "stuck", "drift", "zero", "noise")
GYRO_FIELDS = {"gyro_p": "xgyro", "gyro_q": "ygyro", "gyro_r": "zgyro"}
UNIT_OF_QUANTITY = {"airspeed": "pitot", "baro_alt": "baro"}

ARSPD_RATIO_DEFAULT = 1.9936  # ArduPilot's ARSPD_RATIO: dp [Pa] = V^2 / ratio
RATIO_FIT_MIN_AIRSPEED = 5.0  # m/s: below it the pitot reading says little about the ratio
RATIO_FIT_MIN_PAIRS = 5
SEA_LEVEL_HPA = 1013.25
ISA_HEIGHT_M = 44330.77  # h = H (1 - (p / p0)^n), the standard atmosphere's pressure altitude
ISA_EXPONENT = 0.190263

_STX_V1, _STX_V2 = 0xFE, 0xFD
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
    """A fault that cannot be written: a bad description, or a log that lacks the unit."""


@dataclass(frozen=True)
class LogFault:
    """One sensor fault to write into a log (see the module docstring for the units)."""

    quantity: str  # "gyro_p" | "gyro_q" | "gyro_r" | "airspeed" | "baro_alt"
    unit: str  # "RAW_IMU" | "SCALED_IMU" | "SCALED_IMU2" | "SCALED_IMU3" | "pitot" | "baro"
    kind: str  # "bias" | "stuck" | "drift" | "zero" | "noise"
    size: float  # SI: rad/s, m/s, m; drift: units per second; noise: std
    start_s: float  # seconds after the log's first frame
    end_s: float | None = None  # the sensor comes right again (None: to the end)
    seed: int = 0

    def __post_init__(self) -> None:
        problem = fault_problem(self)
        if problem:
            raise LogFaultError(f"{self.describe()}: {problem}")

    def describe(self) -> str:
        """'bias 0.05 on gyro_q of SCALED_IMU2 from 30 s' (for messages and tables)."""
        until = "" if self.end_s is None else f" to {self.end_s:g} s"
        return (
            f"{self.kind} {self.size:g} on {self.quantity} of {self.unit} "
            f"from {self.start_s:g} s{until}"
        )

    def active(self, time_s: float) -> bool:
        return time_s >= self.start_s and (self.end_s is None or time_s < self.end_s)


def fault_problem(fault: LogFault) -> str | None:
    """What is wrong with a fault's description, or None."""
    if fault.quantity not in QUANTITIES:
        return f"quantity {fault.quantity!r} is not one of {', '.join(QUANTITIES)}"
    if fault.unit not in UNITS:
        return f"unit {fault.unit!r} is not one of {', '.join(UNITS)}"
    if fault.kind not in KINDS:
        return f"kind {fault.kind!r} is not one of {', '.join(KINDS)}"
    wanted = UNIT_OF_QUANTITY.get(fault.quantity)
    if wanted is not None and fault.unit != wanted:
        return f"{fault.quantity} is carried by the {wanted} unit, not {fault.unit}"
    if wanted is None and fault.unit not in IMU_UNITS:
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
    return None


# -- the .tlog's records --------------------------------------------------------------------
@dataclass(frozen=True)
class _Record:
    stamp_us: int
    start: int  # offset of the frame (after the 8-byte stamp)
    end: int  # one past the frame's last byte


def _records(data: bytes) -> Iterator[_Record]:
    """The well-formed ``[stamp][frame]`` records; bytes that are no record start are passed
    over one at a time (they are copied unchanged)."""
    pos, size = 0, len(data)
    while pos + 8 + 8 <= size:
        stx, length = data[pos + 8], data[pos + 9]
        if stx == _STX_V1:
            end = pos + 8 + 8 + length
        elif stx == _STX_V2:
            end = pos + 8 + 12 + length + (13 if data[pos + 10] & _SIGNED else 0)
        else:
            pos += 1
            continue
        if end > size:
            return
        yield _Record(struct.unpack_from(">Q", data, pos)[0], pos + 8, end)
        pos = end


def _msg_id(data: bytes, record: _Record) -> int:
    if data[record.start] == _STX_V1:
        return data[record.start + 5]
    i = record.start
    return data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16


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


def _pitot(hpa_per_v2: float) -> tuple[_Field, _Field]:
    """VFR_HUD.airspeed as it is, press_diff through ``dp = k V^2`` (a pitot cannot read a
    negative airspeed, so a falling or noisy value stops at 0)."""
    airspeed = _Field("VFR_HUD", "airspeed", lambda v: v, lambda si: max(si, 0.0))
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
    fields = _fields(fault, data, records, module, first_us)
    by_id = {getattr(module, f"MAVLINK_MSG_ID_{f.message}"): f for f in fields}
    counts = dict.fromkeys((f.message for f in fields), 0)
    present = dict.fromkeys(counts, False)
    rng = np.random.default_rng(fault.seed)
    held: dict[str, float] = {}
    out, copied = [], 0
    for record in records:
        field = by_id.get(_msg_id(data, record))
        if field is None:
            continue
        present[field.message] = True
        time_s = (record.stamp_us - first_us) * 1e-6
        if not fault.active(time_s):
            continue
        frame = data[record.start : record.end]
        try:
            msg = mav.decode(bytearray(frame))
        except module.MAVError:
            continue  # a damaged frame: left as it was
        true_si = field.to_si(float(getattr(msg, field.name)))
        held.setdefault(field.message, true_si)
        value = _faulty(fault, true_si, time_s, held[field.message], rng, field)
        new = repack(frame, type(msg), {field.name: value})
        _check(mav, new, field, value, type(msg))
        out += [data[copied : record.start], new]
        copied = record.end
        counts[field.message] += 1
    missing = [m for m, seen in present.items() if not seen]
    if missing:
        raise LogFaultError(f"{src}: no {' or '.join(missing)} frame: the log lacks {fault.unit}")
    out.append(data[copied:])
    dst.write_bytes(b"".join(out))
    return counts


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
    else:
        si = true_si + float(rng.normal(0.0, fault.size))
    return field.from_si(si)


def _check(mav: Any, frame: bytes, field: _Field, value: float, cls: Any) -> None:
    """The re-packed frame decodes (its CRC checks) to the value written."""
    msg = mav.decode(bytearray(frame))
    expected = _coerce(value, cls.fieldtypes[cls.fieldnames.index(field.name)])
    if getattr(msg, field.name) != expected:
        raise AssertionError(f"{field.message}.{field.name}: wrote {expected}, read back")


def _fields(
    fault: LogFault, data: bytes, records: list[_Record], module: Any, first_us: int
) -> tuple[_Field, ...]:
    if fault.unit in IMU_UNITS:
        return (_gyro(fault.unit, fault.quantity),)
    if fault.unit == "baro":
        return (_baro(),)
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
        msg_id = _msg_id(data, record)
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

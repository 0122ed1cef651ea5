"""PX4 ULog (.ulg) replay: topics read with pyulog, yielded as message-like objects in time order.

Each topic row becomes a :class:`UlogMessage` whose ``get_type()`` is the topic name and whose
attributes are the row's fields under pyulog's names (``gyro_rad[0]``), plus what the ingest
needs and PX4 does not log directly:

* ``time_usec``: the row's ``timestamp`` (microseconds since boot), the autopilot clock;
* vehicle_attitude ``roll``, ``pitch``, ``yaw`` (rad) from the quaternion ``q[0..3]``;
* vehicle_local_position ``alt`` (m AMSL) = ``ref_alt - z``, NaN while ``z_valid`` is false;
* vehicle_local_position ``groundspeed`` = |(vx, vy)| and ``climb`` = -vz (m/s), as VFR_HUD's;
* tecs_status ``alt_error`` and ``aspd_error`` (setpoint - filtered estimate, m and m/s), as
  NAV_CONTROLLER_OUTPUT's (PX4 has none: the attitude setpoint and TECS are its demands);
* actuator_outputs ``pwm1..pwm16`` (1-based, as SERVO_OUTPUT_RAW's servoN_raw) and ``port`` =
  the topic instance (0: main outputs; the ingest uses instance 0 only).

The log's parameters are handed on in the reader's stats (``parameters``).

The readable topics are :data:`TOPICS`; the sources in ``[ingest.sources]`` choose among them.
actuator_servos and actuator_motors (PX4 1.13+) hold normalised commands, not PWM, so they are
not yet an input source; their presence is reported.
"""

from __future__ import annotations

import contextlib
import heapq
import io
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from fdi_service.logs.px4_outputs import output_names

TOPICS = (
    "vehicle_attitude",
    "sensor_combined",
    "airspeed_validated",
    "airspeed",
    "vehicle_local_position",
    "actuator_outputs",
    "actuator_servos",
    "actuator_motors",
    "vehicle_status",
    "vehicle_attitude_setpoint",
    "tecs_status",
)
ULOG_MAGIC = b"ULog\x01\x12\x35"


class UlogError(ValueError):
    """The file is not a ULog pyulog can read."""


class UlogMessage:
    """One topic row: ``get_type()`` is the topic, the fields are attributes."""

    def __init__(self, topic: str, fields: dict[str, Any]) -> None:
        self.__dict__.update(fields)
        self._topic = topic

    def get_type(self) -> str:
        return self._topic

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k != "_topic"}


def euler_from_quaternion(w: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple:
    """(roll, pitch, yaw) in rad of PX4's body-to-NED quaternion q = (w, x, y, z), ZYX order."""
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def derived_fields(topic: str, data: dict[str, np.ndarray], instance: int) -> dict[str, Any]:
    """The columns the reader adds to a topic (see the module docstring)."""
    extra: dict[str, Any] = {"time_usec": data["timestamp"]}
    if topic == "vehicle_attitude" and "q[0]" in data:
        extra["roll"], extra["pitch"], extra["yaw"] = euler_from_quaternion(
            *(data[f"q[{i}]"].astype(float) for i in range(4))
        )
    elif topic == "vehicle_local_position":
        extra.update(_local_position_fields(data))
    elif topic == "tecs_status":
        extra.update(_tecs_errors(data))
    elif topic == "actuator_outputs":
        for i in range(16):
            if f"output[{i}]" in data:
                extra[f"pwm{i + 1}"] = data[f"output[{i}]"].astype(float)
        extra["port"] = np.full(len(data["timestamp"]), instance)
    return extra


def _local_position_fields(data: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    extra = {}
    if "z" in data and "ref_alt" in data:
        alt = data["ref_alt"].astype(float) - data["z"].astype(float)
        valid = data.get("z_valid")
        extra["alt"] = alt if valid is None else np.where(valid.astype(bool), alt, math.nan)
    if "vx" in data and "vy" in data:
        extra["groundspeed"] = np.hypot(data["vx"].astype(float), data["vy"].astype(float))
    if "vz" in data:
        extra["climb"] = -data["vz"].astype(float)  # NED: z is down
    return extra


def _tecs_errors(data: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    pairs = {"alt_error": ("altitude_sp", "altitude_filtered"),
             "aspd_error": ("true_airspeed_sp", "true_airspeed_filtered")}  # fmt: skip
    return {
        name: data[sp].astype(float) - data[estimate].astype(float)
        for name, (sp, estimate) in pairs.items()
        if sp in data and estimate in data
    }


def _rows(topic: str, data: dict[str, np.ndarray], instance: int) -> Iterator[tuple]:
    columns = {**data, **derived_fields(topic, data, instance)}
    names = list(columns)
    values = [columns[name].tolist() for name in names]
    for i, stamp in enumerate(columns["timestamp"].tolist()):
        yield stamp, instance, topic, i, dict(zip(names, (v[i] for v in values), strict=True))


def open_ulog(path: Path, topics: frozenset[str]) -> tuple[Any, list[str]]:
    """The parsed log and what pyulog printed about it (it reports damage on stdout)."""
    from pyulog import ULog

    with path.open("rb") as fh:
        if fh.read(len(ULOG_MAGIC)) != ULOG_MAGIC:
            raise UlogError(f"{path}: not a ULog file (no 'ULog' header)")
    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed):
            log = ULog(str(path), message_name_filter_list=sorted(topics))
    except Exception as exc:  # pyulog raises assorted errors on damaged files
        raise UlogError(f"{path}: not a readable ULog ({type(exc).__name__}: {exc})") from exc
    return log, [line for line in printed.getvalue().splitlines() if line.strip()]


def read_ulog(
    path: Path, wanted: frozenset[str], reader_stats: dict[str, Any]
) -> Iterator[tuple[float, UlogMessage, float]]:
    """(time since boot in s, message, fraction done) for every row of the wanted topics."""
    topics = frozenset(TOPICS) & (wanted | {"vehicle_status"})
    log, warnings = open_ulog(path, topics)
    datasets = [d for d in log.data_list if len(d.data.get("timestamp", ())) > 0]
    total = max(1, sum(len(d.data["timestamp"]) for d in datasets))
    names, source = output_names(log.initial_parameters)
    reader_stats["first_time_s"] = log.start_timestamp * 1e-6
    reader_stats["parameters"] = dict(log.initial_parameters)
    stamps = [d.data["timestamp"] for d in datasets if d.name in wanted]
    reader_stats["reader"] = {
        "format": "ulog",
        "log_span_s": round((log.last_timestamp - log.start_timestamp) * 1e-6, 3),
        "data_span_s": _span(stamps, log.start_timestamp),
        "system": log.msg_info_dict.get("sys_name"),
        "hardware": log.msg_info_dict.get("ver_hw"),
        "topics": {f"{d.name}.{d.multi_id}": len(d.data["timestamp"]) for d in datasets},
        "dropouts": len(log.dropouts),
        "warnings": warnings[:10],
        "output_names": names,
        "output_names_source": source,
        "vehicle": _vehicle(datasets),
    }
    merged = heapq.merge(*(_rows(d.name, d.data, d.multi_id) for d in datasets))
    for done, (stamp, _instance, topic, _row, fields) in enumerate(merged, start=1):
        if topic in wanted:
            yield stamp * 1e-6, UlogMessage(topic, fields), done / total


def _span(stamps: list[np.ndarray], start_us: int) -> list[float] | None:
    """[first, last] time (s after the log's start) of the rows the monitor reads."""
    if not stamps:
        return None
    first = min(int(s[0]) for s in stamps)
    last = max(int(s[-1]) for s in stamps)
    return [round((first - start_us) * 1e-6, 3), round((last - start_us) * 1e-6, 3)]


def _vehicle(datasets: list[Any]) -> dict[str, Any]:
    status = next((d for d in datasets if d.name == "vehicle_status"), None)
    if status is None:
        return {}
    keep = ("vehicle_type", "is_vtol", "system_id", "component_id")
    return {k: int(status.data[k][0]) for k in keep if k in status.data}

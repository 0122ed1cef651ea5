"""Read a log into :class:`FlightArrays` on the grid (the shell of the identification).

The messages come from the log readers the replay driver uses too (fdi_service.ingest.readers),
so identification and replay read a log the same way; the grid is :class:`SignalGrid`, as online.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from fdi_service.identification.command_path import FlightArrays
from fdi_service.identification.servo_map import ServoMap
from fdi_service.identification.signals import SERVO_MESSAGES, SignalGrid

PARAMETER_MESSAGES = {"PARAM_VALUE": ("param_id", "param_value"), "PARM": ("Name", "Value")}


class LogError(ValueError):
    """A log that cannot be used for identification; the message says what is missing."""


def parameter(msg: Any, kind: str) -> tuple[str, float]:
    """(name, value) of a PARAM_VALUE or PARM message (names may come as NUL-padded bytes)."""
    name_field, value_field = PARAMETER_MESSAGES[kind]
    name = getattr(msg, name_field, "")
    name = name.decode(errors="replace") if isinstance(name, bytes) else str(name)
    try:
        value = float(getattr(msg, value_field, math.nan))
    except (TypeError, ValueError):
        value = math.nan
    return name.rstrip("\x00").strip(), value


@dataclass
class _Collector:
    """Stands where the replay driver expects a monitor: says what to decode, counts frames."""

    wanted: frozenset[str]
    frames: int = 0
    bad_frames: int = 0

    @property
    def wanted_messages(self) -> frozenset[str]:
        return self.wanted

    def note_frames(self, frames: int = 0, bad_frames: int = 0) -> None:
        self.frames += frames
        self.bad_frames += bad_frames


@dataclass
class LogContents:
    path: Path
    sha256: str
    duration_s: float
    parameters: dict[str, float]
    steps: list[Any] = field(default_factory=list)  # GridStep
    names: tuple[str, ...] = ()
    servos_seen: frozenset[int] = frozenset()
    start_s: float = math.nan  # the first message's time on the log's own clock


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def read_log(
    path: Path,
    signals: Mapping[str, Sequence[str]],
    servos: Sequence[int],
    dt: float,
    extra_signals: Mapping[str, Sequence[str]] | None = None,
) -> LogContents:
    """Every step of the log on the grid, and its parameters (for the servo map);
    ``extra_signals`` are columns that do not move the grid's clock (the redundant units)."""
    from fdi_service.ingest.readers import READERS, ReplayError, log_kind

    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    grid = SignalGrid(signals, servos, dt, extra_signals=extra_signals)
    wanted = grid.wanted_messages | frozenset(PARAMETER_MESSAGES)
    collector = _Collector(wanted)
    stats: dict[str, Any] = {}
    parameters: dict[str, float] = {}
    steps, first, last, servos_seen = [], None, None, set()
    try:
        reader = READERS[log_kind(path)]  # tlog, DataFlash or PX4 ULog, as replay reads them
        for time_s, msg, _fraction in reader(path, collector, stats):
            first = stats.get("first_time_s", time_s) if first is None else first
            last = time_s
            kind = msg.get_type()
            if kind in PARAMETER_MESSAGES:
                name, value = parameter(msg, kind)
                parameters[name] = value
                continue
            if kind in SERVO_MESSAGES:
                servos_seen.add(kind)
            steps.extend(grid.feed(msg, time_s))
    except ReplayError as exc:
        raise LogError(str(exc)) from exc
    steps.extend(grid.flush())
    parameters = {**stats.get("parameters", {}), **parameters}  # a ULog's, else the messages'
    origin = first or 0.0
    steps = [replace(step, time_s=step.time_s - origin) for step in steps]  # from the first frame
    duration = 0.0 if first is None else max(0.0, last - first)
    return LogContents(
        path=path,
        sha256=sha256_of(path),
        duration_s=duration,
        parameters=parameters,
        steps=steps,
        names=grid.names,
        servos_seen=frozenset(servos_seen),
        start_s=math.nan if first is None else float(first),
    )


def flight_arrays(contents: LogContents, servo_map: ServoMap, name: str) -> FlightArrays:
    """Grid steps -> arrays by signal and by command-path channel (elevons split)."""
    if not contents.steps:
        raise LogError(f"{contents.path.name}: no MAVLink, DataFlash or ULog data on the grid")
    values = np.vstack([s.values for s in contents.steps])
    fresh = np.vstack([s.fresh for s in contents.steps])
    time_s = np.array([s.time_s for s in contents.steps])
    column = {n: i for i, n in enumerate(contents.names)}
    signals = {n: values[:, i] for n, i in column.items() if not n.startswith("servo")}
    pwm = {s: values[:, column[f"servo{s}"]] for s in servo_map.servos}
    pwm_fresh = {s: fresh[:, column[f"servo{s}"]] for s in servo_map.servos}
    outputs: dict[str, np.ndarray] = servo_map.channel_values(pwm)  # every step at once
    fresh_out: dict[str, np.ndarray] = {}
    for channel in outputs:
        servos = [s for s in servo_map.servos if channel in servo_map.channels_of(s)]
        fresh_out[channel] = np.logical_or.reduce([pwm_fresh[s] for s in servos])
    for signal in signals:  # the response test takes a measurement in the step it arrived only
        fresh_out[signal] = fresh[:, column[signal]]
    return FlightArrays(
        name=name,
        time_s=time_s,
        signals=signals,
        outputs=outputs,
        fresh=fresh_out,
        use=np.ones(len(time_s), dtype=bool),
        start_s=contents.start_s,
    )

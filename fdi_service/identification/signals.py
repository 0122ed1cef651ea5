"""Named signals on the monitor's clock: decoded messages in, one row of values per step out.

Sans-I/O: the caller hands over decoded messages (pymavlink MAVLink or DataFlash objects) with
the time it received them; nothing here reads a clock or a file. The identification and the
online monitor of an identified airframe use the same grid, so what is fitted is what flies.
The grid's time line runs at the autopilot's pace (:class:`StreamPace`): a stream faster or
slower than real time is the same flight to it.

A signal is ``name = "MESSAGE.field"`` (optionally ``*factor``); several sources may be listed,
best first: the best one the log sends is used, and where it stops sending (longer than its
value is held, below) the next one that still sends, until a better one sends again (an IMU that
drops out in flight leaves its rates to the other, not the signal absent). A DataFlash message
that logs several units under one type with an instance field (ArduPilot's IMU, GPS, BARO, ARSP:
the field the format's units mark ``#``) is read one instance at a time: ``"IMU[1].GyrY"`` is
the second IMU, and a plain ``"IMU.GyrY"`` the first (instance 0), never the instances mixed in
one column. MAVLink's HIGHRES_IMU and RAW_IMU carry their IMU in an ``id`` field (numbered from
0 for IMU 1), read likewise: ``"HIGHRES_IMU[1].ygyro"`` is the one with id 1. The instance field
is the one the ingest knows (``fdi_service.ingest.fields.InstanceReader``), read among the
message's own fields only: every pymavlink message class also has an ``id``, its message id.
Values are held (zero-order hold) for at most ``stale_s``, or ``STALE_PERIODS`` of the signal's
own interval where it comes slower (a 1 Hz HEARTBEAT's mode is not absent because one heartbeat
was lost); after that the signal is NaN (absent), never an old value passed off as new.
``fresh`` marks the steps in which a signal's message arrived: the servo outputs are tested only
in their own fresh steps (a held PWM is not a new observation of the actuator). The signal
``LOST_SERVO_SAMPLE`` is 1 in a step whose servo message came after one that was lost, told by
the autopilot's own time stamp (``time_usec``): an interval over LOST_INTERVAL_FACTOR times the
median of the recent ones (ALFA: 330 ms at an uneven 3 Hz, jitter up to 0.5 s, two intervals
0.56 to 0.8 s), which the receive cadence cannot tell from jitter. A flag in error only keeps
one repeat out of a frozen run.
Messages are accepted only from the autopilot's ``system_id``/``component_id``.
"""

from __future__ import annotations

import math
import statistics
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fdi_service.estimation.command_path import LOST_SERVO_SAMPLE
from fdi_service.ingest.config import IngestConfig
from fdi_service.ingest.fields import SERVO_FIELDS, InstanceReader, clock_stamp_s, servo_value

#: Message names an unstamped field may come from and the factor to SI, for signals the
#: identification uses by default. Raw NAV_CONTROLLER_OUTPUT units are kept (the fit learns
#: the scale), so a firmware that sends centidegrees instead of degrees still identifies.
DEFAULT_SIGNALS: dict[str, tuple[str, ...]] = {
    "roll": ("ATTITUDE.roll", "ATT.Roll*0.0174532925", "vehicle_attitude.roll"),
    "pitch": ("ATTITUDE.pitch", "ATT.Pitch*0.0174532925", "vehicle_attitude.pitch"),
    "p": ("SCALED_IMU2.xgyro*0.001", "SCALED_IMU.xgyro*0.001", "ATTITUDE.rollspeed", "IMU.GyrX",
          "sensor_combined.gyro_rad[0]"),
    "q": ("SCALED_IMU2.ygyro*0.001", "SCALED_IMU.ygyro*0.001", "ATTITUDE.pitchspeed", "IMU.GyrY",
          "sensor_combined.gyro_rad[1]"),
    "r": ("SCALED_IMU2.zgyro*0.001", "SCALED_IMU.zgyro*0.001", "ATTITUDE.yawspeed", "IMU.GyrZ",
          "sensor_combined.gyro_rad[2]"),
    "airspeed": ("VFR_HUD.airspeed", "ARSP.Airspeed", "airspeed_validated.true_airspeed_m_s"),
    "groundspeed": ("VFR_HUD.groundspeed", "GPS.Spd", "vehicle_local_position.groundspeed"),
    "climb": ("VFR_HUD.climb", "GLOBAL_POSITION_INT.vz*-0.01", "vehicle_local_position.climb"),
    # PX4 ULog: the attitude setpoint (rad, given in NAV_CONTROLLER_OUTPUT's degrees) and TECS
    "nav_roll": ("NAV_CONTROLLER_OUTPUT.nav_roll", "NTUN.NavRoll",
                 "vehicle_attitude_setpoint.roll_body*57.2957795"),
    "nav_pitch": ("NAV_CONTROLLER_OUTPUT.nav_pitch", "NTUN.NavPitch",
                  "vehicle_attitude_setpoint.pitch_body*57.2957795"),
    "aspd_error": ("NAV_CONTROLLER_OUTPUT.aspd_error", "NTUN.AspdErr", "tecs_status.aspd_error"),
    "alt_error": ("NAV_CONTROLLER_OUTPUT.alt_error", "NTUN.AltErr", "tecs_status.alt_error"),
    "mode": ("HEARTBEAT.custom_mode", "MODE.ModeNum", "vehicle_status.nav_state"),
}  # fmt: skip

SERVO_MESSAGES = SERVO_FIELDS  # the monitor's table: what is fitted is what flies
#: The autopilot's time stamp of each servo message (us), per message kind.
SERVO_STAMPS = {"SERVO_OUTPUT_RAW": "time_usec", "RCOU": "TimeUS", "actuator_outputs": "timestamp",
                "ACTUATOR_OUTPUT_STATUS": "time_usec"}  # fmt: skip
LOST_INTERVAL_FACTOR = 1.5
#: m/s: over this ground or air speed the aircraft is taken as flying (identify's default
#: ``min_groundspeed``, and what the monitor takes for flight)
IN_FLIGHT_SPEED = 5.0
_STAMP_HISTORY = 21  # recent servo intervals the median is taken over
_HEARTBEAT_AUTOPILOT_INVALID = 8  # MAV_AUTOPILOT_INVALID: a ground station's heartbeat


@dataclass(frozen=True)
class Source:
    message: str
    field: str
    scale: float
    instance: int = 0  # of a message type with an instance field (DataFlash IMU[1]); else unused


def parse_source(text: str) -> Source:
    """``"MSG.field"``, ``"MSG[i].field"`` (instance ``i``) or either ``*factor``; ValueError
    naming what is wrong."""
    spec, _, factor = text.partition("*")
    message, dot, field = spec.strip().partition(".")
    if not (dot and message and field):
        raise ValueError(f"signal source {text!r} must be 'MESSAGE.field' or 'MESSAGE.field*k'")
    instance = 0
    if message.endswith("]"):
        message, _, number = message[:-1].partition("[")
        if not (message and number.isdigit()):
            raise ValueError(
                f"signal source {text!r}: an instance is written 'MESSAGE[n].field', n >= 0"
            )
        instance = int(number)
    try:
        scale = float(factor) if factor else 1.0
    except ValueError as exc:
        raise ValueError(f"signal source {text!r}: factor {factor!r} is not a number") from exc
    if not math.isfinite(scale) or scale == 0.0:
        raise ValueError(f"signal source {text!r}: factor must be finite and non-zero")
    return Source(message, field, scale, instance)


def message_instance(msg: Any) -> int | None:
    """The instance of a DataFlash message whose type logs several units (its format's
    instance field, e.g. IMU's ``I``); None for a message without one (MAVLink, ULog, older
    DataFlash types such as IMU2)."""
    name = getattr(getattr(msg, "fmt", None), "instance_field", None)
    if name is None:
        return None
    try:
        return int(getattr(msg, name))
    except (AttributeError, TypeError, ValueError):
        return None


@dataclass(frozen=True)
class GridStep:
    """One step of the grid: ``values`` in the order of ``SignalGrid.names`` (NaN = absent)."""

    index: int
    time_s: float  # the step's end on the grid's time line (StreamPace)
    values: np.ndarray
    fresh: np.ndarray  # bool, a sample of the signal arrived within this step
    restart: str | None = None  # "reboot" or "gap": the first step after one (tests start again)


STALE_PERIODS = 3.0  # a signal holds over two lost samples in a row, not three
_INTERVAL_WEIGHT = 0.1  # running mean of each signal's arrival interval


PACE_WINDOW_S = 1.0  # of arrivals held while the stream's pace is first measured
REAL_TIME_TOLERANCE = 0.2  # a measured pace this close to 1 is real time
PACE_LIMITS = (0.05, 100.0)  # a pace beyond these: the stamps do not tell the time


class StreamPace:
    """The grid's time line: the arrival times of a real-time stream, the autopilot's stamps
    of any other.

    A stream arrives at the flight's own pace (live, or a log replayed by its stamps), or
    faster or slower (a simulator run faster than real time, a log streamed at 10x). Its pace
    is the autopilot's time elapsed (the latest boot stamp) over the arrival time elapsed,
    first measured over the first ``PACE_WINDOW_S`` of arrivals (``settled`` from then on: the
    grid holds those messages until then, and places them as the pace found says), then over
    all the arrivals since the stream last changed between real time and not.

    Within ``REAL_TIME_TOLERANCE`` of 1 the stream is real time and keeps its arrival times
    exactly, whatever the clocks' drift (the first second of the ALFA logs measures 0.93 to
    1.07): on the ALFA logs the messages arrive more evenly than they are stamped, and a 10 Hz
    stream binned by its stamps falls twice into some 0.1 s steps and into none of the next.
    Any other stream is placed on its stamps (the anchor keeps the time line continuous), and
    a message without one (VFR_HUD) at the latest stamped time, as the RAKF's samples are:
    arrival jitter scaled by a pace of 10 would move a sample by half a step. A reboot (a stamp
    going back by more than ``reboot_backstep_s``) starts the measurement again and re-anchors.
    Sans-I/O: no clock is read.
    """

    def __init__(self, reboot_backstep_s: float = IngestConfig.reboot_backstep_s) -> None:
        self.reboot_backstep_s = float(reboot_backstep_s)
        self.pace = 1.0  # measured (1.0 while real time)
        self.settled = False
        self._reference: tuple[float, float] | None = None  # (arrival, time line), real time
        self._anchor: float | None = None  # time line - boot stamp, off real time
        self._placed = math.nan  # the time line's latest time, of the latest message placed
        self._placed_arrival = math.nan  # that message's arrival
        self._since: tuple[float, float] | None = None  # (arrival, boot) the pace is measured from
        self._boot: float | None = None  # the latest boot stamp
        self._latest_arrival = math.nan  # the arrival of that stamp's message
        self.reboots = 0  # boot stamps seen going back by more than reboot_backstep_s

    @property
    def real_time(self) -> bool:
        return self.pace == 1.0

    def observe(self, msg: Any, message: str, time_s: float) -> None:
        """A message received at ``time_s``: its boot stamp, if any, measures the pace."""
        if self._reference is None:
            self._reference = (time_s, time_s)
        stamp = clock_stamp_s(msg, message)
        if stamp is not None:
            self._measure(stamp, time_s)
        if not self.settled and time_s - self._reference[0] >= PACE_WINDOW_S:
            self.settle()

    def settle(self) -> None:
        """The first pace, measured over the arrivals so far (1 without two stamps apart)."""
        if not self.settled and self._since is not None and self._boot is not None:
            arrival, boot = self._since
            if self._latest_arrival > arrival:
                self.pace = self._pace((self._boot - boot) / (self._latest_arrival - arrival))
        self.settled = True

    def place(self, msg: Any, message: str, time_s: float) -> float:
        """The time line's time of ``msg``, received at ``time_s`` (once settled)."""
        if self.real_time:
            arrival, placed = self._reference or (time_s, time_s)  # set by the first observe
            return self._note(placed + (time_s - arrival), time_s)
        stamp = clock_stamp_s(msg, message)
        if stamp is None:  # at the latest stamped time (the arrival before any stamp)
            return time_s if math.isnan(self._placed) else self._placed
        if self._anchor is None:  # the first stamp off real time
            self._anchor = (time_s if math.isnan(self._placed) else self._placed) - stamp
        elif self._anchor + stamp < self._placed - self.reboot_backstep_s:
            # a reboot: the time line goes on across the silence, as long as it was at this pace
            silence = self.pace * max(0.0, time_s - self._placed_arrival)
            self._anchor = self._placed + silence - stamp
        placed = self._anchor + stamp
        if math.isnan(self._placed) or placed >= self._placed:
            self._note(placed, time_s)
        return placed

    def _note(self, placed: float, time_s: float) -> float:
        """The latest time on the time line, and when it arrived."""
        self._placed, self._placed_arrival = placed, time_s
        return placed

    @staticmethod
    def _pace(measured: float) -> float:
        """1 for real time, and for stamps that do not tell the time (stopped, or running
        beyond PACE_LIMITS of the arrivals: the arrival times are all there is)."""
        low, high = PACE_LIMITS
        if abs(measured - 1.0) <= REAL_TIME_TOLERANCE or not low <= measured <= high:
            return 1.0
        return measured

    def _measure(self, stamp: float, time_s: float) -> None:
        if self._boot is not None and stamp < self._boot - self.reboot_backstep_s:
            self._since, self._boot = None, None  # a reboot: measure again from here
            self.reboots += 1
        if self._boot is None or stamp > self._boot:
            self._boot = stamp
        self._latest_arrival = time_s
        if self._since is None:
            self._since = (time_s, self._boot)
            return
        arrival, boot = self._since
        if not self.settled or time_s - arrival < PACE_WINDOW_S:
            return
        pace = self._pace((self._boot - boot) / (time_s - arrival))
        if (pace == 1.0) == self.real_time:
            self.pace = pace  # the measurement settles; the time line is kept as it is
            return
        if pace == 1.0:  # back to real time: the arrivals go on from the latest time
            self._reference = (time_s, self._placed)
        else:  # off real time: the stamps go on from the latest time
            self._anchor = None if math.isnan(self._placed) else self._placed - self._boot
        self.pace = pace
        self._since = (time_s, self._boot)  # measured afresh from here


class SignalGrid:
    """Feed decoded messages in arrival order; get closed :class:`GridStep` s back."""

    def __init__(
        self,
        signals: Mapping[str, Sequence[str]],
        servos: Sequence[int],
        dt: float,
        stale_s: float = 1.0,
        system_id: int = 1,
        component_id: int = 1,
        max_gap_s: float = IngestConfig.max_gap_s,  # [ingest] owns it, as for the RAKF's samples
        reboot_backstep_s: float = IngestConfig.reboot_backstep_s,
        extra_signals: Mapping[str, Sequence[str]] | None = None,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.dt, self.stale_s = float(dt), float(stale_s)
        self.system_id, self.component_id = system_id, component_id
        self.servos = tuple(int(s) for s in servos)
        self._sources: dict[str, list[tuple[int, int, Source]]] = {}
        extra = {k: v for k, v in (extra_signals or {}).items() if k not in signals}
        # the grid's clock starts at the first message of the signals or servos proper, so
        # that extra columns (the redundant units) leave every other column as it was
        self._clock_messages = {parse_source(t).message for v in signals.values() for t in v}
        self._clock_messages |= set(SERVO_MESSAGES)
        signals = {**signals, **extra}
        self._texts = {name: tuple(texts) for name, texts in signals.items()}
        for column, (_name, texts) in enumerate(signals.items()):
            for rank, text in enumerate(texts):
                source = parse_source(text)
                self._sources.setdefault(source.message, []).append((column, rank, source))
        self._wanted = frozenset(self._sources) | frozenset(SERVO_MESSAGES)
        self.names = (*signals, LOST_SERVO_SAMPLE, *(f"servo{s}" for s in self.servos))
        self._lost_column = len(signals)
        self._servo_column = len(signals) + 1
        self._servo_stamp = math.nan  # the autopilot's time of the last servo message, us
        self._servo_intervals: list[float] = []
        # per signal, in lists: each message updates a few of them, one at a time, which a
        # list does several times faster than an array; a closed step takes them as arrays
        n = len(self.names)
        self._value = [math.nan] * n
        self._seen = [-math.inf] * n  # caller time of each signal's last sample
        self._interval = [math.nan] * n  # running mean of its arrival intervals, s
        self._hold = [self.stale_s] * n  # how long each signal's value is held, s
        self._rank = [1 << 30] * n  # rank of the source each signal is read from
        self._fresh = [False] * n
        self._next: int | None = None
        self._origin: float | None = None
        self._mavlink_instance = InstanceReader()  # a MAVLink message's own instance field
        self._max_gap_steps = max(1, round(max_gap_s / self.dt))
        self.counts: Counter[str] = Counter()
        self._time = StreamPace(reboot_backstep_s)
        self._held: list[tuple[Any, str, float]] = []  # while the pace is first measured
        self._restart: str | None = None  # what the next step closed follows, if anything
        self._rebooted = False  # the message being placed showed the autopilot rebooted

    @property
    def wanted_messages(self) -> frozenset[str]:
        return self._wanted

    @property
    def pace(self) -> float:
        """The stream's pace on the autopilot's clock (1.0: real time; StreamPace)."""
        return self._time.pace

    def source_read(self, name: str) -> str | None:
        """The source a signal is read from: the best of its sources that is sending (the grid
        takes a better one from its first sample on, a worse one once the better stops); None
        before any."""
        if name not in self._texts:
            return None
        texts, rank = self._texts[name], self._rank[self.names.index(name)]
        return texts[rank] if rank < len(texts) else None  # the rank of none yet is out of range

    def feed(self, msg: Any, time_s: float) -> list[GridStep]:
        """One decoded message received at ``time_s`` (the caller's clock, which StreamPace
        places on the grid's time line); returns the steps it closed."""
        message = msg.get_type()
        if message not in self._wanted:
            return []
        if not self._from_autopilot(msg, message):
            self.counts["foreign_ids"] += 1
            return []
        reboots = self._time.reboots
        self._time.observe(msg, message, time_s)
        if self._time.reboots != reboots:
            self.counts["reboots"] += 1
            self._rebooted = True  # for the step this message falls in (see _place)
        if not self._time.settled:  # held until the stream's pace is known
            self._held.append((msg, message, time_s))
            return []
        out = self._release() if self._held else []
        return out + self._place(msg, message, self._time.place(msg, message, time_s))

    def _release(self) -> list[GridStep]:
        """The messages held while the pace was measured, placed as it says."""
        held, self._held = self._held, []
        place = self._time.place
        return [
            s for msg, message, t in held for s in self._place(msg, message, place(msg, message, t))
        ]

    def _place(self, msg: Any, message: str, time_s: float) -> list[GridStep]:
        """A message at ``time_s`` on the grid's time line; the steps it closed."""
        if self._origin is None:
            if message not in self._clock_messages:
                return []  # an extra column's message before the grid's clock has started
            self._origin = time_s  # the grid starts at the first sample, live or in a log
        index = math.floor((time_s - self._origin) / self.dt + 1e-9)
        out: list[GridStep] = []
        if self._next is None:
            self._next = index
        elif index < self._next:
            self.counts["late"] += 1
            index = self._next  # a late sample counts in the open step
        if index - self._next > self._max_gap_steps:
            self.counts["gaps"] += 1  # a hole in the log: no steps are invented across it
            out.append(self._close())
            self._next = index
            self._restart = "gap"  # the first step after the hole
        while self._next < index:
            out.append(self._close())
        if self._rebooted:  # the steps before this message's are closed: its own is the first
            self._restart, self._rebooted = "reboot", False
        self._collect(msg, message, time_s)
        return out

    def flush(self) -> list[GridStep]:
        """Close the open step (end of a log), the messages still held placed first."""
        self._time.settle()
        out = self._release()
        return out if self._next is None else [*out, self._close()]

    # ------------------------------------------------------------------ inner
    def _from_autopilot(self, msg: Any, message: str) -> bool:
        get_sys = getattr(msg, "get_srcSystem", None)
        if get_sys is None:  # DataFlash: one vehicle per log
            return True
        if message == "HEARTBEAT" and getattr(msg, "autopilot", 0) == _HEARTBEAT_AUTOPILOT_INVALID:
            return False
        ids_ok = self.system_id in (0, get_sys())
        return ids_ok and self.component_id in (0, msg.get_srcComponent())

    def _instance(self, msg: Any, message: str) -> int:
        """Which unit of its type ``msg`` is: a DataFlash instance field's value, a MAVLink
        message's own instance field's (its ``id``); 0 without either."""
        instance = message_instance(msg)
        if instance is not None or not hasattr(msg, "get_srcSystem"):
            return instance or 0  # DataFlash (or a ULog record): its format says
        value = self._mavlink_instance(msg, message)
        return 0 if value is None else value

    def _collect(self, msg: Any, message: str, time_s: float) -> None:
        sources = self._sources.get(message, ())
        instance = self._instance(msg, message) if sources else 0
        best, seen, hold = self._rank, self._seen, self._hold
        for column, rank, source in sources:
            if rank > best[column] and time_s - seen[column] <= hold[column]:
                continue  # a better source of this signal is in the log, and still sending
            if instance != source.instance:
                continue  # another unit logged under the same message type (no field: 0)
            try:
                value = float(getattr(msg, source.field)) * source.scale
            except (AttributeError, TypeError, ValueError):
                self.counts["no_field"] += 1
                continue
            if not math.isfinite(value):
                self.counts["non_finite"] += 1
                continue
            best[column] = rank
            self._store(column, value, time_s)
        if message in SERVO_MESSAGES and getattr(msg, "port", 0) in (0, None):
            self._servo_stamp_seen(getattr(msg, SERVO_STAMPS[message], None), time_s)
            for offset, servo in enumerate(self.servos):
                value = servo_value(msg, message, servo)
                # 0 and 65535 mean "output disabled": absent, not a deflection
                if isinstance(value, int | float) and 500 <= value <= 2500:
                    self._store(self._servo_column + offset, float(value), time_s)
                else:
                    self.counts["bad_pwm"] += 1

    def _servo_stamp_seen(self, stamp: Any, time_s: float) -> None:
        """LOST_SERVO_SAMPLE for this step: the interval since the last servo message's stamp
        against the median of the recent regular ones (a lost sample's is not one of them)."""
        try:
            stamp = float(stamp)
        except (TypeError, ValueError):
            return
        interval = stamp - self._servo_stamp
        self._servo_stamp = stamp
        if not interval > 0:  # the first, a reboot or a repeat: nothing to compare
            return
        recent = self._servo_intervals
        lost = len(recent) >= 5 and interval > LOST_INTERVAL_FACTOR * statistics.median(recent)
        if lost:
            self._store(self._lost_column, 1.0, time_s)
            return
        recent.append(interval)
        if len(recent) > _STAMP_HISTORY:
            recent.pop(0)

    def _store(self, column: int, value: float, time_s: float) -> None:
        gap = time_s - self._seen[column]
        if 0.0 < gap < math.inf and not self._fresh[column]:  # one interval per step at most
            mean = self._interval[column]
            mean = gap if math.isnan(mean) else mean + _INTERVAL_WEIGHT * (gap - mean)
            self._interval[column] = mean
            self._hold[column] = max(self.stale_s, STALE_PERIODS * mean)
        self._value[column] = value
        self._seen[column] = time_s
        self._fresh[column] = True

    def _close(self) -> GridStep:
        index = self._next
        # the step closes at its end: all its samples are in
        time_s = self._origin + (index + 1) * self.dt
        n = len(self.names)  # the lists as arrays by fromiter: np.array is slower on lists
        seen, hold = np.fromiter(self._seen, float, n), np.fromiter(self._hold, float, n)
        held = time_s - seen <= hold + 1e-9
        values = np.where(held, np.fromiter(self._value, float, n), math.nan)
        values[self._lost_column] = float(self._fresh[self._lost_column])  # this step's only
        step = GridStep(index, time_s, values, np.fromiter(self._fresh, bool, n), self._restart)
        self._restart = None
        self._fresh = [False] * len(self._fresh)
        self._next = index + 1
        self.counts["steps"] += 1
        return step

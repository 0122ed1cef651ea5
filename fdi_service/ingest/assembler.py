"""The sample assembler: asynchronous MAVLink/DataFlash messages -> one (z, u) pair per model step.

Sans-I/O: the caller hands over decoded messages with the time it received them; nothing here
reads a clock, a socket or a file.

Resampling. Steps sit on the autopilot's clock (time since boot, from ``time_boot_ms``,
``time_usec`` or ``TimeUS``) at t_j = j * dt; a sample stamped t belongs to step
round(t / dt). A step closes when data for a later step arrives (or on :meth:`flush`); with
``close_early`` (the live service) as soon as nothing still to come can change it (see
:meth:`_final`), up to one step sooner, with the same sample. Within a
step each quantity reads its best *live* source (config order; a source is live while its
stream is not stale), taking the sample nearest to t_j. A lower source is a failover, not a
filler: while the preferred stream is alive, a step it has no sample for is NaN rather than
mixed from another sensor (whose datum or rate may differ). Nothing is held, so the filter uses
only the rows it has. Messages without a boot stamp (VFR_HUD) are placed at the latest autopilot
time seen, so they never close a step themselves.

Controls. A servo output is a command the actuator holds until the next one, so the last
SERVO_OUTPUT_RAW is held (zero-order hold) for at most ``control_hold_s``; after that the
control is unknown (NaN) and the supervisor refuses the step.

Bad input is counted, never fatal: messages from other ids, duplicate or out-of-order stamps,
samples for steps that have already closed, NaN or out-of-range fields, GPS-derived values
before a fix, a stream's time going back by more than ``reboot_backstep_s`` (an autopilot
reboot or clock reset) and gaps longer than ``max_gap_s`` (the next sample starts a new segment,
flagged ``restart``).

The caller's clock (``time_s``, receive or log time) is tied to the autopilot clock by the
least-delayed message: offset = min(time_s - stamp), allowed to creep up by 1 ms/s so that
clock drift between the two is followed.
"""

from __future__ import annotations

import math
import types
from collections import Counter, deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fdi_service.ingest.config import IngestConfig
from fdi_service.ingest.fields import (
    FIX_FIELDS,
    QUANTITIES,
    InstanceReader,
    Source,
    boot_stamp_s,
    servo_field,
    servo_value_of,
    stamp_wraps,
    unwrap_stamp,
)
from fdi_service.model.linear_model import LinearModel
from fdi_service.model.observables import (
    Observables,
    inputs_from_controls,
    measurement_from_observables,
    scalar_measurement,
)

_EARLY_MEMORY = 16  # steps closed early that a sample arriving after its step is checked against


@dataclass(frozen=True)
class Sample:
    """One model step assembled from the messages stamped inside it."""

    index: int  # grid index on the autopilot clock: round(boot time / dt)
    boot_time_s: float  # index * dt, autopilot time since boot
    time_s: float  # the same instant on the caller's clock (the time_s given to feed)
    measurement: np.ndarray  # z (N,) perturbations; NaN where a channel had no fresh sample
    control: np.ndarray  # u (p,) perturbations commanded at this step, applied until the next
    missing: tuple[str, ...]  # measurement channels without a fresh sample
    stale: tuple[str, ...]  # channels whose source streams have stopped (dropped)
    control_age_s: float  # age of the held servo command (0 = fresh this step, inf = none)
    restart: str | None = None  # "reboot" or "gap" on the first step of a new segment


@dataclass
class _Bin:
    values: dict[tuple[str, int], tuple[float, float]] = field(default_factory=dict)  # |dt|, v
    control: tuple[float, np.ndarray] | None = None  # |dt|, absolute controls


@dataclass(frozen=True)
class AssemblyPlan:
    """What an assembler reads and the rules it closes steps by, fixed when it is built.

    Read-only, so another route to the same samples (the compiled fast log path,
    fdi_service.ingest.batch) can follow the assembler's configuration without its internals.
    """

    sources: Mapping[str, tuple[tuple[str, int, Source], ...]]  # message -> (quantity, rank, src)
    streams_of: Mapping[str, tuple[str, ...]]  # quantity -> message of each source, by rank
    controls: tuple[str, ...]  # messages the controls are read from
    limits: Mapping[str, tuple[float, float]]  # quantity -> accepted (low, high)
    max_gap_steps: int  # a gap of more steps without data restarts the filter
    altitude_first: bool  # altitude is measured from the first value of each source
    depends: Mapping[str, frozenset[str]]  # channel -> the quantities it is computed from


class SampleAssembler:
    """Feed decoded messages in arrival order; get closed :class:`Sample` s back."""

    def __init__(self, config: IngestConfig, model: LinearModel, mapping: Any) -> None:
        if len(model.measurement_names) != len(QUANTITIES):
            raise ValueError(
                f"model {model.name!r} has {len(model.measurement_names)} measurement channels;"
                " the MAVLink ingest maps the 9 channels of measurement_from_observables"
            )
        self.config = config
        self.dt = float(model.dt)
        self.trim = model.trim
        self.channels = tuple(model.measurement_names)
        self.n_inputs = model.n_inputs
        self.mapping = mapping
        self._servos = self._servo_numbers(mapping)
        self._by_message: dict[str, list[tuple[str, int, Source]]] = {}
        for quantity, sources in config.parsed_sources().items():
            for rank, source in enumerate(sources):
                self._by_message.setdefault(source.message, []).append((quantity, rank, source))
        self._controls = tuple(config.sources.controls)
        self._limits = {q: tuple(getattr(config.limits, q)) for q in QUANTITIES}
        self._pwm_limits = tuple(config.limits.pwm)
        self._depends = self._channel_dependencies()
        if isinstance(config.altitude_ref, str):
            self._alt_ref = self.trim.altitude if config.altitude_ref == "trim" else 0.0
        else:
            self._alt_ref = float(config.altitude_ref)
        self._max_gap_steps = max(1, round(config.max_gap_s / self.dt))
        self._missing_of: dict[bytes, tuple[str, ...]] = {}
        self._instance = InstanceReader()  # each message's own instance field, found once
        self._reads_of: dict[frozenset[str], Any] = {}  # live streams -> what a step reads
        self.counts: Counter[str] = Counter()
        self.missing_steps: Counter[str] = Counter()
        self.dropouts: Counter[str] = Counter()
        self.refused: Counter[str] = Counter()  # "reason:source" -> samples refused
        self._fix: int | None = None
        self._first_alt: dict[str, float] = {}
        self._alt_first = config.altitude_ref == "first"
        self._restart: str | None = None
        self._offset = 0.0  # caller time minus autopilot time, from the latest stamped message
        # close a step once nothing still to come can change it (the live service sets it)
        self.close_early = False
        # quantity -> message of each source, index = rank
        self._streams_of = {
            q: tuple(source.message for source in sources)
            for q, sources in config.parsed_sources().items()
        }
        self.plan = AssemblyPlan(
            sources=types.MappingProxyType({m: tuple(v) for m, v in self._by_message.items()}),
            streams_of=types.MappingProxyType(dict(self._streams_of)),
            controls=self._controls,
            limits=types.MappingProxyType(dict(self._limits)),
            max_gap_steps=self._max_gap_steps,
            altitude_first=self._alt_first,
            depends=types.MappingProxyType(dict(self._depends)),
        )
        self._reset_segment()

    # ----------------------------------------------------------------- public
    @property
    def fed(self) -> bool:
        """Whether any message has been fed (counted, or a step opened) since it was built."""
        return bool(self.counts) or self._next is not None

    @property
    def wanted_messages(self) -> frozenset[str]:
        """Message names this assembler reads; everything else may be skipped undecoded."""
        return frozenset(self._by_message) | frozenset(self._controls) | frozenset(FIX_FIELDS)

    def feed(self, msg: Any, time_s: float, message: str | None = None) -> list[Sample]:
        """Take one decoded message received at ``time_s`` (caller's clock, seconds);
        ``message``: its type, when the caller has it already."""
        self.counts["messages"] += 1
        message = msg.get_type() if message is None else message
        if message not in self._by_message and message not in self._controls:
            if message in FIX_FIELDS and self._accept_ids(msg):
                self._update_fix(msg, message)
            else:
                self.counts["ignored"] += 1
            return []
        if not self._accept_ids(msg):
            self.counts["foreign_ids"] += 1
            return []
        if message in FIX_FIELDS:
            self._update_fix(msg, message)
        out: list[Sample] = []
        stamp = self._stamp(msg, message, time_s, out)
        if stamp is None:
            return out
        index = round(stamp / self.dt)
        if self._next is None:
            self._next = index
        if index < self._next:
            if self._superseded(index, stamp):
                self.counts["superseded"] += 1  # after the sample nearest its step: not needed
                self._saw(message, stamp)  # but its stream is alive, as waiting would have seen
            else:
                self.counts["late"] += 1  # its step has already been handed on
            return out
        if self._last_data is not None and index - self._last_data > self._max_gap_steps:
            out.extend(self.flush())
            self.counts["gaps"] += 1
            self._restart = "gap"
            self._next = index
        used = self._collect(msg, message, index, abs(stamp - index * self.dt))
        if used:
            self.counts["messages_used"] += 1
        self._saw(message, stamp)
        if self._last_index is None or index > self._last_index:
            self._last_index = index
        if self._last_data is None or index > self._last_data:
            self._last_data = index
        while self._next < self._last_index:
            out.append(self._close(self._next))
        if self.close_early and self._next == index and self._final(index, message):
            self._closed_early.append(index)
            out.append(self._close(index))
        return out

    def tick(self, time_s: float) -> list[Sample]:
        """Close the steps that time has passed although no later data came (a silent link).

        ``time_s`` is the caller's clock. Steps more than one dt older than the autopilot time
        it corresponds to are closed (all-missing if empty), at most ``max_gap_s`` past the last
        data; after that nothing is emitted until data returns (which then restarts).
        """
        if self._next is None or self._last_data is None or self._offset_time is None:
            return []
        # a step is overdue once a whole dt has passed after it with nothing newer arriving
        now = math.floor((time_s - self._offset) / self.dt - 1.0 - 1e-6)
        limit = min(now, self._last_data + self._max_gap_steps)
        out: list[Sample] = []
        while self._next <= limit:
            out.append(self._close(self._next))
        if self._next > self._last_index:
            self._last_index = self._next - 1  # data for these steps can no longer come
        return out

    def flush(self) -> list[Sample]:
        """Close every open step (end of a log, or before a restart)."""
        out: list[Sample] = []
        if self._next is None or self._last_index is None:
            return out
        while self._next <= self._last_index:
            out.append(self._close(self._next))
        return out

    def stats(self) -> dict[str, Any]:
        return {
            **{k: self.counts.get(k, 0) for k in _COUNT_KEYS},
            "missing_steps": dict(self.missing_steps),
            "dropouts": dict(self.dropouts),
            "refused": dict(self.refused),
        }

    # ------------------------------------------------------------ assembling
    def _reset_segment(self) -> None:
        self._pending: dict[int, _Bin] = {}
        self._closed_early: deque[int] = deque(maxlen=_EARLY_MEMORY)  # the last steps so closed
        self._streams_since: float | None = None  # autopilot time the last new stream appeared
        self._seen: frozenset[str] = frozenset()  # the messages in _last_seen
        self._awaited: tuple[int, str] | None = None  # (step, a message it waits for)
        self._next: int | None = None
        self._last_index: int | None = None  # highest step with data or closed by tick
        self._last_data: int | None = None  # highest step with data
        self._clock: float | None = None  # latest autopilot time seen (s since boot)
        self._offset_time: float | None = None  # caller time of the last offset update
        self._stream_stamp: dict[tuple[str, Any], float] = {}
        self._last_seen: dict[str, float] = {}
        self._stale_prev: frozenset[str] = frozenset()
        self._control: np.ndarray | None = None
        self._control_time: float = -math.inf

    def _accept_ids(self, msg: Any) -> bool:
        header = getattr(msg, "_header", None)  # what pymavlink's get_srcSystem() reads
        if header is None:  # DataFlash: one vehicle per log
            return True
        cfg = self.config
        system_ok = cfg.system_id in (0, header.srcSystem)
        return system_ok and cfg.component_id in (0, header.srcComponent)

    def _stream_key(self, msg: Any, message: str) -> tuple[str, int | None]:
        """(message, instance): the value of the message's own instance field (InstanceReader)."""
        return message, self._instance(msg, message)

    def _stamp(self, msg: Any, message: str, time_s: float, out: list[Sample]) -> float | None:
        """The message's autopilot time; detects reboots and repeated/out-of-order stamps."""
        stamp = boot_stamp_s(msg, message)
        if stamp is None:
            if self._clock is None:
                self.counts["unstamped"] += 1  # no autopilot time yet to place it at
                return None
            return self._clock
        if self._clock is not None and stamp_wraps(message):
            stamp = unwrap_stamp(stamp, self._clock)
        key = self._stream_key(msg, message)
        previous = self._stream_stamp.get(key)
        if previous is not None and stamp < previous - self.config.reboot_backstep_s:
            out.extend(self.flush())
            self.counts["reboots"] += 1
            self._reset_segment()
            self._restart = "reboot"
            previous = None
        if previous is not None and stamp == previous:
            self.counts["duplicates"] += 1
            return None
        if previous is not None and stamp < previous:
            self.counts["out_of_order"] += 1  # kept if its step is still open
        else:
            self._stream_stamp[key] = stamp
        if self._clock is None or stamp >= self._clock:
            self._clock = stamp
        offset = time_s - stamp
        if self._offset_time is None:
            self._offset = offset
        else:
            creep = 1e-3 * max(0.0, time_s - self._offset_time)
            self._offset = min(self._offset + creep, offset)
        self._offset_time = time_s
        return stamp

    def _update_fix(self, msg: Any, message: str) -> None:
        value = getattr(msg, FIX_FIELDS[message], None)
        if isinstance(value, int | float) and math.isfinite(value):
            self._fix = int(value)

    def _collect(self, msg: Any, message: str, index: int, offset: float) -> bool:
        bin_ = self._pending.setdefault(index, _Bin())
        used = False
        for quantity, rank, source in self._by_message.get(message, ()):
            value = self._value(msg, quantity, source)
            if value is None:
                continue
            best = bin_.values.get((quantity, rank))
            if best is None or offset < best[0]:
                bin_.values[(quantity, rank)] = (offset, value)
            used = True
        if message in self._controls:
            controls = self._servo_controls(msg, message)
            if controls is not None:
                if bin_.control is None or offset < bin_.control[0]:
                    bin_.control = (offset, controls)
                used = True
        return used

    def _value(self, msg: Any, quantity: str, source: Source) -> float | None:
        try:
            value = float(getattr(msg, source.field)) * source.scale
        except (AttributeError, TypeError, ValueError):
            self.refused[f"no_field:{source.text}"] += 1
            return None
        if source.gps_derived and not self._gps_ok(msg, source):
            self.refused[f"no_gps_fix:{source.text}"] += 1
            return None
        low, high = self._limits[quantity]
        if not low <= value <= high:  # NaN fails every comparison
            reason = "out_of_range" if math.isfinite(value) else "non_finite"
            self.refused[f"{reason}:{source.text}"] += 1
            return None
        if self._alt_first and quantity == "altitude":
            value -= self._first_alt.setdefault(source.text, value)
        return value

    def _gps_ok(self, msg: Any, source: Source) -> bool:
        own = FIX_FIELDS.get(source.message)
        fix = getattr(msg, own, None) if own else self._fix
        return fix is None or fix >= self.config.gps_min_fix

    def _servo_controls(self, msg: Any, message: str) -> np.ndarray | None:
        controls, refusal = self.servo_controls(lambda name: getattr(msg, name, None), message)
        if refusal is not None:
            self.refused[refusal] += 1
        return controls

    def servo_controls(
        self, value_of: Callable[[str], Any], message: str
    ) -> tuple[np.ndarray | None, str | None]:
        """The absolute controls of a servo message whose fields ``value_of`` gives, or None
        with the refusal to count (None too for servos on other ports, not counted)."""
        if value_of("port") not in (0, None):
            return None, None  # servos 17+ live on other ports; the mapping uses 1..16
        pwm: dict[int, float] = {}
        low, high = self._pwm_limits
        for servo in self._servos:
            value = servo_value_of(value_of, message, servo)
            if not isinstance(value, int | float) or not low <= value <= high:
                return None, f"bad_pwm:{message}.{servo_field(message, servo)}"
            pwm[servo] = float(value)
        controls = np.asarray(self.mapping.controls_from_servo_pwm(pwm), dtype=float)
        if controls.shape != (self.n_inputs,) or not np.isfinite(controls).all():
            return None, f"bad_pwm:{message}"
        return controls, None

    def servo_rows(
        self, columns: Mapping[str, np.ndarray], message: str
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """:meth:`servo_controls` of many messages at once, for the rows it would accept
        without a refusal: (accepted, controls). The other rows are left to servo_controls, so
        what is refused, and why, has one owner. None where the columns cannot say (an array
        field, a mapping without a column form)."""
        mapping = self.mapping
        fields = {servo: servo_field(message, servo) for servo in self._servos}
        if not hasattr(mapping, "controls_from_servo_rows") or self.n_inputs != 4:
            return None
        if any(name not in columns for name in fields.values()):
            return None
        low, high = self._pwm_limits
        rows = len(next(iter(columns.values())))
        accepted = np.ones(rows, dtype=bool)
        if "port" in columns:
            accepted &= np.asarray(columns["port"]) == 0
        pwm = {}
        for servo, name in fields.items():
            pwm[servo] = np.asarray(columns[name], dtype=float)
            accepted &= (pwm[servo] >= low) & (pwm[servo] <= high)
        controls = mapping.controls_from_servo_rows(pwm)
        accepted &= np.all(np.isfinite(controls), axis=1)
        return accepted, controls

    def _close(self, index: int) -> Sample:
        """Hand on step ``index`` (called in increasing order)."""
        bin_ = self._pending.pop(index, None) or _Bin()
        self._next = index + 1
        t = index * self.dt
        values = self._picks(bin_, t)
        if bin_.control is not None:
            self._control, self._control_time = bin_.control[1], t
        age = t - self._control_time
        held = self._control is not None and age <= self.config.control_hold_s + 1e-9
        restart, self._restart = self._restart, None
        return self.finish_step(
            index,
            values,
            self._control if held else None,
            age if self._control is not None else math.inf,
            empty=not bin_.values,
            stale=self._stale_channels(t),
            offset=self._offset,
            restart=restart,
        )

    def _saw(self, message: str, stamp: float) -> None:
        """The latest time of ``message``'s streams (its place on the clock if unstamped)."""
        last = self._last_seen.get(message)
        if last is None or stamp - last > self.config.stale_timeout_s:
            self._streams_since = stamp  # a stream appeared or came back: the live set changed
            if last is None:
                self._seen = frozenset((*self._last_seen, message))
        self._last_seen[message] = stamp if last is None or stamp > last else last

    def _final(self, index: int, message: str) -> bool:
        """Can nothing still to come change step ``index``'s sample? Then it may close now.

        A stream's samples come in stamp order, so once one stamped at or after t_j has come,
        none of its later ones is nearer to t_j. The step is final when that holds for the
        source each quantity reads (its first live source) and for every live control stream,
        each instance of it; a message placed at the autopilot clock (VFR_HUD) counts at the
        time it was placed. A stream sampled before t_j holds the step until its next sample.
        What this cannot foresee, within the step: a stream seen for the first time or coming
        back after it was dropped (stale), or a sample older than one before it (reordered).
        Such a sample then finds the step closed (``late``) where waiting would have read it,
        and its stream counts from the next step on. So no step closes early until the set of
        live streams has been the same for ``stale_timeout_s`` (after the start of a segment,
        a new stream or one that comes back); reordering is not foreseen. Called for each
        message of the open step (``message``: its type): the first one found missing is
        remembered, since until a frame of it comes nothing else can complete the step.
        """
        awaited = self._awaited
        if awaited is not None and awaited[0] == index and awaited[1] != message:
            return False
        t = index * self.dt
        final_at = t - 1e-9  # stamps in us: a later sample is at least 1 us later
        since = self._streams_since
        if since is None or t - since < self.config.stale_timeout_s + 1e-9:
            return False  # a stream has just appeared or come back: others may follow
        last_seen = self._last_seen
        read = self._reads(self._live_at(t))[1]
        for m in read:
            if last_seen[m] < final_at:
                self._awaited = (index, m)
                return False  # the usual answer, until the step's last frame
        for (m, _), stamp in self._stream_stamp.items():
            if stamp < final_at and m in read:
                self._awaited = (index, m)  # an instance of it
                return False
        return True

    def _live_at(self, t: float) -> frozenset[str]:
        """The messages whose streams are live at autopilot time ``t`` (seen, and not stale)."""
        last_seen = self._last_seen
        timeout = self.config.stale_timeout_s + 1e-9
        if not last_seen or t - min(last_seen.values()) <= timeout:
            return self._seen  # every stream live, as nearly always
        return frozenset(m for m, seen in last_seen.items() if t - seen <= timeout)

    def _reads(self, live: frozenset[str]) -> tuple[tuple[tuple[str, int], ...], frozenset[str]]:
        """What a step reads when the streams of ``live`` are: each quantity's first live
        source as (quantity, rank; -1: none), and the messages read, those sources and the
        live control messages. A few live sets recur: looked up."""
        reads = self._reads_of.get(live)
        if reads is None:
            sources = tuple(
                (q, next((rank for rank, m in enumerate(ms) if m in live), -1))
                for q, ms in self._streams_of.items()
            )
            messages = {self._streams_of[q][rank] for q, rank in sources if rank >= 0}
            messages.update(m for m in self._controls if m in live)
            reads = self._reads_of[live] = (sources, frozenset(messages))
        return reads

    def _superseded(self, index: int, stamp: float) -> bool:
        """A sample for a step closed early, stamped at or after its time: the sample it was
        closed on is nearer, so waiting would not have used this one either."""
        return index in self._closed_early and stamp >= index * self.dt - 1e-9

    def finish_step(
        self,
        index: int,
        values: dict[str, float],
        control: np.ndarray | None,
        control_age_s: float,
        empty: bool,
        stale: tuple[str, ...],
        offset: float,
        restart: str | None,
    ) -> Sample:
        """The sample of a closed step from what was picked for it (``control``: the held
        absolute controls, None if unknown), counted in the step statistics."""
        t = index * self.dt
        z = scalar_measurement(Observables(**values), self.trim, self._alt_ref)
        if control is not None:
            u = inputs_from_controls(control, self.trim)
        else:
            u = np.full(self.n_inputs, math.nan)
            self.counts["control_unknown_steps"] += 1
        missing = self._missing(z)
        for channel in missing:
            self.missing_steps[channel] += 1
        if empty:
            self.counts["empty_steps"] += 1
        self.counts["steps"] += 1
        return Sample(
            index=index,
            boot_time_s=t,
            time_s=t + offset,
            measurement=z,
            control=u,
            missing=missing,
            stale=stale,
            control_age_s=control_age_s,
            restart=restart,
        )

    def _missing(self, z: np.ndarray) -> tuple[str, ...]:
        """The channels without a value in ``z`` (a few patterns recur: looked up by mask)."""
        mask = np.isnan(z).tobytes()
        missing = self._missing_of.get(mask)
        if missing is None:
            missing = tuple(c for c, v in zip(self.channels, z, strict=True) if math.isnan(v))
            self._missing_of[mask] = missing
        return missing

    def _picks(self, bin_: _Bin, t: float) -> dict[str, float]:
        """Each quantity's value from its first live source in this step, else NaN."""
        values = bin_.values
        picks = {}
        for quantity, rank in self._reads(self._live_at(t))[0]:
            hit = values.get((quantity, rank)) if rank >= 0 else None
            picks[quantity] = math.nan if hit is None else hit[1]
        return picks

    def _stale_channels(self, t: float) -> tuple[str, ...]:
        stale = self._seen - self._live_at(t)
        for message in stale - self._stale_prev:
            self.dropouts[message] += 1
        self._stale_prev = stale
        if not stale:
            return ()
        dead = set()
        for quantity, sources in self._streams_of.items():
            seen = [s for s in sources if s in self._last_seen]
            if seen and all(s in stale for s in seen):
                dead.add(quantity)
        return tuple(c for c in self.channels if self._depends[c] & dead)

    # ------------------------------------------------------------- set-up
    def _channel_dependencies(self) -> dict[str, frozenset[str]]:
        """Which quantities each channel needs, found by NaN propagation through the contract."""
        base = {q: 0.1 for q in QUANTITIES}
        depends: dict[str, set[str]] = {c: set() for c in self.channels}
        for quantity in QUANTITIES:
            probe = Observables(**{**base, quantity: math.nan})
            z = measurement_from_observables(probe, self.trim, 0.0)
            for channel, value in zip(self.channels, z, strict=True):
                if math.isnan(value):
                    depends[channel].add(quantity)
        return {c: frozenset(v) for c, v in depends.items()}

    @staticmethod
    def _servo_numbers(mapping: Any) -> tuple[int, ...]:
        servos = [mapping.elevon_left_servo, mapping.elevon_right_servo, mapping.throttle_servo]
        if getattr(mapping, "rudder_servo", None) is not None:
            servos.append(mapping.rudder_servo)
        return tuple(int(s) for s in servos)


# counted per message (also by the compiled batch loop, fdi_service.ingest.batch_kernel)
MESSAGE_COUNTS = (
    "messages",
    "messages_used",
    "ignored",
    "foreign_ids",
    "unstamped",
    "duplicates",
    "out_of_order",
    "late",
    "reboots",
    "gaps",
)
# "superseded": samples for a step closed early (close_early) that waiting would not have read
_COUNT_KEYS = (*MESSAGE_COUNTS, "superseded", "steps", "empty_steps", "control_unknown_steps")

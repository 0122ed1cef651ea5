"""The onboard daemon: links -> codec -> Monitor -> alert policy -> links, on one asyncio loop.

Everything that decides is sans-I/O (codec, Monitor, AlertPolicy); this module only moves bytes
between them and the sockets, keeps the clock, and stops cleanly: on stop it flushes the open
supervisor step, sends the alerts that produces, closes the step sinks (Rerun, report) and the
links, and returns a summary of what was seen, used, dropped and sent.
"""

from __future__ import annotations

import asyncio
import math
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

from fdi_service.config import ConfigError, section_to_dataclass
from fdi_service.ingest.clock_gate import ClockGate
from fdi_service.links import Link, LinkUrlError, make_link, parse_link_url
from fdi_service.logs.profiles import AUTO, HeartbeatProfile, follows_heartbeat, with_profile
from fdi_service.mavlink import dialect
from fdi_service.mavlink.codec import Codec
from fdi_service.mavlink.signing import Signing, SigningKeyError, load_key
from fdi_service.monitor_contract import FaultMonitor, MonitorStep
from fdi_service.outputs.alerts import (
    INFO,
    OUTBOUND_TYPES,
    WARNING,
    Alert,
    AlertPolicy,
    AlertsConfig,
    alert_line,
)
from fdi_service.outputs.report import EventJournal, ReportBuilder, events_path, write_report
from fdi_service.rehearsal import rehearse

TICK_S = 0.1  # heartbeat / periodic telemetry / held-back alert resolution
# A wake-up of the event loop costs more CPU than the housekeeping it runs (an idle service
# with a 10 Hz timer measured 0.3 to 0.5 % of a core). So while the autopilot's data flows,
# housekeeping rides on the wake-ups its frames cause anyway, only when something is due (a
# periodic message, a held alert, the loss window's end: a few times a second, not at every
# wake-up), and the timer is set past that, to fire only once the frames stop for QUIET_TICK_S.
QUIET_TICK_S = 1.5 * TICK_S
# A step is closed by the clock (no later data came) only this long after it is due: a
# scheduling hiccup of the companion computer must not close steps whose data is on its way
# (that data would then be late and lost).
TICK_LAG_S = 1.0
LOSS_WINDOW_S = 1.0  # the autopilot's frame loss (sequence gaps) is looked at over this window
LOSS_SHARE = 0.01  # more of its frames lost than this in a window is reported
LOSS_REPEAT_S = 10.0  # and reported at most this often (the count covers the whole time)


@dataclass(frozen=True)
class LinkConfig:
    """The [link] section."""

    connect: str = "udpin:127.0.0.1:14550"  # the companion's router is local; wider is explicit
    out: tuple[str, ...] = ()
    send_on_connect: bool = True
    system_id: int = 1
    component_id: int = 191
    silence_alert_s: float = 3.0  # no autopilot data this long: STATUSTEXT and FDI_STATUS say so
    no_frame_warning_s: float = 10.0  # no frame at all this long after start: warn on stderr
    signing_key: str = ""  # key file (32 bytes or a passphrase); "" = no signing
    require_signing: bool = False  # refuse unsigned or badly signed frames from the autopilot
    signing_link_id: int = 0  # the link id in our signatures
    clock_jump_confirm: int = 5  # consecutive frames that confirm a reboot/clock jump

    def validate(self) -> None:
        if self.require_signing and not self.signing_key:
            raise ConfigError("link.require_signing", True, "needs link.signing_key (a key file)")
        if not 0 <= self.signing_link_id <= 255:
            raise ConfigError("link.signing_link_id", self.signing_link_id, "must be 0..255")
        if not 1 <= self.clock_jump_confirm <= 100:
            raise ConfigError("link.clock_jump_confirm", self.clock_jump_confirm, "must be 1..100")
        for key in ("silence_alert_s", "no_frame_warning_s"):
            value = getattr(self, key)
            if not (isinstance(value, int | float) and 0 < value <= 3600):
                raise ConfigError(f"link.{key}", value, "must be seconds in (0, 3600]")
        for key, url in [("connect", self.connect)] + [("out", u) for u in self.out]:
            try:
                parse_link_url(url, key)
            except LinkUrlError as exc:
                raise ConfigError(f"link.{key}", url, str(exc).split(": ", 1)[1]) from None
        for key in ("system_id", "component_id"):
            value = getattr(self, key)
            if not 1 <= value <= 255:
                raise ConfigError(f"link.{key}", value, "must be between 1 and 255")


def _say(text: str) -> None:
    """A line about the service itself for the journal: on stderr, as stdout carries the alerts
    (and whatever a caller prints there, a benchmark's JSON)."""
    print(f"fdi-service: {text}", file=sys.stderr, flush=True)


def _signing(lc: LinkConfig) -> Signing | None:
    """The link's signing set-up from [link] (None without a key); a bad key file is refused
    at start like any bad configuration value."""
    if not lc.signing_key:
        return None
    try:
        key = load_key(lc.signing_key)
    except SigningKeyError as exc:
        raise ConfigError("link.signing_key", lc.signing_key, str(exc)) from None
    return Signing(key, require=lc.require_signing, link_id=lc.signing_link_id)


@dataclass
class _LossWindow:
    """Sans-I/O: counts in, at most one report text out per LOSS_REPEAT_S."""

    start: float = 0.0
    lost0: int = 0
    got0: int = 0
    foreign0: int = 0
    unreported: int = 0  # lost frames not yet in a report
    reported_at: float = -LOSS_REPEAT_S

    def update(self, now: float, lost: int, got: int, foreign: int) -> str | None:
        if now - self.start < LOSS_WINDOW_S:
            return None
        d_lost, d_got, d_foreign = lost - self.lost0, got - self.got0, foreign - self.foreign0
        self.start, self.lost0, self.got0, self.foreign0 = now, lost, got, foreign
        if d_lost <= 0 or d_lost <= LOSS_SHARE * (d_lost + d_got):
            return None
        self.unreported += d_lost
        if now - self.reported_at < LOSS_REPEAT_S:
            return None
        self.reported_at, count, self.unreported = now, self.unreported, 0
        if d_foreign > d_got:
            return f"FDI: link overloaded: {count} frames dropped"
        return f"FDI: link losing frames: {count} dropped"


def _make_monitor(config: dict[str, Any]) -> FaultMonitor:
    from fdi_service.monitor import make_monitor

    # the RAKF (numpy or compiled, as [kernels] live says), or an identified one's command path
    return make_monitor(config, use="live", say=_say)


class StepSink(Protocol):
    """Where supervisor steps go besides the alerts (Rerun, a report)."""

    def log(self, step: MonitorStep) -> None: ...

    def close(self) -> None: ...


class EventReport:
    """Events to ``REPORT.events.jsonl`` as they happen (a crash loses at most the last
    second); the whole report (the replay's format) written atomically when the service stops.
    Both carry ``provenance`` (the journal as its first record) when it is given."""

    def __init__(self, path: str | Path, stats: Callable[[], dict], provenance: Any = None) -> None:
        self.path = Path(path)
        self.stats = stats
        self.builder = ReportBuilder(provenance=provenance)  # time_s on the service's own clock
        self.journal = EventJournal(events_path(self.path), provenance)

    def log(self, step: MonitorStep) -> None:
        self.journal.write(self.builder.add(step))

    def close(self) -> None:
        self.journal.close()
        write_report(self.path, self.builder.build(self.stats()))


class Service:
    """One monitored autopilot link, any number of output links."""

    def __init__(
        self,
        config: dict[str, Any],
        monitor: FaultMonitor | None = None,
        module: Any = None,
        sinks: Iterable[StepSink] = (),
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.link_config = section_to_dataclass(LinkConfig, config.get("link", {}), "link")
        self.alerts_config = section_to_dataclass(
            AlertsConfig, config.get("outputs", {}), "outputs"
        )
        self.module = module if module is not None else dialect.load()
        self.config = config
        self.profile = config.get("ingest", {}).get("profile", AUTO)
        # the autopilot's first HEARTBEAT names the profile unless the config chose the sources
        chooses = monitor is None and follows_heartbeat(config)
        self._chooser = HeartbeatProfile(0, 0) if chooses else None  # ids filtered on receipt
        self.monitor = _make_monitor(config) if monitor is None else monitor
        self.sinks = list(sinks)
        self.clock = clock
        self.start_time = clock()
        # FDI_STATUS's missing-channel mask counts the monitor's own channels
        self.alerts = AlertPolicy(
            self.alerts_config,
            self.module,
            measurement_names=self.monitor.channel_names,
            start_time=0.0,
        )
        lc = self.link_config
        ingest = config.get("ingest", {})
        self.autopilot_ids = (ingest.get("system_id", 1), ingest.get("component_id", 1))
        self.autopilot_key = self.autopilot_ids  # seq gaps are counted per (system, component)
        self.signing = _signing(lc)
        outgoing = None if self.signing is None else replace(self.signing, require=False)
        self.sender = Codec(self.module, lc.system_id, lc.component_id, signing=outgoing)
        self.inbound = Codec(self.module, signing=self.signing, accept_ids=self._autopilot_ids)
        self._set_up_monitor()
        self.gate = ClockGate(
            float(ingest.get("reboot_backstep_s", 1.0)),
            float(ingest.get("max_gap_s", 2.0)),
            lc.clock_jump_confirm,
        )
        self.outbound_codecs: dict[str, Codec] = {}
        self.source = make_link(lc.connect, self._from_autopilot)
        if hasattr(self.source, "confirm_peers"):
            self.source.confirm_peers = True  # answer only where the autopilot's frames come from
        if hasattr(self.source, "shed"):
            self.source.shed = self._foreign_datagram
        self.outputs: list[Link] = [make_link(url, self._from_output(url), "out") for url in lc.out]
        self.latencies_s: deque[float] = deque(maxlen=100_000)  # datagram in -> STATUSTEXT out
        self.step_times_s: deque[float] = deque(maxlen=100_000)  # datagram in -> step sent
        self.step_ages_s: deque[float] = deque(maxlen=100_000)  # step's time -> its handing on
        self.started = asyncio.Event()  # set once every link is open
        self.stopped = asyncio.Event()
        self._bad_seen = 0
        self._echoed = 0  # alerts already echoed on stdout
        self.internal_errors = 0  # messages the monitor raised on (dropped, counted)
        self.errors: list[str] = []
        self._unfit_said: set[str] = set()  # the unfit reasons already sent (Monitor.unfit)
        self.last_autopilot_s: float | None = None  # service time of the last autopilot frame
        self.silent = False  # the autopilot has been silent for silence_alert_s
        self.silences = 0
        self._warned_no_frame = False
        self.autopilot_frames = 0
        self.loss_reports = 0
        self._loss = _LossWindow()
        self._timer: asyncio.TimerHandle | None = None  # the next housekeeping on a quiet link
        self._housekeeping_due = -math.inf  # when it next has work while the data flows
        self.rehearsed: list[Any] = []  # the events of the start-up rehearsal

    # -- time ------------------------------------------------------------------------------
    def now(self) -> float:
        """Seconds since the service started (the Monitor's and the alerts' clock)."""
        return self.clock() - self.start_time

    # -- data paths ------------------------------------------------------------------------
    def _from_autopilot(self, data: bytes) -> None:
        received = time.perf_counter()
        now = self.now()
        unbuilt = self.inbound.stats.unbuilt
        msgs = self.inbound.feed(data)  # the autopilot's frames only (accept_ids)
        unbuilt = self.inbound.stats.unbuilt - unbuilt  # theirs too, but nobody reads them
        ours = bool(msgs) or unbuilt > 0  # other traffic does not keep the timer off
        if ours:
            self._autopilot_alive(now)  # once a datagram: one sender, one time
            self.autopilot_frames += len(msgs) + unbuilt
        for msg in msgs:
            if self._chooser is not None and msg.get_type() == "HEARTBEAT":
                self._choose_profile(msg)
            for passed in self.gate.feed(msg, now):  # a clock jump waits for the stream to confirm
                self._to_monitor(passed, now, received)
        self._note_frames(unbuilt)
        if ours and self._timer is not None and now >= self._housekeeping_due:
            self._housekeep(by_data=True)  # on this wake-up, instead of one of its own

    def _note_frames(self, unbuilt: int) -> None:
        """Tell the monitor of the frames it was not handed: ``unbuilt`` good ones nobody
        reads (frames of the log, as in a replay) and the corrupt ones since last time."""
        bad = self.inbound.stats.bad_crc + self.inbound.stats.bad_frames
        if unbuilt or bad != self._bad_seen:
            self.monitor.note_frames(frames=unbuilt, bad_frames=bad - self._bad_seen)
            self._bad_seen = bad

    def _choose_profile(self, heartbeat: Any) -> None:
        """Rebuild the monitor with the profile of the autopilot's HEARTBEAT (once): the frames
        counted so far carry over; the few steps run before it are the old monitor's."""
        name = self._chooser.feed(heartbeat)
        if name is None:
            return  # an autopilot no profile knows keeps the default sources; watch on
        self._chooser = None
        self.profile = name
        seen = self.monitor.stats()
        self.monitor = _make_monitor(with_profile(self.config, name))
        self.monitor.note_frames(seen["frames"], seen["bad_frames"])
        self._set_up_monitor()
        _say(f"autopilot {heartbeat.autopilot}: profile {name}")

    def _set_up_monitor(self) -> None:
        """A new monitor, live: its steps are handed on as soon as nothing still to come can
        change them, and the codec builds only the messages it reads and the HEARTBEAT read
        here."""
        self.monitor.close_steps_early()
        names = self.monitor.wanted_messages | {"HEARTBEAT"}
        self.inbound.build_only(dialect.wanted_ids(self.module, names))

    def _to_monitor(self, msg: Any, now: float, received: float) -> None:
        try:
            steps = self.monitor.feed(msg, now)
        except Exception as exc:  # a message the monitor chokes on must not stop it
            self._internal_error(msg, exc)
            return
        for step in steps:
            self._handle_step(step, now, received)

    def _shed(self) -> int:
        return getattr(self.source, "shed_datagrams", 0)

    def _foreign_datagram(self, data: bytes) -> bool:
        """One whole MAVLink 2 frame of other ids (the usual datagram of a flood): shed unread."""
        if len(data) < 12 or data[0] != 0xFD:
            return False
        if len(data) != 12 + data[1] + (13 if data[2] & 1 else 0):
            return False  # several frames, or not a frame: the codec sorts it out
        return not self._autopilot_ids(data[5], data[6])

    def _autopilot_ids(self, system: int, component: int) -> bool:
        want_system, want_component = self.autopilot_ids
        return want_system in (0, system) and want_component in (0, component)

    def _autopilot_alive(self, now: float) -> None:
        confirm = getattr(self.source, "confirm_sender", None)
        if confirm is not None:
            confirm()
        self.last_autopilot_s = now
        if self.silent:
            self.silent = False
            self._send(
                self.alerts.link_alert(Alert(INFO, "FDI: data back from the autopilot"), now)
            )

    def _check_silence(self, now: float) -> None:
        """Say once when the autopilot goes silent (and FDI_STATUS says NO_DATA meanwhile)."""
        lc = self.link_config
        if self.last_autopilot_s is None:
            if now >= lc.no_frame_warning_s and not self._warned_no_frame:
                self._warned_no_frame = True
                _say(
                    f"no MAVLink frame from the autopilot on {lc.connect} in "
                    f"{lc.no_frame_warning_s:g} s: is the autopilot or router sending to it?"
                )
            return
        if not self.silent and now - self.last_autopilot_s >= lc.silence_alert_s:
            self.silent = True
            self.silences += 1
            text = f"FDI: no data from the autopilot for {lc.silence_alert_s:g} s"
            self._send(self.alerts.link_alert(Alert(WARNING, text), now))

    def _internal_error(self, msg: Any, exc: Exception) -> None:
        self.internal_errors += 1
        if self.internal_errors <= 10:  # say why, but do not flood the journal
            text = f"{msg.get_type()}: {type(exc).__name__}: {exc}"
            self.errors.append(text)
            _say(f"message dropped ({text})")

    def _from_output(self, url: str) -> Callable[[bytes], None]:
        codec = self.outbound_codecs.setdefault(url, Codec(self.module))
        return lambda data: codec.feed(data)  # a GCS's heartbeats: counted, not used

    def _handle_step(self, step: MonitorStep, now: float, received: float | None) -> None:
        # Alerts leave first, then the periodic messages; recording (Rerun, report) must not
        # delay either.
        alerts = self.alerts.step_alerts(step.step, now, step.restart)
        self._send(alerts)
        alerted = time.perf_counter()
        self._send(self.alerts.periodic(now))
        self._say_unfit(now)  # not a fault's alert: after the ones whose latency is measured
        if received is not None:
            self.step_ages_s.append(now - step.time_s)  # its first data's arrival, on our clock
            self.step_times_s.append(time.perf_counter() - received)
            if alerts:
                self.latencies_s.append(alerted - received)
        for sink in list(self.sinks):
            try:
                sink.log(step)
            except Exception as exc:  # a failing viewer must not stop the monitor
                self._sink_failed(sink, exc)

    def _say_unfit(self, now: float) -> None:
        """Each reason the stream does not fit the monitor's airframe, once, as it becomes
        known (a servo map or servo rate not the airframe's: its alarms would not mean what
        they say)."""
        for problem in self.monitor.unfit():
            if problem not in self._unfit_said:
                self._unfit_said.add(problem)
                text = f"FDI: the stream does not fit the airframe: {problem}"
                self._send(self.alerts.link_alert(Alert(WARNING, text), now))

    def _sink_failed(self, sink: StepSink, exc: Exception) -> None:
        self.errors.append(f"{type(sink).__name__}: {exc}")
        _say(f"step sink {type(sink).__name__} failed and is off: {exc}")
        self.sinks.remove(sink)

    def _send(self, msgs: list[Any]) -> None:
        targets = list(self.outputs)
        if self.link_config.send_on_connect:
            targets.append(self.source)
        for msg in msgs:
            if msg.get_type() not in OUTBOUND_TYPES:  # never a command to the autopilot
                raise RuntimeError(f"refusing to send {msg.get_type()}")
            if self.silent and msg.get_type() == "FDI_STATUS":
                msg.state = self.module.FDI_STATE_NO_DATA  # the last state is not a live one
            data = self.sender.encode(msg)
            for link in targets:
                link.send(data)
        self._echo_alerts()  # the journal's line after the alert has left

    def _echo_alerts(self) -> None:
        sent = self.alerts.sent_alerts
        if self.alerts_config.print_alerts:
            for alert in sent[self._echoed :]:
                print(alert_line(alert), flush=True)
        self._echoed = len(sent)

    # -- lifecycle -------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event | None = None) -> dict[str, Any]:
        """Run until ``stop`` is set (or the task is cancelled); returns :meth:`summary`."""
        stop = stop or asyncio.Event()
        opened: list[Link] = []
        try:
            self.rehearse_fault()  # inside: should it fail, the sinks are still closed
            for link in [self.source, *self.outputs]:
                await link.start()
                opened.append(link)
            self.started.set()
            self._housekeep()
            await stop.wait()
        finally:
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
            self._finish()
            for link in opened:
                await link.close()
            self.stopped.set()
        return self.summary()

    def rehearse_fault(self) -> None:
        """A synthetic fault through objects of our own, before any link opens, so that the
        first real alert does not run its code for the first time (fdi_service.rehearsal).
        A monitor without an RAKF (``rehearsal`` None) has other code: not rehearsed."""
        setup = self.monitor.rehearsal
        if setup is not None:
            self.rehearsed = rehearse(
                setup.model,
                setup.supervisor_config,
                self.alerts_config,
                self.module,
                compiled=setup.compiled,
            )

    def _housekeep(self, by_data: bool = False) -> None:
        """Housekeeping now, then the timer set for the next: at TICK_S on a quiet link; while
        the data flows (``by_data``: on one of its wake-ups) QUIET_TICK_S after what is due
        next, which a data wake-up will have done by then. The timer is set even if the work
        fails, so a failure cannot stop the clock."""
        if self._timer is not None:
            self._timer.cancel()
        now = self.now()
        try:
            self._housekeeping(now)
        finally:
            if by_data:
                due = max(self._next_due(now), now + 0.5 * TICK_S)
                next_in_s = min(due - now, 0.5 * TICK_LAG_S) + QUIET_TICK_S
            else:
                due, next_in_s = now + 0.5 * TICK_S, TICK_S  # data from now on may take over
            self._housekeeping_due = due
            self._timer = asyncio.get_running_loop().call_later(next_in_s, self._housekeep)

    def _next_due(self, now: float) -> float:
        """While the data flows, when housekeeping next has work: a periodic message or a held
        alert (``AlertPolicy.next_due``), or the end of the loss window. Steps closed by the
        clock and the silence alert wait for a quiet link, which the timer notices."""
        return min(self.alerts.next_due(now), self._loss.start + LOSS_WINDOW_S)

    def _housekeeping(self, now: float) -> None:
        """Steps that time has closed on a silent link, the silence alert, periodic messages."""
        # Steps are closed by the clock only while the autopilot is silent: while its data flows
        # (or waits in the socket) the data closes them, and a data stream that is merely late
        # (a busy computer, a simulator faster than real time) loses nothing.
        quiet = self.last_autopilot_s is not None and now - self.last_autopilot_s >= TICK_LAG_S
        backlogged = getattr(self.source, "backlogged", False)
        steps = self._tick_monitor(now) if quiet and not backlogged else []
        for step in steps:
            self._handle_step(step, now, None)
        self._check_silence(now)
        self._check_loss(now)
        self._send(self.alerts.tick(now))

    def _tick_monitor(self, now: float) -> list[MonitorStep]:
        try:
            return self.monitor.tick(now - TICK_LAG_S)
        except Exception as exc:  # the tick must keep running whatever the monitor does
            self.internal_errors += 1
            self.errors.append(f"tick: {type(exc).__name__}: {exc}")
            return []

    def _check_loss(self, now: float) -> None:
        """Report lost autopilot frames (sequence gaps): "link overloaded" when foreign traffic
        outnumbers the autopilot's, "link losing frames" otherwise."""
        lost = self.inbound.seq_lost_by.get(self.autopilot_key, 0)
        foreign = self.inbound.stats.foreign + self._shed()
        text = self._loss.update(now, lost, self.autopilot_frames, foreign)
        if text is not None:
            self.loss_reports += 1
            self._send(self.alerts.link_alert(Alert(WARNING, text), now))

    def _finish(self) -> None:
        """Flush the open step and what it triggers, then close the sinks (nothing lost)."""
        now = self.now()
        try:
            for step in self.monitor.flush():
                self._handle_step(step, now, None)
            self._send(self.alerts.tick(now))
        finally:
            for sink in list(self.sinks):
                try:
                    sink.close()
                except Exception as exc:
                    self.errors.append(f"{type(sink).__name__} close: {exc}")

    def summary(self) -> dict[str, Any]:
        links = {link.name: link.stats.as_dict() for link in [self.source, *self.outputs]}
        return {
            "uptime_s": round(self.now(), 3),
            "monitor": self.monitor.stats(),
            "profile": self.profile,
            "codec": self.inbound.stats.as_dict(),
            "unknown_ids": dict(self.inbound.stats.unknown_by_id),
            "sent": self.alerts.stats(),
            "links": links,
            "internal_errors": self.internal_errors,
            "foreign_frames": self.inbound.stats.foreign + self._shed(),
            "refused": {
                "unsigned": self.inbound.stats.unsigned_refused,
                "bad_signature": self.inbound.stats.bad_signature,
                "clock_jump": self.gate.refused,
            },
            "clock_jumps_confirmed": self.gate.confirmed,
            "autopilot_frames": self.autopilot_frames,
            "autopilot_frames_lost": self.inbound.seq_lost_by.get(self.autopilot_key, 0),
            "loss_reports": self.loss_reports,
            "signing": self.signing is not None,
            "require_signing": bool(self.signing and self.signing.require),
            "silences": self.silences,
            "errors": list(self.errors),
        }

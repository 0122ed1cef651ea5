"""Alert policy: supervisor results -> outbound MAVLink messages. Pure: no sockets, no clocks.

The caller passes ``now`` (monotonic seconds) and sends what comes back. Outputs:

- STATUSTEXT: WARNING on detection, CRITICAL on isolation ("FDI: sensor fault theta (pitch
  attitude) - using RKF", naming the filter of the mode the run is in), NOTICE when the fault
  clears; WARNING when the supervisor's screens leave a channel out ("FDI: no data on h
  (altitude) - left out of the filters"), INFO when it is back. The texts follow the
  supervisor's events (``estimation/transitions.py``); this module decides nothing about them.
- FDI_STATUS (our dialect) at ``status_rate_hz``; NAMED_VALUE_FLOAT FDI_NQI, FDI_TSTAT,
  FDI_TTHR, FDI_ERKF, FDI_EAKF at ``named_value_rate_hz`` for stock ground stations.
- HEARTBEAT as MAV_TYPE_ONBOARD_CONTROLLER at ``heartbeat_rate_hz``.

Nothing else: the policy can build no command to the autopilot (see ``OUTBOUND_TYPES``).

Rate limiting (so a flapping fault cannot flood the link): every alert text costs one token
from a bucket holding ``statustext_burst`` tokens, refilled at ``statustext_per_minute``. The
same text is not repeated right after itself within ``repeat_interval_s``. An alert that finds
the bucket empty is not lost: it is counted, and when a token is back one summary goes out at
the highest severity held back, "FDI: 7 alerts held back; last: <text>", so the ground
station always learns the latest state. Over any window T the link carries at most
burst + rate * T alert texts.
"""

from __future__ import annotations

import math
import types
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from fdi_service.config import ConfigError
from fdi_service.estimation.transitions import EventType, Filter, class_code
from fdi_service.estimation.types import FaultEvent, StepResult
from fdi_service.mavlink.statustext import StatusTextBuilder
from fdi_service.model.linear_model import INPUT_NAMES, STATE_LABELS, STATE_NAMES

# MAV_SEVERITY values (common.xml)
CRITICAL, ERROR, WARNING, NOTICE, INFO = 2, 3, 4, 5, 6
OUTBOUND_TYPES = frozenset({"HEARTBEAT", "STATUSTEXT", "FDI_STATUS", "NAMED_VALUE_FLOAT"})

# FDI_CHANNEL: 1..9 the ZAGI's measured states, 10..13 its inputs, 255 other names
_CHANNEL_CODE = {name: i + 1 for i, name in enumerate(STATE_NAMES)} | {
    name: 10 + i for i, name in enumerate(INPUT_NAMES)
}
CHANNEL_OTHER = 255


@dataclass(frozen=True)
class AlertsConfig:
    """The [outputs] section of the configuration."""

    status_rate_hz: float = 2.0  # FDI_STATUS; 0 disables
    named_value_rate_hz: float = 1.0  # NAMED_VALUE_FLOAT set; 0 disables
    heartbeat_rate_hz: float = 1.0
    statustext_burst: int = 5
    statustext_per_minute: float = 6.0
    repeat_interval_s: float = 10.0
    print_alerts: bool = True  # the service echoes alert texts on stdout (terminal/journal)

    def validate(self) -> None:
        for key in ("status_rate_hz", "named_value_rate_hz"):
            value = getattr(self, key)
            if not 0.0 <= value <= 50.0:
                raise ConfigError(f"outputs.{key}", value, "must be between 0 (off) and 50 Hz")
        if not 0.1 <= self.heartbeat_rate_hz <= 10.0:
            raise ConfigError(
                "outputs.heartbeat_rate_hz", self.heartbeat_rate_hz, "must be between 0.1 and 10"
            )
        if not 1 <= self.statustext_burst <= 100:
            raise ConfigError(
                "outputs.statustext_burst", self.statustext_burst, "must be between 1 and 100"
            )
        if not 0.1 <= self.statustext_per_minute <= 600.0:
            raise ConfigError(
                "outputs.statustext_per_minute",
                self.statustext_per_minute,
                "must be between 0.1 and 600",
            )
        if not 0.0 <= self.repeat_interval_s <= 3600.0:
            raise ConfigError(
                "outputs.repeat_interval_s", self.repeat_interval_s, "must be between 0 and 3600"
            )


@dataclass(frozen=True)
class Alert:
    """One alert text, before rate limiting and chunking."""

    severity: int
    text: str


def channel_phrase(channel: str | None) -> str:
    """'theta (pitch attitude)', 'elevator', or 'unknown channel'."""
    if not channel:
        return "unknown channel"
    label = STATE_LABELS.get(channel)
    return f"{channel} ({label})" if label else channel


def event_alert(event: FaultEvent) -> Alert:
    """The STATUSTEXT an event deserves; it names the filter of the mode the event left."""
    channel = channel_phrase(event.channel)
    # the filter the monitor goes on with; an identified airframe without a response model runs
    # its command-path tests alone, with no RKF or AKF to name
    using = event.mode.filter.upper() if event.source == "rakf" else "identified model"
    match event.type:
        case EventType.DETECTED:
            why = event.detail or f"NQI {event.nqi:.1f}"
            return Alert(WARNING, f"FDI: fault detected ({why}) - isolating")
        case EventType.ISOLATED:
            kind = event.fault_class.value if event.fault_class else "unclassified"
            text = f"FDI: {kind} fault {channel} - using {using}"
            if event.confidence is not None and math.isfinite(event.confidence):
                text += f", confidence {round(100 * event.confidence)}%"
            return Alert(CRITICAL, text)
        case EventType.CLEARED:
            what = event.fault_class.value if event.fault_class else ""
            what = f"{what} {event.channel or ''}".strip()
            return Alert(
                NOTICE, f"FDI: fault cleared{f' ({what})' if what else ''} - back to {using}"
            )
        case EventType.DROPOUT:
            return Alert(WARNING, f"FDI: no data on {channel} - left out of the filters")
        case EventType.STUCK:
            return Alert(WARNING, f"FDI: {channel} stuck at one value - left out of the filters")
        case EventType.RESTORED:
            return Alert(INFO, f"FDI: {channel} back ({event.detail}) - used again")
        case EventType.RESTART:
            return restart_alert(event.detail)
    raise ValueError(f"no alert text for event type {event.type!r}")


def restart_alert(reason: str) -> Alert:
    """The monitor restarted the filter ("reboot" of the autopilot or a data "gap")."""
    why = {"reboot": "autopilot reboot", "gap": "data gap"}.get(reason, reason)
    return Alert(NOTICE, f"FDI: filter restarted after {why}")


class RateLimiter:
    """Token bucket plus repeat suppression for alert texts (see the module docstring)."""

    def __init__(self, burst: int, per_minute: float, repeat_interval_s: float) -> None:
        self.burst = burst
        self.refill_per_s = per_minute / 60.0
        self.repeat_interval_s = repeat_interval_s
        self.tokens = float(burst)
        self._updated: float | None = None
        self._last: tuple[str, float] | None = None  # text and time of the last alert sent
        self.held: list[Alert] = []
        self.suppressed_repeats = 0
        self.held_total = 0

    def _refill(self, now: float) -> None:
        if self._updated is not None:
            self.tokens = min(self.burst, self.tokens + (now - self._updated) * self.refill_per_s)
        self._updated = now

    def offer(self, alert: Alert, now: float) -> list[Alert]:
        """Alerts to send now (0 or 1, or a summary first if some were held back)."""
        self._refill(now)
        # Only an immediate repeat is redundant: after another text, it changes the state again.
        if (
            self._last is not None
            and self._last[0] == alert.text
            and now - self._last[1] < self.repeat_interval_s
            and not self.held
        ):
            self.suppressed_repeats += 1
            return []
        self.held.append(alert)
        self.held_total += 1
        return self.release(now, refilled=True)

    def release(self, now: float, refilled: bool = False) -> list[Alert]:
        """Send what is held if a token is available: the alert itself, or one summary."""
        if not refilled:
            self._refill(now)
        if not self.held or self.tokens < 1.0:
            return []
        self.tokens -= 1.0
        if len(self.held) == 1:
            alert = self.held[0]
        else:
            last = self.held[-1]
            severity = min(a.severity for a in self.held)  # lower is more severe
            alert = Alert(
                severity, f"FDI: {len(self.held) - 1} alerts held back; last: {last.text}"
            )
        self.held_total -= len(self.held)
        self.held.clear()
        self._last = (alert.text, now)
        return [alert]


class AlertPolicy:
    """Decides what to send for each supervisor step and on each tick of the clock."""

    def __init__(
        self,
        config: AlertsConfig,
        module: types.ModuleType,
        measurement_names: Sequence[str] = STATE_NAMES,
        start_time: float = 0.0,
    ) -> None:
        self.config = config
        self.module = module
        self.measurement_names = tuple(measurement_names)
        self.start_time = start_time
        self.statustext = StatusTextBuilder(module)
        self.limiter = RateLimiter(
            config.statustext_burst, config.statustext_per_minute, config.repeat_interval_s
        )
        self.latest: StepResult | None = None
        # the periodic messages, when each is next due, and which are on with and without a
        # step to report (a rate of 0 is off): what periodic sends and next_due looks at
        self._due = dict.fromkeys(("heartbeat", "status", "named"), start_time)
        rates = (("status", config.status_rate_hz), ("named", config.named_value_rate_hz))
        self._periodic_before_steps = (("heartbeat", config.heartbeat_rate_hz),)
        self._periodic_with_steps = self._periodic_before_steps + tuple(
            (kind, rate) for kind, rate in rates if rate > 0
        )
        self._confidence: float | None = None  # of the current isolation, for FDI_STATUS
        self.sent_alerts: list[Alert] = []  # every alert text sent, in order (for stats)
        self.counts = {name: 0 for name in OUTBOUND_TYPES}

    # -- public ----------------------------------------------------------------------------
    def on_step(self, result: StepResult, now: float, restart: str | None = None) -> list[Any]:
        """Messages to send after this supervisor step: its alerts (:meth:`step_alerts`), then
        the periodic messages due (:meth:`periodic`)."""
        return self.step_alerts(result, now, restart) + self.periodic(now)

    def step_alerts(self, result: StepResult, now: float, restart: str | None = None) -> list[Any]:
        """The STATUSTEXT alerts of this supervisor step, which the rate limit lets through;
        it becomes the step the periodic messages report. The service sends these before it
        builds the periodic messages, so that an alert does not wait for telemetry.

        ``restart``: the monitor restarted the filter at this step ("reboot" of the autopilot
        or a data "gap"). A change of supervisor state sends FDI_STATUS at once, off its grid.
        """
        if self.latest is None or result.mode != self.latest.mode:
            self._due["status"] = min(self._due["status"], now)
        self.latest = result
        for event in result.events:
            if event.type == "isolated":
                self._confidence = event.confidence
            elif event.type == "cleared":
                self._confidence = None
        alerts = [event_alert(e) for e in result.events]
        if restart:
            alerts.insert(0, restart_alert(restart))
        out: list[Any] = []
        for alert in alerts:
            out += self._send_alerts(self.limiter.offer(alert, now))
        return out

    def link_alert(self, alert: Alert, now: float) -> list[Any]:
        """An alert about the link itself (the autopilot silent, data back). Not rate-limited:
        there are two per silence, and a silence lasts at least [link] silence_alert_s."""
        return self._send_alerts([alert])

    def tick(self, now: float) -> list[Any]:
        """Messages due with no new step: heartbeat, held-back alerts, periodic status."""
        return self._send_alerts(self.limiter.release(now)) + self.periodic(now)

    def next_due(self, now: float) -> float:
        """When :meth:`tick` next has something to send: ``now`` while alerts are held (they
        go when a token is back), else the next periodic message."""
        if self.limiter.held:
            return now
        return min(self._due[kind] for kind, _ in self._periodic_on())

    def stats(self) -> dict[str, Any]:
        return {
            "sent": dict(self.counts),
            "alerts_sent": len(self.sent_alerts),
            "alerts_held": self.limiter.held_total,
            "repeats_suppressed": self.limiter.suppressed_repeats,
        }

    # -- message builders ------------------------------------------------------------------
    def heartbeat(self) -> Any:
        m = self.module
        return m.MAVLink_heartbeat_message(
            m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, self._system_status(), 3
        )

    def fdi_status(self, result: StepResult, now: float) -> Any:
        channel_code = _CHANNEL_CODE.get(result.channel or "", CHANNEL_OTHER)
        if not result.channel:
            channel_code = 0
        missing = 0
        for name in result.missing:
            if name in self.measurement_names:
                missing |= 1 << self.measurement_names.index(name)
        return self.module.MAVLink_fdi_status_message(
            time_boot_ms=self._boot_ms(now),
            step=result.step & 0xFFFFFFFF,
            state=result.mode.code,
            active_filter=Filter(result.active_filter).code,
            fault_class=class_code(result.fault_class),
            channel=channel_code,
            channel_name=(result.channel or "").encode()[:16],
            nqi=_f(result.nqi),
            nqi_threshold=_f(result.nqi_threshold),
            test_statistic=_f(result.test_statistic),
            test_threshold=_f(result.test_threshold),
            eps_rkf=_f(result.eps_rkf),
            eps_akf=_f(result.eps_akf),
            confidence=_f(self._confidence),
            scale_factors=_nine(result.scale_factors),
            fading_factors=_nine(result.fading_factors),
            missing_mask=missing & 0xFFFF,
            rejected=1 if result.rejected else 0,
        )

    def named_values(self, result: StepResult, now: float) -> list[Any]:
        values = {
            "FDI_NQI": result.nqi,
            "FDI_TSTAT": result.test_statistic,
            "FDI_TTHR": result.test_threshold,
            "FDI_ERKF": result.eps_rkf,
            "FDI_EAKF": result.eps_akf,
        }
        boot = self._boot_ms(now)
        return [
            self.module.MAVLink_named_value_float_message(boot, name.encode(), float(value))
            for name, value in values.items()
            if value is not None and math.isfinite(value)
        ]

    # -- internals -------------------------------------------------------------------------
    def _send_alerts(self, alerts: list[Alert]) -> list[Any]:
        out = []
        for alert in alerts:
            self.sent_alerts.append(alert)
            out += self._count(self.statustext.build(alert.severity, alert.text))
        return out

    def periodic(self, now: float) -> list[Any]:
        """The periodic messages due at ``now``: heartbeat, FDI_STATUS, the named values."""
        out = []
        for kind, rate in self._periodic_on():
            if now >= self._due[kind]:
                out += self._count(self._periodic_message(kind, now))
                self._due[kind] = _advance(self._due[kind], now, rate)
        return out

    def _periodic_on(self) -> tuple[tuple[str, float], ...]:
        """The periodic messages on, with their rates: the heartbeat; once there is a step to
        report, FDI_STATUS and the named values too (unless their rate is 0)."""
        return self._periodic_before_steps if self.latest is None else self._periodic_with_steps

    def _periodic_message(self, kind: str, now: float) -> list[Any]:
        if kind == "heartbeat":
            return [self.heartbeat()]
        if kind == "status":
            return [self.fdi_status(self.latest, now)]
        return self.named_values(self.latest, now)

    def _count(self, msgs: list[Any]) -> list[Any]:
        for msg in msgs:
            self.counts[msg.get_type()] += 1
        return msgs

    def _boot_ms(self, now: float) -> int:
        return int(max(0.0, now - self.start_time) * 1000) & 0xFFFFFFFF

    def _system_status(self) -> int:
        m = self.module
        return m.MAV_STATE_STANDBY if self.latest is None else m.MAV_STATE_ACTIVE


_SEVERITY_NAME = {
    CRITICAL: "CRITICAL",
    ERROR: "ERROR",
    WARNING: "WARNING",
    NOTICE: "NOTICE",
    INFO: "INFO",
}


def alert_line(alert: Alert) -> str:
    """How an alert reads on a terminal or in the journal: '[CRITICAL] FDI: ...'."""
    return f"[{_SEVERITY_NAME.get(alert.severity, alert.severity)}] {alert.text}"


def _advance(due: float, now: float, rate_hz: float) -> float:
    """Next due time on a fixed grid; skips missed slots instead of bursting to catch up."""
    period = 1.0 / rate_hz
    due += period
    if due <= now:
        due = now + period
    return due


def _f(value: float | None) -> float:
    return float("nan") if value is None else float(value)


def _nine(values: Any) -> list[float]:
    seq = [float(v) for v in list(values)[:9]]
    return seq + [float("nan")] * (9 - len(seq))

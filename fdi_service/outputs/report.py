"""The replay report: events with log times, the run's statistics, what made them (version and
airframe file, :mod:`fdi_service.provenance`), and a one-screen summary.

The event journal (REPORT.events.jsonl) starts with one header record of ``"type":
"provenance"`` (the version and the airframe file's hash, written before any event so that a
journal of a flight without events, or one cut short, still says what watched it); every later
line is one event record, as in the report's ``events``. :func:`read_journal` splits the two."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

from fdi_service.model.linear_model import STATE_LABELS
from fdi_service.provenance import Provenance

MAX_SUMMARY_EVENTS = 12
PROVENANCE_RECORD = "provenance"  # the "type" of the journal's header record


def _number(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None  # JSON has no NaN/inf


class ReportBuilder:
    """Collects the events of MonitorSteps; ``time_s`` counts from ``origin_s`` (first frame).
    The report's ``provenance`` block is None when no provenance was given."""

    def __init__(self, origin_s: float | None = None, provenance: Provenance | None = None) -> None:
        self.origin_s = origin_s
        self.provenance = provenance
        self.events: list[dict[str, Any]] = []

    def add(self, monitor_step: Any) -> list[dict[str, Any]]:
        """Record the step's events; returns the new event records."""
        first = len(self.events)
        for event in monitor_step.step.events:
            origin = self.origin_s if self.origin_s is not None else 0.0
            fault_class = event.fault_class
            self.events.append(
                {
                    "time_s": round(monitor_step.time_s - origin, 6),
                    "boot_time_s": round(monitor_step.boot_time_s, 6),  # autopilot clock
                    "step": int(event.step),
                    "type": str(event.type),
                    "fault_class": None if fault_class is None else str(fault_class),
                    "channel": event.channel,
                    "nqi": _number(event.nqi),
                    "eps_rkf": _number(event.eps_rkf),
                    "eps_akf": _number(event.eps_akf),
                    "confidence": _number(event.confidence),
                    "detail": event.detail,
                }
            )
        return self.events[first:]

    def build(self, stats: dict[str, Any]) -> dict[str, Any]:
        provenance = None if self.provenance is None else self.provenance.as_dict()
        return {"provenance": provenance, "events": list(self.events), "stats": stats}


def write_report(path: str | Path, report: dict[str, Any]) -> None:
    """Write atomically: to a temporary name, synced to disk, then renamed over ``path``, so a
    crash or power loss leaves the old report or the new one, never half of one."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w") as fh:
        fh.write(json.dumps(report, indent=2, allow_nan=False) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    tmp.replace(path)


def events_path(report: str | Path) -> Path:
    """Where the events of ``report`` are written as they happen: REPORT.events.jsonl."""
    report = Path(report)
    return report.with_name(report.name + ".events.jsonl")


class EventJournal:
    """Events appended as they happen, one JSON object a line, flushed and synced to disk at
    once: events are few (a handful per flight), so a SIGKILL or a power loss loses none that
    was written. The file is started afresh for each run, with the header record of
    ``provenance`` first when one is given."""

    def __init__(self, path: str | Path, provenance: Provenance | None = None) -> None:
        self.path = Path(path)
        self._fh = self.path.open("w", encoding="utf-8")
        self.written = 0  # event records (the header is not counted)
        if provenance is not None:
            self._append([{"type": PROVENANCE_RECORD, **provenance.as_dict()}])

    def write(self, records: list[dict[str, Any]]) -> None:
        if records:
            self._append(records)
            self.written += len(records)

    def _append(self, records: list[dict[str, Any]]) -> None:
        for record in records:
            self._fh.write(json.dumps(record, allow_nan=False) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


def read_journal(path: str | Path) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """An event journal's provenance header (None in a journal without one) and its events.
    A last line cut short by a crash is left out (every whole line was synced)."""
    header: dict[str, Any] | None = None
    events: list[dict[str, Any]] = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if record.get("type") == PROVENANCE_RECORD and header is None and not events:
            header = {k: v for k, v in record.items() if k != "type"}
        else:
            events.append(record)
    return header, events


def _channel_label(channel: str | None) -> str:
    if channel is None:
        return "-"
    label = STATE_LABELS.get(channel)
    return f"{channel} ({label})" if label else channel


def _evidence(event: dict[str, Any]) -> str:
    """What an event rests on, for its summary line: its own account (the test, its statistic
    against the threshold: an identified airframe's held test counts samples, not an NQI), else
    its NQI."""
    if event.get("detail"):
        return f"  ({event['detail']})"
    return f"  NQI {event['nqi']:.1f}" if event.get("nqi") is not None else ""


def summary(report: dict[str, Any], log_name: str) -> str:
    """A one-screen text summary of a replay report."""
    s = report["stats"]
    lines = [
        f"replay {log_name}: {s.get('log_duration_s', 0.0):.1f} s of log in "
        f"{s.get('wall_time_s', 0.0):.2f} s",
        f"  frames {s['frames']} (bad {s['bad_frames']}), messages used {s['messages_used']}, "
        f"steps {s['steps']} (rejected {s.get('rejected_steps', 0)}, "
        f"restarts {s.get('restarts', 0)})",
    ]
    made_by = report.get("provenance")
    if made_by:
        lines.append(f"  by {Provenance(**made_by).line()}")
    reasons = s.get("rejected_reasons") or {}
    if reasons:
        reason, count = next(iter(reasons.items()))
        lines.append(f"  rejected steps: {count} x {reason}")
    if s.get("control_unknown_steps"):
        lines.append(
            f"  input unknown in {s['control_unknown_steps']} steps "
            "(no servo output within [ingest] control_hold_s)"
        )
    problems = {
        k: s[k]
        for k in ("foreign_ids", "duplicates", "out_of_order", "late", "reboots", "gaps")
        if s.get(k)
    }
    if problems:
        lines.append("  input: " + ", ".join(f"{k} {v}" for k, v in problems.items()))
    complaints = (s.get("reader") or {}).get("reader_complaints")
    if complaints:
        lines.append(f"  log reader: {complaints} lines of complaints about corrupt records")
    refused = s.get("refused") or {}
    if refused:
        shown = sorted(refused.items(), key=lambda kv: -kv[1])[:4]
        lines.append("  refused samples: " + ", ".join(f"{k} {v}" for k, v in shown))
    steps = max(1, int(s["steps"]))
    missing = s.get("missing_steps") or {}
    if missing:
        parts = [f"{c} {100.0 * n / steps:.0f}%" for c, n in missing.items()]
        lines.append("  channels missing: " + ", ".join(parts))
    dropouts = s.get("dropouts") or {}
    if dropouts:
        lines.append("  streams dropped: " + ", ".join(f"{m} x{n}" for m, n in dropouts.items()))
    events = report["events"]
    lines.append(f"  events: {len(events)}")
    for event in events[:MAX_SUMMARY_EVENTS]:
        what = event["type"]
        if event["fault_class"]:
            what += f" {event['fault_class']} {_channel_label(event['channel'])}"
        elif event["channel"]:  # a screen's (dropout, stuck, restored): the channel it screens
            what += f" {_channel_label(event['channel'])}"
        lines.append(
            f"    t={event['time_s']:8.2f} s  step {event['step']:6d}  {what}{_evidence(event)}"
        )
    if len(events) > MAX_SUMMARY_EVENTS:
        lines.append(f"    ... {len(events) - MAX_SUMMARY_EVENTS} more in the report")
    return "\n".join(lines)

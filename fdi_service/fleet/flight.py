"""One log -> one flight row and its event rows. Runs in a worker process (local or Dask).

Nothing a log does can end the batch: any failure (unreadable file, bad truth, a crash in the
replay) becomes the row's ``error`` with what was known until then.
"""

from __future__ import annotations

import hashlib
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fdi_service.fleet.discover import load_truth
from fdi_service.fleet.score import empty_score, score_flight

_CHUNK = 1 << 20


@dataclass
class FlightResult:
    """The row of flights.parquet for one log and its rows of events.parquet."""

    row: dict[str, Any]
    events: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0  # replay time in the worker (not part of the tables)


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        while chunk := fh.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def empty_row(path: Path, sha256: str | None) -> dict[str, Any]:
    return {
        "path": str(path),
        "name": path.name,
        "sha256": sha256,
        "log_kind": None,
        "duration_s": None,
        "frames": None,
        "bad_frames": None,
        "steps": None,
        "rejected_steps": None,
        "restarts": None,
        "events": None,
        "first_fault_s": None,
        "fault_class": None,
        "channel": None,
        "confidence": None,
        **empty_score(),
        "error": None,
        "airframe_problems": None,
        "version": None,
        "airframe": None,
        "airframe_sha256": None,
    }


def _event_rows(sha256: str | None, path: Path, events: list[dict[str, Any]]) -> list[dict]:
    keep = ("time_s", "boot_time_s", "step", "type", "fault_class", "channel", "nqi", "confidence")
    return [
        {"sha256": sha256, "path": str(path), "index": i, **{k: e.get(k) for k in keep},
         "detail": None if e.get("detail") is None else str(e["detail"])}
        for i, e in enumerate(events)
    ]  # fmt: skip


def _fill(row: dict[str, Any], report: dict[str, Any]) -> None:
    stats, events = report["stats"], report["events"]
    row.update(
        log_kind=stats.get("log_kind"),
        duration_s=stats.get("log_duration_s"),
        frames=stats.get("frames"),
        bad_frames=stats.get("bad_frames"),
        steps=stats.get("steps"),
        rejected_steps=stats.get("rejected_steps"),
        restarts=stats.get("restarts"),
        events=len(events),
        airframe_problems="; ".join(stats.get("airframe_problems") or []) or None,
    )
    detected = next((e for e in events if e["type"] == "detected"), None)
    isolated = next((e for e in events if e["type"] == "isolated"), None)
    row["first_fault_s"] = None if detected is None else detected["time_s"]
    if isolated is not None:
        row.update(
            fault_class=isolated["fault_class"],
            channel=isolated["channel"],
            confidence=isolated["confidence"],
        )


def replay_flight(path: str | Path, config: dict[str, Any]) -> FlightResult:
    """Replay the log at ``path`` with ``config``; score it if a truth file is beside it."""
    from fdi_service.provenance import for_config
    from fdi_service.replay import replay_log

    path = Path(path)
    sha256 = None
    row = empty_row(path, sha256)
    row.update(for_config(config).as_dict())  # also in the row of a log that fails
    truth = None
    try:
        sha256 = row["sha256"] = sha256_of(path)
        truth = load_truth(path)
    except (OSError, ValueError) as exc:  # the replay still runs; the row says what was wrong
        row["error"] = _describe(exc)
    try:
        result = replay_log(path, config)
    except Exception as exc:  # one bad log is a row with its error, never the end of the batch
        row["error"] = _describe(exc)
        return FlightResult(row)
    report = result.report
    _fill(row, report)
    if not row["steps"]:
        row["error"] = row["error"] or (
            f"no usable data: {row['frames']} frames ({row['bad_frames']} bad), 0 monitor steps"
        )
    if truth is not None:
        row.update(score_flight(report["events"], truth))
    wall = float(report["stats"].get("wall_time_s") or 0.0)
    return FlightResult(row, _event_rows(sha256, path, report["events"]), wall)


def _describe(exc: BaseException) -> str:
    """The error's type and text; for an unexpected one also where it was raised."""
    from fdi_service.replay import ReplayError

    if isinstance(exc, ReplayError | OSError | ValueError):
        return f"{type(exc).__name__}: {exc}"
    where = traceback.extract_tb(exc.__traceback__)[-1:] if exc.__traceback__ else []
    at = f" (at {Path(where[0].filename).name}:{where[0].lineno})" if where else ""
    text = str(exc) or type(exc).__name__
    return f"{type(exc).__name__}: {text}{at}"

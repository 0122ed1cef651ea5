"""Per-flight score of the monitor's events against an ALFA-format truth (pure).

``score_flight`` is the one place the fleet scores a flight; when ``fdi-service score`` has its
own scoring function this is the function to point at it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

DETECTION_WINDOW_S = 5.0

SCORE_COLUMNS = (
    "truth_type",
    "truth_class",
    "truth_channel",
    "truth_onset_s",
    "detected",
    "detection_time_s",
    "detection_delay_s",
    "detected_within_5s",
    "false_alarms",
    "class_correct",
    "channel_correct",
)


def _onset(truth: dict[str, Any]) -> float | None:
    starts = [f.get("failure_start_s") for f in truth.get("failures") or []]
    starts = [float(s) for s in starts if isinstance(s, int | float)]
    if not starts and isinstance(truth.get("failure_start_s"), int | float):
        starts = [float(truth["failure_start_s"])]
    return min(starts) if starts else None


def _truth_class(truth: dict[str, Any]) -> str | None:
    if truth.get("failure_class"):
        return str(truth["failure_class"])
    kind = truth.get("failure_type")
    if kind in (None, "none"):
        return None
    # ALFA's failures are all of actuators (engine, elevator, aileron, rudder)
    return "actuator"


def score_flight(events: Sequence[dict[str, Any]], truth: dict[str, Any]) -> dict[str, Any]:
    """Detection time and delay, detected within 5 s, false alarms before onset, class/channel.

    A healthy flight (no onset) counts every detection as a false alarm; its ``detected`` and
    ``detected_within_5s`` are None (there was nothing to detect). ``class_correct`` and
    ``channel_correct`` judge the first isolation at or after onset (None if there is none).
    """
    onset = _onset(truth)
    detections = [float(e["time_s"]) for e in events if e["type"] == "detected"]
    before = [t for t in detections if onset is None or t < onset]
    after = [t for t in detections if onset is not None and t >= onset]
    first = after[0] if after else None
    delay = None if first is None else round(first - onset, 6)
    isolated = [
        e for e in events if e["type"] == "isolated" and onset is not None and e["time_s"] >= onset
    ]
    truth_class = _truth_class(truth)
    truth_channel = truth.get("failure_channel")
    iso = isolated[0] if isolated else None
    return {
        "truth_type": str(truth.get("failure_type") or "none"),
        "truth_class": truth_class,
        "truth_channel": None if truth_channel is None else str(truth_channel),
        "truth_onset_s": onset,
        "detected": None if onset is None else first is not None,
        "detection_time_s": first,
        "detection_delay_s": delay,
        "detected_within_5s": None
        if onset is None
        else (delay is not None and delay <= DETECTION_WINDOW_S),
        "false_alarms": len(before),
        "class_correct": None if iso is None else iso["fault_class"] == truth_class,
        "channel_correct": None if iso is None else iso["channel"] == truth_channel,
    }


def empty_score() -> dict[str, Any]:
    """The score columns of a flight without truth (all null)."""
    return dict.fromkeys(SCORE_COLUMNS)


def finite(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None

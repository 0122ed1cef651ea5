"""Per-flight score columns of the monitor's events against an ALFA-format truth (pure).

``score_flight`` is the one place the fleet scores a flight: it calls the scoring of
``fdi-service score`` (fdi_service.evaluation.scoring) and maps it onto the table's columns.
"""

from __future__ import annotations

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


def _truth_class(truth: dict[str, Any]) -> str | None:
    if truth.get("failure_class"):
        return str(truth["failure_class"])
    kind = truth.get("failure_type")
    if kind in (None, "none"):
        return None
    # ALFA's failures are all of actuators (engine, elevator, aileron, rudder)
    return "actuator"


def score_flight(events: Sequence[dict[str, Any]], truth: dict[str, Any]) -> dict[str, Any]:
    """The flight's score columns, from ``fdi-service score``'s per-flight scoring.

    Detection time and delay (the first detection at or after onset), detected within 5 s,
    false alarms (detections before onset; in a healthy flight, every detection), and whether
    the first isolation after that detection names the failure's class and channel (ALFA's
    engine is the throttle). A healthy flight's ``detected`` and ``detected_within_5s`` are
    None: there was nothing to detect.
    """
    from fdi_service.evaluation.scoring import score_flight as score_report

    scored = score_report({"events": list(events), "stats": {}}, truth, DETECTION_WINDOW_S)
    onset = scored["failure_start_s"]
    truth_class = _truth_class(truth)
    truth_channel = truth.get("failure_channel")
    named = scored["fault_class"] is not None
    return {
        "truth_type": str(truth.get("failure_type") or "none"),
        "truth_class": truth_class,
        "truth_channel": None if truth_channel is None else str(truth_channel),
        "truth_onset_s": onset,
        "detected": None if onset is None else scored["first_detected_s"] is not None,
        "detection_time_s": scored["first_detected_s"],
        "detection_delay_s": scored["delay_s"],
        "detected_within_5s": None if onset is None else scored["detected_in_window"],
        "false_alarms": scored["false_alarms"],
        "class_correct": scored["fault_class"] == truth_class if named else None,
        "channel_correct": (
            scored["part_right"] or scored["channel"] == truth_channel if named else None
        ),
    }


def empty_score() -> dict[str, Any]:
    """The score columns of a flight without truth (all null)."""
    return dict.fromkeys(SCORE_COLUMNS)

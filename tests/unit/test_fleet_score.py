"""The per-flight score and the synthetic fleet's plan (pure)."""

from __future__ import annotations

import math

from fdi_service.fleet.score import score_flight
from sim_bridge.fleet import plan_fleet, truth_record


def _event(kind: str, t: float, cls: str | None = None, ch: str | None = None) -> dict:
    return {"type": kind, "time_s": t, "step": round(10 * t), "fault_class": cls, "channel": ch}


TRUTH = {
    "failure_type": "elevator",
    "failure_class": "actuator",
    "failure_channel": "elevator",
    "failure_start_s": 50.0,
    "failures": [{"failure_start_s": 50.0}],
}


def test_detection_delay_false_alarms_and_isolation() -> None:
    events = [
        _event("detected", 10.0),
        _event("isolated", 12.0, "sensor", "q"),
        _event("detected", 53.5),
        _event("isolated", 55.5, "actuator", "elevator"),
    ]
    score = score_flight(events, TRUTH)
    assert score["false_alarms"] == 1
    assert score["detection_delay_s"] == 3.5 and score["detected_within_5s"] is True
    assert score["class_correct"] is True and score["channel_correct"] is True


def test_late_detection_is_outside_the_window_and_alfa_types_are_actuators() -> None:
    alfa = {"failure_type": "engine", "failure_channel": "throttle", "failure_start_s": 100.0}
    score = score_flight([_event("detected", 106.0)], alfa)
    assert score["detected"] is True and score["detected_within_5s"] is False
    assert score["truth_class"] == "actuator" and score["class_correct"] is None


def test_healthy_flight_counts_every_detection_as_false_alarm() -> None:
    healthy = {"failure_type": "none", "failure_start_s": None, "failures": []}
    score = score_flight([_event("detected", 3.0), _event("detected", 30.0)], healthy)
    assert score["false_alarms"] == 2 and score["detected"] is None


def test_fleet_plan_is_fixed_by_the_seed_and_truth_matches_the_fault() -> None:
    a, b = plan_fleet(20, seed=4, duration_s=600.0), plan_fleet(20, seed=4, duration_s=600.0)
    assert a == b and a != plan_fleet(20, seed=5, duration_s=600.0)
    faulty = [p for p in a if p.fault is not None]
    assert faulty and len(faulty) < len(a) + 1
    for plan in faulty:
        truth = truth_record(plan, first_frame_s=0.0, fidelity="linear")
        assert truth["failure_start_s"] == plan.fault.start
        assert 10.0 <= truth["failure_start_s"] <= 360.0
        end = truth["failure_end_s"]
        assert end is None or (math.isfinite(end) and end > truth["failure_start_s"])
        assert truth["failures"][0]["failure_spec"] == plan.fault.spec

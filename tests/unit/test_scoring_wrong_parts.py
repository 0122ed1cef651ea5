"""Scoring against ALFA-format truth: parts named that did not fail, and delays per class."""

from __future__ import annotations

from fdi_service.evaluation.scoring import (
    failed_parts,
    format_scores,
    score_flight,
    summarise,
)


def _event(kind: str, t: float, channel: str | None = None, cls: str = "actuator") -> dict:
    return {
        "type": kind,
        "time_s": t,
        "step": round(10 * t),
        "fault_class": cls if channel else None,
        "channel": channel,
        "detail": f"{channel}: test",
    }


def _report(*events: dict, duration: float = 200.0) -> dict:
    return {"events": list(events), "stats": {"log": "x.tlog", "log_duration_s": duration}}


def _truth(kind: str | None, subtype: str | None = None, onset: float | None = 100.0) -> dict:
    return {"failure_type": kind, "failure_subtype": subtype, "failure_start_s": onset}


def _named(t: float, channel: str, cls: str = "actuator") -> tuple[dict, dict]:
    return _event("detected", t, channel, cls), _event("isolated", t, channel, cls)


def test_a_second_part_after_an_engine_failure_is_wrong_with_its_name_and_time() -> None:
    report = _report(
        *_named(101.0, "throttle"),
        _event("isolated", 108.5, "elevator"),
        _event("isolated", 109.0, "throttle"),  # the failed part again: not wrong
        _event("isolated", 112.0, "q", "sensor"),
    )
    score = score_flight(report, _truth("engine", "full_power_loss"), 5.0)
    assert score["part_right"] and score["false_alarms"] == 0
    assert [(w["channel"], w["time_s"]) for w in score["wrong_parts"]] == [
        ("elevator", 108.5),
        ("q", 112.0),
    ]
    assert score["wrong_parts"][1]["fault_class"] == "sensor"


def test_the_other_aileron_is_right_only_where_both_failed() -> None:
    both = _report(*_named(66.5, "aileron_left"), _event("isolated", 68.0, "aileron_right"))
    assert score_flight(both, _truth("aileron", "both_stuck_zero"), 5.0)["wrong_parts"] == []
    one = _report(*_named(113.0, "aileron_right"), _event("isolated", 115.0, "aileron_left"))
    wrong = score_flight(one, _truth("aileron", "right_stuck_zero"), 5.0)["wrong_parts"]
    assert [w["channel"] for w in wrong] == ["aileron_left"]
    assert failed_parts("aileron", "left_stuck_zero") == {"aileron", "aileron_left"}
    assert failed_parts("rudder_and_aileron", "rudder_zero_left_aileron") == {
        "rudder",
        "aileron",
        "aileron_left",
    }


def test_a_wrong_first_name_counts_and_a_false_alarm_before_the_onset_does_not() -> None:
    report = _report(*_named(50.0, "rudder"), *_named(102.0, "elevator"))
    score = score_flight(report, _truth("engine"), 5.0)
    assert score["false_alarms"] == 1
    assert [w["channel"] for w in score["wrong_parts"]] == ["elevator"]
    healthy = score_flight(_report(*_named(20.0, "elevator")), _truth(None, onset=None), 5.0)
    assert healthy["wrong_parts"] == [] and healthy["false_alarms"] == 1


def test_summary_totals_wrong_parts_and_gives_each_class_beside_the_rls_baseline() -> None:
    flights = [
        score_flight(
            _report(*_named(102.0, "throttle"), _event("isolated", 110.0, "elevator")),
            _truth("engine"),
            5.0,
        ),
        score_flight(_report(*_named(101.0, "throttle")), _truth("engine"), 5.0),
        score_flight(_report(*_named(100.5, "rudder")), _truth("rudder", "stuck_right"), 5.0),
        score_flight(_report(*_named(109.0, "elevator")), _truth("elevator"), 5.0),  # late
    ]
    summary = summarise(flights, 5.0)
    assert summary["wrong_parts"] == 1 and summary["flights_with_wrong_parts"] == 1
    assert summary["by_class"] == {
        "elevator": {
            "failures": 1,
            "detected": 1,
            "within_window": 0,
            "mean_delay_s": 9.0,
            "rls_baseline_delay_s": 0.36,
        },
        "engine": {
            "failures": 2,
            "detected": 2,
            "within_window": 2,
            "mean_delay_s": 1.5,
            "rls_baseline_delay_s": 2.28,
        },
        "rudder": {
            "failures": 1,
            "detected": 1,
            "within_window": 1,
            "mean_delay_s": 0.5,
            "rls_baseline_delay_s": 0.21,
        },
    }
    text = format_scores(flights, summary)
    assert "elevator at 110.0 s" in text
    assert "wrong parts named after a failure: 1 in 1 flights" in text
    assert "engine" in text and "RLS baseline 2.28 s" in text
    assert "elevator             0 of 1 within 5 s, 1 detected, mean delay 9.00 s" in text

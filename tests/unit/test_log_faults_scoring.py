"""The scorer of faults written into logs: the naming rule, the fault list, one replay's score."""

from __future__ import annotations

import pytest

from fdi_service.evaluation.log_faults import (
    DEFAULT_FAULTS,
    FaultSpec,
    LogFault,
    LogFaultError,
    named_right,
    parse_faults,
    score_replay,
    summarise,
)

Q2 = LogFault("gyro_q", "SCALED_IMU2", "bias", 0.05, 40.0)
Q1 = LogFault("gyro_q", "RAW_IMU", "bias", 0.05, 40.0)
PITOT = LogFault("airspeed", "pitot", "stuck", 0.0, 40.0)
BARO = LogFault("baro_alt", "baro", "drift", 0.5, 40.0)
RUDDER = LogFault("rudder", "servo4", "at", 1500.0, 40.0)  # ALFA's "rudder stuck at zero"
# ALFA's rudder and left aileron stuck at zero together
TWO = LogFault("rudder+aileron_left", "servo4+servo5", "at", 1500.0, 40.0)


@pytest.mark.parametrize(
    ("fault", "fault_class", "name", "right"),
    [
        (Q2, "sensor", "q", True),  # today's identified monitor: the measurement alone
        (Q2, "sensor", "gyro q, IMU 2", True),
        (Q2, "sensor", "gyro q, IMU 1", False),
        (Q1, "sensor", "gyro q, IMU 1", True),
        (Q1, "sensor", "gyro q (RAW_IMU)", True),
        (Q2, "sensor", "gyro p, IMU 2", False),
        (Q2, "actuator", "q", False),
        (Q2, "sensor", None, False),
        (PITOT, "sensor", "airspeed (pitot)", True),
        (PITOT, "sensor", "airspeed", True),
        (PITOT, "sensor", "airspeed (GPS/wind)", False),
        (PITOT, "sensor", "groundspeed", False),
        (BARO, "sensor", "baro altitude", True),
        (BARO, "sensor", "GPS altitude", False),
        (BARO, "sensor", "q", False),
        (RUDDER, "actuator", "rudder", True),
        (RUDDER, "actuator", "aileron_left", False),
        (RUDDER, "actuator", "rudder+aileron_left", False),
        (RUDDER, "sensor", "rudder", False),
        (RUDDER, "actuator", None, False),
        (TWO, "actuator", "rudder", True),  # one of the two: the row wants both (below)
        (TWO, "actuator", "aileron_left", True),
        (TWO, "actuator", "aileron_right", False),
        (TWO, "sensor", "rudder", False),
    ],
)
def test_named_right_matches_the_quantity_and_the_unit_where_one_is_named(
    fault, fault_class, name, right
):
    assert named_right(fault, fault_class, name) is right


def test_parse_faults_reads_units_and_sizes_and_refuses_bad_items():
    assert parse_faults(None) == DEFAULT_FAULTS
    assert parse_faults("bias:gyro_q@SCALED_IMU2=0.05, stuck:airspeed") == (
        FaultSpec("bias", "gyro_q", 0.05, "SCALED_IMU2"),
        FaultSpec("stuck", "airspeed", 0.0, None),
    )
    with pytest.raises(LogFaultError, match="SIZE must be a number"):
        parse_faults("bias:gyro_q=fast")
    with pytest.raises(LogFaultError, match="carried by the pitot"):
        parse_faults("bias:airspeed@RAW_IMU=1")
    with pytest.raises(LogFaultError, match="KIND:QUANTITY"):
        parse_faults("gyro_q")
    assert parse_faults("at:rudder=1100,stuck:elevator@servo2") == (
        FaultSpec("at", "rudder", 1100.0, None),
        FaultSpec("stuck", "elevator", 0.0, "servo2"),
    )
    with pytest.raises(LogFaultError, match="rudder is driven by a servo"):
        parse_faults("at:rudder@RAW_IMU=1500")
    with pytest.raises(LogFaultError, match="servo4 drives a part"):
        parse_faults("bias:gyro_q@servo4=0.05")
    with pytest.raises(LogFaultError, match="quantity 'flap'"):
        parse_faults("at:flap=1500")
    assert parse_faults(
        "at:rudder+aileron_left=1500, at: rudder + aileron_left @ servo4 + servo5 =1500"
    ) == (
        FaultSpec("at", "rudder+aileron_left", 1500.0, None),
        FaultSpec("at", "rudder+aileron_left", 1500.0, "servo4+servo5"),
    )
    with pytest.raises(LogFaultError, match="each part is driven by a servo of its own"):
        parse_faults("at:rudder+aileron_left@servo4=1500")
    with pytest.raises(LogFaultError, match="only with other parts"):
        parse_faults("at:rudder+rudder=1500")
    with pytest.raises(LogFaultError, match="nor parts joined"):
        parse_faults("bias:gyro_q+rudder=0.05")
    with pytest.raises(LogFaultError, match=r"^--faults 'at:rudder': a servo output reads 500"):
        parse_faults("at:rudder")  # no size: 0 us, a servo not driven at all (no unit said)
    with pytest.raises(LogFaultError, match="driven by different servos"):
        parse_faults("at:rudder+aileron_left@servo4+servo4=1500")


def test_a_parts_fault_goes_on_the_servo_the_airframe_maps_to_it(tmp_path):
    spec = FaultSpec("at", "rudder", 1500.0)
    assert spec.units(tmp_path / "any.tlog", {"rudder": 4, "elevator": 2}) == ("servo4",)
    assert spec.units(tmp_path / "any.tlog", {"elevator": 2}) == ()  # none: the row is skipped
    assert FaultSpec("at", "rudder", 1500.0, "servo7").units(tmp_path / "any.tlog") == ("servo7",)
    both = FaultSpec("at", "rudder+aileron_left", 1500.0)
    assert both.units(tmp_path / "any.tlog", {"rudder": 4, "aileron_left": 5}) == ("servo4+servo5",)
    assert both.units(tmp_path / "any.tlog", {"rudder": 4}) == ()  # one unmapped: skipped


def test_parts_failing_together_are_named_right_once_each_is_named():
    """ALFA's rudder and left aileron stuck at once: the aileron found first (the pair), the
    rudder seconds later (its held test); named right once both are, within the 5 s."""
    events = [
        _event("detected", 40.6),
        _event("isolated", 40.6, "actuator", "aileron_left"),
        _event("isolated", 43.6, "actuator", "rudder"),
    ]
    row = score_replay(TWO, events, baseline=[], failure_onset_s=None)
    assert row["delay_s"] == pytest.approx(0.6) and row["named_as"] == "actuator aileron_left"
    assert row["named_right"] and row["all_parts_named_s"] == pytest.approx(3.6)
    assert row["others_named"] == [] and row["named_during_fault"]
    late = [*events[:2], _event("isolated", 45.5, "actuator", "rudder")]  # 5.5 s after
    row = score_replay(TWO, late, baseline=[], failure_onset_s=None)
    assert not row["named_right"] and row["named_during_fault"]
    assert row["all_parts_named_s"] == pytest.approx(5.5)
    alone = score_replay(TWO, events[:2], baseline=[], failure_onset_s=None)
    assert not alone["named_right"] and alone["all_parts_named_s"] is None
    assert not alone["named_during_fault"]
    single = score_replay(RUDDER, [_event("isolated", 41.0, "actuator", "rudder")], [], None)
    assert single["named_right"] and single["all_parts_named_s"] is None  # one part: no column


def test_a_stuck_part_is_named_right_and_what_else_is_named_is_listed():
    events = [
        _event("detected", 43.8),
        _event("isolated", 43.8, "actuator", "rudder"),
        _event("isolated", 47.0, "actuator", "aileron_left"),
        _event("isolated", 49.0, "sensor", "gyro r, IMU 2"),
        _event("isolated", 50.0, "actuator", "aileron_left"),
        _event("isolated", 81.0, "actuator", "throttle"),  # the real failure's, after its onset
    ]
    row = score_replay(RUDDER, events, baseline=[], failure_onset_s=80.0)
    assert row["delay_s"] == pytest.approx(3.8) and row["window_s"] == 5.0
    assert row["detected_in_window"] and row["named_right"]
    assert row["named_as"] == "actuator rudder"
    assert row["others_named"] == ["actuator aileron_left", "sensor gyro r, IMU 2"]
    (line,) = summarise([{"log": "a", **row}])
    assert line["others_named"] == 1 and line["named_right"] == 1
    alone = score_replay(RUDDER, events[:2], baseline=[], failure_onset_s=None)
    assert alone["others_named"] == []


def _event(kind, t, fault_class=None, channel=None):
    return {"type": kind, "time_s": t, "fault_class": fault_class, "channel": channel}


def test_score_replay_delay_name_false_alarm_clearing_and_the_failure_after():
    fault = LogFault("gyro_q", "SCALED_IMU2", "bias", 0.05, 40.0, 60.0)
    events = [
        _event("detected", 41.5),
        _event("isolated", 41.5, "sensor", "gyro q, IMU 2"),
        _event("cleared", 63.0, "sensor", "gyro q, IMU 2"),
        _event("isolated", 81.0, "actuator", "throttle"),
    ]
    row = score_replay(fault, events, baseline=[], failure_onset_s=80.0)
    assert row["delay_s"] == 1.5 and row["detected_in_window"] and row["named_right"]
    assert not row["false_alarm"] and not row["baseline_alarm"]
    assert row["cleared_in_5s"] is True and row["failure_found_5s"] is True
    assert row["raised_again"] is False  # nothing in the 5 s after the clearing
    flapping = [*events[:3], _event("detected", 63.4)]
    assert score_replay(fault, flapping, [], 80.0)["raised_again"] is True
    late = score_replay(fault, [_event("detected", 42.5), _event("detected", 30.0)], [], None)
    assert late["detected_in_5s"] and not late["detected_in_window"]  # 2.5 s > the 2 s window
    assert late["false_alarm"] and not late["named_right"] and late["cleared_in_5s"] is False
    assert late["failure_found_5s"] is None and late["raised_again"] is None  # never cleared


def test_summarise_counts_skips_and_groups_the_gyro_biases():
    ok = score_replay(Q2, [_event("isolated", 41.0, "sensor", "q")], [], None)
    miss = score_replay(Q1, [], [], None)
    skipped = {"kind": "stuck", "quantity": "airspeed", "unit": "pitot", "size": 0.0}
    rows = [{"log": "a", **ok}, {"log": "a", **miss}, {"log": "b", **skipped, "skipped": "x: y"}]
    lines = {(s["quantity"], s["unit"]): s for s in summarise(rows)}
    assert lines[("gyro_q", "SCALED_IMU2")]["detected_in_window"] == 1
    assert lines[("gyro (all)", "all IMUs")]["cases"] == 2
    assert lines[("gyro (all)", "all IMUs")]["named_right"] == 1
    assert lines[("airspeed", "pitot")]["cases"] == 0
    assert lines[("airspeed", "pitot")]["skipped"] == 1


def test_an_alarm_after_the_real_failure_is_not_the_sensor_fault_found():
    row = score_replay(Q2, [_event("detected", 80.5)], [], failure_onset_s=80.0)
    assert row["delay_s"] is None and not row["detected_in_5s"]


def test_a_fault_after_the_real_failure_is_scored_on_the_sensor_events_alone():
    """Written 3 s after the failure's onset (``--after-failure 3``): the failure's own
    detection and naming are neither the fault found nor a false alarm before it."""
    fault = LogFault("gyro_p", "RAW_IMU", "bias", 0.05, 83.0)
    failure = [_event("detected", 80.4), _event("isolated", 80.4, "actuator", "throttle")]
    named = _event("isolated", 84.6, "sensor", "gyro p, IMU 1")
    row = score_replay(fault, [*failure, named], baseline=failure, failure_onset_s=80.0)
    assert row["delay_s"] == 1.6 and row["detected_in_window"] and row["named_right"]
    assert not row["false_alarm"] and not row["baseline_alarm"]
    assert row["found_during_fault"] and row["named_during_fault"]
    assert row["failure_found_5s"] is True
    unnamed = score_replay(fault, failure, baseline=failure, failure_onset_s=80.0)
    assert unnamed["delay_s"] is None and not unnamed["found_during_fault"]
    assert not unnamed["false_alarm"] and unnamed["failure_found_5s"] is True
    # a sensor named after the failure but before the fault is a false alarm
    early = _event("isolated", 81.0, "sensor", "airspeed (pitot)")
    assert score_replay(fault, [*failure, early, named], failure, 80.0)["false_alarm"]
    # written 1 s before the failure (``--after-failure -1``): found before the onset, named
    # after the actuator is
    before = LogFault("gyro_p", "RAW_IMU", "bias", 0.05, 79.0)
    events = [_event("detected", 79.1), *failure[1:], _event("isolated", 80.6, "sensor",
              "gyro p, IMU 1")]  # fmt: skip
    row = score_replay(before, events, failure, 80.0, around_failure=True)
    assert row["delay_s"] == pytest.approx(0.1) and row["named_right"] and not row["false_alarm"]
    assert row["named_during_fault"] and row["failure_found_5s"] is True
    alone = score_replay(before, events, failure, 80.0)  # scored up to the onset: not named
    assert not alone["named_right"] and alone["named_as"] == "actuator throttle"


def test_every_start_lies_in_the_nominal_part_after_the_arming():
    from fdi_service.evaluation.log_faults import fault_starts

    truth = {"failure_start_s": 30.3}
    assert fault_starts(truth, 40.0, 10.0, every_s=5.0) == [15.0, 20.0, 25.0]  # 25 + 5 < 30.3
    assert fault_starts({}, 30.3, 10.0, every_s=5.0) == [15.0, 20.0, 25.0]  # to the log's end
    assert fault_starts({"failure_start_s": 30.0}, 40.0, 10.0, every_s=5.0) == [15.0, 20.0, 25.0]
    assert fault_starts({"failure_start_s": 19.0}, 40.0, 10.0, every_s=5.0) == []  # too short
    assert fault_starts(truth, 40.0, 10.0) == [15.15]  # once, half-way
    assert fault_starts(truth, 40.0, 10.0, after_failure_s=3.0) == [33.3]


def test_faults_after_the_failure_skip_a_flight_without_one(tmp_path):
    from fdi_service.evaluation.log_faults import NO_FAILURE, fault_start_s, score_flight

    assert fault_start_s({"failure_start_s": 80.0}, 200.0, 3.0) == 83.0
    assert fault_start_s({"failure_start_s": 80.0}, 200.0) == 40.0
    assert fault_start_s({"failure_start_s": None}, 200.0, 3.0) == 100.0
    spec = FaultSpec("bias", "gyro_q", 0.05, "SCALED_IMU2")
    rows = score_flight(0, tmp_path / "x.tlog", {}, {}, {}, (spec,), None, tmp_path, 3.0)
    assert rows == [{"log": "x.tlog", "kind": "bias", "quantity": "gyro_q",
                     "unit": "SCALED_IMU2", "size": 0.05, "skipped": NO_FAILURE}]  # fmt: skip

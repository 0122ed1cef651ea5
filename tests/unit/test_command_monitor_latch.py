"""The identified airframe's monitor names a further part after a failure only on evidence that
holds in the new regime (frozen or pair tests), never on the nominal-flight models; after a
sensor fault every test goes on; its modes move only by the arrows of Fig. B-1's table."""

from __future__ import annotations

import numpy as np
import pytest

from fdi_service.airframes import load_airframe
from fdi_service.command_monitor import AFTER_A_FAILURE, CommandMonitor
from fdi_service.estimation.command_path import CommandStep, Finding
from fdi_service.estimation.redundancy import RedundancyFinding
from fdi_service.estimation.types import FaultClass, Mode


@pytest.fixture
def monitor() -> CommandMonitor:
    return CommandMonitor(load_airframe("carbonz"))


def _step(*findings: Finding, response_stat: np.ndarray | None = None) -> CommandStep:
    empty = np.zeros(5)
    stat = np.zeros(0) if response_stat is None else response_stat
    return CommandStep(True, empty, empty, empty, tuple(findings), response_stat=stat)


def _named(monitor: CommandMonitor, *findings: Finding) -> list[tuple[str, str | None]]:
    return [(e.type, e.channel) for e in monitor._decide(_step(*findings))]


def test_after_an_engine_failure_the_residual_and_response_tests_name_no_other_part(monitor):
    assert {"frozen", "held", "pair"} == AFTER_A_FAILURE
    engine = Finding("throttle", "frozen", 200.0, 164.0)
    assert _named(monitor, engine) == [("detected", "throttle"), ("isolated", "throttle")]
    glide = Finding("elevator", "residual", 600.0, 490.0)  # the loop's law off in the glide
    roll = Finding("rudder", "response", 95.0, 92.0, measurement="p")
    assert _named(monitor, glide) == [] and _named(monitor, roll) == []
    stuck = Finding("elevator", "frozen", 300.0, 130.0)  # an output that stopped: still valid
    assert _named(monitor, stuck) == [("isolated", "elevator")]
    held = Finding("rudder", "held", 9.0, 9.0)  # one value 9 samples in a row: valid too
    assert _named(monitor, held) == [("isolated", "rudder")]
    assert monitor._latch.parts == ["throttle", "elevator", "rudder"]


def test_both_ailerons_in_one_step_are_named_but_not_a_residual_beside_them(monitor):
    left = Finding("aileron_left", "frozen", 36.7, 27.6)
    right = Finding("aileron_right", "frozen", 36.7, 27.6)
    rudder = Finding("rudder", "residual", 1600.0, 1456.0)  # a smaller ratio, the same step
    assert _named(monitor, left, right, rudder) == [
        ("detected", "aileron_left"),
        ("isolated", "aileron_left"),
        ("isolated", "aileron_right"),
    ]


def test_two_outputs_of_one_command_that_disagree_name_a_part_after_a_failure(monitor):
    _named(monitor, Finding("throttle", "frozen", 200.0, 164.0))
    pair = Finding("aileron_right", "pair", 170.0, 23.9)
    assert _named(monitor, pair) == [("isolated", "aileron_right")]


def test_a_pair_with_the_failed_part_names_not_its_partner_after_the_failure(monitor):
    """A mixing pair parted by the failure already named is no evidence against its other
    output (the rudder of a rudder / aileron pair after a left aileron failure); a pair of two
    healthy outputs still is."""
    _named(monitor, Finding("aileron_left", "frozen", 36.7, 27.6))
    parted = Finding("rudder", "pair", 408.0, 67.7, partner="aileron_left")
    assert _named(monitor, parted) == []
    healthy = Finding("rudder", "pair", 408.0, 67.7, partner="elevator")
    assert _named(monitor, healthy) == [("isolated", "rudder")]


def test_after_a_sensor_fault_every_test_still_names_a_part(monitor):
    roll = Finding("roll", "response", 80.0, 40.0, measurement="roll", fault_class="sensor")
    assert _named(monitor, roll) == [("detected", "roll"), ("isolated", "roll")]
    assert monitor._latch.mode is Mode.SENSOR_FAULT
    engine = Finding("throttle", "residual", 900.0, 490.0)  # a nominal-flight model: still valid
    assert _named(monitor, engine) == [("isolated", "throttle")]
    assert monitor._latch.parts == ["roll", "throttle"]


def test_a_response_sensor_clears_once_the_glr_no_longer_finds_its_bias(monitor):
    """The GLR's verdict is the response model's (tests/unit/test_identification_response.py);
    here, what the latch does with it: a look every test window, clear_window steps of looks
    that find no bias clear the sensor, one that finds it starts the count again."""
    bias_there = {"roll": True}
    monitor.detector.still_explains = lambda state, probability: bias_there[state]
    finding = Finding("roll", "response", 80.0, 40.0, measurement="roll", fault_class="sensor")
    monitor._decide(_step(finding))
    assert monitor._latch.mode is Mode.SENSOR_FAULT
    for _ in range(3 * monitor.clear_window):
        assert monitor._response_sensors_cleared(_step()) == ()
    bias_there["roll"] = False
    steps = 0
    while not (events := monitor._response_sensors_cleared(_step())):
        steps += 1
        assert steps < 2 * monitor.clear_window
    assert steps >= monitor.clear_window - 1
    (event,) = events
    assert (event.type, event.channel, event.mode) == ("cleared", "roll", Mode.NOMINAL)
    assert monitor._latch.parts == []


def test_a_pair_back_in_agreement_before_it_names_a_unit_withdraws_the_alarm(monitor):
    def seen(kind: str) -> RedundancyFinding:
        return RedundancyFinding(kind, "gyro q", "", 90.0, 60.0, "pair", "IMU 1 / IMU 2")

    (detected,) = monitor._redundancy_events([seen("detected")])
    assert (detected.type, monitor._latch.mode) == ("detected", Mode.ISOLATING)
    (withdrawn,) = monitor._redundancy_events([seen("withdrawn")])
    assert (withdrawn.type, withdrawn.fault_class, withdrawn.mode) == (
        "cleared",
        None,
        Mode.NOMINAL,
    )
    engine = Finding("throttle", "frozen", 200.0, 164.0)  # and the next alarm is a detection
    assert _named(monitor, engine) == [("detected", "throttle"), ("isolated", "throttle")]


def test_when_the_first_fault_clears_the_mode_is_the_next_ones(monitor):
    isolated = RedundancyFinding("isolated", "gyro p", "IMU 2", 90.0, 60.0, "pair", "IMU 1 / 2")
    monitor._redundancy_events([isolated])
    assert monitor._latch.mode is Mode.SENSOR_FAULT
    assert _named(monitor, Finding("throttle", "frozen", 200.0, 164.0)) == [
        ("isolated", "throttle")
    ]
    assert monitor._latch.parts == ["gyro p, IMU 2", "throttle"]
    cleared = RedundancyFinding("cleared", "gyro p", "IMU 2", 90.0, 60.0, "pair", "IMU 1 / 2")
    (event,) = monitor._redundancy_events([cleared])
    assert event.type == "cleared" and monitor._latch.mode is Mode.ACTUATOR_FAULT


def test_after_an_actuator_failure_a_gyro_pair_still_names_its_unit(monitor):
    """The mode stays the actuator fault's (the AKF goes on); the unit is named beside it."""
    _named(monitor, Finding("aileron_left", "frozen", 36.7, 27.6))
    bias = RedundancyFinding("isolated", "gyro r", "IMU 1", 96.9, 42.8, "step", "IMU 2 / IMU 1")
    (event,) = monitor._redundancy_events([bias])
    assert (event.type, event.fault_class, event.channel) == (
        "isolated", FaultClass.SENSOR, "gyro r, IMU 1"
    )  # fmt: skip
    assert monitor._latch.parts == ["aileron_left", "gyro r, IMU 1"]
    assert monitor._latch.mode is Mode.ACTUATOR_FAULT
    baro = RedundancyFinding("isolated", "baro altitude", "baro", 96.0, 40.0, "step", "baro / GPS")
    assert monitor._redundancy_events([baro]) == ()  # a glide leaves the baro's relation


def test_the_rule_after_a_failure_is_one_for_the_monitor_and_the_score():
    from fdi_service.command_monitor import names_after_a_failure, unit_named_after_a_failure

    failed = {"aileron_left"}
    assert names_after_a_failure("frozen", ["rudder"], failed)
    assert names_after_a_failure("held", ["elevator"], failed)
    assert not names_after_a_failure("residual", ["rudder"], failed)  # the loop's law is gone
    assert not names_after_a_failure("response", ["p"], failed)
    assert not names_after_a_failure("pair", ["aileron_right", "aileron_left"], failed)
    assert names_after_a_failure("pair", ["rudder", "aileron_right"], failed)
    assert [unit_named_after_a_failure(q) for q in ("gyro r", "airspeed", "baro altitude")] == [
        True, False, False
    ]  # fmt: skip


def test_a_px4_logs_output_parameters_that_contradict_the_servo_map_are_said(monitor):
    """PX4's PWM_MAIN_FUNCn and CA_SV_CSn_TYPE, in either order, as identify reads them: the
    Carbon Z's elevator output (servo 2) driving PX4's servo 1, a rudder there."""
    from pymavlink.dialects.v20 import common

    def param(name: str, value: float) -> object:
        return common.MAVLink_param_value_message(name.encode(), value, 9, 1, 0)

    monitor.feed(param("PWM_MAIN_FUNC2", 201.0), 1.0)
    monitor.feed(param("PWM_MAIN_FUNC3", 101.0), 1.0)  # motor 1: the throttle, as mapped
    assert monitor.unfit() == ()  # which surface servo 1 is: not known yet
    monitor.feed(param("CA_SV_CS0_TYPE", 4.0), 1.1)
    assert monitor.unfit() == (
        "servo map does not match the log: servo 2 is rudder (PWM_MAIN_FUNC2 201) there, "
        "not elevator",
    )
    monitor.feed(param("CA_SV_CS0_TYPE", 3.0), 1.2)  # sent again: the elevator after all
    assert monitor.unfit() == ()


def test_a_signal_is_a_dropout_after_its_limit_missing_and_restored_when_back(monitor):
    """The screen of the identified monitor's signals, step by step: a signal that has
    delivered and then misses dropout_steps (10) steps fires "dropout" once; its first step
    back fires "restored"; a signal never delivered never drops out; the mode stays."""
    names = monitor._signal_names
    assert monitor._dropouts.limit == 10
    never = ("airspeed",)  # a pitot that never reads: not a dropout
    fired = []
    for k in range(40):
        missing = never + (("climb",) if 5 <= k < 20 else ())
        for event in monitor._dropout_events(missing):
            fired.append((k, event.type, event.channel, event.detail))
        assert monitor._latch.mode is Mode.NOMINAL
    assert fired == [
        (14, "dropout", "climb", "no data for 10 steps"),
        (20, "restored", "climb", "data back"),
    ]
    assert "airspeed" in names and "climb" in names


def test_only_the_response_tests_glr_claims_a_confidence(monitor):
    """A test of one part weighs no other hypothesis, so its naming claims no confidence (its
    margin over the threshold is no probability: the stuck elevator crossed at 12 of 12); the
    response test's GLR says how clearly it chose, and its alert says so."""
    from fdi_service.outputs.alerts import event_alert

    held = Finding("elevator", "held", 12.0, 12.0)
    (_, isolated) = monitor._decide(_step(held))
    assert isolated.confidence is None
    assert event_alert(isolated).text == "FDI: actuator fault elevator - using AKF"
    other = CommandMonitor(load_airframe("carbonz"))
    glr = Finding("roll", "response", 80.0, 40.0, measurement="roll", fault_class="sensor",
                  confidence=0.93)  # fmt: skip
    (_, named) = other._decide(_step(glr))
    assert named.confidence == pytest.approx(0.93)
    assert event_alert(named).text.endswith(", confidence 93%")

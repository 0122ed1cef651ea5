"""Servo maps: names and SERVOn_FUNCTION numbers, elevon split, the errors a user can act on."""

from __future__ import annotations

import pytest

from fdi_service.identification.servo_map import (
    ServoMapError,
    contradictions,
    parse_servo_map,
    servo_map_from_parameters,
    servo_map_from_table,
)


def test_names_and_numbers_give_the_same_map():
    by_name = parse_servo_map("2:elevator,3:throttle,4:rudder,5:aileron")
    by_number = parse_servo_map("2:19, 3:70, 4:21, 5:4")
    assert (
        by_name.outputs
        == by_number.outputs
        == {
            2: "elevator",
            3: "throttle",
            4: "rudder",
            5: "aileron",
        }
    )
    assert by_name.channels == ("elevator", "throttle", "rudder", "aileron")


def test_two_ailerons_stay_two_channels():
    servo_map = parse_servo_map("5:aileron_left,6:aileron_right")
    assert servo_map.channels == ("aileron_left", "aileron_right")
    assert servo_map.channel_values({5: 1400.0, 6: 1600.0}) == {
        "aileron_left": 1400.0,
        "aileron_right": 1600.0,
    }


def test_elevons_are_split_into_elevator_and_aileron():
    servo_map = parse_servo_map("1:77,2:78,3:throttle")
    assert set(servo_map.channels) == {"elevator", "aileron", "throttle"}
    values = servo_map.channel_values({1: 1600.0, 2: 1400.0, 3: 1300.0})
    # elevator = (L + R)/2, aileron = centre + (L - R)/2
    assert values == {"elevator": 1500.0, "aileron": 1600.0, "throttle": 1300.0}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("2:elevator,2:rudder", "given twice"),
        ("2:elevator,3:elevator", "more than one servo"),
        ("2:flaps", "part 'flaps' unknown"),
        ("2:99", "function 99 unknown"),
        ("x:elevator", "is no number"),
        ("17:elevator", "1..16"),
        ("2-elevator", "SERVO:PART"),
        ("1:77,3:throttle", "needs its pair"),
        ("5:aileron,6:aileron_right", "at once"),
        ("", "empty"),
    ],
)
def test_bad_maps_name_the_entry(text, message):
    with pytest.raises(ServoMapError, match=message):
        parse_servo_map(text)


def test_parameters_give_the_map_and_a_left_right_pair():
    params = {
        "SERVO1_FUNCTION": 0.0,
        "SERVO2_FUNCTION": 19.0,
        "SERVO3_FUNCTION": 70.0,
        "SERVO5_FUNCTION": 4.0,
        "SERVO6_FUNCTION": 4.0,
    }
    servo_map = servo_map_from_parameters(params)
    assert servo_map.source == "parameters"
    assert servo_map.outputs == {
        2: "elevator",
        3: "throttle",
        5: "aileron_left",
        6: "aileron_right",
    }
    assert servo_map_from_parameters({"SERVO1_FUNCTION": 0.0}) is None


def test_the_file_table_round_trips():
    servo_map = parse_servo_map("2:elevator,3:throttle")
    again = servo_map_from_table(servo_map.as_table())
    assert again.outputs == servo_map.outputs
    assert again.source == "file"


def test_px4_output_functions_and_surface_types_give_the_map():
    from fdi_service.identification.servo_map import servo_map_from_px4_parameters

    params = {"PWM_MAIN_FUNC1": 201, "PWM_MAIN_FUNC2": 202, "PWM_MAIN_FUNC3": 101,
              "PWM_MAIN_FUNC4": 0, "CA_SV_CS0_TYPE": 5, "CA_SV_CS1_TYPE": 6}  # fmt: skip
    found = servo_map_from_px4_parameters(params)
    assert found.outputs == {1: "elevon_left", 2: "elevon_right", 3: "throttle"}
    assert found.channels == ("throttle", "elevator", "aileron")
    assert servo_map_from_px4_parameters({"SYS_AUTOSTART": 13014}) is None  # PX4 before 1.13
    with pytest.raises(ServoMapError, match="2 motors"):
        servo_map_from_px4_parameters({**params, "PWM_MAIN_FUNC4": 102})


def test_a_map_the_logs_own_functions_contradict_is_named_output_by_output():
    """A quadplane's log (ArduPilot SERVOn_FUNCTION 75/76 tilt motors, 33/34 lift motors) under a
    fixed wing's --servos; the parts the functions allow, and functions the monitor does not
    know (1: a pass-through), are no contradiction."""
    given = parse_servo_map("2:elevator,3:throttle,4:rudder,5:aileron_left,6:aileron_right")
    quadplane = {"SERVO2_FUNCTION": 19.0, "SERVO3_FUNCTION": 75.0, "SERVO4_FUNCTION": 76.0,
                 "SERVO5_FUNCTION": 33.0, "SERVO6_FUNCTION": 0.0}  # fmt: skip
    assert contradictions(given, quadplane) == [
        "servo 3 is tilt motor front left (SERVO3_FUNCTION 75) there, not throttle",
        "servo 4 is tilt motor front right (SERVO4_FUNCTION 76) there, not rudder",
        "servo 5 is motor 1 (SERVO5_FUNCTION 33) there, not aileron_left",
        "servo 6 is disabled (SERVO6_FUNCTION 0) there, not aileron_right",
    ]
    own = {"SERVO2_FUNCTION": 19.0, "SERVO3_FUNCTION": 73.0, "SERVO4_FUNCTION": 1.0,
           "SERVO5_FUNCTION": 4.0, "SERVO6_FUNCTION": 4.0}  # fmt: skip
    assert contradictions(given, own) == []
    assert contradictions(given, {}) == []  # a log without parameters: nothing to check
    swapped = {"SERVO2_FUNCTION": 21.0, "SERVO4_FUNCTION": 19.0}
    assert contradictions(given, swapped) == [
        "servo 2 is rudder (SERVO2_FUNCTION 21) there, not elevator",
        "servo 4 is elevator (SERVO4_FUNCTION 19) there, not rudder",
    ]


def test_a_px4_map_its_output_functions_contradict_is_named_too():
    """PX4 1.13+: PWM_MAIN_FUNCn 101.. are motors, 201.. servos whose CA_SV_CSn_TYPE is the
    surface (1 left aileron, 2 right, 3 elevator, 4 rudder); a side swapped is named, a single
    aileron output (15) may be either side's part, a motor is the throttle's."""
    given = parse_servo_map("1:aileron_left,2:aileron_right,3:elevator,4:throttle,5:rudder")
    params = {"PWM_MAIN_FUNC1": 202.0, "PWM_MAIN_FUNC2": 201.0, "PWM_MAIN_FUNC3": 203.0,
              "PWM_MAIN_FUNC4": 101.0, "PWM_MAIN_FUNC5": 102.0,
              "CA_SV_CS0_TYPE": 1.0, "CA_SV_CS1_TYPE": 2.0, "CA_SV_CS2_TYPE": 3.0}  # fmt: skip
    assert contradictions(given, params) == [
        "servo 1 is right aileron (PWM_MAIN_FUNC1 202) there, not aileron_left",
        "servo 2 is left aileron (PWM_MAIN_FUNC2 201) there, not aileron_right",
        "servo 5 is motor 2 (PWM_MAIN_FUNC5 102) there, not rudder",
    ]
    one = {"PWM_MAIN_FUNC1": 201.0, "CA_SV_CS0_TYPE": 15.0, "PWM_MAIN_FUNC4": 101.0}
    assert contradictions(given, one) == []
    assert contradictions(given, {"PWM_MAIN_FUNC3": 0.0}) == [
        "servo 3 is disabled (PWM_MAIN_FUNC3 0) there, not elevator"
    ]

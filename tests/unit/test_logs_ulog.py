"""ULog reader pieces (pure): attitude from the quaternion, derived fields, PX4 output names."""

from __future__ import annotations

import math

import numpy as np

from fdi_service.logs.px4_outputs import output_names
from fdi_service.logs.ulog import derived_fields, euler_from_quaternion


def _quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def test_euler_angles_round_trip_through_the_quaternion() -> None:
    angles = np.array([[0.3, -0.2, 1.0], [-1.2, 0.5, -2.5], [0.0, 1.4, 0.1]])
    q = np.array([_quaternion(*a) for a in angles])
    roll, pitch, yaw = euler_from_quaternion(*q.T)
    np.testing.assert_allclose(np.c_[roll, pitch, yaw], angles, atol=1e-12)


def test_altitude_is_nan_while_the_estimator_has_no_valid_height() -> None:
    data = {
        "timestamp": np.array([1000, 2000]),
        "z": np.array([-5.0, -6.0]),
        "ref_alt": np.array([400.0, 400.0]),
        "z_valid": np.array([0, 1]),
    }
    alt = derived_fields("vehicle_local_position", data, 0)["alt"]
    assert math.isnan(alt[0]) and alt[1] == 406.0


def test_actuator_outputs_get_one_based_pwm_names_and_their_instance() -> None:
    data = {"timestamp": np.array([1]), "output[0]": np.array([1100.0]), "output[2]": [1900.0]}
    data["output[2]"] = np.array(data["output[2]"])
    extra = derived_fields("actuator_outputs", data, 1)
    assert extra["pwm1"][0] == 1100.0 and extra["pwm3"][0] == 1900.0 and extra["port"][0] == 1


def test_output_names_from_function_and_surface_parameters() -> None:
    params = {"PWM_MAIN_FUNC1": 101, "PWM_MAIN_FUNC2": 201, "PWM_MAIN_FUNC3": 202,
              "PWM_MAIN_FUNC4": 0, "PWM_AUX_FUNC1": 400, "CA_SV_CS0_TYPE": 5,
              "CA_SV_CS1_TYPE": 6}  # fmt: skip
    names, source = output_names(params)
    assert names == {
        "main1": "motor 1",
        "main2": "servo 1 (left elevon)",
        "main3": "servo 2 (right elevon)",
        "aux1": "landing gear",
    }
    assert "PWM_MAIN_FUNCn" in source
    assert output_names({"SYS_AUTOSTART": 13014})[0] == {}


def test_px4_demands_and_speeds_in_nav_controller_output_and_vfr_hud_terms() -> None:
    tecs = {
        "timestamp": np.array([1]),
        "altitude_sp": np.array([120.0]),
        "altitude_filtered": np.array([100.0]),
        "true_airspeed_sp": np.array([18.0]),
        "true_airspeed_filtered": np.array([20.0]),
    }
    extra = derived_fields("tecs_status", tecs, 0)
    assert extra["alt_error"][0] == 20.0 and extra["aspd_error"][0] == -2.0  # setpoint - actual
    position = {
        k: np.array([v]) for k, v in {"timestamp": 1, "vx": 3.0, "vy": 4.0, "vz": 1.5}.items()
    }
    extra = derived_fields("vehicle_local_position", position, 0)
    assert extra["groundspeed"][0] == 5.0 and extra["climb"][0] == -1.5  # NED: vz > 0 sinks

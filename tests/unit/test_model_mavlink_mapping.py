"""Elevon/throttle PWM mapping of the airframe file's [mavlink] table."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fdi_service.airframes import load_airframe
from fdi_service.model.linear_model import Trim

MAP = load_airframe("zagi").mavlink
THROW = math.radians(30.0)


def test_calibration_from_the_file():
    assert (MAP.elevon_left_servo, MAP.elevon_right_servo, MAP.throttle_servo) == (1, 2, 3)
    assert MAP.pwm_center_us == 1500.0 and MAP.pwm_per_rad * THROW == pytest.approx(500.0)


def test_pure_elevator_and_pure_aileron():
    # +10 deg elevator (trailing edges down): both elevons above centre by the same amount
    pwm = MAP.servo_pwm_from_controls([math.radians(10), 0.5, 0.0, 0.0])
    assert pwm[1] == pytest.approx(1500 + 500 / 3) and pwm[2] == pytest.approx(pwm[1])
    assert pwm[3] == pytest.approx(1500.0) and 4 not in pwm
    # +10 deg aileron: left elevon down, right up (roll right, C_lda > 0)
    pwm = MAP.servo_pwm_from_controls([0.0, 0.0, math.radians(10), 0.0])
    assert pwm[1] == pytest.approx(1500 + 500 / 3) and pwm[2] == pytest.approx(1500 - 500 / 3)
    assert pwm[3] == 1000.0


def test_mixing_formulas_of_the_brief():
    left, right = 1700.0, 1400.0
    c = MAP.controls_from_servo_pwm({1: left, 2: right, 3: 1250.0})
    d_left, d_right = (left - 1500) / MAP.pwm_per_rad, (right - 1500) / MAP.pwm_per_rad
    np.testing.assert_allclose(
        c, [(d_left + d_right) / 2, 0.25, (d_left - d_right) / 2, 0.0], atol=1e-15
    )


inside = st.tuples(
    st.floats(-0.25, 0.25), st.floats(0.0, 1.0), st.floats(-0.25, 0.25), st.floats(-0.2, 0.2)
).filter(lambda c: abs(c[0]) + abs(c[2]) <= THROW)


@given(inside)
def test_round_trip_inside_the_limits(controls):
    pwm = MAP.servo_pwm_from_controls(controls)
    back = MAP.controls_from_servo_pwm(pwm)
    expected = [controls[0], controls[1], controls[2], 0.0]  # the ZAGI has no rudder servo
    np.testing.assert_allclose(back, expected, atol=1e-12)


@given(st.floats(1000, 2000), st.floats(1000, 2000), st.floats(1000, 2000))
def test_round_trip_from_pwm(left, right, throttle):
    pwm = {1: left, 2: right, 3: throttle}
    again = MAP.servo_pwm_from_controls(MAP.controls_from_servo_pwm(pwm))
    assert again == pytest.approx(pwm, abs=1e-9)


@given(st.floats(-2.0, 2.0), st.floats(-1.0, 2.0), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0))
def test_outputs_are_clamped_to_the_servo_range(de, dt, da, dr):
    pwm = MAP.servo_pwm_from_controls([de, dt, da, dr])
    assert all(1000.0 <= v <= 2000.0 for v in pwm.values())
    if abs(de + da) <= THROW:  # an unsaturated elevon keeps its exact value
        assert pwm[1] == pytest.approx(1500 + MAP.pwm_per_rad * (de + da))


def test_rudder_servo_when_configured():
    af = load_airframe("tests/data/direct_fewer_sensors.toml")
    m = af.mavlink
    pwm = m.servo_pwm_from_controls([0.0, 0.3, 0.0, math.radians(5)])
    assert pwm[4] == pytest.approx(1500 + m.pwm_per_rad * math.radians(5))
    np.testing.assert_allclose(
        m.controls_from_servo_pwm(pwm), [0.0, 0.3, 0.0, math.radians(5)], atol=1e-12
    )


@pytest.mark.parametrize(
    ("pwm", "bad"),
    [
        ({1: 1500.0, 2: 1500.0}, [1]),  # throttle missing
        ({1: 0.0, 2: 1500.0, 3: 1200.0}, [0, 2]),  # disabled output reads 0
        ({1: 1500.0, 2: float("nan"), 3: 1200.0}, [0, 2]),
        ({1: 1500.0, 2: 2600.0, 3: 1200.0}, [0, 2]),
    ],
)
def test_invalid_pwm_gives_nan_controls_not_numbers(pwm, bad):
    c = MAP.controls_from_servo_pwm(pwm)
    assert np.isnan(c[bad]).all()
    assert np.isfinite(np.delete(c, bad)).all()


def test_non_finite_controls_are_refused():
    with pytest.raises(ValueError, match="finite"):
        MAP.servo_pwm_from_controls([0.0, float("nan"), 0.0, 0.0])


def test_trim_controls_map_to_plausible_pwm():
    trim: Trim = load_airframe("zagi").trim()
    pwm = MAP.servo_pwm_from_controls(trim.inputs())
    # -22.8 deg elevator: both elevons 380 us below centre; throttle 0.716 -> 1716 us
    assert pwm[1] == pytest.approx(1500 - 500 * 22.793 / 30, abs=0.05)
    assert pwm[3] == pytest.approx(1716.1, abs=0.05)


def test_the_column_form_gives_the_same_controls_bit_for_bit():
    """The fast log path maps a log's servo messages at once; the numbers must be those of the
    one-message form, out-of-range and NaN entries included."""
    rng = np.random.default_rng(3)
    rows = 2000
    pwm = {servo: np.round(rng.uniform(800.0, 2200.0, rows)) for servo in (1, 2, 3)}
    pwm[2][::97] = math.nan
    at_once = MAP.controls_from_servo_rows(pwm)
    for i in range(rows):
        one = MAP.controls_from_servo_pwm({servo: column[i] for servo, column in pwm.items()})
        np.testing.assert_array_equal(at_once[i], one)

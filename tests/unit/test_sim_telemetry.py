"""Sans-I/O telemetry: rates, missing channels, units, sequence; no sockets."""

from __future__ import annotations

import math

import pytest

from fdi_service.mavlink import dialect as dialect_mod
from sim_bridge.telemetry import (
    DEFAULT_RATES,
    Frame,
    NavDemand,
    TelemetryEncoder,
    TelemetryError,
    message_periods,
)


@pytest.fixture(scope="module")
def dialect():
    return dialect_mod.load()


def frame(step=0, **over) -> Frame:
    base = dict(step=step, time_s=step * 0.1, airspeed=12.0, alpha=0.19, beta=0.01, roll=0.02,
                pitch=0.2, p=0.01, q=-0.02, r=0.03, altitude=100.0, yaw=0.5, north=10.0,
                east=-5.0, v_north=12.0, v_east=0.5, v_down=-0.2, accel=(1.8, 0.0, -9.6),
                servo_pwm={1: 1120.0, 2: 1130.0, 3: 1716.0}, throttle=0.716,
                nav=NavDemand(0.3, 0.2, 1.5, -2.0, 0.5))  # fmt: skip
    base.update(over)
    return Frame(**base)


def decode(dialect, packed):
    mav = dialect.MAVLink(None)
    return {name: mav.decode(bytearray(data)) for name, data in packed}


def test_periods_and_refused_rates():
    assert message_periods({"ATTITUDE": 10, "HEARTBEAT": 1, "VFR_HUD": 0}, 0.1) == {
        "ATTITUDE": 1, "HEARTBEAT": 10}  # fmt: skip
    not_divisor = r"not 1/\(k\*dt\)"
    for bad, needle in [({"ATTITUDE": 20}, not_divisor), ({"ATTITUDE": 3}, not_divisor),
                        ({"NOPE": 1}, "unknown message"), ({"ATTITUDE": -1}, ">= 0")]:  # fmt: skip
        with pytest.raises(TelemetryError, match=needle):
            message_periods(bad, 0.1)


def test_all_messages_at_step_zero_in_spec_units(dialect):
    enc = TelemetryEncoder(dialect, 0.1)
    msgs = decode(dialect, enc.encode(frame(0)))
    assert set(msgs) == set(DEFAULT_RATES)
    assert pytest.approx(math.degrees(0.19), rel=1e-6) == msgs["AOA_SSA"].AOA
    gpi = msgs["GLOBAL_POSITION_INT"]
    assert gpi.alt == 100_000 and gpi.relative_alt == 100_000 - 584_000
    assert gpi.vx == 1200 and gpi.vz == -20 and gpi.hdg == round(math.degrees(0.5) * 100)
    assert msgs["VFR_HUD"].throttle == 72 and msgs["VFR_HUD"].climb == pytest.approx(0.2)
    assert msgs["SERVO_OUTPUT_RAW"].servo3_raw == 1716
    assert msgs["HIGHRES_IMU"].fields_updated == 0b1111000111111
    # only 10 Hz messages at step 3; the sequence number runs on
    later = enc.encode(frame(3))
    assert {n for n, _ in later} == set(DEFAULT_RATES) - {"HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME"}
    assert [data[4] for _, data in later] == list(
        range(len(msgs), len(msgs) + len(later))
    )  # MAVLink 2 seq


def test_missing_channels_are_nan_or_stop_the_message(dialect):
    enc = TelemetryEncoder(dialect, 0.1)
    msgs = decode(dialect, enc.encode(frame(0, altitude=math.nan, q=math.nan)))
    assert "GLOBAL_POSITION_INT" not in msgs  # integer altitude cannot say "unknown"
    assert math.isnan(msgs["VFR_HUD"].alt) and math.isnan(msgs["ATTITUDE"].pitchspeed)
    imu = msgs["HIGHRES_IMU"]
    assert math.isnan(imu.ygyro) and not imu.fields_updated & (1 << 4)
    assert not imu.fields_updated & (1 << 11) and imu.fields_updated & (1 << 3)
    health = msgs["SYS_STATUS"].onboard_control_sensors_health
    assert not health & 1 and not health & 8  # gyro and baro unhealthy
    msgs = decode(dialect, enc.encode(frame(0, alpha=math.nan, beta=math.nan)))
    assert "AOA_SSA" not in msgs


def test_servo_time_wraps_like_uint32(dialect):
    enc = TelemetryEncoder(dialect, 0.1)
    step = 50_000  # 5000 s > 2**32 us
    msgs = decode(dialect, enc.encode(frame(step)))
    assert msgs["SERVO_OUTPUT_RAW"].time_usec == (step * 100_000) % (1 << 32)
    assert msgs["ATTITUDE"].time_boot_ms == step * 100


def test_nav_controller_output_and_servo_parameters_decode(dialect):
    """The autopilot's demands in ArduPlane's units (degrees; aspd_error in cm/s as ArduPlane
    sends it) and SERVOn_FUNCTION as PARAM_VALUE at the first steps only."""
    params = {"SERVO1_FUNCTION": 77.0, "SERVO2_FUNCTION": 78.0, "SERVO3_FUNCTION": 70.0}
    enc = TelemetryEncoder(dialect, 0.1, parameters=params)
    packed = enc.encode(frame(0))
    mav = dialect.MAVLink(None)
    msgs = [mav.decode(bytearray(data)) for _, data in packed]
    nav = next(m for m in msgs if m.get_type() == "NAV_CONTROLLER_OUTPUT")
    assert nav.nav_roll == pytest.approx(math.degrees(0.3), rel=1e-6)
    assert nav.nav_pitch == pytest.approx(math.degrees(0.2), rel=1e-6)
    assert nav.aspd_error == pytest.approx(150.0) and nav.alt_error == pytest.approx(-2.0)
    assert nav.nav_bearing == round(math.degrees(0.5))
    got = {m.param_id: m.param_value for m in msgs if m.get_type() == "PARAM_VALUE"}
    assert got == params
    assert not any(name == "PARAM_VALUE" for name, _ in enc.encode(frame(5)))
    assert not any(name == "NAV_CONTROLLER_OUTPUT" for name, _ in enc.encode(frame(6, nav=None)))
    hb = next(m for m in msgs if m.get_type() == "HEARTBEAT")
    assert hb.custom_mode == 10  # ArduPlane AUTO

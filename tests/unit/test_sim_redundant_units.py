"""The redundant units an ArduPlane streams, as the simulator sends them: the spec's units, one
unit hit by a sensor fault, and the identified monitor's signals reading them (no sockets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdi_service.estimation.redundancy import UNIT_SIGNALS, baro_altitude, pitot_pressure_airspeed
from fdi_service.identification.signals import DEFAULT_SIGNALS, SignalGrid
from fdi_service.mavlink import dialect as dialect_mod
from sim_bridge.build import build_simulator
from sim_bridge.faults import parse_fault
from sim_bridge.simulator import SimConfig
from sim_bridge.telemetry import (
    DEFAULT_RATES,
    REDUNDANT_RATES,
    Frame,
    NavDemand,
    TelemetryEncoder,
    TelemetryError,
    message_periods,
)
from sim_bridge.units import Installation, RedundantUnits, UnitSensors

ALL_RATES = {**DEFAULT_RATES, **REDUNDANT_RATES}


@pytest.fixture(scope="module")
def dialect():
    return dialect_mod.load()


def units(**over) -> RedundantUnits:
    base = dict(imu2_rates=(0.012, -0.017, 0.028), imu2_accel=(1.7, 0.1, -9.5),
                ahrs2=(0.021, 0.195, 0.49), gps_altitude=101.234,
                wind=(math.radians(30.0), 2.5, -0.1))  # fmt: skip
    base.update(over)
    return RedundantUnits(**base)


def frame(step=0, **over) -> Frame:
    base = dict(step=step, time_s=step * 0.1, airspeed=12.0, alpha=0.19, beta=0.01, roll=0.02,
                pitch=0.2, p=0.01, q=-0.02, r=0.03, altitude=100.0, yaw=0.5, north=10.0,
                east=-5.0, v_north=12.0, v_east=0.5, v_down=-0.2, accel=(1.8, 0.0, -9.6),
                servo_pwm={1: 1120.0, 2: 1130.0, 3: 1716.0}, throttle=0.716,
                nav=NavDemand(0.3, 0.2, 1.5, -2.0, 0.5), units=units())  # fmt: skip
    base.update(over)
    return Frame(**base)


def decode(dialect, packed):
    mav = dialect.MAVLink(None)
    return {name: mav.decode(bytearray(data)) for name, data in packed}


def test_the_units_in_the_ardupilot_dialect_units(dialect):
    msgs = decode(dialect, TelemetryEncoder(dialect, 0.1, ALL_RATES).encode(frame(0)))
    assert set(REDUNDANT_RATES) <= set(msgs)
    raw, imu2 = msgs["RAW_IMU"], msgs["SCALED_IMU2"]
    assert (raw.xgyro, raw.ygyro, raw.zgyro) == (10, -20, 30)  # IMU 1: mrad/s
    assert (imu2.xgyro, imu2.ygyro, imu2.zgyro) == (12, -17, 28)  # IMU 2: its own reading
    assert raw.zacc == round(-9.6 * 1000 / 9.80665) and imu2.xacc == round(1.7 * 1000 / 9.80665)
    assert raw.time_usec == 0 and imu2.time_boot_ms == 0
    pressure = msgs["SCALED_PRESSURE"]
    assert baro_altitude(pressure.press_abs * 100.0) == pytest.approx(100.0, abs=0.05)
    assert pitot_pressure_airspeed(pressure.press_diff * 100.0) == pytest.approx(12.0, rel=1e-5)
    gps = msgs["GPS_RAW_INT"]
    assert gps.alt == 101_234 and gps.fix_type == 3 and gps.vel == round(math.hypot(12, 0.5) * 100)
    ahrs2 = msgs["AHRS2"]
    assert (ahrs2.roll, ahrs2.pitch) == pytest.approx((0.021, 0.195), abs=1e-6)
    wind = msgs["WIND"]
    assert (wind.direction, wind.speed, wind.speed_z) == pytest.approx((30.0, 2.5, -0.1), abs=1e-5)
    assert msgs["GPS_RAW_INT"].lat == msgs["GLOBAL_POSITION_INT"].lat


def test_off_by_default_and_only_with_the_units(dialect):
    by_default = decode(dialect, TelemetryEncoder(dialect, 0.1).encode(frame(0)))
    assert set(by_default) == set(DEFAULT_RATES)  # today's messages, no more
    encoder = TelemetryEncoder(dialect, 0.1, ALL_RATES)
    without = decode(dialect, encoder.encode(frame(0, units=None)))
    assert set(without) == set(DEFAULT_RATES)
    assert message_periods(ALL_RATES, 0.1)["GPS_RAW_INT"] == 2  # 5 Hz
    with pytest.raises(TelemetryError, match="unknown message"):
        message_periods({"SCALED_IMU3": 10}, 0.1)


def test_a_missing_gyro_stops_raw_imu_whose_fields_are_integers(dialect):
    msgs = decode(dialect, TelemetryEncoder(dialect, 0.1, ALL_RATES).encode(frame(0, q=math.nan)))
    assert "RAW_IMU" not in msgs and "SCALED_IMU2" in msgs


def run(fault: str | None = None, redundant: bool = True, seconds: float = 12.0):
    faults = (parse_fault(fault),) if fault else ()
    config = SimConfig(duration=seconds, seed=5, faults=faults, redundant_units=redundant)
    return list(build_simulator(config, "zagi"))


def test_the_primary_channels_are_the_same_with_or_without_the_units():
    with_units, without = run(), run(redundant=False)
    assert all(a.frame.units is not None for a in with_units)
    assert all(b.frame.units is None for b in without)
    for a, b in zip(with_units, without, strict=True):
        assert a.truth["z_sent"] == b.truth["z_sent"]
        assert (a.frame.q, a.frame.pitch, a.frame.altitude) == (b.frame.q, b.frame.pitch,
                                                                 b.frame.altitude)  # fmt: skip


def test_a_sensor_fault_hits_the_primary_unit_only():
    onset = 5.0
    healthy = run()
    for spec, primary, other in [
        ("bias:q:0.05@5-", lambda f: f.q, lambda f: f.units.imu2_rates[1]),
        ("bias:theta:0.1@5-", lambda f: f.pitch, lambda f: f.units.ahrs2[1]),
        ("bias:h:3@5-", lambda f: f.altitude, lambda f: f.units.gps_altitude),
    ]:
        faulty = run(spec)
        after = [(a.frame, b.frame) for a, b in zip(faulty, healthy, strict=True)
                 if a.frame.time_s >= onset]  # fmt: skip
        shift = np.array([primary(a) - primary(b) for a, b in after])
        assert shift == pytest.approx(float(spec.split(":")[2].split("@")[0]), abs=1e-9), spec
        assert all(other(a) == other(b) for a, b in after), spec


def test_one_installation_on_every_flight_its_own_noise_on_each():
    a, b = UnitSensors(0.1, seed=1), UnitSensors(0.1, seed=2)
    assert np.array_equal(a.installation.misalignment, b.installation.misalignment)
    assert np.array_equal(a.installation.offset, Installation.drawn().offset)
    still = ((0.0, 0.0, 0.0), (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), 50.0)
    ra, rb = a.read(*still), b.read(*still)
    assert ra.imu2_rates != rb.imu2_rates and ra.gps_altitude != rb.gps_altitude
    quiet = UnitSensors(0.1, seed=1, noise=False).read(*still)
    assert quiet.imu2_rates == pytest.approx(tuple(a.installation.offset), abs=1e-12)
    assert quiet.gps_altitude == 50.0 and quiet.ahrs2 == (0.0, 0.0, 0.0)


def test_the_gps_altitude_wanders_about_a_metre_slowly():
    sensors = UnitSensors(0.1, seed=3)
    level = ((0.0, 0.0, 0.0), (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), 0.0)
    errors = np.array([sensors.read(*level).gps_altitude for _ in range(60_000)])
    assert 0.4 < np.std(errors) < 2.0  # the walk of 1 m plus 0.3 m of white noise
    steps = np.diff(errors)
    assert np.std(steps) == pytest.approx(0.3 * math.sqrt(2.0), rel=0.05)  # white, step to step


def test_the_monitor_signals_read_the_units_as_on_the_alfa_logs(dialect):
    """The identified airframe's grid (DEFAULT_SIGNALS and the redundancy's UNIT_SIGNALS) takes
    IMU 2 from SCALED_IMU2 (its first gyro source, as on the ALFA logs), IMU 1 from RAW_IMU in
    mrad/s, the baro from SCALED_PRESSURE and the GPS altitude from GPS_RAW_INT in mm."""
    encoder = TelemetryEncoder(dialect, 0.1, ALL_RATES)
    grid = SignalGrid(DEFAULT_SIGNALS, servos=(1, 2, 3), dt=0.1, extra_signals=UNIT_SIGNALS)
    mav = dialect.MAVLink(None)
    steps = []
    for k in range(16):  # the first second is held while the stream's pace is measured
        for _, data in encoder.encode(frame(k)):
            steps += grid.feed(mav.decode(bytearray(data)), k * 0.1)
    values = dict(zip(grid.names, steps[-1].values, strict=True))
    assert values["q"] == pytest.approx(-0.017)  # IMU 2
    assert (values["imu1_q"], values["imu2_q"]) == pytest.approx((-0.020, -0.017))
    assert values["imu1_ms"] == pytest.approx(values["imu2_ms"])  # one instant, one stamp
    assert baro_altitude(values["baro_pa"]) == pytest.approx(100.0, abs=0.05)
    assert values["gps_alt"] == pytest.approx(101.234)
    assert (values["att_pitch"], values["ahrs2_pitch"]) == pytest.approx((0.2, 0.195), abs=1e-6)


def test_a_rate_for_a_redundant_unit_without_the_units_is_refused(capsys):
    from sim_bridge import cli

    argv = ["run", "--fast", "--udp", "off", "--duration", "1", "--rate", "RAW_IMU=5"]
    assert cli.main(argv) == 2
    assert "need --redundant-units" in capsys.readouterr().err

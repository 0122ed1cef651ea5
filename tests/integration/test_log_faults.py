"""Sensor and servo-output faults written into a real .tlog's frames
(fdi_service.evaluation.log_faults).

The log is the simulator's (MAVLink 2), with the IMU and pressure messages an ArduPlane sends
added beside its HIGHRES_IMU frames from the same samples: RAW_IMU and SCALED_PRESSURE as
MAVLink 1, SCALED_IMU2 as MAVLink 2, so both versions are re-packed. Reading back goes through
pymavlink's own reader (mavutil), which checks every CRC.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from fdi_service.evaluation.log_faults import (
    REPORTED_LOW_PASS,
    LogFault,
    LogFaultError,
    altitude_pressure,
    named_right,
    pressure_altitude,
    write_fault,
)
from fdi_service.mavlink import dialect
from tests.integration._replay_support import (
    alfa_nominal_inputs,
    alfa_subset,
    real_data_dir,
    shared_sim_log,
)

HPA_PER_V2 = 0.00527  # the ALFA Carbon Z's press_diff / airspeed^2
START, END = 6.0, 14.0


def _with_ardupilot_sensors(sim_tlog: Path, out: Path) -> None:
    """The simulator's log with RAW_IMU (v1), SCALED_IMU2 (v2) and SCALED_PRESSURE (v1) after
    each HIGHRES_IMU, from its gyros, its pressure altitude and the latest VFR_HUD airspeed."""
    module = dialect.load()
    mav = module.MAVLink(None)
    data = sim_tlog.read_bytes()
    pos, chunks, airspeed, seq = 0, [], 0.0, 0
    while pos < len(data):
        length = 8 + 12 + data[pos + 9] + (13 if data[pos + 10] & 1 else 0)
        record = data[pos : pos + length]
        chunks.append(record)
        msg = mav.decode(bytearray(record[8:]))
        stamp = record[:8]
        if msg.get_type() == "VFR_HUD":
            airspeed = msg.airspeed
        elif msg.get_type() == "HIGHRES_IMU":
            boot_ms = int(msg.time_usec // 1000)
            gyro = [round(1000 * g) for g in (msg.xgyro, msg.ygyro, msg.zgyro)]
            sender = module.MAVLink(None, msg.get_srcSystem(), msg.get_srcComponent())
            sender.seq = seq
            raw = module.MAVLink_raw_imu_message(msg.time_usec, 1, 2, -980, *gyro, 3, 4, 5)
            chunks.append(stamp + raw.pack(sender, force_mavlink1=True))
            imu2 = module.MAVLink_scaled_imu2_message(boot_ms, 1, 2, -980, *gyro, 3, 4, 5, 4100)
            chunks.append(stamp + imu2.pack(sender))
            pressure = module.MAVLink_scaled_pressure_message(
                boot_ms, altitude_pressure(msg.pressure_alt), HPA_PER_V2 * airspeed**2, 2500
            )
            chunks.append(stamp + pressure.pack(sender, force_mavlink1=True))
            seq = sender.seq
        pos += length
    out.write_bytes(b"".join(chunks))


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("log_faults")
    tlog, _ = shared_sim_log(tmp_path_factory, "ok", duration=20.0)  # test_service_trust's too
    out = folder / "sensors.tlog"
    _with_ardupilot_sensors(tlog, out)
    return out


def _read(path: Path) -> list:
    """Every message pymavlink reads, with its raw frame and record stamp."""
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    while (msg := conn.recv_match()) is not None:
        out.append(msg)
    return out


def _stamps_and_frames(path: Path) -> list[tuple[bytes, bytes]]:
    data, pos, out = path.read_bytes(), 0, []
    while pos < len(data):
        stx, n = data[pos + 8], data[pos + 9]
        length = 8 + (8 + n if stx == 0xFE else 12 + n + (13 if data[pos + 10] & 1 else 0))
        out.append((data[pos : pos + 8], data[pos + 8 : pos + length]))
        pos += length
    return out


def _time(path: Path) -> list[float]:
    first = None
    times = []
    for stamp, _ in _stamps_and_frames(path):
        us = struct.unpack(">Q", stamp)[0]
        first = us if first is None else first
        times.append((us - first) * 1e-6)
    return times


def _write(log: Path, tmp_path: Path, fault: LogFault) -> tuple[list, list, list[float], dict]:
    out = tmp_path / "faulty.tlog"
    counts = write_fault(log, out, fault)
    before, after = _read(log), _read(out)
    assert len(before) == len(after)
    assert [m.get_type() for m in after].count("BAD_DATA") == 0
    return before, after, _time(log), counts


def _check_frames(log: Path, out: Path, messages: set[str], times: list[float], fault: LogFault):
    """Unchanged frames byte for byte; changed ones keep stamp, version, seq and ids."""
    module = dialect.load()
    mav = module.MAVLink(None)
    changed = 0
    for (stamp_a, a), (stamp_b, b), t in zip(
        _stamps_and_frames(log), _stamps_and_frames(out), times, strict=True
    ):
        assert stamp_a == stamp_b
        kind = mav.decode(bytearray(a)).get_type()
        if kind in messages and fault.active(t) and a != b:
            changed += 1
            msg_a, msg_b = mav.decode(bytearray(a)), mav.decode(bytearray(b))
            assert a[0] == b[0]  # the MAVLink version
            assert (msg_a.get_seq(), msg_a.get_srcSystem(), msg_a.get_srcComponent()) == (
                msg_b.get_seq(),
                msg_b.get_srcSystem(),
                msg_b.get_srcComponent(),
            )
        else:
            assert a == b, f"{kind} at {t:.2f} s changed"
    return changed


def _pairs(before, after, times, message):
    return [
        (a, b, t) for a, b, t in zip(before, after, times, strict=True) if a.get_type() == message
    ]


@pytest.mark.parametrize("unit", ["SCALED_IMU2", "RAW_IMU"])
def test_gyro_bias_decodes_to_the_value_and_the_rest_is_unchanged(log, tmp_path, unit):
    fault = LogFault("gyro_q", unit, "bias", 0.05, START, END)
    before, after, times, counts = _write(log, tmp_path, fault)
    pairs = _pairs(before, after, times, unit)
    inside = [(a, b) for a, b, t in pairs if fault.active(t)]
    assert counts == {unit: len(inside)} and len(inside) > 50
    for a, b in inside:
        assert b.ygyro == a.ygyro + 50
        assert (b.xgyro, b.zgyro, b.xacc, b.time_boot_ms if unit != "RAW_IMU" else 0) == (
            a.xgyro,
            a.zgyro,
            a.xacc,
            a.time_boot_ms if unit != "RAW_IMU" else 0,
        )
    assert all(a.ygyro == b.ygyro for a, b, t in pairs if not fault.active(t))
    changed = _check_frames(log, tmp_path / "faulty.tlog", {unit}, times, fault)
    assert changed == len(inside)


def test_stuck_holds_the_first_faulty_value_and_zero_writes_zero(log, tmp_path):
    stuck = LogFault("gyro_r", "RAW_IMU", "stuck", 0.0, START)
    before, after, times, _ = _write(log, tmp_path, stuck)
    inside = [(a, b) for a, b, t in _pairs(before, after, times, "RAW_IMU") if t >= START]
    assert {b.zgyro for _, b in inside} == {inside[0][0].zgyro}
    assert len({a.zgyro for a, _ in inside}) > 5  # the true gyro kept moving
    zero = LogFault("gyro_p", "SCALED_IMU2", "zero", 0.0, START, END)
    before, after, times, _ = _write(log, tmp_path, zero)
    pairs = _pairs(before, after, times, "SCALED_IMU2")
    assert all(b.xgyro == 0 for _, b, t in pairs if zero.active(t))
    assert all(a.xgyro == b.xgyro for a, b, t in pairs if not zero.active(t))


def test_a_servo_output_at_a_value_or_stuck_changes_that_output_alone(log, tmp_path):
    """A part stuck as ALFA's were injected: its servo's output at neutral (``at``), or frozen
    where it stood (``stuck``); the other outputs and every other frame as they were."""
    at = LogFault("elevator", "servo2", "at", 1500.0, START, END)
    before, after, times, counts = _write(log, tmp_path, at)
    pairs = _pairs(before, after, times, "SERVO_OUTPUT_RAW")
    inside = [(a, b) for a, b, t in pairs if at.active(t)]
    assert counts == {"SERVO_OUTPUT_RAW": len(inside)} and len(inside) > 50
    assert {b.servo2_raw for _, b in inside} == {1500}
    assert len({a.servo2_raw for a, _ in inside}) > 5  # the output the loop gave kept moving
    assert all(a.servo1_raw == b.servo1_raw and a.servo3_raw == b.servo3_raw for a, b in inside)
    assert all(a.servo2_raw == b.servo2_raw for a, b, t in pairs if not at.active(t))
    changed = _check_frames(log, tmp_path / "faulty.tlog", {"SERVO_OUTPUT_RAW"}, times, at)
    assert 0 < changed <= len(inside)  # where the output already read 1500 the frame is as it was
    stuck = LogFault("elevator", "servo2", "stuck", 0.0, START)
    before, after, times, _ = _write(log, tmp_path, stuck)
    inside = [(a, b) for a, b, t in _pairs(before, after, times, "SERVO_OUTPUT_RAW") if t >= START]
    assert {b.servo2_raw for _, b in inside} == {inside[0][0].servo2_raw}
    assert named_right(stuck, "actuator", "elevator")


def test_two_parts_failing_together_change_both_outputs_in_each_frame(log, tmp_path):
    """A rudder and a left aileron stuck at zero at once (as in one ALFA flight): both servo
    fields of each SERVO_OUTPUT_RAW frame in the span, one re-packed frame each, the others as
    they were."""
    both = LogFault("rudder+aileron_left", "servo4+servo5", "at", 1500.0, START, END)
    before, after, times, counts = _write(log, tmp_path, both)
    pairs = _pairs(before, after, times, "SERVO_OUTPUT_RAW")
    inside = [(a, b) for a, b, t in pairs if both.active(t)]
    assert counts == {"SERVO_OUTPUT_RAW": len(inside)} and len(inside) > 50
    assert {(b.servo4_raw, b.servo5_raw) for _, b in inside} == {(1500, 1500)}
    assert all((a.servo2_raw, a.servo6_raw) == (b.servo2_raw, b.servo6_raw) for a, b in inside)
    assert all(
        (a.servo4_raw, a.servo5_raw) == (b.servo4_raw, b.servo5_raw)
        for a, b, t in pairs
        if not both.active(t)
    )
    changed = _check_frames(log, tmp_path / "faulty.tlog", {"SERVO_OUTPUT_RAW"}, times, both)
    assert 0 < changed <= len(inside)


def test_pitot_drift_changes_airspeed_and_press_diff_consistently(log, tmp_path):
    fault = LogFault("airspeed", "pitot", "drift", -1.0, START, END)
    before, after, times, counts = _write(log, tmp_path, fault)
    hud = [(a, b, t) for a, b, t in _pairs(before, after, times, "VFR_HUD") if fault.active(t)]
    pressure = _pairs(before, after, times, "SCALED_PRESSURE")
    inside = [(a, b, t) for a, b, t in pressure if fault.active(t)]
    assert counts == {"VFR_HUD": len(hud), "SCALED_PRESSURE": len(inside)}
    for a, b, t in hud:
        assert b.airspeed == pytest.approx(max(a.airspeed - (t - START), 0.0), abs=1e-4)
        assert (b.groundspeed, b.alt, b.climb) == (a.groundspeed, a.alt, a.climb)
    for a, b, t in inside:  # the pressure says the same airspeed change, by the same ratio
        true, faulty = math.sqrt(a.press_diff / HPA_PER_V2), math.sqrt(b.press_diff / HPA_PER_V2)
        assert faulty == pytest.approx(max(true - (t - START), 0.0), abs=2e-3)
        assert b.press_abs == a.press_abs
    assert all(a.press_diff == b.press_diff for a, b, t in pressure if not fault.active(t))
    changed = _check_frames(
        log, tmp_path / "faulty.tlog", {"VFR_HUD", "SCALED_PRESSURE"}, times, fault
    )
    assert changed == len(hud) + len(inside) - 2  # at START itself the drift is still 0


def test_the_autopilots_airspeed_alone_leaves_the_pitot_pressure_as_it_was(log, tmp_path):
    fault = LogFault("airspeed", "VFR_HUD", "stuck", 0.0, START, END)
    before, after, times, counts = _write(log, tmp_path, fault)
    hud = [(a, b, t) for a, b, t in _pairs(before, after, times, "VFR_HUD") if fault.active(t)]
    assert counts == {"VFR_HUD": len(hud)} and len(hud) > 2
    assert {b.airspeed for _, b, _ in hud} == {hud[0][0].airspeed}  # held at its first value
    pressure = _pairs(before, after, times, "SCALED_PRESSURE")
    assert pressure and all(a.press_diff == b.press_diff for a, b, _ in pressure)
    assert named_right(fault, "sensor", "airspeed (pitot)")


def test_baro_drift_is_an_exact_pressure_altitude_change(log, tmp_path):
    fault = LogFault("baro_alt", "baro", "drift", 0.5, START)
    before, after, times, _ = _write(log, tmp_path, fault)
    for a, b, t in _pairs(before, after, times, "SCALED_PRESSURE"):
        change = pressure_altitude(b.press_abs) - pressure_altitude(a.press_abs)
        assert change == pytest.approx(0.5 * (t - START) if t >= START else 0.0, abs=0.02)
        assert b.press_diff == a.press_diff


def test_noise_follows_its_seed(log, tmp_path):
    fault = LogFault("gyro_q", "SCALED_IMU2", "noise", 0.05, START, END, seed=4)
    before, after, times, _ = _write(log, tmp_path, fault)
    first = (tmp_path / "faulty.tlog").read_bytes()
    write_fault(log, tmp_path / "again.tlog", fault)
    assert (tmp_path / "again.tlog").read_bytes() == first
    pairs = _pairs(before, after, times, "SCALED_IMU2")
    inside = np.array([b.ygyro - a.ygyro for a, b, t in pairs if fault.active(t)])
    assert all(a.ygyro == b.ygyro for a, b, t in pairs if not fault.active(t))
    assert 35.0 < float(np.std(inside)) < 65.0  # 50 mrad/s


def test_a_noisy_pitot_is_noisy_at_its_pressure_and_reported_low_passed(log, tmp_path):
    """A tube with water in it: one draw a SCALED_PRESSURE frame, and VFR_HUD the true airspeed
    plus those draws through the autopilot's low-pass (REPORTED_LOW_PASS), as an ArduPlane
    reports its pressure; not a draw of its own."""
    fault = LogFault("airspeed", "pitot", "noise", 2.0, START, END, seed=3)
    before, after, times, counts = _write(log, tmp_path, fault)
    assert counts["VFR_HUD"] > 2 and counts["SCALED_PRESSURE"] > 50
    filtered, draws, reported = 0.0, [], []
    for a, b, t in zip(before, after, times, strict=True):
        if not fault.active(t):
            continue
        if a.get_type() == "SCALED_PRESSURE":
            draw = math.sqrt(b.press_diff / HPA_PER_V2) - math.sqrt(a.press_diff / HPA_PER_V2)
            filtered += REPORTED_LOW_PASS * (draw - filtered)
            draws.append(draw)
        elif a.get_type() == "VFR_HUD":
            reported.append((b.airspeed - a.airspeed, filtered))
    assert 1.4 < float(np.std(draws)) < 2.6  # the pressure's noise: 2 m/s
    for added, expected in reported:  # VFR_HUD's float32 airspeed, the pressure's hPa
        assert added == pytest.approx(expected, abs=0.02)
    assert float(np.std([added for added, _ in reported])) < 0.7 * float(np.std(draws))


def test_bad_faults_and_logs_are_refused_by_name(log, tmp_path):
    with pytest.raises(LogFaultError, match="airspeed is carried by the pitot"):
        LogFault("airspeed", "RAW_IMU", "bias", 1.0, 5.0)
    with pytest.raises(LogFaultError, match="kind 'offset'"):
        LogFault("gyro_q", "RAW_IMU", "offset", 1.0, 5.0)
    with pytest.raises(LogFaultError, match="end_s"):
        LogFault("gyro_q", "RAW_IMU", "bias", 1.0, 5.0, 4.0)
    with pytest.raises(LogFaultError, match="SCALED_IMU3"):
        write_fault(log, tmp_path / "x.tlog", LogFault("gyro_q", "SCALED_IMU3", "bias", 1.0, 5.0))
    with pytest.raises(LogFaultError, match="overwrite"):
        write_fault(log, log, LogFault("gyro_q", "RAW_IMU", "bias", 1.0, 5.0))


def test_a_real_alfa_flight_reads_back_without_new_bad_data(tmp_path):
    src = real_data_dir() / "alfa" / "carbonZ_2018-07-18-16-37-39_1_no_failure.tlog"
    if not src.is_file():
        pytest.skip("the shared ALFA logs are not here")
    fault = LogFault("airspeed", "pitot", "stuck", 0.0, 10.0, 20.0)
    counts = write_fault(src, tmp_path / "faulty.tlog", fault)
    before, after = _read(src), _read(tmp_path / "faulty.tlog")
    kinds = [m.get_type() for m in before]
    assert kinds == [m.get_type() for m in after]  # BAD_DATA where it was, nowhere else
    assert counts["VFR_HUD"] > 20 and counts["SCALED_PRESSURE"] > 90
    first = after[0]._timestamp
    held = {
        m.airspeed
        for m in after
        if m.get_type() == "VFR_HUD" and 10.05 <= m._timestamp - first < 19.95
    }
    assert len(held) == 1


def test_a_written_gyro_bias_is_found_by_replay_and_a_dead_pitot_is_skipped(
    tmp_path, tmp_path_factory
):
    """Identified on three shared flights (two no-failure flights and a July flight's nominal
    part before its engine failure: with the two alone the airframe's throttle test raised a
    false alarm at 11 s of the July flight, after which no pair names a sensor), the July
    no-failure flight replayed with a 0.15 rad/s q bias on IMU 2 is found and named; a
    September flight's pitot reads 0. The flights as the run's other ALFA modules read them
    (alfa_nominal_inputs: the same nominal parts)."""
    from fdi_service.config import load_config
    from fdi_service.evaluation.log_faults import FaultSpec, score_flight, unit_problem
    from fdi_service.identification.identify import IdentifyOptions
    from fdi_service.identification.leave_one_out import fold_document

    names = [
        "07-18-16-37-39_1_no_failure",
        "09-11-14-16-55_no_failure",
        "10-05-14-34-20_1_no_failure",
        "07-30-16-39-00_1_engine_failure",  # up to its onset
    ]
    flights, every = alfa_nominal_inputs(tmp_path_factory)
    paths = [real_data_dir() / "alfa" / f"carbonZ_2018-{n}.tlog" for n in names[:3]]
    if not all(p.is_file() for p in paths):
        pytest.skip("the shared ALFA logs are not here")
    options = IdentifyOptions()
    inputs = alfa_subset(every, flights, names)
    specs = (
        FaultSpec("bias", "gyro_q", 0.15, "SCALED_IMU2"),
        FaultSpec("stuck", "airspeed", 0.0),
        FaultSpec("at", "rudder", 1500.0),  # on servo4, as the airframe's map says
        FaultSpec("at", "aileron", 1500.0),  # no servo drives a mixed aileron here
        FaultSpec("at", "rudder+aileron_left", 1500.0),  # both found and named, nothing else
    )
    doc = fold_document(inputs, (0,), options)
    rows = score_flight(0, paths[0], {}, doc, load_config(), specs, 10.0, tmp_path)
    gyro, airspeed, rudder, aileron, two = rows
    assert rudder["unit"] == "servo4" and rudder["detected_in_5s"] and rudder["named_right"]
    assert rudder["named_as"] == "actuator rudder" and not rudder["false_alarm"]
    assert two["unit"] == "servo4+servo5" and two["detected_in_5s"] and two["named_right"]
    assert 0.0 < two["all_parts_named_s"] <= 5.0 and two["others_named"] == []
    assert aileron["skipped"] == "the airframe maps no servo to aileron"
    # at every 5 s of the 30 s flight from 5 s after the tests arm (10 s): 15, 20 and 25 s
    stops = score_flight(
        0, paths[0], {}, doc, load_config(), (FaultSpec("at", "rudder", 1100.0),), None,
        tmp_path, every_s=5.0,
    )  # fmt: skip
    assert [row["start_s"] for row in stops] == [15.0, 20.0, 25.0]
    assert all(row["detected_in_5s"] and row["named_right"] for row in stops)
    assert gyro["start_s"] == pytest.approx(15.2, abs=0.1)  # half-way through the 30 s flight
    assert gyro["detected_in_5s"] and gyro["named_right"]
    assert gyro["estimate_kept"] is not None and 0.0 <= gyro["estimate_kept"] <= 1.0
    assert "skipped" not in airspeed  # the July pitot works
    assert unit_problem(paths[1], "pitot", 16.0).startswith("the pitot reads 0")


def test_a_gyro_fault_without_a_unit_goes_on_each_imu_the_log_has(log):
    from fdi_service.evaluation.log_faults import FaultSpec

    assert FaultSpec("bias", "gyro_q", 0.05).units(log) == ("RAW_IMU", "SCALED_IMU2")
    assert FaultSpec("stuck", "airspeed", 0.0).units(log) == ("pitot",)


def test_estimate_kept_counts_the_steps_within_two_sigma_of_the_fault_free_run():
    import numpy as np

    from fdi_service.evaluation.log_faults import estimate_kept

    free = {t: (np.array([0.0, 1.0]), np.array([1.0, 1.0])) for t in (0.0, 0.1, 0.2, 0.3)}
    faulty = {
        0.0: (np.array([5.0, 1.0]), np.array([1.0, 1.0])),  # before the span: not counted
        0.1: (np.array([1.9, 1.0]), np.array([1.0, 1.0])),  # 1.9 < 2 sigma: kept
        0.2: (np.array([2.5, 1.0]), np.array([1.0, 1.0])),  # off by 2.5 sigma
        0.3: (np.array([2.5, 1.0]), np.array([2.0, 1.0])),  # 2.5 < 2 x 2.0: kept
    }
    assert estimate_kept(faulty, free, 0, 0.1, 1.0) == pytest.approx(2 / 3, abs=1e-3)
    assert estimate_kept(faulty, free, 1, 0.1, 1.0) == 1.0
    assert estimate_kept(faulty, free, 0, 5.0, 6.0) is None

"""The third-party logs in ../shared/data/real replay without a crash (skipped when absent)."""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest
from _replay_support import REAL_LOGS, real_data_dir, replay, shared_replay

from fdi_service.estimation.transitions import EventType

REAL = real_data_dir()


def real_log(name):
    path = REAL / name
    if not path.is_file():
        pytest.skip(f"real log {path} not present")
    return path


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    """Each log's replay by its name, once a run (test_replay_batch reads the .tlog ones too)."""
    return functools.cache(lambda name: shared_replay(tmp_path_factory, real_log(name)))


@pytest.mark.parametrize("name", REAL_LOGS)
def test_real_log_replays_with_counted_statistics(replayed, name):
    report, steps = replayed(name)
    stats = report["stats"]
    assert stats["steps"] == len(steps) > 5
    assert stats["messages_used"] > 100
    assert stats["frames"] >= stats["messages_used"]
    for event in report["events"]:
        assert event["type"] in set(EventType)
        assert event["nqi"] is None or math.isfinite(event["nqi"])


def test_alfa_tlog_keeps_the_frames_pymavlink_reports_as_bad_data(replayed):
    """pymavlink's own reader turns 13 stretches after MAVLink 1 frames into BAD_DATA and loses
    8 GPS_RAW_INT and 5 NAV_CONTROLLER_OUTPUT; framing by the .tlog record keeps them all."""
    report, _ = replayed("alfa_carbonZ_engine_failure.tlog")
    reader = report["stats"]["reader"]
    assert reader["frames"] == 26183 and reader["bad_bytes"] == 0
    assert report["stats"]["foreign_ids"] == 0  # the GCS's own frames are not wanted types


def test_alfa_engine_failure_throttle_drop_is_in_the_inputs(replayed):
    """The servo3 drop from 1388 to 1100 us at +116.5 s shows in the throttle input."""
    report, steps = replayed("alfa_carbonZ_engine_failure.tlog")
    t0 = report["stats"]["log_start_s"]  # the README's times count from the first frame
    before = [s.control[1] for s in steps if 100 < s.time_s - t0 < 115]
    after = [s.control[1] for s in steps if 118 < s.time_s - t0 < 125]
    finite = [x for x in before if math.isfinite(x)], [x for x in after if math.isfinite(x)]
    assert finite[0] and finite[1]
    assert min(finite[0]) - max(finite[1]) > 0.2  # about (1388 - 1100) / 1000 of throttle


def test_flightcoach_gps_altitude_before_the_fix_is_ignored():
    from fdi_service.config import load_config

    config = load_config()
    config["ingest"]["sources"]["altitude"] = ["GPS.Alt"]
    config["ingest"]["limits"]["altitude"] = [-1000.0, 30000.0]
    config["ingest"]["altitude_ref"] = 0.0
    report, steps = replay(real_log("flightcoach_pilot_0004.BIN"), config)
    heights = [s.measurement[4] for s in steps if math.isfinite(s.measurement[4])]
    assert report["stats"]["refused"].get("no_gps_fix:GPS.Alt", 0) > 0
    assert len(heights) > 50  # 85 GPS records with a 3D fix at about 17 m
    assert all(0.0 < h < 100.0 for h in heights)  # the 17 836 m pre-fix values never got in


@pytest.mark.parametrize("damage", ["truncate", "garbage"])
def test_damaged_dataflash_log_replays_what_is_readable(tmp_path, replayed, damage):
    data = real_log("pymavlink_test.BIN").read_bytes()
    if damage == "truncate":
        damaged = data[: len(data) * 2 // 3]
    else:
        middle = len(data) // 2
        damaged = data[:middle] + bytes(range(256)) * 4 + data[middle:]
    path = tmp_path / "damaged.BIN"  # a damaged copy in a temporary folder, not in the repo
    path.write_bytes(damaged)
    report, steps = replay(path)
    _, clean_steps = replayed("pymavlink_test.BIN")
    assert report["stats"]["steps"] == len(steps) > 0
    clean = {round(s.boot_time_s, 3): s.measurement for s in clean_steps}
    for s in steps[:-1]:  # the last step may lack what was cut off
        np.testing.assert_array_equal(s.measurement, clean[round(s.boot_time_s, 3)])


SERVO_OUTPUT_RAW = 36
ELEVATOR_FLIGHT = "carbonZ_2018-09-11-15-05-11_1_elevator_failure"


def _halved_servo_stream(folder):
    """The ALFA elevator flight with every other SERVO_OUTPUT_RAW left out (1.5 Hz, the
    airframe identified at 3 Hz), with its truth beside it."""
    from _replay_support import record_msg_id, records

    flight = real_data_dir() / "alfa" / f"{ELEVATOR_FLIGHT}.tlog"
    if not flight.is_file():
        pytest.skip(f"ALFA flight not in {flight.parent}")
    data = flight.read_bytes()
    kept, servo = bytearray(), 0
    for offset, length in records(data):
        if record_msg_id(data, offset) == SERVO_OUTPUT_RAW:
            servo += 1
            if servo % 2:
                continue
        kept += data[offset : offset + length]
    halved = folder / f"{ELEVATOR_FLIGHT}.tlog"
    halved.write_bytes(bytes(kept))
    truth = flight.with_name(f"{ELEVATOR_FLIGHT}.truth.json")
    (folder / truth.name).write_text(truth.read_text())
    return flight, halved


HALVED = ("servo outputs arrive at 1.5 Hz, the airframe was identified at 3 Hz: its tests count "
          "samples, so identify it again at this rate")  # fmt: skip


def test_a_servo_stream_at_another_rate_than_identified_is_said_unfit(tmp_path):
    """The held, frozen and residual tests count servo samples: the replay of a log streamed
    at half the rate says the log does not fit the airframe; the flight as logged fits."""
    from fdi_service.config import load_config, with_airframe
    from fdi_service.replay import replay_log

    flight, halved = _halved_servo_stream(tmp_path)
    config = with_airframe(load_config(), "carbonz")
    problems = replay_log(halved, config).report["stats"]["airframe_problems"]
    assert [p for p in problems if p.startswith("servo outputs arrive at")] == [HALVED]
    assert replay_log(flight, config).report["stats"]["airframe_problems"] == []


def test_score_says_which_flight_does_not_fit_and_exits_2(tmp_path, capfd):
    from fdi_service.cli import main
    from tests._cli import in_process

    _halved_servo_stream(tmp_path)
    done = in_process(main, ["score", str(tmp_path), "--airframe", "carbonz", "--json"], capfd)
    assert done.returncode == 2
    assert f"fdi-service score: {ELEVATOR_FLIGHT}.tlog: {HALVED}" in done.stderr
    (flight,) = json.loads(done.stdout)["flights"]
    assert HALVED in flight["airframe_problems"]


def test_fleet_rows_carry_what_makes_a_log_unfit(tmp_path):
    from fdi_service.config import load_config, with_airframe
    from fdi_service.fleet.flight import FlightResult, replay_flight
    from fdi_service.fleet.runner import FleetRun
    from fdi_service.fleet.summary import summary
    from fdi_service.fleet.tables import flights_table

    flight, halved = _halved_servo_stream(tmp_path)
    config = with_airframe(load_config(), "carbonz")
    unfit, fits = replay_flight(halved, config).row, replay_flight(flight, config).row
    assert unfit["airframe_problems"] == HALVED and fits["airframe_problems"] is None
    table = {r["path"]: r["airframe_problems"] for r in flights_table([unfit, fits]).to_pylist()}
    assert table == {str(halved): HALVED, str(flight): None}  # the parquet table's column
    text = summary(FleetRun([halved, flight], [FlightResult(unfit), FlightResult(fits)]))
    assert "  1 log(s) unfit for the airframe (column airframe_problems)" in text
    assert f"  unfit {halved.name}: {HALVED}" in text


def test_two_flights_in_one_tlog_each_start_the_identified_monitors_tests_again(tmp_path):
    """A ground station that logs on across a landing writes two flights into one .tlog, here
    ALFA's 10-05-14-34 (no failure) and, 2 min later, 10-05-14-37 (left aileron at 72.4 s).
    Carried over the gap, the gyro pairs' state named three IMU axes that did not fail in the
    second flight; started again at its first step ("gap", as the RAKF's supervisor does),
    that flight gives what it gives alone: the left aileron, at the same time after its start."""
    from fdi_service.config import load_config, with_airframe
    from fdi_service.replay import replay_log

    first = real_log("alfa/carbonZ_2018-10-05-14-34-20_1_no_failure.tlog")
    second = real_log("alfa/carbonZ_2018-10-05-14-37-22_3_left_aileron_failure.tlog")
    both = tmp_path / "two-flights.tlog"
    both.write_bytes(first.read_bytes() + second.read_bytes())
    config = with_airframe(load_config(), "carbonz")
    steps: dict[str, list] = {"alone": [], "joined": []}
    alone = replay_log(second, config, on_step=steps["alone"].append)
    joined = replay_log(both, config, on_step=steps["joined"].append)
    stats = joined.report["stats"]
    assert (stats["gaps"], stats["restarts"]) == (1, 1)
    restarted = [s for s in steps["joined"] if s.restart is not None]
    assert [s.restart for s in restarted] == ["gap"]
    named = [(e["type"], e["channel"]) for e in joined.report["events"]]
    assert named == [("detected", "aileron_left"), ("isolated", "aileron_left")]
    # at the same time after the second flight's first step (the grid steps 0.1 s apart)
    start = restarted[0].time_s - steps["joined"][0].time_s
    start_alone = steps["alone"][0].time_s - steps["alone"][0].time_s
    after = [e["time_s"] - start for e in joined.report["events"]]
    after_alone = [e["time_s"] - start_alone for e in alone.report["events"]]
    assert after == pytest.approx(after_alone, abs=0.21)


def test_the_log_rewriting_tools_frame_a_mavlink1_log_as_the_replay_does(replayed):
    """ALFA's logs are MAVLink 1: the records the robustness and sensor-fault studies rewrite
    are the replay reader's frames (a splitter that took every frame for MAVLink 2 cut this
    log into 8,446 records of stray bytes), and packed again they are the log byte for byte."""
    from fdi_service.ingest.tlog import tlog_bytes, tlog_records

    report, _ = replayed("alfa_carbonZ_engine_failure.tlog")
    data = real_log("alfa_carbonZ_engine_failure.tlog").read_bytes()
    records = tlog_records(data)
    assert len(records) == report["stats"]["reader"]["frames"] == 26183
    version_1 = sum(frame[0] == 0xFE for _, frame in records)
    assert version_1 > 0.9 * len(records)  # the autopilot's MAVLink 1 (and a few MAVLink 2)
    assert tlog_bytes(records) == data


ENGINE_LOG = "alfa/carbonZ_2018-07-18-15-53-31_1_engine_failure.tlog"


def _without(log, folder, msgid: int, start_s: float, end_s: float = math.inf):
    """A copy of ``log`` without message ``msgid``'s frames from ``start_s`` to ``end_s``, as
    a unit or a stream that stops would leave it (the stopped-streams study's own cut)."""
    from fdi_service.evaluation.stopped_streams import without

    data = log.read_bytes()
    cut = without(data, msgid, start_s, end_s)
    assert len(data) - len(cut) > 40 * 30  # some 40 frames of some 30 bytes at least
    out = folder / f"without-{msgid}.tlog"
    out.write_bytes(cut)
    return out


def _events(result):
    return [(e["type"], e["fault_class"], e["channel"]) for e in result.report["events"]]


def test_an_imu_that_drops_out_in_flight_leaves_the_rates_to_the_next_source(tmp_path):
    """ALFA 07-18-15-53 with IMU 2 (SCALED_IMU2, the monitor's first source of p, q and r)
    silent from 60 s to the end: the rates are read from the next source that sends, and the
    engine failure at 116.3 s is found as in the whole log. Before, the grid waited for IMU 2 to
    the end: p, q and r absent on 54 % of the steps, the command path paused, the engine missed."""
    from fdi_service.config import load_config, with_airframe
    from fdi_service.replay import replay_log

    log = real_log(ENGINE_LOG)
    config = with_airframe(load_config(), "carbonz")
    whole, silent = replay_log(log, config), replay_log(_without(log, tmp_path, 116, 60.0), config)
    stats = silent.report["stats"]
    missing = stats["missing_steps"]
    assert all(missing.get(axis, 0) < 0.02 * stats["steps"] for axis in ("p", "q", "r")), missing
    assert _events(silent) == _events(whole)
    assert _events(silent) == [
        ("detected", "actuator", "throttle"),
        ("isolated", "actuator", "throttle"),
    ]
    times = [e["time_s"] for e in silent.report["events"]]
    assert times == pytest.approx([e["time_s"] for e in whole.report["events"]], abs=0.21)


def test_a_stream_that_stops_is_a_dropout_of_its_signals_and_the_engine_is_still_found(tmp_path):
    """The same flight without VFR_HUD from 60 s to 80 s: its airspeed and ground speed are said
    to drop out 1 s after their hold (the table's "dropout" screen, as the RAKF's supervisor has)
    and to be back with it ("restored"); its climb comes from GLOBAL_POSITION_INT meanwhile, so
    the command path goes on and the engine failure is found."""
    from fdi_service.config import load_config, with_airframe
    from fdi_service.replay import replay_log

    config = with_airframe(load_config(), "carbonz")
    result = replay_log(_without(real_log(ENGINE_LOG), tmp_path, 74, 60.0, 80.0), config)
    assert _events(result) == [
        ("dropout", None, "airspeed"),
        ("dropout", None, "groundspeed"),
        ("restored", None, "airspeed"),
        ("restored", None, "groundspeed"),
        ("detected", "actuator", "throttle"),
        ("isolated", "actuator", "throttle"),
    ]
    times = [e["time_s"] for e in result.report["events"]]
    assert 61.0 < times[0] == times[1] < 63.5 and 79.5 < times[2] == times[3] < 81.0
    assert "no data for 10 steps" in result.report["events"][0]["detail"]
